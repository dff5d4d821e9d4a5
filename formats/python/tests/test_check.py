"""slfformats.check against bin/slf-check on bin/sample's own files and on
copies with one mistake each (SAMPLES.md sections 4.1 and 10): the same
verdict, the same message."""

import dataclasses
import os
import subprocess

import numpy as np
import pytest

import slfformats as slf
from slfformats import check
from conftest import ROOT, run_tool, tool


@pytest.fixture(scope="module")
def grids(tmp_path_factory):
    d = tmp_path_factory.mktemp("check")
    rc, err = run_tool("sample", os.path.join(ROOT, "scenes", "grids.toml"), "--resolution", "96x80",
                       "--receivers", d / "r.exr", "--spp", 4, "--samples", d / "s.slfs", "-q")
    assert rc == 0, err
    return d, slf.read_samples(str(d / "s.slfs")), slf.read_receivers(str(d / "r.exr"))


def slf_check(samples, receivers):
    p = subprocess.run([tool("slf-check"), str(samples), str(receivers)], capture_output=True)
    return p.returncode, p.stdout.decode()


def errors(findings):
    return [f for f in findings if f.error]


def test_sample_files_pass(grids):
    d, s, rc = grids
    found = check.check_pair(s, rc, "s.slfs", "r.exr")
    assert not errors(found), found
    assert {f.check for f in found} == {"footprint", "hits"}
    status, out = slf_check(d / "s.slfs", d / "r.exr")
    assert status == 0, out


def mutate(records, name):
    r = records.copy()
    occ = r["d2"] >= 0
    if name == "mirrored":
        r["x2"], r["y2"] = -r["x2"], -r["y2"]
    elif name == "euclidean":
        pass  # set by the caller, which has the receivers
    elif name == "d2-from-receiver":
        r["d2"][occ] = r["d1"][occ] - r["d2"][occ]
    return r


@pytest.mark.parametrize("mistake, text", [
    ("mirrored", "x1, x2 look measured in a mirrored or rotated light frame"),
    ("rows", "the pixel index looks counted from the bottom row"),
    ("euclidean", "d1 looks like the distance to the light's centre"),
    ("d2-from-receiver", "d2 is the depth of the hit nearest the light, measured from the light"),
])
def test_record_mistakes_refused_by_both(grids, tmp_path, mistake, text):
    d, s, rc = grids
    r = mutate(s.records, mistake)
    if mistake == "rows":
        W, H = s.width, s.height
        r["pixel"] = (H - 1 - r["pixel"] // W) * W + r["pixel"] % W
    if mistake == "euclidean":
        P = rc.P.reshape(-1, 3).astype(np.float64)[r["pixel"].astype(np.int64)]
        r["d1"] = np.linalg.norm(P - np.asarray(s.light.centre), axis=1)
        r["d2"] = np.minimum(r["d2"], r["d1"])
    bad = dataclasses.replace(s, records=r)
    every = check.check_pair(bad, rc, "bad.slfs", "r.exr")
    found = errors(every)
    assert found and text in found[0].text, found
    slf.write_samples(str(tmp_path / "bad.slfs"), s.width, s.height, s.light, r)
    status, out = slf_check(tmp_path / "bad.slfs", d / "r.exr")
    assert status == 1 and text in out, out
    with pytest.raises(slf.FormatError, match="disagree"):
        check.raise_on_error(every)


def test_footprint_in_pixels_refused_by_both(grids, tmp_path):
    d, s, rc = grids
    bad = dataclasses.replace(rc, footprint=np.where(rc.footprint > 0, np.float32(1), np.float32(0)))
    found = errors(check.check_pair(s, bad))
    feet = [f for f in found if f.check == "footprint"]
    assert len(feet) == 2 and all("look given in pixels" in f.text for f in feet), found
    slf.write_receivers(str(tmp_path / "bad.exr"), bad)
    status, out = slf_check(d / "s.slfs", tmp_path / "bad.exr")
    assert status == 1 and "footprint.U is" in out and "look given in pixels" in out, out


def test_rotated_frame_named(grids):
    _, s, rc = grids
    L = rc.light
    turned = dataclasses.replace(rc, light=dataclasses.replace(L, e1=L.e2, e2=tuple(-np.asarray(L.e1))))
    found = errors(check.check_pair(s, turned))
    assert found and "the same light in a different frame" in found[0].text


def test_reached_receiver_is_no_occluder_hit():
    d1 = np.float32([4, 4, 4, 4])
    d2 = np.float32([-1, 2, np.nextafter(np.float32(4), np.float32(0)), 4])
    assert list(slf.samples.occluder_hit_mask(d2, d1)) == [False, True, True, False]


def test_stratification_agrees_with_slf_check(grids, tmp_path):
    d, s, rc = grids
    note = check.check_stratification(s, rc, "s.slfs")[0]
    assert not note.error and "Warning" not in note.text
    _, out = slf_check(d / "s.slfs", d / "r.exr")
    line = [x for x in out.splitlines() if "stratification" in x][0]
    assert note.text.split("(")[0].split("most ")[1] in line  # the same mean
    shared = s.records.copy()
    shared["y1"], shared["y2"] = s.records["y1"][0], s.records["y2"][0]
    found = check.check_stratification(dataclasses.replace(s, records=shared), rc)[0]
    assert "share light points" in found.text and not found.error
