"""Closed-loop nutrunner runs for observer tests and benchmarks, and replay of logged runs.

The plant (:func:`empc.models.nutrunner.build_plant`) is driven by a *scripted* current
profile (the observer must not depend on a controller that does not exist yet):

* rundown: a proportional speed loop on the measured speed,
  ``u = clip(K_ω (ω_ref − ω_meas), ±i_max)``;
* braking: from the measured encoder angle ``φ ≥ N(θ_snug + θ_brake)``, ``u = −i_max``
  while the measured speed is positive;
* hold: a speed-dependent brake ``u = clip(−K_hold ω_meas, ±i_max)``.

A drive named ``"twostep"`` uses :class:`empc.baselines.TwoStep` (model doc §6.4) instead;
if that module is missing, asking for it raises ``ValueError``.

A small supervisor switches the observer's mode from the *estimate*: ``snug`` when
``θ̂ ≥ θ_snug``, ``stop`` when ``θ̂̇ ≤ 0`` and ``T̂_t < k_j θ̂`` (the physical stick guard),
``unstick`` when ``T̂_t > k_j θ_f + h`` (``θ_f`` read from the φ offset; ``h`` = 0.5 Nm of
hysteresis against noise), ``stiffen`` at ``t̂_snug + t_react``. Every reading, input and switch is logged, so the same
run can be replayed through any observer implementation (float32, fixed point, compiled C).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ...observer.design import ObserverDesign
from ...observer.reference import FloatObserver
from ...params import ParameterTable
from ...sim import ModeStacks, Sample, simulate
from .params import NUTRUNNER_PARAMETERS
from .plant import build_plant, sensor as nutrunner_sensor

__all__ = ["ScriptedDrive", "RunRecord", "ObserverHarness", "run_nutrunner", "replay",
           "true_in_design_coordinates"]


class ScriptedDrive:
    """The scripted current profile (module docstring). ``u = drive(sample)``."""

    def __init__(self, p: ParameterTable = NUTRUNNER_PARAMETERS, omega_ref: float = 5760.0,
                 theta_brake: float = 0.42, K_omega: float = 0.15, K_hold: float = 0.02):
        v = p.v
        self.i_max = v.i_max
        self.omega_ref = omega_ref
        self.phi_brake = v.N * (v.theta_snug + theta_brake)
        self.K_omega, self.K_hold = K_omega, K_hold
        self.reset()

    def reset(self) -> None:
        self.phase = "run"

    def __call__(self, sample: Sample) -> float:
        y = sample.y
        omega, phi = y[1], y[4]
        if self.phase == "run" and phi >= self.phi_brake:
            self.phase = "brake"
        if self.phase == "brake" and omega <= 0.0:
            self.phase = "hold"
        if self.phase == "run":
            u = self.K_omega * (self.omega_ref - omega)
        elif self.phase == "brake":
            u = -self.i_max
        else:
            u = -self.K_hold * omega
        return float(np.clip(u, -self.i_max, self.i_max))


def _make_drive(kind: str, p: ParameterTable, **kw):
    if kind == "script":
        return ScriptedDrive(p, **kw)
    if kind == "twostep":
        try:
            from .baselines import TwoStep  # type: ignore[attr-defined]
        except ImportError:
            raise ValueError("drive: 'twostep' needs empc.baselines.TwoStep, which is not available yet") from None
        ctrl = TwoStep(p, **kw)

        def drive(sample: Sample, _c=ctrl) -> float:
            return float(np.atleast_1d(_c.step(sample))[0])
        drive.reset = ctrl.reset  # type: ignore[attr-defined]
        return drive
    raise ValueError(f"drive: unknown drive {kind!r}; choose 'script' or 'twostep'")


@dataclass(frozen=True)
class RunRecord:
    """One logged run (per sample ``k``).

    ``y`` readings (K, ny); ``u`` applied inputs (K, m); ``resets[k]`` the reset names
    requested after the step at sample ``k``; ``xhat`` the float64 estimate (NaN-padded to
    7) and ``mode`` its mode; ``x_true`` the plant state in the estimate's coordinates,
    ``phys_err`` the error of the physical quantities ``[i, φ_enc, ω, θ, θ̇, ψ, ψ̇]`` (NaN
    where a mode has no such state); ``plant_mode`` the plant's mode names.
    """

    y: np.ndarray
    u: np.ndarray
    resets: tuple[tuple[str, ...], ...]
    xhat: np.ndarray
    mode: tuple[str, ...]
    x_true: np.ndarray
    phys_err: np.ndarray
    plant_mode: tuple[str, ...]
    initial_mode: str


def true_in_design_coordinates(design: ObserverDesign, mode: str, x7: np.ndarray,
                               plant_mode: str, p: ParameterTable) -> np.ndarray:
    """The plant's 7-state ``x7`` expressed in the observer mode's coordinates.

    The plant shifts φ and θ at its own (true) snug; the observer at its estimated snug. The
    comparison is made in physical terms: R coordinates are absolute, T/S coordinates are
    counted from snug, and φ̃ = φ − N θ_f in S.
    """
    v = p.v
    x = np.array(x7, float)
    if not plant_mode.startswith("R"):
        x[1] += v.N * v.theta_snug
        x[3] += v.theta_snug
    # x is now absolute (as in R)
    if mode.startswith("R"):
        return x
    xt = x.copy()
    xt[1] -= v.N * v.theta_snug
    xt[3] -= v.theta_snug
    if mode.startswith("T"):
        return xt
    return np.array([xt[0], xt[1] - v.N * xt[3], xt[2], xt[5], xt[6]])


class ObserverHarness:
    """A :class:`empc.sim.Controller`: drive + float64 observer + supervisor, with logging."""

    def __init__(self, design: ObserverDesign, p: ParameterTable, drive, initial_mode: str,
                 operator: str, hysteresis: float = 0.5):
        self.design, self.p, self.drive = design, p, drive
        self.hysteresis = hysteresis
        self.initial_mode = initial_mode
        self.operator = operator
        self.reset()

    def reset(self) -> None:
        self.obs = FloatObserver(self.design, np.float64, self.initial_mode)
        if hasattr(self.drive, "reset"):
            self.drive.reset()
        self.log_y, self.log_u, self.log_r, self.log_x, self.log_m = [], [], [], [], []
        self.log_true, self.log_pm = [], []
        self.t_snug = None
        self._offsets: list[float] = []

    def _supervise(self, t: float, xhat: np.ndarray) -> tuple[np.ndarray, list[str]]:
        v = self.p.v
        name = self.design.modes[self.obs.mode].name
        phase, op = name.split("_")
        done: list[str] = []
        if phase == "R" and xhat[3] >= v.theta_snug:
            xhat = self.obs.reset(f"snug_{op}", xhat)
            done.append(f"snug_{op}")
            self.t_snug = t
        elif phase == "T":
            T_hat = float(self.design.modes[self.obs.mode].C[2] @ xhat)
            if xhat[4] <= 0.0 and T_hat < v.k_j * xhat[3]:
                xhat = self.obs.reset(f"stop_{op}", xhat)
                done.append(f"stop_{op}")
        elif phase == "S":
            T_hat = float(self.design.modes[self.obs.mode].C[2] @ xhat)
            theta_f = (float(self.obs.e_now[4]) - v.N * v.theta_snug) / v.N
            if T_hat > v.k_j * theta_f + self.hysteresis:
                xhat = self.obs.reset(f"unstick_{op}", xhat)
                done.append(f"unstick_{op}")
        name = self.design.modes[self.obs.mode].name
        phase, op = name.split("_")
        if (self.operator == "slack_then_stiff" and op == "slack" and self.t_snug is not None
                and t >= self.t_snug + v.t_react and not done):
            xhat = self.obs.reset(f"stiffen_{phase}", xhat)
            done.append(f"stiffen_{phase}")
        return xhat, done

    def step(self, sample: Sample) -> float:
        xhat = self.obs.step(sample.y)
        xhat, done = self._supervise(sample.t, xhat)
        u = self.drive(sample)
        self.obs.input([u])
        mode = self.design.modes[self.obs.mode].name
        self.log_y.append(np.array(sample.y))
        self.log_u.append([u])
        self.log_r.append(tuple(done))
        xx = np.full(7, np.nan)
        xx[:xhat.size] = xhat
        self.log_x.append(xx)
        self.log_m.append(mode)
        self._offsets.append(float(self.obs.e_now[4]))
        self.log_true.append(np.array(sample.x))
        self.log_pm.append(sample.mode)
        return u


def run_nutrunner(design: ObserverDesign, p: ParameterTable = NUTRUNNER_PARAMETERS,
                  t_final: float = 0.3, seed: int = 0, operator: str = "slack_then_stiff",
                  drive: str = "script", h: float = 25e-6, **drive_kw) -> RunRecord:
    """Simulate one nutrunner tightening with the observer in the loop and log it.

    The estimate is taken *after* the sample's reset (what a controller would use).
    """
    plant = build_plant(p, operator)
    sens = nutrunner_sensor(p)
    op0 = "stiff" if operator == "stiff" else "slack"
    h_ = ObserverHarness(design, p, _make_drive(drive, p, **drive_kw), f"R_{op0}", operator)
    simulate(plant, h_, t_final, p.value("Ts"), sens, h=h, seed=seed,
             stacks=ModeStacks(plant, h, int(round(p.value("Ts") / h))))
    v = p.v
    xt = np.full((len(h_.log_m), 7), np.nan)
    err = np.full((len(h_.log_m), 7), np.nan)
    # The plant state at sample k is the state at t_k, logged before the input.
    for k, (m, x7, pm) in enumerate(zip(h_.log_m, h_.log_true, h_.log_pm)):
        xd = true_in_design_coordinates(design, m, x7, pm, p)
        xt[k, :xd.size] = xd
        est = h_.log_x[k]
        # physical error: [i, φ_enc, ω, θ, θ̇, ψ, ψ̇]
        if m.startswith("S"):
            # φ̃ + offset  vs the physical encoder angle; θ is not a state in S
            e_off = _offset_after(h_, k)
            phi_enc = x7[1] + (0 if pm.startswith("R") else v.N * v.theta_snug)
            err[k] = [est[0] - x7[0], est[1] + e_off - phi_enc, est[2] - x7[2], np.nan, np.nan,
                      est[3] - x7[5], est[4] - x7[6]]
        else:
            err[k] = est - xd
    return RunRecord(np.array(h_.log_y), np.array(h_.log_u), tuple(h_.log_r), np.array(h_.log_x),
                     tuple(h_.log_m), xt, err, tuple(h_.log_pm), h_.initial_mode)


def _offset_after(h_: ObserverHarness, k: int) -> float:
    """The φ output offset of the current-time estimate at sample ``k`` (replayed)."""
    return h_._offsets[k]


def replay(obs, record: RunRecord, convert_u=None) -> tuple[np.ndarray, list[int]]:
    """Feed a logged run to an observer object with the ``step/reset/input`` API.

    Returns the estimates (K, 7, NaN-padded) after each sample's resets and the status of
    every step. ``convert_u`` maps a float input to what ``obs.input`` expects.
    """
    out = np.full((len(record.y), 7), np.nan)
    status = []
    for k in range(len(record.y)):
        x = obs.step(record.y[k])
        status.append(int(obs.status))
        for name in record.resets[k]:
            x = obs.reset(name, x)
        x = np.asarray(x, float)
        out[k, :x.size] = x
        u = record.u[k]
        obs.input(u if convert_u is None else convert_u(u))
    return out, status
