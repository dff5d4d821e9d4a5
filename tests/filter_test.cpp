// The reconstruction math against brute force (METHOD.md section 6):
// flatland scenes (occluders that are infinite strips along the light's
// second axis) where visibility and the exact V are computed analytically,
// sampled with the sampler's own stratification, then run through the real
// builddb and reconstruct code. These pin every sign and scale of the
// sheared filter.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <random>
#include <vector>

#include "build.h"
#include "detect.h"
#include "estimator.h"
#include "filtershape.h"
#include "gatherindex.h"
#include "lattice.h"
#include "nearfield.h"
#include "pixelplan.h"
#include "raydb.h"
#include "reconstruct.h"
#include "sequence.h"

namespace {

using namespace slf;

struct Segment {
    double depth, lo, hi;  // blocks lateral x1 in [lo, hi] at this depth
};

// A flatland world: light at the origin facing +z, receivers on the plane at
// depth d1, occluders are strips x1 in [lo, hi] at some depth, unbounded in x2.
struct Flatland {
    Light light;
    double d1 = 4;
    uint32_t width = 240, height = 8;
    double xLo = -2, xHi = 2;
    std::vector<Segment> segments;
    // Periodic pattern instead of segments (parallel-plane case): bars of
    // width barWidth every period, at depth periodicDepth.
    double period = 0, barWidth = 0, periodicDepth = 0;

    Flatland(LightShape shape, LightProfile profile) {
        light.centre = {0, 0, 0};
        light.e1 = {1, 0, 0};
        light.e2 = {0, 1, 0};
        light.n = {0, 0, 1};
        light.shape = shape;
        light.profile = profile;
        light.halfExtent[0] = light.halfExtent[1] = 0.5;
        light.sigma = profile == LightProfile::Gaussian ? 0.25 : 0;
    }

    double PixelX(uint32_t i) const { return xLo + (i + 0.5) * (xHi - xLo) / width; }
    double PixelY(uint32_t j) const { return (j + 0.5 - height / 2.0) * (xHi - xLo) / width; }
    double Footprint() const { return (xHi - xLo) / width; }

    // Depth of the blocking hit nearest the light on the ray from the
    // receiver at lateral x to the light point y, or -1.
    double FirstHit(double x, double y) const {
        double best = -1;
        for (const Segment &s : segments) {
            const double u = y + (x - y) * s.depth / d1;
            if (u >= s.lo && u <= s.hi && (best < 0 || s.depth < best)) best = s.depth;
        }
        if (period > 0) {
            const double u = y + (x - y) * periodicDepth / d1;
            const double m = u - period * std::floor(u / period);
            if (m < barWidth && (best < 0 || periodicDepth < best)) best = periodicDepth;
        }
        return best;
    }

    // Exact V by dense quadrature over y1 (the strips make y2 irrelevant
    // except through the profile, which is separable for a rectangle).
    double ExactV(double x) const {
        const int n = 20000;
        double num = 0, den = 0;
        const double a = light.halfExtent[0];
        for (int k = 0; k < n; ++k) {
            const double y = -a + (k + 0.5) * 2 * a / n;
            const double w = light.profile == LightProfile::Gaussian ? std::exp(-y * y / (2 * light.sigma * light.sigma)) : 1;
            den += w;
            if (FirstHit(x, y) < 0) num += w;
        }
        return num / den;
    }

    Receivers MakeReceivers() const {
        Receivers rc;
        rc.Resize(width, height);
        rc.light = light;
        for (uint32_t j = 0; j < height; ++j)
            for (uint32_t i = 0; i < width; ++i) {
                const size_t p = size_t(j) * width + i;
                rc.mask[p] = 1;
                rc.P[0][p] = float(PixelX(i));
                rc.P[1][p] = float(PixelY(j));
                rc.P[2][p] = float(d1);
                rc.N[2][p] = -1;
                for (int k = 0; k < 3; ++k) rc.albedo[k][p] = 0.5f;
                rc.footprint[0][p] = rc.footprint[1][p] = float(Footprint());
            }
        return rc;
    }

    SampleRecord Trace(uint32_t pixel, double x1, double x2, double u, double v) const {
        double y1, y2;
        WarpToLight(light, u, v, &y1, &y2);
        const double hit = FirstHit(x1, y1);
        return {pixel, float(x1), float(x2), float(d1), float(y1), float(y2), hit < 0 ? kUnoccluded : float(hit)};
    }

    // Sparse samples with the sampler's image-wide stratification.
    SampleFile Sparse(double spp, uint32_t seed) const {
        SampleFile sf;
        sf.header.width = width;
        sf.header.height = height;
        sf.header.light = light;
        for (uint32_t j = 0; j < height; ++j)
            for (uint32_t i = 0; i < width; ++i) {
                uint64_t first;
                uint32_t count;
                SparseShare(MortonIndex(i, j), spp, &first, &count);
                for (uint32_t k = 0; k < count; ++k) {
                    double u, v;
                    SobolPoint2D(uint32_t(first + k), seed, &u, &v);
                    sf.records.push_back(Trace(j * width + i, PixelX(i), PixelY(j), u, v));
                }
            }
        sf.header.count = sf.records.size();
        return sf;
    }

