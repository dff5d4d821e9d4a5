"""The receivers G-buffer (OpenEXR), format 1.0: formats/RECEIVERS.md.

Needs the OpenEXR bindings from PyPI (`pip install OpenEXR`, 3.2 or newer);
they are imported on first use, so the binary formats work without them.
Arrays are indexed [y, x] with y down from the top row: pixel index
y * width + x, as in the sample file.
"""

import os
from dataclasses import dataclass

import numpy as np

from ._io import AtomicOutput, display_name
from .errors import FormatError
from .light import Light

FORMAT_TAG = "receivers 1.0"
POSITION = ("P.X", "P.Y", "P.Z")
NORMAL = ("N.X", "N.Y", "N.Z")
ALBEDO = ("albedo.R", "albedo.G", "albedo.B")
FOOTPRINT = ("footprint.U", "footprint.V")
EXR_MAGIC = bytes([0x76, 0x2F, 0x31, 0x01])
MAX_IMAGE_SIDE = 65536
MAX_PIXELS = 1 << 26


def _openexr():
    try:
        import OpenEXR
    except ImportError as e:  # pragma: no cover - depends on the environment
        raise ImportError("slfformats: the receivers G-buffer needs the OpenEXR bindings "
                          "(pip install 'OpenEXR>=3.2')") from e
    return OpenEXR


@dataclass
class Receivers:
    """Per pixel: A (1 where a receiver exists), P, N (unit, facing the
    camera), albedo (H, W, 3), footprint (H, W, 2) along e1, e2; and the
    light."""

    light: Light
    A: np.ndarray
    P: np.ndarray
    N: np.ndarray
    albedo: np.ndarray
    footprint: np.ndarray

    @property
    def width(self):
        return self.A.shape[1]

    @property
    def height(self):
        return self.A.shape[0]

    @classmethod
    def empty(cls, width, height, light):
        z = lambda *c: np.zeros((height, width) + c, dtype=np.float32)  # noqa: E731
        return cls(light, z(), z(3), z(3), z(3), z(2))

    def light_depth(self):
        """d1 = (P - c).n per pixel, 0 where A = 0 (the optional channel)."""
        d = self.light.depth(self.P.astype(np.float64))
        return np.where(self.A == 1, d, 0.0).astype(np.float32)


def write_exr_channels(path, channels, attributes=None):
    """Writes float channels {name: (H, W) array} as a ZIP-compressed
    scanline EXR, atomically (temporary file, then rename)."""
    OpenEXR = _openexr()
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    header.update(attributes or {})
    data = {k: np.ascontiguousarray(v, dtype=np.float32) for k, v in channels.items()}
    if str(path) == "-":
        raise FormatError("stdout: OpenEXR needs a seekable file; give a path, not '-'")
    out = AtomicOutput(path)  # a temporary file beside path, renamed on commit
    try:
        out.stream.close()
        OpenEXR.File(header, data).write(out.temp_path)
        out.commit_written()
    except BaseException:
        out.abort()
        raise


def _light_attributes(light):
    problem = light.validate()
    if problem:
        raise FormatError("refusing to write the receivers: " + problem)
    f64 = lambda v: np.asarray(v, dtype=np.float64)  # noqa: E731  (v3d, v2d and, with one value, double)
    return {
        "slf.format": FORMAT_TAG,
        "slf.light.shape": light.shape,
        "slf.light.profile": light.profile,
        "slf.light.centre": f64(light.centre),
        "slf.light.e1": f64(light.e1),
        "slf.light.e2": f64(light.e2),
        "slf.light.n": f64(light.n),
        "slf.light.halfExtent": f64(light.half_extent),
        "slf.light.sigma": f64([light.sigma if light.profile == "gaussian" else 0.0]),
        "slf.light.radiance": f64([light.radiance]),
    }


def write_receivers(path, rc):
    """Writes the G-buffer of RECEIVERS.md, with the optional lightDepth."""
    channels = {"A": rc.A}
    for k in range(3):
        channels[POSITION[k]] = rc.P[..., k]
        channels[NORMAL[k]] = rc.N[..., k]
        channels[ALBEDO[k]] = rc.albedo[..., k]
    for k in range(2):
        channels[FOOTPRINT[k]] = rc.footprint[..., k]
    channels["lightDepth"] = rc.light_depth()
    write_exr_channels(path, channels, _light_attributes(rc.light))


