"""The checks where a sample file meets its receivers G-buffer
(SAMPLES.md section 4.1; a port of formats/consistency.cpp): records cast
from their pixel's receiver, footprints in world units, occluder depths
measured from the light. Each file can be valid on its own and the pair
still wrong; bin/reconstruct refuses such a pair, bin/slf-check reports it.

    findings = check_pair(samples, receivers)   # [Finding]; error ones first
    raise_on_error(findings)                    # FormatError with the first

The thresholds are those of the C++ checks; the hit check draws the same
kind of deterministic subset, so its figures agree with slf-check's to a
few percent, not to the bit.
"""

import dataclasses
from dataclasses import dataclass

import numpy as np

from .errors import FormatError
from .light import same_light
from .samples import occluder_hit_mask

FOOTPRINT_RATIO = (0.5, 2.0)
FOOTPRINT_MIN_PIXELS = 16
CROSSING_RADIUS = 0.1  # footprints of the hit's receiver
CROSSING_DEPTH_SLACK = 4  # radii
CROSSING_MAX_VIOLATIONS = 0.3
CROSSING_MIN_PAIRS = 200


@dataclass
class Finding:
    error: bool
    check: str
    text: str


def _flat(rc):
    A = rc.A.reshape(-1) > 0.5
    return A, rc.P.reshape(-1, 3).astype(np.float64), rc.N.reshape(-1, 3).astype(np.float64), \
        rc.footprint.reshape(-1, 2).astype(np.float64)


def receiver_tolerance(light, P, footprint):
    """ReceiverTolerance of formats/consistency.cpp, per row of P."""
    eps = 2.0 ** -24
    c = np.asarray(light.centre, dtype=np.float64)
    world = np.abs(P).max(axis=-1) + np.abs(c).max()
    distance = np.linalg.norm(P - c, axis=-1)
    return 8 * eps * (world + distance) + 1e-5 * distance + 0.01 * footprint.max(axis=-1)


def _in_light_frame(light, P):
    """(x1, x2, d1) of world points P (..., 3): Light.lateral and Light.depth."""
    lateral = light.lateral(P)
    return lateral[..., 0], lateral[..., 1], light.depth(P)


def check_positions(samples, rc, samples_name="samples", rc_name="receivers"):
    r = samples.records
    light = rc.light
    A, P, _, fp = _flat(rc)
    pix = r["pixel"].astype(np.int64)
    out = []
    no_receiver = ~A[pix]
    if no_receiver.any():
        k = int(np.argmax(no_receiver))
        out.append(Finding(True, "positions",
                           "%s: record %d: cast from pixel (%d, %d), which has no receiver in %s (A = 0); %d of %d "
                           "records come from pixels without a receiver"
                           % (samples_name, k, pix[k] % rc.width, pix[k] // rc.width, rc_name,
                              int(no_receiver.sum()), len(r))))
    ex1, ex2, ed = _in_light_frame(light, P[pix])
    tol = receiver_tolerance(light, P[pix], fp[pix])
    x1, x2, d1 = (r[f].astype(np.float64) for f in ("x1", "x2", "d1"))

    def near(a, b):
        return np.abs(a - b) <= tol

    bad = A[pix] & ~(near(x1, ex1) & near(x2, ex2) & near(d1, ed))
    if not bad.any():
        return out
    W, H = rc.width, rc.height
    x, y = pix % W, pix // W
    flipped = (H - 1 - y) * W + x
    fx1, fx2, fd = _in_light_frame(light, P[flipped])
    ftol = receiver_tolerance(light, P[flipped], fp[flipped])
    rows = (flipped != pix) & A[flipped] & (np.abs(x1 - fx1) <= ftol) & (np.abs(x2 - fx2) <= ftol) & \
        (np.abs(d1 - fd) <= ftol)
    dist = np.linalg.norm(P[pix] - np.asarray(light.centre), axis=-1)
    euclid = near(d1, dist) & near(x1, ex1) & near(x2, ex2)
    mirrored = np.zeros(len(r), dtype=bool)
    for swap in (0, 1):
        for s0 in (-1, 1):
            for s1 in (-1, 1):
                if not swap and s0 == 1 and s1 == 1:
                    continue
                a, b = (s0 * ex2, s1 * ex1) if swap else (s0 * ex1, s1 * ex2)
                mirrored |= near(x1, a) & near(x2, b)
    mirrored &= near(d1, ed)
    n_bad = int(bad.sum())
    why = ""
    for mask, text in ((rows, "the pixel index looks counted from the bottom row: it is y * width + x with y down "
                              "from the top row (SAMPLES.md section 1)"),
                       (euclid, "d1 looks like the distance to the light's centre: it is the depth (P - c) . n along "
                                "the light's normal (SAMPLES.md section 1)"),
                       (mirrored, "x1, x2 look measured in a mirrored or rotated light frame: x1 = (P - c) . e1 and "
                                  "x2 = (P - c) . e2 with the e1, e2 of the file's light block")):
        if int((mask & bad).sum()) * 10 >= n_bad * 9:
            why = "; " + text
    k = int(np.argmax(bad))
    out.append(Finding(True, "positions",
                       "%s: record %d (pixel (%d, %d)): receiver x1, x2, d1 = (%.9g, %.9g, %.9g), but the pixel's P "
                       "in %s is (%.9g, %.9g, %.9g) in the light frame (tolerance %.3g); %d of %d records disagree "
                       "with their receivers%s"
                       % (samples_name, k, x[k], y[k], r["x1"][k], r["x2"][k], r["d1"][k], rc_name, ex1[k], ex2[k],
                          ed[k], tol[k], n_bad, len(r), why)))
    return out


