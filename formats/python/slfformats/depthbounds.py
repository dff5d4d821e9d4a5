"""Per-receiver occluder depth bounds and bin/sample's near-field rule
(SAMPLES.md 2.5), ported from formats/depthbounds.cpp with its float32
rounding, so a writer in Python picks the same near-field pixels as
bin/sample does from the same rays (tests/test_stratify.py checks it).
"""

import math

import numpy as np

from .samples import occluder_hit_mask


def occluder_hits(records):
    """(p0, p1, depth) float32 arrays: where each occluded ray of a sample
    record array met its blocker, in the light frame (OccluderHits); rays
    that reached their receiver (d2 = d1) are no hit."""
    r = records[occluder_hit_mask(records["d2"], records["d1"])]
    t = r["d2"].astype(np.float64) / r["d1"].astype(np.float64)
    y1, y2 = r["y1"].astype(np.float64), r["y2"].astype(np.float64)
    p0 = (y1 + (r["x1"].astype(np.float64) - y1) * t).astype(np.float32)
    p1 = (y2 + (r["x2"].astype(np.float64) - y2) * t).astype(np.float32)
    return p0, p1, r["d2"].astype(np.float32)


def own_surface_tolerance(light, normal):
    """Relative depth within which a hit is the receiver's own surface."""
    return 1e-4 if abs(float(np.dot(normal, light.n))) > 0.9 else 1e-6


def pixel_frustum_margin(footprint):
    return 2.0 * footprint


class DepthBoundsMap:
    """A uniform grid over the hits' lateral positions, each cell's depths
    sorted; query() gives [d2min, d2max] of the hits in front of a receiver
    inside the frustum from the light to its footprint."""

    def __init__(self, light, hits):
        self.light = light
        p0, p1, depth = hits
        self.count = len(depth)
        if self.count == 0:
            return
        lo = [float(p0.min()), float(p1.min())]
        hi = [float(p0.max()), float(p1.max())]
        self.global_min, self.global_max = float(depth.min()), float(depth.max())
        cells = max(1.0, self.count / 8.0)
        spans = [max(hi[0] - lo[0], 1e-9), max(hi[1] - lo[1], 1e-9)]
        side = math.sqrt(spans[0] * spans[1] / cells)
        self.n = [int(min(max(math.ceil(s / side), 1.0), 256.0)) for s in spans]
        self.cell = [spans[k] / self.n[k] * (1 + 1e-9) for k in range(2)]
        self.lo = lo
        c0 = np.minimum(self.n[0] - 1, np.maximum(0.0, (p0.astype(np.float64) - lo[0]) / self.cell[0]).astype(np.int64))
        c1 = np.minimum(self.n[1] - 1, np.maximum(0.0, (p1.astype(np.float64) - lo[1]) / self.cell[1]).astype(np.int64))
        cell = c1 * self.n[0] + c0
        order = np.lexsort((depth, cell))
        self.depth = depth[order]
        counts = np.bincount(cell, minlength=self.n[0] * self.n[1])
        self.start = np.concatenate([[0], np.cumsum(counts)])
        nonempty = counts > 0
        self.first = np.full(len(counts), np.inf, dtype=np.float32)
        self.last = np.full(len(counts), -np.inf, dtype=np.float32)
        self.first[nonempty] = self.depth[self.start[:-1][nonempty]]
        self.last[nonempty] = self.depth[self.start[1:][nonempty] - 1]

    def _box(self, z, k, x0, d1, margin):
        t = min(max(z / d1, 0.0), 1.0)
        c, r = x0[k] * t, self.light.half_extent[k] * (1 - t) + margin[k] * t
        return c - r, c + r

    def query(self, x0, d1, own_tolerance, margin):
        """(d2min, d2max), or None if no hit lies in the frustum in front of
        the receiver at lateral x0, depth d1."""
        if self.count == 0 or not d1 > 0:
            return None
        below = np.float32(d1 * (1 - own_tolerance))
        z_lo, z_hi = self.global_min, min(self.global_max, d1)
        if z_hi < z_lo:
            return None
        rng = []
        for k in range(2):
            a0, a1 = self._box(z_lo, k, x0, d1, margin)
            b0, b1 = self._box(z_hi, k, x0, d1, margin)
            lo_c = (min(a0, b0) - self.lo[k]) / self.cell[k]
            hi_c = (max(a1, b1) - self.lo[k]) / self.cell[k]
            if hi_c < 0 or lo_c >= self.n[k]:
                return None
            rng.append((int(max(lo_c, 0.0)), int(min(hi_c, self.n[k] - 1))))
        (i0, i1), (j0, j1) = rng
        cols = np.arange(i0, i1 + 1)
        rows = np.arange(j0, j1 + 1)
        cells = (rows[:, None] * self.n[0] + cols[None, :]).reshape(-1)
        cc0 = np.tile(cols, len(rows))
        cc1 = np.repeat(rows, len(cols))
        first = self.first[cells]
        keep = first < below
        if not keep.any():
            return None
        cells, cc0, cc1 = cells[keep], cc0[keep], cc1[keep]
        a = self.first[cells].astype(np.float64)
        b = self.last[cells].copy()
        straddle = np.nonzero(b >= below)[0]
        for s in straddle:  # the deepest hit in front of the receiver
            c = cells[s]
            seg = self.depth[self.start[c]:self.start[c + 1]]
            b[s] = seg[np.searchsorted(seg, below, side="left") - 1]
        b = b.astype(np.float64)
        # The cell must meet the frustum somewhere within its depths [a, b].
        meets = np.ones(len(cells), dtype=bool)
        for k, ck in ((0, cc0), (1, cc1)):
            ta = np.clip(a / d1, 0.0, 1.0)
            tb = np.clip(b / d1, 0.0, 1.0)
            ra = self.light.half_extent[k] * (1 - ta) + margin[k] * ta
            rb = self.light.half_extent[k] * (1 - tb) + margin[k] * tb
            lo_box = np.minimum(x0[k] * ta - ra, x0[k] * tb - rb)
            hi_box = np.maximum(x0[k] * ta + ra, x0[k] * tb + rb)
            cell_lo = self.lo[k] + ck * self.cell[k]
            meets &= (cell_lo + self.cell[k] >= lo_box) & (cell_lo <= hi_box)
        if not meets.any():
            return None
        return float(a[meets].min()), float(b[meets].max())


