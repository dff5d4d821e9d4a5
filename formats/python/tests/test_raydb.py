"""The ray database header: RAYDB.md's annotated dump, a database written
by bin/builddb (its record order), and header rejections with the same
message as bin/reconstruct (the C++ reader)."""

import os
import struct

import numpy as np
import pytest

from conftest import cpp_error, run_tool

import slfformats as slf
from slfformats.raydb import map_records, place_sections


def tiny(data):
    with open(os.path.join(data, "tiny.raydb"), "rb") as f:
        return f.read()


def test_reads_the_annotated_dump(data):
    h = slf.read_raydb_header(os.path.join(data, "tiny.raydb"))
    assert (h.width, h.height, h.count, h.indexed_count, h.minor) == (2, 1, 3, 2, 0)
    assert (h.d2min, h.d2max) == (1.5, 2.5)
    assert (h.records_offset, h.pixels_offset, h.own_offset, h.file_size) == (256, 384, 448, 460)
    assert h.light == slf.read_samples(os.path.join(data, "tiny.slfs")).light
    rec = map_records(os.path.join(data, "tiny.raydb"), h)
    # Samples 0 and 2 (each pixel's first), then sample 1 (own-only).
    assert list(rec["d2"]) == [-1.0, 1.5, 2.5] and list(rec["v1"]) == [0.03125, 0.1875, 0.125]


def test_records_of_a_builddb_database(tmp_path):
    rng = np.random.default_rng(1)
    light = slf.Light(shape="disc", profile="gaussian", centre=(0, 0, 3), half_extent=(0.4, 0.4), sigma=0.2)
    n = 3000
    rec = slf.empty_records(n)
    rec["pixel"] = rng.integers(0, 1000, n)
    rec["x1"], rec["x2"], rec["d1"] = rng.normal(size=n), rng.normal(size=n), 3.0
    r, phi = 0.4 * np.sqrt(rng.random(n)), rng.uniform(0, 2 * np.pi, n)
    rec["y1"], rec["y2"] = r * np.cos(phi), r * np.sin(phi)
    rec["d2"] = np.where(rng.random(n) < 0.5, -1.0, rng.uniform(1, 2, n))
    s = tmp_path / "s.slfs"
    slf.write_samples(s, 50, 20, light, rec)
    db = tmp_path / "db.raydb"
    rc, err = run_tool("builddb", s, "-o", db, "--indexed-per-pixel", 2, "-q")
    assert rc == 0, err
    h = slf.read_raydb_header(db)
    # Each pixel's first 2 rays in file order, then the others in file order.
    rank = np.zeros(n, dtype=np.int64)
    seen = {}
    for i, p in enumerate(rec["pixel"]):
        rank[i] = seen.get(p, 0)
        seen[p] = rank[i] + 1
    indexed = rank < 2
    order = np.concatenate([np.flatnonzero(indexed), np.flatnonzero(~indexed)])
    assert (h.count, h.indexed_count) == (n, int(indexed.sum()))
    assert h.file_size == os.path.getsize(db) == place_sections(n, 1000)[-1]
    occ = rec["d2"][rec["d2"] >= 0]
    assert (h.d2min, h.d2max) == (float(occ.min()), float(occ.max()))
    got = map_records(db, h)
    for field in ("y1", "y2", "d2", "d1"):
        assert np.array_equal(got[field], rec[field][order].astype(np.float32)), field
    # builddb is deterministic: the same file again.
    rc, err = run_tool("builddb", s, "-o", tmp_path / "again.raydb", "--indexed-per-pixel", 2, "-q")
    assert rc == 0, err
    assert (tmp_path / "again.raydb").read_bytes() == db.read_bytes()


def put(buf, offset, fmt, value):
    b = bytearray(buf)
    struct.pack_into(fmt, b, offset, value)
    return bytes(b)


