"""Named closed-loop scenarios for ``empc simulate`` (nutrunner model doc §6–§7).

A :class:`Scenario` fixes the operator model, parameter changes, the sensor (ideal, or
delayed and noisy), the controller and the run length, on top of a config's parameter
table. :func:`run_scenario` runs one and returns the trajectory and the metrics.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import numpy as np

from ...config import Config
from ...params import ParameterTable
from ...sim import Controller, Sensor, Trajectory, simulate
from . import baselines as bl
from .metrics import nutrunner_metrics

__all__ = ["Scenario", "ScenarioResult", "SCENARIOS", "DEFAULT_SCENARIO", "run_scenario",
           "calibrate_preload", "scenario_names"]


@dataclass(frozen=True)
class Scenario:
    """One named nutrunner run.

    Attributes
    ----------
    name, description : str
    controller : callable
        ``controller(params, measured_outputs) -> Controller``.
    operator : str
        Operator model; ``"pretensed"`` calibrates the preload (model doc §2.6).
    overrides : mapping
        Parameter changes for this scenario (e.g. a soft joint).
    ideal_sensor : bool
        True: no delay, no noise (the §7 reference figures). False: the config's sensor.
    t_final : float
        Run length [s].
    """

    name: str
    description: str
    controller: Callable[[ParameterTable, tuple[str, ...]], Controller]
    operator: str = "stiff"
    overrides: Mapping[str, float] = field(default_factory=dict)
    ideal_sensor: bool = True
    t_final: float = 0.4


@dataclass(frozen=True)
class ScenarioResult:
    scenario: Scenario
    params: ParameterTable
    trajectory: Trajectory
    metrics: dict[str, float]
    preload_N: float


def _two_step(p, meas):
    return bl.TwoStep(p, meas)


def _crude(p, meas):
    return bl.CrudeSpeedPI(p, meas, rpm=p.value("tool_speed_rpm"))


def _open_loop(p, meas):
    return bl.ConstantCurrent(p.value("i_max"))


def _brake_then_shutoff(p, meas):
    bound = bl.bang_bang_bound(p, rpm=p.value("tool_speed_rpm"))
    return bl.TightenThenShutoff(bl.SpeedThenBrake(p, bound.switch_angle, rpm=p.value("tool_speed_rpm")),
                                 bl.ShutoffPI(p, Kp=20.0, Ki=0.0, ramp_max=0.020), settle=0.010)


SCENARIOS: dict[str, Scenario] = {s.name: s for s in (
    Scenario("two_step_stiff", "two-step speed PI (655 rpm → 0.8·T, pause, 100 rpm → T, soft stop), "
             "stiff operator, ideal sensors", _two_step, "stiff", t_final=1.0),
    Scenario("two_step_slack", "two-step, operator slack until t_snug + 120 ms, then stiff",
             _two_step, "slack_then_stiff", t_final=1.0),
    Scenario("two_step_pretensed", "two-step, pre-tensed slack operator, preload calibrated so that "
             "peak ψ equals the stiff-operator run (§2.6)", _two_step, "pretensed", t_final=1.0),
    Scenario("two_step_stiff_noisy", "two-step, stiff operator, 1 ms delay and sensor noise",
             _two_step, "stiff", ideal_sensor=False, t_final=1.0),
    Scenario("two_step_soft_joint", "two-step on the soft joint (k_j = 11 Nm/rad), stiff operator",
             _two_step, "stiff", {"k_j": 11.0}, t_final=1.2),
    Scenario("crude_pi", "speed PI at the tool speed, reference to 0 at T_target (§7.2)",
             _crude, "slack_then_stiff", t_final=0.3),
    Scenario("open_loop_max_current", "open loop i_ref = +i_max from rest (§7.1)",
             _open_loop, "slack", t_final=0.06),
    Scenario("brake_shutoff_pi", "run at tool speed, full braking from the bang-bang switch angle, "
             "then the shutoff PI with a 20 ms ramp (§7.3–7.4), full state", _brake_then_shutoff,
             "slack_then_stiff", t_final=1.0),
)}
DEFAULT_SCENARIO = "two_step_stiff"


def scenario_names() -> tuple[str, ...]:
    return tuple(SCENARIOS)


def _simulate(cfg: Config, sc: Scenario, p: ParameterTable, operator: str, preload: float,
              seed: int) -> Trajectory:
    from . import plant as nr

    plant = nr.build_plant(p, operator, preload)
    sensor = (Sensor(cfg.sensor.outputs, 0.0, (), cfg.sensor.quantum) if sc.ideal_sensor
              else cfg.sensor)
    ctl = sc.controller(p, cfg.sensor.outputs)
    return simulate(plant, ctl, sc.t_final, cfg.Ts, sensor, h=cfg.h, seed=seed, stop_when_done=False)


def calibrate_preload(cfg: Config, sc: Scenario, p: ParameterTable, seed: int = 0,
                      tol: float = 1e-4) -> float:
    """Preload force ``F_pre`` [N] for which peak ψ of the pre-tensed run equals the stiff run.

    Bisection on ``F_pre``: peak ψ decreases as the preload grows (model doc §2.6).
    """
    target = float(np.max(np.abs(_simulate(cfg, sc, p, "stiff", 0.0, seed).state("psi"))))
    peak = lambda F: float(np.max(np.abs(_simulate(cfg, sc, p, "pretensed", F, seed).state("psi"))))
    lo, hi = 0.0, 100.0 / p.value("l_o")
    if peak(lo) <= target:
        return 0.0
    while peak(hi) > target:
        hi *= 2.0
    while hi - lo > tol * hi:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if peak(mid) > target else (lo, mid)
    return hi


def run_scenario(cfg: Config, name: str = DEFAULT_SCENARIO, seed: int = 0) -> ScenarioResult:
    """Run scenario ``name`` on the config's plant parameters."""
    if cfg.model != "nutrunner":
        raise ValueError(f"scenario {name!r}: the built-in scenarios need plant.model = 'nutrunner', "
                         f"not {cfg.model!r}")
    if name not in SCENARIOS:
        raise ValueError(f"--scenario: unknown scenario {name!r}; known: {', '.join(SCENARIOS)}")
    sc = SCENARIOS[name]
    p = cfg.params.with_values(dict(sc.overrides), field=f"scenario {name}") if sc.overrides else cfg.params
    preload = calibrate_preload(cfg, sc, p, seed) if sc.operator == "pretensed" else 0.0
    tr = _simulate(cfg, sc, p, sc.operator, preload, seed)
    return ScenarioResult(sc, p, tr, nutrunner_metrics(tr, p, preload), preload)
