"""Closed-loop scenarios from the config (``[[scenarios]]``) and the generic metrics.

A scenario (:class:`ScenarioSpec`) is a run of the plant in closed loop with the built
controller: a duration, an initial state and mode, a profile per reference parameter (steps
and ramps), input and output (measurement) disturbance profiles, the sensor's noise and delay
and a seed. :func:`run_scenario` runs it on the hybrid plant simulator (:func:`empc.sim.simulate`)
with the compiled C controller when it can follow the scenario (a C compiler is found and the
references stay at the values built into the C: they are constants of the generated code),
else with the Python reference law (the explicit solution on the true state); the result says
which and why.

Profiles
--------
A profile is a list of events ``{at, step}`` (the value jumps to ``step`` at ``at`` s) and
``{at, ramp, over}`` (the value goes linearly to ``ramp`` over ``over`` s from ``at``), in
increasing ``at``. Before the first event the value is the base: the phase's configured
reference (``controller.phases.NAME.references``), 0 for a disturbance.

Metrics (:func:`metrics`), at the sample instants :math:`t_k = k T_s`, :math:`N` samples
-------------------------------------------------------------------------------------------
* ``tracking_rmse`` — per tracked signal :math:`s`:
  :math:`\\sqrt{\\tfrac1{N_s}\\sum_k (s(t_k) - r_k)^2}` over the :math:`N_s` samples whose active
  phase tracks :math:`s` with a positive weight (:math:`r_k` its reference at :math:`t_k`).
* ``max_constraint_violation`` — :math:`\\max_k \\max_b \\max(0, s_b - h_b, \\ell_b - s_b)` over
  every hard bound :math:`b` of the active phase's MPC (signals and inputs; limits relative to a
  reference move with it), in the bound's unit; 0 when every hard bound held.
* ``settling_time_s`` — per reference step (the start, at the initial value, counts as a step
  from the signal's initial value): the time from the step until the tracked signal stays
  within 2 % of the step size of the new reference until the next event of that reference
  (or the end); ``None`` when it does not settle in that window.
* ``control_effort`` — :math:`T_s\\sum_k \\lVert u_k\\rVert_2^2` (the controller's output).
* ``infeasible_fraction`` / ``clamped_fraction`` — fraction of samples whose status has the
  ``FALLBACK`` / ``CLAMPED`` bit.

The reachable-set check (:func:`reachable_set`) reports the states the loop visits (the law's
state parameter: the C's estimate, or the true state for the Python law) that lie outside the
phase's parameter box: there the law is evaluated on the clamped parameter.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any, Mapping

import numpy as np

from .runtime import STATUS_CLAMPED, STATUS_FALLBACK
from .scenario_spec import Profile, ScenarioSpec, default_scenario, parse_scenarios
from .sim import Sensor, simulate

__all__ = ["Profile", "ScenarioSpec", "parse_scenarios", "default_scenario", "ScenarioRun",
           "run_scenario", "metrics", "reachable_set"]

# ------------------------------------------------------------------------------------ running


@dataclass(frozen=True)
class ScenarioRun:
    """A scenario's run: the trajectory, the per-sample log, metrics and the reachable-set check.

    ``controller`` is ``"c"`` (the compiled controller, measurements only) or ``"python"``
    (the explicit law on the true state); ``controller_reason`` says why.
    """

    spec: ScenarioSpec
    trajectory: Any
    controller: str
    controller_reason: str
    log: Mapping[str, np.ndarray]
    metrics: Mapping[str, Any]
    reachable: Mapping[str, Any]


class _Driver:
    """Wraps a controller for a scenario: references (Python law), disturbances, the log."""

    def __init__(self, inner, kind, cfg, designs, spec):
        self.inner, self.kind, self.cfg, self.designs, self.spec = inner, kind, cfg, designs, spec
        self.names = [d.spec.name for d in designs]
        self.refprof = dict(spec.references)
        self.din = [(cfg.plant.input_names.index(n), p) for n, p in spec.input_disturbance]
        self.dout = [(list(cfg.sensor.outputs).index(n), p) for n, p in spec.output_disturbance]

    def reset(self):
        self.inner.reset()
        self.log = {"phase": [], "status": [], "u": [], "x": []}

    def references(self, d, t):
        return tuple(self.refprof[r.name].value(t, v) if r.name in self.refprof else v
                     for r, v in zip(d.spec.mpc.references, d.spec.references))

    def step(self, s):
        if self.dout:
            y = np.array(s.y, float)
            for i, p in self.dout:
                y[i] += p.value(s.t, 0.0)
            s = replace(s, y=y)
        if self.kind == "python":
            for d in self.designs:  # run-time references of the Python law
                ph = self.inner.phases[d.spec.name]
                self.inner.phases[d.spec.name] = replace(ph, references=self.references(d, s.t))
        u = np.atleast_1d(np.asarray(self.inner.step(s), float)).copy()
        if self.kind == "c":
            phase, status = int(self.inner.phase), int(self.inner.status)
            x = self.inner.xhat[:len(self.designs[phase].spec.state_names)]
        else:
            phase, status = self.names.index(self.inner.phase), int(self.inner.status)
            x = np.asarray(self.inner.x_hat, float)
        self.log["phase"].append(phase)
        self.log["status"].append(status)
        self.log["u"].append(u.copy())
        self.log["x"].append(x.copy())
        for i, p in self.din:
            u[i] += p.value(s.t, 0.0)
        return u


def _choose(cfg, res, spec, prefer: str, workdir):
    """``(controller, kind, reason)``."""
    from .build import python_controller

    prof = dict(spec.references)
    # a profile whose every event goes to the built value is that constant
    const = all(e[2] == v for d in res.designs for r, v in zip(d.spec.mpc.references, d.spec.references)
                if r.name in prof for e in prof[r.name].events)
    if prefer != "python":
        if not const:
            why = "the scenario changes a reference and the compiled C has its references built in"
            if prefer == "c":
                raise ValueError(f"scenarios.{spec.name}: cannot run the compiled C: {why}")
        else:
            try:
                from .cosim import compile_controller
                return compile_controller(cfg, res, workdir), "c", "the compiled C controller (measurements only)"
            except (OSError, RuntimeError) as exc:
                if prefer == "c":
                    raise
                why = f"no C toolchain ({exc})"
    else:
        why = "asked for"
    note = ""
    if spec.output_disturbance or any((spec.noise_std or cfg.sensor.noise_std)):
        note = " (it reads the true state: sensor noise and output disturbances do not reach it)"
    return (python_controller(cfg, res.designs), "python",
            f"the Python explicit law on the true state{note}: {why}")


def run_scenario(cfg, res, spec: ScenarioSpec, prefer: str = "auto", workdir=None) -> ScenarioRun:
    """Run ``spec`` with the build ``res`` of ``cfg`` (:func:`empc.build.build`).

    ``prefer``: ``"auto"`` (the compiled C when it can follow the scenario, see the module
    docstring), ``"c"`` (refuse otherwise) or ``"python"``.
    """
    if prefer not in ("auto", "c", "python"):
        raise ValueError(f"prefer: must be 'auto', 'c' or 'python', got {prefer!r}")
    inner, kind, reason = _choose(cfg, res, spec, prefer, workdir)
    plant = cfg.plant
    if spec.mode is not None or spec.x0 is not None:
        mode = spec.mode or plant.initial_mode
        x0 = np.array(spec.x0, float) if spec.x0 is not None else np.zeros(plant.mode(mode).n)
        plant = replace(plant, initial_mode=mode, x0=x0)
    sen = cfg.sensor
    sensor = Sensor(sen.outputs, sen.delay if spec.delay is None else spec.delay,
                    sen.noise_std if spec.noise_std is None else spec.noise_std, sen.quantum)
    drv = _Driver(inner, kind, cfg, res.designs, spec)
    tr = simulate(plant, drv, spec.duration, cfg.Ts, sensor, h=cfg.h, seed=spec.seed)
    log = {"phase": np.array(drv.log["phase"], int), "status": np.array(drv.log["status"], int),
           "u": np.array(drv.log["u"], float)}
    log["x"] = drv.log["x"]
    m = metrics(cfg, res.designs, spec, tr, log)
    return ScenarioRun(spec, tr, kind, reason, log, m, reachable_set(res.designs, log))


# ------------------------------------------------------------------------------------ metrics


def _signal_values(cfg, d, tr, idx) -> dict[str, np.ndarray]:
    """Every state, output and derived signal of phase design ``d`` at trajectory rows ``idx``."""
    vals: dict[str, np.ndarray] = {}
    modes = tr.mode[idx]
    for qi, q in enumerate(cfg.plant.modes):  # a mode's states are the first columns of x, in its order
        sel = modes == qi
        for k, n in enumerate(q.state_names):
            vals.setdefault(n, np.full(idx.size, np.nan))[sel] = tr.x[idx[sel], k]
    for k, n in enumerate(tr.output_names):
        vals.setdefault(n, tr.y[idx, k])
    for sgl in d.spec.mpc.signals:
        vals[sgl.name] = sgl.offset + sum(c * vals[s] for s, c in sgl.terms)
    return vals


def metrics(cfg, designs, spec: ScenarioSpec, tr, log) -> dict[str, Any]:
    """The generic metrics of a run (definitions: the module docstring)."""
    Ts = cfg.Ts
    n_s = int(round(Ts / cfg.h))
    N = len(log["phase"])
    idx = np.arange(N) * n_s
    t = np.arange(N) * Ts
    prof = dict(spec.references)
    sq: dict[str, list[float]] = {}
    viol = 0.0
    settle: dict[str, Any] = {}
    vals = [_signal_values(cfg, d, tr, idx) for d in designs]
    series: dict[str, tuple] = {}  # signal -> (reference per sample or NaN, values, reference names)

    def ref_series(d, ref):
        if not isinstance(ref, str):
            return np.full(N, float(ref))
        base = dict(zip([r.name for r in d.spec.mpc.references], d.spec.references))[ref]
        return prof[ref].values(t, base) if ref in prof else np.full(N, base)

    for j, d in enumerate(designs):
        on = log["phase"] == j
        if not on.any():
            continue
        mpc = d.spec.mpc
        for trk in mpc.tracks:
            if trk.weight <= 0:
                continue
            r = ref_series(d, trk.reference)
            e = vals[j][trk.signal] - r
            sq.setdefault(trk.signal, []).extend((e[on] ** 2).tolist())
            sr = series.setdefault(trk.signal, (np.full(N, np.nan), vals[j][trk.signal], set()))
            sr[0][on] = r[on]
            if isinstance(trk.reference, str):
                sr[2].add(trk.reference)
        for bd in mpc.bounds:
            if bd.soft:
                continue
            s = vals[j][bd.signal][on]
            off = ref_series(d, bd.relative_to)[on] if bd.relative_to else 0.0
            viol = max(viol, float(np.max(np.maximum(0.0, np.maximum(s - off - bd.upper, off + bd.lower - s)),
                                          initial=0.0)))
        for c, inp in enumerate(mpc.inputs):
            u = log["u"][on, c]
            viol = max(viol, float(np.max(np.maximum(0.0, np.maximum(u - inp.upper, inp.lower - u)), initial=0.0)))
    for sig, (r, sv, names) in series.items():
        # settling per reference step: the start and every step event of the signal's
        # references; any event of them ends a window
        evs = [ev for nm in names if nm in prof for ev in prof[nm].events]
        marks = sorted({0.0} | {ev[1] for ev in evs if ev[0] == "step"})
        ends = [ev[1] for ev in evs]
        for at in marks:
            k0 = int(np.searchsorted(t, at - 1e-12))
            nxt = [e for e in ends if e > at]
            k1 = int(np.searchsorted(t, min(nxt) - 1e-12)) if nxt else N
            if k0 >= k1 or not np.isfinite(r[k0]):
                continue
            before = sv[k0] if at == 0.0 else r[k0 - 1]
            size = abs(r[k0] - before)
            if not size > 0:
                continue
            # outside the band, or not tracked (another phase), counts as not settled
            bad = np.flatnonzero(~(np.abs(sv[k0:k1] - r[k0:k1]) <= 0.02 * size))
            key = f"{sig}@{at:g}s"
            if bad.size == 0:
                settle[key] = 0.0
            elif bad[-1] == k1 - k0 - 1:
                settle[key] = None
            else:
                settle[key] = float(t[k0 + bad[-1] + 1] - at)
    st = log["status"]
    return {
        "tracking_rmse": {k: float(np.sqrt(np.mean(v))) for k, v in sq.items()},
        "max_constraint_violation": viol,
        "settling_time_s": settle,
        "control_effort": float(Ts * np.sum(log["u"] ** 2)),
        "infeasible_fraction": float(np.mean((st & STATUS_FALLBACK) != 0)) if N else 0.0,
        "clamped_fraction": float(np.mean((st & STATUS_CLAMPED) != 0)) if N else 0.0,
    }


def reachable_set(designs, log) -> dict[str, Any]:
    """Per phase: samples spent in it, the fraction whose state parameter lies outside the
    phase's box, and per state the visited range and the largest excess over the box."""
    out = {}
    for j, d in enumerate(designs):
        rows = [x for p, x in zip(log["phase"], log["x"]) if p == j]
        box = {b.name: b for b in d.spec.mpc.state_box}
        names = d.spec.state_names
        if not rows:
            out[d.spec.name] = {"samples": 0}
            continue
        X = np.array(rows, float).reshape(len(rows), len(names))
        lo = np.array([box[n].lower for n in names])
        hi = np.array([box[n].upper for n in names])
        exc = np.maximum(0.0, np.maximum(X - hi, lo - X))
        out[d.spec.name] = {
            "samples": len(rows),
            "outside_fraction": float(np.mean(np.any(exc > 0, axis=1))),
            "states": {n: {"min": float(X[:, i].min()), "max": float(X[:, i].max()),
                           "box": [float(lo[i]), float(hi[i])], "max_excess": float(exc[:, i].max())}
                       for i, n in enumerate(names)},
        }
    return out
