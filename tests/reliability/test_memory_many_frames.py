"""Memory with many frames (issue 8): reading a drive loads no image or scan, and
the build's data loading holds at most one decoded full-resolution frame at a
time (what it keeps is the training-resolution copy, measured here)."""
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


def test_build_data_holds_one_decoded_frame_at_a_time(tmp_path, monkeypatch):
    from gsmap.kitti import read_drive
    from gsmap.kitti.drive import Drive
    from gsmap.train.data import prepare_frames

    drive = read_drive(kitti_writer.make_raw_drive(tmp_path / "d", n=60).drive)
    alive: list[weakref.ref] = []
    max_alive = {"image": 0, "lidar": 0}

    def tracked(kind, fn):
        def load(self, f):
            a = fn(self, f)
            alive.append((kind, weakref.ref(a)))
            n = sum(1 for k, r in alive if k == kind and r() is not None)
            max_alive[kind] = max(max_alive[kind], n)
            return a
        return load

    monkeypatch.setattr(Drive, "load_image", tracked("image", Drive.load_image))
    monkeypatch.setattr(Drive, "load_lidar", tracked("lidar", Drive.load_lidar))
    frames = prepare_frames(drive, list(range(60)), 0.5, [1, 2])
    assert len(frames) == 60
    # Decoded full-resolution images and scans are dropped frame by frame (the one being
    # loaded and at most the previous one are alive), never all 60 at once.
    assert max_alive["image"] <= 2 and max_alive["lidar"] <= 2, max_alive
    raw = drive.width * drive.height * 3 * 4
    kept = [sum(t.numel() * t.element_size() for L in fd.levels.values()
                for t in (L.rgb, L.lidar, L.sky, L.dynamic) if t is not None) for fd in frames.values()]
    # What stays is the training-resolution copy: at scale 0.5 with a half-size level,
    # about (1/4 + 1/16) of the RGB plus the LiDAR depth at those sizes (4/3 of the RGB's share).
    ratio = float(np.mean(kept)) / raw
    print(f"kept per frame: {np.mean(kept):.0f} B = {ratio:.3f} x the decoded frame ({raw} B)")
    assert ratio < 0.5, ratio