def near_field_pixels(light, records, receivers_depth, lateral, normals, footprint, candidates, near_factor):
    """Which of the candidate pixels bin/sample treats as near field: depth
    d1 < near_factor * d2max of the hits of `records` in their frustum.
    lateral (P, 2), receivers_depth (P,), normals (P, 3), footprint (P, 2)
    are per candidate. Returns a boolean array."""
    bounds = DepthBoundsMap(light, occluder_hits(records))
    out = np.zeros(len(candidates), dtype=bool)
    if bounds.count == 0:
        return out
    # A receiver at or beyond near_factor times the deepest hit anywhere
    # cannot be near field: skip its query (the same answer, much faster).
    possible = np.nonzero(np.asarray(receivers_depth, dtype=np.float64) < near_factor * bounds.global_max)[0]
    for k in possible:
        d1 = float(receivers_depth[k])
        margin = (pixel_frustum_margin(float(footprint[k, 0])), pixel_frustum_margin(float(footprint[k, 1])))
        q = bounds.query((float(lateral[k, 0]), float(lateral[k, 1])), d1,
                         own_surface_tolerance(light, normals[k]), margin)
        out[k] = q is not None and d1 < near_factor * q[1]
    return out


def empty_frustum_pixels(light, records, receivers_depth, lateral, normals, footprint, candidates):
    """Which of the candidate pixels have no hit of `records` in their light
    frustum (the same query as near_field_pixels, per candidate). bin/sample
    gives such a pixel rays of its own when a neighbouring pixel's shared ray
    was blocked or a neighbouring pixel is no receiver (sample --evidence-spp,
    SAMPLES.md 2.5 item 6)."""
    bounds = DepthBoundsMap(light, occluder_hits(records))
    out = np.ones(len(candidates), dtype=bool)
    if bounds.count == 0:
        return out
    for k in range(len(candidates)):
        d1 = float(receivers_depth[k])
        margin = (pixel_frustum_margin(float(footprint[k, 0])), pixel_frustum_margin(float(footprint[k, 1])))
        out[k] = bounds.query((float(lateral[k, 0]), float(lateral[k, 1])), d1,
                              own_surface_tolerance(light, normals[k]), margin) is None
    return out
