#!/usr/bin/env python3
"""slf_mitsuba: stage 1 of the shadow light field pipeline, traced by Mitsuba 3.

Given a Mitsuba 3 scene with one area emitter on a rectangle or a disk, it
writes what bin/sample writes, with Mitsuba's own ray queries:

  * the receivers G-buffer (formats/RECEIVERS.md): the first hit of the
    camera ray through each pixel centre (position, geometric normal facing
    the camera, diffuse reflectance, footprint along the light axes);
  * with --spp, the sparse shadow rays (formats/SAMPLES.md), stratified by
    bin/sample's rule (SAMPLES.md 2.5: each pixel's share of one image-wide
    scrambled Sobol set in Morton order, then near-field rays of its own);
  * with --mc N, a stratified Monte Carlo estimate of the visible light
    fraction V (channels V and A), the reference for those receivers.

bin/builddb and bin/reconstruct then run on these files unchanged:

  slf_mitsuba.py scene.xml --receivers r.exr --spp 1 --samples - | builddb - -o db.raydb
  reconstruct db.raydb --receivers r.exr -o v.exr

The emitter is not a receiver and casts no shadow: camera rays pass through
it, as bin/sample's light is not geometry. Its radiance must be constant; the
light's scalar radiance is the Rec. 709 luminance of its RGB value (V does
not depend on it). Mitsuba emitters are uniform, so the light profile is
"uniform". Needs a JIT variant (llvm_ad_rgb, the default, or cuda_ad_rgb):
every query is one vectorized call over all rays.
"""

import argparse
import math
import os
import sys
import tempfile
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..", "formats", "python"))
import slfformats as slf  # noqa: E402
from slfformats import depthbounds, stratify  # noqa: E402
from slfformats.samples import encode_header, record_problems  # noqa: E402

PROG = "slf_mitsuba"
RAY_BATCH = 1 << 20  # rays per Mitsuba call: bounds the JIT's memory


class AdapterError(Exception):
    """Bad input (scene, options): printed as one line, exit status 1."""


def parse_args(argv):
    p = argparse.ArgumentParser(
        prog=PROG, formatter_class=argparse.RawDescriptionHelpFormatter,
        description=__doc__.split("\n\n", 1)[1],
        usage="%(prog)s SCENE.xml --receivers R.exr (--spp X --samples S.slfs | --mc N -o V.exr) [options]")
    p.add_argument("scene", help="Mitsuba 3 scene (XML)")
    p.add_argument("--receivers", required=True, help="output: receivers G-buffer (OpenEXR)")
    p.add_argument("--spp", type=float, help="sparse shadow rays per pixel; fractions allowed (0.25 = one pixel in four)")
    p.add_argument("--samples", help="output with --spp: sample file, '-' for stdout")
    p.add_argument("--near-spp", type=int, default=None,
                   help="rays of its own (after its shared rays) per near-field pixel (as bin/sample; default "
                        "64 spp^(3/4), at least 64)")
    p.add_argument("--near-factor", type=float, default=1.1,
                   help="near field: receiver depth below this times the deepest occluder hit in its frustum "
                        "(default 1.1)")
    p.add_argument("--mc", type=int, help="instead of sparse rays: Monte Carlo with N stratified rays per pixel")
    p.add_argument("-o", "--output", help="output with --mc: V and A (OpenEXR)")
    p.add_argument("--seed", type=int, default=1, help="seed of the light-point sequence (default 1)")
    p.add_argument("-D", dest="defines", action="append", default=[], metavar="KEY=VALUE",
                   help="scene parameter, as Mitsuba's own -D (e.g. -D res=128); repeatable")
    p.add_argument("--variant", default="llvm_ad_rgb", help="Mitsuba JIT variant (default llvm_ad_rgb)")
    p.add_argument("-q", "--quiet", action="store_true", help="no statistics on stderr")
    a = p.parse_args(argv)
    if (a.spp is None) == (a.mc is None):
        p.error("give exactly one of --spp (sparse samples) and --mc (Monte Carlo reference)")
    if a.spp is not None:
        if not (math.isfinite(a.spp) and 0 < a.spp <= 1024):
            p.error("--spp %g: must be in (0, 1024]" % a.spp)
        if not a.samples:
            p.error("--spp needs --samples FILE")
        if a.output:
            p.error("-o/--output goes with --mc; with --spp the output is --samples")
        if a.near_spp is None:  # bin/sample's default
            a.near_spp = stratify.default_near_spp(a.spp)
        if not (0 <= a.near_spp <= 65536):
            p.error("--near-spp %d: must be in [0, 65536]" % a.near_spp)
        if not (math.isfinite(a.near_factor) and a.near_factor > 0):
            p.error("--near-factor must be positive")
    else:
        if not (1 <= a.mc <= 1 << 20):
            p.error("--mc %d: must be in [1, 1048576]" % a.mc)
        if not a.output:
            p.error("--mc needs -o FILE")
        if a.samples:
            p.error("--samples goes with --spp")
    if not (0 <= a.seed < 1 << 32):
        p.error("--seed must be in [0, 2^32)")
    if a.receivers == "-":
        p.error("--receivers: OpenEXR needs a file, not '-'")
    for d in a.defines:
        if "=" not in d:
            p.error("-D %s: expected KEY=VALUE" % d)
    return a


