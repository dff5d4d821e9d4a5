"""The sample file (.slfs), format 1.1: formats/SAMPLES.md.

Records are a numpy structured array of dtype SAMPLE_DTYPE (28 bytes, the
on-disk layout), so a file is read and written without a Python loop; the
optional own-ray tallies (SAMPLES.md 2.6) one of TALLY_DTYPE (20 bytes).
"""

import struct
import sys
from dataclasses import dataclass

import numpy as np

from ._io import AtomicOutput, display_name, read_input, regular_file_size
from .errors import FormatError, fail_at
from .light import LIGHT_BLOCK_SIZE, Light, decode_light_block, encode_light_block

MAGIC = bytes([0x89, 0x53, 0x4C, 0x46, 0x53, 0x0D, 0x0A, 0x1A])
VERSION = (1, 1)
HEADER_SIZE = 176
RECORD_SIZE = 28
TALLY_SIZE = 20
MAX_TALLY_RAYS = 1 << 24  # rays in one tally
FLAG_TALLIES = 1  # header flags bit 0: a tally section follows the records
MAX_IMAGE_SIDE = 65536
MAX_PIXELS = 1 << 26
UNOCCLUDED = -1.0  # d2 of a ray that reached its receiver
def occluder_hit_mask(d2, d1):
    """True where d2 is a hit on an occluder: blocked before the receiver's
    depth d1 (IsOccluderHit; d2 >= d1 means the ray reached its receiver,
    SAMPLES.md section 4)."""
    d2 = np.asarray(d2, dtype=np.float32)
    d1 = np.asarray(d1, dtype=np.float32)
    return (d2 >= 0) & (d2 < d1)

SAMPLE_DTYPE = np.dtype([("pixel", "<u4"), ("x1", "<f4"), ("x2", "<f4"), ("d1", "<f4"), ("y1", "<f4"),
                         ("y2", "<f4"), ("d2", "<f4")])
assert SAMPLE_DTYPE.itemsize == RECORD_SIZE
TALLY_DTYPE = np.dtype([("pixel", "<u4"), ("rays", "<u4"), ("visible_rays", "<u4"), ("weight", "<f4"),
                        ("visible_weight", "<f4")])
assert TALLY_DTYPE.itemsize == TALLY_SIZE

_PREAMBLE = struct.Struct("<8sHHIIIQII")  # magic .. flags: 40 bytes
_FIELDS = ("x1", "x2", "d1", "y1", "y2", "d2")
_SLACK = 1 + 1e-5


@dataclass
class SampleFile:
    width: int
    height: int
    light: Light
    records: np.ndarray  # SAMPLE_DTYPE
    minor: int = 0
    tallies: np.ndarray = None  # TALLY_DTYPE, ascending pixel; empty without a tally section

    def __post_init__(self):
        if self.tallies is None:
            self.tallies = np.zeros(0, dtype=TALLY_DTYPE)


def empty_records(count):
    return np.zeros(count, dtype=SAMPLE_DTYPE)


def check_preamble(data, name, magic, what, major, header_size):
    """Checks 1-5 of SAMPLES.md 5 (shared with the ray database). Returns
    the minor version."""
    if len(data) == 0:
        raise FormatError(f"{name}: empty file (expected {what})")
    if len(data) < 8 or data[:8] != magic:
        fail_at(name, 0, "not %s (wrong magic number; expected %s)" % (what, " ".join("%02X" % b for b in magic)))
    for offset, size in ((8, 2), (10, 2), (12, 4)):
        if len(data) < offset + size:
            # "needs": the size of the field that starts at offset (ByteReader).
            fail_at(name, offset, "file ends early (needs %d more bytes, file has %d)" % (size, len(data)))
    found_major, minor, size = struct.unpack_from("<HHI", data, 8)
    if found_major != major:
        fail_at(name, 8, "format version %u.%u; this build reads %u.x" % (found_major, minor, major))
    if size != header_size:
        fail_at(name, 12, "header size %u; version %u.%u has %u" % (size, found_major, minor, header_size))
    if len(data) < header_size:
        fail_at(name, len(data), "truncated header (%d of %u bytes)" % (len(data), header_size))
    return minor


