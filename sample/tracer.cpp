#include "tracer.h"

#include <embree3/rtcore.h>
#include <pmmintrin.h>
#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>
#include <xmmintrin.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <iterator>
#include <limits>

#include "depthbounds.h"
#include "progress.h"
#include "sequence.h"

namespace slf {

namespace {

void EmbreeError(void *, RTCError code, const char *message) {
    fprintf(stderr, "sample: Embree error %d: %s\n", int(code), message ? message : "");
}

// Embree wants flush-to-zero and denormals-are-zero in every thread that
// traces; setting them per task is cheap and covers TBB's worker threads.
void SetFloatModes() {
    _MM_SET_FLUSH_ZERO_MODE(_MM_FLUSH_ZERO_ON);
    _MM_SET_DENORMALS_ZERO_MODE(_MM_DENORMALS_ZERO_ON);
}

// Embree works in float. Geometry and rays are expressed relative to the
// scene's centre, so precision follows the scene's size, not its distance
// from the world origin.
RTCRay MakeRay(Vec3 org, Vec3 dir, double tnear, double tfar) {
    RTCRay r;
    r.org_x = float(org.x);
    r.org_y = float(org.y);
    r.org_z = float(org.z);
    r.dir_x = float(dir.x);
    r.dir_y = float(dir.y);
    r.dir_z = float(dir.z);
    r.tnear = float(tnear);
    r.tfar = float(tfar);
    r.time = 0;
    r.mask = 0xffffffffu;
    r.id = 0;
    r.flags = 0;
    return r;
}

}  // namespace

Tracer::Tracer(const Scene &scene, BvhQuality quality) {
    device_ = rtcNewDevice(nullptr);
    if (!device_) Fail("cannot create an Embree device (error %d)", int(rtcGetDeviceError(nullptr)));
    rtcSetDeviceErrorFunction(device_, EmbreeError, nullptr);
    scene_ = rtcNewScene(device_);
    rtcSetSceneBuildQuality(scene_, quality == BvhQuality::High ? RTC_BUILD_QUALITY_HIGH : RTC_BUILD_QUALITY_MEDIUM);
    Vec3 lo, hi;
    scene.Bounds(&lo, &hi);
    // Offsets must scale with the scene and with its distance from the origin
    // (float positions lose absolute precision far away).
    origin_ = (lo + hi) * 0.5;
    sceneScale_ = std::max(Length(hi - lo), 1e-30);
    for (const TriangleMesh &m : scene.meshes) {
        RTCGeometry geom = rtcNewGeometry(device_, RTC_GEOMETRY_TYPE_TRIANGLE);
        float *v = static_cast<float *>(rtcSetNewGeometryBuffer(geom, RTC_BUFFER_TYPE_VERTEX, 0, RTC_FORMAT_FLOAT3,
                                                                3 * sizeof(float), m.vertices.size()));
        unsigned *idx = static_cast<unsigned *>(rtcSetNewGeometryBuffer(
            geom, RTC_BUFFER_TYPE_INDEX, 0, RTC_FORMAT_UINT3, 3 * sizeof(unsigned), m.triangles.size()));
        if (!v || !idx) Fail("Embree could not allocate buffers for %s", m.name.c_str());
        for (size_t i = 0; i < m.vertices.size(); ++i)
            for (int k = 0; k < 3; ++k) v[3 * i + k] = float(m.vertices[i][k] - origin_[k]);
        for (size_t i = 0; i < m.triangles.size(); ++i)
            for (int k = 0; k < 3; ++k) idx[3 * i + k] = m.triangles[i][k];
        rtcCommitGeometry(geom);
        unsigned id = rtcAttachGeometry(scene_, geom);
        rtcReleaseGeometry(geom);
        if (albedo_.size() <= id) albedo_.resize(id + 1);
        albedo_[id] = m.albedo;
    }
    rtcCommitScene(scene_);
    RTCError err = rtcGetDeviceError(device_);
    if (err != RTC_ERROR_NONE) Fail("Embree failed to build the scene (error %d)", int(err));
}

Tracer::BvhQuality BvhQualityFor(double rays, size_t triangles) {
    return rays > 64.0 * double(triangles) ? Tracer::BvhQuality::High : Tracer::BvhQuality::Medium;
}

Tracer::~Tracer() {
    if (scene_) rtcReleaseScene(scene_);
    if (device_) rtcReleaseDevice(device_);
}

Vec3 Tracer::Offset(Vec3 p, Vec3 n) const {
    const Vec3 local = p - origin_;
    double eps = 1e-5 * sceneScale_ + 1e-6 * std::max({std::fabs(local.x), std::fabs(local.y), std::fabs(local.z)});
    return p + n * eps;
}

double Tracer::ClosestHit(Vec3 org, Vec3 dir, double tfar) const {
    RTCRayHit rh;
    rh.ray = MakeRay(org - origin_, dir, 0, tfar);
    rh.hit.geomID = RTC_INVALID_GEOMETRY_ID;
    rh.hit.primID = RTC_INVALID_GEOMETRY_ID;
    rh.hit.instID[0] = RTC_INVALID_GEOMETRY_ID;
    RTCIntersectContext ctx;
    rtcInitIntersectContext(&ctx);
    rtcIntersect1(scene_, &ctx, &rh);
    return rh.hit.geomID == RTC_INVALID_GEOMETRY_ID ? -1.0 : double(rh.ray.tfar);
}

bool Tracer::Occluded(Vec3 org, Vec3 dir, double tfar) const {
    RTCRay r = MakeRay(org - origin_, dir, 0, tfar);
    RTCIntersectContext ctx;
    rtcInitIntersectContext(&ctx);
    rtcOccluded1(scene_, &ctx, &r);
    return r.tfar == -std::numeric_limits<float>::infinity();
}

TracedReceivers Tracer::TraceReceivers(const Camera &cam, const Light &light) const {
    TracedReceivers traced;
    Receivers &rc = traced.gbuffer;
    rc.Resize(cam.width, cam.height);
    rc.light = light;
    traced.position.assign(size_t(cam.width) * cam.height, Vec3());
    const Vec3 fwd = Normalize(cam.lookAt - cam.position);
    const Vec3 right = Normalize(Cross(fwd, cam.up));
    const Vec3 up = Cross(right, fwd);
    const double tanHalf = std::tan(cam.fovYDegrees * M_PI / 360);
    const double aspect = double(cam.width) / cam.height;
    auto dirAt = [&](double px, double py) {
        double sx = (2 * px / cam.width - 1) * tanHalf * aspect;
        double sy = (1 - 2 * py / cam.height) * tanHalf;
        return fwd + right * sx + up * sy;
    };
    tbb::parallel_for(tbb::blocked_range<uint32_t>(0, cam.height), [&](const tbb::blocked_range<uint32_t> &rows) {
        SetFloatModes();
        for (uint32_t y = rows.begin(); y < rows.end(); ++y)
            for (uint32_t x = 0; x < cam.width; ++x) {
                const size_t i = size_t(y) * cam.width + x;
                Vec3 d = dirAt(x + 0.5, y + 0.5);
                RTCRayHit rh;
                rh.ray = MakeRay(cam.position - origin_, d, 0, std::numeric_limits<float>::infinity());
                rh.hit.geomID = RTC_INVALID_GEOMETRY_ID;
                rh.hit.instID[0] = RTC_INVALID_GEOMETRY_ID;
                RTCIntersectContext ctx;
                rtcInitIntersectContext(&ctx);
                rtcIntersect1(scene_, &ctx, &rh);
                if (rh.hit.geomID == RTC_INVALID_GEOMETRY_ID) continue;
                Vec3 ng{rh.hit.Ng_x, rh.hit.Ng_y, rh.hit.Ng_z};
                if (!(Length(ng) > 0)) continue;
                ng = Normalize(ng);
                if (Dot(ng, d) > 0) ng = -ng;  // face the camera
                const Vec3 p = cam.position + d * double(rh.ray.tfar);
                // Footprint: neighbouring pixel rays meet the tangent plane at
                // p; project the pixel's parallelogram onto each light axis.
                auto onTangent = [&](Vec3 dn) {
                    double denom = Dot(dn, ng);
                    double t = std::fabs(denom) > 1e-12 ? Dot(p - cam.position, ng) / denom : -1;
                    Vec3 q = t > 0 ? cam.position + dn * t : p + Normalize(dn) * sceneScale_;
                    Vec3 dp = q - p;
                    double len = Length(dp);
                    return len > sceneScale_ ? dp * (sceneScale_ / len) : dp;  // edge-on: clamp
                };
                Vec3 dpdx = onTangent(dirAt(x + 1.5, y + 0.5)), dpdy = onTangent(dirAt(x + 0.5, y + 1.5));
                const double floorF = 1e-6 * (Length(dpdx) + Length(dpdy)) + 1e-12 * sceneScale_;
                rc.mask[i] = 1;
                traced.position[i] = p;
                for (int k = 0; k < 3; ++k) {
                    rc.P[k][i] = float(p[k]);
                    rc.N[k][i] = float(ng[k]);
                    rc.albedo[k][i] = float(albedo_[rh.hit.geomID][k]);
                }
                for (int k = 0; k < 2; ++k) {
                    Vec3 e = k == 0 ? light.e1 : light.e2;
                    rc.footprint[k][i] = float(std::max(std::fabs(Dot(dpdx, e)) + std::fabs(Dot(dpdy, e)), floorF));
                }
            }
    });
    return traced;
}

namespace {
struct ReceiverPoint {
    bool valid;
    Vec3 origin;  // offset off the surface
    double x1, x2, d1;
};

ReceiverPoint ReceiverAt(const Tracer &tracer, const TracedReceivers &traced, size_t i) {
    ReceiverPoint r{false, {}, 0, 0, 0};
    const Receivers &rc = traced.gbuffer;
    if (!rc.Hit(i)) return r;
    const Light &L = rc.light;
    const Vec3 p = traced.position[i];
    r.origin = tracer.Offset(p, rc.Normal(i));
    r.d1 = L.Depth(p);
    r.x1 = L.Lateral(p, 0);
    r.x2 = L.Lateral(p, 1);
    // Receivers on or behind the light plane get no light and no rays.
    r.valid = r.d1 > 1e-7 * tracer.SceneScale() && float(r.d1) > 0;
    return r;
}

// One shadow ray from the light point toward the receiver; d2 is the depth
// of the hit nearest the light.
SampleRecord TraceOne(const Tracer &tracer, const Light &L, const ReceiverPoint &r, uint32_t pixel, double u,
                      double v) {
    double y1, y2;
    WarpToLight(L, u, v, &y1, &y2);
    Vec3 q = L.PointAt(y1, y2);
    double t = tracer.ClosestHit(q, r.origin - q, 1.0);
    SampleRecord rec;
    rec.pixel = pixel;
    rec.x1 = float(r.x1);
    rec.x2 = float(r.x2);
    rec.d1 = float(r.d1);
    rec.y1 = float(y1);
    rec.y2 = float(y2);
    // Depth is linear along the segment: the light point has depth 0.
    rec.d2 = t < 0 ? kUnoccluded : std::min(float(t * r.d1), rec.d1);
    return rec;
}

// Points [from, to) of a pixel's own sequence (seed), as TraceOne. (In
// Embree packets of 8, coherent, they took 6.6 s instead of 2.2 on foliage
// at 1024x1024, 1 spp: single rays.)
void TraceOwnRays(const Tracer &tracer, const Light &L, const ReceiverPoint &r, uint32_t pixel, uint32_t seed,
                  uint32_t from, uint32_t to, std::vector<SampleRecord> *out) {
    for (uint32_t j = from; j < to; ++j) {
        double u, v;
        SobolPoint2D(j, seed, &u, &v);
        out->push_back(TraceOne(tracer, L, r, pixel, u, v));
    }
}

// The same points counted into a tally: an occlusion ray along the same
// segment, light point to receiver (whether it is blocked is all a pixel's
// own estimate uses), weighed by the profile at the light point rounded as
// a record stores it, so the estimate is the records' (reconstruct's
// OwnEstimate). Sums in double, rounded once when written.
struct OwnSums {
    uint32_t rays = 0, visible = 0;
    double weight = 0, visibleWeight = 0;
};
void TallyOwnRays(const Tracer &tracer, const Light &L, const ReceiverPoint &r, uint32_t seed, uint32_t from,
                  uint32_t to, OwnSums *sums) {
    for (uint32_t j = from; j < to; ++j) {
        double u, v, y1, y2;
        SobolPoint2D(j, seed, &u, &v);
        WarpToLight(L, u, v, &y1, &y2);
        const Vec3 q = L.PointAt(y1, y2);
        const double w = L.Profile(float(y1), float(y2));
        ++sums->rays;
        sums->weight += w;
        if (!tracer.Occluded(q, r.origin - q, 1.0)) {
            ++sums->visible;
            sums->visibleWeight += w;
        }
    }
}
}  // namespace

std::vector<std::vector<SampleRecord>> TraceSparseSamples(const Tracer &tracer, const TracedReceivers &traced,
                                                          const SparseOptions &opt, SampleStats *stats,
                                                          std::vector<OwnTally> *tallies) {
    const Receivers &rc = traced.gbuffer;
    auto start = std::chrono::steady_clock::now();
    const uint32_t W = rc.width, H = rc.height;
    const Light &L = rc.light;
    std::vector<std::vector<SampleRecord>> rows(H);
    // The shared rays' occluder hits by row (for the bounds map) and the
    // pixels with a blocked shared ray (for the lit-without-evidence test),
    // found as the rows are traced.
    std::vector<std::vector<OccluderHit>> rowHits(H);
    std::vector<uint8_t> sharedBlocked(size_t(W) * H, 0);
    // Which pixels have a receiver that gets rays (ReceiverPoint::valid),
    // for the passes below that need no more of it.
    std::vector<uint8_t> hasRays(size_t(W) * H, 0);
    {
        Progress progress("sample: sparse rays", H);
        tbb::parallel_for(tbb::blocked_range<uint32_t>(0, H), [&](const tbb::blocked_range<uint32_t> &range) {
            SetFloatModes();
            for (uint32_t y = range.begin(); y < range.end(); ++y) {
                for (uint32_t x = 0; x < W; ++x) {
                    const size_t i = size_t(y) * W + x;
                    ReceiverPoint r = ReceiverAt(tracer, traced, i);
                    if (!r.valid) continue;
                    hasRays[i] = 1;
                    uint64_t first;
                    uint32_t count;
                    SparseShare(MortonIndex(x, y), opt.spp, &first, &count);
                    for (uint32_t j = 0; j < count; ++j) {
                        double u, v;
                        SobolPoint2D(uint32_t(first + j), opt.seed, &u, &v);
                        rows[y].push_back(TraceOne(tracer, L, r, uint32_t(i), u, v));
                    }
                }
                rowHits[y] = OccluderHits(rows[y]);
                for (const SampleRecord &s : rows[y])
                    if (IsOccluderHit(s.d2, s.d1)) sharedBlocked[s.pixel] = 1;
                progress.Add(1);
            }
        });
    }
    // Near field (METHOD.md section 6): receivers whose depth is below
    // nearFactor times the deepest occluder hit in their own light frustum
    // (the bounds reconstruct will compute from these same rays) are
    // reconstructed by their own Monte Carlo samples, so they get nearSpp
    // rays of their own, after their shared rays.
    auto since = [](std::chrono::steady_clock::time_point *t) {
        const auto now = std::chrono::steady_clock::now();
        const double s = std::chrono::duration<double>(now - *t).count();
        *t = now;
        return s;
    };
    auto phase = start;
    const double sharedSeconds = since(&phase);
    std::vector<OccluderHit> hits;
    {
        size_t n = 0;
        for (const auto &row : rowHits) n += row.size();
        hits.reserve(n);
        for (auto &row : rowHits) hits.insert(hits.end(), row.begin(), row.end()), row = {};
    }
    const DepthBoundsMap bounds(L, hits);
    hits = {};
    const double mapSeconds = since(&phase);
    std::atomic<uint64_t> nearPixels{0}, extra{0}, probePixels{0}, refinedPixels{0}, adaptivePixels{0};
    const bool nearField = bounds.HitCount() > 0 && opt.nearSpp > 0;
    // The frustums' footprints, grazing ones clamped as reconstruct clamps
    // them (the G-buffer keeps the receivers' own).
    std::vector<float> footprint[2];
    if (nearField) ClampGrazingFootprints(rc, footprint);
    // Which receivers are in the near field, by tiles of kTile x kTile
    // pixels: a tile's frustums share most of their runs of the
    // bounds map (the same answers as alone). Foliage at 1024x1024, 1 spp:
    // sample 12.8 -> 7.3 s with one query per tile; the decision itself
    // 2.5-3.0 -> 0.26 s (grids 0.39 -> 0.18 s) since the walk skips the
    // runs too shallow for the tile's near field (NearFieldGroup) and the
    // empty-frustum test runs only beside blocked shared rays (and, since,
    // beside pixels that are no receivers).
    std::vector<uint8_t> inNearField(size_t(W) * H, 0), emptyFrustum(size_t(W) * H, 0);
    // Lit without evidence (SparseOptions::evidenceSpp): an empty frustum
    // proves a pixel lit only where its 3 x 3 neighbourhood in the image
    // agrees, every neighbour a receiver that casts rays (hasRays, shared
    // or not at a fractional spp), no shared ray of them blocked. A
    // neighbour that is no such receiver (the sky beside a silhouette, a
    // receiver behind the light plane) proves nothing: the three pixels the references see
    // in shadow that came out at 1 with empty frustums (complex and
    // trees-large at 512x512, 1 spp) were leaves against the sky.
    const bool evidence = nearField && opt.evidenceSpp > 0;
    auto neighbourUnproven = [&](uint32_t x, uint32_t y) {
        for (uint32_t yy = y > 0 ? y - 1 : 0; yy <= std::min(H - 1, y + 1); ++yy)
            for (uint32_t xx = x > 0 ? x - 1 : 0; xx <= std::min(W - 1, x + 1); ++xx) {
                const size_t j = size_t(yy) * W + xx;
                if (sharedBlocked[j] || !hasRays[j]) return true;
            }
        return false;
    };
    if (nearField) {
        // 32 x 32 pixels: foliage at 1024x1024, 1 spp, the decision 0.26-0.36
        // s by tiles of 8, 0.14-0.22 by 16, 0.13-0.14 by 32; grids 0.07-0.11
        // s at each (the same answers: the same sample file).
        constexpr uint32_t kTile = 32;
        const uint32_t tilesY = (H + kTile - 1) / kTile;
        tbb::parallel_for(tbb::blocked_range<uint32_t>(0, tilesY), [&](const tbb::blocked_range<uint32_t> &range) {
            std::vector<DepthBoundsMap::Receiver> group;
            std::vector<uint32_t> pixels;
            std::vector<uint8_t> near, want, empty;
            for (uint32_t ty = range.begin(); ty < range.end(); ++ty)
                for (uint32_t x0 = 0; x0 < W; x0 += kTile) {
                    group.clear();
                    pixels.clear();
                    for (uint32_t y = ty * kTile; y < std::min(H, ty * kTile + kTile); ++y)
                        for (uint32_t x = x0; x < std::min(W, x0 + kTile); ++x) {
                            const size_t i = size_t(y) * W + x;
                            if (!hasRays[i]) continue;
                            const ReceiverPoint r = ReceiverAt(tracer, traced, i);
                            group.push_back({{r.x1, r.x2}, r.d1, OwnSurfaceTolerance(L, rc.Normal(i)),
                                             {PixelFrustumMargin(footprint[0][i]),
                                              PixelFrustumMargin(footprint[1][i])}});
                            pixels.push_back(uint32_t(i));
                        }
                    // d1 < nearFactor d2max (Query's d2max), from a walk
                    // over only the runs deep enough to matter: on foliage
                    // most of a frustum's hits are far above its receiver.
                    near.resize(group.size());
                    bounds.NearFieldGroup(group.data(), group.size(), opt.nearFactor, near.data());
                    // Whether a frustum is empty matters only to the
                    // evidence test, beside a blocked shared ray or a
                    // pixel without rays.
                    want.assign(group.size(), 0);
                    empty.resize(group.size());
                    for (size_t k = 0; k < group.size(); ++k) {
                        inNearField[pixels[k]] = near[k];
                        want[k] = evidence && !near[k] && neighbourUnproven(pixels[k] % W, pixels[k] / W);
                    }
                    bounds.EmptyFrustums(group.data(), group.size(), want.data(), empty.data());
                    for (size_t k = 0; k < group.size(); ++k) emptyFrustum[pixels[k]] = empty[k];
                }
        });
    }
    const double nearSeconds = since(&phase);
    // A pixel's own rays, whatever asked for them, are the first `target`
    // points of its own sequence, after its shared rays: from point 0, so
    // they are a net of their own (the shared ray, a point of another
    // sequence, is left out of the pixel's own estimate, OwnEstimate in
    // reconstruct/nearfield.cpp).
    struct OwnTarget {
        uint32_t shared = 0, target = 0;
        bool probe = false, refined = false, adaptive = false, near = false, unproven = false;
    };
    const uint32_t S = opt.probeSpacing, half = S / 2;
    auto ownTarget = [&](uint32_t x, uint32_t y, size_t i) {
        OwnTarget o;
        uint64_t first;
        SparseShare(MortonIndex(x, y), opt.spp, &first, &o.shared);
        if (S > 0 && x % S == half && y % S == half) {
            o.target = opt.probeSpp;
            o.probe = true;
        }
        if (!opt.refine.empty() && opt.refine[i]) {
            o.target = std::max(o.target, opt.nearSpp);
            o.refined = true;
        }
        // Counted in all, shared rays included (the axis-aligned filter's
        // estimate uses all of them).
        if (!opt.raysWanted.empty() && opt.raysWanted[i] > o.shared + o.target) {
            o.target = opt.raysWanted[i] - o.shared;
            o.adaptive = true;
        }
        if (inNearField[i]) {
            o.target = std::max(o.target, opt.nearSpp);
            o.near = true;
        }
        o.unproven = evidence && emptyFrustum[i] && neighbourUnproven(x, y);
        if (o.unproven) o.target = std::max(o.target, opt.evidenceSpp);
        return o;
    };
    // Own rays as tallies (always own-only), unless (auto) builddb's
    // default K, the median ray count over the pixels with rays, would make
    // some of them indexed records: where it exceeds the shared rays of a
    // pixel with own rays (more than half of the pixels have own rays, or
    // a fractional --spp leaves some without shared ones). Counted with an
    // unproven pixel's near-field continuation, the most it can get.
    bool tally = opt.ownRays == SparseOptions::OwnRays::Tally;
    if (opt.ownRays == SparseOptions::OwnRays::Auto) {
        std::vector<std::vector<uint32_t>> rowCounts(H);
        std::vector<uint32_t> rowLeastShared(H, UINT32_MAX);
        tbb::parallel_for(tbb::blocked_range<uint32_t>(0, H), [&](const tbb::blocked_range<uint32_t> &range) {
            for (uint32_t y = range.begin(); y < range.end(); ++y)
                for (uint32_t x = 0; x < W; ++x) {
                    const size_t i = size_t(y) * W + x;
                    if (!hasRays[i]) continue;
                    const OwnTarget o = ownTarget(x, y, i);
                    const uint32_t own = o.unproven ? std::max(o.target, opt.nearSpp) : o.target;
                    if (own > 0) rowLeastShared[y] = std::min(rowLeastShared[y], o.shared);
                    if (o.shared + own > 0) rowCounts[y].push_back(o.shared + own);
                }
        });
        std::vector<uint32_t> counts;
        for (const auto &row : rowCounts) counts.insert(counts.end(), row.begin(), row.end());
        const uint32_t leastShared = *std::min_element(rowLeastShared.begin(), rowLeastShared.end());
        tally = true;
        if (!counts.empty() && leastShared != UINT32_MAX) {
            std::nth_element(counts.begin(), counts.begin() + counts.size() / 2, counts.end());
            tally = counts[counts.size() / 2] <= leastShared;  // builddb/build.cpp's K
        }
    }
    std::vector<std::vector<OwnTally>> rowTallies(tally ? H : 0);
    std::atomic<uint64_t> talliedRays{0};
    std::atomic<uint64_t> evidencePixels{0}, evidenceBlocked{0};
    if (nearField || opt.probeSpacing > 0 || !opt.refine.empty() || !opt.raysWanted.empty()) {
        Progress progress("sample: near-field rays", H);
        tbb::parallel_for(tbb::blocked_range<uint32_t>(0, H), [&](const tbb::blocked_range<uint32_t> &range) {
            SetFloatModes();
            // Counted per block of rows and added once: an atomic per ray,
            // shared by the threads, cost more than the ray (complex
            // 512x512, 4 spp: 5.9 million own rays).
            uint64_t rangeExtra = 0, rangeTallied = 0;
            std::vector<SampleRecord> own, merged;
            for (uint32_t y = range.begin(); y < range.end(); ++y) {
                for (uint32_t x = 0; x < W; ++x) {
                    const size_t i = size_t(y) * W + x;
                    if (!hasRays[i]) continue;
                    const OwnTarget o = ownTarget(x, y, i);
                    if (o.probe) ++probePixels;
                    if (o.refined) ++refinedPixels;
                    if (o.adaptive) ++adaptivePixels;
                    if (o.near) ++nearPixels;
                    if (o.unproven) ++evidencePixels;
                    uint32_t target = o.target;
                    const bool unproven = o.unproven;
                    if (target == 0) continue;
                    const ReceiverPoint r = ReceiverAt(tracer, traced, i);
                    const uint32_t seed = Hash32(uint32_t(i) ^ Hash32(opt.seed + 0x51ed27u));
                    const size_t first = own.size();
                    OwnSums sums;
                    if (tally) TallyOwnRays(tracer, L, r, seed, 0, target, &sums);
                    else TraceOwnRays(tracer, L, r, uint32_t(i), seed, 0, target, &own);
                    if (unproven && target < opt.nearSpp) {
                        bool blocked = sums.visible < sums.rays;
                        for (size_t k = first; k < own.size(); ++k) blocked |= IsOccluderHit(own[k].d2, own[k].d1);
                        // An occluder the shared rays missed: the near
                        // field's rays, the same sequence continued.
                        if (blocked) {
                            if (tally) TallyOwnRays(tracer, L, r, seed, target, opt.nearSpp, &sums);
                            else TraceOwnRays(tracer, L, r, uint32_t(i), seed, target, opt.nearSpp, &own);
                            target = opt.nearSpp;
                            ++evidenceBlocked;
                        }
                    }
                    if (tally) {
                        rowTallies[y].push_back({uint32_t(i), sums.rays, sums.visible, float(sums.weight),
                                                 // never above weight after rounding
                                                 std::min(float(sums.visibleWeight), float(sums.weight))});
                        rangeTallied += sums.rays;
                    }
                    rangeExtra += target;
                }
                // Each pixel's shared rays, then its own: both lists are in
                // pixel order already (a merge, where a stable sort of the
                // row with a vector grown ray by ray cost more than the
                // rays' tracing on grids).
                if (!own.empty()) {
                    merged.clear();
                    merged.reserve(rows[y].size() + own.size());
                    std::merge(rows[y].begin(), rows[y].end(), own.begin(), own.end(), std::back_inserter(merged),
                               [](const SampleRecord &a, const SampleRecord &b) { return a.pixel < b.pixel; });
                    rows[y].swap(merged);
                    own.clear();
                }
                progress.Add(1);
            }
            extra += rangeExtra;
            talliedRays += rangeTallied;
        });
    }
    const double ownSeconds = since(&phase);
    uint64_t recorded = 0;
    for (const auto &row : rows) recorded += row.size();
    tallies->clear();
    for (const auto &row : rowTallies) tallies->insert(tallies->end(), row.begin(), row.end());
    if (stats) {
        stats->shadowRays = recorded + talliedRays;
        stats->tallied = tally;
        stats->nearFieldPixels = nearPixels;
        stats->extraRays = extra;
        stats->probePixels = probePixels;
        stats->refinedPixels = refinedPixels;
        stats->adaptivePixels = adaptivePixels;
        stats->evidencePixels = evidencePixels;
        stats->evidenceBlocked = evidenceBlocked;
        stats->seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
        stats->sharedSeconds = sharedSeconds;
        stats->mapSeconds = mapSeconds;
        stats->nearSeconds = nearSeconds;
        stats->ownSeconds = ownSeconds;
    }
    return rows;
}

std::vector<float> TraceMonteCarlo(const Tracer &tracer, const TracedReceivers &traced, uint32_t n, uint32_t seed,
                                   SampleStats *stats) {
    const Receivers &rc = traced.gbuffer;
    auto start = std::chrono::steady_clock::now();
    const uint32_t W = rc.width, H = rc.height;
    const Light &L = rc.light;
    std::vector<float> V(size_t(W) * H, 0.0f);
    std::atomic<uint64_t> rays{0};
    Progress progress("sample: monte carlo", H);
    tbb::parallel_for(tbb::blocked_range<uint32_t>(0, H), [&](const tbb::blocked_range<uint32_t> &range) {
        SetFloatModes();
        uint64_t local = 0;
        for (uint32_t y = range.begin(); y < range.end(); ++y) {
            for (uint32_t x = 0; x < W; ++x) {
                const size_t i = size_t(y) * W + x;
                ReceiverPoint r = ReceiverAt(tracer, traced, i);
                if (!r.valid) continue;
                const uint32_t pixelSeed = Hash32(uint32_t(i) ^ Hash32(seed + 0x3c6ef372u));
                double weighted = 0, total = 0;
                for (uint32_t j = 0; j < n; ++j) {
                    double u, v, y1, y2;
                    SobolPoint2D(j, pixelSeed, &u, &v);
                    WarpToLight(L, u, v, &y1, &y2);
                    const double w = L.Profile(y1, y2);
                    if (w <= 0) continue;
                    Vec3 q = L.PointAt(y1, y2);
                    bool blocked = tracer.Occluded(r.origin, q - r.origin, 1.0);
                    ++local;
                    total += w;
                    if (!blocked) weighted += w;
                }
                V[i] = total > 0 ? float(weighted / total) : 0.0f;
            }
            progress.Add(1);
        }
        rays += local;
    });
    if (stats) {
        stats->shadowRays = rays;
        stats->seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
    }
    return V;
}

}  // namespace slf
