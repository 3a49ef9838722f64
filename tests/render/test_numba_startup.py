"""The start-up shortcut of gsmap.render (gsmap/render/_numba_startup.py): numba's first
compile no longer imports the scipy.linalg package, and scipy.linalg, numba's BLAS path and
the preloaded module still behave as after a normal import."""

import subprocess
import sys
import textwrap
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

_CHILD = textwrap.dedent("""
    import sys
    sys.path.insert(0, {root!r})
    import numpy as np
    import gsmap.render.cpu  # preloads scipy.linalg.cython_blas
    assert "scipy.linalg.cython_blas" in sys.modules
    import numba

    @numba.njit(cache=False)
    def add(a):
        return a + 1.0

    assert add(1.0) == 2.0  # numba's first compile: its registries (and BLAS check) load here
    assert "scipy.linalg" not in sys.modules, "numba imported scipy.linalg anyway"
    import scipy.linalg
    import scipy.linalg.cython_blas as cb
    assert scipy.linalg.cython_blas is sys.modules["scipy.linalg.cython_blas"] is cb
    assert "dgemm" in cb.__pyx_capi__
    np.testing.assert_allclose(scipy.linalg.solve(np.eye(3) * 2.0, np.ones(3)), np.full(3, 0.5))

    @numba.njit(cache=False)
    def matvec(a, b):
        return np.dot(a, b)

    np.testing.assert_allclose(matvec(np.eye(3) * 3.0, np.ones(3)), np.full(3, 3.0))  # BLAS through numba
    print("ok")
""")


def test_numba_start_up_skips_scipy_linalg_and_keeps_blas_working():
    out = subprocess.run([sys.executable, "-c", _CHILD.format(root=str(ROOT))], capture_output=True, text=True,
                         timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    assert out.stdout.strip().endswith("ok")


def test_preload_is_a_no_op_once_scipy_linalg_is_imported():
    child = textwrap.dedent(f"""
        import sys
        sys.path.insert(0, {str(ROOT)!r})
        import scipy.linalg
        from gsmap.render._numba_startup import preload_cython_blas
        assert preload_cython_blas() is False
        print("ok")
    """)
    out = subprocess.run([sys.executable, "-c", child], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
