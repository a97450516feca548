"""Hybrid plant description: linear modes, guarded transitions with affine resets.

A hybrid plant is a finite set of modes. In mode :math:`q` the continuous state obeys

.. math::  \\dot x = A_q x + B_q u + c_q, \\qquad y = C_q x + D_q u,

and a transition :math:`q \\to q'` fires at the first instant when all of its conditions
hold. A condition is either linear in the state and input,
:math:`w_x^\\top x + w_u^\\top u \\;\\mathrm{op}\\; r` (conditions on outputs are rewritten
through :math:`C_q, D_q` when the plant is built), or a timer on a recorded event,
:math:`t - t_{\\mathrm{event}} \\;\\mathrm{op}\\; \\tau`. On firing, the state is reset by
the affine map :math:`x^+ = R x + r` (``R`` is :math:`n_{q'} \\times n_q`), and the
transition may record an event time.

Monitors are conditions that do not switch modes but raise a flag the first time they hold
(e.g. "the joint loosened: the model is no longer valid").
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from .expr import OPS

__all__ = [
    "Mode", "LinearCondition", "TimerCondition", "Transition", "Monitor", "HybridPlant",
    "as_matrix",
]


def as_matrix(value, shape: tuple[int, int], where: str) -> np.ndarray:
    """Convert ``value`` to a finite float matrix of ``shape`` or raise naming ``where``."""
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{where}: not a numeric matrix: {value!r}") from None
    if arr.ndim == 1 and shape[0] == 1:
        arr = arr.reshape(1, -1)
    if arr.ndim == 1 and shape[1] == 1:
        arr = arr.reshape(-1, 1)
    if arr.shape != shape:
        raise ValueError(f"{where}: expected shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        bad = np.argwhere(~np.isfinite(arr))[0]
        raise ValueError(f"{where}: entry {tuple(int(i) for i in bad)} is {arr[tuple(bad)]!r} (must be finite)")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True)
class Mode:
    """One linear mode :math:`\\dot x = A x + B u + c,\\; y = C x + D u`.

    Parameters
    ----------
    name : str
        Mode name.
    state_names : tuple of str
        Names of the ``n`` states, in order.
    A, B, C, D : ndarray
        Continuous-time matrices, shapes (n,n), (n,m), (ny,n), (ny,m).
    c : ndarray
        Affine drift (n,); zeros for a purely linear mode.
    e : ndarray or None
        Affine output offset (ny,), ``y = C x + D u + e``; ``None`` means zeros.
    """

    name: str
    state_names: tuple[str, ...]
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    c: np.ndarray
    e: np.ndarray | None = None

    def __post_init__(self) -> None:
        n = len(self.state_names)
        if n == 0:
            raise ValueError(f"modes.{self.name}: needs at least one state")
        if len(set(self.state_names)) != n:
            raise ValueError(f"modes.{self.name}.states: duplicate names in {self.state_names}")
        B = np.asarray(self.B, dtype=float)
        m = B.shape[1] if B.ndim == 2 else 1
        C = np.asarray(self.C, dtype=float)
        ny = C.shape[0] if C.ndim == 2 else 1
        w = f"modes.{self.name}"
        object.__setattr__(self, "A", as_matrix(self.A, (n, n), f"{w}.A"))
        object.__setattr__(self, "B", as_matrix(self.B, (n, m), f"{w}.B"))
        object.__setattr__(self, "C", as_matrix(self.C, (ny, n), f"{w}.C"))
        object.__setattr__(self, "D", as_matrix(self.D, (ny, m), f"{w}.D"))
        c = as_matrix(np.reshape(np.asarray(self.c, dtype=float), (n, 1)), (n, 1), f"{w}.c").ravel()
        c.setflags(write=False)
        object.__setattr__(self, "c", c)
        e = np.zeros(ny) if self.e is None else np.asarray(self.e, dtype=float)
        e = as_matrix(np.reshape(e, (-1, 1)), (ny, 1), f"{w}.e").ravel()
        e.setflags(write=False)
        object.__setattr__(self, "e", e)

    @property
    def n(self) -> int:
        return self.A.shape[0]

    @property
    def m(self) -> int:
        return self.B.shape[1]

    @property
    def ny(self) -> int:
        return self.C.shape[0]


@dataclass(frozen=True)
class LinearCondition:
    """``wx·x + wu·u  op  rhs`` in the source mode's coordinates."""

    wx: np.ndarray
    wu: np.ndarray
    op: str
    rhs: float
    text: str = ""

    def __post_init__(self) -> None:
        if self.op not in OPS:
            raise ValueError(f"condition {self.text!r}: unknown operator {self.op!r}")

    def holds(self, X: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Evaluate on the rows of ``X`` (k, n) with constant input ``u``; bool (k,)."""
        v = X @ self.wx + float(self.wu @ u)
        return _compare(v, self.op, self.rhs)


@dataclass(frozen=True)
class TimerCondition:
    """``t − t_event  op  duration``; false while ``event`` has not happened."""

    event: str
    op: str
    duration: float
    text: str = ""

    def __post_init__(self) -> None:
        if self.op not in OPS:
            raise ValueError(f"condition {self.text!r}: unknown operator {self.op!r}")

    def holds(self, t: np.ndarray, events: Mapping[str, float]) -> np.ndarray:
        if self.event not in events:
            return np.zeros(t.shape, dtype=bool)
        return _compare(t - events[self.event], self.op, self.duration)


def _compare(v: np.ndarray, op: str, rhs: float) -> np.ndarray:
    if op == ">=":
        return v >= rhs
    if op == "<=":
        return v <= rhs
    if op == ">":
        return v > rhs
    return v < rhs


Condition = LinearCondition | TimerCondition


@dataclass(frozen=True)
class Transition:
    """A guarded switch ``source → target`` with affine reset ``x⁺ = R x + r``.

    All ``conditions`` must hold (conjunction). ``event``, if given, records the firing
    time under that name (timers can refer to it).
    """

    source: str
    target: str
    conditions: tuple[Condition, ...]
    R: np.ndarray
    r: np.ndarray
    event: str | None = None
    name: str = ""

    def __post_init__(self) -> None:
        if not self.conditions:
            raise ValueError(f"transition {self.name or self.source + '->' + self.target}: no conditions")
        R = np.array(self.R, dtype=float)
        r = np.array(self.r, dtype=float).ravel()
        if R.ndim != 2 or r.shape != (R.shape[0],):
            raise ValueError(f"transition {self.name}: reset R {R.shape} and r {r.shape} do not fit")
        R.setflags(write=False)
        r.setflags(write=False)
        object.__setattr__(self, "R", R)
        object.__setattr__(self, "r", r)

    @property
    def linear(self) -> tuple[LinearCondition, ...]:
        return tuple(c for c in self.conditions if isinstance(c, LinearCondition))

    @property
    def timers(self) -> tuple[TimerCondition, ...]:
        return tuple(c for c in self.conditions if isinstance(c, TimerCondition))


@dataclass(frozen=True)
class Monitor:
    """A flag raised the first time all ``conditions`` hold in one of ``modes``."""

    name: str
    modes: tuple[str, ...]
    conditions: tuple[LinearCondition, ...]
    message: str = ""


@dataclass(frozen=True)
class HybridPlant:
    """A hybrid plant: modes, transitions, monitors, initial condition and signal names.

    Parameters
    ----------
    name : str
        Plant name.
    modes : tuple of Mode
        All modes; every mode has the same inputs and outputs (the physical actuators and
        sensors), states may differ.
    transitions : tuple of Transition
        Checked in order; the first one whose conditions hold fires.
    initial_mode : str
        Mode at ``t = 0``.
    x0 : ndarray
        Initial state in ``initial_mode``.
    input_names, output_names : tuple of str
        Names of ``u`` and ``y``.
    units : mapping
        Unit per signal name (states, inputs, outputs).
    monitors : tuple of Monitor
        Validity flags.
    """

    name: str
    modes: tuple[Mode, ...]
    transitions: tuple[Transition, ...]
    initial_mode: str
    x0: np.ndarray
    input_names: tuple[str, ...]
    output_names: tuple[str, ...]
    units: Mapping[str, str] = field(default_factory=dict)
    monitors: tuple[Monitor, ...] = ()

    def __post_init__(self) -> None:
        names = [m.name for m in self.modes]
        if len(set(names)) != len(names):
            raise ValueError(f"modes: duplicate mode names in {names}")
        byname = {m.name: m for m in self.modes}
        if self.initial_mode not in byname:
            raise ValueError(f"initial_mode: unknown mode {self.initial_mode!r}; known: {', '.join(names)}")
        for m in self.modes:
            if m.m != len(self.input_names):
                raise ValueError(f"modes.{m.name}.B: {m.m} inputs, but inputs are {self.input_names}")
            if m.ny != len(self.output_names):
                raise ValueError(f"modes.{m.name}.C: {m.ny} outputs, but outputs are {self.output_names}")
        for tr in self.transitions:
            w = f"transitions.{tr.name or tr.source + '->' + tr.target}"
            if tr.source not in byname:
                raise ValueError(f"{w}.source: unknown mode {tr.source!r}")
            if tr.target not in byname:
                raise ValueError(f"{w}.target: unknown mode {tr.target!r}")
            ns, nt = byname[tr.source].n, byname[tr.target].n
            if tr.R.shape != (nt, ns):
                raise ValueError(f"{w}.reset: R has shape {tr.R.shape}, expected ({nt}, {ns})")
            for c in tr.linear:
                if c.wx.shape != (ns,) or c.wu.shape != (len(self.input_names),):
                    raise ValueError(f"{w}: condition {c.text!r} has wrong dimensions")
        for mon in self.monitors:
            for q in mon.modes:
                if q not in byname:
                    raise ValueError(f"monitors.{mon.name}.modes: unknown mode {q!r}")
        x0 = as_matrix(np.reshape(np.asarray(self.x0, dtype=float), (-1, 1)),
                       (byname[self.initial_mode].n, 1), "x0").ravel()
        x0.setflags(write=False)
        object.__setattr__(self, "x0", x0)

    def mode(self, name: str) -> Mode:
        """The mode called ``name``."""
        for m in self.modes:
            if m.name == name:
                return m
        raise KeyError(f"unknown mode {name!r}; known: {', '.join(m.name for m in self.modes)}")

    @property
    def mode_names(self) -> tuple[str, ...]:
        return tuple(m.name for m in self.modes)

    def outgoing(self, mode: str) -> tuple[Transition, ...]:
        """Transitions leaving ``mode``, in priority order."""
        return tuple(t for t in self.transitions if t.source == mode)
