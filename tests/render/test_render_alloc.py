"""The cpu backend's per-call arrays: numpy's arrays, without its huge-page advice when big."""

import sys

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


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc/self/smaps")
def test_big_arrays_carry_no_huge_page_advice():
    n = (A.HUGEPAGE_ADVICE_BYTES // 4) * 16  # 64 MiB of float32: a mapping of its own
    assert not _advised(A.empty(n, np.float32))
    assert not _advised(A.zeros((n // 16, 16), np.float32))
    assert A.empty(1000, np.float32).base is None  # numpy's own allocation below the threshold
    # (numpy's np.empty of the same size is advised, where its huge-page advice is on)

