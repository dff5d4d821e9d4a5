#include "reconstruct.h"

#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <memory>

#include "planesplat.h"
#include "progress.h"

namespace slf {

void CheckCompatible(const RayDatabase &db, const Receivers &rc, const std::string &dbName,
                     const std::string &rcName) {
    const RayDbHeader &h = db.Header();
    if (h.width != rc.width || h.height != rc.height)
        Fail("%s is for a %ux%u image but %s is %ux%u", dbName.c_str(), h.width, h.height, rcName.c_str(), rc.width,
             rc.height);
    if (!SameLight(h.light, rc.light))
        Fail("%s and %s describe different lights:\n  database:  %s\n  receivers: %s", dbName.c_str(),
             rcName.c_str(), Describe(h.light).c_str(), Describe(rc.light).c_str());
}

namespace {
// Light-weighted visible fraction from the rays a set of pixels cast
// themselves (stratified Monte Carlo over the light).
bool OwnEstimate(const RayDatabase &db, const Light &L, uint32_t pixel, double *weighted, double *total,
                 uint32_t *count) {
    for (const uint32_t *it = db.OwnBegin(pixel); it != db.OwnEnd(pixel); ++it) {
        const RayRecord &r = db.Records()[*it];
        double w = L.Profile(r.y1, r.y2);
        *total += w;
        if (r.d2 < 0) *weighted += w;
        ++*count;
    }
    return *count > 0;
}
}  // namespace

namespace {

// Everything one pixel's reconstruction reads, shared by all pixels.
struct PixelContext {
    const RayDatabase &db;
    const Receivers &rc;
    // The caller's parameters with the automatic ones (bandlimit, fewest
    // samples, cap)
    // resolved from the database's rays per pixel.
    FilterParams params;
    // Rays per receiver in the grid: the density the automatic bandlimit
    // and cap follow.
    double raysPerPixel = 1;
    // Built once the filters it serves are known (BuildGather).
    std::unique_ptr<GatherContext> gatherIndex;
    const GatherContext &gather() const { return *gatherIndex; }
    uint64_t gatherHints = 0;
    // Plane tables over the whole database (BuildGlobalPlaneSplat) for the
    // planes many of the hinted filters share; planeKeys[i] is planes[i]'s.
    std::vector<PlaneKey> planeKeys;
    std::vector<PlaneSplat> planes;
    const IrradianceQuadrature irradiance;
    std::unique_ptr<DepthBoundsMap> boundsMap;  // null: global bounds
    bool anyOccluder;
    // With params.smoothBounds: every receiver's bounds, widened to the union
    // of its same-surface 3x3 neighbours' (d2max < 0: none in its frustum).
    std::vector<float> smoothLo, smoothHi;

    PixelContext(const RayDatabase &database, const Receivers &receivers, const FilterParams &p)
        : db(database), rc(receivers), params(p), irradiance(database.Header().light),
          anyOccluder(database.Header().d2max >= 0) {
        uint64_t hits = 0;
        for (size_t i = 0; i < size_t(rc.width) * rc.height; ++i) hits += rc.Hit(i);
        raysPerPixel = double(database.Header().indexedCount) / double(std::max<uint64_t>(hits, 1));
        if (params.maxCandidates == kAutoMaxCandidates) params.maxCandidates = AutoMaxCandidates(raysPerPixel);
        if (!(params.bandlimit > 0)) params.bandlimit = AutoBandlimit(raysPerPixel);
        if (!(params.maxRadiusPixels > 0)) params.maxRadiusPixels = AutoMaxRadius(raysPerPixel);
        if (params.minSamples == kAutoMinSamples) params.minSamples = AutoMinSamples(raysPerPixel);
        if (params.localBounds && anyOccluder)
            boundsMap = std::make_unique<DepthBoundsMap>(database.Header().light, OccluderHits(db));
        if (boundsMap && params.smoothBounds) SmoothBounds();
    }

    bool PixelBounds(size_t i, double *lo, double *hi) const {
        const Light &L = db.Header().light;
        const Vec3 p = rc.Position(i);
        const double d1 = L.Depth(p), x0[2] = {L.Lateral(p, 0), L.Lateral(p, 1)};
        const double margin[2] = {params.frustumMargin * rc.footprint[0][i], params.frustumMargin * rc.footprint[1][i]};
        return rc.Hit(i) && d1 > 0 && boundsMap->Query(x0, d1, OwnSurfaceTolerance(L, rc.Normal(i)), margin, lo, hi);
    }

