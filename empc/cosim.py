"""Co-simulation: the generated C controller (or observer), compiled with cffi, driven from Python.

:func:`build_c_controller` compiles a controller folder written by :func:`empc.build.build`
into a fresh, uniquely named cffi extension module in a fresh folder (a module rebuilt at
the same path and re-imported in one process would silently be the old code) and returns a
:class:`CController`, which implements :class:`empc.sim.Controller`: the same closed loop
that drives the Python baselines drives the compiled C, with the sensor's delay and noise.
:func:`build_c_observer` does the same for a generated observer alone (:class:`CObserver`,
the Python runtime API ``step/reset/input`` over the C).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from .codegen.observer import generate_observer, observer_cdef
from .observer.design import ObserverDesign
from .runtime import CTL_MAX_X, STATUS_BAD_ARG, runtime_cdef
from .sim import Sample
from .toolchain import STRICT_FLAGS, find_compiler, load_cffi

__all__ = ["CController", "build_c_controller", "compile_controller", "STRICT_FLAGS", "CObserverLib",
           "build_c_observer", "CObserver"]

#: Runtime helpers exported to Python with a compiled observer (the bit-exactness tests).
OBSERVER_RUNTIME_FUNCTIONS = ("empc_rshift_round_q63", "empc_sat_q31", "empc_q31_from_f32")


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


def compile_controller(cfg, res, workdir=None) -> CController:
    """The C controller of a build (:func:`empc.build.build`) compiled through cffi.

    ``cfg`` is the build's :class:`empc.config.Config`, ``res`` its
    :class:`empc.build.BuildResult` (written to ``res.out_dir``).
    """
    from .build import controller_parts
    from .codegen.controller import controller_cdef

    if res.out_dir is None:
        raise ValueError("res: the build was not written to a folder")
    phases, switches, initial = controller_parts(cfg, res.designs, res.trees, res.fixed)
    cdef = controller_cdef(cfg.name, phases, switches, res.observer, cfg.Ts, cfg.sensor.outputs,
                           cfg.plant.input_names, initial)
    return build_c_controller(res.out_dir, cdef, cfg.name, len(cfg.sensor.outputs),
                              len(cfg.plant.input_names), tuple(p.name for p in phases), workdir)


# ----------------------------------------------------------------------------- the observer alone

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
    mod = load_cffi(observer_cdef(design) + runtime_cdef(functions=OBSERVER_RUNTIME_FUNCTIONS),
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
