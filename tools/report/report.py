#!/usr/bin/env python3
"""make report: speed against error on the project's scenes, in one run.

For each scene: a cached stratified Monte Carlo reference (--ref-spp rays
per pixel, 2048 by default) at the scene's receivers; Monte Carlo at 1, 4,
16, 64, 256 and 1024 rays per pixel; Monte Carlo at 4, 16 and 64 denoised by
Intel Open Image Denoise (pyoidn, on the CPU, with the receivers' albedo and
normal as clean auxiliary images), timed as Monte Carlo's time plus the
denoiser's; the axis-aligned filter of Mehta et al. 2012 (reconstruct --filter
axis-aligned) on our 4, 16 and 64 spp databases, and with its adaptive rays
from a 9 spp first pass (sample --rays-from), timed as all the stages it ran;
ours at 0.25, 0.5, 1, 2, 4 and 8 rays
per pixel, each reconstructed at light bandlimits 1, 4 and 16 (and at the
default, auto, for the headline), and at 16 and 64 at the default for the
error against rays per pixel. Every run's stage times (wall time of each
process) and its error against the reference (RMSE, maximum, 99th
percentile, fraction off by more than 0.05, RMSE at geometric edges and in
penumbrae, mean FLIP, of V) go to report/results.csv;
report/REPORT.md has the tables, report/*.png the pictures.

    python3 tools/report/report.py [--resolution 256x256] [--scenes a,b] [--out report]
"""

import argparse
import csv
import math
import os
import re
import subprocess
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.abspath(os.path.join(HERE, "..", ".."))
sys.path.insert(0, os.path.join(ROOT, "formats", "python"))
sys.path.insert(0, HERE)
import slfformats as slf  # noqa: E402
from metrics import (cache_key, edge_mask, error_metrics, flip_mean, interpolate_loglog,  # noqa: E402
                     penumbra_mask, region_rmse, value_at_loglog)

SCENES = {  # name: (scene file, what it shows)
    "grids": ("scenes/grids.toml", "three grids of bars at different heights (paper Fig. 9)"),
    "foliage": ("scenes/foliage.toml", "1.2M-triangle leaf canopy over the ground (paper Fig. 1)"),
    "trees": ("scenes/trees.toml", "two trees over a domed ground, small light (paper Fig. 11)"),
    "trees-large": ("scenes/trees-large.toml", "the same trees under a 4x larger light (paper Fig. 11)"),
    "complex": ("scenes/complex.toml", "trees, boxes, grids and leaves at mixed depths over bumpy curved ground (Figs. 12-13)"),
    "parallel": ("tests/scenes/parallel.toml", "one grid parallel to the light and the ground"),
    "slits": ("scenes/slits.toml", "the paper's failure case: gratings beating into a triangle wave"),
    "funnel": ("scenes/funnel.toml", "two tilted plates leaving a slot"),
}
MC_SPP = [1, 4, 16, 64, 256, 1024]
# Monte Carlo denoised with Open Image Denoise (issue 12: what a user with
# cheap rays would pick instead).
OIDN_SPP = [4, 16, 64]
OUR_SPP = [0.25, 0.5, 1, 2, 4, 8]
# The axis-aligned filter (issue 12) on our databases at these rays per
# pixel, and adaptive (Mehta et al.'s rays per pixel) from the first.
AA_SPP = [4, 16, 64]
AA_FIRST_SPP = 9  # the adaptive run's first pass, as the paper's
BANDLIMITS = [1, 4, 16]
# Ours at the default bandlimit only, for the error against rays per pixel
# (issue 9: more rays must give a lower error).
CONVERGENCE_SPP = [1, 4, 16, 64]
DEFAULT_BANDLIMIT = "auto"  # reconstruct's default: 1.9 spp^(1/3)
# The reference's own seed: with the runs' seed (1) its first N rays would be
# exactly Monte Carlo N's, and the curve would flatter Monte Carlo.
REF_SEED = 7919


def run(cmd, log):
    """Runs a tool; returns (wall seconds, stderr). Fails loudly."""
    t0 = time.perf_counter()
    p = subprocess.run([str(c) for c in cmd], capture_output=True, text=True)
    dt = time.perf_counter() - t0
    log.write("$ " + " ".join(map(str, cmd)) + "\n" + p.stderr)
    if p.returncode != 0:
        raise SystemExit("report: %s failed (exit %d):\n%s" % (cmd[0], p.returncode, p.stderr.strip()))
    return dt, p.stderr


def read_channel(path, name):
    channels, _ = slf.read_exr_channels(str(path))
    return channels[name]