    // Stratified Monte Carlo with n rays per pixel, as `sample --mc`.
    std::vector<double> MonteCarlo(uint32_t n, uint32_t seed) const {
        std::vector<double> V(size_t(width) * height);
        for (uint32_t j = 0; j < height; ++j)
            for (uint32_t i = 0; i < width; ++i) {
                const uint32_t pixel = j * width + i;
                double num = 0, den = 0;
                for (uint32_t k = 0; k < n; ++k) {
                    double u, v, y1, y2;
                    SobolPoint2D(k, Hash32(pixel ^ Hash32(seed)), &u, &v);
                    WarpToLight(light, u, v, &y1, &y2);
                    const double w = light.Profile(y1, y2);
                    den += w;
                    if (FirstHit(PixelX(i), y1) < 0) num += w;
                }
                V[pixel] = den > 0 ? num / den : 0;
            }
        return V;
    }
};

std::unique_ptr<RayDatabase> MakeDatabase(const SampleFile &sf) {
    RayDbContent content = BuildRayDatabase(sf, BuildOptions());
    return RayDatabase::FromBytes(EncodeRayDatabase(content), "flatland");
}

struct Errors {
    double rmse = 0, maxAbs = 0;
};

template <typename Get>
Errors ErrorsAgainstExact(const Flatland &f, Get get) {
    Errors e;
    double sum = 0;
    size_t n = 0;
    for (uint32_t i = 0; i < f.width; ++i) {
        const double exact = f.ExactV(f.PixelX(i));
        for (uint32_t j = 0; j < f.height; ++j) {
            const double d = get(j * f.width + i) - exact;
            sum += d * d;
            e.maxAbs = std::max(e.maxAbs, std::fabs(d));
            ++n;
        }
    }
    e.rmse = std::sqrt(sum / n);
    return e;
}

void AddRandomSegments(Flatland &f, int count, double depthLo, double depthHi, uint32_t seed) {
    std::mt19937 rng(seed);
    std::uniform_real_distribution<double> u(0, 1);
    for (int i = 0; i < count; ++i) {
        const double depth = depthLo + (depthHi - depthLo) * u(rng);
        const double c = -3 + 6 * u(rng), w = 0.03 + 0.2 * u(rng);
        f.segments.push_back({depth, c - w / 2, c + w / 2});
    }
}

struct Result {
    Errors ours, mc16;
    ReconstructStats stats;
};

// The parallel-plane case (Soler-Sillion): bars 0.12 wide every 0.3 at depth
// 2, a rectangle light; V is the pattern convolved with the scaled light.
Flatland ParallelPlane(LightProfile profile) {
    Flatland f(LightShape::Rectangle, profile);
    f.period = 0.3;
    f.barWidth = 0.12;
    f.periodicDepth = 2.0;
    return f;
}

Result RunFlatland(const Flatland &f, double spp, const ReconstructParams &params) {
    auto db = MakeDatabase(f.Sparse(spp, 7));
    Receivers rc = f.MakeReceivers();
    Result r;
    ReconstructOutput out = Reconstruct(*db, rc, params, DetectParams(), &r.stats);
    for (float v : out.V) EXPECT_TRUE(std::isfinite(v) && v >= 0 && v <= 1);
    r.ours = ErrorsAgainstExact(f, [&](size_t p) { return double(out.V[p]); });
    std::vector<double> mc = f.MonteCarlo(16, 3);
    r.mc16 = ErrorsAgainstExact(f, [&](size_t p) { return mc[p]; });
    return r;
}

// Random occluder segments in a depth band (the paper's Fig. 7).
TEST(FilterFlatland, RandomSegmentsBeatMonteCarlo16) {
    for (LightProfile profile : {LightProfile::Uniform, LightProfile::Gaussian}) {
        Flatland f(LightShape::Rectangle, profile);
        AddRandomSegments(f, 40, 1.6, 2.4, 11);
        ReconstructParams params;
        params.localBounds = false;  // the flatland check of the wedge itself
        // Flatland's best bandlimit (DISABLED_BandlimitScan): one axis of
        // filtering leaves more samples per filter than in 3D.
        params.shape.bandlimit = 4;
        Result r = RunFlatland(f, 1, params);
        SCOPED_TRACE(profile == LightProfile::Uniform ? "uniform light" : "gaussian light");
        printf("flatland %s: ours rmse %.4f max %.4f, MC16 rmse %.4f max %.4f, %.0f samples per filter\n",
               profile == LightProfile::Uniform ? "uniform" : "gaussian", r.ours.rmse, r.ours.maxAbs, r.mc16.rmse,
               r.mc16.maxAbs, double(r.stats.inside) / r.stats.pixels);
        EXPECT_LT(r.ours.rmse, 0.8 * r.mc16.rmse);
        EXPECT_LT(r.ours.rmse, 0.035);
    }
}

// Tiles share one candidate buffer; the result must be the same as every
// pixel gathering alone (the tile's box test only drops records no filter
// of the tile wants).
TEST(FilterTiles, SharedGatherEqualsPerPixel) {
    Flatland f(LightShape::Disc, LightProfile::Gaussian);
    AddRandomSegments(f, 40, 1.6, 2.4, 11);
    f.height = 24;
    auto db = MakeDatabase(f.Sparse(1, 7));
    Receivers rc = f.MakeReceivers();
    ReconstructParams alone, shared;
    alone.gather.tileSize = 1;
    alone.gather.maxCandidates = shared.gather.maxCandidates = 0;
    // The gather's sharing; a tile's plane table (FilterTables) holds the
    // tile's samples, not each filter's own.
    alone.estimator.planeTables = shared.estimator.planeTables = false;
    shared.gather.tileSize = 8;
    ReconstructStats sa, ss;
    ReconstructOutput a = Reconstruct(*db, rc, alone, DetectParams(), &sa);
    ReconstructOutput b = Reconstruct(*db, rc, shared, DetectParams(), &ss);
    ASSERT_EQ(a.V.size(), b.V.size());
    double worst = 0;
    for (size_t i = 0; i < a.V.size(); ++i) worst = std::max(worst, double(std::fabs(a.V[i] - b.V[i])));
    EXPECT_LT(worst, 1e-6);
    EXPECT_EQ(sa.inside, ss.inside);  // the same samples, gathered once per tile
    EXPECT_LT(ss.read, sa.read);
}

// The gather index (GatherGrid over lateral position at a reference depth,
// per light cell) must hand every filter each record that can lie inside
// it, whatever grid the hints choose and wherever the filter's depth is
// against the reference: each filter's estimate and sample count equal
// those over every record of the database.
// Three rays per pixel of 32 x 32 with receivers anywhere in [-2, 2]^2 at
// depths 1 to 6, half of them blocked, from a disc light of radius 0.5.
SampleFile ScatteredRays(const Light &light, uint32_t seed) {
    SampleFile sf;
    sf.header.width = 32;
    sf.header.height = 32;
    sf.header.light = light;
    std::mt19937 rng(seed);
    std::uniform_real_distribution<double> u(0, 1);
    for (uint32_t p = 0; p < 32 * 32; ++p)
        for (int k = 0; k < 3; ++k) {
            SampleRecord r;
            r.pixel = p;
            r.x1 = float(-2 + 4 * u(rng));
            r.x2 = float(-2 + 4 * u(rng));
            r.d1 = float(1 + 5 * u(rng));  // receivers at depths 1 to 6
            const double rho = 0.5 * std::sqrt(u(rng)), phi = 2 * M_PI * u(rng);
            r.y1 = float(rho * std::cos(phi));
            r.y2 = float(rho * std::sin(phi));
            r.d2 = u(rng) < 0.5 ? float(0.9 * r.d1 * u(rng)) : -1.0f;
            sf.records.push_back(r);
        }
    sf.header.count = sf.records.size();
    return sf;
}

// A filter over ScatteredRays' receivers, its footprint fpMin to fpMin +
// 0.2 on each axis, shaped for occluders in [thin d2max, d2max] (q.d2min is
// left at 0; thin: the layer's near end, as a fraction of d2max).
FilterQuery ScatteredQuery(std::mt19937 &rng, const Light &light, const ShapeParams &shape, double fpMin,
                           double thin = 0.5) {
    std::uniform_real_distribution<double> u(0, 1);
    FilterQuery q;
    q.x0[0] = -1.5 + 3 * u(rng);
    q.x0[1] = -1.5 + 3 * u(rng);
    q.d1 = 1 + 5 * u(rng);
    q.ownTolerance = 1e-4;
    q.d2max = 0.9 * q.d1 * u(rng);
    const double fp[2] = {fpMin + 0.2 * u(rng), fpMin + 0.2 * u(rng)};
    q.shape = ComputeFilterShape(q.d1, fp, thin * q.d2max, q.d2max, light, shape);
    return q;
}

// Every record of the index, as a tile's candidates.
CandidateBuffer EveryRecord(const GatherContext &ctx) {
    VisitRanges all;
    for (int k = 0; k < 2; ++k)
        for (uint32_t l = 0; l < kGatherMaxLightCells; ++l) {
            all.any[k][l] = l < ctx.grid.lightN[k];
            all.lo[k][l] = 0;
            all.hi[k][l] = ctx.grid.pN[k] - 1;
        }
    CandidateBuffer everything;
    CollectCandidates(ctx, all, nullptr, &everything);
    return everything;
}

// perPixel records for each of 64 x 64 pixels, receivers at depth d1 with
// lateral positions in [-xHalf, xHalf], light points uniform on the light,
// 80% of them blocked at a depth uniform in [d2lo, d2hi].
SampleFile LayerRecords(const Light &light, uint32_t seed, int perPixel, double xHalf, double d1, double d2lo,
                        double d2hi) {
    SampleFile sf;
    sf.header.width = sf.header.height = 64;
    sf.header.light = light;
    std::mt19937 rng(seed);
    std::uniform_real_distribution<double> u(0, 1);
    const double a = light.halfExtent[0];
    for (uint32_t p = 0; p < 64 * 64; ++p)
        for (int k = 0; k < perPixel; ++k) {
            SampleRecord r;
            r.pixel = p;
            r.x1 = float(xHalf * (2 * u(rng) - 1));
            r.x2 = float(xHalf * (2 * u(rng) - 1));
            r.d1 = float(d1);
            if (light.shape == LightShape::Disc) {
                const double rho = a * std::sqrt(u(rng)), phi = 2 * M_PI * u(rng);
                r.y1 = float(rho * std::cos(phi));
                r.y2 = float(rho * std::sin(phi));
            } else {
                r.y1 = float(a * (2 * u(rng) - 1));
                r.y2 = float(light.halfExtent[1] * (2 * u(rng) - 1));
            }
            r.d2 = u(rng) < 0.8 ? float(d2lo + (d2hi - d2lo) * u(rng)) : -1.0f;
            sf.records.push_back(r);
        }
    sf.header.count = sf.records.size();
    return sf;
}


// A filter at lateral x0 = (x, y) on a receiver at depth d1 whose occluders
// lie in [d2min, d2max] (one layer), shaped by ComputeFilterShape.
FilterQuery LayerQuery(double x, double y, double d1, double d2min, double d2max, const double fp[2],
                       const Light &light, const ShapeParams &shape) {
    FilterQuery q;
    q.x0[0] = x;
    q.x0[1] = y;
    q.d1 = d1;
    q.ownTolerance = 1e-4;
    q.d2min = d2min;
    q.d2max = d2max;
    q.shape = ComputeFilterShape(d1, fp, d2min, d2max, light, shape);
    return q;
}

TEST(FilterTiles, GatherIndexMissesNoRecord) {
    Flatland f(LightShape::Disc, LightProfile::Gaussian);
    std::mt19937 rng(5);
    auto db = MakeDatabase(ScatteredRays(f.light, 5));
    const RayDbHeader &h = db->Header();
    // Hints that choose coarse and fine light cells and cells.
    std::vector<std::vector<GatherHint>> hintSets(3);
    for (double d1 : {3.0, 3.1}) hintSets[0].push_back({d1, {0.01, 0.01}});
    for (double d1 : {1.0, 6.0}) hintSets[1].push_back({d1, {0.5, 0.2}});
    for (double d1 : {1.2, 2.0, 5.5}) hintSets[2].push_back({d1, {0.05, 0.3}});
    std::vector<uint64_t> cellsSeen;
    int ownDepthTrials = 0;
    for (uint32_t lightCells : {1u, 2u, 4u, 8u})
    for (const auto &hints : hintSets) {
        const GatherContext ctx(*db, hints, lightCells);
        ASSERT_EQ(ctx.grid.lightN[0], lightCells);
        cellsSeen.push_back(ctx.grid.CellCount() / lightCells / lightCells);
        const CandidateBuffer everything = EveryRecord(ctx);
        ASSERT_EQ(everything.Size(), h.indexedCount);
        ReconstructParams params;
        params.shape.bandlimit = 1.5;
        params.localBounds = false;
        ShapeParams ownDepth = params.shape;
        ownDepth.ownDepthSpread = 10;
        for (int trial = 0; trial < 300; ++trial) {
            // A third of them with blocked records that take the shear of
            // their own depth (FilterShape::ownDepth; here on wide layers, so
            // that the shears differ much): their range of shears must be
            // pruned with, not the mean.
            FilterQuery q = ScatteredQuery(rng, h.light, trial % 3 ? params.shape : ownDepth, 0.01);
            if (!q.shape.useFilter) continue;
            if (q.shape.ownDepth) {
                q.d2min = 0.5 * q.d2max;
                ++ownDepthTrials;
            }
            CandidateBuffer indexed;
            CollectCandidates(ctx, ComputeVisitRanges(ctx, q), nullptr, &indexed);
            double vIndexed = -1, vAll = -1;
            GatherStats sIndexed, sAll;
            const bool hIndexed = EvaluateFilter(ctx, indexed, q, 1.0, params.estimator, &vIndexed, &sIndexed);
            const bool hAll = EvaluateFilter(ctx, everything, q, 1.0, params.estimator, &vAll, &sAll);
            ASSERT_EQ(hIndexed, hAll) << "trial " << trial;
            ASSERT_EQ(sIndexed.inside, sAll.inside) << "trial " << trial << " d1 " << q.d1;
            if (hAll) {
                EXPECT_NEAR(vIndexed, vAll, 1e-12) << "trial " << trial;
            }
            EXPECT_LE(indexed.Size(), everything.Size());
        }
    }
    EXPECT_GT(ownDepthTrials, 500) << "the set-up: thin layers";
    // The hints did choose cells of different sizes.
    EXPECT_NE(*std::min_element(cellsSeen.begin(), cellsSeen.end()),
              *std::max_element(cellsSeen.begin(), cellsSeen.end()));
}

// A filter whose blocked samples take the shear of their own depth
// (FilterShape::ownDepth) reaches records that the layer's mean shear would
// put off the light: the gather index must prune with the smallest shear a
// sample takes (FilterShape::shearLo), so that the index misses none of
// them. Records dense enough that the index's cells are finer than the
// difference, every one blocked at the layer's near end (its smallest
// shear), against a scan of every record.
TEST(FilterTiles, OwnDepthFiltersPruneWithTheirSmallestShear) {
    Flatland f(LightShape::Disc, LightProfile::Gaussian);
    std::mt19937 rng(9);
    std::uniform_real_distribution<double> u(0, 1);
    const double d1 = 4, d2min = 2, d2max = 2.6;
    auto db = MakeDatabase(LayerRecords(f.light, 9, 8, 1.0, d1, d2min, d2min));
    ShapeParams shape;
    shape.bandlimit = 0.5;
    shape.ownDepthSpread = 10;  // the layer spans 60% of its mean shear
    const double fp[2] = {0.02, 0.02};
    uint64_t missedByMean = 0;
    for (uint32_t lightCells : {2u, 4u, 8u}) {
        const std::vector<GatherHint> hints{{d1, {0.3, 0.3}}};
        const GatherContext ctx(*db, hints, lightCells);
        const CandidateBuffer everything = EveryRecord(ctx);
        for (int trial = 0; trial < 20; ++trial) {
            const double x = -0.5 + u(rng), y = -0.5 + u(rng);
            const FilterQuery q = LayerQuery(x, y, d1, d2min, d2max, fp, f.light, shape);
            ASSERT_TRUE(q.shape.ownDepth);
            ASSERT_LT(q.shape.shearLo[0], q.shape.shear[0]);
            CandidateBuffer indexed;
            CollectCandidates(ctx, ComputeVisitRanges(ctx, q), nullptr, &indexed);
            EstimatorParams est;
            double vIndexed = -1, vAll = -1;
            GatherStats sIndexed, sAll;
            EvaluateFilter(ctx, indexed, q, 1.0, est, &vIndexed, &sIndexed);
            EvaluateFilter(ctx, everything, q, 1.0, est, &vAll, &sAll);
            ASSERT_EQ(sIndexed.inside, sAll.inside) << lightCells << " light cells, trial " << trial;
            EXPECT_NEAR(vIndexed, vAll, 1e-12);
            // The set-up: the mean shear alone would have missed some.
            FilterQuery mean = q;
            for (int k = 0; k < 2; ++k) mean.shape.shearLo[k] = mean.shape.shear[k];
            CandidateBuffer meanIndexed;
            CollectCandidates(ctx, ComputeVisitRanges(ctx, mean), nullptr, &meanIndexed);
            GatherStats sMean;
            double vMean = -1;
            EvaluateFilter(ctx, meanIndexed, q, 1.0, est, &vMean, &sMean);
            missedByMean += sAll.inside - sMean.inside;
        }
    }
    EXPECT_GT(missedByMean, 0u) << "the set-up: records only the smallest shear keeps";
}

// The kernel's own-depth shear (s(d2) = d2 / (d1 - d2) to second order,
// estimator.cpp) against the exact one: every record's weight and light
// cell computed here in double with the division, summed per cell of the
// fine partition, against EvaluateFilter's sums. A thin layer at the
// largest default spread (9% of its mean shear), a wide box, a uniform
// rectangle light. The mean shear (no own depths) puts many blocked records
// in other cells; the second-order one next to none.
TEST(FilterTiles, OwnDepthShearMatchesTheExactShear) {
    Flatland f(LightShape::Rectangle, LightProfile::Uniform);
    const double d1 = 4, d2min = 2.0, d2max = 2.09;
    auto db = MakeDatabase(LayerRecords(f.light, 13, 4, 0.6, d1, d2min, d2max));
    const GatherContext ctx(*db);
    const CandidateBuffer c = EveryRecord(ctx);
    ShapeParams shape;
    shape.bandlimit = 0.5;
    const double fp[2] = {0.02, 0.02};
    const FilterQuery q = LayerQuery(0, 0, d1, d2min, d2max, fp, f.light, shape);
    ASSERT_TRUE(q.shape.ownDepth);
    const double a = f.light.halfExtent[0];
    // The exact sums per fine cell.
    std::vector<double> exact(kFineStrata * kFineStrata, 0.0);
    const size_t n = c.Prefix(1.0);
    for (size_t j = 0; j < n; ++j) {
        const double d2 = c.d2[j], v[2] = {c.v1[j], c.v2[j]}, y[2] = {c.y1[j], c.y2[j]};
        const bool inLayer = d2 >= d2min && d2 <= d2max;
        bool in = c.d1[j] >= d2max && (d2 < 0 || d2 >= d2min);
        int cell[2];
        for (int k = 0; k < 2; ++k) {
            const double dx = y[k] + v[k] * d1 - q.x0[k];
            const double s = inLayer ? std::clamp(d2 / (d1 - d2), q.shape.shearLo[k], q.shape.shearHi[k])
                                     : q.shape.shear[k];
            const double yp = y[k] + s * dx;
            in = in && std::fabs(dx) <= q.shape.halfWidth[k] && std::fabs(yp) <= a;
            cell[k] = std::clamp(int((yp + a) * kFineStrata / (2 * a)), 0, kFineStrata - 1);
        }
        if (in) exact[cell[1] * kFineStrata + cell[0]] += c.w[j];
    }
    auto mismatch = [&](const FilterQuery &query) {
        FilterCells cells;
        double V;
        GatherStats st;
        EXPECT_TRUE(EvaluateFilter(ctx, c, query, 1.0, EstimatorParams(), &V, &st, &cells));
        double diff = 0, total = 0;
        for (int i = 0; i < kFineStrata * kFineStrata; ++i) diff += std::fabs(cells.w[i] - exact[i]), total += exact[i];
        return 0.5 * diff / total;
    };
    FilterQuery mean = q;
    ShapeParams paper = shape;
    paper.ownDepthSpread = 0;
    mean.shape = ComputeFilterShape(d1, fp, d2min, d2max, f.light, paper);
    const double own = mismatch(q), meanShear = mismatch(mean);
    printf("weight in other light cells than the exact shear's: own depth %.5f, mean shear %.5f\n", own, meanShear);
    EXPECT_GT(meanShear, 0.05) << "the set-up: the shear matters";
    // Measured 0.00000; the first order alone gives 0.0030, the second
    // order's sign flipped 0.0058.
    EXPECT_LT(own, 0.0005);
}

// How the gather index is laid out changes no filter's subset: the record
// cap counts in the cells of its own reference grid (CapRecordCount), so
// an index on other light cells keeps each filter's kept fraction, and with
// it the estimate and the sample count. (Counted on the index's own cells,
// as before, a finer index kept more: foliage 1024x1024, 1 spp, 1983
// samples per filter on 2 x 2 light cells, 1413 on 8 x 8.)
TEST(FilterTiles, IndexLayoutChangesNoSubset) {
    Flatland f(LightShape::Disc, LightProfile::Gaussian);
    auto db = MakeDatabase(ScatteredRays(f.light, 9));
    std::vector<GatherHint> hints;
    for (double d1 : {1.2, 2.0, 5.5}) hints.push_back({d1, {0.05, 0.3}});
    const GatherContext reference(*db, hints);
    std::mt19937 rng(13);
    ReconstructParams params;
    params.shape.bandlimit = 1.5;
    constexpr uint64_t kCap = 24;  // below most filters' counts: a subset by rank
    std::vector<FilterQuery> queries;
    while (queries.size() < 200) {
        FilterQuery q = ScatteredQuery(rng, db->Header().light, params.shape, 0.05);
        q.d2min = 0.5 * q.d2max;
        if (q.shape.useFilter) queries.push_back(q);
    }
    auto evaluate = [&](const GatherContext &ctx, const FilterQuery &q, double *keep, double *V, GatherStats *st) {
        const VisitRanges r = ComputeVisitRanges(ctx, q);
        *keep = KeepFraction(CapRecordCount(ctx, q, r), kCap);
        CandidateBuffer c;
        CollectCandidates(ctx, r, nullptr, &c);
        return EvaluateFilter(ctx, c, q, *keep, params.estimator, V, st);
    };
    int subsets = 0, layouts = 0;
    for (uint32_t lightCells : {1u, 2u, 4u, 8u}) {
        const GatherContext ctx(*db, hints, lightCells);
        ASSERT_EQ(ctx.grid.lightN[0], lightCells);
        layouts += ctx.grid.lightN[0] != reference.grid.lightN[0] || ctx.grid.pN[0] != reference.grid.pN[0];
        for (const FilterQuery &q : queries) {
            double keepA, keepB, vA = -1, vB = -1;
            GatherStats sA, sB;
            const bool hA = evaluate(reference, q, &keepA, &vA, &sA);
            const bool hB = evaluate(ctx, q, &keepB, &vB, &sB);
            ASSERT_EQ(keepA, keepB) << lightCells << " light cells";
            ASSERT_EQ(hA, hB);
            ASSERT_EQ(sA.inside, sB.inside) << lightCells << " light cells";
            if (hA) {
                EXPECT_NEAR(vA, vB, 1e-12);
            }
            subsets += keepA < 1;
        }
    }
    // Other layouts were tried, and most filters kept a subset.
    EXPECT_GE(layouts, 3);
    EXPECT_GT(subsets, 400);
}

// Four rays per pixel of a 32 x 32 image, receivers 3 to 3.5 deep, 60%
// blocked between 0.3 and 0.9 of their depth: the tile tests' database.
SampleFile TileTestSamples(const Light &light, std::mt19937 &rng) {
    std::uniform_real_distribution<double> u(0, 1);
    SampleFile sf;
    sf.header.width = 32;
    sf.header.height = 32;
    sf.header.light = light;
    for (uint32_t p = 0; p < 32 * 32; ++p)
        for (int k = 0; k < 4; ++k) {
            SampleRecord r;
            r.pixel = p;
            r.x1 = float(-1 + 2 * u(rng));
            r.x2 = float(-1 + 2 * u(rng));
            r.d1 = float(3 + 0.5 * u(rng));
            const double rho = 0.5 * std::sqrt(u(rng)), phi = 2 * M_PI * u(rng);
            r.y1 = float(rho * std::cos(phi));
            r.y2 = float(rho * std::sin(phi));
            r.d2 = u(rng) < 0.6 ? float(r.d1 * (0.3 + 0.6 * u(rng))) : -1.0f;
            sf.records.push_back(r);
        }
    sf.header.count = sf.records.size();
    return sf;
}

// A receiver of a tile around (cx, cy) of TileTestSamples' database: within
// 0.05 of it laterally, 3 to 3.5 deep (its bounds and shape the caller's).
FilterQuery TileTestReceiver(double cx, double cy, std::mt19937 &rng) {
    std::uniform_real_distribution<double> u(0, 1);
    FilterQuery q;
    q.x0[0] = cx + 0.05 * u(rng);
    q.x0[1] = cy + 0.05 * u(rng);
    q.d1 = 3 + 0.5 * u(rng);
    q.ownTolerance = 1e-4;
    return q;
}

// A depth layer's filters select their candidates from their tile's buffer
// (SelectCandidates, with the layer's bounds: box, shears on the light,
// blocked before the layer): every filter of the layer must find each
// record it holds, in the rank order its kept prefix reads, so its estimate
// and count equal those over the tile's whole buffer.
TEST(FilterTiles, LayerSelectionMissesNoRecord) {
    Flatland f(LightShape::Disc, LightProfile::Gaussian);
    std::mt19937 rng(9);
    std::uniform_real_distribution<double> u(0, 1);
    auto db = MakeDatabase(TileTestSamples(f.light, rng));
    const RayDbHeader &h = db->Header();
    const GatherContext ctx(*db, {{3.2, {0.3, 0.3}}});
    ReconstructParams params;
    params.shape.bandlimit = 1.5;
    size_t dropped = 0, kept = 0, estimated = 0;
    for (int trial = 0; trial < 60; ++trial) {
        // A tile: receivers close together, each with a front layer and a
        // back one (blocked before it: left out).
        const double cx = -0.5 + u(rng), cy = -0.5 + u(rng), keepFraction = trial % 2 ? 1.0 : 0.5;
        std::vector<FilterQuery> front, back;
        for (int m = 0; m < 6; ++m) {
            FilterQuery q = TileTestReceiver(cx, cy, rng);
            const double fp[2] = {0.02, 0.02}, lo = q.d1 * 0.3, mid = q.d1 * (0.5 + 0.2 * u(rng)), hi = q.d1 * 0.9;
            q.d2min = lo, q.d2max = mid;
            q.shape = ComputeFilterShape(q.d1, fp, lo, mid, h.light, params.shape);
            front.push_back(q);
            q.d2min = mid, q.d2max = hi;
            q.shape = ComputeFilterShape(q.d1, fp, mid, hi, h.light, params.shape);
            back.push_back(q);
        }
        VisitRanges merged = ComputeVisitRanges(ctx, front[0]);
        TileBounds tile = BoundsOf(front[0], keepFraction);
        for (const auto *layer : {&front, &back})
            for (const FilterQuery &q : *layer) {
                MergeVisitRanges(&merged, ComputeVisitRanges(ctx, q), ctx.grid);
                MergeTileBounds(&tile, BoundsOf(q, keepFraction));
            }
        CandidateBuffer buffer, selected;
        CollectCandidates(ctx, merged, &tile, &buffer);
        for (const auto *layer : {&front, &back}) {
            TileBounds layerBounds = BoundsOf((*layer)[0], keepFraction);
            for (const FilterQuery &q : *layer) MergeTileBounds(&layerBounds, BoundsOf(q, keepFraction));
            SelectCandidates(ctx, buffer, layerBounds, &selected);
            dropped += buffer.Prefix(keepFraction) - selected.Size();
            kept += selected.Size();
            for (const FilterQuery &q : *layer) {
                double vAll = -1, vSelected = -1;
                GatherStats sAll, sSelected;
                const bool hAll = EvaluateFilter(ctx, buffer, q, keepFraction, params.estimator, &vAll, &sAll);
                const bool hSel =
                    EvaluateFilter(ctx, selected, q, keepFraction, params.estimator, &vSelected, &sSelected);
                ASSERT_EQ(hAll, hSel) << "trial " << trial;
                ASSERT_EQ(sAll.inside, sSelected.inside) << "trial " << trial;
                if (hAll) {
                    EXPECT_NEAR(vAll, vSelected, 1e-12) << "trial " << trial;
                    ++estimated;
                }
            }
        }
    }
    // The selections did leave records out, and filters had samples (the
    // test is not vacuous).
    EXPECT_GT(dropped, kept / 4);
    EXPECT_GT(estimated, 500u);
}

// CollectCandidates' AVX-512 loop (8 records at a time, compressed) and its
// scalar loop give the same buffer, bit for bit: the same candidates in the
// same order, the same rank buckets, for tiles that keep all or a subset
// of their records and without tile bounds; and so do SelectCandidates'
// two loops, selecting one filter's candidates from a tile's buffer.
// Skipped where the CPU has no AVX-512 (the scalar loops then run).
// Two candidate buffers hold the same candidates, bit for bit, in the same
// order and rank buckets.
::testing::AssertionResult SameCandidates(const CandidateBuffer &a, const CandidateBuffer &b) {
    if (a.size != b.size || a.sorted != b.sorted)
        return ::testing::AssertionFailure() << "sizes " << a.size << " and " << b.size;
    for (int k = 0; k <= kRankBuckets; ++k)
        if (a.bucketStart[k] != b.bucketStart[k]) return ::testing::AssertionFailure() << "rank bucket " << k;
    const std::vector<float> CandidateBuffer::*arrays[8] = {&CandidateBuffer::v1, &CandidateBuffer::v2,
                                                            &CandidateBuffer::y1, &CandidateBuffer::y2,
                                                            &CandidateBuffer::d1, &CandidateBuffer::d2,
                                                            &CandidateBuffer::w,  &CandidateBuffer::rank};
    for (const auto array : arrays)
        if (a.size > 0 && std::memcmp((a.*array).data(), (b.*array).data(), a.size * sizeof(float)) != 0)
            return ::testing::AssertionFailure() << "an array differs";
    return ::testing::AssertionSuccess();
}

TEST(FilterTiles, CollectionLoopsAgree) {
    if (!(__builtin_cpu_supports("avx512f") && __builtin_cpu_supports("avx512vl")))
        GTEST_SKIP() << "no AVX-512 on this CPU";
    Flatland f(LightShape::Disc, LightProfile::Gaussian);
    std::mt19937 rng(23);
    std::uniform_real_distribution<double> u(0, 1);
    auto db = MakeDatabase(TileTestSamples(f.light, rng));
    const GatherContext ctx(*db, {{3.2, {0.3, 0.3}}});
    ReconstructParams params;
    params.shape.bandlimit = 1.5;
    const bool saved = gCollectAvx512;
    size_t read = 0, kept = 0, selected = 0, selectedFrom = 0;
    for (int trial = 0; trial < 40; ++trial) {
        const double cx = -0.5 + u(rng), cy = -0.5 + u(rng), keepFraction = trial % 3 == 0 ? 1.0 : 0.3 + 0.6 * u(rng);
        VisitRanges merged;
        TileBounds tile, first;
        for (int m = 0; m < 5; ++m) {
            FilterQuery q = TileTestReceiver(cx, cy, rng);
            const double fp[2] = {0.02, 0.02};
            q.d2min = q.d1 * (0.2 + 0.3 * u(rng)), q.d2max = q.d1 * (0.6 + 0.3 * u(rng));
            q.shape = ComputeFilterShape(q.d1, fp, q.d2min, q.d2max, f.light, params.shape);
            if (m == 0) merged = ComputeVisitRanges(ctx, q), tile = first = BoundsOf(q, keepFraction);
            MergeVisitRanges(&merged, ComputeVisitRanges(ctx, q), ctx.grid);
            MergeTileBounds(&tile, BoundsOf(q, keepFraction));
        }
        const TileBounds *boundsList[2] = {&tile, nullptr};
        for (const TileBounds *bounds : boundsList) {
            CandidateBuffer vector, scalar;
            gCollectAvx512 = true;
            CollectCandidates(ctx, merged, bounds, &vector);
            gCollectAvx512 = false;
            CollectCandidates(ctx, merged, bounds, &scalar);
            gCollectAvx512 = saved;
            ASSERT_EQ(vector.read, scalar.read);
            ASSERT_TRUE(SameCandidates(vector, scalar)) << "collected, trial " << trial;
            if (bounds) read += scalar.read, kept += scalar.size;
            // SelectCandidates' two loops, with one filter's bounds (its
            // shears on the light too) from the tile's buffer.
            if (!bounds) continue;
            CandidateBuffer selectedVector, selectedScalar;
            gCollectAvx512 = true;
            SelectCandidates(ctx, scalar, first, &selectedVector);
            gCollectAvx512 = false;
            SelectCandidates(ctx, scalar, first, &selectedScalar);
            gCollectAvx512 = saved;
            ASSERT_TRUE(SameCandidates(selectedVector, selectedScalar)) << "selected, trial " << trial;
            selected += selectedScalar.size, selectedFrom += scalar.Prefix(keepFraction);
        }
    }
    gCollectAvx512 = saved;
    EXPECT_GT(selected, 200u);
    EXPECT_LT(selected, selectedFrom * 9 / 10);
    // The tiles' tests kept some records and dropped others.
    EXPECT_GT(kept, 1000u);
    EXPECT_LT(kept, read * 9 / 10);
}

// A tile's filters read its buffer by cells of lateral position
// (SortIntoCells, CellRanges): each must find every candidate its box holds,
// so its count and estimate are those over the whole buffer, bit for bit
// (float weights summed in double: exact in any order). Cells of a tenth
// of a filter's half-width, and cells so small that the 256 per axis no
// longer cover the candidates (wider cells then).
TEST(FilterTiles, LateralCellsMissNoRecord) {
    Flatland f(LightShape::Disc, LightProfile::Gaussian);
    std::mt19937 rng(17);
    std::uniform_real_distribution<double> u(0, 1);
    auto db = MakeDatabase(TileTestSamples(f.light, rng));
    const RayDbHeader &h = db->Header();
    const GatherContext ctx(*db, {{3.2, {0.3, 0.3}}});
    ReconstructParams params;
    params.shape.bandlimit = 1.5;
    size_t skipped = 0, visited = 0, estimated = 0;
    std::vector<std::pair<uint32_t, uint32_t>> ranges;
    for (int trial = 0; trial < 40; ++trial) {
        // A tile: receivers close together at different depths.
        const double cx = -0.5 + u(rng), cy = -0.5 + u(rng);
        std::vector<FilterQuery> tile;
        for (int m = 0; m < 12; ++m) {
            FilterQuery q;
            q.x0[0] = cx + 0.2 * u(rng);
            q.x0[1] = cy + 0.2 * u(rng);
            q.d1 = 3 + 0.5 * u(rng);
            q.ownTolerance = 1e-4;
            const double fp[2] = {0.02, 0.02}, lo = q.d1 * 0.3, hi = q.d1 * (0.5 + 0.4 * u(rng));
            q.d2min = lo, q.d2max = hi;
            q.shape = ComputeFilterShape(q.d1, fp, lo, hi, h.light, params.shape);
            tile.push_back(q);
        }
        VisitRanges merged = ComputeVisitRanges(ctx, tile[0]);
        TileBounds bounds = BoundsOf(tile[0], 1.0);
        double d1 = 0, hw = INFINITY;
        for (const FilterQuery &q : tile) {
            MergeVisitRanges(&merged, ComputeVisitRanges(ctx, q), ctx.grid);
            MergeTileBounds(&bounds, BoundsOf(q, 1.0));
            d1 += q.d1 / double(tile.size());
            hw = std::min({hw, q.shape.halfWidth[0], q.shape.halfWidth[1]});
        }
        CandidateBuffer buffer;
        CollectCandidates(ctx, merged, &bounds, &buffer);
        ASSERT_FALSE(buffer.sorted);
        CandidateCells cells;
        SortIntoCells(buffer, d1, trial % 2 ? hw / 10 : 1e-6, &cells);
        ASSERT_EQ(cells.buffer.Size(), buffer.Size());
        for (const FilterQuery &q : tile) {
            double vAll = -1, vCells = -1;
            GatherStats sAll, sCells;
            ranges.clear();
            CellRanges(cells, q.x0, q.shape.halfWidth, q.d1, &ranges);
            const bool hAll = EvaluateFilter(ctx, buffer, q, 1.0, params.estimator, &vAll, &sAll);
            const bool hCells = EvaluateFilterRanges(ctx, cells.buffer, ranges.data(), ranges.size(), q, 1.0,
                                                     params.estimator, &vCells, &sCells);
            ASSERT_EQ(hAll, hCells) << "trial " << trial;
            ASSERT_EQ(sAll.inside, sCells.inside) << "trial " << trial;
            if (hAll) {
                EXPECT_EQ(vAll, vCells) << "trial " << trial;
                ++estimated;
            }
            skipped += sAll.visited - sCells.visited;
            visited += sCells.visited;
        }
    }
    // The cells did leave candidates out, and filters had samples.
    EXPECT_GT(skipped, visited / 4);
    EXPECT_GT(estimated, 300u);
}

// The grid the cost model chooses: one light cell for receivers at the
// reference depth (no widening there), more the farther the filters' depths
// are from it; no more cells than records.
TEST(FilterTiles, GatherGridChoice) {
    Flatland f(LightShape::Disc, LightProfile::Uniform);
    const double pMin[2] = {-2, -2}, pMax[2] = {2, 2};
    const GatherGrid flat = ChooseGatherGrid(4, pMin, pMax, 1000000, f.light, {{4, {0.02, 0.02}}});
    EXPECT_EQ(flat.lightN[0], 1u);
    std::vector<GatherHint> spread;
    for (double d1 : {1.0, 1.5, 8.0, 12.0}) spread.push_back({d1, {0.02, 0.02}});
    const GatherGrid deep = ChooseGatherGrid(4, pMin, pMax, 1000000, f.light, spread);
    EXPECT_GT(deep.lightN[0], 1u);
    const GatherGrid fallback = ChooseGatherGrid(4, pMin, pMax, 1000000, f.light, {});
    EXPECT_EQ(fallback.lightN[0], 8u);
    for (const GatherGrid &g : {flat, deep, fallback}) EXPECT_LE(g.CellCount(), 1000000u);
    EXPECT_EQ(ChooseGatherGrid(4, pMin, pMax, 3, f.light, spread).CellCount() <= 3, true);
}

// Record ranks: uniform over [0, 1) and a function of the record's ray
// alone, so the records below k are a uniform subset of fraction k, nested
// in k, whatever order the database holds them in.
TEST(FilterTiles, RecordRanksAreUniform) {
    constexpr int kBins = 16;
    std::vector<int> hist(kBins, 0);
    const int n = 1 << 16;
    std::mt19937 rng(5);
    std::uniform_real_distribution<float> u(-1, 1);
    // Rays of neighbouring pixels: coordinates that differ in a few low
    // bits, the worst case for a hash.
    std::vector<RayRecord> rays(n);
    for (int i = 0; i < n; ++i) {
        rays[i] = {0.25f + 1e-6f * float(i % 256), -0.5f + 1e-6f * float(i / 256), 0.1f, -0.2f, -1.0f, 3.0f};
        if (i % 2) rays[i].y1 = u(rng), rays[i].y2 = u(rng);
    }
    for (const RayRecord &r : rays) {
        const float rank = RecordRank(r);
        ASSERT_GE(rank, 0.0f);
        ASSERT_LT(rank, 1.0f);
        ++hist[int(rank * kBins)];
    }
    for (int b = 0; b < kBins; ++b) EXPECT_NEAR(hist[b], n / kBins, 5 * std::sqrt(n / kBins)) << "bin " << b;
    // Neighbouring rays are not correlated.
    double sxy = 0;
    for (int i = 0; i + 1 < n; ++i) sxy += (RecordRank(rays[i]) - 0.5) * (RecordRank(rays[i + 1]) - 0.5);
    EXPECT_NEAR(sxy / (n - 1) * 12, 0, 0.03);
    // The depths (what reconstruct's classification reads) do not enter it.
    RayRecord other = rays[7];
    other.d1 = 9;
    other.d2 = 2;
    EXPECT_EQ(RecordRank(other), RecordRank(rays[7]));
    EXPECT_DOUBLE_EQ(KeepFraction(100, 0), 1.0);
    EXPECT_DOUBLE_EQ(KeepFraction(100, 400), 1.0);
    EXPECT_DOUBLE_EQ(KeepFraction(1000, 250), 0.25);
}

// A cap on the records per filter subsamples them uniformly: fewer samples,
// but an unbiased estimate, so the error grows only as noise does.
TEST(FilterTiles, CappedRecordsStayAccurate) {
    Flatland f(LightShape::Rectangle, LightProfile::Gaussian);
    AddRandomSegments(f, 40, 1.6, 2.4, 11);
    ReconstructParams all, capped;
    all.localBounds = capped.localBounds = false;
    all.shape.bandlimit = capped.shape.bandlimit = 4;
    // Every pixel its filter: the noise the cap adds is the filters' own.
    all.lattice.levels = capped.lattice.levels = 0;
    all.gather.maxCandidates = 0;
    Result full = RunFlatland(f, 4, all);
    // Records per filter (pixels gathering alone), then a cap at half.
    uint64_t perFilter = 0;
    {
        auto db = MakeDatabase(f.Sparse(4, 7));
        Receivers rc = f.MakeReceivers();
        ReconstructParams one = all;
        one.gather.tileSize = 1;
        ReconstructStats st;
        Reconstruct(*db, rc, one, DetectParams(), &st);
        perFilter = st.read / std::max<uint64_t>(1, st.filtered);
    }
    capped.gather.maxCandidates = perFilter / 2;
    Result half = RunFlatland(f, 4, capped);
    printf("records per filter %llu: all rmse %.4f (%.0f samples), half rmse %.4f (%.0f samples)\n",
           (unsigned long long)perFilter, full.ours.rmse, double(full.stats.inside) / full.stats.filtered,
           half.ours.rmse, double(half.stats.inside) / half.stats.filtered);
    EXPECT_LT(double(half.stats.inside), 0.7 * double(full.stats.inside));
    EXPECT_GT(double(half.stats.inside), 0.3 * double(full.stats.inside));
    // Half the samples: at most sqrt(2) times the error if the subset is
    // unbiased (only the noise grows; measured 1.26 and, with the ranks
    // hashed from the rays rather than their index, 1.31).
    EXPECT_LT(half.ours.rmse, std::sqrt(2.0) * full.ours.rmse);
    EXPECT_LT(half.ours.rmse, 0.035);
}

// The image does not depend on where a record sits in the database: the
// same rays in another order (each pixel's own rays kept in their order, as
// the indexed selection needs) give the same V, with the cap on (its subset
// is chosen by rank) and with tables. Only the sums' order may differ.
TEST(FilterTiles, RecordOrderChangesNoImage) {
    Flatland f(LightShape::Rectangle, LightProfile::Gaussian);
    AddRandomSegments(f, 40, 1.6, 2.4, 11);
    const SampleFile sf = f.Sparse(4, 7);
    // Pixels in reverse order, each pixel's rays in theirs.
    SampleFile reversed = sf;
    reversed.records.clear();
    for (size_t end = sf.records.size(); end > 0;) {
        size_t begin = end;
        while (begin > 0 && sf.records[begin - 1].pixel == sf.records[end - 1].pixel) --begin;
        reversed.records.insert(reversed.records.end(), sf.records.begin() + long(begin), sf.records.begin() + long(end));
        end = begin;
    }
    ASSERT_EQ(reversed.records.size(), sf.records.size());
    ASSERT_NE(reversed.records.front().pixel, sf.records.front().pixel);
    const Receivers rc = f.MakeReceivers();
    for (bool tables : {false, true}) {
        ReconstructParams params;
        params.gather.maxCandidates = 64;  // a subset by rank for most filters
        params.estimator.planeTables = tables;
        ReconstructStats st;
        const ReconstructOutput a = Reconstruct(*MakeDatabase(sf), rc, params, DetectParams(), &st);
        const ReconstructOutput b = Reconstruct(*MakeDatabase(reversed), rc, params, DetectParams(), nullptr);
        ASSERT_GT(st.filtered, 0u);
        double worst = 0;
        for (size_t i = 0; i < a.V.size(); ++i) worst = std::max(worst, double(std::fabs(a.V[i] - b.V[i])));
        EXPECT_LT(worst, 1e-5) << (tables ? "tables" : "gather");
        EXPECT_EQ(a.samples, b.samples) << (tables ? "tables" : "gather");
    }
}

// Occluders spread over a wide depth band make the wedge wide and the
// filter narrow: a few samples each, each all or nothing. Widening those
// filters (a lower bandlimit where the samples cannot support it) trades
// that noise for blur.
TEST(FilterTiles, FewSampleFiltersAreWidened) {
    Flatland f(LightShape::Rectangle, LightProfile::Gaussian);
    AddRandomSegments(f, 60, 0.4, 3.6, 5);
    ReconstructParams narrow, widened;
    narrow.localBounds = widened.localBounds = false;
    narrow.shape.bandlimit = widened.shape.bandlimit = 1.5;  // above what 0.25 spp supports here
    narrow.gather.minSamples = 0;
    widened.gather.minSamples = 32;
    Result a = RunFlatland(f, 0.25, narrow);
    Result b = RunFlatland(f, 0.25, widened);
    auto db = MakeDatabase(f.Sparse(0.25, 7));
    Receivers rc = f.MakeReceivers();
    ReconstructOutput out = Reconstruct(*db, rc, widened, DetectParams(), nullptr);
    size_t wide = 0;
    for (size_t i = 0; i < out.widened.size(); ++i) {
        if (out.widened[i] > 1) ++wide;
        EXPECT_TRUE(out.widened[i] == 1 || out.widened[i] == 2 || out.widened[i] == 4 || out.widened[i] == 8);
    }
    printf("wide wedge: rmse %.4f (%.1f samples per filter) -> %.4f (%.1f) with %zu of %zu filters widened\n",
           a.ours.rmse, double(a.stats.inside) / FiltersEvaluated(a.stats), b.ours.rmse,
           double(b.stats.inside) / FiltersEvaluated(b.stats), wide, out.widened.size());
    EXPECT_GT(wide, 0u);
    EXPECT_GT(b.stats.inside, a.stats.inside);
    EXPECT_LT(b.ours.rmse, a.ours.rmse);
}

// A filter already at its width cap (the parallel plane: one occluder
// depth, an unbounded theoretical width) gathers the same samples however
// low the bandlimit goes: widening it has nothing to try, and reads no
// record (its trials once read three times what the filters themselves did).
TEST(FilterTiles, FiltersAtTheirCapAreNotWidenedAgain) {
    const Flatland f = ParallelPlane(LightProfile::Uniform);
    ReconstructParams once, short_;
    once.estimator.planeTables = short_.estimator.planeTables = false;  // every filter gathers
    once.gather.minSamples = 0;
    short_.gather.minSamples = 4096;  // more than any filter holds: every one is short
    auto db = MakeDatabase(f.Sparse(1, 7));
    const Receivers rc = f.MakeReceivers();
    ReconstructStats a, b;
    const ReconstructOutput va = Reconstruct(*db, rc, once, DetectParams(), &a);
    const ReconstructOutput vb = Reconstruct(*db, rc, short_, DetectParams(), &b);
    ASSERT_GT(a.filtered, 0u);
    ASSERT_LT(double(a.inside) / double(FiltersEvaluated(a)), 4096.0);
    EXPECT_EQ(b.read, a.read);
    EXPECT_EQ(va.V, vb.V);
    for (float w : vb.widened) EXPECT_EQ(w, 1.0f);
}

TEST(FilterFlatland, DISABLED_BandlimitScan) {
    for (LightProfile profile : {LightProfile::Uniform, LightProfile::Gaussian})
        for (bool local : {false, true})
            for (double spp : {1.0, 4.0})
                for (double bl : {1.0, 1.5, 2.0, 3.0, 4.0, 6.0}) {
                    Flatland f(LightShape::Rectangle, profile);
                    AddRandomSegments(f, 40, 1.6, 2.4, 11);
                    ReconstructParams params;
                    params.localBounds = local;
                    params.shape.bandlimit = bl;
                    Result r = RunFlatland(f, spp, params);
                    printf("%s local=%d spp %g bandlimit %.1f: ours %.4f (max %.3f) mc16 %.4f, %.0f per filter\n",
                           profile == LightProfile::Uniform ? "uniform " : "gaussian", local, spp, bl, r.ours.rmse,
                           r.ours.maxAbs, r.mc16.rmse, double(r.stats.inside) / r.stats.pixels);
                }
}

// A layer of a product takes a fine light cell's own sums down to
// layerCellSamples (a quarter of a sample by default), where a filter on
// its own would take the nested cell around it: one fine cell with 0.3 of
// a sample, blocked, beside cells all clear.
TEST(FilterFlatland, LayerProductsKeepSparseFineCells) {
    Flatland f(LightShape::Rectangle, LightProfile::Uniform);
    auto db = MakeDatabase(f.Sparse(1, 7));
    const GatherContext ctx(*db);
    constexpr int kCells = kFineStrata * kFineStrata, kSparse = 5 * kFineStrata + 7;
    FilterCells clear{}, sparse{};
    for (int c = 0; c < kCells; ++c) clear.w[c] = clear.wv[c] = sparse.w[c] = sparse.wv[c] = 1;
    sparse.w[kSparse] = 0.3;
    sparse.wv[kSparse] = 0;
    clear.inside = kCells;
    sparse.inside = kCells;
    const FilterCells layers[2] = {sparse, clear};
    double light = 0, all = 0;
    for (int c = 0; c < kCells; ++c) all += ctx.strata.fine[c], light += c == kSparse ? 0 : ctx.strata.fine[c];
    EstimatorParams params;
    double V = -1;
    ASSERT_TRUE(CombineLayers(ctx, layers, 2, params, &V));
    EXPECT_NEAR(V, light / all, 1e-12) << "the sparse cell's own transmittance, 0";
    params.layerCellSamples = 1;  // the nested 12x12 cell instead: 3 / 3.3 clear
    ASSERT_TRUE(CombineLayers(ctx, layers, 2, params, &V));
    EXPECT_NEAR(V, (light + ctx.strata.fine[kSparse] * 3 / 3.3) / all, 1e-12);
}

// A wrong sign or scale of the shear shows at once: flipping the shear's
// sign (sampling the mirror image of the light field) must do far worse.
TEST(FilterFlatland, ShearSignMatters) {
    Flatland f(LightShape::Rectangle, LightProfile::Uniform);
    AddRandomSegments(f, 40, 1.6, 2.4, 11);
    auto db = MakeDatabase(f.Sparse(1, 7));
    Receivers rc = f.MakeReceivers();
    ReconstructParams params;
    params.shape.bandlimit = 1.5;
    params.localBounds = false;
    const GatherContext ctx(*db);
    auto errorWith = [&](double shearScale) {
        double sum = 0;
        size_t n = 0;
        const RayDbHeader &h = db->Header();
        for (uint32_t i = 0; i < f.width; ++i) {
            const uint32_t j = f.height / 2;
            const double x0[2] = {f.PixelX(i), f.PixelY(j)};
            const double fp[2] = {f.Footprint(), f.Footprint()};
            FilterShape shape = ComputeFilterShape(f.d1, fp, h.d2min, h.d2max, h.light, params.shape);
            for (int k = 0; k < 2; ++k) {
                shape.shear[k] *= shearScale;
                shape.shearLo[k] *= shearScale;  // what the gather's pruning reads
                shape.shearHi[k] *= shearScale;
                if (shearScale < 0) std::swap(shape.shearLo[k], shape.shearHi[k]);
            }
            double V = 0;
            if (!GatherFiltered(ctx, x0, f.d1, 1e-4, h.d2min, h.d2max, shape, params.estimator, &V, nullptr)) V = 1;
            const double d = V - f.ExactV(x0[0]);
            sum += d * d;
            ++n;
        }
        return std::sqrt(sum / n);
    };
    const double right = errorWith(1), flipped = errorWith(-1), unsheared = errorWith(0);
    printf("shear: correct %.4f, flipped %.4f, none %.4f\n", right, flipped, unsheared);
    EXPECT_LT(right * 2, flipped);
    EXPECT_LT(right * 1.5, unsheared);
}

// Parallel-plane occluder (Soler-Sillion): V is the convolution of the
// pattern with the scaled light, exact for any filter width; a periodic
// pattern with an exact reference.
TEST(FilterFlatland, ParallelPlaneMatchesConvolution) {
    for (LightProfile profile : {LightProfile::Uniform, LightProfile::Gaussian}) {
        Flatland f = ParallelPlane(profile);
        ReconstructParams params;
        // The math, not the defaults: the widest filter is exact here, and
        // the automatic cap (22.6 pixels at 1 spp) leaves this 8-row
        // flatland fewer samples (0.0207 against 0.0183).
        params.shape.maxRadiusPixels = 32;
        Result r = RunFlatland(f, 1, params);
        printf("parallel plane %s: ours rmse %.4f max %.4f, MC16 rmse %.4f\n",
               profile == LightProfile::Uniform ? "uniform" : "gaussian", r.ours.rmse, r.ours.maxAbs, r.mc16.rmse);
        EXPECT_LT(r.ours.rmse, 0.02);
        EXPECT_LT(r.ours.maxAbs, 0.08);
        EXPECT_LT(r.ours.rmse, r.mc16.rmse / 2);
    }
}

// The analytic uniform-light convolution of a bar pattern, against the
// dense quadrature used as the reference above.
TEST(FilterFlatland, QuadratureReferenceIsExact) {
    Flatland f = ParallelPlane(LightProfile::Uniform);
    const double t = f.periodicDepth / f.d1, a = f.light.halfExtent[0];
    auto blockedUpTo = [&](double u) {  // measure of bars in (-inf, u], relative to 0
        const double k = std::floor(u / f.period), m = u - k * f.period;
        return k * f.barWidth + std::min(m, f.barWidth);
    };
    for (double x : {-1.3, -0.2, 0.0, 0.37, 1.1}) {
        // u = y (1 - t) + x t is uniform over an interval of length 2a(1 - t).
        const double lo = x * t - a * (1 - t), hi = x * t + a * (1 - t);
        const double exact = 1 - (blockedUpTo(hi) - blockedUpTo(lo)) / (hi - lo);
        EXPECT_NEAR(f.ExactV(x), exact, 2e-4) << "x = " << x;
    }
}

// Footprints floored at a quarter of the larger (FilterFootprints): a
// receiver whose surface contains the light's direction along one axis
// (footprint 0 there) still gets a box on both axes.
TEST(FilterShape, FootprintsFlooredAtAQuarterOfTheLarger) {
    double out[2];
    const double wall[2] = {0, 0.08};
    FilterFootprints(wall, out);
    EXPECT_DOUBLE_EQ(out[0], kMinFootprintRatio * 0.08);
    EXPECT_DOUBLE_EQ(out[1], 0.08);
    const double grazing[2] = {0.01, 0.04};
    FilterFootprints(grazing, out);
    EXPECT_DOUBLE_EQ(out[0], 0.01);  // a quarter: not raised
    EXPECT_DOUBLE_EQ(CapHalfWidth(10, wall, 0), 10 * kMinFootprintRatio * 0.08);
    EXPECT_DOUBLE_EQ(CapHalfWidth(10, grazing, 1), 10 * 0.04);
    Light L;
    L.halfExtent[0] = L.halfExtent[1] = 0.5;
    ShapeParams params;
    params.bandlimit = 1.5;
    params.maxRadiusPixels = 5;
    // A thin layer: the theory's width is wider than the cap on both axes
    // (and 2 a / s = 1 wider still).
    for (const double *fp : {wall, grazing}) {
        const FilterShape f = ComputeFilterShape(4, fp, 2.0, 2.001, L, params);
        ASSERT_TRUE(f.useFilter);
        for (int k = 0; k < 2; ++k) {
            EXPECT_TRUE(f.sheared[k]);
            EXPECT_GT(f.halfWidth[k], 0);
            EXPECT_DOUBLE_EQ(f.halfWidth[k], CapHalfWidth(5, fp, k)) << k;
            EXPECT_TRUE(std::isfinite(f.primalScale[k]));
        }
    }
}

// Receivers with no lateral extent along one light axis (footprint 0
// there: walls under the light) are filtered as well as the same receivers
// with their footprint: before the floor, each filter held the receiver's
// own ray alone along that axis. Measured (16 spp, 8 rows): footprints
// given 0.0152, footprint 0 on axis 1 0.0155 (0.0789 without the floor).
TEST(FilterFlatland, ReceiversWithoutLateralExtentStillFiltered) {
    Flatland f(LightShape::Disc, LightProfile::Gaussian);
    AddRandomSegments(f, 30, 1.0, 1.05, 21);
    AddRandomSegments(f, 30, 2.95, 3.0, 22);
    const double spp = 16;
    auto db = MakeDatabase(f.Sparse(spp, 7));
    Receivers rc = f.MakeReceivers();
    ReconstructParams params;
    ReconstructStats stats;
    const ReconstructOutput given = Reconstruct(*db, rc, params, DetectParams(), &stats);
    for (size_t p = 0; p < rc.footprint[1].size(); ++p) rc.footprint[1][p] = 0;
    const ReconstructOutput wall = Reconstruct(*db, rc, params, DetectParams(), &stats);
    const Errors g = ErrorsAgainstExact(f, [&](size_t p) { return double(given.V[p]); });
    const Errors w = ErrorsAgainstExact(f, [&](size_t p) { return double(wall.V[p]); });
    printf("receivers without lateral extent on axis 1, %g spp: footprints given %.4f, footprint 0 %.4f\n", spp,
           g.rmse, w.rmse);
    EXPECT_LT(w.rmse, 1.25 * g.rmse);
    for (float v : wall.V) EXPECT_TRUE(std::isfinite(v) && v >= 0 && v <= 1);
}

// A receiver whose footprint the tangent plane of a grazing facet stretches
// far beyond its neighbours' is filtered with at most 4 times theirs
// (ClampGrazingFootprints): a lit receiver beside shadows stays lit. On
// complex at 512x512, 1 spp, one pixel with a footprint of 1.56 among 0.03
// came out 0.889 where the reference is 1 (its pixel filter took in a
// shadow 0.8 away). Here: lit receivers 10 footprints or more from any
// shadow, with one in 30 or more of the pixels within 50 in shadow, get a
// footprint 100 times their neighbours': 1.000 with the clamp, 0.913 to
// 0.962 without (kGrazingFootprintRatio 1e30).
TEST(FilterFlatland, GrazingFootprintsClampedToTheirNeighbours) {
    // A canopy over the left of the receivers: 40 leaves at depths 1.5 to
    // 2.5 (one wide wedge, no gap to split it into layers) ending at -0.5,
    // whose shadows end at about -0.5; lit receivers beyond.
    Flatland f(LightShape::Disc, LightProfile::Gaussian);
    std::mt19937 rng(36);
    std::uniform_real_distribution<double> u(0, 1);
    for (int k = 0; k < 40; ++k) {
        const double depth = 1.5 + u(rng), w = 0.03 + 0.07 * u(rng), c = -3 + (2.5 - w / 2) * u(rng);
        f.segments.push_back({depth, c - w / 2, c + w / 2});
    }
    auto db = MakeDatabase(f.Sparse(1, 7));
    Receivers rc = f.MakeReceivers();
    std::vector<double> exact(f.width);
    for (uint32_t i = 0; i < f.width; ++i) exact[i] = f.ExactV(f.PixelX(i));
    const int W = int(f.width);
    std::vector<uint32_t> chosen;
    for (int i = 50; i + 50 < W; ++i) {
        bool lit = true;
        double sum = 0;
        for (int j = i - 10; j <= i + 10; ++j) lit &= exact[size_t(j)] == 1.0;
        for (int j = i - 50; j <= i + 50; ++j) sum += exact[size_t(j)];
        if (!lit || sum / 101 > 1 - 1.0 / 30) continue;
        if (!chosen.empty() && i - int(chosen.back()) < 3) continue;
        chosen.push_back(uint32_t(i));
    }
    ASSERT_GE(chosen.size(), 3u) << "the segments leave too few lit receivers beside shadows";
    const uint32_t row = f.height / 2;
    for (uint32_t i : chosen) {
        const size_t p = size_t(row) * f.width + i;
        rc.footprint[0][p] = rc.footprint[1][p] = float(100 * f.Footprint());
    }
    ReconstructStats stats;
    const ReconstructOutput out = Reconstruct(*db, rc, ReconstructParams(), DetectParams(), &stats);
    double lowest = 1;
    for (uint32_t i : chosen) {
        const float v = out.V[size_t(row) * f.width + i];
        lowest = std::min(lowest, double(v));
        EXPECT_GE(v, 0.98f) << "receiver " << i << " (exact V 1)";
    }
    printf("%zu lit receivers with footprints 100 times their neighbours': lowest V %.4f\n", chosen.size(), lowest);
}

// Degenerate filter shapes never give NaN or Inf (METHOD.md section 4).
TEST(FilterShape, DegenerateCases) {
    Light L;
    L.halfExtent[0] = L.halfExtent[1] = 0.5;
    ReconstructParams params;
    params.shape.bandlimit = 1.5;
    params.shape.maxRadiusPixels = 32;
    const double fp[2] = {0.01, 0.02};
    // All occluders at one depth: unbounded width, clamped.
    FilterShape same = ComputeFilterShape(4, fp, 2, 2, L, params.shape);
    ASSERT_TRUE(same.useFilter);
    for (int k = 0; k < 2; ++k) {
        EXPECT_TRUE(std::isfinite(same.halfWidth[k]));
        EXPECT_LE(same.halfWidth[k], CapHalfWidth(params.shape.maxRadiusPixels, fp, k) + 1e-12);
        EXPECT_TRUE(std::isfinite(same.primalScale[k]));
        EXPECT_DOUBLE_EQ(same.shear[k], 1.0);  // s = d2 / (d1 - d2)
    }
    // Unresolved automatic cap (0): the one-ray default.
    ReconstructParams unresolved = params;
    unresolved.shape.maxRadiusPixels = 0;
    FilterShape autoCap = ComputeFilterShape(4, fp, 2, 2, L, unresolved.shape);
    for (int k = 0; k < 2; ++k) EXPECT_NEAR(autoCap.halfWidth[k], CapHalfWidth(AutoMaxRadius(1), fp, k), 1e-12);
    EXPECT_DOUBLE_EQ(AutoMaxRadius(1), 22.6);
    EXPECT_NEAR(AutoMaxRadius(16), 22.6 / std::cbrt(4.0), 1e-12);  // n^(-1/6)
    EXPECT_EQ(AutoMaxRadius(1e9), 2.0);
    // Blocked samples on the shear of their own depth: in a thin layer only
    // (shears 1 to 1.083, 8% of their mean), within its shears; one depth
    // needs it not, a wide layer (1 to 1.35) keeps the mean shear.
    EXPECT_FALSE(same.ownDepth);
    const FilterShape thin = ComputeFilterShape(4, fp, 2.0, 2.08, L, params.shape);
    ASSERT_TRUE(thin.ownDepth);
    for (int k = 0; k < 2; ++k) {
        EXPECT_DOUBLE_EQ(thin.shearLo[k], 1.0);
        EXPECT_DOUBLE_EQ(thin.shearHi[k], 2.08 / 1.92);
        EXPECT_DOUBLE_EQ(thin.shear[k], 0.5 * (1.0 + 2.08 / 1.92));
    }
    EXPECT_FALSE(ComputeFilterShape(4, fp, 2.0, 2.3, L, params.shape).ownDepth);
    ReconstructParams paper = params;
    paper.shape.ownDepthSpread = 0;
    EXPECT_FALSE(ComputeFilterShape(4, fp, 2.0, 2.08, L, paper.shape).ownDepth);
    // The automatic depth layers: 3 up to 2 spp, 4 from 3 to 5, 5 from 6.
    for (double n : {0.25, 1.0, 2.0}) EXPECT_EQ(AutoDepthLayers(n), 3) << n << " rays per pixel";
    for (double n : {3.0, 4.0, 5.0}) EXPECT_EQ(AutoDepthLayers(n), 4) << n << " rays per pixel";
    for (double n : {6.0, 16.0, 1e6}) EXPECT_EQ(AutoDepthLayers(n), 5) << n << " rays per pixel";
    // Receiver approaching the occluders from below: finite, and blended to MC.
    for (double eps : {1e-1, 1e-4, 1e-9, 1e-15}) {
        FilterShape near = ComputeFilterShape(3 * (1 + eps), fp, 1, 3, L, params.shape);
        for (int k = 0; k < 2; ++k) {
            EXPECT_TRUE(std::isfinite(near.halfWidth[k]) && near.halfWidth[k] > 0);
            EXPECT_TRUE(std::isfinite(near.shear[k]));
            EXPECT_TRUE(std::isfinite(near.primalScale[k]));
        }
        EXPECT_GE(near.blendT, 0);
        EXPECT_LE(near.blendT, 1);
        if (eps < 1e-3) {
            EXPECT_LT(near.blendT, 0.01);
        }
    }
    // Inside the occluder range: Monte Carlo only.
    EXPECT_FALSE(ComputeFilterShape(2.5, fp, 1, 3, L, params.shape).useFilter);
    EXPECT_FALSE(ComputeFilterShape(3, fp, 1, 3, L, params.shape).useFilter);
    // primalScale < 1: the simple, unsheared pixel filter.
    params.shape.bandlimit = 1000;
    FilterShape simple = ComputeFilterShape(4, fp, 0.5, 3.5, L, params.shape);
    for (int k = 0; k < 2; ++k) {
        EXPECT_FALSE(simple.sheared[k]);
        EXPECT_EQ(simple.shear[k], 0);
        EXPECT_DOUBLE_EQ(simple.halfWidth[k], fp[k] / 2);
    }
}

// Between the near field and the filter: a filter starved of samples leans
// on the pixel's own rays, one with many keeps the geometric blend, and the
// ends stay put: a lit pixel whose 6-sample filter says 0.34 while its 64
// own rays say 1 must come out at 0.98 or more.
TEST(FilterShape, BlendWeighsAStarvedFilterDown) {
    EXPECT_EQ(BlendWeight(0, 6, 64), 0);
    EXPECT_EQ(BlendWeight(1, 6, 64), 1);
    EXPECT_EQ(BlendWeight(0.5, 0, 0), 0.5);          // nothing to weigh
    EXPECT_EQ(BlendWeight(0.3, 5000, 64), 0.3);      // never above t
    EXPECT_EQ(BlendWeight(0.3, 10, 0), 0.3);         // no own rays: the filter's share
    const double t = BlendWeight(0.033, 6, 64);      // measured case: 0.978 before
    EXPECT_NEAR(t, 0.033 * 6 / (0.033 * 6 + 0.967 * 64), 1e-15);
    const double V = t * 0.34 + (1 - t) * 1.0;       // the filter said 0.34, the rays 1
    EXPECT_GE(V, 0.995);
    EXPECT_LT(0.033 * 0.34 + 0.967 * 1.0, 0.98);      // the old blend failed the 0.98 bound
    for (double tt : {0.01, 0.2, 0.5, 0.9, 0.999})
        for (double nf : {1.0, 30.0, 1e4})
            for (double nm : {1.0, 64.0, 512.0}) {
                const double w = BlendWeight(tt, nf, nm);
                EXPECT_GE(w, 0);
                EXPECT_LE(w, tt);
                EXPECT_LE(BlendWeight(tt, nf, nm * 2), w);  // more own rays: no more filter
            }
}

// The blend's share by estimated error: agreeing estimates keep their
// inverse-variance share, a filter off by more than two standard deviations
// of the difference leans on the own rays, more the farther off; simulated
// with binomial estimates, the near field's starved filter (foliage's
// leaves: V about 0.03, 44 samples against 64 own rays, geometric blend
// 0.4) blends with less squared error where it is biased, and with about
// the same where it is not.
TEST(FilterShape, ErrorWeightedShareLeansOnOwnRaysOnlyBeyondTheNoise) {
    EXPECT_DOUBLE_EQ(ErrorWeightedShare(0.3, 44, 0.3, 64), 44.0 / 108.0);
    EXPECT_DOUBLE_EQ(ErrorWeightedShare(0.3, 44, 0.32, 64), 44.0 / 108.0);  // within the noise
    EXPECT_DOUBLE_EQ(ErrorWeightedShare(0.3, 44, 0.45, 64), 44.0 / 108.0);  // 1.6 sd apart: still
    EXPECT_LT(ErrorWeightedShare(0.3, 44, 0.55, 64), 44.0 / 108.0);         // 2.6 sd apart: less
    EXPECT_EQ(ErrorWeightedShare(0, 44, 0, 64), 1);                         // both dark: any weight
    EXPECT_EQ(ErrorWeightedShare(1, 44, 1, 64), 1);
    EXPECT_EQ(ErrorWeightedShare(0.3, 0, 0.5, 64), 1);                       // nothing to weigh
    EXPECT_EQ(ErrorWeightedShare(0.3, 44, 0.5, 0), 1);
    double last = ErrorWeightedShare(0.5, 500, 0.5, 512);
    for (double d : {0.02, 0.06, 0.1, 0.2, 0.4}) {
        const double w = ErrorWeightedShare(0.5 + d / 2, 500, 0.5 - d / 2, 512);
        EXPECT_LE(w, last + 1e-12) << d;
        last = w;
    }
    EXPECT_LT(last, 0.05);  // 0.4 apart with 500 and 512 samples: the own rays
    auto blendError = [](double V, double bias, int nf, int no, double t, bool byError) {
        std::mt19937 rng(7);
        std::binomial_distribution<int> filter(nf, V + bias), own(no, V);
        double sum = 0;
        constexpr int kTrials = 20000;
        for (int k = 0; k < kTrials; ++k) {
            const double Vf = filter(rng) / double(nf), Vo = own(rng) / double(no);
            double w = BlendWeight(t, nf, no);
            if (byError) w = std::min(w, ErrorWeightedShare(Vf, nf, Vo, no));
            sum += (w * Vf + (1 - w) * Vo - V) * (w * Vf + (1 - w) * Vo - V);
        }
        return sum / kTrials;
    };
    // Biased: less error, the more so the larger the bias.
    EXPECT_LT(blendError(0.03, 0.1, 44, 64, 0.4, true), 0.95 * blendError(0.03, 0.1, 44, 64, 0.4, false));
    EXPECT_LT(blendError(0.03, 0.2, 44, 64, 0.4, true), 0.6 * blendError(0.03, 0.2, 44, 64, 0.4, false));
    EXPECT_LT(blendError(0.3, 0.05, 500, 512, 0.7, true), 0.7 * blendError(0.3, 0.05, 500, 512, 0.7, false));
    // Unbiased: about the same error where the filter is starved, and
    // where it holds many samples the own rays' strays beyond 2 standard
    // deviations (one pixel in 20) cost some: a filter of 5000 samples
    // beside 64 own rays keeps the blend under a fifth of the own rays'
    // error alone (the former weight: under a fiftieth).
    for (double V : {0.03, 0.3}) {
        EXPECT_LT(blendError(V, 0, 44, 64, 0.4, true), 1.1 * blendError(V, 0, 44, 64, 0.4, false)) << V;
        EXPECT_LE(blendError(V, 0, 500, 512, 0.7, true), blendError(V, 0, 500, 512, 0.7, false)) << V;
        EXPECT_LT(blendError(V, 0, 5000, 64, 0.95, true), 0.2 * V * (1 - V) / 64) << V;
        EXPECT_LT(blendError(V, 0, 5000, 64, 0.95, false), 0.02 * V * (1 - V) / 64) << V;
    }
}

// The own rays' veto of a biased filter: the measured case flags, agreement
// within the noise does not, and an unbiased filter is flagged about as
// rarely as a 4-sigma deviation (binomial own rays, the worst case: bin/
// sample's are stratified, with less variance).
TEST(FilterShape, OwnRaysVetoOnlyAFilterBiasedBeyondItsNoise) {
    EXPECT_TRUE(FilterContradictsOwnRays(0.845, 1201, 1.0, 181));  // complex 4 spp, the lit pixel
    EXPECT_TRUE(FilterContradictsOwnRays(0.87, 4844, 1.0, 512));   // the same pixel at 16 spp
    EXPECT_FALSE(FilterContradictsOwnRays(0.5, 1000, 0.52, 100));
    EXPECT_FALSE(FilterContradictsOwnRays(0.99, 1000, 1.0, 64));   // one ray in 100 blocked: not seen in 64
    EXPECT_FALSE(FilterContradictsOwnRays(1.0, 500, 1.0, 64));     // both lit
    EXPECT_FALSE(FilterContradictsOwnRays(0.0, 500, 0.0, 64));     // both dark
    EXPECT_FALSE(FilterContradictsOwnRays(0.3, 0, 1.0, 64));       // nothing to test
    std::mt19937 rng(11);
    uint64_t flagged = 0, trials = 0;
    for (double V : {0.05, 0.3, 0.5, 0.8, 0.97})
        for (int n : {16, 64, 512}) {
            std::binomial_distribution<int> own(n, V), filter(2000, V);
            for (int k = 0; k < 4000; ++k, ++trials)
                flagged += FilterContradictsOwnRays(filter(rng) / 2000.0, 2000, own(rng) / double(n), n);
        }
    EXPECT_LT(double(flagged) / double(trials), 1e-3) << flagged << " of " << trials;
    // A bias of 0.1 at V = 0.5 is seen with 512 own rays (sd 0.022).
    EXPECT_TRUE(FilterContradictsOwnRays(0.6, 2000, 0.5, 512));
}

// No occluder anywhere: exactly 1. Everything occluded: exactly 0.
TEST(FilterFlatland, FullyLitAndFullyOccludedAreExact) {
    Flatland lit(LightShape::Disc, LightProfile::Gaussian);
    auto db = MakeDatabase(lit.Sparse(1, 1));
    ReconstructOutput out = Reconstruct(*db, lit.MakeReceivers(), ReconstructParams(), DetectParams(), nullptr);
    for (float v : out.V) EXPECT_EQ(v, 1.0f);
    Flatland dark(LightShape::Disc, LightProfile::Gaussian);
    dark.segments.push_back({2.0, -100, 100});
    for (bool local : {true, false}) {
        ReconstructParams params;
        params.localBounds = local;
        auto db2 = MakeDatabase(dark.Sparse(1, 1));
        ReconstructOutput o2 = Reconstruct(*db2, dark.MakeReceivers(), params, DetectParams(), nullptr);
        for (float v : o2.V) EXPECT_EQ(v, 0.0f);
        for (const auto *c : {&o2.samples, &o2.primalScale, &o2.d2min, &o2.d2max, &o2.blend, &o2.R})
            for (float v : *c) EXPECT_TRUE(std::isfinite(v));
    }
}

// Fractional rates: one pixel in four still reconstructs, without holes.
TEST(FilterFlatland, QuarterSampleRateHasNoHoles) {
    Flatland f(LightShape::Rectangle, LightProfile::Gaussian);
    AddRandomSegments(f, 30, 1.6, 2.4, 5);
    auto db = MakeDatabase(f.Sparse(0.25, 7));
    EXPECT_NEAR(double(db->Header().count), f.width * f.height / 4.0, 1.0);
    ReconstructStats stats;
    ReconstructOutput out = Reconstruct(*db, f.MakeReceivers(), ReconstructParams(), DetectParams(), &stats);
    Errors e = ErrorsAgainstExact(f, [&](size_t p) { return double(out.V[p]); });
    printf("quarter rate: rmse %.4f max %.4f\n", e.rmse, e.maxAbs);
    EXPECT_LT(e.rmse, 0.06);
}

// The sequence: every aligned block of 4 (16) consecutive indices puts one
// point in each cell of a 2x2 (4x4) partition of the unit square.
TEST(Sequence, AlignedBlocksAreStratified) {
    for (uint32_t seed : {1u, 77u}) {
        for (uint32_t block : {4u, 16u, 64u}) {
            const uint32_t side = uint32_t(std::lround(std::sqrt(double(block))));
            for (uint32_t start = 0; start < 4096; start += block) {
                std::vector<int> cells(block, 0);
                for (uint32_t i = start; i < start + block; ++i) {
                    double u, v;
                    SobolPoint2D(i, seed, &u, &v);
                    ASSERT_TRUE(u >= 0 && u < 1 && v >= 0 && v < 1);
                    ++cells[uint32_t(v * side) * side + uint32_t(u * side)];
                }
                for (int c : cells) ASSERT_EQ(c, 1) << "block " << block << " at " << start;
            }
        }
    }
    // Fractional rates give each pixel its share of the sequence.
    uint64_t total = 0, first;
    uint32_t count;
    for (uint64_t m = 0; m < 1024; ++m) {
        SparseShare(m, 0.25, &first, &count);
        EXPECT_LE(count, 1u);
        total += count;
    }
    EXPECT_EQ(total, 256u);
    EXPECT_EQ(MortonIndex(3, 5), 0b100111u);
}

}  // namespace

