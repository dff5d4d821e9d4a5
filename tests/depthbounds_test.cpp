// Per-receiver occluder depth bounds (formats/depthbounds.h): the frustum
// test against brute force, the receiver's own surface, and that sample and
// reconstruct see the same hits.
#include <gtest/gtest.h>

#include <cmath>
#include <random>

#include "build.h"
#include "depthbounds.h"

namespace {

using namespace slf;

Light TestLight() {
    Light L;
    L.centre = {0, 0, 0};
    L.e1 = {1, 0, 0};
    L.e2 = {0, 1, 0};
    L.n = {0, 0, 1};
    L.halfExtent[0] = L.halfExtent[1] = 0.5;
    L.sigma = 0.25;
    return L;
}

// Inside the frustum from the light's bounding box to the receiver's box of
// half-size margin: the cross-section at depth z is centred on x0 z / d1 with
// half-size a (1 - z / d1) + margin z / d1.
bool InFrustum(const OccluderHit &h, const double x0[2], double d1, const double margin[2], double a) {
    const double t = h.depth / d1;
    if (!(h.depth < d1)) return false;
    return std::fabs(h.p0 - x0[0] * t) <= a * (1 - t) + margin[0] * t &&
           std::fabs(h.p1 - x0[1] * t) <= a * (1 - t) + margin[1] * t;
}

TEST(DepthBounds, ContainsEveryHitInTheFrustum) {
    const Light L = TestLight();
    std::mt19937 rng(4);
    std::uniform_real_distribution<double> u(-3, 3), z(1, 3);
    std::vector<OccluderHit> hits;
    for (int i = 0; i < 20000; ++i) hits.push_back({float(u(rng)), float(u(rng)), float(z(rng))});
    const DepthBoundsMap map(L, hits);
    for (int q = 0; q < 200; ++q) {
        const double x0[2] = {u(rng), u(rng)}, d1 = 3.5, margin[2] = {0.05, 0.05};
        double lo = INFINITY, hi = -INFINITY;
        for (const OccluderHit &h : hits)
            if (InFrustum(h, x0, d1, margin, 0.5)) lo = std::min(lo, double(h.depth)), hi = std::max(hi, double(h.depth));
        double a = 0, b = 0;
        const bool found = map.Query(x0, d1, 1e-6, margin, &a, &b);
        ASSERT_EQ(found, std::isfinite(lo)) << q;
        if (!found) continue;
        // The map tests cells, not hits: its range contains the exact one.
        EXPECT_LE(a, lo);
        EXPECT_GE(b, hi);
    }
}

// Two occluder layers side by side: each receiver's bounds hold only the
// layer its frustum meets, not the scene-wide range.
TEST(DepthBounds, SeparateLayersGiveSeparateBounds) {
    const Light L = TestLight();
    std::vector<OccluderHit> hits;
    for (int i = 0; i < 400; ++i) {
        const float t = float(i) / 400, v = float((i * 37) % 400) / 400 * 4 - 2;
        hits.push_back({-3 + 2 * t, v, 1.5f});  // layer A over x1 in [-3, -1]
        hits.push_back({1 + 2 * t, v, 2.5f});   // layer B over x1 in [1, 3]
    }
    const DepthBoundsMap map(L, hits);
    const double margin[2] = {0.02, 0.02};
    double a, b;
    const double left[2] = {-2, 0}, right[2] = {2, 0}, middle[2] = {0, 0};
    ASSERT_TRUE(map.Query(left, 4, 1e-6, margin, &a, &b));
    EXPECT_EQ(a, 1.5);
    EXPECT_EQ(b, 1.5);
    ASSERT_TRUE(map.Query(right, 4, 1e-6, margin, &a, &b));
    EXPECT_EQ(a, 2.5);
    EXPECT_EQ(b, 2.5);
    EXPECT_FALSE(map.Query(middle, 4, 1e-6, margin, &a, &b));  // the light shines between the layers
}

TEST(DepthBounds, OwnSurfaceIsNotAnOccluder) {
    const Light L = TestLight();
    // Hits on the receiver's own plane (depth 2) and one occluder above it.
    std::vector<OccluderHit> hits = {{0.1f, 0.0f, 2.0f}, {-0.1f, 0.05f, 2.0f}, {0.0f, 0.0f, 1.0f}};
    const DepthBoundsMap map(L, hits);
    const double x0[2] = {0, 0}, margin[2] = {0.1, 0.1};
    double a, b;
    ASSERT_TRUE(map.Query(x0, 2.0, OwnSurfaceTolerance(L, Vec3(0, 0, -1)), margin, &a, &b));
    EXPECT_EQ(a, 1.0);
    EXPECT_EQ(b, 1.0);  // the coplanar hits are the receiver's own surface
    // A receiver facing sideways (a bar's side face) is blocked by them.
    ASSERT_TRUE(map.Query(x0, 2.00001, OwnSurfaceTolerance(L, Vec3(1, 0, 0)), margin, &a, &b));
    EXPECT_EQ(b, 2.0);
    EXPECT_FALSE(DepthBoundsMap(L, {}).Query(x0, 2.0, 1e-6, margin, &a, &b));
}

// sample decides the near field from its sample records, reconstruct from
// the database built from them: the hits must be the same.
TEST(DepthBounds, SampleRecordsAndDatabaseGiveTheSameHits) {
    SampleFile sf;
    sf.header.width = 16;
    sf.header.height = 16;
    sf.header.light = TestLight();
    std::mt19937 rng(9);
    std::uniform_real_distribution<double> u(0, 1);
    for (uint32_t p = 0; p < 256; ++p)
        for (int k = 0; k < (p % 7 == 0 ? 8 : 1); ++k) {  // some pixels with extra rays
            const float x1 = float(u(rng) * 4 - 2), x2 = float(u(rng) * 4 - 2);
            const float y1 = float(u(rng) * 0.6 - 0.3), y2 = float(u(rng) * 0.6 - 0.3);
            sf.records.push_back({p, x1, x2, 4.0f, y1, y2, u(rng) < 0.4 ? float(1 + 2 * u(rng)) : kUnoccluded});
        }
    sf.header.count = sf.records.size();
    RayDbContent content = BuildRayDatabase(sf, BuildOptions());
    auto db = RayDatabase::FromBytes(EncodeRayDatabase(content), "test");
    // The database's hits are those of its indexed rays: each pixel's first.
    std::vector<SampleRecord> firsts;
    std::vector<bool> seen(256, false);
    for (const SampleRecord &r : sf.records)
        if (!seen[r.pixel]) seen[r.pixel] = true, firsts.push_back(r);
    std::vector<OccluderHit> a = OccluderHits(firsts), b = OccluderHits(*db);
    auto key = [](const OccluderHit &h) { return std::make_tuple(h.depth, h.p0, h.p1); };
    auto less = [&](const OccluderHit &x, const OccluderHit &y) { return key(x) < key(y); };
    std::sort(a.begin(), a.end(), less);
    std::sort(b.begin(), b.end(), less);
    ASSERT_EQ(a.size(), b.size());
    for (size_t i = 0; i < a.size(); ++i) {
        EXPECT_EQ(a[i].depth, b[i].depth);
        EXPECT_NEAR(a[i].p0, b[i].p0, 2e-6);
        EXPECT_NEAR(a[i].p1, b[i].p1, 2e-6);
    }
}

}  // namespace
