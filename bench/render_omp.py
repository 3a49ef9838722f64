"""How OpenMP's waiting policy changes the cpu renderer's speed (and the PyTorch baseline's).

One process holds two OpenMP runtimes (torch's libgomp and the one numba's OpenMP layer
loads), each with its own worker threads; how long an idle worker spins before it sleeps
is fixed when the runtime loads, from OMP_WAIT_POLICY and GOMP_SPINCOUNT.  So each setting
runs in processes of its own, and the settings alternate, round after round, so that a
change of the machine's speed hits them all.  Each process measures (medians of its runs):
the 50k fwd+bwd step at 621x188 (bench/render.py's baseline configuration), the 300k
forward at 1242x375 and fwd+bwd at 621x188, the 50k forward at 621x188, the step's loss
alone (torch ops only), and a few runs of the PyTorch tile baseline at 50k (8 tiles per
chunk).  Then, per setting, two processes step the 50k fwd+bwd at once: a spinning idle
worker keeps a core from the other process.  The spin_5k_glibc_malloc setting turns off the cpu
backend's malloc thresholds (gsmap/render/_alloc.py): each child is a fresh process, whose glibc
has not yet raised its own.

    python bench/render_omp.py              # prints JSON, saves bench/results/render_omp.json
    python bench/render_omp.py --quick      # small scenes, 2 rounds, not saved unless --out
    python bench/render_omp.py --settings spin_5k_glibc_malloc,spin_5k --out bench/results/X.json
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

import argparse  # noqa: E402
import json  # noqa: E402
import subprocess  # noqa: E402

import numpy as np  # noqa: E402

SETTINGS = {  # name -> environment of the child processes
    "passive": {"OMP_WAIT_POLICY": "PASSIVE", "GOMP_SPINCOUNT": "0"},  # gsmap's default until session 11
    "spin_5k": {"OMP_WAIT_POLICY": "PASSIVE", "GOMP_SPINCOUNT": "5000"},  # gsmap's default now
    "spin_20k": {"OMP_WAIT_POLICY": "PASSIVE", "GOMP_SPINCOUNT": "20000"},
    "spin_100k": {"OMP_WAIT_POLICY": "PASSIVE", "GOMP_SPINCOUNT": "100000"},
    "spin_300k": {"OMP_WAIT_POLICY": "PASSIVE", "GOMP_SPINCOUNT": "300000"},  # libgomp's own when no policy is set
    "active": {"OMP_WAIT_POLICY": "ACTIVE", "GOMP_SPINCOUNT": "INFINITE"},
    # glibc's own malloc thresholds instead of the cpu backend's (gsmap/render/_alloc.py,
    # keep_freed_memory; session 15): freed blocks go back to the kernel and fault in again
    "spin_5k_glibc_malloc": {"OMP_WAIT_POLICY": "PASSIVE", "GOMP_SPINCOUNT": "5000", "GSMAP_KEEP_FREED_MEMORY": "0"},
}

# What both kinds of child process start with (the environment is set already, so gsmap's
# defaults do not override it; gsmap comes before torch so that torch's runtime gets it too).
_HEAD = r"""
import json, sys, time
sys.path.insert(0, {root!r}); sys.path.insert(0, {bench!r})
import gsmap
import numpy as np, torch
from render import fwd_bwd_fn, timed
from gsmap.render import render_rgbd
from gsmap.render.scenes import driving_scene, kitti_camera

def med(fn, n):
    return round(timed(fn, n)[0], 2)  # median wall ms of n runs after a warm-up
"""

# Two processes rendering at once on the machine's cores: how a setting copes with sharing
# (an idle worker that spins keeps a core from the other process's working threads).
_CONTENDED = _HEAD + r"""
step = fwd_bwd_fn(driving_scene({n_small}, seed=0), kitti_camera(621, 188))
for _ in range(3):
    step()
print("ready", flush=True)
sys.stdin.readline()  # start together
t_end = time.perf_counter() + {secs}
ts = []
while time.perf_counter() < t_end or not ts:
    t0 = time.perf_counter(); step(); ts.append(time.perf_counter() - t0)
print(json.dumps(dict(steps=len(ts), median_ms=round(float(np.median(ts)) * 1e3, 2))))
"""

_CHILD = _HEAD + r"""
n_small, n_big, reps = {n_small}, {n_big}, {reps}
g_small, g_big = driving_scene(n_small, seed=0), driving_scene(n_big, seed=0)
lo, hi = kitti_camera(621, 188), kitti_camera(1242, 375)
rgb = torch.rand(188, 621, 3, requires_grad=True)
depth = torch.rand(188, 621, requires_grad=True)

def loss_only():
    rgb.grad = None; depth.grad = None
    ((rgb - 0.5).abs().mean() + 0.01 * depth.mean()).backward()

