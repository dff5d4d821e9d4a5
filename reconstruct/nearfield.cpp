#include "nearfield.h"

namespace slf {

bool OwnEstimate(const RayDatabase &db, const Light &L, uint32_t pixel, double *weighted, double *total,
                 uint32_t *count) {
    const uint32_t before = *count;
    const uint32_t *begin = db.OwnBegin(pixel), *end = db.OwnEnd(pixel);
    // A pixel's own-only rays (records past the indexed ones) are a net of
    // their own sequence (bin/sample traces its points from 0); its few
    // shared rays are points of another sequence, which break that net.
    // Where the own-only rays outnumber them kOwnOnlyShare times, they
    // alone are the estimate: grids 1024x1024, 1 spp, near-field pixels
    // (1 shared + 64 own rays) 0.0147 with the shared ray, 0.0142 without
    // (Monte Carlo 64: 0.0143). Fewer (a writer's own layout), all count.
    constexpr uint64_t kOwnOnlyShare = 8;
    const uint64_t indexed = db.Header().indexedCount;
    // Own-only rays the writer tallied instead of recording (SAMPLES.md 2.6).
    const OwnTally *tally = db.Tally(pixel);
    const uint64_t tallied = tally ? tally->rays : 0;
    uint64_t shared = 0;
    for (const uint32_t *it = begin; it != end; ++it) shared += *it < indexed;
    const uint64_t ownOnlyRays = uint64_t(end - begin) - shared + tallied;
    const bool ownOnly = ownOnlyRays >= kOwnOnlyShare * shared && ownOnlyRays > 0;
    for (const uint32_t *it = begin; it != end; ++it) {
        if (ownOnly && *it < indexed) continue;
        const RayRecord &r = db.Records()[*it];
        const double w = L.Profile(r.y1, r.y2);
        *total += w;
        // d2 = d1: the ray reached its receiver (SAMPLES.md section 4).
        if (!IsOccluderHit(r.d2, r.d1)) *weighted += w;
        ++*count;
    }
    if (tally) {
        *total += tally->weight;
        *weighted += tally->visibleWeight;
        *count += tally->rays;
    }
    return *count > before;
}

bool NearFieldEstimate(const RayDatabase &db, uint32_t x, uint32_t y, double *V, uint32_t *own, bool *borrowed) {
    const Light &L = db.Header().light;
    const uint32_t W = db.Header().width, H = db.Header().height;
    double weighted = 0, total = 0;
    uint32_t count = 0;
    OwnEstimate(db, L, y * W + x, &weighted, &total, &count);
    *own = count;
    *borrowed = count == 0;
    if (count == 0)
        for (int dy = -1; dy <= 1; ++dy)
            for (int dx = -1; dx <= 1; ++dx) {
                const int64_t xx = int64_t(x) + dx, yy = int64_t(y) + dy;
                if (xx < 0 || yy < 0 || xx >= W || yy >= H) continue;
                OwnEstimate(db, L, uint32_t(yy * W + xx), &weighted, &total, &count);
            }
    if (!(total > 0)) return false;
    *V = weighted / total;
    return true;
}

}  // namespace slf
