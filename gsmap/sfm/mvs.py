"""Dense points from plane-sweep stereo between neighbouring frames with known poses.

A LiDAR-free build has only the sparse triangulated points (a few thousand on a
synthetic town: SIFT finds little on flat renders) and the road-plane prior; the
facades, parked cars and kerbs in between must then be found by the photometric
loss alone, which leaves floaters that show in held-out views.  This module gives
those surfaces measured depth, as COLMAP's dense stereo would, without a GPU:

1. per reference frame, the two nearest frames (centres 0.3-8 m apart, optical axes
   within 25 deg) are warped onto fronto-parallel planes at `n_depths` inverse depths
   (homography K (R + t n^T / d) K^-1) and compared with zero-mean NCC over a
   `window` x `window` box; the depth of the best mean NCC is refined to sub-plane
   precision by a parabola;
2. a pixel is kept when its best NCC is high, its patch has texture, the best depth
   is not at either end of the sweep and no other depth scores nearly as well
   (`min_margin`, unique match);
3. a kept depth must agree (`max_rel_diff`) with the depth map of a neighbour it
   projects into (two-view geometric consistency), then the points are sampled on a
   pixel grid and voxel-downsampled.

Sky pixels, the dynamic instances' boxes and the frames' dynamic masks are left out.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from gsmap.geometry import invert_T


@dataclass(frozen=True)
class DenseStereoConfig:
    max_width: int = 640            # images are downscaled to at most this width
    n_depths: int = 192             # planes, uniform in inverse depth (96: 1.5 % median error, 192: 1.0 %)
    min_depth_m: float = 1.5
    max_depth_m: float = 80.0
    window: int = 7                 # NCC box (pixels at the working scale)
    min_ncc: float = 0.75           # mean NCC over the neighbours at the best depth
    min_margin: float = 0.03        # best NCC minus the best NCC two or more planes away
    min_std: float = 0.02           # grey-level std of the reference patch (0..1 images)
    max_rel_diff: float = 0.01      # depth agreement with a neighbour's depth map
    stride: int = 2                 # keep every stride-th pixel of each frame
    voxel_m: float = 0.1
    max_points: int = 60_000
    neighbours: int = 2
    seed: int = 0


def _gray(img: np.ndarray, scale: float) -> np.ndarray:
    g = img.astype(np.float32)
    if g.max() > 1.5:
        g = g / 255.0
    if g.ndim == 3:
        g = g @ np.array([0.299, 0.587, 0.114], np.float32)
    if scale != 1.0:
        g = cv2.resize(g, (int(round(g.shape[1] * scale)), int(round(g.shape[0] * scale))),
                       interpolation=cv2.INTER_AREA)
    return np.ascontiguousarray(g, np.float32)


def pick_neighbours(T_world_cams: list[np.ndarray], i: int, k: int, min_dist: float = 0.3, max_dist: float = 8.0,
                    max_angle_deg: float = 25.0) -> list[int]:
    """Up to k frames whose centres lie min_dist..max_dist from frame i's and whose
    optical axes are within max_angle_deg of its, nearest first."""
    ci, zi = T_world_cams[i][:3, 3], T_world_cams[i][:3, 2]
    cand = []
    for j, T in enumerate(T_world_cams):
        if j == i:
            continue
        d = float(np.linalg.norm(T[:3, 3] - ci))
        cosang = float(np.clip(T[:3, 2] @ zi, -1, 1))
        if min_dist <= d <= max_dist and np.degrees(np.arccos(cosang)) <= max_angle_deg:
            cand.append((d, j))
    return [j for _, j in sorted(cand)[:k]]


def _ncc_maps(ref: np.ndarray, warped: np.ndarray, valid: np.ndarray, win: int, mu_r, var_r) -> np.ndarray:
    """Zero-mean NCC [H,W] of ref and warped over win x win boxes; -1 where the warp
    left the neighbour image."""
    box = (win, win)
    mu_w = cv2.boxFilter(warped, -1, box, borderType=cv2.BORDER_REFLECT)
    var_w = cv2.boxFilter(warped * warped, -1, box, borderType=cv2.BORDER_REFLECT) - mu_w * mu_w
    cov = cv2.boxFilter(ref * warped, -1, box, borderType=cv2.BORDER_REFLECT) - mu_r * mu_w
    ncc = cov / np.sqrt(np.maximum(var_r, 1e-8) * np.maximum(var_w, 1e-8))
    return np.where(valid, ncc, -1.0).astype(np.float32)


def sweep_depth(ref: np.ndarray, K: np.ndarray, T_world_ref: np.ndarray, others: list[tuple[np.ndarray, np.ndarray]],
                cfg: DenseStereoConfig) -> tuple[np.ndarray, np.ndarray]:
    """Depth [H,W] (0 = not measured) and its best NCC [H,W] for the grey image ref
    (intrinsics K at its size) from the neighbour images others = [(grey [H,W],
    T_world_cam [4,4])] by plane sweep."""
    H, W = ref.shape
    win = cfg.window
    box = (win, win)
    mu_r = cv2.boxFilter(ref, -1, box, borderType=cv2.BORDER_REFLECT)
    var_r = cv2.boxFilter(ref * ref, -1, box, borderType=cv2.BORDER_REFLECT) - mu_r * mu_r
    inv = np.linspace(1.0 / cfg.min_depth_m, 1.0 / cfg.max_depth_m, cfg.n_depths)
    Kinv = np.linalg.inv(K)
    n = np.array([0.0, 0.0, 1.0])
    scores = np.empty((cfg.n_depths, H, W), np.float32)
    ones = np.ones((H, W), np.float32)
    for di, invd in enumerate(inv):
        acc = np.zeros((H, W), np.float32)
        for img, T_world_cam in others:
            T = invert_T(T_world_cam) @ T_world_ref           # ref camera -> neighbour camera
            Hm = K @ (T[:3, :3] + np.outer(T[:3, 3], n) * invd) @ Kinv
            flags = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
            warped = cv2.warpPerspective(img, Hm, (W, H), flags=flags, borderMode=cv2.BORDER_CONSTANT)
            valid = cv2.warpPerspective(ones, Hm, (W, H), flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP,
                                        borderMode=cv2.BORDER_CONSTANT) > 0.5
            acc += _ncc_maps(ref, warped, valid, win, mu_r, var_r)
        scores[di] = acc / max(len(others), 1)
    best = np.argmax(scores, 0)
    rows, cols = np.indices((H, W))
    s_best = scores[best, rows, cols]
    # uniqueness: the best score at least two planes away from the winner
    far = scores.copy()
    for off in (-1, 0, 1):
        idx = np.clip(best + off, 0, cfg.n_depths - 1)
        far[idx, rows, cols] = -2.0
    s_second = far.max(0)
    interior = (best > 0) & (best < cfg.n_depths - 1)
    b0 = np.clip(best - 1, 0, cfg.n_depths - 1)
    b2 = np.clip(best + 1, 0, cfg.n_depths - 1)
    sm, sp = scores[b0, rows, cols], scores[b2, rows, cols]
    denom = sm - 2 * s_best + sp
    shift = np.where(interior & (denom < -1e-6), 0.5 * (sm - sp) / np.where(denom < -1e-6, denom, -1.0), 0.0)
    step = inv[1] - inv[0]
    inv_best = inv[best] + np.clip(shift, -0.5, 0.5) * step
    ok = (interior & (s_best >= cfg.min_ncc) & (s_best - s_second >= cfg.min_margin)
          & (np.sqrt(np.maximum(var_r, 0)) >= cfg.min_std) & (inv_best > 0))
    depth = np.where(ok, 1.0 / np.maximum(inv_best, 1e-9), 0.0).astype(np.float32)
    return depth, s_best


def _consistent(depth_i, K, T_i, depth_j, T_j, max_rel) -> np.ndarray:
    """[H,W] bool: frame i's depths that land on frame j's depth map within max_rel."""
    H, W = depth_i.shape
    v, u = np.nonzero(depth_i > 0)
    z = depth_i[v, u].astype(np.float64)
    rays = np.linalg.inv(K) @ np.stack([u, v, np.ones_like(u)]).astype(np.float64)
    pw = (T_i[:3, :3] @ (rays * z) + T_i[:3, 3:4])
    Tj = invert_T(T_j)
    pj = Tj[:3, :3] @ pw + Tj[:3, 3:4]
    zj = pj[2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uj = np.round(K[0, 0] * pj[0] / zj + K[0, 2]).astype(np.int64)
        vj = np.round(K[1, 1] * pj[1] / zj + K[1, 2]).astype(np.int64)
    inside = (zj > 0) & (uj >= 0) & (uj < W) & (vj >= 0) & (vj < H)
    ok = np.zeros(len(z), bool)
    d = depth_j[vj[inside], uj[inside]]
    ok[np.nonzero(inside)[0]] = (d > 0) & (np.abs(d - zj[inside]) <= max_rel * d)
    out = np.zeros((H, W), bool)
    out[v, u] = ok
    return out


def dense_stereo_points(drive, frame_ids: list[int], images: dict, cfg: DenseStereoConfig = DenseStereoConfig(),
                        sky: dict | None = None, boxes=None, box_margin: float = 0.25
                        ) -> tuple[np.ndarray, np.ndarray, dict]:
    """World points [M,3], colours [M,3] in [0,1] and stats from plane-sweep stereo of
    the frames `frame_ids` of drive (images: frame -> [H,W,3] at drive.K / size; sky:
    frame -> [H,W] bool; boxes: {frame: [(T_obj_world, half)]} of dynamic instances)."""
    ids = sorted(int(i) for i in frame_ids)
    Ts = [drive.frames[i].T_world_cam for i in ids]
    scale = min(1.0, cfg.max_width / float(drive.width))
    Ks = drive.K.copy().astype(np.float64)
    Ks[:2] *= scale
    # pixel centres stay at integer coordinates: x' = s (x + 0.5) - 0.5
    Ks[0, 2] = scale * (drive.K[0, 2] + 0.5) - 0.5
    Ks[1, 2] = scale * (drive.K[1, 2] + 0.5) - 0.5
    grays = {i: _gray(np.asarray(images[i]), scale) for i in ids}
    H, W = grays[ids[0]].shape
    depths, nbrs = {}, {}
    for a, i in enumerate(ids):
        nb = pick_neighbours(Ts, a, cfg.neighbours)
        nbrs[i] = [ids[b] for b in nb]
        if not nb:
            depths[i] = np.zeros((H, W), np.float32)
            continue
        d, _ = sweep_depth(grays[i], Ks, Ts[a], [(grays[ids[b]], Ts[b]) for b in nb], cfg)
        if sky is not None and i in sky:
            m = cv2.resize(np.asarray(sky[i], np.uint8), (W, H), interpolation=cv2.INTER_NEAREST) > 0
            d[m] = 0
        dyn = _dynamic_mask(drive, i, (W, H))
        if dyn is not None:
            d[dyn] = 0
        depths[i] = d
    pts, cols = [], []
    n_raw = n_cons = 0
    for a, i in enumerate(ids):
        d = depths[i]
        n_raw += int((d > 0).sum())
        keep = np.zeros_like(d, bool)
        for j in nbrs[i]:
            keep |= _consistent(d, Ks, Ts[a], depths[j], Ts[ids.index(j)], cfg.max_rel_diff)
        grid = np.zeros_like(keep)
        grid[::cfg.stride, ::cfg.stride] = True
        keep &= grid
        n_cons += int(keep.sum())
        v, u = np.nonzero(keep)
        if not len(v):
            continue
        z = d[v, u].astype(np.float64)
        rays = np.linalg.inv(Ks) @ np.stack([u, v, np.ones_like(u)]).astype(np.float64)
        pw = (Ts[a][:3, :3] @ (rays * z) + Ts[a][:3, 3:4]).T
        img = np.asarray(images[i], np.float32)
        if img.max() > 1.5:
            img = img / 255.0
        # colour from the full-size image at the matching pixel centre
        uf = np.clip(np.round((u + 0.5) / scale - 0.5).astype(np.int64), 0, img.shape[1] - 1)
        vf = np.clip(np.round((v + 0.5) / scale - 0.5).astype(np.int64), 0, img.shape[0] - 1)
        pts.append(pw)
        cols.append(img[vf, uf, :3] if img.ndim == 3 else np.repeat(img[vf, uf, None], 3, 1))
    xyz = np.concatenate(pts) if pts else np.zeros((0, 3))
    rgb = np.concatenate(cols) if cols else np.zeros((0, 3))
    if boxes and len(xyz):
        from gsmap.scene.init_points import in_boxes

        all_boxes = [b for bs in boxes.values() for b in bs]
        if all_boxes:
            m = ~in_boxes(xyz, all_boxes, box_margin)
            xyz, rgb = xyz[m], rgb[m]
    if len(xyz):
        xyz, rgb = _voxel_mean(xyz, rgb, cfg.voxel_m)
    if len(xyz) > cfg.max_points:
        idx = np.sort(np.random.default_rng(cfg.seed).choice(len(xyz), cfg.max_points, replace=False))
        xyz, rgb = xyz[idx], rgb[idx]
    stats = {"frames": len(ids), "working_size": [W, H], "depth_pixels": n_raw, "consistent_samples": n_cons,
             "points": int(len(xyz))}
    return xyz, rgb.astype(np.float64), stats


def _dynamic_mask(drive, i: int, size: tuple[int, int]) -> np.ndarray | None:
    path = getattr(drive.frames[i], "dynamic_mask_path", None)
    if path is None or not path.is_file():
        return None
    m = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if m is None:
        return None
    return cv2.resize(m, size, interpolation=cv2.INTER_NEAREST) > 0


def _voxel_mean(xyz: np.ndarray, rgb: np.ndarray, voxel: float) -> tuple[np.ndarray, np.ndarray]:
    """One point per occupied voxel: the mean position and colour of its points."""
    key = np.floor(xyz / voxel).astype(np.int64)
    _, inv, cnt = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    inv = inv.reshape(-1)
    out = np.zeros((len(cnt), 3))
    col = np.zeros((len(cnt), 3))
    np.add.at(out, inv, xyz)
    np.add.at(col, inv, rgb)
    return out / cnt[:, None], col / cnt[:, None]
