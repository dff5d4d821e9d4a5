#include "estimator.h"

#include <algorithm>
#include <cmath>
#include <cstring>

namespace slf {

namespace {
// exp(x) for x <= 0 in float, branch-free so the loop around it vectorizes:
// 2^x' with x' = x log2(e) split into an integer and a fractional part, a
// degree-5 polynomial for the latter (relative error about 2e-7).
inline __attribute__((always_inline)) float ExpNonPositive(float x) {
    x = std::max(x, -87.0f);
    const float t = x * 1.44269504f;
    const float fi = std::floor(t), fr = t - fi;
    const float p =
        1.0f + fr * (0.693147182f + fr * (0.240226507f + fr * (0.0555041087f + fr * (0.00961812911f + fr * 0.00133335581f))));
    const int32_t bits = (int32_t(fi) + 127) << 23;
    float scale;
    std::memcpy(&scale, &bits, sizeof scale);
    return p * scale;
}

// What the branch-free pass needs of one filter.
struct BlockConstants {
    float d1, x0, x1, sh0, sh1, hw0, hw1, validDepth, a0, a1, r2max, negInv2s2, toCell0, toCell1, blockedBefore, keep;
    float depthLo, depthHi;  // blocked before depthLo: left out; after depthHi: visible
    float sLo0, sHi0, sLo1, sHi1;  // kOwnDepth: the shears a blocked sample's own depth may take
    // kOwnDepth: s(d2) = d2 / (d1 - d2) about the layer's middle depth m, to
    // second order (no division in the loop): s(m) + t (s'(m) + t s''(m) / 2),
    // t = d2 - m. In a layer whose shears span at most 10% of their mean,
    // |t| / (d1 - m) <= 0.05, so the third-order term is at most 0.25% of
    // the first-order one (at 25%, --own-depth-spread's largest, about 1%),
    // and the clamp to [sLo, sHi] keeps it in the layer.
    float depthMid, sMid, sSlope, sCurve;
};

// Per candidate of a block: its weight w (zero outside the filter), the
// part wv of it that saw the light, and its cell of the fine partition of
// the light. No branches, so the compiler vectorizes it (one instance per
// light shape and profile keeps the loop free of tests that do not change).
template <bool kDisc, bool kGaussian, bool kOwnDepth>
inline __attribute__((always_inline)) void WeightBlock(size_t len, const float *__restrict v1,
                                                       const float *__restrict v2, const float *__restrict y1,
                                                       const float *__restrict y2, const float *__restrict d1,
                                                       const float *__restrict d2,
                                                       const float *__restrict sampleWeight,
                                                       const float *__restrict rank, const BlockConstants &k,
                                                       float *__restrict w, float *__restrict wv,
                                                       int32_t *__restrict cell) {
    const BlockConstants c = k;
    for (size_t j = 0; j < len; ++j) {
        const float dx0 = y1[j] + v1[j] * c.d1 - c.x0, dx1 = y2[j] + v2[j] * c.d1 - c.x1;
        float s0 = c.sh0, s1 = c.sh1;
        if (kOwnDepth) {
            // Blocked in the layer (not by the receiver's own surface): the
            // shear of its own depth (FilterShape::ownDepth), as a blend of
            // 0/1 factors so that the loop stays branch-free.
            const float inLayer =
                float(d2[j] >= c.depthLo) * float(d2[j] <= c.depthHi) * float(d2[j] < c.blockedBefore);
            const float t = d2[j] - c.depthMid, sOwn = c.sMid + t * (c.sSlope + t * c.sCurve);
            // Clamped with the bounds first: a NaN comes out as sLo.
            s0 += inLayer * (std::min(c.sHi0, std::max(c.sLo0, sOwn)) - c.sh0);
            s1 += inLayer * (std::min(c.sHi1, std::max(c.sLo1, sOwn)) - c.sh1);
        }
        const float yp0 = y1[j] + s0 * dx0, yp1 = y2[j] + s1 * dx1;
        const float rr = yp0 * yp0 + yp1 * yp1;
        // Products of 0/1 factors rather than && or &: no control flow.
        const float onLight =
            kDisc ? float(rr <= c.r2max) : float(std::fabs(yp0) <= c.a0) * float(std::fabs(yp1) <= c.a1);
        // d1 >= validDepth: only rays that observed every occluder depth.
        // rank < keep: the filter's uniform subset (RecordRank).
        // Blocked before the receiver's occluder range: not observed in it.
        const float in = float(std::fabs(dx0) <= c.hw0) * float(std::fabs(dx1) <= c.hw1) *
                         float(d1[j] >= c.validDepth) * float(rank[j] < c.keep) *
                         float((d2[j] < 0.0f) | (d2[j] >= c.depthLo));
        const float profile = kGaussian ? ExpNonPositive(rr * c.negInv2s2) : 1.0f;
        const float weight = sampleWeight[j] * profile * in * onLight;
        w[j] = weight;
        // Unblocked (d2 < 0: GatherContext::Record), blocked past the
        // receiver's occluder range (by nothing its own rays meet), or only
        // by the receiver's own surface.
        wv[j] = weight * float((d2[j] < 0.0f) | (d2[j] > c.depthHi) | (d2[j] >= c.blockedBefore));
        const int32_t b0 = std::min(std::max(int32_t((yp0 + c.a0) * c.toCell0), 0), kFineStrata - 1);
        const int32_t b1 = std::min(std::max(int32_t((yp1 + c.a1) * c.toCell1), 0), kFineStrata - 1);
        cell[j] = b1 * kFineStrata + b0;
    }
}

// One entry point per instance, compiled three times: for x86-64-v4
// (AVX-512: 16 lanes, and masks for the tests), for x86-64-v3 (AVX2 and
// FMA: 8 lanes, 16 registers without spills) and for the baseline; the
// loader picks the one the CPU runs (GCC function multiversioning). On
// this machine's AMD EPYC the v4 build took this kernel's share of
// foliage's profile at 1024x1024, 1 spp, from 1.17 to 0.79 of
// CollectGroupRuns's, with the same image to the bit; EvaluatePlaneSplat
// and CombineLayers measured slower in v4 builds (2.27 -> 2.42 and 1.58 ->
// 1.73 of it on grids), so they keep v3.
#define SLF_WEIGHT_BLOCK_ARGS                                                                                 \
    size_t len, const float *v1, const float *v2, const float *y1, const float *y2, const float *d1,       \
        const float *d2, const float *sampleWeight, const float *rank, const BlockConstants &k, float *w, float *wv, \
        int32_t *cell
#define SLF_WEIGHT_BLOCK(name, disc, gaussian, ownDepth)                                                      \
    __attribute__((target_clones("arch=x86-64-v4", "arch=x86-64-v3", "default"))) void name(SLF_WEIGHT_BLOCK_ARGS) { \
        WeightBlock<disc, gaussian, ownDepth>(len, v1, v2, y1, y2, d1, d2, sampleWeight, rank, k, w, wv, cell); \
    }
SLF_WEIGHT_BLOCK(WeightBlockDiscGaussian, true, true, false)
SLF_WEIGHT_BLOCK(WeightBlockDiscUniform, true, false, false)
SLF_WEIGHT_BLOCK(WeightBlockRectGaussian, false, true, false)
SLF_WEIGHT_BLOCK(WeightBlockRectUniform, false, false, false)
SLF_WEIGHT_BLOCK(WeightBlockDiscGaussianOwnDepth, true, true, true)
SLF_WEIGHT_BLOCK(WeightBlockDiscUniformOwnDepth, true, false, true)
SLF_WEIGHT_BLOCK(WeightBlockRectGaussianOwnDepth, false, true, true)
SLF_WEIGHT_BLOCK(WeightBlockRectUniformOwnDepth, false, false, true)
#undef SLF_WEIGHT_BLOCK

void WeightBlockFor(bool disc, bool gaussian, bool ownDepth, SLF_WEIGHT_BLOCK_ARGS) {
    auto *fn = ownDepth ? (disc ? (gaussian ? WeightBlockDiscGaussianOwnDepth : WeightBlockDiscUniformOwnDepth)
                                : (gaussian ? WeightBlockRectGaussianOwnDepth : WeightBlockRectUniformOwnDepth))
                        : (disc ? (gaussian ? WeightBlockDiscGaussian : WeightBlockDiscUniform)
                                : (gaussian ? WeightBlockRectGaussian : WeightBlockRectUniform));
    fn(len, v1, v2, y1, y2, d1, d2, sampleWeight, rank, k, w, wv, cell);
}
#undef SLF_WEIGHT_BLOCK_ARGS
}  // namespace

bool EvaluateFilter(const GatherContext &ctx, const CandidateBuffer &c, const FilterQuery &q, double keep,
                    const EstimatorParams &params, double *V, GatherStats *stats, FilterCells *cells) {
    const std::pair<uint32_t, uint32_t> all{0, uint32_t(c.Prefix(keep))};
    return EvaluateFilterRanges(ctx, c, &all, 1, q, keep, params, V, stats, cells);
}

bool EvaluateFilterRanges(const GatherContext &ctx, const CandidateBuffer &c,
                          const std::pair<uint32_t, uint32_t> *ranges, size_t rangeCount, const FilterQuery &q,
                          double keep, const EstimatorParams &params, double *V, GatherStats *stats,
                          FilterCells *cells) {
    const Light &L = ctx.db.Header().light;
    const FilterShape &f = q.shape;
    // Float: lateral coordinates are relative to the light's centre, so
    // float keeps about 1e-7 of the scene's size.
    const float d1f = float(q.d1), x00 = float(q.x0[0]), x01 = float(q.x0[1]);
    const float validDepth = float(q.d2max), blockedBefore = float(q.d1 * (1 - q.ownTolerance));
    const float hw0 = float(f.halfWidth[0]), hw1 = float(f.halfWidth[1]);
    const float sh0 = float(f.shear[0]), sh1 = float(f.shear[1]);
    const bool disc = L.shape == LightShape::Disc, gaussian = L.profile == LightProfile::Gaussian;
    const float a0 = float(L.halfExtent[0]), a1 = float(L.halfExtent[1]), r2max = a0 * a0;
    const float negInv2s2 = gaussian ? float(-1 / (2 * L.sigma * L.sigma)) : 0.0f;
    // Weighted visibility per cell of a 24 x 24 partition of the light's
    // bounding box, merged below into B x B strata (B = 1..4 divides 24) as
    // many as the count supports.
    constexpr int kFine = kFineStrata;
    const float toCell0 = kFine / (2 * a0), toCell1 = kFine / (2 * a1);
    typedef double Double2 __attribute__((vector_size(16)));
    Double2 acc[kFine * kFine] = {};  // per fine cell: sum of w, sum of wv
    uint64_t inside = 0, visited = 0;
    const size_t n = c.Prefix(keep);
    const float *v1 = c.v1.data(), *v2 = c.v2.data(), *y1 = c.y1.data(), *y2 = c.y2.data(), *d1 = c.d1.data(),
                *d2 = c.d2.data(), *sampleWeight = c.w.data(), *rank = c.rank.data();
    // Blocks: a branch-free pass (vectorized) weighs every candidate, zero
    // outside the filter; a scalar pass adds up the few inside.
    constexpr size_t kBlock = 256;
    float wBlock[kBlock], wvBlock[kBlock];
    int32_t cellBlock[kBlock];
    uint16_t insideBlock[kBlock];
    // The own depths' second-order shear (BlockConstants), only where used.
    const double mid = 0.5 * (q.d2min + q.d2max), gap = q.d1 - mid;
    const bool ownDepth = f.ownDepth && gap > 0;
    const BlockConstants k{d1f, x00, x01, sh0, sh1, hw0, hw1, validDepth, a0, a1, r2max, negInv2s2,
                           toCell0, toCell1, blockedBefore, float(std::min(keep, 1.0)),
                           // float bounds are the hits' own float depths: a
                           // relative 1e-6 keeps the bounding hits inside.
                           float(q.d2min) * (1 - 1e-6f), float(q.d2max) * (1 + 1e-6f),
                           float(f.shearLo[0]), float(f.shearHi[0]), float(f.shearLo[1]), float(f.shearHi[1]),
                           ownDepth ? float(mid) : 0.0f, ownDepth ? float(mid / gap) : 0.0f,
                           ownDepth ? float(q.d1 / (gap * gap)) : 0.0f, ownDepth ? float(q.d1 / (gap * gap * gap)) : 0.0f};
    for (size_t range = 0; range < rangeCount; ++range)
    for (size_t base = ranges[range].first, end = std::min<size_t>(ranges[range].second, n); base < end;
         base += kBlock) {
        const size_t len = std::min(kBlock, end - base);
        visited += len;
        WeightBlockFor(disc, gaussian, ownDepth, len, v1 + base, v2 + base, y1 + base, y2 + base, d1 + base, d2 + base,
                       sampleWeight + base, rank + base, k, wBlock, wvBlock, cellBlock);
        // Both sums of a cell in one 16-byte vector: one load, add and
        // store per candidate. Branch-free: adding a zero costs less than
        // mispredicting which candidates are inside, unless most are
        // outside (a slab's filter in its tile's buffer): then those inside
        // are listed first (the same sums: adding a zero changes none).
        uint32_t count = 0;  // vectorized apart
        for (size_t j = 0; j < len; ++j) count += wBlock[j] > 0;
        if (4 * count >= len) {
            for (size_t j = 0; j < len; ++j) acc[cellBlock[j]] += Double2{wBlock[j], wvBlock[j]};
        } else {
            uint32_t listed = 0;
            for (size_t j = 0; j < len; ++j) {
                insideBlock[listed] = uint16_t(j);
                listed += wBlock[j] > 0;
            }
            for (uint32_t m = 0; m < listed; ++m) {
                const uint32_t j = insideBlock[m];
                acc[cellBlock[j]] += Double2{wBlock[j], wvBlock[j]};
            }
        }
        inside += count;
    }
    if (stats) {
        stats->visited += visited;
        stats->inside += inside;
    }
    FilterCells local;
    FilterCells *out = cells ? cells : &local;
    for (int i = 0; i < kFine * kFine; ++i) out->w[i] = acc[i][0], out->wv[i] = acc[i][1];
    out->inside = inside;
    if (inside == 0) return false;
    return PostStratify(ctx, *out, params, V);
}

namespace {
// A level's (w, wv) choice (side x side cells): a cell's own sums where they
// hold enough weight, else its parent's choice (parent: (side / 2) squared).
// Pairs, not ratios: the product over layers takes one division per fine
// cell at the end.
inline void Refine(const double *w, const double *wv, const double *parentW, const double *parentV, int side,
                   double enough, double *W, double *Wv) {
    const int half = side / 2;
    double rowW[kFineStrata], rowV[kFineStrata];  // the parents of a row, one per cell
    for (int c1 = 0; c1 < side; ++c1) {
        const double *pw = parentW + (c1 / 2) * half, *pv = parentV + (c1 / 2) * half;
        for (int c0 = 0; c0 < side; ++c0) rowW[c0] = pw[c0 / 2], rowV[c0] = pv[c0 / 2];
        const double *ow = w + c1 * side, *ov = wv + c1 * side;
        double *tw = W + c1 * side, *tv = Wv + c1 * side;
        for (int c0 = 0; c0 < side; ++c0) {  // arithmetic, not branches: vectorized
            const double own = double(ow[c0] >= enough);
            tw[c0] = own * ow[c0] + (1 - own) * rowW[c0];
            tv[c0] = own * ov[c0] + (1 - own) * rowV[c0];
        }
    }
}
}  // namespace

__attribute__((target_clones("arch=x86-64-v3", "default"))) bool CombineLayers(const GatherContext &ctx, const FilterCells *layers, int count, const EstimatorParams &params,
                   double *V) {
    constexpr int kFine = kFineStrata;
    // Nested partitions of the light: 24 x 24 (the fine cells), 12 x 12,
    // 6 x 6, 3 x 3, the whole light. A fine cell takes each layer's
    // transmittance from the finest cell around it, no finer than
    // params.lightStrata, holding at least params.cellSamples samples (for
    // a layer of a product, params.layerCellSamples)
    // (counted as weight over the layer's mean weight).
    static_assert(kFine == 24, "the nested partitions halve 24 three times");
    if (count <= 0 || count > 8) return false;
    const int finest = params.lightStrata;
    // Per fine cell, the products over layers of the chosen sums: V's
    // product of ratios is productV / productW. The first layer's sums are
    // written there directly.
    double productW[kFine * kFine], productV[kFine * kFine];
    for (int l = 0; l < count; ++l) {
        const FilterCells &c = layers[l];
        if (c.inside == 0) return false;
        // Each level's sums (w, wv) from the finer level's 2 x 2 (3 x 3 for
        // the whole light).
        double w12[144], v12[144], w6[36], v6[36], w3[9], v3[9];
        Pool2x2(c.w, 24, w12);
        Pool2x2(c.wv, 24, v12);
        Pool2x2(w12, 12, w6);
        Pool2x2(v12, 12, v6);
        Pool2x2(w6, 6, w3);
        Pool2x2(v6, 6, v3);
        double w1 = 0, v1 = 0;
        for (int i = 0; i < 9; ++i) w1 += w3[i], v1 += v3[i];
        if (!(w1 > 0)) return false;
        const double enough = (count > 1 ? params.layerCellSamples : params.cellSamples) * w1 / double(c.inside);
        // The finest level used: no finer than params.lightStrata and, for a
        // filter on its own, with three times cellSamples samples per cell
        // on average (finer, each cell's ratio is mostly its few samples:
        // noise; twice: foliage 1 spp 0.0141, three times 0.0140). Depth layers use every level: their product needs
        // the finest cells (measured, README "Convergence": the OBJ mesh of
        // tests/e2e at 4 spp 0.0136 unlimited, 0.0196 limited). A level
        // above it always takes its parent's.
        int layerFinest = finest;
        if (count == 1) {
            layerFinest = 1;
            for (int side : {3, 6, 12, 24})
                if (side <= finest && double(c.inside) >= 3 * params.cellSamples * side * side) layerFinest = side;
        }
        auto enoughAt = [&](int side) { return side <= layerFinest ? enough : INFINITY; };
        // Each level's sums, its own where they hold enough samples, else
        // its parent's.
        double W3[9], V3[9], W6[36], V6[36], W12[144], V12[144], W24[576], V24[576];
        for (int i = 0; i < 9; ++i) {
            const bool own = w3[i] >= enoughAt(3);
            W3[i] = own ? w3[i] : w1;
            V3[i] = own ? v3[i] : v1;
        }
        if (count == 1 && layerFinest < 24) {
            // A filter on its own: the cells finer than layerFinest take
            // their parent's ratio, so V is the light-weighted mean at that
            // level (the same sum as over the fine cells, 36 divisions
            // instead of 576 at 6 per side: a quarter of reconstruct's time
            // was this function at 1024x1024, 1 spp, on grids).
            if (layerFinest >= 6) Refine(w6, v6, W3, V3, 6, enoughAt(6), W6, V6);
            if (layerFinest >= 12) Refine(w12, v12, W6, V6, 12, enoughAt(12), W12, V12);
            const int side = layerFinest;
            const double *lw = side == 12 ? ctx.strata12 : side == 6 ? ctx.strata6 : ctx.strata3;
            const double *W = side == 12 ? W12 : side == 6 ? W6 : W3, *Wv = side == 12 ? V12 : side == 6 ? V6 : V3;
            if (side == 1) {
                *V = v1 / w1;
                return ctx.strata1 > 0;
            }
            double num = 0;
            for (int i = 0; i < side * side; ++i) num += lw[i] * Wv[i] / W[i];
            if (!(ctx.strata1 > 0)) return false;
            *V = num / ctx.strata1;
            return true;
        }
        // Every cell on the light holding enough at the finest level: each
        // takes its own sums, as the refinement below would give it, and
        // the coarser levels are not needed (cells off the light weigh 0 in
        // V: (1, 0) there). Grids at 1024x1024, 1 spp: 222,269 of the
        // 499,671 layers that reach the finest level are such (mostly the
        // plane tables', thousands of samples each); the refinement was
        // half of this function's time.
        if (layerFinest >= kFine) {
            const double *fine = ctx.strata.fine;
            int short_ = 0;  // vectorized apart
            for (int f = 0; f < kFine * kFine; ++f) short_ += (fine[f] > 0) & !(c.w[f] >= enough);
            if (short_ == 0) {
                for (int f = 0; f < kFine * kFine; ++f) {
                    const bool on = fine[f] > 0;
                    const double w = on ? c.w[f] : 1.0, wv = on ? c.wv[f] : 0.0;
                    productW[f] = l == 0 ? w : productW[f] * w;
                    productV[f] = l == 0 ? wv : productV[f] * wv;
                }
                continue;
            }
        }
        Refine(w6, v6, W3, V3, 6, enoughAt(6), W6, V6);
        Refine(w12, v12, W6, V6, 12, enoughAt(12), W12, V12);
        if (l == 0) {
            Refine(c.w, c.wv, W12, V12, 24, enoughAt(24), productW, productV);
            continue;
        }
        Refine(c.w, c.wv, W12, V12, 24, enoughAt(24), W24, V24);
        for (int f = 0; f < kFine * kFine; ++f) productW[f] *= W24[f], productV[f] *= V24[f];
    }
    // Four partial sums, so the loop vectorizes (one sum in order was a
    // chain of 576 dependent additions: a tenth of reconstruct's time on
    // grids at 1024x1024, 1 spp). The light's weight is the context's.
    double num[4] = {0, 0, 0, 0};
    for (int f = 0; f < kFine * kFine; f += 4)  // cells off the light weigh 0
        for (int k = 0; k < 4; ++k) num[k] += ctx.strata.fine[f + k] * productV[f + k] / productW[f + k];
    if (!(ctx.strataFineSum > 0)) return false;
    *V = ((num[0] + num[1]) + (num[2] + num[3])) / ctx.strataFineSum;  // products of ratios in [0, 1]: in [0, 1]
    return true;
}

bool PostStratify(const GatherContext &ctx, const FilterCells &cells, const EstimatorParams &params, double *V) {
    return CombineLayers(ctx, &cells, 1, params, V);
}

bool GatherFiltered(const GatherContext &ctx, const double x0[2], double d1, double ownTolerance, double d2min,
                    double d2max,
                    const FilterShape &shape, const EstimatorParams &params, double *V, GatherStats *stats) {
    FilterQuery q;
    q.x0[0] = x0[0];
    q.x0[1] = x0[1];
    q.d1 = d1;
    q.ownTolerance = ownTolerance;
    q.d2min = d2min;
    q.d2max = d2max;
    q.shape = shape;
    CandidateBuffer c;
    CollectCandidates(ctx, ComputeVisitRanges(ctx, q), nullptr, &c);
    return EvaluateFilter(ctx, c, q, 1.0, params, V, stats);
}

}  // namespace slf
