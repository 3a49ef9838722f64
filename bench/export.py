"""Export speed and size: 1M random Gaussians (SH degree 3, like a real map) to
.usdc (float and half) and .ply. Prints one JSON object and saves it to
bench/results/export.json. Times are end to end (load_map with sha256 checks + write).

    python bench/export.py [--n 1000000] [--out bench/results/export.json]
"""
from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import torch
from machine_info import machine  # bench/ is on sys.path when a script runs


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--n", type=int, default=1_000_000)
    ap.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "results" / "export.json")
    args = ap.parse_args()

    from gsmap.io.map_store import NodeData, new_manifest, save_map
    from gsmap.io.ply import export_ply
    from gsmap.io.usd import export_usd

    n = args.n
    g = torch.Generator().manual_seed(0)
    t = {"means": torch.randn(n, 3, generator=g) * 50, "quats": torch.randn(n, 4, generator=g),
         "log_scales": torch.randn(n, 3, generator=g) * 0.5 - 3, "opacity_logits": torch.randn(n, generator=g),
         "sh": torch.randn(n, 16, 3, generator=g) * 0.2}
    man = new_manifest(source={"path": "bench", "layout": "synthetic", "frames_used": list(range(100)), "holdout": []},
                       camera={"K": [[700, 0, 600], [0, 700, 180], [0, 0, 1]], "width": 1242, "height": 375},
                       world_origin={"gnss": None, "frame": "camera_02 of frame 0"}, init="lidar")
    res: dict = {"n": n, "sh_degree": 3}
    suffix = "" if n == 1_000_000 else f"_n{n}"
    with tempfile.TemporaryDirectory(dir=Path(__file__).resolve().parent) as d:
        d = Path(d)
        t0 = time.perf_counter()
        save_map(d / "map", man, [NodeData("background", "background", t)])
        res["save_map_s"] = round(time.perf_counter() - t0, 3)
        for key, fn, out in [
            ("usdc", lambda o: export_usd(d / "map", o), d / "f.usdc"),
            ("usdc_half", lambda o: export_usd(d / "map", o, half=True), d / "h.usdc"),
            ("ply", lambda o: export_ply(d / "map", o), d / "m.ply"),
        ]:
            t0 = time.perf_counter()
            fn(out)
            dt = time.perf_counter() - t0
            res[f"{key}_s_1m{suffix}"] = round(dt, 3)
            res[f"{key}_mb_1m{suffix}"] = round(out.stat().st_size / 1e6, 2)
    res["machine"] = machine(torch_threads=torch.get_num_threads())
    print(json.dumps(res, indent=2))
    if n == 1_000_000:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        from gsmap.io.atomic import atomic_write_json

        atomic_write_json(args.out, res)


if __name__ == "__main__":
    main()
