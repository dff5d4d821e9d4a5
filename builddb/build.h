// builddb: samples -> ray database (4D coordinates, depth bounds, grid
// index), as the paper's stage 2.
#pragma once

#include "raydb.h"
#include "samples.h"

namespace slf {

struct BuildOptions {
    double cellOccupancy = 2;  // target mean samples per grid cell
    uint32_t gridN1 = 0, gridN2 = 0;  // explicit v grid size (0 = from occupancy)
    uint32_t lightN1 = 0, lightN2 = 0;  // explicit light cells (0 = from the sample count)
    uint64_t shuffleSeed = 1;
    // Rays per pixel that go into the grid; a pixel's further rays (extra
    // near-field rays) serve only its own Monte Carlo estimate. 0: the median
    // count over pixels with rays.
    uint32_t indexedPerPixel = 0;
};

// Records within a cell are stored in random order, so any prefix of a cell
// is a uniform subsample of it.
RayDbContent BuildRayDatabase(const SampleFile &samples, const BuildOptions &options);

}  // namespace slf
