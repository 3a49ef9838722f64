"""Geometric re-ranking of a VLAD shortlist: the matcher against a brute-force
reference, the viewpoint order, and on a baked tiny map a shortlist whose VLAD
order is wrong, fixed by verification with the cached local features."""
import numpy as np
import pytest

from gsmap.anchors.rerank import RerankConfig, mutual_ratio_matches, rerank, strongest, viewpoint_order
from gsmap.geometry import make_T

from anchor_fixtures import H, K, W, make_map


def reference_matches(q, c, ratio):
    """Loop over query rows: nearest and second nearest by L2, ratio test, mutual check."""
    d = np.linalg.norm(q[:, None].astype(np.float64) - c[None].astype(np.float64), axis=2)
    out = []
    for i in range(len(q)):
        o = np.argsort(d[i], kind="stable")
        j = o[0]
        if d[i, j] < ratio * d[i, o[1]] and np.argmin(d[:, j]) == i:
            out.append((i, j))
    return out


def test_matches_equal_a_brute_force_reference():
    rng = np.random.default_rng(0)
    q = rng.normal(size=(40, 16)).astype(np.float32)
    # candidates of different sizes (padding inside the matcher): some hold noisy copies of query rows
    cands = []
    for n, planted in ((25, 10), (7, 0), (60, 30)):
        c = rng.normal(size=(n, 16)).astype(np.float32)
        rows = rng.choice(40, planted, replace=False)
        c[:planted] = q[rows] + 0.05 * rng.normal(size=(planted, 16))
        cands.append(c)
    got = mutual_ratio_matches(q, cands, ratio=0.8)
    assert len(got) == 3
    for (iq, ic), c in zip(got, cands):
        assert sorted(zip(iq.tolist(), ic.tolist())) == reference_matches(q, c, 0.8)
    assert len(got[0][0]) >= 9 and len(got[2][0]) >= 28   # the planted copies are found


def test_ratio_test_rejects_ambiguous_and_mutual_check_one_to_one():
    q = np.eye(4, dtype=np.float32)
    # two candidate points equally close to query row 0 (ambiguous): no match for it; rows 1, 2 unique
    c = np.stack([q[0] + [0, 0.1, 0, 0], q[0] - [0, 0.1, 0, 0], q[1], q[2]]).astype(np.float32)
    iq, ic = mutual_ratio_matches(q, [c], ratio=0.8)[0]
    assert iq.tolist() == [1, 2] and ic.tolist() == [2, 3]
    # two query rows nearest to one candidate point: only the closer one keeps it
    q2 = np.array([[1, 0], [0.9, 0.1], [0, 1]], np.float32)
    c2 = np.array([[1, 0], [0, 1], [-5, -5]], np.float32)
    iq, ic = mutual_ratio_matches(q2, [c2], ratio=0.95)[0]
    assert list(zip(iq.tolist(), ic.tolist())) == [(0, 0), (2, 1)]
    # a candidate with fewer than two points, or no query points: no matches, no error
    assert [len(m[0]) for m in mutual_ratio_matches(q, [c[:1], c], 0.8)] == [0, 2]
    assert len(mutual_ratio_matches(q[:0], [c], 0.8)[0][0]) == 0


def test_binary_descriptors_match_by_hamming():
    rng = np.random.default_rng(3)
    q = rng.integers(0, 256, (20, 32), dtype=np.uint8)
    c = np.concatenate([q[:10], rng.integers(0, 256, (15, 32), dtype=np.uint8)])
    iq, ic = mutual_ratio_matches(q, [c], 0.8)[0]
    assert set(zip(iq.tolist(), ic.tolist())) >= {(i, i) for i in range(10)}


def test_viewpoint_order_by_distance_then_heading():
    def cam(x, z, yaw_deg):
        a = np.radians(yaw_deg)   # rotation about y (up is -y): optical axis (sin a, 0, cos a)
        R = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
        return make_T(R, [x, 0.0, z])

    anchors = [cam(0, 0, 0), cam(0, 4, 0), cam(0, 4, 10), cam(1.5, 4, 0), cam(0, 8, 0), cam(0, 4.2, 90)]
    centres = np.array([T[:3, 3] for T in anchors])
    axes = np.array([T[:3, 2] for T in anchors])
    q = cam(0.2, 4.5, 3)
    order = viewpoint_order(q, centres, axes, np.arange(6), max_heading_deg=20.0)
    # anchor 5 is nearest but looks 87 deg away: dropped; 1 and 2 share a position, 1 is closer in heading
    assert order.tolist() == [1, 2, 3, 4, 0]
    assert viewpoint_order(q, centres, axes, np.array([4, 0]), 20.0).tolist() == [4, 0]


def test_strongest_keeps_the_best_scores_in_their_order():
    from gsmap.features import Features

    f = Features(np.arange(10.0).repeat(2).reshape(10, 2), np.eye(10, dtype=np.float32),
                 np.array([5, 1, 9, 3, 7, 0, 8, 2, 6, 4], np.float32), (W, H))
    s = strongest(f, 3)
    assert s.scores.tolist() == [9, 7, 8] and s.keypoints[:, 0].tolist() == [2, 4, 6]
    assert strongest(f, 50) is f


