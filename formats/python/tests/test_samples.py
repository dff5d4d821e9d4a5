"""The sample file: SAMPLES.md's annotated dump, byte-identical round trips
with the C++ writer, and every rejection of section 5 with the same message
as bin/builddb (the C++ reader)."""

import os
import struct
import subprocess
import sys

import numpy as np
import pytest

from conftest import ROOT, cpp_error, run_tool

import slfformats as slf
from slfformats.samples import HEADER_SIZE, RECORD_SIZE


def tiny_bytes(data):
    with open(os.path.join(data, "tiny.slfs"), "rb") as f:
        return bytearray(f.read())


def test_reads_the_annotated_dump(data):
    f = slf.read_samples(os.path.join(data, "tiny.slfs"))
    assert (f.width, f.height, f.minor) == (2, 1, 0)
    L = f.light
    assert (L.shape, L.profile, L.centre, L.e1, L.e2, L.n) == (
        "disc", "gaussian", (0, 0, 4), (1, 0, 0), (0, -1, 0), (0, 0, -1))
    assert (L.half_extent, L.sigma, L.radiance) == ((0.5, 0.5), 0.25, 2.0)
    r = f.records
    assert list(r["pixel"]) == [0, 0, 1]
    assert list(r["y1"]) == [0.125, -0.25, 0.0] and list(r["d2"]) == [-1.0, 2.5, 1.5]
    assert list(r["x1"]) == [0.25, 0.25, 0.75] and list(r["d1"]) == [4, 4, 4]


def test_rewrite_is_byte_identical(data, tmp_path):
    f = slf.read_samples(os.path.join(data, "tiny.slfs"))
    out = tmp_path / "copy.slfs"
    slf.write_samples(out, f.width, f.height, f.light, f.records)
    assert out.read_bytes() == bytes(tiny_bytes(data))


def random_file(tmp_path, n=5000, seed=3):
    rng = np.random.default_rng(seed)
    light = slf.Light(shape="rectangle", profile="uniform", centre=(1, 2, 3), e1=(0, 1, 0), e2=(1, 0, 0),
                      n=(0, 0, -1), half_extent=(0.5, 0.25), sigma=0.0, radiance=7.5)
    rec = slf.empty_records(n)
    rec["pixel"] = rng.integers(0, 40 * 30, n)
    rec["x1"], rec["x2"] = rng.normal(size=n), rng.normal(size=n)
    rec["d1"] = rng.uniform(1, 5, n)
    rec["y1"], rec["y2"] = rng.uniform(-0.5, 0.5, n), rng.uniform(-0.25, 0.25, n)
    rec["d2"] = np.where(rng.random(n) < 0.4, -1.0, rec["d1"] * rng.random(n))
    path = tmp_path / "random.slfs"
    slf.write_samples(path, 40, 30, light, rec)
    return path, light, rec


def test_cpp_reads_what_python_wrote(tmp_path):
    path, light, rec = random_file(tmp_path)
    db = tmp_path / "db.raydb"
    rc, err = run_tool("builddb", path, "-o", db, "-q")
    assert rc == 0, err
    h = slf.read_raydb_header(db)
    assert h.count == len(rec) and (h.width, h.height) == (40, 30)
    assert slf.same_light(h.light, light)
    occluded = rec["d2"][rec["d2"] >= 0]
    assert h.d2min == pytest.approx(float(occluded.min())) and h.d2max == pytest.approx(float(occluded.max()))


def test_round_trip_through_a_pipe(tmp_path):
    path, light, rec = random_file(tmp_path)
    code = ("import sys; sys.path.insert(0, %r); import slfformats as s; f = s.read_samples('-'); "
            "s.write_samples('-', f.width, f.height, f.light, f.records)" % os.path.join(ROOT, "formats", "python"))
    p = subprocess.run([sys.executable, "-c", code], input=path.read_bytes(), capture_output=True)
    assert p.returncode == 0, p.stderr.decode()
    assert p.stdout == path.read_bytes()


def corrupt(buf, offset, fmt, value):
    b = bytearray(buf)
    struct.pack_into(fmt, b, offset, value)
    return bytes(b)


