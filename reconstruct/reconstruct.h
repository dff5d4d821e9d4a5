// Per-pixel reconstruction of the visible light fraction V and the shaded
// image from a ray database and the receivers G-buffer: per tile of pixels,
// steps 1-2 (pixelplan.h: bounds, filter shape, depth layers), 3 (the
// gather: tilegather.h, gatherindex.h, estimator.h, planesplat.h) and 4 (the
// near field: nearfield.h), then failure detection over the image
// (detect.h) and the shading.
#pragma once

#include <vector>

#include "detect.h"
#include "exr.h"
#include "gatherindex.h"
#include "pixelplan.h"
#include "raydb.h"

namespace slf {

struct ReconstructStats {
    uint64_t pixels = 0, filtered = 0, nearField = 0, fallbacks = 0, unlit = 0;
    uint64_t contradicted = 0;  // near-field pixels whose own rays contradicted their filter
    uint64_t interpolated = 0;  // filtered pixels interpolated on the lattice (lattice.h), of filtered
    DetectStats detect;  // failure detection
    // visited: candidates the filters evaluated; inside: those with weight;
    // read: records the tiles copied out of the database.
    uint64_t visited = 0, inside = 0, read = 0;
    // Filters evaluated from plane tables (planesplat.h), and the tables.
    uint64_t tableFilters = 0, tables = 0;
    double raysPerPixel = 0;     // indexed rays per receiver
    // The parameters used: the caller's with the automatic ones resolved.
    ReconstructParams params;
    // --filter axis-aligned: Mehta et al.'s mu used, and the mean rays per
    // pixel their formula asks for over receivers with occluders.
    double axisAlignedMu = 0, meanRaysWanted = 0;
    GatherGrid grid;          // the gather index (GatherContext)
    uint64_t gridHints = 0;   // filters it was sized for
    double seconds = 0;
};

// The pixels whose filter was evaluated: the filtered ones the lattice did
// not interpolate, and the near field's (blended).
inline uint64_t FiltersEvaluated(const ReconstructStats &st) { return st.filtered - st.interpolated + st.nearField; }

struct ReconstructOutput {
    std::vector<float> V, R, G, B, A;
    // Diagnostics: samples inside the filter, records visited, primalScale
    // (min over axes), depth bounds used, blend weight, own-sample count.
    std::vector<float> samples, visited, primalScale, d2min, d2max, blend, own;
    // Failure detection: 1 where the pixel is suspect, and where its own
    // Monte Carlo estimate replaced the filter.
    std::vector<float> suspect, routed;
    // The factor each pixel's light bandlimit was divided by to reach
    // GatherParams::minSamples (1: not widened).
    std::vector<float> widened;
    // Depth layers filtered (1: one filter; 0: none ran).
    std::vector<float> layers;
    // 1 where V was interpolated from the lattice (lattice.h), not filtered.
    std::vector<float> interpolated;
    // --filter axis-aligned: the rays per pixel Mehta et al.'s formula asks
    // for (what sample --rays-from gives each pixel), and the Gaussian's
    // deviation in footprints along e1.
    std::vector<float> raysWanted, beta;
};

// Fails if the database and the receivers do not describe the same image
// and light, or (pairChecks) fail the checks of formats/consistency.h.
void CheckCompatible(const RayDatabase &db, const Receivers &rc, const std::string &dbName,
                     const std::string &rcName, bool pairChecks = true);

ReconstructOutput Reconstruct(const RayDatabase &db, const Receivers &rc, const ReconstructParams &params,
                              const DetectParams &detect, ReconstructStats *stats);

}  // namespace slf
