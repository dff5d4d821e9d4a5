// Per-receiver occluder depth bounds (formats/depthbounds.h): the map's
// bounds contain brute force's over the exact frustum test, the receiver's own surface, and that sample and
// reconstruct see the same hits.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <random>

#include "build.h"
#include "depthbounds.h"
#include "exr.h"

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

// Brute force over every hit with the exact test (HitInFrustum).
bool BruteBounds(const Light &L, const std::vector<OccluderHit> &hits, const double x0[2], double d1, double tol,
                 const double margin[2], double *lo, double *hi) {
    *lo = INFINITY;
    *hi = -INFINITY;
    for (const OccluderHit &h : hits)
        if (HitInFrustum(L, h, x0, d1, tol, margin)) *lo = std::min(*lo, double(h.depth)), *hi = std::max(*hi, double(h.depth));
    return *hi >= *lo;
}

// Inside the frustum from the light's bounding box to the receiver's box of
// half-size margin: the cross-section at depth z is centred on x0 z / d1 with
// half-size a (1 - z / d1) + margin z / d1 (the definition, written out).
TEST(DepthBounds, HitInFrustumIsTheSectionTest) {
    const Light L = TestLight();
    const double x0[2] = {1, -0.5}, margin[2] = {0.25, 0.5}, d1 = 2;
    // At depth 1 (t = 1/2) the section is centred on (0.5, -0.25) with
    // half-sizes 0.375 and 0.5.
    EXPECT_TRUE(HitInFrustum(L, {0.875f, -0.25f, 1.0f}, x0, d1, 1e-6, margin));  // on the edge
    EXPECT_TRUE(HitInFrustum(L, {0.125f, -0.75f, 1.0f}, x0, d1, 1e-6, margin));  // on the opposite corner
    EXPECT_FALSE(HitInFrustum(L, {std::nextafter(0.875f, 1.0f), -0.25f, 1.0f}, x0, d1, 1e-6, margin));
    EXPECT_FALSE(HitInFrustum(L, {0.5f, std::nextafter(0.25f, 1.0f), 1.0f}, x0, d1, 1e-6, margin));
    EXPECT_FALSE(HitInFrustum(L, {1.0f, -0.5f, 2.0f}, x0, d1, 1e-6, margin));  // on the receiver: its own surface
    EXPECT_FALSE(HitInFrustum(L, {1.0f, -0.5f, 2.5f}, x0, d1, 1e-6, margin));  // behind it
    EXPECT_FALSE(HitInFrustum(L, {0.5f, -0.25f, 1.0f}, x0, -1, 1e-6, margin));
}

// The map's bounds against brute force: found wherever a hit is in the
// frustum, and containing every such hit's depth (the map tests cells, not
// hits, so it may be wider, never narrower).
::testing::AssertionResult Conservative(bool found, double a, double b, bool exact, double lo, double hi) {
    if (exact && !found) return ::testing::AssertionFailure() << "missed hits in [" << lo << ", " << hi << "]";
    if (exact && !(a <= lo && b >= hi))
        return ::testing::AssertionFailure() << "[" << a << ", " << b << "] narrower than [" << lo << ", " << hi << "]";
    return ::testing::AssertionSuccess();
}

// A group's queries (CollectGroupRuns, then Query and QueryIntervals from
// the group's common bounds and other runs: reconstruct's tiles) give each
// receiver exactly what its queries alone give: three layers of hits, some dense and some sparse, and
// 8x8 tiles of receivers on a sloped surface, some beside the hits, with
// receivers' own depths among the hits'.
// An 8 x 8 tile of receivers from (cx, cy), 0.02 apart, on a sloped
// receiver at depths 2.2 to 2.85 (some among a layer at 2.9).
std::vector<DepthBoundsMap::Receiver> TileOfReceivers(double cx, double cy) {
    const double step = 0.02;
    std::vector<DepthBoundsMap::Receiver> group;
    for (int j = 0; j < 8; ++j)
        for (int i = 0; i < 8; ++i) {
            DepthBoundsMap::Receiver r;
            r.x0[0] = cx + i * step;
            r.x0[1] = cy + j * step;
            r.d1 = 2.2 + 0.3 * (r.x0[0] + 3) / 6 + 0.05 * i;
            r.ownTolerance = 1e-4;
            r.margin[0] = r.margin[1] = 2 * step;
            group.push_back(r);
        }
    return group;
}

