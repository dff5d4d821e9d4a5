// Per-pixel reconstruction of the visible light fraction V and the shaded
// image from a ray database and the receivers G-buffer.
#pragma once

#include <vector>

#include "exr.h"
#include "filter.h"
#include "raydb.h"

namespace slf {

struct ReconstructStats {
    uint64_t pixels = 0, filtered = 0, nearField = 0, fallbacks = 0, unlit = 0;
    uint64_t visited = 0, inside = 0;
    double seconds = 0;
};

struct ReconstructOutput {
    std::vector<float> V, R, G, B, A;
    // Diagnostics: samples inside the filter, records visited, primalScale
    // (min over axes), depth bounds used, blend weight, own-sample count.
    std::vector<float> samples, visited, primalScale, d2min, d2max, blend, own;
};

// Fails if the database and the receivers do not describe the same image
// and light.
void CheckCompatible(const RayDatabase &db, const Receivers &rc, const std::string &dbName,
                     const std::string &rcName);

ReconstructOutput Reconstruct(const RayDatabase &db, const Receivers &rc, const FilterParams &params,
                              ReconstructStats *stats);

}  // namespace slf