# ----------------------------------------------------------------------------- on a baked library

@pytest.fixture(scope="module")
def corridor(tmp_path_factory):
    from gsmap.anchors.bake import bake_anchors
    from gsmap.anchors.config import AnchorConfig
    from gsmap.anchors.store import AnchorLibrary

    m = make_map(tmp_path_factory.mktemp("rerank") / "MAP")
    bake_anchors(m, AnchorConfig(spacing=2.0, max_yaw=15.0, lateral=(0.0,), yaw=(0.0,), backend="cpu",
                                 vlad_k=8, max_keypoints=512))
    return AnchorLibrary.load(m)


def query_at(lib, x, z):
    """SIFT features of a render of the map from (x, 0, z), looking down the corridor."""
    from gsmap.anchors.render import render_static_rgbd
    from gsmap.features import get_pipeline
    from gsmap.geometry import invert_T
    from gsmap.io.map_store import load_map

    T = make_T(np.eye(3), [x, 0.0, z])
    rgb, _, _ = render_static_rgbd(load_map(lib.map_dir), K, invert_T(T), W, H, backend="cpu")
    ex, _ = get_pipeline("sift+nn", max_keypoints=512)
    return ex.extract(rgb), T


def by_z(lib, z):
    return next(i for i, a in enumerate(lib.anchors) if abs(a.centre[2] - z) < 1e-6)


def test_verification_fixes_a_wrong_vlad_order(corridor):
    lib = corridor
    fq, T = query_at(lib, 0.4, 6.3)
    near = by_z(lib, 6.0)
    # VLAD (here: a deliberately wrong order) puts far anchors first, the nearest one last
    shortlist = [(by_z(lib, z), s) for z, s in ((0.0, 0.9), (10.0, 0.8), (2.0, 0.7), (8.0, 0.6), (6.0, 0.1))]
    r = rerank(lib, fq, shortlist, 3, extractor="sift", K_q=K)
    assert r.method == "pose" and r.pose_inliers >= 10
    assert np.linalg.norm(r.T_world_cam[:3, 3] - T[:3, 3]) < 0.3
    assert r.ids[0] == near and r.ids[1] == by_z(lib, 8.0)
    assert r.matches[near] > r.matches[by_z(lib, 0.0)]


def test_without_a_trusted_pose_the_order_is_by_matches(corridor):
    lib = corridor
    fq, _ = query_at(lib, 0.0, 6.1)
    shortlist = [(by_z(lib, z), 0.5) for z in (0.0, 2.0, 10.0, 6.0)]
    r = rerank(lib, fq, shortlist, 4, extractor="sift", K_q=K, cfg=RerankConfig(min_inliers=10 ** 6))
    assert r.method == "matches" and r.T_world_cam is None
    assert sorted(r.ids) == sorted(i for i, _ in shortlist)
    assert [r.matches[i] for i in r.ids] == sorted(r.matches.values(), reverse=True)
    assert r.ids[0] == by_z(lib, 6.0)


def test_library_retrieve_with_features_reranks_and_keeps_the_prior(corridor):
    lib = corridor
    fq, T = query_at(lib, -0.3, 3.8)
    g = lib.global_descriptor(fq)
    top = lib.retrieve(g, 3, query_features=fq)
    assert top[0][0] == by_z(lib, 4.0)
    assert all(s == pytest.approx(float(lib._index(lib.default_descriptor)["vectors"][i] @ g), abs=1e-5) for i, s in top)
    prior = np.array([0.0, 0.0, 10.0])
    top = lib.retrieve(g, 3, prior_xyz=prior, radius=2.5, query_features=fq)
    assert top and all(np.linalg.norm(lib.anchors[i].centre - prior) <= 2.5 for i, _ in top)
    assert lib.retrieve(g, 3, prior_xyz=[500.0, 0, 0], radius=2.0, query_features=fq) == []


def test_features_of_another_extractor_are_refused(corridor):
    from gsmap.errors import InputError
    from gsmap.features import Features

    lib = corridor
    other = Features(np.zeros((20, 2), np.float32), np.ones((20, 64), np.float32), np.ones(20, np.float32), (W, H))
    with pytest.raises(InputError, match="query descriptors are 64-d but the anchors' 'sift' features are 128-d"):
        rerank(lib, other, [(0, 0.5), (1, 0.4)], 2, extractor="sift", K_q=K)


def test_a_query_without_keypoints_keeps_the_vlad_order(corridor):
    from gsmap.features import Features

    lib = corridor
    none = Features(np.zeros((0, 2), np.float32), np.zeros((0, 128), np.float32), np.zeros(0, np.float32), (W, H))
    shortlist = [(3, 0.9), (0, 0.8), (5, 0.7)]
    r = rerank(lib, none, shortlist, 2, extractor="sift", K_q=K)
    assert r.method == "matches" and r.ids == [3, 0] and set(r.matches.values()) == {0}
