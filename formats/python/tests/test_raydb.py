"""The ray database header: RAYDB.md's annotated dump, a header written by
bin/builddb with chosen options, and header rejections with the same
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
    assert (h.width, h.height, h.count, h.indexed_count) == (2, 1, 3, 3)
    assert (h.d2min, h.d2max, h.grid, h.light_cells) == (1.5, 2.5, (2, 1), (1, 1))
    assert h.v1_bounds == (0.031249812498999999, 0.187500187501)
    assert (h.cells_offset, h.records_offset, h.pixels_offset, h.own_offset, h.file_size) == (320, 384, 512, 576, 588)
    assert h.light == slf.read_samples(os.path.join(data, "tiny.slfs")).light
    rec = map_records(os.path.join(data, "tiny.raydb"), h)
    assert list(rec["d2"]) == [-1.0, 2.5, 1.5] and list(rec["v1"]) == [0.03125, 0.125, 0.1875]


def test_header_of_a_builddb_database(tmp_path):
    rng = np.random.default_rng(1)
    light = slf.Light(shape="disc", profile="gaussian", centre=(0, 0, 3), half_extent=(0.4, 0.4), sigma=0.2)
    n = 3000
    rec = slf.empty_records(n)
    rec["pixel"] = np.arange(n) % 1000
    rec["x1"], rec["x2"], rec["d1"] = rng.normal(size=n), rng.normal(size=n), 3.0
    r, phi = 0.4 * np.sqrt(rng.random(n)), rng.uniform(0, 2 * np.pi, n)
    rec["y1"], rec["y2"] = r * np.cos(phi), r * np.sin(phi)
    rec["d2"] = np.where(rng.random(n) < 0.5, -1.0, rng.uniform(1, 2, n))
    s = tmp_path / "s.slfs"
    slf.write_samples(s, 50, 20, light, rec)
    db = tmp_path / "db.raydb"
    rc, err = run_tool("builddb", s, "-o", db, "--grid", "7x5", "--light-cells", "3x2", "-q")
    assert rc == 0, err
    h = slf.read_raydb_header(db)
    assert (h.grid, h.light_cells, h.count, h.indexed_count) == ((7, 5), (3, 2), n, n)
    assert h.file_size == os.path.getsize(db) == place_sections(7 * 5 * 3 * 2, n, 1000)[-1]
    occ = rec["d2"][rec["d2"] >= 0]
    assert (h.d2min, h.d2max) == (float(occ.min()), float(occ.max()))
    got = map_records(db, h)
    assert sorted(got["d2"].tolist()) == sorted(rec["d2"].tolist())


def put(buf, offset, fmt, value):
    b = bytearray(buf)
    struct.pack_into(fmt, b, offset, value)
    return bytes(b)


CASES = {
    "empty": lambda t: b"",
    "sample file given": lambda t: put(t, 4, "<B", 0x53),
    "version 3": lambda t: put(t, 8, "<H", 3),
    "header size": lambda t: put(t, 12, "<I", 176),
    "truncated header": lambda t: t[:200],
    "image size": lambda t: put(t, 16, "<I", 0),
    "count limit": lambda t: put(t, 24, "<Q", 1 << 32),
    "record size": lambda t: put(t, 32, "<I", 28),
    "flags": lambda t: put(t, 36, "<I", 1),
    "light": lambda t: put(t, 120, "<d", 0.5),
    "depth bounds": lambda t: put(t, 176, "<d", 3.0),
    "grid size": lambda t: put(t, 192, "<I", 0),
    "light cells": lambda t: put(t, 200, "<I", 65),
    "too many cells": lambda t: put(put(t, 192, "<I", 16384), 196, "<I", 16384),
    "grid bounds": lambda t: put(t, 216, "<d", 0.0),
    "offset": lambda t: put(t, 248, "<Q", 392),
    "indexed count": lambda t: put(t, 280, "<Q", 4),
    "truncated": lambda t: t[:-1],
    "trailing": lambda t: t + b"\0" * 8,
}


@pytest.mark.parametrize("label", list(CASES))
def test_rejects_like_the_cpp_reader(label, data, tmp_path):
    path = tmp_path / "bad.raydb"
    path.write_bytes(CASES[label](tiny(data)))
    with pytest.raises(slf.FormatError) as e:
        slf.read_raydb_header(str(path))
    expected = cpp_error("reconstruct", path, "--receivers", tmp_path / "none.exr", "-o", tmp_path / "v.exr")
    assert str(e.value) == expected


def test_a_pipe_is_refused(tmp_path):
    with pytest.raises(slf.FormatError, match="must be a regular file"):
        slf.read_raydb_header("-")