namespace {
// A flatland receiver that the light reaches unblocked, though occluders lie
// just outside its light cone: one at depth 2 inside the frustum's margin
// (so its depth bounds are [2, 2] and the filter runs, at its widest), and
// one at depth 3.4 beside it, outside the frustum, that blocks many of the
// rays the wide filter gathers (issue 9, item 2).
struct LitBesideShadows {
    Flatland f{LightShape::Disc, LightProfile::Gaussian};
    uint32_t i0 = 120;  // the lit receiver's column
    LitBesideShadows() {
        const double x0 = f.PixelX(i0);
        // Light cone at depth z: x0 z / d1 +- a (1 - z / d1); the frustum adds
        // PixelFrustumMargin (2 footprints) times z / d1.
        const double a = f.light.halfExtent[0];
        auto edge = [&](double z) { return x0 * z / f.d1 + a * (1 - z / f.d1); };
        const double margin = 2 * f.Footprint();
        f.segments.push_back({2.0, edge(2.0) + 0.3 * margin * 2.0 / f.d1, 0.6});
        f.segments.push_back({3.4, edge(3.4) + 0.3, 0.7});
    }
};
}  // namespace

// The lit receiver above comes out lit through the filter: a sample blocked
// at a depth outside the receiver's bounds tells nothing about what blocks
// it (METHOD.md section 9), so it counts as unblocked.
TEST(FilterFlatland, LitReceiverBesideShadowsThroughTheFilter) {
    LitBesideShadows s;
    ASSERT_EQ(s.f.ExactV(s.f.PixelX(s.i0)), 1.0);  // the set-up: nothing blocks it
    ASSERT_LT(s.f.ExactV(s.f.PixelX(s.i0 + 25)), 0.9);  // and a neighbour is in shadow
    auto db = MakeDatabase(s.f.Sparse(4, 7));
    ReconstructOutput out = Reconstruct(*db, s.f.MakeReceivers(), ReconstructParams(), DetectParams(), nullptr);
    for (uint32_t j = 0; j < s.f.height; ++j) {
        const size_t p = size_t(j) * s.f.width + s.i0;
        EXPECT_EQ(out.blend[p], 1.0f) << "row " << j << ": filtered, not Monte Carlo";
        EXPECT_GT(out.d2max[p], 0) << "row " << j << ": an occluder lies in its frustum, so the filter ran";
        EXPECT_GT(out.samples[p], 500) << "row " << j;
        EXPECT_GE(out.V[p], 0.999f) << "row " << j;
    }
}

