#include "sequence.h"

#include <cmath>

namespace slf {

uint32_t ReverseBits32(uint32_t x) {
    x = ((x >> 1) & 0x55555555u) | ((x & 0x55555555u) << 1);
    x = ((x >> 2) & 0x33333333u) | ((x & 0x33333333u) << 2);
    x = ((x >> 4) & 0x0f0f0f0fu) | ((x & 0x0f0f0f0fu) << 4);
    x = ((x >> 8) & 0x00ff00ffu) | ((x & 0x00ff00ffu) << 8);
    return (x >> 16) | (x << 16);
}

uint32_t Hash32(uint32_t x) {  // lowbias32 (Chris Wellons)
    x ^= x >> 16;
    x *= 0x7feb352du;
    x ^= x >> 15;
    x *= 0x846ca68bu;
    x ^= x >> 16;
    return x;
}

// Laine-Karras style permutation with Vegdahl's constants: each bit is
// flipped depending only on the bits below it, i.e. an Owen scramble of the
// bit-reversed value.
static uint32_t LaineKarras(uint32_t x, uint32_t seed) {
    x ^= x * 0x3d20adeau;
    x += seed;
    x *= (seed >> 16) | 1u;
    x ^= x * 0x05526c56u;
    x ^= x * 0x53a22864u;
    return x;
}

uint32_t NestedUniformScramble(uint32_t x, uint32_t seed) {
    return ReverseBits32(LaineKarras(ReverseBits32(x), seed));
}

// The second Sobol dimension: the XOR of direction numbers v_j (v_0 =
// 2^31, v_{j+1} = v_j ^ (v_j >> 1)) over the set bits j of the index, by
// bytes from four tables of the XORs over every byte value. A scrambled
// index has random bits, so the bit loop's branches mispredicted: it was 6%
// of sample's time on grids at 1024x1024, 1 spp.
namespace {
struct SobolDim1Tables {
    uint32_t byByte[4][256];
    SobolDim1Tables() {
        uint32_t v[32];
        v[0] = 1u << 31;
        for (int j = 1; j < 32; ++j) v[j] = v[j - 1] ^ (v[j - 1] >> 1);
        for (int k = 0; k < 4; ++k)
            for (uint32_t b = 0; b < 256; ++b) {
                uint32_t x = 0;
                for (int j = 0; j < 8; ++j)
                    if (b >> j & 1) x ^= v[8 * k + j];
                byByte[k][b] = x;
            }
    }
};
const SobolDim1Tables kSobolDim1;
}  // namespace

static uint32_t SobolDim1(uint32_t index) {
    const auto &t = kSobolDim1.byByte;
    return t[0][index & 0xff] ^ t[1][(index >> 8) & 0xff] ^ t[2][(index >> 16) & 0xff] ^ t[3][index >> 24];
}

void SobolPoint2D(uint32_t index, uint32_t seed, double *u, double *v) {
    index = NestedUniformScramble(index, seed);
    uint32_t x = ReverseBits32(index), y = SobolDim1(index);
    uint32_t s = Hash32(seed ^ 0x9e3779b9u);
    x = NestedUniformScramble(x, Hash32(s ^ 0x1u));
    y = NestedUniformScramble(y, Hash32(s ^ 0x2u));
    // Use 24 bits so the result is exactly representable and < 1 in float.
    *u = (x >> 8) * (1.0 / 16777216.0) + 0.5 / 16777216.0;
    *v = (y >> 8) * (1.0 / 16777216.0) + 0.5 / 16777216.0;
}

static uint64_t Spread(uint32_t x) {
    uint64_t v = x;
    v = (v | (v << 16)) & 0x0000ffff0000ffffull;
    v = (v | (v << 8)) & 0x00ff00ff00ff00ffull;
    v = (v | (v << 4)) & 0x0f0f0f0f0f0f0f0full;
    v = (v | (v << 2)) & 0x3333333333333333ull;
    v = (v | (v << 1)) & 0x5555555555555555ull;
    return v;
}

uint64_t MortonIndex(uint32_t x, uint32_t y) { return Spread(x) | (Spread(y) << 1); }

void SparseShare(uint64_t morton, double spp, uint64_t *first, uint32_t *count) {
    // Integer rates are exact; fractional rates use floor of the product.
    double a = std::floor(double(morton) * spp), b = std::floor(double(morton + 1) * spp);
    *first = uint64_t(a);
    *count = uint32_t(b - a);
}

}  // namespace slf