// The same tile with every other row much deeper or much shallower than
// the rest (a bar's top beside the floor): receivers far apart in depth in
// one group.
std::vector<DepthBoundsMap::Receiver> MixedTileOfReceivers(double cx, double cy) {
    std::vector<DepthBoundsMap::Receiver> group = TileOfReceivers(cx, cy);
    for (size_t k = 0; k < group.size(); ++k) {
        const size_t row = k / 8;
        if (row % 4 == 1) group[k].d1 = 3.8 + 0.01 * double(k % 8);  // behind every hit: never near at 1.1 or 1.5
        if (row % 4 == 3) group[k].d1 = 1.03 + 0.04 * double(k % 8);  // just below the shallow grid
    }
    return group;
}

TEST(DepthBounds, GroupQueriesEqualAlone) {
    const Light L = TestLight();
    std::mt19937 rng(12);
    std::uniform_real_distribution<double> u(-3, 3), jitter(-0.01, 0.01);
    std::vector<OccluderHit> hits;
    for (double depth : {1.0, 1.8, 2.9})
        for (int i = 0; i < 6000; ++i) hits.push_back({float(u(rng)), float(u(rng)), float(depth + jitter(rng))});
    for (int i = 0; i < 3000; ++i) hits.push_back({float(u(rng)), float(u(rng)), float(1 + 2.5 * (u(rng) + 3) / 6)});
    const DepthBoundsMap map(L, hits);
    size_t compared = 0, found = 0, withCommon = 0, withOthers = 0;
    std::vector<DepthBoundsMap::Interval> alone, grouped, groupedUnsorted;
    for (int tile = 0; tile < 40; ++tile) {
        const double cx = u(rng), cy = u(rng);
        const std::vector<DepthBoundsMap::Receiver> group =
            tile % 2 ? MixedTileOfReceivers(cx, cy) : TileOfReceivers(cx, cy);
        DepthBoundsMap::GroupRuns runs, unsorted;
        map.CollectGroupRuns(group.data(), group.size(), &runs);
        map.CollectGroupRuns(group.data(), group.size(), &unsorted, false);
        withCommon += !runs.intervals.empty();
        withOthers += !runs.runs.empty();
        for (const DepthBoundsMap::Receiver &r : group) {
            double a0 = 0, b0 = 0, a1 = 0, b1 = 0, a2 = 0, b2 = 0;
            const bool f0 = map.Query(r.x0, r.d1, r.ownTolerance, r.margin, &a0, &b0);
            const bool f1 = map.Query(runs, r.x0, r.d1, r.ownTolerance, r.margin, &a1, &b1);
            const bool f2 = map.Query(unsorted, r.x0, r.d1, r.ownTolerance, r.margin, &a2, &b2);
            ASSERT_EQ(f0, f1);
            ASSERT_EQ(f0, f2);
            if (f0) {
                EXPECT_EQ(a0, a1);
                EXPECT_EQ(b0, b1);
                EXPECT_EQ(a0, a2);
                EXPECT_EQ(b0, b2);
                ++found;
            }
            map.QueryIntervals(r.x0, r.d1, r.ownTolerance, r.margin, &alone);
            map.QueryIntervals(runs, r.x0, r.d1, r.ownTolerance, r.margin, &grouped);
            // reconstruct's depth layers query the unsorted group.
            map.QueryIntervals(unsorted, r.x0, r.d1, r.ownTolerance, r.margin, &groupedUnsorted);
            ASSERT_EQ(alone.size(), grouped.size());
            ASSERT_EQ(alone.size(), groupedUnsorted.size());
            // reconstruct takes its bounds from the intervals' span.
            ASSERT_EQ(f0, !alone.empty());
            if (f0) {
                EXPECT_EQ(alone.front().lo, a0);
                EXPECT_EQ(alone.back().hi, b0);
            }
            for (size_t k = 0; k < alone.size(); ++k) {
                EXPECT_EQ(alone[k].lo, grouped[k].lo);
                EXPECT_EQ(alone[k].hi, grouped[k].hi);
                EXPECT_EQ(alone[k].lo, groupedUnsorted[k].lo);
                EXPECT_EQ(alone[k].hi, groupedUnsorted[k].hi);
            }
            ++compared;
        }
    }
    EXPECT_EQ(compared, 40u * 64u);
    EXPECT_GT(found, compared / 2);
    // Both paths taken: runs common to a whole tile, and runs each receiver
    // tests itself.
    EXPECT_GT(withCommon, 10u);
    EXPECT_GT(withOthers, 10u);
}

