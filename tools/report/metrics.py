"""The report's arithmetic, kept apart from the running so it can be tested:
error metrics of V, the reference cache key, and the interpolation on the
Monte Carlo error-time curve behind the headline figures."""

import hashlib
import math

import numpy as np


def error_metrics(reference, test, mask):
    """RMSE, maximum, 99th percentile of |error|, and the fraction of
    pixels off by more than 0.05, over the pixels where mask is true (those
    with a receiver). The percentile is numpy's linear interpolation."""
    mask = np.asarray(mask, dtype=bool)
    if not mask.any():
        raise ValueError("no pixel with a receiver to compare")
    err = np.abs(np.asarray(test, dtype=np.float64)[mask] - np.asarray(reference, dtype=np.float64)[mask])
    return {
        "rmse": float(np.sqrt(np.mean(err * err))),
        "max": float(err.max()),
        "p99": float(np.percentile(err, 99)),
        "frac05": float(np.mean(err > 0.05)),
    }


def edge_mask(P, N, A, footprint, depth_jump=4.0, normal_dot=0.95):
    """Receivers at geometric edges: a 4-neighbour with a receiver whose
    normal differs (dot product below normal_dot) or whose position lies
    more than depth_jump footprints away (a silhouette), or a neighbour
    without a receiver. P, N (H, W, 3), A (H, W) bool, footprint (H, W, 2)."""
    P = np.asarray(P, dtype=np.float64)
    N = np.asarray(N, dtype=np.float64)
    A = np.asarray(A, dtype=bool)
    scale = depth_jump * np.asarray(footprint, dtype=np.float64).max(axis=-1)
    edge = np.zeros(A.shape, dtype=bool)
    H, W = A.shape
    for dy, dx in ((0, 1), (1, 0)):
        a = (slice(0, H - dy), slice(0, W - dx))
        b = (slice(dy, H), slice(dx, W))
        both = A[a] & A[b]
        far = np.linalg.norm(P[a] - P[b], axis=-1) > np.maximum(scale[a], scale[b])
        turned = (N[a] * N[b]).sum(-1) < normal_dot
        jump = (both & (far | turned)) | (A[a] != A[b])
        edge[a] |= jump
        edge[b] |= jump
    return edge & A


def penumbra_mask(reference, mask, lo=0.02, hi=0.98):
    """Receivers the reference sees partly lit: lo < V < hi."""
    reference = np.asarray(reference, dtype=np.float64)
    return np.asarray(mask, dtype=bool) & (reference > lo) & (reference < hi)


def region_rmse(reference, test, region):
    """RMSE over a region (nan if it is empty)."""
    region = np.asarray(region, dtype=bool)
    if not region.any():
        return float("nan")
    err = np.asarray(test, dtype=np.float64)[region] - np.asarray(reference, dtype=np.float64)[region]
    return float(np.sqrt(np.mean(err * err)))


def flip_mean(reference, test, mask):
    """Mean FLIP (NVIDIA's perceptual difference, flip-evaluator; LDR, linear
    input, 67 pixels per degree) of V shown as grey, over the receivers."""
    import flip_evaluator
    ref = np.repeat(np.clip(np.asarray(reference, dtype=np.float32), 0, 1)[..., None], 3, axis=-1)
    tst = np.repeat(np.clip(np.asarray(test, dtype=np.float32), 0, 1)[..., None], 3, axis=-1)
    err = flip_evaluator.evaluate(ref, tst, "LDR", inputsRGB=False, applyMagma=False, computeMeanError=False)[0]
    err = np.asarray(err, dtype=np.float64)
    if err.ndim == 3:
        err = err[..., 0]
    return float(err[np.asarray(mask, dtype=bool)].mean())


def cache_key(scene_files, resolution, spp, seed, receivers_arrays, tool_bytes):
    """A key that changes with anything the reference depends on: the scene
    text and every mesh file it reads (scene_files: (name, bytes) pairs), the
    resolution, the Monte Carlo rays and seed, the receivers themselves (the
    G-buffer's arrays), and the sampler binary."""
    h = hashlib.sha256()
    for name, data in scene_files:
        h.update(b"file\0" + name.encode() + b"\0" + hashlib.sha256(data).digest())
    h.update(("res %s spp %d seed %d\0" % (resolution, spp, seed)).encode())
    for a in receivers_arrays:
        a = np.ascontiguousarray(a)
        h.update(str(a.dtype).encode() + str(a.shape).encode() + a.tobytes())
    h.update(hashlib.sha256(tool_bytes).digest())
    return h.hexdigest()[:16]


def pareto_front(xs, ys):
    """The points (x, y) no other point beats in both x and y, by x: the best
    error reachable within each time. Timing noise can make a run with more
    rays take less time than one with fewer (a fixed cost, such as building
    the scene, dominates at low counts); the slower, worse run is then no
    point of the curve."""
    front = []
    for x, y in sorted(zip(xs, ys)):
        if not front or y < front[-1][1]:
            front.append((x, y))
    return front


def interpolate_loglog(xs, ys, y):
    """x at which the piecewise log-log linear curve through the
    pareto_front of (xs, ys) (error against time, falling as time grows)
    reaches y. Returns (x, how)
    with how 'interpolated', 'extrapolated' (beyond the last two points,
    along their slope) or None when y is above the whole curve (reached
    before its first point)."""
    pts = pareto_front(xs, ys)
    if len(pts) == 1:
        return (pts[0][0], None) if y >= pts[0][1] else (math.inf, "extrapolated")
    lx = [math.log(p[0]) for p in pts]
    ly = [math.log(p[1]) for p in pts]
    t = math.log(y)
    if t >= ly[0]:
        return pts[0][0], None
    for k in range(len(pts) - 1):
        a, b = ly[k], ly[k + 1]
        if (a - t) * (b - t) <= 0 and a != b:
            f = (t - a) / (b - a)
            return math.exp(lx[k] + f * (lx[k + 1] - lx[k])), "interpolated"
    # Below the curve's last point: extend the last segment's slope.
    a, b = ly[-2], ly[-1]
    if b >= a:
        return math.inf, "extrapolated"
    f = (t - a) / (b - a)
    return math.exp(lx[-2] + f * (lx[-1] - lx[-2])), "extrapolated"


def value_at_loglog(xs, ys, x):
    """y of the piecewise log-log linear curve through the pareto_front of
    (xs, ys) at x (clamped to its ends)."""
    pts = pareto_front(xs, ys)
    if x <= pts[0][0]:
        return pts[0][1]
    if x >= pts[-1][0]:
        return pts[-1][1]
    for (x0, y0), (x1, y1) in zip(pts, pts[1:]):
        if x0 <= x <= x1:
            f = (math.log(x) - math.log(x0)) / (math.log(x1) - math.log(x0))
            return math.exp(math.log(y0) + f * (math.log(y1) - math.log(y0)))
    return pts[-1][1]
