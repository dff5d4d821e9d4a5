#include "reconstruct.h"

#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <memory>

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

ReconstructOutput Reconstruct(const RayDatabase &db, const Receivers &rc, const FilterParams &params,
                              ReconstructStats *stats) {
    auto start = std::chrono::steady_clock::now();
    const RayDbHeader &h = db.Header();
    const Light &L = h.light;
    const uint32_t W = rc.width, H = rc.height;
    const size_t n = size_t(W) * H;
    ReconstructOutput out;
    for (auto *c : {&out.V, &out.R, &out.G, &out.B, &out.A, &out.samples, &out.visited, &out.primalScale, &out.d2min,
                    &out.d2max, &out.blend, &out.own})
        c->assign(n, 0.0f);
    const bool anyOccluder = h.d2max >= 0;
    const GatherContext gather(db);
    const IrradianceQuadrature irradiance(L);
    std::unique_ptr<DepthBoundsMap> boundsMap;
    if (params.localBounds && anyOccluder) boundsMap = std::make_unique<DepthBoundsMap>(db);
    std::atomic<uint64_t> filtered{0}, nearField{0}, fallbacks{0}, unlit{0}, visitedAll{0}, insideAll{0}, pixels{0};
    Progress progress("reconstruct", H);
    tbb::parallel_for(tbb::blocked_range<uint32_t>(0, H), [&](const tbb::blocked_range<uint32_t> &rows) {
        uint64_t nFiltered = 0, nNear = 0, nFallback = 0, nUnlit = 0, nPixels = 0;
        GatherStats gs;
        for (uint32_t y = rows.begin(); y < rows.end(); ++y) {
            for (uint32_t x = 0; x < W; ++x) {
                const size_t i = size_t(y) * W + x;
                if (!rc.Hit(i)) continue;
                ++nPixels;
                out.A[i] = 1;
                const Vec3 p = rc.Position(i);
                const double d1 = L.Depth(p);
                const double x0[2] = {L.Lateral(p, 0), L.Lateral(p, 1)};
                const double fp[2] = {rc.footprint[0][i], rc.footprint[1][i]};
                double d2lo = h.d2min, d2hi = h.d2max;
                const double ownTol = OwnSurfaceTolerance(L, rc.Normal(i));
                bool occluderInRange = anyOccluder;
                if (boundsMap && d1 > 0) {
                    // Frustum from the light to the pixel and its neighbours
                    // (a dilation that keeps bounds from jumping between pixels).
                    const double margin[2] = {2 * fp[0], 2 * fp[1]};
                    occluderInRange = boundsMap->Query(x0, d1, ownTol, margin, &d2lo, &d2hi);
                }
                out.d2min[i] = occluderInRange ? float(d2lo) : -1.0f;
                out.d2max[i] = occluderInRange ? float(d2hi) : -1.0f;
                double V;
                if (!(d1 > 0)) {
                    V = 0;  // on or behind the light plane: no light arrives
                    ++nUnlit;
                } else if (!occluderInRange) {
                    V = 1;  // no sampled occluder between the light and this receiver: exactly lit
                    out.blend[i] = 1;
                } else {
                    FilterShape shape = ComputeFilterShape(d1, fp, d2lo, d2hi, L, params);
                    if (boundsMap && shape.useFilter && params.frustumFromSupport) {
                        // The filter gathers rays that reach anywhere in its
                        // support: widen the frustum to it and recompute (the
                        // range can only grow, so the filter only narrows).
                        const double margin[2] = {std::max(2 * fp[0], shape.halfWidth[0]),
                                                  std::max(2 * fp[1], shape.halfWidth[1])};
                        boundsMap->Query(x0, d1, ownTol, margin, &d2lo, &d2hi);
                        out.d2min[i] = float(d2lo);
                        out.d2max[i] = float(d2hi);
                        shape = ComputeFilterShape(d1, fp, d2lo, d2hi, L, params);
                    }
                    out.primalScale[i] = float(std::min(shape.primalScale[0], shape.primalScale[1]));
                    double Vf = 0, t = 0;
                    bool haveFilter = false;
                    if (shape.useFilter) {
                        GatherStats one;
                        haveFilter = GatherFiltered(gather, x0, d1, ownTol, d2hi, shape, params, &Vf, &one);
                        out.samples[i] = float(one.inside);
                        out.visited[i] = float(one.visited);
                        gs.visited += one.visited;
                        gs.inside += one.inside;
                        t = haveFilter ? shape.blendT : 0;
                    }
                    double Vmc = 0;
                    if (t < 1) {
                        double weighted = 0, total = 0;
                        uint32_t count = 0;
                        OwnEstimate(db, L, uint32_t(i), &weighted, &total, &count);
                        out.own[i] = float(count);
                        if (count == 0) {
                            // No rays of its own (fractional spp): the 3x3
                            // neighbourhood's rays, a pixel-sized MC estimate.
                            for (int dy = -1; dy <= 1; ++dy)
                                for (int dx = -1; dx <= 1; ++dx) {
                                    int64_t xx = int64_t(x) + dx, yy = int64_t(y) + dy;
                                    if (xx < 0 || yy < 0 || xx >= W || yy >= H) continue;
                                    OwnEstimate(db, L, uint32_t(yy * W + xx), &weighted, &total, &count);
                                }
                            ++nFallback;
                        }
                        if (total > 0) {
                            Vmc = weighted / total;
                        } else if (haveFilter) {
                            t = 1;
                        } else {
                            Vmc = 1;  // no information at all: counted as a fallback
                            ++nFallback;
                        }
                    }
                    if (t >= 1) ++nFiltered;
                    else ++nNear;
                    V = t * Vf + (1 - t) * Vmc;
                    out.blend[i] = float(t);
                }
                V = std::clamp(V, 0.0, 1.0);
                out.V[i] = float(V);
                const double e0 = d1 > 0 ? irradiance.Irradiance(p, rc.Normal(i)) / M_PI : 0;
                out.R[i] = float(rc.albedo[0][i] * e0 * V);
                out.G[i] = float(rc.albedo[1][i] * e0 * V);
                out.B[i] = float(rc.albedo[2][i] * e0 * V);
            }
            progress.Add(1);
        }
        filtered += nFiltered;
        nearField += nNear;
        fallbacks += nFallback;
        unlit += nUnlit;
        pixels += nPixels;
        visitedAll += gs.visited;
        insideAll += gs.inside;
    });
    if (stats) {
        stats->pixels = pixels;
        stats->filtered = filtered;
        stats->nearField = nearField;
        stats->fallbacks = fallbacks;
        stats->unlit = unlit;
        stats->visited = visitedAll;
        stats->inside = insideAll;
        stats->seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
    }
    return out;
}

}  // namespace slf