def cases(tiny):
    rec0 = HEADER_SIZE
    yield "empty", b""
    yield "short magic", tiny[:5]
    yield "wrong magic", corrupt(tiny, 4, "<B", 0x44)
    yield "ends in the version", tiny[:9]
    yield "version 2", corrupt(tiny, 8, "<H", 2)
    yield "header size", corrupt(tiny, 12, "<I", 180)
    yield "truncated header", tiny[:100]
    yield "zero width", corrupt(tiny, 16, "<I", 0)
    yield "huge image", corrupt(tiny, 20, "<I", 70000)
    yield "record size", corrupt(tiny, 32, "<I", 32)
    yield "flags", corrupt(tiny, 36, "<I", 4)
    yield "shape code", corrupt(tiny, 40, "<I", 7)
    yield "profile code", corrupt(tiny, 44, "<I", 2)
    yield "nan centre", corrupt(tiny, 48, "<d", float("nan"))
    yield "non-unit e1", corrupt(tiny, 72, "<d", 2.0)
    yield "left-handed", corrupt(tiny, 136, "<d", 1.0)
    yield "zero radius", corrupt(corrupt(tiny, 144, "<d", 0.0), 152, "<d", 0.0)
    yield "ellipse disc", corrupt(tiny, 152, "<d", 0.4)
    yield "negative sigma", corrupt(tiny, 160, "<d", -1.0)
    yield "negative radiance", corrupt(tiny, 168, "<d", -2.0)
    yield "uniform with sigma", corrupt(tiny, 44, "<I", 0)
    yield "impossible count", corrupt(tiny, 24, "<Q", 1 << 62)
    yield "count too large", corrupt(tiny, 24, "<Q", 4)
    yield "truncated record", tiny[:-3]
    yield "trailing bytes", tiny + b"\0"
    yield "pixel outside", corrupt(tiny, rec0 + 2 * RECORD_SIZE, "<I", 2)
    yield "nan y1", corrupt(tiny, rec0 + 16, "<f", float("nan"))
    yield "inf d2", corrupt(tiny, rec0 + RECORD_SIZE + 24, "<f", float("inf"))
    yield "d1 zero", corrupt(tiny, rec0 + 12, "<f", 0.0)
    yield "light point off", corrupt(tiny, rec0 + 16, "<f", 0.6)
    yield "d2 beyond d1", corrupt(tiny, rec0 + RECORD_SIZE + 24, "<f", 4.5)
    yield "d2 negative", corrupt(tiny, rec0 + RECORD_SIZE + 24, "<f", -0.5)


@pytest.mark.parametrize("label", [c[0] for c in cases(bytes(HEADER_SIZE + 3 * RECORD_SIZE))])
def test_rejects_like_the_cpp_reader(label, data, tmp_path):
    content = dict(cases(bytes(tiny_bytes(data))))[label]
    path = tmp_path / "bad.slfs"
    path.write_bytes(content)
    with pytest.raises(slf.FormatError) as e:
        slf.read_samples(str(path))
    expected = cpp_error("builddb", path, "-o", tmp_path / "never.raydb", "-q")
    assert str(e.value) == expected
    assert not (tmp_path / "never.raydb").exists()


def expect_the_same_stream_error(content):
    """Python's and builddb's readers reject content arriving on stdin (size
    unknown) with the same message."""
    code = ("import sys; sys.path.insert(0, %r); import slfformats as s\n"
            "try:\n    s.read_samples('-')\nexcept s.FormatError as e:\n    print(e); sys.exit(1)"
            % os.path.join(ROOT, "formats", "python"))
    p = subprocess.run([sys.executable, "-c", code], input=content, capture_output=True)
    assert p.returncode == 1
    rc, err = run_tool("builddb", "-", "-o", "/dev/null", "-q", stdin=content)
    assert rc != 0
    assert p.stdout.decode().strip() == err.strip().splitlines()[-1][len("builddb: "):]


@pytest.mark.parametrize("label,cut", [("header", 60), ("mid-record", HEADER_SIZE + 40)])
def test_rejects_a_truncated_stream_like_cpp(label, cut, data):
    expect_the_same_stream_error(bytes(tiny_bytes(data))[:cut])


def test_writer_refuses_bad_records_and_leaves_no_file(data, tmp_path):
    f = slf.read_samples(os.path.join(data, "tiny.slfs"))
    bad = f.records.copy()
    bad["d1"][1] = -1
    out = tmp_path / "out.slfs"
    with pytest.raises(slf.FormatError, match="record 1: receiver depth d1 = -1 must be > 0"):
        slf.write_samples(out, f.width, f.height, f.light, bad)
    assert list(tmp_path.iterdir()) == []


def test_writer_refuses_an_invalid_light(data, tmp_path):
    f = slf.read_samples(os.path.join(data, "tiny.slfs"))
    f.light.e1 = (1.0, 0.1, 0.0)
    with pytest.raises(slf.FormatError, match="not unit length"):
        slf.write_samples(tmp_path / "out.slfs", f.width, f.height, f.light, f.records)
    assert list(tmp_path.iterdir()) == []


