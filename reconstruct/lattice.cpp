#include "lattice.h"

#include <algorithm>
#include <cmath>

namespace slf {

double AutoLatticeTolerance(double raysPerPixel) {
    return kAutoLatticeToleranceAtOneRay * std::pow(std::max(raysPerPixel, 1.0), -0.25);
}

namespace {
int TrailingZeros(uint32_t v, int cap) {
    int z = 0;
    while (z < cap && !(v & 1u)) v >>= 1, ++z;
    return z;
}
}  // namespace

LatticeStencil LatticeStencilOf(uint32_t x, uint32_t y, int levels) {
    LatticeStencil st;
    // g: the finest lattice 2^g the pixel lies on (L if the coarsest).
    const int g = std::min(TrailingZeros(x, levels), TrailingZeros(y, levels));
    if (g >= levels) return st;
    st.level = g + 1;
    st.step = 1u << g;
    const uint32_t s = 2u * st.step;
    st.axis = y % s == 0 ? 0 : 1;
    st.sweep = 2 * (levels - st.level) + 1 + st.axis;
    return st;
}

bool InterpolateLattice(const double v[4], double tolerance, double *V) {
    // Second differences at -h and +h; a parabola through three of the
    // points errs at the midpoint of the inner two by its second difference
    // over 8 when interpolated linearly. Both are tested: an inflection
    // between them cancels in their sum (a steep edge's two sides).
    const double d0 = v[0] - 2 * v[1] + v[2], d1 = v[1] - 2 * v[2] + v[3];
    if (!(std::max(std::fabs(d0), std::fabs(d1)) / 8 < tolerance)) return false;
    // The cubic through the four: the linear interpolant less the mean
    // curvature's share.
    *V = std::clamp((-v[0] + 9 * v[1] + 9 * v[2] - v[3]) / 16, 0.0, 1.0);
    return true;
}

}  // namespace slf
