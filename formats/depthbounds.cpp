#include "depthbounds.h"

#include <algorithm>
#include <cmath>

namespace slf {

std::vector<OccluderHit> OccluderHits(const std::vector<SampleRecord> &records) {
    std::vector<OccluderHit> hits;
    for (const SampleRecord &r : records) {
        if (r.d2 < 0) continue;
        // The ray leaves the light at y and reaches the receiver at x, d1.
        const double t = double(r.d2) / r.d1;
        hits.push_back({float(r.y1 + (r.x1 - r.y1) * t), float(r.y2 + (r.x2 - r.y2) * t), r.d2});
    }
    return hits;
}

std::vector<OccluderHit> OccluderHits(const RayDatabase &db) {
    std::vector<OccluderHit> hits;
    const RayDbHeader &h = db.Header();
    for (uint64_t i = 0; i < h.indexedCount; ++i) {
        const RayRecord &r = db.Records()[i];
        if (r.d2 < 0) continue;
        hits.push_back({float(RayCrossing(r.v1, r.y1, r.d2)), float(RayCrossing(r.v2, r.y2, r.d2)), r.d2});
    }
    return hits;
}

namespace {

// The frustum of one query, and the tests of a hit and of a box against it.
struct Frustum {
    double x0[2], d1, a[2], m[2];
    float below;  // hits at or behind this depth are the receiver's own surface or behind it
    Frustum(const Light &L, const double x0_[2], double d1_, double ownTolerance, const double margin[2]) {
        for (int k = 0; k < 2; ++k) x0[k] = x0_[k], a[k] = L.halfExtent[k], m[k] = margin[k];
        d1 = d1_;
        below = float(d1_ * (1 - ownTolerance));
    }
    bool Contains(float p0, float p1, float d) const {
        if (!(d < below)) return false;
        const double t = double(d) / d1;
        return std::fabs(p0 - x0[0] * t) <= a[0] * (1 - t) + m[0] * t &&
               std::fabs(p1 - x0[1] * t) <= a[1] * (1 - t) + m[1] * t;
    }
    double Slack(int k, const double l[2], const double h[2]) const {
        return 1e-9 * (std::fabs(x0[k]) + a[k] + m[k] + std::fabs(l[k]) + std::fabs(h[k]));
    }
    // False only if no point of the box [l, h] x [za, zb] lies in the
    // frustum. The section edges are linear in t = z / d1, so per axis the
    // depths where the section meets [l_k, h_k] form an interval; the box
    // meets the frustum if these and [za, zb] share a depth (with a slack
    // against rounding: a box this lets through is still tested hit by hit).
    bool BoxMeets(const double l[2], const double h[2], double za, double zb) const {
        double tlo = za / d1, thi = zb / d1;
        for (int k = 0; k < 2; ++k) {
            const double eps = Slack(k, l, h);
            // lower edge -a + t A <= h, upper edge a + t B >= l
            const double A = x0[k] + a[k] - m[k], B = x0[k] - a[k] + m[k];
            const double r1 = h[k] + a[k] + eps, r2 = l[k] - a[k] - eps;
            if (A > 0) thi = std::min(thi, r1 / A);
            else if (A < 0) tlo = std::max(tlo, r1 / A);
            else if (r1 < 0) return false;
            if (B > 0) tlo = std::max(tlo, r2 / B);
            else if (B < 0) thi = std::min(thi, r2 / B);
            else if (r2 > 0) return false;
        }
        return tlo <= thi * (1 + 1e-12) + 1e-12;
    }
    // True only if every point of the box lies in the frustum, with a slack
    // the other way (linear edges: the two end sections decide).
    bool BoxInside(const double l[2], const double h[2], double za, double zb) const {
        if (!(zb < below)) return false;
        for (double z : {za, zb}) {
            const double t = z / d1;
            for (int k = 0; k < 2; ++k) {
                const double eps = Slack(k, l, h), c = x0[k] * t, r = a[k] * (1 - t) + m[k] * t;
                if (!(l[k] >= c - r + eps && h[k] <= c + r - eps)) return false;
            }
        }
        return true;
    }
};

}  // namespace

bool HitInFrustum(const Light &light, const OccluderHit &hit, const double x0[2], double d1, double ownTolerance,
                  const double margin[2]) {
    return d1 > 0 && Frustum(light, x0, d1, ownTolerance, margin).Contains(hit.p0, hit.p1, hit.depth);
}

DepthBoundsMap::DepthBoundsMap(const Light &light, const std::vector<OccluderHit> &hits) : light_(light) {
    if (hits.empty()) {
        start_.assign(2, 0);
        return;
    }
    double hi[2] = {-INFINITY, -INFINITY};
    lo_[0] = lo_[1] = INFINITY;
    globalMin_ = INFINITY;
    globalMax_ = -INFINITY;
    for (const OccluderHit &p : hits) {
        lo_[0] = std::min(lo_[0], double(p.p0));
        lo_[1] = std::min(lo_[1], double(p.p1));
        hi[0] = std::max(hi[0], double(p.p0));
        hi[1] = std::max(hi[1], double(p.p1));
        globalMin_ = std::min(globalMin_, double(p.depth));
        globalMax_ = std::max(globalMax_, double(p.depth));
    }
    // About 16 hits per cell (faster than 4 or 8, docs/DEPTHBOUNDS.md), at
    // most 1024 cells per side.
    const double cells = std::max(1.0, hits.size() / 16.0);
    const double span0 = std::max(hi[0] - lo_[0], 1e-9), span1 = std::max(hi[1] - lo_[1], 1e-9);
    const double side = std::sqrt(span0 * span1 / cells);
    for (int k = 0; k < 2; ++k) {
        const double span = k == 0 ? span0 : span1;
        n_[k] = uint32_t(std::clamp(std::ceil(span / side), 1.0, 1024.0));
        cell_[k] = span / n_[k] * (1 + 1e-9);
    }
    auto cellOf = [&](const OccluderHit &p) {
        uint32_t c0 = std::min(n_[0] - 1, uint32_t(std::max(0.0, (p.p0 - lo_[0]) / cell_[0])));
        uint32_t c1 = std::min(n_[1] - 1, uint32_t(std::max(0.0, (p.p1 - lo_[1]) / cell_[1])));
        return c1 * n_[0] + c0;
    };
    start_.assign(size_t(n_[0]) * n_[1] + 1, 0);
    for (const OccluderHit &p : hits) ++start_[cellOf(p) + 1];
    for (size_t c = 1; c < start_.size(); ++c) start_[c] += start_[c - 1];
    std::vector<uint32_t> fill(start_.begin(), start_.end() - 1);
    hits_.resize(hits.size());
    for (const OccluderHit &p : hits) hits_[fill[cellOf(p)]++] = p;
    for (size_t c = 0; c + 1 < start_.size(); ++c)
        std::sort(hits_.begin() + start_[c], hits_.begin() + start_[c + 1],
                  [](const OccluderHit &x, const OccluderHit &y) { return x.depth < y.depth; });
}

double OwnSurfaceTolerance(const Light &light, Vec3 receiverNormal) {
    return std::fabs(Dot(receiverNormal, light.n)) > 0.9 ? 1e-4 : 1e-6;
}

bool DepthBoundsMap::Query(const double x0[2], double d1, double ownTolerance, const double margin[2],
                           double *d2min, double *d2max) const {
    if (hits_.empty() || !(d1 > 0)) return false;
    const Frustum f(light_, x0, d1, ownTolerance, margin);
    const double zLo = globalMin_, zHi = std::min(globalMax_, double(f.below));
    if (!(zHi >= zLo)) return false;
    // The cells under the frustum's part in the hits' depth range: the box
    // of its end sections (light centre at lateral 0).
    uint32_t cLo[2], cHi[2];
    for (int k = 0; k < 2; ++k) {
        double l = INFINITY, u = -INFINITY;
        for (double z : {zLo, zHi}) {
            const double t = z / d1, c = x0[k] * t, r = f.a[k] * (1 - t) + f.m[k] * t;
            l = std::min(l, c - r);
            u = std::max(u, c + r);
        }
        l = (l - lo_[k]) / cell_[k], u = (u - lo_[k]) / cell_[k];
        if (u < 0 || l >= n_[k]) return false;
        cLo[k] = uint32_t(std::max(l, 0.0));
        cHi[k] = uint32_t(std::min(u, double(n_[k] - 1)));
    }
    double mn = INFINITY, mx = -INFINITY;
    for (uint32_t c1 = cLo[1]; c1 <= cHi[1]; ++c1)
        for (uint32_t c0 = cLo[0]; c0 <= cHi[0]; ++c0) {
            const uint32_t c = c1 * n_[0] + c0;
            const OccluderHit *first = hits_.data() + start_[c], *last = hits_.data() + start_[c + 1];
            if (first == last || !(first->depth < f.below)) continue;
            // A cell whose depths lie within the bounds found so far cannot
            // change them: skip it before any test.
            if (first->depth >= mn && (last - 1)->depth <= mx) continue;
            const OccluderHit *end =
                (last - 1)->depth < f.below
                    ? last
                    : std::lower_bound(first, last, f.below, [](const OccluderHit &h, float z) { return h.depth < z; });
            const double a = first->depth, b = (end - 1)->depth;  // the cell's hits in front of the receiver
            if (a >= mn && b <= mx) continue;
            const double cl[2] = {lo_[0] + c0 * cell_[0], lo_[1] + c1 * cell_[1]};
            const double ch[2] = {cl[0] + cell_[0], cl[1] + cell_[1]};
            if (!f.BoxMeets(cl, ch, a, b)) continue;
            if (f.BoxInside(cl, ch, a, b)) {  // every hit counts: the cell's range whole
                mn = std::min(mn, a);
                mx = std::max(mx, b);
                continue;
            }
            // Hit by hit: from the front for a new minimum, from the back for
            // a new maximum, each scan ending at its first hit inside or at
            // the bound found so far.
            const OccluderHit *h = first;
            for (; h != end && h->depth < mn; ++h)
                if (f.Contains(h->p0, h->p1, h->depth)) {
                    mn = h->depth;
                    mx = std::max(mx, mn);
                    break;
                }
            if (h == end) continue;  // no hit of the cell inside: none for the maximum either
            for (const OccluderHit *g = end; g != first && (g - 1)->depth > mx;) {
                --g;
                if (f.Contains(g->p0, g->p1, g->depth)) {
                    mx = g->depth;
                    break;
                }
            }
        }
    if (!(mx >= mn)) return false;
    *d2min = mn;
    *d2max = mx;
    return true;
}

}  // namespace slf
