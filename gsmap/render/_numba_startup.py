"""Cut numba's start-up: skip the scipy.linalg package import that its BLAS check triggers.

numba's first compile or cache load in a process imports ``numba.np.arraymath``, which runs
``import scipy.linalg.cython_blas`` only to learn whether BLAS is there (``_check_blas``).
That imports the whole ``scipy.linalg`` package first: 0.2-0.4 s of numba's first dispatch
on the 2-core benchmark machine measured alone, about 0.1 s of gsmap's import-plus-first-render
in alternating fresh processes (0.80 -> 0.72 s); the renderer's kernels call no BLAS.  ``preload_cython_blas`` loads that one extension module under its full name
instead (a few ms): numba's check finds it in ``sys.modules``, and numba's BLAS binding,
should any numba code call ``np.dot``, imports it by the same name and gets the same module.
When ``scipy.linalg`` itself is imported later it is imported as usual, and the preloaded
module is set as its ``cython_blas`` attribute, as a normal import would have left it.
Anything unexpected leaves numba to import scipy.linalg itself, as without this module.
"""

from __future__ import annotations

import importlib.abc
import importlib.machinery
import importlib.util
import sys
from pathlib import Path

_NAME = "scipy.linalg.cython_blas"


class _AttachOnImport(importlib.abc.MetaPathFinder):
    """When ``scipy.linalg`` is imported, wrap its loader so that the preloaded
    ``cython_blas`` becomes the package's attribute; removes itself after one use."""

    def find_spec(self, fullname, path=None, target=None):
        if fullname != "scipy.linalg":
            return None
        sys.meta_path.remove(self)
        spec = importlib.util.find_spec(fullname)
        if spec is None or spec.loader is None:
            return spec
        loader = spec.loader
        exec_module = loader.exec_module

        def exec_and_attach(module):
            exec_module(module)
            blas = sys.modules.get(_NAME)
            if blas is not None and not hasattr(module, "cython_blas"):
                module.cython_blas = blas

        loader.exec_module = exec_and_attach
        return spec


def preload_cython_blas() -> bool:
    """Load ``scipy.linalg.cython_blas`` without running ``scipy.linalg/__init__``.
    Returns whether it did (False: already imported, or scipy is laid out differently)."""
    if "scipy.linalg" in sys.modules or _NAME in sys.modules:
        return False
    try:
        scipy_spec = importlib.util.find_spec("scipy")
        if scipy_spec is None or not scipy_spec.submodule_search_locations:
            return False
        linalg = Path(next(iter(scipy_spec.submodule_search_locations))) / "linalg"
        path = next((linalg / f"cython_blas{sfx}" for sfx in importlib.machinery.EXTENSION_SUFFIXES
                     if (linalg / f"cython_blas{sfx}").is_file()), None)
        if path is None:
            return False
        loader = importlib.machinery.ExtensionFileLoader(_NAME, str(path))
        spec = importlib.util.spec_from_file_location(_NAME, str(path), loader=loader)
        module = importlib.util.module_from_spec(spec)
        loader.exec_module(module)
    except Exception:  # noqa: BLE001 - any surprise: numba imports scipy.linalg itself
        return False
    sys.modules[_NAME] = module
    sys.meta_path.insert(0, _AttachOnImport())
    return True