def check_footprints(rc, rc_name="receivers"):
    light = rc.light
    A = rc.A > 0.5
    P = rc.P.astype(np.float64)
    N = rc.N.astype(np.float64)
    ok = A[:-1, :-1] & A[:-1, 1:] & A[1:, :-1]
    ok &= (N[:-1, :-1] * N[:-1, 1:]).sum(-1) >= 0.99
    ok &= (N[:-1, :-1] * N[1:, :-1]).sum(-1) >= 0.99
    dx = P[:-1, 1:] - P[:-1, :-1]
    dy = P[1:, :-1] - P[:-1, :-1]
    out = []
    for k, (channel, axis, e) in enumerate((("footprint.U", "e1", light.e1), ("footprint.V", "e2", light.e2))):
        e = np.asarray(e)
        spacing = np.abs(dx @ e) + np.abs(dy @ e)
        m = ok & (spacing > 0)
        if m.sum() < FOOTPRINT_MIN_PIXELS:
            out.append(Finding(False, "footprint", "%s: %s not checked: %d pixels have neighbours on the same "
                                                   "surface (%d needed)" % (rc_name, channel, m.sum(),
                                                                            FOOTPRINT_MIN_PIXELS)))
            continue
        values = rc.footprint[:-1, :-1, k][m].astype(np.float64)
        median = float(np.median(values / spacing[m]))
        in_pixels = 0.3 <= float(np.median(values)) <= 3
        if FOOTPRINT_RATIO[0] <= median <= FOOTPRINT_RATIO[1]:
            out.append(Finding(False, "footprint", "%s: %s is %.4g times the spacing of neighbouring receivers "
                                                   "along %s (median over %d pixels)"
                               % (rc_name, channel, median, axis, m.sum())))
            continue
        out.append(Finding(True, "footprint",
                           "%s: %s is %.4g times the spacing of neighbouring receivers along %s (median over %d "
                           "pixels of one surface; allowed %g to %g): the footprint is in world units, the extent "
                           "along e1 and e2 of the pixel's parallelogram on the surface (RECEIVERS.md section 2)%s"
                           % (rc_name, channel, median, axis, m.sum(), FOOTPRINT_RATIO[0], FOOTPRINT_RATIO[1],
                              "; its values, about %.3g, look given in pixels" % np.median(values)
                              if in_pixels else "")))
    return out


