// Failure detection (METHOD.md's wedge assumption can fail: the paper's
// Fig. 18). A filtered pixel with at least minRays rays of its own beyond
// its share of the database (a probe, sample --probe-spacing) tests the
// filter against its own Monte Carlo estimate; where they differ by more
// than max(threshold, zScore standard errors), every pixel within radius
// pixels is suspect, and a suspect pixel with minRays own rays (sample
// --refine) uses them instead of the filter.
#pragma once

#include <cstdint>
#include <vector>

#include "exr.h"
#include "raydb.h"

namespace slf {

struct DetectParams {
    uint32_t radius = 16;  // 0: no detection
    uint32_t minRays = 16;
    double threshold = 0.1, zScore = 3;
};

struct DetectStats {
    uint64_t probes = 0, flagged = 0, suspect = 0, routed = 0;
};

// Whether a pixel cast rays beyond its share of the database (builddb's
// --indexed-per-pixel): a probe or a refined pixel. Only such a pixel tests
// the filter or replaces it: at 16 rays per pixel every pixel has 16 rays
// of its own, all filtered, and none of them was cast to check the filter.
bool HasExtraRays(const RayDatabase &db, uint32_t pixel);
// All the rays a pixel cast: its records and its tally's rays.
uint64_t OwnRayCount(const RayDatabase &db, uint32_t pixel);

// After every pixel has its V: flags the probes (filtered[i], ownV[i] >= 0:
// its own estimate, own[i] its rays) that disagree with V, marks the pixels
// around them suspect (*suspect = 1) and replaces V by ownV where a suspect
// pixel has enough rays of its own (*routed = 1).
DetectStats DetectFailures(const Receivers &rc, const DetectParams &detect, const std::vector<uint8_t> &filtered,
                           const std::vector<double> &ownV, const std::vector<float> &own, std::vector<float> *V,
                           std::vector<float> *suspect, std::vector<float> *routed);

}  // namespace slf
