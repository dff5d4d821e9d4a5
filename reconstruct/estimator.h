// The estimator: the kernel that weighs a tile's candidates for each of its
// filters (EvaluateFilter), the post-stratified estimate of V from a
// filter's sums per light cell (PostStratify), and the product over depth
// layers (CombineLayers). The only file built with -O3 -fno-trapping-math
// (with planesplat.cpp): its loops are the ones that must vectorize.
#pragma once

#include "filtershape.h"
#include "gatherindex.h"

namespace slf {

// How a filter's samples become V.
struct EstimatorParams {
    // Filters at their cap on a thin layer read one summed-area table of
    // their plane (planesplat.h); false: every filter weighs every candidate
    // (EvaluateFilter), the reference.
    bool planeTables = true;
    // Post-stratification of a filter's samples over the light: its V is the
    // light-weighted mean, over the cells of the finest partition of the
    // light (lightStrata x lightStrata: 24, 12, 6, 3 or 1, a plain weighted
    // mean), of each cell's weighted visibility, where a cell holding fewer
    // than cellSamples samples takes the one of the nested cell around it
    // (CombineLayers). The sheared samples cover the light unevenly (their
    // light coordinate y' = y + s dx falls off the light more often near its
    // rim), and this removes the bias toward the well-covered part as finely
    // as the samples allow, so the bias falls as the rays grow. Measured
    // against the exact V of the parallel plane (tests/analytic, 16 spp):
    // RMSE 0.0069 with the former fixed 4 x 4 strata, 0.0025 nested
    // (Monte Carlo at 1024 rays: 0.0021).
    int lightStrata = 24;
    double cellSamples = 1;
    // The same for each layer of a product (CombineLayers of two or more):
    // finer cells are better there, down to about a quarter of a sample (the
    // product of coarse cells' means errs where the layers' patterns meet in
    // a cell). Grids at 512x512, 1 spp, pixels of two / three layers: 4 gave
    // RMSE 0.0195 / 0.0271, 2 0.0155 / 0.0216, 1 0.0135 / 0.0189, 0.5 0.0129
    // / 0.0180, 0.25 0.0128 / 0.0179, 0.01 the same. A filter on its own
    // keeps cellSamples: finer is noisier there at 1 spp (trees 0.01345 ->
    // 0.01363 at 0.5).
    double layerCellSamples = 0.25;
};

struct GatherStats {
    uint64_t visited = 0;  // records examined
    uint64_t inside = 0;   // records inside the filter with non-zero weight
};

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
                    const EstimatorParams &params, double *V, GatherStats *stats, FilterCells *cells = nullptr);
// The same over only the candidates in the given ranges of the buffer
// [first, second) (a buffer in cells of lateral position, CandidateCells:
// the ranges of the cells the filter's box can reach; the others weigh
// zero). The sums are the same: the weights are floats summed in double,
// exactly, in any order.
bool EvaluateFilterRanges(const GatherContext &ctx, const CandidateBuffer &candidates,
                          const std::pair<uint32_t, uint32_t> *ranges, size_t rangeCount, const FilterQuery &q,
                          double keep, const EstimatorParams &params, double *V, GatherStats *stats,
                          FilterCells *cells = nullptr);

// V from one filter's sums per fine light cell, post-stratified over the
// light (EstimatorParams::lightStrata): CombineLayers of one layer. False if
// no cell had weight.
bool PostStratify(const GatherContext &ctx, const FilterCells &cells, const EstimatorParams &params, double *V);

// V of a receiver from its depth layers' filters (each FilterQuery with the
// layer's bounds: blocked before it, left out; past it, visible): per
// stratum of the light the product of the layers' transmittances, so each
// layer is estimated from its own wide filter. The product of means equals
// the mean of the product only where the layers' patterns are uncorrelated
// within a stratum, so the strata are as fine as each layer's samples allow:
// per cell of the fine partition of the light (24 x 24), each layer's
// transmittance comes from the finest of the nested 24, 12, 6, 3 and 1
// cells per side around it that holds params.cellSamples of its samples, no
// finer than params.lightStrata (and, for one filter, than three times
// cellSamples samples per cell on average). False if a layer had no sample.
bool CombineLayers(const GatherContext &ctx, const FilterCells *layers, int count, const EstimatorParams &params,
                   double *V);

// One filter on its own, every record: ComputeVisitRanges, CollectCandidates
// and EvaluateFilter.
bool GatherFiltered(const GatherContext &ctx, const double x0[2], double d1, double ownTolerance, double d2min,
                    double d2max,
                    const FilterShape &shape, const EstimatorParams &params, double *V, GatherStats *stats);

}  // namespace slf