    void SmoothBounds() {
        const Light &L = db.Header().light;
        const uint32_t W = rc.width, H = rc.height;
        std::vector<float> lo(size_t(W) * H, -1), hi(size_t(W) * H, -1);
        tbb::parallel_for(tbb::blocked_range<size_t>(0, lo.size()), [&](const tbb::blocked_range<size_t> &range) {
            for (size_t i = range.begin(); i < range.end(); ++i) {
                double a, b;
                if (PixelBounds(i, &a, &b)) lo[i] = float(a), hi[i] = float(b);
            }
        });
        smoothLo = lo;
        smoothHi = hi;
        for (uint32_t y = 0; y < H; ++y)
            for (uint32_t x = 0; x < W; ++x) {
                const size_t i = size_t(y) * W + x;
                if (hi[i] < 0) continue;
                const double di = L.Depth(rc.Position(i));
                for (int dy = -1; dy <= 1; ++dy)
                    for (int dx = -1; dx <= 1; ++dx) {
                        const int64_t xx = int64_t(x) + dx, yy = int64_t(y) + dy;
                        if (xx < 0 || yy < 0 || xx >= W || yy >= H) continue;
                        const size_t n = size_t(yy) * W + size_t(xx);
                        if (hi[n] < 0 || Dot(rc.Normal(i), rc.Normal(n)) < 0.95) continue;
                        const double dn = L.Depth(rc.Position(n));
                        if (std::fabs(di - dn) > 0.05 * std::max(di, dn)) continue;
                        smoothLo[i] = std::min(smoothLo[i], lo[n]);
                        smoothHi[i] = std::max(smoothHi[i], hi[n]);
                    }
            }
    }
};

enum class PixelKind { Unlit, Lit, Filtered, NearField };

struct PixelResult {
    double V = 0;
    PixelKind kind = PixelKind::Lit;
    bool fallback = false;  // the near-field estimate borrowed neighbours' rays or had none
    float samples = 0, visited = 0, primalScale = 0, d2min = -1, d2max = -1, blend = 0, own = 0;
    float widened = 1;  // factor the bandlimit was divided by (MinSamples)
    float layers = 0;   // depth layers filtered (PixelPlan::layerCount, 1: one filter)
    double ownV = -1;  // filtered pixels with enough rays of their own: their Monte Carlo estimate
};

// Monte Carlo from the pixel's own rays; without any (fractional spp), from
// its 3x3 neighbourhood's. False if there is no ray at all.
bool NearFieldEstimate(const PixelContext &ctx, uint32_t x, uint32_t y, double *V, uint32_t *own, bool *borrowed) {
    const Light &L = ctx.db.Header().light;
    const uint32_t W = ctx.rc.width, H = ctx.rc.height;
    double weighted = 0, total = 0;
    uint32_t count = 0;
    OwnEstimate(ctx.db, L, y * W + x, &weighted, &total, &count);
    *own = count;
    *borrowed = count == 0;
    if (count == 0)
        for (int dy = -1; dy <= 1; ++dy)
            for (int dx = -1; dx <= 1; ++dx) {
                const int64_t xx = int64_t(x) + dx, yy = int64_t(y) + dy;
                if (xx < 0 || yy < 0 || xx >= W || yy >= H) continue;
                OwnEstimate(ctx.db, L, uint32_t(yy * W + xx), &weighted, &total, &count);
            }
    if (!(total > 0)) return false;
    *V = weighted / total;
    return true;
}

// A pixel's depth bounds and filter (steps 1 and 2), before any gather.
constexpr int kMaxDepthLayers = 4;
struct PixelPlan {
    PixelResult r;
    bool done = false;  // r is final: unlit, or no occluder in the frustum
    FilterQuery q;
    double footprint[2] = {0, 0};  // to recompute the filter (MinSamples)
    // Depth layers (FilterParams::depthLayers): with two or more, one filter
    // per layer replaces q's, V from CombineLayers.
    int layerCount = 0;
    FilterQuery layer[kMaxDepthLayers];
    // The filters the pixel gathers: its own, or its layers'.
    bool Layered() const { return layerCount > 1; }
    int FilterCount() const { return Layered() ? layerCount : 1; }
    const FilterQuery &Filter(int k) const { return Layered() ? layer[k] : q; }
};

// group: the runs of the depth bounds map that meet the frustums of the
// pixel's tile (CollectTileRuns), or null to query the whole map.
PixelPlan PlanPixel(const PixelContext &ctx, uint32_t x, uint32_t y, const DepthBoundsMap::GroupRuns *group = nullptr) {
    const RayDbHeader &h = ctx.db.Header();
    const Light &L = h.light;
    const FilterParams &params = ctx.params;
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
    const double fp[2] = {ctx.rc.footprint[0][i], ctx.rc.footprint[1][i]};
    q.ownTolerance = OwnSurfaceTolerance(L, ctx.rc.Normal(i));

    // 1. Depth bounds of the occluders between the light and this receiver.
    double d2lo = h.d2min, d2hi = h.d2max;
    bool occluderInRange = ctx.anyOccluder;
    if (ctx.boundsMap && params.smoothBounds) {
        occluderInRange = ctx.smoothHi[i] >= 0;
        d2lo = ctx.smoothLo[i];
        d2hi = ctx.smoothHi[i];
    } else if (ctx.boundsMap) {
        const double margin[2] = {params.frustumMargin * fp[0], params.frustumMargin * fp[1]};
        occluderInRange = group ? ctx.boundsMap->Query(*group, q.x0, d1, q.ownTolerance, margin, &d2lo, &d2hi)
                                : ctx.boundsMap->Query(q.x0, d1, q.ownTolerance, margin, &d2lo, &d2hi);
    }
    if (!occluderInRange) {
        r.V = 1;  // no sampled occluder between the light and this receiver: exactly lit
        r.blend = 1;
        plan.done = true;
        return plan;
    }

    // 2. The sheared filter.
    FilterShape shape = ComputeFilterShape(d1, fp, d2lo, d2hi, L, params);
    if (ctx.boundsMap && shape.useFilter && params.frustumFromSupport) {
        // The filter gathers rays that reach anywhere in its support: widen
        // the frustum to it and recompute (the range can only grow, so the
        // filter only narrows).
        const double margin[2] = {std::max(params.frustumMargin * fp[0], shape.halfWidth[0]),
                                  std::max(params.frustumMargin * fp[1], shape.halfWidth[1])};
        ctx.boundsMap->Query(q.x0, d1, q.ownTolerance, margin, &d2lo, &d2hi);
        shape = ComputeFilterShape(d1, fp, d2lo, d2hi, L, params);
    }
    r.d2min = float(d2lo);
    r.d2max = float(d2hi);
    r.primalScale = float(std::min(shape.primalScale[0], shape.primalScale[1]));
    q.d2min = d2lo;
    q.d2max = d2hi;
    plan.footprint[0] = fp[0];
    plan.footprint[1] = fp[1];
    q.shape = shape;
    // 3. Depth layers, where the wedge narrows the filter below its cap.
    auto atCap = [&](int k) { return shape.sheared[k] && shape.halfWidth[k] >= params.maxRadiusPixels * fp[k]; };
    const bool wedgeLimited = shape.useFilter && !(atCap(0) && atCap(1));
    if (ctx.boundsMap && params.depthLayers > 1 && wedgeLimited && !params.smoothBounds &&
        !params.frustumFromSupport) {
        thread_local std::vector<DepthBoundsMap::Interval> intervals;
        const double margin[2] = {params.frustumMargin * fp[0], params.frustumMargin * fp[1]};
        if (group) ctx.boundsMap->QueryIntervals(*group, q.x0, d1, q.ownTolerance, margin, &intervals);
        else ctx.boundsMap->QueryIntervals(q.x0, d1, q.ownTolerance, margin, &intervals);
        const std::vector<DepthLayer> layers =
            SplitDepthLayers(d1, intervals, std::min(params.depthLayers, kMaxDepthLayers), params.layerGap);
        if (layers.size() > 1) {
            plan.layerCount = int(layers.size());
            float scale = INFINITY;
            for (size_t l = 0; l < layers.size(); ++l) {
                FilterQuery &ql = plan.layer[l];
                ql = q;
                ql.d2min = layers[l].lo;
                ql.d2max = layers[l].hi;
                ql.shape = ComputeFilterShape(d1, fp, ql.d2min, ql.d2max, L, params);
                scale = std::min(scale, float(std::min(ql.shape.primalScale[0], ql.shape.primalScale[1])));
            }
            r.primalScale = scale;
        }
    }
    r.layers = float(std::max(plan.layerCount, 1));
    return plan;
}

// The runs of the depth bounds map that meet the frustums of a tile's
// pixels (the same frustums PlanPixel queries), collected once: every
// pixel's queries then test only these (the same bounds as alone). Null
// where PlanPixel does not query the map per pixel this way.
const DepthBoundsMap::GroupRuns *CollectTileRuns(const PixelContext &ctx, uint32_t x0, uint32_t y0, uint32_t x1,
                                                 uint32_t y1, std::vector<DepthBoundsMap::Receiver> *receivers,
                                                 DepthBoundsMap::GroupRuns *out) {
    if (!ctx.boundsMap || ctx.params.smoothBounds) return nullptr;
    const Light &L = ctx.db.Header().light;
    receivers->clear();
    for (uint32_t y = y0; y < y1; ++y)
        for (uint32_t x = x0; x < x1; ++x) {
            const size_t i = size_t(y) * ctx.rc.width + x;
            if (!ctx.rc.Hit(i)) continue;
            const Vec3 p = ctx.rc.Position(i);
            DepthBoundsMap::Receiver r;
            r.d1 = L.Depth(p);
            if (!(r.d1 > 0)) continue;
            for (int k = 0; k < 2; ++k) {
                r.x0[k] = L.Lateral(p, k);
                r.margin[k] = ctx.params.frustumMargin * ctx.rc.footprint[k][i];
            }
            r.ownTolerance = OwnSurfaceTolerance(L, ctx.rc.Normal(i));
            receivers->push_back(r);
        }
    ctx.boundsMap->CollectGroupRuns(receivers->data(), receivers->size(), out);
    return out;
}

// A filter's plane matches a table's within this fraction of its receiver
// depth: the plane's error moves a light cell's image by about its light
// coordinate times the error over d1, under a tenth of a cell.
constexpr double kPlaneTolerance = 0.004;
// A plane gets a table over the whole database when this many hinted
// filters (each one of about `step` squared pixels) share it, and its
// layer is at most this thick (a fraction of the receiver depth: a thin
// layer, whose depth the filters' directions do not see).
constexpr size_t kPlaneMinHints = 4;
constexpr double kPlaneMaxThickness = 0.02;
// The most cells all planes' tables may hold together (float pairs: 8 bytes
// a cell).
constexpr uint64_t kGlobalPlanesMaxCells = uint64_t(1) << 25;

// The planes the hinted filters share, each with a table over the whole
// database: runs of the hints by plane depth. A plane's layer is the union
// of its hints' layers: a sample blocked anywhere in it was blocked by the
// layer (a filter's own bounds are those of the few hits in its frustum; a
// table classifying by one filter's bounds left out the layer's hits just
// beyond them, as if blocked before it).
void BuildGlobalPlanes(PixelContext *ctx, std::vector<PlaneKey> hints) {
    std::sort(hints.begin(), hints.end(), [](const PlaneKey &a, const PlaneKey &b) { return a.D < b.D; });
    std::vector<std::pair<size_t, PlaneKey>> clusters;  // (hints, key)
    std::vector<double> depths;
    for (size_t i = 0; i < hints.size();) {
        const PlaneKey &seed = hints[i];
        size_t end = i;
        PlaneKey key = seed;
        double sum = 0;
        depths.clear();
        while (end < hints.size() && hints[end].D - seed.D <= kPlaneTolerance * seed.d1) {
            key.d2min = std::min(key.d2min, hints[end].d2min);
            key.d2max = std::max(key.d2max, hints[end].d2max);
            sum += hints[end].D;
            depths.push_back(hints[end].d1);
            ++end;
        }
        const size_t members = end - i;
        i = end;
        std::nth_element(depths.begin(), depths.begin() + depths.size() / 2, depths.end());
        key.d1 = depths[depths.size() / 2];
        key.D = sum / double(members);
        if (members < kPlaneMinHints || key.d2max - key.d2min > kPlaneMaxThickness * key.d1) continue;
        clusters.push_back({members, key});
    }
    // The most shared planes first, within the memory budget.
    std::stable_sort(clusters.begin(), clusters.end(), [](auto &a, auto &b) { return a.first > b.first; });
    ctx->planes.resize(clusters.size());
    tbb::parallel_for(size_t(0), clusters.size(),
                      [&](size_t c) { BuildGlobalPlaneSplat(ctx->gather(), clusters[c].second, &ctx->planes[c]); });
    uint64_t cells = 0;
    size_t kept = 0;
    for (size_t c = 0; c < clusters.size(); ++c) {
        const uint64_t n = uint64_t(ctx->planes[c].n[0]) * ctx->planes[c].n[1];
        if (cells + n > kGlobalPlanesMaxCells) continue;
        cells += n;
        if (kept != c) ctx->planes[kept] = std::move(ctx->planes[c]);
        ctx->planeKeys.push_back(clusters[c].second);
        ++kept;
    }
    ctx->planes.resize(kept);
}

// The gather index, sized for the filters of about 4096 pixels spread over
// the image, each widened by its tile (GatherHint).
void BuildGather(PixelContext *ctx) {
    const uint32_t W = ctx->rc.width, H = ctx->rc.height;
    const uint32_t step = std::max<uint32_t>(1, uint32_t(std::sqrt(double(W) * H / 4096.0)));
    const double tile = 0.5 * (std::max<uint32_t>(1, ctx->params.tileSize) - 1);
    std::vector<GatherHint> hints;
    std::vector<PlaneKey> planeHints;
    for (uint32_t y = step / 2; y < H; y += step)
        for (uint32_t x = step / 2; x < W; x += step) {
            const size_t i = size_t(y) * W + x;
            if (!ctx->rc.Hit(i)) continue;
            const PixelPlan plan = PlanPixel(*ctx, x, y);
            if (plan.done || !plan.q.shape.useFilter) continue;
            for (int l = 0; l < plan.FilterCount(); ++l) {
                const FilterQuery &f = plan.Filter(l);
                GatherHint h;
                h.d1 = plan.q.d1;
                for (int k = 0; k < 2; ++k) h.halfWidth[k] = f.shape.halfWidth[k] + tile * plan.footprint[k];
                hints.push_back(h);
                if (SplatEligible(f, plan.footprint, ctx->params.maxRadiusPixels, ctx->db.Header().light))
                    planeHints.push_back({SplatPlaneDepth(f), f.d2min, f.d2max, f.d1});
            }
        }
    ctx->gatherIndex = std::make_unique<GatherContext>(ctx->db, hints);
    ctx->gatherHints = hints.size();
    if (ctx->params.planeSplat && !ctx->params.coverageCorrection) BuildGlobalPlanes(ctx, planeHints);
}

// Whether a pixel cast rays beyond its share of the grid (builddb's
// --indexed-per-pixel): a probe (sample --probe-spacing) or a refined pixel
// (sample --refine). Only such a pixel tests the filter or replaces it: at
// 16 rays per pixel every pixel has 16 rays of its own, all in the grid,
// and none of them was cast to check the filter.
bool HasExtraRays(const RayDatabase &db, uint32_t pixel) {
    const uint64_t indexed = db.Header().indexedCount;
    for (const uint32_t *it = db.OwnBegin(pixel); it != db.OwnEnd(pixel); ++it)
        if (*it >= indexed) return true;
    return false;
}

// Steps 3 (with the gather's result) and 4: the near field's Monte Carlo
// estimate blended in, and the probe's own estimate for failure detection.
PixelResult FinishPixel(const PixelContext &ctx, const DetectParams &detect, uint32_t x, uint32_t y,
                        const PixelPlan &plan, bool haveFilter, double Vf, const GatherStats &one) {
    const Light &L = ctx.db.Header().light;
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
        const bool haveMc = NearFieldEstimate(ctx, x, y, &Vmc, &own, &borrowed);
        r.own = float(own);
        r.fallback = borrowed || !haveMc;
        if (!haveMc) {
            if (haveFilter) t = 1;
            else Vmc = 1;  // no ray reached this receiver's neighbourhood at all
        }
    }
    r.kind = t >= 1 ? PixelKind::Filtered : PixelKind::NearField;
    r.V = t * Vf + (1 - t) * Vmc;  // a convex blend: in [0, 1] unclamped
    r.blend = float(t);
    const uint32_t pixel = y * ctx.rc.width + x;
    if (r.kind == PixelKind::Filtered && detect.radius > 0 &&
        uint64_t(ctx.db.OwnEnd(pixel) - ctx.db.OwnBegin(pixel)) >= detect.minRays && HasExtraRays(ctx.db, pixel)) {
        double weighted = 0, total = 0;
        uint32_t count = 0;
        OwnEstimate(ctx.db, L, pixel, &weighted, &total, &count);
        r.own = float(count);
        if (total > 0) r.ownV = weighted / total;
    }
    return r;
}

// One tile's filters, gathered together: their candidates are collected
// once into a buffer every filter evaluates from cache. Filters that need
// far apart parts of the database (a tile across an occluder's edge, where
// depths jump) are split into halves until the merged ranges cost at most
// twice the largest single one. A job is one filter: a plan's own, or one
// of its depth layers'.
struct TileGather {
    const PixelContext &ctx;
    std::vector<PixelPlan> &plans;
    const std::vector<uint32_t> &px, &py;  // tile pixel coordinates of each plan
    // Per job: its plan and which of the plan's filters (PixelPlan::Filter)
    // it is, the filter being gathered (the job's own, or a widened trial),
    // its ranges, their cell count and the fraction of records kept.
    std::vector<uint32_t> jobPlan;
    std::vector<int> jobFilter;
    std::vector<FilterQuery> query;
    std::vector<VisitRanges> ranges;
    std::vector<uint64_t> cost;
    std::vector<double> keep;
    // The plane table (PixelContext::planes) a job reads, or -1: it gathers.
    std::vector<int32_t> plane;
    // Per job: the gather's result (final), and a trial's.
    struct Results {
        std::vector<double> V;
        std::vector<uint8_t> have;
        std::vector<GatherStats> stats;
        std::vector<FilterCells> cells;  // layer jobs only
        void Reset(size_t n) {
            V.assign(n, 0);
            have.assign(n, 0);
            stats.assign(n, GatherStats{});
            if (cells.size() < n) cells.resize(n);
        }
    };
    Results result, trial;
    CandidateBuffer buffer;
    uint64_t read = 0, tableFilters = 0;
    std::vector<uint32_t> shortOf;  // jobs with fewer than minSamples samples
    std::vector<uint32_t> trialJobs;
    std::vector<uint32_t> jobs;

