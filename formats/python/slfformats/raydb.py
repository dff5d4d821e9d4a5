"""The ray database (.raydb) header, format 2.1: formats/RAYDB.md 2, 3.

Reads and validates the 232-byte header, the section layout it implies and
the padding after it (RayDatabase::Parse, up to the tables), and maps the
records as a numpy array when asked. The tables and the records are not
validated here: bin/reconstruct does.
"""

import math
import struct
from dataclasses import dataclass

import numpy as np

from ._io import display_name, read_input, regular_file_size
from .errors import FormatError, fail_at
from .light import Light, decode_light_block
from .samples import check_image_size, check_preamble, tally_problems

MAGIC = bytes([0x89, 0x53, 0x4C, 0x46, 0x44, 0x0D, 0x0A, 0x1A])
VERSION = (2, 1)
FLAG_TALLIES = 1  # header flags bit 0: an own-ray tally section follows the own index
TALLY_SIZE = 20
HEADER_SIZE = 232
RECORD_SIZE = 24

RAY_DTYPE = np.dtype([("v1", "<f4"), ("v2", "<f4"), ("y1", "<f4"), ("y2", "<f4"), ("d2", "<f4"), ("d1", "<f4")])
assert RAY_DTYPE.itemsize == RECORD_SIZE


def align64(x):
    return (x + 63) & ~63


@dataclass
class RayDbHeader:
    width: int
    height: int
    count: int
    light: Light
    d2min: float
    d2max: float
    indexed_count: int
    records_offset: int
    pixels_offset: int
    own_offset: int
    file_size: int
    minor: int = 0
    tally_offset: int = -1  # the tally section (its u64 count first); -1: none
    tally_count: int = 0

    @property
    def has_occluder(self):
        return not (self.d2min == -1 and self.d2max == -1)


def place_sections(records, pixels):
    """Offsets of the sections and the file size, from the counts alone
    (RAYDB.md 3)."""
    r = align64(HEADER_SIZE)
    p = align64(r + RECORD_SIZE * records)
    o = align64(p + 8 * (pixels + 1))
    return r, p, o, o + 4 * records


def read_raydb_header(path):
    """Reads and validates a ray database's header; raises FormatError
    naming the file and offset, with the C++ reader's messages."""
    name = display_name(path)
    size = regular_file_size(path)
    if size is None:
        raise FormatError(f"{name}: a ray database must be a regular file (it is mapped into memory)")
    records_offset = align64(HEADER_SIZE)
    head = read_input(path, records_offset)
    if len(head) >= 12 and head[:8] == MAGIC:
        major, minor = struct.unpack_from("<HH", head, 8)
        if major == 1:
            fail_at(name, 8, "ray database format %u.%u (with the grid index that 2.0 dropped); rebuild it with "
                    "builddb from its sample file" % (major, minor))
    minor = check_preamble(head, name, MAGIC, "a ray database", VERSION[0], HEADER_SIZE)
    width, height, count, record_size, flags = struct.unpack_from("<IIQII", head, 16)
    check_image_size(name, 16, width, height)
    if count >= 1 << 32:
        fail_at(name, 24, "sample count %d exceeds the format limit 2^32 - 1" % count)
    if record_size != RECORD_SIZE:
        fail_at(name, 32, "record size %u; version 2 records are %u bytes" % (record_size, RECORD_SIZE))
    if flags & ~FLAG_TALLIES:
        fail_at(name, 36, "reserved flags 0x%x must be zero (bit 0, own-ray tallies after the own index, is the only "
                "one defined)" % (flags & ~FLAG_TALLIES))
    light = decode_light_block(head, 40, name)
    d2min, d2max = struct.unpack_from("<dd", head, 176)
    no_occluder = d2min == -1 and d2max == -1
    if not no_occluder and not (math.isfinite(d2min) and math.isfinite(d2max) and 0 <= d2min <= d2max):
        fail_at(name, 176, "depth bounds [%g, %g] invalid (need 0 <= d2min <= d2max, or both -1)" % (d2min, d2max))
    (indexed,) = struct.unpack_from("<Q", head, 192)
    if indexed > count:
        fail_at(name, 192, "indexed count %d exceeds the sample count %d" % (indexed, count))
    expect = place_sections(count, width * height)
    tally_offset, tally_count = -1, 0
    if flags & FLAG_TALLIES:
        # The count is the tally section's first field (RAYDB.md 3).
        tally_offset = align64(expect[-1])
        if size < tally_offset + 8:
            fail_at(name, min(size, tally_offset), "file is %d bytes; flags promise an own-ray tally section at 0x%x "
                    "(truncated)" % (size, tally_offset))
        with open(path, "rb") as f:
            f.seek(tally_offset)
            (tally_count,) = struct.unpack("<Q", f.read(8))
        if tally_count > width * height:
            fail_at(name, tally_offset, "tally count %d exceeds the %ux%u image's pixels (one tally per pixel at "
                    "most)" % (tally_count, width, height))
        expect = expect[:-1] + (tally_offset + 8 + TALLY_SIZE * tally_count,)
    if expect[-1] >= 1 << 62:
        fail_at(name, 24, "header counts describe an impossibly large file")
    stored = struct.unpack_from("<4Q", head, 200)
    what = ("records offset", "pixel table offset", "own-index offset", "file size")
    for i in range(4):
        if stored[i] != expect[i]:
            fail_at(name, 200 + 8 * i, "%s %d, but the counts give %d" % (what[i], stored[i], expect[i]))
    if size != expect[-1]:
        fail_at(name, min(size, expect[-1]), "file is %d bytes; header counts (%d samples) need %d%s"
                % (size, count, expect[-1], " (truncated)" if size < expect[-1] else ""))
    for i in range(HEADER_SIZE, records_offset):
        if head[i] != 0:
            fail_at(name, i, "padding before the records must be zero (found 0x%02x)" % head[i])
    return RayDbHeader(width, height, count, light, d2min, d2max, indexed, *expect, minor, tally_offset, tally_count)


TALLY_DTYPE = np.dtype([("pixel", "<u4"), ("rays", "<u4"), ("visible_rays", "<u4"), ("weight", "<f4"),
                        ("visible_weight", "<f4")])


def map_tallies(path, header=None):
    """The database's own-ray tallies (RAYDB.md 3, SAMPLES.md 2.6) as a
    read-only numpy memmap, after validating the header and the tallies
    (check 17b's rules, with the C++ reader's message); empty without."""
    header = header or read_raydb_header(path)
    if header.tally_count == 0:
        return np.zeros(0, dtype=TALLY_DTYPE)
    tallies = np.memmap(path, dtype=TALLY_DTYPE, mode="r", offset=header.tally_offset + 8, shape=(header.tally_count,))
    problem = tally_problems(tallies, header.width, header.height)
    if problem:
        k, text = problem
        fail_at(display_name(path), header.tally_offset + 8 + TALLY_SIZE * k, "tally %d: %s" % (k, text))
    return tallies


def map_records(path, header=None):
    """The database's records as a read-only numpy memmap of RAY_DTYPE
    (RAYDB.md 4), after validating the header."""
    header = header or read_raydb_header(path)
    if header.count == 0:
        return np.zeros(0, dtype=RAY_DTYPE)
    return np.memmap(path, dtype=RAY_DTYPE, mode="r", offset=header.records_offset, shape=(header.count,))
