"""The render-and-refine loop's stop rule and failure decisions, with the map,
anchors and matcher replaced by scripted stand-ins (no rendering needed)."""
import json
from pathlib import Path
from types import SimpleNamespace

import jsonschema
import numpy as np
import pytest

from gsmap.geometry import invert_T, make_T
from gsmap.reloc.config import LocateConfig
from gsmap.reloc.locate import LocateSession, _Estimate, _Pipeline

ROOT = Path(__file__).resolve().parents[2]
SCHEMA = json.loads((ROOT / "schemas" / "locate_result.schema.json").read_text())
W, H = 400, 200
K = np.array([[300.0, 0, 199.5], [0, 300.0, 99.5], [0, 0, 1]])


def T_at(x: float) -> np.ndarray:
    """T_cam_world of a camera at world position (x, 0, 0)."""
    return invert_T(make_T(np.eye(3), [x, 0.0, 0.0]))


def good(x: float, inliers: int = 200) -> _Estimate:
    return _Estimate(T_at(x), matches=300, lifted=250, inliers=inliers, mean_confidence=0.9, uniformity=0.8,
                     spread=0.5, covariance=np.eye(6) * 1e-6)


class ScriptedSession(LocateSession):
    """LocateSession whose solves return a scripted list of estimates: the first
    for the anchor, the rest for successive renders."""

    def __init__(self, script, config=None):
        self.config = config or LocateConfig()
        self.script = list(script)
        self.renders = 0
        self.retrieve_calls = []
        kp = np.random.default_rng(0).uniform([0, 0], [W, H], size=(500, 2)).astype(np.float32)
        feats = SimpleNamespace(keypoints=kp)
        self.extracted = []  # names of the pipelines whose extractor ran on the query

        def extractor(name):
            return SimpleNamespace(name=name, extract=lambda img: self.extracted.append(name) or feats)

        names = [self.config.features] + [n for n in self.config.fallback.split(",") if n and n != "auto"]
        self.pipelines = [_Pipeline(n, extractor(n), None) for n in names]
        anchor = SimpleNamespace(name="a0", K=K, T_world_cam=np.eye(4))
        self.library = SimpleNamespace(
            anchors=[anchor], extractors=names, global_descriptor=lambda f, extractor=None: np.zeros(4),
            retrieve=self._retrieve,
            features=lambda ex, name: feats, depth=lambda name: np.ones((H, W), np.float32))
        self.K_map, self.size_map = K, (W, H)

    def _retrieve(self, gd, k, prior_xyz=None, radius=None, extractor=None, *, query_features=None, K=None):
        self.retrieve_calls.append({"query_features": query_features, "K": K})
        return [(0, 0.9)]

    def _solve(self, *args, **kwargs):
        return self.script.pop(0)

    def _render(self, T, K_q, size_q, timer):
        self.renders += 1
        return np.zeros((H, W, 3), np.float32), np.ones((H, W), np.float32), K_q


def run(script, **cfg):
    s = ScriptedSession(script, LocateConfig(**cfg))
    res = s.locate(np.zeros((H, W, 3), np.float32))
    jsonschema.validate(res, SCHEMA)
    return s, res


def test_stops_when_pose_moves_less_than_tolerance():
    s, res = run([good(0.30), good(0.10), good(0.085), good(0.0805), good(0.5)])   # tol 1 cm
    assert res["status"] == "localized" and res["converged"]
    assert s.renders == 3 and res["num_iterations"] == 3
    np.testing.assert_allclose(np.array(res["T_world_cam"])[:3, 3], [0.0805, 0, 0], atol=1e-9)
    deltas = [r["delta_t_m"] for r in res["iterations"][1:]]
    np.testing.assert_allclose(deltas, [0.20, 0.015, 0.0045], atol=1e-9)