    const FilterQuery &JobQuery(uint32_t j) const { return plans[jobPlan[j]].Filter(jobFilter[j]); }
    bool Layered(uint32_t j) const { return plans[jobPlan[j]].Layered(); }

    // Gathers every filter of the tile's plans.
    void Run() {
        jobPlan.clear();
        jobFilter.clear();
        for (uint32_t m = 0; m < plans.size(); ++m) {
            const PixelPlan &p = plans[m];
            if (p.done || !p.q.shape.useFilter) continue;
            for (int l = 0; l < p.FilterCount(); ++l) {
                jobPlan.push_back(m);
                jobFilter.push_back(l);
            }
        }
        const size_t count = jobPlan.size();
        query.resize(count);
        ranges.resize(count);
        cost.assign(count, 0);
        keep.assign(count, 1.0);
        plane.assign(count, -1);
        result.Reset(count);
        if (count == 0) return;
        jobs.resize(count);
        for (uint32_t j = 0; j < count; ++j) jobs[j] = j, Prepare(j, JobQuery(j));
        Gather(jobs.data(), jobs.size(), &result);
        shortOf.clear();
        for (uint32_t j = 0; j < count; ++j)
            if (result.stats[j].inside < ctx.params.minSamples) shortOf.push_back(j);
        if (!shortOf.empty()) Widen();
    }

