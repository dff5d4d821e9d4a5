// Embree ray tracing for the sampler: camera rays to find each pixel's
// receiver, and shadow rays between receivers and the light.
#pragma once

#include <cstdint>
#include <vector>

#include "exr.h"
#include "samples.h"
#include "scene.h"

struct RTCDeviceTy;
struct RTCSceneTy;

namespace slf {

// The receivers as the G-buffer stores them (float) and, for tracing shadow
// rays, their positions in double: a float position far from the origin can
// fall below its own surface.
struct TracedReceivers {
    Receivers gbuffer;
    std::vector<Vec3> position;  // world, double; meaningful where gbuffer.Hit(i)
};

class Tracer {
  public:
    // Embree's BVH build quality: high (spatial splits) traces a few per
    // cent faster and costs more to build (BvhQualityFor).
    enum class BvhQuality { Medium, High };
    explicit Tracer(const Scene &scene, BvhQuality quality = BvhQuality::High);
    ~Tracer();
    Tracer(const Tracer &) = delete;
    Tracer &operator=(const Tracer &) = delete;

    // One camera ray through each pixel centre: position, normal (facing the
    // camera), albedo and footprint along the light axes.
    TracedReceivers TraceReceivers(const Camera &camera, const Light &light) const;

    // Parameter t in (0, tfar] of the closest hit on org + t dir, or -1.
    double ClosestHit(Vec3 org, Vec3 dir, double tfar) const;
    bool Occluded(Vec3 org, Vec3 dir, double tfar) const;

    // Receiver point moved off its surface along the normal, so shadow rays
    // do not hit the receiver itself. Scale-relative.
    Vec3 Offset(Vec3 p, Vec3 n) const;
    double SceneScale() const { return sceneScale_; }

  private:
    RTCDeviceTy *device_ = nullptr;
    RTCSceneTy *scene_ = nullptr;
    std::vector<Vec3> albedo_;  // per geometry ID
    Vec3 origin_;               // world position of the traced frame's origin: the scene's centre
    double sceneScale_ = 1;
};

// The build quality worth its time for about `rays` rays through a scene of
// `triangles`: high only past 64 rays per triangle. Measured at 512x512
// (the same rays blocked either way; foliage's sample files identical,
// complex's hit depths within 3e-6 of d1 at 2,321 of 3.09 million rays,
// its RMSE the same to five digits): foliage (1.2
// million triangles) builds in 0.70-0.86 s at medium, 2.05-2.61 s at high,
// and traces within 2% of high's speed; complex (395,000) 0.22 against
// 0.36 s, tracing 6-9% slower (`--mc 256`: 5.8-6.0 against 6.2-6.5
// Mrays/s).
Tracer::BvhQuality BvhQualityFor(double rays, size_t triangles);

struct SampleStats {
    uint64_t shadowRays = 0, nearFieldPixels = 0, extraRays = 0, probePixels = 0, refinedPixels = 0;
    uint64_t evidencePixels = 0, evidenceBlocked = 0;  // lit without evidence; of them, found blocked
    uint64_t adaptivePixels = 0;  // pixels given more rays by SparseOptions::raysWanted
    bool tallied = false;         // own rays written as tallies (SparseOptions::ownRays)
    double seconds = 0;
    // Of which (TraceSparseSamples): the shared rays, the depth bounds map
    // over their hits, the near-field decision, the pixels' own rays.
    double sharedSeconds = 0, mapSeconds = 0, nearSeconds = 0, ownSeconds = 0;
};

struct SparseOptions {
    double spp = 1;           // rays per pixel, fractional allowed
    uint32_t nearSpp = 32;    // rays of their own for near-field pixels
    double nearFactor = 1.1;  // near field: d1 < nearFactor * d2max of the receiver's frustum
    // Lit without evidence: a receiver whose light frustum holds no hit of
    // the shared rays while a shared ray of a neighbouring pixel (3 x 3) was
    // blocked, or a neighbouring pixel is no receiver that casts rays (the
    // sky beside a silhouette), gets evidenceSpp rays of its own; if one of
    // them is blocked, nearSpp (a small occluder the shared rays missed).
    // 0: none.
    uint32_t evidenceSpp = 16;
    uint32_t seed = 1;
    // Probes (failure detection, reconstruct's --detect-radius): every
    // probeSpacing-th pixel along x and y (0: none) gets probeSpp rays of
    // its own, so reconstruct can test the filter against them.
    uint32_t probeSpacing = 0, probeSpp = 64;
    // Refinement: pixels marked here (reconstruct's diag.suspect) get
    // nearSpp rays of their own, which reconstruct then uses instead of the
    // filter. Empty: none.
    std::vector<uint8_t> refine;
    // Adaptive rays (reconstruct --filter axis-aligned's diag.raysWanted):
    // each pixel's rays in all (shared ones included), at least. Empty:
    // none. Every other count here is of a pixel's own rays, traced after
    // its shared ones.
    std::vector<uint32_t> raysWanted;
    // How a pixel's own rays (all of the above) are written: as records, or
    // counted in one tally per pixel (SAMPLES.md 2.6), traced as occlusion
    // rays (no nearest hit needed). Auto: tallies, unless builddb's
    // default K (the median count) would make some of them indexed records,
    // gathered by every filter (TraceSparseSamples).
    enum class OwnRays { Auto, Tally, Records } ownRays = OwnRays::Auto;
};

// The sparse shadow rays of every receiver, stratified across pixels; rays
// go from the light point to the receiver so d2 is the hit nearest the light.
// The records by image row (each in pixel order: the file's records are
// the rows one after another); own rays counted instead of recorded go to
// *tallies (ascending pixel).
std::vector<std::vector<SampleRecord>> TraceSparseSamples(const Tracer &tracer, const TracedReceivers &receivers,
                                                          const SparseOptions &options, SampleStats *stats,
                                                          std::vector<OwnTally> *tallies);

// Stratified Monte Carlo estimate of the light-weighted visible fraction V
// with n rays per pixel (each pixel its own scrambled (0,2)-net).
std::vector<float> TraceMonteCarlo(const Tracer &tracer, const TracedReceivers &receivers, uint32_t n, uint32_t seed,
                                   SampleStats *stats);

}  // namespace slf
