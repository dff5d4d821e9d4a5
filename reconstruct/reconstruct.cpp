#include "reconstruct.h"

#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>

#include "consistency.h"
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
            t = BlendWeight(t, double(one.inside), double(own));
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
    for (auto *c : {&out.V, &out.R, &out.G, &out.B, &out.A, &out.samples, &out.visited, &out.primalScale, &out.d2min,
                    &out.d2max, &out.blend, &out.own, &out.suspect, &out.routed})
        c->assign(n, 0.0f);
    out.widened.assign(n, 1.0f);
    out.layers.assign(n, 0.0f);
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
    const PixelContext &ctx = context;
    std::atomic<uint64_t> counts[6] = {};  // pixels, filtered, near field, fallbacks, unlit, contradicted
    std::atomic<uint64_t> visitedAll{0}, insideAll{0};
    const uint32_t T = std::max<uint32_t>(1, params.gather.tileSize);
    const uint32_t tilesX = (W + T - 1) / T, tilesY = (H + T - 1) / T;
    std::atomic<uint64_t> readAll{0}, tableFiltersAll{0};
    Progress progress("reconstruct", tilesY);
    tbb::parallel_for(tbb::blocked_range<uint32_t>(0, tilesY), [&](const tbb::blocked_range<uint32_t> &tileRows) {
        uint64_t local[6] = {0};
        GatherStats gs;
        std::vector<PixelPlan> plans;
        std::vector<uint32_t> px, py;
        TileGather tile(ctx);
        std::vector<DepthBoundsMap::Receiver> tileReceivers;
        DepthBoundsMap::GroupRuns tileRuns;
        for (uint32_t ty = tileRows.begin(); ty < tileRows.end(); ++ty) {
            for (uint32_t tx = 0; tx < tilesX; ++tx) {
                plans.clear();
                px.clear();
                py.clear();
                const DepthBoundsMap::GroupRuns *runs = CollectTileRuns(
                    ctx, tx * T, ty * T, std::min(W, tx * T + T), std::min(H, ty * T + T), &tileReceivers, &tileRuns);
                for (uint32_t y = ty * T; y < std::min(H, ty * T + T); ++y)
                    for (uint32_t x = tx * T; x < std::min(W, tx * T + T); ++x) {
                        if (!rc.Hit(size_t(y) * W + x)) continue;
                        plans.push_back(PlanPixel(ctx, x, y, runs));
                        px.push_back(x);
                        py.push_back(y);
                    }
                const size_t count = plans.size();
                const std::vector<TileGather::PlanResult> filteredV = tile.Run(plans, px, py);
                for (size_t k = 0; k < count; ++k) {
                    const uint32_t x = px[k], y = py[k];
                    const size_t i = size_t(y) * W + x;
                    const GatherStats &st = filteredV[k].stats;
                    const PixelResult r = FinishPixel(ctx, detect, x, y, plans[k], filteredV[k].have, filteredV[k].V, st);
                    gs.visited += st.visited;
                    gs.inside += st.inside;
                    ++local[0];
                    local[1] += r.kind == PixelKind::Filtered;
                    local[2] += r.kind == PixelKind::NearField;
                    local[3] += r.fallback;
                    local[4] += r.kind == PixelKind::Unlit;
                    local[5] += r.contradicted;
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
                    ownV[i] = r.ownV;
                    filtered[i] = r.kind == PixelKind::Filtered;
                }
            }
            progress.Add(1);
        }
        for (int k = 0; k < 6; ++k) counts[k] += local[k];
        visitedAll += gs.visited;
        insideAll += gs.inside;
        readAll += tile.read;
        tableFiltersAll += tile.tableFilters;
    });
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
