"""Memory with many frames (issue 8): reading a drive loads no image or scan, and
the build streams its frames: decoded on demand, at most the frame cache's
capacity held (gsmap.train.frame_store), during training and initialisation."""
from __future__ import annotations

import gc
import sys
import tracemalloc
import weakref
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "tests" / "kitti"))
import kitti_writer  # noqa: E402
import pytest  # noqa: E402


@pytest.fixture(autouse=True)
def _grey_levels_wrap(monkeypatch):
    """kitti_writer gives frame i the grey level 60 + 20 i; keep it a byte for long drives."""
    orig = kitti_writer.write_png
    monkeypatch.setattr(kitti_writer, "write_png", lambda path, value=128, *a, **k: orig(path, value % 256, *a, **k))


def _peak_read(drive_dir: Path) -> tuple[int, object]:
    from gsmap.kitti import read_drive

    gc.collect()
    tracemalloc.start()
    drive = read_drive(drive_dir)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return peak, drive


def test_read_drive_decodes_nothing_and_grows_with_metadata_only(tmp_path, monkeypatch):
    import gsmap.io.images as images
    import gsmap.kitti.drive as drive_mod

    few = kitti_writer.make_raw_drive(tmp_path / "few", n=10).drive
    many = kitti_writer.make_raw_drive(tmp_path / "many", n=200).drive
    decoded = []
    real_read = images.read_rgb
    monkeypatch.setattr(images, "read_rgb", lambda p, *a, **k: decoded.append(p) or real_read(p, *a, **k))
    real_bin = drive_mod.read_velodyne_bin
    monkeypatch.setattr(drive_mod, "read_velodyne_bin", lambda p: decoded.append(p) or real_bin(p))
    _peak_read(few)                                              # imports and caches out of the way
    p_few, d_few = _peak_read(few)
    p_many, d_many = _peak_read(many)
    assert len(d_many.frames) == 200 and decoded == []          # paths and poses only: nothing decoded
    pixels_many = 200 * d_many.width * d_many.height * 3 * 4     # what holding every image as float32 would take
    per_frame = (p_many - p_few) / 190
    print(f"read_drive peak: {p_few} B for 10 frames, {p_many} B for 200 ({per_frame:.0f} B per frame; "
          f"all images as float32 would be {pixels_many} B)")
    assert p_many - p_few < 0.25 * pixels_many, (p_few, p_many, pixels_many)
    assert per_frame < 16_000, per_frame                          # metadata (poses, paths, oxts) per frame
    img = d_many.load_image(d_many.frames[-1])                    # ...and frames still load on demand
    assert img.shape == (d_many.height, d_many.width, 3) and len(decoded) == 1


def _track_alive(monkeypatch, module, name: str) -> dict:
    """Wrap module.name (a loader) so every value it returns is tracked by weak
    reference; the returned dict's "max" is the most of them ever alive at once."""
    alive: list[weakref.ref] = []
    seen = {"max": 0, "loads": 0}
    fn = getattr(module, name)

    def load(*a, **k):
        v = fn(*a, **k)
        alive.append(weakref.ref(v))
        seen["loads"] += 1
        seen["max"] = max(seen["max"], sum(1 for r in alive if r() is not None))
        return v

    monkeypatch.setattr(module, name, load)
    return seen


def _stream(frames, order) -> int:
    """Read frames[i] for i in order as the training loop does (one held at a
    time); the tracemalloc peak in bytes."""
    tracemalloc.start()
    for fi in order:
        fd = frames[fi]
        assert fd.index == fi
    del fd
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return peak


