"""The Python port of bin/sample's stratification (SAMPLES.md 2.5) gives
the same light points, the same near-field pixels and the same extra rays
as bin/sample itself, read back from its sample files."""

import os

import numpy as np
import pytest

from conftest import ROOT, run_tool

import slfformats as slf
from slfformats import depthbounds, stratify


def test_known_values():
    # Fixed points of the bit tricks, checked by hand.
    assert int(stratify.reverse_bits32(1)) == 1 << 31
    assert int(stratify.reverse_bits32(0x0000FFFF)) == 0xFFFF0000
    assert int(stratify.morton_index(3, 5)) == 0b100111
    assert int(stratify.hash32(0)) == 0
    first, count = stratify.sparse_share(np.arange(8), 0.25)
    assert list(count) == [0, 0, 0, 1, 0, 0, 0, 1] and list(first[[3, 7]]) == [0, 1]
    u, v = stratify.sobol_point_2d(np.arange(256, dtype=np.uint64), 7)
    # A (0, 8, 2)-net: one point in every 16 x 16 stratum.
    cells = (np.floor(u * 16) * 16 + np.floor(v * 16)).astype(int)
    assert len(set(cells)) == 256


@pytest.fixture(scope="module", params=[1.0, 0.25, 2.5])
def sampled(request, tmp_path_factory):
    spp = request.param
    d = tmp_path_factory.mktemp("strat")
    # Own rays as records, so their light points can be checked one by one
    # (test_tallies_count_the_recorded_rays checks the default, tallies).
    rc, err = run_tool("sample", os.path.join(ROOT, "scenes", "grids.toml"), "--resolution", "80x64",
                       "--receivers", d / "r.exr", "--spp", spp, "--samples", d / "s.slfs", "--seed", 5, "-q",
                       "--own-rays", "records")
    assert rc == 0, err
    return spp, slf.read_samples(str(d / "s.slfs")), d


def test_tallies_count_the_recorded_rays(sampled, tmp_path):
    """sample's default writes each pixel's own rays as one tally
    (SAMPLES.md 2.6): the same shared records, and per pixel the number of
    own rays, how many reached the receiver and their light weights, as
    the recorded own rays give them."""
    spp, f, d = sampled
    rc, err = run_tool("sample", os.path.join(ROOT, "scenes", "grids.toml"), "--resolution", "80x64",
                       "--receivers", tmp_path / "r.exr", "--spp", spp, "--samples", tmp_path / "t.slfs", "--seed",
                       5, "-q", "--own-rays", "tally")
    assert rc == 0, err
    t = slf.read_samples(str(tmp_path / "t.slfs"))
    assert t.minor == 1 and len(t.tallies) > 0
    # The default tallies at a whole --spp; at a fractional one builddb's
    # median would index some own rays, so it writes records (SAMPLES.md 2.5).
    rc, err = run_tool("sample", os.path.join(ROOT, "scenes", "grids.toml"), "--resolution", "80x64",
                       "--receivers", tmp_path / "r.exr", "--spp", spp, "--samples", tmp_path / "a.slfs", "--seed",
                       5, "-q")
    assert rc == 0, err
    assert len(slf.read_samples(str(tmp_path / "a.slfs")).tallies) == (len(t.tallies) if spp == int(spp) else 0)
    rc_ = slf.read_receivers(str(d / "r.exr"))
    pixels = np.nonzero(rc_.A.reshape(-1) == 1)[0]
    owner, _, _ = stratify.shared_points(f.width, f.height, spp, 5, pixels)
    r = f.records
    shared_mask = np.zeros(len(r), dtype=bool)
    start = np.searchsorted(r["pixel"], owner)
    shared_mask[start + np.arange(len(owner)) - np.searchsorted(owner, owner)] = True
    assert np.array_equal(t.records, r[shared_mask])
    own = r[~shared_mask]
    n = f.width * f.height
    rays = np.bincount(own["pixel"], minlength=n)
    visible = ~slf.samples.occluder_hit_mask(own["d2"], own["d1"])
    vis = np.bincount(own["pixel"][visible], minlength=n)
    w = rc_.light.profile_at(own["y1"].astype(np.float64), own["y2"].astype(np.float64))
    weight = np.bincount(own["pixel"], weights=w, minlength=n)
    vweight = np.bincount(own["pixel"][visible], weights=w[visible], minlength=n)
    tp = t.tallies["pixel"]
    assert np.array_equal(tp, np.nonzero(rays)[0])
    assert np.array_equal(t.tallies["rays"], rays[tp])
    # Occlusion rays against nearest hits: a hit within float rounding of
    # the receiver may count differently; allow one such pixel.
    assert (t.tallies["visible_rays"] != vis[tp]).sum() <= 1
    same = t.tallies["visible_rays"] == vis[tp]
    assert np.allclose(t.tallies["weight"], weight[tp], rtol=1e-6)
    assert np.allclose(t.tallies["visible_weight"][same], vweight[tp][same], rtol=1e-6, atol=1e-6)