    // Plan m's filtered estimate from its jobs (which are contiguous).
    struct PlanResult {
        bool have = false;
        double V = 0;
        GatherStats stats;
    };
    std::vector<PlanResult> ByPlan() const {
        std::vector<PlanResult> out(plans.size());
        for (size_t j = 0; j < jobPlan.size();) {
            const uint32_t m = jobPlan[j];
            size_t end = j;
            while (end < jobPlan.size() && jobPlan[end] == m) ++end;
            PlanResult &r = out[m];
            for (size_t k = j; k < end; ++k) {
                r.stats.visited += result.stats[k].visited;
                r.stats.inside += result.stats[k].inside;
            }
            if (!Layered(uint32_t(j))) {
                r.have = result.have[j];
                r.V = result.V[j];
            } else {
                r.have = CombineLayers(ctx.gather(), &result.cells[j], int(end - j), ctx.params.layerCellSamples, &r.V);
            }
            j = end;
        }
        return out;
    }

    void Prepare(uint32_t j, const FilterQuery &q) {
        query[j] = q;
        plane[j] = -1;
        if (ctx.params.planeSplat && !ctx.params.coverageCorrection &&
            SplatEligible(q, plans[jobPlan[j]].footprint, ctx.params.maxRadiusPixels, ctx.db.Header().light))
            for (size_t p = 0; p < ctx.planeKeys.size() && plane[j] < 0; ++p)
                if (MatchesPlane(q, ctx.planeKeys[p], kPlaneTolerance)) plane[j] = int32_t(p);
        if (plane[j] >= 0) return;  // no candidates to collect
        ranges[j] = ComputeVisitRanges(ctx.gather(), q);
        cost[j] = VisitCellCount(ranges[j], ctx.gather().grid);
        keep[j] = ctx.params.maxCandidates > 0
                      ? KeepFraction(VisitRecordCount(ctx.gather(), ranges[j]), ctx.params.maxCandidates)
                      : 1.0;
    }