def load_mitsuba(variant):
    try:
        import mitsuba as mi
    except ImportError as e:
        raise AdapterError("cannot import mitsuba (pip install mitsuba): %s" % e)
    if variant.startswith("scalar"):
        raise AdapterError("variant %s: this adapter needs a JIT variant (llvm_ad_rgb or cuda_ad_rgb)" % variant)
    if variant not in mi.variants():
        raise AdapterError("variant %s is not in this Mitsuba build (has: %s)" % (variant, ", ".join(mi.variants())))
    try:
        mi.set_variant(variant)
    except Exception as e:  # e.g. no LLVM library for llvm_ad_rgb
        raise AdapterError("cannot use Mitsuba variant %s: %s" % (variant, e))
    return mi


def load_scene(mi, path, defines):
    if not os.path.isfile(path):
        raise AdapterError("%s: no such scene file" % path)
    params = dict(d.split("=", 1) for d in defines)
    try:
        return mi.load_file(path, **params)
    except Exception as e:
        first = str(e).strip().splitlines()
        raise AdapterError("%s: Mitsuba cannot load the scene: %s" % (path, first[-1] if first else e))


# ---- the light ----

def extract_light(mi, scene, name):
    """The scene's one area emitter as a slf Light (rectangle or disc, in
    the frame its shape's to_world gives), and the emitter's shape."""
    emitters = scene.emitters()
    if len(emitters) != 1:
        raise AdapterError("%s: the scene has %d emitters; the shadow light field needs exactly one area emitter "
                           "on a rectangle or disk" % (name, len(emitters)))
    em = emitters[0]
    shape = em.get_shape() if hasattr(em, "get_shape") else None
    kind = shape.class_name() if shape is not None else em.class_name()
    if shape is None or kind not in ("Rectangle", "Disk"):
        raise AdapterError("%s: the emitter is %s; it must be an area emitter on a rectangle or disk shape"
                           % (name, kind))
    params = mi.traverse(em)
    if "radiance.value" not in params:
        raise AdapterError("%s: the area emitter's radiance is a texture; it must be a constant" % name)
    rgb = np.array(params["radiance.value"], dtype=np.float64).reshape(-1)
    radiance = float(np.dot(rgb[:3], [0.2126, 0.7152, 0.0722])) if rgb.size >= 3 else float(rgb[0])
    M = np.array(mi.traverse(shape)["to_world"].matrix, dtype=np.float64).reshape(4, 4)
    centre = M[:3, 3]
    a1, a2 = M[:3, 0], M[:3, 1]  # local x, y: the half axes (both shapes span [-1, 1]^2 locally)
    normal = np.linalg.inv(M[:3, :3]).T @ np.array([0.0, 0.0, 1.0])  # emits toward its local +z normal
    h1, h2, ln = np.linalg.norm(a1), np.linalg.norm(a2), np.linalg.norm(normal)
    if not (h1 > 0 and h2 > 0 and ln > 0 and np.all(np.isfinite(M))):
        raise AdapterError("%s: the emitter's to_world is degenerate" % name)
    n = normal / ln
    if abs(np.dot(a1, a2)) > 1e-5 * h1 * h2 or abs(np.dot(a1, n)) > 1e-5 * h1:
        raise AdapterError("%s: the emitter's to_world shears its shape; only rotations and axis scales are "
                           "supported" % name)
    e1 = a1 - np.dot(a1, n) * n
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    if kind == "Disk":
        if abs(h1 - h2) > 1e-6 * max(h1, h2):
            raise AdapterError("%s: the disk emitter is scaled unevenly (an ellipse); it must be a circle" % name)
        half = (float(h1), float(h1))
    else:
        half = (float(h1), float(h2))
    light = slf.Light(shape="disc" if kind == "Disk" else "rectangle", profile="uniform",
                      centre=tuple(float(c) for c in centre), e1=tuple(float(c) for c in e1),
                      e2=tuple(float(c) for c in e2), n=tuple(float(c) for c in n), half_extent=half,
                      sigma=0.0, radiance=max(radiance, 0.0))
    problem = light.validate()
    if problem:
        raise AdapterError("%s: the emitter gives an invalid light: %s" % (name, problem))
    return light, shape


