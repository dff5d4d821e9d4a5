"""The receivers G-buffer: read what bin/sample wrote, write what
bin/reconstruct reads (the same image either way), and every per-file and
per-pixel rejection of RECEIVERS.md 4 with the C++ reader's message."""

import os

import numpy as np
import pytest

from conftest import ROOT, cpp_error, run_tool

import slfformats as slf
from slfformats.receivers import read_exr_channels

pytest.importorskip("OpenEXR", reason="the receivers tests need the OpenEXR bindings (pip install OpenEXR)")


@pytest.fixture(scope="module")
def traced(tmp_path_factory):
    d = tmp_path_factory.mktemp("traced")
    rc, err = run_tool("sample", os.path.join(ROOT, "tests", "scenes", "mesh.toml"), "--resolution", "24x16",
                       "--receivers", d / "r.exr", "--spp", "4", "--samples", d / "s.slfs", "-q")
    assert rc == 0, err
    rc, err = run_tool("builddb", d / "s.slfs", "-o", d / "db.raydb", "-q")
    assert rc == 0, err
    return d


def test_reads_what_sample_wrote(traced):
    r = slf.read_receivers(str(traced / "r.exr"))
    assert (r.width, r.height) == (24, 16)
    assert r.light == slf.read_samples(str(traced / "s.slfs")).light
    hit = r.A == 1
    assert hit.all()  # the plane fills the view
    assert np.allclose(np.linalg.norm(r.N[hit], axis=-1), 1, atol=1e-6)
    channels, _ = read_exr_channels(str(traced / "r.exr"))
    assert np.allclose(r.light_depth(), channels["lightDepth"], rtol=1e-6)


def test_reconstruct_gives_the_same_image_from_a_python_copy(traced):
    r = slf.read_receivers(str(traced / "r.exr"))
    slf.write_receivers(str(traced / "copy.exr"), r)
    again = slf.read_receivers(str(traced / "copy.exr"))
    for k in ("A", "P", "N", "albedo", "footprint"):
        assert np.array_equal(getattr(r, k), getattr(again, k)), k
    out = {}
    for name in ("r", "copy"):
        rc, err = run_tool("reconstruct", traced / "db.raydb", "--receivers", traced / f"{name}.exr",
                           "-o", traced / f"v_{name}.exr", "-q")
        assert rc == 0, err
        out[name] = read_exr_channels(str(traced / f"v_{name}.exr"))[0]["V"]
    assert np.array_equal(out["r"], out["copy"])


def test_float_attributes_are_accepted_by_both_readers(traced, tmp_path):
    # Python's OpenEXR writes a Python float as a 32-bit float attribute and a
    # float32 array as v3f/v2f; both readers take them as well as doubles.
    channels, header = read_exr_channels(str(traced / "r.exr"))
    attributes = {k: v for k, v in header.items() if k.startswith("slf.")}
    for k, v in list(attributes.items()):
        if isinstance(v, np.ndarray):
            attributes[k] = float(v[0]) if v.shape == (1,) else v.astype(np.float32)
    path = tmp_path / "floats.exr"
    slf.write_exr_channels(str(path), channels, attributes)
    assert slf.same_light(slf.read_receivers(str(path)).light, slf.read_receivers(str(traced / "r.exr")).light)
    rc, err = run_tool("reconstruct", traced / "db.raydb", "--receivers", path, "-o", tmp_path / "v.exr", "-q")
    assert rc == 0, err


def broken(traced, tmp_path, change):
    """A copy of the receivers with one thing changed; change(channels,
    attributes) edits the dictionaries in place."""
    channels, header = read_exr_channels(str(traced / "r.exr"))
    attributes = {k: v for k, v in header.items() if k.startswith("slf.")}
    change(channels, attributes)
    path = tmp_path / "bad.exr"
    slf.write_exr_channels(str(path), channels, attributes)
    return path


def set_pixel(name, value, y=3, x=5):
    def change(ch, attrs):
        ch[name][y, x] = value
    return change


CASES = {
    "missing channel": lambda ch, at: ch.pop("footprint.V"),
    "A not 0 or 1": set_pixel("A", 0.5),
    "NaN position": set_pixel("P.Y", float("nan")),
    "normal not unit": set_pixel("N.Z", 0.5),
    "zero footprint": set_pixel("footprint.U", 0.0),
    "negative albedo": set_pixel("albedo.G", -0.1),
    "no light": lambda ch, at: [at.pop(k) for k in list(at) if k.startswith("slf.light")],
    "unknown shape": lambda ch, at: at.update({"slf.light.shape": "triangle"}),
    "light axis": lambda ch, at: at.update({"slf.light.e1": np.array([1.0, 0.5, 0.0])}),
    "future format": lambda ch, at: at.update({"slf.format": "receivers 2.0"}),
    "radiance of the wrong type": lambda ch, at: at.update({"slf.light.radiance": "bright"}),
}


@pytest.mark.parametrize("label", list(CASES))
def test_rejects_like_the_cpp_reader(label, traced, tmp_path):
    path = broken(traced, tmp_path, CASES[label])
    with pytest.raises(slf.FormatError) as e:
        slf.read_receivers(str(path))
    expected = cpp_error("reconstruct", traced / "db.raydb", "--receivers", path, "-o", tmp_path / "v.exr")
    assert str(e.value) == expected
    assert not (tmp_path / "v.exr").exists()


@pytest.mark.parametrize("kept", sorted(os.listdir(os.path.join(ROOT, "tests", "data", "fuzz", "regressions", "receivers"))))
def test_fuzzer_findings_are_refused_like_cpp(kept, traced, tmp_path):
    # Files that made OpenEXR allocate gigabytes (attributes claiming more than
    # the file, a channel list that lies about its size) or read past the end
    # (a corrupt offset table): both readers refuse them, with the same message.
    path = os.path.join(ROOT, "tests", "data", "fuzz", "regressions", "receivers", kept)
    with pytest.raises(slf.FormatError) as e:
        slf.read_receivers(path)
    expected = cpp_error("reconstruct", traced / "db.raydb", "--receivers", path, "-o", tmp_path / "v.exr")
    if "OpenEXR error: " in expected:  # from inside OpenEXR: its versions word it differently
        assert str(e.value).startswith(expected[:expected.index("OpenEXR error: ")] + "OpenEXR error: ")
    else:
        assert str(e.value) == expected


def test_huge_data_window_is_refused_before_openexr(traced, tmp_path):
    data = bytearray(open(traced / "r.exr", "rb").read())
    at = data.find(b"dataWindow\0box2i\0") + len(b"dataWindow\0box2i\0") + 4
    data[at + 8:at + 16] = (2 ** 31 - 1).to_bytes(4, "little") * 2
    path = tmp_path / "huge.exr"
    path.write_bytes(bytes(data))
    with pytest.raises(slf.FormatError, match="out of range") as e:
        slf.read_receivers(str(path))
    assert str(e.value) == cpp_error("reconstruct", traced / "db.raydb", "--receivers", path, "-o", tmp_path / "v.exr")


def test_not_an_exr(tmp_path):
    p = tmp_path / "x.exr"
    p.write_bytes(b"")
    with pytest.raises(slf.FormatError, match="empty file"):
        slf.read_receivers(str(p))
    p.write_bytes(b"P6 1 1 255\n\0\0\0")
    with pytest.raises(slf.FormatError, match="not an OpenEXR file"):
        slf.read_receivers(str(p))
