"""The `sfm` localization method: what an hloc user runs, against the triangulated model.

    session = SfmSession(points_dir, LocateConfig())
    result = session.locate(image)            # same result dict as LocateSession.locate

Per query: local features (the model's extractor); global retrieval over the
mapping images (VLAD on the model's own local descriptors, codebook fitted on
the mapping images at load; optionally restricted by a prior position); the
query matched to each of the top-k images; every match whose mapping keypoint
belongs to a 3D point gives a 2D-3D correspondence (pooled over the retrieved
images, as hloc's localize_sfm does); one pycolmap PnP (LO-RANSAC + refinement)
through gsmap.reloc.pnp. No rendering, no iterations. The same failure checks
as `locate` (inliers, inlier ratio, spread, covariance) decide "failed".
"""
from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from gsmap.errors import InputError
from gsmap.geometry import invert_T, rotmat_to_quat
from gsmap.reloc.config import LocateConfig

VLAD_CLUSTERS = 32


def resolve_points_dir(path: str | Path) -> Path:
    """A points folder, or a map folder holding one under points/."""
    p = Path(path)
    for cand in (p, p / "points"):
        if (cand / "sparse").is_dir() or (cand / "images.bin").is_file() or (cand / "images.txt").is_file():
            return cand
    raise InputError("no triangulated model here (expected POINTS/sparse or MAP/points/sparse)", p,
                     "run `gsmap triangulate DRIVE -o POINTS` and pass --points POINTS")


