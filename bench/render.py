"""Renderer benchmark (issue #3): speed, scaling, memory and start-up of the cpu backend,
against a straightforward vectorised PyTorch tile rasterizer (included below).

    python bench/render.py            # full run, prints one JSON object, saves bench/results/render.json
    python bench/render.py --quick    # small and fast (smoke test), does not overwrite the saved results

Medians of >= 5 runs after a warm-up.  The machine is shared, so the load average and a
calibration loop are recorded with the numbers.  gsmap is imported before torch, so that
its OpenMP defaults (gsmap/__init__.py: OMP_WAIT_POLICY=PASSIVE, GOMP_SPINCOUNT=5000,
unless already set) hold for both OpenMP runtimes in the process, torch's and numba's;
the child processes inherit them.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import gsmap  # noqa: E402,F401  (its OpenMP defaults, before torch loads libgomp)

import argparse  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import resource  # noqa: E402
import subprocess  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402
from safetensors.torch import save_file  # noqa: E402

import numba  # noqa: E402

from gsmap.render import Gaussians, rasterize, render_rgbd  # noqa: E402
from gsmap.render import _kernels as K  # noqa: E402
from gsmap.render.reference import project_reference  # noqa: E402
from gsmap.render.scenes import driving_scene, kitti_camera  # noqa: E402
from gsmap.render.types import ALPHA_MAX, ALPHA_THRESHOLD, T_MIN, TILE_SIZE  # noqa: E402


def cpu_s() -> float:
    u = resource.getrusage(resource.RUSAGE_SELF)
    return u.ru_utime + u.ru_stime


def timed(fn, reps: int, warmup: int = 1):
    for _ in range(warmup):
        fn()
    wall, cpu = [], []
    for _ in range(reps):
        c0, t0 = cpu_s(), time.perf_counter()
        fn()
        wall.append(time.perf_counter() - t0)
        cpu.append(cpu_s() - c0)
    return float(np.median(wall) * 1e3), float(np.median(cpu) * 1e3), [round(w * 1e3, 1) for w in wall]


STAGES = ("project_nograd", "visible_depth_keys", "radix_argsort_u32", "bin_gaussians", "make_schedule",
          "raster_fwd", "raster_bwd", "project_bwd")


class KernelTimer:
    """Wall time spent inside the numba kernels of the cpu backend (monkey-patched wrappers)."""

    def __init__(self, names=("raster_fwd", "raster_bwd")):
        self.names = names
        self.t = {n: 0.0 for n in names}
        self.orig = {n: getattr(K, n) for n in names}

    def __enter__(self):
        for n in self.names:
            f = self.orig[n]

            def w(*a, _f=f, _n=n):
                t0 = time.perf_counter()
                r = _f(*a)
                self.t[_n] += time.perf_counter() - t0
                return r

            setattr(K, n, w)
        return self

    def __exit__(self, *exc):
        for n in self.names:
            setattr(K, n, self.orig[n])


def calibrate() -> float:
    """G lane-FMA/s of a fixed numba loop on one thread (how much CPU we actually get)."""

    @numba.njit(fastmath=True, cache=False)
    def f(a, n):
        s = np.zeros(16, np.float32)
        for _ in range(n):
            for l in range(16):
                s[l] = s[l] * a[l] + a[l]
        return s

    a = np.full(16, 0.999, np.float32)
    f(a, 10)
    t0 = time.perf_counter()
    f(a, 5_000_000)
    return round(5_000_000 * 16 / (time.perf_counter() - t0) / 1e9, 2)


def machine() -> dict:
    import gsplat
    from machine_info import cpu_model  # bench/ is on sys.path when a script runs

    return {
        "cpu": cpu_model(),
        "logical_cpus": os.cpu_count(),
        "numba_threads": numba.get_num_threads(),
        "numba_threading_layer": None,
        "llvm_cpu": __import__("llvmlite.binding", fromlist=["x"]).get_host_cpu_name(),
        "python": platform.python_version(),
        "torch": torch.__version__,
        "numba": numba.__version__,
        "numpy": np.__version__,
        "gsplat": gsplat.__version__,
        "cuda_available": torch.cuda.is_available(),
        "omp_wait_policy": os.environ.get("OMP_WAIT_POLICY"),
        "gomp_spincount": os.environ.get("GOMP_SPINCOUNT"),
        "loadavg_start": list(os.getloadavg()),
    }


# --------------------------------------------------------------------------- baseline


def torch_tile_rasterize(g: Gaussians, cam, chunk_tiles: int = 8):
    """Straightforward vectorised PyTorch tile rasterizer (the baseline): torch projection,
    torch binning, per-tile padded Gaussian lists processed a few tiles at a time with
    dense [tiles, 256, L] tensors, autograd for the backward.  Same semantics as the
    other backends (returns rgb, expected depth, alpha)."""
    W, H = cam.width, cam.height
    p = project_reference(g, cam)
    means2d, conics, opac, z, radii = p["means2d"], p["conics"], p["opacities"], p["depths"], p["radii"]
    feats = torch.cat([g.colors, z[:, None]], -1)
    ntx, nty = (W + TILE_SIZE - 1) // TILE_SIZE, (H + TILE_SIZE - 1) // TILE_SIZE
    with torch.no_grad():
        vis = torch.nonzero(radii[:, 0] > 0).flatten()
        m = means2d.detach()[vis]
        r = radii[vis].float()
        gx, gy = (m[:, 0] + 0.5) / TILE_SIZE, (m[:, 1] + 0.5) / TILE_SIZE
        tx0 = torch.clamp(torch.floor(gx - r[:, 0] / TILE_SIZE), 0, ntx).long()
        tx1 = torch.clamp(torch.ceil(gx + r[:, 0] / TILE_SIZE), 0, ntx).long()
        ty0 = torch.clamp(torch.floor(gy - r[:, 1] / TILE_SIZE), 0, nty).long()
        ty1 = torch.clamp(torch.ceil(gy + r[:, 1] / TILE_SIZE), 0, nty).long()
        wdt = tx1 - tx0
        cnt = wdt * (ty1 - ty0)
        gid = torch.repeat_interleave(torch.arange(vis.numel()), cnt)
        start = torch.cumsum(cnt, 0) - cnt
        off = torch.arange(gid.numel()) - start[gid]
        tile = (ty0[gid] + off // wdt[gid]) * ntx + tx0[gid] + off % wdt[gid]
        rank = torch.empty(vis.numel(), dtype=torch.long)
        rank[torch.argsort(z.detach()[vis], stable=True)] = torch.arange(vis.numel())
        order = torch.argsort(tile * vis.numel() + rank[gid])
        tile_s, gid_s = tile[order], vis[gid[order]]
        per_tile = torch.bincount(tile_s, minlength=ntx * nty)
        tstart = torch.cumsum(per_tile, 0) - per_tile
    v, u = torch.meshgrid(torch.arange(TILE_SIZE), torch.arange(TILE_SIZE), indexing="ij")
    out = torch.zeros(nty * TILE_SIZE, ntx * TILE_SIZE, 4)
    aout = torch.zeros(nty * TILE_SIZE, ntx * TILE_SIZE)
    rows_c, rows_a = [], []
    for t0 in range(0, ntx * nty, chunk_tiles):
        tiles = torch.arange(t0, min(t0 + chunk_tiles, ntx * nty))
        L = int(per_tile[tiles].max())
        if L == 0:
            rows_c.append(torch.zeros(len(tiles), TILE_SIZE * TILE_SIZE, 4))
            rows_a.append(torch.zeros(len(tiles), TILE_SIZE * TILE_SIZE))
            continue
        j = torch.arange(L)
        valid_l = j[None, :] < per_tile[tiles][:, None]  # [ct, L] padded lists
        idx = gid_s[(tstart[tiles][:, None] + j[None, :]).clamp(max=max(gid_s.numel() - 1, 0))]
        idx = torch.where(valid_l, idx, torch.zeros_like(idx))
        px = ((tiles % ntx)[:, None] * TILE_SIZE + u.reshape(1, -1)).float()  # [ct, 256]
        py = ((tiles // ntx)[:, None] * TILE_SIZE + v.reshape(1, -1)).float()
        mm, cc, oo, ff = means2d[idx], conics[idx], opac[idx], feats[idx]  # [ct, L, ...]
        dx = mm[:, None, :, 0] - px[:, :, None]
        dy = mm[:, None, :, 1] - py[:, :, None]
        power = 0.5 * (cc[:, None, :, 0] * dx * dx + cc[:, None, :, 2] * dy * dy) + cc[:, None, :, 1] * dx * dy
        alpha = torch.clamp(oo[:, None, :] * torch.exp(-power), max=ALPHA_MAX)
        ok = valid_l[:, None, :] & (power >= 0) & (alpha >= ALPHA_THRESHOLD)
        alpha = torch.where(ok, alpha, torch.zeros_like(alpha))
        with torch.no_grad():
            keep = torch.cumprod(1 - alpha.detach(), -1) > T_MIN
        alpha = torch.where(keep, alpha, torch.zeros_like(alpha))
        Tin = torch.cumprod(1 - alpha, -1)
        Tex = torch.cat([torch.ones_like(Tin[..., :1]), Tin[..., :-1]], -1)
        w = alpha * Tex
        rows_c.append(torch.einsum("tpl,tlc->tpc", w, ff))
        rows_a.append(1 - Tin[..., -1])
    col = torch.cat(rows_c).reshape(nty, ntx, TILE_SIZE, TILE_SIZE, 4).permute(0, 2, 1, 3, 4)
    al = torch.cat(rows_a).reshape(nty, ntx, TILE_SIZE, TILE_SIZE).permute(0, 2, 1, 3)
    out = col.reshape(nty * TILE_SIZE, ntx * TILE_SIZE, 4)[:H, :W]
    aout = al.reshape(nty * TILE_SIZE, ntx * TILE_SIZE)[:H, :W]
    depth = torch.where(aout > 0, out[..., 3] / aout.clamp(min=1e-10), torch.zeros_like(aout))
    return out[..., :3], depth, aout


# --------------------------------------------------------------------------- measurements


def leaf_params(g: Gaussians):
    return [t.detach().clone().requires_grad_() for t in (g.means, g.quats, g.scales, g.opacities, g.colors)]


def fwd_bwd_fn(g: Gaussians, cam, backend="cpu", raster=None, chunk_tiles: int = 8):
    """One training-like step: render, loss, backward.  raster(gaussians, camera) -> Render
    replaces the backend (bench/render_ab.py passes an older revision's cpu backend);
    chunk_tiles is the baseline's tiles per padded chunk."""
    ps = leaf_params(g)

    def step():
        for p in ps:
            p.grad = None
        gs = Gaussians(*ps)
        if backend == "torch_tiles":
            rgb, depth, alpha = torch_tile_rasterize(gs, cam, chunk_tiles)
        else:
            r = rasterize(gs, cam, backend=backend) if raster is None else raster(gs, cam)
            rgb, depth = r.rgb, r.depth
        loss = (rgb - 0.5).abs().mean() + 0.01 * depth.mean()
        loss.backward()

    return step


def forward_stats(g, cam, reps):
    r = render_rgbd(g, cam, backend="cpu")
    with KernelTimer() as kt:
        wall, cpu, runs = timed(lambda: render_rgbd(g, cam, backend="cpu"), reps)
    k_ms = kt.t["raster_fwd"] / (reps + 1) * 1e3
    return {
        "ms": round(wall, 1), "cpu_ms": round(cpu, 1), "runs_ms": runs,
        "raster_kernel_ms": round(k_ms, 1),
        "visible": int((r.radii > 0).sum()), "isect": r.info["n_isect"], "pairs": r.info["n_evals"],
        "ns_per_pair": round(k_ms * 1e6 / max(r.info["n_evals"], 1), 3),
        "alpha_mean": round(float(r.alpha.mean()), 4),
        "depth_median_m": round(float(r.depth[r.alpha > 0.5].median()), 2) if (r.alpha > 0.5).any() else None,
    }


def thread_speedup(g: Gaussians, cam, rounds: int) -> dict:
    """The forward on 1 thread against all of numba's threads, in alternating rounds (one
    call each after an untimed one): the machine's speed drifts by up to 2x within
    seconds here, which two blocks of runs one after the other took for a thread effect.  The
    headline is the median of the rounds' ratios."""
    n0 = numba.get_num_threads()
    times = {1: [], n0: []}
    try:
        for _ in range(rounds):
            for nt in (1, n0):
                numba.set_num_threads(nt)
                render_rgbd(g, cam, backend="cpu")
                t0 = time.perf_counter()
                render_rgbd(g, cam, backend="cpu")
                times[nt].append(time.perf_counter() - t0)
    finally:
        numba.set_num_threads(n0)
    ratios = [a / b for a, b in zip(times[1], times[n0])]
    return {"forward_ms_1_thread": round(float(np.median(times[1])) * 1e3, 1),
            f"forward_ms_{n0}_threads": round(float(np.median(times[n0])) * 1e3, 1),
            "speedup": round(float(np.median(ratios)), 2),
            "speedup_p25_p75": [round(float(q), 2) for q in np.percentile(ratios, [25, 75])],
            "rounds": rounds, "method": "alternating rounds, median of the per-round ratios"}


def stage_breakdown(g: Gaussians, cam, reps: int) -> dict:
    """Median wall ms per call of each numba stage of a fwd+bwd step, and the rest
    (Python, torch autograd, the loss) as the difference to the whole step."""
    step = fwd_bwd_fn(g, cam)
    step()
    per = {k: [] for k in STAGES}
    whole = []
    for _ in range(reps):
        with KernelTimer(STAGES) as kt:
            t0 = time.perf_counter()
            step()
            whole.append(time.perf_counter() - t0)
        for k in STAGES:
            per[k].append(kt.t[k])
    out = {k: round(float(np.median(v)) * 1e3, 2) for k, v in per.items()}
    out["step_ms"] = round(float(np.median(whole)) * 1e3, 2)
    out["other_ms"] = round(out["step_ms"] - sum(out[k] for k in STAGES), 2)
    out["loadavg"] = list(os.getloadavg())
    return out


# tiles per padded chunk tried for the baseline (session 11, Xeon: the fastest was 1-2 at 300k,
# 2-3 at 50k/621x188, 6 at 50k/1242x375)
BASELINE_CHUNKS = (1, 2, 3, 4, 6, 8)


def fastest_chunk(g: Gaussians, cam, tries: int) -> tuple[int, dict]:
    """The baseline's own best setting: its chunk size (tiles per padded chunk trades torch's
    per-op overhead against padding to the longest list) with the least wall time over
    `tries` runs of each, after one warm-up run."""
    steps = {c: fwd_bwd_fn(g, cam, "torch_tiles", chunk_tiles=c) for c in BASELINE_CHUNKS}
    steps[BASELINE_CHUNKS[-1]]()
    best = {c: float("inf") for c in steps}
    for _ in range(tries):
        for c, st in steps.items():
            t0 = time.perf_counter()
            st()
            best[c] = min(best[c], time.perf_counter() - t0)
    return min(best, key=best.get), {str(c): round(t * 1e3, 1) for c, t in best.items()}


def baseline_ratio(g: Gaussians, cam, reps: int, chunk_tries: int = 2) -> dict:
    """PyTorch tile baseline (at its fastest chunk size, chosen in this run) vs the cpu
    backend on one scene, fwd+bwd of the same loss.  The runs alternate (one baseline run,
    then three of ours) so that a change of the machine's load hits both; medians of each:
    the headline ``speedup``.

    Each side's first run after the other's is cold (the other's gigabytes through the
    caches, idle cores), which costs our 15-50 ms step 10-50 % and the baseline's seconds
    little, although a training loop never sees it.  So each round also times a second
    baseline run right after the first and a fourth run of ours: ``warm`` is the ratio
    of the medians of the runs that follow one of their own (baseline: the second of the
    round; ours: the second to the fourth), beside the headline, which is unchanged."""
    chunk, chunk_ms = fastest_chunk(g, cam, chunk_tries)
    fb, fc = fwd_bwd_fn(g, cam, "torch_tiles", chunk_tiles=chunk), fwd_bwd_fn(g, cam, "cpu")
    fb()
    fc()
    tb, tc, tb_warm, tc_warm = [], [], [], []
    load0 = list(os.getloadavg())
    for _ in range(reps):
        for dst in (tb, tb_warm):
            t0 = time.perf_counter()
            fb()
            dst.append(time.perf_counter() - t0)
        for i in range(4):
            t0 = time.perf_counter()
            fc()
            dt = time.perf_counter() - t0
            if i < 3:
                tc.append(dt)
            if i > 0:
                tc_warm.append(dt)
    with torch.no_grad():  # same answer?
        rgb_b, _, _ = torch_tile_rasterize(g, cam, chunk)
        r_c = render_rgbd(g, cam, backend="cpu")
    mb, mc = float(np.median(tb)) * 1e3, float(np.median(tc)) * 1e3
    wb, wc = float(np.median(tb_warm)) * 1e3, float(np.median(tc_warm)) * 1e3
    return {"scene": f"{cam.width}x{cam.height}, {len(g)} Gaussians, forward+backward",
            "speedup": round(mb / mc, 1), "torch_tiles_ms": round(mb, 1), "cpu_ms": round(mc, 1),
            "warm": {"speedup": round(wb / wc, 1), "torch_tiles_ms": round(wb, 1), "cpu_ms": round(wc, 1),
                     "torch_tiles_runs_ms": [round(t * 1e3, 1) for t in tb_warm],
                     "cpu_runs_ms": [round(t * 1e3, 1) for t in tc_warm]},
            "torch_tiles_chunk_tiles": chunk, "torch_tiles_best_ms_by_chunk_tiles": chunk_ms,
            "torch_tiles_runs_ms": [round(t * 1e3, 1) for t in tb], "cpu_runs_ms": [round(t * 1e3, 1) for t in tc],
            "max_abs_rgb_diff": float((rgb_b - r_c.rgb).abs().max()),
            "loadavg_start": load0, "loadavg_end": list(os.getloadavg())}


_SUB_FIRST = r"""
import os, sys, time, json
t0 = time.perf_counter()
import torch
t1 = time.perf_counter()
sys.path.insert(0, {root!r})
from safetensors.torch import load_file
d = load_file({scene!r})
G = [d[k] for k in ("means", "quats", "scales", "opacities", "colors")]
t2 = time.perf_counter()
from gsmap.render import Gaussians, Camera, rasterize, render_rgbd
g = Gaussians(*G); cam = Camera(d["K"], d["T"], 1242, 375)
r = render_rgbd(g, cam, backend="cpu")
t3 = time.perf_counter()
r = render_rgbd(g, cam, backend="cpu")
t4 = time.perf_counter()
out = dict(import_torch_s=t1 - t0, import_render_plus_first_render_s=t3 - t2, second_render_s=t4 - t3)
if {bwd}:
    ps = [t.clone().requires_grad_() for t in G]
    t5 = time.perf_counter()
    r = rasterize(Gaussians(*ps), cam, backend="cpu")
    (r.rgb.sum() + r.depth.sum()).backward()
    out["first_fwd_bwd_s"] = time.perf_counter() - t5
print(json.dumps(out))
"""

_SUB_PEAK = r"""
import os, sys, json, time
sys.path.insert(0, {root!r})
import torch
from gsmap.render import render_rgbd
from gsmap.render.scenes import driving_scene, kitti_camera
g = driving_scene({n}, seed=0); cam = kitti_camera({W}, {H})
def status(key):
    for line in open("/proc/self/status"):
        if line.startswith(key):
            return int(line.split()[1]) * 1024
render_rgbd(driving_scene(1000, seed=1), cam, backend="cpu")  # load the kernels
rss0 = status("VmRSS:")
open("/proc/self/clear_refs", "w").write("5")  # reset the peak-RSS mark
r = render_rgbd(g, cam, backend="cpu")
print(json.dumps(dict(peak_rss=status("VmHWM:"), rss_before=rss0)))
"""


def emit(res: dict, out: Path | None) -> None:
    """Record the load at the end, print the JSON and, when out is given, save it there
    (written whole, then renamed: an interrupted run leaves the old file)."""
    res["machine"]["loadavg_end"] = list(os.getloadavg())
    txt = json.dumps(res, indent=1)
    print(txt)
    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = out.with_suffix(".tmp")
        tmp.write_text(txt + "\n")
        tmp.replace(out)


def subprocess_json(code: str, env=None) -> dict:
    e = dict(os.environ)
    if env:
        e.update(env)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=e, timeout=1800)
    if out.returncode != 0:
        raise RuntimeError(out.stderr[-2000:])
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="small sizes, 3 runs each; results not saved unless --out")
    ap.add_argument("--reps", type=int, default=None, help="runs per measurement (default 5, quick 3)")
    ap.add_argument("--out", type=Path, default=None, help="where to save the JSON (default bench/results/render.json)")
    ap.add_argument("--no-baseline", action="store_true", help="skip the PyTorch tile baseline")
    args = ap.parse_args(argv)
    reps = args.reps or (3 if args.quick else 5)
    q = args.quick
    N300, N1M = (30_000, 100_000) if q else (300_000, 1_000_000)
    res = {"quick": q, "machine": machine()}
    res["machine"]["calibration_glane_fma_per_s"] = calibrate()
    print(f"[render bench] load {os.getloadavg()[0]:.1f}, calibration {res['machine']['calibration_glane_fma_per_s']}",
          file=sys.stderr)

    scenes = {n: driving_scene(n, seed=0) for n in sorted({50_000, N300, N1M})}
    full = kitti_camera(1242, 375)
    half = kitti_camera(621, 188)

    # headline numbers
    f300 = forward_stats(scenes[N300], full, reps)
    res["forward_ms_1242x375_300k"] = f300["ms"]
    print(f"[render bench] forward 1242x375 {N300}: {f300['ms']} ms", file=sys.stderr)
    f1m = forward_stats(scenes[N1M], full, max(5, reps - 2) if not q else reps)
    res["forward_ms_1242x375_1m"] = f1m["ms"]
    print(f"[render bench] forward 1242x375 {N1M}: {f1m['ms']} ms", file=sys.stderr)
    with KernelTimer() as kt:
        wall, cpu, runs = timed(fwd_bwd_fn(scenes[N300], half), reps)
    res["fwdbwd_ms_621x188_300k"] = round(wall, 1)
    res["fwdbwd_detail_621x188_300k"] = {"ms": round(wall, 1), "cpu_ms": round(cpu, 1), "runs_ms": runs,
                                         "raster_fwd_ms": round(kt.t["raster_fwd"] / (reps + 1) * 1e3, 1),
                                         "raster_bwd_ms": round(kt.t["raster_bwd"] / (reps + 1) * 1e3, 1)}
    print(f"[render bench] fwd+bwd 621x188 {N300}: {wall:.1f} ms", file=sys.stderr)
    res["ns_per_pair"] = f300["ns_per_pair"]
    res["forward_detail_1242x375_300k"] = f300
    res["forward_detail_1242x375_1m"] = f1m

    # threads
    res["thread_speedup"] = thread_speedup(scenes[N300], full, 2 * reps)
    res["thread_speedup"]["scene"] = f"1242x375, {N300} Gaussians"

    # scaling
    sc = {"forward_ms_vs_n_1242x375": {}, "forward_ms_vs_resolution_300k": {}, "fwdbwd_ms_vs_n_621x188": {}}
    for n, g in scenes.items():
        d = forward_stats(g, full, reps) if n not in (N300, N1M) else (f300 if n == N300 else f1m)
        sc["forward_ms_vs_n_1242x375"][str(n)] = {k: d[k] for k in ("ms", "raster_kernel_ms", "isect", "pairs",
                                                                    "ns_per_pair")}
    for (w, h) in [(311, 94), (621, 188), (1242, 375)]:
        d = f300 if w == 1242 else forward_stats(scenes[N300], kitti_camera(w, h), reps)
        sc["forward_ms_vs_resolution_300k"][f"{w}x{h}"] = {k: d[k] for k in ("ms", "raster_kernel_ms", "pairs",
                                                                             "ns_per_pair")}
    for n, g in scenes.items():
        if n == N300:
            ms = res["fwdbwd_ms_621x188_300k"]
        else:
            ms = round(timed(fwd_bwd_fn(g, half), max(3, reps - 2))[0], 1)
        sc["fwdbwd_ms_vs_n_621x188"][str(n)] = ms
    res["scaling"] = sc

    # where the time of one 50k fwd+bwd call goes (the baseline's configuration)
    res["fwdbwd_stages_621x188_50k"] = stage_breakdown(scenes[50_000], half, reps)

    # baseline: the same scene, the same loss, forward + backward, runs interleaved with ours.
    # The headline is 50k Gaussians at 621x188 (the 50k training step at the
    # training resolution of the presets); 50k at full resolution and 300k beside it.
    if not args.no_baseline:
        runs = {}
        configs = ((20_000, half),) if q else ((50_000, half), (50_000, full), (N300, half))
        for nb, cb in configs:
            gb = scenes.get(nb) or driving_scene(nb, seed=0)
            key = f"{nb}_{cb.width}x{cb.height}"
            runs[key] = baseline_ratio(gb, cb, 1 if q else max(5, reps), 1 if (q or nb > 50_000) else 2)
            print(f"[render bench] {key}: torch tiles (chunks of {runs[key]['torch_tiles_chunk_tiles']} tiles) "
                  f"{runs[key]['torch_tiles_ms']:.0f} ms vs cpu "
                  f"{runs[key]['cpu_ms']:.1f} ms: x{runs[key]['speedup']} (warm x{runs[key]['warm']['speedup']})",
                  file=sys.stderr)
        head = next(iter(runs))
        res["speedup_vs_torch_tiles"] = runs[head]["speedup"]
        res["speedup_vs_torch_tiles_config"] = runs[head]["scene"]
        res["speedup_vs_torch_tiles_by_config"] = {k: v["speedup"] for k, v in runs.items()}
        res["speedup_vs_torch_tiles_min"] = min(v["speedup"] for v in runs.values())
        # the same rounds, each side timed only after a run of its own (baseline_ratio)
        res["speedup_vs_torch_tiles_warm"] = runs[head]["warm"]["speedup"]
        res["speedup_vs_torch_tiles_warm_by_config"] = {k: v["warm"]["speedup"] for k, v in runs.items()}
        res["torch_tiles_baseline"] = runs[head]
        res["torch_tiles_baseline_by_config"] = runs

    # memory (fresh process)
    pk = subprocess_json(_SUB_PEAK.format(root=str(ROOT), n=N1M, W=1242, H=375))
    res["peak_gib_1m_1242x375"] = round(pk["peak_rss"] / 2**30, 3)
    res["peak_detail"] = {"what": f"peak RSS of the whole process during one {N1M}-Gaussian 1242x375 forward",
                          "peak_rss_gib": round(pk["peak_rss"] / 2**30, 3),
                          "rss_before_gib": round(pk["rss_before"] / 2**30, 3),
                          "render_increment_gib": round((pk["peak_rss"] - pk["rss_before"]) / 2**30, 3)}

    # start-up (fresh processes)
    with tempfile.TemporaryDirectory() as td:
        scene_file = os.path.join(td, "scene.safetensors")
        g = scenes[N300]
        save_file({"means": g.means, "quats": g.quats, "scales": g.scales, "opacities": g.opacities,
                   "colors": g.colors, "K": full.K, "T": full.T_cam_world}, scene_file)
        warm = [subprocess_json(_SUB_FIRST.format(root=str(ROOT), scene=scene_file, bwd=False)) for _ in range(3)]
        w = sorted(warm, key=lambda d: d["import_render_plus_first_render_s"])[1]
        res["first_render_s_fresh_process"] = round(w["import_render_plus_first_render_s"], 3)
        res["first_render_detail"] = {
            "what": f"fresh process, numba cache warm: import gsmap.render + first 1242x375 {N300} render "
                    "(torch already imported; median of 3 processes)",
            "import_torch_s": round(w["import_torch_s"], 3),
            "import_render_plus_first_render_s": round(w["import_render_plus_first_render_s"], 3),
            "second_render_s": round(w["second_render_s"], 3),
        }
        cold = subprocess_json(_SUB_FIRST.format(root=str(ROOT), scene=scene_file, bwd=True),
                               env={"NUMBA_CACHE_DIR": os.path.join(td, "numba_cache")})
        res["first_compile_s"] = round(cold["import_render_plus_first_render_s"] + cold.get("first_fwd_bwd_s", 0), 2)
        res["first_render_detail"]["first_compile"] = {k: round(v, 2) for k, v in cold.items()}

    res["machine"]["numba_threading_layer"] = numba.threading_layer()
    emit(res, args.out or (None if q else ROOT / "bench" / "results" / "render.json"))
    return res


if __name__ == "__main__":
    main()
