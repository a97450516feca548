"""``empc build``: config → MPC per phase → mpQP → explicit law → C.

Stages (each a plain function over frozen dataclasses):

1. :func:`design_phase` — discretise the phase's design model at ``Ts`` (exact ZOH),
   condense its MPC into a scaled mpQP (:func:`empc.mpc.condense`) and solve it
   (:func:`empc.mpqp.solve`) within the config's region budget and time limit; an
   incomplete partition is an error (:class:`BuildError`), never a silent result.
2. :func:`explicit_law` — keep the first move, merge equal laws, clip saturated regions
   and build the point-location tree (:mod:`empc.explicit`), within the byte budget;
3. :func:`design_controller_observer` — one steady-state Kalman mode per phase, with the
   measurement delay and the switches' resets (:mod:`empc.observer`);
0. :func:`check_controller_structure` — before any solve: the runtime sizes, the switches
   (a single-phase controller needs none), the observer's sensor; then every phase is
   condensed (:func:`condense_phase`, which refuses e.g. a terminal target that is not
   unique) before the first solve;
4. :func:`feasibility` — per phase, the fraction of the parameter box where the QP is
   feasible (exact or sampled with a confidence interval), printed and in ``build.json``;
5. :func:`build` — collect the frozen controller description
   (:func:`empc.description.describe_controller`: per phase the law tables and formats, the
   switches, the observer's quantised tables, the runtime limits), render it
   (:func:`empc.codegen.controller.render_description`), serialise it as ``build.json`` and
   write the folder atomically: a failed build leaves no output.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass

import numpy as np

from .config import Config
from .config_controller import PhaseSpec, phase_model
from .discretise import DiscreteModel, discretise
from .mpc import CondensedMPC, condense
from .mpqp import solve
from .mpqp.solution import MPQPSolution
from .explicit.fixed import q31_float_bound

__all__ = ["BuildError", "PhaseDesign", "check_controller_structure", "design_phase", "design_phases", "python_controller",
           "explicit_law", "design_controller_observer", "Feasibility", "feasibility", "BuildResult", "build", "controller_parts",
           "q31_float_bound"]


class BuildError(RuntimeError):
    """A build cannot be completed (budget exceeded, infeasible everywhere, ...)."""


@dataclass(frozen=True)
class PhaseDesign:
    """One phase after stage 1.

    Attributes
    ----------
    spec : PhaseSpec
    model : DiscreteModel
        The ZOH design model at ``Ts``.
    cmpc : CondensedMPC
        The condensed MPC (scaled mpQP and the maps back).
    solution : MPQPSolution
        The complete explicit solution of the mpQP.
    solve_seconds : float
        Wall time of the mpQP solve.
    warnings : tuple of str
        Warnings the solver issued on a certified partition (kept in the build report).
    """

    spec: PhaseSpec
    model: DiscreteModel
    cmpc: CondensedMPC
    solution: MPQPSolution
    solve_seconds: float
    warnings: tuple[str, ...] = ()


def _design_model(cfg: Config, phase: PhaseSpec):
    """``(A, B, C, D, state_names, c)`` of a phase's continuous design model (``c`` the
    plant model's affine drift, or ``None``)."""
    where = f"controller.phases.{phase.name}"
    A, B, C, D, names = phase_model(cfg.plant_model, cfg.plant, cfg.params, phase.model, phase.operator, where)
    c = cfg.plant_model.design_drift(cfg.plant, cfg.params, phase.model, phase.operator, where)
    return A, B, C, D, names, c


def condense_phase(cfg: Config, phase: PhaseSpec) -> tuple[DiscreteModel, CondensedMPC]:
    """The phase's ZOH design model at ``Ts`` (with its affine drift γ) and its condensed
    MPC; a spec the model refuses (e.g. a terminal target that is not unique) is a
    :class:`BuildError` naming the phase."""
    A, B, C, D, names, c = _design_model(cfg, phase)
    model = discretise(A, B, C, D, cfg.Ts, c=c, state_names=names)
    try:
        return model, condense(phase.mpc, model, cfg.plant.output_names)
    except ValueError as exc:
        raise BuildError(f"controller.phases.{phase.name}.mpc: {exc}") from None


