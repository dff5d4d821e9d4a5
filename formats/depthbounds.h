// Depth bounds [d2min, d2max] of the occluders that matter to one receiver
// (METHOD.md section 6): the occluder hit points of the rays traced so far
// that lie inside the frustum from the light to the receiver's footprint.
// A uniform grid over the hits' lateral positions, each cell holding its hit
// depths sorted, so a query takes the hits below the receiver's own depth;
// it tests runs of close depths within a cell, not hits, so its bounds
// contain the exact ones
// (docs/DEPTHBOUNDS.md: the measured candidates, an exact grid and CGAL's
// and FLANN's kd-trees among them, and why this grid stays). Shared by
// sample (which receivers are in the near field and need rays of their own)
// and reconstruct (the filter's wedge), so both agree.
#pragma once

#include <cmath>
#include <cstdint>
#include <vector>

#include "light.h"
#include "raydb.h"
#include "samples.h"

namespace slf {

struct OccluderHit {
    float p0, p1;  // lateral position of the hit in the light frame
    float depth;   // its depth d2
};

// The hits of a sample file's occluded rays, or of a ray database's indexed
// (shared) rays: the same rays in both, so sample and reconstruct see the
// same bounds.
std::vector<OccluderHit> OccluderHits(const std::vector<SampleRecord> &records);
std::vector<OccluderHit> OccluderHits(const RayDatabase &db);

// The frustum from the light's bounding box (half extents a = halfExtent) to
// the receiver's box (lateral centre x0, depth d1, half-size margin): a hit
// is inside if it lies in front of the receiver's own surface,
// d2 < d1 (1 - ownTolerance) (compared in float), and within the section at
// its depth, |p_k - x0_k t| <= a_k (1 - t) + margin_k t with t = d2 / d1.
bool HitInFrustum(const Light &light, const OccluderHit &hit, const double x0[2], double d1, double ownTolerance,
                  const double margin[2]);

class DepthBoundsMap {
  public:
    DepthBoundsMap(const Light &light, const std::vector<OccluderHit> &hits);
    // margin: half-size of the receiver end of the frustum along each light
    // axis (the pixel footprint, or the filter's support). Returns false if
    // no hit lies in the frustum in front of the receiver; else bounds that
    // contain the depths of every hit that passes HitInFrustum (conservative:
    // a run of a cell's depths that meets the frustum counts whole; a whole
    // cell would take in a far layer's depth wherever a near layer's hits
    // of the same cell are in the frustum).
    bool Query(const double x0[2], double d1, double ownTolerance, const double margin[2], double *d2min,
               double *d2max) const;
    // The depths of the hits in the frustum as disjoint intervals, sorted:
    // the depth structure a receiver's occluders have (three grids give
    // three thin intervals where Query gives one wide wedge). Conservative
    // as Query, per run of close depths of a cell: the depths of every hit
    // that passes HitInFrustum lie inside them. Runs closer than a gap of
    // kRunGap of the hits' depth range are merged; at most kMaxIntervals are
    // kept (the closest merged). Empty: none in front.
    struct Interval {
        double lo, hi;
    };
    static constexpr size_t kMaxIntervals = 16;
    void QueryIntervals(const double x0[2], double d1, double ownTolerance, const double margin[2],
                        std::vector<Interval> *out) const;

