#include "pixelplan.h"

#include <tbb/parallel_for.h>

#include "detect.h"
#include "nearfield.h"

#include <algorithm>
#include <cmath>

namespace slf {

PixelContext::PixelContext(const RayDatabase &database, const Receivers &receivers, const ReconstructParams &p)
    : db(database), rc(receivers), params(p), anyOccluder(database.Header().d2max >= 0) {
    ClampGrazingFootprints(rc, footprint);
    uint64_t hits = 0;
    for (size_t i = 0; i < size_t(rc.width) * rc.height; ++i) hits += rc.Hit(i);
    raysPerPixel = double(database.Header().indexedCount) / double(std::max<uint64_t>(hits, 1));
    GatherParams &g = params.gather;
    ShapeParams &s = params.shape;
    if (g.maxCandidates == kAutoMaxCandidates) g.maxCandidates = AutoMaxCandidates(raysPerPixel);
    if (g.minSamples == kAutoMinSamples)
        g.minSamples = AutoMinSamples(raysPerPixel, uint64_t(rc.width) * rc.height);
    if (!(s.bandlimit > 0)) s.bandlimit = AutoBandlimit(raysPerPixel);
    if (!(s.maxRadiusPixels > 0)) s.maxRadiusPixels = AutoMaxRadius(raysPerPixel);
    if (params.layers.slabs == kAutoSlabs) params.layers.slabs = raysPerPixel >= kAutoSlabsFromRays;
    if (params.layers.maxLayers == kAutoDepthLayers) params.layers.maxLayers = AutoDepthLayers(raysPerPixel);
    if (params.lattice.tolerance < 0) params.lattice.tolerance = AutoLatticeTolerance(raysPerPixel);
    if (params.localBounds && anyOccluder)
        boundsMap = std::make_unique<DepthBoundsMap>(database.Header().light, OccluderHits(db));
}

PixelPlan PlanPixel(const PixelContext &ctx, uint32_t x, uint32_t y, const DepthBoundsMap::GroupRuns *group,
                    bool onOwnRays) {
    const RayDbHeader &h = ctx.db.Header();
    const Light &L = h.light;
    const ReconstructParams &params = ctx.params;
    const size_t i = size_t(y) * ctx.rc.width + x;
    const Vec3 p = ctx.rc.Position(i);
    PixelPlan plan;
    PixelResult &r = plan.r;
    FilterQuery &q = plan.q;
    q.d1 = L.Depth(p);
    if (!(q.d1 > 0)) {
        r.kind = PixelKind::Unlit;  // on or behind the light plane: no light arrives
        plan.done = true;
        return plan;
    }
    const double d1 = q.d1;
    q.x0[0] = L.Lateral(p, 0);
    q.x0[1] = L.Lateral(p, 1);
    const double fp[2] = {ctx.footprint[0][i], ctx.footprint[1][i]};
    q.ownTolerance = OwnSurfaceTolerance(L, ctx.rc.Normal(i));
    if (onOwnRays) {
        // Its own rays alone (FilterWorthBlending), bounds not computed.
        r.d2min = r.d2max = -1;
        r.layers = 1;
        return plan;
    }

    // 1. Depth bounds of the occluders between the light and this receiver.
    double d2lo = h.d2min, d2hi = h.d2max;
    bool occluderInRange = ctx.anyOccluder;
    const double margin[2] = {PixelFrustumMargin(fp[0]), PixelFrustumMargin(fp[1])};
    // With depth layers, the bounds are the span of the depth intervals
    // (the same runs, so Query's bounds exactly), one query instead of two.
    const bool layered = ctx.boundsMap && params.layers.maxLayers > 1;
    thread_local std::vector<DepthBoundsMap::Interval> intervals;
    if (layered) {
        if (group) ctx.boundsMap->QueryIntervals(*group, q.x0, d1, q.ownTolerance, margin, &intervals);
        else ctx.boundsMap->QueryIntervals(q.x0, d1, q.ownTolerance, margin, &intervals);
        occluderInRange = !intervals.empty();
        if (occluderInRange) d2lo = intervals.front().lo, d2hi = intervals.back().hi;
    } else if (ctx.boundsMap) {
        occluderInRange = group ? ctx.boundsMap->Query(*group, q.x0, d1, q.ownTolerance, margin, &d2lo, &d2hi)
                                : ctx.boundsMap->Query(q.x0, d1, q.ownTolerance, margin, &d2lo, &d2hi);
    }
    if (!occluderInRange) {
        // No indexed hit in the frustum. Lit, unless the pixel's own rays
        // (bin/sample's rays for receivers lit without evidence) met an
        // occluder the shared rays missed: then their Monte Carlo estimate.
        const float below = float(d1 * (1 - q.ownTolerance));
        bool blocked = false;
        for (const uint32_t *it = ctx.db.OwnBegin(uint32_t(i)); it != ctx.db.OwnEnd(uint32_t(i)); ++it) {
            const RayRecord &rec = ctx.db.Records()[*it];
            blocked |= IsOccluderHit(rec.d2, rec.d1) && rec.d2 < below;
        }
        // A tally knows no depths: any blocked ray of it (SAMPLES.md 2.6).
        if (const OwnTally *t = ctx.db.Tally(uint32_t(i))) blocked |= t->visibleRays < t->rays;
        double weighted = 0, total = 0;
        uint32_t count = 0;
        if (blocked && OwnEstimate(ctx.db, L, uint32_t(i), &weighted, &total, &count) && total > 0) {
            r.V = weighted / total;
            r.kind = PixelKind::NearField;
            r.own = float(count);
            r.blend = 0;
        } else {
            r.V = 1;  // no sampled occluder between the light and this receiver: exactly lit
            r.blend = 1;
        }
        plan.done = true;
        return plan;
    }

    // 2. The sheared filter, unless it would weigh too little beside the
    // pixel's own rays (FilterWorthBlending: what a tile's pixels learn
    // before their bounds in CollectTileRuns, a lone pixel learns here; the
    // plan then is onOwnRays' but for q's bounds, which the axis-aligned
    // filter reads).
    FilterShape shape = ComputeFilterShape(d1, fp, d2lo, d2hi, L, params.shape);
    const bool ownRaysAlone = !FilterWorthBlending(d1, d2hi, params.shape.blend) && OwnRayCount(ctx.db, uint32_t(i)) > 0;
    if (ownRaysAlone) shape.useFilter = false;
    r.d2min = ownRaysAlone ? -1.0f : float(d2lo);
    r.d2max = ownRaysAlone ? -1.0f : float(d2hi);
    r.primalScale = ownRaysAlone ? 0.0f : float(std::min(shape.primalScale[0], shape.primalScale[1]));
    q.d2min = d2lo;
    q.d2max = d2hi;
    plan.footprint[0] = fp[0];
    plan.footprint[1] = fp[1];
    q.shape = shape;
    // 3. Depth layers, wherever the occluders' depths have gaps: also where
    // the one filter would reach its cap anyway, since each layer's
    // reprojection is then (nearly) exact. Grids at 1024x1024, 1 spp, when
    // only filters below their cap were split: 130,000 filtered pixels of
    // one layer over a wedge 2-30% deep (at 512x512 the same receivers'
    // filters are below the cap and were split), RMSE 0.0224 there, 0.0067
    // split; all filtered pixels 0.01129 -> 0.00662, the same time.
    if (layered && shape.useFilter) {
        // The inverse-slope width of a layer whose filter just reaches its
        // cap on one of the axes (eq. 9: full width 1 / (Wy ds)). Cutting on
        // until both reach it widens only the other axis: at 512x512, 4 spp,
        // foliage 8.2 -> 6.4 s and complex 7.6 -> 6.3 s for the same error
        // within 0.7% (trees, grids unchanged).
        const double cap[2] = {CapHalfWidth(params.shape.maxRadiusPixels, fp, 0),
                               CapHalfWidth(params.shape.maxRadiusPixels, fp, 1)};
        double slabSlopes = 0;
        if (params.layers.slabs > 0)
            for (int k = 0; k < 2; ++k)
                slabSlopes = std::max(slabSlopes, L.Diameter(k) / (params.shape.bandlimit * 2 * cap[k]));
        // Where the one filter is at its cap on both axes, a gap counts only
        // if that filter would misproject a sample at its edge across it by
        // kLayerGapMisprojection of the light bandlimit's half wavelength
        // D / (2 Omega) on some axis: it keeps a thin occluder's faces, 1e-4
        // apart, one layer. (Below the cap the split is as measured before.)
        auto atCap = [&](int k) { return shape.sheared[k] && shape.halfWidth[k] >= cap[k]; };
        double minGapSlopes = 0;
        if (atCap(0) && atCap(1)) {
            minGapSlopes = INFINITY;
            for (int k = 0; k < 2; ++k)
                minGapSlopes = std::min(minGapSlopes, kLayerGapMisprojection * L.Diameter(k) /
                                                          (2 * params.shape.bandlimit * shape.halfWidth[k]));
        }
        const std::vector<DepthLayer> layers =
            SplitDepthLayers(d1, intervals, std::min(params.layers.maxLayers, kMaxDepthLayers), params.layers.minGap,
                             slabSlopes, minGapSlopes);
        if (layers.size() > 1) {
            plan.layerCount = int(layers.size());
            float scale = INFINITY;
            for (size_t l = 0; l < layers.size(); ++l) {
                FilterQuery &ql = plan.layer[l];
                ql = q;
                ql.d2min = layers[l].lo;
                ql.d2max = layers[l].hi;
                ql.shape = ComputeFilterShape(d1, fp, ql.d2min, ql.d2max, L, params.shape);
                scale = std::min(scale, float(std::min(ql.shape.primalScale[0], ql.shape.primalScale[1])));
            }
            r.primalScale = scale;
        }
    }
    r.layers = float(std::max(plan.layerCount, 1));
    return plan;
}

DepthBoundsMap::Receiver PixelFrustum(const PixelContext &ctx, size_t i) {
    const Light &L = ctx.db.Header().light;
    const Vec3 p = ctx.rc.Position(i);
    DepthBoundsMap::Receiver r;
    r.d1 = L.Depth(p);
    for (int a = 0; a < 2; ++a) {
        r.x0[a] = L.Lateral(p, a);
        r.margin[a] = PixelFrustumMargin(ctx.footprint[a][i]);
    }
    r.ownTolerance = OwnSurfaceTolerance(L, ctx.rc.Normal(i));
    return r;
}

const DepthBoundsMap::GroupRuns *CollectTileRuns(const PixelContext &ctx, const std::vector<uint32_t> &px,
                                                 const std::vector<uint32_t> &py,
                                                 std::vector<DepthBoundsMap::Receiver> *receivers,
                                                 DepthBoundsMap::GroupRuns *out, std::vector<uint8_t> *onOwnRays) {
    onOwnRays->assign(px.size(), 0);
    if (!ctx.boundsMap) return nullptr;
    receivers->clear();
    thread_local std::vector<uint32_t> index, pixel;  // per receiver: its k, its pixel
    index.clear();
    pixel.clear();
    for (size_t k = 0; k < px.size(); ++k) {
        const size_t i = size_t(py[k]) * ctx.rc.width + px[k];
        if (!ctx.rc.Hit(i)) continue;
        const DepthBoundsMap::Receiver r = PixelFrustum(ctx, i);
        if (r.d1 > 0) receivers->push_back(r), index.push_back(uint32_t(k)), pixel.push_back(uint32_t(i));
    }
    // The pixels whose filter would weigh too little beside their own rays
    // (FilterWorthBlending, decided once by FindOwnRaysAlone) need no
    // bounds: the group's walk leaves them out (foliage's canopy, whose
    // leaves are such receivers, their frustums through the whole canopy).
    if (!ctx.ownRaysAlone.empty()) {
        size_t kept = 0;
        for (size_t j = 0; j < receivers->size(); ++j) {
            if (ctx.ownRaysAlone[pixel[j]]) {
                (*onOwnRays)[index[j]] = 1;
                continue;
            }
            (*receivers)[kept++] = (*receivers)[j];
        }
        receivers->resize(kept);
    }
    // The runs by depth serve QueryIntervals (the depth layers); the order
    // by their deepest hit only Query, which the depth layers do without.
    ctx.boundsMap->CollectGroupRuns(receivers->data(), receivers->size(), out, ctx.params.layers.maxLayers <= 1);
    return out;
}

void FindOwnRaysAlone(PixelContext *ctx) {
    const uint32_t W = ctx->rc.width, H = ctx->rc.height;
    ctx->ownRaysAlone.assign(size_t(W) * H, 0);
    if (!ctx->boundsMap || !(ctx->params.shape.blend > 1)) return;
    constexpr uint32_t kGroup = 32;
    const uint32_t groupsY = (H + kGroup - 1) / kGroup;
    tbb::parallel_for(uint32_t(0), groupsY, [&](uint32_t gy) {
        std::vector<DepthBoundsMap::Receiver> receivers;
        std::vector<uint32_t> pixels;
        std::vector<uint8_t> near;
        for (uint32_t x0 = 0; x0 < W; x0 += kGroup) {
            receivers.clear();
            pixels.clear();
            for (uint32_t y = gy * kGroup; y < std::min(H, gy * kGroup + kGroup); ++y)
                for (uint32_t x = x0; x < std::min(W, x0 + kGroup); ++x) {
                    const size_t i = size_t(y) * W + x;
                    if (!ctx->rc.Hit(i) || OwnRayCount(ctx->db, uint32_t(i)) == 0) continue;
                    const DepthBoundsMap::Receiver r = PixelFrustum(*ctx, i);
                    if (r.d1 > 0) receivers.push_back(r), pixels.push_back(uint32_t(i));
                }
            if (receivers.empty()) continue;
            near.resize(receivers.size());
            ctx->boundsMap->NearFieldGroup(receivers.data(), receivers.size(), OwnRaysFactor(ctx->params.shape.blend),
                                           near.data());
            for (size_t k = 0; k < receivers.size(); ++k) ctx->ownRaysAlone[pixels[k]] = near[k];
        }
    });
}

}  // namespace slf
