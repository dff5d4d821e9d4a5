#!/usr/bin/env python3
"""An outside writer: a numpy ray caster for a scene of its own (a sloped
ground under two layers of spheres, a tilted gaussian disc light), written
from formats/SAMPLES.md and formats/RECEIVERS.md with the slfformats
package, as a third-party renderer would (issue 11).

--mistake NAME writes the files with one of the mistakes writers make
(SAMPLES.md section 10), for tests/outside_test.sh to check that each is
refused with a message naming it, or read correctly where the format allows
it. --reference also writes a Monte Carlo V (EXR channels V and A) from the
same receivers, the reference for the correct files.

  python tests/outside/writer.py --samples S.slfs --receivers R.exr [--mistake NAME]
"""

import argparse
import math
import struct
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "formats" / "python"))
import slfformats as slf  # noqa: E402
from slfformats import receivers as slf_receivers  # noqa: E402
from slfformats.stratify import shared_points, sobol_point_2d  # noqa: E402

MISTAKES = ("none", "left-handed", "rotated-receiver-frame", "mirrored-records", "d2-from-receiver",
            "footprint-in-pixels", "unoccluded-as-d1", "self-hits-as-d1", "euclidean-d1", "rows-from-bottom",
            "shared-light-points")


def normalize(v):
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def make_light():
    n = normalize([0.15, -0.1, -1.0])
    e1 = normalize(np.cross([0.0, 1.0, 0.0], n))
    e2 = np.cross(n, e1)  # e1 x e2 = n
    return slf.Light(shape="disc", profile="gaussian", centre=(0.2, -0.1, 5.0), e1=tuple(e1), e2=tuple(e2),
                     n=tuple(n), half_extent=(0.6, 0.6), sigma=0.3, radiance=30.0)


def make_spheres():
    rng = np.random.default_rng(11)
    centres, radii = [], []
    for height, spacing, radius, count in ((1.4, 0.5, 0.12, 7), (2.9, 0.7, 0.17, 5)):
        for i in range(count):
            for j in range(count):
                c = np.array([(i - (count - 1) / 2) * spacing, (j - (count - 1) / 2) * spacing, height])
                c[:2] += rng.uniform(-0.1, 0.1, 2)
                centres.append(c)
                radii.append(radius * rng.uniform(0.8, 1.2))
    return np.array(centres), np.array(radii)


# The ground: z = 0.15 x + 0.05 y, its normal facing up.
GROUND_N = normalize([-0.15, -0.05, 1.0])


def hit_spheres(origins, dirs, tmax, centres, radii):
    """Nearest t in (1e-9, tmax) of each ray (origins + t dirs) on the
    spheres, and which sphere (-1: none)."""
    best = np.full(len(origins), np.inf)
    which = np.full(len(origins), -1)
    for s in range(len(centres)):
        oc = origins - centres[s]
        b = np.einsum("ij,ij->i", oc, dirs)
        a = np.einsum("ij,ij->i", dirs, dirs)
        c = np.einsum("ij,ij->i", oc, oc) - radii[s] ** 2
        disc = b * b - a * c
        ok = disc >= 0
        sq = np.sqrt(np.where(ok, disc, 0))
        for t in ((-b - sq) / a, (-b + sq) / a):
            good = ok & (t > 1e-9) & (t < tmax) & (t < best)
            best = np.where(good, t, best)
            which = np.where(good, s, which)
    return best, which


def hit_ground(origins, dirs):
    # (o + t d) . N = 0 for the plane through the origin with normal N.
    denom = dirs @ GROUND_N
    with np.errstate(divide="ignore", invalid="ignore"):
        t = -(origins @ GROUND_N) / denom
    return np.where((t > 1e-9) & np.isfinite(t), t, np.inf)


def camera_rays(width, height, px, py):
    eye = np.array([0.0, -3.5, 7.0])
    forward = normalize(np.array([0.0, 0.0, 0.0]) - eye)
    right = normalize(np.cross(forward, [0.0, 0.0, 1.0]))
    up = np.cross(right, forward)
    half = math.tan(math.radians(20))
    sx = (2 * (px + 0.5) / width - 1) * half * width / height
    sy = (1 - 2 * (py + 0.5) / height) * half
    d = normalize(forward[None, :] + sx[:, None] * right[None, :] + sy[:, None] * up[None, :])
    return np.broadcast_to(eye, d.shape).copy(), d


