"""The light frame and the 136-byte light block (formats/SAMPLES.md 1, 2.2).

Mirrors formats/light.h and formats/light.cpp: the same validation, in the
same order, with the same messages.
"""

import math
import struct
from dataclasses import dataclass

from .errors import fail_at

SHAPES = ("rectangle", "disc")      # block codes 0, 1
PROFILES = ("uniform", "gaussian")  # block codes 0, 1
LIGHT_BLOCK_SIZE = 136
# u32 shape, u32 profile, f64 centre[3] e1[3] e2[3] n[3], halfExtent[2], sigma, radiance
_BLOCK = struct.Struct("<II16d")
assert _BLOCK.size == LIGHT_BLOCK_SIZE


def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _length(a):
    return math.sqrt(_dot(a, a))


@dataclass
class Light:
    """A planar area light: centre c, orthonormal in-plane axes e1, e2 and the
    normal n into the scene with e1 x e2 = n. A world point p has depth
    (p - c).n and lateral position ((p - c).e1, (p - c).e2)."""

    shape: str = "disc"
    profile: str = "gaussian"
    centre: tuple = (0.0, 0.0, 0.0)
    e1: tuple = (1.0, 0.0, 0.0)
    e2: tuple = (0.0, -1.0, 0.0)
    n: tuple = (0.0, 0.0, -1.0)
    # rectangle: half extents along e1, e2; disc: (radius, radius)
    half_extent: tuple = (1.0, 1.0)
    sigma: float = 0.5  # gaussian standard deviation; 0 for uniform
    radiance: float = 1.0

    def validate(self):
        """Empty string if valid, else what is wrong (Light::Validate)."""
        vecs = (self.centre, self.e1, self.e2, self.n)
        if not all(math.isfinite(x) for v in vecs for x in v):
            return "light frame has a non-finite component"
        tol = 1e-6
        l1, l2, ln = _length(self.e1), _length(self.e2), _length(self.n)
        if abs(l1 - 1) > tol or abs(l2 - 1) > tol or abs(ln - 1) > tol:
            return "light axes are not unit length (|e1|=%g |e2|=%g |n|=%g)" % (l1, l2, ln)
        if abs(_dot(self.e1, self.e2)) > tol or abs(_dot(self.e1, self.n)) > tol or abs(_dot(self.e2, self.n)) > tol:
            return "light axes e1, e2, n are not orthogonal"
        if _dot(_cross(self.e1, self.e2), self.n) < 0:
            return "light frame is left-handed (need e1 x e2 = n)"
        if self.shape not in SHAPES:
            return "unknown light shape %r" % (self.shape,)
        if self.profile not in PROFILES:
            return "unknown light profile %r" % (self.profile,)
        for h in self.half_extent:
            if not math.isfinite(h) or h <= 0:
                return "light size %g must be positive and finite" % h
        if self.shape == "disc" and self.half_extent[0] != self.half_extent[1]:
            return "disc light needs equal half extents (its radius)"
        if self.profile == "gaussian" and (not math.isfinite(self.sigma) or self.sigma <= 0):
            return "gaussian light sigma %g must be positive and finite" % self.sigma
        if not math.isfinite(self.radiance) or self.radiance < 0:
            return "light radiance %g must be finite and non-negative" % self.radiance
        return ""

    # -- the light frame --
    def depth(self, p):
        """Depth of world points p (..., 3) from the light: (p - c).n."""
        import numpy as np
        return (np.asarray(p, dtype=np.float64) - np.asarray(self.centre)) @ np.asarray(self.n, dtype=np.float64)

    def lateral(self, p):
        """Lateral positions (..., 2) of world points p in the light frame."""
        import numpy as np
        d = np.asarray(p, dtype=np.float64) - np.asarray(self.centre)
        return np.stack([d @ np.asarray(self.e1, dtype=np.float64), d @ np.asarray(self.e2, dtype=np.float64)], -1)

    def point_at(self, y1, y2):
        """World points (..., 3) of light-plane coordinates y1, y2."""
        import numpy as np
        y1 = np.asarray(y1, dtype=np.float64)[..., None]
        y2 = np.asarray(y2, dtype=np.float64)[..., None]
        return np.asarray(self.centre) + y1 * np.asarray(self.e1) + y2 * np.asarray(self.e2)

    def profile_at(self, y1, y2):
        """Intensity profile l(y): 1 at the centre, 0 off the light."""
        import numpy as np
        y1 = np.asarray(y1, dtype=np.float64)
        y2 = np.asarray(y2, dtype=np.float64)
        if self.shape == "rectangle":
            inside = (np.abs(y1) <= self.half_extent[0]) & (np.abs(y2) <= self.half_extent[1])
        else:
            inside = y1 * y1 + y2 * y2 <= self.half_extent[0] ** 2
        if self.profile == "uniform":
            return inside.astype(np.float64)
        return np.where(inside, np.exp(-(y1 * y1 + y2 * y2) / (2 * self.sigma ** 2)), 0.0)


