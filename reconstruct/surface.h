// Whether two receivers lie on one surface, for the filters that average
// neighbouring pixels (the axis-aligned filter's Gaussian, the lattice's
// interpolation): neither may reach across a silhouette.
#pragma once

#include <cmath>

#include "vec.h"

namespace slf {

// Normals within 18 degrees and each position on the other's tangent plane
// to 10% of their distance.
inline bool SameSurface(Vec3 pa, Vec3 na, Vec3 pb, Vec3 nb) {
    if (Dot(na, nb) < 0.95) return false;
    const Vec3 d = pb - pa;
    const double dist = std::sqrt(Dot(d, d));
    return std::fabs(Dot(d, na)) <= 0.1 * dist && std::fabs(Dot(d, nb)) <= 0.1 * dist;
}

}  // namespace slf