// Lit without evidence (sample --evidence-spp, SAMPLES.md 2.5 item 6): a
// pixel whose frustum holds no indexed hit but whose own rays met an
// occluder the shared rays missed takes their Monte Carlo estimate, not 1;
// its neighbours, without such rays, stay exactly lit. With 8 or more times
// as many own-only rays as shared ones (bin/sample's own sequence from
// point 0), the estimate is theirs alone; with fewer, all of the pixel's.
// The same with the own-only rays as a tally (SAMPLES.md 2.6): the same
// estimate, count and decision.
TEST(FilterFlatland, UnprovenLitPixelTakesItsOwnRays) {
    for (const bool asTally : {false, true})
    for (const uint32_t ownRays : {16u, 4u}) {
        SCOPED_TRACE(ownRays);
        SCOPED_TRACE(asTally ? "tally" : "records");
        Flatland f(LightShape::Disc, LightProfile::Gaussian);  // no occluder: every shared ray unblocked
        SampleFile sf = f.Sparse(1, 7);
        const uint32_t p = f.width * (f.height / 2) + 100;
        SampleRecord shared{};
        for (const SampleRecord &r : sf.records)
            if (r.pixel == p) shared = r;
        ASSERT_EQ(shared.pixel, p);
        const bool ownOnly = ownRays >= 8;
        double weighted = ownOnly ? 0 : f.light.Profile(shared.y1, shared.y2), total = weighted;
        OwnTally tally{p, 0, 0, 0, 0};
        double tallyWeight = 0, tallyVisible = 0;
        for (uint32_t k = 0; k < ownRays; ++k) {  // every other one blocked near the receiver
            double u, v, y1, y2;
            SobolPoint2D(k, 99, &u, &v);
            WarpToLight(f.light, u, v, &y1, &y2);
            SampleRecord r = shared;
            r.y1 = float(y1);
            r.y2 = float(y2);
            r.d2 = k % 2 == 0 ? float(0.95 * f.d1) : kUnoccluded;
            const double w = f.light.Profile(r.y1, r.y2);
            total += w;
            if (r.d2 < 0) weighted += w;
            if (!asTally) {
                sf.records.push_back(r);
                continue;
            }
            ++tally.rays;
            tallyWeight += w;
            if (r.d2 < 0) ++tally.visibleRays, tallyVisible += w;
        }
        tally.weight = float(tallyWeight);
        tally.visibleWeight = float(tallyVisible);
        if (asTally) sf.tallies = {tally};
        sf.header.count = sf.records.size();
        auto db = MakeDatabase(sf);
        ASSERT_EQ(db->Header().indexedCount, uint64_t(f.width) * f.height);  // the extra rays are own-only
        ReconstructOutput out = Reconstruct(*db, f.MakeReceivers(), ReconstructParams(), DetectParams(), nullptr);
        EXPECT_NEAR(out.V[p], weighted / total, 1e-6);
        EXPECT_LT(out.V[p], 0.9f);
        EXPECT_EQ(out.blend[p], 0.0f) << "its own Monte Carlo estimate";
        EXPECT_EQ(out.own[p], float(ownOnly ? ownRays : ownRays + 1)) << "the rays it counted";
        EXPECT_EQ(out.V[p - 1], 1.0f);
        EXPECT_EQ(out.V[p + 1], 1.0f);
    }
}

