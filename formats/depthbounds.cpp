#include "depthbounds.h"

#include <algorithm>
#include <array>
#include <cmath>

#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>
#include <tbb/parallel_reduce.h>

#include "exr.h"

namespace slf {

std::vector<OccluderHit> OccluderHits(const std::vector<SampleRecord> &records) {
    std::vector<OccluderHit> hits;
    for (const SampleRecord &r : records) {
        if (!IsOccluderHit(r.d2, r.d1)) continue;
        // The ray leaves the light at y and reaches the receiver at x, d1.
        const double t = double(r.d2) / r.d1;
        hits.push_back({float(r.y1 + (r.x1 - r.y1) * t), float(r.y2 + (r.x2 - r.y2) * t), r.d2});
    }
    return hits;
}

namespace {
// Calls body(i) for i in [0, n) in parallel, in blocks of at least grain.
template <class Body>
void ParallelFor(uint64_t n, uint64_t grain, Body &&body) {
    tbb::parallel_for(tbb::blocked_range<uint64_t>(0, n, grain), [&](const tbb::blocked_range<uint64_t> &r) {
        for (uint64_t i = r.begin(); i < r.end(); ++i) body(i);
    });
}
}  // namespace

std::vector<OccluderHit> OccluderHits(const RayDatabase &db) {
    // In fixed chunks, concatenated in order: the hits of one thread.
    const RayDbHeader &h = db.Header();
    constexpr uint64_t kChunk = 1 << 16;
    const uint64_t chunks = (h.indexedCount + kChunk - 1) / kChunk;
    std::vector<std::vector<OccluderHit>> parts(chunks);
    ParallelFor(chunks, 1, [&](uint64_t c) {
        for (uint64_t i = c * kChunk; i < std::min(h.indexedCount, (c + 1) * kChunk); ++i) {
            const RayRecord &r = db.Records()[i];
            if (!IsOccluderHit(r.d2, r.d1)) continue;
            parts[c].push_back({float(RayCrossing(r.v1, r.y1, r.d2)), float(RayCrossing(r.v2, r.y2, r.d2)), r.d2});
        }
    });
    size_t total = 0;
    for (const auto &part : parts) total += part.size();
    std::vector<OccluderHit> hits;
    hits.reserve(total);
    for (auto &part : parts) hits.insert(hits.end(), part.begin(), part.end()), part = {};
    return hits;
}

bool HitInFrustum(const Light &light, const OccluderHit &hit, const double x0[2], double d1, double ownTolerance,
                  const double margin[2]) {
    if (!(d1 > 0) || !(hit.depth < float(d1 * (1 - ownTolerance)))) return false;
    const double t = double(hit.depth) / d1;
    for (int k = 0; k < 2; ++k) {
        const double p = k == 0 ? hit.p0 : hit.p1;
        if (!(std::fabs(p - x0[k] * t) <= light.halfExtent[k] * (1 - t) + margin[k] * t)) return false;
    }
    return true;
}

DepthBoundsMap::DepthBoundsMap(const Light &light, const std::vector<OccluderHit> &hits) : light_(light) {
    if (hits.empty()) {
        start_.assign(2, 0);
        return;
    }
    // Every pass over the hits or the cells runs in parallel, each result
    // its own (min and max exact in any order, the fill in order): the
    // same map as in one thread. Foliage at 1024x1024, 16 spp: 0.74 s in
    // one thread.
    struct Extent {
        double lo[3] = {INFINITY, INFINITY, INFINITY}, hi[3] = {-INFINITY, -INFINITY, -INFINITY};
    };
    const Extent e = tbb::parallel_reduce(
        tbb::blocked_range<size_t>(0, hits.size(), 1 << 14), Extent{},
        [&](const tbb::blocked_range<size_t> &r, Extent x) {
            for (size_t i = r.begin(); i < r.end(); ++i) {
                const double v[3] = {hits[i].p0, hits[i].p1, hits[i].depth};
                for (int k = 0; k < 3; ++k) x.lo[k] = std::min(x.lo[k], v[k]), x.hi[k] = std::max(x.hi[k], v[k]);
            }
            return x;
        },
        [](Extent a, const Extent &b) {
            for (int k = 0; k < 3; ++k) a.lo[k] = std::min(a.lo[k], b.lo[k]), a.hi[k] = std::max(a.hi[k], b.hi[k]);
            return a;
        });
    double hi[2] = {e.hi[0], e.hi[1]};
    lo_[0] = e.lo[0], lo_[1] = e.lo[1];
    globalMin_ = e.lo[2];
    globalMax_ = e.hi[2];
    // About 8 hits per cell, at most 256 cells per side.
    const double cells = std::max(1.0, hits.size() / 8.0);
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
    std::vector<uint32_t> cellOfHit(hits.size());
    ParallelFor(hits.size(), 1 << 14, [&](uint64_t i) { cellOfHit[i] = cellOf(hits[i]); });
    start_.assign(size_t(n_[0]) * n_[1] + 1, 0);
    for (uint32_t c : cellOfHit) ++start_[c + 1];
    for (size_t c = 1; c < start_.size(); ++c) start_[c] += start_[c - 1];
    std::vector<uint32_t> fill(start_.begin(), start_.end() - 1);
    depth_.resize(hits.size());
    for (size_t i = 0; i < hits.size(); ++i) depth_[fill[cellOfHit[i]]++] = hits[i].depth;
    cellOfHit = {};
    const size_t cellCount = size_t(n_[0]) * n_[1];
    ParallelFor(cellCount, 256, [&](uint64_t c) { std::sort(depth_.begin() + start_[c], depth_.begin() + start_[c + 1]); });
    cellMin_.assign(cellCount, INFINITY);
    cellMax_.assign(cellCount, -INFINITY);
    blocks_[0] = (n_[0] + kBlock - 1) / kBlock;
    blocks_[1] = (n_[1] + kBlock - 1) / kBlock;
    blockMin_.assign(size_t(blocks_[0]) * blocks_[1], INFINITY);
    blockMax_.assign(size_t(blocks_[0]) * blocks_[1], -INFINITY);
    for (uint32_t c1 = 0; c1 < n_[1]; ++c1)
        for (uint32_t c0 = 0; c0 < n_[0]; ++c0) {
            const size_t c = size_t(c1) * n_[0] + c0;
            if (start_[c] == start_[c + 1]) continue;
            cellMin_[c] = depth_[start_[c]];
            cellMax_[c] = depth_[start_[c + 1] - 1];
            const size_t b = size_t(c1 / kBlock) * blocks_[0] + c0 / kBlock;
            blockMin_[b] = std::min(blockMin_[b], cellMin_[c]);
            blockMax_[b] = std::max(blockMax_[b], cellMax_[c]);
        }
    runGap_ = kRunGap * (globalMax_ - globalMin_);
    // Runs: counted per cell, then written per cell.
    runStart_.assign(cellCount + 1, 0);
    auto forRuns = [&](size_t c, auto &&visit) {
        for (uint32_t i = start_[c] + 1; i <= start_[c + 1]; ++i)
            if (i == start_[c + 1] || depth_[i] - depth_[i - 1] > runGap_) visit(i);
    };
    ParallelFor(cellCount, 256, [&](uint64_t c) {
        uint32_t n = 0;
        forRuns(c, [&](uint32_t) { ++n; });
        runStart_[c + 1] = n;
    });
    for (size_t c = 0; c < cellCount; ++c) runStart_[c + 1] += runStart_[c];
    runEnd_.resize(runStart_[cellCount]);
    ParallelFor(cellCount, 256, [&](uint64_t c) {
        uint32_t at = runStart_[c];
        forRuns(c, [&](uint32_t i) { runEnd_[at++] = i; });
    });
}

double OwnSurfaceTolerance(const Light &light, Vec3 receiverNormal) {
    return std::fabs(Dot(receiverNormal, light.n)) > 0.9 ? 1e-4 : 1e-6;
}

DepthBoundsMap::Frustum DepthBoundsMap::MakeFrustum(const double x0[2], double d1, const double margin[2]) const {
    // Section at t = z / d1: centred on x0 t, half-size a (1 - t) + margin t.
    Frustum f;
    for (int k = 0; k < 2; ++k) {
        const double a = light_.halfExtent[k];
        f.lo0[k] = -a;
        f.loSlope[k] = x0[k] + a - margin[k];
        f.hi0[k] = a;
        f.hiSlope[k] = x0[k] - a + margin[k];
    }
    f.invD1 = 1 / d1;
    return f;
}

bool DepthBoundsMap::CellRange(const Frustum &f, double d1, uint32_t cLo[2], uint32_t cHi[2]) const {
    const double zLo = globalMin_, zHi = std::min(globalMax_, d1);
    if (zHi < zLo) return false;
    const double ta = std::clamp(zLo * f.invD1, 0.0, 1.0), tb = std::clamp(zHi * f.invD1, 0.0, 1.0);
    for (int k = 0; k < 2; ++k) {
        const double lo = f.lo0[k] + std::min(ta * f.loSlope[k], tb * f.loSlope[k]);
        const double hi = f.hi0[k] + std::max(ta * f.hiSlope[k], tb * f.hiSlope[k]);
        const double l = (lo - lo_[k]) / cell_[k], u = (hi - lo_[k]) / cell_[k];
        if (u < 0 || l >= n_[k]) return false;
        cLo[k] = uint32_t(std::max(l, 0.0));
        cHi[k] = uint32_t(std::min(u, double(n_[k] - 1)));
    }
    return true;
}

inline bool DepthBoundsMap::CellsMeet(uint32_t c0, uint32_t c1, uint32_t n, double a, double b,
                                      const Frustum &f) const {
    // The cell must meet the frustum somewhere in the depth range [a, b]:
    // test against the bounding box of the sections at a and b (the
    // sections' edges are linear in depth, so it holds every section
    // between).
    const double ta = std::clamp(a * f.invD1, 0.0, 1.0), tb = std::clamp(b * f.invD1, 0.0, 1.0);
    for (int k = 0; k < 2; ++k) {
        const double lo = f.lo0[k] + std::min(ta * f.loSlope[k], tb * f.loSlope[k]);
        const double hi = f.hi0[k] + std::max(ta * f.hiSlope[k], tb * f.hiSlope[k]);
        const double cellLo = lo_[k] + (k == 0 ? c0 : c1) * cell_[k], cellHi = cellLo + n * cell_[k];
        if (!(cellHi >= lo && cellLo <= hi)) return false;
    }
    return true;
}

inline bool DepthBoundsMap::CellInside(uint32_t c0, uint32_t c1, double a, double b, const Frustum &f) const {
    // Inside the section at every depth in [a, b]: inside the intersection
    // of the sections at a and b (edges linear in depth).
    const double ta = std::clamp(a * f.invD1, 0.0, 1.0), tb = std::clamp(b * f.invD1, 0.0, 1.0);
    for (int k = 0; k < 2; ++k) {
        const double lo = f.lo0[k] + std::max(ta * f.loSlope[k], tb * f.loSlope[k]);
        const double hi = f.hi0[k] + std::min(ta * f.hiSlope[k], tb * f.hiSlope[k]);
        const double cellLo = lo_[k] + (k == 0 ? c0 : c1) * cell_[k], cellHi = cellLo + cell_[k];
        if (!(cellLo >= lo && cellHi <= hi)) return false;
    }
    return true;
}

template <class Skip, class Visit>
void DepthBoundsMap::ForEachRunInFrustum(const double x0[2], double d1, double ownTolerance, const double margin[2],
                                         Skip &&skip, Visit &&visit) const {
    if (depth_.empty() || !(d1 > 0)) return;
    WalkRuns(MakeFrustum(x0, d1, margin), d1, float(d1 * (1 - ownTolerance)), skip,
             [&](uint32_t, uint32_t, uint32_t, uint32_t, double a, double z) { visit(a, z); });
}

template <class Skip, class Visit>
void DepthBoundsMap::WalkRuns(const Frustum &frustum, double d1, float below, Skip &&skip, Visit &&visit) const {
    uint32_t cLo[2], cHi[2];
    if (!CellRange(frustum, d1, cLo, cHi)) return;
    for (uint32_t b1 = cLo[1] / kBlock; b1 <= cHi[1] / kBlock; ++b1)
        for (uint32_t b0 = cLo[0] / kBlock; b0 <= cHi[0] / kBlock; ++b0) {
            const size_t b = size_t(b1) * blocks_[0] + b0;
            // Empty, wholly behind the receiver, of no use to the caller, or
            // outside the frustum at every depth it holds.
            if (blockMin_[b] >= below || skip(blockMin_[b], blockMax_[b])) continue;
            if (!CellsMeet(b0 * kBlock, b1 * kBlock, kBlock, blockMin_[b], std::min<double>(blockMax_[b], below), frustum))
                continue;
            const uint32_t y0 = std::max(cLo[1], b1 * kBlock), y1 = std::min(cHi[1], b1 * kBlock + kBlock - 1);
            const uint32_t x0c = std::max(cLo[0], b0 * kBlock), x1c = std::min(cHi[0], b0 * kBlock + kBlock - 1);
            for (uint32_t c1 = y0; c1 <= y1; ++c1)
                for (uint32_t c0 = x0c; c0 <= x1c; ++c0) {
                    const uint32_t c = c1 * n_[0] + c0;
                    // Empty cells have min +inf.
                    if (cellMin_[c] >= below || skip(cellMin_[c], cellMax_[c])) continue;
                    // The cell's hull first: no run of a cell outside the
                    // frustum over its whole depth range meets it; every
                    // run of a cell inside it at every depth is in it.
                    const double top = std::min<double>(cellMax_[c], below);
                    if (!CellsMeet(c0, c1, 1, cellMin_[c], top, frustum)) continue;
                    const bool inside = CellInside(c0, c1, cellMin_[c], top, frustum);
                    // Each run of close depths on its own: a cell holding
                    // hits of two grids far apart would otherwise be tested
                    // against the frustum's sections at both depths at once,
                    // a box as wide as the light, and add the far grid's
                    // depth wherever the near one's hits are in the frustum.
                    uint32_t from = start_[c];
                    for (uint32_t r = runStart_[c]; r < runStart_[c + 1]; from = runEnd_[r], ++r) {
                        const float *first = depth_.data() + from, *last = depth_.data() + runEnd_[r];
                        if (*first >= below) break;
                        const float *end = *(last - 1) < below ? last : std::lower_bound(first, last, below);
                        const double a = *first, z = *(end - 1);  // the run's hits in front of the receiver
                        if (skip(a, z) || !(inside || CellsMeet(c0, c1, 1, a, z, frustum))) continue;
                        visit(c0, c1, from, runEnd_[r], a, z);
                    }
                }
        }
}

namespace {
// Adds [lo, hi] to sorted disjoint intervals, merging those closer than gap;
// beyond the cap, the two closest are merged.
void AddInterval(std::vector<DepthBoundsMap::Interval> *set, double lo, double hi, double gap) {
    auto &v = *set;
    auto it = std::lower_bound(v.begin(), v.end(), lo, [](const DepthBoundsMap::Interval &a, double x) { return a.hi < x; });
    // it: first interval with hi >= lo; step back over one that ends within gap.
    if (it != v.begin() && std::prev(it)->hi >= lo - gap) --it;
    auto last = it;
    while (last != v.end() && last->lo <= hi + gap) {
        lo = std::min(lo, last->lo);
        hi = std::max(hi, last->hi);
        ++last;
    }
    it = v.erase(it, last);
    v.insert(it, {lo, hi});
    if (v.size() > DepthBoundsMap::kMaxIntervals) {
        size_t best = 0;
        for (size_t i = 1; i + 1 < v.size(); ++i)
            if (v[i + 1].lo - v[i].hi < v[best + 1].lo - v[best].hi) best = i;
        v[best].hi = v[best + 1].hi;
        v.erase(v.begin() + best + 1);
    }
}

// Depths within one interval found so far add nothing.
struct IntervalSkip {
    const std::vector<DepthBoundsMap::Interval> *set;
    bool operator()(double lo, double hi) const {
        auto in = std::lower_bound(set->begin(), set->end(), lo,
                                   [](const DepthBoundsMap::Interval &v, double x) { return v.hi < x; });
        return in != set->end() && in->lo <= lo && in->hi >= hi;
    }
};
}  // namespace

bool DepthBoundsMap::Query(const double x0[2], double d1, double ownTolerance, const double margin[2],
                           double *d2min, double *d2max) const {
    double mn = INFINITY, mx = -INFINITY;
    // Depths within the bounds found so far cannot change them.
    ForEachRunInFrustum(
        x0, d1, ownTolerance, margin, [&](double lo, double hi) { return lo >= mn && hi <= mx; },
        [&](double lo, double hi) {
            mn = std::min(mn, lo);
            mx = std::max(mx, hi);
        });
    if (!(mx >= mn)) return false;
    *d2min = mn;
    *d2max = mx;
    return true;
}

void DepthBoundsMap::QueryIntervals(const double x0[2], double d1, double ownTolerance, const double margin[2],
                                    std::vector<Interval> *out) const {
    out->clear();
    // Depths within one interval found so far add nothing.
    ForEachRunInFrustum(
        x0, d1, ownTolerance, margin,
        IntervalSkip{out}, [&](double lo, double hi) { AddInterval(out, lo, hi, runGap_); });
}

DepthBoundsMap::GroupFrustum DepthBoundsMap::MakeGroupFrustum(const Receiver *receivers, size_t count) const {
    // Receiver i's section at depth z along axis k is [-a + z l_i, a + z
    // h_i], l_i = (x0 + a - m) / d1 and h_i = (x0 - a + m) / d1
    // (MakeFrustum): the union of the sections lies in [-a + z min l,
    // a + z max h], valid to the deepest receiver; their intersection holds
    // [-a + z max l, a + z min h], valid to the shallowest.
    GroupFrustum g;
    double lMin[2], lMax[2], hMin[2], hMax[2];
    for (int k = 0; k < 2; ++k) lMin[k] = hMin[k] = INFINITY, lMax[k] = hMax[k] = -INFINITY;
    for (size_t i = 0; i < count; ++i) {
        const Receiver &r = receivers[i];
        if (!(r.d1 > 0)) continue;
        ++g.valid;
        g.d1max = std::max(g.d1max, r.d1);
        g.d1min = std::min(g.d1min, r.d1);
        g.below = std::max(g.below, float(r.d1 * (1 - r.ownTolerance)));
        g.belowMin = std::min(g.belowMin, float(r.d1 * (1 - r.ownTolerance)));
        for (int k = 0; k < 2; ++k) {
            const double a = light_.halfExtent[k], l = (r.x0[k] + a - r.margin[k]) / r.d1,
                         h = (r.x0[k] - a + r.margin[k]) / r.d1;
            lMin[k] = std::min(lMin[k], l), lMax[k] = std::max(lMax[k], l);
            hMin[k] = std::min(hMin[k], h), hMax[k] = std::max(hMax[k], h);
        }
    }
    if (g.valid == 0) return g;
    for (int k = 0; k < 2; ++k) {
        const double a = light_.halfExtent[k];
        g.all.lo0[k] = g.common.lo0[k] = -a;
        g.all.hi0[k] = g.common.hi0[k] = a;
        g.all.loSlope[k] = lMin[k] * g.d1max;
        g.all.hiSlope[k] = hMax[k] * g.d1max;
        g.common.loSlope[k] = lMax[k] * g.d1min;
        g.common.hiSlope[k] = hMin[k] * g.d1min;
    }
    g.all.invD1 = 1 / g.d1max;
    g.common.invD1 = 1 / g.d1min;
    return g;
}

void DepthBoundsMap::CollectGroupRuns(const Receiver *receivers, size_t count, GroupRuns *out,
                                      bool sortForQuery) const {
    out->runs.clear();
    out->byHi.clear();
    out->sorted = false;
    out->intervals.clear();
    out->lo = INFINITY;
    out->hi = -INFINITY;
    out->any = false;
    if (depth_.empty()) return;
    const GroupFrustum g = MakeGroupFrustum(receivers, count);
    out->any = g.valid > 0;
    if (!out->any) return;
    const Frustum &all = g.all, &common = g.common;
    const double d1max = g.d1max;
    const float below = g.below, belowMin = g.belowMin;
    // A run in front of every receiver whose cell meets the intersection's
    // sections between its depths meets every receiver's (each section
    // holds the intersection's): every receiver's walk visits it whole.
    // A block, cell or run whose depths lie within one of the common
    // intervals found so far adds nothing (the intervals only grow, and the
    // other runs inside them are dropped below): skipped. Foliage at
    // 1024x1024, 1 spp: this function 16% -> 5.5% of reconstruct's profile.
    const IntervalSkip inCommonSoFar{&out->intervals};
    WalkRuns(
        all, d1max, below, inCommonSoFar,
        [&](uint32_t c0, uint32_t c1, uint32_t from, uint32_t to, double a, double z) {
            // (z, the run's last depth before the deepest receiver's
            // surface, below every receiver's: each sees the run whole.)
            if (z < belowMin && CellsMeet(c0, c1, 1, a, z, common)) {
                out->lo = std::min(out->lo, a);
                out->hi = std::max(out->hi, z);
                if (!IntervalSkip{&out->intervals}(a, z)) AddInterval(&out->intervals, a, z, runGap_);
            } else {
                out->runs.push_back({uint16_t(c0), uint16_t(c1), from, to, float(a), float(z)});
            }
        });
    // A run inside a common interval adds nothing to any receiver's bounds
    // or intervals (each holds the common ones): only the others are kept.
    const IntervalSkip inCommon{&out->intervals};
    out->runs.erase(std::remove_if(out->runs.begin(), out->runs.end(),
                                   [&](const Run &run) { return inCommon(run.lo, run.hi); }),
                    out->runs.end());
    // By lo, for Query's early exits and QueryIntervals': a receiver's scan
    // ends at the first run that starts behind its surface.
    std::sort(out->runs.begin(), out->runs.end(), [](const Run &x, const Run &y) { return x.lo < y.lo; });
    if (!sortForQuery) return;
    out->sorted = true;
    out->byHi.resize(out->runs.size());
    for (uint32_t i = 0; i < out->byHi.size(); ++i) out->byHi[i] = i;
    std::sort(out->byHi.begin(), out->byHi.end(),
              [&](uint32_t x, uint32_t y) { return out->runs[x].hi > out->runs[y].hi; });
}

// A group's run's depths in front of a receiver: [lo, z], false if none.
// hi is the run's last depth before the group's deepest surface: before
// this receiver's too, it is the last this one sees.
inline bool DepthBoundsMap::InFront(const Run &run, float below, double *z) const {
    if (!(run.lo < below)) return false;
    *z = run.hi < below ? run.hi : *(std::lower_bound(depth_.data() + run.from, depth_.data() + run.to, below) - 1);
    return true;
}

bool DepthBoundsMap::Query(const GroupRuns &group, const double x0[2], double d1, double ownTolerance,
                           const double margin[2], double *d2min, double *d2max) const {
    if (depth_.empty() || !(d1 > 0)) return false;
    const float below = float(d1 * (1 - ownTolerance));
    const Frustum frustum = MakeFrustum(x0, d1, margin);
    double mn = group.lo, mx = group.hi, z = 0;
    if (!group.sorted) {
        for (const Run &run : group.runs)
            if ((run.lo < mn || run.hi > mx) && InFront(run, below, &z) &&
                CellsMeet(run.c0, run.c1, 1, run.lo, z, frustum))
                mn = std::min(mn, double(run.lo)), mx = std::max(mx, z);
        if (!(mx >= mn)) return false;
        *d2min = mn;
        *d2max = mx;
        return true;
    }
    // The least depth: runs by lo, the first that meets the frustum (later
    // ones start deeper) ...
    for (const Run &run : group.runs) {
        if (!(run.lo < mn)) break;
        if (InFront(run, below, &z) && CellsMeet(run.c0, run.c1, 1, run.lo, z, frustum)) {
            mn = run.lo;
            break;
        }
    }
    // ... the greatest: runs by hi until they end before it (z <= hi).
    for (uint32_t index : group.byHi) {
        const Run &run = group.runs[index];
        if (!(run.hi > mx)) break;
        if (InFront(run, below, &z) && z > mx && CellsMeet(run.c0, run.c1, 1, run.lo, z, frustum)) mx = z;
    }
    if (!(mx >= mn)) return false;
    *d2min = mn;
    *d2max = mx;
    return true;
}

void DepthBoundsMap::NearFieldGroup(const Receiver *receivers, size_t count, double factor, uint8_t *near) const {
    std::fill(near, near + count, uint8_t(0));
    if (depth_.empty()) return;
    // Only receivers some hit is deep enough for: the others (grids: the
    // floor below every grid) would widen the walk to their depth.
    thread_local std::vector<Receiver> candidates;
    thread_local std::vector<uint32_t> index;
    candidates.clear();
    index.clear();
    for (size_t i = 0; i < count; ++i)
        if (receivers[i].d1 > 0 && receivers[i].d1 < factor * globalMax_) {
            candidates.push_back(receivers[i]);
            index.push_back(uint32_t(i));
        }
    if (candidates.empty()) return;
    const GroupFrustum g = MakeGroupFrustum(candidates.data(), candidates.size());
    if (g.valid == 0) return;
    const double d1min = g.d1min;
    // Depths up to hi put no receiver in its near field when even the
    // shallowest one has d1 >= factor * hi.
    thread_local std::vector<Run> runs;
    runs.clear();
    WalkRuns(
        g.all, g.d1max, g.below, [&](double, double hi) { return !(d1min < factor * hi); },
        [&](uint32_t c0, uint32_t c1, uint32_t from, uint32_t to, double a, double z) {
            runs.push_back({uint16_t(c0), uint16_t(c1), from, to, float(a), float(z)});
        });
    if (runs.empty()) return;
    // By depth, so each receiver tests only the runs that may start in
    // front of its surface and reach within its factor: lo in [d1 / factor
    // - the longest run, below). Sorted by hi, a shallow receiver among
    // deeper ones (a bar's top in a tile beside the floor) tested every
    // deeper run (grids at 1024x1024, 1 spp: 136 runs per receiver).
    std::sort(runs.begin(), runs.end(), [](const Run &x, const Run &y) { return x.lo < y.lo; });
    float longest = 0;
    for (const Run &run : runs) longest = std::max(longest, run.hi - run.lo);
    for (size_t k = 0; k < candidates.size(); ++k) {
        const Receiver &r = candidates[k];
        const size_t i = index[k];
        const float belowI = float(r.d1 * (1 - r.ownTolerance));
        const Frustum frustum = MakeFrustum(r.x0, r.d1, r.margin);
        // (With a margin for rounding: the test below decides.)
        const double from = r.d1 / factor * (1 - 1e-6) - double(longest) * (1 + 1e-6);
        auto run = std::lower_bound(runs.begin(), runs.end(), from,
                                    [](const Run &x, double v) { return double(x.lo) < v; });
        double z = 0;
        for (; run != runs.end() && run->lo < belowI; ++run)
            if (r.d1 < factor * run->hi && InFront(*run, belowI, &z) && r.d1 < factor * z &&
                CellsMeet(run->c0, run->c1, 1, run->lo, z, frustum)) {
                near[i] = 1;
                break;
            }
    }
}

bool DepthBoundsMap::AnyInFrustum(const double x0[2], double d1, double ownTolerance, const double margin[2]) const {
    bool found = false;
    ForEachRunInFrustum(
        x0, d1, ownTolerance, margin, [&](double, double) { return found; },
        [&](double, double) { found = true; });
    return found;
}

void DepthBoundsMap::EmptyFrustums(const Receiver *receivers, size_t count, const uint8_t *want,
                                   uint8_t *empty) const {
    std::fill(empty, empty + count, uint8_t(0));
    bool wanted = false;
    for (size_t i = 0; i < count; ++i) wanted |= want[i] != 0;
    if (!wanted) return;
    // A run in the intersection of the frustums (valid to the shallowest
    // receiver, in front of every receiver's surface) is in every one of
    // them; only where every receiver has a frustum.
    bool common = false;
    const GroupFrustum g = MakeGroupFrustum(receivers, count);
    if (g.valid == count && count > 0 && !depth_.empty())
        WalkRuns(
            g.common, g.d1min, g.belowMin, [&](double, double) { return common; },
            [&](uint32_t, uint32_t, uint32_t, uint32_t, double, double) { common = true; });
    if (common) return;
    for (size_t i = 0; i < count; ++i) {
        const Receiver &r = receivers[i];
        if (want[i]) empty[i] = !AnyInFrustum(r.x0, r.d1, r.ownTolerance, r.margin);
    }
}

void DepthBoundsMap::QueryIntervals(const GroupRuns &group, const double x0[2], double d1, double ownTolerance,
                                    const double margin[2], std::vector<Interval> *out) const {
    *out = group.intervals;
    if (depth_.empty() || !(d1 > 0)) return;
    const float below = float(d1 * (1 - ownTolerance));
    const Frustum frustum = MakeFrustum(x0, d1, margin);
    const IntervalSkip skip{out};
    double z = 0;
    for (const Run &run : group.runs) {
        if (!(run.lo < below)) break;  // this one and the rest start behind the receiver
        if (InFront(run, below, &z) && !skip(run.lo, z) && CellsMeet(run.c0, run.c1, 1, run.lo, z, frustum))
            AddInterval(out, run.lo, z, runGap_);
    }
}

void ClampGrazingFootprints(const Receivers &rc, std::vector<float> out[2]) {
    const uint32_t W = rc.width, H = rc.height;
    for (int k = 0; k < 2; ++k) out[k] = rc.footprint[k];
    auto larger = [&](size_t i) { return std::max(rc.footprint[0][i], rc.footprint[1][i]); };
    tbb::parallel_for(tbb::blocked_range<uint32_t>(0, H, 16), [&](const tbb::blocked_range<uint32_t> &rows) {
        for (uint32_t y = rows.begin(); y < rows.end(); ++y)
            for (uint32_t x = 0; x < W; ++x) {
                const size_t i = size_t(y) * W + x;
                if (!rc.Hit(i)) continue;
                std::array<float, 9> around;
                size_t n = 0;
                for (uint32_t yy = y > 0 ? y - 1 : 0; yy <= std::min(H - 1, y + 1); ++yy)
                    for (uint32_t xx = x > 0 ? x - 1 : 0; xx <= std::min(W - 1, x + 1); ++xx) {
                        const size_t j = size_t(yy) * W + xx;
                        if (rc.Hit(j)) around[n++] = larger(j);
                    }
                // The lower median is element (n - 1) / 2 in ascending order:
                // at least t when n - (n - 1) / 2 values are. Most pixels
                // pass this count and sort nothing.
                const float own = larger(i), t = float(own / kGrazingFootprintRatio);
                size_t atLeast = 0;
                for (size_t k = 0; k < n; ++k) atLeast += around[k] >= t;
                if (atLeast >= n - (n - 1) / 2) continue;
                std::nth_element(around.begin(), around.begin() + (n - 1) / 2, around.begin() + n);
                const double scale = kGrazingFootprintRatio * around[(n - 1) / 2] / own;
                for (int k = 0; k < 2; ++k) out[k][i] = float(rc.footprint[k][i] * scale);
            }
    });
}

}  // namespace slf
