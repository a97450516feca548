"""Baseline controllers in Python (nutrunner model doc §6.2, §6.4, §7).

All implement the :class:`empc.sim.Controller` protocol: ``reset()`` then ``step(sample)``
once per sample, returning the current reference ``i_ref`` [A].

* :class:`SpeedPI` — the drive's discrete speed PI with anti-windup (conditional
  integration) and a current clamp.
* :class:`TwoStep` — the conventional two-step tightening (655 rpm to 0.8·T_target, pause,
  100 rpm to T_target, hold, soft stop), measurement based.
* :class:`SpeedThenBrake` — run at a tool speed, then brake with −i_max once the joint
  angle after snug exceeds a switch angle (the bang-bang bound of §7.3); full-state.
* :class:`ShutoffPI` — the thesis's shutoff PI on ψ̇ with a linear ramp reference (§6.2),
  used after a tightening phase by :class:`TightenThenShutoff`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ...params import ParameterTable
from ...sim import Sample
from .params import NUTRUNNER_PARAMETERS

__all__ = ["SpeedPI", "ConstantCurrent", "TwoStep", "CrudeSpeedPI", "SpeedThenBrake", "ShutoffPI",
           "TightenThenShutoff", "shutoff_pi_gain_limit"]

_rpm = 2.0 * np.pi / 60.0


def _meas(sample: Sample, names: tuple[str, ...], which: str) -> float:
    try:
        return float(sample.y[names.index(which)])
    except ValueError:
        raise ValueError(f"controller needs measured output {which!r}; sensor gives {names}") from None


@dataclass
class SpeedPI:
    """Discrete speed PI :math:`i_{ref} = K_p e + K_i \\sum e\\,T_s`, :math:`e = \\omega_{ref} - \\omega`.

    Anti-windup by conditional integration: the integrator does not move in a direction
    that drives a saturated output further into saturation. Output clamped to
    ``[u_min, u_max]``.
    """

    Kp: float
    Ki: float
    Ts: float
    u_max: float
    u_min: float | None = None
    integ: float = 0.0

    def __call__(self, w_ref: float, w: float) -> float:
        lo = -self.u_max if self.u_min is None else self.u_min
        e = w_ref - w
        u_unsat = self.Kp * e + self.Ki * (self.integ + e * self.Ts)
        if (u_unsat > self.u_max and e > 0) or (u_unsat < lo and e < 0):
            u_unsat = self.Kp * e + self.Ki * self.integ
        else:
            self.integ += e * self.Ts
        return float(min(max(u_unsat, lo), self.u_max))


@dataclass
class ConstantCurrent:
    """Open loop: ``i_ref = value`` at every sample."""

    value: float

    def reset(self) -> None:
        pass

    def step(self, sample: Sample) -> float:
        return self.value


class TwoStep:
    """Two-step speed strategy (model doc §6.4), from measured ω and T_t.

    Phases: ``step1`` (tool speed ``rpm1`` until T_t ≥ ``frac``·T_target), ``pause``
    (speed 0 for ``pause`` s), ``step2`` (``rpm2`` until T_t ≥ T_target), ``hold`` (speed 0
    for ``hold`` s), ``release`` (current ramped to 0 over ``release`` s), ``done``.
    """

    def __init__(self, p: ParameterTable = NUTRUNNER_PARAMETERS, measured=("i", "omega", "T_t", "psi_ddot", "phi"),
                 rpm1: float = 655.0, rpm2: float = 100.0, frac: float = 0.8, pause: float = 0.020,
                 hold: float = 0.010, release: float = 0.020, Kp: float = 0.15, Ki: float = 20.0,
                 T_target: float | None = None):
        v = p.v
        self.p, self.measured = p, tuple(measured)
        self.w1, self.w2 = v.N * rpm1 * _rpm, v.N * rpm2 * _rpm
        self.T_target = v.T_target if T_target is None else float(T_target)
        self.frac, self.pause, self.hold, self.release = frac, pause, hold, release
        self.Kp, self.Ki, self.Ts, self.i_max = Kp, Ki, v.Ts, v.i_max
        self.reset()

    def reset(self) -> None:
        self.phase, self.t_phase, self.u_hold = "step1", 0.0, 0.0
        self.pi = SpeedPI(self.Kp, self.Ki, self.Ts, self.i_max)
        self.done = False

    def _go(self, phase: str, t: float) -> None:
        self.phase, self.t_phase = phase, t

    def step(self, s: Sample) -> float:
        w = _meas(s, self.measured, "omega")
        T = _meas(s, self.measured, "T_t")
        if self.phase == "step1" and T >= self.frac * self.T_target:
            self._go("pause", s.t)
        elif self.phase == "pause" and s.t - self.t_phase >= self.pause:
            self._go("step2", s.t)
        elif self.phase == "step2" and T >= self.T_target:
            self._go("hold", s.t)
        elif self.phase == "hold" and s.t - self.t_phase >= self.hold:
            self._go("release", s.t)
        if self.phase == "release":
            frac = 1.0 - (s.t - self.t_phase) / self.release
            if frac <= 0.0:
                self.phase, self.done = "done", True
                return 0.0
            return self.u_hold * frac
        if self.phase == "done":
            return 0.0
        ref = {"step1": self.w1, "step2": self.w2}.get(self.phase, 0.0)
        u = self.pi(ref, w)
        self.u_hold = u
        return u

    def info(self) -> dict[str, float]:
        return {"phase": ["step1", "pause", "step2", "hold", "release", "done"].index(self.phase)}


class CrudeSpeedPI:
    """Speed PI at ``rpm`` whose reference drops to 0 when measured T_t ≥ T_target (§7.2)."""

    def __init__(self, p: ParameterTable = NUTRUNNER_PARAMETERS, measured=("i", "omega", "T_t", "psi_ddot", "phi"),
                 rpm: float = 1000.0, Kp: float = 0.15, Ki: float = 20.0):
        v = p.v
        self.measured, self.w_ref, self.T_target = tuple(measured), v.N * rpm * _rpm, v.T_target
        self.pi_args = (Kp, Ki, v.Ts, v.i_max)
        self.reset()

    def reset(self) -> None:
        self.pi = SpeedPI(*self.pi_args)
        self.stopping = False

    def step(self, s: Sample) -> float:
        if _meas(s, self.measured, "T_t") >= self.T_target:
            self.stopping = True
        return self.pi(0.0 if self.stopping else self.w_ref, _meas(s, self.measured, "omega"))


class SpeedThenBrake:
    """Speed PI at ``rpm``, then ``-i_max`` once θ (after snug) ≥ ``switch_angle`` (§7.3).

    Full-state: reads the true joint angle and the snug event from the sample. Once the
    joint has stopped (plant event ``stick``) it keeps braking unless ``after`` is given.
    """

    def __init__(self, p: ParameterTable = NUTRUNNER_PARAMETERS, switch_angle: float = 0.0,
                 rpm: float = 1000.0, Kp: float = 0.15, Ki: float = 20.0):
        v = p.v
        self.switch_angle, self.w_ref, self.i_max = float(switch_angle), v.N * rpm * _rpm, v.i_max
        self.pi_args = (Kp, Ki, v.Ts, v.i_max)
        self.reset()

    def reset(self) -> None:
        self.pi = SpeedPI(*self.pi_args)
        self.braking = False

    def step(self, s: Sample) -> float:
        theta = s.x[3]
        if not self.braking and "snug" in s.events and theta >= self.switch_angle:
            self.braking = True
        if self.braking:
            return -self.i_max
        return self.pi(self.w_ref, s.x[2])


class ShutoffPI:
    """Shutoff PI on the tool-body speed with a ramp reference (model doc §6.2).

    .. math:: i_{ref} = K_p e + K_i \\textstyle\\int e\\,dt,\\qquad e = \\dot\\psi_{ref}(t) - \\dot\\psi,

    with :math:`\\dot\\psi_{ref}` ramping linearly from :math:`\\dot\\psi(t_S)` to 0 over
    :math:`T_{ramp} = \\min(t_{snug} + t_{react} - t_S,\\ T_{ramp,max})`; the integrator starts
    at 0 and the current is clamped to :math:`[-a k_j\\theta_f/(N k_m),\\ i_{max}]`.
    """

    def __init__(self, p: ParameterTable = NUTRUNNER_PARAMETERS, Kp: float = 20.0, Ki: float = 0.0,
                 ramp_max: float = np.inf):
        self.p, self.Kp, self.Ki, self.ramp_max = p, Kp, Ki, ramp_max

    def start(self, t_S: float, t_snug: float, psi_dot: float, theta_f: float) -> None:
        v = self.p.v
        self.t_S, self.psi_dot0 = t_S, psi_dot
        self.T_ramp = max(min(t_snug + v.t_react - t_S, self.ramp_max), v.Ts)
        self.i_min = -v.a_loosen * v.k_j * theta_f / (v.N * v.k_m)
        self.integ = 0.0

    def __call__(self, t: float, psi_dot: float) -> float:
        v = self.p.v
        frac = min(max((t - self.t_S) / self.T_ramp, 0.0), 1.0)
        ref = self.psi_dot0 * (1.0 - frac)
        e = ref - psi_dot
        u = self.Kp * e + self.Ki * (self.integ + e * v.Ts)
        if not ((u > v.i_max and e > 0) or (u < self.i_min and e < 0)):
            self.integ += e * v.Ts
        return float(min(max(u, self.i_min), v.i_max))


class TightenThenShutoff:
    """A tightening controller followed by :class:`ShutoffPI` once the joint has stopped.

    Full-state scenario: the stop is detected from the plant's ``stick`` event (the joint
    no longer turns), ψ̇ is read from the true state. After the ramp and ``settle`` s
    the current is released and the run is ``done``.
    """

    def __init__(self, tighten, shutoff: ShutoffPI, settle: float = 0.0):
        self.tighten, self.shutoff, self.settle = tighten, shutoff, settle
        self.reset()

    def reset(self) -> None:
        self.tighten.reset()
        self.in_shutoff = False
        self.done = False

    def step(self, s: Sample) -> float:
        if not self.in_shutoff and "stick" in s.events and "snug" in s.events:
            self.in_shutoff = True
            self.shutoff.start(s.t, s.events["snug"], float(s.x[6]), float(s.x[3]))
        if not self.in_shutoff:
            return float(self.tighten.step(s))
        if s.t - self.shutoff.t_S >= self.shutoff.T_ramp + self.settle:
            self.done = True
            return 0.0
        return self.shutoff(s.t, float(s.x[6]))


def shutoff_pi_gain_limit(A: np.ndarray, B: np.ndarray, psi_dot_index: int,
                          k_hi: float = 1e5, tol: float = 1e-6) -> float:
    """Largest K for which ``u = −K ψ̇`` keeps :math:`\\dot x = (A - B K e_{\\dot\\psi}^\\top) x` stable.

    Bisects the continuous-time root locus between 0 (assumed stable) and ``k_hi``.
    """
    e = np.zeros(A.shape[0])
    e[psi_dot_index] = 1.0
    Bv = np.asarray(B, float).reshape(-1)

    def stable(K: float) -> bool:
        return bool(np.max(np.linalg.eigvals(A - K * np.outer(Bv, e)).real) < 0)

    if not stable(1e-9):
        raise ValueError("the open loop is not stable: no gain limit from 0")
    if stable(k_hi):
        return np.inf
    lo, hi = 0.0, k_hi
    while hi - lo > tol * max(1.0, hi):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if stable(mid) else (lo, mid)
    return lo


@dataclass(frozen=True)
class BrakeResult:
    """Outcome of one :class:`SpeedThenBrake` run up to the joint stop."""

    switch_angle: float
    final_torque: float
    t_snug: float
    t_stop: float
    psi_at_stop: float
    psi_dot_at_stop: float


def run_speed_then_brake(switch_angle: float, p: ParameterTable = NUTRUNNER_PARAMETERS,
                         rpm: float = 1000.0, operator: str = "slack", h: float = 5e-6,
                         t_final: float = 0.2, Ts: float = 25e-6) -> BrakeResult:
    """Simulate :class:`SpeedThenBrake` until the joint first stops (plant event ``stick``).

    The bound is a property of the physics, not of the 4 kHz sampling: the switch is
    checked every ``Ts`` (default 25 µs) so that the switch angle is resolved finely (at
    0.25 ms the joint turns 0.026 rad ≈ 1.6 Nm of joint torque per sample at 1000 rpm).
    """
    from ...sim import simulate
    from . import plant as nr

    class _UntilStop(SpeedThenBrake):
        def step(self, s: Sample) -> float:
            if "stick" in s.events:
                self.done = True
            return super().step(s)

        def reset(self) -> None:
            super().reset()
            self.done = False

    p_ctl = p.with_values({"Ts": Ts}, tag="user", field="Ts")
    ctl = _UntilStop(p_ctl, switch_angle, rpm)
    tr = simulate(nr.build_plant(p, operator), ctl, t_final, Ts,
                  nr.sensor(p, noise=False, delay=False), h=h)
    t_stop = tr.first_event("stick")
    t_snug = tr.first_event("snug")
    if t_stop is None or t_snug is None:
        raise RuntimeError(f"the joint did not reach snug and stop within {t_final} s")
    i = int(np.searchsorted(tr.t, t_stop - 1e-12))
    return BrakeResult(switch_angle, p.value("k_j") * tr.state("theta")[i], t_snug, t_stop,
                       tr.state("psi")[i], tr.state("psi_dot")[i])


def bang_bang_bound(p: ParameterTable = NUTRUNNER_PARAMETERS, rpm: float = 1000.0,
                    T_target: float | None = None, tol: float = 1e-3) -> BrakeResult:
    """The latest full-braking switch angle after snug that stops the joint at ``T_target``.

    Bisects the switch angle of :class:`SpeedThenBrake` (model doc §7.3): the final torque
    grows monotonically with the switch angle.
    """
    target = p.value("T_target") if T_target is None else T_target
    lo, hi = 0.0, 1.0
    r_lo = run_speed_then_brake(lo, p, rpm)
    best = r_lo
    if r_lo.final_torque > target:
        raise ValueError(f"T_target={target}: not reachable without overshoot even braking at snug "
                         f"(stops at {r_lo.final_torque:.2f} Nm)")
    while run_speed_then_brake(hi, p, rpm).final_torque < target:
        hi *= 2.0
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        r = run_speed_then_brake(mid, p, rpm)
        if r.final_torque <= target:
            lo, best = mid, r
        else:
            hi = mid
    return best
