"""Exact V for tests/scenes/parallel.toml, a reference that is not our tracer.

The scene: a disc light (radius 0.5, Gaussian profile, sigma 0.25) at z = 4
facing down, a crossed grid of 8 + 8 bars (width 0.15, over the square
[-1.5, 1.5]^2) in the plane z = 1.5, and the ground at z = 0. For a receiver
at P the ray to the light point L crosses the grid's plane at

    s = L + (P - L) t,   t = (4 - 1.5) / (4 - P.z)

and is blocked iff s lies in the square and on a bar of either set. With
R(s) the square's indicator and B(s) a bar set's, "open" is

    1 - R1 R2 + [R1 (1 - B1)] [R2 (1 - B2)]

a sum of products of one-axis indicators. Over a cell of an N x N grid of
the light, each one-axis indicator's average is exact (s is linear in L:
the measure of an interval set inside a segment), and a product of
one-axis functions averages to the product of their averages over a
rectangle. So V = (sum_ij W_ij open_ij) / sum W with W_ij the profile's
integral over cell ij inside the disc: exact up to the profile's variation
inside a cell (N = 256: about 1e-5).

Usage: parallel_plane.py RECEIVERS.exr OUT.exr   (writes channels V and A)
"""
import sys

import numpy as np

import slfformats as slf

LIGHT_Z, RADIUS, SIGMA = 4.0, 0.5, 0.25
GRID_Z, HALF, BARS, BAR_WIDTH = 1.5, 1.5, 8, 0.15


def bar_intervals():
    spacing = (2 * HALF - BAR_WIDTH) / (BARS - 1)
    lo = -HALF + spacing * np.arange(BARS)
    return np.stack([lo, lo + BAR_WIDTH], axis=1)


def measure_below(u, intervals):
    """Measure of the union of disjoint intervals inside (-inf, u]."""
    u = np.asarray(u)[..., None]
    return np.clip(u - intervals[:, 0], 0, intervals[:, 1] - intervals[:, 0]).sum(-1)


def averages(lo, hi, intervals):
    """Average over [lo, hi] of the intervals' indicator."""
    return (measure_below(hi, intervals) - measure_below(lo, intervals)) / (hi - lo)


def light_weights(n, sub=16):
    """Profile integral over each cell of an n x n grid over the disc's box."""
    h = 2 * RADIUS / n
    f = (np.arange(n * sub) + 0.5) / (n * sub) * 2 * RADIUS - RADIUS
    X, Y = np.meshgrid(f, f, indexing="ij")
    w = np.exp(-(X * X + Y * Y) / (2 * SIGMA * SIGMA)) * (X * X + Y * Y <= RADIUS * RADIUS)
    return w.reshape(n, sub, n, sub).sum(axis=(1, 3)) * (h / sub) ** 2, h


def exact_v(P, n=256):
    """V for receivers P (M x 3, world coordinates)."""
    W, h = light_weights(n)
    edges = np.arange(n) * h - RADIUS  # cell lower edges, per axis
    square = np.array([[-HALF, HALF]])
    bars = bar_intervals()
    out = np.empty(len(P))
    for start in range(0, len(P), 2048):
        p = P[start:start + 2048]
        t = (LIGHT_Z - GRID_Z) / (LIGHT_Z - p[:, 2])
        ones = []
        for axis in (0, 1):
            # s over a light cell [e, e + h] along this axis: from e (1 - t) + p t.
            lo = edges[None, :] * (1 - t[:, None]) + p[:, axis, None] * t[:, None]
            hi = lo + h * (1 - t[:, None])
            r = averages(lo, hi, square)
            rb = r - averages(lo, hi, bars)  # square minus bars: bars lie inside it
            ones.append((r, rb))
        (r1, rb1), (r2, rb2) = ones
        total = W.sum()
        blocked_square = np.einsum("mi,ij,mj->m", r1, W, r2)
        open_grid = np.einsum("mi,ij,mj->m", rb1, W, rb2)
        v = 1 - (blocked_square - open_grid) / total
        # Receivers on the grid itself (the camera sees the bars from above)
        # have nothing between them and the light.
        out[start:start + 2048] = np.where(p[:, 2] > GRID_Z - 0.01, 1.0, v)
    return out


def main():
    rc = slf.read_receivers(sys.argv[1])
    P = rc.P.reshape(-1, 3).astype(np.float64)
    V = exact_v(P).reshape(rc.height, rc.width)
    V[rc.A == 0] = 0
    slf.write_exr_channels(sys.argv[2], {"V": V, "A": rc.A})


if __name__ == "__main__":
    main()
