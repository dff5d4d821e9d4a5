// The sheared reconstruction filter (METHOD.md sections 3-6): its shape for
// one receiver, and the weighted gather of database samples inside it.
#pragma once

#include <array>
#include <cstdint>
#include <vector>

#include "depthbounds.h"
#include "light.h"
#include "raydb.h"

namespace slf {

constexpr uint64_t kAutoMaxCandidates = UINT64_MAX, kAutoMinSamples = UINT64_MAX;

struct FilterParams {
    // Light bandlimit Omega in wavelengths per light diameter: Wy_max = Omega / D.
    // 0: chosen from the database's rays per pixel (AutoBandlimit).
    double bandlimit = 0;
    // Near field: Monte Carlo at d1 <= d2max, blended linearly to the filter
    // at d1 = blend * d2max.
    double blend = 1.1;
    // Cap on the filter half-width, in pixel footprints (the parallel-plane
    // case has unbounded width; the data never covers more than the image).
    // 0: chosen from the database's rays per pixel (AutoMaxRadius).
    double maxRadiusPixels = 0;
    // Cap on the records one filter draws its samples from (0: none):
    // beyond it a uniform random subset (RecordRank). Keeps the cost per
    // pixel bounded as filters widen with the image's resolution.
    // 0 = no cap; kAutoMaxCandidates: 4096 times the cube root of the
    // grid's rays per pixel (AutoMaxCandidates).
    uint64_t maxCandidates = kAutoMaxCandidates;
    // Fewest samples a filter may hold: below, it is widened (the bandlimit
    // halved, up to three times). 0: never. kAutoMinSamples: AutoMinSamples
    // (not the default: see there).
    uint64_t minSamples = 32;
    // Pixels per side of the tiles that gather their candidates together.
    uint32_t tileSize = 8;
    // Divide each sample's weight by the light coverage of its sheared light
    // coordinate (see LightCoverage).
    // Off by default: with post-stratification it changed RMSE by under 2%
    // on the grid scene and cost 50% more time (README, "Measurements").
    bool coverageCorrection = false;
    // Filters at their cap, on a tile's shared plane depth, from one
    // summed-area table of the tile's samples (planesplat.h); false: every
    // filter weighs every candidate (EvaluateFilter), the reference.
    bool planeSplat = true;
    // Post-stratification of the gathered samples over the light: up to this
    // many strata per axis (1 = plain weighted mean).
    int lightStrata = 4;
    // Depth bounds per receiver (DepthBoundsMap) or the database's global ones.
    bool localBounds = true;
    // Widen the local-bounds frustum to the filter's support and recompute.
    bool frustumFromSupport = false;
    // Experimental (hidden options, docs/DEPTHBOUNDS.md): the local-bounds
    // frustum's receiver end in pixel footprints (PixelFrustumMargin: 2; the
    // near-field decision of sample keeps 2), and a post-pass widening each
    // receiver's bounds to the union of its same-surface 3x3 neighbours'.
    double frustumMargin = 2;
    bool smoothBounds = false;
    // Depth layers (SplitDepthLayers): a receiver whose occluders lie in
    // depth intervals far apart gets one filter per layer, each with the
    // narrow wedge of its own layer, and V is the product of the layers'
    // transmittances per light stratum. 1: one filter over the whole wedge.
    int depthLayers = 3;
    // A gap between layers is at least this fraction of the wedge's range
    // of inverse slopes.
    double layerGap = 0.25;
    // CombineLayers' fewest samples per light cell of a layer.
    double layerCellSamples = 1;
};

// The default light bandlimit (FilterParams::bandlimit = 0), from the rays
// per pixel in the grid. A filter holds about spp (sigma1 / fp1)
// (sigma2 / fp2) samples, sigma_k = D_k / (Omega ds) (METHOD.md section 8):
// a higher Omega keeps more of the light's frequencies (less blur: the bias)
// and fewer samples (more noise). With the squared bias falling as 1 / Omega
// and the variance growing as Omega^2 / spp the error is least at Omega
// proportional to spp^(1/3). Measured at 512x512 (README, "Convergence"):
// on grids the best fixed bandlimits were 2, 2.5 and 4 at 1, 4 and 16 spp,
// nearly the same at 1 spp from 128x128 to 512x512 (so no footprint term);
// trees and complex do better lower at 1 spp (1.2-1.5). 1.9 spp^(1/3),
// within [1, 64]. (1.6 with --min-samples auto measured better at 512x512
// on grids, trees and complex, but see AutoMinSamples.)
constexpr double kAutoBandlimitAtOneRay = 1.9;
double AutoBandlimit(double raysPerPixel);
// The default fewest samples per filter: 32 sqrt(spp), at least 32. The
// bandlimit rises with the rays everywhere, but where the wedge is wide
// (trees under their canopy) the filter then holds too few samples; the
// floor rising with the rays widens those filters back, per pixel. Measured
// at 512x512 against 2048-ray references: trees at 4 spp 0.01477 (floor 32)
// -> 0.01286 (64), at 16 spp 0.00953 -> 0.00859 (128); grids unchanged
// (4 spp 0.01810 -> 0.01806, 16 spp 0.01205 -> 0.01200). Not the default:
// at 128x128 (the interop test's rectangle-light scene, 4 spp) it made the
// error 0.0425 -> 0.0553, worse than Monte Carlo at 16 spp: widening to 64
// samples there blurs across the shadows. The floor should also follow the
// resolution; measuring that is left to do.
uint64_t AutoMinSamples(double raysPerPixel);
// The default cap on records per filter: grows as the cube root of the rays
// per pixel, as the records inside an automatically sized filter do.
uint64_t AutoMaxCandidates(double raysPerPixel);
// The default cap on the filter half-width (FilterParams::maxRadiusPixels =
// 0): 22.6 n^(-1/4) pixels for n rays per pixel, within [2, 48]. A thin
// layer's filter (one grid, a depth layer) has no width from the theory
// (its wedge is nearly a plane), so the cap is its width: wider, more
// samples and less noise; narrower, less of the bias of reprojecting every
// sample with one shear and of multiplying the layers' means. Measured on
// grids at 512x512 (README, "Convergence"), RMSE by cap in pixels: 1 spp 32:
// 0.0125, 22.6: 0.0125, 16: 0.0141; 4 spp 32: 0.00826, 22.6: 0.00794, 11.3:
// 0.00786; 16 spp 32: 0.00671, 16: 0.00602, 11.3: 0.00524, 8: 0.00498, 5.7:
// 0.00563; the time falls with the area (16 spp: 115 s at 32, 32 s at
// 11.3). Where one plane really is the occluder (tests/analytic: the
// parallel plane) the widest filter is exact and a cap only adds noise:
// n^(-3/8) (8 pixels at 16 spp) took its 16-spp error from 0.0077 to 0.0114,
// n^(-1/4) gives 0.0082.
constexpr double kAutoMaxRadiusAtOneRay = 22.6;
double AutoMaxRadius(double raysPerPixel);

struct FilterShape {
    bool useFilter = false;    // false: receiver in the near field (d1 <= d2max)
    bool sheared[2] = {false, false};
    double halfWidth[2] = {0, 0};  // box half-width along x_k (world units)
    double shear[2] = {0, 0};      // y' = y + shear * dx
    double primalScale[2] = {0, 0};  // eq. 9, finite (clamped) for output
    double blendT = 0;         // weight of the filtered estimate, in [0, 1]
};

// Filter for a receiver at depth d1 with the given pixel footprint along the
// light axes, for occluders in [d2min, d2max] (d2max >= d2min >= 0).
FilterShape ComputeFilterShape(double d1, const double footprint[2], double d2min, double d2max, const Light &light,
                               const FilterParams &params);

// Fraction of the box of light-coordinate shifts u in [-h1, h1] x [-h2, h2]
// for which y' - u lies on the light: the density, relative to the light's
// centre, with which the sheared samples cover light coordinate y'. Samples
// whose y' is poorly covered (near the rim when the shear is large) are
// weighted up by its inverse so the estimate is not biased toward the
// light's centre. Exact for rectangles (product of overlaps) and discs
// (disc-rectangle intersection area).
double LightCoverage(const Light &light, double y1, double y2, double h1, double h2);

// Area of the disc of radius R centred at the origin intersected with the
// rectangle [x0, x1] x [y0, y1].
double DiscRectangleArea(double R, double x0, double x1, double y0, double y1);

// One layer of a receiver's occluders: a depth range.
struct DepthLayer {
    double lo, hi;
};
// Splits a receiver's occluder depth intervals (sorted, disjoint; from
// DepthBoundsMap::QueryIntervals) into at most maxLayers layers, at the
// widest gaps in inverse slope s = d2 / (d1 - d2) (what the filter's width
// follows) that are at least minGap times the whole range of s. One layer,
// the whole range, where no gap is that wide.
std::vector<DepthLayer> SplitDepthLayers(double d1, const std::vector<DepthBoundsMap::Interval> &intervals,
                                         int maxLayers, double minGap);

struct GatherStats {
    uint64_t visited = 0;  // records examined
    uint64_t inside = 0;   // records inside the filter with non-zero weight
};

// Light weight of each cell of a B x B partition (B = 1..4) of the light's
// bounding box, and of the fine partition (kFineStrata per side): the
// profile's integral over cell and light.
constexpr int kFineStrata = 24;  // light cells per axis of the fine partition
struct LightStrata {
    double w[4][16];  // [B - 1][cell]
    double fine[kFineStrata * kFineStrata];
};
LightStrata ComputeLightStrata(const Light &light);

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
};