// sample's near-field decision (NearFieldGroup) and its empty-frustum test
// (EmptyFrustums) give, receiver by receiver, what Query gives: d1 <
// factor * d2max, and no hit found.
TEST(DepthBounds, NearFieldGroupAndEmptyFrustumsAgreeWithQuery) {
    const Light L = TestLight();
    std::mt19937 rng(21);
    std::uniform_real_distribution<double> u(-3, 3), jitter(-0.01, 0.01);
    std::vector<OccluderHit> hits;
    // Two grids, a canopy between them, and a sparse patch: frustums that
    // are near, far, and empty.
    for (double depth : {1.0, 2.4})
        for (int i = 0; i < 4000; ++i) hits.push_back({float(u(rng) / 2 - 1.5), float(u(rng)), float(depth + jitter(rng))});
    for (int i = 0; i < 3000; ++i) hits.push_back({float(u(rng) / 2 - 1.5), float(u(rng)), float(1.2 + (u(rng) + 3) / 6)});
    for (int i = 0; i < 40; ++i) hits.push_back({float(1.5 + u(rng) / 4), float(u(rng)), float(2 + (u(rng) + 3) / 12)});
    const DepthBoundsMap map(L, hits);
    size_t near = 0, far = 0, empty = 0, nonEmpty = 0;
    std::vector<uint8_t> nearOf, want, emptyOf;
    for (int tile = 0; tile < 120; ++tile) {
        const double cx = u(rng), cy = u(rng);
        const std::vector<DepthBoundsMap::Receiver> group =
            tile % 2 ? MixedTileOfReceivers(cx, cy) : TileOfReceivers(cx, cy);
        want.assign(group.size(), 0);
        for (size_t k = 0; k < group.size(); k += 2) want[k] = 1;  // every other receiver
        nearOf.resize(group.size());
        emptyOf.resize(group.size());
        for (double factor : {1.1, 1.5, 3.0}) {
            map.NearFieldGroup(group.data(), group.size(), factor, nearOf.data());
            for (size_t k = 0; k < group.size(); ++k) {
                const DepthBoundsMap::Receiver &r = group[k];
                double a = 0, b = 0;
                const bool found = map.Query(r.x0, r.d1, r.ownTolerance, r.margin, &a, &b);
                const bool expected = found && r.d1 < factor * b;
                ASSERT_EQ(bool(nearOf[k]), expected) << "tile " << tile << " receiver " << k << " factor " << factor;
                (expected ? near : far) += 1;
            }
        }
        map.EmptyFrustums(group.data(), group.size(), want.data(), emptyOf.data());
        for (size_t k = 0; k < group.size(); ++k) {
            const DepthBoundsMap::Receiver &r = group[k];
            double a = 0, b = 0;
            const bool found = map.Query(r.x0, r.d1, r.ownTolerance, r.margin, &a, &b);
            ASSERT_EQ(bool(emptyOf[k]), want[k] && !found) << "tile " << tile << " receiver " << k;
            if (want[k]) (found ? nonEmpty : empty) += 1;
        }
    }
    // Every answer occurs.
    EXPECT_GT(near, 300u);
    EXPECT_GT(far, 300u);
    EXPECT_GT(empty, 50u);
    EXPECT_GT(nonEmpty, 50u);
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
        double lo, hi, a = 0, b = 0;
        const bool exact = BruteBounds(L, hits, x0, d1, 1e-6, margin, &lo, &hi);
        const bool found = map.Query(x0, d1, 1e-6, margin, &a, &b);
        EXPECT_TRUE(Conservative(found, a, b, exact, lo, hi)) << q;
    }
}

