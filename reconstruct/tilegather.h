// Step 3 for a tile of pixels: their filters gathered together (TileGather),
// and the gather index and plane tables sized for the image's filters
// (BuildGather).
#pragma once

#include <vector>

#include "estimator.h"
#include "gatherindex.h"
#include "pixelplan.h"

namespace slf {

// Builds ctx's gather index, sized for the filters of about 4096 pixels
// spread over the image (each widened by its tile: GatherHint), and the
// plane tables of the planes many of them share (BuildPlaneTables).
void BuildGather(PixelContext *ctx);

// One tile's filters, gathered together: their candidates are collected
// once into a buffer every filter evaluates from cache. Filters that need
// far apart parts of the database (a tile across an occluder's edge, where
// depths jump) are split into halves until the merged ranges cost at most
// twice the largest single one. Filters that read a plane table collect
// nothing. A job is one filter: a plan's own, or one of its depth layers'.
class TileGather {
  public:
    explicit TileGather(const PixelContext &context) : ctx(context) {}

    // Each plan's filtered estimate (have: some sample had weight).
    struct PlanResult {
        bool have = false;
        double V = 0;
        GatherStats stats;
    };
    // Gathers every filter of plans (px, py: each plan's pixel) and returns
    // each plan's estimate. A filter holding fewer than
    // GatherParams::minSamples samples (a wide wedge makes it narrower than
    // the sample spacing: a few samples, each all or nothing) is recomputed
    // at half, a quarter, an eighth of the light bandlimit until it holds
    // enough (Widen): more blur, far less noise. Updates the plans'
    // primalScale and widened.
    std::vector<PlanResult> Run(std::vector<PixelPlan> &plans, const std::vector<uint32_t> &px,
                                const std::vector<uint32_t> &py);

    // Records copied out of the gather index, and filters served by tables,
    // over every Run.
    uint64_t read = 0, tableFilters = 0;

  private:
    // Per job: the gather's result (final), and a trial's.
    struct Results {
        std::vector<double> V;
        std::vector<uint8_t> have;
        std::vector<GatherStats> stats;
        std::vector<FilterCells> cells;  // layer jobs only
        void Reset(size_t n);
    };
    const FilterQuery &JobQuery(uint32_t j) const { return (*plans)[jobPlan[j]].Filter(jobFilter[j]); }
    bool Layered(uint32_t j) const { return (*plans)[jobPlan[j]].Layered(); }
    // Job j's ranges, cost and kept fraction for filter q, or its table.
    void Prepare(uint32_t j, const FilterQuery &q);
    // Evaluates the members that read a plane table and moves the others to
    // the front: returns their count.
    size_t ServeFromPlanes(uint32_t *members, size_t count, Results *out);
    void Gather(uint32_t *members, size_t count, Results *out);
    void Widen();
    std::vector<PlanResult> ByPlan() const;

    const PixelContext &ctx;
    std::vector<PixelPlan> *plans = nullptr;
    const std::vector<uint32_t> *px = nullptr, *py = nullptr;
    // Per job: its plan and which of the plan's filters (PixelPlan::Filter)
    // it is, the filter being gathered (the job's own, or a widened trial),
    // its ranges, their cell count, the fraction of records kept, and the
    // plane table it reads (-1: it gathers).
    std::vector<uint32_t> jobPlan;
    std::vector<int> jobFilter;
    std::vector<FilterQuery> query;
    std::vector<VisitRanges> ranges;
    std::vector<uint64_t> cost;
    std::vector<double> keep;
    std::vector<int32_t> plane;
    Results result, trial;
    CandidateBuffer buffer, layerBuffer;
    CandidateCells lateralCells;  // a buffer by cells of lateral position (SortIntoCells)
    std::vector<std::pair<uint32_t, uint32_t>> cellRanges;
    std::vector<uint32_t> shortOf;  // jobs with fewer than minSamples samples
    std::vector<uint32_t> trialJobs;
    std::vector<uint32_t> jobs;
};

}  // namespace slf
