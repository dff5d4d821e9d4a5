"""The light-point stratification of bin/sample (SAMPLES.md 2.5), for other
renderers that want to lay out their samples exactly as bin/sample does.

A port of sample/sequence.cpp, vectorized over numpy uint32 arrays: the
same bits for the same indices and seeds (tests/test_stratify.py checks it
against bin/sample's own files). All arithmetic is modulo 2^32, done in
uint64 and masked so numpy never warns about overflow.
"""

import math

import numpy as np

_M32 = np.uint64(0xFFFFFFFF)


def default_near_spp(spp):
    """bin/sample's default --near-spp: llround(64 spp^(3/4)), at least 64, so
    near-field pixels' error falls with --spp and stays about the filtered
    pixels'."""
    return max(64, int(math.floor(64 * math.pow(spp, 0.75) + 0.5)))


def _u64(x):
    return np.asarray(x, dtype=np.uint64) & _M32


def _mul(a, b):
    return (a * np.uint64(b)) & _M32


def reverse_bits32(x):
    x = _u64(x)
    x = ((x >> np.uint64(1)) & np.uint64(0x55555555)) | ((x & np.uint64(0x55555555)) << np.uint64(1))
    x = ((x >> np.uint64(2)) & np.uint64(0x33333333)) | ((x & np.uint64(0x33333333)) << np.uint64(2))
    x = ((x >> np.uint64(4)) & np.uint64(0x0F0F0F0F)) | ((x & np.uint64(0x0F0F0F0F)) << np.uint64(4))
    x = ((x >> np.uint64(8)) & np.uint64(0x00FF00FF)) | ((x & np.uint64(0x00FF00FF)) << np.uint64(8))
    return ((x >> np.uint64(16)) | (x << np.uint64(16))) & _M32


def hash32(x):
    """lowbias32 (Chris Wellons)."""
    x = _u64(x)
    x ^= x >> np.uint64(16)
    x = _mul(x, 0x7FEB352D)
    x ^= x >> np.uint64(15)
    x = _mul(x, 0x846CA68B)
    x ^= x >> np.uint64(16)
    return x


def _laine_karras(x, seed):
    x = _u64(x)
    seed = _u64(seed)
    x ^= _mul(x, 0x3D20ADEA)
    x = (x + seed) & _M32
    x = (x * ((seed >> np.uint64(16)) | np.uint64(1))) & _M32
    x ^= _mul(x, 0x05526C56)
    x ^= _mul(x, 0x53A22864)
    return x


def nested_uniform_scramble(x, seed):
    """Owen scramble of a 32-bit value (Burley 2020)."""
    return reverse_bits32(_laine_karras(reverse_bits32(x), seed))


def _sobol_dim1(index):
    index = _u64(index).copy()
    result = np.zeros_like(index)
    v = np.uint64(1 << 31)
    for _ in range(32):
        result ^= np.where(index & np.uint64(1), v, np.uint64(0))
        index >>= np.uint64(1)
        v ^= v >> np.uint64(1)
    return result


def sobol_point_2d(index, seed):
    """Points (u, v) in [0, 1)^2 of the shuffled, Owen-scrambled 2D Sobol
    sequence for `seed` (SobolPoint2D): float64 arrays with 24-bit values."""
    index = nested_uniform_scramble(index, seed)
    x, y = reverse_bits32(index), _sobol_dim1(index)
    s = hash32(_u64(seed) ^ np.uint64(0x9E3779B9))
    x = nested_uniform_scramble(x, hash32(s ^ np.uint64(1)))
    y = nested_uniform_scramble(y, hash32(s ^ np.uint64(2)))
    scale = 1.0 / 16777216.0
    return ((x >> np.uint64(8)).astype(np.float64) * scale + 0.5 * scale,
            (y >> np.uint64(8)).astype(np.float64) * scale + 0.5 * scale)


def _spread(x):
    v = np.asarray(x, dtype=np.uint64)
    v = (v | (v << np.uint64(16))) & np.uint64(0x0000FFFF0000FFFF)
    v = (v | (v << np.uint64(8))) & np.uint64(0x00FF00FF00FF00FF)
    v = (v | (v << np.uint64(4))) & np.uint64(0x0F0F0F0F0F0F0F0F)
    v = (v | (v << np.uint64(2))) & np.uint64(0x3333333333333333)
    v = (v | (v << np.uint64(1))) & np.uint64(0x5555555555555555)
    return v


def morton_index(x, y):
    """Morton (Z-order) index of pixels (x, y)."""
    return _spread(x) | (_spread(y) << np.uint64(1))


def sparse_share(morton, spp):
    """(first, count): a pixel's indices [first, first + count) of the
    image-wide sequence at `spp` rays per pixel, fractions allowed."""
    m = np.asarray(morton, dtype=np.float64)
    a, b = np.floor(m * spp), np.floor((m + 1) * spp)
    return a.astype(np.uint64), (b - a).astype(np.uint64)


def shared_points(width, height, spp, seed, pixels):
    """The stratified share of `pixels` (flat indices y * width + x):
    returns (pixel, u, v) arrays, each pixel's points in sequence order,
    pixels in the order given. This is what bin/sample traces first."""
    pixels = np.asarray(pixels, dtype=np.int64)
    first, count = sparse_share(morton_index(pixels % width, pixels // width), spp)
    total = int(count.sum())
    owner = np.repeat(pixels, count.astype(np.int64))
    starts = np.repeat(first, count.astype(np.int64))
    offset = np.arange(total, dtype=np.uint64) - np.repeat(np.cumsum(count) - count, count.astype(np.int64))
    u, v = sobol_point_2d((starts + offset) & _M32, seed)
    return owner, u, v


def near_field_seed(pixel, seed):
    """Seed of a near-field pixel's own sequence: Hash32(i ^ Hash32(seed + 0x51ed27))."""
    return hash32(_u64(pixel) ^ hash32((np.uint64(seed) + np.uint64(0x51ED27)) & _M32))


def monte_carlo_seed(pixel, seed):
    """Seed of a pixel's Monte Carlo sequence (sample --mc): Hash32(i ^ Hash32(seed + 0x3c6ef372))."""
    return hash32(_u64(pixel) ^ hash32((np.uint64(seed) + np.uint64(0x3C6EF372)) & _M32))
