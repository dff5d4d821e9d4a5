#include "build.h"

#include <algorithm>
#include <cmath>

namespace slf {

namespace {
uint64_t SplitMix(uint64_t &state) {
    uint64_t z = (state += 0x9e3779b97f4a7c15ull);
    z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ull;
    z = (z ^ (z >> 27)) * 0x94d049bb133111ebull;
    return z ^ (z >> 31);
}
}  // namespace

RayDbContent BuildRayDatabase(const SampleFile &sf, const BuildOptions &opt) {
    const SampleFileHeader &sh = sf.header;
    if (sf.records.size() >= (uint64_t(1) << 32)) Fail("too many samples (%zu) for one ray database (limit 2^32 - 1)", sf.records.size());
    RayDbContent db;
    RayDbHeader &h = db.header;
    h.width = sh.width;
    h.height = sh.height;
    h.light = sh.light;
    h.count = sf.records.size();

    // 4D coordinates (METHOD.md section 1) in double, stored as float.
    std::vector<RayRecord> rays(sf.records.size());
    double v1lo = INFINITY, v1hi = -INFINITY, v2lo = INFINITY, v2hi = -INFINITY;
    double d2lo = INFINITY, d2hi = -INFINITY;
    for (size_t i = 0; i < sf.records.size(); ++i) {
        const SampleRecord &s = sf.records[i];
        RayRecord &r = rays[i];
        double v1 = RayV(s.x1, s.y1, s.d1), v2 = RayV(s.x2, s.y2, s.d1);
        if (!std::isfinite(float(v1)) || !std::isfinite(float(v2)))
            Fail("sample %zu: ray direction overflows float (receiver depth %g too small)", i, s.d1);
        r.v1 = float(v1);
        r.v2 = float(v2);
        r.y1 = s.y1;
        r.y2 = s.y2;
        r.d2 = s.d2;
        r.d1 = s.d1;
        v1lo = std::min(v1lo, double(r.v1));
        v1hi = std::max(v1hi, double(r.v1));
        v2lo = std::min(v2lo, double(r.v2));
        v2hi = std::max(v2hi, double(r.v2));
        if (s.d2 >= 0) {
            d2lo = std::min(d2lo, double(s.d2));
            d2hi = std::max(d2hi, double(s.d2));
        }
    }
    if (std::isfinite(d2lo)) {
        h.d2min = d2lo;
        h.d2max = d2hi;
    }
    if (rays.empty()) v1lo = v2lo = 0, v1hi = v2hi = 1;
    // Pad the bounds so every record falls strictly inside.
    auto pad = [](double &lo, double &hi) {
        double span = hi - lo, mag = std::max(std::fabs(lo), std::fabs(hi));
        double p = std::max(span * 1e-6, mag * 1e-6 + 1e-12);
        lo -= p;
        hi += p;
    };
    pad(v1lo, v1hi);
    pad(v2lo, v2hi);
    h.v1min = v1lo;
    h.v1max = v1hi;
    h.v2min = v2lo;
    h.v2max = v2hi;

    // Which rays go into the grid: each pixel's first K in file order (the
    // sampler writes a pixel's share of the image-wide stratified set first).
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
    std::vector<bool> indexed(rays.size());
    {
        std::vector<uint32_t> seen(pixels, 0);
        for (size_t i = 0; i < rays.size(); ++i) indexed[i] = seen[sf.records[i].pixel]++ < K;
    }
    uint64_t indexedCount = 0;
    for (bool b : indexed) indexedCount += b;
    h.indexedCount = indexedCount;

    // Light cells: a filter's rays from one light cell [y_lo, y_hi] reach
    // depth d1 within the filter only for v in a window of width
    // (filter width + y_hi - y_lo) / d1, so splitting the light narrows the v
    // range each query visits (one light cell is the paper's 2D grid).
    if (opt.lightN1 && opt.lightN2) {
        h.lightN1 = opt.lightN1;
        h.lightN2 = opt.lightN2;
    } else {
        const uint64_t n = indexedCount;
        const uint32_t side = n >= 65536 ? 8 : n >= 4096 ? 4 : n >= 256 ? 2 : 1;
        h.lightN1 = h.lightN2 = side;
    }
    // v grid: about cellOccupancy samples per cell, cells shaped like the
    // light (a query spans about one light cell over d1 in each v).
    if (opt.gridN1 && opt.gridN2) {
        h.gridN1 = opt.gridN1;
        h.gridN2 = opt.gridN2;
    } else {
        double cells = std::max(1.0, double(indexedCount) / std::max(opt.cellOccupancy, 1e-3) /
                                         (double(h.lightN1) * h.lightN2));
        double r1 = (v1hi - v1lo) / h.light.Diameter(0), r2 = (v2hi - v2lo) / h.light.Diameter(1);
        double ratio = std::clamp(r1 / std::max(r2, 1e-300), 1e-6, 1e6);
        double n1 = std::sqrt(cells * ratio), n2 = cells / std::max(n1, 1.0);
        h.gridN1 = uint32_t(std::clamp(std::round(n1), 1.0, double(kRayDbMaxGridSide)));
        h.gridN2 = uint32_t(std::clamp(std::round(n2), 1.0, double(kRayDbMaxGridSide)));
    }
    const uint64_t cells = h.CellCount();
    if (cells > kRayDbMaxCells) Fail("grid of %llu cells exceeds the limit %llu", (unsigned long long)cells, (unsigned long long)kRayDbMaxCells);

    // Counting sort of the indexed rays by cell, then shuffle each cell; the
    // own-only rays follow in file order.
    std::vector<uint64_t> cellOf(rays.size());
    db.cellStart.assign(cells + 1, 0);
    for (size_t i = 0; i < rays.size(); ++i) {
        if (!indexed[i]) continue;
        const RayRecord &r = rays[i];
        uint64_t c = h.Cell(GridCell(r.v1, h.v1min, h.v1max, h.gridN1), GridCell(r.v2, h.v2min, h.v2max, h.gridN2),
                            GridCell(r.y1, -h.light.halfExtent[0], h.light.halfExtent[0], h.lightN1),
                            GridCell(r.y2, -h.light.halfExtent[1], h.light.halfExtent[1], h.lightN2));
        cellOf[i] = c;
        ++db.cellStart[c + 1];
    }
    for (uint64_t c = 0; c < cells; ++c) db.cellStart[c + 1] += db.cellStart[c];
    std::vector<uint64_t> cursor(db.cellStart.begin(), db.cellStart.end() - 1);
    std::vector<uint32_t> order(rays.size());  // sorted position -> sample index
    uint64_t tail = indexedCount;
    for (size_t i = 0; i < rays.size(); ++i) order[indexed[i] ? cursor[cellOf[i]]++ : tail++] = uint32_t(i);
    uint64_t rng = opt.shuffleSeed;
    for (uint64_t c = 0; c < cells; ++c) {
        uint64_t b = db.cellStart[c], e = db.cellStart[c + 1];
        for (uint64_t k = e; k > b + 1; --k) std::swap(order[k - 1], order[b + SplitMix(rng) % (k - b)]);
    }
    db.records.resize(rays.size());
    std::vector<uint32_t> position(rays.size());  // sample index -> sorted position
    for (size_t k = 0; k < order.size(); ++k) {
        db.records[k] = rays[order[k]];
        position[order[k]] = uint32_t(k);
    }

    // Own samples of each pixel, for the near-field Monte Carlo estimate.
    db.pixelStart.assign(pixels + 1, 0);
    for (const SampleRecord &s : sf.records) ++db.pixelStart[s.pixel + 1];
    for (uint64_t p = 0; p < pixels; ++p) db.pixelStart[p + 1] += db.pixelStart[p];
    std::vector<uint64_t> fill(db.pixelStart.begin(), db.pixelStart.end() - 1);
    db.ownIndex.resize(rays.size());
    for (size_t i = 0; i < sf.records.size(); ++i) db.ownIndex[fill[sf.records[i].pixel]++] = position[i];
    return db;
}

}  // namespace slf