class SfmSession:
    """Triangulated model + mapping features + retrieval index + feature pipeline, loaded once."""

    def __init__(self, points_dir: str | Path, config: LocateConfig | None = None):
        from gsmap.anchors.vlad import VladCodebook, fit_codebook, vlad
        from gsmap.features import get_pipeline, load_features_h5, resolve_name
        from gsmap.sfm.model import load_point_map

        t0 = time.perf_counter()
        self.config = config or LocateConfig()
        self.points_dir = resolve_points_dir(points_dir)
        self.model = load_point_map(self.points_dir)
        weights = Path(self.config.weights) if self.config.weights else None
        self.extractor, self.matcher = get_pipeline(self.config.features, weights=weights,
                                                    max_keypoints=self.config.max_keypoints)
        ex = self.model.extractor
        if self.extractor.name != ex:
            raise InputError(f"the model was triangulated with {ex!r} features, the query pipeline "
                             f"{resolve_name(self.config.features)!r} extracts {self.extractor.name!r}",
                             self.points_dir, f"use --features with the {ex!r} extractor or re-triangulate")
        h5 = self.points_dir / "features" / f"{ex}.h5"
        self.features = [load_features_h5(h5, n) for n in self.model.names]
        for name, f, p in zip(self.model.names, self.features, self.model.point_of_keypoint):
            if len(f) != len(p):
                raise InputError(f"image {name!r}: {len(f)} keypoints in the features but {len(p)} in the model",
                                 h5, "re-run `gsmap triangulate --overwrite`")
        self.K_map = self.model.K
        self.size_map = (self.model.width, self.model.height)
        self.centres = self.model.T_world_cam[:, :3, 3]
        n_desc = sum(len(f) for f in self.features)
        if n_desc == 0:
            raise InputError("the mapping images have no features", h5)
        # faiss wants about 40 training points per centroid
        k = int(min(VLAD_CLUSTERS, max(1, n_desc // 40)))
        self.codebook: VladCodebook = fit_codebook([f.descriptors for f in self.features], k=k)
        self.global_desc = np.stack([vlad(f.descriptors, self.codebook) for f in self.features])
        self._vlad = vlad
        self.load_ms = (time.perf_counter() - t0) * 1000.0

    def retrieve(self, fq, k: int, prior_xyz=None, radius: float | None = None) -> list[tuple[int, float]]:
        """Top-k mapping images [(index, cosine score)], best first; with a prior, only
        images whose camera centre lies within `radius` metres of it."""
        g = self._vlad(fq.descriptors, self.codebook)
        scores = self.global_desc @ g
        ids = np.arange(len(scores))
        if prior_xyz is not None:
            r = float(radius) if radius is not None else 50.0
            ids = ids[np.linalg.norm(self.centres - np.asarray(prior_xyz, np.float64)[:3], axis=1) <= r]
        ids = ids[np.argsort(-scores[ids], kind="stable")][: max(1, int(k))]
        return [(int(i), float(scores[i])) for i in ids]

    def locate(self, image: np.ndarray, *, K: np.ndarray | None = None, prior_xyz: np.ndarray | None = None,
               prior_radius: float | None = None, query_name: str = "query") -> dict[str, Any]:
        """Localize one image [H,W,3] float32 RGB in [0,1]; the result dict of
        schemas/locate_result.schema.json (one "iteration": the single PnP)."""
        from gsmap.reloc.locate import (_Timer, camera_centre_std, empty_result, inlier_spread,
                                        keypoint_uniformity, query_camera)
        from gsmap.reloc.pnp import estimate_pose_pnp

        cfg = self.config
        timer = _Timer()
        t_start = time.perf_counter()
        K, size_q = query_camera(image, K, self.K_map, self.size_map)
        w, h = size_q
        result = empty_result(query_name, K, size_q, cfg.features, method="sfm")

        def finish(reason: str | None) -> dict[str, Any]:
            if reason is not None:
                result.update(status="failed", reason=reason, T_world_cam=None)
            timer.ms["total"] = (time.perf_counter() - t_start) * 1000.0
            result["timings_ms"] = {k: round(v, 2) for k, v in timer.ms.items()}
            result["num_iterations"] = 0
            result["converged"] = reason is None
            return result

        t0 = time.perf_counter()
        fq = self.extractor.extract(image)
        timer.add("extract", t0)
        if len(fq) < cfg.min_inliers:
            return finish(f"only {len(fq)} keypoints in the query")
        t0 = time.perf_counter()
        cands = self.retrieve(fq, cfg.topk, prior_xyz, prior_radius)
        timer.add("retrieval", t0)
        if not cands:
            return finish("no mapping image within the prior radius")

        q_idx, p_idx, src, conf = [], [], [], []
        n_matches = 0
        for rank, (i, score) in enumerate(cands):
            t0 = time.perf_counter()
            m = self.matcher.match(fq, self.features[i])
            timer.add("match", t0)
            n_matches += len(m)
            pid = self.model.point_of_keypoint[i][m.idx1]
            has = pid >= 0
            q_idx.append(m.idx0[has])
            p_idx.append(pid[has])
            src.append(np.full(int(has.sum()), rank))
            conf.append(m.confidence[has])
            result["retrieved"].append({"anchor": self.model.names[i], "score": score, "matches": int(len(m)),
                                        "inliers": 0, "with_3d": int(has.sum())})
        q_idx, p_idx, src, conf = (np.concatenate(a) for a in (q_idx, p_idx, src, conf))
        # one correspondence per (query keypoint, 3D point), as hloc pools them
        _, first = np.unique(q_idx * (len(self.model.xyz) + 1) + p_idx, return_index=True)
        q_idx, p_idx, src, conf = q_idx[first], p_idx[first], src[first], conf[first]
        row = {"iter": 0, "source": "sfm:" + ",".join(r["anchor"] for r in result["retrieved"]),
               "matches": int(n_matches), "lifted": int(len(q_idx)), "inliers": 0,
               "mean_confidence": round(float(conf.mean()), 4) if len(conf) else 0.0, "uniformity": 0.0,
               "spread": 0.0, "delta_t_m": None, "delta_r_deg": None, "note": None}
        result["iterations"].append(row)
        if len(q_idx) < cfg.min_inliers:
            row["note"] = f"only {len(q_idx)} 2D-3D correspondences"
            return finish(f"only {len(q_idx)} 2D-3D correspondences from the retrieved images")

        p2d = fq.keypoints[q_idx].astype(np.float64)
        p3d = self.model.xyz[p_idx]
        t0 = time.perf_counter()
        res = estimate_pose_pnp(p2d, p3d, K, w, h, max_error_px=cfg.ransac_px, min_inliers=cfg.min_inliers,
                                refine=True)
        timer.add("pnp", t0)
        for r, entry in enumerate(result["retrieved"]):
            entry["inliers"] = int(np.sum(res.inlier_mask & (src == r)))
        if not res.success:
            row["note"] = res.reason
            return finish(res.reason or "PnP failed")
        inl = p2d[res.inlier_mask]
        row.update(inliers=int(res.num_inliers), uniformity=round(keypoint_uniformity(inl, w, h), 4),
                   spread=round(inlier_spread(inl, w, h), 4))
        reason = None
        if res.num_inliers / len(q_idx) < cfg.min_inlier_ratio:
            reason = f"inlier ratio {res.num_inliers / len(q_idx):.2f} below {cfg.min_inlier_ratio}"
        elif row["spread"] < cfg.min_spread:
            reason = f"inliers poorly spread (cover {100 * row['spread']:.1f}% of the image)"
        std = camera_centre_std(res.T_cam_world, res.covariance)
        if reason is None and std is not None and std > cfg.max_pos_std_m:
            reason = f"position uncertainty {100 * std:.1f} cm too large"
        if reason is not None:
            return finish(reason)
        T_world_cam = invert_T(res.T_cam_world)
        result.update({
            "status": "localized", "T_world_cam": T_world_cam.tolist(),
            "quaternion_wxyz": rotmat_to_quat(T_world_cam[:3, :3]).tolist(),
            "translation": T_world_cam[:3, 3].tolist(), "camera_centre": T_world_cam[:3, 3].tolist(),
            "inliers": int(res.num_inliers),
            "covariance": res.covariance.tolist() if res.covariance is not None else None,
            "position_std_m": std,
        })
        return finish(None)
