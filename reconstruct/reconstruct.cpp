#include "reconstruct.h"

#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>

#include "consistency.h"
#include "detect.h"
#include "lattice.h"
#include "surface.h"
#include "nearfield.h"
#include "progress.h"
#include "tilegather.h"

namespace slf {

void CheckCompatible(const RayDatabase &db, const Receivers &rc, const std::string &dbName,
                     const std::string &rcName, bool pairChecks) {
    const RayDbHeader &h = db.Header();
    if (h.width != rc.width || h.height != rc.height)
        Fail("%s is for a %ux%u image but %s is %ux%u", dbName.c_str(), h.width, h.height, rcName.c_str(), rc.width,
             rc.height);
    if (!SameLight(h.light, rc.light)) {
        const std::string why = LightDifference(h.light, rc.light);
        Fail("%s and %s describe different lights%s%s:\n  database:  %s\n  receivers: %s", dbName.c_str(),
             rcName.c_str(), why.empty() ? "" : ", ", why.c_str(), Describe(h.light).c_str(),
             Describe(rc.light).c_str());
    }
    // What only the pair shows (formats/consistency.h): records cast from
    // other receivers, footprints not in world units, misplaced hits.
    if (pairChecks) CheckPair(RecordsOf(db, dbName), rc, rcName);
    // A tally is some receiver's own rays: its pixel must have one.
    for (uint64_t k = 0; k < db.TallyCount(); ++k) {
        const uint32_t p = db.Tallies()[k].pixel;
        if (!rc.Hit(p))
            Fail("%s: tally %llu is of pixel (%u, %u), which has no receiver in %s", dbName.c_str(),
                 (unsigned long long)k, p % h.width, p / h.width, rcName.c_str());
    }
}

namespace {
// Steps 3 (with the gather's result) and 4: the near field's Monte Carlo
// estimate blended in, and the probe's own estimate for failure detection.
PixelResult FinishPixel(const PixelContext &ctx, const DetectParams &detect, uint32_t x, uint32_t y,
                        const PixelPlan &plan, bool haveFilter, double Vf, const GatherStats &one) {
    PixelResult r = plan.r;
    if (plan.done) return r;
    double t = 0;
    if (plan.q.shape.useFilter) {
        r.samples = float(one.inside);
        r.visited = float(one.visited);
        t = haveFilter ? plan.q.shape.blendT : 0;
    }
    double Vmc = 0;
    if (t < 1) {
        uint32_t own = 0;
        bool borrowed = false;
        const bool haveMc = NearFieldEstimate(ctx.db, x, y, &Vmc, &own, &borrowed);
        r.own = float(own);
        r.fallback = borrowed || !haveMc;
        if (!haveMc) {
            if (haveFilter) t = 1;
            else Vmc = 1;  // no ray reached this receiver's neighbourhood at all
        } else if (!borrowed) {
            t = std::min(BlendWeight(t, double(one.inside), double(own)),
                         ErrorWeightedShare(Vf, double(one.inside), Vmc, double(own)));
            if (t > 0 && FilterContradictsOwnRays(Vf, double(one.inside), Vmc, double(own))) {
                t = 0;
                r.contradicted = true;
            }
        }
    }
    r.kind = t >= 1 ? PixelKind::Filtered : PixelKind::NearField;
    r.V = t * Vf + (1 - t) * Vmc;  // a convex blend: in [0, 1] unclamped
    r.blend = float(t);
    const uint32_t pixel = y * ctx.rc.width + x;
    if (r.kind == PixelKind::Filtered && detect.radius > 0 &&
        OwnRayCount(ctx.db, pixel) >= detect.minRays && HasExtraRays(ctx.db, pixel)) {
        double weighted = 0, total = 0;
        uint32_t count = 0;
        OwnEstimate(ctx.db, ctx.db.Header().light, pixel, &weighted, &total, &count);
        r.own = float(count);
        if (total > 0) r.ownV = weighted / total;
    }
    return r;
}

// Whether a stencil of half-step h pixels resolves the frequencies the
// filter at receiver i (light depth d1, deepest occluder d2max, bandlimit
// divided by widened) passes: a light frequency Omega / D reaches the
// receiver at s Omega / D (METHOD.md section 4: the spectrum lies along
// Wx = s Wy), s at most the deepest occluder's d2 / (d1 - d2); the
// stencil's samples, 2 h pixels apart, must resolve it (a tiny light's hard
// shadow: thin lines between them, which their values cannot show).
bool LatticeResolves(const PixelContext &ctx, size_t i, double d1, double d2max, double widened, uint32_t h) {
    if (!(d2max < d1)) return false;
    const double sMax = std::max(d2max, 0.0) / (d1 - d2max), omega = ctx.params.shape.bandlimit / widened;
    const Light &L = ctx.db.Header().light;
    for (int k = 0; k < 2; ++k)
        if (!(2.0 * h * ctx.footprint[k][i] * sMax * omega / L.Diameter(k) <= kLatticeCyclesPerSpacing))
            return false;
    return true;
}

// Lattice sweeps after the first (lattice.h): pixel i's V from its four
// stencil neighbours, all final, where the test allows; r then holds the
// pixel's result, its diagnostics the inner neighbours' means (bounds,
// primalScale, samples) and their depth layers, nothing visited. The pixel
// is not planned: its neighbours' filters, alike on both sides, stand for
// its own. It must still have an occluder in its frustum (the caller's
// test), since a receiver without one is exactly lit.
bool InterpolatePixel(const PixelContext &ctx, const ReconstructOutput &out, const std::vector<uint8_t> &filtered,
                      const std::vector<float> &depth, uint32_t x, uint32_t y, int levels, PixelResult *r) {
    const uint32_t W = ctx.rc.width, H = ctx.rc.height;
    const size_t i = size_t(y) * W + x;
    // A pixel with rays of its own (near field, probes, lit without
    // evidence) is decided by them: filtered.
    if (!(depth[i] > 0) || HasExtraRays(ctx.db, uint32_t(i))) return false;
    const LatticeStencil st = LatticeStencilOf(x, y, levels);
    const int64_t dx = st.axis == 0 ? st.step : 0, dy = st.axis == 1 ? st.step : 0;
    size_t nb[4];
    for (int k = 0; k < 4; ++k) {
        const int64_t o = 2 * k - 3;  // -3, -1, 1, 3
        const int64_t xx = int64_t(x) + o * dx, yy = int64_t(y) + o * dy;
        if (xx < 0 || yy < 0 || xx >= int64_t(W) || yy >= int64_t(H)) return false;
        nb[k] = size_t(yy) * W + size_t(xx);
        if (!filtered[nb[k]]) return false;
    }
    // One smooth surface: each pixel on its next one's (SameSurface, the
    // axis-aligned filter's test), depths along the light nearly linear.
    auto same = [&](size_t a, size_t b) {
        return SameSurface(ctx.rc.Position(a), ctx.rc.Normal(a), ctx.rc.Position(b), ctx.rc.Normal(b));
    };
    if (!(same(nb[0], nb[1]) && same(nb[1], i) && same(i, nb[2]) && same(nb[2], nb[3]))) return false;
    constexpr double kLinearDepth = 0.01, kSameBounds = 0.02;
    const double d0 = depth[i], d[4] = {depth[nb[0]], depth[nb[1]], depth[nb[2]], depth[nb[3]]};
    if (!(std::fabs(d0 - 0.5 * (d[1] + d[2])) < kLinearDepth * d0 &&
          std::fabs(d[0] - 3 * d[1] + 3 * d[2] - d[3]) < kLinearDepth * d0))
        return false;
    // The same filters on both sides: depth layers and bounds.
    const size_t a = nb[1], b = nb[2];
    if (out.layers[a] != out.layers[b] || out.widened[a] != out.widened[b]) return false;
    if (!(std::fabs(out.d2max[a] - out.d2max[b]) <= kSameBounds * d0 &&
          std::fabs(out.d2min[a] - out.d2min[b]) <= kSameBounds * d0))
        return false;
    // Frequencies the stencil resolves.
    if (!LatticeResolves(ctx, i, d0, 0.5 * (out.d2max[a] + out.d2max[b]), out.widened[a], st.step)) return false;
    const double v[4] = {out.V[nb[0]], out.V[a], out.V[b], out.V[nb[3]]};
    double V = 0;
    if (!InterpolateLattice(v, ctx.params.lattice.tolerance, &V)) return false;
    *r = PixelResult{};
    r->V = V;
    r->kind = PixelKind::Filtered;
    r->blend = 1;
    r->samples = 0.5f * (out.samples[a] + out.samples[b]);
    r->primalScale = 0.5f * (out.primalScale[a] + out.primalScale[b]);
    r->d2min = 0.5f * (out.d2min[a] + out.d2min[b]);
    r->d2max = 0.5f * (out.d2max[a] + out.d2max[b]);
    r->layers = out.layers[a];
    r->widened = out.widened[a];
    return true;
}

// Plans of the pixels (cx[k], cy[k]) of a pass's tile into *plans, their
// depth bounds queried by groups of T x T pixels; reorders cx, cy to the
// plans' order.
void PlanByTiles(const PixelContext &ctx, uint32_t T, std::vector<uint32_t> *cx, std::vector<uint32_t> *cy,
                 std::vector<PixelPlan> *plans, std::vector<uint32_t> *gx, std::vector<uint32_t> *gy,
                 std::vector<DepthBoundsMap::Receiver> *receivers, DepthBoundsMap::GroupRuns *runs) {
    T = std::max<uint32_t>(1, T);
    std::vector<uint32_t> order(cx->size());
    for (size_t k = 0; k < order.size(); ++k) order[k] = uint32_t(k);
    auto group = [&](uint32_t k) { return std::pair((*cy)[k] / T, (*cx)[k] / T); };
    std::stable_sort(order.begin(), order.end(), [&](uint32_t a, uint32_t b) { return group(a) < group(b); });
    std::vector<uint32_t> sx(order.size()), sy(order.size());
    for (size_t k = 0; k < order.size(); ++k) sx[k] = (*cx)[order[k]], sy[k] = (*cy)[order[k]];
    *cx = std::move(sx);
    *cy = std::move(sy);
    plans->clear();
    for (size_t a = 0; a < cx->size();) {
        size_t b = a;
        while (b < cx->size() && (*cy)[b] / T == (*cy)[a] / T && (*cx)[b] / T == (*cx)[a] / T) ++b;
        gx->assign(cx->begin() + a, cx->begin() + b);
        gy->assign(cy->begin() + a, cy->begin() + b);
        thread_local std::vector<uint8_t> onOwnRays;
        const DepthBoundsMap::GroupRuns *g = CollectTileRuns(ctx, *gx, *gy, receivers, runs, &onOwnRays);
        for (size_t k = a; k < b; ++k) plans->push_back(PlanPixel(ctx, (*cx)[k], (*cy)[k], g, onOwnRays[k - a] != 0));
        a = b;
    }
}

// The shaded image from the final V (a routed pixel's own estimate
// included): albedo / pi times the unshadowed irradiance times V.
void Shade(const Light &light, const Receivers &rc, ReconstructOutput *out) {
    const IrradianceQuadrature irradiance(light);
    tbb::parallel_for(tbb::blocked_range<size_t>(0, out->V.size()), [&](const tbb::blocked_range<size_t> &range) {
        for (size_t i = range.begin(); i < range.end(); ++i) {
            if (!rc.Hit(i) || !(out->V[i] > 0)) continue;  // V = 0: unlit or in full shadow
            const double e0 = irradiance.Irradiance(rc.Position(i), rc.Normal(i)) / M_PI;
            out->R[i] = float(rc.albedo[0][i] * e0 * out->V[i]);
            out->G[i] = float(rc.albedo[1][i] * e0 * out->V[i]);
            out->B[i] = float(rc.albedo[2][i] * e0 * out->V[i]);
        }
    });
}

}  // namespace

ReconstructOutput Reconstruct(const RayDatabase &db, const Receivers &rc, const ReconstructParams &params,
                              const DetectParams &detect, ReconstructStats *stats) {
    auto start = std::chrono::steady_clock::now();
    const uint32_t W = rc.width, H = rc.height;
    const size_t n = size_t(W) * H;
    ReconstructOutput out;
    {
        // 17 channels of 4 MB at 1024x1024, their pages first touched here:
        // 0.04 s in one thread on this machine, so in parallel.
        std::vector<std::vector<float> *> zeros = {&out.V,       &out.R,           &out.G,     &out.B,
                                                   &out.A,       &out.samples,     &out.visited, &out.primalScale,
                                                   &out.d2min,   &out.d2max,       &out.blend, &out.own,
                                                   &out.suspect, &out.routed,      &out.layers, &out.interpolated};
        tbb::parallel_for(size_t(0), zeros.size() + 1, [&](size_t k) {
            if (k < zeros.size()) zeros[k]->assign(n, 0.0f);
            else out.widened.assign(n, 1.0f);
        });
    }
    if (params.filter == FilterKind::AxisAligned) {
        out.raysWanted.assign(n, 0.0f);
        out.beta.assign(n, 0.0f);
        out.d2min.assign(n, -1.0f);
        out.d2max.assign(n, -1.0f);
        const PixelContext ctx(db, rc, params);
        const AxisAlignedOutput aa =
            ReconstructAxisAligned(ctx, params.axisAligned, &out.V, &out.d2min, &out.d2max, &out.own,
                                   &out.raysWanted, &out.beta);
        for (size_t i = 0; i < n; ++i) out.A[i] = rc.Hit(i) ? 1.0f : 0.0f;
        Shade(db.Header().light, rc, &out);
        if (stats) {
            for (size_t i = 0; i < n; ++i) stats->pixels += rc.Hit(i);
            stats->filtered = aa.filtered;
            stats->raysPerPixel = ctx.raysPerPixel;
            stats->params = ctx.params;
            stats->params.axisAligned.mu = aa.mu;
            stats->axisAlignedMu = aa.mu;
            stats->meanRaysWanted = aa.meanRaysWanted;
            stats->seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
        }
        return out;
    }
    std::vector<double> ownV(n, -1.0);
    std::vector<uint8_t> filtered(n, 0);
    PixelContext context(db, rc, params);
    BuildGather(&context);
    FindOwnRaysAlone(&context);
    const PixelContext &ctx = context;
    const Light &L = db.Header().light;
    std::atomic<uint64_t> counts[7] = {};  // pixels, filtered, near field, fallbacks, unlit, contradicted, interpolated
    std::atomic<uint64_t> visitedAll{0}, insideAll{0};
    std::atomic<uint64_t> readAll{0}, tableFiltersAll{0};
    const int levels = std::clamp(ctx.params.lattice.levels, 0, kMaxLatticeLevels);
    const int sweeps = LatticeSweeps(levels);
    // Light depths of the receivers, which the lattice's surface test reads
    // four times each.
    std::vector<float> depth(levels > 0 ? n : 0, 0.0f);
    for (size_t i = 0; i < depth.size(); ++i)
        if (rc.Hit(i)) depth[i] = float(L.Depth(rc.Position(i)));
    auto store = [&](size_t i, const PixelResult &r, bool interpolated) {
        out.A[i] = 1;
        out.V[i] = float(r.V);
        out.samples[i] = r.samples;
        out.visited[i] = r.visited;
        out.primalScale[i] = r.primalScale;
        out.d2min[i] = r.d2min;
        out.d2max[i] = r.d2max;
        out.blend[i] = r.blend;
        out.own[i] = r.own;
        out.widened[i] = r.widened;
        out.layers[i] = r.layers;
        out.interpolated[i] = interpolated ? 1.0f : 0.0f;
        ownV[i] = r.ownV;
        filtered[i] = r.kind == PixelKind::Filtered;
    };
    // Passes: the first filters the pixels of the lattice's first sweep
    // (lattice.h); then per level, coarsest first, one pass decides its
    // sweep A's pixels and one its sweep B's (interpolated, or left: such a
    // pixel is no neighbour until filtered), and one filters those left, in
    // tiles of every pixel, so that they share a tile's collection of
    // records and its depth bounds' group query. Measured at 1024x1024, 1
    // spp, CPU seconds (alternated): every pixel filtered foliage 20.4-25.5,
    // grids 9.1-10.2; the leftovers filtered in each sweep's own pass,
    // sparse in a sparse sweep, 13.9-16.3 and 6.1-8.0; all left to one last
    // pass (a left pixel then blocks every finer level near it: 558,201
    // instead of 659,686 interpolated on foliage, 328,540 instead of 513,383
    // on grids) 15.0-16.1 and 7.2-7.7; per level (kept) 14.3-16.2 and
    // 5.9-6.5.
    std::vector<uint8_t> pending(levels > 0 ? n : 0, 0);
    // Per block of the lattice's spacing, at least 8 pixels (not the tiles:
    // the image must not depend on --tile): whether the first leftovers
    // take the whole block (nothing there to interpolate).
    const uint32_t T0 = std::max<uint32_t>(1, params.gather.tileSize);
    const uint32_t bailBlock = std::max<uint32_t>(8, 1u << levels);
    const uint32_t blocksX = (W + bailBlock - 1) / bailBlock;
    std::vector<uint8_t> bail(levels > 0 ? size_t(blocksX) * ((H + bailBlock - 1) / bailBlock) : 0, 0);
    auto bailed = [&](uint32_t x, uint32_t y) { return bail[size_t(y / bailBlock) * blocksX + x / bailBlock] != 0; };
    // The passes: -1 filters what the sweeps before it left, s >= 0 sweep
    // s (0 filtered, the others decided).
    std::vector<int> passList;
    for (int sweep = 0; sweep < sweeps; ++sweep) {
        passList.push_back(sweep);
        if (sweep > 0 && sweep % 2 == 0) passList.push_back(-1);  // a level decided
    }
    // The first pass's pixels are 1 / 4^L of the image: its tiles are 2^L
    // times wider, so each holds as many filters as a tile of every pixel.
    auto passTile = [&](int pass) { return passList[size_t(pass)] == 0 ? T0 << levels : T0; };
    const int passes = int(passList.size());
    uint64_t tileRowsAll = 0;
    for (int pass = 0; pass < passes; ++pass) tileRowsAll += (H + passTile(pass) - 1) / passTile(pass);
    Progress progress("reconstruct", tileRowsAll);
    for (int pass = 0; pass < passes; ++pass) {
        const int sweep = passList[size_t(pass)];
        const bool deciding = sweep > 0, leftovers = sweep < 0;
        // After the first pass: a block where no filtered lattice pixel's
        // filter the finest stencil resolves (sharp shadows: a small light,
        // occluders near the receiver) can interpolate nothing, and is
        // filtered whole with the first leftovers instead of in L of them
        // (trees and complex 512x512, 16 spp: 17-27% more CPU time
        // than every pixel filtered without this, 0-10% less with it).
        if (pass == 1) {
            std::fill(bail.begin(), bail.end(), 1);
            for (uint32_t y = 0; y < H; y += 1u << levels)
                for (uint32_t x = 0; x < W; x += 1u << levels) {
                    const size_t i = size_t(y) * W + x;
                    if (!(filtered[i] && LatticeResolves(ctx, i, depth[i], out.d2max[i], out.widened[i], 1))) continue;
                    // The blocks it lies in or on the edge of: their
                    // stencils read it.
                    for (uint32_t yy : {y, y > 0 ? y - 1 : y})
                        for (uint32_t xx : {x, x > 0 ? x - 1 : x})
                            bail[size_t(yy / bailBlock) * blocksX + xx / bailBlock] = 0;
                }
        }
        const uint32_t T = passTile(pass);
        const uint32_t tilesX = (W + T - 1) / T, tilesY = (H + T - 1) / T;
        tbb::parallel_for(tbb::blocked_range<uint32_t>(0, tilesY), [&](const tbb::blocked_range<uint32_t> &tileRows) {
            uint64_t local[7] = {0};
            GatherStats gs;
            std::vector<PixelPlan> compute;
            std::vector<uint32_t> px, py, gx, gy, candidates;
            std::vector<PixelResult> results;
            std::vector<uint8_t> empty, want;
            TileGather tile(ctx);
            std::vector<DepthBoundsMap::Receiver> tileReceivers;
            DepthBoundsMap::GroupRuns tileRuns;
            auto count = [&](const PixelResult &r) {
                ++local[0];
                local[1] += r.kind == PixelKind::Filtered;
                local[2] += r.kind == PixelKind::NearField;
                local[3] += r.fallback;
                local[4] += r.kind == PixelKind::Unlit;
                local[5] += r.contradicted;
            };
            for (uint32_t ty = tileRows.begin(); ty < tileRows.end(); ++ty) {
                for (uint32_t tx = 0; tx < tilesX; ++tx) {
                    px.clear();
                    py.clear();
                    for (uint32_t y = ty * T; y < std::min(H, ty * T + T); ++y)
                        for (uint32_t x = tx * T; x < std::min(W, tx * T + T); ++x) {
                            const size_t i = size_t(y) * W + x;
                            if (!rc.Hit(i)) continue;
                            // A pixel filtered with its tile's leftovers
                            // is not decided again.
                            const bool take = leftovers ? pending[i] != 0 || (bailed(x, y) && out.A[i] == 0)
                                                        : LatticeStencilOf(x, y, levels).sweep == sweep &&
                                                              out.A[i] == 0 && !(deciding && bailed(x, y));
                            if (take) px.push_back(x), py.push_back(y);
                        }
                    if (px.empty()) continue;
                    if (deciding) {
                        // Interpolated where the lattice allows and the
                        // frustum holds an occluder (an empty one is exactly
                        // lit: planned with the leftovers); else left.
                        candidates.clear();
                        results.clear();
                        for (size_t k = 0; k < px.size(); ++k) {
                            PixelResult r;
                            if (InterpolatePixel(ctx, out, filtered, depth, px[k], py[k], levels, &r)) {
                                candidates.push_back(uint32_t(k));
                                results.push_back(r);
                            } else {
                                pending[size_t(py[k]) * W + px[k]] = 1;
                            }
                        }
                        empty.assign(candidates.size(), 0);
                        if (ctx.boundsMap && !candidates.empty()) {
                            tileReceivers.clear();
                            for (uint32_t k : candidates)
                                tileReceivers.push_back(PixelFrustum(ctx, size_t(py[k]) * W + px[k]));
                            want.assign(candidates.size(), 1);
                            ctx.boundsMap->EmptyFrustums(tileReceivers.data(), tileReceivers.size(), want.data(),
                                                         empty.data());
                        }
                        for (size_t c = 0; c < candidates.size(); ++c) {
                            const size_t i = size_t(py[candidates[c]]) * W + px[candidates[c]];
                            if (empty[c]) {
                                pending[i] = 1;
                                continue;
                            }
                            store(i, results[c], true);
                            count(results[c]);
                            ++local[6];
                        }
                        continue;
                    }
                    // The depth bounds queried by groups of the pass's tile:
                    // as many receivers as a tile of every pixel holds, the
                    // first pass's sparse ones too (a group's walk covers
                    // the union of its frustums, each from the whole light,
                    // so a wider group costs little more). Foliage at
                    // 1024x1024, 1 spp: the first pass's planning 0.91-1.01
                    // CPU seconds with groups of 8 x 8 pixels (4 of its
                    // receivers), 0.25-0.29 with its 32 x 32 tiles (64),
                    // 0.51 with 64 x 64 (256); the same bounds.
                    PlanByTiles(ctx, T, &px, &py, &compute, &gx, &gy, &tileReceivers, &tileRuns);
                    const std::vector<TileGather::PlanResult> filteredV = tile.Run(compute, px, py);
                    for (size_t k = 0; k < compute.size(); ++k) {
                        const GatherStats &st = filteredV[k].stats;
                        const PixelResult r =
                            FinishPixel(ctx, detect, px[k], py[k], compute[k], filteredV[k].have, filteredV[k].V, st);
                        gs.visited += st.visited;
                        gs.inside += st.inside;
                        count(r);
                        store(size_t(py[k]) * W + px[k], r, false);
                        if (leftovers) pending[size_t(py[k]) * W + px[k]] = 0;
                    }
                }
                progress.Add(1);
            }
            for (int k = 0; k < 7; ++k) counts[k] += local[k];
            visitedAll += gs.visited;
            insideAll += gs.inside;
            readAll += tile.read;
            tableFiltersAll += tile.tableFilters;
        });
    }
    DetectStats detected;
    if (detect.radius > 0)
        detected = DetectFailures(rc, detect, filtered, ownV, out.own, &out.V, &out.suspect, &out.routed);
    Shade(db.Header().light, rc, &out);
    if (stats) {
        stats->pixels = counts[0];
        stats->filtered = counts[1];
        stats->nearField = counts[2];
        stats->fallbacks = counts[3];
        stats->unlit = counts[4];
        stats->contradicted = counts[5];
        stats->interpolated = counts[6];
        stats->visited = visitedAll;
        stats->inside = insideAll;
        stats->read = readAll;
        stats->tableFilters = tableFiltersAll;
        stats->tables = ctx.planes.planes.size();
        stats->grid = ctx.gather().grid;
        stats->raysPerPixel = ctx.raysPerPixel;
        stats->params = ctx.params;
        stats->detect = detected;
        stats->gridHints = ctx.gatherHints;
        stats->seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
    }
    return out;
}

}  // namespace slf
