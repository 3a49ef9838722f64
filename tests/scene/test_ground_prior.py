"""Road-plane prior for LiDAR-free builds: the plane under each camera is found
among outliers, and the seeded points lie on it in front of the camera."""
from types import SimpleNamespace

import numpy as np

from gsmap.scene.ground_prior import fit_camera_planes, fit_ground_plane, ground_prior_points, over_the_road


def test_plane_found_among_outliers():
    rng = np.random.default_rng(0)
    x, z = rng.uniform(-8, 8, 200), rng.uniform(3, 30, 200)
    road = np.c_[x, 1.6 + 0.01 * x - 0.02 * z + rng.normal(0, 0.02, 200), z]
    clutter = np.c_[rng.uniform(-8, 8, 120), rng.uniform(0.5, 3.5, 120), rng.uniform(3, 30, 120)]
    a, b, c = fit_ground_plane(np.concatenate([road, clutter]), rng)
    np.testing.assert_allclose([a, b, c], [0.01, -0.02, 1.6], atol=0.01)
    assert fit_ground_plane(clutter[:5], rng) is None        # too few to trust


def test_seeded_points_lie_on_the_road_in_front_of_each_camera():
    rng = np.random.default_rng(1)
    # Two cameras 1.65 m over the plane world z = 0, looking along world +x (camera y = world -z).
    R = np.array([[0.0, 0, 1], [-1, 0, 0], [0, -1, 0]])
    frames = []
    for x0 in (0.0, 5.0):
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, [x0, 0.0, 1.65]
        frames.append(SimpleNamespace(T_world_cam=T))
    drive = SimpleNamespace(frames=frames)
    road = np.c_[rng.uniform(2, 8, 300), rng.uniform(-8, 8, 300), rng.normal(0, 0.01, 300)]
    # Only the first camera has road points near it: the second falls back to the median plane.
    planes = fit_camera_planes(drive, [0, 1], road[road[:, 0] < 6.5])
    np.testing.assert_allclose(planes[0], planes[1])
    np.testing.assert_allclose(planes[0][2], 1.65, atol=0.03)            # camera height over the road
    g = ground_prior_points(drive, planes, n_points=400)
    assert len(g) == 400
    np.testing.assert_allclose(g[:, 2], 0.0, atol=0.05)
    assert (g[:200, 0] > 3 - 0.1).all() and (g[200:, 0] > 8 - 0.1).all()     # in front of each camera
    assert fit_camera_planes(drive, [0, 1], np.zeros((0, 3))) == {}
    assert len(ground_prior_points(drive, {}, n_points=100)) == 0
    # Free space over the road: a point 0.8 m above the road 10 m ahead is empty space;
    # one on the road, one under it, one above the camera and one far to the side are not.
    pts = np.array([[10.0, 0, 0.8], [10.0, 0, 0.0], [10.0, 0, -0.5], [10.0, 0, 2.5], [10.0, 12.0, 0.8]])
    assert over_the_road(drive, planes, pts).tolist() == [True, False, False, False, False]
