// The light sequence (sample/sequence.h): its fast paths against the
// definitions they replace.
#include <gtest/gtest.h>

#include <random>

#include "sequence.h"

namespace {

using namespace slf;

// The second Sobol dimension by its definition: the XOR of the direction
// numbers v_j (v_0 = 2^31, v_{j+1} = v_j ^ (v_j >> 1)) over the index's set
// bits.
uint32_t SobolDim1ByBits(uint32_t index) {
    uint32_t result = 0;
    for (uint32_t v = 1u << 31; index; index >>= 1, v ^= v >> 1)
        if (index & 1) result ^= v;
    return result;
}

// SobolPoint2D written out with the bit loop.
void SobolPoint2DByBits(uint32_t index, uint32_t seed, double *u, double *v) {
    index = NestedUniformScramble(index, seed);
    uint32_t x = ReverseBits32(index), y = SobolDim1ByBits(index);
    const uint32_t s = Hash32(seed ^ 0x9e3779b9u);
    x = NestedUniformScramble(x, Hash32(s ^ 0x1u));
    y = NestedUniformScramble(y, Hash32(s ^ 0x2u));
    *u = (x >> 8) * (1.0 / 16777216.0) + 0.5 / 16777216.0;
    *v = (y >> 8) * (1.0 / 16777216.0) + 0.5 / 16777216.0;
}

TEST(Sequence, SobolPointsEqualTheBitLoopDefinition) {
    std::mt19937 rng(5);
    for (int n = 0; n < 200000; ++n) {
        // Small indices (a pixel's own rays) and any 32-bit ones (the
        // image-wide sequence, and every index after scrambling).
        const uint32_t index = n < 1000 ? uint32_t(n) : uint32_t(rng()), seed = uint32_t(rng());
        double u0, v0, u1, v1;
        SobolPoint2D(index, seed, &u0, &v0);
        SobolPoint2DByBits(index, seed, &u1, &v1);
        ASSERT_EQ(u0, u1) << "index " << index << " seed " << seed;
        ASSERT_EQ(v0, v1) << "index " << index << " seed " << seed;
    }
    // The first points of the unscrambled dimension, by hand: 1/2, 3/4, 1/4.
    EXPECT_EQ(SobolDim1ByBits(1), 1u << 31);
    EXPECT_EQ(SobolDim1ByBits(2), 3u << 30);
    EXPECT_EQ(SobolDim1ByBits(3), 1u << 30);
}

}  // namespace
