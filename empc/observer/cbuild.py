"""Compatibility name (for ``tests/test_observer_c.py``, which another branch owns): the
compiled observer lives in :mod:`empc.cosim` (``build_c_observer``, ``CObserver``) and the
compiler in :mod:`empc.toolchain`. Remove once the test imports them from there.

Forwarded dynamically so that ``empc.observer`` does not import ``empc.codegen`` (which imports
``empc.observer``).
"""

import importlib as _importlib

_NAMES = {"CObserverLib": "empc.cosim", "build_c_observer": "empc.cosim", "CObserver": "empc.cosim",
          "CompilerNotFound": "empc.toolchain", "find_compiler": "empc.toolchain",
          "STRICT_FLAGS": "empc.toolchain", "compile_strict": "empc.toolchain"}
__all__ = list(_NAMES)


def __getattr__(name):
    if name in _NAMES:
        return getattr(_importlib.import_module(_NAMES[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