def design_phase(cfg: Config, phase: PhaseSpec, progress: bool = False, condensed=None) -> PhaseDesign:
    """Stage 1 for one phase (see the module docstring).

    A partition the solver does not certify (``sol.complete`` false: stopped at a budget,
    or ``sol.certificate`` failed) fails the build with the solver's reason (this replaced a
    sampled check that ran when a warning's text mentioned unresolved facets).
    ``condensed`` is the phase's :func:`condense_phase` when already made.
    """
    ctl = cfg.controller
    model, cmpc = condensed if condensed is not None else condense_phase(cfg, phase)
    t0 = time.perf_counter()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            sol = solve(cmpc.mpqp, max_regions=ctl.max_regions, time_limit=ctl.time_limit, progress=progress)
        except ValueError as exc:
            raise BuildError(f"controller.phases.{phase.name}: the mpQP cannot be solved: {exc}") from None
    seconds = time.perf_counter() - t0
    status = sol.status
    if status in ("max_regions", "time_limit"):
        limit = {"max_regions": f"controller.max_regions = {ctl.max_regions}",
                 "time_limit": f"controller.time_limit = {ctl.time_limit:g} s"}[status]
        raise BuildError(f"controller.phases.{phase.name}: the mpQP solver stopped at {limit} with "
                         f"{len(sol.regions)} regions; the partition is incomplete. Shorten the horizon, "
                         f"use fewer moves or fewer constrained steps, or raise the budget.")
    if not sol.complete:
        # the solver's certificate (sol.certificate) failed: refuse, naming what failed
        reason = (sol.certificate or {}).get("reason", status)
        raise BuildError(f"controller.phases.{phase.name}: the mpQP partition is not certified "
                         f"({status}): {reason}")
    doubts = [str(w.message) for w in caught]
    return PhaseDesign(phase, model, cmpc, sol, seconds, tuple(doubts))


def check_controller_structure(cfg: Config) -> None:
    """Refuse, before any solve, a controller whose structure the generated C cannot hold
    (:func:`empc.codegen.controller.check_structure`: runtime sizes, switches) or whose
    sensor the observer cannot use (a channel without noise or quantum, a missing range)."""
    from .codegen.controller import check_structure

    if cfg.controller is None:
        raise BuildError(f"{cfg.source}: no [controller] section; nothing to build")
    ctl = cfg.controller
    try:
        check_structure([(p.name, len(p.state_names), len(p.references)) for p in ctl.phases],
                        len(cfg.plant.input_names), len(ctl.switches))
    except ValueError as exc:
        raise BuildError(f"controller: {exc}") from None
    _measurement_spec(cfg)  # the observer's sensor needs, before the solve


def design_phases(cfg: Config, progress: bool = False) -> tuple[PhaseDesign, ...]:
    """Stage 1 for every phase of ``cfg.controller``."""
    if cfg.controller is None:
        raise BuildError(f"{cfg.source}: no [controller] section; nothing to build")
    check_controller_structure(cfg)
    # every phase is condensed (and so checked) before the first solve
    condensed = [condense_phase(cfg, p) for p in cfg.controller.phases]
    return tuple(design_phase(cfg, p, progress, c) for p, c in zip(cfg.controller.phases, condensed))




def python_controller(cfg: Config, designs: tuple[PhaseDesign, ...], law: str = "explicit",
                      state_source=None):
    """The Python reference controller (:class:`empc.controller.HybridMPC`) of a build.

    Parameters
    ----------
    law : {"explicit", "online"}
        Evaluate each phase's explicit solution, or solve its QP online (DAQP).
    state_source : callable, optional
        ``sample -> x`` in the initial phase's coordinates; default: the plant model's
        (:meth:`empc.models.base.PlantModel.state_source`), else the plant state.
    """
    from .controller import HybridMPC, OnlineLaw, Phase, PhaseSwitch, SolutionLaw

    if law not in ("explicit", "online"):
        raise ValueError(f"law: must be 'explicit' or 'online', got {law!r}")
    phases = []
    for d in designs:
        inp = d.spec.mpc.inputs
        f = SolutionLaw(d.cmpc, d.solution) if law == "explicit" else OnlineLaw(d.cmpc)
        phases.append(Phase(d.spec.name, f, d.cmpc.theta_min_phys, d.cmpc.theta_max_phys,
                            len(d.spec.state_names), d.spec.references,
                            np.array([i.lower for i in inp]), np.array([i.upper for i in inp])))
    switches = [PhaseSwitch(s.source, s.target, s.conditions, s.R, s.r, s.name) for s in cfg.controller.switches]
    if state_source is None:
        state_source = cfg.plant_model.state_source(cfg.params) or (lambda s: np.asarray(s.x, float))
    return HybridMPC(phases, switches, cfg.controller.initial, state_source, len(cfg.plant.input_names))


def explicit_law(d: PhaseDesign, max_bytes: int | None = None):
    """Stage 2: the phase's explicit first-move law as a point-location tree."""
    from .explicit import Budget, BudgetExceededError, build_tree, simplify

    budget = Budget(max_bytes=max_bytes)
    try:
        pwa = simplify(d.solution, d.cmpc, clip=True, budget=budget)
        return build_tree(pwa, budget=budget)
    except BudgetExceededError as exc:
        raise BuildError(f"controller.phases.{d.spec.name}: {exc} (controller.max_table_bytes)") from None


