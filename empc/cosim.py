"""Co-simulation: the generated C controller, compiled with cffi, in the loop with the plant.

:func:`build_c_controller` compiles a controller folder written by :func:`empc.build.build`
into a fresh, uniquely named cffi extension module in a fresh folder (a module rebuilt at
the same path and re-imported in one process would silently be the old code) and returns a
:class:`CController`, which implements :class:`empc.sim.Controller`: the same closed loop
that drives the Python baselines drives the compiled C, with the sensor's delay and noise.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from .runtime import CTL_MAX_X, STATUS_BAD_ARG
from .sim import Sample
from .toolchain import STRICT_FLAGS, find_compiler, load_cffi

__all__ = ["CController", "build_c_controller", "STRICT_FLAGS"]


class CController:
    """A compiled controller: ``reset()``, ``step(sample)`` (reads ``sample.y`` only).

    Attributes after each step: ``phase``, ``law_index``, ``status`` of the last call, and
    ``xhat`` (the estimate the law used, current phase's coordinates).
    """

    def __init__(self, name: str, ffi, lib, ny: int, nu: int, out_dir: Path, phases: tuple[str, ...]):
        self.name, self.ffi, self.lib, self.ny, self.nu = name, ffi, lib, ny, nu
        self.out_dir, self.phase_names = out_dir, phases
        self._state = ffi.new(f"{name}_state_t *")
        self._y = ffi.new(f"{name}_meas_t *")
        self._u = ffi.new(f"{name}_out_t *")
        self._init = getattr(lib, f"{name}_init")
        self._step = getattr(lib, f"{name}_step")
        self.reset()

    def reset(self) -> None:
        st = self._init(self._state)
        if st & STATUS_BAD_ARG:
            raise RuntimeError(f"{self.name}_init returned status {st:#x} (bad argument)")
        self.phase, self.law_index, self.status = self._state.ctl.phase, 0xFFFF, 0

    def step(self, sample: Sample) -> np.ndarray:
        y = np.asarray(sample.y, dtype=np.float32)
        if y.shape != (self.ny,):
            raise ValueError(f"{self.name}: expected {self.ny} readings, got {y.shape}")
        for i in range(self.ny):
            self._y.y[i] = float(y[i])
        self.status = int(self._step(self._state, self._y, self._u))
        self.phase, self.law_index = int(self._u.phase), int(self._u.law_index)
        return np.array([self._u.u[i] for i in range(self.nu)], dtype=float)

    @property
    def xhat(self) -> np.ndarray:
        # the estimate is the head of the law's parameter (EMPC_CTL_MAX_THETA entries, the first
        # EMPC_CTL_MAX_X of which hold the estimate: the current phase's n_x of them)
        return np.array(self.ffi.unpack(self._state.ctl.theta, CTL_MAX_X), dtype=float)

    def info(self) -> dict[str, float]:
        return {"phase": float(self.phase), "status": float(self.status), "law": float(self.law_index)}


def build_c_controller(out_dir: str | os.PathLike, cdef: str, name: str, ny: int, nu: int,
                       phases: tuple[str, ...] = (), workdir: str | os.PathLike | None = None,
                       extra_compile_args: tuple[str, ...] = ("-O2",)) -> CController:
    """Compile the controller folder ``out_dir`` into a fresh cffi module and load it.

    Every generated source is first compiled on its own with the strict flags
    (``-std=c99 -Wall -Wextra -Wpedantic -Werror``); the module (whose cffi glue is not
    pedantic-clean) is then built with ``-std=c99`` and the undefined-behaviour sanitizer in
    trapping mode, so UB in the controller aborts the run instead of passing silently.

    Parameters
    ----------
    out_dir : path
        Folder written by :func:`empc.build.build`.
    cdef : str
        The API's cffi declarations (:func:`empc.codegen.controller.controller_cdef`).
    name : str
        Controller name.
    ny, nu : int
        Readings and outputs.
    workdir : path, optional
        Where the module is built (default: a new temporary folder).
    """
    find_compiler()
    out_dir = Path(out_dir)
    sources = sorted(out_dir.glob("*.c"))
    if not sources:
        raise ValueError(f"out_dir: no C sources in {str(out_dir)!r}")
    mod = load_cffi(cdef, f'#include "{name}.h"\n', sources, [out_dir], workdir,
                    prefix=f"_empc_ctl_{name}", extra_compile_args=extra_compile_args, sanitize=True)
    return CController(name, mod.ffi, mod.lib, ny, nu, out_dir, tuple(phases))
