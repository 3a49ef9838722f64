"""The cpu backend's per-call arrays, allocated without numpy's huge-page advice.

numpy advises the kernel to back every allocation of 4 MiB or more with transparent huge
pages (``madvise(MADV_HUGEPAGE)``, where THP is in "madvise" mode).  The renderer
allocates its arrays afresh on each call, and glibc hands blocks over 32 MiB back to the
system on free, so every call faults them in again.  On the 2-core benchmark VM a huge-page
fault cost about 3 ms per 2 MiB, some twelve times a 4 KiB fault per byte: the 64 MiB of
projected rows of a 1M-Gaussian render took 95-120 ms to project instead of 18-26 ms, in
every other call (the forward 1M render: median 226-231 ms with the advice, 161-162 ms
without, 10 calls each in four alternating processes).  Huge pages bought nothing
measurable there (binning and compositing read the rows within the noise either way), so
arrays of that size come from numba's runtime allocator, which gives no advice; smaller
ones from numpy, whose own allocation is faster than a call into numba (0.2 vs 5 us).
"""

from __future__ import annotations

import ctypes
import math
import os
import sys

import numpy as np
from numba import njit

HUGEPAGE_ADVICE_BYTES = 1 << 22  # numpy advises huge pages from this size on

# glibc's malloc, left to itself, hands the top of its heap back to the kernel once more than
# twice its (dynamic) mmap threshold lies free there, and serves blocks over that threshold with
# mmaps of their own, unmapped on free: a process that allocates and frees the same few MiB
# again and again (a training step: the renderer's per-call arrays, torch's tensors of the loss)
# faults their pages in again each time.  In a fresh process the 50k step at 621x188 faulted
# 330-1455 pages per step (1.3-3.6 us each on the benchmark VM); with the thresholds below, 0-20.
# Fresh processes, bench/results/render_malloc.json: the 50k step 1.07x, the 300k forward 1.37x,
# a torch loss alone 1.55x.  A long process whose glibc has already raised its own thresholds
# (bench/render.py's) gains nothing.  The price: up to TRIM_THRESHOLD_BYTES of freed heap stays
# with the process.
TRIM_THRESHOLD_BYTES = 256 << 20
MMAP_THRESHOLD_BYTES = 32 << 20  # glibc's largest; bigger blocks still get mmaps of their own
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3  # mallopt parameters (malloc.h)
OPT_OUT_ENV = "GSMAP_KEEP_FREED_MEMORY"
USER_MALLOC_SETTINGS = ("MALLOC_TRIM_THRESHOLD_", "MALLOC_MMAP_THRESHOLD_", "GLIBC_TUNABLES")


def keep_freed_memory() -> bool:
    """Raise glibc malloc's trim and mmap thresholds for this process (mallopt), unless the
    user set malloc's tunables, or GSMAP_KEEP_FREED_MEMORY=0, or the C library is not glibc.
    Returns whether they were set."""
    if not sys.platform.startswith("linux") or os.environ.get(OPT_OUT_ENV, "1") == "0":
        return False
    if any(k in os.environ for k in USER_MALLOC_SETTINGS):
        return False
    try:
        libc = ctypes.CDLL("libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):  # musl and others
        return False
    mallopt.argtypes, mallopt.restype = (ctypes.c_int, ctypes.c_int), ctypes.c_int
    mmap_set = mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES) == 1  # mallopt returns 1 on success
    trim_set = mallopt(_M_TRIM_THRESHOLD, TRIM_THRESHOLD_BYTES) == 1
    return mmap_set and trim_set


@njit(cache=True, nogil=True)
def _nrt_empty(shape, dtype):
    return np.empty(shape, dtype)


@njit(cache=True, nogil=True)
def _nrt_zeros(shape, dtype):
    return np.zeros(shape, dtype)


def _shape(shape) -> tuple:
    return tuple(int(s) for s in shape) if isinstance(shape, tuple) else (int(shape),)


def _big(shape: tuple, dtype) -> bool:
    n = np.dtype(dtype).itemsize
    for s in shape:
        n *= s
    return n >= HUGEPAGE_ADVICE_BYTES


def empty(shape, dtype) -> np.ndarray:
    """np.empty(shape, dtype), C-contiguous, without huge-page advice."""
    s = _shape(shape)
    return _nrt_empty(s, dtype) if _big(s, dtype) else np.empty(s, dtype)


def zeros(shape, dtype) -> np.ndarray:
    """np.zeros(shape, dtype), C-contiguous, without huge-page advice."""
    s = _shape(shape)
    return _nrt_zeros(s, dtype) if _big(s, dtype) else np.zeros(s, dtype)


CACHE_LINE = 64


def empty_lines(shape, dtype) -> np.ndarray:
    """empty(shape, dtype) whose data starts on a 64-byte cache-line boundary (numpy and
    numba align to 16 / 32 bytes): an array of 64-byte rows then has one cache line per row,
    which one prefetch brings in whole.  A view into a slightly larger buffer."""
    s = _shape(shape)
    nbytes = math.prod(s) * np.dtype(dtype).itemsize
    raw = empty(nbytes + CACHE_LINE, np.uint8)
    off = -raw.ctypes.data % CACHE_LINE
    return raw[off:off + nbytes].view(dtype).reshape(s)