def test_interrupted_write_leaves_no_file(data, tmp_path, monkeypatch):
    f = slf.read_samples(os.path.join(data, "tiny.slfs"))
    out = tmp_path / "out.slfs"
    import slfformats._io as io_mod

    def boom(self, data_):
        raise OSError(28, "No space left on device")
    monkeypatch.setattr(io_mod.AtomicOutput, "write", boom)
    with pytest.raises(OSError):
        slf.write_samples(out, f.width, f.height, f.light, f.records)
    assert list(tmp_path.iterdir()) == []


# Own-ray tallies (SAMPLES.md 2.6): the section after the records.
TALLIES = [(0, 64, 40, 50.5, 31.25), (1, 181, 181, 120.0, 120.0)]


def tallied_bytes(data):
    b = tiny_bytes(data)
    struct.pack_into("<H", b, 10, 1)
    struct.pack_into("<I", b, 36, 1)
    b += struct.pack("<Q", len(TALLIES))
    for t in TALLIES:
        b += struct.pack("<IIIff", *t)
    return bytes(b)


def test_tallies_round_trip_with_the_cpp_writer_and_reader(data, tmp_path):
    f = slf.read_samples(os.path.join(data, "tiny.slfs"))
    out = tmp_path / "t.slfs"
    slf.write_samples(out, f.width, f.height, f.light, f.records, tallies=TALLIES)
    assert out.read_bytes() == tallied_bytes(data)
    g = slf.read_samples(out)
    assert g.minor == 1 and [tuple(t) for t in g.tallies.tolist()] == TALLIES
    # Through a pipe, and through builddb into a ray database.
    code = ("import sys; sys.path.insert(0, %r); import slfformats as s; f = s.read_samples('-'); "
            "s.write_samples('-', f.width, f.height, f.light, f.records, tallies=f.tallies)"
            % os.path.join(ROOT, "formats", "python"))
    p = subprocess.run([sys.executable, "-c", code], input=out.read_bytes(), capture_output=True)
    assert p.returncode == 0, p.stderr.decode()
    assert p.stdout == out.read_bytes()
    db = tmp_path / "t.raydb"
    rc, err = run_tool("builddb", out, "-o", db, "-q")
    assert rc == 0, err
    h = slf.read_raydb_header(db)
    assert (h.minor, h.tally_count, h.tally_offset) == (1, 2, 512)
    from slfformats.raydb import map_tallies
    assert [tuple(t) for t in map_tallies(db, h).tolist()] == TALLIES
    # Without tallies the writer's bytes are the committed 1.0 file's.
    slf.write_samples(out, f.width, f.height, f.light, f.records, tallies=[])
    assert out.read_bytes() == bytes(tiny_bytes(data))


def tally_cases(t):
    at = HEADER_SIZE + 3 * RECORD_SIZE  # the count; tally k at at + 8 + 20 k
    yield "flag without a section", t[:at]
    yield "reserved flag", corrupt(t, 36, "<I", 3)
    yield "tally count above the pixels", corrupt(t, at, "<Q", 3)
    yield "tally count short", corrupt(t, at, "<Q", 1)
    yield "truncated tally", t[:-5]
    yield "trailing after the tallies", t + b"\0"
    yield "tally pixel outside", corrupt(t, at + 28, "<I", 2)
    yield "tallies out of order", corrupt(t, at + 28, "<I", 0)
    yield "zero rays", corrupt(corrupt(t, at + 12, "<I", 0), at + 16, "<I", 0)
    yield "visible rays above rays", corrupt(t, at + 16, "<I", 65)
    yield "nan weight", corrupt(t, at + 20, "<f", float("nan"))
    yield "weight above rays", corrupt(t, at + 20, "<f", 65.0)
    yield "visible weight above weight", corrupt(t, at + 24, "<f", 51.0)


@pytest.mark.parametrize("label", [c[0] for c in tally_cases(bytes(HEADER_SIZE + 3 * RECORD_SIZE + 48))])
def test_rejects_bad_tallies_like_the_cpp_reader(label, data, tmp_path):
    content = dict(tally_cases(tallied_bytes(data)))[label]
    path = tmp_path / "bad.slfs"
    path.write_bytes(content)
    with pytest.raises(slf.FormatError) as e:
        slf.read_samples(str(path))
    expected = cpp_error("builddb", path, "-o", tmp_path / "never.raydb", "-q")
    assert str(e.value) == expected
    # The same message through a pipe, where the reader cannot know the size.
    expect_the_same_stream_error(content)


def test_writer_refuses_bad_tallies(data, tmp_path):
    f = slf.read_samples(os.path.join(data, "tiny.slfs"))
    with pytest.raises(slf.FormatError, match="refusing to write: tally 1: pixel 0 follows the tally of pixel 1"):
        slf.write_samples(tmp_path / "bad.slfs", f.width, f.height, f.light, f.records, tallies=TALLIES[::-1])
    assert not (tmp_path / "bad.slfs").exists()
