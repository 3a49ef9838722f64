"""Cube-map sky textures: direction <-> (face, row, col), and lat-long conversion.

`cubemap` [6,R,R,3]: faces +x,-x,+y,-y,+z,-z of the WORLD frame, each face
indexed [row, col] with the OpenGL cube-map convention:
  face  major  s (cols)   t (rows)
  +x    +x     -z         -y
  -x    -x     +z         -y
  +y    +y     +x         +z
  -y    -y     +x         -z
  +z    +z     +x         -y
  -z    -z     -x         -y
col = (s/|major| + 1)/2 * R - 0.5, row = (t/|major| + 1)/2 * R - 0.5 (texel centres).
"""
from __future__ import annotations

import numpy as np


def cube_face_coords(dirs: np.ndarray, R: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """dirs [M,3] (any length) -> face [M] int, row [M], col [M] float texel coordinates."""
    d = np.asarray(dirs, dtype=np.float64)
    x, y, z = d[:, 0], d[:, 1], d[:, 2]
    ax, ay, az = np.abs(x), np.abs(y), np.abs(z)
    face = np.where((ax >= ay) & (ax >= az), np.where(x > 0, 0, 1),
                    np.where(ay >= az, np.where(y > 0, 2, 3), np.where(z > 0, 4, 5)))
    sc = np.select([face == 0, face == 1, face == 2, face == 3, face == 4], [-z, z, x, x, x], -x)
    tc = np.select([face == 2, face == 3], [z, -z], -y)
    ma = np.select([face < 2, face < 4], [ax, ay], az)
    ma = np.maximum(ma, 1e-300)
    col = (sc / ma + 1) * 0.5 * R - 0.5
    row = (tc / ma + 1) * 0.5 * R - 0.5
    return face, row, col


def sample_cubemap(cubemap: np.ndarray, dirs: np.ndarray) -> np.ndarray:
    """Bilinear lookup (clamped at face edges) of cubemap [6,R,R,C] along dirs [M,3] -> [M,C]."""
    cm = np.asarray(cubemap)
    R = cm.shape[1]
    face, row, col = cube_face_coords(dirs, R)
    row = np.clip(row, 0, R - 1)
    col = np.clip(col, 0, R - 1)
    r0 = np.floor(row).astype(int)
    c0 = np.floor(col).astype(int)
    r1 = np.minimum(r0 + 1, R - 1)
    c1 = np.minimum(c0 + 1, R - 1)
    fr = (row - r0)[:, None]
    fc = (col - c0)[:, None]
    return ((1 - fr) * ((1 - fc) * cm[face, r0, c0] + fc * cm[face, r0, c1])
            + fr * ((1 - fc) * cm[face, r1, c0] + fc * cm[face, r1, c1]))


def latlong_directions(height: int) -> np.ndarray:
    """Unit directions [H, 2H, 3] of a lat-long map's pixel centres in OpenEXR's
    convention (also UsdLux DomeLight's, +Y up): column 0 at longitude +pi, row 0
    at latitude +pi/2; latitude 0, longitude 0 looks along +z, longitude pi/2 along +x."""
    W = 2 * height
    lon = np.pi - 2 * np.pi * (np.arange(W) + 0.5) / W
    lat = np.pi / 2 - np.pi * (np.arange(height) + 0.5) / height
    lat, lon = np.meshgrid(lat, lon, indexing="ij")
    return np.stack([np.cos(lat) * np.sin(lon), np.sin(lat), np.cos(lat) * np.cos(lon)], axis=-1)


def cubemap_to_latlong(cubemap: np.ndarray, height: int, R_world_dome: np.ndarray | None = None) -> np.ndarray:
    """cubemap [6,R,R,C] (world frame) -> lat-long image [height, 2*height, C] in the
    dome's frame; R_world_dome [3,3] rotates dome directions into the world."""
    d = latlong_directions(height).reshape(-1, 3)
    if R_world_dome is not None:
        d = d @ np.asarray(R_world_dome, dtype=np.float64).T
    return sample_cubemap(cubemap, d).reshape(height, 2 * height, -1).astype(np.float32)
