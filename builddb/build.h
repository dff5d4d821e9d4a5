// builddb: samples -> ray database (4D coordinates, depth bounds, 2D grid
// index over (v1, v2)), as the paper's stage 2.
#pragma once

#include "raydb.h"
#include "samples.h"

namespace slf {

struct BuildOptions {
    double cellOccupancy = 8;  // target mean samples per grid cell
    uint32_t gridN1 = 0, gridN2 = 0;  // explicit grid size (0 = from occupancy)
    uint64_t shuffleSeed = 1;
};

// Records within a cell are stored in random order, so any prefix of a cell
// is a uniform subsample of it.
RayDbContent BuildRayDatabase(const SampleFile &samples, const BuildOptions &options);

}  // namespace slf
