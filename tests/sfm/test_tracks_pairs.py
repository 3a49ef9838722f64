"""Tracks from pairwise matches; pairs from pose proximity; the hloc pairs file."""
from __future__ import annotations

import numpy as np
import pytest

from gsmap.errors import InputError
from gsmap.geometry import make_T, so3_exp
from gsmap.sfm.pairs import pairs_from_poses, read_pairs, write_pairs
from gsmap.sfm.tracks import build_tracks


def _tracks_as_sets(pt, im, kp):
    return sorted(sorted(zip(im[pt == p].tolist(), kp[pt == p].tolist())) for p in np.unique(pt))


def test_chains_of_matches_join_into_one_track():
    m = [(0, 1, np.array([0, 1, 2]), np.array([5, 6, 7])),
         (1, 2, np.array([5, 6]), np.array([0, 1])),
         (0, 2, np.array([3]), np.array([3]))]
    tracks = _tracks_as_sets(*build_tracks([4, 8, 4], m))
    assert tracks == [[(0, 0), (1, 5), (2, 0)], [(0, 1), (1, 6), (2, 1)], [(0, 2), (1, 7)], [(0, 3), (2, 3)]]


def test_track_with_two_keypoints_of_one_image_is_dropped():
    # 0:0 - 1:0 - 2:0 - 0:1 : image 0 twice in one component
    m = [(0, 1, np.array([0]), np.array([0])), (1, 2, np.array([0]), np.array([0])),
         (0, 2, np.array([1]), np.array([0])), (0, 1, np.array([2]), np.array([3]))]
    tracks = _tracks_as_sets(*build_tracks([3, 4, 1], m))
    assert tracks == [[(0, 2), (1, 3)]]


def test_no_matches_gives_no_tracks():
    pt, im, kp = build_tracks([10, 10], [])
    assert len(pt) == len(im) == len(kp) == 0


def _T(x, yaw_deg):
    return make_T(so3_exp(np.array([0.0, np.radians(yaw_deg), 0.0])), np.array([x, 0.0, 0.0]))


def test_pairs_respect_distance_angle_and_count():
    T = np.array([_T(0, 0), _T(1, 0), _T(2, 0), _T(30, 0), _T(1.5, 90), _T(1.02, 0)])
    pairs = pairs_from_poses(T, max_dist=5.0, max_angle_deg=30.0, min_dist=0.05, per_image=8)
    assert (0, 3) not in pairs and (1, 3) not in pairs          # 30 m away
    assert all(4 not in p for p in pairs)                        # looks 90 deg away
    assert (1, 5) not in pairs                                   # 2 cm apart: no parallax
    assert {(0, 1), (0, 2), (1, 2), (0, 5), (2, 5)} <= set(pairs)
    one = pairs_from_poses(T, max_dist=5.0, max_angle_deg=30.0, per_image=1)
    assert all(i < j for i, j in one) and len(one) <= len(T)


def test_pairs_file_round_trip(tmp_path):
    names = ["a.png", "b.png", "c.png"]
    p = write_pairs(tmp_path / "pairs.txt", names, [(0, 1), (1, 2)])
    assert p.read_text() == "a.png b.png\nb.png c.png\n"
    assert read_pairs(p) == [("a.png", "b.png"), ("b.png", "c.png")]
    (tmp_path / "bad.txt").write_text("a.png b.png c.png\n")
    with pytest.raises(InputError, match="line 1"):
        read_pairs(tmp_path / "bad.txt")
