"""ISO 5393-style capability test of a built nutrunner controller (``empc capability``).

The compiled C controller runs in the Python hybrid plant exactly as ``empc report`` runs it
(cffi, the config's sensor: 1 ms delay, noise, encoder quantum; operator slack until
``t_snug + t_react``, then stiff) on three joint classes. Each run draws the joint stiffness
uniformly from :math:`[0.9\\,k_c, 1.1\\,k_c]` of the class value :math:`k_c`; the draw acts on
the plant only (the controller is the one built from the config and does not know it).

Joint classes
-------------
A linear joint after snug holds :math:`T = k_j\\theta`, so the rotation from 10 % to 100 % of a
torque :math:`T_{ref}` is :math:`\\Delta\\theta = 0.9\\,T_{ref}/k_j`. With
:math:`T_{ref}` = :data:`CLASS_T_REF_NM` = 50 Nm (the nominal target of the model doc):

* ``hard``: :math:`\\Delta\\theta = 30°` :math:`\\Rightarrow k_c = 0.9 \\cdot 50/(\\pi/6) = 85.9` Nm/rad;
* ``medium``: :math:`k_c = 60` Nm/rad (the design joint of the MPC demonstration);
* ``soft``: :math:`\\Delta\\theta = 324°` :math:`\\Rightarrow k_c = 7.96` Nm/rad.

A class is a physical joint: its stiffness does not change with the target, so at 25 Nm the
hard joint turns 15° from 10 % to 100 %.

The target
----------
Today the target torque is a compile-time reference of the config (``T_target`` of the
parameter table: the Tightening reference ``r`` and the Shutoff's no-loosening bound
:math:`-a T_{target} + 5`). The test therefore builds one controller per target from the
config with ``plant.parameters.T_target`` overridden (:func:`config_for_target`); the config's
own target reuses the config unchanged.

Per run (all from :func:`empc.models.nutrunner.metrics.nutrunner_metrics`)
-------------------------------------------------------------------------
* torque: :math:`k_j\\theta` at the end of the run, the torque held in the joint;
* ``loosened``: the plant's no-loosening monitor fired (model doc §2.4: the model is valid only
  while :math:`T_t > -a\\,k_j\\theta_f` with the joint held, :math:`a` = ``a_loosen``);
* released: the joint has stopped (its last ``stick`` not followed by ``unstick``) and there is
  an instant :math:`t_{rel}` after which, to the end of the run, the current is back to ~0
  (:math:`|i| \\le 1` A) and the tool is at rest (:math:`|\\dot\\psi| \\le 0.1` rad/s) — the
  TTO's definition; the release time is :math:`t_{rel} - t_{stop}`. A run counts as released
  only if it stays released for at least :data:`RELEASE_HOLD_S` before the run ends (a run
  lasts ``t_final`` = 1 s by default: a release within 300 ms of a stop near 150 ms is seen).

Statistics per class and target (VDI/VDE 2645-2 machine capability)
-------------------------------------------------------------------
With the limits :math:`LSL, USL = T(1 \\mp p/100)`, :math:`p` = ``tolerance_pct`` (2 %),
:math:`\\mu` the mean and :math:`\\sigma` the sample standard deviation (:math:`n-1`) of the
held torques: :math:`C_m = (USL - LSL)/6\\sigma`,
:math:`C_{mk} = \\min(USL - \\mu, \\mu - LSL)/3\\sigma`. ``mean_shift_Nm`` is the largest
difference between the class means at one target (the maximum over the targets).
"""

from __future__ import annotations

import copy
import math
import sys
import time
import zlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from ...build import build
from ...config import Config, parse_config_mapping
from ...cosim import compile_controller
from .campaign import run_mpc

__all__ = ["JointClass", "joint_classes", "CapabilityStats", "capability_indices", "CapabilityRun",
           "ClassResult", "CapabilityResult", "config_for_target", "run_capability",
           "CLASS_T_REF_NM", "HARD_ANGLE_DEG", "MEDIUM_K_J", "SOFT_ANGLE_DEG", "STIFFNESS_SPREAD",
           "TOLERANCE_PCT", "RELEASE_HOLD_S"]

#: Reference torque of the class definitions [Nm] (10 % → 100 % of it over the class angle).
CLASS_T_REF_NM = 50.0
#: Rotation from 10 % to 100 % of the reference torque on the hard joint [deg].
HARD_ANGLE_DEG = 30.0
#: Stiffness of the medium joint [Nm/rad].
MEDIUM_K_J = 60.0
#: Rotation from 10 % to 100 % of the reference torque on the soft joint [deg].
SOFT_ANGLE_DEG = 324.0
#: Half-width of the uniform stiffness draw, as a fraction of the class value.
STIFFNESS_SPREAD = 0.10
#: Tolerance of the capability indices, ± percent of the target.
TOLERANCE_PCT = 2.0
#: A run counts as released only if it stays released this long before the run ends [s].
RELEASE_HOLD_S = 0.2