    // Evaluates the members that read a plane table and moves the others to
    // the front: returns their count.
    size_t ServeFromPlanes(uint32_t *members, size_t count, Results *out) {
        size_t left = 0;
        for (size_t k = 0; k < count; ++k) {
            const uint32_t j = members[k];
            if (plane[j] < 0) {
                members[left++] = j;
                continue;
            }
            FilterCells local;
            FilterCells &cells = Layered(j) ? out->cells[j] : local;
            EvaluatePlaneSplat(ctx.gather(), ctx.planes[size_t(plane[j])], query[j], &cells);
            double v = 0;
            out->have[j] = PostStratify(ctx.gather(), cells, ctx.params.lightStrata, &v);
            out->V[j] = v;
            out->stats[j].inside += cells.inside;
            ++tableFilters;
        }
        return left;
    }

    void Gather(uint32_t *members, size_t count, Results *out) {
        count = ServeFromPlanes(members, count, out);
        if (count == 0) return;
        VisitRanges merged = ranges[members[0]];
        TileBounds bounds = BoundsOf(query[members[0]], keep[members[0]]);
        uint64_t largest = cost[members[0]];
        for (size_t k = 1; k < count; ++k) {
            MergeVisitRanges(&merged, ranges[members[k]], ctx.gather().grid);
            MergeTileBounds(&bounds, BoundsOf(query[members[k]], keep[members[k]]));
            largest = std::max(largest, cost[members[k]]);
        }
        if (count > 1 && VisitCellCount(merged, ctx.gather().grid) > 2 * largest + 16) {
            // Split along the longer side of the members' bounding box.
            uint32_t x0 = UINT32_MAX, x1 = 0, y0 = UINT32_MAX, y1 = 0;
            for (size_t k = 0; k < count; ++k) {
                const uint32_t m = jobPlan[members[k]];
                x0 = std::min(x0, px[m]), x1 = std::max(x1, px[m]);
                y0 = std::min(y0, py[m]), y1 = std::max(y1, py[m]);
            }
            // Filters of different depth layers need different parts of
            // the database (their shears differ): split at the widest gap
            // between the layers' middle depths first, if any.
            auto middle = [&](uint32_t j) { return 0.5 * (query[j].d2min + query[j].d2max); };
            std::sort(members, members + count, [&](uint32_t a, uint32_t b) { return middle(a) < middle(b); });
            size_t cut = 0;
            double widest = 0;
            for (size_t k = 1; k < count; ++k) {
                const double gap = (middle(members[k]) - middle(members[k - 1])) / query[members[k]].d1;
                if (gap > widest) widest = gap, cut = k;
            }
            uint32_t *split;
            if (widest > 0.05) {
                split = members + cut;
            } else if (x1 == x0 && y1 == y0) {
                split = members + count / 2;
            } else {
                const bool alongX = x1 - x0 >= y1 - y0;
                const uint32_t mid = alongX ? (x0 + x1 + 1) / 2 : (y0 + y1 + 1) / 2;
                split = std::partition(members, members + count, [&](uint32_t j) {
                    return (alongX ? px[jobPlan[j]] : py[jobPlan[j]]) < mid;
                });
            }
            const size_t left = size_t(split - members);
            if (left > 0 && left < count) {
                Gather(members, left, out);
                Gather(split, count - left, out);
                return;
            }
        }
        CollectCandidates(ctx.gather(), merged, &bounds, &buffer);
        read += buffer.read;
        for (size_t k = 0; k < count; ++k) {
            const uint32_t j = members[k];
            double v = 0;
            out->have[j] = EvaluateFilter(ctx.gather(), buffer, query[j], keep[j], ctx.params, &v, &out->stats[j],
                                          Layered(j) ? &out->cells[j] : nullptr);
            out->V[j] = v;
        }
    }