def test_build_frames_are_streamed_and_at_most_the_cache_capacity_is_held(tmp_path, monkeypatch):
    import gsmap.train.frame_store as fs
    from gsmap.kitti import read_drive

    n, cap = 60, 4
    drive = read_drive(kitti_writer.make_raw_drive(tmp_path / "d", n=n).drive)
    frame_bytes = _frame_bytes(fs.load_frame(drive, 0, 0.5, [1, 2]))
    tracked = _track_alive(monkeypatch, fs, "load_frame")

    def stream(m: int, capacity: int) -> tuple[int, int, int]:
        """(peak bytes, most frames alive, decodes) over two epochs of the first m frames."""
        gc.collect()
        tracked.update(max=0, loads=0)
        frames = fs.frame_store(drive, list(range(m)), 0.5, [1, 2], capacity=capacity)
        assert tracked["loads"] == 0                   # opening decodes nothing (sizes come from headers)
        order = [int(i) for e in range(2) for i in np.random.default_rng(e).permutation(m)]
        return _stream(frames, order), tracked["max"], tracked["loads"]

    p_half, alive_half, _ = stream(n // 2, cap)
    p_bounded, alive_bounded, loads_bounded = stream(n, cap)
    p_all, alive_all, loads_all = stream(n, n)
    print(f"{frame_bytes} B of tensors per cached frame; two epochs with a cache of {cap}: peak {p_half} B over "
          f"{n // 2} frames, {p_bounded} B over {n} ({alive_bounded} alive at most, {loads_bounded} decodes); "
          f"{p_all} B with all {n} cached")
    # Bounded: the cache plus the frame being decoded, whatever the drive's length...
    assert alive_half <= cap + 1 and alive_bounded <= cap + 1, (alive_half, alive_bounded)
    assert loads_bounded > n                                   # (evicted frames are decoded again)
    assert p_bounded < 1.25 * p_half, (p_half, p_bounded)      # twice the frames, the same peak
    # ...while a cache of n keeps every frame, each decoded once: n times a frame's tensors.
    assert alive_all == n and loads_all == n
    assert p_all > n * frame_bytes and p_bounded < 0.25 * p_all, (p_bounded, p_all)


def test_initialisation_reads_images_through_a_bounded_cache(tmp_path, monkeypatch):
    import gsmap.train.frame_store as fs
    from gsmap.kitti import read_drive
    from gsmap.scene.init_points import colour_points

    n, cap = 30, 4
    drive = read_drive(kitti_writer.make_raw_drive(tmp_path / "d", n=n).drive)
    tracked = _track_alive(monkeypatch, fs, "level_rgb")
    images = fs.level1_images(drive, list(range(n)), 1.0, capacity=cap)
    # A point 10 m ahead of every camera: each frame sees the later frames' points nearer
    # than the frames before it did, so colour_points reads every image.
    xyz = np.array([f.T_world_cam[:3, 3] + 10 * f.T_world_cam[:3, 2] for f in drive.frames])
    rgb, seen, _ = colour_points(drive, list(range(n)), xyz, images, occlusion=False)
    assert seen.all() and tracked["loads"] >= n - 1
    assert tracked["max"] <= cap + 1, tracked


def _frame_bytes(fd) -> int:
    return sum(t.numel() * t.element_size() for L in fd.levels.values()
               for t in (L.rgb, L.lidar, L.sky, L.dynamic) if t is not None)


def test_initialisation_reads_lidar_scans_through_a_bounded_cache(tmp_path, monkeypatch):
    """The LiDAR initialiser and the rigid nodes' point collection read each scan on
    demand: at most the scan cache's capacity is decoded at once, and the result equals
    a run where every scan stays cached."""
    import gsmap.scene.init_points as ip
    from gsmap.kitti import read_drive

    n = 30
    drive = read_drive(kitti_writer.make_raw_drive(tmp_path / "d", n=n).drive)
    assert drive.has_lidar
    ids = list(range(n))
    settings = ip.InitSettings(voxel=0.2, seed=0)
    images = {i: drive.load_image(drive.frames[i]) for i in ids}
    full = ip.lidar_points(drive, ids, settings, {}, images, scans=ip.world_scans(drive, ids, capacity=n))
    seen = _track_alive(monkeypatch, ip, "world_scan")
    small = ip.world_scans(drive, ids, capacity=4)
    bounded = ip.lidar_points(drive, ids, settings, {}, images, scans=small)
    assert seen["loads"] == n and seen["max"] <= 5, seen
    assert len(small.cached()) == 4
    np.testing.assert_array_equal(bounded.xyz, full.xyz)
    # Beyond the accumulation bound the cloud is voxelised on the way: same voxels, bounded size.
    monkeypatch.setattr(ip, "ACCUMULATE_MAX_POINTS", 50)
    streamed = ip.lidar_points(drive, ids, settings, {}, images, scans=ip.world_scans(drive, ids, capacity=4))
    assert len(streamed.xyz) > 0
    key = lambda x: set(map(tuple, np.floor(x / 0.2).astype(int)))  # noqa: E731
    assert len(key(streamed.xyz) ^ key(full.xyz)) <= 0.05 * len(key(full.xyz))
