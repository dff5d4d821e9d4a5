// builddb's database (builddb/build.cpp, formats/RAYDB.md section 3): which
// rays are indexed, the record order, the own lists, the depth bounds, and
// that the result depends on the sample file and the options alone.
#include <gtest/gtest.h>

#include <cstdlib>
#include <string>
#include <vector>

#include "build.h"

namespace {

using namespace slf;

std::string DataDir() {
    if (const char *d = std::getenv("SLF_TEST_DATA")) return d;
    std::string f = __FILE__;
    size_t slash = f.find_last_of('/');
    return (slash == std::string::npos ? std::string(".") : f.substr(0, slash)) + "/data";
}

Light TestLight() {
    Light L;
    L.centre = {0, 0, 4};
    L.e1 = {1, 0, 0};
    L.e2 = {0, -1, 0};
    L.n = {0, 0, -1};
    L.halfExtent[0] = L.halfExtent[1] = 0.5;
    L.sigma = 0.25;
    return L;
}

// A 3x1 image: pixel 0 casts 4 rays, pixel 1 none, pixel 2 two, interleaved
// in the file (sample i casts from pixelOf[i]); sample i has y1 = i / 16, so
// a record names its sample.
SampleFile Interleaved() {
    SampleFile sf;
    sf.header.width = 3;
    sf.header.height = 1;
    sf.header.light = TestLight();
    const uint32_t pixelOf[6] = {0, 2, 0, 0, 2, 0};
    for (uint32_t i = 0; i < 6; ++i) {
        const float y1 = float(i) / 16;
        const float d2 = i == 3 ? 0.5f : i == 4 ? 3.0f : i == 1 ? 2.0f : kUnoccluded;
        sf.records.push_back({pixelOf[i], 0.25f, 0.5f, 4.0f, y1, 0.0f, d2});
    }
    sf.header.count = sf.records.size();
    return sf;
}

uint32_t SampleOf(const RayRecord &r) { return uint32_t(r.y1 * 16 + 0.5f); }

std::vector<uint32_t> RecordSamples(const RayDbContent &db) {
    std::vector<uint32_t> s;
    for (const RayRecord &r : db.records) s.push_back(SampleOf(r));
    return s;
}

std::vector<uint32_t> Own(const RayDbContent &db, uint32_t p) {
    return std::vector<uint32_t>(db.ownIndex.begin() + long(db.pixelStart[p]),
                                 db.ownIndex.begin() + long(db.pixelStart[p + 1]));
}

TEST(BuildDb, DefaultKIsTheUpperMedianAndTheOrderIsTheFilesOrder) {
    SampleFile sf = Interleaved();
    RayDbContent db = BuildRayDatabase(sf, BuildOptions());
    // Counts 4 and 2 over the pixels with rays: K = 4, every ray indexed,
    // in file order.
    EXPECT_EQ(db.header.count, 6u);
    EXPECT_EQ(db.header.indexedCount, 6u);
    EXPECT_EQ(RecordSamples(db), (std::vector<uint32_t>{0, 1, 2, 3, 4, 5}));
    EXPECT_EQ(db.pixelStart, (std::vector<uint64_t>{0, 4, 4, 6}));
    EXPECT_EQ(Own(db, 0), (std::vector<uint32_t>{0, 2, 3, 5}));
    EXPECT_EQ(Own(db, 2), (std::vector<uint32_t>{1, 4}));
    EXPECT_EQ(db.header.d2min, 0.5);
    EXPECT_EQ(db.header.d2max, 3.0);
    // The 4D coordinates: v = (x - y) / d1.
    EXPECT_EQ(db.records[2].v1, float(RayV(0.25f, 0.125f, 4.0f)));
    EXPECT_EQ(db.records[2].v2, float(RayV(0.5f, 0.0f, 4.0f)));
    EXPECT_EQ(db.records[3].d2, 0.5f);
    EXPECT_EQ(db.records[3].d1, 4.0f);
}

TEST(BuildDb, EachPixelsFirstKRaysAreIndexedThenTheRestInFileOrder) {
    SampleFile sf = Interleaved();
    BuildOptions opt;
    opt.indexedPerPixel = 1;
    RayDbContent db = BuildRayDatabase(sf, opt);
    // Indexed: pixel 0's first (sample 0), pixel 2's first (sample 1); then
    // samples 2, 3, 4, 5.
    EXPECT_EQ(db.header.indexedCount, 2u);
    EXPECT_EQ(RecordSamples(db), (std::vector<uint32_t>{0, 1, 2, 3, 4, 5}));
    opt.indexedPerPixel = 2;
    db = BuildRayDatabase(sf, opt);
    EXPECT_EQ(db.header.indexedCount, 4u);
    EXPECT_EQ(RecordSamples(db), (std::vector<uint32_t>{0, 1, 2, 4, 3, 5}));
    // A pixel's list: its indexed records first, then its own-only ones,
    // each in file order.
    EXPECT_EQ(Own(db, 0), (std::vector<uint32_t>{0, 2, 4, 5}));
    EXPECT_EQ(Own(db, 2), (std::vector<uint32_t>{1, 3}));
    // K beyond every count: everything indexed, as with the default.
    opt.indexedPerPixel = 100;
    EXPECT_EQ(BuildRayDatabase(sf, opt).header.indexedCount, 6u);
}

TEST(BuildDb, TheDatabaseIsAFunctionOfTheSampleFile) {
    SampleFile sf = Interleaved();
    BuildOptions opt;
    opt.indexedPerPixel = 2;
    const std::vector<uint8_t> a = EncodeRayDatabase(BuildRayDatabase(sf, opt));
    EXPECT_EQ(EncodeRayDatabase(BuildRayDatabase(sf, opt)), a);
    auto db = RayDatabase::FromBytes(a, "built");
    EXPECT_EQ(db->Header().indexedCount, 4u);
}

TEST(BuildDb, NoSamples) {
    SampleFile sf = Interleaved();
    sf.records.clear();
    sf.header.count = 0;
    RayDbContent db = BuildRayDatabase(sf, BuildOptions());
    EXPECT_EQ(db.header.count, 0u);
    EXPECT_EQ(db.header.indexedCount, 0u);
    EXPECT_EQ(db.header.d2min, -1);
    EXPECT_EQ(db.header.d2max, -1);
    EXPECT_EQ(db.pixelStart, (std::vector<uint64_t>{0, 0, 0, 0}));
    EXPECT_NO_THROW(RayDatabase::FromBytes(EncodeRayDatabase(db), "empty"));
}

// tests/data/tiny.raydb is `bin/builddb tiny.slfs --indexed-per-pixel 1`
// (formats/RAYDB.md section 8).
TEST(BuildDb, ReproducesTheCommittedTinyDatabase) {
    BuildOptions opt;
    opt.indexedPerPixel = 1;
    const SampleFile sf = ReadSampleFile(DataDir() + "/tiny.slfs");
    EXPECT_EQ(EncodeRayDatabase(BuildRayDatabase(sf, opt)), ReadWholeFile(DataDir() + "/tiny.raydb"));
}

}  // namespace
