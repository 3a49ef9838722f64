"""`gsmap build` and `gsmap bake-anchors` killed with SIGKILL at 20+ moments and
resumed each time (issue 8): the result validates and has the structure of an
uninterrupted run, and after every kill each file under its final name is whole.

One sequence per command, resumed over and over: the moments are picked by
watching the output folder (during imports, with the lock held, while a
checkpoint / node / anchor / HDF5 / index / manifest is being written, right
after one appeared, during the final clean-up), so they cover every phase.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import pytest

from reliability_fixtures import BUILD_ARGS, ENV, gsmap, gsmap_argv

from gsmap.io.atomic import _TMP_RE

LOCKS = {".build.lock", ".lock"}


@dataclass
class Seen:
    """What the watcher sees of a folder while a process runs."""
    elapsed: float
    files: set[str]                   # relative paths of final-named files
    temps: set[str]                   # relative paths of temp files being written
    start: set[str] = field(default_factory=set)   # final-named files when the process started
    start_temps: set[str] = field(default_factory=set)  # temp files left by the previous kill
    owned_for: float = -1.0           # seconds since this process took the lock (-1: not yet)

    def new(self, prefix: str) -> int:
        return sum(1 for f in self.files - self.start if f.startswith(prefix))

    def writing(self, prefix: str) -> bool:
        """A temp file under prefix that this process is writing (not one a kill left)."""
        return any(t.startswith(prefix) for t in self.temps - self.start_temps)


def scan(root: Path) -> tuple[set[str], set[str]]:
    files, temps = set(), set()
    for dirpath, _dirs, names in os.walk(root):
        for n in names:
            rel = str((Path(dirpath) / n).relative_to(root))
            (temps if _TMP_RE.match(n) else files).add(rel)
    return files, temps


def lock_pid(root: Path) -> int | None:
    for name in LOCKS:
        try:
            text = (root / name).read_text().strip()
        except OSError:
            continue
        try:
            return int(json.loads(text)["pid"]) if text.startswith("{") else int(text)
        except (ValueError, KeyError):
            return None
    return None


def run_until(argv: list[str], root: Path, trigger: Callable[[Seen], bool], log: Path) -> tuple[bool, int]:
    """Run argv; SIGKILL it as soon as `trigger` holds for `root`. (killed, returncode)."""
    start, start_temps = scan(root)
    with open(log, "w") as err:
        proc = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=err, env=ENV)
        t0 = time.perf_counter()
        t_owned = None
        while proc.poll() is None:
            files, temps = scan(root)
            now = time.perf_counter()
            if t_owned is None and lock_pid(root) == proc.pid:
                t_owned = now
            if trigger(Seen(now - t0, files, temps, start, start_temps, -1.0 if t_owned is None else now - t_owned)):
                proc.send_signal(signal.SIGKILL)
                proc.wait()
                return True, proc.returncode
            time.sleep(0.002)
    return False, proc.returncode


def check_whole(root: Path) -> int:
    """Every final-named file under root loads; returns how many were checked."""
    import faiss
    import h5py
    from safetensors.numpy import load_file

    from gsmap.io.exr import read_depth_exr
    from gsmap.io.images import read_rgb

    files, _ = scan(root)
    for rel in files:
        p = root / rel
        if p.name in LOCKS:          # may be empty: a process killed between create and write
            continue
        if p.suffix == ".json":
            json.loads(p.read_text())
        elif p.suffix == ".safetensors":
            load_file(p)
        elif p.suffix == ".png":
            read_rgb(p)
        elif p.suffix == ".exr":
            read_depth_exr(p)
        elif p.suffix == ".h5":
            with h5py.File(p, "r") as f:
                f.visititems(lambda _n, o: o[()] if isinstance(o, h5py.Dataset) else None)
        elif p.suffix == ".faiss":
            faiss.read_index(str(p))
        else:
            raise AssertionError(f"unexpected file {rel}")
    return len(files)


def checkpoint_is_whole(map_dir: Path) -> None:
    """The checkpoint latest.json names loads with its sha256 (except during the final clean-up)."""
    from gsmap.train.checkpoint import load_checkpoint

    ptr = map_dir / "checkpoints" / "latest.json"
    if ptr.is_file() and not (map_dir / "metrics.json").exists():
        load_checkpoint(ptr.parent / json.loads(ptr.read_text())["state"])


def steps(s: Seen) -> int:
    return s.new("checkpoints/step_") // 2        # a checkpoint is a .json and a .safetensors


# Build: (description, trigger). Each is one kill; the next run resumes with --resume.
BUILD_KILLS: list[tuple[str, Callable[[Seen], bool]]] = [
    ("during imports", lambda s: s.elapsed > 0.3),
    ("reading the drive", lambda s: s.elapsed > 1.2),
    ("lock just taken", lambda s: s.owned_for >= 0),
    ("preparing frames / init", lambda s: s.owned_for > 0.4),
    ("writing the first checkpoint", lambda s: s.writing("checkpoints/") or steps(s) >= 1),
    ("right after a checkpoint", lambda s: steps(s) >= 1),
    ("writing a checkpoint", lambda s: s.writing("checkpoints/") or steps(s) >= 2),
    ("right after a checkpoint", lambda s: steps(s) >= 1),
    ("writing previews", lambda s: s.writing("previews/") or s.new("previews/") >= 1),
    ("writing node files", lambda s: s.writing("nodes/") or s.writing(".sky.") or "map.json" in s.files),
    ("map.json just written", lambda s: "map.json" in s.files),
    ("metrics.json just written", lambda s: "metrics.json" in s.files),
    ("removing checkpoints", lambda s: "checkpoints/latest.json" in s.start and "checkpoints/latest.json" not in s.files
     and "metrics.json" in s.files),
]

BAKE_KILLS: list[tuple[str, Callable[[Seen], bool]]] = [
    ("during imports", lambda s: s.elapsed > 0.3),
    ("lock just taken", lambda s: s.owned_for >= 0),
    ("state written", lambda s: s.owned_for > 0.05),
    ("writing an anchor render", lambda s: s.writing("rgb/") or s.writing("depth/") or s.new("rgb/") >= 1),
    ("right after an anchor", lambda s: s.new("alpha/") >= 1),
    ("writing staged features", lambda s: s.writing(".staging/") or s.new(".staging/") >= 1),
    ("writing the HDF5", lambda s: s.writing("features/") or s.new("features/") >= 1),
    ("writing the index", lambda s: s.writing("index/") or s.new("index/") >= 1),
    ("writing anchors.json", lambda s: s.writing("anchors.json") or "anchors.json" in s.files),
]


def kill_sequence(argv_first, argv_resume, root: Path, kills, tmp: Path) -> dict:
    """Kill at each trigger in turn, checking the folder after each kill; then let it finish."""
    out = {"kills": 0, "missed": [], "stale_lock_resumes": 0, "files_checked": 0, "logs": []}
    for i, (what, trig) in enumerate(kills):
        argv = argv_first if i == 0 else argv_resume
        if any(n in LOCKS for n in os.listdir(root)) if root.is_dir() else False:
            out["stale_lock_resumes"] += 1
        log = tmp / f"run{i:02d}.err"
        t0 = time.perf_counter()
        killed, rc = run_until(argv, root, trig, log)
        out.setdefault("secs", []).append(round(time.perf_counter() - t0, 2))
        out["logs"].append(log)
        if not killed:      # finished before the moment came: a kill point lost, the sequence goes on
            assert rc == 0, (what, log.read_text()[-2000:])
            out["missed"].append(what)
            continue
        out["kills"] += 1
        if root.is_dir():
            out["files_checked"] += check_whole(root)
    return out


def finish(argv, tmp: Path) -> subprocess.CompletedProcess:
    p = gsmap(*argv[3:])
    if p.returncode != 0 and "being created by another process" in p.stderr:
        time.sleep(5.5)        # a bake killed between creating its lock and writing it: stale after 5 s
        p = gsmap(*argv[3:])
    return p


def file_set(root: Path) -> set[str]:
    files, temps = scan(root)
    return files | temps


@pytest.mark.slow
def test_killed_build_and_bake_resume_to_the_uninterrupted_result(town_map, tmp_path):
    from gsmap.anchors.store import AnchorLibrary
    from gsmap.io.map_store import load_map

    ref = town_map.map_dir
    map_dir = tmp_path / "MAP"
    base = gsmap_argv("build", town_map.drive, "-o", map_dir, *BUILD_ARGS)
    b = kill_sequence(base, base + ["--resume"], map_dir, BUILD_KILLS, tmp_path)
    p = finish(base + ["--resume"], tmp_path)
    assert p.returncode == 0, p.stderr[-2000:]
    logs = "".join(f.read_text() for f in b["logs"])
    assert "starting from scratch" in logs          # --resume before any checkpoint existed: a fresh start, said so

    # The killed-and-resumed map: validates (schema, sha256) and has the reference's structure.
    m, r = load_map(map_dir), load_map(ref)
    assert {n: v.num_gaussians for n, v in m.nodes.items()} == {n: v.num_gaussians for n, v in r.nodes.items()}
    assert {n: v.type for n, v in m.nodes.items()} == {n: v.type for n, v in r.nodes.items()}
    mm, rm = (json.loads((d / "metrics.json").read_text()) for d in (map_dir, ref))
    assert mm["steps"] == rm["steps"] == 40 and mm["gaussians"] == rm["gaussians"] and mm["nodes"] == rm["nodes"]
    assert set(mm) == set(rm) and abs(mm["psnr"] - rm["psnr"]) < 1.0
    assert m.manifest["trajectory"] == r.manifest["trajectory"]
    assert set(m.manifest) == set(r.manifest)
    assert file_set(map_dir) == file_set(ref) - {f for f in file_set(ref) if f.startswith("anchors/")}

    # Now bake its anchors, killed and re-run the same way.
    bargv = gsmap_argv("bake-anchors", map_dir)
    a = kill_sequence(bargv, bargv, map_dir / "anchors", BAKE_KILLS, tmp_path)
    p = finish(bargv, tmp_path)
    assert p.returncode == 0, p.stderr[-2000:]
    lib, rlib = AnchorLibrary.load(map_dir), AnchorLibrary.load(ref)
    assert lib.verify_all() > 0                       # every file the manifest names matches its sha256
    assert [x["name"] for x in lib.manifest["anchors"]] == [x["name"] for x in rlib.manifest["anchors"]]
    assert lib.extractors == rlib.extractors
    assert {k: v["count"] for k, v in lib.manifest["index"].items()} == \
        {k: v["count"] for k, v in rlib.manifest["index"].items()}
    assert file_set(map_dir) == file_set(ref)         # no temp file, lock or staging left behind

    kills = b["kills"] + a["kills"]
    print(json.dumps({"build_kills": b["kills"], "bake_kills": a["kills"], "missed": b["missed"] + a["missed"],
                      "stale_lock_resumes": [b["stale_lock_resumes"], a["stale_lock_resumes"]],
                      "files_checked_after_kills": b["files_checked"] + a["files_checked"],
                      "run_seconds": [b["secs"], a["secs"]], "reference_s": [town_map.build_s, town_map.bake_s]}))
    assert kills >= 20, (b["missed"], a["missed"])
    assert b["stale_lock_resumes"] >= 1 and a["stale_lock_resumes"] >= 1   # a killed holder's lock was taken over


def test_resume_after_a_kill_during_the_final_clean_up(town_map, tmp_path):
    """The states a kill inside the last `rmtree(checkpoints)` can leave (the random kills above
    hit this window only sometimes): resuming completes and leaves the uninterrupted file set."""
    import shutil

    ref = town_map.map_dir
    want = file_set(ref) - {f for f in file_set(ref) if f.startswith("anchors/")}
    states = {
        "pointer to a removed state": {"latest.json": '{"step": 35, "state": "step_0000035.json"}'},
        "state without its tensors, no pointer": {"step_0000035.json": "{}"},
        "tensors without their state": {"step_0000035.safetensors": ""},
    }
    for what, files in states.items():
        m = tmp_path / what.replace(" ", "_").replace(",", "")
        shutil.copytree(ref, m, ignore=shutil.ignore_patterns("anchors"))
        before = (m / "map.json").stat().st_mtime_ns
        for name, text in files.items():
            (m / "checkpoints").mkdir(exist_ok=True)
            (m / "checkpoints" / name).write_text(text)
        p = gsmap("build", town_map.drive, "-o", m, *BUILD_ARGS, "--resume", "--quiet")
        assert p.returncode == 0, (what, p.stderr)
        assert file_set(m) == want, what
        assert (m / "map.json").stat().st_mtime_ns == before, what     # already complete: not rebuilt
