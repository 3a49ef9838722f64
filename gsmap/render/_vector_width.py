"""512-bit vectors for the kernels whose loops LLVM vectorises by itself, where the CPU has them.

LLVM's tuning for Intel's AVX-512 CPUs prefers 256-bit vectors (on the first of them 512-bit
code lowered the clock), so numba's auto-vectorised loops use eight float32 or four float64
lanes even where the cores run two 512-bit FMA units (AMD's Zen 4 and Zen 5 have no such
preference in LLVM's tuning: there the attribute asks for what LLVM does anyway).
``wide_vectors()``, called at the top of a kernel (or of a ``prange`` body), gives the
function being compiled LLVM's
``"prefer-vector-width"="512"`` and ``"min-legal-vector-width"="512"`` attributes, so that its
loops vectorise 16 float32 / 8 float64 lanes wide; the lanes compute what they computed
before (bit for bit: no reassociation changes in those loops).

Measured on the benchmark VM (CPU features of an Intel Xeon with AVX-512 FP16 and AMX,
reported to LLVM as "rocketlake"; the kernels alone on the captured inputs of a 50k/621x188
step): the forward compositing 1.10x, the projection 1.15x, the backward compositing's
Vec16 loop 1.04-1.06x on top of its 1.12x from two half rows a step; the binning 1.02x and
the projection's VJP 1.03x (not applied: within the noise).  Only where the target has
AVX-512F and VBMI2 (Ice Lake and later, Zen 4 and later); on the first AVX-512 parts
(Skylake-SP, Cascade Lake), where the clock penalty is real, and on CPUs without AVX-512 the
call does nothing.  The decision comes from the target's CPU features, which numba's cache
keys its compiled code on, so a cached kernel always matches it.
"""

from __future__ import annotations

import llvmlite.binding as llvm
from numba.core import config, types
from numba.extending import intrinsic


def _target_features() -> str:
    """numba's target CPU features (NUMBA_CPU_FEATURES when set, else the host's)."""
    return config.CPU_FEATURES if config.CPU_FEATURES else llvm.get_host_cpu_features().flatten()


def _has_wide_vectors(features: str) -> bool:
    feats = set(features.split(","))
    return "+avx512f" in feats and "+avx512vbmi2" in feats


WIDE_VECTORS = _has_wide_vectors(_target_features())
_ATTRIBUTES = ('"prefer-vector-width"="512"', '"min-legal-vector-width"="512"')


@intrinsic
def wide_vectors(typingctx):
    """Give the calling function 512-bit vectors where WIDE_VECTORS (a no-op elsewhere)."""

    def codegen(context, builder, signature, args):
        if WIDE_VECTORS:
            # llvmlite's attribute set accepts only attributes without a value; LLVM reads
            # these key="value" ones from the function's definition as they are written
            for attr in _ATTRIBUTES:
                set.add(builder.function.attributes, attr)
        return context.get_dummy_value()

    return types.void(), codegen