# ---- ray queries (vectorized over numpy arrays) ----

class Queries:
    def __init__(self, mi, scene):
        self.mi, self.scene = mi, scene
        self.seconds, self.rays = 0.0, 0  # in Mitsuba's shadow-ray queries
        bb = scene.bbox()
        lo, hi = np.array(bb.min, dtype=np.float64), np.array(bb.max, dtype=np.float64)
        self.scale = max(float(np.linalg.norm(hi - lo)), 1e-30)

    def _ray(self, o, d, maxt=None):
        mi = self.mi
        f = lambda a: [np.ascontiguousarray(a[:, k], dtype=np.float32) for k in range(3)]  # noqa: E731
        ray = mi.Ray3f(mi.Point3f(*f(o)), mi.Vector3f(*f(d)))
        if maxt is not None:
            ray.maxt = mi.Float(np.ascontiguousarray(maxt, dtype=np.float32))
        return ray

    def intersect(self, o, d, maxt=None):
        """(valid, t, p, n, albedo, is_emitter) of the closest hits."""
        out = []
        for s in range(0, len(o), RAY_BATCH):
            sl = slice(s, s + RAY_BATCH)
            si = self.scene.ray_intersect(self._ray(o[sl], d[sl], None if maxt is None else maxt[sl]))
            valid = np.array(si.is_valid(), dtype=bool).reshape(-1)
            alb = si.bsdf().eval_diffuse_reflectance(si)
            out.append((valid, np.array(si.t, dtype=np.float64).reshape(-1),
                        np.array(si.p, dtype=np.float64).reshape(3, -1).T,
                        np.array(si.n, dtype=np.float64).reshape(3, -1).T,
                        np.array(alb, dtype=np.float64).reshape(3, -1).T,
                        np.array(si.shape.is_emitter(), dtype=bool).reshape(-1) & valid))
        return tuple(np.concatenate([b[k] for b in out]) for k in range(6))

    def closest_t(self, o, d, maxt):
        """t of the closest hit within maxt, or -1."""
        t0 = time.perf_counter()
        self.rays += len(o)
        out = []
        for s in range(0, len(o), RAY_BATCH):
            sl = slice(s, s + RAY_BATCH)
            pi = self.scene.ray_intersect_preliminary(self._ray(o[sl], d[sl], maxt[sl]))
            valid = np.array(pi.is_valid(), dtype=bool).reshape(-1)
            out.append(np.where(valid, np.array(pi.t, dtype=np.float64).reshape(-1), -1.0))
        self.seconds += time.perf_counter() - t0
        return np.concatenate(out) if out else np.zeros(0)

    def occluded(self, o, d, maxt):
        t0 = time.perf_counter()
        self.rays += len(o)
        out = []
        for s in range(0, len(o), RAY_BATCH):
            sl = slice(s, s + RAY_BATCH)
            out.append(np.array(self.scene.ray_test(self._ray(o[sl], d[sl], maxt[sl])), dtype=bool).reshape(-1))
        self.seconds += time.perf_counter() - t0
        return np.concatenate(out) if out else np.zeros(0, dtype=bool)