def check_hits(samples, rc, samples_name="samples", max_rays=1 << 17, max_hits=1 << 11):
    """The crossing test of SAMPLES.md 4.1 check 3, by default on a subset a
    quarter of the C++ check's (2^17 rays, 2^11 hits: numpy is slower), so
    its figures agree with slf-check's where a file has fewer records."""
    r = samples.records
    A, _, _, fp = _flat(rc)
    ray_step = max(1, len(r) // max_rays)
    rr = r[::ray_step]
    y = np.stack([rr["y1"], rr["y2"]], 1).astype(np.float64)
    x = np.stack([rr["x1"], rr["x2"]], 1).astype(np.float64)
    d1 = rr["d1"].astype(np.float64)
    v = (x - y) / d1[:, None]
    occ = occluder_hit_mask(rr["d2"], rr["d1"])
    d2 = np.where(occ, rr["d2"].astype(np.float64), -1.0)
    hit_rows = np.flatnonzero(occ)
    hit_rows = hit_rows[::max(1, len(hit_rows) // max_hits)]
    hit_rows = hit_rows[A[rr["pixel"][hit_rows].astype(np.int64)]]
    if len(hit_rows) == 0 or len(r) == 0:
        return []
    D = d2[hit_rows]
    p = y[hit_rows] + v[hit_rows] * D[:, None]
    radius = CROSSING_RADIUS * fp[rr["pixel"][hit_rows].astype(np.int64)].mean(axis=1)
    pairs = free = 0
    # Per chunk of hits (by depth), the rays near the chunk's hits at its
    # middle depth, widened by how far the steepest ray moves across the
    # chunk's depths; then every hit against those candidates.
    # Rays steeper than 99% of them are left out (as in the C++ check).
    vmax = np.percentile(np.abs(v), 99, axis=0)
    gentle = np.all(np.abs(v) <= vmax, axis=1)
    # 64 slabs of hits by depth; in each, the rays' positions at its middle
    # depth, and chunks of its hits close laterally (a 16 x 16 grid of the
    # hits' extent), each against the rays near its hits.
    span_lo, span_hi = p.min(axis=0), p.max(axis=0)
    cell = np.clip(((p - span_lo) / np.maximum(span_hi - span_lo, 1e-30) * 16).astype(np.int64), 0, 15)
    by_depth = np.argsort(D, kind="stable")
    for slab in np.array_split(by_depth, min(64, len(by_depth))):
        Ds = D[slab]
        mid, half = 0.5 * (Ds.min() + Ds.max()), 0.5 * (Ds.max() - Ds.min())
        live = np.flatnonzero(gentle & (d1 >= Ds.min()))
        m_mid = y[live] + v[live] * mid
        slab = slab[np.lexsort((cell[slab, 0], cell[slab, 1]))]
        for chunk in np.array_split(slab, max(1, len(slab) // 32)):
            Dc = D[chunk]
            window = radius[chunk].max() + vmax * half
            lo, hi = p[chunk].min(axis=0) - window, p[chunk].max(axis=0) + window
            cand = live[np.all((m_mid >= lo) & (m_mid <= hi), axis=1)]
            if len(cand) == 0:
                continue
            m = y[cand][None, :, :] + v[cand][None, :, :] * Dc[:, None, None]
            e = np.linalg.norm(m - p[chunk][:, None, :], axis=2)
            near = e <= radius[chunk][:, None]
            near &= d1[cand][None, :] >= (Dc + 2 * CROSSING_DEPTH_SLACK * radius[chunk])[:, None]
            near &= cand[None, :] != hit_rows[chunk][:, None]
            reach = (Dc + CROSSING_DEPTH_SLACK * radius[chunk])[:, None]
            blocked = (d2[cand][None, :] >= 0) & (d2[cand][None, :] <= reach)
            pairs += int(near.sum())
            free += int((near & ~blocked).sum())
    fraction = free / pairs if pairs else 0.0
    if pairs < CROSSING_MIN_PAIRS:
        return [Finding(False, "hits", "%s: occluder hits not checked against crossing rays: %d crossings within "
                                       "%g footprints of a hit (%d needed)"
                        % (samples_name, pairs, CROSSING_RADIUS, CROSSING_MIN_PAIRS))]
    if fraction > CROSSING_MAX_VIOLATIONS:
        return [Finding(True, "hits",
                        "%s: occluder depths disagree with the rays that cross the hits: %.0f%% of %d rays passing "
                        "within %g footprints of another ray's hit, at its depth, were not blocked there (a "
                        "consistent file has under %.0f%%): d2 is the depth of the hit nearest the light, measured "
                        "from the light (0 at the light, d1 at the receiver; SAMPLES.md section 4)"
                        % (samples_name, 100 * fraction, pairs, CROSSING_RADIUS, 100 * CROSSING_MAX_VIOLATIONS))]
    return [Finding(False, "hits", "%s: %.1f%% of %d rays crossing another ray's hit passed it unblocked (at most "
                                   "%.0f%% allowed)" % (samples_name, 100 * fraction, pairs,
                                                        100 * CROSSING_MAX_VIOLATIONS))]


def check_stratification(samples, rc, samples_name="samples"):
    """How the first rays of the 16 pixels of each aligned 4 x 4 block spread
    over a 4 x 4 partition of the light's bounding box: the mean, over blocks
    whose pixels all cast rays, of the most crowded cell's count (a note;
    a warning above 6, where pixels share light points)."""
    r = samples.records
    W, H = rc.width, rc.height
    light = rc.light
    first = np.full(W * H, -1, dtype=np.int64)
    pix = r["pixel"].astype(np.int64)
    c0 = np.clip(((r["y1"] / light.half_extent[0] + 1) * 2).astype(np.int64), 0, 3)
    c1 = np.clip(((r["y2"] / light.half_extent[1] + 1) * 2).astype(np.int64), 0, 3)
    pixels, at = np.unique(pix, return_index=True)  # each pixel's first record
    first[pixels] = (c1 * 4 + c0)[at]
    grid = first.reshape(H, W)[:H - H % 4, :W - W % 4]
    if grid.size == 0:
        return []
    blocks = grid.reshape(H // 4, 4, W // 4, 4).transpose(0, 2, 1, 3).reshape(-1, 16)
    blocks = blocks[(blocks >= 0).all(axis=1)]
    if len(blocks) == 0:
        return []
    counts = np.zeros((len(blocks), 16), dtype=np.int64)
    np.add.at(counts, (np.repeat(np.arange(len(blocks)), 16), blocks.ravel()), 1)
    mean_max = float(counts.max(axis=1).mean())
    shared = mean_max > 6
    return [Finding(False, "stratification",
                    "%s: the first rays of the 16 pixels of a 4x4 block leave a 4x4 partition of the light with at "
                    "most %.2f in one cell, on average over %d blocks (bin/sample's: about 2 at 1 spp, 3 at 4 spp; "
                    "16: every pixel the same points)%s"
                    % (samples_name, mean_max, len(blocks),
                       ". Warning: neighbouring pixels share light points, so the filters that average them keep "
                       "their error; give each pixel its share of one stratified set (SAMPLES.md section 2.5)"
                       if shared else ""))]


def check_pair(samples, rc, samples_name="samples", rc_name="receivers"):
    """Every finding of the checks bin/reconstruct makes, in its order."""
    if (samples.width, samples.height) != (rc.width, rc.height):
        return [Finding(True, "counts", "%s is for a %dx%d image but %s is %dx%d"
                        % (samples_name, samples.width, samples.height, rc_name, rc.width, rc.height))]
    if not same_light(samples.light, rc.light):
        axes = dataclasses.replace(rc.light, e1=samples.light.e1, e2=samples.light.e2)
        why = (", the same light in a different frame: e1 and e2 differ (the records' x1, x2, y1, y2 are "
               "measured along e1 and e2, so both files must give the same axes)"
               if same_light(samples.light, axes) else "")
        return [Finding(True, "light", "%s and %s describe different lights%s: %s; %s"
                        % (samples_name, rc_name, why, samples.light, rc.light))]
    return (check_positions(samples, rc, samples_name, rc_name) + check_footprints(rc, rc_name)
            + check_hits(samples, rc, samples_name))


def raise_on_error(findings):
    for f in findings:
        if f.error:
            raise FormatError(f.text)
