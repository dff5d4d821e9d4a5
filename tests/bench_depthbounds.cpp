// Benchmark of the per-receiver occluder depth bounds (docs/DEPTHBOUNDS.md):
// candidate spatial indexes answering the same queries as sample and
// reconstruct (formats/depthbounds.h) on real hit sets, their build and query
// times, their tightness against the exact bounds, and how much the bounds
// jump between neighbouring receivers for several frustum margins.
//
//   make bench-depthbounds            (runs it on the shipped scenes)
//   bin/bench_depthbounds [--rounds N] [--brute-stride K] [--slow-stride K] NAME=S.bin:R.exr ...
//
// The hits are those of each pixel's first ray (the rays reconstruct indexes
// in its database and sample decides the near field from, at --spp 1).
#include <CGAL/Kd_tree.h>
#include <CGAL/Search_traits_3.h>
#include <CGAL/Simple_cartesian.h>
#include <flann/flann.hpp>

#include <algorithm>
#include <boost/iterator/function_output_iterator.hpp>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <functional>
#include <memory>
#include <string>
#include <vector>

#include "depthbounds.h"
#include "exr.h"
#include "samples.h"

namespace {

using namespace slf;
using Clock = std::chrono::steady_clock;

double Ms(Clock::time_point a, Clock::time_point b) { return std::chrono::duration<double, std::milli>(b - a).count(); }

struct Query {
    double x0[2], d1, tol, margin[2];
};

struct Result {
    bool found = false;
    double lo = 0, hi = 0;
};

// The exact test of one hit (formats/depthbounds.h), and the quantities of
// the frustum a box test needs.
struct Frustum {
    double x0[2], d1, a[2], m[2];
    float below;
    Frustum(const Light &L, const Query &q) {
        for (int k = 0; k < 2; ++k) x0[k] = q.x0[k], a[k] = L.halfExtent[k], m[k] = q.margin[k];
        d1 = q.d1;
        below = float(q.d1 * (1 - q.tol));
    }
    bool Contains(float p0, float p1, float d) const {
        if (!(d < below)) return false;
        const double t = double(d) / d1;
        return std::fabs(p0 - x0[0] * t) <= a[0] * (1 - t) + m[0] * t &&
               std::fabs(p1 - x0[1] * t) <= a[1] * (1 - t) + m[1] * t;
    }
    // Conservative: false only if no point of the box [l, h] x [za, zb]
    // (za <= zb < below) lies in the frustum. Exact up to a slack: the
    // sections are linear in t = z / d1, so per axis the depths where the
    // section meets [l_k, h_k] form an interval.
    bool BoxMeets(const double l[2], const double h[2], double za, double zb) const {
        double tlo = za / d1, thi = zb / d1;
        for (int k = 0; k < 2; ++k) {
            const double eps = 1e-9 * (std::fabs(x0[k]) + a[k] + m[k] + std::fabs(l[k]) + std::fabs(h[k]));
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
    // Conservative: true only if every point of the box lies in the frustum
    // (the sections are linear in t: the two end sections decide).
    bool BoxInside(const double l[2], const double h[2], double za, double zb) const {
        if (!(zb < below)) return false;
        for (double z : {za, zb}) {
            const double t = z / d1;
            for (int k = 0; k < 2; ++k) {
                const double eps = 1e-9 * (std::fabs(x0[k]) + a[k] + m[k] + std::fabs(l[k]) + std::fabs(h[k]));
                const double c = x0[k] * t, r = a[k] * (1 - t) + m[k] * t;
                if (!(l[k] >= c - r + eps && h[k] <= c + r - eps)) return false;
            }
        }
        return true;
    }
};

// ---------------------------------------------------------------------------
// Candidates. Each answers Query like DepthBoundsMap::Query.
struct Candidate {
    virtual ~Candidate() = default;
    virtual const char *Name() const = 0;
    virtual Result Run(const Query &q) const = 0;
};

// a. The grid with the cell-level test: a verbatim copy of the
// DepthBoundsMap of commit 28eff23, so the comparison survives a change of
// formats/depthbounds.cpp.
class CellGrid : public Candidate {
  public:
    CellGrid(const Light &light, const std::vector<OccluderHit> &hits, double perCell = 8) : light_(light) {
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
        const double cells = std::max(1.0, hits.size() / perCell);
        const double span0 = std::max(hi[0] - lo_[0], 1e-9), span1 = std::max(hi[1] - lo_[1], 1e-9);
        const double side = std::sqrt(span0 * span1 / cells);
        for (int k = 0; k < 2; ++k) {
            const double span = k == 0 ? span0 : span1;
            n_[k] = uint32_t(std::clamp(std::ceil(span / side), 1.0, 256.0));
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
        depth_.resize(hits.size());
        for (const OccluderHit &p : hits) depth_[fill[cellOf(p)]++] = p.depth;
        for (size_t c = 0; c + 1 < start_.size(); ++c)
            std::sort(depth_.begin() + start_[c], depth_.begin() + start_[c + 1]);
    }
    const char *Name() const override { return "grid, cell test (current)"; }
    Result Run(const Query &q) const override {
        Result res;
        const double *x0 = q.x0, d1 = q.d1, *margin = q.margin;
        if (depth_.empty() || !(d1 > 0)) return res;
        const float below = float(d1 * (1 - q.tol));
        auto box = [&](double z, int k, double *blo, double *bhi) {
            const double t = std::clamp(z / d1, 0.0, 1.0);
            const double c = x0[k] * t, r = light_.halfExtent[k] * (1 - t) + margin[k] * t;
            *blo = c - r;
            *bhi = c + r;
        };
        const double zLo = globalMin_, zHi = std::min(globalMax_, d1);
        if (zHi < zLo) return res;
        uint32_t cLo[2], cHi[2];
        for (int k = 0; k < 2; ++k) {
            double a0, a1, b0, b1;
            box(zLo, k, &a0, &a1);
            box(zHi, k, &b0, &b1);
            const double l = (std::min(a0, b0) - lo_[k]) / cell_[k], u = (std::max(a1, b1) - lo_[k]) / cell_[k];
            if (u < 0 || l >= n_[k]) return res;
            cLo[k] = uint32_t(std::max(l, 0.0));
            cHi[k] = uint32_t(std::min(u, double(n_[k] - 1)));
        }
        double mn = INFINITY, mx = -INFINITY;
        for (uint32_t c1 = cLo[1]; c1 <= cHi[1]; ++c1)
            for (uint32_t c0 = cLo[0]; c0 <= cHi[0]; ++c0) {
                const uint32_t c = c1 * n_[0] + c0;
                const float *first = depth_.data() + start_[c], *last = depth_.data() + start_[c + 1];
                if (first == last || *first >= below) continue;
                if (*first >= mn && *(last - 1) <= mx) continue;
                const float *end = *(last - 1) < below ? last : std::lower_bound(first, last, below);
                const double a = *first, b = *(end - 1);
                if (a >= mn && b <= mx) continue;
                bool meets = true;
                for (int k = 0; k < 2 && meets; ++k) {
                    double a0, a1, b0, b1;
                    box(a, k, &a0, &a1);
                    box(b, k, &b0, &b1);
                    const double cellLo = lo_[k] + (k == 0 ? c0 : c1) * cell_[k], cellHi = cellLo + cell_[k];
                    meets = cellHi >= std::min(a0, b0) && cellLo <= std::max(a1, b1);
                }
                if (!meets) continue;
                mn = std::min(mn, a);
                mx = std::max(mx, b);
            }
        if (!(mx >= mn)) return res;
        return {true, mn, mx};
    }

  private:
    Light light_;
    double lo_[2] = {0, 0}, cell_[2] = {1, 1};
    uint32_t n_[2] = {1, 1};
    double globalMin_ = -1, globalMax_ = -1;
    std::vector<uint32_t> start_;
    std::vector<float> depth_;
};

// b. Brute force: every hit through the exact test.
class Brute : public Candidate {
  public:
    Brute(const Light &light, const std::vector<OccluderHit> &hits) : light_(light), hits_(hits) {}
    const char *Name() const override { return "brute force (exact)"; }
    Result Run(const Query &q) const override {
        const Frustum f(light_, q);
        double mn = INFINITY, mx = -INFINITY;
        for (const OccluderHit &h : hits_)
            if (f.Contains(h.p0, h.p1, h.depth)) mn = std::min(mn, double(h.depth)), mx = std::max(mx, double(h.depth));
        if (!(mx >= mn)) return {};
        return {true, mn, mx};
    }

  private:
    Light light_;
    std::vector<OccluderHit> hits_;
};

// c. CGAL Kd_tree over (p0, p1, d2) with a fuzzy query that is the frustum;
// subtrees whose depth range lies within the bounds found so far are pruned
// (the query holds pointers to the running min and max).
using CgalK = CGAL::Simple_cartesian<double>;
using CgalPoint = CgalK::Point_3;
using CgalTraits = CGAL::Search_traits_3<CgalK>;
using CgalTree = CGAL::Kd_tree<CgalTraits>;

struct CgalFrustumQuery {
    typedef CgalPoint Point_d;
    typedef double FT;
    const Frustum *f;
    const double *mn, *mx;
    bool contains(const Point_d &p) const { return f->Contains(float(p.x()), float(p.y()), float(p.z())); }
    template <class Rect>
    bool Prunable(const Rect &r) const {
        const double za = r.min_coord(2), zb = r.max_coord(2);
        return za >= f->below || (za >= *mn && (zb <= *mx || f->below <= *mx));
    }
    template <class Rect>
    bool inner_range_intersects(const Rect &r) const {
        if (Prunable(r)) return false;
        const double l[2] = {r.min_coord(0), r.min_coord(1)}, h[2] = {r.max_coord(0), r.max_coord(1)};
        return f->BoxMeets(l, h, r.min_coord(2), std::min(r.max_coord(2), double(f->below)));
    }
    template <class Rect>
    bool outer_range_contains(const Rect &r) const {
        if (Prunable(r)) return false;
        const double l[2] = {r.min_coord(0), r.min_coord(1)}, h[2] = {r.max_coord(0), r.max_coord(1)};
        return f->BoxInside(l, h, r.min_coord(2), r.max_coord(2));
    }
};

class CgalKd : public Candidate {
    struct Update {  // the output iterator's function: widen the running bounds
        double *mn, *mx;
        void operator()(const CgalPoint &p) const {
            *mn = std::min(*mn, p.z());
            *mx = std::max(*mx, p.z());
        }
    };

  public:
    CgalKd(const Light &light, const std::vector<OccluderHit> &hits, unsigned bucket)
        : light_(light), tree_(CgalTree::Splitter(bucket)) {
        std::vector<CgalPoint> pts;
        pts.reserve(hits.size());
        for (const OccluderHit &h : hits) pts.emplace_back(h.p0, h.p1, h.depth);
        tree_.insert(pts.begin(), pts.end());
        tree_.build();
        snprintf(name_, sizeof name_, "CGAL Kd_tree 3D, bucket %u", bucket);
    }
    const char *Name() const override { return name_; }
    Result Run(const Query &q) const override {
        const Frustum f(light_, q);
        double mn = INFINITY, mx = -INFINITY;
        CgalFrustumQuery fq{&f, &mn, &mx};
        tree_.search(boost::make_function_output_iterator(Update{&mn, &mx}), fq);
        if (!(mx >= mn)) return {};
        return {true, mn, mx};
    }

  private:
    Light light_;
    CgalTree tree_;
    char name_[64];
};

// d. FLANN KDTreeSingleIndex (exact) over (p0, p1, d2): radius searches with
// spheres enclosing slabs of the frustum over the hits' depth range, a result
// set that applies the exact test to each point as FLANN finds it.
class FrustumResultSet : public flann::ResultSet<float> {
  public:
    FrustumResultSet(const Frustum &f, const std::vector<OccluderHit> &hits, float r2, double *mn, double *mx)
        : f_(f), hits_(hits), r2_(r2), mn_(mn), mx_(mx) {}
    bool full() const override { return true; }
    float worstDist() const override { return r2_; }
    void addPoint(float, size_t index) override {
        const OccluderHit &h = hits_[index];
        if (f_.Contains(h.p0, h.p1, h.depth)) *mn_ = std::min(*mn_, double(h.depth)), *mx_ = std::max(*mx_, double(h.depth));
    }

  private:
    const Frustum &f_;
    const std::vector<OccluderHit> &hits_;
    float r2_;
    double *mn_, *mx_;
};

class Flann : public Candidate {
  public:
    Flann(const Light &light, const std::vector<OccluderHit> &hits, int maxSlabs)
        : light_(light), hits_(hits), maxSlabs_(maxSlabs) {
        coords_.resize(std::max<size_t>(1, hits.size()) * 3);
        zMin_ = INFINITY;
        zMax_ = -INFINITY;
        for (size_t i = 0; i < hits.size(); ++i) {
            coords_[3 * i] = hits[i].p0;
            coords_[3 * i + 1] = hits[i].p1;
            coords_[3 * i + 2] = hits[i].depth;
            zMin_ = std::min(zMin_, double(hits[i].depth));
            zMax_ = std::max(zMax_, double(hits[i].depth));
        }
        if (!hits.empty()) {
            flann::Matrix<float> data(coords_.data(), hits.size(), 3);
            index_ = std::make_unique<flann::KDTreeSingleIndex<flann::L2_Simple<float>>>(
                data, flann::KDTreeSingleIndexParams(10, false));
            index_->buildIndex();
        }
        snprintf(name_, sizeof name_, "FLANN KDTreeSingleIndex, %s", maxSlabs == 1 ? "1 sphere" : "slab spheres");
    }
    const char *Name() const override { return name_; }
    Result Run(const Query &q) const override {
        if (!index_ || !(q.d1 > 0)) return {};
        const Frustum f(light_, q);
        const double zLo = zMin_, zHi = std::min(zMax_, double(f.below));
        if (zHi < zLo) return {};
        auto halfWidth = [&](double z, int k) {
            const double t = z / q.d1;
            return f.a[k] * (1 - t) + f.m[k] * t;
        };
        // Slabs about as thick as the frustum is wide at their far end.
        int slabs = 1;
        if (maxSlabs_ > 1) {
            const double w = 2 * std::max(std::min(halfWidth(zLo, 0), halfWidth(zHi, 0)),
                                          std::min(halfWidth(zLo, 1), halfWidth(zHi, 1)));
            slabs = int(std::clamp(std::ceil((zHi - zLo) / std::max(w, 1e-12)), 1.0, double(maxSlabs_)));
        }
        double mn = INFINITY, mx = -INFINITY;
        flann::SearchParams sp(flann::FLANN_CHECKS_UNLIMITED, 0, false);
        for (int s = 0; s < slabs; ++s) {
            const double za = zLo + (zHi - zLo) * s / slabs, zb = s + 1 == slabs ? zHi : zLo + (zHi - zLo) * (s + 1) / slabs;
            double lo[2], hi[2];
            for (int k = 0; k < 2; ++k) {
                lo[k] = INFINITY, hi[k] = -INFINITY;
                for (double z : {za, zb}) {
                    const double c = q.x0[k] * z / q.d1, r = halfWidth(z, k);
                    lo[k] = std::min(lo[k], c - r);
                    hi[k] = std::max(hi[k], c + r);
                }
            }
            const float centre[3] = {float((lo[0] + hi[0]) / 2), float((lo[1] + hi[1]) / 2), float((za + zb) / 2)};
            // The box of the slab's end sections holds the slab; the sphere
            // holds the box (widened for float rounding).
            const double r2 = (((hi[0] - lo[0]) * (hi[0] - lo[0]) + (hi[1] - lo[1]) * (hi[1] - lo[1]) +
                                (zb - za) * (zb - za)) / 4) * (1 + 1e-4) + 1e-12;
            FrustumResultSet rs(f, hits_, float(r2), &mn, &mx);
            index_->findNeighbors(rs, centre, sp);
        }
        if (!(mx >= mn)) return {};
        return {true, mn, mx};
    }

  private:
    Light light_;
    const std::vector<OccluderHit> &hits_;
    int maxSlabs_;
    std::vector<float> coords_;
    double zMin_ = 0, zMax_ = 0;
    std::unique_ptr<flann::KDTreeSingleIndex<flann::L2_Simple<float>>> index_;
    char name_[64];
};

// e. The grid with an exact per-hit test: cells hold their hits sorted by
// depth; a cell the frustum misses is skipped, a cell inside it gives its
// depth range whole, others are scanned from the front for the minimum and
// from the back for the maximum, each scan stopping at the first hit inside
// or at the bound found so far.
class ExactGrid : public Candidate {
  public:
    ExactGrid(const Light &light, const std::vector<OccluderHit> &hits, double perCell) : light_(light) {
        snprintf(name_, sizeof name_, "grid, exact test, %g hits/cell", perCell);
        if (hits.empty()) {
            start_.assign(2, 0);
            return;
        }
        double hi[2] = {-INFINITY, -INFINITY};
        lo_[0] = lo_[1] = INFINITY;
        zMin_ = INFINITY;
        zMax_ = -INFINITY;
        for (const OccluderHit &p : hits) {
            lo_[0] = std::min(lo_[0], double(p.p0));
            lo_[1] = std::min(lo_[1], double(p.p1));
            hi[0] = std::max(hi[0], double(p.p0));
            hi[1] = std::max(hi[1], double(p.p1));
            zMin_ = std::min(zMin_, double(p.depth));
            zMax_ = std::max(zMax_, double(p.depth));
        }
        const double cells = std::max(1.0, hits.size() / perCell);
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
    const char *Name() const override { return name_; }
    Result Run(const Query &q) const override {
        if (hits_.empty() || !(q.d1 > 0)) return {};
        const Frustum f(light_, q);
        const double zLo = zMin_, zHi = std::min(zMax_, double(f.below));
        if (!(zHi >= zLo)) return {};
        uint32_t cLo[2], cHi[2];
        for (int k = 0; k < 2; ++k) {
            double l = INFINITY, u = -INFINITY;
            for (double z : {zLo, zHi}) {
                const double t = z / q.d1, c = q.x0[k] * t, r = f.a[k] * (1 - t) + f.m[k] * t;
                l = std::min(l, c - r);
                u = std::max(u, c + r);
            }
            l = (l - lo_[k]) / cell_[k], u = (u - lo_[k]) / cell_[k];
            if (u < 0 || l >= n_[k]) return {};
            cLo[k] = uint32_t(std::max(l, 0.0));
            cHi[k] = uint32_t(std::min(u, double(n_[k] - 1)));
        }
        double mn = INFINITY, mx = -INFINITY;
        for (uint32_t c1 = cLo[1]; c1 <= cHi[1]; ++c1)
            for (uint32_t c0 = cLo[0]; c0 <= cHi[0]; ++c0) {
                const uint32_t c = c1 * n_[0] + c0;
                const OccluderHit *first = hits_.data() + start_[c], *last = hits_.data() + start_[c + 1];
                if (first == last || !(first->depth < f.below)) continue;
                if (first->depth >= mn && (last - 1)->depth <= mx) continue;
                const OccluderHit *end = (last - 1)->depth < f.below
                                             ? last
                                             : std::lower_bound(first, last, f.below, [](const OccluderHit &h, float z) {
                                                   return h.depth < z;
                                               });
                const double a = first->depth, b = (end - 1)->depth;
                if (a >= mn && b <= mx) continue;
                const double cl[2] = {lo_[0] + c0 * cell_[0], lo_[1] + c1 * cell_[1]};
                const double ch[2] = {cl[0] + cell_[0], cl[1] + cell_[1]};
                if (!f.BoxMeets(cl, ch, a, b)) continue;
                if (f.BoxInside(cl, ch, a, b)) {
                    mn = std::min(mn, a);
                    mx = std::max(mx, b);
                    continue;
                }
                const OccluderHit *h = first;
                for (; h != end && h->depth < mn; ++h)
                    if (f.Contains(h->p0, h->p1, h->depth)) {
                        mn = h->depth;
                        mx = std::max(mx, mn);
                        break;
                    }
                if (h == end) continue;  // none inside: nothing for the maximum either
                for (const OccluderHit *g = end; g != first && (g - 1)->depth > mx;) {
                    --g;
                    if (f.Contains(g->p0, g->p1, g->depth)) {
                        mx = g->depth;
                        break;
                    }
                }
            }
        if (!(mx >= mn)) return {};
        return {true, mn, mx};
    }

  private:
    Light light_;
    double lo_[2] = {0, 0}, cell_[2] = {1, 1};
    uint32_t n_[2] = {1, 1};
    double zMin_ = 0, zMax_ = 0;
    std::vector<uint32_t> start_;
    std::vector<OccluderHit> hits_;
    char name_[64];
};

// The library's DepthBoundsMap as it is now (formats/depthbounds.cpp).
class Library : public Candidate {
  public:
    Library(const Light &light, const std::vector<OccluderHit> &hits) : map_(light, hits) {}
    const char *Name() const override { return "DepthBoundsMap (formats/)"; }
    Result Run(const Query &q) const override {
        Result r;
        r.found = map_.Query(q.x0, q.d1, q.tol, q.margin, &r.lo, &r.hi);
        return r;
    }

  private:
    DepthBoundsMap map_;
};

// ---------------------------------------------------------------------------

struct SceneData {
    std::string name;
    Light light;
    std::vector<OccluderHit> hits;
    Receivers rc;
    std::vector<uint32_t> pixel;  // receivers queried (hit, in front of the light)
};

std::vector<Query> MakeQueries(const SceneData &s, double footprints) {
    std::vector<Query> qs;
    for (uint32_t i : s.pixel) {
        const Vec3 p = s.rc.Position(i);
        Query q;
        q.x0[0] = s.light.Lateral(p, 0);
        q.x0[1] = s.light.Lateral(p, 1);
        q.d1 = s.light.Depth(p);
        q.tol = OwnSurfaceTolerance(s.light, s.rc.Normal(i));
        for (int k = 0; k < 2; ++k) q.margin[k] = footprints * s.rc.footprint[k][i];
        qs.push_back(q);
    }
    return qs;
}

// Every stride-th query (the others stay not found).
std::vector<Result> RunAll(const Candidate &c, const std::vector<Query> &qs, double *us, size_t stride = 1) {
    std::vector<Result> out(qs.size());
    const auto t0 = Clock::now();
    size_t n = 0;
    for (size_t j = 0; j < qs.size(); j += stride, ++n) out[j] = c.Run(qs[j]);
    *us = Ms(t0, Clock::now()) * 1000 / std::max<size_t>(1, n);
    return out;
}

struct Tightness {
    size_t found = 0, exactFound = 0, foundDiffers = 0, differs = 0, narrower = 0;
    double width = 0, exactWidth = 0;
};

Tightness Compare(const std::vector<Result> &r, const std::vector<Result> &exact, size_t stride = 1) {
    Tightness t;
    size_t both = 0;
    for (size_t j = 0; j < exact.size(); j += stride) {
        const Result &a = r[j], &e = exact[j];
        t.found += a.found;
        t.exactFound += e.found;
        if (a.found != e.found) {
            ++t.foundDiffers;
            if (e.found) ++t.narrower;  // missed an occluder
            continue;
        }
        if (!a.found) continue;
        ++both;
        t.width += a.hi - a.lo;
        t.exactWidth += e.hi - e.lo;
        if (a.lo != e.lo || a.hi != e.hi) ++t.differs;
        if (a.lo > e.lo || a.hi < e.hi) ++t.narrower;
    }
    if (both) t.width /= both, t.exactWidth /= both;
    return t;
}

double Percentile(std::vector<double> v, double p) {
    if (v.empty()) return 0;
    const size_t k = std::min(v.size() - 1, size_t(p * (v.size() - 1) + 0.5));
    std::nth_element(v.begin(), v.begin() + k, v.end());
    return v[k];
}

// Jumps between 4-neighbours on the same surface (normals within 18 degrees,
// depths from the light within 5 %).
struct Jumps {
    size_t pairs = 0, onOff = 0;
    double maxMean = 0, maxP99 = 0, minMean = 0, minP99 = 0;
};

Jumps NeighbourJumps(const SceneData &s, const std::vector<Result> &r) {
    const uint32_t W = s.rc.width, H = s.rc.height;
    std::vector<int64_t> slot(size_t(W) * H, -1);
    for (size_t j = 0; j < s.pixel.size(); ++j) slot[s.pixel[j]] = int64_t(j);
    std::vector<double> dmax, dmin;
    Jumps J;
    for (uint32_t y = 0; y < H; ++y)
        for (uint32_t x = 0; x < W; ++x) {
            const size_t i = size_t(y) * W + x;
            if (slot[i] < 0) continue;
            for (int dir = 0; dir < 2; ++dir) {
                const uint32_t xx = x + (dir == 0), yy = y + (dir == 1);
                if (xx >= W || yy >= H) continue;
                const size_t n = size_t(yy) * W + xx;
                if (slot[n] < 0) continue;
                if (Dot(s.rc.Normal(i), s.rc.Normal(n)) < 0.95) continue;
                const double da = s.light.Depth(s.rc.Position(i)), db = s.light.Depth(s.rc.Position(n));
                if (std::fabs(da - db) > 0.05 * std::max(da, db)) continue;
                const Result &a = r[size_t(slot[i])], &b = r[size_t(slot[n])];
                if (!a.found && !b.found) continue;
                ++J.pairs;
                if (a.found != b.found) {
                    ++J.onOff;
                    continue;
                }
                dmax.push_back(std::fabs(a.hi - b.hi) / std::max(a.hi, b.hi));
                dmin.push_back(std::fabs(a.lo - b.lo) / std::max(a.hi, b.hi));
            }
        }
    for (double v : dmax) J.maxMean += v;
    for (double v : dmin) J.minMean += v;
    if (!dmax.empty()) J.maxMean /= dmax.size(), J.minMean /= dmin.size();
    J.maxP99 = Percentile(dmax, 0.99);
    J.minP99 = Percentile(dmin, 0.99);
    return J;
}

// Post-pass: each receiver's bounds widened to the union of its own and
// its same-surface 3x3 neighbours' (conservative: never narrower).
std::vector<Result> Smooth3x3(const SceneData &s, const std::vector<Result> &r) {
    const uint32_t W = s.rc.width, H = s.rc.height;
    std::vector<int64_t> slot(size_t(W) * H, -1);
    for (size_t j = 0; j < s.pixel.size(); ++j) slot[s.pixel[j]] = int64_t(j);
    std::vector<Result> out = r;
    for (size_t j = 0; j < s.pixel.size(); ++j) {
        if (!r[j].found) continue;
        const uint32_t i = s.pixel[j], x = i % W, y = i / W;
        const double di = s.light.Depth(s.rc.Position(i));
        for (int dy = -1; dy <= 1; ++dy)
            for (int dx = -1; dx <= 1; ++dx) {
                const int64_t xx = int64_t(x) + dx, yy = int64_t(y) + dy;
                if (xx < 0 || yy < 0 || xx >= W || yy >= H) continue;
                const int64_t k = slot[size_t(yy) * W + size_t(xx)];
                if (k < 0 || !r[size_t(k)].found) continue;
                const size_t n = s.pixel[size_t(k)];
                if (Dot(s.rc.Normal(i), s.rc.Normal(n)) < 0.95) continue;
                const double dn = s.light.Depth(s.rc.Position(n));
                if (std::fabs(di - dn) > 0.05 * std::max(di, dn)) continue;
                out[j].lo = std::min(out[j].lo, r[size_t(k)].lo);
                out[j].hi = std::max(out[j].hi, r[size_t(k)].hi);
            }
    }
    return out;
}

SceneData Load(const std::string &spec) {
    const size_t eq = spec.find('='), colon = spec.rfind(':');
    if (eq == std::string::npos || colon == std::string::npos || colon < eq) {
        fprintf(stderr, "expected NAME=SAMPLES.bin:RECEIVERS.exr, got %s\n", spec.c_str());
        exit(2);
    }
    SceneData s;
    s.name = spec.substr(0, eq);
    const SampleFile sf = ReadSampleFile(spec.substr(eq + 1, colon - eq - 1));
    s.rc = ReadReceivers(spec.substr(colon + 1));
    s.light = sf.header.light;
    std::vector<SampleRecord> firsts;
    std::vector<bool> seen(size_t(sf.header.width) * sf.header.height, false);
    for (const SampleRecord &r : sf.records)
        if (!seen[r.pixel]) seen[r.pixel] = true, firsts.push_back(r);
    s.hits = OccluderHits(firsts);
    for (uint32_t i = 0; i < s.rc.width * s.rc.height; ++i)
        if (s.rc.Hit(i) && s.light.Depth(s.rc.Position(i)) > 0) s.pixel.push_back(i);
    return s;
}

std::string StringOf(const char *fmt, size_t v) {
    char b[96];
    snprintf(b, sizeof b, fmt, v);
    return b;
}

void BenchScene(const SceneData &s, int rounds, size_t bruteStride, size_t slowStride) {
    printf("\n## %s: %zu hits, %zu receivers (%ux%u)\n\n", s.name.c_str(), s.hits.size(), s.pixel.size(), s.rc.width,
           s.rc.height);
    // Build: each candidate `rounds` times, interleaved; the best time.
    using Factory = std::function<std::unique_ptr<Candidate>()>;
    std::vector<Factory> make = {
        [&] { return std::unique_ptr<Candidate>(new CellGrid(s.light, s.hits)); },
        [&] { return std::unique_ptr<Candidate>(new ExactGrid(s.light, s.hits, 8)); },

        [&] { return std::unique_ptr<Candidate>(new ExactGrid(s.light, s.hits, 16)); },
        [&] { return std::unique_ptr<Candidate>(new ExactGrid(s.light, s.hits, 32)); },
        [&] { return std::unique_ptr<Candidate>(new CgalKd(s.light, s.hits, 10)); },
        [&] { return std::unique_ptr<Candidate>(new CgalKd(s.light, s.hits, 4)); },
        [&] { return std::unique_ptr<Candidate>(new Flann(s.light, s.hits, 1)); },
        [&] { return std::unique_ptr<Candidate>(new Flann(s.light, s.hits, 16)); },
        [&] { return std::unique_ptr<Candidate>(new Library(s.light, s.hits)); },
    };
    std::vector<std::unique_ptr<Candidate>> cand(make.size());
    std::vector<double> buildMs(make.size(), INFINITY), queryUs(make.size(), INFINITY);
    for (int r = 0; r < rounds; ++r)
        for (size_t c = 0; c < make.size(); ++c) {
            cand[c].reset();
            const auto t0 = Clock::now();
            cand[c] = make[c]();
            buildMs[c] = std::min(buildMs[c], Ms(t0, Clock::now()));
        }
    const std::vector<Query> qs = MakeQueries(s, 2);  // PixelFrustumMargin
    // FLANN's sphere queries are slow: they answer every slowStride-th
    // receiver, once.
    std::vector<std::vector<Result>> res(cand.size());
    std::vector<size_t> stride(cand.size(), 1);
    for (size_t c = 0; c < cand.size(); ++c)
        if (!strncmp(cand[c]->Name(), "FLANN", 5)) stride[c] = slowStride;
    for (int r = 0; r < rounds; ++r)
        for (size_t c = 0; c < cand.size(); ++c) {
            if (r > 0 && stride[c] > 1) continue;
            double us;
            res[c] = RunAll(*cand[c], qs, &us, stride[c]);
            queryUs[c] = std::min(queryUs[c], us);
        }
    // Ground truth: brute force on every bruteStride-th receiver.
    const Brute brute(s.light, s.hits);
    std::vector<Result> truth(qs.size());
    const auto t0 = Clock::now();
    size_t nb = 0;
    for (size_t j = 0; j < qs.size(); j += bruteStride, ++nb) truth[j] = brute.Run(qs[j]);
    const double bruteUs = Ms(t0, Clock::now()) * 1000 / std::max<size_t>(1, nb);
    printf("Margin 2 footprints (PixelFrustumMargin); best of %d interleaved rounds; tightness on all receivers\n"
           "against the exact grid (8 hits/cell), which is checked against brute force on every %zu-th receiver.\n\n",
           rounds, bruteStride);
    printf("| candidate | build ms | query us | found | mean d2max-d2min | exact width | differ from exact | narrower "
           "than exact | vs brute force (%zu receivers): differ / narrower |\n",
           nb);
    printf("|---|---:|---:|---:|---:|---:|---:|---:|---:|\n");
    const std::vector<Result> &exact = res[1];
    for (size_t c = 0; c < cand.size(); ++c) {
        // Against the brute force on the receivers both answered.
        const size_t bs = bruteStride % stride[c] == 0 ? bruteStride : bruteStride * stride[c];
        const Tightness t = Compare(res[c], exact, stride[c]), b = Compare(res[c], truth, bs);
        printf("| %s%s | %.1f | %.2f | %zu | %.5g | %.5g | %zu | %zu | %zu / %zu |\n", cand[c]->Name(),
               stride[c] > 1 ? StringOf(" (every %zu-th receiver, once)", stride[c]).c_str() : "", buildMs[c],
               queryUs[c], t.found, t.width, t.exactWidth, t.differs + t.foundDiffers, t.narrower,
               b.differs + b.foundDiffers, b.narrower);
    }
    printf("| %s | - | %.2f | | | | | | |\n\n", brute.Name(), bruteUs);
    printf("Query time relative to the current grid (cell test):");
    for (size_t c = 1; c < cand.size(); ++c) printf(" %s %.2fx;", cand[c]->Name(), queryUs[c] / queryUs[0]);
    printf("\n\n");

    // Smoothing: neighbour jumps for several margins, exact bounds.
    printf("Neighbour jumps (4-neighbours on the same surface; relative to the larger d2max):\n\n");
    printf("| bounds | margin (footprints) | pairs | on/off | d2max mean | d2max p99 | d2min mean | d2min p99 | mean width "
           "|\n|---|---:|---:|---:|---:|---:|---:|---:|---:|\n");
    auto row = [&](const char *what, double m, const std::vector<Result> &r) {
        const Jumps J = NeighbourJumps(s, r);
        double w = 0;
        size_t n = 0;
        for (const Result &x : r)
            if (x.found) w += x.hi - x.lo, ++n;
        printf("| %s | %g | %zu | %.4f | %.5f | %.5f | %.5f | %.5f | %.5g |\n", what, m, J.pairs,
               J.pairs ? double(J.onOff) / J.pairs : 0.0, J.maxMean, J.maxP99, J.minMean, J.minP99, n ? w / n : 0.0);
    };
    row("cell grid (current)", 2, res[0]);
    const ExactGrid &eg = static_cast<const ExactGrid &>(*cand[1]);
    for (double m : {0.5, 1.0, 2.0, 4.0}) {
        double us;
        const std::vector<Result> r = m == 2 ? exact : RunAll(eg, MakeQueries(s, m), &us);
        row("exact", m, r);
        if (m == 1 || m == 2) row("exact + 3x3 union", m, Smooth3x3(s, r));
    }
}

}  // namespace

int main(int argc, char **argv) {
    int rounds = 3;
    size_t bruteStride = 61, slowStride = 16;
    std::vector<std::string> specs;
    for (int i = 1; i < argc; ++i) {
        if (!strcmp(argv[i], "--rounds") && i + 1 < argc) rounds = atoi(argv[++i]);
        else if (!strcmp(argv[i], "--brute-stride") && i + 1 < argc) bruteStride = size_t(atol(argv[++i]));
        else if (!strcmp(argv[i], "--slow-stride") && i + 1 < argc) slowStride = size_t(atol(argv[++i]));
        else specs.push_back(argv[i]);
    }
    if (specs.empty()) {
        fprintf(stderr, "usage: bench_depthbounds [--rounds N] [--brute-stride K] [--slow-stride K] NAME=S.bin:R.exr ...\n");
        return 2;
    }
    for (const std::string &spec : specs)
        BenchScene(Load(spec), std::max(1, rounds), std::max<size_t>(1, bruteStride), std::max<size_t>(1, slowStride));
    return 0;
}