@dataclass(frozen=True)
class JointClass:
    """A joint class: name, stiffness ``k_j`` [Nm/rad] and how it is defined."""

    name: str
    k_j: float
    definition: str


def joint_classes(T_ref: float = CLASS_T_REF_NM) -> tuple[JointClass, ...]:
    """The hard, medium and soft joints (module docstring): :math:`k = 0.9\\,T_{ref}/\\Delta\\theta`."""
    hard = 0.9 * T_ref / math.radians(HARD_ANGLE_DEG)
    soft = 0.9 * T_ref / math.radians(SOFT_ANGLE_DEG)
    return (JointClass("hard", hard, f"10 % → 100 % of {T_ref:g} Nm within {HARD_ANGLE_DEG:g}°"),
            JointClass("medium", MEDIUM_K_J, f"{MEDIUM_K_J:g} Nm/rad, the design joint"),
            JointClass("soft", soft, f"10 % → 100 % of {T_ref:g} Nm over {SOFT_ANGLE_DEG:g}°"))


@dataclass(frozen=True)
class CapabilityStats:
    """Mean, sample standard deviation, limits and machine-capability indices of a sample."""

    mean: float
    std: float
    LSL: float
    USL: float
    Cm: float
    Cmk: float


def capability_indices(values: Sequence[float], target: float,
                       tolerance_pct: float = TOLERANCE_PCT) -> CapabilityStats:
    """VDI/VDE 2645-2 :math:`C_m`, :math:`C_{mk}` of ``values`` at ``target`` ± ``tolerance_pct`` %.

    :math:`C_m = (USL - LSL)/6\\sigma`, :math:`C_{mk} = \\min(USL - \\mu, \\mu - LSL)/3\\sigma`,
    :math:`\\sigma` the sample standard deviation (:math:`n - 1`).

    Raises
    ------
    ValueError
        Fewer than 2 values, a non-finite value, or zero spread (the indices are unbounded:
        not a certifiable figure).
    """
    v = np.asarray(values, dtype=float)
    if v.ndim != 1 or v.size < 2:
        raise ValueError(f"capability: need at least 2 runs, got {v.size}")
    if not np.all(np.isfinite(v)):
        raise ValueError(f"capability: non-finite torque in {v.tolist()}")
    if not (math.isfinite(target) and target > 0):
        raise ValueError(f"capability: target must be > 0, got {target!r}")
    if not (math.isfinite(tolerance_pct) and tolerance_pct > 0):
        raise ValueError(f"capability: tolerance_pct must be > 0, got {tolerance_pct!r}")
    mu, sigma = float(v.mean()), float(v.std(ddof=1))
    if sigma == 0.0:
        raise ValueError(f"capability: zero spread over {v.size} runs (all {mu!r}): Cm, Cmk unbounded")
    lsl, usl = target * (1 - tolerance_pct / 100), target * (1 + tolerance_pct / 100)
    return CapabilityStats(mu, sigma, lsl, usl, (usl - lsl) / (6 * sigma), min(usl - mu, mu - lsl) / (3 * sigma))


@dataclass(frozen=True)
class CapabilityRun:
    """One run: the drawn stiffness, the noise seed and what the run gave (module docstring)."""

    k_j: float
    seed: int
    torque_Nm: float
    joint_stop_s: float
    release_s: float          # t_rel − t_stop; nan if not released
    loosened: bool
    peak_abs_psi_rad: float
    min_torque_Nm: float
    loosening_bound_Nm: float
    i_final_A: float          # motor current at the end of the run
    final_phase: str          # the controller's phase at the end of the run
    xhat_final: tuple         # ((state name, estimate), ...) of that phase at the end of the run

    @property
    def released(self) -> bool:
        return math.isfinite(self.release_s)


