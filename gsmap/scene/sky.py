"""Sky node: an environment cube map [6,R,R,3] in world directions, looked up
per pixel by view direction with bilinear filtering (pure torch, so it works
on CPU and is differentiable); composited as C = C_G + (1 - O_G) C_sky (Eq. 4).

Faces +x, -x, +y, -y, +z, -z with the OpenGL cube-map convention: for the
major axis ma and face coordinates (sc, tc):
  +x: (-z, -y)  -x: (+z, -y)  +y: (+x, +z)  -y: (+x, -z)  +z: (+x, -y)  -z: (-x, -y)
u = (sc/|ma| + 1)/2 across columns, v = (tc/|ma| + 1)/2 down rows.
"""
from __future__ import annotations

import numba
import numpy as np
import torch


def direction_to_face_uv(d: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """d [P,3] (any length) -> face [P] int64, u [P], v [P] in [0,1]."""
    x, y, z = d[:, 0], d[:, 1], d[:, 2]
    ax, ay, az = x.abs(), y.abs(), z.abs()
    face = torch.where((ax >= ay) & (ax >= az), torch.where(x >= 0, 0, 1),
                       torch.where(ay >= az, torch.where(y >= 0, 2, 3), torch.where(z >= 0, 4, 5)))
    sc = torch.stack([-z, z, x, x, x, -x], 1).gather(1, face[:, None])[:, 0]
    tc = torch.stack([-y, -y, z, -z, -y, -y], 1).gather(1, face[:, None])[:, 0]
    ma = torch.stack([ax, ax, ay, ay, az, az], 1).gather(1, face[:, None])[:, 0].clamp_min(1e-12)
    return face, (sc / ma + 1) / 2, (tc / ma + 1) / 2


def sample_cubemap(cubemap: torch.Tensor, d: torch.Tensor) -> torch.Tensor:
    """cubemap [6,R,R,C], directions d [P,3] -> [P,C], bilinear within a face
    (texel centres at (i+0.5)/R; clamped at face borders). Differentiable in the
    cube map; on CPU with constant directions (every training step) it runs as one
    numba kernel each way (the torch ops cost ~30 ms per 621x188 frame)."""
    if d.requires_grad or d.device.type != "cpu" or cubemap.device.type != "cpu" or cubemap.dtype != torch.float32:
        return sample_cubemap_torch(cubemap, d)
    return _CubemapLookup.apply(cubemap, d)


@numba.njit(cache=True)
def _cubemap_taps(d, R):   # pragma: no cover - compiled
    """d [P,3] -> flat texel indices [P,4] (into [6*R*R]) and bilinear weights [P,4];
    the same face rule, orientation and clamping as `direction_to_face_uv` + `sample_cubemap_torch`."""
    P = d.shape[0]
    idx = np.empty((P, 4), np.int64)
    w = np.empty((P, 4), np.float32)
    for p in range(P):
        x, y, z = d[p, 0], d[p, 1], d[p, 2]
        ax, ay, az = abs(x), abs(y), abs(z)
        if ax >= ay and ax >= az:
            if x >= 0:
                f, sc, tc = 0, -z, -y
            else:
                f, sc, tc = 1, z, -y
            ma = ax
        elif ay >= az:
            if y >= 0:
                f, sc, tc = 2, x, z
            else:
                f, sc, tc = 3, x, -z
            ma = ay
        else:
            if z >= 0:
                f, sc, tc = 4, x, -y
            else:
                f, sc, tc = 5, -x, -y
            ma = az
        ma = max(ma, np.float32(1e-12))
        u = (sc / ma + 1) / 2
        v = (tc / ma + 1) / 2
        fx = min(max(u * R - np.float32(0.5), np.float32(0.0)), np.float32(R - 1))
        fy = min(max(v * R - np.float32(0.5), np.float32(0.0)), np.float32(R - 1))
        x0 = int(np.floor(fx))
        y0 = int(np.floor(fy))
        if R > 1:
            x0 = min(x0, R - 2)
            y0 = min(y0, R - 2)
        x1 = min(x0 + 1, R - 1)
        y1 = min(y0 + 1, R - 1)
        ax_ = fx - x0
        ay_ = fy - y0
        base = f * R * R
        idx[p, 0] = base + y0 * R + x0
        idx[p, 1] = base + y0 * R + x1
        idx[p, 2] = base + y1 * R + x0
        idx[p, 3] = base + y1 * R + x1
        w[p, 0] = (1 - ax_) * (1 - ay_)
        w[p, 1] = ax_ * (1 - ay_)
        w[p, 2] = (1 - ax_) * ay_
        w[p, 3] = ax_ * ay_
    return idx, w


@numba.njit(cache=True)
def _gather_taps(flat, idx, w):   # pragma: no cover - compiled
    P, C = idx.shape[0], flat.shape[1]
    out = np.zeros((P, C), np.float32)
    for p in range(P):
        for k in range(4):
            t = idx[p, k]
            for c in range(C):
                out[p, c] += w[p, k] * flat[t, c]
    return out


@numba.njit(cache=True)
def _scatter_taps(grad_out, idx, w, n_texels):   # pragma: no cover - compiled
    C = grad_out.shape[1]
    g = np.zeros((n_texels, C), np.float32)
    for p in range(idx.shape[0]):
        for k in range(4):
            t = idx[p, k]
            for c in range(C):
                g[t, c] += w[p, k] * grad_out[p, c]
    return g


class _CubemapLookup(torch.autograd.Function):
    @staticmethod
    def forward(ctx, cubemap: torch.Tensor, d: torch.Tensor) -> torch.Tensor:
        R = cubemap.shape[1]
        flat = cubemap.detach().reshape(6 * R * R, -1).contiguous().numpy()
        idx, w = _cubemap_taps(np.ascontiguousarray(d.detach().numpy(), dtype=np.float32), R)
        ctx.taps = (idx, w, flat.shape)
        return torch.from_numpy(_gather_taps(flat, idx, w))

    @staticmethod
    def backward(ctx, grad_out: torch.Tensor):
        idx, w, shape = ctx.taps
        g = _scatter_taps(np.ascontiguousarray(grad_out.detach().numpy(), dtype=np.float32), idx, w, shape[0])
        R = int(round((shape[0] / 6) ** 0.5))
        return torch.from_numpy(g).reshape(6, R, R, shape[1]), None


def sample_cubemap_torch(cubemap: torch.Tensor, d: torch.Tensor) -> torch.Tensor:
    """The torch formulation of `sample_cubemap` (differentiable in d too; any device)."""
    R = cubemap.shape[1]
    face, u, v = direction_to_face_uv(d)
    x = (u * R - 0.5).clamp(0, R - 1)
    y = (v * R - 0.5).clamp(0, R - 1)
    x0 = x.floor().long().clamp(max=R - 2) if R > 1 else x.floor().long()
    y0 = y.floor().long().clamp(max=R - 2) if R > 1 else y.floor().long()
    x1 = (x0 + 1).clamp(max=R - 1)
    y1 = (y0 + 1).clamp(max=R - 1)
    fx = (x - x0).unsqueeze(1)
    fy = (y - y0).unsqueeze(1)
    flat = cubemap.reshape(6 * R * R, -1)
    base = face * R * R
    g = lambda yy, xx: flat[base + yy * R + xx]  # noqa: E731
    return (g(y0, x0) * (1 - fx) * (1 - fy) + g(y0, x1) * fx * (1 - fy)
            + g(y1, x0) * (1 - fx) * fy + g(y1, x1) * fx * fy)


_RAYS: dict = {}


def camera_rays(K: torch.Tensor, width: int, height: int) -> torch.Tensor:
    """Camera-frame rays (x, y, 1) of every pixel centre [H*W,3], cached per camera."""
    key = (tuple(round(float(x), 6) for x in K.reshape(-1)[:6]), width, height)
    r = _RAYS.get(key)
    if r is None:
        if len(_RAYS) > 16:
            _RAYS.clear()
        r = _RAYS[key] = _camera_rays(K, width, height)
    return r


def pixel_directions(K: torch.Tensor, R_world_cam: torch.Tensor, width: int, height: int) -> torch.Tensor:
    """World view direction of every pixel centre -> [H*W,3] (not normalised)."""
    return camera_rays(K, width, height) @ R_world_cam.float().T


def _camera_rays(K: torch.Tensor, width: int, height: int) -> torch.Tensor:
    u = torch.arange(width, dtype=torch.float32)
    v = torch.arange(height, dtype=torch.float32)
    vv, uu = torch.meshgrid(v, u, indexing="ij")
    Kf = K.float()
    x = (uu - Kf[0, 2]) / Kf[0, 0]
    y = (vv - Kf[1, 2]) / Kf[1, 1]
    return torch.stack([x, y, torch.ones_like(x)], -1).reshape(-1, 3)


class SkyNode:
    kind = "sky"

    def __init__(self, cubemap: torch.Tensor, name: str = "sky"):
        self.name = name
        self.cubemap = cubemap.detach().float().contiguous().requires_grad_(True)

    @classmethod
    def uniform(cls, resolution: int, rgb=(0.6, 0.7, 0.85)) -> "SkyNode":
        return cls(torch.tensor(rgb, dtype=torch.float32).reshape(1, 1, 1, 3).repeat(6, resolution, resolution, 1))

    def extra_params(self) -> dict[str, torch.Tensor]:
        return {"cubemap": self.cubemap}

    def render(self, K: torch.Tensor, R_world_cam: torch.Tensor, width: int, height: int) -> torch.Tensor:
        """[H,W,3] sky colour in [0,1]."""
        d = pixel_directions(K, R_world_cam, width, height)
        return sample_cubemap(self.cubemap, d).reshape(height, width, 3).clamp(0, 1)

    def to_store(self) -> tuple[dict, dict[str, torch.Tensor]]:
        return {"resolution": int(self.cubemap.shape[1])}, {"cubemap": self.cubemap.detach().contiguous()}

    @classmethod
    def from_store(cls, name: str, meta: dict, tensors: dict[str, torch.Tensor]) -> "SkyNode":
        return cls(tensors["cubemap"], name=name)
