"""Evaluation campaign of a built nutrunner controller (the compiled C in the loop).

The thesis scenarios (model doc §6): (a) full state, no delay — the Python explicit law with
the true state; (b) observer, 1 ms delay and noise — the compiled C controller reading the
sensors; the two-step baseline with a slack, stiff and pre-tensed operator; Monte-Carlo over
noise seeds; robustness with the controller nominal and the plant perturbed (c_j ±50 %,
k_j ±10 %, k_o ∈ {140, 950, 1900} N/m, operator inertia ±50 %).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from ...build import BuildResult, python_controller
from ...cosim import compile_controller
from ...config import Config
from ...sim import Sensor, Trajectory, simulate
from . import plant as nr
from .metrics import nutrunner_metrics
from .scenarios import run_scenario

__all__ = ["RunSummary", "Campaign", "compile_controller", "run_mpc", "monte_carlo", "robustness",
           "run_campaign", "summarise", "METRICS"]

#: The metrics compared in the campaign tables.
METRICS = ("final_torque_Nm", "peak_abs_psi_rad", "joint_stop_s", "tto_s", "operator_energy_J",
           "min_torque_Nm", "loosened")


@dataclass(frozen=True)
class RunSummary:
    """Mean, standard deviation, min and max of each metric over a set of runs."""

    label: str
    n: int
    mean: dict
    std: dict
    lo: dict
    hi: dict


def summarise(label: str, runs: list[dict]) -> RunSummary:
    """Statistics of ``runs`` (a list of metric dicts); NaNs are ignored per metric."""
    mean, std, lo, hi = {}, {}, {}, {}
    for k in METRICS:
        v = np.array([r[k] for r in runs], dtype=float)
        v = v[np.isfinite(v)]
        mean[k] = float(v.mean()) if v.size else math.nan
        std[k] = float(v.std()) if v.size else math.nan
        lo[k] = float(v.min()) if v.size else math.nan
        hi[k] = float(v.max()) if v.size else math.nan
    return RunSummary(label, len(runs), mean, std, lo, hi)


def run_mpc(cfg: Config, controller, plant_params=None, operator: str = "slack_then_stiff",
            sensor: Sensor | None = None, seed: int = 0, t_final: float = 0.4) -> tuple[Trajectory, dict]:
    """One closed-loop run of ``controller`` on the nutrunner plant (``plant_params`` may differ
    from the controller's design parameters)."""
    p = cfg.params if plant_params is None else plant_params
    tr = simulate(nr.build_plant(p, operator), controller, t_final, cfg.Ts,
                  cfg.sensor if sensor is None else sensor, h=cfg.h, seed=seed)
    return tr, nutrunner_metrics(tr, p)


def monte_carlo(cfg: Config, controller, seeds: int, **kw) -> list[dict]:
    """Metrics of ``seeds`` runs with different noise seeds."""
    return [run_mpc(cfg, controller, seed=s, **kw)[1] for s in range(seeds)]


#: Plant perturbations of the robustness study (controller nominal).
PERTURBATIONS = (
    ("nominal", {}),
    ("c_j −50 %", {"c_j": 0.5}), ("c_j +50 %", {"c_j": 1.5}),
    ("k_j −10 % (54 Nm/rad)", {"k_j": 0.9}), ("k_j +10 % (66 Nm/rad)", {"k_j": 1.1}),
    ("k_o,stiff = 950 N/m", {"k_o_stiff": 0.5}), ("k_o = 140 N/m throughout", {"k_o_stiff": 140.0 / 1900.0}),
    ("J_operator −50 %", {"J_operator": 0.5}), ("J_operator +50 %", {"J_operator": 1.5}),
)


def robustness(cfg: Config, controller, seeds: int = 3) -> list[tuple[str, RunSummary]]:
    """The controller nominal, the plant perturbed by :data:`PERTURBATIONS`."""
    out = []
    for label, factors in PERTURBATIONS:
        p = cfg.params.with_values({k: cfg.params.value(k) * f for k, f in factors.items()},
                                   field="perturbation") if factors else cfg.params
        runs = [run_mpc(cfg, controller, plant_params=p, seed=s)[1] for s in range(seeds)]
        out.append((label, summarise(label, runs)))
    return out


@dataclass
class Campaign:
    """Everything :func:`run_campaign` measured (for the report)."""

    mc: RunSummary
    full_state: RunSummary
    baselines: list
    robust: list
    example: Trajectory
    example_full_state: Trajectory
    baseline_example: Trajectory
    seconds: float
    seeds: int
    extra: dict = field(default_factory=dict)


def run_campaign(cfg: Config, res: BuildResult, seeds: int = 100, robust_seeds: int = 3,
                 workdir=None, soft: tuple | None = None, soft_seeds: int = 10) -> Campaign:
    """Run the whole evaluation (see the module docstring).

    ``soft = (cfg_soft, res_soft)`` adds the soft joint: its own build's compiled C over
    ``soft_seeds`` noise seeds, and the two-step baseline on that joint.
    """
    t0 = time.perf_counter()
    c = compile_controller(cfg, res, workdir)
    example, _ = run_mpc(cfg, c, seed=0)
    mc = summarise(f"explicit MPC, compiled C, observer, 1 ms delay, noise ({seeds} seeds)",
                   monte_carlo(cfg, c, seeds))
    ideal = Sensor(cfg.sensor.outputs, 0.0, (), cfg.sensor.quantum)
    py = python_controller(cfg, res.designs, "explicit")
    fs_tr, fs_m = run_mpc(cfg, py, sensor=ideal)
    full = summarise("explicit MPC, full state, no delay (Python law)", [fs_m])
    baselines = []
    bl_example = None
    for name, label in (("two_step_stiff", "two-step, stiff operator"),
                        ("two_step_slack", "two-step, slack → stiff operator"),
                        ("two_step_pretensed", "two-step, pre-tensed operator"),
                        ("two_step_stiff_noisy", "two-step, stiff operator, 1 ms delay, noise")):
        r = run_scenario(cfg, name)
        if bl_example is None:
            bl_example = r.trajectory
        baselines.append((name, summarise(label, [r.metrics]), r.preload_N))
    if soft is not None:
        cfg_s, res_s = soft
        cs = compile_controller(cfg_s, res_s, workdir)
        k_j = cfg_s.params.value("k_j")
        runs = [run_mpc(cfg_s, cs, seed=s, t_final=0.45)[1] for s in range(soft_seeds)]
        baselines.append(("mpc_soft_joint", summarise(
            f"explicit MPC, soft joint k_j = {k_j:g} Nm/rad, compiled C, delay, noise ({soft_seeds} seeds)", runs), 0.0))
        r = run_scenario(cfg_s, "two_step_stiff")
        baselines.append(("two_step_soft_joint", summarise(
            f"two-step, soft joint k_j = {k_j:g} Nm/rad, stiff operator", [r.metrics]), 0.0))
    robust = robustness(cfg, c, robust_seeds)
    return Campaign(mc, full, baselines, robust, example, fs_tr, bl_example,
                    time.perf_counter() - t0, seeds)
