"""Procedural, band-limited texture primitives (vectorised numpy, float32).

Every texture is a deterministic function of (integer seed, surface coordinates in
metres), so a surface looks the same from every frame and two surfaces with the
same seed look the same wherever they are. Detail finer than the pixel footprint
``f`` (metres per output pixel on the surface) is faded out to its mean instead
of aliasing: noise octaves with a wavelength under ~2 footprints are dropped and
stripes/grids are box-filtered analytically (:func:`pulse`).
"""
from __future__ import annotations

import numpy as np

F32 = np.float32
_M1, _M2, _M3 = np.uint32(0x8DA6B343), np.uint32(0xD8163841), np.uint32(0xCB1AB31F)
_MIX1, _MIX2 = np.uint32(0x85EBCA6B), np.uint32(0xC2B2AE35)


def _seed_u32(seed) -> np.uint32 | np.ndarray:
    if np.isscalar(seed):
        return np.uint32((int(seed) * 0x9E3779B1 + 0x7F4A7C15) & 0xFFFFFFFF)
    return (np.asarray(seed).astype(np.int64) * 0x9E3779B1 + 0x7F4A7C15).astype(np.uint32)


def _mix(h: np.ndarray) -> np.ndarray:
    h = h ^ (h >> np.uint32(16))
    h = h * _MIX1
    h = h ^ (h >> np.uint32(13))
    h = h * _MIX2
    return h ^ (h >> np.uint32(16))


def hash2(ix: np.ndarray, iy: np.ndarray, seed) -> np.ndarray:
    """Uniform [0, 1) float32 per integer lattice point (ix, iy) and seed."""
    h = ix.astype(np.int64).astype(np.uint32) * _M1 ^ iy.astype(np.int64).astype(np.uint32) * _M2
    h = _mix(h ^ _seed_u32(seed))
    return (h >> np.uint32(8)).astype(F32) * F32(1.0 / 16777216.0)


def hash3(ix, iy, iz, seed) -> np.ndarray:
    h = (ix.astype(np.int64).astype(np.uint32) * _M1 ^ iy.astype(np.int64).astype(np.uint32) * _M2
         ^ iz.astype(np.int64).astype(np.uint32) * _M3)
    h = _mix(h ^ _seed_u32(seed))
    return (h >> np.uint32(8)).astype(F32) * F32(1.0 / 16777216.0)


def _smooth(t):
    return t * t * (F32(3.0) - F32(2.0) * t)


def value_noise2(x: np.ndarray, y: np.ndarray, seed) -> np.ndarray:
    """Smooth value noise on a unit lattice, values in [0, 1], mean 0.5."""
    xf, yf = np.floor(x), np.floor(y)
    sx, sy = _smooth((x - xf).astype(F32)), _smooth((y - yf).astype(F32))
    ix, iy = xf.astype(np.int64), yf.astype(np.int64)
    a = hash2(ix, iy, seed)
    b = hash2(ix + 1, iy, seed)
    c = hash2(ix, iy + 1, seed)
    d = hash2(ix + 1, iy + 1, seed)
    ab = a + (b - a) * sx
    cd = c + (d - c) * sx
    return ab + (cd - ab) * sy


def value_noise3(x, y, z, seed) -> np.ndarray:
    xf, yf, zf = np.floor(x), np.floor(y), np.floor(z)
    sx, sy, sz = (_smooth((v - vf).astype(F32)) for v, vf in ((x, xf), (y, yf), (z, zf)))
    ix, iy, iz = xf.astype(np.int64), yf.astype(np.int64), zf.astype(np.int64)
    out = None
    for dz, wz in ((0, F32(1) - sz), (1, sz)):
        c00 = hash3(ix, iy, iz + dz, seed)
        c10 = hash3(ix + 1, iy, iz + dz, seed)
        c01 = hash3(ix, iy + 1, iz + dz, seed)
        c11 = hash3(ix + 1, iy + 1, iz + dz, seed)
        a = c00 + (c10 - c00) * sx
        b = c01 + (c11 - c01) * sx
        layer = (a + (b - a) * sy) * wz
        out = layer if out is None else out + layer
    return out


def band_weight(wavelength: float, footprint: np.ndarray) -> np.ndarray:
    """1 where a wavelength spans >= 2 output pixels, 0 where it spans <= 1 (linear between)."""
    return np.clip(F32(wavelength) / footprint - F32(1.0), F32(0.0), F32(1.0))


def fbm2(x, y, seed, footprint, wavelengths, amplitudes) -> np.ndarray:
    """Zero-mean sum of value-noise octaves, each faded out below the pixel footprint."""
    out = np.zeros(np.shape(x), F32)
    for k, (lam, amp) in enumerate(zip(wavelengths, amplitudes)):
        w = band_weight(lam, footprint)
        if not np.any(w > 0):
            continue
        inv = 1.0 / lam
        n = value_noise2(x * inv + 17.31 * k, y * inv - 9.73 * k, (seed * 31 + k) & 0x7FFFFFFF)
        out += F32(amp) * w * (n - F32(0.5))
    return out


def fbm3(x, y, z, seed, footprint, wavelengths, amplitudes) -> np.ndarray:
    out = np.zeros(np.shape(x), F32)
    for k, (lam, amp) in enumerate(zip(wavelengths, amplitudes)):
        w = band_weight(lam, footprint)
        if not np.any(w > 0):
            continue
        inv = 1.0 / lam
        n = value_noise3(x * inv + 5.1 * k, y * inv - 3.7 * k, z * inv + 1.3 * k,
                         (seed * 37 + k) & 0x7FFFFFFF)
        out += F32(amp) * w * (n - F32(0.5))
    return out


def _pulse_integral(x, period, a, b):
    q = np.floor(x / period)
    r = x - q * period
    return q * (b - a) + np.clip(r - a, 0.0, b - a)


def pulse(x, period, a, b, footprint) -> np.ndarray:
    """Box-filtered periodic indicator of ``a <= x mod period < b`` (filter width = footprint).

    ``period`` may be ``np.inf`` for a single interval [a, b).
    """
    f = np.maximum(footprint, F32(1e-4))
    if np.isscalar(period) and not np.isfinite(period):
        lo = np.clip(x - f / 2, a, b)
        hi = np.clip(x + f / 2, a, b)
        return ((hi - lo) / f).astype(F32)
    hi = _pulse_integral(x + f / 2, period, a, b)
    lo = _pulse_integral(x - f / 2, period, a, b)
    return ((hi - lo) / f).astype(F32)


def step(x, edge, footprint) -> np.ndarray:
    """Box-filtered ``x >= edge``."""
    f = np.maximum(footprint, F32(1e-4))
    return np.clip((x - edge) / f + F32(0.5), F32(0.0), F32(1.0)).astype(F32)


def cell_hash(u, v, period_u, period_v, seed, offset_u=0.0, offset_v=0.0) -> np.ndarray:
    """Uniform [0,1) per grid cell of size (period_u, period_v)."""
    return hash2(np.floor((u - offset_u) / period_u), np.floor((v - offset_v) / period_v), seed)