def test_shared_points_match_sample(sampled):
    spp, f, _ = sampled
    r = f.records
    pixels = np.unique(r["pixel"])
    owner, u, v = stratify.shared_points(f.width, f.height, spp, 5, pixels)
    y1, y2 = slf.warp_to_light(f.light, u, v)
    # Each pixel's records start with its share, in sequence order.
    start = np.searchsorted(r["pixel"], owner)
    rank = np.arange(len(owner)) - np.searchsorted(owner, owner)
    got = r[start + rank]
    assert np.array_equal(got["pixel"], owner.astype(np.uint32))
    assert np.array_equal(got["y1"], y1.astype(np.float32)) and np.array_equal(got["y2"], y2.astype(np.float32))


def test_near_field_pixels_and_rays_match_sample(sampled):
    spp, f, d = sampled
    r = f.records
    rc = slf.read_receivers(str(d / "r.exr"))
    pixels = np.nonzero(rc.A.reshape(-1) == 1)[0]
    owner, _, _ = stratify.shared_points(f.width, f.height, spp, 5, pixels)
    have = np.bincount(owner, minlength=f.width * f.height)
    # All of a pixel's rays: its records and its tally's (SAMPLES.md 2.6).
    total = np.bincount(r["pixel"], minlength=f.width * f.height)
    total += np.bincount(f.tallies["pixel"], weights=f.tallies["rays"], minlength=f.width * f.height).astype(total.dtype)
    shared_mask = np.zeros(len(r), dtype=bool)
    start = np.searchsorted(r["pixel"], owner)
    shared_mask[start + np.arange(len(owner)) - np.searchsorted(owner, owner)] = True
    near_spp = stratify.default_near_spp(spp)
    cand = pixels
    P = rc.P.reshape(-1, 3)[cand].astype(np.float64)
    near = depthbounds.near_field_pixels(rc.light, r[shared_mask], rc.light.depth(P), rc.light.lateral(P),
                                         rc.N.reshape(-1, 3)[cand], rc.footprint.reshape(-1, 2)[cand], cand, 1.1)
    assert near.sum() > 0, "the scene should have near-field receivers"
    # Lit without evidence (SAMPLES.md 2.5 item 6): an empty frustum beside
    # a pixel whose shared rays were blocked, or a pixel of the image that is
    # no receiver, gets 16 rays of its own, and near_spp of its own if one of them is
    # blocked (after its shared rays).
    empty = depthbounds.empty_frustum_pixels(rc.light, r[shared_mask], rc.light.depth(P), rc.light.lateral(P),
                                             rc.N.reshape(-1, 3)[cand], rc.footprint.reshape(-1, 2)[cand], cand)
    blocked = np.zeros(f.width * f.height, dtype=bool)
    hit = slf.samples.occluder_hit_mask(r["d2"], r["d1"]) & shared_mask
    blocked[r["pixel"][hit]] = True
    # Receivers that cast rays (in front of the light plane: all of this
    # scene's), whether or not a fractional --spp gave them a shared ray.
    has_rays = np.zeros(f.width * f.height, dtype=bool)
    has_rays[pixels] = True
    grid = (blocked | ~has_rays).reshape(f.height, f.width)
    padded = np.pad(grid, 1)  # beyond the image: no neighbour
    beside = np.zeros_like(grid)
    for dy in range(3):
        for dx in range(3):
            beside |= padded[dy:dy + f.height, dx:dx + f.width]
    evidence = empty & beside.reshape(-1)[cand] & ~near & has_rays[cand]
    assert evidence.sum() > 0, "the scene should have receivers lit without evidence"
    own_blocked = np.zeros(f.width * f.height, dtype=bool)
    own = ~shared_mask & slf.samples.occluder_hit_mask(r["d2"], r["d1"])
    own_blocked[r["pixel"][own]] = True
    own_blocked[f.tallies["pixel"][f.tallies["visible_rays"] < f.tallies["rays"]]] = True
    ev = cand[evidence]
    expect = have[ev] + np.where(own_blocked[ev], near_spp, 16)
    assert (total[ev] != expect).sum() <= max(2, ev.size // 100)
    # bin/sample computes the bounds from double positions, we from the file's
    # floats: allow a borderline pixel or two.
    cpp_near = (total[cand] == have[cand] + near_spp) & ~evidence
    assert (near != cpp_near).sum() <= max(2, cand.size // 1000)
    # The extra rays of a near-field pixel are its own sequence from point 0.
    for p in cand[near & cpp_near][:50]:
        rows = r[r["pixel"] == p][have[p]:]
        j = np.arange(0, near_spp, dtype=np.uint64)
        u, v = stratify.sobol_point_2d(j, stratify.near_field_seed(p, 5))
        y1, y2 = slf.warp_to_light(rc.light, u, v)
        assert np.array_equal(rows["y1"], y1.astype(np.float32)) and np.array_equal(rows["y2"], y2.astype(np.float32))


def test_pixels_beside_the_void_are_not_lit_without_evidence(tmp_path):
    """A receiver whose frustum holds no hit is proven lit only by a 3 x 3
    neighbourhood of receivers with rays, none blocked (SAMPLES.md 2.5
    item 6): a pixel beside the void (no receiver) gets --evidence-spp rays
    of its own even where no neighbour's ray was blocked."""
    rc_, err = run_tool("sample", os.path.join(ROOT, "tests", "scenes", "silhouette.toml"), "--receivers",
                        tmp_path / "r.exr", "--spp", 1, "--samples", tmp_path / "s.slfs", "-q")
    assert rc_ == 0, err
    f = slf.read_samples(str(tmp_path / "s.slfs"))
    rc = slf.read_receivers(str(tmp_path / "r.exr"))
    r = f.records
    W, H = f.width, f.height
    pixels = np.nonzero(rc.A.reshape(-1) == 1)[0]
    owner, _, _ = stratify.shared_points(W, H, 1, 1, pixels)
    have = np.bincount(owner, minlength=W * H)
    total = np.bincount(r["pixel"], minlength=W * H)
    total += np.bincount(f.tallies["pixel"], weights=f.tallies["rays"], minlength=W * H).astype(total.dtype)
    shared = np.zeros(len(r), dtype=bool)
    start = np.searchsorted(r["pixel"], owner)
    shared[start + np.arange(len(owner)) - np.searchsorted(owner, owner)] = True
    P = rc.P.reshape(-1, 3)[pixels].astype(np.float64)
    args = (rc.light, r[shared], rc.light.depth(P), rc.light.lateral(P), rc.N.reshape(-1, 3)[pixels],
            rc.footprint.reshape(-1, 2)[pixels], pixels)
    near = depthbounds.near_field_pixels(*args, 1.1)
    empty = depthbounds.empty_frustum_pixels(*args)
    blocked = np.zeros(W * H, dtype=bool)
    blocked[r["pixel"][slf.samples.occluder_hit_mask(r["d2"], r["d1"]) & shared]] = True
    receiver = np.zeros(W * H, dtype=bool)
    receiver[pixels] = True

    def beside(mask):
        padded = np.pad(mask.reshape(H, W), 1)
        out = np.zeros((H, W), dtype=bool)
        for dy in range(3):
            for dx in range(3):
                out |= padded[dy:dy + H, dx:dx + W]
        return out.reshape(-1)[pixels]

    # Beside the void, with no blocked neighbour: the old rule's blind spot.
    void_only = empty & ~near & beside(~receiver) & ~beside(blocked)
    assert void_only.sum() >= 20, "the set-up: plate pixels beside the void with empty frustums"
    own_blocked = np.zeros(W * H, dtype=bool)
    own_blocked[f.tallies["pixel"][f.tallies["visible_rays"] < f.tallies["rays"]]] = True
    ev = pixels[void_only]
    expect = have[ev] + np.where(own_blocked[ev], stratify.default_near_spp(1), 16)
    assert np.array_equal(total[ev], expect)
    # And a plate pixel inside, all neighbours receivers unblocked, gets none.
    inside = empty & ~near & ~beside(~receiver) & ~beside(blocked)
    assert inside.sum() > 0 and np.array_equal(total[pixels[inside]], have[pixels[inside]])