def check_image_size(name, offset, width, height):
    if width == 0 or height == 0 or width > MAX_IMAGE_SIDE or height > MAX_IMAGE_SIDE or width * height > MAX_PIXELS:
        fail_at(name, offset, "image size %ux%u out of range (1..%u per side)" % (width, height, MAX_IMAGE_SIDE))


def record_problems(records, width, height, light):
    """Index of the first record that breaks SAMPLES.md 2.3 and what is
    wrong with it (CheckSampleRecord), or None."""
    r = records
    checks = []
    checks.append((r["pixel"].astype(np.uint64) >= np.uint64(width * height),
                   lambda k: "pixel index %u outside the %ux%u image" % (r["pixel"][k], width, height)))
    finite = [np.isfinite(r[f]) for f in _FIELDS]

    def first_nonfinite(k):
        for f, ok in zip(_FIELDS, finite):
            if not ok[k]:
                return "field %s is not finite" % f
    checks.append((~np.logical_and.reduce(finite), first_nonfinite))
    checks.append((~(r["d1"] > 0), lambda k: "receiver depth d1 = %g must be > 0 (receiver behind the light)"
                   % r["d1"][k]))
    y1, y2 = r["y1"].astype(np.float64), r["y2"].astype(np.float64)
    if light.shape == "rectangle":
        inside = (np.abs(y1) <= light.half_extent[0] * _SLACK) & (np.abs(y2) <= light.half_extent[1] * _SLACK)
    else:
        inside = y1 * y1 + y2 * y2 <= light.half_extent[0] ** 2 * _SLACK * _SLACK
    checks.append((~inside, lambda k: "light point (%g, %g) lies outside the light" % (r["y1"][k], r["y2"][k])))
    d1, d2 = r["d1"], r["d2"]
    bad_d2 = (d2 != np.float32(UNOCCLUDED)) & ~((d2 >= 0) & (d2 <= d1 * np.float32(_SLACK)))
    checks.append((bad_d2, lambda k: "occluder depth d2 = %g must be -1 (unoccluded) or within [0, d1 = %g]"
                   % (r["d2"][k], r["d1"][k])))
    return _first_problem(checks)


def _first_problem(checks):
    """The first bad item, then the first rule it breaks, as the C++ reader:
    checks are (mask of bad items, message of item k) pairs."""
    with np.errstate(invalid="ignore"):
        any_bad = np.logical_or.reduce([bad for bad, _ in checks])
    if not any_bad.any():
        return None
    k = int(np.argmax(any_bad))
    for bad, message in checks:
        if bad[k]:
            return k, message(k)