def first_hits(origins, dirs, spheres):
    ts, which = hit_spheres(origins, dirs, np.inf, *spheres)
    tg = hit_ground(origins, dirs)
    t = np.minimum(ts, tg)
    P = origins + t[:, None] * dirs
    normal = np.where((ts < tg)[:, None], normalize(P - spheres[0][np.maximum(which, 0)]), GROUND_N[None, :])
    normal = np.where((np.einsum("ij,ij->i", normal, dirs) > 0)[:, None], -normal, normal)  # face the camera
    return t, P, normal


def receivers(width, height, light, spheres):
    py, px = np.mgrid[0:height, 0:width]
    px, py = px.ravel().astype(np.float64), py.ravel().astype(np.float64)
    o, d = camera_rays(width, height, px, py)
    t, P, N = first_hits(o, d, spheres)
    hit = np.isfinite(t)
    # Footprint (RECEIVERS.md 2): the rays through the neighbouring pixel
    # centres, met with the tangent plane at P, projected on e1 and e2.
    fp = np.zeros((len(t), 2))
    e = [np.array(light.e1), np.array(light.e2)]
    deltas = []
    for dx, dy in ((1, 0), (0, 1)):
        o2, d2 = camera_rays(width, height, px + dx, py + dy)
        tt = np.einsum("ij,ij->i", P - o2, N) / np.einsum("ij,ij->i", d2, N)
        deltas.append(o2 + tt[:, None] * d2 - P)
    for k in range(2):
        fp[:, k] = np.abs(deltas[0] @ e[k]) + np.abs(deltas[1] @ e[k])
    rc = slf.Receivers.empty(width, height, light)
    rc.A[...] = hit.reshape(height, width)
    rc.P[...] = np.where(hit[:, None], P, 0).reshape(height, width, 3)
    rc.N[...] = np.where(hit[:, None], N, 0).reshape(height, width, 3)
    rc.albedo[...] = np.repeat(np.where(hit, 0.7, 0.0)[:, None], 3, axis=1).reshape(height, width, 3)
    rc.footprint[...] = np.where(hit[:, None], np.maximum(fp, 1e-9), 0).reshape(height, width, 2)
    return rc, hit, P, N


