// Unit tests of the formats library: the committed tiny files read field by
// field, round trips, and every rejection the readers promise
// (formats/SAMPLES.md, formats/RAYDB.md, formats/RECEIVERS.md).
//
// Run from the repository root: bin/unit_tests --gtest_filter='Formats*'
// (or set SLF_TEST_DATA to the folder holding tiny.slfs, tiny.raydb and
// tiny-v1.raydb).
// Temporary files go to a fresh mkdtemp folder under $TMPDIR or /tmp.
#include <gtest/gtest.h>

#include <fcntl.h>
#include <pthread.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <map>
#include <random>
#include <limits>
#include <set>
#include <string>
#include <thread>
#include <vector>

#include <ImfChannelList.h>
#include <ImfFrameBuffer.h>
#include <ImfHeader.h>
#include <ImfInputFile.h>
#include <ImfStringAttribute.h>
#include <ImfOutputFile.h>

#include "exr.h"
#include "io.h"
#include "light.h"
#include "raydb.h"
#include "reconstruct.h"
#include "samples.h"

namespace {

using slf::Light;
using slf::LightProfile;
using slf::LightShape;

// Expects stmt to throw slf::Error whose message contains phrase. Any other
// exception escapes and fails the test.
#define EXPECT_SLF_ERROR(stmt, phrase)                                                               \
    do {                                                                                             \
        try {                                                                                        \
            stmt;                                                                                    \
            ADD_FAILURE() << "expected slf::Error containing \"" << (phrase) << "\"; nothing thrown"; \
        } catch (const slf::Error &slfError) {                                                       \
            EXPECT_NE(std::string(slfError.what()).find(phrase), std::string::npos)                 \
                << "message: " << slfError.what() << "\nexpected phrase: " << (phrase);              \
        }                                                                                            \
    } while (0)

std::string DataDir() {
    if (const char *d = std::getenv("SLF_TEST_DATA")) return d;
    std::string f = __FILE__;
    size_t slash = f.find_last_of('/');
    return (slash == std::string::npos ? std::string(".") : f.substr(0, slash)) + "/data";
}
std::string TinySamples() { return DataDir() + "/tiny.slfs"; }
std::string TinyRayDb() { return DataDir() + "/tiny.raydb"; }

// A fresh directory, removed with its contents at the end of the test.
class TempDir {
  public:
    TempDir() {
        const char *base = std::getenv("TMPDIR");
        std::string pattern = std::string(base && *base ? base : "/tmp") + "/slf-formats-test-XXXXXX";
        std::vector<char> buf(pattern.begin(), pattern.end());
        buf.push_back('\0');
        if (!mkdtemp(buf.data())) throw std::runtime_error("mkdtemp failed");
        path_ = buf.data();
    }
    ~TempDir() {
        std::error_code ec;
        std::filesystem::remove_all(path_, ec);
    }
    std::string operator/(const std::string &name) const { return path_ + "/" + name; }
    const std::string &Path() const { return path_; }
    std::vector<std::string> List() const {
        std::vector<std::string> names;
        for (const auto &e : std::filesystem::directory_iterator(path_)) names.push_back(e.path().filename());
        return names;
    }

