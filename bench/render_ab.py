"""Interleaved A/B of the cpu renderer at two git revisions, in one process.

Timings on the shared 2-core machines drift by 20-30 % within minutes, so a change to the
renderer is judged by running the old and the new ``gsmap/render`` side by side: each
revision's package (its kernels, ``cpu.py`` and their helpers) is loaded as a package of
its own (numba cache off), and the runs alternate, so a change of the machine's speed hits
both.  The scenes, the loss and the timing code are the working tree's.

    python bench/render_ab.py --old af29dcb --new HEAD        # prints JSON, saves bench/results/render_ab.json
    python bench/render_ab.py --old HEAD~1 --new WORKTREE --quick
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

import gsmap  # noqa: E402,F401  (its OpenMP defaults, before torch: see bench/render.py)

import argparse  # noqa: E402
import importlib  # noqa: E402
import subprocess  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

import torch  # noqa: E402

from gsmap.render.scenes import driving_scene, kitti_camera  # noqa: E402
from gsmap.render.types import Gaussians  # noqa: E402

from render import emit, fwd_bwd_fn, machine  # noqa: E402  (bench/render.py)

PACKAGE = "gsmap/render"


def package_sources(rev: str) -> dict:
    """{file name: source} of the renderer package at a git revision, or the working
    tree's (rev WORKTREE)."""
    if rev == "WORKTREE":
        return {p.name: p.read_text() for p in (ROOT / PACKAGE).glob("*.py")}
    try:
        names = subprocess.run(["git", "-C", str(ROOT), "ls-tree", "--name-only", f"{rev}:{PACKAGE}"],
                               capture_output=True, text=True, check=True).stdout.split()
        return {n: subprocess.run(["git", "-C", str(ROOT), "show", f"{rev}:{PACKAGE}/{n}"], capture_output=True,
                                  text=True, check=True).stdout for n in names if n.endswith(".py")}
    except subprocess.CalledProcessError as e:
        raise SystemExit(f"render_ab: cannot read {PACKAGE} at revision {rev!r} ({e.stderr.strip()}); "
                         "give a commit of this repository or WORKTREE") from None


def commit_of(rev: str) -> str:
    """The commit a revision names; for WORKTREE, HEAD's plus whether the renderer differs from it."""
    r = "HEAD" if rev == "WORKTREE" else rev
    out = subprocess.run(["git", "-C", str(ROOT), "rev-parse", r], capture_output=True, text=True)
    h = out.stdout.strip() if out.returncode == 0 else "unknown"
    if rev == "WORKTREE":
        dirty = subprocess.run(["git", "-C", str(ROOT), "diff", "--quiet", "HEAD", "--", PACKAGE]).returncode != 0
        h += " + uncommitted renderer changes" if dirty else ""
    return h


def load_renderer(rev: str, tmp: Path, tag: str):
    """Import a revision's renderer package as package ``tag`` (compiled afresh: no numba
    cache); returns its cpu backend module."""
    pkg = tmp / tag
    pkg.mkdir()
    for name, src in package_sources(rev).items():
        (pkg / name).write_text(src.replace("cache=True", "cache=False"))
    if str(tmp) not in sys.path:
        sys.path.insert(0, str(tmp))
    return importlib.import_module(f"{tag}.cpu")


def call_fn(backend, g: Gaussians, cam, what: str):
    """One forward render (no autograd) or bench/render.py's forward+backward step, through
    a revision's cpu backend."""
    if what == "forward":
        def fwd():
            with torch.no_grad():
                backend.rasterize_cpu(g, cam)
        return fwd
    return fwd_bwd_fn(g, cam, raster=backend.rasterize_cpu)


def interleaved(fns: dict, rounds: int) -> dict:
    """Median / p25 / p75 wall ms of each callable, the callables alternating each round."""
    times = {k: [] for k in fns}
    for _ in range(rounds):
        for k, fn in fns.items():
            t0 = time.perf_counter()
            fn()
            times[k].append(time.perf_counter() - t0)
    return {k: {"median_ms": round(float(np.median(v)) * 1e3, 2),
                "p25_ms": round(float(np.percentile(v, 25)) * 1e3, 2),
                "p75_ms": round(float(np.percentile(v, 75)) * 1e3, 2)} for k, v in times.items()}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--old", required=True, help="git revision of the baseline kernels")
    ap.add_argument("--new", default="WORKTREE", help="git revision of the new kernels (default: the working tree)")
    ap.add_argument("--rounds", type=int, default=None, help="alternating runs per configuration (default 15)")
    ap.add_argument("--quick", action="store_true", help="small scenes, 5 rounds; not saved unless --out")
    ap.add_argument("--out", type=Path, default=None, help="where to save (default bench/results/render_ab.json)")
    args = ap.parse_args(argv)
    rounds = args.rounds or (5 if args.quick else 15)
    configs = ([("forward", 30_000, (621, 188)), ("fwd+bwd", 20_000, (311, 94))] if args.quick else
               [("forward", 1_000_000, (1242, 375)), ("forward", 300_000, (1242, 375)),
                ("forward", 50_000, (621, 188)), ("fwd+bwd", 50_000, (621, 188)), ("fwd+bwd", 300_000, (621, 188))])
    res = {"old": args.old, "old_commit": commit_of(args.old), "new": args.new, "new_commit": commit_of(args.new),
           "rounds": rounds, "machine": machine(), "configs": {}}
    with tempfile.TemporaryDirectory() as td:
        backends = {"old": load_renderer(args.old, Path(td), "renderer_old"),
                    "new": load_renderer(args.new, Path(td), "renderer_new")}
        for what, n, (w, h) in configs:
            g, cam = driving_scene(n, seed=0), kitti_camera(w, h)
            fns = {}
            for tag, backend in backends.items():
                fn = call_fn(backend, g, cam, what)
                fn()  # compile and warm up
                fn()
                fns[tag] = fn
            r = interleaved(fns, rounds)
            key = f"{what}_{w}x{h}_{n}"
            r["speedup"] = round(r["old"]["median_ms"] / r["new"]["median_ms"], 3)
            res["configs"][key] = r
            print(f"[render ab] {key}: {r['old']['median_ms']} -> {r['new']['median_ms']} ms "
                  f"(x{r['speedup']})", file=sys.stderr)
    emit(res, args.out or (None if args.quick else ROOT / "bench" / "results" / "render_ab.json"))
    return res


if __name__ == "__main__":
    main()