def scene_files(scene_path):
    """The scene text and the mesh files it names, for the cache key."""
    files = [(os.path.relpath(scene_path, ROOT), open(scene_path, "rb").read())]
    text = files[0][1].decode("utf-8", "replace")
    for m in re.finditer(r'^\s*file\s*=\s*"([^"]+)"', text, re.M):
        path = os.path.join(os.path.dirname(scene_path), m.group(1))
        if os.path.exists(path):
            files.append((m.group(1), open(path, "rb").read()))
    return files


def parse_float(pattern, text, default=float("nan")):
    m = re.search(pattern, text)
    return float(m.group(1)) if m else default


_OIDN_READY = False


def oidn_denoise(V, rc):
    """V denoised by Open Image Denoise's RT filter: the colour is V times
    the receivers' albedo (what the filter is trained on: albedo times
    irradiance), with that albedo and the normals as clean auxiliary
    images; V is the result over the albedo. Returns (V, seconds of the
    filter), the device's one-time start-up excluded (a warm-up call)."""
    global _OIDN_READY
    import pyoidn
    if not _OIDN_READY:
        pyoidn.denoise(np.full((16, 16, 3), 0.5, np.float32))
        _OIDN_READY = True
    A = (rc.A == 1)[..., None]
    albedo = np.where(A, np.clip(rc.albedo, 0, 1), 0).astype(np.float32)
    normal = np.where(A, rc.N, 0).astype(np.float32)
    color = (np.asarray(V, np.float32)[..., None] * albedo).astype(np.float32)
    t0 = time.perf_counter()
    out = pyoidn.denoise(color, albedo, normal, clean_aux=True, hdr=False)
    dt = time.perf_counter() - t0
    a = albedo.mean(axis=-1)
    Vd = np.where(a > 1e-3, np.asarray(out, np.float64).mean(axis=-1) / np.maximum(a, 1e-3), V)
    return np.clip(Vd, 0, 1), dt


