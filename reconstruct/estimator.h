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
    // Post-stratification of the gathered samples over the light: up to this
    // many strata per axis (1 = plain weighted mean).
    int lightStrata = 4;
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
                    int lightStrata, double *V, GatherStats *stats, FilterCells *cells = nullptr);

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
                    const FilterShape &shape, int lightStrata, double *V, GatherStats *stats);

}  // namespace slf
