"""Held-out evaluation: PSNR, SSIM, PSNR on non-sky and dynamic-mask pixels,
depth error against LiDAR and (synthetic drives) ground truth."""
from __future__ import annotations

import math

import numpy as np
import torch

from gsmap.train.image_metrics import depth_rel_errors, psnr, ssim_value


def _nanmean(xs: list[float]) -> float | None:
    v = [x for x in xs if x is not None and not math.isnan(x)]
    return float(np.mean(v)) if v else None


@torch.no_grad()
def evaluate(graph, frames: dict, ids: list[int], *, backend: str = "cpu", sh_degree: int | None = None) -> dict:
    per = []
    lidar_errs, gt_errs = [], []
    for fi in ids:
        fd = frames[fi]
        L = fd.levels[1]
        out = graph.render(fd.T_world_cam, L.K, L.width, L.height, t=float(fi), sh_degree=sh_degree, backend=backend)
        rgb = out.rgb.clamp(0, 1)
        row = {"frame": fi, "psnr": psnr(rgb, L.rgb), "ssim": ssim_value(rgb, L.rgb)}
        if L.sky is not None:
            row["psnr_nonsky"] = psnr(rgb, L.rgb, ~L.sky)
        if L.dynamic is not None and bool(L.dynamic.any()):
            row["psnr_dynamic"] = psnr(rgb, L.rgb, L.dynamic)
        if L.lidar is not None:
            e = depth_rel_errors(out.depth, L.lidar.masked_fill(L.lidar <= 0, float("nan")))
            if e.numel():
                row["depth_lidar_median_rel"] = float(e.median())
                lidar_errs.append(e)
        if fd.gt_depth is not None:
            mask = ~L.sky if L.sky is not None else None
            e = depth_rel_errors(out.depth, fd.gt_depth, mask)
            if e.numel():
                row["depth_gt_median_rel"] = float(e.median())
                gt_errs.append(e)
        per.append(row)
    res = {
        "frames": len(per),
        "psnr": _nanmean([r["psnr"] for r in per]),
        "ssim": _nanmean([r["ssim"] for r in per]),
        "psnr_nonsky": _nanmean([r.get("psnr_nonsky") for r in per]),
        "psnr_dynamic": _nanmean([r.get("psnr_dynamic") for r in per]),
        "depth_lidar_median_rel": float(torch.cat(lidar_errs).median()) if lidar_errs else None,
        "depth_gt_median_rel": float(torch.cat(gt_errs).median()) if gt_errs else None,
        "per_frame": per,
    }
    return res
