"""The ``[controller]`` section of a config: phases (one MPC each), switches, budgets.

A phase names its design model (asked of the plant model, :meth:`empc.models.base.PlantModel.design_model`:
a mode of a linear plant, or a built-in model's design phase with a variant) and its MPC, whose keys map one to one onto
:class:`empc.mpc.MPCSpec`. A number anywhere in the section may be written as a constant
expression of the plant's parameters, e.g. ``upper = "omega_max"`` or ``"N*theta_snug"``.
Switches are supervisor rules between phases: guards linear in the source phase's states,
outputs and previous inputs, or ``time_in_phase``; resets are affine maps into the target
phase's states.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from . import models as _models
from .configtext import parse_affine_map, parse_guard
from .expr import parse_affine
from .hybrid import HybridPlant, LinearCondition, TimerCondition
from .mpc import Bound, Input, Interval, LinearSignal, MPCSpec, Slack, Terminal, Track
from .params import ParameterTable

__all__ = ["PhaseSpec", "SwitchSpec", "ControllerSpec", "parse_controller", "phase_model"]


@dataclass(frozen=True)
class PhaseSpec:
    """One controller phase.

    Attributes
    ----------
    name : str
    model : str
        The design model's name in the plant model (linear plant: a plant mode name).
    operator : str
        The plant model's variant of the design model (``""`` if it has none).
    mpc : MPCSpec
    references : tuple of float
        Run-time values of the MPC's reference parameters, in ``mpc.references`` order.
    state_names : tuple of str
    observer_Qw : tuple of float or None
        Diagonal process-noise covariance per sample of this phase's observer mode
        (``None``: the plant model's default).
    observer_x_range : tuple of float or None
        State magnitude bounds for the fixed-point observer (``None``: default).
    """

    name: str
    model: str
    operator: str
    mpc: MPCSpec
    references: tuple[float, ...]
    state_names: tuple[str, ...]
    observer_Qw: tuple[float, ...] | None = None
    observer_x_range: tuple[float, ...] | None = None


@dataclass(frozen=True)
class SwitchSpec:
    """Supervisor rule ``source → target`` (see :class:`empc.controller.PhaseSwitch`)."""

    source: str
    target: str
    conditions: tuple[LinearCondition | TimerCondition, ...]
    R: np.ndarray
    r: np.ndarray
    name: str
    E: np.ndarray | None = None
    s: np.ndarray | None = None


@dataclass(frozen=True)
class ControllerSpec:
    """The validated ``[controller]`` section.

    Attributes
    ----------
    phases : tuple of PhaseSpec
    switches : tuple of SwitchSpec
    initial : str
    max_regions : int
        Region budget per phase for the mpQP solver.
    max_table_bytes : int
        Budget on all generated tables (flash).
    time_limit : float
        Time limit per phase for the mpQP solver [s].
    law_format : {"f32", "q31"}
        Number format of the generated law tables (float32, or Q31 with per-row shifts and a
        stated error bound).
    """

    phases: tuple[PhaseSpec, ...]
    switches: tuple[SwitchSpec, ...]
    initial: str
    max_regions: int
    max_table_bytes: int
    time_limit: float
    law_format: str = "f32"

    def phase(self, name: str) -> PhaseSpec:
        for p in self.phases:
            if p.name == name:
                return p
        raise KeyError(name)


def _model(plant_model) -> "_models.PlantModel":
    return plant_model if isinstance(plant_model, _models.PlantModel) else _models.get_model(plant_model)


def phase_model(plant_model, plant: HybridPlant, params: ParameterTable, model: str,
                operator: str, where: str):
    """Continuous ``(A, B, C, D, state_names)`` of a phase's design model.

    ``plant_model`` is a :class:`empc.models.base.PlantModel` or its registered name.
    """
    return _model(plant_model).design_model(plant, params, model, operator, where)


def parse_controller(raw: Any, plant_model, plant: HybridPlant, params: ParameterTable,
                     error=ValueError) -> ControllerSpec:
    """Validate the ``[controller]`` table; errors are raised as ``error`` (a ValueError).

    ``plant_model`` (a :class:`empc.models.base.PlantModel` or its name) gives the phases'
    design models and the observer defaults; a key without a default is required.
    """
    pm = _model(plant_model)
    consts = {k: params.value(k) for k in params}

    def fail(msg):
        return error(msg)

    def table(v, w):
        if not isinstance(v, dict):
            raise fail(f"{w}: must be a table, got {v!r}")
        return v

    def keys(t, w, required=(), optional=()):
        for k in t:
            if k not in required and k not in optional:
                raise fail(f"{w}.{k}: unknown key; allowed here: {', '.join(sorted(set(required) | set(optional)))}")
        for k in required:
            if k not in t:
                raise fail(f"{w}.{k}: missing (required)")

    def num(v, w, allow_inf=False):
        if isinstance(v, str):
            try:
                a = parse_affine(v, (), consts, w)
            except ValueError as exc:
                raise fail(str(exc)) from None
            return a.const
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise fail(f"{w}: must be a number or a constant expression, got {v!r}")
        if not np.isfinite(v) and not (allow_inf and np.isinf(v)):
            raise fail(f"{w}: must be finite, got {v!r}")
        return float(v)

    def integer(v, w, lo=1):
        if isinstance(v, bool) or not isinstance(v, int) or v < lo:
            raise fail(f"{w}: must be an integer ≥ {lo}, got {v!r}")
        return v

    def interval(name, v, w):
        if not isinstance(v, list) or len(v) not in (2, 3):
            raise fail(f"{w}: must be [lower, upper] or [lower, upper, scale], got {v!r}")
        vals = [num(x, f"{w}[{i}]") for i, x in enumerate(v)]
        try:
            return Interval(name, *vals)
        except ValueError as exc:
            raise fail(f"{w}: {exc}") from None

    c = table(raw, "controller")
    keys(c, "controller", required=("phases", "initial_phase"),
         optional=("switches", "max_regions", "max_table_bytes", "time_limit", "law_format"))
    phases_raw = table(c["phases"], "controller.phases")
    if not phases_raw:
        raise fail("controller.phases: at least one phase is required")
    phases = []
    for pname, praw in phases_raw.items():
        w = f"controller.phases.{pname}"
        if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]{0,23}", pname):
            raise fail(f"{w}: phase names must be C identifiers of at most 24 characters")
        praw = table(praw, w)
        keys(praw, w, required=("model", "mpc"), optional=("operator", "references", "observer"))
        operator = praw.get("operator", pm.default_variant)
        try:
            A, B, C, D, snames = phase_model(pm, plant, params, praw["model"], operator, w)
        except ValueError as exc:
            raise fail(str(exc)) from None
        mpc = _mpc(table(praw["mpc"], f"{w}.mpc"), f"{w}.mpc", snames, plant, num, integer, interval,
                   keys, table, fail, pname)
        refs_raw = table(praw.get("references", {}), f"{w}.references")
        ref_names = [r.name for r in mpc.references]
        for k in refs_raw:
            if k not in ref_names:
                raise fail(f"{w}.references.{k}: not a reference parameter of the MPC ({', '.join(ref_names) or 'none'})")
        refs = []
        for r in mpc.references:
            if r.name not in refs_raw:
                raise fail(f"{w}.references.{r.name}: missing (the run-time value of the reference)")
            val = num(refs_raw[r.name], f"{w}.references.{r.name}")
            if not r.lower <= val <= r.upper:
                raise fail(f"{w}.references.{r.name}: {val!r} is outside its box [{r.lower}, {r.upper}]")
            refs.append(val)
        obs = table(praw.get("observer", {}), f"{w}.observer")
        keys(obs, f"{w}.observer", optional=("Qw", "x_range"))
        vecs = {}
        dflt = pm.observer_defaults(params, praw["model"], operator)
        for key in ("Qw", "x_range"):
            if key in obs:
                val = obs[key]
                if not isinstance(val, list) or len(val) != len(snames):
                    raise fail(f"{w}.observer.{key}: must be a list of {len(snames)} numbers, got {val!r}")
                vals = tuple(num(x, f"{w}.observer.{key}[{i}]") for i, x in enumerate(val))
                if any(x < 0 for x in vals) or (key == "x_range" and any(x <= 0 for x in vals)):
                    raise fail(f"{w}.observer.{key}: entries must be {'> 0' if key == 'x_range' else '≥ 0'}, got {val!r}")
                vecs[key] = vals
            elif getattr(dflt, key) is None:
                raise fail(f"{w}.observer.{key}: missing (plant.model = {pm.name!r} has no default)")
        phases.append(PhaseSpec(pname, praw["model"], operator, mpc, tuple(refs), tuple(snames),
                                vecs.get("Qw"), vecs.get("x_range")))
    byname = {p.name: p for p in phases}
    initial = c["initial_phase"]
    if initial not in byname:
        raise fail(f"controller.initial_phase: unknown phase {initial!r}; phases: {', '.join(byname)}")

    switches = []
    sw_raw = c.get("switches", [])
    if not isinstance(sw_raw, list):
        raise fail(f"controller.switches: must be an array of tables, got {sw_raw!r}")
    for i, s in enumerate(sw_raw):
        w = f"controller.switches[{i}]"
        s = table(s, w)
        keys(s, w, required=("from", "to", "guard"), optional=("reset", "name", "offset"))
        src, dst = s["from"], s["to"]
        for key, val in (("from", src), ("to", dst)):
            if val not in byname:
                raise fail(f"{w}.{key}: unknown phase {val!r}; phases: {', '.join(byname)}")
        sp = byname[src]
        A, B, C, D, snames = phase_model(pm, plant, params, sp.model, sp.operator, w)
        inputs = [inp.name for inp in sp.mpc.inputs]
        conds = parse_guard(s["guard"], f"{w}.guard", snames, C, D, plant.output_names, inputs, consts,
                            timer="time_in_phase")
        tp = byname[dst]
        reset = table(s.get("reset", {}), f"{w}.reset")
        for name in reset:
            if name not in tp.state_names:
                raise fail(f"{w}.reset.{name}: {name!r} is not a state of phase {dst!r}")
        R, r = parse_affine_map(reset, f"{w}.reset", snames, tp.state_names, consts, keep_missing=False)
        off = table(s.get("offset", {}), f"{w}.offset")
        # offset increments: e⁺ = e + E x + s; unnamed outputs do not change
        E, so = parse_affine_map({k: v for k, v in off.items()}, f"{w}.offset", snames,
                                 plant.output_names, consts)
        E[[k for k, o in enumerate(plant.output_names) if o not in off]] = 0.0
        switches.append(SwitchSpec(src, dst, tuple(conds), R, r, str(s.get("name", f"{src}->{dst}")), E, so))
    max_regions = integer(c.get("max_regions", 20000), "controller.max_regions")
    max_bytes = integer(c.get("max_table_bytes", 256 * 1024), "controller.max_table_bytes")
    time_limit = num(c.get("time_limit", 600.0), "controller.time_limit")
    if time_limit <= 0:
        raise fail(f"controller.time_limit: must be > 0, got {time_limit!r}")
    law_format = c.get("law_format", "f32")
    if law_format not in ("f32", "q31"):
        raise fail(f"controller.law_format: must be 'f32' or 'q31', got {law_format!r}")
    return ControllerSpec(tuple(phases), tuple(switches), initial, max_regions, max_bytes, time_limit,
                          law_format)


def _mpc(t: Mapping, w: str, snames, plant, num, integer, interval, keys, table, fail, pname) -> MPCSpec:
    keys(t, w, required=("Hp", "inputs", "box"),
         optional=("Hc", "blocks", "tracks", "bounds", "slacks", "references", "signals", "terminal"))
    Hp = integer(t["Hp"], f"{w}.Hp")
    Hc = integer(t["Hc"], f"{w}.Hc") if "Hc" in t else None
    blocks = None
    if "blocks" in t:
        if not isinstance(t["blocks"], list):
            raise fail(f"{w}.blocks: must be a list of block lengths, got {t['blocks']!r}")
        blocks = tuple(integer(b, f"{w}.blocks[{i}]") for i, b in enumerate(t["blocks"]))

    def lst(key):
        v = t.get(key, [])
        if not isinstance(v, list):
            raise fail(f"{w}.{key}: must be an array of tables, got {v!r}")
        return v

    inputs = []
    for i, it in enumerate(lst("inputs")):
        wi = f"{w}.inputs[{i}]"
        it = table(it, wi)
        keys(it, wi, required=("name",), optional=("lower", "upper", "rate_lower", "rate_upper", "R",
                                                   "R_delta", "prev", "scale"))
        kw = {k: num(it[k], f"{wi}.{k}", allow_inf=True) for k in
              ("lower", "upper", "rate_lower", "rate_upper", "R", "R_delta", "scale") if k in it}
        if "prev" in it:
            kw["prev"] = interval(f"{it['name']}_prev", it["prev"], f"{wi}.prev")
        inputs.append((wi, _ok(lambda: Input(str(it["name"]), **kw), fail, wi)))
    box_raw = table(t["box"], f"{w}.box")
    for k in box_raw:
        if k not in snames:
            raise fail(f"{w}.box.{k}: not a state of the phase's model ({', '.join(snames)})")
    box = []
    for s in snames:
        if s not in box_raw:
            raise fail(f"{w}.box.{s}: missing (every state needs its parameter range)")
        box.append(interval(s, box_raw[s], f"{w}.box.{s}"))
    tracks = []
    for i, it in enumerate(lst("tracks")):
        wi = f"{w}.tracks[{i}]"
        it = table(it, wi)
        keys(it, wi, required=("signal", "weight"), optional=("reference",))
        ref = it.get("reference", 0.0)
        ref = ref if isinstance(ref, str) and re.fullmatch(r"[A-Za-z_]\w*", ref) and \
            ref in table(t.get("references", {}), f"{w}.references") else num(ref, f"{wi}.reference")
        tracks.append(_ok(lambda: Track(str(it["signal"]), num(it["weight"], f"{wi}.weight"), ref), fail, wi))
    bounds = []
    for i, it in enumerate(lst("bounds")):
        wi = f"{w}.bounds[{i}]"
        it = table(it, wi)
        keys(it, wi, required=("signal",), optional=("lower", "upper", "steps", "relative_to", "soft"))
        kw = {k: num(it[k], f"{wi}.{k}", allow_inf=True) for k in ("lower", "upper") if k in it}
        if "steps" in it:
            if not isinstance(it["steps"], list):
                raise fail(f"{wi}.steps: must be a list of prediction steps, got {it['steps']!r}")
            kw["steps"] = tuple(integer(s, f"{wi}.steps[{j}]", lo=0) for j, s in enumerate(it["steps"]))
        for k in ("relative_to", "soft"):
            if k in it:
                kw[k] = str(it[k])
        bounds.append(_ok(lambda: Bound(str(it["signal"]), **kw), fail, wi))
    slacks = []
    for i, it in enumerate(lst("slacks")):
        wi = f"{w}.slacks[{i}]"
        it = table(it, wi)
        keys(it, wi, required=("name", "quadratic"), optional=("linear", "scale"))
        kw = {k: num(it[k], f"{wi}.{k}") for k in ("quadratic", "linear", "scale") if k in it}
        slacks.append(_ok(lambda: Slack(str(it["name"]), **kw), fail, wi))
    refs = [interval(k, v, f"{w}.references.{k}") for k, v in table(t.get("references", {}), f"{w}.references").items()]
    signals = []
    for i, it in enumerate(lst("signals")):
        wi = f"{w}.signals[{i}]"
        it = table(it, wi)
        keys(it, wi, required=("name", "terms"), optional=("offset",))
        terms = tuple((k, num(v, f"{wi}.terms.{k}")) for k, v in table(it["terms"], f"{wi}.terms").items())
        off = num(it.get("offset", 0.0), f"{wi}.offset")
        signals.append(_ok(lambda: LinearSignal(str(it["name"]), terms, off), fail, wi))
    terminal = None
    if "terminal" in t:
        term = t["terminal"]
        terminal = _ok(lambda: Terminal(term if isinstance(term, str) else tuple(map(tuple, term))), fail, f"{w}.terminal")
    spec = _ok(lambda: MPCSpec(Hp=Hp, Hc=Hc, blocks=blocks, inputs=tuple(x for _, x in inputs), state_box=tuple(box),
                               tracks=tuple(tracks), bounds=tuple(bounds), slacks=tuple(slacks),
                               references=tuple(refs), signals=tuple(signals), terminal=terminal, name=pname),
               fail, w)
    n_in = len(plant.input_names)
    if len(spec.inputs) != n_in:
        raise fail(f"{w}.inputs: {len(spec.inputs)} given, the plant has {n_in} ({', '.join(plant.input_names)})")
    return spec


def _ok(make, fail, where):
    try:
        return make()
    except ValueError as exc:
        raise fail(f"{where}: {exc}") from None
