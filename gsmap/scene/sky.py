"""Sky node: an environment cube map [6,R,R,3] in world directions, looked up
per pixel by view direction with bilinear filtering (pure torch, so it works
on CPU and is differentiable); composited as C = C_G + (1 - O_G) C_sky (Eq. 4).

Faces +x, -x, +y, -y, +z, -z with the OpenGL cube-map convention: for the
major axis ma and face coordinates (sc, tc):
  +x: (-z, -y)  -x: (+z, -y)  +y: (+x, +z)  -y: (+x, -z)  +z: (+x, -y)  -z: (-x, -y)
u = (sc/|ma| + 1)/2 across columns, v = (tc/|ma| + 1)/2 down rows.
"""
from __future__ import annotations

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
    (texel centres at (i+0.5)/R; clamped at face borders)."""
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