def read_exr_channels(path):
    """(channels {name: (H, W) float32}, header) of any EXR, after the size
    checks of RECEIVERS.md 4 (ReadExr)."""
    name = display_name(path)
    try:
        with open(path, "rb") as f:
            magic = f.read(4)
        size = os.path.getsize(path)
    except OSError as e:
        raise FormatError(f"{name}: cannot read: {e.strerror}") from None
    if not magic:
        raise FormatError(f"{name}: empty file (expected OpenEXR)")
    if magic != EXR_MAGIC:
        raise FormatError(f"{name}: not an OpenEXR file (wrong magic number)")
    with open(path, "rb") as f:
        _precheck_header(f.read(), name)
    OpenEXR = _openexr()
    try:
        header = OpenEXR.File(path, header_only=True).header()
    except Exception as e:
        raise FormatError(f"{name}: OpenEXR error: {e}") from None
    lo, hi = header["dataWindow"]
    w, h = int(hi[0]) - int(lo[0]) + 1, int(hi[1]) - int(lo[1]) + 1
    if w < 1 or h < 1 or w > MAX_IMAGE_SIDE or h > MAX_IMAGE_SIDE or w * h > MAX_PIXELS:
        raise FormatError(f"{name}: image size {w}x{h} out of range")
    nch = len(header["channels"])
    need = w * h * nch * 4
    if nch > 256 or need > 4096 * size + (1 << 20):
        raise FormatError(f"{name}: header claims {nch} channels of {w}x{h} pixels ({need / 1e6:.0f} MB), more "
                          f"than a {size}-byte file can hold")
    for ch in header["channels"]:
        if ch.xSampling != 1 or ch.ySampling != 1:
            raise FormatError(f"{name}: channel {ch.name} is subsampled; only full-resolution channels are supported")
    try:
        f = OpenEXR.File(path, separate_channels=True)
        channels = {k: np.asarray(c.pixels, dtype=np.float32) for k, c in f.channels().items()}
    except Exception as e:
        raise FormatError(f"{name}: OpenEXR error: {e}") from None
    return channels, header


_FIXED_SIZES = {"box2i": 16, "box2f": 16, "compression": 1, "lineOrder": 1, "envmap": 1, "deepImageState": 1,
                "float": 4, "int": 4, "double": 8, "rational": 8, "timecode": 8, "v2i": 8, "v2f": 8, "v2d": 16,
                "v3i": 12, "v3f": 12, "v3d": 24, "m33f": 36, "m33d": 72, "m44f": 64, "m44d": 128, "keycode": 28,
                "chromaticities": 32, "tiledesc": 9}


def _precheck_header(data, name):
    """Walk the header the way OpenEXR reads it and refuse what would make
    it allocate more than the file holds (PreCheckHeader in
    formats/exr.cpp, with the same messages): a size field that disagrees
    with its type, a value larger than the file, a data window out of
    range, and tiled, deep or multi-part files."""
    import struct
    if len(data) < 8:
        raise FormatError(f"{name}: truncated OpenEXR header ({len(data)} bytes)")
    (version,) = struct.unpack_from("<I", data, 4)
    if version & 0x1A00:
        kind = "multi-part" if version & 0x1000 else "deep" if version & 0x800 else "tiled"
        raise FormatError(f"{name}: a {kind} OpenEXR file; only single-part scanline images are read")
    max_name = 255
    pos = 8

    def cstring(at, what, end):
        stop = data.find(b"\0", at, min(end, at + max_name + 1))
        if stop < 0:
            raise FormatError(f"{name}: offset 0x{at:x}: corrupt OpenEXR header: {what} not terminated")
        # Printable in messages: other bytes show as '?' (as in formats/exr.cpp).
        return "".join(chr(b) if 0x20 <= b < 0x7F else "?" for b in data[at:stop]), stop + 1

    while True:
        at = pos
        attr, pos = cstring(pos, "attribute name", len(data))
        if attr == "":
            return
        kind, pos = cstring(pos, "attribute type", len(data))
        if pos + 4 > len(data):
            raise FormatError(f"{name}: offset 0x{pos:x}: truncated OpenEXR header (attribute {attr})")
        (n,) = struct.unpack_from("<i", data, pos)
        pos += 4
        if n < 0 or n > len(data) - pos:
            raise FormatError(f"{name}: offset 0x{at:x}: OpenEXR header attribute {attr} ({kind}) claims {n} "
                              f"bytes, more than the {len(data) - pos} left in the file")
        end = pos + n
        fixed = _FIXED_SIZES.get(kind)
        if fixed is not None and n != fixed:
            raise FormatError(f"{name}: offset 0x{at:x}: OpenEXR header attribute {attr} has size {n}; a {kind} is "
                              f"{fixed} bytes")
        if kind == "chlist":
            while True:
                channel, pos = cstring(pos, "channel name", end)
                if channel == "":
                    break
                pos += 16
                if pos > end:
                    break
            if pos != end:
                raise FormatError(f"{name}: offset 0x{at:x}: OpenEXR channel list {attr} does not match its size {n}")
        elif kind == "preview":
            if n < 8 or struct.unpack_from("<I", data, pos)[0] * struct.unpack_from("<I", data, pos + 4)[0] * 4 != n - 8:
                raise FormatError(f"{name}: offset 0x{at:x}: OpenEXR preview image {attr} does not match its size {n}")
        elif kind == "idmanifest":
            raise FormatError(f"{name}: offset 0x{at:x}: OpenEXR attribute {attr}: type idmanifest is not supported")
        elif attr == "dataWindow" and kind == "box2i":
            x0, y0, x1, y1 = struct.unpack_from("<4i", data, pos)
            w, h = x1 - x0 + 1, y1 - y0 + 1
            if w <= 0 or h <= 0 or w > MAX_IMAGE_SIDE or h > MAX_IMAGE_SIDE or w * h > MAX_PIXELS:
                raise FormatError(f"{name}: image size {w}x{h} out of range")
        pos = end