class SceneReport:
    def __init__(self, name, args, log):
        self.name, self.args, self.log = name, args, log
        self.path = os.path.join(ROOT, SCENES[name][0])
        self.dir = os.path.join(args.out, "runs", name)
        os.makedirs(self.dir, exist_ok=True)
        self.rows = []
        self.bin = args.bin

    def tool(self, name):
        return os.path.join(self.bin, name)

    def reference(self):
        """Receivers and the cached reference; returns (receivers path, ref V, mask, cache state)."""
        a = self.args
        rc_path = os.path.join(self.dir, "receivers.exr")
        # Receivers alone are cheap (one Monte Carlo ray per pixel besides).
        run([self.tool("sample"), self.path, "--resolution", a.resolution, "--receivers", rc_path, "--mc", 1,
             "-o", os.path.join(self.dir, "probe.exr"), "-q"], self.log)
        rc = slf.read_receivers(rc_path)
        self.receivers = rc
        key = cache_key(scene_files(self.path), a.resolution, a.ref_spp, REF_SEED,
                        [rc.A, rc.P, rc.N, rc.albedo, rc.footprint], open(self.tool("sample"), "rb").read())
        cache_dir = os.path.join(a.out, "cache")
        os.makedirs(cache_dir, exist_ok=True)
        ref_path = os.path.join(cache_dir, "%s-%s-ref%d.exr" % (self.name, key, a.ref_spp))
        state = "cached"
        if not os.path.exists(ref_path):
            state = "computed"
            dt, _ = run([self.tool("sample"), self.path, "--resolution", a.resolution, "--receivers",
                         os.path.join(self.dir, "ref-receivers.exr"), "--mc", a.ref_spp, "--seed", REF_SEED,
                         "-o", ref_path, "-q"],
                        self.log)
            self.ref_seconds = dt
        self.key = key
        return rc_path, read_channel(ref_path, "V"), rc.A == 1, state

    def measure(self):
        a = self.args
        rc_path, ref, mask, self.cache_state = self.reference()
        self.mask, self.ref = mask, ref
        rc = self.receivers
        self.edges = edge_mask(rc.P, rc.N, mask, rc.footprint)
        self.penumbra = penumbra_mask(ref, mask)
        self.images = {}
        self.databases = {}  # spp: (ray database, sample time, builddb time, rays)
        for n in MC_SPP:
            out = os.path.join(self.dir, "mc%d.exr" % n)
            dt, err = run([self.tool("sample"), self.path, "--resolution", a.resolution, "--receivers",
                           os.path.join(self.dir, "mc-receivers.exr"), "--mc", n, "-o", out], self.log)
            V = read_channel(out, "V")
            self.images[("mc", n)] = V
            self.add("monte carlo", n, None, dt, 0, 0, V, {
                "rays_per_s": parse_float(r"\(([\d.]+) Mrays/s\)", err) * 1e6})
            if n in OIDN_SPP:
                Vd, t_denoise = oidn_denoise(V, self.receivers)
                self.images[("oidn", n)] = Vd
                self.add("mc + oidn", n, None, dt, 0, t_denoise, Vd, {})
        for spp in OUR_SPP + [n for n in CONVERGENCE_SPP if n not in OUR_SPP]:
            s_path = os.path.join(self.dir, "s%g.slfs" % spp)
            db_path = os.path.join(self.dir, "db%g.raydb" % spp)
            ts, err_s = run([self.tool("sample"), self.path, "--resolution", a.resolution, "--receivers",
                             os.path.join(self.dir, "our-receivers.exr"), "--spp", spp, "--samples", s_path], self.log)
            tb, err_b = run([self.tool("builddb"), s_path, "-o", db_path], self.log)
            rays = parse_float(r"sample: (\d+) shadow rays", err_s)
            self.databases[spp] = (db_path, ts, tb, rays)
            for bl in (BANDLIMITS if spp in OUR_SPP else []) + [DEFAULT_BANDLIMIT]:
                out = os.path.join(self.dir, "ours%g-b%s.exr" % (spp, bl))
                tr, err_r = run([self.tool("reconstruct"), db_path, "--receivers", rc_path, "--bandlimit", bl,
                                 "-o", out], self.log)
                channels, _ = slf.read_exr_channels(out)
                V = channels["V"]
                if spp == 1 and bl == DEFAULT_BANDLIMIT:
                    self.images["ours"] = V
                    # The panels' diagnostics, from a run of their own: the
                    # timed run writes what a user gets by default.
                    diag = os.path.join(self.dir, "ours%g-diag.exr" % spp)
                    run([self.tool("reconstruct"), db_path, "--receivers", rc_path, "--diagnostics", "-q",
                         "-o", diag], self.log)
                    self.images["diag"], _ = slf.read_exr_channels(diag)
                self.add("ours", spp, bl, ts, tb, tr, V, {
                    "rays": rays,
                    "rays_per_s": parse_float(r"\(([\d.]+) Mrays/s\)", err_s) * 1e6,
                    "db_samples_per_s": parse_float(r"\(([\d.]+) Msamples/s\)", err_b) * 1e6,
                    "in_filter": parse_float(r"([\d.]+) samples in filter", err_r),
                    "visited": parse_float(r"and ([\d.]+) candidates evaluated per filter evaluated", err_r),
                    "inside_pct": parse_float(r"\(([\d.]+)% inside\)", err_r),
                    "ns_per_visit": parse_float(r"([\d.]+) ns per candidate", err_r),
                    "records_read": parse_float(r"([\d.]+) records read per filter evaluated", err_r)})
        self.measure_axis_aligned(rc_path)

    def measure_axis_aligned(self, rc_path):
        """The axis-aligned filter on our databases, and with its adaptive
        rays: a first pass at AA_FIRST_SPP, then the rays it asks for."""
        a = self.args
        for spp in AA_SPP:
            db_path, ts, tb, rays = self.databases[spp]
            out = os.path.join(self.dir, "aa%g.exr" % spp)
            tr, _ = run([self.tool("reconstruct"), db_path, "--receivers", rc_path, "--filter", "axis-aligned",
                         "-o", out], self.log)
            V = read_channel(out, "V")
            self.images[("aa", spp)] = V
            self.add("axis-aligned", spp, None, ts, tb, tr, V, {"rays": rays})
        # Mehta et al.'s first pass: 9 rays per pixel.
        spp = AA_FIRST_SPP
        s_path, db_path = os.path.join(self.dir, "s-aa1.slfs"), os.path.join(self.dir, "db-aa1.raydb")
        pass1 = os.path.join(self.dir, "aa-pass1.exr")
        ts1, _ = run([self.tool("sample"), self.path, "--resolution", a.resolution, "--receivers",
                      os.path.join(self.dir, "aa-receivers.exr"), "--spp", spp, "--samples", s_path], self.log)
        tb1, _ = run([self.tool("builddb"), s_path, "-o", db_path], self.log)
        tr1, _ = run([self.tool("reconstruct"), db_path, "--receivers", rc_path, "--filter", "axis-aligned",
                      "-o", pass1], self.log)
        os.remove(s_path)
        os.remove(db_path)
        s_path, db_path = os.path.join(self.dir, "s-aa.slfs"), os.path.join(self.dir, "db-aa.raydb")
        ts2, err_s = run([self.tool("sample"), self.path, "--resolution", a.resolution, "--receivers",
                          os.path.join(self.dir, "aa-receivers.exr"), "--spp", spp, "--rays-from", pass1,
                          "--samples", s_path], self.log)
        tb2, _ = run([self.tool("builddb"), s_path, "-o", db_path], self.log)
        out = os.path.join(self.dir, "aa-adaptive.exr")
        tr2, _ = run([self.tool("reconstruct"), db_path, "--receivers", rc_path, "--filter", "axis-aligned",
                      "-o", out], self.log)
        rays = parse_float(r"sample: (\d+) shadow rays", err_s)
        V = read_channel(out, "V")
        self.images["aa adaptive"] = V
        per_pixel = rays / max(int(self.mask.sum()), 1)
        self.add("axis-aligned adaptive", round(per_pixel, 1), None, ts1 + ts2, tb1 + tb2, tr1 + tr2, V,
                 {"rays": rays})
        os.remove(s_path)
        os.remove(db_path)

    def add(self, method, spp, bandlimit, t_sample, t_builddb, t_reconstruct, V, extra):
        m = error_metrics(self.ref, V, self.mask)
        m["rmse_edge"] = region_rmse(self.ref, V, self.edges)
        m["rmse_penumbra"] = region_rmse(self.ref, V, self.penumbra)
        m["flip"] = flip_mean(self.ref, V, self.mask)
        finite = bool(np.all(np.isfinite(V)))
        row = {"scene": self.name, "method": method, "spp": spp, "bandlimit": "" if bandlimit is None else bandlimit,
               "t_sample": t_sample, "t_builddb": t_builddb, "t_reconstruct": t_reconstruct,
               "t_total": t_sample + t_builddb + t_reconstruct, "finite": finite, **m}
        row.update(extra)
        self.rows.append(row)

    # -- the headline --
    def versus(self, methods, ours):
        """Ours against the curve of the runs of these methods: the time they
        need for our RMSE, and their RMSE at our time."""
        rows = [r for r in self.rows if r["method"] in methods]
        times = [max(r["t_total"], 1e-6) for r in rows]
        errs = [max(r["rmse"], 1e-9) for r in rows]
        t_equal, how = interpolate_loglog(times, errs, max(ours["rmse"], 1e-9))
        if how == "extrapolated" and t_equal > 10 * max(times):
            t_equal, how = math.inf, "flat"  # its curve flattens above our error: never reached
        at_our_time = value_at_loglog(times, errs, ours["t_total"])
        return {"time_equal_error": t_equal, "how": how, "speedup": t_equal / ours["t_total"],
                "rmse_equal_time": at_our_time, "error_ratio": at_our_time / max(ours["rmse"], 1e-9)}

    def headline(self):
        ours = next(r for r in self.rows if r["method"] == "ours" and r["spp"] == 1 and
                    r["bandlimit"] == DEFAULT_BANDLIMIT)
        h = {"scene": self.name, "ours_rmse": ours["rmse"], "ours_max": ours["max"], "ours_time": ours["t_total"]}
        mc = [r for r in self.rows if r["method"] == "monte carlo"]
        t_equal, how = interpolate_loglog([max(r["t_total"], 1e-6) for r in mc], [max(r["rmse"], 1e-9) for r in mc],
                                          max(ours["rmse"], 1e-9))
        h.update({"mc_time_equal_error": t_equal, "how": how, "speedup": t_equal / ours["t_total"],
                  "mc_rmse_equal_time": value_at_loglog([max(r["t_total"], 1e-6) for r in mc],
                                                        [max(r["rmse"], 1e-9) for r in mc], ours["t_total"])})
        h["error_ratio"] = h["mc_rmse_equal_time"] / max(ours["rmse"], 1e-9)
        for key, methods in (("oidn", ["mc + oidn"]), ("aa", ["axis-aligned", "axis-aligned adaptive"])):
            for k, v in self.versus(methods, ours).items():
                h["%s_%s" % (key, k)] = v
        return h


