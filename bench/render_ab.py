"""Interleaved A/B of the cpu renderer's kernels at two git revisions, in one process.

Timings on the shared 2-core machines drift by 20-30 % within minutes, so a change to the
kernels is judged by running the old and the new ``gsmap/render/_kernels.py`` side by side:
each revision's file is loaded as its own module (numba cache off), swapped into
``gsmap.render.cpu`` in turn, and the runs alternate, so a change of the machine's speed hits
both.  Only the kernel module differs between the two; ``cpu.py`` is the working tree's.

    python bench/render_ab.py --old af29dcb --new HEAD        # prints JSON, saves bench/results/render_ab.json
    python bench/render_ab.py --old HEAD~1 --new WORKTREE --quick
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # before torch: see bench/render.py

import argparse  # noqa: E402
import importlib.util  # noqa: E402
import json  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from gsmap.render import cpu as cpu_backend  # noqa: E402
from gsmap.render import render_rgbd  # noqa: E402
from gsmap.render.scenes import driving_scene, kitti_camera  # noqa: E402

from render import fwd_bwd_fn, machine  # noqa: E402  (bench/render.py)

KERNELS = "gsmap/render/_kernels.py"


def kernel_source(rev: str) -> str:
    """The kernel module's source at a git revision, or the working tree's (rev WORKTREE)."""
    if rev == "WORKTREE":
        return (ROOT / KERNELS).read_text()
    try:
        return subprocess.run(["git", "-C", str(ROOT), "show", f"{rev}:{KERNELS}"], capture_output=True,
                              text=True, check=True).stdout
    except subprocess.CalledProcessError as e:
        raise SystemExit(f"render_ab: cannot read {KERNELS} at revision {rev!r} ({e.stderr.strip()}); "
                         "give a commit of this repository or WORKTREE") from None


def commit_of(rev: str) -> str:
    """The commit a revision names; for WORKTREE, HEAD's plus whether the kernels differ from it."""
    r = "HEAD" if rev == "WORKTREE" else rev
    out = subprocess.run(["git", "-C", str(ROOT), "rev-parse", r], capture_output=True, text=True)
    h = out.stdout.strip() if out.returncode == 0 else "unknown"
    if rev == "WORKTREE":
        dirty = subprocess.run(["git", "-C", str(ROOT), "diff", "--quiet", "HEAD", "--", KERNELS]).returncode != 0
        h += " + uncommitted kernel changes" if dirty else ""
    return h


def load_kernels(rev: str, tmp: Path, tag: str):
    """Import a revision's kernels as module ``tag`` (compiled afresh: no numba cache)."""
    path = tmp / f"{tag}.py"
    path.write_text(kernel_source(rev).replace("cache=True", "cache=False"))
    spec = importlib.util.spec_from_file_location(tag, path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    _add_missing_helpers(mod)
    return mod


def _add_missing_helpers(mod) -> None:
    """Kernel modules older than the working tree's cpu.py lack helpers it calls; give them
    the numpy code the old cpu.py ran in their place, so the old revision is timed as it was."""
    if not hasattr(mod, "visible_depth_keys"):  # before session 7
        def visible_depth_keys(radii, rows):
            vis = np.flatnonzero(radii[:, 0] > 0)
            return vis, rows[vis, mod.P_Z].view(np.uint32)

        mod.visible_depth_keys = visible_depth_keys


def interleaved(fns: dict, rounds: int) -> dict:
    """Median / p25 / p75 wall ms of each callable, the callables alternating each round."""
    times = {k: [] for k in fns}
    for _ in range(rounds):
        for k, (mod, fn) in fns.items():
            cpu_backend.K = mod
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
               [("forward", 300_000, (1242, 375)), ("forward", 50_000, (621, 188)),
                ("fwd+bwd", 50_000, (621, 188)), ("fwd+bwd", 300_000, (621, 188))])
    orig = cpu_backend.K
    res = {"old": args.old, "old_commit": commit_of(args.old), "new": args.new, "new_commit": commit_of(args.new),
           "rounds": rounds, "machine": machine(), "configs": {}}
    try:
        with tempfile.TemporaryDirectory() as td:
            mods = {"old": load_kernels(args.old, Path(td), "kernels_old"),
                    "new": load_kernels(args.new, Path(td), "kernels_new")}
            for what, n, (w, h) in configs:
                g, cam = driving_scene(n, seed=0), kitti_camera(w, h)
                fns = {}
                for tag, mod in mods.items():
                    cpu_backend.K = mod
                    fn = (lambda g=g, cam=cam: render_rgbd(g, cam, backend="cpu")) if what == "forward" \
                        else fwd_bwd_fn(g, cam)
                    fn()  # compile and warm up with this module
                    fn()
                    fns[tag] = (mod, fn)
                r = interleaved(fns, rounds)
                key = f"{what}_{w}x{h}_{n}"
                r["speedup"] = round(r["old"]["median_ms"] / r["new"]["median_ms"], 3)
                res["configs"][key] = r
                print(f"[render ab] {key}: {r['old']['median_ms']} -> {r['new']['median_ms']} ms "
                      f"(x{r['speedup']})", file=sys.stderr)
    finally:
        cpu_backend.K = orig
    res["machine"]["loadavg_end"] = list(os.getloadavg())
    txt = json.dumps(res, indent=1)
    print(txt)
    out = args.out or (None if args.quick else ROOT / "bench" / "results" / "render_ab.json")
    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(txt + "\n")
    return res


if __name__ == "__main__":
    main()