// A near-field pixel whose filter would weigh less than kMinFilterBlend
// beside its own rays (an occluder within 0.5% of its depth) takes its own
// rays alone, its bounds not computed, the same pixels whether its tile
// decides (FindOwnRaysAlone, NearFieldGroup) or it plans alone (PlanPixel),
// the same image at every --tile; a pixel with a heavier filter, or
// without rays of its own, keeps its filter. Flatland: strips 0.3% above
// the receivers (t 0.03) beside strips 1% (t 0.1) and 7% (t 0.75) above
// them, a shared and 64 own rays per pixel but none in every fifth column,
// a masked pixel in every seventh, one behind the light in every eleventh.
TEST(FilterFlatland, NearFieldPixelsSkipAFilterTooLightToMatter) {
    Flatland f(LightShape::Disc, LightProfile::Gaussian);
    for (int k = 0; k < 12; ++k) {
        const double c = -1.9 + 0.32 * k;
        const double depth = k % 3 == 0 ? 0.997 : k % 3 == 1 ? 0.93 : 0.99;
        f.segments.push_back({depth * f.d1, c, c + 0.12});
    }
    auto hasOwnRays = [](uint32_t i) { return i % 5 != 2; };
    auto masked = [&](uint32_t p) { return p % 7 == 3; };
    SampleFile sf = f.Sparse(1, 3);
    for (uint32_t j = 0; j < f.height; ++j)
        for (uint32_t i = 0; i < f.width; ++i)
            for (uint32_t k = 0; k < (hasOwnRays(i) && !masked(j * f.width + i) ? 64u : 0u); ++k) {
                double u, v;
                SobolPoint2D(k, 1000 + j * f.width + i, &u, &v);
                sf.records.push_back(f.Trace(j * f.width + i, f.PixelX(i), f.PixelY(j), u, v));
            }
    // Masked pixels and the columns without own rays have none at all.
    sf.records.erase(std::remove_if(sf.records.begin(), sf.records.end(),
                                    [&](const SampleRecord &r) { return masked(r.pixel) || !hasOwnRays(r.pixel % f.width); }),
                     sf.records.end());
    sf.header.count = sf.records.size();
    auto db = MakeDatabase(sf);
    Receivers rc = f.MakeReceivers();
    for (size_t p = 0; p < rc.mask.size(); ++p) {
        if (masked(uint32_t(p))) rc.mask[p] = 0;
        if (p % 11 == 5) rc.P[2][p] = -1;  // behind the light: unlit, no frustum (CollectTileRuns leaves it out)
    }
    std::vector<float> first;
    for (const uint32_t tile : {1u, 8u, 5u}) {
        SCOPED_TRACE(tile);
        ReconstructParams params;
        params.gather.tileSize = tile;
        ReconstructOutput out = Reconstruct(*db, rc, params, DetectParams(), nullptr);
        if (first.empty()) first = out.V;
        else EXPECT_EQ(out.V, first) << "the image depends on --tile";
        const PixelContext ctx(*db, rc, params);
        uint32_t skipped = 0, blended = 0, withoutOwn = 0;
        for (uint32_t j = 0; j < f.height; ++j)
            for (uint32_t i = 0; i < f.width; ++i) {
                const uint32_t p = j * f.width + i;
                if (!rc.Hit(p)) continue;
                const PixelPlan alone = PlanPixel(ctx, i, j);
                if (p % 11 == 5) {
                    EXPECT_EQ(out.V[p], 0.0f) << "pixel " << i << " is unlit";
                }
                if (alone.done) continue;  // unlit, or no occluder in its frustum
                const bool own = OwnRayCount(*db, p) > 0;
                // Query's bounds, as the axis-aligned filter reads them.
                const bool ownRaysAlone = own && !FilterWorthBlending(f.d1, alone.q.d2max, params.shape.blend);
                EXPECT_EQ(alone.r.d2max == -1.0f, ownRaysAlone) << "pixel " << i;
                EXPECT_EQ(out.d2max[p], alone.r.d2max) << "pixel " << i << ": tile and lone plan agree";
                if (ownRaysAlone) {
                    ++skipped;
                    EXPECT_EQ(out.blend[p], 0.0f) << "pixel " << i;
                    double weighted = 0, total = 0;
                    uint32_t count = 0;
                    ASSERT_TRUE(OwnEstimate(*db, f.light, p, &weighted, &total, &count));
                    EXPECT_NEAR(out.V[p], weighted / total, 1e-6) << "pixel " << i << ": its own rays alone";
                    const FilterShape shape =
                        ComputeFilterShape(f.d1, alone.footprint, alone.q.d2min, alone.q.d2max, f.light, params.shape);
                    EXPECT_LT(shape.blendT, kMinFilterBlend) << "pixel " << i;
                } else {
                    EXPECT_GE(out.d2max[p], 0.0f) << "pixel " << i;
                    blended += own && out.blend[p] > 0 && out.blend[p] < 1;
                    withoutOwn += !own && out.samples[p] > 0;
                }
            }
        EXPECT_GT(skipped, 100u);
        EXPECT_GT(blended, 100u);
        EXPECT_GT(withoutOwn, 50u) << "pixels without own rays keep their filter";
    }
}

