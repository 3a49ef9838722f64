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

import numpy as np
from numba import njit

HUGEPAGE_ADVICE_BYTES = 1 << 22  # numpy advises huge pages from this size on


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
