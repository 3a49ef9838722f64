"""The cpu backend's per-call arrays: numpy's arrays, without its huge-page advice when big;
and the malloc thresholds that let freed blocks be reused without faulting their pages in again."""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from gsmap.render import _alloc as A


def _vm_flags(addr: int) -> list[str]:
    """VmFlags of the mapping of this process that holds address addr (Linux smaps)."""
    flags, inside = None, False
    with open("/proc/self/smaps") as f:
        for line in f:
            head = line.split()[0]
            if "-" in head and not head.endswith(":"):
                lo, hi = (int(x, 16) for x in head.split("-"))
                inside = lo <= addr < hi
            elif inside and head == "VmFlags:":
                flags = line.split()[1:]
                break
    assert flags is not None, f"no mapping holds {addr:#x}"
    return flags


@pytest.mark.parametrize("make", [A.empty, A.zeros])
@pytest.mark.parametrize("shape,dtype", [((1 << 20, 16), np.float32), (5_000_001, np.uint8), ((3,), np.int64),
                                         ((2, 3, 3), np.int32), (0, np.float32)])
def test_arrays_have_the_shape_dtype_and_layout_asked_for(make, shape, dtype):
    a = make(shape, dtype)
    assert a.shape == (shape if isinstance(shape, tuple) else (shape,))
    assert a.dtype == np.dtype(dtype) and a.flags["C_CONTIGUOUS"] and a.flags["WRITEABLE"]
    if make is A.zeros:
        assert not a.any()
    a[...] = 1  # writable throughout
    assert int(a.sum()) == a.size


def _advised(a: np.ndarray) -> bool:
    """The middle of a's memory lies in a mapping advised MADV_HUGEPAGE (smaps flag hg);
    numpy advises from the first page boundary inside its block, not the block's start."""
    a.reshape(-1)[:: max(1, 4096 // a.itemsize)] = 0  # touched
    return "hg" in _vm_flags(a.ctypes.data + a.nbytes // 2)


_FRESH_PROCESS_CHECK = """
import sys
sys.path[:0] = {paths!r}
import numpy as np
from gsmap.render import _alloc as A
from test_render_alloc import _advised
n = (A.HUGEPAGE_ADVICE_BYTES // 4) * 16  # 64 MiB of float32: a mapping of its own
print(int(_advised(A.empty(n, np.float32))), int(_advised(A.zeros((n // 16, 16), np.float32))),
      int(A.empty(1000, np.float32).base is None), int(_advised(np.empty(n, np.float32))))
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc/self/smaps")
def test_big_arrays_carry_no_huge_page_advice():
    """In a fresh process (in a long one, memory that numpy advised and freed keeps its advice
    when malloc hands it out again, to anyone): ours carry none; numpy's own array of the same
    size does where numpy's advice is on."""
    paths = [str(Path(__file__).resolve().parent), str(Path(A.__file__).resolve().parents[2])]
    out = subprocess.run([sys.executable, "-c", _FRESH_PROCESS_CHECK.format(paths=paths)], capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    ours_empty, ours_zeros, small_from_numpy, numpy_big = (int(v) for v in out.stdout.split())
    assert (ours_empty, ours_zeros) == (0, 0)
    assert small_from_numpy == 1  # numpy's own allocation below the threshold
    if np._core.multiarray._get_madvise_hugepage() and Path("/sys/kernel/mm/transparent_hugepage/enabled").exists():
        assert numpy_big == 1  # the check itself sees advice where there is some


REUSE_BYTES = 3 << 20  # below numpy's huge-page advice
REUSE_PAGES = REUSE_BYTES // 4096

_REUSE_CHECK = """
import resource, sys
sys.path[:0] = {paths!r}
import numpy as np
import gsmap.render.cpu  # noqa: F401  (sets malloc's thresholds unless told not to)
from gsmap.render import _alloc as A

def faults_touching(nbytes):
    a = np.empty(nbytes, np.uint8)
    f0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    a[::4096] = 1
    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt - f0

faults_touching({nbytes})  # allocated, touched, freed
print(faults_touching({nbytes}), A.keep_freed_memory())
"""


def _reuse_run(env_extra: dict) -> tuple[int, bool]:
    """(page faults touching a REUSE_BYTES block allocated after one of the same size was
    freed, whether keep_freed_memory() sets the thresholds) in a fresh process."""
    paths = [str(Path(A.__file__).resolve().parents[2])]
    cleared = A.USER_MALLOC_SETTINGS + (A.OPT_OUT_ENV,)
    env = {k: v for k, v in os.environ.items() if k not in cleared}
    env.update(env_extra)
    out = subprocess.run([sys.executable, "-c", _REUSE_CHECK.format(paths=paths, nbytes=REUSE_BYTES)],
                         capture_output=True, text=True, env=env, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    faults, set_here = out.stdout.split()
    return int(faults), set_here == "True"


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt")
def test_freed_memory_is_reused_without_faulting_it_in_again():
    """With the cpu backend loaded, a block freed and asked for again comes back with its pages
    in place (the renderer's per-call arrays, a training loop's tensors)."""
    faults, set_here = _reuse_run({})
    assert set_here
    assert faults < REUSE_PAGES // 10, faults


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt")
def test_a_users_malloc_settings_are_kept():
    """malloc's own environment wins: mmaps from 128 KiB on, so each block faults in afresh."""
    faults, set_here = _reuse_run({"MALLOC_TRIM_THRESHOLD_": "131072", "MALLOC_MMAP_THRESHOLD_": "131072"})
    assert not set_here
    assert faults > REUSE_PAGES * 9 // 10, faults


def test_keeping_freed_memory_can_be_turned_off(monkeypatch):
    monkeypatch.setenv(A.OPT_OUT_ENV, "0")
    assert not A.keep_freed_memory()


@pytest.mark.parametrize("shape", [(0, 16), (1, 16), (50_000, 16), ((A.HUGEPAGE_ADVICE_BYTES // 64) + 3, 16)])
def test_cache_line_arrays(shape):
    """A.empty_lines: C-contiguous, writable, the shape and dtype asked for, data on a 64-byte
    boundary (a 16-float row is one cache line), also on the big (numba-allocated) path."""
    a = A.empty_lines(shape, np.float32)
    assert a.shape == shape and a.dtype == np.float32
    assert a.flags["C_CONTIGUOUS"] and a.flags["WRITEABLE"]
    assert a.size == 0 or a.ctypes.data % A.CACHE_LINE == 0  # (an empty array has no data to place)
    a[...] = 1.0  # the whole view lies inside its buffer
    assert float(a.sum()) == a.size


def test_projected_rows_and_tile_scratch_start_on_cache_lines(monkeypatch):
    from gsmap.render import _kernels as K
    from gsmap.render import cpu as C
    from gsmap.render import render_rgbd
    from gsmap.render.scenes import edge_case_scene

    seen = []
    frame = C._frame

    def spy(rows, *args):
        seen.append(rows.ctypes.data % 64)
        return frame(rows, *args)

    monkeypatch.setattr(C, "_frame", spy)
    g, cam = edge_case_scene(1)
    render_rgbd(g, cam, backend="cpu")
    assert seen == [0]
    for dtype in (np.float32, np.float64, np.int32):  # the kernels' scratch planes
        for n in (1, 255, 2304, 2320):
            s = K._empty_lines(n, dtype)
            assert s.shape == (n,) and s.dtype == dtype and s.ctypes.data % 64 == 0