CASES = {
    "empty": lambda t: b"",
    "sample file given": lambda t: put(t, 4, "<B", 0x53),
    "version 1": lambda t: put(t, 8, "<H", 1),
    "version 3": lambda t: put(t, 8, "<H", 3),
    "header size": lambda t: put(t, 12, "<I", 288),
    "truncated header": lambda t: t[:200],
    "image size": lambda t: put(t, 16, "<I", 0),
    "count limit": lambda t: put(t, 24, "<Q", 1 << 32),
    "record size": lambda t: put(t, 32, "<I", 28),
    "flags": lambda t: put(t, 36, "<I", 4),
    "tally flag without a section": lambda t: put(t, 36, "<I", 1),
    "light": lambda t: put(t, 120, "<d", 0.5),
    "depth bounds": lambda t: put(t, 176, "<d", 3.0),
    "indexed count": lambda t: put(t, 192, "<Q", 4),
    "records offset": lambda t: put(t, 200, "<Q", 320),
    "pixel table offset": lambda t: put(t, 208, "<Q", 392),
    "file size field": lambda t: put(t, 224, "<Q", 461),
    "huge count": lambda t: put(t, 24, "<Q", (1 << 32) - 1),
    "truncated": lambda t: t[:-1],
    "trailing": lambda t: t + b"\0" * 8,
    "padding": lambda t: put(t, 250, "<B", 7),
}


@pytest.mark.parametrize("label", list(CASES))
def test_rejects_like_the_cpp_reader(label, data, tmp_path):
    path = tmp_path / "bad.raydb"
    path.write_bytes(CASES[label](tiny(data)))
    with pytest.raises(slf.FormatError) as e:
        slf.read_raydb_header(str(path))
    expected = cpp_error("reconstruct", path, "--receivers", tmp_path / "none.exr", "-o", tmp_path / "v.exr")
    assert str(e.value) == expected


def test_a_format_1_database_is_refused_with_how_to_rebuild(data):
    path = os.path.join(data, "tiny-v1.raydb")
    with pytest.raises(slf.FormatError) as e:
        slf.read_raydb_header(path)
    assert str(e.value) == (path + ": offset 0x8: ray database format 1.0 (with the grid index that 2.0 dropped); "
                            "rebuild it with builddb from its sample file")
    assert str(e.value) == cpp_error("reconstruct", path, "--receivers", "none.exr", "-o", "v.exr")


def test_a_pipe_is_refused(tmp_path):
    with pytest.raises(slf.FormatError, match="must be a regular file"):
        slf.read_raydb_header("-")


TALLY_CASES = {
    # tallyOffset = align64(ownOffset + 4 N) = 512, the count there, tally k at 520 + 20 k
    "tally count above the pixels": lambda t: put(t, 512, "<Q", 3),
    "tally count short": lambda t: put(t, 512, "<Q", 1),
    "truncated in the count": lambda t: t[:515],
    "truncated tally": lambda t: t[:-4],
}


@pytest.mark.parametrize("label", list(TALLY_CASES) + ["tallies out of order", "tally visible rays"])
def test_rejects_bad_tallies_like_the_cpp_reader(label, data, tmp_path):
    from test_samples import tallied_bytes
    s = tmp_path / "t.slfs"
    s.write_bytes(tallied_bytes(data))
    db = tmp_path / "t.raydb"
    rc, err = run_tool("builddb", s, "-o", db, "-q")
    assert rc == 0, err
    good = db.read_bytes()
    h = slf.read_raydb_header(str(db))
    assert (h.tally_offset, h.tally_count, h.file_size) == (512, 2, 560)
    from slfformats.raydb import map_tallies
    assert len(map_tallies(str(db), h)) == 2
    path = tmp_path / "bad.raydb"
    if label in TALLY_CASES:
        path.write_bytes(TALLY_CASES[label](good))
        read = lambda: slf.read_raydb_header(str(path))
    else:
        bad = put(good, 540, "<I", 0) if label == "tallies out of order" else put(good, 528, "<I", 65)
        path.write_bytes(bad)
        read = lambda: map_tallies(str(path))
    with pytest.raises(slf.FormatError) as e:
        read()
    expected = cpp_error("reconstruct", path, "--receivers", tmp_path / "none.exr", "-o", tmp_path / "v.exr")
    assert str(e.value) == expected