// More rays, lower error, with default options only (issue 9): random
// occluder segments in a depth band at 1, 4 and 16 rays per pixel.
TEST(FilterFlatland, ErrorFallsWithRaysAtDefaults) {
    Flatland f(LightShape::Disc, LightProfile::Gaussian);
    AddRandomSegments(f, 40, 1.6, 2.4, 11);
    double previous = 1;
    for (double spp : {1.0, 4.0, 16.0}) {
        Result r = RunFlatland(f, spp, ReconstructParams());
        printf("flatland defaults, %g spp: rmse %.4f max %.4f (MC16 %.4f)\n", spp, r.ours.rmse, r.ours.maxAbs,
               r.mc16.rmse);
        EXPECT_LT(r.ours.rmse, 0.8 * previous) << spp << " spp";
        previous = r.ours.rmse;
    }
}

// Two occluder layers far apart in depth (issue 9, wide wedges): one filter
// over the whole wedge [1.0, 3.0] is narrow and noisy; a filter per depth
// layer (ReconstructParams::depthLayers) is wide, and V is the layers' product of
// transmittances per light stratum. Against the exact V, at 1 and 4 rays.
// Measured: one filter 0.0537 and 0.0289, depth layers 0.0279 and 0.0173
// (0.0338 and 0.0192 before --layer-cell-samples 0.25; the strips make this flatland the worst case for the product: its
// patterns vary along one light axis, the light cells are 2D).
// Two bands of 30 random segments each, [near, near + thickness] and
// [far - thickness, far], under a Gaussian disc light; and the paper's one
// filter over the whole wedge, to compare depth layers with.
Flatland TwoLayerFlatland(double near, double far, double thickness, uint32_t seed) {
    Flatland f(LightShape::Disc, LightProfile::Gaussian);
    AddRandomSegments(f, 30, near, near + thickness, seed);
    AddRandomSegments(f, 30, far - thickness, far, seed + 1);
    return f;
}