def warp_to_light(light, u, v):
    """Points of the unit square to the light with uniform area density,
    keeping stratification: linear for a rectangle, the Shirley-Chiu
    concentric map for a disc (WarpToLight in formats/light.cpp)."""
    import numpy as np
    u = np.asarray(u, dtype=np.float64)
    v = np.asarray(v, dtype=np.float64)
    if light.shape == "rectangle":
        return (2 * u - 1) * light.half_extent[0], (2 * v - 1) * light.half_extent[1]
    a, b = 2 * u - 1, 2 * v - 1
    first = np.abs(a) > np.abs(b)
    with np.errstate(divide="ignore", invalid="ignore"):
        r = np.where(first, a, b)
        phi = np.where(first, (math.pi / 4) * (b / a), math.pi / 2 - (math.pi / 4) * (a / b))
    centre = (a == 0) & (b == 0)
    r = np.where(centre, 0.0, r)
    phi = np.where(centre, 0.0, phi)
    R = light.half_extent[0]
    return R * r * np.cos(phi), R * r * np.sin(phi)


def encode_light_block(light):
    """The 136 bytes of SAMPLES.md 2.2. Refuses an invalid light."""
    problem = light.validate()
    if problem:
        raise ValueError("refusing to encode the light: " + problem)
    sigma = light.sigma if light.profile == "gaussian" else 0.0
    return _BLOCK.pack(SHAPES.index(light.shape), PROFILES.index(light.profile), *light.centre, *light.e1,
                       *light.e2, *light.n, *light.half_extent, sigma, light.radiance)


def decode_light_block(data, start, name):
    """Decodes and validates the block at data[start:]; errors name the file
    and the offset (ReadLightBlock)."""
    if len(data) < start + LIGHT_BLOCK_SIZE:
        fail_at(name, len(data), "file ends early inside the light block")
    f = _BLOCK.unpack_from(data, start)
    shape, profile = f[0], f[1]
    if shape > 1:
        fail_at(name, start, "unknown light shape code %u (0 rectangle, 1 disc)" % shape)
    if profile > 1:
        fail_at(name, start + 4, "unknown light profile code %u (0 uniform, 1 gaussian)" % profile)
    d = f[2:]
    light = Light(shape=SHAPES[shape], profile=PROFILES[profile], centre=tuple(d[0:3]), e1=tuple(d[3:6]),
                  e2=tuple(d[6:9]), n=tuple(d[9:12]), half_extent=(d[12], d[13]), sigma=d[14], radiance=d[15])
    if light.profile == "uniform" and light.sigma != 0:
        fail_at(name, start + 120, "uniform light must store sigma = 0")
    problem = light.validate()
    if problem:
        fail_at(name, start, problem)
    return light


def same_light(a, b, rel_tol=1e-6):
    """True if two lights agree to a relative tolerance (SameLight in
    formats/light.cpp): how reconstruct checks that a database and a
    receivers file describe the same light."""
    if a.shape != b.shape or a.profile != b.profile:
        return False
    scale = max(1.0, a.half_extent[0], a.half_extent[1])
    def near(x, y, tol):
        return abs(x - y) <= tol * max(1.0, abs(x), abs(y))

    for i in range(3):
        if not near(a.centre[i], b.centre[i], rel_tol * scale):
            return False
        if not (near(a.e1[i], b.e1[i], rel_tol) and near(a.e2[i], b.e2[i], rel_tol) and near(a.n[i], b.n[i], rel_tol)):
            return False
    return (near(a.half_extent[0], b.half_extent[0], rel_tol) and near(a.half_extent[1], b.half_extent[1], rel_tol)
            and near(a.sigma, b.sigma, rel_tol) and near(a.radiance, b.radiance, rel_tol))