def _measurement_spec(cfg: Config):
    """The observer's measurement spec from the sensor: σ per channel is the noise, or the
    quantisation step/√12 for a noiseless quantised channel; ``BuildError`` when a channel has
    neither or a range is missing."""
    from .observer import MeasurementSpec

    sen = cfg.sensor
    sigma = []
    for o, sd, q in zip(sen.outputs, sen.noise_std, sen.quantum):
        s = sd if sd > 0 else (q / np.sqrt(12.0) if q > 0 else 0.0)
        if s <= 0:
            raise BuildError(f"sensor.noise_std.{o}: the observer needs a noise level > 0 (or a quantum)")
        sigma.append(s)
    if cfg.sensor_range is None:
        raise BuildError("sensor.range: missing (the observer's valid measurement range of every output)")
    lo = tuple(r[0] for r in cfg.sensor_range)
    hi = tuple(r[1] for r in cfg.sensor_range)
    return MeasurementSpec(tuple(sen.outputs), tuple(sigma), lo, hi, sen.delay)


def design_controller_observer(cfg: Config, designs: tuple[PhaseDesign, ...]):
    """Stage 3: one observer mode per phase, resets from the controller's switches.

    The measured channels are the config's sensor outputs, with its delay and valid ranges
    (``cfg.sensor_range``); σ is the sensor noise (the quantisation step/√12 for a noiseless
    quantised channel). ``Qw``, the state ranges and the operating box of each phase are the
    config's or the plant model's defaults.
    """
    from .observer import ModeSpec, ResetSpec, design_observer

    sen = cfg.sensor
    idx = [cfg.plant.output_names.index(o) for o in sen.outputs]
    meas = _measurement_spec(cfg)
    pm = cfg.plant_model
    modes = []
    for d in designs:
        sp = d.spec
        A, B, C, D, names, c = _design_model(cfg, sp)
        dflt = pm.observer_defaults(cfg.params, sp.model, sp.operator)
        Qw, xr, oper = sp.observer_Qw or dflt.Qw, sp.observer_x_range or dflt.x_range, dflt.operating_box
        modes.append(ModeSpec(sp.name, A, B, np.asarray(C)[idx], np.asarray(D)[idx], np.asarray(Qw),
                              tuple(xr), tuple(names), c, oper))
    resets = []
    for sw in cfg.controller.switches:
        E = None if sw.E is None else sw.E[idx]
        s = None if sw.s is None else sw.s[idx]
        resets.append(ResetSpec(sw.name, sw.source, sw.target, sw.R, sw.r, E, s))
    u_range = tuple(max(abs(i.lower), abs(i.upper)) for i in designs[0].spec.mpc.inputs)
    try:
        return design_observer(f"{cfg.name}_obs", modes, meas, cfg.Ts, u_range, resets)
    except ValueError as exc:
        raise BuildError(f"observer: {exc}") from None


@dataclass(frozen=True)
class Feasibility:
    """Where in its parameter box a phase's QP is feasible (where the C does not FALLBACK).

    Attributes
    ----------
    fraction : float
        Estimated fraction of the box's volume where the QP is feasible.
    lower, upper : float
        Bounds of the fraction at ``confidence`` (exact when ``method == "exact"``).
    samples : int
        Uniform samples of the box tested (0 for an exact result).
    confidence : float
    method : str
        ``"exact"``: the feasible set has no facet inside the box (the law's tree has no
        feasibility row), so the fraction is 1; ``"sampled"``: ``samples`` points drawn
        uniformly from the box with a fixed seed, each tested by the runtime's feasibility
        check (:meth:`empc.explicit.tree.LawTree.feasible`), with the Clopper–Pearson
        interval :math:`[B^{-1}(\\alpha/2; k, N-k+1),\\ B^{-1}(1-\\alpha/2; k+1, N-k)]` of the
        binomial proportion (:math:`k` feasible of :math:`N`, :math:`\\alpha = 1 -` confidence).
    """

    fraction: float
    lower: float
    upper: float
    samples: int
    confidence: float
    method: str

    def to_json(self) -> dict:
        return {"fraction": self.fraction, "lower": self.lower, "upper": self.upper,
                "samples": self.samples, "confidence": self.confidence, "method": self.method}

    def __str__(self) -> str:
        if self.method == "exact":
            return "feasible on the whole box (exact: no infeasible facet crosses it)"
        return (f"feasible on {100 * self.fraction:.2f} % of the box ({self.samples} uniform samples; "
                f"{100 * self.confidence:g} % interval [{100 * self.lower:.2f}, {100 * self.upper:.2f}] %)")