@dataclass(frozen=True)
class ClassResult:
    """All runs of one joint class at one target, and their statistics."""

    name: str
    target_Nm: float
    k_j_nominal: float
    k_j_min: float
    k_j_max: float
    tolerance_pct: float
    runs: tuple[CapabilityRun, ...]
    stats: CapabilityStats

    def to_json(self) -> dict:
        rel = [r.release_s for r in self.runs if r.released]
        n_rel = len(rel)
        return {
            "name": self.name, "target_Nm": self.target_Nm, "k_j_nominal": self.k_j_nominal,
            "k_j_min": self.k_j_min, "k_j_max": self.k_j_max, "runs": len(self.runs),
            "mean_Nm": self.stats.mean, "std_Nm": self.stats.std, "Cm": self.stats.Cm, "Cmk": self.stats.Cmk,
            "tolerance_pct": self.tolerance_pct, "LSL_Nm": self.stats.LSL, "USL_Nm": self.stats.USL,
            "min_Nm": min(r.torque_Nm for r in self.runs), "max_Nm": max(r.torque_Nm for r in self.runs),
            "loosened": sum(r.loosened for r in self.runs), "released": n_rel,
            # the slowest release, or null when some run never released (no bound exists)
            "release_s_max": max(rel) if n_rel == len(self.runs) else None,
            "peak_abs_psi_rad_max": max(r.peak_abs_psi_rad for r in self.runs),
            "per_run": [{"k_j": r.k_j, "seed": r.seed, "torque_Nm": r.torque_Nm,
                         "joint_stop_s": _null(r.joint_stop_s), "release_s": _null(r.release_s),
                         "loosened": r.loosened, "peak_abs_psi_rad": r.peak_abs_psi_rad,
                         "min_torque_Nm": r.min_torque_Nm, "loosening_bound_Nm": r.loosening_bound_Nm,
                         "i_final_A": r.i_final_A, "final_phase": r.final_phase,
                         "xhat_final": dict(r.xhat_final)}
                        for r in self.runs],
        }


def _null(x: float):
    return None if isinstance(x, float) and not math.isfinite(x) else x


@dataclass(frozen=True)
class CapabilityResult:
    """The whole test: one :class:`ClassResult` per class and target."""

    classes: tuple[ClassResult, ...]
    seed: int
    t_final: float
    seconds: float

    @property
    def mean_shift_by_target(self) -> dict[float, float]:
        """Per target: the largest difference of the class means."""
        out: dict[float, list[float]] = {}
        for c in self.classes:
            out.setdefault(c.target_Nm, []).append(c.stats.mean)
        return {t: max(m) - min(m) for t, m in out.items()}

    @property
    def mean_shift_Nm(self) -> float:
        return max(self.mean_shift_by_target.values())

    def table(self) -> str:
        """The Markdown table of :func:`empc.models.nutrunner.report.capability_table`."""
        from .report import capability_table
        return capability_table(self.to_json())

    def to_json(self) -> dict:
        return {"classes": [c.to_json() for c in self.classes], "mean_shift_Nm": self.mean_shift_Nm,
                "mean_shift_by_target_Nm": {f"{t:g}": s for t, s in self.mean_shift_by_target.items()},
                "seed": self.seed, "t_final_s": self.t_final, "release_hold_s": RELEASE_HOLD_S,
                "stiffness_spread": STIFFNESS_SPREAD, "seconds": self.seconds}


def config_for_target(cfg: Config, target: float) -> Config:
    """``cfg`` with ``plant.parameters.T_target = target`` (re-validated; the config's own
    target returns ``cfg`` itself)."""
    if not (isinstance(target, (int, float)) and math.isfinite(target) and target > 0):
        raise ValueError(f"--targets: each target must be a positive number of Nm, got {target!r}")
    if float(target) == cfg.params.value("T_target"):
        return cfg
    raw = copy.deepcopy(dict(cfg.raw))
    raw["plant"] = dict(raw["plant"])
    raw["plant"]["parameters"] = dict(raw["plant"].get("parameters", {}), T_target=float(target))
    try:
        return parse_config_mapping(raw, f"{cfg.source} with T_target = {target:g} Nm")
    except ValueError as exc:
        raise ValueError(f"--targets: {target:g} Nm: {exc}") from None


def _rng(seed: int, name: str, target: float) -> np.random.Generator:
    # one stream per (seed, class, target): a class's draws do not depend on the other classes
    return np.random.default_rng([seed, zlib.crc32(name.encode()), int(round(target * 1000))])