  private:
    std::string path_;
};

std::vector<uint8_t> ReadBytes(const std::string &path) { return slf::ReadWholeFile(path); }

void WriteBytes(const std::string &path, const std::vector<uint8_t> &bytes) {
    // A fresh file each time: truncating one in place makes ext4 flush it to
    // disk on close (auto_da_alloc), which is slow in the loops below.
    unlink(path.c_str());
    FILE *f = fopen(path.c_str(), "wb");
    ASSERT_NE(f, nullptr) << path;
    if (!bytes.empty()) {
        ASSERT_EQ(fwrite(bytes.data(), 1, bytes.size(), f), bytes.size());
    }
    ASSERT_EQ(fclose(f), 0);
}

template <typename T>
void PutAt(std::vector<uint8_t> &bytes, size_t offset, T value) {
    ASSERT_LE(offset + sizeof(T), bytes.size());
    std::memcpy(bytes.data() + offset, &value, sizeof(T));
}

template <typename T>
T GetAt(const std::vector<uint8_t> &bytes, size_t offset) {
    T v{};
    if (offset + sizeof(T) <= bytes.size()) std::memcpy(&v, bytes.data() + offset, sizeof(T));
    return v;
}

bool SameBits(float a, float b) { return std::memcmp(&a, &b, sizeof a) == 0; }

// Reads a sample file from bytes through a regular file.
slf::SampleFile ReadSampleBytes(const TempDir &dir, const std::vector<uint8_t> &bytes) {
    const std::string path = dir / "input.slfs";
    WriteBytes(path, bytes);
    return slf::ReadSampleFile(path);
}

// Reads a sample file from bytes through a FIFO, so the reader takes its
// streaming path (unknown size) as it would for stdin.
slf::SampleFile ReadSampleViaPipe(const TempDir &dir, const std::vector<uint8_t> &bytes) {
    const std::string path = dir / "input.fifo";
    unlink(path.c_str());
    if (mkfifo(path.c_str(), 0600) != 0) throw std::runtime_error("mkfifo failed");
    std::thread writer([&] {
        // A reader that gives up early must not kill the test with SIGPIPE:
        // block it in this thread so write() just fails with EPIPE.
        sigset_t set;
        sigemptyset(&set);
        sigaddset(&set, SIGPIPE);
        pthread_sigmask(SIG_BLOCK, &set, nullptr);
        int fd = open(path.c_str(), O_WRONLY);
        if (fd < 0) return;
        size_t done = 0;
        while (done < bytes.size()) {
            ssize_t n = write(fd, bytes.data() + done, bytes.size() - done);
            if (n <= 0) break;
            done += size_t(n);
        }
        close(fd);
    });
    struct Join {
        std::thread &t;
        ~Join() { t.join(); }
    } join{writer};
    return slf::ReadSampleFile(path);
}

// ---------------------------------------------------------------------------
// The values tests/make_tiny_data.cpp wrote into tests/data/tiny.slfs.

Light TinyLight() {
    Light L;
    L.shape = LightShape::Disc;
    L.profile = LightProfile::Gaussian;
    L.centre = {0, 0, 4};
    L.e1 = {1, 0, 0};
    L.e2 = {0, -1, 0};
    L.n = {0, 0, -1};
    L.halfExtent[0] = L.halfExtent[1] = 0.5;
    L.sigma = 0.25;
    L.radiance = 2;
    return L;
}

// A sample file header of that light for a width x height image.
slf::SampleFileHeader TinyHeader(uint32_t width, uint32_t height) {
    slf::SampleFileHeader h;
    h.width = width;
    h.height = height;
    h.light = TinyLight();
    return h;
}

const slf::SampleRecord kTinyRecords[3] = {
    {0, 0.25f, 0.5f, 4.0f, 0.125f, -0.25f, -1.0f},
    {0, 0.25f, 0.5f, 4.0f, -0.25f, 0.0f, 2.5f},
    {1, 0.75f, 0.5f, 4.0f, 0.0f, 0.25f, 1.5f},
};

void ExpectSameLight(const Light &a, const Light &b) {
    EXPECT_EQ(a.shape, b.shape);
    EXPECT_EQ(a.profile, b.profile);
    for (int i = 0; i < 3; ++i) {
        EXPECT_EQ(a.centre[i], b.centre[i]) << "centre " << i;
        EXPECT_EQ(a.e1[i], b.e1[i]) << "e1 " << i;
        EXPECT_EQ(a.e2[i], b.e2[i]) << "e2 " << i;
        EXPECT_EQ(a.n[i], b.n[i]) << "n " << i;
    }
    EXPECT_EQ(a.halfExtent[0], b.halfExtent[0]);
    EXPECT_EQ(a.halfExtent[1], b.halfExtent[1]);
    EXPECT_EQ(a.sigma, b.sigma);
    EXPECT_EQ(a.radiance, b.radiance);
}

void ExpectSameRecord(const slf::SampleRecord &a, const slf::SampleRecord &b, size_t i) {
    EXPECT_EQ(a.pixel, b.pixel) << "record " << i;
    EXPECT_TRUE(SameBits(a.x1, b.x1)) << "record " << i << " x1 " << a.x1 << " vs " << b.x1;
    EXPECT_TRUE(SameBits(a.x2, b.x2)) << "record " << i << " x2 " << a.x2 << " vs " << b.x2;
    EXPECT_TRUE(SameBits(a.d1, b.d1)) << "record " << i << " d1 " << a.d1 << " vs " << b.d1;
    EXPECT_TRUE(SameBits(a.y1, b.y1)) << "record " << i << " y1 " << a.y1 << " vs " << b.y1;
    EXPECT_TRUE(SameBits(a.y2, b.y2)) << "record " << i << " y2 " << a.y2 << " vs " << b.y2;
    EXPECT_TRUE(SameBits(a.d2, b.d2)) << "record " << i << " d2 " << a.d2 << " vs " << b.d2;
}

// Byte offsets (formats/SAMPLES.md).
constexpr size_t kLight = 40;                 // light block in both headers
constexpr size_t kRecord0 = 176;              // first sample record
constexpr size_t kFieldOffset[6] = {4, 8, 12, 16, 20, 24};  // x1 x2 d1 y1 y2 d2 in a record
const char *const kFieldName[6] = {"x1", "x2", "d1", "y1", "y2", "d2"};

// ---------------------------------------------------------------------------
// Layout constants the specs state.

TEST(FormatsLayout, ConstantsMatchTheSpecs) {
    EXPECT_EQ(slf::kSampleHeaderSize, 176u);
    EXPECT_EQ(slf::kSampleRecordSize, 28u);
    EXPECT_EQ(slf::kLightBlockSize, 136u);
    EXPECT_EQ(slf::kRayDbVersionMajor, 2);
    EXPECT_EQ(slf::kRayDbVersionMinor, 1);
    EXPECT_EQ(slf::kSampleVersionMinor, 1);
    EXPECT_EQ(slf::kOwnTallySize, 20u);
    EXPECT_EQ(sizeof(slf::OwnTally), 20u);
    EXPECT_EQ(slf::kRayDbHeaderSize, 232u);
    EXPECT_EQ(slf::kRayDbRecordSize, 24u);
    EXPECT_EQ(sizeof(slf::RayRecord), 24u);
    const uint8_t sampleMagic[8] = {0x89, 0x53, 0x4c, 0x46, 0x53, 0x0d, 0x0a, 0x1a};
    const uint8_t dbMagic[8] = {0x89, 0x53, 0x4c, 0x46, 0x44, 0x0d, 0x0a, 0x1a};
    EXPECT_EQ(std::memcmp(slf::kSampleMagic, sampleMagic, 8), 0);
    EXPECT_EQ(std::memcmp(slf::kRayDbMagic, dbMagic, 8), 0);
    slf::ByteWriter w;
    slf::WriteLightBlock(w, TinyLight());
    EXPECT_EQ(w.bytes.size(), slf::kLightBlockSize);
}

TEST(FormatsLayout, DefaultLightIsValid) { EXPECT_EQ(Light().Validate(), ""); }

// The clamped cell of a coordinate (formats/vec.h), which reconstruct's
// gather grid uses.
TEST(FormatsLayout, GridCellClamps) {
    EXPECT_EQ(slf::GridCell(-5, 0, 1, 4), 0u);
    EXPECT_EQ(slf::GridCell(std::nan(""), 0, 1, 4), 0u);
    EXPECT_EQ(slf::GridCell(0.0, 0, 1, 4), 0u);
    EXPECT_EQ(slf::GridCell(0.25, 0, 1, 4), 1u);
    EXPECT_EQ(slf::GridCell(0.99, 0, 1, 4), 3u);
    EXPECT_EQ(slf::GridCell(1.0, 0, 1, 4), 3u);
    EXPECT_EQ(slf::GridCell(7.0, 0, 1, 4), 3u);
}

// ---------------------------------------------------------------------------
// tests/data/tiny.slfs, field by field.

TEST(FormatsTinySamples, RawHeaderBytes) {
    std::vector<uint8_t> b = ReadBytes(TinySamples());
    ASSERT_EQ(b.size(), 176u + 3 * 28u);
    EXPECT_EQ(std::memcmp(b.data(), slf::kSampleMagic, 8), 0);
    EXPECT_EQ(GetAt<uint16_t>(b, 8), 1);     // major
    EXPECT_EQ(GetAt<uint16_t>(b, 10), 0);    // minor
    EXPECT_EQ(GetAt<uint32_t>(b, 12), 176u);  // header size
    EXPECT_EQ(GetAt<uint32_t>(b, 16), 2u);    // width
    EXPECT_EQ(GetAt<uint32_t>(b, 20), 1u);    // height
    EXPECT_EQ(GetAt<uint64_t>(b, 24), 3u);    // count
    EXPECT_EQ(GetAt<uint32_t>(b, 32), 28u);   // record size
    EXPECT_EQ(GetAt<uint32_t>(b, 36), 0u);    // flags
    // Light block.
    EXPECT_EQ(GetAt<uint32_t>(b, kLight + 0), 1u);  // disc
    EXPECT_EQ(GetAt<uint32_t>(b, kLight + 4), 1u);  // gaussian
    const double frame[12] = {0, 0, 4, 1, 0, 0, 0, -1, 0, 0, 0, -1};
    for (int i = 0; i < 12; ++i) EXPECT_EQ(GetAt<double>(b, kLight + 8 + 8 * i), frame[i]) << "frame " << i;
    EXPECT_EQ(GetAt<double>(b, kLight + 104), 0.5);
    EXPECT_EQ(GetAt<double>(b, kLight + 112), 0.5);
    EXPECT_EQ(GetAt<double>(b, kLight + 120), 0.25);
    EXPECT_EQ(GetAt<double>(b, kLight + 128), 2.0);
    // Records, raw.
    for (int r = 0; r < 3; ++r) {
        size_t at = kRecord0 + 28 * r;
        EXPECT_EQ(GetAt<uint32_t>(b, at), kTinyRecords[r].pixel);
        const float f[6] = {kTinyRecords[r].x1, kTinyRecords[r].x2, kTinyRecords[r].d1,
                            kTinyRecords[r].y1, kTinyRecords[r].y2, kTinyRecords[r].d2};
        for (int k = 0; k < 6; ++k) EXPECT_EQ(GetAt<float>(b, at + kFieldOffset[k]), f[k]) << r << kFieldName[k];
    }
}

TEST(FormatsTinySamples, ReadsEveryField) {
    slf::SampleFile sf = slf::ReadSampleFile(TinySamples());
    EXPECT_EQ(sf.header.width, 2u);
    EXPECT_EQ(sf.header.height, 1u);
    EXPECT_EQ(sf.header.count, 3u);
    ExpectSameLight(sf.header.light, TinyLight());
    ASSERT_EQ(sf.records.size(), 3u);
    for (size_t i = 0; i < 3; ++i) ExpectSameRecord(sf.records[i], kTinyRecords[i], i);
    // The three cases the file is meant to show.
    EXPECT_EQ(sf.records[0].d2, slf::kUnoccluded);
    EXPECT_GE(sf.records[1].d2, 0.0f);
    EXPECT_EQ(sf.records[2].pixel, 1u);
}

TEST(FormatsTinySamples, WriterReproducesTheCommittedBytes) {
    TempDir dir;
    const slf::SampleFileHeader h = TinyHeader(2, 1);
    slf::WriteSampleFile(dir / "t.slfs", h, std::vector<slf::SampleRecord>(kTinyRecords, kTinyRecords + 3));
    EXPECT_EQ(ReadBytes(dir / "t.slfs"), ReadBytes(TinySamples()));
}

// ---------------------------------------------------------------------------
// tests/data/tiny.raydb (bin/builddb tiny.slfs --indexed-per-pixel 1): pixel
// 0 cast samples 0 and 1, pixel 1 sample 2; K = 1 makes sample 1 own-only,
// so the records are samples 0, 2 (indexed), then 1.

TEST(FormatsTinyRayDb, LoadsAndChecks) {
    auto db = slf::RayDatabase::Load(TinyRayDb());
    const slf::RayDbHeader &h = db->Header();
    EXPECT_EQ(db->FileSize(), 460u);
    EXPECT_EQ(h.width, 2u);
    EXPECT_EQ(h.height, 1u);
    EXPECT_EQ(h.count, 3u);
    EXPECT_EQ(h.indexedCount, 2u);
    ExpectSameLight(h.light, TinyLight());
    EXPECT_EQ(h.d2min, 1.5);
    EXPECT_EQ(h.d2max, 2.5);
    // d2 bounds: attained, and every occluded record inside them.
    std::set<float> occluded;
    for (uint64_t i = 0; i < h.count; ++i) {
        const slf::RayRecord &r = db->Records()[i];
        if (r.d2 >= 0) {
            occluded.insert(r.d2);
            EXPECT_GE(r.d2, h.d2min);
            EXPECT_LE(r.d2, h.d2max);
        } else {
            EXPECT_EQ(r.d2, slf::kUnoccluded);
        }
    }
    EXPECT_EQ(occluded, (std::set<float>{1.5f, 2.5f}));
    // Record k is sample sampleOf[k], with the 4D coordinates of that sample.
    const int sampleOf[3] = {0, 2, 1};
    for (int k = 0; k < 3; ++k) {
        const slf::SampleRecord &s = kTinyRecords[sampleOf[k]];
        const slf::RayRecord &r = db->Records()[k];
        EXPECT_EQ(r.v1, float(slf::RayV(s.x1, s.y1, s.d1))) << "record " << k;
        EXPECT_EQ(r.v2, float(slf::RayV(s.x2, s.y2, s.d1))) << "record " << k;
        EXPECT_EQ(r.y1, s.y1) << "record " << k;
        EXPECT_EQ(r.y2, s.y2) << "record " << k;
        EXPECT_EQ(r.d2, s.d2) << "record " << k;
        EXPECT_EQ(r.d1, s.d1) << "record " << k;
    }
    // Own lists in sample-file order: pixel 0 its indexed record 0, then its
    // own-only record 2; pixel 1 record 1.
    EXPECT_EQ(std::vector<uint32_t>(db->OwnBegin(0), db->OwnEnd(0)), (std::vector<uint32_t>{0, 2}));
    EXPECT_EQ(std::vector<uint32_t>(db->OwnBegin(1), db->OwnEnd(1)), (std::vector<uint32_t>{1}));
}

TEST(FormatsTinyRayDb, RawHeaderBytes) {
    std::vector<uint8_t> b = ReadBytes(TinyRayDb());
    ASSERT_EQ(b.size(), 460u);
    EXPECT_EQ(std::memcmp(b.data(), slf::kRayDbMagic, 8), 0);
    EXPECT_EQ(GetAt<uint16_t>(b, 8), 2);
    EXPECT_EQ(GetAt<uint16_t>(b, 10), 0);
    EXPECT_EQ(GetAt<uint32_t>(b, 12), 232u);
    EXPECT_EQ(GetAt<uint32_t>(b, 16), 2u);   // width
    EXPECT_EQ(GetAt<uint32_t>(b, 20), 1u);   // height
    EXPECT_EQ(GetAt<uint64_t>(b, 24), 3u);   // count
    EXPECT_EQ(GetAt<uint32_t>(b, 32), 24u);  // record size
    EXPECT_EQ(GetAt<uint32_t>(b, 36), 0u);   // flags
    // The light block is byte-identical to the sample file's.
    std::vector<uint8_t> s = ReadBytes(TinySamples());
    EXPECT_EQ(std::memcmp(b.data() + kLight, s.data() + kLight, 136), 0);
    EXPECT_EQ(GetAt<double>(b, 176), 1.5);   // d2min
    EXPECT_EQ(GetAt<double>(b, 184), 2.5);   // d2max
    EXPECT_EQ(GetAt<uint64_t>(b, 192), 2u);  // indexed count
    // Section offsets follow from the counts (64-byte aligned).
    EXPECT_EQ(GetAt<uint64_t>(b, 200), 256u);  // records: align64(232)
    EXPECT_EQ(GetAt<uint64_t>(b, 208), 384u);  // pixels: align64(256 + 3 * 24)
    EXPECT_EQ(GetAt<uint64_t>(b, 216), 448u);  // own: align64(384 + 3 * 8)
    EXPECT_EQ(GetAt<uint64_t>(b, 224), 460u);  // file size: 448 + 3 * 4
    // Records: samples 0, 2, 1 (their d2: -1, 1.5, 2.5).
    EXPECT_EQ(GetAt<float>(b, 256 + 16), -1.0f);
    EXPECT_EQ(GetAt<float>(b, 280 + 16), 1.5f);
    EXPECT_EQ(GetAt<float>(b, 304 + 16), 2.5f);
    // The tables: pixels {0, 2, 3}, own {0, 2, 1}.
    EXPECT_EQ(GetAt<uint64_t>(b, 384), 0u);
    EXPECT_EQ(GetAt<uint64_t>(b, 392), 2u);
    EXPECT_EQ(GetAt<uint64_t>(b, 400), 3u);
    EXPECT_EQ(GetAt<uint32_t>(b, 448), 0u);
    EXPECT_EQ(GetAt<uint32_t>(b, 452), 2u);
    EXPECT_EQ(GetAt<uint32_t>(b, 456), 1u);
    // Padding is zero.
    for (size_t i = 232; i < 256; ++i) EXPECT_EQ(b[i], 0) << i;
    for (size_t i = 328; i < 384; ++i) EXPECT_EQ(b[i], 0) << i;
    for (size_t i = 408; i < 448; ++i) EXPECT_EQ(b[i], 0) << i;
}

TEST(FormatsTinyRayDb, TheOldFormatIsRefusedWithHowToRebuild) {
    // tests/data/tiny-v1.raydb: the 1.0 tiny.raydb (with the grid index),
    // kept to check the message a 1.x database gets.
    const std::string v1 = DataDir() + "/tiny-v1.raydb";
    const std::vector<uint8_t> b = ReadBytes(v1);
    ASSERT_EQ(b.size(), 588u);
    ASSERT_EQ(GetAt<uint16_t>(b, 8), 1);
    EXPECT_SLF_ERROR(slf::RayDatabase::Load(v1),
                     v1 + ": offset 0x8: ray database format 1.0 (with the grid index that 2.0 dropped); "
                          "rebuild it with builddb from its sample file");
    // Named by its version alone: a 1.x header of any size, even cut short.
    std::vector<uint8_t> cut(b.begin(), b.begin() + 12);
    PutAt<uint16_t>(cut, 10, 7);
    EXPECT_SLF_ERROR(slf::RayDatabase::FromBytes(cut, "db"), "db: offset 0x8: ray database format 1.7 (with the grid");
}

// ---------------------------------------------------------------------------
// Sample file round trips.

std::vector<slf::SampleRecord> ManyRecords(const Light &L, uint32_t w, uint32_t h, size_t n) {
    std::vector<slf::SampleRecord> rs(n);
    uint64_t state = 12345;
    auto rnd = [&] {  // [0, 1)
        state = state * 6364136223846793005ull + 1442695040888963407ull;
        return double(state >> 11) / double(uint64_t(1) << 53);
    };
    for (size_t i = 0; i < n; ++i) {
        slf::SampleRecord &r = rs[i];
        r.pixel = uint32_t(rnd() * w * h);
        r.x1 = float(rnd() * 10 - 5);
        r.x2 = float(rnd() * 10 - 5);
        r.d1 = float(0.1 + rnd() * 10);
        double y1, y2;
        slf::WarpToLight(L, rnd(), rnd(), &y1, &y2);
        r.y1 = float(y1 * 0.999);
        r.y2 = float(y2 * 0.999);
        r.d2 = i % 3 == 0 ? slf::kUnoccluded : float(rnd()) * r.d1;
    }
    return rs;
}

Light RectUniformLight() {
    Light L;
    L.shape = LightShape::Rectangle;
    L.profile = LightProfile::Uniform;
    L.centre = {1.5, -2, 7.25};
    L.e1 = {0, 1, 0};
    L.e2 = {0, 0, 1};
    L.n = {1, 0, 0};
    L.halfExtent[0] = 0.75;
    L.halfExtent[1] = 0.125;
    L.sigma = 0;
    L.radiance = 12.5;
    return L;
}

TEST(FormatsSamples, RoundTripRectangleUniformManyRecords) {
    TempDir dir;
    slf::SampleFileHeader h;
    h.width = 7;
    h.height = 5;
    h.light = RectUniformLight();
    // More than one 65536-record read chunk.
    std::vector<slf::SampleRecord> rs = ManyRecords(h.light, h.width, h.height, 70001);
    slf::WriteSampleFile(dir / "r.slfs", h, rs);
    slf::SampleFile sf = slf::ReadSampleFile(dir / "r.slfs");
    EXPECT_EQ(sf.header.width, 7u);
    EXPECT_EQ(sf.header.height, 5u);
    EXPECT_EQ(sf.header.count, rs.size());
    ExpectSameLight(sf.header.light, h.light);
    ASSERT_EQ(sf.records.size(), rs.size());
    for (size_t i = 0; i < rs.size(); ++i) {
        ExpectSameRecord(sf.records[i], rs[i], i);
        if (HasFailure()) break;
    }
    // The streaming path (a pipe) reads the same.
    slf::SampleFile piped = ReadSampleViaPipe(dir, ReadBytes(dir / "r.slfs"));
    ASSERT_EQ(piped.records.size(), rs.size());
    EXPECT_EQ(std::memcmp(piped.records.data(), sf.records.data(), rs.size() * sizeof(slf::SampleRecord)), 0);
}

TEST(FormatsSamples, RoundTripNoRecords) {
    TempDir dir;
    slf::SampleFileHeader h;
    h.width = 1;
    h.height = 1;
    h.light = TinyLight();
    slf::WriteSampleFile(dir / "e.slfs", h, {});
    EXPECT_EQ(ReadBytes(dir / "e.slfs").size(), 176u);
    slf::SampleFile sf = slf::ReadSampleFile(dir / "e.slfs");
    EXPECT_EQ(sf.header.count, 0u);
    EXPECT_TRUE(sf.records.empty());
}

TEST(FormatsSamples, WriterSetsCountAndRefusesInvalidLight) {
    TempDir dir;
    slf::SampleFileHeader h;
    h.width = 2;
    h.height = 1;
    h.count = 99;  // ignored: the writer counts
    h.light = TinyLight();
    slf::WriteSampleFile(dir / "c.slfs", h, std::vector<slf::SampleRecord>(kTinyRecords, kTinyRecords + 3));
    EXPECT_EQ(GetAt<uint64_t>(ReadBytes(dir / "c.slfs"), 24), 3u);
    h.light.halfExtent[0] = h.light.halfExtent[1] = 0;
    EXPECT_SLF_ERROR(slf::WriteSampleFile(dir / "bad.slfs", h, {}), "refusing to write");
    EXPECT_FALSE(std::filesystem::exists(dir / "bad.slfs"));
}

TEST(FormatsSamples, AcceptsAnyMinorVersion) {
    TempDir dir;
    std::vector<uint8_t> b = ReadBytes(TinySamples());
    PutAt<uint16_t>(b, 10, 7);
    EXPECT_EQ(ReadSampleBytes(dir, b).records.size(), 3u);
}

TEST(FormatsSamples, AcceptsTheEdgesOfTheValidityRules) {
    slf::SampleFileHeader h = TinyHeader(2, 1);
    slf::SampleRecord r = kTinyRecords[0];
    r.y1 = 0.5f;  // on the rim of the disc
    r.y2 = 0;
    EXPECT_EQ(slf::CheckSampleRecord(r, h), "");
    r.d2 = r.d1;  // blocker at the receiver's own depth
    EXPECT_EQ(slf::CheckSampleRecord(r, h), "");
    r.d2 = 0;  // blocker on the light plane
    EXPECT_EQ(slf::CheckSampleRecord(r, h), "");
    h.light = RectUniformLight();
    r.y1 = 0.75f;
    r.y2 = -0.125f;  // rectangle corner
    EXPECT_EQ(slf::CheckSampleRecord(r, h), "");
    r.y2 = -0.13f;
    EXPECT_NE(slf::CheckSampleRecord(r, h).find("outside the light"), std::string::npos);
}

// ---------------------------------------------------------------------------
// Sample file rejections.

class FormatsSamplesReject : public ::testing::Test {
  protected:
    void SetUp() override { tiny = ReadBytes(TinySamples()); }
    void Expect(const std::vector<uint8_t> &bytes, const std::string &phrase) {
        EXPECT_SLF_ERROR(ReadSampleBytes(dir, bytes), phrase);
    }
    TempDir dir;
    std::vector<uint8_t> tiny;
};

TEST_F(FormatsSamplesReject, EmptyFile) { Expect({}, "empty file"); }

TEST_F(FormatsSamplesReject, WrongMagic) {
    std::vector<uint8_t> b = tiny;
    b[4] = 'D';  // a ray database's magic
    Expect(b, "wrong magic number");
    Expect(ReadBytes(TinyRayDb()), "not a sample file");
    b = tiny;
    b[0] = 'S';  // a text file
    Expect(b, "wrong magic number");
    b = tiny;
    b[6] = '\r';  // CR LF translated to CR CR
    Expect(b, "wrong magic number");
    Expect(std::vector<uint8_t>(tiny.begin(), tiny.begin() + 5), "wrong magic number");
}

TEST_F(FormatsSamplesReject, UnknownMajorVersion) {
    std::vector<uint8_t> b = tiny;
    PutAt<uint16_t>(b, 8, 2);
    Expect(b, "format version 2.0; this build reads 1.x");
    PutAt<uint16_t>(b, 8, 0);
    Expect(b, "format version 0.0");
}

TEST_F(FormatsSamplesReject, WrongHeaderSize) {
    std::vector<uint8_t> b = tiny;
    PutAt<uint32_t>(b, 12, 184);
    Expect(b, "header size 184; version 1.0 has 176");
}

TEST_F(FormatsSamplesReject, TruncatedHeader) {
    Expect(std::vector<uint8_t>(tiny.begin(), tiny.begin() + 100), "truncated header (100 of 176 bytes)");
    Expect(std::vector<uint8_t>(tiny.begin(), tiny.begin() + 175), "truncated header (175 of 176 bytes)");
}

TEST_F(FormatsSamplesReject, TruncatedMidRecord) {
    // Regular file: the size check names the count and both sizes.
    Expect(std::vector<uint8_t>(tiny.begin(), tiny.begin() + 250), "needs a file of 260 bytes, file has 250");
    // Pipe: the reader finds the end inside a record.
    EXPECT_SLF_ERROR(ReadSampleViaPipe(dir, std::vector<uint8_t>(tiny.begin(), tiny.begin() + 250)),
                     "truncated: header promises 3 records, data ends inside record 2");
}

TEST_F(FormatsSamplesReject, EveryTruncationThrows) {
    for (size_t n = 0; n < tiny.size(); ++n) {
        std::vector<uint8_t> b(tiny.begin(), tiny.begin() + n);
        EXPECT_THROW(ReadSampleBytes(dir, b), slf::Error) << "file truncated to " << n << " bytes";
        EXPECT_THROW(ReadSampleViaPipe(dir, b), slf::Error) << "pipe truncated to " << n << " bytes";
    }
}

TEST_F(FormatsSamplesReject, CountLargerThanTheFile) {
    std::vector<uint8_t> b = tiny;
    PutAt<uint64_t>(b, 24, 4);
    Expect(b, "record count 4 needs a file of 288 bytes, file has 260");
    EXPECT_SLF_ERROR(ReadSampleViaPipe(dir, b), "header promises 4 records");
    PutAt<uint64_t>(b, 24, uint64_t(1) << 60);
    Expect(b, "impossibly large");
    EXPECT_SLF_ERROR(ReadSampleViaPipe(dir, b), "impossibly large");
    PutAt<uint64_t>(b, 24, std::numeric_limits<uint64_t>::max());
    Expect(b, "impossibly large");
}

TEST_F(FormatsSamplesReject, TrailingGarbage) {
    std::vector<uint8_t> b = tiny;
    b.push_back(0);
    Expect(b, "record count 3 needs a file of 260 bytes, file has 261");
    EXPECT_SLF_ERROR(ReadSampleViaPipe(dir, b), "unexpected data after the last of 3 records");
}

TEST_F(FormatsSamplesReject, BadImageSizeRecordSizeFlags) {
    std::vector<uint8_t> b = tiny;
    PutAt<uint32_t>(b, 16, 0);
    Expect(b, "image size 0x1 out of range");
    b = tiny;
    PutAt<uint32_t>(b, 20, 65537);
    Expect(b, "out of range");
    b = tiny;
    PutAt<uint32_t>(b, 16, 65536);
    PutAt<uint32_t>(b, 20, 65536);  // 2^32 pixels > 2^31
    Expect(b, "out of range");
    b = tiny;
    PutAt<uint32_t>(b, 32, 32);
    Expect(b, "record size 32; version 1 records are 28 bytes");
    b = tiny;
    PutAt<uint32_t>(b, 36, 2);
    Expect(b, "reserved flags 0x2 must be zero");
    b = tiny;
    PutAt<uint32_t>(b, 36, 0x80000001u);
    Expect(b, "reserved flags 0x80000000 must be zero");
    // Bit 0 promises a tally section the file does not have.
    b = tiny;
    PutAt<uint32_t>(b, 36, 1);
    Expect(b, "record count 3 needs a file of at least 268 bytes (with the tally section's count), file has 260");
}

TEST_F(FormatsSamplesReject, NonFiniteInEveryRecordField) {
    const float bad[3] = {std::numeric_limits<float>::quiet_NaN(), std::numeric_limits<float>::infinity(),
                          -std::numeric_limits<float>::infinity()};
    for (int rec = 0; rec < 3; ++rec)
        for (int k = 0; k < 6; ++k)
            for (float v : bad) {
                std::vector<uint8_t> b = tiny;
                PutAt<float>(b, kRecord0 + 28 * rec + kFieldOffset[k], v);
                Expect(b, "record " + std::to_string(rec) + ": field " + kFieldName[k] + " is not finite");
            }
}

TEST_F(FormatsSamplesReject, PixelOutsideTheImage) {
    std::vector<uint8_t> b = tiny;
    PutAt<uint32_t>(b, kRecord0 + 28 * 2, 2);
    Expect(b, "record 2: pixel index 2 outside the 2x1 image");
    PutAt<uint32_t>(b, kRecord0 + 28 * 2, 0xffffffffu);
    Expect(b, "pixel index 4294967295 outside");
}

TEST_F(FormatsSamplesReject, ReceiverBehindTheLight) {
    for (float d1 : {0.0f, -0.0f, -1.0f}) {
        std::vector<uint8_t> b = tiny;
        PutAt<float>(b, kRecord0 + 12, d1);
        PutAt<float>(b, kRecord0 + 24, -1.0f);
        Expect(b, "record 0: receiver depth d1");
    }
}

TEST_F(FormatsSamplesReject, LightPointOutsideTheLight) {
    std::vector<uint8_t> b = tiny;
    PutAt<float>(b, kRecord0 + 16, 0.6f);  // y1 beyond radius 0.5
    Expect(b, "record 0: light point (0.6, -0.25) lies outside the light");
    b = tiny;
    PutAt<float>(b, kRecord0 + 16, 0.4f);  // |(0.4, -0.4)| = 0.566 > 0.5
    PutAt<float>(b, kRecord0 + 20, -0.4f);
    Expect(b, "lies outside the light");
}

TEST_F(FormatsSamplesReject, OccluderDepthOutOfRange) {
    for (float d2 : {4.5f, -0.5f, -2.0f}) {  // d2 > d1 = 4; negative but not -1
        std::vector<uint8_t> b = tiny;
        PutAt<float>(b, kRecord0 + 28 + 24, d2);
        Expect(b, "record 1: occluder depth d2");
    }
}

TEST_F(FormatsSamplesReject, BadLightBlock) {
    auto with = [&](size_t offset, double v) {
        std::vector<uint8_t> b = tiny;
        PutAt<double>(b, kLight + offset, v);
        return b;
    };
    // Zero and negative size (a disc needs both half extents equal).
    {
        std::vector<uint8_t> b = with(104, 0);
        PutAt<double>(b, kLight + 112, 0);
        Expect(b, "light size 0 must be positive and finite");
        b = with(104, -0.5);
        PutAt<double>(b, kLight + 112, -0.5);
        Expect(b, "light size -0.5 must be positive");
    }
    Expect(with(104, 0.75), "disc light needs equal half extents");
    Expect(with(104, std::numeric_limits<double>::infinity()), "positive and finite");
    // Non-orthonormal frames.
    Expect(with(32, 2.0), "light axes are not unit length");
    {
        std::vector<uint8_t> b = with(32, 0.6);  // e1 = (0.6, 0.8, 0): unit, not orthogonal to e2
        PutAt<double>(b, kLight + 40, 0.8);
        Expect(b, "not orthogonal");
    }
    Expect(with(64, 1.0), "left-handed");  // e2 = (0, +1, 0)
    Expect(with(8, std::numeric_limits<double>::quiet_NaN()), "non-finite");
    // Profile parameters.
    Expect(with(120, 0), "gaussian light sigma 0 must be positive");
    Expect(with(128, -1), "light radiance -1 must be finite and non-negative");
    {
        std::vector<uint8_t> b = tiny;
        PutAt<uint32_t>(b, kLight + 4, 0);  // uniform, but sigma is 0.25
        Expect(b, "uniform light must store sigma = 0");
        PutAt<uint32_t>(b, kLight + 4, 2);
        Expect(b, "unknown light profile code 2");
        PutAt<uint32_t>(b, kLight, 5);
        Expect(b, "unknown light shape code 5");
    }
}

TEST_F(FormatsSamplesReject, MessagesNameFileAndOffset) {
    std::vector<uint8_t> b = tiny;
    PutAt<float>(b, kRecord0 + 28 + 24, 9.0f);
    try {
        ReadSampleBytes(dir, b);
        ADD_FAILURE() << "no error";
    } catch (const slf::Error &e) {
        EXPECT_EQ(std::string(e.what()).rfind(dir / "input.slfs: offset 0xcc: record 1:", 0), 0u) << e.what();
    }
}

// ---------------------------------------------------------------------------
// Ray database round trips.

slf::RayDbContent HandMadeDb() {
    slf::RayDbContent db;
    slf::RayDbHeader &h = db.header;
    h.width = 3;
    h.height = 2;
    h.light = RectUniformLight();
    h.d2min = 0.5;
    h.d2max = 3;
    db.records = {
        {-0.5f, -1.0f, 0.1f, 0.0f, -1.0f, 2.0f},
        {-0.25f, -0.5f, 0.2f, 0.1f, 0.5f, 1.0f},
        {0.5f, 1.5f, -0.7f, 0.1f, 3.0f, 3.0f},
        {0.75f, 0.25f, 0.0f, -0.125f, -1.0f, 9.0f},
        {0.1f, 0.1f, 0.3f, 0.05f, 1.25f, 4.0f},
    };
    h.count = db.records.size();
    h.indexedCount = h.count;  // every record indexed
    // Pixels 0..5: pixel 1 cast records 4 and 0, pixel 4 records 1, 2, 3.
    db.pixelStart = {0, 0, 2, 2, 2, 5, 5};
    db.ownIndex = {4, 0, 1, 2, 3};
    return db;
}

void ExpectSameDb(const slf::RayDatabase &got, const slf::RayDbContent &want) {
    const slf::RayDbHeader &g = got.Header(), &w = want.header;
    EXPECT_EQ(g.width, w.width);
    EXPECT_EQ(g.height, w.height);
    EXPECT_EQ(g.count, w.count);
    EXPECT_EQ(g.indexedCount, w.indexedCount);
    ExpectSameLight(g.light, w.light);
    EXPECT_EQ(g.d2min, w.d2min);
    EXPECT_EQ(g.d2max, w.d2max);
    if (w.count) {
        EXPECT_EQ(std::memcmp(got.Records(), want.records.data(), w.count * sizeof(slf::RayRecord)), 0);
    }
    for (uint32_t p = 0; p + 1 < want.pixelStart.size(); ++p) {
        std::vector<uint32_t> own(got.OwnBegin(p), got.OwnEnd(p));
        std::vector<uint32_t> expect(want.ownIndex.begin() + long(want.pixelStart[p]),
                                     want.ownIndex.begin() + long(want.pixelStart[p + 1]));
        EXPECT_EQ(own, expect) << "pixel " << p;
    }
}

TEST(FormatsRayDb, RoundTripInMemoryAndThroughAFile) {
    slf::RayDbContent db = HandMadeDb();
    std::vector<uint8_t> bytes = slf::EncodeRayDatabase(db);
    // 232 -> records 256 (5 x 24 = 120) -> pixels 384 (7 x 8) -> own 448
    // (5 x 4) -> 468.
    EXPECT_EQ(bytes.size(), 468u);
    EXPECT_EQ(GetAt<uint64_t>(bytes, 192), 5u);  // indexedCount
    EXPECT_EQ(GetAt<uint64_t>(bytes, 200), 256u);
    EXPECT_EQ(GetAt<uint64_t>(bytes, 208), 384u);
    EXPECT_EQ(GetAt<uint64_t>(bytes, 216), 448u);
    EXPECT_EQ(GetAt<uint64_t>(bytes, 224), 468u);
    auto got = slf::RayDatabase::FromBytes(bytes, "hand-made");
    ExpectSameDb(*got, db);
    EXPECT_EQ(got->FileSize(), 468u);

    TempDir dir;
    EXPECT_EQ(slf::WriteRayDatabase(dir / "h.raydb", db), 468u);  // written section by section
    EXPECT_EQ(ReadBytes(dir / "h.raydb"), bytes);
    auto loaded = slf::RayDatabase::Load(dir / "h.raydb");
    ExpectSameDb(*loaded, db);
}

// Many random records and pixels, some pixels without rays: the encoding
// keeps every byte of every section, whatever the order.
TEST(FormatsRayDb, RoundTripManyRecords) {
    slf::RayDbContent db;
    slf::RayDbHeader &h = db.header;
    h.width = 7;
    h.height = 5;
    h.light = RectUniformLight();  // y1 in [-0.75, 0.75], y2 in [-0.125, 0.125]
    uint64_t state = 777;
    auto rnd = [&] {  // [0, 1)
        state = state * 6364136223846793005ull + 1442695040888963407ull;
        return double(state >> 11) / double(uint64_t(1) << 53);
    };
    for (int i = 0; i < 600; ++i) {
        slf::RayRecord r;
        r.v1 = float(rnd() * 2.4 - 1.2);
        r.v2 = float(rnd() * 4.8 - 2.4);
        r.y1 = float((rnd() * 2 - 1) * 0.75);
        r.y2 = float((rnd() * 2 - 1) * 0.125);
        r.d1 = float(0.1 + rnd() * 10);
        r.d2 = i % 3 == 0 ? slf::kUnoccluded : float(rnd()) * r.d1;
        db.records.push_back(r);
    }
    h.count = db.records.size();
    h.indexedCount = 451;
    for (const slf::RayRecord &r : db.records)
        if (r.d2 >= 0) {
            h.d2min = h.d2min < 0 ? r.d2 : std::min<double>(h.d2min, r.d2);
            h.d2max = std::max<double>(h.d2max, r.d2);
        }
    const uint32_t pixels = h.width * h.height;
    std::vector<std::vector<uint32_t>> byPixel(pixels);
    for (uint32_t i = 0; i < h.count; ++i) byPixel[uint32_t(rnd() * (pixels - 3))].push_back(i);  // 3 without rays
    db.pixelStart.assign(1, 0);
    for (const auto &own : byPixel) {
        db.ownIndex.insert(db.ownIndex.end(), own.begin(), own.end());
        db.pixelStart.push_back(db.ownIndex.size());
    }

    std::vector<uint8_t> bytes = slf::EncodeRayDatabase(db);
    // records 256 + 600 x 24 = 14656 -> pixels 14656 (36 x 8 = 288) -> own
    // 14976 (600 x 4) -> 17376.
    EXPECT_EQ(GetAt<uint64_t>(bytes, 200), 256u);
    EXPECT_EQ(GetAt<uint64_t>(bytes, 208), 14656u);
    EXPECT_EQ(GetAt<uint64_t>(bytes, 216), 14976u);
    EXPECT_EQ(GetAt<uint64_t>(bytes, 224), 17376u);
    EXPECT_EQ(bytes.size(), 17376u);
    TempDir dir;
    slf::WriteRayDatabase(dir / "m.raydb", db);
    EXPECT_EQ(ReadBytes(dir / "m.raydb"), bytes);
    auto got = slf::RayDatabase::Load(dir / "m.raydb");
    ExpectSameDb(*got, db);
    for (uint32_t p = pixels - 3; p < pixels; ++p) EXPECT_EQ(got->OwnBegin(p), got->OwnEnd(p)) << "pixel " << p;
}

TEST(FormatsRayDb, RoundTripEmptyAndUnoccluded) {
    slf::RayDbContent db;
    db.header.width = 4;
    db.header.height = 4;
    db.header.light = TinyLight();
    db.header.count = 0;
    db.header.indexedCount = 0;
    db.pixelStart.assign(17, 0);
    std::vector<uint8_t> bytes = slf::EncodeRayDatabase(db);
    // No records: the pixel table at 256, and the (empty) own index still
    // at align64(256 + 17 x 8), where the file ends.
    EXPECT_EQ(GetAt<uint64_t>(bytes, 208), 256u);
    EXPECT_EQ(GetAt<uint64_t>(bytes, 216), 448u);
    EXPECT_EQ(bytes.size(), 448u);
    auto got = slf::RayDatabase::FromBytes(bytes, "empty");
    ExpectSameDb(*got, db);
    EXPECT_EQ(got->Header().d2min, -1);
    EXPECT_EQ(got->Header().d2max, -1);

    // Only unoccluded rays: bounds stay -1.
    db.records = {{0.5f, 0.5f, 0, 0, -1, 1}};
    db.header.count = db.header.indexedCount = 1;
    db.pixelStart.assign(17, 1);
    db.pixelStart[0] = 0;
    db.ownIndex = {0};
    ExpectSameDb(*slf::RayDatabase::FromBytes(slf::EncodeRayDatabase(db), "unoccluded"), db);
}

// Own-only records (formats/RAYDB.md section 3): 10 rays from a 2x2 image,
// each pixel's first K = 2 indexed, the rest kept only for the pixel's own
// estimate. In sample-file order (as the sampler writes them: a pixel's
// share of the stratified set, then its extra near-field rays):
//   s0 s1 | s2 s3 s4   pixel 0: 2 indexed, 3 own-only
//   s5 s6              pixel 1: 2 indexed
//                      pixel 2: no rays
//   s7 s8 | s9         pixel 3: 2 indexed, 1 own-only
// The 6 indexed rays come first in file order, the 4 own-only ones follow
// in file order.
TEST(FormatsRayDb, RoundTripWithOwnOnlyRecords) {
    slf::RayDbContent db;
    slf::RayDbHeader &h = db.header;
    h.width = 2;
    h.height = 2;
    h.light = RectUniformLight();
    struct Sample {
        uint32_t pixel;
        slf::RayRecord r;
        uint32_t position;  // index in the record array
    };
    const Sample samples[10] = {
        {0, {-0.5f, 0.0f, 0.1f, 0.0f, -1.0f, 2.0f}, 0},
        {0, {0.5f, 0.1f, -0.2f, 0.05f, 1.0f, 2.0f}, 1},
        {0, {-0.6f, 0.2f, 0.3f, -0.05f, 0.5f, 2.0f}, 6},
        {0, {0.6f, -0.2f, -0.4f, 0.1f, -1.0f, 2.0f}, 7},
        {0, {0.1f, 0.3f, 0.5f, -0.1f, 1.5f, 2.0f}, 8},
        {1, {-0.25f, 0.0f, 0.0f, 0.0f, 2.5f, 3.0f}, 2},
        {1, {0.25f, -0.5f, 0.7f, 0.12f, -1.0f, 3.0f}, 3},
        {3, {0.75f, 0.5f, -0.7f, -0.12f, 0.75f, 1.0f}, 4},
        {3, {-0.75f, -0.5f, 0.2f, 0.0f, -1.0f, 1.0f}, 5},
        {3, {0.9f, 0.9f, 0.0f, 0.1f, 0.25f, 1.0f}, 9},
    };
    h.count = 10;
    h.indexedCount = 6;
    h.d2min = 0.25;
    h.d2max = 2.5;
    db.records.resize(10);
    for (const Sample &s : samples) db.records[s.position] = s.r;
    // Own index: every record, own-only ones included, grouped by pixel in
    // file order.
    db.pixelStart = {0, 5, 7, 7, 10};
    db.ownIndex.clear();
    for (uint32_t p = 0; p < 4; ++p)
        for (const Sample &s : samples)
            if (s.pixel == p) db.ownIndex.push_back(s.position);
    ASSERT_EQ(db.ownIndex, (std::vector<uint32_t>{0, 1, 6, 7, 8, 2, 3, 4, 5, 9}));

    std::vector<uint8_t> bytes = slf::EncodeRayDatabase(db);
    // 232 -> records 256 (10 x 24 = 240) -> pixels 512 (5 x 8) -> own 576
    // (10 x 4) -> 616.
    EXPECT_EQ(bytes.size(), 616u);
    EXPECT_EQ(GetAt<uint64_t>(bytes, 24), 10u);   // count
    EXPECT_EQ(GetAt<uint64_t>(bytes, 192), 6u);   // indexedCount
    EXPECT_EQ(GetAt<uint64_t>(bytes, 200), 256u);
    EXPECT_EQ(GetAt<uint64_t>(bytes, 208), 512u);
    EXPECT_EQ(GetAt<uint64_t>(bytes, 216), 576u);
    EXPECT_EQ(GetAt<uint64_t>(bytes, 224), 616u);
    EXPECT_EQ(GetAt<uint64_t>(bytes, 512 + 32), 10u);  // the pixel table ends at the count
    TempDir dir;
    slf::WriteRayDatabase(dir / "o.raydb", db);
    EXPECT_EQ(ReadBytes(dir / "o.raydb"), bytes);
    for (const auto &got : {slf::RayDatabase::FromBytes(bytes, "own-only"), slf::RayDatabase::Load(dir / "o.raydb")}) {
        ExpectSameDb(*got, db);
        const slf::RayDbHeader &g = got->Header();
        EXPECT_EQ(g.indexedCount, 6u);
        // Indexed rays in file order (s0 s1 s5 s6 s7 s8), then own-only
        // ones (s2 s3 s4 s9).
        const int fileOrder[10] = {0, 1, 5, 6, 7, 8, 2, 3, 4, 9};
        for (int k = 0; k < 10; ++k)
            EXPECT_EQ(std::memcmp(&got->Records()[k], &samples[fileOrder[k]].r, sizeof(slf::RayRecord)), 0)
                << "record " << k;
        // The own index covers every record, own-only ones included; each
        // pixel lists its indexed rays first, then its own-only ones.
        std::set<uint32_t> covered;
        const uint32_t indexedPerPixel[4] = {2, 2, 0, 2}, ownOnlyPerPixel[4] = {3, 0, 0, 1};
        for (uint32_t p = 0; p < 4; ++p) {
            uint32_t indexed = 0, own = 0;
            for (const uint32_t *it = got->OwnBegin(p); it != got->OwnEnd(p); ++it) {
                covered.insert(*it);
                if (*it < g.indexedCount) {
                    EXPECT_EQ(own, 0u) << "pixel " << p << ": an indexed ray after an own-only one";
                    ++indexed;
                } else {
                    ++own;
                }
            }
            EXPECT_EQ(indexed, indexedPerPixel[p]) << "pixel " << p;
            EXPECT_EQ(own, ownOnlyPerPixel[p]) << "pixel " << p;
        }
        EXPECT_EQ(covered.size(), 10u);
        EXPECT_EQ(*covered.rbegin(), 9u);
    }

    // Nothing indexed: every record own-only.
    db.header.indexedCount = 0;
    auto none = slf::RayDatabase::FromBytes(slf::EncodeRayDatabase(db), "none indexed");
    ExpectSameDb(*none, db);
    EXPECT_EQ(none->OwnEnd(3) - none->OwnBegin(0), 10);
}

TEST(FormatsRayDb, EncoderRefusesInconsistentContent) {
    slf::RayDbContent db = HandMadeDb();
    db.ownIndex.pop_back();
    EXPECT_SLF_ERROR(slf::EncodeRayDatabase(db), "do not match the header counts");
    db = HandMadeDb();
    db.pixelStart.push_back(5);
    EXPECT_SLF_ERROR(slf::EncodeRayDatabase(db), "do not match the header counts");
    db = HandMadeDb();
    db.records.pop_back();
    EXPECT_SLF_ERROR(slf::EncodeRayDatabase(db), "do not match the header counts");
    db = HandMadeDb();
    db.header.indexedCount = 6;  // more than the 5 records
    EXPECT_SLF_ERROR(slf::EncodeRayDatabase(db), "do not match the header counts");
    db = HandMadeDb();
    db.header.indexedCount = 2;  // consistent: records 2..4 become own-only
    EXPECT_NO_THROW(slf::RayDatabase::FromBytes(slf::EncodeRayDatabase(db), "hand-made"));
}

// ---------------------------------------------------------------------------
// Ray database rejections (on tiny.raydb: records at 256, pixels at 384,
// own index at 448, 460 bytes).

class FormatsRayDbReject : public ::testing::Test {
  protected:
    void SetUp() override { tiny = ReadBytes(TinyRayDb()); }
    static void Expect(const std::vector<uint8_t> &bytes, const std::string &phrase) {
        EXPECT_SLF_ERROR(slf::RayDatabase::FromBytes(bytes, "db"), phrase);
    }
    std::vector<uint8_t> tiny;
    static constexpr size_t kRecords = 256, kPixels = 384, kOwn = 448;
};

TEST_F(FormatsRayDbReject, TinyIsAccepted) { EXPECT_NO_THROW(slf::RayDatabase::FromBytes(tiny, "db")); }

TEST_F(FormatsRayDbReject, EmptyMagicVersionHeaderSize) {
    Expect({}, "db: empty file (expected a ray database)");
    Expect(ReadBytes(TinySamples()), "not a ray database (wrong magic number");
    std::vector<uint8_t> b = tiny;
    PutAt<uint16_t>(b, 8, 3);
    Expect(b, "db: offset 0x8: format version 3.0; this build reads 2.x");
    b = tiny;
    PutAt<uint16_t>(b, 8, 0);
    Expect(b, "offset 0x8: format version 0.0; this build reads 2.x");
    b = tiny;
    PutAt<uint16_t>(b, 8, 1);  // a 1.x file: the rebuild message, whatever follows
    Expect(b, "db: offset 0x8: ray database format 1.0 (with the grid index that 2.0 dropped); rebuild it with "
              "builddb from its sample file");
    b = tiny;
    PutAt<uint16_t>(b, 10, 9);  // any minor is accepted
    EXPECT_NO_THROW(slf::RayDatabase::FromBytes(b, "db"));
    b = tiny;
    PutAt<uint32_t>(b, 12, 176);
    Expect(b, "offset 0xc: header size 176; version 2.0 has 232");
    b = tiny;
    PutAt<uint32_t>(b, 12, 288);  // 1.0's header size
    Expect(b, "offset 0xc: header size 288; version 2.0 has 232");
    Expect(std::vector<uint8_t>(tiny.begin(), tiny.begin() + 10), "file ends early");
    Expect(std::vector<uint8_t>(tiny.begin(), tiny.begin() + 200), "offset 0xc8: truncated header (200 of 232 bytes)");
    Expect(std::vector<uint8_t>(tiny.begin(), tiny.begin() + 231), "offset 0xe7: truncated header (231 of 232 bytes)");
}

TEST_F(FormatsRayDbReject, EveryTruncationThrows) {
    for (size_t n = 0; n < tiny.size(); ++n)
        EXPECT_THROW(slf::RayDatabase::FromBytes(std::vector<uint8_t>(tiny.begin(), tiny.begin() + n), "db"),
                     slf::Error)
            << "truncated to " << n << " bytes";
    Expect(std::vector<uint8_t>(tiny.begin(), tiny.begin() + 459),
           "db: offset 0x1cb: file is 459 bytes; header counts (3 samples) need 460 (truncated)");
    Expect(std::vector<uint8_t>(tiny.begin(), tiny.begin() + 232),
           "offset 0xe8: file is 232 bytes; header counts (3 samples) need 460 (truncated)");
}

TEST_F(FormatsRayDbReject, TrailingGarbage) {
    std::vector<uint8_t> b = tiny;
    b.push_back(0);
    Expect(b, "offset 0x1cc: file is 461 bytes; header counts (3 samples) need 460");
}

TEST_F(FormatsRayDbReject, HeaderFields) {
    std::vector<uint8_t> b = tiny;
    PutAt<uint32_t>(b, 20, 0);
    Expect(b, "offset 0x10: image size 2x0 out of range");
    b = tiny;
    PutAt<uint64_t>(b, 24, uint64_t(1) << 32);
    Expect(b, "offset 0x18: sample count 4294967296 exceeds the format limit 2^32 - 1");
    b = tiny;
    PutAt<uint64_t>(b, 24, 4);  // records and pixels still where they were, the own index not
    Expect(b, "offset 0xe0: file size 460, but the counts give 464");
    b = tiny;
    PutAt<uint32_t>(b, 32, 28);
    Expect(b, "offset 0x20: record size 28; version 2 records are 24 bytes");
    b = tiny;
    PutAt<uint32_t>(b, 36, 2);
    Expect(b, "offset 0x24: reserved flags 0x2 must be zero");
    b = tiny;
    PutAt<uint32_t>(b, 36, 0x80000000u);
    Expect(b, "reserved flags 0x80000000 must be zero");
    b = tiny;
    PutAt<double>(b, kLight + 104, -1);
    Expect(b, "light size -1");
}

// A count near the limit describes a file of about 100 GB: the reader
// refuses it from the header alone, before touching (or allocating) more.
TEST_F(FormatsRayDbReject, HugeCountsAreRefusedFromTheHeader) {
    const uint64_t n = (uint64_t(1) << 32) - 1;
    std::vector<uint8_t> b = tiny;
    PutAt<uint64_t>(b, 24, n);
    const uint64_t pixels = (256 + 24 * n + 63) / 64 * 64, own = (pixels + 24 + 63) / 64 * 64, size = own + 4 * n;
    Expect(b, "offset 0xd0: pixel table offset 384, but the counts give " + std::to_string(pixels));
    // With offsets that agree, it is the file's size that is wrong.
    PutAt<uint64_t>(b, 208, pixels);
    PutAt<uint64_t>(b, 216, own);
    PutAt<uint64_t>(b, 224, size);
    Expect(b, "offset 0x1cc: file is 460 bytes; header counts (4294967295 samples) need " + std::to_string(size) +
                  " (truncated)");
    // The largest image, likewise.
    b = tiny;
    PutAt<uint32_t>(b, 16, 8192);
    PutAt<uint32_t>(b, 20, 8192);
    Expect(b, "offset 0xd8: own-index offset 448, but the counts give " +
                  std::to_string((384 + 8 * ((uint64_t(1) << 26) + 1) + 63) / 64 * 64));
}

TEST_F(FormatsRayDbReject, DepthBounds) {
    auto with = [&](double lo, double hi) {
        std::vector<uint8_t> b = tiny;
        PutAt<double>(b, 176, lo);
        PutAt<double>(b, 184, hi);
        return b;
    };
    Expect(with(-0.5, 2.5), "offset 0xb0: depth bounds [-0.5, 2.5] invalid");
    Expect(with(2.5, 1.5), "depth bounds [2.5, 1.5] invalid");
    Expect(with(-1, 2.5), "depth bounds");
    Expect(with(1.5, std::numeric_limits<double>::infinity()), "depth bounds");
    Expect(with(1.5, std::nan("")), "depth bounds");
    // Valid bounds that a record lies outside (records 1 and 2 are samples
    // 2 and 1: d2 = 1.5 and 2.5).
    Expect(with(1.5, 2.0), "offset 0x130: record 2: d2 = 2.5 lies outside the header's depth bounds [1.5, 2]");
    Expect(with(2.0, 2.5), "offset 0x118: record 1: d2 = 1.5 lies outside the header's depth bounds [2, 2.5]");
    Expect(with(-1, -1), "lies outside the header's depth bounds [-1, -1]");
}

TEST_F(FormatsRayDbReject, IndexedCountExceedsTheSampleCount) {
    auto with = [&](uint64_t indexed) {
        std::vector<uint8_t> b = tiny;
        PutAt<uint64_t>(b, 192, indexed);
        return b;
    };
    Expect(with(4), "db: offset 0xc0: indexed count 4 exceeds the sample count 3");
    Expect(with(~uint64_t(0)), "offset 0xc0: indexed count 18446744073709551615 exceeds the sample count 3");
    // Checked before the section offsets and the file size.
    std::vector<uint8_t> b = with(4);
    PutAt<uint64_t>(b, 200, 320);
    b.push_back(0);
    Expect(b, "offset 0xc0: indexed count 4 exceeds the sample count 3");
    // Anything from 0 (every record own-only) to the count is valid.
    for (uint64_t i = 0; i <= 3; ++i) {
        auto db = slf::RayDatabase::FromBytes(with(i), "db");
        EXPECT_EQ(db->Header().indexedCount, i);
    }
}

TEST_F(FormatsRayDbReject, SectionOffsets) {
    const char *what[4] = {"records offset", "pixel table offset", "own-index offset", "file size"};
    const char *at[4] = {"offset 0xc8: ", "offset 0xd0: ", "offset 0xd8: ", "offset 0xe0: "};
    for (int i = 0; i < 4; ++i) {
        std::vector<uint8_t> b = tiny;
        const uint64_t good = GetAt<uint64_t>(b, 200 + 8 * i);
        PutAt<uint64_t>(b, 200 + 8 * i, good + 64);
        Expect(b, std::string(at[i]) + what[i] + " " + std::to_string(good + 64) + ", but the counts give " +
                      std::to_string(good));
        PutAt<uint64_t>(b, 200 + 8 * i, 0);
        Expect(b, std::string(at[i]) + what[i] + " 0, but the counts give " + std::to_string(good));
    }
}

// Every byte is specified: the padding before each section must be zero.
TEST_F(FormatsRayDbReject, NonzeroPadding) {
    const struct {
        size_t begin, end;
        const char *before;
    } gaps[3] = {{232, 256, "the records"}, {328, 384, "the pixel table"}, {408, 448, "the own index"}};
    for (const auto &g : gaps)
        for (size_t i : {g.begin, g.end - 1}) {
            std::vector<uint8_t> b = tiny;
            b[i] = 0x5a;
            char hex[16];
            snprintf(hex, sizeof hex, "0x%zx", i);
            Expect(b, std::string("db: offset ") + hex + ": padding before " + g.before + " must be zero (found 0x5a)");
        }
    // The first nonzero byte is named.
    std::vector<uint8_t> b = tiny;
    b[240] = 1;
    b[400 + 8] = 2;
    Expect(b, "offset 0xf0: padding before the records must be zero (found 0x01)");
}

TEST_F(FormatsRayDbReject, CorruptPixelTable) {
    std::vector<uint8_t> b = tiny;
    PutAt<uint64_t>(b, kPixels + 8, 4);
    Expect(b, "offset 0x188: pixel table entry 1 (4) is out of order or exceeds 3");
    b = tiny;
    PutAt<uint64_t>(b, kPixels + 16, 1);
    Expect(b, "offset 0x190: pixel table entry 2 (1) is out of order");
    b = tiny;
    PutAt<uint64_t>(b, kPixels, 1);
    Expect(b, "offset 0x180: pixel table must start at 0");
    b = tiny;
    PutAt<uint64_t>(b, kPixels + 16, 2);
    Expect(b, "offset 0x190: pixel table must end at the sample count");
    b = tiny;
    PutAt<uint64_t>(b, kPixels + 8, ~uint64_t(0));
    Expect(b, "pixel table entry 1 (18446744073709551615) is out of order or exceeds 3");
    b = tiny;
    PutAt<uint64_t>(b, kPixels + 8, 0);  // pixel 0 without rays: consistent
    EXPECT_NO_THROW(slf::RayDatabase::FromBytes(b, "db"));
}

TEST_F(FormatsRayDbReject, OwnIndexOutOfRange) {
    for (uint32_t v : {3u, 0xffffffffu}) {
        std::vector<uint8_t> b = tiny;
        PutAt<uint32_t>(b, kOwn + 4 * 2, v);
        Expect(b, "offset 0x1c8: own-index entry 2 (" + std::to_string(v) + ") exceeds the sample count");
    }
}

// Check 26: every record one pixel's own (reconstruct weighs each record by
// its pixel's rays, in parallel over the pixels).
TEST_F(FormatsRayDbReject, OwnIndexRepeatsARecord) {
    std::vector<uint8_t> b = tiny;
    uint32_t first = 0;
    std::memcpy(&first, b.data() + kOwn, 4);
    PutAt<uint32_t>(b, kOwn + 4 * 2, first);
    Expect(b, "offset 0x1c8: own-index entry 2 (" + std::to_string(first) +
                  ") repeats an earlier entry: the own index must list every record once");
}

TEST_F(FormatsRayDbReject, BadRecords) {
    for (int rec = 0; rec < 3; ++rec)
        for (int k = 0; k < 6; ++k) {
            std::vector<uint8_t> b = tiny;
            PutAt<float>(b, kRecords + 24 * rec + 4 * k, std::numeric_limits<float>::quiet_NaN());
            Expect(b, "record " + std::to_string(rec) + " has a non-finite field");
            PutAt<float>(b, kRecords + 24 * rec + 4 * k, std::numeric_limits<float>::infinity());
            Expect(b, "record " + std::to_string(rec) + " has a non-finite field");
        }
    std::vector<uint8_t> b = tiny;
    PutAt<float>(b, kRecords + 20, 0.0f);  // record 0: d1 = 0
    Expect(b, "offset 0x100: record 0: receiver depth d1 = 0 must be > 0");
    b = tiny;
    PutAt<float>(b, kRecords + 24 + 16, 4.5f);  // record 1: d2 > d1 = 4
    Expect(b, "record 1: d2 = 4.5 must be -1 or within [0, d1]");
    b = tiny;
    PutAt<float>(b, kRecords + 16, -0.5f);  // record 0: negative, not -1
    Expect(b, "record 0: d2 = -0.5 must be -1 or within [0, d1]");
    // The own-only record is checked like the others.
    b = tiny;
    PutAt<float>(b, kRecords + 48 + 20, -4.0f);
    Expect(b, "record 2: receiver depth d1 = -4 must be > 0");
}

TEST_F(FormatsRayDbReject, MessagesNameTheFile) {
    TempDir dir;
    std::vector<uint8_t> b = tiny;
    PutAt<uint32_t>(b, 36, 4);
    WriteBytes(dir / "bad.raydb", b);
    EXPECT_SLF_ERROR(slf::RayDatabase::Load(dir / "bad.raydb"),
                     dir / "bad.raydb" + ": offset 0x24: reserved flags 0x4 must be zero");
    EXPECT_SLF_ERROR(slf::RayDatabase::Load(dir / "missing.raydb"), "missing.raydb");
}

// ---------------------------------------------------------------------------
// Own-ray tallies (SAMPLES.md 2.6, RAYDB.md 3): the optional section after
// the records (sample file) or the own index (ray database).

const std::vector<slf::OwnTally> kTinyTallies = {
    {0, 64, 40, 50.5f, 31.25f},
    {1, 181, 181, 120.0f, 120.0f},
};

void ExpectSameTallies(const std::vector<slf::OwnTally> &got, const std::vector<slf::OwnTally> &want) {
    ASSERT_EQ(got.size(), want.size());
    EXPECT_EQ(std::memcmp(got.data(), want.data(), want.size() * sizeof(slf::OwnTally)), 0);
}

TEST(FormatsTallies, SampleFileRoundTripThroughAFileAndAPipe) {
    TempDir dir;
    const slf::SampleFileHeader h = TinyHeader(2, 1);
    const std::vector<slf::SampleRecord> rs(kTinyRecords, kTinyRecords + 3);
    slf::WriteSampleFile(dir / "t.slfs", h, rs, kTinyTallies);
    const std::vector<uint8_t> b = ReadBytes(dir / "t.slfs");
    // 176 + 3 x 28 = 260, the count (8), 2 x 20.
    ASSERT_EQ(b.size(), 308u);
    EXPECT_EQ(GetAt<uint16_t>(b, 10), 1u);  // minor 1: the file has a tally section
    EXPECT_EQ(GetAt<uint32_t>(b, 36), slf::kSampleFlagTallies);
    EXPECT_EQ(GetAt<uint64_t>(b, 260), 2u);
    EXPECT_EQ(GetAt<uint32_t>(b, 268), 0u);    // pixel
    EXPECT_EQ(GetAt<uint32_t>(b, 272), 64u);   // rays
    EXPECT_EQ(GetAt<uint32_t>(b, 276), 40u);   // visible rays
    EXPECT_EQ(GetAt<float>(b, 280), 50.5f);    // weight
    EXPECT_EQ(GetAt<float>(b, 284), 31.25f);   // visible weight
    slf::SampleFile sf = slf::ReadSampleFile(dir / "t.slfs");
    EXPECT_EQ(sf.header.flags, slf::kSampleFlagTallies);
    ASSERT_EQ(sf.records.size(), 3u);
    ExpectSameTallies(sf.tallies, kTinyTallies);
    slf::SampleFile piped = ReadSampleViaPipe(dir, b);
    ExpectSameTallies(piped.tallies, kTinyTallies);
    // Without tallies the writer's bytes are a 1.0 file's (the committed one).
    slf::WriteSampleFile(dir / "n.slfs", h, rs, {});
    EXPECT_EQ(ReadBytes(dir / "n.slfs"), ReadBytes(TinySamples()));
}

// sample writes its records by image row: the pieces (empty ones, and more
// records than a chunk of the writer) give the bytes of one vector.
TEST(FormatsTallies, RecordsInPiecesWriteTheBytesOfOneVector) {
    TempDir dir;
    const slf::SampleFileHeader h = TinyHeader(100, 100);
    std::vector<slf::SampleRecord> all;
    // A piece ends at 4096 records, the writer's chunk; 1 and 3 stay empty.
    std::vector<std::vector<slf::SampleRecord>> pieces(5);
    for (uint32_t i = 0; i < 9000; ++i) {
        slf::SampleRecord r = kTinyRecords[i % 3];
        r.pixel = i;
        r.y1 *= 1 - float(i % 1000) * 1e-4f;  // inside the light, different bytes
        all.push_back(r);
        pieces[i < 10 ? 0 : i < 4096 ? 2 : 4].push_back(r);
    }
    const std::vector<slf::OwnTally> tallies = {{7, 64, 40, 50.5f, 31.25f}};
    slf::WriteSampleFile(dir / "one.slfs", h, all, tallies);
    {
        slf::OutputFile out(dir / "pieces.slfs");
        slf::WriteSampleFile(out, h, pieces, tallies);
        out.Commit();
    }
    const std::vector<uint8_t> one = ReadBytes(dir / "one.slfs");
    EXPECT_EQ(one.size(), 176u + 9000u * 28u + 8u + 20u);
    EXPECT_EQ(ReadBytes(dir / "pieces.slfs"), one);
    // And the records read back are the ones written, in order.
    const slf::SampleFile back = slf::ReadSampleFile(dir / "pieces.slfs");
    ASSERT_EQ(back.records.size(), all.size());
    for (size_t i = 0; i < all.size(); ++i) {
        ASSERT_EQ(back.records[i].pixel, all[i].pixel) << i;
        ASSERT_EQ(back.records[i].y1, all[i].y1) << i;
        ASSERT_EQ(back.records[i].d2, all[i].d2) << i;
    }
    // No pieces, or only empty ones: a file of no records.
    for (const auto &none : {std::vector<std::vector<slf::SampleRecord>>{},
                             std::vector<std::vector<slf::SampleRecord>>(3)}) {
        slf::OutputFile out(dir / "none.slfs");
        slf::WriteSampleFile(out, h, none, tallies);
        out.Commit();
        EXPECT_EQ(slf::ReadSampleFile(dir / "none.slfs").records.size(), 0u);
        EXPECT_EQ(ReadBytes(dir / "none.slfs").size(), 176u + 8u + 20u);
    }
}

TEST(FormatsTallies, WriterRefusesBadTallies) {
    TempDir dir;
    const slf::SampleFileHeader h = TinyHeader(2, 1);
    std::vector<slf::OwnTally> t = {kTinyTallies[1], kTinyTallies[0]};
    EXPECT_SLF_ERROR(slf::WriteSampleFile(dir / "bad.slfs", h, {}, t),
                     "refusing to write tally 1: pixel 0 follows the tally of pixel 1");
    EXPECT_FALSE(std::filesystem::exists(dir / "bad.slfs"));
}

class FormatsTalliesReject : public ::testing::Test {
  protected:
    void SetUp() override {
        slf::SampleFileHeader h;
        h.width = 2;
        h.height = 1;
        h.light = TinyLight();
        slf::WriteSampleFile(dir / "t.slfs", h, std::vector<slf::SampleRecord>(kTinyRecords, kTinyRecords + 3),
                             kTinyTallies);
        bytes = ReadBytes(dir / "t.slfs");
    }
    // The same error through a regular file and through a pipe.
    void Expect(const std::vector<uint8_t> &b, const std::string &phrase) {
        EXPECT_SLF_ERROR(ReadSampleBytes(dir, b), phrase);
        EXPECT_SLF_ERROR(ReadSampleViaPipe(dir, b), phrase);
    }
    TempDir dir;
    std::vector<uint8_t> bytes;
    static constexpr size_t kTally0 = 268, kTally1 = 288;
};

TEST_F(FormatsTalliesReject, BadFields) {
    std::vector<uint8_t> b = bytes;
    PutAt<uint32_t>(b, kTally1, 2);
    Expect(b, "offset 0x120: tally 1: pixel index 2 outside the 2x1 image");
    b = bytes;
    PutAt<uint32_t>(b, kTally1, 0);
    Expect(b, "tally 1: pixel 0 follows the tally of pixel 0");
    b = bytes;
    PutAt<uint32_t>(b, kTally0 + 4, 0);
    PutAt<uint32_t>(b, kTally0 + 8, 0);
    Expect(b, "tally 0: a tally of 0 rays");
    b = bytes;
    PutAt<uint32_t>(b, kTally0 + 4, (1u << 24) + 1);
    Expect(b, "tally 0: a tally of 16777217 rays; at most 16777216");
    b = bytes;
    PutAt<uint32_t>(b, kTally0 + 8, 65);
    Expect(b, "tally 0: 65 visible rays of 64");
    b = bytes;
    PutAt<float>(b, kTally0 + 12, std::numeric_limits<float>::quiet_NaN());
    Expect(b, "tally 0: weight nan must be within [0, rays = 64]");
    b = bytes;
    PutAt<float>(b, kTally0 + 12, 65.0f);
    Expect(b, "tally 0: weight 65 must be within [0, rays = 64]");
    b = bytes;
    PutAt<float>(b, kTally0 + 16, 51.0f);
    Expect(b, "tally 0: visible weight 51 must be within [0, weight = 50.5]");
    b = bytes;
    PutAt<float>(b, kTally0 + 16, -1.0f);
    Expect(b, "visible weight -1 must be within");
}

TEST_F(FormatsTalliesReject, CountsAndTruncation) {
    std::vector<uint8_t> b = bytes;
    PutAt<uint64_t>(b, 260, 3);  // more tallies than the 2 pixels
    Expect(b, "offset 0x104: tally count 3 exceeds the 2x1 image's pixels");
    b = bytes;
    PutAt<uint64_t>(b, 260, 1);
    EXPECT_SLF_ERROR(ReadSampleBytes(dir, b), "3 records and 1 tallies need a file of 288 bytes, file has 308");
    EXPECT_SLF_ERROR(ReadSampleViaPipe(dir, b), "unexpected data after the last of 1 tallies");
    b = bytes;
    b.push_back(0);
    EXPECT_SLF_ERROR(ReadSampleBytes(dir, b), "need a file of 308 bytes, file has 309");
    b.resize(300);
    EXPECT_SLF_ERROR(ReadSampleBytes(dir, b), "need a file of 308 bytes, file has 300");
    EXPECT_SLF_ERROR(ReadSampleViaPipe(dir, b), "the section promises 2 tallies, data ends inside tally 1");
    b.resize(264);
    EXPECT_SLF_ERROR(ReadSampleBytes(dir, b), "needs a file of at least 268 bytes");
    EXPECT_SLF_ERROR(ReadSampleViaPipe(dir, b), "the file ends before its count");
    // Every truncation is an error, never a short read taken as complete.
    for (size_t n = 0; n < bytes.size(); ++n) {
        std::vector<uint8_t> cut(bytes.begin(), bytes.begin() + long(n));
        EXPECT_THROW(ReadSampleBytes(dir, cut), slf::Error) << "truncated to " << n << " bytes";
    }
}

TEST(FormatsTallies, RayDbRoundTripAndLookup) {
    slf::RayDbContent db = HandMadeDb();
    db.tallies = {{1, 64, 10, 64.0f, 10.0f}, {5, 512, 500, 512.0f, 500.0f}};
    std::vector<uint8_t> bytes = slf::EncodeRayDatabase(db);
    // As RoundTripInMemoryAndThroughAFile up to 468, then tallies at
    // align64(468) = 512: the count (8) and 2 x 20.
    ASSERT_EQ(bytes.size(), 560u);
    EXPECT_EQ(GetAt<uint16_t>(bytes, 10), 1u);  // minor 1
    EXPECT_EQ(GetAt<uint32_t>(bytes, 36), slf::kRayDbFlagTallies);
    EXPECT_EQ(GetAt<uint64_t>(bytes, 224), 560u);  // file size
    EXPECT_EQ(GetAt<uint64_t>(bytes, 512), 2u);
    for (size_t i = 468; i < 512; ++i) EXPECT_EQ(bytes[i], 0) << i;
    auto got = slf::RayDatabase::FromBytes(bytes, "hand-made");
    ExpectSameDb(*got, db);
    ASSERT_EQ(got->TallyCount(), 2u);
    for (uint32_t p = 0; p < 6; ++p) {
        const slf::OwnTally *t = got->Tally(p);
        if (p == 1 || p == 5) {
            ASSERT_NE(t, nullptr) << p;
            EXPECT_EQ(std::memcmp(t, &db.tallies[p == 5], sizeof *t), 0);
        } else {
            EXPECT_EQ(t, nullptr) << p;
        }
    }
    TempDir dir;
    EXPECT_EQ(slf::WriteRayDatabase(dir / "t.raydb", db), 560u);
    EXPECT_EQ(ReadBytes(dir / "t.raydb"), bytes);
    EXPECT_EQ(slf::RayDatabase::Load(dir / "t.raydb")->Tally(5)->rays, 512u);
    // Without tallies: a 2.0 file, no lookups.
    db.tallies.clear();
    auto plain = slf::RayDatabase::FromBytes(slf::EncodeRayDatabase(db), "plain");
    EXPECT_EQ(GetAt<uint16_t>(slf::EncodeRayDatabase(db), 10), 0u);
    EXPECT_EQ(plain->TallyCount(), 0u);
    EXPECT_EQ(plain->Tally(1), nullptr);
}

TEST(FormatsTallies, RayDbRejects) {
    slf::RayDbContent db = HandMadeDb();
    db.tallies = {{1, 64, 10, 64.0f, 10.0f}, {5, 512, 500, 512.0f, 500.0f}};
    const std::vector<uint8_t> good = slf::EncodeRayDatabase(db);
    auto expect = [](const std::vector<uint8_t> &b, const std::string &phrase) {
        EXPECT_SLF_ERROR(slf::RayDatabase::FromBytes(b, "db"), phrase);
    };
    std::vector<uint8_t> b = good;
    b.resize(515);
    expect(b, "file is 515 bytes; flags promise an own-ray tally section at 0x200 (truncated)");
    b = good;
    b.resize(540);
    expect(b, "file is 540 bytes; header counts (5 samples) need 560 (truncated)");
    b = good;
    b.push_back(0);
    expect(b, "file is 561 bytes; header counts (5 samples) need 560");
    b = good;
    PutAt<uint64_t>(b, 512, 7);
    expect(b, "offset 0x200: tally count 7 exceeds the 3x2 image's pixels");
    b = good;
    PutAt<uint64_t>(b, 512, 1);
    expect(b, "file size 560, but the counts give 540");
    b = good;
    b[500] = 1;
    expect(b, "offset 0x1f4: padding before the tallies must be zero");
    b = good;
    PutAt<uint32_t>(b, 520 + 20, 1);  // tally 1's pixel: 1 again
    expect(b, "offset 0x21c: tally 1: pixel 1 follows the tally of pixel 1");
    b = good;
    PutAt<uint32_t>(b, 520 + 8, 65);  // visible rays of tally 0
    expect(b, "tally 0: 65 visible rays of 64");
    // The writer refuses what its reader would.
    slf::RayDbContent bad = db;
    bad.tallies[1].pixel = 1;
    EXPECT_SLF_ERROR(slf::EncodeRayDatabase(bad),
                     "refusing to write a ray database: tally 1: pixel 1 follows the tally of pixel 1");
    // Every truncation is an error.
    for (size_t n = 0; n < good.size(); ++n)
        EXPECT_THROW(slf::RayDatabase::FromBytes(std::vector<uint8_t>(good.begin(), good.begin() + long(n)), "db"),
                     slf::Error)
            << "truncated to " << n << " bytes";
}

// ---------------------------------------------------------------------------
// Receivers G-buffer.

slf::Receivers SomeReceivers() {
    slf::Receivers r;
    r.Resize(3, 2);
    r.light = TinyLight();
    for (size_t i = 0; i < 6; ++i) {
        if (i == 4) continue;  // a miss: A = 0, everything else 0
        r.mask[i] = 1;
        r.P[0][i] = 0.5f * float(i);
        r.P[1][i] = -0.25f * float(i);
        r.P[2][i] = 0.125f;
        r.N[0][i] = 0;
        r.N[1][i] = i % 2 ? 0.6f : 0.0f;
        r.N[2][i] = i % 2 ? 0.8f : 1.0f;
        r.albedo[0][i] = 0.5f;
        r.albedo[1][i] = 0.25f * float(i);
        r.albedo[2][i] = 0;
        r.footprint[0][i] = 0.01f * float(i + 1);
        r.footprint[1][i] = 0.02f;
    }
    return r;
}

// A tally is some receiver's own rays: reconstruct refuses one of a pixel
// without a receiver (reconstruct/reconstruct.cpp CheckCompatible).
TEST(FormatsTallies, ReconstructRefusesATallyOfAPixelWithoutReceiver) {
    slf::RayDbContent content = HandMadeDb();
    content.header.light = TinyLight();
    content.tallies = {{5, 16, 8, 16.0f, 8.0f}};
    const slf::Receivers rc = SomeReceivers();  // pixel 4 has none
    auto ok = slf::RayDatabase::FromBytes(slf::EncodeRayDatabase(content), "db");
    EXPECT_NO_THROW(slf::CheckCompatible(*ok, rc, "db", "rc.exr", false));
    content.tallies = {{1, 16, 8, 16.0f, 8.0f}, {4, 16, 8, 16.0f, 8.0f}};
    auto bad = slf::RayDatabase::FromBytes(slf::EncodeRayDatabase(content), "db");
    EXPECT_SLF_ERROR(slf::CheckCompatible(*bad, rc, "db", "rc.exr", false),
                     "db: tally 1 is of pixel (1, 1), which has no receiver in rc.exr");
}

// The same channels WriteReceivers writes, as a plain image.
slf::FloatImage AsImage(const slf::Receivers &r) {
    slf::FloatImage img;
    img.width = r.width;
    img.height = r.height;
    img.stringAttributes["slf.format"] = "receivers 1.0";
    img.channels["A"] = r.mask;
    const char *xyz[3] = {"X", "Y", "Z"}, *rgb[3] = {"R", "G", "B"};
    for (int k = 0; k < 3; ++k) {
        img.channels[std::string("P.") + xyz[k]] = r.P[k];
        img.channels[std::string("N.") + xyz[k]] = r.N[k];
        img.channels[std::string("albedo.") + rgb[k]] = r.albedo[k];
    }
    img.channels["footprint.U"] = r.footprint[0];
    img.channels["footprint.V"] = r.footprint[1];
    return img;
}

TEST(FormatsReceivers, RoundTrip) {
    TempDir dir;
    slf::Receivers r = SomeReceivers();
    r.light = RectUniformLight();
    slf::WriteReceivers(dir / "r.exr", r);
    slf::Receivers g = slf::ReadReceivers(dir / "r.exr");
    EXPECT_EQ(g.width, 3u);
    EXPECT_EQ(g.height, 2u);
    ExpectSameLight(g.light, r.light);
    EXPECT_EQ(g.mask, r.mask);
    for (int k = 0; k < 3; ++k) {
        EXPECT_EQ(g.P[k], r.P[k]);
        EXPECT_EQ(g.N[k], r.N[k]);
        EXPECT_EQ(g.albedo[k], r.albedo[k]);
    }
    EXPECT_EQ(g.footprint[0], r.footprint[0]);
    EXPECT_EQ(g.footprint[1], r.footprint[1]);
    EXPECT_FALSE(g.Hit(4));
    EXPECT_TRUE(g.Hit(5));
}

TEST(FormatsReceivers, ChannelNamesAndAttributes) {
    TempDir dir;
    slf::WriteReceivers(dir / "r.exr", SomeReceivers());
    Light light;
    bool hasLight = false;
    slf::FloatImage img = slf::ReadExr(dir / "r.exr", &light, &hasLight);
    EXPECT_TRUE(hasLight);
    ExpectSameLight(light, TinyLight());
    std::set<std::string> names;
    for (const auto &c : img.channels) names.insert(c.first);
    EXPECT_EQ(names, (std::set<std::string>{"A", "P.X", "P.Y", "P.Z", "N.X", "N.Y", "N.Z", "albedo.R", "albedo.G",
                                            "albedo.B", "footprint.U", "footprint.V", "lightDepth"}));
    // The optional lightDepth channel is d1 = (P - c) . n where A = 1, else 0.
    const slf::Receivers r = SomeReceivers();
    const auto &depth = img.channels["lightDepth"];
    for (size_t i = 0; i < depth.size(); ++i)
        EXPECT_FLOAT_EQ(depth[i], r.Hit(i) ? float(r.light.Depth(r.Position(i))) : 0.0f) << "pixel " << i;
    EXPECT_EQ(img.stringAttributes["slf.format"], "receivers 1.0");
    EXPECT_EQ(img.stringAttributes["slf.light.shape"], "disc");
    EXPECT_EQ(img.stringAttributes["slf.light.profile"], "gaussian");
}

TEST(FormatsReceivers, FormatTagIsOptionalButMustBeVersion1) {
    TempDir dir;
    slf::FloatImage img = AsImage(SomeReceivers());
    const Light L = TinyLight();
    img.stringAttributes.erase("slf.format");
    slf::WriteExr(dir / "untagged.exr", img, &L);
    EXPECT_NO_THROW(slf::ReadReceivers(dir / "untagged.exr"));
    img.stringAttributes["slf.format"] = "receivers 1.3";
    slf::WriteExr(dir / "minor.exr", img, &L);
    EXPECT_NO_THROW(slf::ReadReceivers(dir / "minor.exr"));
    img.stringAttributes["slf.format"] = "receivers 2.0";
    slf::WriteExr(dir / "v2.exr", img, &L);
    EXPECT_SLF_ERROR(slf::ReadReceivers(dir / "v2.exr"), "slf.format = \"receivers 2.0\"; this build reads receivers 1.x");
}

TEST(FormatsReceivers, MissesAreNotChecked) {
    TempDir dir;
    slf::Receivers r = SomeReceivers();
    r.P[0][4] = std::numeric_limits<float>::quiet_NaN();  // pixel 4 has A = 0
    r.footprint[0][4] = -1;
    slf::WriteReceivers(dir / "r.exr", r);
    EXPECT_NO_THROW(slf::ReadReceivers(dir / "r.exr"));
}

TEST(FormatsReceivers, RejectsMissingChannel) {
    TempDir dir;
    const Light L = TinyLight();
    for (const char *missing : {"A", "P.Z", "N.X", "albedo.G", "footprint.V"}) {
        slf::FloatImage img = AsImage(SomeReceivers());
        img.channels.erase(missing);
        slf::WriteExr(dir / "m.exr", img, &L);
        EXPECT_SLF_ERROR(slf::ReadReceivers(dir / "m.exr"), std::string("missing channel ") + missing);
    }
}

TEST(FormatsReceivers, RejectsBadPixels) {
    TempDir dir;
    auto expect = [&](const slf::Receivers &r, const std::string &phrase) {
        slf::WriteReceivers(dir / "b.exr", r);
        EXPECT_SLF_ERROR(slf::ReadReceivers(dir / "b.exr"), phrase);
    };
    slf::Receivers r = SomeReceivers();
    r.mask[4] = 0.5f;
    expect(r, "pixel (1, 1): A = 0.5; must be 0 (no receiver) or 1");
    r = SomeReceivers();
    r.mask[0] = std::numeric_limits<float>::quiet_NaN();
    expect(r, "pixel (0, 0): A = nan");
    r = SomeReceivers();
    r.P[1][2] = std::numeric_limits<float>::quiet_NaN();
    expect(r, "pixel (2, 0): position P is not finite");
    r = SomeReceivers();
    r.P[2][3] = std::numeric_limits<float>::infinity();
    expect(r, "pixel (0, 1): position P is not finite");
    r = SomeReceivers();
    r.N[2][0] = 0.5f;
    expect(r, "pixel (0, 0): normal N is not a unit vector");
    for (float f : {0.0f, -0.01f, std::numeric_limits<float>::quiet_NaN(), std::numeric_limits<float>::infinity()}) {
        r = SomeReceivers();
        r.footprint[0][5] = f;
        expect(r, "pixel (2, 1): footprint.U = ");
        r = SomeReceivers();
        r.footprint[1][1] = f;
        expect(r, "pixel (1, 0): footprint.V = ");
    }
    r = SomeReceivers();
    r.albedo[2][1] = -0.1f;
    expect(r, "pixel (1, 0): albedo.B must be finite and >= 0");
}

TEST(FormatsReceivers, RejectsMissingOrBadLightAttributes) {
    TempDir dir;
    slf::FloatImage img = AsImage(SomeReceivers());
    slf::WriteExr(dir / "nolight.exr", img);
    EXPECT_SLF_ERROR(slf::ReadReceivers(dir / "nolight.exr"), "no slf.light attributes");
    // Only some of the attributes: the first missing one is named.
    img.stringAttributes["slf.light.shape"] = "disc";
    slf::WriteExr(dir / "partial.exr", img);
    EXPECT_SLF_ERROR(slf::ReadReceivers(dir / "partial.exr"), "attribute slf.light.profile missing or not a string");
    img.stringAttributes["slf.light.profile"] = "gaussian";
    slf::WriteExr(dir / "partial2.exr", img);
    EXPECT_SLF_ERROR(slf::ReadReceivers(dir / "partial2.exr"), "attribute slf.light.centre missing or not a v3d");
    img = AsImage(SomeReceivers());
    // An invalid light in complete attributes.
    Light L = TinyLight();
    L.e2 = {0, 1, 0};
    slf::WriteExr(dir / "lefthanded.exr", img, &L);
    EXPECT_SLF_ERROR(slf::ReadReceivers(dir / "lefthanded.exr"), "slf.light attributes: light frame is left-handed");
    L = TinyLight();
    L.halfExtent[0] = L.halfExtent[1] = 0;
    slf::WriteExr(dir / "zero.exr", img, &L);
    EXPECT_SLF_ERROR(slf::ReadReceivers(dir / "zero.exr"), "light size 0");
}

TEST(FormatsReceivers, RejectsNonExr) {
    TempDir dir;
    WriteBytes(dir / "empty.exr", {});
    EXPECT_SLF_ERROR(slf::ReadReceivers(dir / "empty.exr"), "empty file (expected OpenEXR)");
    EXPECT_SLF_ERROR(slf::ReadReceivers(TinySamples()), "not an OpenEXR file");
    // A truncated EXR is an slf::Error too, not an OpenEXR exception.
    slf::WriteReceivers(dir / "r.exr", SomeReceivers());
    std::vector<uint8_t> b = ReadBytes(dir / "r.exr");
    b.resize(b.size() / 2);
    WriteBytes(dir / "half.exr", b);
    EXPECT_THROW(slf::ReadReceivers(dir / "half.exr"), slf::Error);
}

// A 2x2 EXR with its data window patched to max.x, max.y, padded so that
// OpenEXR opens it.
std::vector<uint8_t> SmallExrClaiming(const TempDir &dir, int32_t maxX, int32_t maxY) {
    slf::FloatImage img;
    img.width = img.height = 2;
    img.channels["A"] = {0, 0, 0, 0};
    slf::WriteExr(dir / "small.exr", img);
    std::vector<uint8_t> b = ReadBytes(dir / "small.exr");
    const char key[] = "dataWindow\0box2i";  // name, type, then u32 size 16 and min.x, min.y, max.x, max.y
    size_t at = 0;
    for (size_t i = 0; i + sizeof key + 20 < b.size() && !at; ++i)
        if (std::memcmp(&b[i], key, sizeof key) == 0) at = i + sizeof key + 4;
    EXPECT_NE(at, 0u) << "no dataWindow attribute found";
    PutAt<int32_t>(b, at + 8, maxX);
    PutAt<int32_t>(b, at + 12, maxY);
    b.resize(b.size() + 20000, 0);
    return b;
}

// Found by fuzzing (slow, not a crash): a small file claiming a large image
// made the reader allocate the whole image before failing.
TEST(FormatsReceivers, RejectsImagesLargerThanTheFileCanHold) {
    TempDir dir;
    WriteBytes(dir / "claims.exr", SmallExrClaiming(dir, 8191, 8191));  // 67 M pixels, 268 MB, in 20 KB
    EXPECT_SLF_ERROR(slf::ReadExr(dir / "claims.exr"), "more than a");
}

TEST(FormatsReceivers, RejectsMoreThan2To31Pixels) {
    // A 2x2 EXR whose header claims a 65536 x 32769 data window (each side
    // within 65536, 2^31 + 65536 pixels in all), with room for the claimed
    // line-offset table so that OpenEXR opens it: the reader must refuse
    // before allocating the channels.
    TempDir dir;
    slf::FloatImage img;
    img.width = img.height = 2;
    img.channels["A"] = {0, 0, 0, 0};
    slf::WriteExr(dir / "small.exr", img);
    std::vector<uint8_t> b = ReadBytes(dir / "small.exr");
    const char key[] = "dataWindow\0box2i";  // name, type, then u32 size 16 and min.x, min.y, max.x, max.y
    size_t at = 0;
    for (size_t i = 0; i + sizeof key + 20 < b.size() && !at; ++i)
        if (std::memcmp(&b[i], key, sizeof key) == 0) at = i + sizeof key + 4;
    ASSERT_NE(at, 0u) << "no dataWindow attribute found";
    PutAt<int32_t>(b, at + 8, 65535);
    PutAt<int32_t>(b, at + 12, 32768);
    b.resize(b.size() + 20000, 0);
    WriteBytes(dir / "big.exr", b);
    EXPECT_SLF_ERROR(slf::ReadExr(dir / "big.exr"), "image size 65536x32769 out of range");
}

// ---------------------------------------------------------------------------
// OutputFile: all or nothing at the final path.

TEST(FormatsOutputFile, UncommittedLeavesNothing) {
    TempDir dir;
    const std::string path = dir / "out.bin";
    {
        slf::OutputFile out(path);
        std::vector<uint8_t> data(100000, 7);
        out.Write(data.data(), data.size());
        EXPECT_EQ(out.BytesWritten(), 100000u);
        EXPECT_FALSE(std::filesystem::exists(path));  // only the temporary exists yet
        std::vector<std::string> names = dir.List();
        ASSERT_EQ(names.size(), 1u);
        EXPECT_EQ(names[0].rfind(".out.bin.tmp.", 0), 0u) << names[0];
    }
    EXPECT_FALSE(std::filesystem::exists(path));
    EXPECT_TRUE(dir.List().empty());
}

TEST(FormatsOutputFile, UncommittedKeepsTheOldFile) {
    TempDir dir;
    const std::string path = dir / "out.bin";
    WriteBytes(path, {1, 2, 3});
    {
        slf::OutputFile out(path);
        const uint8_t x[4] = {9, 9, 9, 9};
        out.Write(x, 4);
    }
    EXPECT_EQ(ReadBytes(path), (std::vector<uint8_t>{1, 2, 3}));
    EXPECT_EQ(dir.List().size(), 1u);
}

TEST(FormatsOutputFile, CommittedFileIsComplete) {
    TempDir dir;
    const std::string path = dir / "out.bin";
    WriteBytes(path, {1, 2, 3});
    std::vector<uint8_t> data(1 << 20);
    for (size_t i = 0; i < data.size(); ++i) data[i] = uint8_t(i * 31 + 5);
    {
        slf::OutputFile out(path);
        out.Write(data.data(), 1000);
        out.Write(data.data() + 1000, data.size() - 1000);
        out.Commit();
        EXPECT_EQ(ReadBytes(path), data);  // in place at once
        EXPECT_SLF_ERROR(out.Write(data.data(), 1), "write after commit");
    }
    EXPECT_EQ(ReadBytes(path), data);
    EXPECT_EQ(dir.List(), (std::vector<std::string>{"out.bin"}));
}

TEST(FormatsOutputFile, UnwritableDirectory) {
    TempDir dir;
    EXPECT_SLF_ERROR(slf::OutputFile(dir / "no/such/dir/out.bin"), "cannot create a temporary file");
    EXPECT_SLF_ERROR(slf::OutputFile(dir.Path() + "/"), "names a directory");
}

TEST(FormatsInput, MissingFileAndDirectory) {
    TempDir dir;
    EXPECT_SLF_ERROR(slf::ReadSampleFile(dir / "nonexistent.slfs"), "cannot open");
    EXPECT_SLF_ERROR(slf::ReadSampleFile(dir.Path()), "is a directory");
    EXPECT_SLF_ERROR(slf::RayDatabase::Load(dir.Path()), "is a directory");
}

}  // namespace

