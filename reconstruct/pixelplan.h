// Steps 1 and 2 of a pixel's reconstruction (METHOD.md sections 3-6 and 9),
// before any gather: its occluders' depth bounds (DepthBoundsMap), its
// sheared filter and, where the wedge is wide, its depth layers' filters.
// Also what every pixel reads (PixelContext), with the parameters resolved.
#pragma once

#include <memory>
#include <vector>

#include "axisaligned.h"
#include "depthbounds.h"
#include "estimator.h"
#include "exr.h"
#include "filtershape.h"
#include "gatherindex.h"
#include "lattice.h"
#include "planesplat.h"
#include "raydb.h"

namespace slf {

// Every parameter that changes the image, by the part of the method it
// belongs to.
enum class FilterKind { Sheared, AxisAligned };
struct ReconstructParams {
    // The sheared filter (the method), or Mehta et al.'s axis-aligned one
    // (axisaligned.h), for comparison and where the wedge is wide.
    FilterKind filter = FilterKind::Sheared;
    AxisAlignedParams axisAligned;
    ShapeParams shape;
    LayerParams layers;
    GatherParams gather;
    EstimatorParams estimator;
    // Depth bounds per receiver (DepthBoundsMap) or the database's global ones.
    bool localBounds = true;
    // Which pixels are filtered and which interpolated (lattice.h).
    LatticeParams lattice;
};

// Everything one pixel's reconstruction reads, shared by all pixels.
struct PixelContext {
    PixelContext(const RayDatabase &database, const Receivers &receivers, const ReconstructParams &p);
    const RayDatabase &db;
    const Receivers &rc;
    // The receivers' footprints with grazing ones clamped
    // (ClampGrazingFootprints, as sample's decisions use them): every
    // frustum and filter is sized from these.
    std::vector<float> footprint[2];
    // The caller's parameters with the automatic ones (bandlimit, width cap,
    // fewest samples, record cap) resolved from the database's rays per pixel.
    ReconstructParams params;
    // Rays per receiver in the database's filtered records: the density the
    // automatic parameters follow.
    double raysPerPixel = 1;
    std::unique_ptr<DepthBoundsMap> boundsMap;  // null: global bounds
    bool anyOccluder;
    // Built once the filters they serve are known (BuildGather).
    std::unique_ptr<GatherContext> gatherIndex;
    const GatherContext &gather() const { return *gatherIndex; }
    uint64_t gatherHints = 0;
    PlaneTables planes;
    // Per pixel: 1 where it has rays of its own and its filter would not
    // be worth blending with them (FilterWorthBlending, d1 below
    // OwnRaysFactor times Query's d2max): it takes its own rays alone
    // (FindOwnRaysAlone, before any CollectTileRuns; empty: none).
    std::vector<uint8_t> ownRaysAlone;
};

// ctx->ownRaysAlone for every pixel with rays of its own, by groups of 32 x
// 32 pixels of only those (NearFieldGroup: the same answer per receiver as
// alone). Foliage at 1024x1024, 1 spp: 73,000 such pixels, whose decision
// by each tile of the lattice's passes (8 x 8 pixels) was 4.8% of
// reconstruct's profile.
void FindOwnRaysAlone(PixelContext *ctx);

enum class PixelKind { Unlit, Lit, Filtered, NearField };

struct PixelResult {
    double V = 0;
    PixelKind kind = PixelKind::Lit;
    bool fallback = false;  // the near-field estimate borrowed neighbours' rays or had none
    bool contradicted = false;  // its own rays contradicted its filter (FilterContradictsOwnRays)
    float samples = 0, visited = 0, primalScale = 0, d2min = -1, d2max = -1, blend = 0, own = 0;
    float widened = 1;  // factor the bandlimit was divided by (GatherParams::minSamples)
    float layers = 0;   // depth layers filtered (PixelPlan::layerCount, 1: one filter)
    double ownV = -1;   // filtered pixels with enough rays of their own: their Monte Carlo estimate
};

// A pixel's depth bounds and filter (steps 1 and 2), before any gather.
constexpr int kMaxDepthLayers = 8;
struct PixelPlan {
    PixelResult r;
    bool done = false;  // r is final: unlit, or no occluder in the frustum
    FilterQuery q;
    double footprint[2] = {0, 0};  // to recompute the filter (GatherParams::minSamples)
    // Depth layers (LayerParams): with two or more, one filter per layer
    // replaces q's, V from CombineLayers.
    int layerCount = 0;
    FilterQuery layer[kMaxDepthLayers];
    // The filters the pixel gathers: its own, or its layers'.
    bool Layered() const { return layerCount > 1; }
    int FilterCount() const { return Layered() ? layerCount : 1; }
    const FilterQuery &Filter(int k) const { return Layered() ? layer[k] : q; }
};

// group: the runs of the depth bounds map that meet the frustums of the
// pixel's tile (CollectTileRuns), or null to query the whole map.
// onOwnRays: the pixel takes its own rays alone (CollectTileRuns found its
// filter not worth blending): no bounds, no filter.
PixelPlan PlanPixel(const PixelContext &ctx, uint32_t x, uint32_t y, const DepthBoundsMap::GroupRuns *group = nullptr,
                    bool onOwnRays = false);

// The frustum PlanPixel queries for the receiver of pixel i (its light depth
// d1 <= 0 where it is not lit).
DepthBoundsMap::Receiver PixelFrustum(const PixelContext &ctx, size_t i);

// The runs of the depth bounds map that meet the frustums of the pixels
// (px[k], py[k]) of a tile (the same frustums PlanPixel queries), collected
// once: every pixel's queries then test only these (the same bounds as
// alone). (*onOwnRays)[k] = 1 where pixel k has rays of its own and its
// filter would not be worth blending with them (ctx.ownRaysAlone): the
// runs leave its frustum out, and PlanPixel plans it onOwnRays. Null
// without a bounds map.
const DepthBoundsMap::GroupRuns *CollectTileRuns(const PixelContext &ctx, const std::vector<uint32_t> &px,
                                                 const std::vector<uint32_t> &py,
                                                 std::vector<DepthBoundsMap::Receiver> *receivers,
                                                 DepthBoundsMap::GroupRuns *out, std::vector<uint8_t> *onOwnRays);

}  // namespace slf