def camera_rays(mi, sensor, px, py):
    """Origins and directions of the camera rays through film points
    (px, py) in pixels (Mitsuba's own sensor model)."""
    film = sensor.film()
    size = np.array(film.size(), dtype=np.float64)
    off = np.array(film.crop_offset(), dtype=np.float64)
    pos = mi.Point2f(np.ascontiguousarray((off[0] + px) / size[0], dtype=np.float32),
                     np.ascontiguousarray((off[1] + py) / size[1], dtype=np.float32))
    ray, _ = sensor.sample_ray(0.0, 0.5, pos, mi.Point2f(0.5, 0.5))
    o = np.array(ray.o, dtype=np.float64).reshape(3, -1).T
    d = np.array(ray.d, dtype=np.float64).reshape(3, -1).T
    return o, d


def offset_point(p, n, scale):
    """p moved off its surface along n, so a ray from it misses that
    surface; relative to the scene's size and to |p| (float geometry)."""
    eps = 1e-5 * scale + 1e-6 * np.max(np.abs(p), axis=-1, keepdims=True)
    return p + n * eps


def trace_receivers(mi, scene, sensor, light, queries):
    """The G-buffer and the receivers' double positions (RECEIVERS.md)."""
    W, H = (int(v) for v in sensor.film().crop_size())
    ys, xs = np.mgrid[0:H, 0:W]
    px, py = xs.reshape(-1) + 0.5, ys.reshape(-1) + 0.5
    o, d = camera_rays(mi, sensor, px, py)
    valid, t, p, n, alb, emitter = queries.intersect(o, d)
    for _ in range(4):  # the emitter is not geometry: go through it
        if not emitter.any():
            break
        k = np.nonzero(emitter)[0]
        o2 = p[k] + d[k] * (1e-5 * queries.scale)
        v2, _, p2, n2, a2, e2 = queries.intersect(o2, d[k])
        valid[k], p[k], n[k], alb[k], emitter[k] = v2, p2, n2, a2, e2
    valid &= ~emitter
    length = np.linalg.norm(n, axis=1)
    valid &= np.isfinite(p).all(1) & (length > 0)
    n = n / np.where(length > 0, length, 1)[:, None]
    n = np.where((np.sum(n * d, 1) > 0)[:, None], -n, n)  # face the camera
    # Footprint: neighbouring pixel rays meet the tangent plane at p.
    scale = queries.scale

    def on_tangent(dx, dy):
        on, dn = camera_rays(mi, sensor, px + dx, py + dy)
        denom = np.sum(dn * n, 1)
        with np.errstate(divide="ignore", invalid="ignore"):
            tt = np.where(np.abs(denom) > 1e-12, np.sum((p - on) * n, 1) / denom, -1.0)
        q = np.where((tt > 0)[:, None], on + dn * tt[:, None], p + dn / np.linalg.norm(dn, axis=1)[:, None] * scale)
        dp = q - p
        ln = np.linalg.norm(dp, axis=1)
        return np.where((ln > scale)[:, None], dp * (scale / np.maximum(ln, 1e-300))[:, None], dp)

    dpdx, dpdy = on_tangent(1.0, 0.0), on_tangent(0.0, 1.0)
    floor = 1e-6 * (np.linalg.norm(dpdx, axis=1) + np.linalg.norm(dpdy, axis=1)) + 1e-12 * scale
    rc = slf.Receivers.empty(W, H, light)
    fp = np.stack([np.maximum(np.abs(dpdx @ np.array(e)) + np.abs(dpdy @ np.array(e)), floor)
                   for e in (light.e1, light.e2)], 1)
    mask = valid.reshape(H, W)
    rc.A[mask] = 1
    rc.P[mask] = p[valid]
    rc.N[mask] = n[valid]
    rc.albedo[mask] = np.clip(alb[valid], 0, None)
    rc.footprint[mask] = fp[valid]
    return rc, np.where(valid[:, None], p, 0.0), np.where(valid[:, None], n, 0.0)