def read_samples(path):
    """Reads and validates a sample file ('-' for stdin). Raises
    FormatError naming the file and offset on the first problem, in the
    order of SAMPLES.md 5."""
    name = display_name(path)
    size = regular_file_size(path)
    if size is not None:
        width, height, count, light, minor, has_tallies = _parse_header(read_input(path, HEADER_SIZE), name)
        expect = HEADER_SIZE + count * RECORD_SIZE
        if has_tallies and size < expect + 8:
            fail_at(name, 24, "record count %d needs a file of at least %d bytes (with the tally section's count), "
                    "file has %d" % (count, expect + 8, size))
        if not has_tallies and size != expect:
            fail_at(name, 24, "record count %d needs a file of %d bytes, file has %d" % (count, expect, size))
        records = np.fromfile(path, dtype=SAMPLE_DTYPE, count=count, offset=HEADER_SIZE)
        _check_records(name, records, width, height, light)
        tallies = None
        if has_tallies:
            with open(path, "rb") as f:
                f.seek(expect)
                (n,) = struct.unpack("<Q", f.read(8))
            _check_tally_count(name, expect, n, width, height)
            if size != expect + 8 + n * TALLY_SIZE:
                fail_at(name, expect, "%d records and %d tallies need a file of %d bytes, file has %d"
                        % (count, n, expect + 8 + n * TALLY_SIZE, size))
            tallies = np.fromfile(path, dtype=TALLY_DTYPE, count=n, offset=expect + 8)
            _check_tallies(name, tallies, width, height, expect)
        return SampleFile(width, height, light, records, minor, tallies)
    # A stream (stdin, a pipe): never read more than the header promises.
    stream = sys.stdin.buffer if path == "-" else open(path, "rb")
    try:
        width, height, count, light, minor, has_tallies = _parse_header(_read_exact(stream, HEADER_SIZE), name)
        want = count * RECORD_SIZE
        body = _read_exact(stream, want)
        if len(body) < want:
            fail_at(name, HEADER_SIZE + len(body), "truncated: header promises %d records, data ends inside "
                    "record %d" % (count, len(body) // RECORD_SIZE))
        records = np.frombuffer(body, dtype=SAMPLE_DTYPE, count=count).copy()
        _check_records(name, records, width, height, light)
        at = HEADER_SIZE + want
        tallies = None
        if has_tallies:
            head = _read_exact(stream, 8)
            if len(head) < 8:
                fail_at(name, at, "truncated: flags promise an own-ray tally section after the records, the file "
                        "ends before its count")
            (n,) = struct.unpack("<Q", head)
            _check_tally_count(name, at, n, width, height)
            data = _read_exact(stream, n * TALLY_SIZE)
            if len(data) < n * TALLY_SIZE:
                fail_at(name, at + 8 + len(data), "truncated: the section promises %d tallies, data ends inside "
                        "tally %d" % (n, len(data) // TALLY_SIZE))
            tallies = np.frombuffer(data, dtype=TALLY_DTYPE, count=n).copy()
            _check_tallies(name, tallies, width, height, at)
        if stream.read(1):
            fail_at(name, at + (8 + n * TALLY_SIZE if has_tallies else 0), "unexpected data after the last of %d %s"
                    % ((n, "tallies") if has_tallies else (count, "records")))
    finally:
        if stream is not sys.stdin.buffer:
            stream.close()
    return SampleFile(width, height, light, records, minor, tallies)


def _check_tally_count(name, at, n, width, height):
    # At most one tally per pixel: bounds the allocation by the image.
    if n > width * height:
        fail_at(name, at, "tally count %d exceeds the %ux%u image's pixels (one tally per pixel at most)"
                % (n, width, height))


def _check_records(name, records, width, height, light):
    problem = record_problems(records, width, height, light)
    if problem:
        k, text = problem
        fail_at(name, HEADER_SIZE + k * RECORD_SIZE, "record %d: %s" % (k, text))


def _read_exact(stream, n):
    chunks, got = [], 0
    while got < n:
        chunk = stream.read(min(n - got, 1 << 24))
        if not chunk:
            break
        chunks.append(chunk)
        got += len(chunk)
    return b"".join(chunks)


def _parse_header(head, name):
    minor = check_preamble(head, name, MAGIC, "a sample file", VERSION[0], HEADER_SIZE)
    _, _, _, _, width, height, count, record_size, flags = _PREAMBLE.unpack_from(head, 0)
    check_image_size(name, 16, width, height)
    if record_size != RECORD_SIZE:
        fail_at(name, 32, "record size %u; version 1 records are %u bytes" % (record_size, RECORD_SIZE))
    if flags & ~FLAG_TALLIES:
        fail_at(name, 36, "reserved flags 0x%x must be zero (bit 0, own-ray tallies after the records, is the only "
                "one defined)" % (flags & ~FLAG_TALLIES))
    light = decode_light_block(head, 40, name)
    if count * RECORD_SIZE > (1 << 62):
        fail_at(name, 24, "record count %d is impossibly large" % count)
    return width, height, count, light, minor, bool(flags & FLAG_TALLIES)


def tally_problems(tallies, width, height):
    """Index of the first tally that breaks SAMPLES.md 2.6 and what is wrong
    with it (CheckOwnTally), or None."""
    t = tallies
    pixel = t["pixel"].astype(np.int64)
    previous = np.concatenate(([-1], pixel[:-1]))
    rays = t["rays"].astype(np.float64)
    w, vw = t["weight"], t["visible_weight"]
    with np.errstate(invalid="ignore"):
        checks = [
            (pixel >= width * height, lambda k: "pixel index %u outside the %ux%u image" % (pixel[k], width, height)),
            (pixel <= previous, lambda k: "pixel %u follows the tally of pixel %d (tallies go in ascending pixel "
             "order, one per pixel)" % (pixel[k], previous[k])),
            (t["rays"] == 0, lambda k: "a tally of 0 rays"),
            (t["rays"] > MAX_TALLY_RAYS, lambda k: "a tally of %u rays; at most %u" % (t["rays"][k], MAX_TALLY_RAYS)),
            (t["visible_rays"] > t["rays"], lambda k: "%u visible rays of %u" % (t["visible_rays"][k], t["rays"][k])),
            (~(np.isfinite(w) & (w >= 0) & (w.astype(np.float64) <= rays * _SLACK)),
             lambda k: "weight %g must be within [0, rays = %u]" % (w[k], t["rays"][k])),
            (~(np.isfinite(vw) & (vw >= 0) & (vw <= w)),
             lambda k: "visible weight %g must be within [0, weight = %g]" % (vw[k], w[k])),
        ]
    return _first_problem(checks) if len(t) else None


def _check_tallies(name, tallies, width, height, section):
    problem = tally_problems(tallies, width, height)
    if problem:
        k, text = problem
        fail_at(name, section + 8 + k * TALLY_SIZE, "tally %d: %s" % (k, text))


def encode_header(width, height, count, light, flags=0):
    # Without tallies the file is byte for byte a 1.0 file.
    minor = VERSION[1] if flags & FLAG_TALLIES else 0
    head = _PREAMBLE.pack(MAGIC, VERSION[0], minor, HEADER_SIZE, width, height, count, RECORD_SIZE, flags)
    head += encode_light_block(light)
    assert len(head) == HEADER_SIZE and LIGHT_BLOCK_SIZE == 136
    return head


def write_samples(path, width, height, light, records, check=True, tallies=None):
    """Writes a sample file atomically ('-' for stdout): the file appears at
    its path only when complete. Refuses an invalid light, an image size out
    of range and, with check=True (the default), any record or tally that a
    reader would reject. `records` is anything numpy turns into SAMPLE_DTYPE
    (a structured array, or a list of 7-tuples); `tallies`, optional, into
    TALLY_DTYPE (5-tuples pixel, rays, visible rays, weight, visible
    weight; SAMPLES.md 2.6)."""
    tallies = np.ascontiguousarray(np.asarray([] if tallies is None else tallies, dtype=TALLY_DTYPE).reshape(-1))
    name = display_name(path)
    records = np.asarray(records, dtype=SAMPLE_DTYPE) if not (
        isinstance(records, np.ndarray) and records.dtype == SAMPLE_DTYPE) else records
    records = np.ascontiguousarray(records.reshape(-1))
    problem = light.validate()
    if problem:
        raise FormatError(f"{name}: refusing to write: {problem}")
    if width <= 0 or height <= 0 or width > MAX_IMAGE_SIDE or height > MAX_IMAGE_SIDE or width * height > MAX_PIXELS:
        raise FormatError(f"{name}: refusing to write: image size {width}x{height} out of range")
    if check:
        bad = record_problems(records, width, height, light)
        if bad:
            raise FormatError(f"{name}: refusing to write: record {bad[0]}: {bad[1]}")
        bad = tally_problems(tallies, width, height)
        if bad:
            raise FormatError(f"{name}: refusing to write: tally {bad[0]}: {bad[1]}")
    with AtomicOutput(path) as out:
        out.write(encode_header(width, height, len(records), light, FLAG_TALLIES if len(tallies) else 0))
        out.write(records.astype(SAMPLE_DTYPE, copy=False).tobytes())
        if len(tallies):
            out.write(struct.pack("<Q", len(tallies)))
            out.write(tallies.tobytes())