# ---- pictures ----

def plot_curves(sr, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(5.5, 4))
    mc = sorted((r["t_total"], r["rmse"], r["spp"]) for r in sr.rows if r["method"] == "monte carlo")
    ax.loglog([m[0] for m in mc], [m[1] for m in mc], "o-k", label="Monte Carlo")
    for t, e, n in mc:
        ax.annotate("%d" % n, (t, e), fontsize=7, xytext=(3, 3), textcoords="offset points")
    dn = sorted((r["t_total"], r["rmse"], r["spp"]) for r in sr.rows if r["method"] == "mc + oidn")
    if dn:
        ax.loglog([m[0] for m in dn], [m[1] for m in dn], "o--", color="0.45", label="Monte Carlo + OIDN")
        for t, e, n in dn:
            ax.annotate("%d" % n, (t, e), fontsize=7, xytext=(3, -9), textcoords="offset points", color="0.45")
    aa = sorted((r["t_total"], r["rmse"], r["spp"]) for r in sr.rows if r["method"] == "axis-aligned")
    if aa:
        ax.loglog([m[0] for m in aa], [m[1] for m in aa], "x:", color="tab:purple", label="axis-aligned")
        for t, e, n in aa:
            ax.annotate("%g" % n, (t, e), fontsize=7, xytext=(3, 3), textcoords="offset points", color="tab:purple")
    for r in sr.rows:
        if r["method"] == "axis-aligned adaptive":
            ax.loglog([r["t_total"]], [r["rmse"]], "P", color="tab:purple",
                      label="axis-aligned, adaptive (%g rays/px)" % r["spp"])
    for bl, style in zip(BANDLIMITS + [DEFAULT_BANDLIMIT], ["s-", "^-", "v-", "D-"]):
        pts = sorted((r["t_total"], r["rmse"], r["spp"]) for r in sr.rows if r["method"] == "ours" and
                     r["bandlimit"] == bl)
        ax.loglog([p[0] for p in pts], [p[1] for p in pts], style, label="ours, bandlimit %s" % bl, ms=4)
    ax.set_xlabel("total wall time (s)")
    ax.set_ylabel("RMSE of V")
    ax.set_title("%s (%s)" % (sr.name, sr.args.resolution))
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def convergence_rows(sr):
    """(spp, rays traced per pixel, our RMSE, Monte Carlo's RMSE at that spp)
    at the default bandlimit, for CONVERGENCE_SPP."""
    pixels = max(int(sr.mask.sum()), 1)
    out = []
    for n in CONVERGENCE_SPP:
        ours = [r for r in sr.rows if r["method"] == "ours" and r["spp"] == n and r["bandlimit"] == DEFAULT_BANDLIMIT]
        mc = [r for r in sr.rows if r["method"] == "monte carlo" and r["spp"] == n]
        if ours:
            out.append((n, ours[0]["rays"] / pixels, ours[0]["rmse"], mc[0]["rmse"] if mc else float("nan")))
    return out


