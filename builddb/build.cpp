#include "build.h"

#include <algorithm>
#include <cmath>

namespace slf {

RayDbContent BuildRayDatabase(const SampleFile &sf, const BuildOptions &opt) {
    const SampleFileHeader &sh = sf.header;
    if (sf.records.size() >= (uint64_t(1) << 32)) Fail("too many samples (%zu) for one ray database (limit 2^32 - 1)", sf.records.size());
    RayDbContent db;
    RayDbHeader &h = db.header;
    h.width = sh.width;
    h.height = sh.height;
    h.light = sh.light;
    h.count = sf.records.size();

    // The indexed rays: each pixel's first K in file order (the sampler
    // writes a pixel's share of the image-wide stratified set first).
    const uint64_t pixels = uint64_t(h.width) * h.height;
    std::vector<uint32_t> perPixel(pixels, 0);
    for (const SampleRecord &s : sf.records) ++perPixel[s.pixel];
    uint32_t K = opt.indexedPerPixel;
    if (K == 0) {
        std::vector<uint32_t> counts;
        for (uint32_t c : perPixel)
            if (c) counts.push_back(c);
        K = 1;
        if (!counts.empty()) {
            std::nth_element(counts.begin(), counts.begin() + counts.size() / 2, counts.end());
            K = counts[counts.size() / 2];
        }
    }
    uint64_t indexedCount = 0;
    for (uint32_t c : perPixel) indexedCount += std::min(c, K);
    h.indexedCount = indexedCount;

    // Record order: indexed rays, then own-only ones, each in file order.
    std::vector<uint32_t> position(sf.records.size());  // sample index -> record index
    {
        std::vector<uint32_t> seen(pixels, 0);
        uint64_t head = 0, tail = indexedCount;
        for (size_t i = 0; i < sf.records.size(); ++i)
            position[i] = uint32_t(seen[sf.records[i].pixel]++ < K ? head++ : tail++);
    }

    // 4D coordinates (METHOD.md section 1) in double, stored as float.
    db.records.resize(sf.records.size());
    double d2lo = INFINITY, d2hi = -INFINITY;
    for (size_t i = 0; i < sf.records.size(); ++i) {
        const SampleRecord &s = sf.records[i];
        RayRecord &r = db.records[position[i]];
        double v1 = RayV(s.x1, s.y1, s.d1), v2 = RayV(s.x2, s.y2, s.d1);
        if (!std::isfinite(float(v1)) || !std::isfinite(float(v2)))
            Fail("sample %zu: ray direction overflows float (receiver depth %g too small)", i, s.d1);
        r.v1 = float(v1);
        r.v2 = float(v2);
        r.y1 = s.y1;
        r.y2 = s.y2;
        r.d2 = s.d2;
        r.d1 = s.d1;
        // A hit at the receiver's own depth is no occluder (SAMPLES.md 4).
        if (IsOccluderHit(s.d2, s.d1)) {
            d2lo = std::min(d2lo, double(s.d2));
            d2hi = std::max(d2hi, double(s.d2));
        }
    }
    if (std::isfinite(d2lo)) {
        h.d2min = d2lo;
        h.d2max = d2hi;
    }

    // Own samples of each pixel, for the near-field Monte Carlo estimate.
    db.pixelStart.assign(pixels + 1, 0);
    for (uint64_t p = 0; p < pixels; ++p) db.pixelStart[p + 1] = db.pixelStart[p] + perPixel[p];
    std::vector<uint64_t> fill(db.pixelStart.begin(), db.pixelStart.end() - 1);
    db.ownIndex.resize(sf.records.size());
    for (size_t i = 0; i < sf.records.size(); ++i) db.ownIndex[fill[sf.records[i].pixel]++] = position[i];
    // Tallied own-only rays pass through as they are: only their own pixel's
    // estimate uses them (SAMPLES.md 2.6).
    db.tallies = sf.tallies;
    return db;
}

}  // namespace slf