// Light cells per axis (1, 2, 4 or 8) and p cells per axis for records
// spread over [pMin, pMax]: the grid with the least modelled cost (a cost
// per run of contiguous cells and one per record read) over the hinted
// filters. Without hints: 8 x 8 light cells and about 2 records per cell,
// as the database's own grid. lightCells (tests): only that many.
GatherGrid ChooseGatherGrid(double dRef, const double pMin[2], const double pMax[2], uint64_t records,
                            const Light &light, const std::vector<GatherHint> &hints, uint32_t lightCells = 0);

// What every gather over one database shares, computed once.
struct GatherContext {
    // hints: the filters the gathers will serve, to size the index.
    explicit GatherContext(const RayDatabase &db, const std::vector<GatherHint> &hints = {},
                           uint32_t lightCells = 0);
    const RayDatabase &db;
    LightStrata strata;
    GatherGrid grid;
    // The grid's records by rank layer and, within a layer, in the
    // database's cell order: one 32-byte record each, as a gather reads
    // many short runs of them (a cell holds a few records).
    struct Record {
        float v1, v2, y1, y2, d1, d2;
        // 1 / (rays the record's pixel has in the grid): a pixel with more
        // rays in the grid than its neighbours would otherwise weigh more
        // inside every filter that reaches it, biasing the estimate toward
        // that receiver; this weighs every pixel's rays as one.
        float w;
        float rank;  // RecordRank of its index in the database
    };
    std::vector<Record> records;
    // Layer j's records in cell c of the grid start at
    // cellStart[j * (grid.CellCount() + 1) + c]; allStart[c] counts those of
    // every layer in the cells before c.
    std::vector<uint32_t> cellStart, allStart;
};

