"""A full or read-only output (issue 8): build, bake-anchors, render and eval say
so in one line naming the file, exit 2, and leave an existing map as it was.

On a real tmpfs where the tests may mount one (root); a mocked ENOSPC on every
write runs everywhere."""
from __future__ import annotations

import errno
import os
import shutil
import subprocess
from pathlib import Path

import pytest

from reliability_fixtures import BUILD_ARGS, gsmap, snapshot


@pytest.fixture
def tmpfs(tmp_path):
    """mount(size, read_only=False) -> a fresh tmpfs folder; unmounted afterwards."""
    mounted = []

    def mount(size: str, src: Path | None = None, read_only: bool = False) -> Path:
        d = tmp_path / f"fs{len(mounted)}"
        d.mkdir()
        p = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(d)], capture_output=True)
        if p.returncode != 0:
            pytest.skip(f"cannot mount a tmpfs here ({p.stderr.decode().strip()})")
        mounted.append(d)
        if src is not None:
            shutil.copytree(src, d / src.name)
        if read_only:
            subprocess.run(["mount", "-o", "remount,ro", str(d)], check=True)
        return d

    yield mount
    for d in mounted:
        subprocess.run(["umount", "-l", str(d)], capture_output=True)


def one_line(p: subprocess.CompletedProcess, *needles: str) -> str:
    assert p.returncode == 2, (p.returncode, p.stderr[-2000:])
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in p.stderr, p.stderr
    for n in needles:
        assert n in lines[0], (n, lines[0])
    return lines[0]


def test_build_into_a_full_disk(town_drive, tmpfs):
    fs = tmpfs("300k")
    line = one_line(gsmap("build", town_drive, "-o", fs / "MAP", *BUILD_ARGS, "--quiet"), "No space left on device",
                    str(fs / "MAP"), "free some space")
    assert "internal error" not in line
    assert not [f for f in (fs / "MAP").rglob("*") if f.name.startswith(".") and ".tmp" in f.name]
    assert not (fs / "MAP" / "map.json").exists() and not (fs / "MAP" / ".build.lock").exists()


def test_read_only_map_left_intact(town_map, tmpfs):
    from gsmap.anchors.store import AnchorLibrary
    from gsmap.io.map_store import load_map

    fs = tmpfs("64m", src=town_map.map_dir, read_only=True)
    m = fs / town_map.map_dir.name
    before = snapshot(m)
    ro = "Read-only file system"
    one_line(gsmap("build", town_map.drive, "-o", m, *BUILD_ARGS, "--overwrite", "--quiet"), ro, str(m))
    one_line(gsmap("bake-anchors", m, "--overwrite", "--quiet"), ro, str(m / "anchors"))
    one_line(gsmap("render", m, "--frame", "1", "-o", m / "r.png", "--quiet"), ro, "r.png")
    one_line(gsmap("eval", m, town_map.drive / "queries", "--limit", "1", "--quiet"), ro, str(m / "eval"))
    assert snapshot(m) == before
    assert load_map(m).nodes and AnchorLibrary.load(m).verify_all() > 0


def test_full_disk_while_replacing_a_map_keeps_the_old_one(town_map, tmp_path, monkeypatch):
    """save_map stages every node file before it replaces any: a disk that fills up
    after the first node leaves the old map loading with its sha256s."""
    from gsmap.io.map_store import load_map, save_map

    m = tmp_path / "MAP"
    shutil.copytree(town_map.map_dir, m, ignore=shutil.ignore_patterns("anchors"))
    old = load_map(m)
    assert len(old.nodes) >= 2
    before = snapshot(m, folders=False)     # (a temp file made and removed in nodes/ touches its mtime)
    real_fsync, calls = os.fsync, {"n": 0}

    def fills_up(fd):
        calls["n"] += 1
        if calls["n"] == 2:
            raise OSError(errno.ENOSPC, "No space left on device")
        real_fsync(fd)

    monkeypatch.setattr(os, "fsync", fills_up)
    manifest = {k: v for k, v in old.manifest.items() if k not in ("nodes", "schema_version", "gsmap_version")}
    from gsmap.errors import WriteError

    with pytest.raises(WriteError, match="No space left on device"):
        save_map(m, manifest, list(old.nodes.values()))
    monkeypatch.setattr(os, "fsync", real_fsync)
    assert snapshot(m, folders=False) == before           # no node replaced, no temp file left
    assert load_map(m).nodes.keys() == old.nodes.keys()


def test_mocked_full_disk_through_the_cli(town_map, tmp_path, monkeypatch, capsys):
    """Without a tmpfs: every atomic write fails with ENOSPC; render and eval exit 2 with one line."""
    from gsmap_cli.common import run_guarded
    from gsmap_cli.main import cli

    def full(fd):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(os, "fsync", full)
    rc = run_guarded(cli, ["render", str(town_map.map_dir), "--frame", "1", "-o", str(tmp_path / "r.png"), "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "r.png: cannot write (No space left on device)" in err[0], err
    rc = run_guarded(cli, ["eval", str(town_map.map_dir), str(town_map.drive / "queries"), "--limit", "1",
                           "-o", str(tmp_path / "ev"), "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "No space left on device" in err[0] and str(tmp_path / "ev") in err[0], err
    assert not list(tmp_path.glob("r*.png")) and not [f for f in tmp_path.rglob("*") if ".tmp" in f.name]