def feasibility(tree, samples: int = 16384, seed: int = 0, confidence: float = 0.95) -> Feasibility:
    """The feasible fraction of a law tree's parameter box (see :class:`Feasibility`).

    Uniform in the scaled box is uniform in the physical one (the scaling is affine), so the
    fraction is the physical volume fraction. Deterministic for a given tree.
    """
    from scipy.stats import beta

    if tree.feas.shape[0] == 0:
        return Feasibility(1.0, 1.0, 1.0, 0, 1.0, "exact")
    rng = np.random.default_rng(seed)
    lo, hi = np.asarray(tree.theta_min, float), np.asarray(tree.theta_max, float)
    Theta = lo + (hi - lo) * rng.random((samples, lo.size))
    k = int(np.count_nonzero(tree.feasible(Theta)))
    a = 1.0 - confidence
    lower = 0.0 if k == 0 else float(beta.ppf(a / 2, k, samples - k + 1))
    upper = 1.0 if k == samples else float(beta.ppf(1 - a / 2, k + 1, samples - k))
    return Feasibility(k / samples, lower, upper, samples, confidence, "sampled")


@dataclass(frozen=True)
class BuildResult:
    """What :func:`build` made.

    Attributes
    ----------
    out_dir : Path or None
    designs : tuple of PhaseDesign
    trees : tuple of LawTree
    observer : ObserverDesign
    files : dict
        ``{file name: text}`` as written.
    description : dict
        The content of ``build.json``.
    seconds : float
        Wall time of the build.
    fixed : tuple of FixedLaw or None
        The Q31 tables per phase (``law_format = "q31"``).
    controller : ControllerDescription
        The frozen description that was rendered (:mod:`empc.description`); ``description``
        is its serialisation.
    """

    out_dir: object
    designs: tuple
    trees: tuple
    observer: object
    files: dict
    description: dict
    seconds: float
    fixed: tuple | None = None
    controller: object = None


def controller_parts(cfg: Config, designs, trees, fixed=None):
    """The renderer's view of the phases and switches (see :mod:`empc.codegen.controller`)."""
    from .codegen.controller import ControllerPhase, ControllerSwitch

    names = [d.spec.name for d in designs]
    fixed = fixed or (None,) * len(designs)
    phases = [ControllerPhase(d.spec.name, len(d.spec.state_names), d.spec.references, t, f)
              for d, t, f in zip(designs, trees, fixed)]
    switches = [ControllerSwitch(s.name, names.index(s.source), names.index(s.target), s.conditions)
                for s in cfg.controller.switches]
    return phases, switches, names.index(cfg.controller.initial)


def build(cfg: Config, out_dir=None, progress: bool = False) -> BuildResult:
    """Run every stage and write the controller folder ``out_dir`` (``None``: do not write).

    ``out_dir`` is checked before the first stage (:func:`empc.outdir.check_output_dir`): it
    must be new, empty, or a folder empc wrote, and writable; otherwise
    :class:`empc.outdir.OutputDirError` (a ``ValueError``) is raised and nothing is solved.
    """
    import json

    from .codegen.controller import render_description
    from .codegen.render import canonical_json
    from .description import describe_controller

    t0 = time.perf_counter()
    if out_dir is not None:
        from .outdir import check_output_dir
        check_output_dir(out_dir)  # refuse a foreign or unwritable folder before the solve
    designs = design_phases(cfg, progress)
    trees = tuple(explicit_law(d, cfg.controller.max_table_bytes) for d in designs)
    q31 = cfg.controller.law_format == "q31"
    fixed = None
    if q31:
        from .explicit import quantise_tree
        fixed = tuple(quantise_tree(t) for t in trees)
    total = sum(t.stats.bytes_q31 if q31 else t.stats.bytes_f32 for t in trees)
    if total > cfg.controller.max_table_bytes:
        raise BuildError(f"controller.max_table_bytes = {cfg.controller.max_table_bytes}: the laws need "
                         f"{total} bytes of tables")
    observer = design_controller_observer(cfg, designs)
    feas = tuple(feasibility(t) for t in trees)
    try:
        controller = describe_controller(cfg, designs, trees, fixed, observer, feas)
        files = render_description(controller)
    except ValueError as exc:
        raise BuildError(f"code generation: {exc}") from None
    desc = controller.to_json(files)
    files = dict(files)
    files["build.json"] = json.dumps(json.loads(canonical_json(desc)), indent=2, sort_keys=True) + "\n"
    out = None
    if out_dir is not None:
        from .codegen.render import write_directory
        out = write_directory(out_dir, files)
    seconds = time.perf_counter() - t0
    return BuildResult(out, designs, trees, observer, files, desc, seconds, fixed, controller)
