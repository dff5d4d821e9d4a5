// Where the records meet the receivers (formats/consistency.h, SAMPLES.md
// section 4.1): a synthetic pair, a ground plane under a checkerboard of
// blockers, passes every check, and each mistake of SAMPLES.md section 10
// fails the check that names it. Also the rule that a ray blocked at its
// receiver's depth reached it (SAMPLES.md section 4) in builddb.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <random>
#include <string>
#include <vector>

#include "build.h"
#include "consistency.h"
#include "depthbounds.h"

namespace {

using namespace slf;

constexpr uint32_t kSide = 32;
constexpr double kSpacing = 0.05, kOccluderDepth = 1.2, kChecker = 0.2;

Light PlaneLight() {
    Light L;
    L.shape = LightShape::Disc;
    L.profile = LightProfile::Uniform;
    L.sigma = 0;
    L.centre = {0.1, 0.2, 4};
    L.e1 = {1, 0, 0};
    L.e2 = {0, -1, 0};
    L.n = {0, 0, -1};
    L.halfExtent[0] = L.halfExtent[1] = 0.5;
    L.radiance = 1;
    return L;
}

// The ground z = 0 seen from above: pixel (x, y) at ((x - 16) s, (16 - y) s).
Receivers Ground() {
    Receivers rc;
    rc.Resize(kSide, kSide);
    rc.light = PlaneLight();
    for (uint32_t y = 0; y < kSide; ++y)
        for (uint32_t x = 0; x < kSide; ++x) {
            const size_t i = size_t(y) * kSide + x;
            rc.mask[i] = 1;
            rc.P[0][i] = float((double(x) - 16) * kSpacing);
            rc.P[1][i] = float((16 - double(y)) * kSpacing);
            rc.P[2][i] = 0;
            rc.N[2][i] = 1;
            for (int k = 0; k < 3; ++k) rc.albedo[k][i] = 0.5f;
            rc.footprint[0][i] = rc.footprint[1][i] = float(kSpacing);
        }
    return rc;
}

// raysPerPixel rays per pixel from uniform light points (seeded), each
// record's d2 from blockerDepth(record, y1, y2): the depth of the hit nearest
// the light, or kUnoccluded.
template <class BlockerDepth>
SampleFile TracedRays(const Receivers &rc, int raysPerPixel, uint32_t seed, BlockerDepth blockerDepth) {
    SampleFile f;
    f.header.width = rc.width;
    f.header.height = rc.height;
    f.header.light = rc.light;
    const Light &L = rc.light;
    std::mt19937 rng(seed);
    std::uniform_real_distribution<double> u(0, 1);
    for (uint32_t i = 0; i < kSide * kSide; ++i)
        for (int k = 0; k < raysPerPixel; ++k) {
            double y1, y2;
            WarpToLight(L, u(rng), u(rng), &y1, &y2);
            const Vec3 P = rc.Position(i);
            SampleRecord r;
            r.pixel = i;
            r.x1 = float(L.Lateral(P, 0));
            r.x2 = float(L.Lateral(P, 1));
            r.d1 = float(L.Depth(P));
            r.y1 = float(y1);
            r.y2 = float(y2);
            r.d2 = blockerDepth(r, y1, y2);
            f.records.push_back(r);
        }
    return f;
}

// Eight rays per pixel, blocked by a checkerboard of squares at depth
// kOccluderDepth.
SampleFile Rays(const Receivers &rc) {
    return TracedRays(rc, 8, 7, [](const SampleRecord &r, double y1, double y2) {
        const double t = kOccluderDepth / r.d1;
        const double p0 = y1 + (r.x1 - y1) * t, p1 = y2 + (r.x2 - y2) * t;
        const bool blocked = (int(std::floor(p0 / kChecker)) + int(std::floor(p1 / kChecker))) % 2 == 0;
        return blocked ? float(kOccluderDepth) : kUnoccluded;
    });
}

std::string Errors(const std::vector<Finding> &found) {
    std::string s;
    for (const Finding &f : found)
        if (f.error) s += f.text + "\n";
    return s;
}

TEST(Consistency, CorrectPairPassesEveryCheck) {
    const Receivers rc = Ground();
    const SampleFile f = Rays(rc);
    const RecordSource src = RecordsOf(f, "s.slfs");
    EXPECT_EQ(Errors(CheckRecordPositions(src, rc, "r.exr")), "");
    const std::vector<Finding> feet = CheckFootprints(rc, "r.exr");
    ASSERT_EQ(feet.size(), 2u);
    EXPECT_EQ(Errors(feet), "");
    EXPECT_NE(feet[0].text.find("is 1 times"), std::string::npos) << feet[0].text;
    const std::vector<Finding> hits = CheckHitConsistency(src, rc);
    ASSERT_EQ(hits.size(), 1u);
    EXPECT_FALSE(hits[0].error) << hits[0].text;
    // Enough crossings to judge (not the "not checked" note).
    EXPECT_NE(hits[0].text.find("passed it unblocked"), std::string::npos) << hits[0].text;
    EXPECT_NO_THROW(CheckPair(src, rc, "r.exr"));
}

TEST(Consistency, EachRecordMistakeNamed) {
    const Receivers rc = Ground();
    struct Case {
        const char *mistake, *text;
    } cases[] = {{"rows", "counted from the bottom row"},
                 {"mirrored", "mirrored or rotated light frame"},
                 {"swapped", "mirrored or rotated light frame"},
                 {"euclidean", "distance to the light's centre"},
                 {"no receiver", "which has no receiver"}};
    for (const Case &c : cases) {
        SampleFile f = Rays(rc);
        Receivers r2 = rc;
        const std::string m = c.mistake;
        for (SampleRecord &r : f.records) {
            const uint32_t x = r.pixel % kSide, y = r.pixel / kSide;
            if (m == "rows") r.pixel = (kSide - 1 - y) * kSide + x;
            if (m == "mirrored") r.x2 = -r.x2, r.y2 = -r.y2;
            if (m == "swapped") std::swap(r.x1, r.x2), std::swap(r.y1, r.y2);
            if (m == "euclidean") r.d1 = float(Length(rc.Position(r.pixel) - rc.light.centre));
        }
        if (m == "no receiver") r2.mask[5] = 0;
        const std::string errors = Errors(CheckRecordPositions(RecordsOf(f, "s.slfs"), r2, "r.exr"));
        EXPECT_NE(errors.find(c.text), std::string::npos) << c.mistake << ": " << errors;
        EXPECT_NE(errors.find("s.slfs: record"), std::string::npos) << errors;
        EXPECT_THROW(CheckPair(RecordsOf(f, "s.slfs"), r2, "r.exr"), Error) << c.mistake;
    }
}

TEST(Consistency, FootprintInPixelsNamed) {
    Receivers rc = Ground();
    for (auto &fp : rc.footprint)
        for (float &v : fp) v = 1;  // one pixel
    const std::string errors = Errors(CheckFootprints(rc, "r.exr"));
    EXPECT_NE(errors.find("footprint.U is 20 times"), std::string::npos) << errors;
    EXPECT_NE(errors.find("look given in pixels"), std::string::npos) << errors;
    // Twice the spacing is within the tolerance; three times is not.
    for (auto &fp : rc.footprint)
        for (float &v : fp) v = float(1.9 * kSpacing);
    EXPECT_EQ(Errors(CheckFootprints(rc, "r.exr")), "");
    for (auto &fp : rc.footprint)
        for (float &v : fp) v = float(3 * kSpacing);
    EXPECT_NE(Errors(CheckFootprints(rc, "r.exr")), "");
}

TEST(Consistency, DepthFromTheReceiverNamed) {
    const Receivers rc = Ground();
    SampleFile f = Rays(rc);
    for (SampleRecord &r : f.records)
        if (r.d2 >= 0) r.d2 = r.d1 - r.d2;
    const std::string errors = Errors(CheckHitConsistency(RecordsOf(f, "s.slfs"), rc));
    EXPECT_NE(errors.find("measured from the light"), std::string::npos) << errors;
}

TEST(Consistency, RecordsFarFromTheOriginWithinTolerance) {
    // Translated by 1e4: P's f32 rounding (about 1e-3) is in the tolerance.
    Receivers rc = Ground();
    rc.light.centre = rc.light.centre + Vec3{1e4, -1e4, 0};
    for (size_t i = 0; i < rc.mask.size(); ++i) {
        rc.P[0][i] = float(double(rc.P[0][i]) + 1e4);
        rc.P[1][i] = float(double(rc.P[1][i]) - 1e4);
    }
    const SampleFile f = Rays(rc);
    EXPECT_EQ(Errors(CheckRecordPositions(RecordsOf(f, "s.slfs"), rc, "r.exr")), "");
}

// Rays blocked by 18 layers of sparse squares (9% of each layer, offset
// from layer to layer) at depths 1.2 to 2.9, nearest the light first, so the
// hits spread over depth: raysPerPixel rays per pixel.
SampleFile LayeredRays(const Receivers &rc, int raysPerPixel) {
    return TracedRays(rc, raysPerPixel, 11, [](const SampleRecord &r, double y1, double y2) {
        for (int m = 0; m < 18; ++m) {
            const double depth = kOccluderDepth + 0.1 * m;
            const double p0 = RayCrossing(RayV(r.x1, y1, r.d1), y1, depth) / kChecker + 0.37 * m;
            const double p1 = RayCrossing(RayV(r.x2, y2, r.d1), y2, depth) / kChecker + 0.61 * m;
            if (p0 - std::floor(p0) < 0.3 && p1 - std::floor(p1) < 0.3) return float(depth);
        }
        return kUnoccluded;
    });
}

// The hits check's crossings against every hit-ray pair (its partition of
// the hits into depth slabs and cells must find them all): the rays it keeps
// (|v| within the 99th percentile per axis) that pass within the hit's radius
// at its depth and go on past it.
TEST(Consistency, HitCrossingsMatchBruteForce) {
    const Receivers rc = Ground();
    const SampleFile f = LayeredRays(rc, 4);
    struct Ray {
        double y[2], v[2], d1, d2;
    };
    std::vector<Ray> rays;
    for (const SampleRecord &r : f.records)
        rays.push_back({{r.y1, r.y2},
                        {RayV(r.x1, r.y1, r.d1), RayV(r.x2, r.y2, r.d1)},
                        r.d1,
                        IsOccluderHit(r.d2, r.d1) ? double(r.d2) : -1.0});
    ASSERT_LE(rays.size(), size_t(1) << 18);  // the check keeps every ray
    uint64_t occluded = 0;
    for (const Ray &r : rays) occluded += r.d2 >= 0;
    ASSERT_LE(occluded, 4096u);  // and every hit
    double vcap[2];
    for (int a = 0; a < 2; ++a) {
        std::vector<double> av;
        for (const Ray &r : rays) av.push_back(std::fabs(r.v[a]));
        std::nth_element(av.begin(), av.begin() + long(av.size() * 99 / 100), av.end());
        vcap[a] = av[av.size() * 99 / 100];
    }
    uint64_t pairs = 0, free = 0;
    const double radius = kCrossingRadius * kSpacing;
    for (size_t h = 0; h < rays.size(); ++h) {
        const Ray &hit = rays[h];
        if (hit.d2 < 0) continue;
        const double p[2] = {RayCrossing(hit.v[0], hit.y[0], hit.d2), RayCrossing(hit.v[1], hit.y[1], hit.d2)};
        for (size_t j = 0; j < rays.size(); ++j) {
            const Ray &r = rays[j];
            if (j == h || std::fabs(r.v[0]) > vcap[0] || std::fabs(r.v[1]) > vcap[1]) continue;
            if (r.d1 < hit.d2 + 2 * kCrossingDepthSlack * radius) continue;
            const double e0 = RayCrossing(r.v[0], r.y[0], hit.d2) - p[0];
            const double e1 = RayCrossing(r.v[1], r.y[1], hit.d2) - p[1];
            if (e0 * e0 + e1 * e1 > radius * radius) continue;
            ++pairs;
            free += !(r.d2 >= 0 && r.d2 <= hit.d2 + kCrossingDepthSlack * radius);
        }
    }
    ASSERT_GE(pairs, kCrossingMinPairs);
    const std::vector<Finding> found = CheckHitConsistency(RecordsOf(f, "s.slfs"), rc);
    ASSERT_EQ(found.size(), 1u);
    EXPECT_FALSE(found[0].error) << found[0].text;
    char expect[128];
    snprintf(expect, sizeof expect, "%.1f%% of %llu rays", 100.0 * double(free) / double(pairs),
             (unsigned long long)pairs);
    EXPECT_NE(found[0].text.find(expect), std::string::npos) << "expected \"" << expect << "\" in " << found[0].text;
}

// The positions check runs in blocks of 65,536 records, in parallel:
// its message still names the first disagreeing record and counts them all.
TEST(Consistency, PositionsNameTheFirstRecordWhateverTheOrderOfBlocks) {
    const Receivers rc = Ground();
    SampleFile f = LayeredRays(rc, 160);  // 163,840 records: three blocks
    for (size_t k : {size_t(150000), size_t(70001), size_t(140000)})
        f.records[k].d1 = float(Length(rc.Position(f.records[k].pixel) - rc.light.centre));
    const std::string errors = Errors(CheckRecordPositions(RecordsOf(f, "s.slfs"), rc, "r.exr"));
    EXPECT_NE(errors.find("s.slfs: record 70001 "), std::string::npos) << errors;
    EXPECT_NE(errors.find("3 of 163840 records disagree"), std::string::npos) << errors;
    f.records[100000].pixel = kSide * kSide + 3;
    f.records[90000].pixel = kSide * kSide;
    EXPECT_THROW(
        {
            try {
                CheckPair(RecordsOf(f, "s.slfs"), rc, "r.exr");
            } catch (const Error &e) {
                EXPECT_NE(std::string(e.what()).find("record 90000: pixel index 1024 outside"), std::string::npos)
                    << e.what();
                throw;
            }
        },
        Error);
}

TEST(ReachedReceiver, IsNoOccluderHit) {
    EXPECT_TRUE(ReachedReceiver(4.0f, 4.0f));
    EXPECT_TRUE(ReachedReceiver(4.0f * (1 + 5e-6f), 4.0f));  // past d1, within the readers' slack
    EXPECT_FALSE(ReachedReceiver(std::nextafter(4.0f, 0.0f), 4.0f));  // a surface just before it
    EXPECT_FALSE(IsOccluderHit(4.0f, 4.0f));
    EXPECT_FALSE(IsOccluderHit(-1.0f, 4.0f));
    EXPECT_TRUE(IsOccluderHit(2.0f, 4.0f));
    // builddb keeps such a ray's d2 but leaves it out of the depth bounds,
    // and so do the occluder hits of the bounds map.
    const Receivers rc = Ground();
    SampleFile f = Rays(rc);
    f.records[0].d2 = f.records[0].d1;
    f.records[1].d2 = f.records[1].d1 * (1 + 1e-6f);
    const RayDbContent db = BuildRayDatabase(f, BuildOptions());
    EXPECT_FLOAT_EQ(float(db.header.d2max), float(kOccluderDepth));
    size_t expectHits = 0;
    for (const SampleRecord &s : f.records) expectHits += IsOccluderHit(s.d2, s.d1);
    EXPECT_EQ(OccluderHits(f.records).size(), expectHits);
    size_t reached = 0;
    for (const RayRecord &r : db.records) reached += r.d2 >= 0 && ReachedReceiver(r.d2, r.d1);
    EXPECT_EQ(reached, 2u);
}

}  // namespace
