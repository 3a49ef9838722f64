"""Property-based fuzzing of every KITTI parser (issue #8): on any bytes a parser returns
well-formed, finite results or raises InputError with one line naming the file; nothing else."""
from __future__ import annotations

import os
import shutil
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gsmap.errors import InputError
from gsmap.kitti import read_drive, read_velodyne_bin
from gsmap.kitti.calib import calib_matrix, camera_from_P, parse_calib_text, read_raw_calib, read_tracking_calib
from gsmap.kitti.labels import T_rect0_obj, parse_label_02
from gsmap.kitti.oxts import oxts_to_T_world_imu, parse_oxts_text, parse_timestamps_text
from gsmap.kitti.poses import parse_kitti_poses, parse_tum_poses, read_trajectory
from gsmap.kitti.text import decode_text
from gsmap.kitti.tracklets import parse_tracklets_xml

import kitti_writer as kw

# GSMAP_FUZZ_EXAMPLES=5000 for a long hunt; the default keeps the suite fast
N_EXAMPLES = int(os.environ.get("GSMAP_FUZZ_EXAMPLES", "120"))
FUZZ = settings(max_examples=N_EXAMPLES, deadline=None, suppress_health_check=[HealthCheck.too_slow])
BAD_TOKENS = ["nan", "NaN", "inf", "-inf", "Infinity", "1e308", "-1e308", "1e999", "1e-320", "-0", "abc", "",
              "0x10", "1_0", "\u0661\u0662", "1,5", "1e", ".", "+-1", "9" * 400, "\x00", "\ufeff", "<", "&amp;",
              "</item>", "<item>", "-1", "0", "99999999999", "3.4.5", "\u00e9t\u00e9"]


@st.composite
def mutated(draw, valid: bytes) -> bytes:
    """Valid content hit by 1-4 mutations: truncation, lost/duplicated lines, odd tokens,
    other encodings, binary garbage; or plain random bytes."""
    if draw(st.integers(0, 9)) == 0:
        return draw(st.binary(max_size=400))
    text = valid.decode("utf-8")
    for op in draw(st.lists(st.sampled_from(["truncate", "drop_line", "dup_line", "replace_token", "drop_token",
                                             "add_token", "garbage", "join_lines"]), min_size=1, max_size=4)):
        lines = text.splitlines(keepends=True) or [""]
        i = draw(st.integers(0, len(lines) - 1))
        if op == "truncate":
            text = text[: draw(st.integers(0, len(text)))]
        elif op == "drop_line":
            del lines[i]
            text = "".join(lines)
        elif op == "dup_line":
            lines.insert(i, lines[i])
            text = "".join(lines)
        elif op == "join_lines" and len(lines) > 1:
            lines[i] = lines[i].rstrip("\n") + " "
            text = "".join(lines)
        elif op in ("replace_token", "drop_token", "add_token"):
            toks = lines[i].split(" ")
            j = draw(st.integers(0, max(0, len(toks) - 1)))
            new = draw(st.one_of(st.sampled_from(BAD_TOKENS), st.text(max_size=6),
                                 st.floats(allow_nan=True, allow_infinity=True).map(repr)))
            if op == "replace_token" and toks:
                toks[j] = new
            elif op == "drop_token" and toks:
                del toks[j]
            else:
                toks.insert(j, new)
            lines[i] = " ".join(toks)
            text = "".join(lines)
        elif op == "garbage":
            pos = draw(st.integers(0, len(text)))
            text = text[:pos] + draw(st.binary(max_size=8)).decode("latin-1") + text[pos:]
    enc = draw(st.sampled_from(["utf-8"] * 6 + ["utf-16", "latin-1"]))
    return text.encode(enc, errors="replace")


def _expect_input_error(e: InputError, name: str) -> None:
    line = e.line()
    assert "\n" not in line and name in line, line


def _finite(*arrays) -> None:
    for a in arrays:
        assert np.all(np.isfinite(np.asarray(a, dtype=np.float64)))


# ------------------------------------------------------------------ valid samples

def _raw_sample(tmp: Path):
    return kw.make_raw_drive(tmp, n=3)


@pytest.fixture(scope="module")
def sample(tmp_path_factory):
    root = tmp_path_factory.mktemp("fuzz")
    t = _raw_sample(root / "raw")
    trk, *_ = kw.make_tracking(root / "trk", n=3)
    T = np.stack([np.eye(4)] * 3)
    T[:, 0, 3] = [0, 1, 2]
    from gsmap.kitti.poses import format_kitti_poses, format_tum_poses
    return {
        "root": root,
        "raw": t.drive,
        "calib_c2c": (t.drive.parent / "calib_cam_to_cam.txt").read_bytes(),
        "calib_trk": (trk / "calib" / "0003.txt").read_bytes(),
        "oxts": (trk / "oxts" / "0003.txt").read_bytes(),
        "stamps": (t.drive / "image_02" / "timestamps.txt").read_bytes(),
        "label": (trk / "label_02" / "0003.txt").read_bytes(),
        "xml": (t.drive / "tracklet_labels.xml").read_bytes(),
        "kitti_poses": format_kitti_poses(T).encode(),
        "tum_poses": format_tum_poses(np.arange(3) * 0.1, T).encode(),
    }


P = Path("fuzzed.txt")


def _text(data: bytes) -> str:
    return decode_text(data, P)


# ------------------------------------------------------------------ parsers