// ReadExr decodes uncompressed, ZIP and ZIPS scanline files of float
// channels itself (DecodeFloatScanlines, formats/exr.cpp): every value the
// same, to the bit, as OpenEXR's own readPixels gives, at a size whose last
// chunk is partial, with a data window that does not start at 0; a file it
// does not decode (a half channel, PIZ) goes through OpenEXR; a corrupted
// chunk is refused with the file named, never read as wrong pixels.
namespace {
std::map<std::string, std::vector<float>> ReadWithOpenExr(const std::string &path, int *w, int *h) {
    Imf::InputFile in(path.c_str());
    const Imath::Box2i dw = in.header().dataWindow();
    *w = dw.max.x - dw.min.x + 1;
    *h = dw.max.y - dw.min.y + 1;
    std::map<std::string, std::vector<float>> out;
    Imf::FrameBuffer fb;
    for (auto it = in.header().channels().begin(); it != in.header().channels().end(); ++it) {
        std::vector<float> &v = out[it.name()];
        v.assign(size_t(*w) * *h, 0.0f);
        char *base = (char *)v.data() - (int64_t(dw.min.x) + int64_t(dw.min.y) * *w) * int64_t(sizeof(float));
        fb.insert(it.name(), Imf::Slice(Imf::FLOAT, base, sizeof(float), sizeof(float) * size_t(*w)));
    }
    in.setFrameBuffer(fb);
    in.readPixels(dw.min.y, dw.max.y);
    return out;
}

void WriteTestExr(const std::string &path, int w, int h, Imf::Compression compression, bool halfChannel,
                  int originX, int originY, uint32_t seed) {
    Imf::Header header(Imath::Box2i({originX, originY}, {originX + w - 1, originY + h - 1}),
                       Imath::Box2i({originX, originY}, {originX + w - 1, originY + h - 1}));
    header.compression() = compression;
    std::mt19937 rng(seed);
    std::normal_distribution<float> normal(0, 3);
    std::map<std::string, std::vector<float>> data;
    std::vector<uint16_t> halves(size_t(w) * h);
    Imf::FrameBuffer fb;
    const char *names[] = {"A", "P.X", "footprint.U", "zeros", "smooth"};
    for (const char *name : names) {
        std::vector<float> &v = data[name];
        v.resize(size_t(w) * h);
        for (size_t i = 0; i < v.size(); ++i)
            v[i] = name[0] == 'A' ? float(i % 3 == 0) : name[0] == 'z' ? 0.0f : name[0] == 's' ? float(i) * 1e-3f : normal(rng);
        header.channels().insert(name, Imf::Channel(Imf::FLOAT));
        char *base = (char *)v.data() - (int64_t(originX) + int64_t(originY) * w) * int64_t(sizeof(float));
        fb.insert(name, Imf::Slice(Imf::FLOAT, base, sizeof(float), sizeof(float) * size_t(w)));
    }
    if (halfChannel) {
        for (size_t i = 0; i < halves.size(); ++i) halves[i] = uint16_t(0x3c00 + (i % 64));  // 1 to 1.06
        header.channels().insert("half", Imf::Channel(Imf::HALF));
        char *base = (char *)halves.data() - (int64_t(originX) + int64_t(originY) * w) * int64_t(sizeof(uint16_t));
        fb.insert("half", Imf::Slice(Imf::HALF, base, sizeof(uint16_t), sizeof(uint16_t) * size_t(w)));
    }
    Imf::OutputFile out(path.c_str(), header);
    out.setFrameBuffer(fb);
    out.writePixels(h);
}
}  // namespace

