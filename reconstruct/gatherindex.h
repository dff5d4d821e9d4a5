// The gather's own index over the database's records (GatherContext), and
// the collection of the records a tile's filters may hold (CollectCandidates)
// into structure-of-arrays buffers the estimator reads.
#pragma once

#include <array>
#include <cmath>
#include <cstdint>
#include <memory>
#include <utility>
#include <vector>

#include "filtershape.h"
#include "light.h"
#include "raydb.h"

namespace slf {

constexpr uint64_t kAutoMaxCandidates = UINT64_MAX, kAutoMinSamples = UINT64_MAX;

// How filters gather their records.
struct GatherParams {
    // Cap on the records one filter draws its samples from (0: none):
    // beyond it a uniform random subset (RecordRank). Keeps the cost per
    // pixel bounded as filters widen with the image's resolution.
    // kAutoMaxCandidates: AutoMaxCandidates.
    uint64_t maxCandidates = kAutoMaxCandidates;
    // Fewest samples a filter may hold: below, it is widened (the bandlimit
    // halved, up to three times). 0: never. kAutoMinSamples: AutoMinSamples.
    uint64_t minSamples = kAutoMinSamples;
    // Pixels per side of the tiles that gather their candidates together.
    uint32_t tileSize = 8;
};

// The default fewest samples per filter (GatherParams::minSamples):
// 128 sqrt(n) min(1, pixels / 512^2) for n rays per pixel, within [32,
// 4096]. Where the wedge is wide (trees under their canopy, complex) the
// bandlimit that suits the rest leaves a filter too few samples; the floor
// widens those filters back, per pixel, and rises with the rays as the
// bandlimit does. Below 512x512 it falls with the pixels (a filter of one
// world width holds fewer samples there): at 128x128 a floor of 64 blurred
// the interop scene's shadows (4 spp: 0.0425 -> 0.0553), and this rule
// gives 32 there, the former fixed default. Above, it stays: at 1024x1024
// on trees at 4 spp (against a 2048-ray reference) floor 32 gave 0.00561,
// 256 0.00523, 1024 (the floor scaled with the pixels) 0.00620. Measured
// at 512x512 against the mean of two 2048-ray references (README,
// "Convergence"): trees 1 / 4 / 16 spp 0.01520 / 0.00991 / 0.00757 (floor
// 32) -> 0.01454 (128) / 0.00871 (256) / 0.00565 (512), complex 0.02414 /
// 0.01622 / 0.01166 -> 0.02229 / 0.01313 / 0.00858; grids, foliage, the
// funnel, the slits and the parallel plane the same to 1e-4.
uint64_t AutoMinSamples(double raysPerPixel, uint64_t pixels);
// The default cap on records per filter: 4096 n^(2/3) for n rays per pixel
// (4096, 10321, 26007 at 1, 4, 16). A filter counts the records of the
// cells it visits, two to five times those inside it, so the former 4096
// n^(1/3), grown as the records inside an automatically sized filter
// grow, kept too few at 4 and 16 spp: 512x512 against two 2048-ray
// references, foliage 4 / 16 spp 0.00572 / 0.00372 -> 0.00557 / 0.00349
// (as with no cap), grids 16 spp 0.00289 -> 0.00283, complex 0.00532 ->
// 0.00526, trees the same; filter time +13-20% on foliage and complex.
uint64_t AutoMaxCandidates(double raysPerPixel);
// The grid's records sorted into layers by rank (RecordRank): layer 0
// holds ranks in [0, 1/64), layer j >= 1 ranks in [2^(j-1)/64, 2^j/64), up to
// [1/2, 1). A filter keeping fraction k of its records reads only the
// layers that start below k: at most about 2k of them, not all.
constexpr int kRankLayers = 7;
// The number of layers holding every rank below keep.
int RankLayersBelow(double keep);

// The gather's own index over the grid's records (GatherContext): per cell
// of the light (y1, y2), cells over the ray's lateral position at a
// reference depth dRef, p = y + v dRef. Per light cell a filter at depth d1
// needs the p of its box widened by the light cell's width times
// |dRef - d1| / d1: nothing where d1 = dRef, where the database's own grid
// over (y, v) widens it by the whole light cell at every depth. So flat
// receivers take few light cells and long runs of records.
struct GatherGrid {
    double dRef = 1;
    uint32_t lightN[2] = {1, 1}, pN[2] = {1, 1};
    double pMin[2] = {0, 0}, pMax[2] = {1, 1};
    uint64_t CellCount() const { return uint64_t(pN[0]) * pN[1] * lightN[0] * lightN[1]; }
    // p1 fastest: a run of p1 cells is contiguous.
    uint64_t Cell(uint32_t q1, uint32_t q2, uint32_t l1, uint32_t l2) const {
        return ((uint64_t(l2) * lightN[0] + l1) * pN[1] + q2) * pN[0] + q1;
    }
};

// What a gather index is sized for: a filter's depth and the half-widths of
// the box its tile gathers (the filter's own, widened by the tile).
struct GatherHint {
    double d1 = 1;
    double halfWidth[2] = {0, 0};
    double shear[2] = {0, 0};  // the filter's (FilterShape::shear): with light cells, it skips records off the light
};

// Light cells per axis (1, 2, 4 or 8) and p cells per axis for records
// spread over [pMin, pMax]: the grid with the least modelled cost (a cost
// per run of contiguous cells and one per record read) over the hinted
// filters. Without hints: 8 x 8 light cells and about 2 records per cell,
// as the database's own grid. lightCells (tests): only that many. The
// record cap counts in the cells of the unrestricted choice
// (CapRecordCount), whatever grid the index itself uses.
GatherGrid ChooseGatherGrid(double dRef, const double pMin[2], const double pMax[2], uint64_t records,
                            const Light &light, const std::vector<GatherHint> &hints, uint32_t lightCells = 0);

// Sums of 2 x 2 light cells: fine is side x side, coarse (side / 2) squared
// (the nested partitions of the post-stratification).
inline void Pool2x2(const double *fine, int side, double *coarse) {
    const int half = side / 2;
    for (int c1 = 0; c1 < half; ++c1)
        for (int c0 = 0; c0 < half; ++c0) {
            const double *f = fine + 2 * c1 * side + 2 * c0;
            coarse[c1 * half + c0] = f[0] + f[1] + f[side] + f[side + 1];
        }
}

// An allocator that leaves elements default-initialized (for numbers and
// the records: not at all), for the index's arrays, every element of which
// is written, in parallel, before it is read: at 16 spp a vector's zeroing
// of hundreds of MB in one thread cost more than filling it.
template <class T>
struct NoInitAllocator : std::allocator<T> {
    template <class U>
    struct rebind {
        using other = NoInitAllocator<U>;
    };
    NoInitAllocator() = default;
    template <class U>
    NoInitAllocator(const NoInitAllocator<U> &) {}
    template <class U, class... Args>
    void construct(U *p, Args &&...args) {
        if constexpr (sizeof...(Args) == 0) ::new (static_cast<void *>(p)) U;
        else ::new (static_cast<void *>(p)) U(std::forward<Args>(args)...);
    }
};
template <class T>
using FilledVector = std::vector<T, NoInitAllocator<T>>;

// What every gather over one database shares, computed once.
struct GatherContext {
    // hints: the filters the gathers will serve, to size the index;
    // lightCells (tests): the index's light cells per axis (0: the cost
    // model's choice). Neither the index's grid nor its light cells change
    // any estimate: the record cap counts in the cells of capGrid.
    explicit GatherContext(const RayDatabase &db, const std::vector<GatherHint> &hints = {},
                           uint32_t lightCells = 0);
    const RayDatabase &db;
    LightStrata strata;
    // strata's light weights summed over the coarser nested partitions
    // (12, 6 and 3 cells per side, and the whole light): CombineLayers'
    // levels.
    double strata12[144], strata6[36], strata3[9], strata1;
    double strataFineSum;  // strata's fine weights summed in order (CombineLayers' denominator)
    GatherGrid grid;
    // The record cap's reference grid (ChooseGatherGrid's own choice for the
    // hints) and, where it is not grid, the records before each of its
    // cells (cells + 1 entries; empty: allStart's): what CapRecordCount
    // counts. So a gather index laid out otherwise (a test's light cells,
    // a future cost model) keeps every filter's subset, hence the image.
    GatherGrid capGrid;
    std::vector<uint32_t> capStart;
    // The grid's records in the grid's cell order and, within a cell, by
    // rank layer: one 32-byte record each, as a gather reads many runs of
    // them (a cell holds a few records).
    struct Record {
        float v1, v2, y1, y2, d1;
        float d2;  // the database's, -1 also for a ray that reached its receiver (d2 = d1)
        // 1 / (indexed rays of the record's pixel): a pixel with more
        // indexed rays than its neighbours would otherwise weigh more
        // inside every filter that reaches it, biasing the estimate toward
        // that receiver; this weighs every pixel's rays as one.
        float w;
        float rank;  // RecordRank of its index in the database
    };
    FilledVector<Record> records;
    // Layer j's records in cell c of the grid start at
    // cellStart[c * kRankLayers + j] (and end where the next slot starts;
    // one more entry ends the last); allStart[c] counts those of every
    // layer in the cells before c.
    FilledVector<uint32_t> cellStart, allStart;
};

// Per light cell and light axis, the range of p cells (GatherGrid) whose
// records can lie inside a filter: rays that cross depth d1 inside the box,
// dx = y + v d1 - x0 in [-h, h], with a sheared light coordinate y + s dx
// that can still lie on the light. Several filters' ranges merge into one
// that covers them all (a tile of pixels gathers once).
constexpr uint32_t kGatherMaxLightCells = 8;
struct VisitRanges {
    uint32_t lo[2][kGatherMaxLightCells], hi[2][kGatherMaxLightCells];
    bool any[2][kGatherMaxLightCells];
};
VisitRanges ComputeVisitRanges(const GatherContext &ctx, const FilterQuery &q);
VisitRanges ComputeVisitRanges(const GatherGrid &g, const Light &light, const FilterQuery &q);
void MergeVisitRanges(VisitRanges *into, const VisitRanges &r, const GatherGrid &g);
// Grid cells the ranges cover: the cost of collecting them.
uint64_t VisitCellCount(const VisitRanges &r, const GatherGrid &g);
// Records in the ranges' cells (of the index's grid).
uint64_t VisitRecordCount(const GatherContext &ctx, const VisitRanges &r);
// What the record cap counts for filter q (KeepFraction): the records in
// the cells q visits on the cap's reference grid (GatherContext::capGrid),
// two to five times those inside q, whatever grid the index itself uses.
// indexRanges: q's ranges on the index's grid (ComputeVisitRanges), the
// count itself where that grid is the cap's.
uint64_t CapRecordCount(const GatherContext &ctx, const FilterQuery &q, const VisitRanges &indexRanges);

// Every record has a rank in [0, 1), a hash of its content (its ray: not
// its place in the database, so builddb's layout changes no image): the
// records of rank below k are a uniform random subset of fraction k of any
// set of records, nested in k. A filter whose cells hold more records
// than GatherParams::maxCandidates uses only those below
// k = maxCandidates / records (METHOD.md section 8: a wide filter holds far
// more samples than its variance needs). Neighbouring filters keep nearly
// the same subset, so the subsampling noise varies smoothly.
float RecordRank(const RayRecord &record);
// The fraction of a filter's records it keeps.
double KeepFraction(uint64_t records, uint64_t maxCandidates);

// Candidate samples for one or more filters, copied out of the database into
// structure-of-arrays so every filter of a tile evaluates them from cache;
// sorted into kRankBuckets buckets of rank, so a filter keeping fraction k
// reads only the first ceil(k kRankBuckets) buckets.
constexpr int kRankBuckets = 64;
struct CandidateBuffer {
    // The first size entries of each array are the candidates (the arrays
    // only grow, so a buffer reused tile after tile stops allocating).
    std::vector<float> v1, v2, y1, y2, d1, d2, w, rank;  // as in GatherContext
    uint32_t bucketStart[kRankBuckets + 1] = {0};
    size_t size = 0;
    uint64_t read = 0;  // records read: in the visited cells and rank layers
    size_t Size() const { return size; }
    // Room for n candidates in every array (they only grow).
    void Grow(size_t n) {
        for (std::vector<float> *a : {&v1, &v2, &y1, &y2, &d1, &d2, &w, &rank})
            if (a->size() < n) a->resize(n);
    }
    bool sorted = false;  // in rank order (bucketStart holds)
    // Candidates of rank below keep are among the first Prefix(keep) (all
    // of them if unsorted; the filter's rank test still applies).
    size_t Prefix(double keep) const {
        return keep >= 1 || !sorted ? size
                                    : bucketStart[std::min<int>(kRankBuckets, int(std::ceil(keep * kRankBuckets)))];
    }
    // Scratch for the sort, and the runs of records to read.
    std::vector<float> scratch;
    std::vector<uint8_t> bucket;
    std::vector<std::array<uint32_t, 2>> runs;
};

// What all filters of a tile have in common: a box every record inside any
// of them passes, tested while copying so the buffer holds few that no
// filter of the tile wants.
struct TileBounds {
    double x0lo[2], x0hi[2];  // receivers' lateral positions
    double d1lo, d1hi;        // receivers' depths
    double halfWidth[2];      // largest filter half-width
    double validDepth;        // smallest d2max: records with d1 below it are valid for no filter
    double blockedBefore;     // smallest d2min: records blocked before it are left out by every filter
    double shearLo[2], shearHi[2];  // the filters' shears: y + shear dx must reach the light
    double keep;              // largest fraction kept: records of higher rank are needed by none
};
TileBounds BoundsOf(const FilterQuery &q, double keep);
void MergeTileBounds(TileBounds *into, const TileBounds &b);

// Copies the records in the ranges' cells that pass the tile's bounds
// (null: all), sorted by rank bucket; reads only the rank layers below the
// bounds' keep.
void CollectCandidates(const GatherContext &ctx, const VisitRanges &ranges, const TileBounds *bounds,
                       CandidateBuffer *out);
// Whether CollectCandidates and SelectCandidates copy and test 8 records
// at a time with AVX-512 (set at start-up where the CPU has it; tests also
// run the scalar loops): the same buffers either way.
extern bool gCollectAvx512;
// The candidates of `in` (collected for bounds that contain these) that
// pass these bounds, in the same rank order: a group of a tile's filters
// (one depth layer's) selects its own from the tile's buffer, in cache,
// instead of collecting them from the index again.
void SelectCandidates(const GatherContext &ctx, const CandidateBuffer &in, const TileBounds &bounds,
                      CandidateBuffer *out);
// A buffer's candidates (not in rank order: every filter reads them all)
// sorted into square cells of their lateral position at depth dRef, by row
// and within a row by column, so a filter reads only the runs of cells its
// box can reach: a tile's boxes are offset by up to its width, so each
// box holds about half of the tile's candidates (grids 1024x1024, 16 spp:
// 53% inside).
struct CandidateCells {
    double dRef = 0, origin[2] = {0, 0}, width = 1;
    uint32_t n[2] = {0, 0};
    float vmax[2] = {0, 0};       // the candidates' largest |v| per axis
    std::vector<uint32_t> start;  // cell (c0, c1): [start[c1 n0 + c0], start[c1 n0 + c0 + 1])
    std::vector<uint32_t> cellOf, fill;  // scratch
    CandidateBuffer buffer;
};
void SortIntoCells(const CandidateBuffer &in, double dRef, double width, CandidateCells *out);
// The runs of cells (one per row) a box of half-widths hw around x0 at depth
// d1 can reach (conservative: the float rounding of the filter's own test
// included), appended to *ranges.
void CellRanges(const CandidateCells &cells, const double x0[2], const double hw[2], double d1,
                std::vector<std::pair<uint32_t, uint32_t>> *ranges);
// The fraction of every stride-th candidate of `in` that passes bounds:
// what SelectCandidates would keep, estimated.
double SelectedFraction(const GatherContext &ctx, const CandidateBuffer &in, const TileBounds &bounds,
                        uint32_t stride);

}  // namespace slf