@FUZZ
@given(data=st.data())
def test_calib_parser(sample, data):
    for key in ("calib_c2c", "calib_trk"):
        blob = data.draw(mutated(sample[key]))
        try:
            c = parse_calib_text(_text(blob), P)
            for k in ("P_rect_02", "P2"):
                if k in c:
                    K, T = camera_from_P(calib_matrix(c, k, (3, 4), P), P, k)
                    _finite(K, T)
        except InputError as e:
            _expect_input_error(e, P.name)


@FUZZ
@given(data=st.data())
def test_raw_and_tracking_calib_files(sample, data, tmp_path_factory):
    d = tmp_path_factory.mktemp("calib")
    shutil.copy(sample["raw"].parent / "calib_velo_to_cam.txt", d)
    shutil.copy(sample["raw"].parent / "calib_imu_to_velo.txt", d)
    (d / "calib_cam_to_cam.txt").write_bytes(data.draw(mutated(sample["calib_c2c"])))
    (d / "trk.txt").write_bytes(data.draw(mutated(sample["calib_trk"])))
    for fn, name in ((lambda: read_raw_calib(d, 2), "calib_cam_to_cam.txt"),
                     (lambda: read_tracking_calib(d / "trk.txt", 2, need_imu=True), "trk.txt")):
        try:
            c = fn()
            _finite(c.K, c.T_cam_rect0, c.T_cam_velo, c.T_velo_imu)
        except InputError as e:
            _expect_input_error(e, name)


@FUZZ
@given(data=st.data())
def test_oxts_parser(sample, data):
    try:
        rows = parse_oxts_text(_text(data.draw(mutated(sample["oxts"]))), P)
        assert rows.shape[1] == 30
        _finite(oxts_to_T_world_imu(rows, path=P))
    except InputError as e:
        _expect_input_error(e, P.name)


@FUZZ
@given(data=st.data())
def test_timestamp_parser(sample, data):
    try:
        t = parse_timestamps_text(_text(data.draw(mutated(sample["stamps"]))), P)
        _finite(t)
        assert np.all(np.diff(t) >= 0)
    except InputError as e:
        _expect_input_error(e, P.name)


@FUZZ
@given(data=st.data())
def test_label_02_parser(sample, data):
    try:
        tracks = parse_label_02(_text(data.draw(mutated(sample["label"]))), P)
        for tr in tracks.values():
            assert len(tr.frames) == len(tr.boxes)
            for b in tr.boxes:
                _finite(T_rect0_obj(*b))
    except InputError as e:
        _expect_input_error(e, P.name)


@FUZZ
@given(data=st.data())
def test_tracklet_xml_parser(sample, data):
    try:
        for tr in parse_tracklets_xml(data.draw(mutated(sample["xml"])), P):
            assert tr.poses.shape[1:] == (6,) and all(v > 0 for v in tr.size_lwh)
            _finite(tr.T_velo_obj())
    except InputError as e:
        _expect_input_error(e, P.name)


@FUZZ
@given(data=st.data())
def test_kitti_and_tum_pose_parsers(sample, data):
    for key, parse in (("kitti_poses", parse_kitti_poses), ("tum_poses", lambda s, p: parse_tum_poses(s, p)[1])):
        try:
            T = parse(_text(data.draw(mutated(sample[key]))), P)
            assert T.shape[1:] == (4, 4)
            _finite(T)
            R = T[:, :3, :3]
            assert np.allclose(R @ np.swapaxes(R, 1, 2), np.eye(3), atol=1e-6)
        except InputError as e:
            _expect_input_error(e, P.name)


@FUZZ
@given(data=st.data())
def test_trajectory_file_autodetect(sample, data, tmp_path_factory):
    p = tmp_path_factory.mktemp("traj") / "traj.txt"
    p.write_bytes(data.draw(mutated(sample[data.draw(st.sampled_from(["kitti_poses", "tum_poses"]))])))
    try:
        _finite(read_trajectory(p).T_world_cam)
    except InputError as e:
        _expect_input_error(e, "traj.txt")


@FUZZ
@given(blob=st.binary(max_size=200))
def test_velodyne_bin_reader(blob, tmp_path_factory):
    p = tmp_path_factory.mktemp("velo") / "0000000000.bin"
    p.write_bytes(blob)
    try:
        pts = read_velodyne_bin(p)
        assert pts.shape[1] == 4 and len(blob) == 16 * len(pts)
        _finite(pts[:, :3])
    except InputError as e:
        _expect_input_error(e, p.name)


# ------------------------------------------------------------------ whole drive

DRIVE_FILES = {
    "calib_cam_to_cam.txt": "../calib_cam_to_cam.txt",
    "calib_velo_to_cam.txt": "../calib_velo_to_cam.txt",
    "calib_imu_to_velo.txt": "../calib_imu_to_velo.txt",
    "oxts": "oxts/data/0000000001.txt",
    "stamps": "image_02/timestamps.txt",
    "xml": "tracklet_labels.xml",
}


@settings(max_examples=max(20, N_EXAMPLES * 2 // 3), deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_read_drive_with_one_fuzzed_file(sample, data):
    """read_drive on a drive with one file mutated: a Drive or one InputError line, never a crash."""
    which = data.draw(st.sampled_from(sorted(DRIVE_FILES)))
    target = (sample["raw"] / DRIVE_FILES[which]).resolve()
    good = target.read_bytes()
    target.write_bytes(data.draw(mutated(good)))
    try:
        d = read_drive(sample["raw"])
        _finite(d.K, *[f.T_world_cam for f in d.frames], *[T for i in d.instances for T in i.T_world_obj.values()])
    except InputError as e:
        assert "\n" not in e.line()
    finally:
        target.write_bytes(good)