    // A group of receivers queried together (a tile of pixels), for the
    // same bounds and intervals as the queries above give alone (tests:
    // DepthBounds.GroupQueriesEqualAlone) at a fraction of the cost: the
    // light's end of every frustum is the whole light, so neighbouring
    // receivers' frustums overlap almost entirely. One walk over the grid
    // finds the runs of close depths that meet the union of the group's
    // frustums; those that meet their intersection (and lie in front of
    // every receiver) are in every receiver's bounds, merged once into
    // common bounds and intervals; each receiver tests only the others.
    struct Receiver {
        double x0[2], d1, ownTolerance, margin[2];
    };
    struct Run {
        uint16_t c0, c1;     // its cell
        uint32_t from, to;   // its depths: depth_[from, to), sorted
        float lo, hi;        // their range in front of the group's deepest receiver
    };
    struct GroupRuns {
        bool any = false;                    // false: no receiver of the group had a frustum
        double lo = INFINITY, hi = -INFINITY;  // the common runs' depth range
        std::vector<Interval> intervals;     // the common runs' intervals
        std::vector<Run> runs;               // the others, by lo
        std::vector<uint32_t> byHi;          // indices into runs, by hi descending (if sorted)
        bool sorted = false;                 // byHi is there
    };
    // sortForQuery: also order the runs by hi, for Query's early exits
    // (QueryIntervals needs only the order by lo; a caller that takes its
    // bounds from the intervals' span, which are Query's bounds, skips that
    // sort).
    void CollectGroupRuns(const Receiver *receivers, size_t count, GroupRuns *out, bool sortForQuery = true) const;
    // Query and QueryIntervals of one receiver of the group. Query scans
    // every run where the group was collected unsorted.
    bool Query(const GroupRuns &group, const double x0[2], double d1, double ownTolerance, const double margin[2],
               double *d2min, double *d2max) const;
    void QueryIntervals(const GroupRuns &group, const double x0[2], double d1, double ownTolerance,
                        const double margin[2], std::vector<Interval> *out) const;
    // sample's near-field decision for a group: near[i] = 1 where receiver
    // i has d1 < factor * d2max of Query (0 also where Query finds no hit),
    // the same answer as Query gives, from one walk that skips every block,
    // cell and run too shallow to put any receiver of the group in its near
    // field (foliage at 1024x1024, 1 spp: CollectGroupRuns over the whole
    // frustums took 2.6 s of sample's 5.5-second shadow phase).
    void NearFieldGroup(const Receiver *receivers, size_t count, double factor, uint8_t *near) const;
    // Whether any hit lies in the frustum: Query's answer, stopping at the
    // first run found.
    bool AnyInFrustum(const double x0[2], double d1, double ownTolerance, const double margin[2]) const;
    // empty[i] = 1 where Query finds no hit for receiver i, for the
    // receivers with want[i] (the others get 0): first one walk, stopping at
    // the first run, over the intersection of the group's frustums (a run
    // there is in every receiver's), then AnyInFrustum for each wanted one
    // if it found none.
    void EmptyFrustums(const Receiver *receivers, size_t count, const uint8_t *want, uint8_t *empty) const;
    size_t HitCount() const { return depth_.size(); }

