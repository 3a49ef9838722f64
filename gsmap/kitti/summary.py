"""What a drive holds, as a JSON-ready dict and as human text (`gsmap info DRIVE`)."""
from __future__ import annotations

from collections import Counter
from typing import Any

import numpy as np

from gsmap.kitti.drive import Drive


def summarize_drive(drive: Drive) -> dict[str, Any]:
    """JSON-ready summary: layout, frames, time span, path length, image size, K,
    sensors present and instances per class."""
    n = len(drive.frames)
    t = [f.timestamp for f in drive.frames]
    n_sky = sum(f.sky_mask_path is not None for f in drive.frames)
    n_dyn = sum(f.dynamic_mask_path is not None for f in drive.frames)
    n_lidar = sum(f.lidar_path is not None for f in drive.frames)
    per_class = Counter(i.label for i in drive.instances)
    return {
        "kind": "drive",
        "path": str(drive.root),
        "layout": drive.layout,
        "sequence": drive.sequence,
        "camera": drive.camera,
        "frames": n,
        "first_frame": drive.frames[0].name if n else None,
        "last_frame": drive.frames[-1].name if n else None,
        "time_span_s": round(float(t[-1] - t[0]), 6) if n else 0.0,
        "path_length_m": round(drive.path_length(), 4),
        "image_size": [drive.width, drive.height],
        "K": np.round(drive.K, 6).tolist(),
        "sensors": {
            "camera": True,
            "lidar": n_lidar > 0,
            "lidar_frames": n_lidar,
            "poses": drive.pose_source or "unknown",
            "oxts": drive.pose_source == "oxts",
            "external_poses": drive.pose_source not in (None, "oxts", "poses.txt"),
            "sky_masks": n_sky,
            "dynamic_masks": n_dyn,
            "tracklets": len(drive.instances) > 0,
            "gt": drive.gt_dir is not None,
            "gnss": drive.gnss_origin is not None,
        },
        "gnss_origin": list(drive.gnss_origin) if drive.gnss_origin is not None else None,
        "instances": len(drive.instances),
        "instances_per_class": dict(sorted(per_class.items())),
        "gt_dir": str(drive.gt_dir) if drive.gt_dir is not None else None,
    }


def format_summary(s: dict[str, Any]) -> str:
    """Human text of `summarize_drive`'s dict."""
    sen = s["sensors"]
    K = s["K"]
    lines = [
        f"drive      {s['path']}",
        f"layout     {s['layout']}" + (f" (sequence {s['sequence']})" if s.get("sequence") else "")
        + f", camera {s['camera']}",
        f"frames     {s['frames']} ({s['first_frame']} .. {s['last_frame']}), {s['time_span_s']:.2f} s, "
        f"path {s['path_length_m']:.2f} m",
        f"image      {s['image_size'][0]}x{s['image_size'][1]}, fx {K[0][0]:.2f} fy {K[1][1]:.2f} "
        f"cx {K[0][2]:.2f} cy {K[1][2]:.2f}",
        f"poses      {sen['poses']}",
        f"lidar      {'yes, ' + str(sen['lidar_frames']) + ' scans' if sen['lidar'] else 'no'}",
        f"masks      sky {sen['sky_masks']}/{s['frames']}, dynamic {sen['dynamic_masks']}/{s['frames']}",
    ]
    if s["instances"]:
        per = ", ".join(f"{k} {v}" for k, v in s["instances_per_class"].items())
        lines.append(f"instances  {s['instances']} ({per})")
    else:
        lines.append("instances  none")
    if s.get("gnss_origin"):
        lat, lon, alt = s["gnss_origin"]
        lines.append(f"gnss       origin lat {lat:.7f} lon {lon:.7f} alt {alt:.2f} m")
    if s.get("gt_dir"):
        lines.append(f"gt         {s['gt_dir']}")
    return "\n".join(lines)
