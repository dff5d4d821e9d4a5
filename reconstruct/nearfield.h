// The near field (METHOD.md section 7): receivers at or before their
// occluders' far bound, where the sheared filter does not apply, take the
// Monte Carlo estimate of their own rays.
#pragma once

#include <cstdint>

#include "light.h"
#include "raydb.h"

namespace slf {

// Light-weighted visible fraction from the rays one pixel cast itself
// (stratified Monte Carlo over the light), added to *weighted, *total and
// *count: its own-only rays (records and tally) where they outnumber its
// indexed ones 8 to 1, else all of them. False if the pixel has no ray.
bool OwnEstimate(const RayDatabase &db, const Light &L, uint32_t pixel, double *weighted, double *total,
                 uint32_t *count);

// Monte Carlo from pixel (x, y)'s own rays; without any (fractional spp),
// from its 3x3 neighbourhood's (*borrowed). *own: the pixel's own rays.
// False if there is no ray at all.
bool NearFieldEstimate(const RayDatabase &db, uint32_t x, uint32_t y, double *V, uint32_t *own, bool *borrowed);

}  // namespace slf
