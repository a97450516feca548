"""Hybrid MPC controller in Python: phases (one MPC law each) and a phase supervisor.

This is the Python reference of the generated C controller. At sample :math:`k`:

1. the state source gives the estimate :math:`\\hat x_k` in the current phase's
   coordinates (full state: the plant state mapped through the resets applied so far);
2. the supervisor checks the switches leaving the phase, in order; the first whose
   conditions all hold fires: :math:`\\hat x^+ = R\\hat x + r`, the phase changes (at most
   one switch per sample);
3. the parameter :math:`\\theta = [\\hat x; u_{k-1}; r]` is clamped to the phase law's box
   and the law gives :math:`u_k`, saturated to the input bounds.

A switch condition is linear in :math:`[\\hat x; u_{k-1}]` of the source phase, or a timer
on the time spent in the phase.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from .hybrid import LinearCondition, TimerCondition
from .mpc import CondensedMPC, solve_condensed
from .runtime import STATUS_CLAMPED, STATUS_FALLBACK
from .sim import Sample

__all__ = ["Phase", "PhaseSwitch", "HybridMPC", "OnlineLaw", "SolutionLaw", "STATUS_CLAMPED", "STATUS_FALLBACK"]


class OnlineLaw:
    """The MPC solved online (DAQP) at each θ: the reference the explicit law must match.

    Where the QP is infeasible at θ, the last feasible first move is held and
    :data:`STATUS_FALLBACK` is set.
    """

    def __init__(self, cmpc: CondensedMPC):
        self.cmpc = cmpc

    def __call__(self, theta_phys: np.ndarray) -> tuple[np.ndarray | None, int]:
        z, _ = solve_condensed(self.cmpc, theta_phys)
        if z is None:
            return None, STATUS_FALLBACK
        return self.cmpc.first_move(theta_phys, z), 0


class SolutionLaw:
    """The explicit solution of the condensed mpQP evaluated in Python (point location by
    the solver's region list). Outside every region (infeasible θ): ``None`` and
    :data:`STATUS_FALLBACK`."""

    def __init__(self, cmpc: CondensedMPC, solution):
        self.cmpc, self.solution = cmpc, solution

    def __call__(self, theta_phys: np.ndarray) -> tuple[np.ndarray | None, int]:
        z = self.solution.evaluate(self.cmpc.scale_theta(theta_phys))
        if z is None:
            return None, STATUS_FALLBACK
        return self.cmpc.first_move(theta_phys, z), 0


@dataclass(frozen=True)
class PhaseSwitch:
    """Supervisor rule ``source → target``: conditions on ``[x̂; u_prev]`` and timers
    (``event`` ``"phase"`` = time since entering the source phase), reset ``x̂⁺ = R x̂ + r``."""

    source: str
    target: str
    conditions: tuple[LinearCondition | TimerCondition, ...]
    R: np.ndarray
    r: np.ndarray
    name: str = ""


@dataclass(frozen=True)
class Phase:
    """One controller phase: its law, θ box and fixed reference values.

    Parameters
    ----------
    name : str
    law : callable
        ``law(θ_phys) -> (u or None, status)``.
    theta_min, theta_max : ndarray
        Box the parameter is clamped to.
    n_x : int
        Number of states in this phase's coordinates.
    references : tuple of float
        Values of the reference parameters (θ's last block).
    u_min, u_max : ndarray
        Output saturation.
    """

    name: str
    law: Callable[[np.ndarray], tuple[np.ndarray | None, int]]
    theta_min: np.ndarray
    theta_max: np.ndarray
    n_x: int
    references: tuple[float, ...] = ()
    u_min: np.ndarray = field(default_factory=lambda: np.array([-np.inf]))
    u_max: np.ndarray = field(default_factory=lambda: np.array([np.inf]))


class HybridMPC:
    """Phases + supervisor, driven by a state source (see the module docstring).

    Parameters
    ----------
    phases : sequence of Phase
    switches : sequence of PhaseSwitch
    initial : str
        Initial phase.
    state_source : callable
        ``state_source(sample) -> x`` in the coordinates of the *initial* phase (e.g. the
        full plant state in absolute coordinates); the controller applies its own resets.
    n_u : int
    """

    def __init__(self, phases: Sequence[Phase], switches: Sequence[PhaseSwitch], initial: str,
                 state_source: Callable[[Sample], np.ndarray], n_u: int = 1):
        self.phases = {p.name: p for p in phases}
        if initial not in self.phases:
            raise ValueError(f"initial phase {initial!r} unknown; phases: {', '.join(self.phases)}")
        for s in switches:
            for end in (s.source, s.target):
                if end not in self.phases:
                    raise ValueError(f"switch {s.name or s.source + '->' + s.target}: unknown phase {end!r}")
        self.switches = tuple(switches)
        self.initial, self.state_source, self.n_u = initial, state_source, n_u
        self.reset()

    def reset(self) -> None:
        self.phase = self.initial
        n0 = self.phases[self.initial].n_x
        self.R_acc, self.r_acc = np.eye(n0), np.zeros(n0)
        self.u_prev = np.zeros(self.n_u)
        self.t_enter = 0.0
        self.status = 0
        self.history: list[tuple[float, str]] = [(0.0, self.initial)]
        self.x_hat = np.zeros(n0)

    def _estimate(self, s: Sample) -> np.ndarray:
        return self.R_acc @ self.state_source(s) + self.r_acc

    def step(self, s: Sample) -> np.ndarray:
        x = self._estimate(s)
        for sw in self.switches:
            if sw.source != self.phase:
                continue
            ok = True
            for c in sw.conditions:
                if isinstance(c, LinearCondition):
                    ok = bool(c.holds(x[None, :], self.u_prev)[0])
                else:
                    ok = bool(c.holds(np.array([s.t]), {"phase": self.t_enter})[0])
                if not ok:
                    break
            if ok:
                self.R_acc = sw.R @ self.R_acc
                self.r_acc = sw.R @ self.r_acc + sw.r
                x = sw.R @ x + sw.r
                self.phase, self.t_enter = sw.target, s.t
                self.history.append((s.t, sw.target))
                break
        ph = self.phases[self.phase]
        theta = np.concatenate([x, self.u_prev, np.asarray(ph.references, float)])
        clamped = np.clip(theta, ph.theta_min, ph.theta_max)
        status = STATUS_CLAMPED if np.any(clamped != theta) else 0
        u, st = ph.law(clamped)
        status |= st
        if u is None:
            u = self.u_prev.copy()
        u = np.clip(np.asarray(u, float).ravel(), ph.u_min, ph.u_max)
        self.u_prev, self.status, self.x_hat = u, status, x
        return u

    def info(self) -> dict[str, float]:
        return {"phase": list(self.phases).index(self.phase), "status": float(self.status)}
