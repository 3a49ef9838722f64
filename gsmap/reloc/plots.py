"""Plots of an evaluation (matplotlib, Agg): error histograms (paper Fig. 4),
trajectory from above (Fig. 6), matches per iteration (Fig. 3 / Table 1),
recall per method (Fig. 7)."""
from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from gsmap.io.atomic import atomic_path


def _save(fig, path: Path) -> Path:
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, bbox_inches="tight")
    import matplotlib.pyplot as plt

    plt.close(fig)
    return path


def write_plots(rows_by_method: dict[str, list[dict]], metrics: dict[str, Any], out_dir: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir = Path(out_dir)
    paths: list[Path] = []

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.5))
    for label, rows in rows_by_method.items():
        loc = [r for r in rows if r["status"] == "localized"]
        if not loc:
            continue
        axes[0].hist([100 * r["t_err_m"] for r in loc], bins=30, alpha=0.6, label=label)
        axes[1].hist([r["r_err_deg"] for r in loc], bins=30, alpha=0.6, label=label)
    axes[0].set_xlabel("translation error (cm)")
    axes[1].set_xlabel("rotation error (°)")
    for ax in axes:
        ax.set_ylabel("queries")
        ax.legend(fontsize=8)
    paths.append(_save(fig, out_dir / "error_hist.png"))

    # From above: world up is -y (KITTI camera-2 frame), so plot x against z.
    fig, ax = plt.subplots(figsize=(6, 6))
    first = next(iter(rows_by_method.values()))
    gt = np.array([np.array(r["T_world_cam_gt"])[:3, 3] for r in first])
    ax.plot(gt[:, 0], gt[:, 2], "k.", ms=4, label="ground truth")
    for label, rows in rows_by_method.items():
        est = np.array([np.array(r["T_world_cam"])[:3, 3] for r in rows if r["T_world_cam"] is not None])
        if len(est):
            ax.plot(est[:, 0], est[:, 2], "x", ms=5, label=f"{label} (estimated)")
        fails = np.array([np.array(r["T_world_cam_gt"])[:3, 3] for r in rows if r["status"] != "localized"])
        if len(fails):
            ax.plot(fails[:, 0], fails[:, 2], "o", mfc="none", mec="r", ms=7, label=f"{label} failed")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("z (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.legend(fontsize=8)
    paths.append(_save(fig, out_dir / "trajectory.png"))

    fig, ax = plt.subplots(figsize=(6, 3.5))
    for label, rows in rows_by_method.items():
        per_iter: dict[int, list[int]] = {}
        for r in rows:
            for it in r.get("per_iteration", []):
                per_iter.setdefault(it["iter"], []).append(it["inliers"])
        if per_iter:
            ks = sorted(per_iter)
            ax.plot(ks, [np.median(per_iter[k]) for k in ks], "o-", label=label)
    ax.set_xlabel("iteration (0 = anchor)")
    ax.set_ylabel("median PnP inliers")
    ax.legend(fontsize=8)
    paths.append(_save(fig, out_dir / "inliers_per_iteration.png"))

    fig, ax = plt.subplots(figsize=(7, 3.5))
    labels = list(metrics["methods"])
    keys = [k for k in next(iter(metrics["methods"].values())) if k.startswith("recall_")]
    width = 0.8 / max(len(labels), 1)
    for i, label in enumerate(labels):
        vals = [100 * metrics["methods"][label][k] for k in keys]
        ax.bar(np.arange(len(keys)) + i * width, vals, width, label=label)
    ax.set_xticks(np.arange(len(keys)) + 0.4 - width / 2)
    ax.set_xticklabels([k.replace("recall_", "").replace("_", " ").replace("p", ".") for k in keys], fontsize=8)
    ax.set_ylabel("recall (%)")
    ax.set_ylim(0, 100)
    ax.legend(fontsize=8)
    paths.append(_save(fig, out_dir / "recall.png"))
    return paths
