// The sheared filter's shape for one receiver (METHOD.md sections 3-6):
// from its depth, its pixel footprint and its occluders' depth bounds, the
// box and shear of the filter, and the split of a wide wedge into depth
// layers with a filter each.
#pragma once

#include <vector>

#include "depthbounds.h"
#include "light.h"

namespace slf {

// What shapes a filter (the defaults: ReconstructParams).
struct ShapeParams {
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
    // A layer whose inverse slopes s = d2 / (d1 - d2) span at most this
    // fraction of their mean (a thin one: a grid's bars) reprojects each of
    // its blocked samples along its own occluder depth, y' = y + s(d2) dx,
    // instead of with the layer's mean shear (FilterShape::ownDepth): such
    // a sample then lands where the receiver's own ray meets the same
    // occluder point (s(d2) to second order: estimator.cpp; hence at most
    // 0.25). Unblocked samples keep the mean shear (they saw no depth), so
    // in a thick layer they stray into the blocked samples' now exact
    // shadows, V biased upward. Measured at 512x512 with the exact shear
    // (README, "Convergence", sixteenth session), RMSE at 16 spp: grids (bars 0.04
    // deep, spreads 0.04-0.08) 0.00282 -> 0.00246 at 0.1 (0.00274 at 0.05,
    // 0.00282 at 0.03); trees (canopy slabs) 0.00299 -> 0.00298 at 0.1,
    // 0.00345 at 0.2 (mean error +0.002 to +0.005 in its pixels of three to
    // five layers). 0: every sample with the layer's mean shear (the paper).
    double ownDepthSpread = 0.1;
};

// The default light bandlimit (ShapeParams::bandlimit = 0), from the rays
// per pixel in the database (indexed). A filter holds about spp (sigma1 / fp1)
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
// The default cap on the filter half-width (ShapeParams::maxRadiusPixels =
// 0): 22.6 n^(-1/6) pixels for n rays per pixel, within [2, 48]. A thin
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
// n^(-1/4) gives 0.0082. Those grids figures predate the own depths of thin
// layers (ShapeParams::ownDepthSpread), which took most of the bias of the
// widest filters away: since then n^(-1/6) (14.2 px at 16 spp) measures
// best at 4 and 16 spp on all four scenes (README, "Convergence", sixteenth
// session: foliage 16 spp 0.00347 -> 0.00320, grids 0.00246 -> 0.00241).
// The time grows with the area (grids 16 spp: +47% candidates).
constexpr double kAutoMaxRadiusAtOneRay = 22.6;
double AutoMaxRadius(double raysPerPixel);

// The footprints a filter is shaped with: the receiver's, each at least
// kMinFootprintRatio of the larger. A surface that contains the light's
// direction along one axis (a wall or a trunk's side under an overhead
// light) has no lateral extent along it: footprint 0 there, and a filter
// some footprints wide there held the receiver's own ray alone (complex at
// 512x512, 1 spp: the three pixels in shadow that came out at 1, filters
// of one to three samples, had footprint 0 on one axis and 0.07-0.25 on
// the other). Measured at 512x512, RMSE 1 / 4 / 16 spp: complex 0.01976 /
// 0.00942 / 0.00471 -> 0.01943 / 0.00934 / 0.00465 (none in shadow at 1),
// the same at 0.05 and at 0.25; foliage 0.00894 / 0.00538 / 0.00320 ->
// 0.00893 / 0.00533 / 0.00319; grids and trees the same. A half gave
// complex 0.01957 at 1 spp with two pixels in shadow at 1 again, 1 gave
// 0.02147 and 24 of them: a wider box on a grazing receiver's short axis
// reaches what its own rays never meet.
constexpr double kMinFootprintRatio = 0.25;
void FilterFootprints(const double footprint[2], double out[2]);
// The width cap's half-width in the scene along light axis k: maxRadius
// times the filter's footprint there (FilterFootprints).
double CapHalfWidth(double maxRadiusPixels, const double footprint[2], int k);

struct FilterShape {
    bool useFilter = false;    // false: receiver in the near field (d1 <= d2max)
    bool sheared[2] = {false, false};
    double halfWidth[2] = {0, 0};  // box half-width along x_k (world units)
    double shear[2] = {0, 0};      // y' = y + shear * dx
    // Blocked samples of the layer take the shear of their own depth
    // (ShapeParams::ownDepthSpread), clamped to [shearLo, shearHi]: the
    // shears any sample of this filter is reprojected with (both = shear
    // without, 0 on an axis that is not sheared), for the gathers' pruning.
    bool ownDepth = false;
    double shearLo[2] = {0, 0}, shearHi[2] = {0, 0};
    double primalScale[2] = {0, 0};  // eq. 9, finite (clamped) for output
    double blendT = 0;         // weight of the filtered estimate, in [0, 1]
};

// The filtered estimate's weight between the near field and the filter:
// the geometric blend t (FilterShape::blendT), lowered where the filter holds
// fewer samples than the pixel's own rays (inverse variance: at most
// t filterSamples / (t filterSamples + (1 - t) ownRays)), never raised (a
// filter of many samples is biased near its wedge's limit, the reason for
// the blend). t = 0 and t = 1 are kept.
double BlendWeight(double t, double filterSamples, double ownRays);

// The filtered estimate's weight that minimizes the blend's expected squared
// error, with the filter's bias estimated from the two estimates
// themselves: var_own / (var_own + var_f + b^2), the variances binomial at
// their pooled mean (as FilterContradictsOwnRays), b^2 the squared
// difference (Vf - Vown)^2 beyond kBiasSignificance times its variance
// var_own + var_f (the squared difference's expectation is b^2 plus that
// variance). Agreeing estimates keep the inverse-variance share, nf / (nf
// + nown); a filter off by more than the noise allows leans on the own
// rays in proportion. The pixel takes min(BlendWeight, this). Why: a
// starved filter in the near field (foliage's leaves: 44 samples after
// widening 8 times) was blended by its count as if unbiased, and those
// pixels came out worse than Monte Carlo with their own rays (foliage
// 512x512, 1 spp: RMSE 0.0303 over the blended pixels, mean error +0.0114,
// where Monte Carlo with their 64 rays gives 0.0233). Measured at 512x512
// against the mean of two 2048-ray
// references, 1 / 4 / 16 spp (README "Convergence", twenty-first
// session): foliage 0.00889 / 0.00533 / 0.00317 -> 0.00852 / 0.00525 /
// 0.00317, complex 0.01941 / 0.00932 / 0.00465 -> 0.01921 / 0.00931 /
// 0.00464, trees-large 0.00854 / 0.00428 / 0.00237 -> 0.00853 / 0.00429 /
// 0.00237; a second database seed, foliage 0.00936 / 0.00524 / 0.00313 ->
// 0.00889 / 0.00515 / 0.00312, trees-large 0.00845 / 0.00415 / 0.00217 ->
// 0.00842 / 0.00416 / 0.00217. Over the blended pixels against Monte Carlo
// with the pixels' own ray counts (64 / 181 / 512): foliage 0.0303 /
// 0.0206 / 0.0093 -> 0.0221 / 0.0144 / 0.0078 (Monte Carlo 0.0233 /
// 0.0146 / 0.0084), trees-large 0.0242 / 0.0141 / 0.0072 -> 0.0239 /
// 0.0144 / 0.0073 (Monte Carlo 0.0310 / 0.0183 / 0.0099).
// Tried: the excess over 9 times the variance (3 standard deviations):
// trees-large's blended pixels as before, but foliage's 0.0252 / 0.0167 /
// 0.0085, above Monte Carlo with their rays; over 1: foliage 0.0219 / 0.0138
// / 0.0076, but trees-large's 0.0245 / 0.0150 / 0.0078 (their filters hold
// hundreds to thousands of good samples: chance deviations of the own rays
// moved weight to them); the excess over 1 only for widened filters: the
// same as over 1 (trees-large's blended filters are widened too); own rays
// alone wherever the filter was widened: trees-large lost 1-3%.
double ErrorWeightedShare(double Vf, double filterSamples, double Vown, double ownRays);
// Two standard deviations of the difference, squared.
constexpr double kBiasSignificance = 4;

// Whether a near-field pixel's filter, of weight at most its geometric blend
// t (BlendWeight), is worth evaluating beside the pixel's own rays: below
// kMinFilterBlend it is not, and the pixel takes its own rays alone, with
// neither its filter nor its depth intervals. Leaving out a weight t raises
// the own estimate's variance by at most 1 / (1 - t)^2, and only where an
// occluder lies within 3% of the receiver's depth (t = (d1 - d2max) /
// ((blend - 1) d2max), blend 1.1); there the filter is starved (the wedge
// reaches the receiver: a few samples, widened up to 8 times) and weighs
// far less than t. Measured at 512x512 against the mean of two 2048-ray
// references, 1 / 4 / 16 spp, 0.05 -> 0.3 (eighteenth session): grids,
// trees, trees-large, parallel the same to 5 digits, complex 0.01942 /
// 0.00932 / 0.00464 -> 0.01942 / 0.00932 / 0.00465, foliage 0.00893 /
// 0.00533 / 0.00319 -> 0.00892 / 0.00535 / 0.00319 (second seed, 4 / 16
// spp: 0.00523 / 0.00313 -> 0.00525 / 0.00314); foliage at 1024x1024,
// whose canopy's leaves are near-field receivers, reconstruct 3.93 -> 2.65
// s at 1 spp, 5.1 -> 4.0 s at 4, 11.7-13.1 -> 11.5-12.0 s at 16. At 0.5
// trees-large lost 2% (4 spp 0.00429 -> 0.00436) and at 1 (no blend
// where a pixel has rays of its own) 1-3% (trees-large 0.00863 / 0.00440 /
// 0.00243), where foliage gained 3% (0.00863 at 1 spp). 0.02 to 0.1 were
// the same as 0.05 (fifteenth session, which took 0.05 for a third less
// CPU time on foliage than none).
constexpr double kMinFilterBlend = 0.3;
// t < kMinFilterBlend where d1 < OwnRaysFactor(blend) d2max: the one test
// both a tile's pixels (NearFieldGroup, at this factor) and a lone pixel
// make, so that they agree to the last bit (it takes in the near field
// proper, d1 <= d2max, as well).
inline double OwnRaysFactor(double blend) { return 1 + kMinFilterBlend * (blend - 1); }
inline bool FilterWorthBlending(double d1, double d2max, double blend) {
    return !(blend > 1 && d1 < OwnRaysFactor(blend) * d2max);
}

// True where the pixel's own rays contradict its filter: a two-proportion
// z-test (pooled binomial variance, conservative for stratified rays) of
// the filter's Vf from filterSamples against the own estimate Vown from
// ownRays, above kContradictionZ. The filter is then biased beyond its
// noise (a lit receiver whose three-layer filter said 0.85 against 181
// unblocked rays of its own, complex 4 spp), and the pixel takes its own
// rays alone. At z = 4 a pixel without bias is flagged about once in
// 16,000 (normal tails), and then keeps an unbiased estimate. Measured at
// 512x512: 2-20% of the blended pixels at 1 spp, 10-66% at 4 and 16 (the
// filter near its wedge's limit is biased, the reason for the blend); RMSE
// the same or lower on all four scenes (complex 4 spp 0.00989 -> 0.00987,
// foliage 0.00578 -> 0.00570), and the lit pixel of complex 0.85 -> 0.99.
constexpr double kContradictionZ = 4;
bool FilterContradictsOwnRays(double Vf, double filterSamples, double Vown, double ownRays);

// Filter for a receiver at depth d1 with the given pixel footprint along the
// light axes (the receiver's: FilterFootprints applies), for occluders in
// [d2min, d2max] (d2max >= d2min >= 0).
FilterShape ComputeFilterShape(double d1, const double footprint[2], double d2min, double d2max, const Light &light,
                               const ShapeParams &params);

// Depth layers split at a gap only where one filter over the gap would
// misproject a sample at its edge by this much of the light bandlimit's half
// wavelength (pixelplan.cpp). Measured: the layers that help (grids at
// 1024x1024, two grids under one capped filter) are at 0.64-0.96 of it; a
// bar's two faces, 1e-4 apart in depth (tests/scenes/parallel.toml), at 5e-4,
// where splitting them made 16 spp 0.0025 -> 0.0073.
constexpr double kLayerGapMisprojection = 0.1;

// LayerParams::slabs: off, on, or chosen from the rays per pixel.
constexpr int kAutoSlabs = -1;
// Slabs cost a filter each (512x512, 1 spp: trees reconstruct 1.1 -> 2.4 s
// for error 0.0145 -> 0.0133; foliage 2.2 -> 4.1 s for 0.0117 -> 0.0118): at
// one ray per pixel Monte Carlo buys more with that time. From 4 on they
// pay where filters are starved (trees 4 spp 0.0087 -> 0.0065 for 2.0 ->
// 4.4 s, 16 spp 0.0057 -> 0.0038; README "Convergence", fifth session).
constexpr double kAutoSlabsFromRays = 4;

// Depth layers: a receiver whose occluders lie in depth intervals far apart
// gets one filter per layer, each with the narrow wedge of its own layer,
// and V is the product of the layers' transmittances per light cell
// (CombineLayers).
// LayerParams::maxLayers chosen from the rays per pixel n: clamp(round(2 +
// log2 n), 3, 5), so 3 up to 2 spp, 4 from 3 to 5, 5 from 6 (PixelContext
// resolves it). More layers cost a filter each; they pay where a canopy's
// slabs are starved of samples, which more rays make the filters less. At
// 512x512 against two 2048-ray references (ninth session): trees 16 spp 3 /
// 4 / 5 layers 0.00333 / 0.00314 / 0.00299 (filter 5.3 / 6.2 / 6.9 s),
// complex 0.00526 / 0.00496 / 0.00483 (8.7 / 9.6 / 11.1 s), 4 spp trees
// 0.00578 / 0.00561 / 0.00561, complex 0.00967 / 0.00945 / 0.00933; grids
// and foliage the same at 3, 4 and 5. At 4 spp the fourth layer costs about
// what our own 4 -> 16 spp curve would buy with its time, and it takes
// trees below Monte Carlo at 256 rays (0.00570): 4 from 3 spp (tenth
// session); the fifth, +30% filter time at 4 spp, from 6.
constexpr int kAutoDepthLayers = 0;
int AutoDepthLayers(double raysPerPixel);

struct LayerParams {
    // 1: one filter over the whole wedge, as the paper; kAutoDepthLayers:
    // AutoDepthLayers.
    int maxLayers = kAutoDepthLayers;
    // A gap between layers is at least this fraction of the wedge's range
    // of inverse slopes.
    double minGap = 0.25;
    // Slabs: a layer whose wedge keeps its filter below the width cap is cut
    // into slabs of equal inverse-slope width, each with its own (wider)
    // filter, while maxLayers allows: a continuous canopy is many thin
    // layers, not one wide wedge. kAutoSlabs: on from kAutoSlabsFromRays
    // indexed rays per pixel (PixelContext resolves it).
    int slabs = kAutoSlabs;
};

// One layer of a receiver's occluders: a depth range.
struct DepthLayer {
    double lo, hi;
};
// Splits a receiver's occluder depth intervals (sorted, disjoint; from
// DepthBoundsMap::QueryIntervals) into at most maxLayers layers, at the
// widest gaps in inverse slope s = d2 / (d1 - d2) (what the filter's width
// follows) that are at least minGap times the whole range of s. One layer,
// the whole range, where no gap is that wide; a gap must also be at least
// minGapSlopes wide in s (pixelplan.cpp: where a gap smaller than that
// misprojects little over the filter's width, one filter is as good, and
// a thin occluder's faces are not layers). Then, while there are fewer
// than maxLayers, the layer whose slabs are widest in s is cut into one
// more slab of equal s width, as long as that width exceeds slabSlopes
// (0: no slabs).
std::vector<DepthLayer> SplitDepthLayers(double d1, const std::vector<DepthBoundsMap::Interval> &intervals,
                                         int maxLayers, double minGap, double slabSlopes = 0,
                                         double minGapSlopes = 0);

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

}  // namespace slf