// One receiver's filter: what a gather needs to know about it.
struct FilterQuery {
    double x0[2] = {0, 0};     // receiver's lateral position in the light frame
    double d1 = 0;             // its depth
    double ownTolerance = 0;   // OwnSurfaceTolerance of the receiver
    // The receiver's occluder depth bounds. Only samples whose own receiver
    // lies at d1 >= d2max are valid (they observed every occluder depth).
    // A sample blocked at a depth outside [d2min, d2max] was blocked by an
    // occluder no ray of this receiver meets (METHOD.md section 9): past
    // d2max it was free through the whole range, so it counts as visible;
    // before d2min its ray was not observed in the range, so it is left out.
    double d2min = 0, d2max = 0;
    FilterShape shape;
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
void MergeVisitRanges(VisitRanges *into, const VisitRanges &r, const GatherGrid &g);
// Grid cells the ranges cover: the cost of collecting them.
uint64_t VisitCellCount(const VisitRanges &r, const GatherGrid &g);
// Records in the ranges' cells.
uint64_t VisitRecordCount(const GatherContext &ctx, const VisitRanges &r);

// Every record has a rank in [0, 1), a hash of its index in the database:
// the records of rank below k are a uniform random subset of fraction k of
// any set of records, nested in k. A filter whose cells hold more records
// than FilterParams::maxCandidates uses only those below
// k = maxCandidates / records (METHOD.md section 8: a wide filter holds far
// more samples than its variance needs). Neighbouring filters keep nearly
// the same subset, so the subsampling noise varies smoothly.
float RecordRank(uint64_t index);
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
    double keep;              // largest fraction kept: records of higher rank are needed by none
};
TileBounds BoundsOf(const FilterQuery &q, double keep);
void MergeTileBounds(TileBounds *into, const TileBounds &b);

