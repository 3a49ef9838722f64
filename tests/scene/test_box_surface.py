"""Object nodes of a drive without LiDAR start from coloured samples of their box
surface: each sample takes the colour of the nearest camera that sees its face."""
from types import SimpleNamespace

import numpy as np

from gsmap.scene.build_graph import box_surface_points


def _scene(W=64, H=48):
    K = np.array([[40.0, 0, W / 2], [0, 40.0, H / 2], [0, 0, 1]])
    img = np.zeros((H, W, 3), np.float32)
    img[..., 0] = 1.0                                    # the camera sees red everywhere
    drive = SimpleNamespace(K=K, width=W, height=H, frames={0: SimpleNamespace(T_world_cam=np.eye(4))})
    T_world_obj = np.eye(4)
    T_world_obj[:3, 3] = [0.0, 0.0, 10.0]                # a 2 m cube 10 m straight ahead
    inst = SimpleNamespace(size=(2.0, 2.0, 2.0), T_world_obj={0: T_world_obj})
    return drive, inst, {0: img}


def test_faces_towards_the_camera_take_its_colour_the_others_the_fallback():
    drive, inst, images = _scene()
    xyz, rgb = box_surface_points(drive, inst, [0], images, 3000, np.random.default_rng(0),
                                  fallback=np.array([0.2, 0.3, 0.4]))
    assert xyz.shape == (3000, 3) and rgb.shape == (3000, 3)
    assert np.allclose(np.abs(xyz).max(1), 0.9)          # on the faces of the box shrunk to 0.9
    front = np.isclose(xyz[:, 2], -0.9)                  # the face whose normal points at the camera
    assert 300 < front.sum() < 700
    assert np.allclose(rgb[front], [1.0, 0.0, 0.0])
    assert np.allclose(rgb[~front], [0.2, 0.3, 0.4])     # back and sides: not facing the camera


def test_frames_without_the_instance_or_image_leave_the_fallback():
    drive, inst, images = _scene()
    xyz, rgb = box_surface_points(drive, inst, [0, 1], {}, 500, np.random.default_rng(1), fallback=np.full(3, 0.5))
    assert np.allclose(rgb, 0.5)