ReconstructParams OneFilter() {
    ReconstructParams one;
    one.layers.maxLayers = 1;
    return one;
}

TEST(FilterFlatland, DepthLayersBeatOneWideWedge) {
    const Flatland f = TwoLayerFlatland(1.0, 3.0, 0.05, 21);
    const ReconstructParams one = OneFilter();
    double previous = 1;
    for (double spp : {1.0, 4.0}) {
        const Result wedge = RunFlatland(f, spp, one), layers = RunFlatland(f, spp, ReconstructParams());
        printf("two layers, %g spp: one filter %.4f, depth layers %.4f (MC16 %.4f)\n", spp, wedge.ours.rmse,
               layers.ours.rmse, layers.mc16.rmse);
        EXPECT_LT(layers.ours.rmse, 0.8 * wedge.ours.rmse) << spp << " spp";
        EXPECT_LT(layers.ours.rmse, 0.8 * previous) << spp << " spp";
        previous = layers.ours.rmse;
    }
}

// The same where one filter over the whole wedge would already reach its
// width cap (a receiver far behind both layers: a small range of inverse
// slopes), the case grids at 1024x1024 showed: the layers are split anyway,
// since each layer's reprojection is then nearly exact. The old rule (split
// only below the cap) left these as one filter: the test fails with it.
TEST(FilterFlatland, DepthLayersSplitAlsoAtTheWidthCap) {
    const Flatland f = TwoLayerFlatland(0.5, 1.02, 0.02, 23);
    const ReconstructParams one = OneFilter();
    const RayDbHeader h = MakeDatabase(f.Sparse(1, 7))->Header();
    const double fp[2] = {f.Footprint(), f.Footprint()};
    const FilterShape wide = ComputeFilterShape(f.d1, fp, h.d2min, h.d2max, h.light, ReconstructParams().shape);
    ASSERT_GE(wide.halfWidth[0], AutoMaxRadius(1) * f.Footprint()) << "the set-up: one filter at its cap";
    const Result wedge = RunFlatland(f, 1, one), layers = RunFlatland(f, 1, ReconstructParams());
    printf("two layers, filter at its cap: one filter %.4f, depth layers %.4f\n", wedge.ours.rmse, layers.ours.rmse);
    EXPECT_LT(layers.ours.rmse, 0.8 * wedge.ours.rmse);
}

// Bars with a depth of their own (0.04 deep: 11 stacked strips, so that
// rays that miss a bar's top face meet its sides), the grids scene's low
// grid: the layer is thin (its inverse slopes span 8% of their mean), and
// reprojecting each blocked sample along its own occluder depth
// (ShapeParams::ownDepthSpread) must beat the layer's mean shear against
// the exact V, and fall with the rays. Measured: 4 spp 0.0210 -> 0.0197,
// 16 spp 0.0146 -> 0.0134 (the flatland's floor, about 0.013 at 64 spp
// either way, is elsewhere: its strips vary along one light axis only).
TEST(FilterFlatland, ThinLayerBlockedSamplesTakeTheirOwnDepth) {
    Flatland f(LightShape::Disc, LightProfile::Gaussian);
    // The bars whose shadows reach the image, x in [-2, 2].
    for (int i = 0; i < 17; ++i) {
        const double c = -2 + 0.25 * i, w = 0.07 + 0.005 * (i % 5);
        for (int j = 0; j <= 10; ++j) f.segments.push_back({3.4 + 0.004 * j, c - w / 2, c + w / 2});
    }
    ReconstructParams meanShear;
    meanShear.shape.ownDepthSpread = 0;
    const RayDbHeader h = MakeDatabase(f.Sparse(4, 7))->Header();
    const double fp[2] = {f.Footprint(), f.Footprint()};
    const FilterShape shape = ComputeFilterShape(f.d1, fp, h.d2min, h.d2max, h.light, ReconstructParams().shape);
    ASSERT_TRUE(shape.ownDepth) << "the set-up: a thin layer, d2 in [" << h.d2min << ", " << h.d2max << "]";
    std::vector<double> exact(f.width);  // the strips are unbounded in x2
    for (uint32_t i = 0; i < f.width; ++i) exact[i] = f.ExactV(f.PixelX(i));
    const Receivers rc = f.MakeReceivers();
    auto rmse = [&](double spp, const ReconstructParams &params) {
        auto db = MakeDatabase(f.Sparse(spp, 7));
        ReconstructStats stats;
        const ReconstructOutput out = Reconstruct(*db, rc, params, DetectParams(), &stats);
        double sum = 0;
        for (size_t p = 0; p < out.V.size(); ++p) sum += std::pow(out.V[p] - exact[p % f.width], 2);
        return std::sqrt(sum / double(out.V.size()));
    };
    double previous = 0;
    for (double spp : {4.0, 16.0}) {
        const double mean = rmse(spp, meanShear), own = rmse(spp, ReconstructParams());
        printf("thick bars, %g spp: mean shear %.4f, own depth %.4f\n", spp, mean, own);
        EXPECT_LT(own, 0.95 * mean) << spp << " spp";
        if (previous > 0) {
            EXPECT_LT(own, 0.8 * previous) << spp << " spp";
        }
        previous = own;
    }
}

// The plane tables (planesplat.h) against every filter weighing every
// candidate (ReconstructParams::planeSplat = false), where the table is exact in
// the limit: one parallel plane, whose V is a convolution for any filter
// width. Both against the exact V, the tables must serve the filters (at
// their cap here) and be as accurate within 10% (they hold more samples: the
// whole database's, not only the filter's box). Measured:
// uniform light, gather 0.0163, tables 0.0115; Gaussian 0.0133 and 0.0096.
TEST(FilterTables, ParallelPlaneAsAccurateAsTheGather) {
    for (LightProfile profile : {LightProfile::Uniform, LightProfile::Gaussian}) {
        Flatland f = ParallelPlane(profile);
        f.height = 24;
        ReconstructParams gather, tables;
        gather.estimator.planeTables = false;
        const Result g = RunFlatland(f, 1, gather), t = RunFlatland(f, 1, tables);
        printf("parallel plane %s: gather %.4f, tables %.4f (%llu of %llu filters)\n",
               profile == LightProfile::Uniform ? "uniform" : "gaussian", g.ours.rmse, t.ours.rmse,
               (unsigned long long)(t.stats.tableFilters), (unsigned long long)t.stats.filtered);
        EXPECT_EQ(g.stats.tableFilters, 0u);
        // Of the filters evaluated (the lattice interpolates the others).
        EXPECT_GT(t.stats.tableFilters, (t.stats.filtered - t.stats.interpolated) / 2);
        EXPECT_LT(t.ours.rmse, 1.1 * g.ours.rmse);
        EXPECT_LT(t.ours.rmse, 0.02);
    }
}

// The same where the tables meet what they approximate: two thin layers
// far apart (each filter at its cap, on its own plane, V the product of the
// layers), a receiver row's tiles across the shadows' edges. The error must
// still fall with the rays, and stay within 10% of the gather's. Measured at
// 1, 4, 16 spp: gather 0.0335, 0.0193, 0.0161; tables 0.0337, 0.0189, 0.0154.
TEST(FilterTables, TwoLayersAsAccurateAsTheGatherAndFalling) {
    Flatland f(LightShape::Disc, LightProfile::Gaussian);
    AddRandomSegments(f, 30, 1.0, 1.05, 21);
    AddRandomSegments(f, 30, 2.95, 3.0, 22);
    f.height = 8;
    ReconstructParams gather, tables;
    gather.estimator.planeTables = false;
    double previous = 1;
    for (double spp : {1.0, 4.0, 16.0}) {
        const Result g = RunFlatland(f, spp, gather), t = RunFlatland(f, spp, tables);
        printf("two layers, %g spp: gather %.4f, tables %.4f (%llu table filters)\n", spp, g.ours.rmse, t.ours.rmse,
               (unsigned long long)(t.stats.tableFilters));
        // Layers 0.05 deep (about 0.0125 of d1): tables at 1 spp, the
        // gather above 1.6 (PlaneMaxThickness).
        if (spp == 1) {
            EXPECT_GT(t.stats.tableFilters, 0u);
        }
        if (spp == 16) {
            EXPECT_EQ(t.stats.tableFilters, 0u);
        }
        EXPECT_LT(t.ours.rmse, 1.1 * g.ours.rmse) << spp << " spp";
        EXPECT_LT(t.ours.rmse, 0.9 * previous) << spp << " spp";  // 4 -> 16: 0.81 (the gather 0.83)
        previous = t.ours.rmse;
    }
}

TEST(FilterShape, SplitDepthLayersAtTheWidestGaps) {
    using I = DepthBoundsMap::Interval;
    const std::vector<I> three = {{1.0, 1.05}, {1.06, 1.1}, {2.0, 2.05}, {3.3, 3.4}};
    // d1 = 4: s = d2 / (4 - d2) is 0.33 .. 0.38, 1 .. 1.05, 4.7 .. 5.7.
    std::vector<DepthLayer> l = SplitDepthLayers(4, three, 3, 0.1);
    ASSERT_EQ(l.size(), 3u);
    EXPECT_EQ(l[0].lo, 1.0);
    EXPECT_EQ(l[0].hi, 1.1);  // the small gap stays inside a layer
    EXPECT_EQ(l[1].lo, 2.0);
    EXPECT_EQ(l[2].hi, 3.4);
    l = SplitDepthLayers(4, three, 2, 0.1);  // only the widest gap
    ASSERT_EQ(l.size(), 2u);
    EXPECT_EQ(l[0].hi, 2.05);
    EXPECT_EQ(l[1].lo, 3.3);
    EXPECT_EQ(SplitDepthLayers(4, three, 3, 0.9).size(), 1u);  // no gap that wide
    EXPECT_EQ(SplitDepthLayers(4, three, 1, 0.1).size(), 1u);
    EXPECT_TRUE(SplitDepthLayers(4, {}, 3, 0.1).empty());
    // A floor on the gap in s itself (a capped filter: pixelplan.cpp): the
    // gaps are 0.62 and 3.66 wide in s.
    l = SplitDepthLayers(4, three, 3, 0.1, 0, 1.0);
    ASSERT_EQ(l.size(), 2u);
    EXPECT_EQ(l[0].hi, 2.05);
    EXPECT_EQ(SplitDepthLayers(4, three, 3, 0.1, 0, 0.6).size(), 3u);
    EXPECT_EQ(SplitDepthLayers(4, three, 3, 0.1, 0, 5.0).size(), 1u);
}

// Slabs: a layer wider in s than slabSlopes is cut into equal widths of s,
// the widest layer first, up to maxLayers in all; gap layers stay whole.
TEST(FilterShape, SplitDepthLayersCutsWideLayersIntoSlabs) {
    using I = DepthBoundsMap::Interval;
    auto s = [](double d2) { return d2 / (4 - d2); };  // d1 = 4
    const std::vector<I> band = {{1.0, 1.5}, {1.5, 2.0}};  // s 0.33 .. 1: one continuous layer
    EXPECT_EQ(SplitDepthLayers(4, band, 3, 0.25).size(), 1u);     // no slabs asked
    EXPECT_EQ(SplitDepthLayers(4, band, 3, 0.25, 1.0).size(), 1u);  // already narrower than that
    std::vector<DepthLayer> l = SplitDepthLayers(4, band, 3, 0.25, 0.3);  // 0.67 / 0.3: three slabs
    ASSERT_EQ(l.size(), 3u);
    EXPECT_EQ(l[0].lo, 1.0);
    EXPECT_EQ(l[2].hi, 2.0);
    for (int k = 0; k < 3; ++k) EXPECT_NEAR(s(l[k].hi) - s(l[k].lo), (1 - 1 / 3.0) / 3, 1e-12) << k;
    EXPECT_DOUBLE_EQ(l[0].hi, l[1].lo);
    EXPECT_EQ(SplitDepthLayers(4, band, 2, 0.25, 0.3).size(), 2u);  // maxLayers bounds them
    // A thin layer and a thick one far apart: the gap first, then slabs in
    // the thick one only.
    const std::vector<I> two = {{0.5, 0.52}, {2.0, 2.5}};  // s 0.14 .. 0.15, 1 .. 1.67
    l = SplitDepthLayers(4, two, 3, 0.25, 0.4);
    ASSERT_EQ(l.size(), 3u);
    EXPECT_EQ(l[0].lo, 0.5);
    EXPECT_EQ(l[0].hi, 0.52);
    EXPECT_EQ(l[1].lo, 2.0);
    EXPECT_EQ(l[2].hi, 2.5);
    EXPECT_NEAR(s(l[1].hi) - s(l[1].lo), s(l[2].hi) - s(l[2].lo), 1e-12);
}

