"""Same seed, same bytes; another seed, another street."""
from __future__ import annotations

from gsmap.io.atomic import sha256_file
from gsmap.synth import synthesize


def _hashes(day):
    return {str(p.relative_to(day)): sha256_file(p) for p in sorted(day.rglob("*")) if p.is_file()}


def test_same_seed_same_files(tmp_path, tiny_cfg):
    cfg = tiny_cfg.replace(frames=2, scale=0.12, queries=2)
    a = _hashes(synthesize(tmp_path / "a", cfg, progress=False).parent)
    b = _hashes(synthesize(tmp_path / "b", cfg.replace(threads=1), progress=False).parent)
    assert a.keys() == b.keys()
    diff = [k for k in a if a[k] != b[k] and not k.endswith("synth_config.json")]
    assert diff == []
    c = _hashes(synthesize(tmp_path / "c", cfg.replace(seed=7), progress=False).parent)
    drive = "2011_09_26_drive_0001_sync"
    for k in (f"{drive}/image_02/data/0000000000.png", f"{drive}/oxts/data/0000000001.txt",
              f"{drive}/velodyne_points/data/0000000000.bin", f"{drive}/tracklet_labels.xml"):
        assert a[k] != c[k], k