    // A filter with fewer than FilterParams::minSamples samples (a wide
    // wedge makes it narrower than the sample spacing: a few samples, each
    // all or nothing) is recomputed at half, a quarter, an eighth of the
    // light bandlimit, until it holds enough: more blur, far less noise.
    // The tile's short filters gather each trial together.
    void Widen() {
        const Light &L = ctx.db.Header().light;
        FilterParams wide = ctx.params;
        for (double factor : {2.0, 4.0, 8.0}) {
            if (shortOf.empty()) break;
            wide.bandlimit = ctx.params.bandlimit / factor;
            trial.Reset(jobPlan.size());
            for (uint32_t j : shortOf) {
                FilterQuery q = JobQuery(j);
                q.shape = ComputeFilterShape(q.d1, plans[jobPlan[j]].footprint, q.d2min, q.d2max, L, wide);
                Prepare(j, q);
            }
            trialJobs = shortOf;  // Gather reorders and compacts its members
            Gather(trialJobs.data(), trialJobs.size(), &trial);
            size_t still = 0;
            for (uint32_t j : shortOf) {
                const GatherStats &st = trial.stats[j];
                result.stats[j].visited += st.visited;
                if (trial.have[j] && st.inside > result.stats[j].inside) {
                    PixelResult &r = plans[jobPlan[j]].r;
                    result.stats[j].inside = st.inside;
                    result.have[j] = true;
                    result.V[j] = trial.V[j];
                    if (Layered(j)) result.cells[j] = trial.cells[j];
                    const float scale = float(std::min(query[j].shape.primalScale[0], query[j].shape.primalScale[1]));
                    r.primalScale = Layered(j) ? std::min(r.primalScale, scale) : scale;
                    r.widened = std::max(r.widened, float(factor));
                }
                if (result.stats[j].inside < ctx.params.minSamples) shortOf[still++] = j;
            }
            shortOf.resize(still);
        }
    }
};

}  // namespace