// The writer's own ZIP encoder (EncodeFloatScanlines) against OpenEXR's
// reader: the same floats to the bit and the same attributes, for chunks
// that compress, chunks stored as they are (noise: deflate gains nothing),
// a partial last chunk, one line, odd widths; a name over 31 characters
// goes through OpenEXR's writer, read back the same.
TEST(Exr, FastEncodeMatchesOpenExr) {
    TempDir dir;
    std::mt19937 rng(17);
    std::uniform_int_distribution<uint32_t> bits;
    const int sizes[][2] = {{37, 41}, {1, 1}, {64, 16}, {5, 17}, {200, 33}};
    int k = 0;
    for (const auto &size : sizes)
        for (const bool noise : {false, true})
            for (const bool longName : {false, true}) {
                slf::FloatImage image;
                image.width = uint32_t(size[0]);
                image.height = uint32_t(size[1]);
                image.stringAttributes["slf.method"] = "test " + std::to_string(k);
                const size_t n = image.width * size_t(image.height);
                for (const char *name : {"V", "A", "diag.samples"}) {
                    std::vector<float> &v = image.channels[name];
                    for (size_t i = 0; i < n; ++i) {
                        if (noise) {  // any bits but NaN's: compared by value below too
                            uint32_t b = bits(rng) & 0xbf7fffffu;
                            float f;
                            std::memcpy(&f, &b, 4);
                            v.push_back(f);
                        } else {
                            v.push_back(std::sin(0.01f * float(i)) + float(name[0]));
                        }
                    }
                }
                if (longName) image.channels["a.channel.name.longer.than.31.chars"] = image.channels["V"];
                const std::string path = dir / ("e" + std::to_string(k++) + ".exr");
                slf::WriteExr(path, image);
                int w = 0, h = 0;
                const auto got = ReadWithOpenExr(path, &w, &h);
                ASSERT_EQ(w, size[0]);
                ASSERT_EQ(h, size[1]);
                ASSERT_EQ(got.size(), image.channels.size());
                for (const auto &[name, values] : image.channels) {
                    auto it = got.find(name);
                    ASSERT_NE(it, got.end()) << name;
                    ASSERT_EQ(it->second.size(), values.size());
                    EXPECT_EQ(std::memcmp(it->second.data(), values.data(), values.size() * sizeof(float)), 0)
                        << "channel " << name << " of " << path;
                }
                Imf::InputFile in(path.c_str());
                EXPECT_EQ(in.header().compression(), Imf::ZIP_COMPRESSION);
                const auto *method = in.header().findTypedAttribute<Imf::StringAttribute>("slf.method");
                ASSERT_TRUE(method);
                EXPECT_EQ(method->value(), image.stringAttributes["slf.method"]);
                EXPECT_EQ(slf::ReadExr(path).channels, image.channels);
            }
    // The light's attributes, through OpenEXR's reader of the G-buffer.
    slf::Receivers r = SomeReceivers();
    slf::WriteReceivers(dir / "r.exr", r);
    const slf::Receivers back = slf::ReadReceivers(dir / "r.exr");
    EXPECT_EQ(back.light.centre.x, r.light.centre.x);
    EXPECT_EQ(back.light.halfExtent[1], r.light.halfExtent[1]);
    EXPECT_EQ(back.footprint[1], r.footprint[1]);
}

