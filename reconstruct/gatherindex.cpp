#include "gatherindex.h"

#include <algorithm>
#include <immintrin.h>
#include <cstring>

#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>
#include <tbb/parallel_reduce.h>
#include <tbb/task_arena.h>

#include "error.h"

namespace slf {

uint64_t AutoMinSamples(double raysPerPixel, uint64_t pixels) {
    const double floor =
        128 * std::sqrt(std::max(raysPerPixel, 1.0)) * std::min(1.0, double(pixels) / (512.0 * 512.0));
    return uint64_t(std::llround(std::clamp(floor, 32.0, 4096.0)));
}

uint64_t AutoMaxCandidates(double raysPerPixel) {
    const double n = std::max(raysPerPixel, 1.0);
    return uint64_t(4096 * std::cbrt(n * n));
}

int RankLayersBelow(double keep) {
    int layers = 1;  // layer j >= 1 starts at 2^(j-1) / 64
    while (layers < kRankLayers && double(1u << (layers - 1)) / 64 < keep) ++layers;
    return layers;
}

namespace {
// The offsets dx within the box [-halfWidth, halfWidth] at which a record
// whose light coordinate lies in [ylo, yhi] can still meet the light
// (|y + shear dx| <= a), for a shear >= 0; empty where *lo > *hi. The
// gathers' visit ranges and the grid's cost model both cut by it.
void ShearedDxRange(double halfWidth, double shear, double a, double ylo, double yhi, double *lo, double *hi) {
    *lo = -halfWidth, *hi = halfWidth;
    if (shear > 0) {
        *lo = std::max(*lo, (-a - yhi) / shear);
        *hi = std::min(*hi, (a - ylo) / shear);
    }
}

int RankLayer(float rank) {
    int j = 0;
    while (j + 1 < kRankLayers && rank >= float(1u << j) / 64) ++j;
    return j;
}
}  // namespace

GatherGrid ChooseGatherGrid(double dRef, const double pMin[2], const double pMax[2], uint64_t records,
                            const Light &light, const std::vector<GatherHint> &hints, uint32_t lightCells) {
    GatherGrid g;
    g.dRef = dRef;
    double span[2];
    for (int k = 0; k < 2; ++k) {
        g.pMin[k] = pMin[k];
        g.pMax[k] = pMax[k];
        span[k] = std::max(pMax[k] - pMin[k], 1e-9 * (std::fabs(pMin[k]) + std::fabs(pMax[k]) + 1));
    }
    const double n = double(std::max<uint64_t>(records, 1)), area = span[0] * span[1];
    // Square p cells holding perCell records on average in each of L x L
    // light cells, no more cells than records (unless the light cells alone
    // outnumber them).
    auto make = [&](uint32_t L, double perCell) {
        GatherGrid c = g;
        c.lightN[0] = c.lightN[1] = L;
        const double side = std::sqrt(area * L * L * perCell / n);
        for (int k = 0; k < 2; ++k) c.pN[k] = uint32_t(std::clamp(std::ceil(span[k] / side), 1.0, 65536.0));
        while (c.CellCount() > std::max<uint64_t>(records, 1) && (c.pN[0] > 1 || c.pN[1] > 1))
            for (int k = 0; k < 2; ++k) c.pN[k] = std::max(1u, c.pN[k] / 2);
        return c;
    };
    if (hints.empty()) return make(lightCells ? lightCells : 8, 2);
    // Modelled cost of one filter's gather: a run of contiguous cells costs
    // about 50 ns, but a tile's filters share it (CollectCandidates), while
    // every filter weighs every record read; 10 ns a run against 2 ns a
    // record picks the light cells that measured fastest (512x512, trees
    // 16 spp: 4 x 4 light cells, filter 10.3 -> 8.8 s; grids 1 spp: 2 x 2,
    // 2.1 -> 1.4 s; foliage unchanged), where 50 picked 1 x 1 or 2 x 2.
    constexpr double kRunNs = 10, kRecordNs = 2;
    double best = INFINITY;
    GatherGrid chosen = make(lightCells ? lightCells : 8, 2);
    for (uint32_t L : {1u, 2u, 4u, 8u}) {
        if (lightCells && L != lightCells) continue;
        for (double perCell : {1.0, 2.0, 4.0, 8.0, 16.0, 32.0, 64.0, 128.0}) {
            const GatherGrid c = make(L, perCell);
            const double cell[2] = {span[0] / c.pN[0], span[1] / c.pN[1]};
            const double density = n / (area * L * L);  // records per unit of p area, per light cell
            double cost = 0;
            for (const GatherHint &h : hints) {
                if (!(h.d1 > 0)) continue;
                // Per light cell, the p range ComputeVisitRanges visits: the
                // box, cut to the records whose sheared light coordinate
                // stays on the light.
                double width[2][kGatherMaxLightCells], total[2] = {0, 0};
                for (int k = 0; k < 2; ++k) {
                    const double a = light.halfExtent[k], lightCell = 2 * a / L;
                    for (uint32_t l = 0; l < L; ++l) {
                        const double ylo = -a + l * lightCell, yhi = ylo + lightCell;
                        double dxLo, dxHi;
                        ShearedDxRange(h.halfWidth[k], h.shear[k], a, ylo, yhi, &dxLo, &dxHi);
                        width[k][l] = dxHi < dxLo ? -1
                                                  : std::min(span[k], (dxHi - dxLo) * dRef / h.d1 +
                                                                          lightCell * std::fabs(dRef - h.d1) / h.d1);
                        if (width[k][l] >= 0) total[k] += width[k][l] + cell[k];
                    }
                }
                // Light cells pair up: rows and records of each (l0, l1).
                double rows = 0;
                for (uint32_t l = 0; l < L; ++l)
                    if (width[1][l] >= 0) rows += std::min(double(c.pN[1]), width[1][l] / cell[1] + 1);
                double used0 = 0;
                for (uint32_t l = 0; l < L; ++l) used0 += width[0][l] >= 0;
                cost += used0 * rows * kRunNs + density * total[0] * total[1] * kRecordNs;
            }
            if (cost < best) best = cost, chosen = c;
        }
    }
    return chosen;
}

GatherContext::GatherContext(const RayDatabase &database, const std::vector<GatherHint> &hints,
                             uint32_t lightCells)
    : db(database), strata(ComputeLightStrata(database.Header().light)) {
    Pool2x2(strata.fine, kFineStrata, strata12);
    Pool2x2(strata12, 12, strata6);
    Pool2x2(strata6, 6, strata3);
    strata1 = 0;
    for (double w : strata3) strata1 += w;
    strataFineSum = 0;
    for (double w : strata.fine) strataFineSum += w;
    const RayDbHeader &h = db.Header();
    const Light &L = h.light;
    const uint64_t N = h.indexedCount;
    if (N >= UINT32_MAX)
        Fail("ray database: %llu indexed records; reconstruct handles at most %u", (unsigned long long)N,
             UINT32_MAX - 1);
    // The per-record passes run in parallel, each record's result its own
    // (min, max: exact in any order): the same index as in one thread.
    // Foliage at 1024x1024, 16 spp: this constructor 1.17 s in one thread.
    auto forRecords = [](uint64_t n, auto &&body) {
        tbb::parallel_for(tbb::blocked_range<uint64_t>(0, n, 1 << 14), [&](const tbb::blocked_range<uint64_t> &r) {
            for (uint64_t i = r.begin(); i < r.end(); ++i) body(i);
        });
    };
    std::vector<float> sampleWeight(N, 1.0f);
    const uint64_t pixels = uint64_t(h.width) * h.height;
    forRecords(pixels, [&](uint64_t p) {  // a record is one pixel's own
        uint64_t n = 0;  // the pixel's indexed rays
        for (const uint32_t *it = db.OwnBegin(uint32_t(p)); it != db.OwnEnd(uint32_t(p)); ++it) n += *it < N;
        for (const uint32_t *it = db.OwnBegin(uint32_t(p)); it != db.OwnEnd(uint32_t(p)); ++it)
            if (*it < N) sampleWeight[*it] = float(1.0 / double(std::max<uint64_t>(n, 1)));
    });
    const RayRecord *rec = db.Records();
    // The reference depth: the median receiver depth of the records.
    double dRef = 1;
    if (N > 0) {
        std::vector<float> depths(N);
        forRecords(N, [&](uint64_t i) { depths[i] = rec[i].d1; });
        std::nth_element(depths.begin(), depths.begin() + N / 2, depths.end());
        if (depths[N / 2] > 0) dRef = depths[N / 2];
    }
    auto lateral = [&](const RayRecord &x, int k) {
        return k == 0 ? double(x.y1) + double(x.v1) * dRef : double(x.y2) + double(x.v2) * dRef;
    };
    double pMin[2] = {0, 0}, pMax[2] = {1, 1};
    if (N > 0) {
        struct Extent {
            double lo[2] = {INFINITY, INFINITY}, hi[2] = {-INFINITY, -INFINITY};
        };
        const Extent e = tbb::parallel_reduce(
            tbb::blocked_range<uint64_t>(0, N, 1 << 14), Extent{},
            [&](const tbb::blocked_range<uint64_t> &r, Extent x) {
                for (uint64_t i = r.begin(); i < r.end(); ++i)
                    for (int k = 0; k < 2; ++k) {
                        const double p = lateral(rec[i], k);
                        x.lo[k] = std::min(x.lo[k], p), x.hi[k] = std::max(x.hi[k], p);
                    }
                return x;
            },
            [](Extent a, const Extent &b) {
                for (int k = 0; k < 2; ++k) a.lo[k] = std::min(a.lo[k], b.lo[k]), a.hi[k] = std::max(a.hi[k], b.hi[k]);
                return a;
            });
        for (int k = 0; k < 2; ++k) pMin[k] = e.lo[k], pMax[k] = e.hi[k];
    }
    auto cellIn = [&](const GatherGrid &g, const RayRecord &x) {
        return g.Cell(GridCell(lateral(x, 0), g.pMin[0], g.pMax[0], g.pN[0]),
                      GridCell(lateral(x, 1), g.pMin[1], g.pMax[1], g.pN[1]),
                      GridCell(x.y1, -L.halfExtent[0], L.halfExtent[0], g.lightN[0]),
                      GridCell(x.y2, -L.halfExtent[1], L.halfExtent[1], g.lightN[1]));
    };
    // The cap's reference grid; the index's own is the same unless a test
    // forces its light cells (then the cap's counts are kept apart).
    capGrid = ChooseGatherGrid(dRef, pMin, pMax, N, L, hints);
    grid = lightCells ? ChooseGatherGrid(dRef, pMin, pMax, N, L, hints, lightCells) : capGrid;
    const bool sameGrid = grid.lightN[0] == capGrid.lightN[0] && grid.lightN[1] == capGrid.lightN[1] &&
                          grid.pN[0] == capGrid.pN[0] && grid.pN[1] == capGrid.pN[1];
    if (!sameGrid) {
        capStart.assign(capGrid.CellCount() + 1, 0);
        for (uint64_t i = 0; i < N; ++i) ++capStart[cellIn(capGrid, rec[i]) + 1];
        for (uint64_t c = 0; c < capGrid.CellCount(); ++c) capStart[c + 1] += capStart[c];
    }
    FilledVector<uint32_t> cellOf(N);
    forRecords(N, [&](uint64_t i) { cellOf[i] = uint32_t(cellIn(grid, rec[i])); });
    // Counting sort of the grid's records by (cell, layer), stable: a run of
    // cells read in every layer is one contiguous run of records (read by
    // layer, a row's records were seven runs, most of a few records each,
    // every one a cache miss: foliage 512x512 16 spp, CollectCandidates was
    // 44% of reconstruct's time at 14 ns a record).
    const uint64_t cells = grid.CellCount(), stride = cells + 1;
    for (FilledVector<uint32_t> *counts : {&cellStart, &allStart}) {
        counts->resize(counts == &cellStart ? cells * kRankLayers + 1 : stride);
        forRecords(counts->size(), [&](uint64_t i) { (*counts)[i] = 0; });
    }
    FilledVector<uint8_t> layerOf(N);
    FilledVector<float> rank(N);
    forRecords(N, [&](uint64_t i) {
        rank[i] = RecordRank(rec[i]);
        layerOf[i] = uint8_t(RankLayer(rank[i]));
    });
    for (uint64_t i = 0; i < N; ++i) {
        ++cellStart[uint64_t(cellOf[i]) * kRankLayers + layerOf[i] + 1];
        ++allStart[cellOf[i] + 1];
    }
    for (uint64_t c = 0; c < cells; ++c) allStart[c + 1] += allStart[c];
    uint32_t total = 0;
    for (uint32_t &start : cellStart) {
        const uint32_t count = start;
        start = total;
        total += count;
    }
    // cellStart[k + 1] now is where slot k = cell * kRankLayers + layer
    // starts; filling advances it to where the slot ends, which is where
    // slot k + 1 starts.
    records.resize(N);
    // The scatter's writes land all over the records (a cache miss each):
    // in parallel, each part of the slots written by one task that reads
    // every record in order and writes those of its part, so each slot
    // fills in record order as in one pass. Parts of about equal records,
    // one per thread (grids at 1024x1024, 16 spp: 0.58-1.0 s in one pass,
    // 0.54-0.66 s in two on two cores).
    const uint64_t slots = cells * kRankLayers;
    const uint64_t parts =
        N >= (1u << 20) ? uint64_t(std::clamp(tbb::this_task_arena::max_concurrency(), 1, 16)) : 1;
    std::vector<uint64_t> partEnd(parts + 1, 0);  // slot ranges
    for (uint64_t p = 1, slot = 0; p <= parts; ++p) {
        const uint64_t target = N * p / parts;
        while (slot < slots && cellStart[slot + 1] < target) ++slot;
        partEnd[p] = p == parts ? slots : slot;
    }
    tbb::parallel_for(uint64_t(0), parts, [&](uint64_t p) {
        const uint64_t lo = partEnd[p], hi = partEnd[p + 1];
        for (uint64_t i = 0; i < N; ++i) {
            const uint64_t slot = uint64_t(cellOf[i]) * kRankLayers + layerOf[i];  // 64-bit: cells x 7 may pass 2^32
            if (slot < lo || slot >= hi) continue;
            const RayRecord &x = rec[i];
            // d2 = d1 (the ray reached its receiver, SAMPLES.md section 4) is
            // stored as -1: every reader of these records (the filters, the
            // plane tables) then sees one unblocked value, whatever float slack
            // a layer's bounds have around that d1.
            const float d2 = IsOccluderHit(x.d2, x.d1) || x.d2 < 0 ? x.d2 : -1.0f;
            records[cellStart[slot + 1]++] = {x.v1, x.v2, x.y1, x.y2, x.d1, d2, sampleWeight[i], rank[i]};
        }
    });
}

VisitRanges ComputeVisitRanges(const GatherContext &ctx, const FilterQuery &q) {
    return ComputeVisitRanges(ctx.grid, ctx.db.Header().light, q);
}

VisitRanges ComputeVisitRanges(const GatherGrid &g, const Light &L, const FilterQuery &q) {
    const FilterShape &f = q.shape;
    VisitRanges r;
    // A record's dx at depth d1 is p d1 / dRef + y t - x0 with t = 1 - d1 / dRef.
    const double t = 1 - q.d1 / g.dRef, scale = g.dRef / q.d1;
    for (int k = 0; k < 2; ++k) {
        const double a = L.halfExtent[k], cell = 2 * a / g.lightN[k], span = g.pMax[k] - g.pMin[k];
        // Float rounding of the filters' own test and of p.
        const double pad = 1e-5 * (std::fabs(g.pMin[k]) + std::fabs(g.pMax[k]) + span +
                                   (std::fabs(q.x0[k]) + a + f.halfWidth[k]) * scale);
        for (uint32_t l = 0; l < g.lightN[k]; ++l) {
            r.any[k][l] = false;
            // Slack for records at the light's edge (stored within 1e-5).
            const double ylo = -a * (1 + 1e-5) + l * cell, yhi = ylo + cell + 2e-5 * a;
            double dxLo, dxHi;
            // The smallest shear a sample takes keeps the widest range.
            ShearedDxRange(f.halfWidth[k], f.shearLo[k], a, ylo, yhi, &dxLo, &dxHi);
            if (dxLo > dxHi) continue;
            const double ytLo = std::min(ylo * t, yhi * t), ytHi = std::max(ylo * t, yhi * t);
            const double plo = (q.x0[k] + dxLo - ytHi) * scale - pad, phi = (q.x0[k] + dxHi - ytLo) * scale + pad;
            if (phi < g.pMin[k] || plo > g.pMax[k]) continue;
            r.any[k][l] = true;
            r.lo[k][l] = GridCell(plo, g.pMin[k], g.pMax[k], g.pN[k]);
            r.hi[k][l] = GridCell(phi, g.pMin[k], g.pMax[k], g.pN[k]);
        }
    }
    return r;
}

void MergeVisitRanges(VisitRanges *into, const VisitRanges &r, const GatherGrid &g) {
    for (int k = 0; k < 2; ++k)
        for (uint32_t l = 0; l < g.lightN[k]; ++l) {
            if (!r.any[k][l]) continue;
            if (!into->any[k][l]) {
                into->any[k][l] = true;
                into->lo[k][l] = r.lo[k][l];
                into->hi[k][l] = r.hi[k][l];
            } else {
                into->lo[k][l] = std::min(into->lo[k][l], r.lo[k][l]);
                into->hi[k][l] = std::max(into->hi[k][l], r.hi[k][l]);
            }
        }
}

uint64_t VisitCellCount(const VisitRanges &r, const GatherGrid &g) {
    uint64_t span[2] = {0, 0};
    for (int k = 0; k < 2; ++k)
        for (uint32_t l = 0; l < g.lightN[k]; ++l)
            if (r.any[k][l]) span[k] += r.hi[k][l] - r.lo[k][l] + 1;
    return span[0] * span[1];
}

namespace {
// Calls visit(lo, hi) for each contiguous run of cells the ranges cover
// (per light cell and p2 cell, the p1 cells lo..hi; p1 is fastest in the
// cell order).
template <typename Visit>
void ForEachCellRun(const GatherGrid &g, const VisitRanges &r, Visit &&visit) {
    for (uint32_t l2 = 0; l2 < g.lightN[1]; ++l2)
        for (uint32_t l1 = 0; l1 < g.lightN[0]; ++l1) {
            if (!r.any[0][l1] || !r.any[1][l2]) continue;
            for (uint32_t c2 = r.lo[1][l2]; c2 <= r.hi[1][l2]; ++c2)
                visit(g.Cell(r.lo[0][l1], c2, l1, l2), g.Cell(r.hi[0][l1], c2, l1, l2));
        }
}

// The records of the first `layers` rank layers in the ranges' cells, as
// runs visit(begin, end): one per run of cells where every layer is read,
// else one per cell (its first layers).
template <typename Visit>
void ForEachLayerRun(const GatherContext &ctx, const VisitRanges &r, int layers, Visit &&visit) {
    const uint32_t *start = ctx.cellStart.data();
    constexpr uint64_t K = kRankLayers;
    if (layers >= kRankLayers)
        ForEachCellRun(ctx.grid, r, [&](uint64_t lo, uint64_t hi) { visit(start[lo * K], start[(hi + 1) * K]); });
    else
        ForEachCellRun(ctx.grid, r, [&](uint64_t lo, uint64_t hi) {
            for (uint64_t c = lo; c <= hi; ++c) visit(start[c * K], start[c * K + uint64_t(layers)]);
        });
}
}  // namespace

namespace {
// Records in the ranges' cells of grid g, start holding the records before
// each of its cells.
uint64_t RecordsInRanges(const GatherGrid &g, const uint32_t *start, const VisitRanges &r) {
    uint64_t total = 0;
    ForEachCellRun(g, r, [&](uint64_t lo, uint64_t hi) { total += start[hi + 1] - start[lo]; });
    return total;
}
}  // namespace

uint64_t VisitRecordCount(const GatherContext &ctx, const VisitRanges &r) {
    return RecordsInRanges(ctx.grid, ctx.allStart.data(), r);
}

uint64_t CapRecordCount(const GatherContext &ctx, const FilterQuery &q, const VisitRanges &indexRanges) {
    if (ctx.capStart.empty()) return VisitRecordCount(ctx, indexRanges);
    return RecordsInRanges(ctx.capGrid, ctx.capStart.data(),
                           ComputeVisitRanges(ctx.capGrid, ctx.db.Header().light, q));
}

float RecordRank(const RayRecord &record) {
    // The ray's four coordinates' bits through SplitMix64's finalizer
    // (twice); its top 24 bits as a float in [0, 1).
    uint32_t bits[4];
    std::memcpy(&bits[0], &record.v1, 4);
    std::memcpy(&bits[1], &record.v2, 4);
    std::memcpy(&bits[2], &record.y1, 4);
    std::memcpy(&bits[3], &record.y2, 4);
    auto mix = [](uint64_t z) {
        z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ull;
        z = (z ^ (z >> 27)) * 0x94d049bb133111ebull;
        return z ^ (z >> 31);
    };
    const uint64_t h = mix(mix(uint64_t(bits[0]) << 32 | bits[1]) ^ (uint64_t(bits[2]) << 32 | bits[3]));
    return float(h >> 40) * (1.0f / 16777216.0f);
}

double KeepFraction(uint64_t records, uint64_t maxCandidates) {
    return maxCandidates > 0 && records > maxCandidates ? double(maxCandidates) / double(records) : 1.0;
}

TileBounds BoundsOf(const FilterQuery &q, double keep) {
    TileBounds b;
    for (int k = 0; k < 2; ++k) {
        b.x0lo[k] = b.x0hi[k] = q.x0[k];
        b.halfWidth[k] = q.shape.halfWidth[k];
    }
    b.d1lo = b.d1hi = q.d1;
    b.validDepth = q.d2max;
    b.blockedBefore = q.d2min;
    for (int k = 0; k < 2; ++k) b.shearLo[k] = q.shape.shearLo[k], b.shearHi[k] = q.shape.shearHi[k];
    b.keep = keep;
    return b;
}

void MergeTileBounds(TileBounds *into, const TileBounds &b) {
    for (int k = 0; k < 2; ++k) {
        into->x0lo[k] = std::min(into->x0lo[k], b.x0lo[k]);
        into->x0hi[k] = std::max(into->x0hi[k], b.x0hi[k]);
        into->halfWidth[k] = std::max(into->halfWidth[k], b.halfWidth[k]);
        into->shearLo[k] = std::min(into->shearLo[k], b.shearLo[k]);
        into->shearHi[k] = std::max(into->shearHi[k], b.shearHi[k]);
    }
    into->d1lo = std::min(into->d1lo, b.d1lo);
    into->d1hi = std::max(into->d1hi, b.d1hi);
    into->validDepth = std::min(into->validDepth, b.validDepth);
    into->blockedBefore = std::min(into->blockedBefore, b.blockedBefore);
    into->keep = std::max(into->keep, b.keep);
}

namespace {
// A tile's bounds as the float test every record a filter of the tile
// holds passes (a little wider than the filters' own tests: a record inside
// a filter must never fail it).
struct TileTest {
    TileTest(const TileBounds &tb, const Light &light)
        : d1lo(float(tb.d1lo)), d1hi(float(tb.d1hi)), valid(float(tb.validDepth) * (1 - 1e-6f)),
          // EvaluateFilter's own test: blocked before d2min (a relative
          // 1e-6 below), left out.
          blockedLo(float(tb.blockedBefore) * (1 - 1e-6f)) {
        for (int k = 0; k < 2; ++k) {
            lo[k] = float(tb.x0lo[k]), hi[k] = float(tb.x0hi[k]);
            hw[k] = float(tb.halfWidth[k]) * (1 + 1e-5f);
            sLo[k] = float(tb.shearLo[k]), sHi[k] = float(tb.shearHi[k]);
            // The disc's radius is halfExtent[0] on both axes.
            a[k] = float(light.halfExtent[light.shape == LightShape::Disc ? 0 : k]) * (1 + 1e-4f);
        }
    }
    // Per light axis: dx = y + v d1 - x0, over the tile's d1 and x0, within
    // the largest half-width somewhere, and the sheared light coordinate
    // y + s dx, over the shears and those dx, on the light's extent
    // somewhere. Bitwise: no branches.
    bool PassesAxis(int k, float v, float y) const {
        const float a0 = v * d1lo, b0 = v * d1hi;
        const float dxLo = std::max(y + std::min(a0, b0) - hi[k], -hw[k]);
        const float dxHi = std::min(y + std::max(a0, b0) - lo[k], hw[k]);
        const float p0 = sLo[k] * dxLo, p1 = sLo[k] * dxHi, p2 = sHi[k] * dxLo, p3 = sHi[k] * dxHi;
        const float sdxLo = std::min(std::min(p0, p1), std::min(p2, p3));
        const float sdxHi = std::max(std::max(p0, p1), std::max(p2, p3));
        return (dxLo <= dxHi) & (y + sdxLo <= a[k]) & (y + sdxHi >= -a[k]);
    }
    // Valid, not blocked before every filter's layer, and both axes.
    bool Passes(float v1, float v2, float y1, float y2, float d1, float d2) const {
        return (d1 >= valid) & ((d2 < 0.0f) | (d2 >= blockedLo)) & PassesAxis(0, v1, y1) & PassesAxis(1, v2, y2);
    }
    // Valid, not blocked before every filter's layer, and in the box: what
    // the collection tests (the light test costs more there than it saves).
    bool PassesBox(float v1, float v2, float y1, float y2, float d1, float d2) const {
        const float a0 = v1 * d1lo, b0 = v1 * d1hi, a1 = v2 * d1lo, b1 = v2 * d1hi;
        return (d1 >= valid) & ((d2 < 0.0f) | (d2 >= blockedLo)) & (y1 + std::max(a0, b0) - lo[0] >= -hw[0]) &
               (y1 + std::min(a0, b0) - hi[0] <= hw[0]) & (y2 + std::max(a1, b1) - lo[1] >= -hw[1]) &
               (y2 + std::min(a1, b1) - hi[1] <= hw[1]);
    }
    float d1lo, d1hi, valid, blockedLo;
    float lo[2], hi[2], hw[2], sLo[2], sHi[2], a[2];
};

// std::min and std::max of floats lane by lane, as they are defined (b
// where b < a, else a; b where a < b, else a): the same bits as the scalar
// test's, signed zeros included.
__attribute__((target("avx512f,avx512vl,avx2"))) inline __m256 MinLikeStd(__m256 a, __m256 b) {
    return _mm256_blendv_ps(a, b, _mm256_cmp_ps(b, a, _CMP_LT_OQ));
}
__attribute__((target("avx512f,avx512vl,avx2"))) inline __m256 MaxLikeStd(__m256 a, __m256 b) {
    return _mm256_blendv_ps(a, b, _mm256_cmp_ps(a, b, _CMP_LT_OQ));
}
// The passing records of [b, e) appended at n to the eight arrays, in
// record order, 8 at a time: each record is one 32-byte row, so 8 rows
// transposed are the 8 arrays' next values; the test is the scalar loop's,
// operation for operation (no fused multiply-adds), and the passing lanes
// are compressed in registers and stored whole (the arrays have 8 floats
// of slack past their capacity; a compress to memory is slow on AMD's Zen
// 4). The scalar loop was a fifth of reconstruct's profile on foliage at
// 1024x1024, 1 spp, and a quarter on grids at 16 spp. Returns the new n.
__attribute__((target("avx512f,avx512vl,avx2"))) size_t CollectRunAvx512(
    const GatherContext::Record *rec, uint32_t b, uint32_t e, const TileTest &test, bool box, float maxRank,
    float *const *to, size_t n) {
    const __m256 vMaxRank = _mm256_set1_ps(maxRank), zero = _mm256_setzero_ps();
    const __m256 d1lo = _mm256_set1_ps(test.d1lo), d1hi = _mm256_set1_ps(test.d1hi);
    const __m256 valid = _mm256_set1_ps(test.valid), blockedLo = _mm256_set1_ps(test.blockedLo);
    const __m256 lo0 = _mm256_set1_ps(test.lo[0]), lo1 = _mm256_set1_ps(test.lo[1]);
    const __m256 hi0 = _mm256_set1_ps(test.hi[0]), hi1 = _mm256_set1_ps(test.hi[1]);
    const __m256 hw0 = _mm256_set1_ps(test.hw[0]), hw1 = _mm256_set1_ps(test.hw[1]);
    const __m256 nhw0 = _mm256_set1_ps(-test.hw[0]), nhw1 = _mm256_set1_ps(-test.hw[1]);
    for (uint32_t i = b; i < e; i += 8) {
        // The last group of a run: the rows past its end are zeros, and
        // their lanes fail.
        const uint32_t rows = std::min<uint32_t>(8, e - i);
        const float *row = reinterpret_cast<const float *>(rec + i);
        __m256 r[8];
        for (uint32_t k = 0; k < 8; ++k) r[k] = k < rows ? _mm256_loadu_ps(row + 8 * k) : _mm256_setzero_ps();
        // 8 x 8 transpose: c[f] holds field f of the 8 records.
        const __m256 t0 = _mm256_unpacklo_ps(r[0], r[1]), t1 = _mm256_unpackhi_ps(r[0], r[1]);
        const __m256 t2 = _mm256_unpacklo_ps(r[2], r[3]), t3 = _mm256_unpackhi_ps(r[2], r[3]);
        const __m256 t4 = _mm256_unpacklo_ps(r[4], r[5]), t5 = _mm256_unpackhi_ps(r[4], r[5]);
        const __m256 t6 = _mm256_unpacklo_ps(r[6], r[7]), t7 = _mm256_unpackhi_ps(r[6], r[7]);
        const __m256 u0 = _mm256_shuffle_ps(t0, t2, 0x44), u1 = _mm256_shuffle_ps(t0, t2, 0xEE);
        const __m256 u2 = _mm256_shuffle_ps(t1, t3, 0x44), u3 = _mm256_shuffle_ps(t1, t3, 0xEE);
        const __m256 u4 = _mm256_shuffle_ps(t4, t6, 0x44), u5 = _mm256_shuffle_ps(t4, t6, 0xEE);
        const __m256 u6 = _mm256_shuffle_ps(t5, t7, 0x44), u7 = _mm256_shuffle_ps(t5, t7, 0xEE);
        __m256 c[8];
        c[0] = _mm256_permute2f128_ps(u0, u4, 0x20);
        c[1] = _mm256_permute2f128_ps(u1, u5, 0x20);
        c[2] = _mm256_permute2f128_ps(u2, u6, 0x20);
        c[3] = _mm256_permute2f128_ps(u3, u7, 0x20);
        c[4] = _mm256_permute2f128_ps(u0, u4, 0x31);
        c[5] = _mm256_permute2f128_ps(u1, u5, 0x31);
        c[6] = _mm256_permute2f128_ps(u2, u6, 0x31);
        c[7] = _mm256_permute2f128_ps(u3, u7, 0x31);
        // Record fields: v1, v2, y1, y2, d1, d2, w, rank.
        __mmask8 pass = _mm256_cmp_ps_mask(c[7], vMaxRank, _CMP_LT_OQ) & __mmask8((1u << rows) - 1);
        if (box) {
            const __m256 a0 = _mm256_mul_ps(c[0], d1lo), b0 = _mm256_mul_ps(c[0], d1hi);
            const __m256 a1 = _mm256_mul_ps(c[1], d1lo), b1 = _mm256_mul_ps(c[1], d1hi);
            const __m256 max0 = MaxLikeStd(a0, b0), min0 = MinLikeStd(a0, b0);
            const __m256 max1 = MaxLikeStd(a1, b1), min1 = MinLikeStd(a1, b1);
            pass &= _mm256_cmp_ps_mask(c[4], valid, _CMP_GE_OQ);
            pass &= _mm256_cmp_ps_mask(c[5], zero, _CMP_LT_OQ) | _mm256_cmp_ps_mask(c[5], blockedLo, _CMP_GE_OQ);
            pass &= _mm256_cmp_ps_mask(_mm256_sub_ps(_mm256_add_ps(c[2], max0), lo0), nhw0, _CMP_GE_OQ);
            pass &= _mm256_cmp_ps_mask(_mm256_sub_ps(_mm256_add_ps(c[2], min0), hi0), hw0, _CMP_LE_OQ);
            pass &= _mm256_cmp_ps_mask(_mm256_sub_ps(_mm256_add_ps(c[3], max1), lo1), nhw1, _CMP_GE_OQ);
            pass &= _mm256_cmp_ps_mask(_mm256_sub_ps(_mm256_add_ps(c[3], min1), hi1), hw1, _CMP_LE_OQ);
        }
        if (!pass) continue;
        // Arrays in the buffer's order: v1 v2 y1 y2 d1 d2 w rank.
        for (int f = 0; f < 8; ++f) _mm256_storeu_ps(to[f] + n, _mm256_maskz_compress_ps(pass, c[f]));
        n += size_t(__builtin_popcount(unsigned(pass)));
    }
    return n;
}
// TileTest::PassesAxis, 8 lanes, operation for operation.
__attribute__((target("avx512f,avx512vl,avx2"))) inline __mmask8 PassesAxisAvx512(const TileTest &t, int k, __m256 v,
                                                                                  __m256 y) {
    const __m256 a0 = _mm256_mul_ps(v, _mm256_set1_ps(t.d1lo)), b0 = _mm256_mul_ps(v, _mm256_set1_ps(t.d1hi));
    const __m256 dxLo = MaxLikeStd(_mm256_sub_ps(_mm256_add_ps(y, MinLikeStd(a0, b0)), _mm256_set1_ps(t.hi[k])),
                                   _mm256_set1_ps(-t.hw[k]));
    const __m256 dxHi = MinLikeStd(_mm256_sub_ps(_mm256_add_ps(y, MaxLikeStd(a0, b0)), _mm256_set1_ps(t.lo[k])),
                                   _mm256_set1_ps(t.hw[k]));
    const __m256 sLo = _mm256_set1_ps(t.sLo[k]), sHi = _mm256_set1_ps(t.sHi[k]);
    const __m256 p0 = _mm256_mul_ps(sLo, dxLo), p1 = _mm256_mul_ps(sLo, dxHi);
    const __m256 p2 = _mm256_mul_ps(sHi, dxLo), p3 = _mm256_mul_ps(sHi, dxHi);
    const __m256 sdxLo = MinLikeStd(MinLikeStd(p0, p1), MinLikeStd(p2, p3));
    const __m256 sdxHi = MaxLikeStd(MaxLikeStd(p0, p1), MaxLikeStd(p2, p3));
    return _mm256_cmp_ps_mask(dxLo, dxHi, _CMP_LE_OQ) &
           _mm256_cmp_ps_mask(_mm256_add_ps(y, sdxLo), _mm256_set1_ps(t.a[k]), _CMP_LE_OQ) &
           _mm256_cmp_ps_mask(_mm256_add_ps(y, sdxHi), _mm256_set1_ps(-t.a[k]), _CMP_GE_OQ);
}
// SelectCandidates' loop over [from, to) of a buffer's 8 arrays (v1 v2 y1
// y2 d1 d2 w rank), 8 candidates at a time: TileTest::Passes and the rank
// test, the passing lanes compressed and stored whole at n (8 floats of
// slack past the output's capacity). Returns the new n.
__attribute__((target("avx512f,avx512vl,avx2"))) size_t SelectRangeAvx512(const float *const *in, size_t from,
                                                                           size_t to, const TileTest &t,
                                                                           float maxRank, float *const *out,
                                                                           size_t n) {
    const __m256 vMaxRank = _mm256_set1_ps(maxRank), valid = _mm256_set1_ps(t.valid),
                 blockedLo = _mm256_set1_ps(t.blockedLo), zero = _mm256_setzero_ps();
    for (size_t i = from; i < to; i += 8) {
        // The last group: masked loads (no read past the end), its missing
        // lanes fail.
        const __mmask8 lanes = __mmask8((1u << std::min<size_t>(8, to - i)) - 1);
        __m256 c[8];
        for (int f = 0; f < 8; ++f) c[f] = _mm256_maskz_loadu_ps(lanes, in[f] + i);
        __mmask8 pass = _mm256_cmp_ps_mask(c[7], vMaxRank, _CMP_LT_OQ) & lanes;
        pass &= _mm256_cmp_ps_mask(c[4], valid, _CMP_GE_OQ);
        pass &= _mm256_cmp_ps_mask(c[5], zero, _CMP_LT_OQ) | _mm256_cmp_ps_mask(c[5], blockedLo, _CMP_GE_OQ);
        pass &= PassesAxisAvx512(t, 0, c[0], c[2]) & PassesAxisAvx512(t, 1, c[1], c[3]);
        if (!pass) continue;
        for (int f = 0; f < 8; ++f) _mm256_storeu_ps(out[f] + n, _mm256_maskz_compress_ps(pass, c[f]));
        n += size_t(__builtin_popcount(unsigned(pass)));
    }
    return n;
}
static_assert(sizeof(GatherContext::Record) == 32, "a record is one 32-byte row of 8 floats");
}  // namespace

bool gCollectAvx512 = __builtin_cpu_supports("avx512f") && __builtin_cpu_supports("avx512vl");

void CollectCandidates(const GatherContext &ctx, const VisitRanges &r, const TileBounds *bounds,
                       CandidateBuffer *out) {
    // Only the rank layers some filter keeps anything of.
    const int layers = bounds ? RankLayersBelow(bounds->keep) : kRankLayers;
    // The runs first, then their records: the cell lookups of one run do not
    // wait for the records of the last, and the next runs' records are
    // prefetched (short runs at scattered places: latency-bound otherwise).
    uint64_t total = 0;
    out->runs.clear();
    ForEachLayerRun(ctx, r, layers, [&](uint32_t b, uint32_t e) {
        if (e > b) out->runs.push_back({b, e});
        total += e - b;
    });
    out->read = total;
    // Only a tile where some filter keeps a subset needs its candidates in
    // rank order (and a caller without tile bounds, whose keep is unknown
    // here); otherwise pass 1 writes the buffer itself and every filter
    // reads all of it.
    const bool sortByRank = !bounds || bounds->keep < 1;
    const size_t capacity = size_t(total);
    // 8 floats of slack past each array's capacity: CollectRunAvx512 stores
    // 8 lanes at a time.
    constexpr size_t kSlack = 8;
    out->Grow(capacity + kSlack);
    // Pass 1: the records that pass, in database order, into the buffer or
    // (to be sorted) into scratch.
    constexpr int kArrays = 8;
    float *to[kArrays] = {out->v1.data(), out->v2.data(), out->y1.data(), out->y2.data(),
                          out->d1.data(), out->d2.data(), out->w.data(),  out->rank.data()};
    if (sortByRank) {
        const size_t stride = capacity + kSlack;
        if (out->scratch.size() < stride * kArrays) out->scratch.resize(stride * kArrays);
        if (out->bucket.size() < capacity) out->bucket.resize(capacity);
        for (int f = 0; f < kArrays; ++f) to[f] = out->scratch.data() + f * stride;
    }
    float *tv1 = to[0], *tv2 = to[1], *ty1 = to[2], *ty2 = to[3], *td1 = to[4], *td2 = to[5], *tw = to[6],
          *trank = to[7];
    const GatherContext::Record *rec = ctx.records.data();
    // The tile's box, in float like the filters' own test (a little wider:
    // a record inside a filter must never fail it).
    const TileTest test(bounds ? *bounds : TileBounds{}, ctx.db.Header().light);
    const float maxRank = bounds ? float(bounds->keep) : 1.0f;
    size_t n = 0;
    const size_t runCount = out->runs.size();
    const std::array<uint32_t, 2> *runs = out->runs.data();
    constexpr size_t kAhead = 8;
    for (size_t k = 0; k < std::min(kAhead, runCount); ++k) __builtin_prefetch(rec + runs[k][0]);
    for (size_t k = 0; k < runCount; ++k) {
        if (k + kAhead < runCount) {
            const GatherContext::Record *p = rec + runs[k + kAhead][0];
            __builtin_prefetch(p);
            __builtin_prefetch(p + 2);
        }
        if (gCollectAvx512) {
            n = CollectRunAvx512(rec, runs[k][0], runs[k][1], test, bounds != nullptr, maxRank, to, n);
            continue;
        }
        for (uint32_t i = runs[k][0]; i < runs[k][1]; ++i) {
            // Written unconditionally, kept by advancing n: about a third
            // pass, too many mispredicted branches otherwise.
            const GatherContext::Record &x = rec[i];
            const float rank = x.rank, v1 = x.v1, v2 = x.v2, y1 = x.y1, y2 = x.y2, d1 = x.d1, d2 = x.d2;
            tv1[n] = v1;
            tv2[n] = v2;
            ty1[n] = y1;
            ty2[n] = y2;
            td1[n] = d1;
            td2[n] = x.d2;
            tw[n] = x.w;
            trank[n] = rank;
            bool pass = rank < maxRank;
            if (bounds) pass &= test.PassesBox(v1, v2, y1, y2, d1, d2);
            n += pass;
        }
    }
    // The kept candidates' rank buckets.
    uint32_t histogram[kRankBuckets] = {0};
    uint8_t *bucket = sortByRank ? out->bucket.data() : nullptr;
    for (size_t j = 0; j < n; ++j) {
        const uint8_t bk = uint8_t(std::min(int(trank[j] * kRankBuckets), kRankBuckets - 1));
        if (sortByRank) bucket[j] = bk;
        ++histogram[bk];
    }
    out->size = n;
    out->sorted = sortByRank;
    out->bucketStart[0] = 0;
    for (int k = 0; k < kRankBuckets; ++k) out->bucketStart[k + 1] = out->bucketStart[k] + histogram[k];
    if (!sortByRank) return;
    // Pass 2: counting sort by rank bucket into the buffer.
    uint32_t fill[kRankBuckets];
    std::copy(out->bucketStart, out->bucketStart + kRankBuckets, fill);
    float *v1 = out->v1.data(), *v2 = out->v2.data(), *y1 = out->y1.data(), *y2 = out->y2.data(),
          *d1 = out->d1.data(), *d2 = out->d2.data(), *w = out->w.data(), *rk = out->rank.data();
    for (size_t j = 0; j < n; ++j) {
        const uint32_t o = fill[bucket[j]]++;
        v1[o] = tv1[j];
        v2[o] = tv2[j];
        y1[o] = ty1[j];
        y2[o] = ty2[j];
        d1[o] = td1[j];
        d2[o] = td2[j];
        w[o] = tw[j];
        rk[o] = trank[j];
    }
}

double SelectedFraction(const GatherContext &ctx, const CandidateBuffer &in, const TileBounds &bounds,
                        uint32_t stride) {
    const TileTest test(bounds, ctx.db.Header().light);
    const float maxRank = float(bounds.keep);
    const size_t n = in.Prefix(bounds.keep);
    size_t tested = 0, passed = 0;
    for (size_t i = 0; i < n; i += stride, ++tested)
        passed += (in.rank[i] < maxRank) & test.Passes(in.v1[i], in.v2[i], in.y1[i], in.y2[i], in.d1[i], in.d2[i]);
    return tested > 0 ? double(passed) / double(tested) : 1.0;
}

void SelectCandidates(const GatherContext &ctx, const CandidateBuffer &in, const TileBounds &bounds,
                      CandidateBuffer *out) {
    const TileTest test(bounds, ctx.db.Header().light);
    const float maxRank = float(bounds.keep);
    const size_t capacity = in.Prefix(bounds.keep);
    out->Grow(capacity + 8);  // SelectRangeAvx512 stores 8 lanes at a time
    const float *v1 = in.v1.data(), *v2 = in.v2.data(), *y1 = in.y1.data(), *y2 = in.y2.data(), *d1 = in.d1.data(),
                *d2 = in.d2.data(), *w = in.w.data(), *rk = in.rank.data();
    float *ov1 = out->v1.data(), *ov2 = out->v2.data(), *oy1 = out->y1.data(), *oy2 = out->y2.data(),
          *od1 = out->d1.data(), *od2 = out->d2.data(), *ow = out->w.data(), *ork = out->rank.data();
    const float *const inArrays[8] = {v1, v2, y1, y2, d1, d2, w, rk};
    float *const outArrays[8] = {ov1, ov2, oy1, oy2, od1, od2, ow, ork};
    // Bucket by bucket, in order: the selection keeps the rank order.
    const int buckets = in.sorted ? kRankBuckets : 1;
    size_t n = 0;
    out->bucketStart[0] = 0;
    for (int b = 0; b < buckets; ++b) {
        const size_t from = in.sorted ? in.bucketStart[b] : 0, to = in.sorted ? in.bucketStart[b + 1] : in.size;
        if (from < capacity && gCollectAvx512)
            n = SelectRangeAvx512(inArrays, from, std::min(to, capacity), test, maxRank, outArrays, n);
        else if (from < capacity)
            for (size_t i = from; i < std::min(to, capacity); ++i) {
                // Written unconditionally, kept by advancing n.
                ov1[n] = v1[i], ov2[n] = v2[i], oy1[n] = y1[i], oy2[n] = y2[i];
                od1[n] = d1[i], od2[n] = d2[i], ow[n] = w[i], ork[n] = rk[i];
                n += (rk[i] < maxRank) & test.Passes(v1[i], v2[i], y1[i], y2[i], d1[i], d2[i]);
            }
        out->bucketStart[b + 1] = uint32_t(n);
    }
    for (int b = buckets; b < kRankBuckets; ++b) out->bucketStart[b + 1] = uint32_t(n);
    out->size = n;
    out->sorted = in.sorted;
    out->read = 0;
}

void SortIntoCells(const CandidateBuffer &in, double dRef, double width, CandidateCells *out) {
    const size_t n = in.size;
    double lo[2] = {INFINITY, INFINITY}, hi[2] = {-INFINITY, -INFINITY};
    float vmax[2] = {0, 0};
    for (size_t i = 0; i < n; ++i) {
        const double p0 = double(in.y1[i]) + double(in.v1[i]) * dRef, p1 = double(in.y2[i]) + double(in.v2[i]) * dRef;
        lo[0] = std::min(lo[0], p0), hi[0] = std::max(hi[0], p0);
        lo[1] = std::min(lo[1], p1), hi[1] = std::max(hi[1], p1);
        vmax[0] = std::max(vmax[0], std::fabs(in.v1[i]));
        vmax[1] = std::max(vmax[1], std::fabs(in.v2[i]));
    }
    out->dRef = dRef;
    for (int a = 0; a < 2; ++a) {
        if (!(hi[a] >= lo[a])) lo[a] = hi[a] = 0;
        // At most 256 cells per axis: wider cells where the candidates
        // spread farther.
        width = std::max(width, (hi[a] - lo[a]) / 255.0 * (1 + 1e-9));
    }
    out->width = width;
    for (int a = 0; a < 2; ++a) {
        out->origin[a] = lo[a];
        out->n[a] = uint32_t(std::clamp(std::floor((hi[a] - lo[a]) / width) + 1, 1.0, 256.0));
        out->vmax[a] = vmax[a];
    }
    const uint32_t n0 = out->n[0], n1 = out->n[1];
    out->start.assign(size_t(n0) * n1 + 1, 0);
    out->cellOf.resize(n);
    // Cells by a multiplication (a division cost more than the rest of
    // this loop): a candidate within rounding of a cell's edge may land in
    // the next cell, which CellRanges' slack (1e-5 of the extent) covers.
    // Counted and filled by runs: consecutive candidates mostly share a
    // cell (the buffer comes from the index's cells in order), and one
    // counter per cell read, incremented and stored per candidate made each
    // candidate wait on the last one's store.
    const double inv = 1 / width;
    uint32_t *start = out->start.data(), *cellOf = out->cellOf.data();
    uint32_t run = UINT32_MAX, runCount = 0;
    for (size_t i = 0; i < n; ++i) {
        const double p0 = double(in.y1[i]) + double(in.v1[i]) * dRef, p1 = double(in.y2[i]) + double(in.v2[i]) * dRef;
        const uint32_t c0 = std::min(n0 - 1, uint32_t(std::max(0.0, (p0 - lo[0]) * inv)));
        const uint32_t c1 = std::min(n1 - 1, uint32_t(std::max(0.0, (p1 - lo[1]) * inv)));
        const uint32_t cell = c1 * n0 + c0;
        cellOf[i] = cell;
        if (cell != run) {
            if (run != UINT32_MAX) start[run + 1] += runCount;
            run = cell, runCount = 0;
        }
        ++runCount;
    }
    if (run != UINT32_MAX) start[run + 1] += runCount;
    for (size_t c = 1; c < out->start.size(); ++c) start[c] += start[c - 1];
    CandidateBuffer &b = out->buffer;
    b.Grow(n);
    out->fill.assign(out->start.begin(), out->start.end() - 1);
    uint32_t *fill = out->fill.data();
    uint32_t next = 0;
    run = UINT32_MAX;
    for (size_t i = 0; i < n; ++i) {
        if (cellOf[i] != run) {
            if (run != UINT32_MAX) fill[run] = next;
            run = cellOf[i], next = fill[run];
        }
        const uint32_t o = next++;
        b.v1[o] = in.v1[i], b.v2[o] = in.v2[i], b.y1[o] = in.y1[i], b.y2[o] = in.y2[i];
        b.d1[o] = in.d1[i], b.d2[o] = in.d2[i], b.w[o] = in.w[i], b.rank[o] = in.rank[i];
    }
    b.size = n;
    b.sorted = false;
    b.read = 0;
}

void CellRanges(const CandidateCells &cells, const double x0[2], const double hw[2], double d1,
                std::vector<std::pair<uint32_t, uint32_t>> *ranges) {
    // A candidate's position at d1 is its position at dRef moved by v (d1 -
    // dRef); the filter tests it in float (a relative 1e-6 of the
    // coordinates covers that rounding).
    uint32_t c0[2], c1[2];
    for (int a = 0; a < 2; ++a) {
        const double extent = std::fabs(cells.origin[a]) + cells.width * cells.n[a] + std::fabs(x0[a]) + hw[a];
        const double slack = double(cells.vmax[a]) * std::fabs(d1 - cells.dRef) * (1 + 1e-6) + 1e-5 * (1 + extent);
        const double lo = (x0[a] - hw[a] - slack - cells.origin[a]) / cells.width;
        const double hi = (x0[a] + hw[a] + slack - cells.origin[a]) / cells.width;
        if (hi < 0 || lo >= double(cells.n[a])) return;
        c0[a] = uint32_t(std::max(0.0, std::floor(lo)));
        c1[a] = std::min(cells.n[a] - 1, uint32_t(std::floor(hi)));
    }
    const uint32_t n0 = cells.n[0];
    for (uint32_t r = c0[1]; r <= c1[1]; ++r) {
        const uint32_t from = cells.start[r * n0 + c0[0]], to = cells.start[r * n0 + c1[0] + 1];
        if (to <= from) continue;
        if (!ranges->empty() && ranges->back().second == from) ranges->back().second = to;
        else ranges->push_back({from, to});
    }
}

}  // namespace slf