namespace {
// The failure detection of DetectParams, after every pixel has its filtered
// V: flags probes, marks the pixels around them suspect, and routes suspect
// pixels with enough rays of their own to their Monte Carlo estimate.
void DetectFailures(const Receivers &rc, const DetectParams &detect, const std::vector<double> &ownV,
                    const std::vector<uint8_t> &filtered, ReconstructOutput *out, ReconstructStats *stats) {
    const uint32_t W = rc.width, H = rc.height;
    const int64_t R = detect.radius;
    uint64_t probes = 0, flagged = 0, suspect = 0, routed = 0;
    // Only pixels that cast rays beyond the grid's share are probes
    // (HasExtraRays), so at any --spp without probes nothing is tested. A z
    // threshold growing with the probe count (sqrt(2 ln N), the largest of N
    // normal deviations) was tried: on slits the refined pass, where every
    // refined pixel is a probe, then flagged too few (128x128: RMSE 0.078
    // after refinement against 0.050 at z = 3), so z stays fixed.
    const double z = detect.zScore;
    for (uint32_t y = 0; y < H; ++y)
        for (uint32_t x = 0; x < W; ++x) {
            const size_t i = size_t(y) * W + x;
            if (!filtered[i] || ownV[i] < 0 || out->own[i] < detect.minRays) continue;
            ++probes;
            const double f = out->V[i], m = ownV[i], n = out->own[i];
            // Binomial standard error of the probe's estimate, never below
            // that of one ray in n (so V = 0 or 1 on both sides is no proof).
            const double se = std::sqrt(std::max({f * (1 - f), m * (1 - m), 1.0 / n}) / n);
            if (std::fabs(m - f) <= std::max(detect.threshold, z * se)) continue;
            ++flagged;
            for (int64_t yy = std::max<int64_t>(0, y - R); yy <= std::min<int64_t>(H - 1, y + R); ++yy)
                for (int64_t xx = std::max<int64_t>(0, x - R); xx <= std::min<int64_t>(W - 1, x + R); ++xx)
                    out->suspect[size_t(yy) * W + size_t(xx)] = 1;
        }
    const IrradianceQuadrature irradiance(rc.light);
    for (size_t i = 0; i < out->V.size(); ++i) {
        if (!out->suspect[i] || !rc.Hit(i)) continue;
        ++suspect;
        if (!filtered[i] || ownV[i] < 0 || out->own[i] < detect.minRays) continue;
        ++routed;
        out->routed[i] = 1;
        out->V[i] = float(ownV[i]);
        const double e0 = irradiance.Irradiance(rc.Position(i), rc.Normal(i)) / M_PI;
        out->R[i] = float(rc.albedo[0][i] * e0 * ownV[i]);
        out->G[i] = float(rc.albedo[1][i] * e0 * ownV[i]);
        out->B[i] = float(rc.albedo[2][i] * e0 * ownV[i]);
    }
    if (stats) {
        stats->probes = probes;
        stats->flagged = flagged;
        stats->suspect = suspect;
        stats->routed = routed;
    }
}
}  // namespace

