// Light-position stratification across pixels (METHOD.md section 6).
//
// Sparse sampling (about 1 ray per pixel) needs the light positions of
// neighbouring pixels to be stratified as a set. We walk the image in Morton
// (Z) order and give consecutive pixels consecutive points of one image-wide
// Owen-scrambled Sobol (0,2)-sequence: every aligned 2^k block of pixels
// along the curve (a 2x2, 4x4, ... square) then holds a (0,k,2)-net of light
// positions. The sequence index is itself Owen-scrambled (Burley 2020,
// "Practical hash-based Owen scrambling") so the position of a pixel inside
// its block does not decide which stratum of the light it gets.
#pragma once

#include <cstdint>

namespace slf {

uint32_t ReverseBits32(uint32_t x);
uint32_t NestedUniformScramble(uint32_t x, uint32_t seed);
uint32_t Hash32(uint32_t x);
// Point `index` of the shuffled, scrambled 2D Sobol sequence for `seed`.
void SobolPoint2D(uint32_t index, uint32_t seed, double *u, double *v);
// Morton (Z-order) index of a pixel.
uint64_t MortonIndex(uint32_t x, uint32_t y);
// The share of the image-wide sequence a pixel gets at a fractional rate:
// indices [first, first + count) with count = floor((m+1) spp) - floor(m spp).
void SparseShare(uint64_t morton, double spp, uint64_t *first, uint32_t *count);

}  // namespace slf
