// Depth bounds [d2min, d2max] of the occluders that matter to one receiver
// (METHOD.md section 6): the occluder hit points of the rays traced so far
// that lie inside the frustum from the light to the receiver's footprint.
// A uniform grid over the hits' lateral positions, each cell holding its hit
// depths sorted, so a query takes the hits below the receiver's own depth;
// it tests cells, not hits, so its bounds contain the exact ones
// (docs/DEPTHBOUNDS.md: the measured candidates, an exact grid and CGAL's
// and FLANN's kd-trees among them, and why this grid stays). Shared by
// sample (which receivers are in the near field and need rays of their own)
// and reconstruct (the filter's wedge), so both agree.
#pragma once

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
    // a cell that meets the frustum counts whole).
    bool Query(const double x0[2], double d1, double ownTolerance, const double margin[2], double *d2min,
               double *d2max) const;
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
};

// Hits within this relative distance in front of the receiver's depth are
// taken to be the receiver's own surface, neither an occluder nor a block:
// coplanar faces (the tops of a grid's bars) when the receiver faces the
// light, else only float rounding (a bar's side face is blocked by its top).
double OwnSurfaceTolerance(const Light &light, Vec3 receiverNormal);

// The margin both stages use for a pixel's frustum: the pixel and its
// neighbours (a dilation that keeps bounds from jumping between pixels).
inline double PixelFrustumMargin(double footprint) { return 2 * footprint; }

}  // namespace slf