namespace {

// The axis-aligned filter (Mehta et al. 2012, reconstruct/axisaligned.h):
// its width and its rays per pixel as the paper gives them, worked by hand.
// d1 = 4, occluders in [1, 2], footprint 0.01, light deviation 0.5:
// s1 = 3, s2 = 1, beta = max(0.5 * 1, (4 / 2) * 0.01) / 3 = 1/6, and
// n = 4 (1 + 3)^2 (2 sqrt(1e-4 / 1) + 1/2)^2 = 64 * 0.52^2 = 17.3056.
TEST(AxisAligned, FormulasAsPublished) {
    const double fp[2] = {0.01, 0.01}, sigma[2] = {0.5, 0.5};
    EXPECT_NEAR(AxisAlignedBeta(4, 2, 0.01, 0.5, 1), 1.0 / 6, 1e-12);
    EXPECT_NEAR(AxisAlignedRays(4, 1, 2, fp, sigma, 1), 17.3056, 1e-9);
    // mu = 2 halves the width and asks for (1 + 6)^2 (0.04 + 0.5)^2 * 4 rays.
    EXPECT_NEAR(AxisAlignedBeta(4, 2, 0.01, 0.5, 2), 1.0 / 12, 1e-12);
    EXPECT_NEAR(AxisAlignedRays(4, 1, 2, fp, sigma, 2), 4 * 49 * 0.54 * 0.54, 1e-9);
    // Close to the occluder the penumbra vanishes: the pixel term,
    // (d1 / d2max) footprint / 3, is the width's floor.
    EXPECT_NEAR(AxisAlignedBeta(2.001, 2, 0.01, 0.5, 1), (2.001 / 2) * 0.01 / 3, 1e-12);
    // A wider wedge (d2min nearer the light) wants more rays.
    EXPECT_GT(AxisAlignedRays(4, 0.5, 2, fp, sigma, 1), AxisAlignedRays(4, 1, 2, fp, sigma, 1));
}

TEST(AxisAligned, LightDeviation) {
    Light L;
    L.shape = LightShape::Rectangle;
    L.profile = LightProfile::Uniform;
    L.halfExtent[0] = 0.6;
    L.halfExtent[1] = 0.3;
    double s[2];
    LightDeviation(L, s);
    EXPECT_NEAR(s[0], 0.6 / std::sqrt(3.0), 1e-4);  // uniform on [-a, a]: a / sqrt(3)
    EXPECT_NEAR(s[1], 0.3 / std::sqrt(3.0), 1e-4);
    L.shape = LightShape::Disc;
    L.halfExtent[0] = L.halfExtent[1] = 1;
    LightDeviation(L, s);
    EXPECT_NEAR(s[0], 0.5, 2e-3);  // uniform disc of radius R: R / 2 per axis
    EXPECT_NEAR(s[1], 0.5, 2e-3);
    L.profile = LightProfile::Gaussian;
    L.sigma = 0.2;  // 5 deviations inside the disc: the Gaussian's own
    LightDeviation(L, s);
    EXPECT_NEAR(s[0], 0.2, 2e-3);
}

// On random occluder segments in a depth band: better than Monte Carlo at
// the same 16 rays, and lower again at 64 (the default mu narrows the
// filter as rays are added).
// Measured: 16 spp 0.0111 against Monte Carlo 16's 0.0667; 64 spp 0.0070.
TEST(AxisAligned, BeatsMonteCarloAndConverges) {
    Flatland f(LightShape::Rectangle, LightProfile::Gaussian);
    AddRandomSegments(f, 40, 1.6, 2.4, 11);
    ReconstructParams params;
    params.filter = FilterKind::AxisAligned;
    const Result r16 = RunFlatland(f, 16, params);
    const Result r64 = RunFlatland(f, 64, params);
    printf("flatland axis-aligned: 16 spp rmse %.4f (MC16 %.4f), 64 spp %.4f; %llu of %llu pixels filtered\n",
           r16.ours.rmse, r16.mc16.rmse, r64.ours.rmse, (unsigned long long)r16.stats.filtered,
           (unsigned long long)r16.stats.pixels);
    EXPECT_LT(r16.ours.rmse, 0.6 * r16.mc16.rmse);
    EXPECT_LT(r64.ours.rmse, 0.75 * r16.ours.rmse);
    EXPECT_GT(r16.stats.filtered, r16.stats.pixels / 2);
    EXPECT_GT(r64.stats.axisAlignedMu, 1.0);
}

// Receivers whose light frustum holds no occluder are exactly lit, and the
// Gaussian never carries a neighbour's shadow onto them; those in the
// penumbra are filtered.
TEST(AxisAligned, LitReceiversStayExactlyLit) {
    Flatland f(LightShape::Rectangle, LightProfile::Uniform);
    f.segments.push_back({2.0, -1.6, -1.2});
    auto db = MakeDatabase(f.Sparse(16, 7));
    ReconstructParams params;
    params.filter = FilterKind::AxisAligned;
    const ReconstructOutput out = Reconstruct(*db, f.MakeReceivers(), params, DetectParams(), nullptr);
    size_t lit = 0, filtered = 0;
    for (uint32_t j = 0; j < f.height; ++j)
        for (uint32_t i = 0; i < f.width; ++i) {
            const uint32_t p = j * f.width + i;
            // The light's shadow of [-1.6, -1.2] from depth 2 on depth 4 spans
            // [-3.7, -1.9]; past x = -1 no ray of the pixel meets it.
            if (f.PixelX(i) > -1) {
                EXPECT_EQ(out.V[p], 1.0f) << "pixel " << i;
                ++lit;
            }
            filtered += out.beta[p] > 0;
        }
    EXPECT_GT(lit, 0u);
    EXPECT_GT(filtered, 0u);
}

}  // namespace

// The lattice's sweeps (lattice.h): the first holds the pixels on the
// coarsest lattice, and every later sweep's stencil reads only pixels of
// earlier sweeps, so its neighbours are final whatever the tiles' order.
TEST(Lattice, EverySweepReadsOnlyEarlierSweeps) {
    const uint32_t W = 37, H = 29;
    for (int levels = 0; levels <= kMaxLatticeLevels; ++levels) {
        std::vector<uint64_t> perSweep(size_t(LatticeSweeps(levels)), 0);
        for (uint32_t y = 0; y < H; ++y)
            for (uint32_t x = 0; x < W; ++x) {
                const LatticeStencil st = LatticeStencilOf(x, y, levels);
                ASSERT_GE(st.sweep, 0);
                ASSERT_LT(st.sweep, LatticeSweeps(levels));
                ++perSweep[size_t(st.sweep)];
                const uint32_t S = 1u << levels;
                ASSERT_EQ(st.sweep == 0, x % S == 0 && y % S == 0) << x << " " << y << " levels " << levels;
                if (st.sweep == 0) continue;
                for (int o : {-3, -1, 1, 3}) {
                    const int64_t xx = int64_t(x) + (st.axis == 0 ? o * int64_t(st.step) : 0);
                    const int64_t yy = int64_t(y) + (st.axis == 1 ? o * int64_t(st.step) : 0);
                    if (xx < 0 || yy < 0 || xx >= W || yy >= H) continue;
                    ASSERT_LT(LatticeStencilOf(uint32_t(xx), uint32_t(yy), levels).sweep, st.sweep)
                        << "pixel " << x << " " << y << " reads " << xx << " " << yy << ", levels " << levels;
                }
            }
        for (uint64_t c : perSweep) EXPECT_GT(c, 0u) << "levels " << levels;
    }
}

// The interpolation's test: a line or a gentle curve is interpolated (the
// cubic: exact on both), a step, an edge's inflection (the two second
// differences cancel in their sum) or a curve beyond the tolerance is not.
TEST(Lattice, InterpolatesOnlyWhereNearlyLinear) {
    double V = -1;
    const double line[4] = {0.2, 0.3, 0.4, 0.5};
    ASSERT_TRUE(InterpolateLattice(line, 1e-3, &V));
    EXPECT_NEAR(V, 0.35, 1e-12);
    // v = 0.5 + 0.001 t^2 at t = -3, -1, 1, 3: second differences 0.008
    // (error estimate 0.001), the cubic exact at t = 0.
    const double curve[4] = {0.509, 0.501, 0.501, 0.509};
    ASSERT_TRUE(InterpolateLattice(curve, 2e-3, &V));
    EXPECT_NEAR(V, 0.5, 1e-12);
    EXPECT_FALSE(InterpolateLattice(curve, 0.5e-3, &V));
    const double step[4] = {0, 0, 1, 1}, edge[4] = {0.53, 0.412, 0.123, 0.0};
    EXPECT_FALSE(InterpolateLattice(step, 0.1, &V));
    EXPECT_FALSE(InterpolateLattice(edge, 5e-3, &V));  // the complex scene's, 16 spp: filtered V 0.379 there
}

// Interpolating on the lattice must keep the image's error: against the
// exact V, within 2% of every pixel filtered, while it skips filters; lit
// pixels (no occluder in their frustum) stay exactly 1, and the tiles'
// size changes nothing. Measured: all filtered 0.0152, lattice 0.0154,
// 2266 of 5760 filtered pixels interpolated.
TEST(FilterLattice, InterpolationKeepsTheErrorAndTheLitPixels) {
    Flatland f(LightShape::Disc, LightProfile::Gaussian);
    AddRandomSegments(f, 40, 1.6, 2.4, 11);
    f.height = 24;
    auto db = MakeDatabase(f.Sparse(1, 7));
    Receivers rc = f.MakeReceivers();
    ReconstructParams every, lattice, tiles;
    every.lattice.levels = 0;
    tiles.gather.tileSize = 4;
    ReconstructStats se, sl, st;
    const ReconstructOutput a = Reconstruct(*db, rc, every, DetectParams(), &se);
    const ReconstructOutput b = Reconstruct(*db, rc, lattice, DetectParams(), &sl);
    const ReconstructOutput c = Reconstruct(*db, rc, tiles, DetectParams(), &st);
    const Errors ea = ErrorsAgainstExact(f, [&](size_t p) { return double(a.V[p]); });
    const Errors eb = ErrorsAgainstExact(f, [&](size_t p) { return double(b.V[p]); });
    printf("lattice: every pixel filtered %.4f, lattice %.4f (%llu of %llu filtered pixels interpolated)\n", ea.rmse,
           eb.rmse, (unsigned long long)sl.interpolated, (unsigned long long)sl.filtered);
    EXPECT_EQ(se.interpolated, 0u);
    EXPECT_GT(sl.interpolated, sl.filtered / 4);
    EXPECT_EQ(sl.filtered, se.filtered);
    EXPECT_LT(eb.rmse, 1.02 * ea.rmse);
    for (size_t i = 0; i < a.V.size(); ++i) {
        if (a.V[i] == 1.0f && a.layers[i] == 0) {
            EXPECT_EQ(b.V[i], 1.0f) << "lit pixel " << i;
        }
        if (b.interpolated[i] > 0) {
            EXPECT_EQ(b.visited[i], 0.0f) << "an interpolated pixel evaluated no filter";
        }
        EXPECT_EQ(b.V[i], c.V[i]) << "pixel " << i << " depends on the tiles";
    }
}

// A small light's hard shadows of thin occluders, two pixels wide: the
// lattice's stencil (neighbours 2 and 6 pixels apart) does not resolve
// them, so no pixel is interpolated from neighbours that may all miss a
// shadow between them (kLatticeCyclesPerSpacing), and the image keeps every
// pixel filtered's error. Measured: 0 of 3034 interpolated, both 0.0398;
// with the frequency test loosened to 8 cycles per spacing, the second
// differences alone: 661 interpolated, RMSE 0.0665 (fails).
TEST(FilterLattice, KeepsThinHardShadows) {
    Flatland f(LightShape::Disc, LightProfile::Uniform);
    f.light.halfExtent[0] = f.light.halfExtent[1] = 0.01;
    std::mt19937 rng(5);
    std::uniform_real_distribution<double> u(0, 1);
    for (int i = 0; i < 60; ++i) {
        const double depth = 1.6 + 0.8 * u(rng), c = -3 + 6 * u(rng), w = 0.004 + 0.008 * u(rng);
        f.segments.push_back({depth, c - w / 2, c + w / 2});
    }
    f.height = 24;
    auto db = MakeDatabase(f.Sparse(4, 3));
    Receivers rc = f.MakeReceivers();
    ReconstructParams every, lattice;
    every.lattice.levels = 0;
    ReconstructStats se, sl;
    const ReconstructOutput a = Reconstruct(*db, rc, every, DetectParams(), &se);
    const ReconstructOutput b = Reconstruct(*db, rc, lattice, DetectParams(), &sl);
    const Errors ea = ErrorsAgainstExact(f, [&](size_t p) { return double(a.V[p]); });
    const Errors eb = ErrorsAgainstExact(f, [&](size_t p) { return double(b.V[p]); });
    printf("thin hard shadows: every pixel filtered %.4f, lattice %.4f (%llu of %llu interpolated)\n", ea.rmse,
           eb.rmse, (unsigned long long)sl.interpolated, (unsigned long long)sl.filtered);
    EXPECT_LT(eb.rmse, 1.01 * ea.rmse);
    EXPECT_LT(sl.interpolated, sl.filtered / 100);
}

// Every level count, on an image whose sides are no multiple of the
// lattice's spacing: every receiver is stored once (A = 1, the pixel count
// the receivers'), some pixels are interpolated, and the image does not
// depend on the tiles.
TEST(FilterLattice, EveryLevelCoversEveryReceiver) {
    Flatland f(LightShape::Disc, LightProfile::Gaussian);
    AddRandomSegments(f, 40, 1.6, 2.4, 11);
    f.width = 237;
    f.height = 29;
    auto db = MakeDatabase(f.Sparse(1, 7));
    Receivers rc = f.MakeReceivers();
    uint64_t receivers = 0;
    for (size_t i = 0; i < size_t(rc.width) * rc.height; ++i) receivers += rc.Hit(i);
    for (int levels = 1; levels <= kMaxLatticeLevels; ++levels) {
        ReconstructParams p, q;
        p.lattice.levels = q.lattice.levels = levels;
        q.gather.tileSize = 3;
        ReconstructStats sp, sq;
        const ReconstructOutput a = Reconstruct(*db, rc, p, DetectParams(), &sp);
        const ReconstructOutput b = Reconstruct(*db, rc, q, DetectParams(), &sq);
        EXPECT_EQ(sp.pixels, receivers) << "levels " << levels;
        EXPECT_GT(sp.interpolated, 0u) << "levels " << levels;
        for (size_t i = 0; i < a.V.size(); ++i) {
            ASSERT_EQ(a.A[i], rc.Hit(i) ? 1.0f : 0.0f) << "pixel " << i << ", levels " << levels;
            ASSERT_EQ(a.V[i], b.V[i]) << "pixel " << i << " depends on the tiles, levels " << levels;
        }
    }
}