// Random hit sets of every size, clustered and spread, non-square lights,
// margins from a fraction of a cell to the whole scene (cells wholly inside
// the frustum), receivers in front of, among and behind the hits.
TEST(DepthBounds, RandomHitSetsAreConservative) {
    std::mt19937 rng(17);
    std::uniform_real_distribution<double> u(0, 1);
    for (int set = 0; set < 60; ++set) {
        Light L = TestLight();
        L.halfExtent[0] = 0.1 + u(rng);
        L.halfExtent[1] = 0.1 + u(rng);
        const size_t n = set % 6 == 0 ? 1 : size_t(std::pow(10.0, 4 * u(rng)));
        const double spread = 0.2 + 4 * u(rng), z0 = 0.5 + u(rng), dz = set % 5 == 0 ? 0 : 2 * u(rng);
        std::vector<OccluderHit> hits;
        for (size_t i = 0; i < n; ++i) {
            const double c = set % 2 ? std::floor(u(rng) * 4) / 4 : 0;  // clusters
            hits.push_back({float((u(rng) - 0.5) * spread + c), float((u(rng) - 0.5) * spread - c), float(z0 + dz * u(rng))});
        }
        const DepthBoundsMap map(L, hits);
        for (int q = 0; q < 150; ++q) {
            const double x0[2] = {(u(rng) - 0.5) * 2 * spread, (u(rng) - 0.5) * 2 * spread};
            const double d1 = z0 + (dz + 1) * 1.5 * u(rng);
            const double scale = std::pow(10.0, 3 * u(rng) - 2.5);
            const double margin[2] = {scale * (0.5 + u(rng)), scale * (0.5 + u(rng))};
            const double tol = q % 2 ? 1e-4 : 1e-6;
            double lo, hi, a = 0, b = 0;
            const bool exact = BruteBounds(L, hits, x0, d1, tol, margin, &lo, &hi);
            const bool found = map.Query(x0, d1, tol, margin, &a, &b);
            ASSERT_TRUE(Conservative(found, a, b, exact, lo, hi)) << set << " " << q;
            // The cell test's slack lies within the hits' depth range.
            if (found) {
                ASSERT_TRUE(a >= z0 - 1e-6 && b <= z0 + dz + 1e-6) << set << " " << q;
            }
        }
    }
}

