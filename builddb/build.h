// builddb: samples -> ray database (4D coordinates, global depth bounds,
// each pixel's own rays), as the paper's stage 2 without its grid index:
// reconstruct builds the index its filters need (formats/RAYDB.md 7).
#pragma once

#include "raydb.h"
#include "samples.h"

namespace slf {

struct BuildOptions {
    // Rays per pixel that every filter gathers (the indexed records); a
    // pixel's further rays (extra near-field rays) serve only its own Monte
    // Carlo estimate. 0: the median count over pixels with rays.
    uint32_t indexedPerPixel = 0;
};

// Records: each pixel's first indexedPerPixel rays in sample file order,
// then the others in sample file order; the sample file's own-ray tallies
// as they are. Deterministic: the database is a
// function of the sample file and the options.
RayDbContent BuildRayDatabase(const SampleFile &samples, const BuildOptions &options);

}  // namespace slf