class ReceiverRays:
    """What the shadow rays of each traced pixel need (ReceiverAt in
    sample/tracer.cpp)."""

    def __init__(self, rc, p, n, scale):
        light = rc.light
        self.pixels = np.nonzero(rc.A.reshape(-1) == 1)[0]
        P, N = p[self.pixels], n[self.pixels]
        self.d1 = light.depth(P)
        lat = light.lateral(P)
        ok = (self.d1 > 1e-7 * scale) & (self.d1.astype(np.float32) > 0)  # behind the light: no rays
        self.pixels, P, N, self.d1, lat = self.pixels[ok], P[ok], N[ok], self.d1[ok], lat[ok]
        self.x1, self.x2 = lat[:, 0], lat[:, 1]
        self.origin = offset_point(P, N, scale)
        self.normal = N
        self.footprint = rc.footprint.reshape(-1, 2)[self.pixels]
        self.slot = {int(px): k for k, px in enumerate(self.pixels)}


def light_points(light, y1, y2, scale):
    """Light points moved just off the emitter's surface into the scene."""
    q = light.point_at(y1, y2)
    eps = 1e-5 * scale + 1e-6 * np.max(np.abs(q), axis=-1, keepdims=True)
    return q + np.asarray(light.n) * eps


def trace_shadow_rays(queries, light, rr, slots, y1, y2):
    """Sample records of rays from light points (y1, y2) to receivers
    rr[slots]; d2 is the depth of the hit nearest the light, or -1."""
    q = light_points(light, y1, y2, queries.scale)
    o = rr.origin[slots]
    seg = o - q
    dist = np.linalg.norm(seg, axis=1)
    t = queries.closest_t(q, seg / dist[:, None], dist)
    hit = (t >= 0) & (t < dist)
    depth = light.depth(q + seg / dist[:, None] * np.maximum(t, 0)[:, None])
    d1 = rr.d1[slots]
    rec = slf.empty_records(len(slots))
    rec["pixel"] = rr.pixels[slots]
    rec["x1"], rec["x2"], rec["d1"] = rr.x1[slots], rr.x2[slots], d1
    rec["y1"], rec["y2"] = y1, y2
    rec["d2"] = np.where(hit, np.minimum(np.clip(depth, 0, None).astype(np.float32), rec["d1"]), slf.UNOCCLUDED)
    return rec


def trace_sparse(queries, rc, rr, spp, near_spp, near_factor, seed):
    light, W, H = rc.light, rc.width, rc.height
    owner, u, v = stratify.shared_points(W, H, spp, seed, rr.pixels)
    slots = np.searchsorted(rr.pixels, owner)
    y1, y2 = slf.warp_to_light(light, u, v)
    shared = trace_shadow_rays(queries, light, rr, slots, y1, y2)
    near = np.zeros(len(rr.pixels), dtype=bool)
    cand = np.arange(len(rr.pixels)) if near_spp > 0 else np.zeros(0, dtype=np.int64)
    if len(cand):
        lat = np.stack([rr.x1[cand], rr.x2[cand]], 1)
        near[cand] = depthbounds.near_field_pixels(light, shared, rr.d1[cand], lat, rr.normal[cand],
                                                   rr.footprint[cand], rr.pixels[cand], near_factor)
    parts = [shared]
    nslots = np.nonzero(near)[0]
    if len(nslots):
        # near_spp points of the pixel's own sequence from 0, after its share.
        slots2 = np.repeat(nslots, near_spp)
        j = np.tile(np.arange(near_spp), len(nslots))
        u2, v2 = stratify.sobol_point_2d(j.astype(np.uint64), stratify.near_field_seed(rr.pixels[slots2], seed))
        a1, a2 = slf.warp_to_light(light, u2, v2)
        parts.append(trace_shadow_rays(queries, light, rr, slots2, a1, a2))
    records = np.concatenate(parts)
    # Pixel by pixel, each pixel's share first, then its near-field rays.
    records = records[np.argsort(records["pixel"], kind="stable")]
    return records, int(near.sum()), len(records) - len(shared)