ReconstructOutput Reconstruct(const RayDatabase &db, const Receivers &rc, const FilterParams &params,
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
    std::vector<double> ownV(n, -1.0);
    std::vector<uint8_t> filtered(n, 0);
    PixelContext context(db, rc, params);
    BuildGather(&context);
    const PixelContext &ctx = context;
    std::atomic<uint64_t> counts[5] = {};  // pixels, filtered, near field, fallbacks, unlit
    std::atomic<uint64_t> visitedAll{0}, insideAll{0};
    const uint32_t T = std::max<uint32_t>(1, params.tileSize);
    const uint32_t tilesX = (W + T - 1) / T, tilesY = (H + T - 1) / T;
    std::atomic<uint64_t> readAll{0}, tableFiltersAll{0};
    Progress progress("reconstruct", tilesY);
    tbb::parallel_for(tbb::blocked_range<uint32_t>(0, tilesY), [&](const tbb::blocked_range<uint32_t> &tileRows) {
        uint64_t local[5] = {0};
        GatherStats gs;
        std::vector<PixelPlan> plans;
        std::vector<uint32_t> px, py;
        TileGather tile{ctx, plans, px, py};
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
                tile.Run();
                const std::vector<TileGather::PlanResult> filteredV = tile.ByPlan();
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
                    if (r.kind == PixelKind::Unlit) continue;
                    const double e0 = ctx.irradiance.Irradiance(rc.Position(i), rc.Normal(i)) / M_PI;
                    out.R[i] = float(rc.albedo[0][i] * e0 * r.V);
                    out.G[i] = float(rc.albedo[1][i] * e0 * r.V);
                    out.B[i] = float(rc.albedo[2][i] * e0 * r.V);
                }
            }
            progress.Add(1);
        }
        for (int k = 0; k < 5; ++k) counts[k] += local[k];
        visitedAll += gs.visited;
        insideAll += gs.inside;
        readAll += tile.read;
        tableFiltersAll += tile.tableFilters;
    });
    if (detect.radius > 0) DetectFailures(rc, detect, ownV, filtered, &out, stats);
    if (stats) {
        stats->pixels = counts[0];
        stats->filtered = counts[1];
        stats->nearField = counts[2];
        stats->fallbacks = counts[3];
        stats->unlit = counts[4];
        stats->visited = visitedAll;
        stats->inside = insideAll;
        stats->read = readAll;
        stats->tableFilters = tableFiltersAll;
        stats->tables = ctx.planes.size();
        stats->grid = ctx.gather().grid;
        stats->raysPerPixel = ctx.raysPerPixel;
        stats->maxCandidates = ctx.params.maxCandidates;
        stats->bandlimit = ctx.params.bandlimit;
        stats->maxRadius = ctx.params.maxRadiusPixels;
        stats->minSamples = ctx.params.minSamples;
        stats->gridHints = ctx.gatherHints;
        stats->seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
    }
    return out;
}

}  // namespace slf
