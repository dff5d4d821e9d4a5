#include "planesplat.h"

#include <algorithm>
#include <cmath>

#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>
#include <tbb/parallel_reduce.h>

namespace slf {

double SplatPlaneDepth(const FilterQuery &q) {
    const double s = q.shape.shear[0];
    return s * q.d1 / (1 + s);
}

bool SplatEligible(const FilterQuery &q, const double footprint[2], double maxRadiusPixels, const Light &light) {
    const FilterShape &f = q.shape;
    if (!f.useFilter) return false;
    double fp[2];
    FilterFootprints(footprint, fp);  // the footprints the cap and primalScale are in
    for (int k = 0; k < 2; ++k) {
        if (!f.sheared[k] || !(f.shear[k] > 0) || f.shear[k] != f.shear[0]) return false;
        if (!(f.halfWidth[k] >= (1 - 1e-9) * maxRadiusPixels * fp[k])) return false;  // at CapHalfWidth
        // The theory's own half-width (primalScale footprints, halved) holds
        // every direction on the light: the layer is thin for this filter.
        if (!(0.5 * f.primalScale[k] * fp[k] >= 2 * light.halfExtent[k] / f.shear[k])) return false;
    }
    return true;
}

namespace {
// The table's prefix sums from its histogram (out->hist, two values per
// cell).
void BuildSummedAreaTable(PlaneSplat *out) {
    const uint32_t n0 = out->n[0], n1 = out->n[1];
    const double *hist = out->hist.data();
    // Prefix sums, the two values of a corner side by side:
    // sat[(i1 * (n0 + 1) + i0) * 2 + v] sums value v over the cells below i0
    // and i1 (one 32-byte read gives a lookup's two corners of a row). In
    // double: a table over the whole database sums a million samples'
    // weights, and float's rounding of such sums (6e-8 of them, 0.06 of a
    // sample's weight at 1024x1024) is as large as a light cell's share.
    // Each row's own prefix sums first, the rows in parallel; then each
    // row adds the one above, columns in parallel: the same additions, in
    // the same order, as row by row.
    const size_t stride = size_t(n0) + 1;
    out->sat.assign(stride * (size_t(n1) + 1) * 2, 0.0);
    double *sat = out->sat.data();
    tbb::parallel_for(tbb::blocked_range<uint32_t>(0, n1, 64), [&](const tbb::blocked_range<uint32_t> &rows) {
        for (uint32_t i1 = rows.begin(); i1 < rows.end(); ++i1) {
            double row[2] = {0, 0};
            const double *h = hist + size_t(i1) * n0 * 2;
            double *dst = sat + (size_t(i1) + 1) * stride * 2;
            for (uint32_t i0 = 0; i0 < n0; ++i0)
                for (int v = 0; v < 2; ++v) {
                    row[v] += h[i0 * 2 + v];
                    dst[(i0 + 1) * 2 + v] = row[v];
                }
        }
    });
    tbb::parallel_for(tbb::blocked_range<size_t>(0, stride * 2, 512), [&](const tbb::blocked_range<size_t> &cols) {
        for (uint32_t i1 = 1; i1 < n1; ++i1) {
            const double *above = sat + size_t(i1) * stride * 2;
            double *dst = sat + (size_t(i1) + 1) * stride * 2;
            for (size_t c = cols.begin(); c < cols.end(); ++c) dst[c] = above[c] + dst[c];
        }
    });
}

// The fine light cells' light weights, the greatest 1.
void SetProfile(const GatherContext &ctx, PlaneSplat *out) {
    double peak = 0;
    for (int f = 0; f < kFineStrata * kFineStrata; ++f) peak = std::max(peak, ctx.strata.fine[f]);
    for (int f = 0; f < kFineStrata * kFineStrata; ++f) out->profile[f] = peak > 0 ? ctx.strata.fine[f] / peak : 0;
}
}  // namespace

bool MatchesPlane(const FilterQuery &q, const PlaneKey &key, double tolerance) {
    const double tol = tolerance * q.d1;
    return std::fabs(SplatPlaneDepth(q) - key.D) <= tol && q.d2min >= key.d2min - tol && q.d2max <= key.d2max + tol;
}

void BuildGlobalPlaneSplat(const GatherContext &ctx, const PlaneKey &key, PlaneSplat *out) {
    const Light &L = ctx.db.Header().light;
    const GatherContext::Record *rec = ctx.records.data();
    const size_t N = ctx.records.size();
    const float valid = float(key.d2max) * (1 - 1e-6f), blockLo = float(key.d2min) * (1 - 1e-6f);
    const float visHi = float(key.d2max) * (1 + 1e-6f), Df = float(key.D);
    auto usable = [&](const GatherContext::Record &r) { return r.d1 >= valid && !(r.d2 >= 0 && r.d2 < blockLo); };
    // The records' extent at depth D (blocks of records in parallel: the
    // largest table, grids' plane at depth 3.4 of 2046 x 2011 cells, took
    // 0.22 s in one thread at 1024x1024, 1 spp, while the other planes
    // took 0.09 s).
    struct Extent {
        double lo[2] = {INFINITY, INFINITY}, hi[2] = {-INFINITY, -INFINITY};
    };
    constexpr size_t kBlock = size_t(1) << 16;
    const Extent extent = tbb::parallel_reduce(
        tbb::blocked_range<size_t>(0, N, kBlock), Extent{},
        [&](const tbb::blocked_range<size_t> &range, Extent e) {
            for (size_t j = range.begin(); j < range.end(); ++j) {
                const GatherContext::Record &r = rec[j];
                if (!usable(r)) continue;
                const double m0 = double(r.y1) + double(r.v1) * Df, m1 = double(r.y2) + double(r.v2) * Df;
                e.lo[0] = std::min(e.lo[0], m0), e.hi[0] = std::max(e.hi[0], m0);
                e.lo[1] = std::min(e.lo[1], m1), e.hi[1] = std::max(e.hi[1], m1);
            }
            return e;
        },
        [](Extent a, const Extent &b) {
            for (int k = 0; k < 2; ++k) a.lo[k] = std::min(a.lo[k], b.lo[k]), a.hi[k] = std::max(a.hi[k], b.hi[k]);
            return a;
        });
    double lo[2] = {extent.lo[0], extent.lo[1]}, hi[2] = {extent.hi[0], extent.hi[1]};
    out->D = key.D;
    out->splatted = 0;
    out->meanWeight = 1;
    const double k = std::clamp(key.D / key.d1, 0.0, 1 - 1e-6);
    double cell[2];
    for (int a = 0; a < 2; ++a) {
        cell[a] = 2 * L.halfExtent[a] * (1 - k) / (kFineStrata * kSplatSubcells);
        if (!(hi[a] >= lo[a])) lo[a] = hi[a] = 0;
    }
    // Coarser cells where the records spread over more than the budget.
    auto cellsFor = [&](int a) { return std::ceil((hi[a] - lo[a]) / cell[a]) + 2; };
    while (cellsFor(0) * cellsFor(1) > double(kGlobalSplatMaxCells)) cell[0] *= 1.5, cell[1] *= 1.5;
    for (int a = 0; a < 2; ++a) {
        out->n[a] = uint32_t(cellsFor(a));
        out->cell[a] = cell[a];
        out->origin[a] = lo[a] - 0.5 * cell[a];
    }
    const uint32_t n0 = out->n[0], n1 = out->n[1];
    out->hist.assign(size_t(n0) * n1 * 2, 0.0);
    double *hist = out->hist.data();
    const double inv0 = 1 / cell[0], inv1 = 1 / cell[1];
    // Each record's cell (twice it, plus 1 if visible; kNone: not in the
    // table), blocks of records in parallel; then bands of the table's rows
    // in parallel, each adding its records in record order: every cell's
    // sums the same additions, in the same order, as one pass.
    constexpr uint32_t kNone = UINT32_MAX;
    std::vector<uint32_t> slot(N);
    tbb::parallel_for(tbb::blocked_range<size_t>(0, N, kBlock), [&](const tbb::blocked_range<size_t> &range) {
        for (size_t j = range.begin(); j < range.end(); ++j) {
            const GatherContext::Record &r = rec[j];
            slot[j] = kNone;
            if (!usable(r)) continue;
            const double u0 = (double(r.y1) + double(r.v1) * Df - out->origin[0]) * inv0;
            const double u1 = (double(r.y2) + double(r.v2) * Df - out->origin[1]) * inv1;
            if (!(u0 >= 0 && u0 < n0 && u1 >= 0 && u1 < n1)) continue;
            slot[j] = uint32_t((size_t(u1) * n0 + size_t(u0)) * 2) | uint32_t(r.d2 < 0 || r.d2 > visHi);
        }
    });
    constexpr uint32_t kBands = 4;
    const uint32_t bandRows = (n1 + kBands - 1) / kBands;
    double bandTotal[kBands] = {};
    uint64_t bandCount[kBands] = {};
    tbb::parallel_for(uint32_t(0), kBands, [&](uint32_t b) {
        const uint32_t from = uint32_t(std::min<uint64_t>(uint64_t(b) * bandRows * n0 * 2, uint64_t(n0) * n1 * 2));
        const uint32_t to = uint32_t(std::min<uint64_t>(uint64_t(b + 1) * bandRows * n0 * 2, uint64_t(n0) * n1 * 2));
        double total = 0;
        uint64_t count = 0;
        for (size_t j = 0; j < N; ++j) {
            const uint32_t at = slot[j];
            if (at < from || at >= to) continue;  // (kNone: never inside)
            const double w = rec[j].w;
            double *h = hist + (at & ~1u);
            h[0] += w;
            h[1] += (at & 1u) ? w : 0.0;
            total += w;
            ++count;
        }
        bandTotal[b] = total;
        bandCount[b] = count;
    });
    double total = 0;
    uint64_t splatted = 0;
    for (uint32_t b = 0; b < kBands; ++b) total += bandTotal[b], splatted += bandCount[b];
    out->splatted = splatted;
    out->meanWeight = splatted > 0 ? total / double(splatted) : 1;
    BuildSummedAreaTable(out);
    out->hist = {};
    SetProfile(ctx, out);
}

// Compiled for x86-64-v3 (AVX2 gathers: the corners' columns are scattered)
// and for the baseline; the loader picks the one the CPU runs.
__attribute__((target_clones("arch=x86-64-v3", "default"))) void EvaluatePlaneSplat(const GatherContext &ctx,
                                                                                     const PlaneSplat &s,
                                                                                     const FilterQuery &q,
                                                                                     FilterCells *cells) {
    const Light &L = ctx.db.Header().light;
    constexpr int kCorners = kFineStrata + 1;
    const double k = s.D / q.d1;
    // The corners of the light cells' images, in table cells, per axis:
    // the cumulative sums there are bilinear between the table's corners
    // (the samples spread evenly over their cells). Rounding to the nearest
    // corner instead measured worse on grids (512x512, 1 spp: RMSE 0.0118
    // -> 0.0124): the light cells' images then jump from pixel to pixel.
    const size_t stride = size_t(s.n[0]) + 1;
    int32_t column[kCorners];
    size_t row[kCorners];
    double fx[kCorners], fy[kCorners];
    for (int a = 0; a < 2; ++a) {
        const double a2 = L.halfExtent[a], step = 2 * a2 / kFineStrata;
        for (int i = 0; i < kCorners; ++i) {
            const double m = (-a2 + i * step) * (1 - k) + q.x0[a] * k;
            const double u = std::clamp((m - s.origin[a]) / s.cell[a], 0.0, double(s.n[a]));
            const uint32_t iu = std::min(uint32_t(u), s.n[a] - 1);
            if (a == 0) column[i] = int32_t(iu), fx[i] = u - iu;
            else row[i] = size_t(iu) * stride, fy[i] = u - iu;
        }
    }
    // (weight, visible weight) pairs, read as such; the corners' sums kept
    // apart (FW, FV) so the cells' loop below vectorizes.
    typedef double Pair __attribute__((vector_size(16)));
    const Pair *sat = reinterpret_cast<const Pair *>(s.sat.data());
    double FW[kCorners][kCorners], FV[kCorners][kCorners];
    for (int j = 0; j < kCorners; ++j) {
        const Pair *__restrict r0 = sat + row[j];
        const Pair *__restrict r1 = r0 + stride;
        const double wy = fy[j];
        for (int i = 0; i < kCorners; ++i) {
            const int32_t o = column[i];
            const Pair top = r0[o] + fx[i] * (r0[o + 1] - r0[o]);
            const Pair bottom = r1[o] + fx[i] * (r1[o + 1] - r1[o]);
            const Pair f = top + wy * (bottom - top);
            FW[j][i] = f[0];
            FV[j][i] = f[1];
        }
    }
    // A cell with (rounding aside) no weight is empty; the samples' count
    // is their weight over the table's mean weight. Branch-free, and the
    // count summed apart (four partial sums), so both loops vectorize:
    // this function was a fifth of reconstruct's profile on grids at
    // 1024x1024, 1 spp, half of it this loop in scalar code.
    const double empty = 1e-9 * s.meanWeight;
    double counted[kFineStrata * kFineStrata];
    for (int c1 = 0; c1 < kFineStrata; ++c1)
        for (int c0 = 0; c0 < kFineStrata; ++c0) {
            const int f = c1 * kFineStrata + c0;
            const double sw = FW[c1 + 1][c0 + 1] - FW[c1][c0 + 1] - FW[c1 + 1][c0] + FW[c1][c0];
            const double sv = FV[c1 + 1][c0 + 1] - FV[c1][c0 + 1] - FV[c1 + 1][c0] + FV[c1][c0];
            // Rounding of the differences: tiny negative or wv above w.
            const double w = std::max(sw, 0.0), wv = std::min(std::max(sv, 0.0), w);
            const double p = w > empty ? s.profile[f] : 0.0;
            cells->w[f] = p * w;
            cells->wv[f] = p * wv;
            counted[f] = p > 0 ? w : 0.0;
        }
    double weight[4] = {0, 0, 0, 0};
    for (int f = 0; f < kFineStrata * kFineStrata; f += 4)
        for (int lane = 0; lane < 4; ++lane) weight[lane] += counted[f + lane];
    const double count = ((weight[0] + weight[1]) + (weight[2] + weight[3])) / s.meanWeight;
    cells->inside = uint64_t(std::llround(count));
}

double PlaneMaxThickness(double raysPerPixel) { return 0.02 / std::max(raysPerPixel, 1.0); }

void BuildPlaneTables(const GatherContext &gather, std::vector<PlaneKey> hints, double maxThickness,
                      PlaneTables *out) {
    std::sort(hints.begin(), hints.end(), [](const PlaneKey &a, const PlaneKey &b) { return a.D < b.D; });
    // Runs of the hints by plane depth, each run's layer the union of its
    // hints' layers.
    struct Run {
        size_t members;
        double sumD;
        PlaneKey key;
        std::vector<double> depths;
    };
    std::vector<Run> runs;
    for (size_t i = 0; i < hints.size();) {
        const PlaneKey &seed = hints[i];
        Run run{0, 0, seed, {}};
        size_t end = i;
        while (end < hints.size() && hints[end].D - seed.D <= kPlaneTolerance * seed.d1) {
            run.key.d2min = std::min(run.key.d2min, hints[end].d2min);
            run.key.d2max = std::max(run.key.d2max, hints[end].d2max);
            run.sumD += hints[end].D;
            run.depths.push_back(hints[end].d1);
            ++end;
        }
        run.members = end - i;
        i = end;
        // Runs whose layers overlap are one occluder (a bar's depth extent
        // seen from different frustums): one table, with the whole layer.
        // Apart, a table over part of the layer counts the samples blocked
        // in the rest of it as visible (past its d2max), and those come
        // from every direction through the plane (grids 512x512 4 spp: a
        // bar's partial run kept, its main run left out, 0.0064 -> 0.0082).
        if (!runs.empty() && run.key.d2min <= runs.back().key.d2max) {
            Run &last = runs.back();
            last.members += run.members;
            last.sumD += run.sumD;
            last.key.d2min = std::min(last.key.d2min, run.key.d2min);
            last.key.d2max = std::max(last.key.d2max, run.key.d2max);
            last.depths.insert(last.depths.end(), run.depths.begin(), run.depths.end());
        } else {
            runs.push_back(std::move(run));
        }
    }
    std::vector<std::pair<size_t, PlaneKey>> clusters;  // (hints, key)
    for (Run &run : runs) {
        PlaneKey key = run.key;
        std::nth_element(run.depths.begin(), run.depths.begin() + long(run.depths.size() / 2), run.depths.end());
        key.d1 = run.depths[run.depths.size() / 2];
        key.D = run.sumD / double(run.members);
        const bool kept = run.members >= kPlaneMinHints && key.d2max - key.d2min <= maxThickness * key.d1;
        if (kept) clusters.push_back({run.members, key});
    }
    // The most shared planes first, within the memory budget.
    std::stable_sort(clusters.begin(), clusters.end(), [](auto &a, auto &b) { return a.first > b.first; });
    out->planes.resize(clusters.size());
    tbb::parallel_for(size_t(0), clusters.size(),
                      [&](size_t c) { BuildGlobalPlaneSplat(gather, clusters[c].second, &out->planes[c]); });
    uint64_t cells = 0;
    size_t kept = 0;
    for (size_t c = 0; c < clusters.size(); ++c) {
        const uint64_t n = uint64_t(out->planes[c].n[0]) * out->planes[c].n[1];
        if (cells + n > kGlobalPlanesMaxCells) continue;
        cells += n;
        if (kept != c) out->planes[kept] = std::move(out->planes[c]);
        out->keys.push_back(clusters[c].second);
        ++kept;
    }
    out->planes.resize(kept);
}


}  // namespace slf