TEST(DepthBounds, EdgeCases) {
    const Light L = TestLight();
    const double x0[2] = {1, -0.5}, margin[2] = {0.25, 0.5};
    double a = 0, b = 0;
    EXPECT_FALSE(DepthBoundsMap(L, {}).Query(x0, 2.0, 1e-6, margin, &a, &b));  // no hits
    // All hits behind the receiver, or on its own surface.
    const DepthBoundsMap behind(L, {{1.0f, -0.5f, 2.0f}, {0.9f, -0.4f, 3.0f}, {1.0f, -0.5f, 2.5f}});
    EXPECT_FALSE(behind.Query(x0, 2.0, 1e-6, margin, &a, &b));
    EXPECT_FALSE(behind.Query(x0, 1.0, 1e-6, margin, &a, &b));
    // A single hit: in, out by one float step, behind.
    const DepthBoundsMap single(L, {{0.875f, -0.25f, 1.0f}});
    ASSERT_TRUE(single.Query(x0, 2.0, 1e-6, margin, &a, &b));
    EXPECT_EQ(a, 1.0);
    EXPECT_EQ(b, 1.0);
    EXPECT_FALSE(single.Query(x0, 1.0, 1e-6, margin, &a, &b));  // the hit is the receiver's own surface
    // Hits exactly on the frustum's boundary count (one step outside, the
    // cell test may count them too), among others that fill their cells.
    std::vector<OccluderHit> hits = {{0.875f, -0.25f, 1.0f},
                                     {0.125f, -0.75f, 1.0f},
                                     {std::nextafter(0.875f, 1.0f), -0.25f, 0.75f},
                                     {0.5f, std::nextafter(0.25f, 1.0f), 1.25f}};
    for (int i = 0; i < 64; ++i) hits.push_back({float(3 + i % 8), float(3 + i / 8), float(0.5 + i / 64.0)});
    const DepthBoundsMap edge(L, hits);
    ASSERT_TRUE(edge.Query(x0, 2.0, 1e-6, margin, &a, &b));
    EXPECT_LE(a, 1.0);
    EXPECT_GE(b, 1.0);
    EXPECT_GE(a, 0.75);
    EXPECT_LE(b, 1.25);
    // The receiver's own depth: a hit at d1 (1 - tol) in float is its own surface.
    const float own = float(2.0 * (1 - 1e-4));
    const DepthBoundsMap near(L, {{1.0f, -0.5f, own}, {1.0f, -0.5f, std::nextafter(own, 0.0f)}});
    ASSERT_TRUE(near.Query(x0, 2.0, 1e-4, margin, &a, &b));
    EXPECT_EQ(b, double(std::nextafter(own, 0.0f)));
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

// The map's intervals against brute force: every hit in the frustum lies in
// one; they are sorted and disjoint, and span Query's bounds exactly.
TEST(DepthBounds, IntervalsHoldEveryHitAndSpanTheBounds) {
    std::mt19937 rng(29);
    std::uniform_real_distribution<double> u(0, 1);
    for (int set = 0; set < 30; ++set) {
        const Light L = TestLight();
        std::vector<OccluderHit> hits;
        const int layers = 1 + set % 4;
        for (int i = 0; i < 3000; ++i) {
            const double z = 0.5 + 0.7 * (i % layers) + 0.05 * u(rng);
            hits.push_back({float(4 * u(rng) - 2), float(4 * u(rng) - 2), float(z)});
        }
        const DepthBoundsMap map(L, hits);
        std::vector<DepthBoundsMap::Interval> iv;
        for (int q = 0; q < 60; ++q) {
            const double x0[2] = {4 * u(rng) - 2, 4 * u(rng) - 2}, d1 = 0.5 + 3.5 * u(rng);
            const double margin[2] = {0.02, 0.03};
            map.QueryIntervals(x0, d1, 1e-6, margin, &iv);
            double a = 0, b = 0;
            const bool found = map.Query(x0, d1, 1e-6, margin, &a, &b);
            ASSERT_EQ(found, !iv.empty()) << set << " " << q;
            if (!found) continue;
            EXPECT_EQ(iv.front().lo, a);
            EXPECT_EQ(iv.back().hi, b);
            for (size_t k = 1; k < iv.size(); ++k) ASSERT_LT(iv[k - 1].hi, iv[k].lo);
            for (const OccluderHit &h : hits) {
                if (!HitInFrustum(L, h, x0, d1, 1e-6, margin)) continue;
                const bool in = std::any_of(iv.begin(), iv.end(), [&](auto &i) { return h.depth >= i.lo && h.depth <= i.hi; });
                ASSERT_TRUE(in) << set << " " << q << " hit at depth " << h.depth;
            }
        }
    }
}

// Hits of two layers over the same lateral cell, the near one inside the
// frustum and the far one outside it: the far depth is not in the bounds
// (a test per cell over both depths at once took it in: the wide wedges
// and the 8-pixel steps of issue 9).
TEST(DepthBounds, FarLayerInTheSameCellStaysOut) {
    const Light L = TestLight();
    std::vector<OccluderHit> hits;
    for (int i = 0; i < 8; ++i) {
        hits.push_back({0.3f + 0.001f * i, 0.0f, 1.0f});  // in the section at depth 1 (half-size 0.38)
        hits.push_back({0.3f + 0.001f * i, 0.0f, 3.0f});  // outside the section at depth 3 (0.14)
    }
    for (int i = 0; i < 64; ++i) hits.push_back({float(5 + i % 8), float(5 + i / 8), 2.0f});  // elsewhere
    const DepthBoundsMap map(L, hits);
    const double x0[2] = {0, 0}, margin[2] = {0.02, 0.02};
    double a = 0, b = 0;
    ASSERT_TRUE(map.Query(x0, 4, 1e-6, margin, &a, &b));
    EXPECT_EQ(a, 1.0);
    EXPECT_EQ(b, 1.0);
    std::vector<DepthBoundsMap::Interval> iv;
    map.QueryIntervals(x0, 4, 1e-6, margin, &iv);
    ASSERT_EQ(iv.size(), 1u);
    EXPECT_EQ(iv[0].hi, 1.0);
}

// Grazing footprints (ClampGrazingFootprints): a footprint more than 4
// times its 3x3 neighbourhood's (lower) median is scaled down to that, both
// components alike; smooth growth, a lone receiver and pixels without a
// receiver are left as they are.
TEST(DepthBounds, GrazingFootprintsClampedToTheirNeighbours) {
    Receivers rc;
    rc.Resize(12, 8);
    for (size_t i = 0; i < rc.mask.size(); ++i) {
        rc.mask[i] = 1;
        rc.footprint[0][i] = 0.03f;
        rc.footprint[1][i] = 0.02f;
    }
    auto at = [&](uint32_t x, uint32_t y) { return size_t(y) * rc.width + x; };
    // A spike inside a surface: 1.5 among 0.03 (the larger components).
    rc.footprint[0][at(2, 2)] = 0.5f;
    rc.footprint[1][at(2, 2)] = 1.5f;
    // A spike at a silhouette: two receivers in the top right corner.
    for (uint32_t x = 8; x < 12; ++x)
        for (uint32_t y = 0; y < 2; ++y) rc.mask[at(x, y)] = 0;
    rc.mask[at(10, 0)] = rc.mask[at(11, 0)] = 1;
    rc.footprint[0][at(11, 0)] = 2.0f;
    // A lone receiver with a large footprint: nothing to compare with.
    for (uint32_t x = 8; x < 11; ++x)
        for (uint32_t y = 3; y < 6; ++y) rc.mask[at(x, y)] = 0;
    rc.mask[at(9, 4)] = 1;
    rc.footprint[0][at(9, 4)] = 9.0f;
    // Smooth growth over the bottom two rows, 1.5 times per pixel (a
    // surface that turns away from the camera).
    for (uint32_t x = 0; x < 12; ++x)
        for (uint32_t y = 6; y < 8; ++y) rc.footprint[0][at(x, y)] = float(0.03 * std::pow(1.5, x));
    std::vector<float> out[2];
    ClampGrazingFootprints(rc, out);
    ASSERT_EQ(out[0].size(), rc.mask.size());
    ASSERT_EQ(out[1].size(), rc.mask.size());
    const double scale = 4 * 0.03 / 1.5;  // kGrazingFootprintRatio times the median, over the larger
    EXPECT_NEAR(out[0][at(2, 2)], 0.5 * scale, 1e-6);
    EXPECT_NEAR(out[1][at(2, 2)], 1.5 * scale, 1e-6);
    EXPECT_NEAR(out[0][at(11, 0)], 4 * 0.03, 1e-6);  // the lower median of two: 0.03
    EXPECT_NEAR(out[1][at(11, 0)], 0.02 * 4 * 0.03 / 2.0, 1e-7);
    for (size_t i = 0; i < rc.mask.size(); ++i) {
        if (i == at(2, 2) || i == at(11, 0)) continue;
        EXPECT_EQ(out[0][i], rc.footprint[0][i]) << "pixel " << i;
        EXPECT_EQ(out[1][i], rc.footprint[1][i]) << "pixel " << i;
    }
    // Clamping the clamped changes nothing here.
    Receivers again = rc;
    again.footprint[0] = out[0];
    again.footprint[1] = out[1];
    std::vector<float> twice[2];
    ClampGrazingFootprints(again, twice);
    EXPECT_EQ(twice[0], out[0]);
    EXPECT_EQ(twice[1], out[1]);
}