// Copies the records in the ranges' cells that pass the tile's bounds
// (null: all), sorted by rank bucket; reads only the rank layers below the
// bounds' keep.
void CollectCandidates(const GatherContext &ctx, const VisitRanges &ranges, const TileBounds *bounds,
                       CandidateBuffer *out);

// Weighted estimate sum(w vis) / sum(w) over the candidates of rank below
// keep inside the filter centred on lateral x0 at depth d1. Only samples
// whose own receiver lies beyond d2max are used: they alone observed every
// occluder depth. The weighted samples are post-stratified over the light
// (LightStrata). Returns false if no sample had weight. stats->visited
// counts the candidates examined.
// cells (optional): the weighted sums per cell of the fine partition of the
// light, for CombineLayers.
struct FilterCells {
    double w[kFineStrata * kFineStrata], wv[kFineStrata * kFineStrata];
    uint64_t inside;
};
bool EvaluateFilter(const GatherContext &ctx, const CandidateBuffer &candidates, const FilterQuery &q, double keep,
                    const FilterParams &params, double *V, GatherStats *stats, FilterCells *cells = nullptr);

// V from one filter's sums per fine light cell: the weighted visibility of
// each cell of a B x B partition of the light (B up to lightStrata, fewer
// where few samples: sqrt(inside / 8)), combined with the cells' light
// weights. False if no stratum had weight.
bool PostStratify(const GatherContext &ctx, const FilterCells &cells, int lightStrata, double *V);

// V of a receiver from its depth layers' filters (each FilterQuery with the
// layer's bounds: blocked before it, left out; past it, visible): per
// stratum of the light the product of the layers' transmittances, so each
// layer is estimated from its own wide filter. The product of means equals
// the mean of the product only where the layers' patterns are uncorrelated
// within a stratum, so the strata are as fine as each layer's samples allow:
// per cell of the fine partition of the light (24 x 24), each layer's
// transmittance comes from the finest of the nested 24, 12, 6, 3 and 1
// cells per side around it that holds minPerCell of its samples. False if a layer
// had no sample.
bool CombineLayers(const GatherContext &ctx, const FilterCells *layers, int count, double minPerCell, double *V);

// One filter on its own, every record: ComputeVisitRanges, CollectCandidates
// and EvaluateFilter.
bool GatherFiltered(const GatherContext &ctx, const double x0[2], double d1, double ownTolerance, double d2min,
                    double d2max,
                    const FilterShape &shape, const FilterParams &params, double *V, GatherStats *stats);

}  // namespace slf