def _get_light(header, name):
    def attr(field, kind):
        # Doubles (v3d, v2d, double) are what writers should write; 32-bit
        # float attributes are accepted too (RECEIVERS.md 3).
        v = header.get("slf.light." + field)
        is_float_array = isinstance(v, np.ndarray) and v.dtype.kind == "f"
        ok = {"string": isinstance(v, str),
              "v3d": is_float_array and v.shape == (3,),
              "v2d": is_float_array and v.shape == (2,),
              "double": isinstance(v, float) or (is_float_array and v.shape in ((1,), ()))}[kind]
        if not ok:
            alt = {"v3d": " (or v3f)", "v2d": " (or v2f)", "double": " (or float)"}.get(kind, "")
            raise FormatError(f"{name}: attribute slf.light.{field} missing or not a {kind}{alt}")
        if kind == "string":
            return v
        if kind == "double":
            return float(np.asarray(v).reshape(-1)[0])
        return tuple(float(x) for x in v)

    shape, profile = attr("shape", "string"), attr("profile", "string")
    if shape not in ("rectangle", "disc"):
        raise FormatError(f'{name}: attribute slf.light.shape = "{shape}"; expected rectangle or disc')
    if profile not in ("uniform", "gaussian"):
        raise FormatError(f'{name}: attribute slf.light.profile = "{profile}"; expected uniform or gaussian')
    light = Light(shape=shape, profile=profile, centre=attr("centre", "v3d"), e1=attr("e1", "v3d"),
                  e2=attr("e2", "v3d"), n=attr("n", "v3d"), half_extent=attr("halfExtent", "v2d"),
                  sigma=attr("sigma", "double"), radiance=attr("radiance", "double"))
    if profile == "uniform":
        light.sigma = 0.0  # ignored here (RECEIVERS.md 3)
    problem = light.validate()
    if problem:
        raise FormatError(f"{name}: slf.light attributes: {problem}")
    return light


def read_receivers(path):
    """Reads and validates a receivers G-buffer; raises FormatError with
    the messages of RECEIVERS.md 4."""
    name = display_name(path)
    channels, header = read_exr_channels(path)
    if not isinstance(header.get("slf.light.shape"), str):
        raise FormatError(f"{name}: no slf.light attributes: not a receivers G-buffer (see formats/RECEIVERS.md)")
    light = _get_light(header, name)
    tag = header.get("slf.format")
    if tag is not None and not (isinstance(tag, str) and tag.startswith("receivers 1.")):
        raise FormatError(f'{name}: slf.format = "{tag}"; this build reads receivers 1.x')
    for ch in ("A",) + POSITION + NORMAL + ALBEDO + FOOTPRINT:
        if ch not in channels:
            raise FormatError(f"{name}: missing channel {ch}")
    stack = lambda names: np.stack([channels[c] for c in names], -1)  # noqa: E731
    rc = Receivers(light, channels["A"], stack(POSITION), stack(NORMAL), stack(ALBEDO), stack(FOOTPRINT))
    _check_pixels(rc, name)
    return rc


def _check_pixels(rc, name):
    """The per-pixel rules, first failing pixel in index order first."""
    A = rc.A
    hit = A == 1
    with np.errstate(invalid="ignore"):
        length = np.sqrt(np.sum(rc.N.astype(np.float64) ** 2, -1))
        checks = [
            (~((A == 0) | hit), lambda y, x: "A = %g; must be 0 (no receiver) or 1" % A[y, x]),
            (hit & ~np.all(np.isfinite(rc.P), -1), lambda y, x: "position P is not finite"),
            (hit & ~(np.all(np.isfinite(rc.N), -1) & (np.abs(length - 1) <= 1e-3)),
             lambda y, x: "normal N is not a unit vector"),
        ]
        for k in range(2):
            f = rc.footprint[..., k]
            checks.append((hit & ~(np.isfinite(f) & (f > 0)),
                           lambda y, x, k=k, f=f: "%s = %g must be positive and finite" % (FOOTPRINT[k], f[y, x])))
        for k in range(3):
            a = rc.albedo[..., k]
            checks.append((hit & ~(np.isfinite(a) & (a >= 0)),
                           lambda y, x, k=k: "%s must be finite and >= 0" % ALBEDO[k]))
    bad = np.logical_or.reduce([b for b, _ in checks]).reshape(-1)
    if not bad.any():
        return
    i = int(np.argmax(bad))
    y, x = divmod(i, rc.width)
    for b, message in checks:
        if b[y, x]:
            raise FormatError(f"{name}: pixel ({x}, {y}): {message(y, x)}")
