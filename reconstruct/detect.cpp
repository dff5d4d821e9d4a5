#include "detect.h"

#include <algorithm>
#include <cmath>

namespace slf {

bool HasExtraRays(const RayDatabase &db, uint32_t pixel) {
    if (db.Tally(pixel)) return true;
    const uint64_t indexed = db.Header().indexedCount;
    for (const uint32_t *it = db.OwnBegin(pixel); it != db.OwnEnd(pixel); ++it)
        if (*it >= indexed) return true;
    return false;
}

uint64_t OwnRayCount(const RayDatabase &db, uint32_t pixel) {
    const OwnTally *t = db.Tally(pixel);
    return uint64_t(db.OwnEnd(pixel) - db.OwnBegin(pixel)) + (t ? t->rays : 0);
}

DetectStats DetectFailures(const Receivers &rc, const DetectParams &detect, const std::vector<uint8_t> &filtered,
                           const std::vector<double> &ownV, const std::vector<float> &own, std::vector<float> *V,
                           std::vector<float> *suspect, std::vector<float> *routed) {
    const uint32_t W = rc.width, H = rc.height;
    const int64_t R = detect.radius;
    uint64_t probes = 0, flagged = 0, suspects = 0, routedCount = 0;
    // Only pixels that cast rays beyond the grid's share are probes
    // (HasExtraRays), so at any --spp without probes nothing is tested. A z
    // threshold growing with the probe count (sqrt(2 ln N), the largest of N
    // normal deviations) was tried: on slits the refined pass, where every
    // refined pixel is a probe, then flagged too few (128x128: RMSE 0.078
    // after refinement against 0.050 at z = 3), so z stays fixed.
    const double z = detect.zScore;
    for (uint32_t y = 0; y < H; ++y)
        for (uint32_t x = 0; x < W; ++x) {
            const size_t i = size_t(y) * W + x;
            if (!filtered[i] || ownV[i] < 0 || own[i] < detect.minRays) continue;
            ++probes;
            const double f = (*V)[i], m = ownV[i], n = own[i];
            // Binomial standard error of the probe's estimate, never below
            // that of one ray in n (so V = 0 or 1 on both sides is no proof).
            const double se = std::sqrt(std::max({f * (1 - f), m * (1 - m), 1.0 / n}) / n);
            if (std::fabs(m - f) <= std::max(detect.threshold, z * se)) continue;
            ++flagged;
            for (int64_t yy = std::max<int64_t>(0, y - R); yy <= std::min<int64_t>(H - 1, y + R); ++yy)
                for (int64_t xx = std::max<int64_t>(0, x - R); xx <= std::min<int64_t>(W - 1, x + R); ++xx)
                    (*suspect)[size_t(yy) * W + size_t(xx)] = 1;
        }
    for (size_t i = 0; i < V->size(); ++i) {
        if (!(*suspect)[i] || !rc.Hit(i)) continue;
        ++suspects;
        if (!filtered[i] || ownV[i] < 0 || own[i] < detect.minRays) continue;
        ++routedCount;
        (*routed)[i] = 1;
        (*V)[i] = float(ownV[i]);
    }
    return {probes, flagged, suspects, routedCount};
}

}  // namespace slf
