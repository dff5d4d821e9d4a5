#include "tilegather.h"

#include <algorithm>
#include <cmath>

#include <tbb/parallel_for.h>

namespace slf {

namespace {
// A depth layer's filters select their own candidates from the tile's
// buffer when an estimate says fewer than this fraction of them pass.
constexpr double kSelectBelow = 0.8;
// Filters of one buffer read it by cells of lateral position (SortIntoCells)
// from this many on, the cells this fraction of their smallest half-width.
constexpr size_t kCellsFromFilters = 8;
constexpr double kCellsPerHalfWidth = 4;
}  // namespace

void BuildGather(PixelContext *ctx) {
    const uint32_t W = ctx->rc.width, H = ctx->rc.height;
    const uint32_t step = std::max<uint32_t>(1, uint32_t(std::sqrt(double(W) * H / 4096.0)));
    const double tile = 0.5 * (std::max<uint32_t>(1, ctx->params.gather.tileSize) - 1);
    // Per row of hinted pixels in parallel (each pixel a lone query of the
    // whole bounds map), then concatenated in row order: the hints of one
    // thread (their order feeds BuildPlaneTables).
    std::vector<uint32_t> rows;
    for (uint32_t y = step / 2; y < H; y += step) rows.push_back(y);
    std::vector<std::vector<GatherHint>> rowHints(rows.size());
    std::vector<std::vector<PlaneKey>> rowPlaneHints(rows.size());
    tbb::parallel_for(size_t(0), rows.size(), [&](size_t r) {
        const uint32_t y = rows[r];
        for (uint32_t x = step / 2; x < W; x += step) {
            const size_t i = size_t(y) * W + x;
            if (!ctx->rc.Hit(i)) continue;
            const PixelPlan plan = PlanPixel(*ctx, x, y);
            if (plan.done || !plan.q.shape.useFilter) continue;
            for (int l = 0; l < plan.FilterCount(); ++l) {
                const FilterQuery &f = plan.Filter(l);
                GatherHint h;
                h.d1 = plan.q.d1;
                for (int k = 0; k < 2; ++k) {
                    h.halfWidth[k] = f.shape.halfWidth[k] + tile * plan.footprint[k];
                    h.shear[k] = f.shape.shearLo[k];  // the widest visit (own depths)
                }
                rowHints[r].push_back(h);
                if (SplatEligible(f, plan.footprint, ctx->params.shape.maxRadiusPixels, ctx->db.Header().light))
                    rowPlaneHints[r].push_back({SplatPlaneDepth(f), f.d2min, f.d2max, f.d1});
            }
        }
    });
    std::vector<GatherHint> hints;
    std::vector<PlaneKey> planeHints;
    for (size_t r = 0; r < rows.size(); ++r) {
        hints.insert(hints.end(), rowHints[r].begin(), rowHints[r].end());
        planeHints.insert(planeHints.end(), rowPlaneHints[r].begin(), rowPlaneHints[r].end());
    }
    ctx->gatherIndex = std::make_unique<GatherContext>(ctx->db, hints);
    ctx->gatherHints = hints.size();
    if (ctx->params.estimator.planeTables) BuildPlaneTables(ctx->gather(), std::move(planeHints), PlaneMaxThickness(ctx->raysPerPixel), &ctx->planes);
}


void TileGather::Results::Reset(size_t n) {
    V.assign(n, 0);
    have.assign(n, 0);
    stats.assign(n, GatherStats{});
    if (cells.size() < n) cells.resize(n);
}

std::vector<TileGather::PlanResult> TileGather::Run(std::vector<PixelPlan> &tilePlans, const std::vector<uint32_t> &tileX,
                                                    const std::vector<uint32_t> &tileY) {
    plans = &tilePlans;
    px = &tileX;
    py = &tileY;
    jobPlan.clear();
    jobFilter.clear();
    for (uint32_t m = 0; m < plans->size(); ++m) {
        const PixelPlan &p = (*plans)[m];
        if (p.done || !p.q.shape.useFilter) continue;
        for (int l = 0; l < p.FilterCount(); ++l) {
            jobPlan.push_back(m);
            jobFilter.push_back(l);
        }
    }
    const size_t count = jobPlan.size();
    query.resize(count);
    ranges.resize(count);
    cost.assign(count, 0);
    keep.assign(count, 1.0);
    plane.assign(count, -1);
    result.Reset(count);
    if (count == 0) return ByPlan();
    jobs.resize(count);
    for (uint32_t j = 0; j < count; ++j) jobs[j] = j, Prepare(j, JobQuery(j));
    Gather(jobs.data(), jobs.size(), &result);
    shortOf.clear();
    for (uint32_t j = 0; j < count; ++j)
        if (result.stats[j].inside < ctx.params.gather.minSamples) shortOf.push_back(j);
    if (!shortOf.empty()) Widen();
    return ByPlan();
}

std::vector<TileGather::PlanResult> TileGather::ByPlan() const {
    std::vector<PlanResult> out(plans->size());
    for (size_t j = 0; j < jobPlan.size();) {
        const uint32_t m = jobPlan[j];
        size_t end = j;
        while (end < jobPlan.size() && jobPlan[end] == m) ++end;
        PlanResult &r = out[m];
        for (size_t k = j; k < end; ++k) {
            r.stats.visited += result.stats[k].visited;
            r.stats.inside += result.stats[k].inside;
        }
        if (!Layered(uint32_t(j))) {
            r.have = result.have[j];
            r.V = result.V[j];
        } else {
            r.have = CombineLayers(ctx.gather(), &result.cells[j], int(end - j), ctx.params.estimator, &r.V);
        }
        j = end;
    }
    return out;
}

void TileGather::Prepare(uint32_t j, const FilterQuery &q) {
    query[j] = q;
    plane[j] = -1;
    if (ctx.params.estimator.planeTables &&
        SplatEligible(q, (*plans)[jobPlan[j]].footprint, ctx.params.shape.maxRadiusPixels, ctx.db.Header().light))
        plane[j] = ctx.planes.Find(q);
    if (plane[j] >= 0) return;  // no candidates to collect
    ranges[j] = ComputeVisitRanges(ctx.gather(), q);
    cost[j] = VisitCellCount(ranges[j], ctx.gather().grid);
    keep[j] = ctx.params.gather.maxCandidates > 0
                  ? KeepFraction(CapRecordCount(ctx.gather(), q, ranges[j]), ctx.params.gather.maxCandidates)
                  : 1.0;
}

size_t TileGather::ServeFromPlanes(uint32_t *members, size_t count, TileGather::Results *out) {
    size_t left = 0;
    for (size_t k = 0; k < count; ++k) {
        const uint32_t j = members[k];
        if (plane[j] < 0) {
            members[left++] = j;
            continue;
        }
        FilterCells local;
        FilterCells &cells = Layered(j) ? out->cells[j] : local;
        EvaluatePlaneSplat(ctx.gather(), ctx.planes.planes[size_t(plane[j])], query[j], &cells);
        double v = 0;
        out->have[j] = PostStratify(ctx.gather(), cells, ctx.params.estimator, &v);
        out->V[j] = v;
        out->stats[j].inside += cells.inside;
        ++tableFilters;
    }
    return left;
}

void TileGather::Gather(uint32_t *members, size_t count, TileGather::Results *out) {
    count = ServeFromPlanes(members, count, out);
    if (count == 0) return;
    VisitRanges merged = ranges[members[0]];
    TileBounds bounds = BoundsOf(query[members[0]], keep[members[0]]);
    uint64_t largest = cost[members[0]];
    for (size_t k = 1; k < count; ++k) {
        MergeVisitRanges(&merged, ranges[members[k]], ctx.gather().grid);
        MergeTileBounds(&bounds, BoundsOf(query[members[k]], keep[members[k]]));
        largest = std::max(largest, cost[members[k]]);
    }
    if (count > 1 && VisitCellCount(merged, ctx.gather().grid) > 2 * largest + 16) {
        // Split along the longer side of the members' bounding box.
        uint32_t x0 = UINT32_MAX, x1 = 0, y0 = UINT32_MAX, y1 = 0;
        for (size_t k = 0; k < count; ++k) {
            const uint32_t m = jobPlan[members[k]];
            x0 = std::min(x0, (*px)[m]), x1 = std::max(x1, (*px)[m]);
            y0 = std::min(y0, (*py)[m]), y1 = std::max(y1, (*py)[m]);
        }
        // Filters of different depth layers need different parts of
        // the database (their shears differ): split at the widest gap
        // between the layers' middle depths first, if any.
        auto middle = [&](uint32_t j) { return 0.5 * (query[j].d2min + query[j].d2max); };
        std::sort(members, members + count, [&](uint32_t a, uint32_t b) { return middle(a) < middle(b); });
        size_t cut = 0;
        double widest = 0;
        for (size_t k = 1; k < count; ++k) {
            const double gap = (middle(members[k]) - middle(members[k - 1])) / query[members[k]].d1;
            if (gap > widest) widest = gap, cut = k;
        }
        uint32_t *split;
        if (widest > 0.05) {
            split = members + cut;
        } else if (x1 == x0 && y1 == y0) {
            split = members + count / 2;
        } else {
            const bool alongX = x1 - x0 >= y1 - y0;
            const uint32_t mid = alongX ? (x0 + x1 + 1) / 2 : (y0 + y1 + 1) / 2;
            split = std::partition(members, members + count, [&](uint32_t j) {
                return (alongX ? (*px)[jobPlan[j]] : (*py)[jobPlan[j]]) < mid;
            });
        }
        const size_t left = size_t(split - members);
        if (left > 0 && left < count) {
            Gather(members, left, out);
            Gather(split, count - left, out);
            return;
        }
    }
    CollectCandidates(ctx.gather(), merged, &bounds, &buffer);
    read += buffer.read;
    // Per depth layer (the k-th filter of each plan): a layer's filters
    // share their shear, and those behind the first leave out the records
    // blocked before them (a canopy's slabs: half of them), so each layer
    // selects its own candidates from the buffer (trees, 512x512, 16 spp:
    // 46,000 -> 22,000 candidates per pixel).
    std::stable_sort(members, members + count, [&](uint32_t a, uint32_t b) { return jobFilter[a] < jobFilter[b]; });
    const bool oneLayer = jobFilter[members[0]] == jobFilter[members[count - 1]];
    for (size_t first = 0; first < count;) {
        size_t end = first;
        while (end < count && jobFilter[members[end]] == jobFilter[members[first]]) ++end;
        const CandidateBuffer *candidates = &buffer;
        if (!oneLayer) {
            TileBounds layerBounds = BoundsOf(query[members[first]], keep[members[first]]);
            for (size_t k = first + 1; k < end; ++k)
                MergeTileBounds(&layerBounds, BoundsOf(query[members[k]], keep[members[k]]));
            // Only where it leaves out enough: a pass over the buffer costs
            // about what evaluating it does for one filter.
            if (SelectedFraction(ctx.gather(), buffer, layerBounds, 16) < kSelectBelow) {
                SelectCandidates(ctx.gather(), buffer, layerBounds, &layerBuffer);
                candidates = &layerBuffer;
            }
        }
        // Many filters over one buffer not in rank order: each reads only
        // the cells of lateral position its box reaches.
        const bool byCells = !candidates->sorted && end - first >= kCellsFromFilters;
        if (byCells) {
            double d1 = 0, hw = INFINITY;
            for (size_t k = first; k < end; ++k) {
                const FilterQuery &q = query[members[k]];
                d1 += q.d1;
                hw = std::min({hw, q.shape.halfWidth[0], q.shape.halfWidth[1]});
            }
            SortIntoCells(*candidates, d1 / double(end - first), std::max(hw / kCellsPerHalfWidth, 1e-9), &lateralCells);
        }
        for (size_t k = first; k < end; ++k) {
            const uint32_t j = members[k];
            double v = 0;
            FilterCells *layerCells = Layered(j) ? &out->cells[j] : nullptr;
            if (byCells) {
                cellRanges.clear();
                CellRanges(lateralCells, query[j].x0, query[j].shape.halfWidth, query[j].d1, &cellRanges);
                out->have[j] = EvaluateFilterRanges(ctx.gather(), lateralCells.buffer, cellRanges.data(), cellRanges.size(),
                                                    query[j], keep[j], ctx.params.estimator, &v, &out->stats[j],
                                                    layerCells);
            } else {
                out->have[j] = EvaluateFilter(ctx.gather(), *candidates, query[j], keep[j], ctx.params.estimator, &v,
                                              &out->stats[j], layerCells);
            }
            out->V[j] = v;
        }
        first = end;
    }
}

namespace {
// Whether two shapes gather the same samples with the same weights.
bool SameBox(const FilterShape &a, const FilterShape &b) {
    return a.useFilter == b.useFilter && a.halfWidth[0] == b.halfWidth[0] && a.halfWidth[1] == b.halfWidth[1] &&
           a.shear[0] == b.shear[0] && a.shear[1] == b.shear[1] && a.ownDepth == b.ownDepth &&
           a.shearLo[0] == b.shearLo[0] && a.shearLo[1] == b.shearLo[1] && a.shearHi[0] == b.shearHi[0] &&
           a.shearHi[1] == b.shearHi[1];
}
}  // namespace

void TileGather::Widen() {
    const Light &L = ctx.db.Header().light;
    ShapeParams wide = ctx.params.shape;
    for (double factor : {2.0, 4.0, 8.0}) {
        if (shortOf.empty()) break;
        wide.bandlimit = ctx.params.shape.bandlimit / factor;
        trial.Reset(jobPlan.size());
        trialJobs.clear();  // Gather reorders and compacts its members
        for (uint32_t j : shortOf) {
            const FilterShape before = query[j].shape;
            const bool gathered = plane[j] < 0;
            FilterQuery q = JobQuery(j);
            q.shape = ComputeFilterShape(q.d1, (*plans)[jobPlan[j]].footprint, q.d2min, q.d2max, L, wide);
            Prepare(j, q);
            // The same box and shear gathered again give the same sums: a
            // filter already at its width cap (or 2 a / s) gains nothing
            // here. Widening's trials read two thirds of the records on
            // foliage 1024x1024, 1 spp, and these a third of those; at
            // 512x512, 4 and 16 spp, skipping them cut trees', complex's and
            // foliage's filter time by 19-26%.
            if (gathered && plane[j] < 0 && SameBox(before, q.shape)) continue;
            trialJobs.push_back(j);
        }
        Gather(trialJobs.data(), trialJobs.size(), &trial);
        size_t still = 0;
        for (uint32_t j : shortOf) {
            const GatherStats &st = trial.stats[j];
            result.stats[j].visited += st.visited;
            if (trial.have[j] && st.inside > result.stats[j].inside) {
                PixelResult &r = (*plans)[jobPlan[j]].r;
                result.stats[j].inside = st.inside;
                result.have[j] = true;
                result.V[j] = trial.V[j];
                if (Layered(j)) result.cells[j] = trial.cells[j];
                const float scale = float(std::min(query[j].shape.primalScale[0], query[j].shape.primalScale[1]));
                r.primalScale = Layered(j) ? std::min(r.primalScale, scale) : scale;
                r.widened = std::max(r.widened, float(factor));
            }
            if (result.stats[j].inside < ctx.params.gather.minSamples) shortOf[still++] = j;
        }
        shortOf.resize(still);
    }
}

}  // namespace slf