def run_capability(cfg: Config, targets: Sequence[float] = (25.0, 50.0), runs: int = 25, seed: int = 0,
                   classes: Sequence[str] | None = None, t_final: float = 1.0, workdir=None,
                   progress: Callable[[str], None] | None = None) -> CapabilityResult:
    """Run the capability test (module docstring) and return its statistics.

    Parameters
    ----------
    cfg : Config
        A nutrunner config with a controller.
    targets : sequence of float
        Target torques [Nm]; one controller is built per target.
    runs : int
        Runs per class and target (≥ 2).
    seed : int
        Seed of the stiffness draws and the noise seeds (the result is a function of it).
    classes : sequence of str, optional
        Names of the classes to run (default: all of :func:`joint_classes`).
    t_final : float
        Length of each run [s].
    workdir : path, optional
        Folder for the builds and the compiled modules (default: a temporary folder).
    progress : callable, optional
        Called with one line per run (the CLI writes them to stderr).
    """
    import tempfile
    from pathlib import Path

    if cfg.model != "nutrunner":
        raise ValueError(f"plant.model: the capability test needs 'nutrunner', got {cfg.model!r}")
    if cfg.controller is None:
        raise ValueError(f"{cfg.source}: the config has no [controller] section to test")
    if isinstance(runs, bool) or not isinstance(runs, int) or runs < 2:
        raise ValueError(f"--runs: must be an integer ≥ 2 (Cm needs a spread), got {runs!r}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"--seed: must be an integer ≥ 0, got {seed!r}")
    if not (math.isfinite(t_final) and t_final > RELEASE_HOLD_S):
        raise ValueError(f"t_final: must be > {RELEASE_HOLD_S} s, got {t_final!r}")
    if not targets:
        raise ValueError("--targets: at least one target is needed")
    known = {c.name: c for c in joint_classes()}
    names = list(known) if classes is None else list(classes)
    for n in names:
        if n not in known:
            raise ValueError(f"--classes: unknown joint class {n!r}; known: {', '.join(known)}")
    cfgs = [config_for_target(cfg, float(t)) for t in targets]   # validate every target first
    say = progress or (lambda _m: None)
    t0 = time.perf_counter()
    out: list[ClassResult] = []
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(workdir) if workdir is not None else Path(tmp)
        for k, (target, cfg_t) in enumerate(zip(targets, cfgs)):
            say(f"target {target:g} Nm: building the controller")
            res = build(cfg_t, root / f"{cfg_t.name}_target{k}")
            ctl = compile_controller(cfg_t, res, root)
            states = {ph.name: ph.state_names for ph in cfg_t.controller.phases}
            for name in names:
                jc = known[name]
                lo, hi = jc.k_j * (1 - STIFFNESS_SPREAD), jc.k_j * (1 + STIFFNESS_SPREAD)
                rng = _rng(seed, name, float(target))
                k_js = rng.uniform(lo, hi, size=runs)
                seeds = rng.integers(0, 2**31 - 1, size=runs)
                rs = []
                for j, (kj, s) in enumerate(zip(k_js, seeds)):
                    p = cfg_t.params.with_values({"k_j": float(kj)}, field="capability k_j")
                    tr, m = run_mpc(cfg_t, ctl, plant_params=p, seed=int(s), t_final=t_final)
                    phase = ctl.phase_names[ctl.phase] if 0 <= ctl.phase < len(ctl.phase_names) else str(ctl.phase)
                    xhat = tuple(zip(states.get(phase, ()), (float(x) for x in ctl.xhat)))
                    rs.append(_run_record(float(kj), int(s), m, tr.t[-1], float(tr.state("i")[-1]), phase, xhat))
                    r = rs[-1]
                    say(f"{name} {target:g} Nm run {j + 1}/{runs}: k_j = {kj:.2f} Nm/rad, "
                        f"{r.torque_Nm:.3f} Nm, peak |ψ| {r.peak_abs_psi_rad:.3f} rad, "
                        + ("loosened, " if r.loosened else "")
                        + (f"released {r.release_s * 1e3:.0f} ms after the stop" if r.released
                           else f"not released (phase {r.final_phase}, i = {r.i_final_A:.2f} A at the end)"))
                stats = capability_indices([r.torque_Nm for r in rs], float(target), TOLERANCE_PCT)
                out.append(ClassResult(name, float(target), jc.k_j, lo, hi, TOLERANCE_PCT, tuple(rs), stats))
    return CapabilityResult(tuple(out), seed, t_final, time.perf_counter() - t0)


def _run_record(k_j: float, seed: int, m: dict, t_end: float, i_final: float, phase: str,
                xhat: tuple) -> CapabilityRun:
    stop, tto = m["joint_stop_s"], m["tto_s"]
    released = math.isfinite(stop) and math.isfinite(tto) and t_end - tto >= RELEASE_HOLD_S
    return CapabilityRun(k_j, seed, m["final_torque_Nm"], stop, max(0.0, tto - stop) if released else math.nan,
                         bool(m["loosened"]), m["peak_abs_psi_rad"], m["min_torque_Nm"], m["loosening_bound_Nm"],
                         i_final, phase, xhat)
