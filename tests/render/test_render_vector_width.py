"""The 512-bit vector attribute (gsmap/render/_vector_width.py): where the target has the
vectors, a loop of a function that asks for them compiles to 512-bit registers and computes
what it computed before; elsewhere nothing changes."""

import numpy as np
import pytest
from numba import njit

from gsmap.render import _vector_width as VW


def _target_cpu() -> str:
    """numba's target CPU name (NUMBA_CPU_NAME when set, else the host's)."""
    import llvmlite.binding as llvm
    from numba.core import config

    return config.CPU_NAME or llvm.get_host_cpu_name()


def test_decision_follows_the_cpu_features():
    assert VW._has_wide_vectors("+avx2,+avx512f,+avx512vbmi2,+fma")
    assert not VW._has_wide_vectors("+avx2,+avx512f,-avx512vbmi2,+fma")  # Skylake-SP / Cascade Lake
    assert not VW._has_wide_vectors("+avx2,-avx512f,+fma")
    assert not VW._has_wide_vectors("")


def _axpy(wide):
    @njit(cache=False)
    def f(a, x, y, out):
        if wide:
            VW.wide_vectors()
        for i in range(x.shape[0]):
            out[i] = a * x[i] + y[i] * y[i]
    return f


def test_wide_loop_compiles_as_asked_and_computes_the_same():
    rng = np.random.default_rng(0)
    x, y = (rng.standard_normal(1003).astype(np.float32) for _ in range(2))
    outs = {}
    asm = {}
    for wide in (False, True):
        f = _axpy(wide)
        outs[wide] = np.empty_like(x)
        f(np.float32(1.7), x, y, outs[wide])
        sig = f.signatures[0]
        asm[wide] = f.inspect_asm(sig)
        ir = f.inspect_llvm(sig)
        assert ('"prefer-vector-width"="512"' in ir) == (wide and VW.WIDE_VECTORS)
    np.testing.assert_array_equal(outs[True], outs[False])
    np.testing.assert_allclose(outs[True], np.float32(1.7) * x + y * y, rtol=1e-6)
    if not VW.WIDE_VECTORS:
        pytest.skip("the target has no AVX-512F + VBMI2: the attribute is not applied")
    assert "zmm" in asm[True]
    # without the attribute the loop gets LLVM's default width for the CPU: 512-bit on AMD's
    # Zen 4 and Zen 5 (no 256-bit preference in their tuning), 256-bit on Intel's AVX-512 CPUs
    default_is_512 = _target_cpu() in ("znver4", "znver5")
    assert ("zmm" in asm[False]) == default_is_512