def shadow_rays(light, spheres, P, N, u, v):
    """(y1, y2, t) of the rays from the light points warp(u, v) to the
    receivers P moved off their surface: t the first hit's parameter in
    (0, 1) along light point -> moved receiver, or -1."""
    y1, y2 = slf.warp_to_light(light, u, v)
    c, e1, e2 = np.array(light.centre), np.array(light.e1), np.array(light.e2)
    q = c + y1[:, None] * e1 + y2[:, None] * e2
    target = P + 1e-4 * N
    t, _ = hit_spheres(q, target - q, 1.0, *spheres)
    return y1, y2, np.where(np.isfinite(t), t, -1.0)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--samples", required=True)
    ap.add_argument("--receivers", required=True)
    ap.add_argument("--resolution", type=int, default=80)
    ap.add_argument("--spp", type=int, default=4)
    ap.add_argument("--mistake", choices=MISTAKES, default="none")
    ap.add_argument("--reference", help="also write a Monte Carlo V here (EXR, channels V and A)")
    ap.add_argument("--reference-rays", type=int, default=256)
    a = ap.parse_args()
    W = H = a.resolution
    light, spheres = make_light(), make_spheres()
    rc, hit, P, N = receivers(W, H, light, spheres)
    pixels = np.flatnonzero(hit)
    owner, u, v = shared_points(W, H, a.spp, 1, pixels)
    if a.mistake == "shared-light-points":  # every pixel the same points
        u0, v0 = sobol_point_2d(np.arange(a.spp, dtype=np.uint64), 1)
        u, v = np.tile(u0, len(pixels)), np.tile(v0, len(pixels))
    y1, y2, t = shadow_rays(light, spheres, P[owner], N[owner], u, v)
    c, e1, e2, n = (np.array(x) for x in (light.centre, light.e1, light.e2, light.n))
    rel = P[owner] - c
    x1, x2, d1 = rel @ e1, rel @ e2, rel @ n
    if a.mistake == "euclidean-d1":
        d1 = np.linalg.norm(rel, axis=1)
    d2 = np.where(t >= 0, np.minimum(t * d1, d1), -1.0)
    if a.mistake == "d2-from-receiver":
        d2 = np.where(t >= 0, d1 - d2, -1.0)
    elif a.mistake == "unoccluded-as-d1":
        d2 = np.where(t >= 0, d2, d1)
    elif a.mistake == "self-hits-as-d1":
        # 2% of the unblocked rays met the receiver's own surface (no offset).
        pick = (t < 0) & (np.random.default_rng(5).random(len(t)) < 0.02)
        d2 = np.where(pick, d1, d2)
    if a.mistake == "mirrored-records":  # the records' frame has e2 negated; the header's is right
        x2, y2 = -x2, -y2
    pix = owner
    if a.mistake == "rows-from-bottom":
        pix = (H - 1 - owner // W) * W + owner % W
    records = np.zeros(len(owner), dtype=slf.SAMPLE_DTYPE)
    records["pixel"], records["x1"], records["x2"], records["d1"] = pix, x1, x2, d1
    records["y1"], records["y2"], records["d2"] = y1, y2, d2
    if a.mistake == "footprint-in-pixels":
        rc.footprint[...] = np.where(rc.A[..., None] > 0, 1.0, 0.0)
    slf.write_samples(a.samples, W, H, light, records)
    if a.mistake == "rotated-receiver-frame":
        # The same physical disc, its axes turned by 90 degrees about n.
        import dataclasses
        rc.light = dataclasses.replace(light, e1=tuple(e2), e2=tuple(-e1))
    if a.mistake == "left-handed":
        # e2 negated in both files: the disc is the same, the frame is not.
        data = bytearray(Path(a.samples).read_bytes())
        for k in range(3):
            at = 40 + 56 + 8 * k
            struct.pack_into("<d", data, at, -struct.unpack_from("<d", data, at)[0])
        Path(a.samples).write_bytes(bytes(data))
        attributes = slf_receivers._light_attributes(light)
        attributes["slf.light.e2"] = -np.array(light.e2)
        channels = {"A": rc.A}
        for k in range(3):
            channels[slf_receivers.POSITION[k]] = rc.P[..., k]
            channels[slf_receivers.NORMAL[k]] = rc.N[..., k]
            channels[slf_receivers.ALBEDO[k]] = rc.albedo[..., k]
        for k in range(2):
            channels[slf_receivers.FOOTPRINT[k]] = rc.footprint[..., k]
        slf_receivers.write_exr_channels(a.receivers, channels, attributes)
    else:
        slf.write_receivers(a.receivers, rc)
    if a.reference:
        # Monte Carlo: a.reference_rays stratified jittered points per
        # pixel, profile-weighted (SAMPLES.md 2.5 item 7's estimate).
        V = np.zeros(W * H)
        rng = np.random.default_rng(3)
        m = int(math.isqrt(a.reference_rays))
        for chunk in np.array_split(pixels, max(1, len(pixels) // 1024)):
            k = np.arange(m * m)
            uu = ((k % m)[None, :] + rng.random((len(chunk), m * m))) / m
            vv = ((k // m)[None, :] + rng.random((len(chunk), m * m))) / m
            own = np.repeat(chunk, m * m)
            ry1, ry2, rt = shadow_rays(light, spheres, P[own], N[own], uu.ravel(), vv.ravel())
            w = np.exp(-(ry1 ** 2 + ry2 ** 2) / (2 * light.sigma ** 2))
            vis = (rt < 0).reshape(len(chunk), -1)
            w = w.reshape(len(chunk), -1)
            V[chunk] = (w * vis).sum(1) / w.sum(1)
        slf.write_exr_channels(a.reference, {"V": V.reshape(H, W), "A": rc.A})


if __name__ == "__main__":
    main()
