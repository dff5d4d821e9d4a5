// Filters evaluated on a lattice of pixels, the pixels between interpolated
// where the filtered image is smooth there (issue 10, the filter's cost).
//
// Neighbouring pixels' sheared filters are boxes offset by one footprint,
// each holding thousands of samples: their estimates differ by the signal's
// change over a pixel and by a noise that is smooth at the filter's width
// (the boxes share almost all their samples). Where the receiver is one
// smooth surface and the filtered V is nearly linear between lattice
// pixels, the filter at the pixel between them would tell what a cubic
// through its four lattice neighbours tells, so it is not evaluated.
//
// The lattice is refined in levels: with L levels every pixel whose x and y
// are multiples of S = 2^L is filtered first (sweep 0); then per level, from
// the coarsest (spacing s = 2^l, half-step h = s / 2): the pixels at x = h
// mod s on rows y = 0 mod s, from their neighbours at x -+ h, -+ 3h (sweep
// A), then the pixels at y = h mod s on columns x = 0 mod h, from y -+ h, -+
// 3h (sweep B). Every neighbour a sweep reads is final after the sweeps
// before it, so the image does not depend on the order of tiles or threads.
// A pixel is interpolated only if its four neighbours are filtered pixels
// of its surface (each on the next one's: SameSurface, surface.h; no kink
// in their depths along the light), the inner two with the same depth layers and widening and
// nearly the same depth bounds, with a filter whose passband the lattice's
// spacing resolves (kLatticeCyclesPerSpacing), the pixel has no rays beyond
// its share (near field, probes) and an occluder in its frustum, and the
// larger of the two second differences of the neighbours' V, over 8 (the
// linear interpolant's error at the midpoint of a parabola through them),
// is below the tolerance; else it is filtered. Blocks where no lattice
// pixel's filter the finest stencil resolves (sharp shadows) are filtered
// whole, not decided.
#pragma once

#include <cstdint>

namespace slf {

struct LatticeParams {
    // Refinement levels L (0: every pixel filtered).
    int levels = 2;
    // Largest interpolation error estimate accepted, in V; below 0: chosen
    // from the rays per pixel (AutoLatticeTolerance).
    double tolerance = -1;
};

constexpr int kMaxLatticeLevels = 4;
// Highest frequency of the filtered V (cycles per pixel, from the filter's
// light bandlimit and its deepest occluder) times the stencil's spacing
// that the lattice interpolates: a half, the stencil's Nyquist limit (the
// second differences then judge what the samples show; above it they could
// miss a thin line between them). It keeps a tiny light's hard shadows
// (tests/hard_cases_test.sh), whose frequencies are thousands of times
// higher. A quarter until the twentieth session; at 512x512 against two
// 2048-ray references, 1 / 4 / 16 spp, a quarter -> a half: grids 0.00942 /
// 0.00436 / 0.00241 -> 0.00941 / 0.00434 / 0.00241, foliage 0.00892 /
// 0.00536 / 0.00319 -> 0.00889 / 0.00533 / 0.00317, trees 0.01343 / 0.00560
// / 0.00287 -> 0.01340 / 0.00559 / 0.00287, complex the same to 5 digits;
// the same maximum errors; grids with lights of radius 0.03 and 0.1 the
// same to 4 digits. Filtered pixels at 16 spp: grids 52% -> 45%, foliage
// 31% -> 20%; foliage at 1024x1024, 16 spp, 9.45 -> 6.97 s (medians of
// three, alternated).
constexpr double kLatticeCyclesPerSpacing = 0.5;
// The default tolerance: kAutoLatticeToleranceAtOneRay n^(-1/4) for n rays
// per pixel (0.002, 0.0014, 0.001 at 1, 4, 16 spp), below the filtered
// estimate's error, which falls about as n^(-0.37) (0.6 per 4 times the
// rays). Simulated on the 512x512 images of "Convergence" (every pixel
// filtered, then interpolated where the test allows), against the
// references: at 16 spp a tolerance of 0.0005 / 0.001 / 0.002 left grids
// 0.00281 / 0.00280 / 0.00279 (every pixel filtered: 0.00283), foliage
// 0.00344 / 0.00343 / 0.00344 (0.00349), trees 0.00299 / 0.00298 / 0.00297
// (0.00299), complex 0.00483 at all three, interpolating 30 / 47 / 58% of
// grids' filtered pixels; at 1 spp 0.002 gave grids 0.00938 (0.00946),
// foliage 0.00889 (0.00900). The interpolation averages the filters' own
// noise; its largest deviation from the filtered V grew with the tolerance
// (complex 16 spp: 0.018 / 0.023 / 0.058).
constexpr double kAutoLatticeToleranceAtOneRay = 0.002;
double AutoLatticeTolerance(double raysPerPixel);

// Sweeps of an L-level lattice: 2 L + 1 (1 when L = 0).
inline int LatticeSweeps(int levels) { return 2 * levels + 1; }

// The sweep pixel (x, y) belongs to, and for sweeps after the first the
// axis (0: x, 1: y) and half-step h of its stencil (neighbours at -+ h,
// -+ 3h along the axis), and the level's spacing exponent l (s = 2^l).
struct LatticeStencil {
    int sweep = 0;
    int axis = 0;
    uint32_t step = 0;
    int level = 0;
};
LatticeStencil LatticeStencilOf(uint32_t x, uint32_t y, int levels);

// The interpolated V from the neighbours' values at -3h, -h, +h, +3h, or
// false where the estimate of the interpolation's error reaches tolerance.
bool InterpolateLattice(const double v[4], double tolerance, double *V);

}  // namespace slf