  private:
    Light light_;
    double lo_[2] = {0, 0}, cell_[2] = {1, 1};
    uint32_t n_[2] = {1, 1};
    double globalMin_ = -1, globalMax_ = -1;
    std::vector<uint32_t> start_;  // CSR: hits of cell c are [start_[c], start_[c+1])
    std::vector<float> depth_;     // sorted within each cell
    // Each cell's least and greatest depth (+inf, -inf if empty), and the
    // same over blocks of kBlock x kBlock cells: a query skips a block or a
    // cell whose depths lie within the bounds found so far, or behind the
    // receiver, reading two contiguous floats.
    static constexpr uint32_t kBlock = 4;
    uint32_t blocks_[2] = {1, 1};
    std::vector<float> cellMin_, cellMax_, blockMin_, blockMax_;
    // Runs of each cell's sorted depths with gaps under runGap_ (kRunGap
    // of the hits' depth range): run r of
    // cell c is depth_[runEnd_[r - 1], runEnd_[r]) for r in
    // [runStart_[c], runStart_[c + 1]) (runEnd_[-1] = start_[c]).
    // Measured at 512x512, 1 spp (README, "Depth layers"): 0.01 gave trees
    // 0.0146 and foliage 0.0129 with foliage's queries taking 16 s (every
    // hit of its canopy a run of its own); 0.1 gives 0.0159 and 0.0126 in
    // 8.7 s; 0.2 loses trees (0.0174). Grids are the same at all three.
    static constexpr double kRunGap = 0.1;
    // Merged intervals lie more than kRunGap of the depth range apart, so
    // the cap on intervals never binds and they do not depend on the order
    // the runs are added in (QueryIntervals adds a group's runs by depth,
    // a lone receiver's in walk order: the same intervals).
    static_assert(kRunGap * (kMaxIntervals - 1) >= 1, "the interval cap must never bind");
    double runGap_ = 0;
    std::vector<uint32_t> runStart_, runEnd_;
    // A query's frustum: along light axis k its section at depth z is
    // [lo0 + t loSlope, hi0 + t hiSlope], t = z / d1 in [0, 1].
    struct Frustum {
        double lo0[2], loSlope[2], hi0[2], hiSlope[2], invD1;
    };
    Frustum MakeFrustum(const double x0[2], double d1, const double margin[2]) const;
    // A group's frustums together: the box holding their union (valid to
    // the deepest receiver) and the one inside their intersection (valid to
    // the shallowest), over the receivers with d1 > 0 (valid of count).
    struct GroupFrustum {
        size_t valid = 0;
        double d1min = INFINITY, d1max = 0;
        float below = -INFINITY, belowMin = INFINITY;  // the receivers' surfaces, deepest and shallowest
        Frustum all, common;
    };
    GroupFrustum MakeGroupFrustum(const Receiver *receivers, size_t count) const;
    // The cell range a frustum's bounding box covers; false if none.
    bool CellRange(const Frustum &f, double d1, uint32_t cLo[2], uint32_t cHi[2]) const;
    // Whether cells [c0, c0 + n) x [c1, c1 + n) meet the frustum between
    // depths a and b.
    bool CellsMeet(uint32_t c0, uint32_t c1, uint32_t n, double a, double b, const Frustum &f) const;
    // Whether cell (c0, c1) lies inside the frustum at every depth in [a, b].
    bool CellInside(uint32_t c0, uint32_t c1, double a, double b, const Frustum &f) const;
    // Calls visit(lo, hi) with the depth range of each run of a cell that
    // meets the frustum in front of the receiver, in cell order; skip(lo,
    // hi) true prunes a block, a cell or a run by its depth range (Query:
    // within the bounds so far; QueryIntervals: within one interval).
    template <class Skip, class Visit>
    void ForEachRunInFrustum(const double x0[2], double d1, double ownTolerance, const double margin[2], Skip &&skip,
                             Visit &&visit) const;
    // The same walk for any frustum valid up to depth d1, with the hits in
    // front of `below`; visit(c0, c1, from, to, lo, hi) also gets the run.
    template <class Skip, class Visit>
    void WalkRuns(const Frustum &frustum, double d1, float below, Skip &&skip, Visit &&visit) const;
    // A group's run's depths in front of a receiver (below: its surface):
    // [run.lo, z]; false if none.
    bool InFront(const Run &run, float below, double *z) const;
};

// Hits within this relative distance in front of the receiver's depth are
// taken to be the receiver's own surface, neither an occluder nor a block:
// coplanar faces (the tops of a grid's bars) when the receiver faces the
// light, else only float rounding (a bar's side face is blocked by its top).
double OwnSurfaceTolerance(const Light &light, Vec3 receiverNormal);

// The margin both stages use for a pixel's frustum: the pixel and its
// neighbours (a dilation that keeps bounds from jumping between pixels).
inline double PixelFrustumMargin(double footprint) { return 2 * footprint; }

// The footprints both stages size a pixel's frustum and filter from: the
// receivers' own (RECEIVERS.md section 2), except where one's larger
// component is more than kGrazingFootprintRatio times the median of that
// over the receivers of its 3x3 neighbourhood (itself included; of an even
// count the lower): both components are then scaled down to that. The
// tangent plane of a small facet seen nearly edge-on stretches its pixel
// far beyond the facet (complex at 512x512: a footprint of 1.56 among
// neighbours' 0.03, whose pixel filter took in a shadow 0.8 away from a lit
// receiver: 0.889 for 1); a surface that is grazing over many pixels has
// neighbours as large, and keeps its own. out[k] has one value per pixel
// (rc.footprint[k]'s where nothing is clamped).
constexpr double kGrazingFootprintRatio = 4;
struct Receivers;
void ClampGrazingFootprints(const Receivers &rc, std::vector<float> out[2]);

}  // namespace slf
