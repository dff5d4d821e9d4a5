// Where the records meet the receivers (formats/consistency.h, SAMPLES.md
// section 4.1): a synthetic pair, a ground plane under a checkerboard of
// blockers, passes every check, and each mistake of SAMPLES.md section 10
// fails the check that names it. Also the rule that a ray blocked at its
// receiver's depth reached it (SAMPLES.md section 4) in builddb.
#include <gtest/gtest.h>

#include <cmath>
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

// Eight rays per pixel from uniform light points, blocked by a checkerboard
// of squares at depth kOccluderDepth.
SampleFile Rays(const Receivers &rc) {
    SampleFile f;
    f.header.width = rc.width;
    f.header.height = rc.height;
    f.header.light = rc.light;
    const Light &L = rc.light;
    std::mt19937 rng(7);
    std::uniform_real_distribution<double> u(0, 1);
    for (uint32_t i = 0; i < kSide * kSide; ++i)
        for (int k = 0; k < 8; ++k) {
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
            const double t = kOccluderDepth / r.d1;
            const double p0 = y1 + (r.x1 - y1) * t, p1 = y2 + (r.x2 - y2) * t;
            const bool blocked = (int(std::floor(p0 / kChecker)) + int(std::floor(p1 / kChecker))) % 2 == 0;
            r.d2 = blocked ? float(kOccluderDepth) : kUnoccluded;
            f.records.push_back(r);
        }
    return f;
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
