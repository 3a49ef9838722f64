"""Hash-based value noise (no tables, so no period), vectorised over hit points.

Every function is a pure function of its coordinates and an integer seed, so a
texture built from it is a solid texture: the same surface point has the same
colour in every view.
"""
from __future__ import annotations

import numpy as np

_M1, _M2, _M3 = np.int32(0x27D4EB2D), np.int32(0x165667B1), np.int32(0x5BD1E995)


def _mix(h: np.ndarray) -> np.ndarray:
    """Avalanche an int32 hash (xor-shift-multiply) -> float32 in [0, 1)."""
    with np.errstate(over="ignore"):
        h = h ^ (h >> 15)
        h *= _M3
        h ^= h >> 13
        h *= _M1
        h ^= h >> 16
    return (h & 0xFFFFFF).astype(np.float32) * np.float32(1.0 / 16777216.0)


def _seed_term(seed: int) -> np.int32:
    return np.int32(seed * 0x3C6EF372 & 0x7FFFFFFF)


def _hash(ix: np.ndarray, iy: np.ndarray, iz: np.ndarray | None, seed: int) -> np.ndarray:
    """int32 lattice coordinates -> float32 in [0, 1) (wrapping int32 arithmetic)."""
    with np.errstate(over="ignore"):
        h = ix * _M1 + iy * _M2 + _seed_term(seed)
        if iz is not None:
            h = h + iz * np.int32(0x2F0F1F3)
    return _mix(h)


def _fade(t: np.ndarray) -> np.ndarray:
    return t * t * (3.0 - 2.0 * t)


def noise2(x: np.ndarray, y: np.ndarray, seed: int) -> np.ndarray:
    """2D value noise in [0,1], smooth, unit lattice. x, y: float arrays [N]."""
    fx, fy = np.floor(x), np.floor(y)
    with np.errstate(over="ignore"):
        hx = fx.astype(np.int32) * _M1
        hy = fy.astype(np.int32) * _M2 + _seed_term(seed)
        h00 = hx + hy
        a = _mix(h00)
        b = _mix(h00 + _M1)
        c = _mix(h00 + _M2)
        d = _mix(h00 + (_M1 + _M2))
    tx, ty = _fade((x - fx).astype(np.float32)), _fade((y - fy).astype(np.float32))
    ab = a + (b - a) * tx
    cd = c + (d - c) * tx
    return ab + (cd - ab) * ty


def noise3(x: np.ndarray, y: np.ndarray, z: np.ndarray, seed: int) -> np.ndarray:
    """3D value noise in [0,1], smooth, unit lattice."""
    fx, fy, fz = np.floor(x), np.floor(y), np.floor(z)
    ix, iy, iz = fx.astype(np.int32), fy.astype(np.int32), fz.astype(np.int32)
    tx = _fade((x - fx).astype(np.float32))
    ty = _fade((y - fy).astype(np.float32))
    tz = _fade((z - fz).astype(np.float32))
    out = None
    for dz in (0, 1):
        a = _hash(ix, iy, iz + dz, seed)
        b = _hash(ix + 1, iy, iz + dz, seed)
        c = _hash(ix, iy + 1, iz + dz, seed)
        d = _hash(ix + 1, iy + 1, iz + dz, seed)
        ab = a + (b - a) * tx
        cd = c + (d - c) * tx
        layer = ab + (cd - ab) * ty
        out = layer if out is None else out + (layer - out) * tz
    return out


def cell_hash2(ix: np.ndarray, iy: np.ndarray, seed: int) -> np.ndarray:
    """A random value in [0,1) per integer cell (bricks, tiles, windows)."""
    return _hash(ix.astype(np.int32), iy.astype(np.int32), None, seed)


# Octaves are rotated and shifted against each other so their lattices never
# align (no visible grid, no repetition).
_ROT = [(np.cos(a), np.sin(a)) for a in np.deg2rad([0.0, 37.0, 71.0, 113.0, 151.0, 199.0, 241.0])]


def fbm2(x: np.ndarray, y: np.ndarray, seed: int, octaves: int = 4, freq: float = 1.0,
         lacunarity: float = 2.07, gain: float = 0.5) -> np.ndarray:
    """Fractal sum of 2D value noise, normalised to [0,1]."""
    total = np.zeros(np.shape(x), np.float32)
    amp, norm, f = 1.0, 0.0, freq
    for o in range(octaves):
        c, s = _ROT[o % len(_ROT)]
        u = (x * c - y * s) * f + 17.3 * o
        v = (x * s + y * c) * f - 5.1 * o
        total += np.float32(amp) * noise2(u, v, seed + 101 * o)
        norm += amp
        amp *= gain
        f *= lacunarity
    return total / np.float32(norm)


def fbm3(x: np.ndarray, y: np.ndarray, z: np.ndarray, seed: int, octaves: int = 3, freq: float = 1.0,
         lacunarity: float = 2.11, gain: float = 0.5) -> np.ndarray:
    """Fractal sum of 3D value noise, normalised to [0,1]."""
    total = np.zeros(np.shape(x), np.float32)
    amp, norm, f = 1.0, 0.0, freq
    for o in range(octaves):
        c, s = _ROT[o % len(_ROT)]
        u = (x * c - y * s) * f + 17.3 * o
        v = (x * s + y * c) * f - 5.1 * o
        total += np.float32(amp) * noise3(u, v, z * f + 3.7 * o, seed + 101 * o)
        norm += amp
        amp *= gain
        f *= lacunarity
    return total / np.float32(norm)
