"""`locate`: one monocular RGB image -> `T_world_cam` in the map, or a clear failure.

The loop of design §7 / the paper's Algorithm 3:
  1. query features once;
  2. global retrieval of anchors (optionally restricted by a prior position);
  3. candidates verified by matching + 2D-3D lifting with the anchor depth + PnP;
  4. render RGB-D of the static map at the current pose, match render<->query,
     lift with the rendered depth, PnP again; repeat until the pose moves by at
     most `tol_cm` and `tol_deg`, or `max_iters`;
  5. refuse (status "failed" with the reason) when the evidence is weak:
     too few or poorly spread inliers, large covariance, or an unstable loop;
  6. when the config names fallback pipelines, a failed query is tried again with
     each in turn (their anchor features must be baked); every attempt is reported.

A `LocateSession` holds the map, anchor library and networks, so a warm
process (eval, --sequence) pays the loading once.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from gsmap.errors import InputError
from gsmap.geometry import invert_T, rotation_angle, rotmat_to_quat, scale_intrinsics
from gsmap.reloc.config import LocateConfig

SCHEMA_VERSION = 1
AUTO_FALLBACK = "xfeat+lighterglue"   # LocateConfig.fallback = "auto"


def keypoint_uniformity(keypoints: np.ndarray, width: int, height: int, grid: int = 4) -> float:
    """Uniformity of a keypoint set as the paper's Table 1 defines it: one minus the
    normalised standard deviation (coefficient of variation) of the counts per
    cell of a grid x grid partition of the image; 1 = perfectly uniform, 0 = all
    in one place (clamped at 0)."""
    if len(keypoints) == 0:
        return 0.0
    gx = np.clip((keypoints[:, 0] / max(width, 1) * grid).astype(int), 0, grid - 1)
    gy = np.clip((keypoints[:, 1] / max(height, 1) * grid).astype(int), 0, grid - 1)
    counts = np.bincount(gy * grid + gx, minlength=grid * grid).astype(float)
    return float(max(0.0, 1.0 - counts.std() / counts.mean()))


def inlier_spread(points2d: np.ndarray, width: int, height: int) -> float:
    """Fraction of the image covered by the convex hull of the inliers."""
    if len(points2d) < 3:
        return 0.0
    import cv2

    hull = cv2.convexHull(points2d.astype(np.float32).reshape(-1, 1, 2))
    return float(cv2.contourArea(hull)) / float(width * height)


def camera_centre_std(T_cam_world: np.ndarray, covariance: np.ndarray | None) -> float | None:
    """1-sigma (largest axis) uncertainty of the camera centre from the 6x6
    covariance of (rotation, translation) of `T_cam_world` (left-perturbed)."""
    if covariance is None or not np.all(np.isfinite(covariance)):
        return None
    R = T_cam_world[:3, :3]
    t = T_cam_world[:3, 3]
    tx = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
    J = np.hstack([-R.T @ tx, -R.T])              # dC / d(omega, t)
    cov_c = J @ covariance @ J.T
    return float(np.sqrt(max(np.linalg.eigvalsh(cov_c).max(), 0.0)))


def pose_delta(T_a: np.ndarray, T_b: np.ndarray) -> tuple[float, float]:
    """(camera-centre distance in m, rotation angle in degrees) between two T_cam_world."""
    Ca = invert_T(T_a)[:3, 3]
    Cb = invert_T(T_b)[:3, 3]
    return float(np.linalg.norm(Ca - Cb)), float(np.degrees(rotation_angle(T_a[:3, :3] @ T_b[:3, :3].T)))


@dataclass
class _Estimate:
    """One 2D-3D solve: its pose and the evidence behind it."""

    T_cam_world: np.ndarray | None
    matches: int = 0
    lifted: int = 0
    refined: int | None = None     # matches kept by the NCC re-measurement (render iterations)
    inliers: int = 0
    mean_confidence: float = 0.0
    uniformity: float = 0.0
    spread: float = 0.0
    covariance: np.ndarray | None = None
    reason: str | None = None


@dataclass(frozen=True)
class _Pipeline:
    """One feature pipeline of a session: its registry name, extractor and matcher."""

    name: str
    extractor: Any
    matcher: Any


@dataclass
class _Timer:
    ms: dict[str, float] = field(default_factory=dict)

    def add(self, stage: str, t0: float) -> None:
        self.ms[stage] = self.ms.get(stage, 0.0) + (time.perf_counter() - t0) * 1000.0


def scaled_intrinsics(K: np.ndarray, from_size: tuple[int, int], to_size: tuple[int, int]) -> np.ndarray:
    """K of an image resized from (w, h) to (w', h') (pixel centres at integers)."""
    return scale_intrinsics(K, to_size[0] / from_size[0], to_size[1] / from_size[1])


MAX_QUERY_PIXELS = 40_000_000


def query_camera(image: np.ndarray, K: np.ndarray | None, K_map: np.ndarray,
                 size_map: tuple[int, int]) -> tuple[np.ndarray, tuple[int, int]]:
    """(K [3,3], (w, h)) of a query image [H,W,3]: the given K, else the map's K,
    scaled when the query's size differs from the map's."""
    h, w = image.shape[:2]
    size_q = (w, h)
    if K is None:
        # A resized image of the map's camera keeps its aspect ratio; a portrait one
        # (an EXIF-rotated or cropped photo) is not that camera: scaling K would stretch it.
        if abs(np.log((w / h) / (size_map[0] / size_map[1]))) > np.log(1.1):
            raise InputError(f"query is {w}x{h} (EXIF orientation applied) but the map's camera is "
                             f"{size_map[0]}x{size_map[1]}: not the same aspect ratio, so the map's K does not fit",
                             hint="give this image's own intrinsics with --intrinsics, or un-rotate / un-crop it")
        K = K_map if size_q == size_map else scaled_intrinsics(K_map, size_map, size_q)
    return np.asarray(K, dtype=np.float64), size_q


def empty_result(query_name: str, K: np.ndarray, size_q: tuple[int, int], features: str,
                 **extra: Any) -> dict[str, Any]:
    """A locate result (schemas/locate_result.schema.json) that says "failed" until filled in."""
    return {"schema_version": SCHEMA_VERSION, "query": query_name, "status": "failed", "reason": None,
            "T_world_cam": None, "retrieved": [], "iterations": [], "image_size": list(size_q),
            "K": K.tolist(), "features": features, **extra}


class LocateSession:
    """Map + anchor library + feature pipeline, loaded once."""

    def __init__(self, map_dir: str | Path, config: LocateConfig | None = None):
        from gsmap.anchors.store import AnchorLibrary
        from gsmap.features import get_pipeline
        from gsmap.io.map_store import load_map

        self.config = config or LocateConfig()
        self.map_dir = Path(map_dir)
        t0 = time.perf_counter()
        self.map = load_map(self.map_dir)
        self.library = AnchorLibrary.load(self.map_dir)
        weights = Path(self.config.weights) if self.config.weights else None
        from gsmap.features.registry import resolve_name

        primary = resolve_name(self.config.features)   # canonical names (no aliases)
        names = [primary] + self._fallback_names(primary)
        self.pipelines = [_Pipeline(n, *get_pipeline(n, weights=weights, max_keypoints=self.config.max_keypoints))
                          for n in names]
        for pl in self.pipelines:  # without the anchors' features of its extractor nothing can be verified
            if pl.extractor.name not in self.library.extractors:
                raise InputError(f"pipeline {pl.name!r} needs {pl.extractor.name!r} anchor features, but "
                                 f"the anchor library has only {', '.join(self.library.extractors)}",
                                 self.map_dir / "anchors",
                                 hint=f"run `gsmap bake-anchors {self.map_dir} --features "
                                      f"{','.join(self.library.extractors + [pl.extractor.name])}`")
        cam = self.map.manifest["camera"]
        self.K_map = np.array(cam["K"], dtype=np.float64)
        self.size_map = (int(cam["width"]), int(cam["height"]))
        self.load_ms = (time.perf_counter() - t0) * 1000.0

    def _fallback_names(self, primary: str) -> list[str]:
        """The fallback pipelines of the config other than `primary`, "auto" resolved
        against the library."""
        from gsmap.features.registry import resolve_name

        fb = self.config.fallback.strip()
        if fb == "auto":
            names = [AUTO_FALLBACK] if "xfeat" in self.library.extractors else []
        else:
            names = [n.strip() for n in fb.split(",") if n.strip()]
        return [n for n in dict.fromkeys(resolve_name(n) for n in names) if n != primary]

    # -- pieces -----------------------------------------------------------------
    def _solve(self, pl: _Pipeline, fq, fr, depth: np.ndarray, K_r: np.ndarray, T_world_cam_r: np.ndarray,
               K_q: np.ndarray, size_q: tuple[int, int], timer: _Timer,
               init_T_cam_world: np.ndarray | None = None,
               grays: tuple[np.ndarray, np.ndarray] | None = None, guided: bool = False) -> _Estimate:
        """Match query features `fq` to reference features `fr` (anchor or render), lift
        the reference keypoints with its depth, PnP for the query pose. `grays` (query,
        render) marks a render iteration: the render keypoints are re-measured by NCC
        (refine.py), the refined matches used when enough are kept and they give a pose;
        with `guided` the matching is guided by position (guided.py)."""
        cfg = self.config
        t0 = time.perf_counter()
        if guided and grays is not None and fq.descriptors.dtype != np.uint8:
            from gsmap.reloc.guided import guided_match

            (hq, wq), (hr, wr) = grays[0].shape, grays[1].shape
            m = guided_match(fq, fr, cfg.render_match_radius_px, cfg.render_match_min_sim,
                             scale_render_to_query=(wq / wr, hq / hr))
        else:
            m = pl.matcher.match(fq, fr)
        timer.add("match", t0)
        est = _Estimate(None, matches=len(m.idx0))
        if len(m.idx0) < cfg.min_inliers:
            est.reason = f"only {len(m.idx0)} matches"
            return est
        est.mean_confidence = float(np.mean(m.confidence))
        kp_q, kp_r = fq.keypoints[m.idx0], fr.keypoints[m.idx1]
        if grays is not None and cfg.refine_search_px > 0:
            t0 = time.perf_counter()
            kp_ref, ok = self._refine(grays, kp_q, kp_r)
            est.refined = int(ok.sum())
            timer.add("refine", t0)
            # Where few matches have a well-defined correlation peak (blocky or edge-only
            # texture), the detector's own positions are the better evidence.
            if est.refined >= max(cfg.min_inliers, cfg.refine_min_kept * len(kp_q)):
                refined = self._lift_and_pnp(est, kp_q[ok], kp_ref[ok], depth, K_r, T_world_cam_r, K_q, size_q,
                                             timer, init_T_cam_world)
                if refined.T_cam_world is not None:
                    return refined
        return self._lift_and_pnp(est, kp_q, kp_r, depth, K_r, T_world_cam_r, K_q, size_q, timer, init_T_cam_world)

    def _lift_and_pnp(self, est: _Estimate, kp_q: np.ndarray, kp_r: np.ndarray, depth: np.ndarray,
                      K_r: np.ndarray, T_world_cam_r: np.ndarray, K_q: np.ndarray, size_q: tuple[int, int],
                      timer: _Timer, init_T_cam_world: np.ndarray | None) -> _Estimate:
        """Lift matched reference keypoints kp_r [n,2] with `depth`, PnP against the query
        keypoints kp_q [n,2]; a copy of `est` filled with the result."""
        from dataclasses import replace

        from gsmap.reloc.lifting import lift_keypoints
        from gsmap.reloc.pnp import estimate_pose_pnp

        cfg = self.config
        est = replace(est)
        p3d, valid = lift_keypoints(kp_r, depth, K_r, T_world_cam_r, window_px=cfg.lift_window_px)
        est.lifted = int(valid.sum())
        if est.lifted < cfg.min_inliers:
            est.reason = f"only {est.lifted} matches with valid map depth"
            return est
        p2d = kp_q[valid]
        t0 = time.perf_counter()
        res = estimate_pose_pnp(p2d, p3d[valid], K_q, size_q[0], size_q[1], max_error_px=cfg.ransac_px,
                                min_inliers=cfg.min_inliers, refine=True, init_T_cam_world=init_T_cam_world)
        timer.add("pnp", t0)
        if not res.success:
            est.reason = res.reason or "PnP failed"
            return est
        inl = p2d[res.inlier_mask]
        est.T_cam_world = res.T_cam_world
        est.inliers = int(res.num_inliers)
        est.covariance = res.covariance
        est.uniformity = keypoint_uniformity(inl, *size_q)
        est.spread = inlier_spread(inl, *size_q)
        return est

    def _refine(self, grays: tuple[np.ndarray, np.ndarray], kp_q: np.ndarray,
                kp_r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """NCC re-measurement of render keypoints kp_r [n,2] against query keypoints kp_q
        [n,2] (refine.py); a render of another size than the query (render_scale) is
        compared at the query's scale. Returns (kp_r [n,2], ok [n])."""
        import cv2

        from gsmap.reloc.refine import refine_matches_ncc

        cfg = self.config
        gray_q, gray_r = grays
        (hq, wq), (hr, wr) = gray_q.shape, gray_r.shape
        sx, sy = wq / wr, hq / hr
        if (hq, wq) != (hr, wr):
            gray_r = cv2.resize(gray_r, (wq, hq), interpolation=cv2.INTER_LINEAR)
        kp_rq = (kp_r + 0.5) * [sx, sy] - 0.5                  # pixel centres at integers
        ref, ok = refine_matches_ncc(gray_q, gray_r, kp_q, kp_rq, half=cfg.refine_patch_px,
                                     search=cfg.refine_search_px, min_ncc=cfg.refine_min_ncc)
        return (ref + 0.5) / [sx, sy] - 0.5, ok

    def _render(self, T_cam_world: np.ndarray, K_q: np.ndarray, size_q: tuple[int, int], timer: _Timer):
        from gsmap.anchors.render import render_static_rgbd

        s = self.config.render_scale
        size_r = (max(16, int(round(size_q[0] * s))), max(16, int(round(size_q[1] * s))))
        K_r = scaled_intrinsics(K_q, size_q, size_r) if size_r != size_q else K_q
        t0 = time.perf_counter()
        rgb, depth, _alpha = render_static_rgbd(self.map, K_r, T_cam_world, size_r[0], size_r[1])
        timer.add("render", t0)
        return rgb, depth, K_r

    def _check(self, est: _Estimate, size_q: tuple[int, int]) -> str | None:
        """Why this estimate must not be trusted (None if it can be)."""
        cfg = self.config
        if est.T_cam_world is None:
            return est.reason or "no pose"
        if est.inliers < cfg.min_inliers:
            return f"too few inliers ({est.inliers} < {cfg.min_inliers})"
        if est.lifted and est.inliers / est.lifted < cfg.min_inlier_ratio:
            return f"inlier ratio {est.inliers / est.lifted:.2f} below {cfg.min_inlier_ratio}"
        if est.spread < cfg.min_spread:
            return f"inliers poorly spread (cover {100 * est.spread:.1f}% of the image)"
        std = camera_centre_std(est.T_cam_world, est.covariance)
        if std is not None and std > cfg.max_pos_std_m:
            return f"position uncertainty {100 * std:.1f} cm too large"
        return None

    # -- the loop ---------------------------------------------------------------
    def locate(self, image: np.ndarray, *, K: np.ndarray | None = None, prior_xyz: np.ndarray | None = None,
               prior_radius: float | None = None, query_name: str = "query") -> dict[str, Any]:
        """Localize one image [H,W,3] float32 RGB in [0,1]. Returns the result dict
        (schemas/locate_result.schema.json); status "failed" says why."""
        timer = _Timer()
        t_start = time.perf_counter()
        K, size_q = query_camera(image, K, self.K_map, self.size_map)
        attempts = []
        for pl in self.pipelines:
            result = empty_result(query_name, K, size_q, pl.name)
            reason = self._attempt(pl, image, K, size_q, prior_xyz, prior_radius, result, timer)
            attempts.append({"features": pl.name, "status": "failed" if reason else "localized", "reason": reason})
            if reason is None:
                break
        if len(self.pipelines) > 1:
            result["attempts"] = attempts
        return self._finish(result, timer, t_start, reason=reason)

    def _attempt(self, pl: _Pipeline, image: np.ndarray, K: np.ndarray, size_q: tuple[int, int],
                 prior_xyz: np.ndarray | None, prior_radius: float | None, result: dict[str, Any],
                 timer: _Timer) -> str | None:
        """Steps 1-5 with one pipeline, filling `result`; returns why it failed (None = localized)."""
        cfg = self.config
        t0 = time.perf_counter()
        fq = pl.extractor.extract(image)
        timer.add("extract", t0)
        if len(fq.keypoints) < cfg.min_inliers:
            return f"only {len(fq.keypoints)} keypoints in the query"

        t0 = time.perf_counter()
        ex = pl.extractor.name if pl.extractor.name in self.library.extractors else None
        gd = self.library.global_descriptor(fq, extractor=ex)
        # Re-ranking by geometric verification needs the anchors' cached features of
        # this extractor (gsmap.anchors.rerank); without them, the VLAD order.
        rerank = cfg.rerank and ex is not None
        cands = self.library.retrieve(gd, cfg.topk, prior_xyz=prior_xyz, radius=prior_radius, extractor=ex,
                                      query_features=fq if rerank else None, K=K if rerank else None)
        timer.add("retrieval", t0)
        if not cands:
            return "no anchor within the prior radius"

        # Verify candidates: the one with most PnP inliers wins.
        best: _Estimate | None = None
        best_anchor = None
        for idx, score in cands:
            a = self.library.anchors[idx]
            t0 = time.perf_counter()
            fa = self.library.features(pl.extractor.name, a.name)
            depth_a = self.library.depth(a.name)
            timer.add("load_anchor", t0)
            est = self._solve(pl, fq, fa, depth_a, np.asarray(a.K), np.asarray(a.T_world_cam), K, size_q, timer)
            result["retrieved"].append({"anchor": a.name, "score": float(score), "matches": est.matches,
                                        "inliers": est.inliers, "note": est.reason})
            if est.T_cam_world is not None and (best is None or est.inliers > best.inliers):
                best, best_anchor = est, a.name
            if best is not None and best.inliers >= cfg.early_accept_inliers:
                break
        if best is None:
            notes = sorted({r["note"] or "no pose" for r in result["retrieved"]})
            return f"no retrieved anchor gave a pose ({'; '.join(notes)[:240]})"
        result["iterations"].append(self._row(0, f"anchor:{best_anchor}", best, None))

        # Render-and-refine.
        from gsmap.reloc.refine import to_gray

        gray_q = to_gray(image)
        T, current = best.T_cam_world, best
        converged = cfg.max_iters == 0   # single-shot: the anchor PnP is the answer
        refined: list[tuple[np.ndarray, _Estimate, tuple[float, float]]] = []
        for it in range(1, cfg.max_iters + 1):
            rgb, depth, K_r = self._render(T, K, size_q, timer)
            t0 = time.perf_counter()
            fr = pl.extractor.extract(rgb)
            timer.add("extract", t0)
            est = self._solve(pl, fq, fr, depth, K_r, invert_T(T), K, size_q, timer, init_T_cam_world=T,
                              grays=(gray_q, to_gray(rgb)),
                              # the first render may still be far off; later ones are close
                              guided=it >= 2 and cfg.render_match_radius_px > 0)
            if est.T_cam_world is None:
                result["iterations"].append(self._row(it, "render", est, None))
                break  # keep what the earlier iterations found; it is checked below
            delta = pose_delta(est.T_cam_world, T)
            result["iterations"].append(self._row(it, "render", est, delta))
            refined.append((est.T_cam_world, est, delta))
            T, current = est.T_cam_world, est
            if delta[0] <= cfg.tol_cm / 100.0 and delta[1] <= cfg.tol_deg:
                converged = True
                break
            # Moving further away twice in a row: the loop diverges; stop rendering.
            if len(refined) >= 3 and refined[-1][2][0] > refined[-2][2][0] > refined[-3][2][0]:
                break

        reason = None
        if not converged:
            if not refined and cfg.max_iters > 0:
                reason = "render-and-refine found no consistent pose"
            elif refined:
                last_move = refined[-1][2][0]
                if last_move > cfg.max_jump_m:
                    reason = (f"unstable: not converged after {len(refined)} iterations, the last one moved "
                              f"the camera by {100 * last_move:.1f} cm")
                else:
                    # Not within tolerance yet but settled: the best-supported iterate.
                    T, current, _ = max(refined, key=lambda r: r[1].inliers)
        if reason is None:
            reason = self._check(current, size_q)
        result["converged"] = converged
        if reason is not None:
            return reason
        T_world_cam = invert_T(T)
        result.update({
            "status": "localized",
            "T_world_cam": T_world_cam.tolist(),
            "quaternion_wxyz": rotmat_to_quat(T_world_cam[:3, :3]).tolist(),
            "translation": T_world_cam[:3, 3].tolist(),
            "camera_centre": T_world_cam[:3, 3].tolist(),
            "inliers": current.inliers,
            "covariance": current.covariance.tolist() if current.covariance is not None else None,
            "position_std_m": camera_centre_std(T, current.covariance),
        })
        return None

    @staticmethod
    def _row(it: int, source: str, est: _Estimate, delta: tuple[float, float] | None) -> dict[str, Any]:
        return {"iter": it, "source": source, "matches": est.matches, "refined": est.refined, "lifted": est.lifted,
                "inliers": est.inliers, "mean_confidence": round(est.mean_confidence, 4),
                "uniformity": round(est.uniformity, 4), "spread": round(est.spread, 4),
                "delta_t_m": None if delta is None else delta[0],
                "delta_r_deg": None if delta is None else delta[1], "note": est.reason}

    def _finish(self, result: dict, timer: _Timer, t_start: float, reason: str | None) -> dict:
        if reason is not None:
            result["status"] = "failed"
            result["reason"] = reason
            result["T_world_cam"] = None
        timer.ms["total"] = (time.perf_counter() - t_start) * 1000.0
        result["timings_ms"] = {k: round(v, 2) for k, v in timer.ms.items()}
        result["num_iterations"] = max(0, len(result["iterations"]) - 1)
        return result


def locate(map_dir: str | Path, query_path: str | Path, config: LocateConfig | None = None, *,
           K: np.ndarray | None = None, prior_xyz: np.ndarray | None = None,
           prior_radius: float | None = None) -> dict[str, Any]:
    """Library entry of `gsmap locate`: load the map, localize one image file."""
    from gsmap.io.images import image_size, read_rgb

    query_path = Path(query_path)
    w, h = image_size(query_path)        # from the header: a huge image is refused before it is decoded
    if min(w, h) < 16:
        raise InputError(f"image too small ({w}x{h}) to localize", query_path)
    if w * h > MAX_QUERY_PIXELS:
        raise InputError(f"image too large ({w}x{h}); resize it below 40 Mpx", query_path)
    image = read_rgb(query_path)
    session = LocateSession(map_dir, config)
    try:
        res = session.locate(image, K=K, prior_xyz=prior_xyz, prior_radius=prior_radius, query_name=str(query_path))
    except InputError as e:
        if e.path is None:
            raise InputError(e.problem, query_path, e.hint) from None
        raise
    res["timings_ms"]["load"] = round(session.load_ms, 2)
    return res