TEST(Exr, FastDecodeMatchesOpenExr) {
    TempDir dir;
    struct Case {
        Imf::Compression compression;
        bool half;
        int x, y;
    };
    const Case cases[] = {{Imf::ZIP_COMPRESSION, false, 0, 0},  {Imf::ZIP_COMPRESSION, false, -5, 7},
                          {Imf::ZIPS_COMPRESSION, false, 0, 0}, {Imf::NO_COMPRESSION, false, 3, -2},
                          {Imf::ZIP_COMPRESSION, true, 0, 0},   {Imf::PIZ_COMPRESSION, false, 0, 0}};
    int k = 0;
    for (const Case &c : cases) {
        const std::string path = dir / ("c" + std::to_string(k++) + ".exr");
        WriteTestExr(path, 37, 41, c.compression, c.half, c.x, c.y, uint32_t(k));  // 41 = 2 x 16 + 9 lines
        int w = 0, h = 0;
        const auto want = ReadWithOpenExr(path, &w, &h);
        const slf::FloatImage got = slf::ReadExr(path);
        ASSERT_EQ(got.width, uint32_t(w));
        ASSERT_EQ(got.height, uint32_t(h));
        ASSERT_EQ(got.channels.size(), want.size());
        for (const auto &[name, values] : want) {
            const std::vector<float> &v = got.Channel(name, path);
            ASSERT_EQ(v.size(), values.size());
            EXPECT_EQ(std::memcmp(v.data(), values.data(), v.size() * sizeof(float)), 0)
                << "channel " << name << " of case " << k - 1;
        }
    }
    // The image's own writer (ZIP, level 1) through the reader: the same.
    slf::FloatImage image;
    image.width = 64;
    image.height = 33;
    for (const char *name : {"V", "R", "diag.samples"}) {
        std::vector<float> &v = image.channels[name];
        for (uint32_t i = 0; i < image.width * image.height; ++i) v.push_back(std::sin(0.01f * float(i)) + float(name[0]));
    }
    slf::WriteExr(dir / "own.exr", image);
    const slf::FloatImage back = slf::ReadExr(dir / "own.exr");
    EXPECT_EQ(back.channels, image.channels);
    // A chunk's compressed bytes damaged: refused, naming the file.
    std::vector<uint8_t> bytes = slf::ReadWholeFile(dir / "own.exr");
    for (size_t i = bytes.size() - 200; i < bytes.size() - 100; ++i) bytes[i] ^= 0x5a;
    {
        FILE *f = std::fopen((dir / "bad.exr").c_str(), "wb");
        ASSERT_TRUE(f);
        std::fwrite(bytes.data(), 1, bytes.size(), f);
        std::fclose(f);
    }
    try {
        const slf::FloatImage bad = slf::ReadExr(dir / "bad.exr");
        ADD_FAILURE() << "a damaged chunk was read";
    } catch (const std::exception &e) {
        EXPECT_NE(std::string(e.what()).find("bad.exr"), std::string::npos) << e.what();
    }
}
