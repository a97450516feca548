"""Compile a generated observer with the host compiler through cffi, and drive it from Python.

Every build is a fresh, uniquely named extension module in a fresh directory (rebuilding a
module of the same name in one process would silently return the old code). A missing
compiler raises :class:`CompilerNotFound` — callers (tests) must fail, never pass.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..codegen.observer import generate_observer, observer_cdef
from ..runtime import STATUS_BAD_ARG, runtime_cdef
from ..toolchain import STRICT_FLAGS, CompilerNotFound, compile_strict, find_compiler, load_cffi
from .design import ObserverDesign

__all__ = ["CompilerNotFound", "find_compiler", "STRICT_FLAGS", "compile_strict", "CObserverLib",
           "build_c_observer", "CObserver"]

#: Runtime helpers exported to Python for the bit-exactness tests.
RUNTIME_FUNCTIONS = ("empc_rshift_round_q63", "empc_sat_q31", "empc_q31_from_f32")


class CObserverLib:
    """A compiled observer: ``ffi``, ``lib`` and where it was built."""

    def __init__(self, design: ObserverDesign, ffi, lib, out_dir: Path):
        self.design, self.ffi, self.lib, self.out_dir = design, ffi, lib, out_dir

    def fn(self, what: str, variant: str):
        return getattr(self.lib, f"{self.design.name}_{what}_{variant}")


def build_c_observer(design: ObserverDesign, workdir: str | os.PathLike,
                     extra_compile_args: tuple[str, ...] = ("-O2", "-ffp-contract=off"),
                     sanitize: bool = False) -> CObserverLib:
    """Generate, strictly compile and load the observer as a fresh cffi module.

    ``workdir`` must be a directory owned by the caller (e.g. a pytest ``tmp_path``); the
    output goes into a new uniquely named sub-directory. ``-ffp-contract=off`` keeps the
    float32 variant bit-identical to the Python float32 model (no fused multiply-add).
    With ``sanitize`` the module is built with ``-fsanitize=undefined
    -fsanitize-undefined-trap-on-error`` (and, always, ``-fno-wrapv``, since Python's CFLAGS
    define signed overflow): any undefined behaviour (signed overflow, bad shifts,
    misaligned access) kills the process with SIGILL instead of passing silently.
    """
    find_compiler()
    out = generate_observer(design, Path(workdir) / f"build_{os.urandom(6).hex()}" / "gen")
    c_files = sorted(out.glob("*.c"))
    mod = load_cffi(observer_cdef(design) + runtime_cdef(functions=RUNTIME_FUNCTIONS),
                    f'#include "{design.name}.h"\n#include "empc_fixed.h"\n', c_files, [out],
                    out.parent, prefix=f"_empc_obs_{design.name}",
                    extra_compile_args=extra_compile_args, sanitize=sanitize)
    return CObserverLib(design, mod.ffi, mod.lib, out)


class CObserver:
    """The compiled observer behind the Python runtime API (``step/reset/input``).

    ``variant`` is ``"q31"`` (estimates as int64 Q31 values, inputs in Q31) or ``"f32"``.
    """

    def __init__(self, clib: CObserverLib, variant: str, mode: str):
        if variant not in ("q31", "f32"):
            raise ValueError(f"variant: must be 'q31' or 'f32', got {variant!r}")
        self.c, self.variant, self.design = clib, variant, clib.design
        ffi = clib.ffi
        self._T = "int32_t" if variant == "q31" else "float"
        self.state = ffi.new(f"{self.design.name}_{variant}_state_t *")
        self._x = ffi.new(f"{self._T}[]", max(self.design.nx_max, 1))
        self._y = ffi.new("float[]", self.design.ny)
        self._u = ffi.new(f"{self._T}[]", self.design.m)
        self._e = ffi.new(f"{self._T}[]", self.design.ny)
        st = clib.fn("init", variant)(self.state, self.design.mode_index(mode))
        if st != 0:
            raise ValueError(f"init: status {st}")
        self.status = 0

    @property
    def mode(self) -> int:
        return int(self.c.fn("mode", self.variant)(self.state))

    def _nx(self) -> int:
        return self.design.modes[self.mode].n

    def _out(self, n: int) -> np.ndarray:
        dt = np.int64 if self.variant == "q31" else np.float32
        return np.array([self._x[i] for i in range(n)], dtype=dt)

    def step(self, y) -> np.ndarray:
        y32 = np.asarray(y, np.float32).ravel()
        for i in range(self.design.ny):
            self._y[i] = float(y32[i])
        self.status = int(self.c.fn("step", self.variant)(self.state, self._y, self._x))
        return self._out(self._nx())

    def reset(self, name: str, x) -> np.ndarray:
        k = self.design.reset_index(name)
        x = np.asarray(x)
        for i in range(x.size):
            self._x[i] = int(x[i]) if self.variant == "q31" else float(x[i])
        st = int(self.c.fn("reset", self.variant)(self.state, k, self._x))
        if st & STATUS_BAD_ARG:
            raise ValueError(f"reset: {name!r} rejected by the C runtime (BAD_ARG)")
        self.status |= st
        return self._out(self._nx())

    def set(self, x=None, e=None) -> int:
        """Set the delayed prior and/or the offsets (``empc_obs_set_*``); returns the status."""
        ffi = self.c.ffi
        cx = ffi.NULL if x is None else ffi.new(f"{self._T}[]", [int(v) if self.variant == "q31" else float(v) for v in x])
        ce = ffi.NULL if e is None else ffi.new(f"{self._T}[]", [int(v) if self.variant == "q31" else float(v) for v in e])
        return int(self.c.fn("set", self.variant)(self.state, cx, ce))

    def reset_status(self, k: int) -> int:
        """Raw reset call by index (for bad-argument tests); returns the status."""
        return int(self.c.fn("reset", self.variant)(self.state, k, self._x))

    def input(self, u) -> None:
        u = np.asarray(u).ravel()
        for i in range(self.design.m):
            self._u[i] = int(u[i]) if self.variant == "q31" else float(u[i])
        self.status |= int(self.c.fn("input", self.variant)(self.state, self._u))

    def offset(self) -> np.ndarray:
        self.c.fn("offset", self.variant)(self.state, self._e)
        dt = np.int64 if self.variant == "q31" else np.float32
        return np.array([self._e[i] for i in range(self.design.ny)], dtype=dt)