def trace_monte_carlo(queries, rc, rr, n, seed):
    light = rc.light
    V = np.zeros(rc.width * rc.height, dtype=np.float64)
    unblocked = np.zeros(len(rr.pixels))
    seeds = stratify.monte_carlo_seed(rr.pixels, seed)
    per_batch = max(1, RAY_BATCH // max(1, len(rr.pixels)))
    for j0 in range(0, n, per_batch):
        js = np.arange(j0, min(n, j0 + per_batch), dtype=np.uint64)
        jj = np.repeat(js[None, :], len(rr.pixels), 0).reshape(-1)
        ss = np.repeat(seeds, len(js))
        u, v = stratify.sobol_point_2d(jj, ss)
        y1, y2 = slf.warp_to_light(light, u, v)
        slots = np.repeat(np.arange(len(rr.pixels)), len(js))
        q = light_points(light, y1, y2, queries.scale)
        o = rr.origin[slots]
        seg = q - o
        dist = np.linalg.norm(seg, axis=1)
        blocked = queries.occluded(o, seg / dist[:, None], dist)
        unblocked += np.bincount(slots, weights=~blocked, minlength=len(rr.pixels))
    V[rr.pixels] = unblocked / n  # a uniform light: every ray weighs the same
    return V.reshape(rc.height, rc.width).astype(np.float32)


def main(argv=None):
    args = parse_args(sys.argv[1:] if argv is None else argv)
    data_out = None
    if args.samples == "-":
        # Samples go to the real stdout; anything else written to it (Mitsuba's
        # log) goes to stderr, so the pipe carries only the sample file.
        data_out = os.fdopen(os.dup(1), "wb")
        os.dup2(2, 1)
    try:
        t0 = time.perf_counter()
        mi = load_mitsuba(args.variant)
        scene = load_scene(mi, args.scene, args.defines)
        light, _ = extract_light(mi, scene, args.scene)
        sensors = scene.sensors()
        if not sensors:
            raise AdapterError("%s: the scene has no sensor (camera)" % args.scene)
        queries = Queries(mi, scene)
        rc, p, n = trace_receivers(mi, scene, sensors[0], light, queries)
        rr = ReceiverRays(rc, p, n, queries.scale)
        t1 = time.perf_counter()
        out_dir = os.path.dirname(os.path.abspath(args.receivers))
        fd, tmp_receivers = tempfile.mkstemp(prefix=".slf_mitsuba.", suffix=".exr", dir=out_dir)
        os.close(fd)
        try:
            slf.write_receivers(tmp_receivers, rc)
            if args.spp is not None:
                records, near, extra = trace_sparse(queries, rc, rr, args.spp, args.near_spp, args.near_factor,
                                                    args.seed)
                t2 = time.perf_counter()
                if data_out is not None:
                    os.replace(tmp_receivers, args.receivers)
                    write_samples_to(data_out, rc, records)
                else:
                    slf.write_samples(args.samples, rc.width, rc.height, light, records)
                    os.replace(tmp_receivers, args.receivers)
                stats = "%d shadow rays (%d near-field pixels, %d extra rays)" % (len(records), near, extra)
            else:
                V = trace_monte_carlo(queries, rc, rr, args.mc, args.seed)
                t2 = time.perf_counter()
                slf.write_exr_channels(args.output, {"V": V, "A": rc.A})
                os.replace(tmp_receivers, args.receivers)
                stats = "%d Monte Carlo rays" % (len(rr.pixels) * args.mc)
        finally:
            if os.path.exists(tmp_receivers):
                os.unlink(tmp_receivers)
        if not args.quiet:
            print("%s: %dx%d, %d receivers (scene and camera rays %.2f s); %s in %.2f s, of which Mitsuba's ray "
                  "queries %.2f s (%.2f Mrays/s, including the JIT's compilation)"
                  % (PROG, rc.width, rc.height, len(rr.pixels), t1 - t0, stats, t2 - t1, queries.seconds,
                     queries.rays / max(queries.seconds, 1e-9) / 1e6), file=sys.stderr)
        return 0
    except (AdapterError, slf.FormatError) as e:
        print("%s: error: %s" % (PROG, e), file=sys.stderr)
        return 1
    finally:
        if data_out is not None:
            data_out.close()


def write_samples_to(stream, rc, records):
    bad = record_problems(records, rc.width, rc.height, rc.light)
    if bad:
        raise AdapterError("internal: record %d would be rejected: %s" % bad)
    stream.write(encode_header(rc.width, rc.height, len(records), rc.light))
    stream.write(records.tobytes())
    stream.flush()


if __name__ == "__main__":
    sys.exit(main())