def plot_convergence(sr, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(5.5, 4))
    mc = sorted((r["spp"], r["rmse"]) for r in sr.rows if r["method"] == "monte carlo")
    ax.loglog([m[0] for m in mc], [m[1] for m in mc], "o-k", label="Monte Carlo")
    rows = convergence_rows(sr)
    ax.loglog([r[1] for r in rows], [r[2] for r in rows], "D-", label="ours (default bandlimit)")
    for n, rays, e, _ in rows:
        ax.annotate("--spp %g" % n, (rays, e), fontsize=7, xytext=(3, 3), textcoords="offset points")
    ax.set_xlabel("shadow rays traced per pixel (all)")
    ax.set_ylabel("RMSE of V")
    ax.set_title("%s (%s)" % (sr.name, sr.args.resolution))
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def to_rgb(V, mask, cmap=None, vmax=1.0):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    x = np.clip(np.asarray(V, dtype=np.float64) / vmax, 0, 1)
    if cmap is None:
        rgb = np.repeat(x[..., None], 3, -1)
    else:
        rgb = plt.get_cmap(cmap)(x)[..., :3]
    rgb[~mask] = (0.15, 0.15, 0.2)
    return (rgb * 255).astype(np.uint8)


def image_strip(sr, headline, path):
    from PIL import Image, ImageDraw
    mc = [r for r in sr.rows if r["method"] == "monte carlo"]
    equal_time = min(mc, key=lambda r: abs(math.log(max(r["t_total"], 1e-6) / headline["ours_time"])))
    mcV = sr.images[("mc", equal_time["spp"])]
    dn = [r for r in sr.rows if r["method"] == "mc + oidn"]
    dn_time = min(dn, key=lambda r: abs(math.log(max(r["t_total"], 1e-6) / headline["ours_time"])))
    dnV = sr.images[("oidn", dn_time["spp"])]
    panels = [("ours, 1 spp", to_rgb(sr.images["ours"], sr.mask)),
              ("Monte Carlo %d spp (equal time)" % equal_time["spp"], to_rgb(mcV, sr.mask)),
              ("MC %d spp + OIDN (nearest time)" % dn_time["spp"], to_rgb(dnV, sr.mask)),
              ("axis-aligned, adaptive", to_rgb(sr.images["aa adaptive"], sr.mask)),
              ("reference %d spp" % sr.args.ref_spp, to_rgb(sr.ref, sr.mask)),
              ("|error| ours (0..0.2)", to_rgb(np.abs(sr.images["ours"] - sr.ref), sr.mask, "inferno", 0.2)),
              ("|error| Monte Carlo (0..0.2)", to_rgb(np.abs(mcV - sr.ref), sr.mask, "inferno", 0.2)),
              ("|error| MC + OIDN (0..0.2)", to_rgb(np.abs(dnV - sr.ref), sr.mask, "inferno", 0.2)),
              ("|error| axis-aligned, adaptive", to_rgb(np.abs(sr.images["aa adaptive"] - sr.ref), sr.mask,
                                                        "inferno", 0.2))]
    d = sr.images["diag"]
    rng = np.where(d["diag.d2max"] >= 0, d["diag.d2max"] - d["diag.d2min"], 0)
    panels.append(("occluder depth range", to_rgb(rng, sr.mask, "viridis", max(float(rng.max()), 1e-9))))
    samples = d["diag.samples"]
    panels.append(("samples per filter (0..%d)" % max(1, int(np.percentile(samples, 99))),
                   to_rgb(samples, sr.mask, "viridis", max(1.0, float(np.percentile(samples, 99))))))
    h, w = panels[0][1].shape[:2]
    scale = max(1, 192 // max(h, w))
    tile_w, tile_h = w * scale, h * scale
    strip = Image.new("RGB", (tile_w * len(panels), tile_h + 16), (255, 255, 255))
    draw = ImageDraw.Draw(strip)
    for k, (label, rgb) in enumerate(panels):
        im = Image.fromarray(rgb).resize((tile_w, tile_h), Image.NEAREST)
        strip.paste(im, (k * tile_w, 16))
        draw.text((k * tile_w + 3, 2), label, fill=(0, 0, 0))
    strip.save(path)


# ---- the document ----

def fmt(x, digits=4):
    if isinstance(x, str):
        return x
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return ""
    if isinstance(x, float) and math.isinf(x):
        return "inf"
    return ("%." + str(digits) + "g") % x


def write_report(reports, heads, args, seconds, mp=None):
    out = args.out
    fields = ["scene", "method", "spp", "bandlimit", "t_sample", "t_builddb", "t_reconstruct", "t_total", "rmse",
              "max", "p99", "frac05", "rmse_edge", "rmse_penumbra", "flip", "finite", "rays", "rays_per_s", "db_samples_per_s", "in_filter", "visited",
              "inside_pct", "ns_per_visit", "records_read"]
    with open(os.path.join(out, "results.csv"), "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=fields, extrasaction="ignore")
        w.writeheader()
        for sr in reports:
            for r in sr.rows:
                w.writerow(r)
    L = ["# Speed against error", "",
         "Generated by `make report RESOLUTION=%s` (`tools/report/report.py`) in %.0f s on this machine "
         "(%d cores). Every time is the wall time of the tool's process; every error is of the visible "
         "fraction V against stratified Monte Carlo with %d rays per pixel at the same receivers, with a seed "
         "of its own (cached, keyed by the scene, its meshes, the receivers and the sampler). All figures: "
         "`results.csv`."
         % (args.resolution, seconds, os.cpu_count() or 0, args.ref_spp), "",
         "## Headline", "",
         "Ours is 1 spp at the default bandlimit (auto: 1.9 at 1 spp). Equal-error speedup: the time Monte Carlo needs to reach "
         "our RMSE (log-log interpolation on its curve) divided by our total time. Equal-time error ratio: "
         "Monte Carlo's RMSE at our total time divided by ours.", "",
         "| scene | ours: RMSE | max | time (s) | Monte Carlo time at our RMSE (s) | equal-error speedup | "
         "Monte Carlo RMSE at our time | equal-time error ratio |",
         "|---|---|---|---|---|---|---|---|"]
    for h in heads:
        note = {"interpolated": "", "extrapolated": " (extrapolated)", None: " (at most: MC 1 spp is already "
                "as good)"}[h["how"]]
        L.append("| %s | %s | %s | %s | %s%s | %s | %s | %s |" % (
            h["scene"], fmt(h["ours_rmse"]), fmt(h["ours_max"], 3), fmt(h["ours_time"], 3),
            fmt(h["mc_time_equal_error"], 3), note, fmt(h["speedup"], 3), fmt(h["mc_rmse_equal_time"]),
            fmt(h["error_ratio"], 3)))
    L += ["", "A speedup below 1 or a ratio below 1 means Monte Carlo wins on that scene at this resolution.", "",
          "Against Monte Carlo denoised by Open Image Denoise (4, 16 and 64 rays per pixel; its time is Monte "
          "Carlo's plus the denoiser's, the denoiser's start-up excluded):", "",
          "| scene | MC + OIDN time at our RMSE (s) | equal-error speedup | MC + OIDN RMSE at our time | "
          "equal-time error ratio |", "|---|---|---|---|---|"]
    def against(key, first):
        for h in heads:
            note = {"interpolated": "", "extrapolated": " (extrapolated)", None: " (at most: %s is already "
                    "as good)" % first, "flat": " (not reached: its error stops falling above ours)"}[h[key + "_how"]]
            L.append("| %s | %s%s | %s | %s | %s |" % (
                h["scene"], fmt(h[key + "_time_equal_error"], 3), note, fmt(h[key + "_speedup"], 3),
                fmt(h[key + "_rmse_equal_time"]), fmt(h[key + "_error_ratio"], 3)))
    against("oidn", "4 spp + OIDN")
    L += ["", "Against the axis-aligned filter of Mehta, Wang and Ramamoorthi 2012 (`reconstruct --filter "
          "axis-aligned`: each pixel's own rays, averaged by a screen-space Gaussian as wide as the penumbra of "
          "the occluder nearest the receiver), on our 4, 16 and 64 spp databases and with its adaptive rays per "
          "pixel from a first pass at 9 (the paper's; `sample --rays-from`), each timed as every stage it ran:", "",
          "| scene | axis-aligned time at our RMSE (s) | equal-error speedup | axis-aligned RMSE at our time | "
          "equal-time error ratio |", "|---|---|---|---|---|"]
    against("aa", "its fastest run")
    L += [""]
    L += ["## Error against rays per pixel", "",
          "Ours at the default options (`--spp N` alone) against Monte Carlo with N rays per pixel. Ours traces "
          "more rays than N (near-field pixels' own rays), so its rays per pixel in all are given beside it. "
          "A result must get better with more rays: \"falls\" says whether ours has a lower RMSE than at the "
          "step before.", "",
          "| scene | --spp | ours: rays per pixel | ours: RMSE | falls | Monte Carlo at --spp: RMSE |",
          "|---|---|---|---|---|---|"]
    for sr in reports:
        prev = None
        for n, rays, e, m in convergence_rows(sr):
            falls = "" if prev is None else ("yes" if e < prev else "**no**")
            L.append("| %s | %g | %s | %s | %s | %s |" % (sr.name, n, fmt(rays, 3), fmt(e), falls, fmt(m)))
            prev = e
    L.append("")
    if mp:
        L += ["## Reconstruction time at %s" % mp["resolution"], "",
              "The grid scene, 1 spp (%s rays): `sample` %s s, `builddb` %s s. `reconstruct` with the default cap "
              "on the records per filter (`--max-candidates 4096`): %s s (filter %s s, %s samples per filter); "
              "with every record (`--max-candidates 0`): %s s (filter %s s, %s samples per filter). RMS difference "
              "of V between the two: %s." % (
                  fmt(mp["rays"], 7), fmt(mp["t_sample"], 3), fmt(mp["t_builddb"], 3),
                  fmt(mp["t_reconstruct_default"], 3), fmt(mp["filter_default"], 3), fmt(mp["in_filter_default"], 4),
                  fmt(mp["t_reconstruct_all"], 3), fmt(mp["filter_all"], 3), fmt(mp["in_filter_all"], 4),
                  fmt(mp["rms_default_vs_all"], 3)), ""]
    for sr, h in zip(reports, heads):
        L += ["## %s" % sr.name, "", "%s (`%s`); reference %s (key %s)." % (
            SCENES[sr.name][1], SCENES[sr.name][0], sr.cache_state, sr.key), "",
            "![error against time](%s-curves.png)" % sr.name, "",
            "![error against rays per pixel](%s-convergence.png)" % sr.name, "",
            "![ours, Monte Carlo at equal time, reference, errors, diagnostics](%s-strip.png)" % sr.name, "",
            "Edges: receivers whose 4-neighbour turns (normals' dot product below 0.95), jumps (more than 4 "
            "footprints away) or is missing (%d pixels); penumbra: 0.02 < V < 0.98 in the reference (%d pixels); "
            "FLIP: the mean of NVIDIA's perceptual difference of V shown as grey (flip-evaluator, LDR, 67 pixels "
            "per degree) over the receivers. For MC + OIDN, the reconstruct column is the denoiser." % (
                int(sr.edges.sum()), int(sr.penumbra.sum())), "",
            "| method | spp | bandlimit | sample (s) | builddb (s) | reconstruct (s) | total (s) | RMSE | max | "
            "p99 | >0.05 | edges | penumbra | FLIP |", "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
        for r in sr.rows:
            L.append("| %s | %s | %s | %s | %s | %s | %s | %s | %s | %s | %s | %s | %s | %s |" % (
                r["method"], fmt(r["spp"]), fmt(r["bandlimit"]), fmt(r["t_sample"], 3), fmt(r["t_builddb"], 3),
                fmt(r["t_reconstruct"], 3), fmt(r["t_total"], 3), fmt(r["rmse"]), fmt(r["max"], 3),
                fmt(r["p99"], 3), fmt(r["frac05"], 3), fmt(r["rmse_edge"]), fmt(r["rmse_penumbra"]),
                fmt(r["flip"], 3)))
        ours1 = [r for r in sr.rows if r["method"] == "ours" and r["spp"] == 1 and r["bandlimit"] == DEFAULT_BANDLIMIT]
        mc = [r for r in sr.rows if r["method"] == "monte carlo"]
        if ours1:
            r = ours1[0]
            L += ["", "Throughput: Monte Carlo traces %s rays/s (1024 spp run); `sample` %s rays/s at 1 spp (%s "
                  "rays); `builddb` %s samples/s; `reconstruct` gathers %s samples per pixel from %s candidates "
                  "evaluated (%s%% inside the filter), %s ns per candidate (core time), and its tiles read %s database "
                  "records per pixel." % (
                      fmt(mc[-1]["rays_per_s"], 3), fmt(r["rays_per_s"], 3), fmt(r["rays"], 6),
                      fmt(r["db_samples_per_s"], 3), fmt(r["in_filter"], 4), fmt(r["visited"], 4),
                      fmt(r["inside_pct"], 3), fmt(r["ns_per_visit"], 3), fmt(r["records_read"], 4))]
        L.append("")
    with open(os.path.join(out, "REPORT.md"), "w") as f:
        f.write("\n".join(L) + "\n")


def megapixel(a, log):
    """The reconstruction target: one 1 spp database at --megapixel resolution
    on the grid scene; sample, builddb and reconstruct (default cap, and every
    record) timed. No reference: the error at this size is measured in the
    scene tables when RESOLUTION is set to it."""
    d = os.path.join(a.out, "runs", "megapixel")
    os.makedirs(d, exist_ok=True)
    tool = lambda n: os.path.join(a.bin, n)  # noqa: E731
    scene = os.path.join(ROOT, SCENES["grids"][0])
    rc, smp, db = (os.path.join(d, f) for f in ("receivers.exr", "samples.bin", "db.raydb"))
    res = {"resolution": a.megapixel}
    res["t_sample"], err = run([tool("sample"), scene, "--resolution", a.megapixel, "--spp", 1, "--receivers", rc,
                                "--samples", smp], log)
    res["rays"] = parse_float(r"sample: (\d+) shadow rays", err)
    res["t_builddb"], _ = run([tool("builddb"), smp, "-o", db], log)
    for label, extra in (("default", []), ("all", ["--max-candidates", 0])):
        dt, err = run([tool("reconstruct"), db, "--receivers", rc, "-o", os.path.join(d, "ours-%s.exr" % label)]
                      + extra, log)
        res["t_reconstruct_" + label] = dt
        res["filter_" + label] = parse_float(r"filter ([\d.]+) s", err)
        res["in_filter_" + label] = parse_float(r"([\d.]+) samples in filter", err)
    a_default = read_channel(os.path.join(d, "ours-default.exr"), "V")
    a_all = read_channel(os.path.join(d, "ours-all.exr"), "V")
    res["rms_default_vs_all"] = float(np.sqrt(np.mean((a_default - a_all) ** 2)))
    return res


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--resolution", default="256x256")
    ap.add_argument("--scenes", default=",".join(SCENES))
    ap.add_argument("--out", default=os.path.join(ROOT, "report"))
    ap.add_argument("--ref-spp", type=int, default=2048)
    ap.add_argument("--bin", default=os.path.join(ROOT, "bin"))
    ap.add_argument("--megapixel", default="1024x1024",
                    help="resolution of the reconstruction-time benchmark on grids ('none' to skip)")
    a = ap.parse_args(argv)
    if not re.fullmatch(r"\d+x\d+", a.resolution):
        ap.error("--resolution must be WxH")
    if a.megapixel != "none" and not re.fullmatch(r"\d+x\d+", a.megapixel):
        ap.error("--megapixel must be WxH or none")
    names = [s for s in a.scenes.split(",") if s]
    for s in names:
        if s not in SCENES:
            ap.error("unknown scene %s (have: %s)" % (s, ", ".join(SCENES)))
    os.makedirs(a.out, exist_ok=True)
    t0 = time.perf_counter()
    reports, heads = [], []
    with open(os.path.join(a.out, "log.txt"), "w") as log:
        for s in names:
            print("report: %s at %s" % (s, a.resolution), file=sys.stderr)
            sr = SceneReport(s, a, log)
            sr.measure()
            h = sr.headline()
            plot_curves(sr, os.path.join(a.out, "%s-curves.png" % s))
            plot_convergence(sr, os.path.join(a.out, "%s-convergence.png" % s))
            image_strip(sr, h, os.path.join(a.out, "%s-strip.png" % s))
            reports.append(sr)
            heads.append(h)
            print("report: %s: ours RMSE %.4f in %.2f s; equal-error speedup %.2f, equal-time error ratio %.2f"
                  % (s, h["ours_rmse"], h["ours_time"], h["speedup"], h["error_ratio"]), file=sys.stderr)
        mp = None
        if a.megapixel != "none":
            print("report: reconstruction benchmark at %s" % a.megapixel, file=sys.stderr)
            mp = megapixel(a, log)
    write_report(reports, heads, a, time.perf_counter() - t0, mp)
    print("report: wrote %s" % os.path.join(a.out, "REPORT.md"), file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
