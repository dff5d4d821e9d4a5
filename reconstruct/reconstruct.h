// Per-pixel reconstruction of the visible light fraction V and the shaded
// image from a ray database and the receivers G-buffer.
#pragma once

#include <vector>

#include "exr.h"
#include "filter.h"
#include "raydb.h"

namespace slf {

// Failure detection (METHOD.md's wedge assumption can fail: the paper's
// Fig. 18). A filtered pixel with at least minRays rays of its own (a probe,
// sample --probe-spacing) tests the filter against its own Monte Carlo
// estimate; where they differ by more than max(threshold, zScore standard
// errors), every pixel within radius pixels is suspect, and a suspect pixel
// with minRays own rays of its own (sample --refine) uses them instead.
struct DetectParams {
    uint32_t radius = 16;  // 0: no detection
    uint32_t minRays = 16;
    double threshold = 0.1, zScore = 3;
};

struct ReconstructStats {
    uint64_t pixels = 0, filtered = 0, nearField = 0, fallbacks = 0, unlit = 0;
    uint64_t probes = 0, flagged = 0, suspect = 0, routed = 0;
    // visited: candidates the filters evaluated; inside: those with weight;
    // read: records the tiles copied out of the database.
    uint64_t visited = 0, inside = 0, read = 0;
    // Filters evaluated from plane tables (planesplat.h), and the tables.
    uint64_t tableFilters = 0, tables = 0;
    double raysPerPixel = 0;     // rays per receiver in the grid
    uint64_t maxCandidates = 0;  // the cap used (FilterParams::maxCandidates resolved)
    double bandlimit = 0;        // the light bandlimit used (FilterParams::bandlimit resolved)
    double maxRadius = 0;        // the cap on the filter half-width used, in pixels
    uint64_t minSamples = 0;     // the fewest samples per filter used
    GatherGrid grid;          // the gather index (GatherContext)
    uint64_t gridHints = 0;   // filters it was sized for
    double seconds = 0;
};

struct ReconstructOutput {
    std::vector<float> V, R, G, B, A;
    // Diagnostics: samples inside the filter, records visited, primalScale
    // (min over axes), depth bounds used, blend weight, own-sample count.
    std::vector<float> samples, visited, primalScale, d2min, d2max, blend, own;
    // Failure detection: 1 where the pixel is suspect, and where its own
    // Monte Carlo estimate replaced the filter.
    std::vector<float> suspect, routed;
    // The factor each pixel's light bandlimit was divided by to reach
    // FilterParams::minSamples (1: not widened).
    std::vector<float> widened;
    // Depth layers filtered (1: one filter; 0: none ran).
    std::vector<float> layers;
};

// Fails if the database and the receivers do not describe the same image
// and light.
void CheckCompatible(const RayDatabase &db, const Receivers &rc, const std::string &dbName,
                     const std::string &rcName);

ReconstructOutput Reconstruct(const RayDatabase &db, const Receivers &rc, const FilterParams &params,
                              const DetectParams &detect, ReconstructStats *stats);

}  // namespace slf
