"""The build's lazily loaded, LRU-cached frames (issue 8) give exactly what the
eager loading gave, to the training loop and to the initialisation, and a frame
of the wrong size still stops the build before any training step."""
from dataclasses import replace

import cv2
import numpy as np
import pytest
import torch

from build_fixtures import tiny_config

from gsmap.errors import InputError
from gsmap.geometry import invert_T
from gsmap.io.images import read_mask
from gsmap.train import build_map
from gsmap.train import trainer as trainer_mod
from gsmap.train.data import lidar_depth_map, scale_K
from gsmap.train.frame_store import frame_store, level1_images, level1_skies

LEVELS = [1, 2, 4]


def _eager_frames(drive, ids, scale, downscales):
    """The eager loading the frame store replaced (gsmap.train.data.prepare_frames
    before issue 8), written out: every frame decoded, all kept in a dict."""
    def resize(a, W, H, nearest=False):
        if a.shape[:2] == (H, W):
            return a
        return cv2.resize(a, (W, H), interpolation=cv2.INTER_NEAREST if nearest else cv2.INTER_AREA)

    out = {}
    for fi in ids:
        f = drive.frames[fi]
        img = drive.load_image(f)
        sky, dyn = read_mask(f.sky_mask_path), read_mask(f.dynamic_mask_path)
        p = drive.load_lidar(f)[:, :3].astype(np.float64)
        pts = p @ f.T_world_lidar[:3, :3].T + f.T_world_lidar[:3, 3]
        levels = {}
        for d in downscales:
            s = scale / d
            W, H = max(1, int(round(drive.width * s))), max(1, int(round(drive.height * s)))
            K = scale_K(drive.K, W / drive.width)
            levels[d] = dict(K=torch.as_tensor(K, dtype=torch.float32), width=W, height=H,
                             rgb=torch.from_numpy(np.ascontiguousarray(resize(img, W, H))).float(),
                             lidar=torch.from_numpy(lidar_depth_map(pts, K, invert_T(f.T_world_cam), W, H)),
                             sky=torch.from_numpy(resize(sky.astype(np.uint8), W, H, True) > 0),
                             dynamic=torch.from_numpy(resize(dyn.astype(np.uint8), W, H, True) > 0))
        out[fi] = (np.asarray(f.T_world_cam, dtype=np.float64), levels)
    return out


def _same(a: torch.Tensor, b: torch.Tensor) -> bool:
    return a.dtype == b.dtype and a.shape == b.shape and torch.equal(a, b)


def test_the_store_gives_the_eager_tensors_even_after_evictions(tiny_drive):
    ids = list(range(len(tiny_drive.frames)))
    eager = _eager_frames(tiny_drive, ids, 1.0, LEVELS)
    store = frame_store(tiny_drive, ids, 1.0, LEVELS, with_gt=True, capacity=2)
    assert len(store) == len(ids) and list(store) == ids and 3 in store and 99 not in store and store.decoded == 0
    order = [int(i) for i in np.random.default_rng(0).permutation(ids)] * 2
    for fi in order:                                       # every frame read twice, evicted in between
        fd = store[fi]
        T, levels = eager[fi]
        assert fd.index == fi and np.array_equal(fd.T_world_cam, T) and sorted(fd.levels) == LEVELS
        for d, want in levels.items():
            L = fd.levels[d]
            assert (L.width, L.height) == (want["width"], want["height"])
            for k in ("K", "rgb", "lidar", "sky", "dynamic"):
                assert _same(getattr(L, k), want[k]), (fi, d, k)
        assert fd.gt_depth is not None and fd.gt_depth.shape == (fd.levels[1].height, fd.levels[1].width)
        assert len(store.cached()) <= 2
    assert store.decoded == len(order)                     # a permutation with a cache of 2: every read misses
    with pytest.raises(KeyError):
        store[len(ids)]


def test_the_initialisation_views_are_the_stores_level_1(tiny_drive):
    ids = [0, 1, 3, 5, 7]
    store = frame_store(tiny_drive, ids, 0.5, LEVELS, capacity=8)
    images = level1_images(tiny_drive, ids, 0.5, capacity=2)
    sky = level1_skies(tiny_drive, ids, 0.5, capacity=2)
    assert list(images) == ids and list(sky) == ids and images.decoded == sky.decoded == 0
    for fi in ids[::-1] + ids:
        L = store[fi].levels[1]
        assert images[fi].dtype == np.float32 and np.array_equal(images[fi], L.rgb.numpy())
        assert sky[fi].dtype == bool and np.array_equal(sky[fi], L.sky.numpy())