def test_max_iters_bounds_the_loop_and_settled_result_is_kept():
    script = [good(0.0)] + [good(0.003 * (i % 2), inliers=100 + i) for i in range(1, 8)]
    s, res = run(script, max_iters=4, tol_cm=0.1)
    assert s.renders == 4 and not res["converged"]
    assert res["status"] == "localized"          # settled within max_jump_m
    assert res["inliers"] == 104                 # the best-supported iterate


def test_diverging_loop_fails_instead_of_returning_a_pose():
    s, res = run([good(0.0), good(0.02), good(0.06), good(0.16), good(0.40)], max_iters=10)
    assert s.renders == 3                        # stopped after moving further away twice
    assert res["status"] == "failed" and "unstable" in res["reason"]
    assert res["T_world_cam"] is None


def test_single_shot_returns_the_anchor_pnp():
    s, res = run([good(0.25)], max_iters=0)
    assert s.renders == 0 and res["status"] == "localized"
    np.testing.assert_allclose(np.array(res["T_world_cam"])[:3, 3], [0.25, 0, 0])


@pytest.mark.parametrize("est, why", [
    (_Estimate(T_at(0.0), matches=300, lifted=250, inliers=12, spread=0.5, covariance=np.eye(6) * 1e-6),
     "too few inliers"),
    (_Estimate(T_at(0.0), matches=300, lifted=250, inliers=200, spread=0.01, covariance=np.eye(6) * 1e-6),
     "poorly spread"),
    (_Estimate(T_at(0.0), matches=300, lifted=250, inliers=200, spread=0.5, covariance=np.eye(6) * 1.0),
     "uncertainty"),
    (_Estimate(T_at(0.0), matches=900, lifted=900, inliers=60, spread=0.5, covariance=np.eye(6) * 1e-6),
     "inlier ratio"),
])
def test_weak_evidence_is_reported_as_failed(est, why):
    _, res = run([est], max_iters=0)
    assert res["status"] == "failed" and why in res["reason"]


def test_no_anchor_pose_says_why():
    _, res = run([_Estimate(None, matches=3, reason="only 3 matches")])
    assert res["status"] == "failed" and "only 3 matches" in res["reason"]


def test_retrieval_is_reranked_with_the_query_features_unless_turned_off():
    s, res = run([good(0.0), good(0.0)])
    call = s.retrieve_calls[0]
    assert call["query_features"] is not None and call["K"] is not None
    s, res = run([good(0.0), good(0.0)], rerank=False)
    assert s.retrieve_calls[0] == {"query_features": None, "K": None}


def test_fallback_pipeline_runs_only_when_the_first_fails():
    weak = _Estimate(None, matches=12, reason="only 12 matches")
    s, res = run([weak, good(0.10), good(0.1004)], features="first", fallback="second")
    assert res["status"] == "localized" and res["features"] == "second"
    assert [a["features"] for a in res["attempts"]] == ["first", "second"]
    assert res["attempts"][0]["status"] == "failed" and "only 12 matches" in res["attempts"][0]["reason"]
    assert res["attempts"][1] == {"features": "second", "status": "localized", "reason": None}
    assert s.extracted == ["first", "second", "second"]  # the query twice, then one render (converged)
    # the reported rows are the fallback's own
    assert res["iterations"][0]["source"] == "anchor:a0" and res["retrieved"][0]["matches"] == 300

    s, res = run([good(0.10), good(0.1004)], features="first", fallback="second")
    assert res["status"] == "localized" and res["features"] == "first"
    assert [a["features"] for a in res["attempts"]] == ["first"] and "second" not in s.extracted


def test_every_pipeline_failing_reports_the_last_reason_and_all_attempts():
    weak = _Estimate(None, matches=12, reason="only 12 matches")
    s, res = run([weak, _Estimate(None, matches=5, reason="only 5 matches")], features="first", fallback="second")
    assert res["status"] == "failed" and res["T_world_cam"] is None
    assert "only 5 matches" in res["reason"]
    assert [a["status"] for a in res["attempts"]] == ["failed", "failed"]
    _, res = run([weak])
    assert res["status"] == "failed" and "attempts" not in res   # no fallback configured: the plain result