out = dict(
    fwdbwd_ms_621x188_small=med(fwd_bwd_fn(g_small, lo), 4 * reps),
    forward_ms_1242x375_big=med(lambda: render_rgbd(g_big, hi, backend="cpu"), reps),
    fwdbwd_ms_621x188_big=med(fwd_bwd_fn(g_big, lo), reps),
    forward_ms_621x188_small=med(lambda: render_rgbd(g_small, lo, backend="cpu"), 4 * reps),
    loss_only_ms_621x188=med(loss_only, 20 * reps),
)
if {baseline}:
    out["torch_tiles_fwdbwd_ms_621x188_small"] = med(fwd_bwd_fn(g_small, lo, "torch_tiles"), {baseline})
print(json.dumps(out))
"""


def _child(template: str, setting: str, **fmt) -> tuple[str, dict]:
    """A child process's code and environment for one setting."""
    env = dict(os.environ)
    env.update(SETTINGS[setting])
    return template.format(root=str(ROOT), bench=str(ROOT / "bench"), **fmt), env


def run_child(setting: str, n_small: int, n_big: int, reps: int, baseline: int) -> dict:
    code, env = _child(_CHILD, setting, n_small=n_small, n_big=n_big, reps=reps, baseline=baseline)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=1800)
    if out.returncode != 0:
        raise RuntimeError(out.stderr[-2000:])
    return json.loads(out.stdout.strip().splitlines()[-1])


def run_contended(setting: str, n_small: int, secs: float, n_proc: int = 2) -> list[dict]:
    """n_proc processes stepping the fwd+bwd of n_small Gaussians at once for secs seconds."""
    code, env = _child(_CONTENDED, setting, n_small=n_small, secs=secs)
    procs = [subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True, env=env) for _ in range(n_proc)]
    for p in procs:  # all set up (scene, warm-up) before any starts timing
        while p.stdout.readline().strip() != "ready":
            if p.poll() is not None:
                raise RuntimeError(p.stderr.read()[-2000:])
    for p in procs:
        p.stdin.write("go\n")
        p.stdin.flush()
    out = []
    for p in procs:
        o, e = p.communicate(timeout=1800)
        if p.returncode != 0:
            raise RuntimeError(e[-2000:])
        out.append(json.loads(o.strip().splitlines()[-1]))
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rounds", type=int, default=None, help="processes per setting, alternating (default 4)")
    ap.add_argument("--quick", action="store_true", help="small scenes, 2 rounds; not saved unless --out")
    ap.add_argument("--out", type=Path, default=None, help="where to save (default bench/results/render_omp.json)")
    ap.add_argument("--settings", default=",".join(SETTINGS),
                    help="comma-separated settings to measure, the first the reference (default: all)")
    args = ap.parse_args(argv)
    q = args.quick
    rounds = args.rounds or (2 if q else 4)
    n_small, n_big = (10_000, 30_000) if q else (50_000, 300_000)
    reps, baseline = (3, 1) if q else (10, 3)

    settings = args.settings.split(",")
    unknown = [s for s in settings if s not in SETTINGS]
    if unknown:
        ap.error(f"unknown settings {unknown}; known: {', '.join(SETTINGS)}")
    ref = settings[0]
    from render import emit, machine  # bench/render.py (imports gsmap, torch, numba)

    res = {"what": "each setting in processes of its own, alternating; per measure the median over the processes "
                   "of each process's median",
           "settings": {s: SETTINGS[s] for s in settings}, "reference": ref, "rounds": rounds, "n_small": n_small,
           "n_big": n_big, "machine": machine(),
           "runs": {k: [] for k in settings}}
    for r in range(rounds):
        for s in settings:
            res["runs"][s].append(run_child(s, n_small, n_big, reps, baseline))
            print(f"[render omp] round {r + 1}/{rounds} {s}: {res['runs'][s][-1]}", file=sys.stderr)
    secs = 5.0 if q else 15.0
    res["contended"] = {"what": f"two processes at once, each stepping the {n_small}-Gaussian fwd+bwd at 621x188 "
                                f"for {secs:.0f} s; median ms per step of each process", "by_setting": {}}
    for s in settings:
        res["contended"]["by_setting"][s] = run_contended(s, n_small, secs)
        print(f"[render omp] two at once, {s}: {res['contended']['by_setting'][s]}", file=sys.stderr)
    measures = list(res["runs"][ref][0])
    med = {s: {m: round(float(np.median([run[m] for run in runs])), 2) for m in measures}
           for s, runs in res["runs"].items()}
    res["median_ms"] = med
    res[f"speedup_vs_{ref}"] = {s: {m: round(med[ref][m] / med[s][m], 3) for m in measures} for s in settings}
    key = "fwdbwd_ms_621x188_small"
    res[f"rounds_where_{ref}_was_slowest_on_the_step"] = sum(
        all(res["runs"][ref][r][key] >= res["runs"][s][r][key] for s in settings) for r in range(rounds))
    if "torch_tiles_fwdbwd_ms_621x188_small" in measures:
        res["speedup_vs_torch_tiles"] = {s: round(med[s]["torch_tiles_fwdbwd_ms_621x188_small"] / med[s][key], 1)
                                         for s in settings}
    emit(res, args.out or (None if q else ROOT / "bench" / "results" / "render_omp.json"))
    return res


if __name__ == "__main__":
    main()