def test_a_small_cache_feeds_training_and_initialisation_the_same_data(tiny_drive, tmp_path, monkeypatch):
    import gsmap.scene.build_graph as build_graph

    seen: dict[int, list] = {}
    orig_loss, orig_init = trainer_mod.total_loss, build_graph.init_graph

    def loss_spy(rgb, target, **k):
        seen[cache].append(("step", target.clone(), k["lidar"].clone(), k["sky"].clone()))
        return orig_loss(rgb, target, **k)

    def init_spy(*a, **k):
        g = orig_init(*a, **k)
        seen[cache].append(("init", g.background.gaussians.params["means"].detach().clone(),
                            g.background.gaussians.params["sh0"].detach().clone(), g.sky.cubemap.detach().clone()))
        return g

    monkeypatch.setattr(trainer_mod, "total_loss", loss_spy)
    monkeypatch.setattr(build_graph, "init_graph", init_spy)
    for cache in (2, 96):
        seen[cache] = []
        build_map(tiny_drive, tmp_path / f"M{cache}", tiny_config(iters=12, checkpoint_every=0, previews=0,
                                                                   frame_cache=cache))
    small, full = seen[2], seen[96]
    assert len(small) == len(full) == 13 and small[0][0] == "init"
    for a, b in zip(small, full):
        assert a[0] == b[0] and all(_same(x, y) for x, y in zip(a[1:], b[1:]))


def test_a_wrong_size_frame_stops_the_build_before_training(tiny_drive, tmp_path, monkeypatch):
    from gsmap.io.images import write_rgb

    small = write_rgb(tmp_path / "small.png", np.zeros((16, 40, 3), np.float32))
    frames = list(tiny_drive.frames)
    frames[-1] = replace(frames[-1], image_path=small)
    drive = replace(tiny_drive, frames=frames)
    steps = []
    monkeypatch.setattr(trainer_mod, "total_loss", lambda *a, **k: steps.append(1))
    with pytest.raises(InputError, match="image is 40x16, the drive's camera is 80x32") as e:
        build_map(drive, tmp_path / "M", tiny_config(frame_cache=1))
    assert str(small) in str(e.value) and steps == []


def test_depth_prior_stands_in_for_lidar_only_on_frames_without_it(tiny_drive):
    """LiDAR-free builds: the prior points' z-buffered depth becomes each level's
    depth_prior where the frame has no LiDAR; frames with LiDAR keep theirs and get none."""
    rng = np.random.default_rng(0)
    ids = [0, 1]
    T = tiny_drive.frames[0].T_world_cam
    pc = np.c_[rng.uniform(-2, 2, 200), rng.uniform(-1, 1, 200), rng.uniform(4, 12, 200)]
    world = pc @ T[:3, :3].T + T[:3, 3]
    with_lidar = frame_store(tiny_drive, ids, 1.0, [1, 2], depth_points=world)
    assert with_lidar[0].levels[1].lidar is not None and with_lidar[0].levels[1].depth_prior is None
    no_lidar = replace(tiny_drive, frames=[replace(f, lidar_path=None, T_world_lidar=None) for f in tiny_drive.frames])
    store = frame_store(no_lidar, ids, 1.0, [1, 2], depth_points=world)
    for d in (1, 2):
        L = store[0].levels[d]
        assert L.lidar is None
        want = lidar_depth_map(world, L.K.double().numpy(), invert_T(T), L.width, L.height)
        np.testing.assert_array_equal(L.depth_prior.numpy(), want)
        assert (L.depth_prior > 0).sum() > 50
    assert frame_store(no_lidar, ids, 1.0, [1])[0].levels[1].depth_prior is None



def test_depth_prior_points_round_trip_through_the_checkpoint_folder(tmp_path):
    """Written beside the checkpoints when a LiDAR-free build starts, read back on resume."""
    pts = np.random.default_rng(1).normal(size=(10, 3))
    assert trainer_mod._depth_prior(tmp_path / "M", None) is None          # nothing written yet
    trainer_mod._depth_prior(tmp_path / "M", pts)
    assert (tmp_path / "M" / "checkpoints" / "depth_prior.safetensors").is_file()
    np.testing.assert_array_equal(trainer_mod._depth_prior(tmp_path / "M", None), pts)
