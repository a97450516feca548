"""TOML configuration: a user's hybrid plant, sampling and sensors, validated.

A config either names a built-in model with a parameter table (``model = "nutrunner"``)
or describes a linear hybrid plant directly (``model = "linear"``: modes with continuous
``A, B, C, D``, transitions with guards and resets written as text). See the README's
config reference for every key. Validation fails on the first problem with a
:class:`ConfigError` whose message names the field and the bad value; unknown keys are
errors, so a typo never passes silently.
"""

from __future__ import annotations

import hashlib
import json
import math
import re
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .expr import parse_affine, parse_inequality
from .hybrid import HybridPlant, LinearCondition, Mode, Monitor, TimerCondition, Transition
from .params import NUTRUNNER_PARAMETERS, Parameter, ParameterTable
from .sim import Sensor

__all__ = ["ConfigError", "Config", "load_config", "parse_config", "default_config_path", "MODELS"]

#: Built-in models and the linear (matrix) form.
MODELS = ("nutrunner", "linear")


class ConfigError(ValueError):
    """A config file is invalid; the message names the field and the value."""


@dataclass(frozen=True)
class Config:
    """A validated configuration.

    Attributes
    ----------
    name : str
        Name of the project (prefix of generated C symbols).
    model : str
        ``"nutrunner"`` or ``"linear"``.
    plant : HybridPlant
        The plant.
    params : ParameterTable
        Parameter table (the built-in model's with overrides, or the user's constants).
    operator : str
        Operator model (nutrunner only; ``""`` otherwise).
    Ts : float
        Controller sample time [s].
    h : float
        Internal simulation step [s].
    sensor : Sensor
        Measurement model.
    source : str
        Path of the file (or ``"<string>"``).
    digest : str
        SHA-256 of the canonical JSON of the parsed TOML (sorted keys).
    raw : Mapping
        The parsed TOML document.
    controller : ControllerSpec or None
        The ``[controller]`` section (phases, MPC per phase, switches), if present.
    """

    name: str
    model: str
    plant: HybridPlant
    params: ParameterTable
    operator: str
    Ts: float
    h: float
    sensor: Sensor
    source: str
    digest: str
    raw: Mapping[str, Any]
    controller: Any = None


def default_config_path() -> Path:
    """Path of the shipped default config (the nutrunner)."""
    return Path(__file__).resolve().parent / "data" / "nutrunner.toml"


def load_config(path: str | Path | None = None) -> Config:
    """Read and validate a TOML config file (default: the shipped nutrunner config)."""
    path = default_config_path() if path is None else Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(f"config file {str(path)!r} does not exist") from None
    except OSError as exc:
        raise ConfigError(f"config file {str(path)!r} cannot be read: {exc}") from None
    return parse_config(text, str(path))


def parse_config(text: str, source: str = "<string>") -> Config:
    """Validate the TOML document ``text``; see :func:`load_config`."""
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{source}: not valid TOML: {exc}") from None
    digest = hashlib.sha256(json.dumps(raw, sort_keys=True, default=str).encode()).hexdigest()
    _keys(raw, "", required={"plant"}, optional={"name", "description", "sampling", "sensor", "controller"})
    name = raw.get("name", "empc")
    if not isinstance(name, str) or not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]{0,31}", name):
        raise ConfigError(f"name: must be a C identifier of at most 32 characters, got {name!r}")
    if "description" in raw and not isinstance(raw["description"], str):
        raise ConfigError(f"description: must be a string, got {raw['description']!r}")
    plant_raw = _table(raw["plant"], "plant")
    model = plant_raw.get("model")
    if model not in MODELS:
        raise ConfigError(f"plant.model: unknown model {model!r}; choose one of {MODELS}")

    sampling = _table(raw.get("sampling", {}), "sampling")
    _keys(sampling, "sampling", optional={"Ts", "internal_step"})

    if model == "nutrunner":
        plant, params, operator = _nutrunner_plant(plant_raw)
        Ts_default = params.value("Ts")
    else:
        plant, params = _linear_plant(plant_raw)
        operator = ""
        Ts_default = None
    Ts = _positive(sampling.get("Ts", Ts_default), "sampling.Ts")
    h = _positive(sampling.get("internal_step", 5e-6), "sampling.internal_step")
    n_s = Ts / h
    if abs(n_s - round(n_s)) > 1e-6 * n_s or round(n_s) < 1:
        raise ConfigError(f"sampling.internal_step: {h!r} s does not divide sampling.Ts = {Ts!r} s")
    sensor = _sensor(_table(raw.get("sensor", {}), "sensor"), plant, params, model, h)
    if model == "nutrunner":  # keep the parameter table the one source of truth
        params = params.with_values({"Ts": Ts, "delay": sensor.delay}, field="sampling")
    controller = None
    if "controller" in raw:
        from .config_controller import parse_controller
        controller = parse_controller(raw["controller"], model, plant, params, ConfigError)
    return Config(name, model, plant, params, operator, float(Ts), float(h), sensor, source, digest, raw,
                  controller)


# --------------------------------------------------------------------------- helpers

def _table(value: Any, where: str) -> dict:
    if not isinstance(value, dict):
        raise ConfigError(f"{where}: must be a table, got {value!r}")
    return value


def _keys(table: Mapping, where: str, required: set[str] = frozenset(), optional: set[str] = frozenset()) -> None:
    prefix = f"{where}." if where else ""
    for key in table:
        if key not in required and key not in optional:
            allowed = ", ".join(sorted(set(required) | set(optional)))
            raise ConfigError(f"{prefix}{key}: unknown key; allowed here: {allowed}")
    for key in required:
        if key not in table:
            raise ConfigError(f"{prefix}{key}: missing (required)")


def _number(value: Any, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"{where}: must be a number, got {value!r}")
    if not math.isfinite(value):
        raise ConfigError(f"{where}: must be finite, got {value!r}")
    return float(value)


def _positive(value: Any, where: str) -> float:
    if value is None:
        raise ConfigError(f"{where}: missing (required for this model)")
    v = _number(value, where)
    if v <= 0:
        raise ConfigError(f"{where}: must be > 0, got {value!r}")
    return v


def _names(value: Any, where: str) -> tuple[str, ...]:
    if not isinstance(value, list) or not value or not all(isinstance(v, str) for v in value):
        raise ConfigError(f"{where}: must be a non-empty list of names, got {value!r}")
    for v in value:
        if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", v):
            raise ConfigError(f"{where}: {v!r} is not a valid signal name")
    if len(set(value)) != len(value):
        raise ConfigError(f"{where}: duplicate names in {value!r}")
    return tuple(value)


def _matrix(value: Any, shape: tuple[int, int], where: str) -> np.ndarray:
    if isinstance(value, (int, float)) and not isinstance(value, bool) and shape == (1, 1):
        value = [[value]]
    if not isinstance(value, list):
        raise ConfigError(f"{where}: must be a list of rows, got {value!r}")
    if value and not isinstance(value[0], list):
        value = [value] if shape[0] == 1 else [[v] for v in value]
    for r, row in enumerate(value):
        if not isinstance(row, list):
            raise ConfigError(f"{where}[{r}]: must be a row (list), got {row!r}")
        for c, x in enumerate(row):
            if isinstance(x, bool) or not isinstance(x, (int, float)):
                raise ConfigError(f"{where}[{r}][{c}]: must be a number, got {x!r}")
            if not math.isfinite(x):
                raise ConfigError(f"{where}[{r}][{c}]: must be finite, got {x!r}")
    arr = np.array(value, dtype=float) if value else np.zeros((0, 0))
    if arr.shape != shape:
        raise ConfigError(f"{where}: expected shape {shape[0]}x{shape[1]}, got "
                          f"{'x'.join(str(s) for s in arr.shape) if arr.ndim == 2 else 'ragged rows'}")
    return arr


def _vector(value: Any, n: int, where: str) -> np.ndarray:
    if not isinstance(value, list):
        raise ConfigError(f"{where}: must be a list of {n} numbers, got {value!r}")
    if len(value) != n:
        raise ConfigError(f"{where}: expected {n} values, got {len(value)}")
    return np.array([_number(x, f"{where}[{i}]") for i, x in enumerate(value)])


# --------------------------------------------------------------------------- nutrunner

def _nutrunner_plant(raw: dict) -> tuple[HybridPlant, ParameterTable, str]:
    from .models import nutrunner as nr

    _keys(raw, "plant", required={"model"}, optional={"operator", "parameters", "preload_N"})
    overrides = _table(raw.get("parameters", {}), "plant.parameters")
    try:
        params = NUTRUNNER_PARAMETERS.with_values(overrides, field="plant.parameters")
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
    for name in ("J_m", "J_j", "J_tool", "N", "k_t", "beta", "Ts", "l_o", "k_m", "i_max", "encoder_counts"):
        if params.value(name) <= 0:
            raise ConfigError(f"plant.parameters.{name}: must be > 0, got {params.value(name)!r}")
    for name in ("c_m", "c_t", "c_j", "k_j", "J_cable", "J_operator", "k_o_slack", "k_o_stiff", "c_o",
                 "t_react", "delay", "theta_snug", "sigma_i", "sigma_omega", "sigma_T", "sigma_psiddot"):
        if params.value(name) < 0:
            raise ConfigError(f"plant.parameters.{name}: must be ≥ 0, got {params.value(name)!r}")
    operator = raw.get("operator", "slack_then_stiff")
    if operator not in nr.OPERATORS:
        raise ConfigError(f"plant.operator: unknown operator model {operator!r}; choose one of {nr.OPERATORS}")
    preload = _number(raw.get("preload_N", 0.0), "plant.preload_N")
    if preload < 0:
        raise ConfigError(f"plant.preload_N: must be ≥ 0, got {preload!r}")
    if preload and operator != "pretensed":
        raise ConfigError(f"plant.preload_N: only used with operator = 'pretensed', not {operator!r}")
    return nr.build_plant(params, operator, preload), params, operator


# --------------------------------------------------------------------------- linear

_TIMER = re.compile(r"^\s*time_since\(\s*([A-Za-z_][A-Za-z0-9_]*)\s*\)\s*(>=|<=|>|<)\s*(.+)$")
_PHASE_TIMER = re.compile(r"^\s*time_in_phase\s*(>=|<=|>|<)\s*(.+)$")


def _linear_plant(raw: dict) -> tuple[HybridPlant, ParameterTable]:
    _keys(raw, "plant", required={"model", "states", "inputs", "outputs", "modes"},
          optional={"initial_mode", "x0", "units", "parameters", "transitions", "monitors"})
    states = _names(raw["states"], "plant.states")
    inputs = _names(raw["inputs"], "plant.inputs")
    outputs = _names(raw["outputs"], "plant.outputs")
    clash = set(states) & set(inputs) | set(states) & set(outputs) | set(inputs) & set(outputs)
    if clash:
        raise ConfigError(f"plant: signal names used twice across states/inputs/outputs: {sorted(clash)}")
    consts_raw = _table(raw.get("parameters", {}), "plant.parameters")
    consts = {}
    for k, val in consts_raw.items():
        if k in states or k in inputs or k in outputs:
            raise ConfigError(f"plant.parameters.{k}: the name is already a signal")
        consts[k] = _number(val, f"plant.parameters.{k}")
    params = ParameterTable(tuple(Parameter(k, v, "", "user", "config constant") for k, v in consts.items()))
    units = _table(raw.get("units", {}), "plant.units")
    for k, u in units.items():
        if k not in states + inputs + outputs:
            raise ConfigError(f"plant.units.{k}: unknown signal {k!r}")
        if not isinstance(u, str):
            raise ConfigError(f"plant.units.{k}: must be a string, got {u!r}")

    modes_raw = _table(raw["modes"], "plant.modes")
    if not modes_raw:
        raise ConfigError("plant.modes: at least one mode is required")
    modes = []
    m, ny = len(inputs), len(outputs)
    for qname, q in modes_raw.items():
        w = f"plant.modes.{qname}"
        q = _table(q, w)
        _keys(q, w, required={"A", "B", "C"}, optional={"D", "c", "states"})
        qs = _names(q["states"], f"{w}.states") if "states" in q else states
        n = len(qs)
        A = _matrix(q["A"], (n, n), f"{w}.A")
        B = _matrix(q["B"], (n, m), f"{w}.B")
        C = _matrix(q["C"], (ny, n), f"{w}.C")
        D = _matrix(q["D"], (ny, m), f"{w}.D") if "D" in q else np.zeros((ny, m))
        c = _vector(q["c"], n, f"{w}.c") if "c" in q else np.zeros(n)
        modes.append(Mode(qname, qs, A, B, C, D, c))
    byname = {q.name: q for q in modes}
    initial = raw.get("initial_mode", modes[0].name)
    if initial not in byname:
        raise ConfigError(f"plant.initial_mode: unknown mode {initial!r}; known: {', '.join(byname)}")
    x0 = _vector(raw["x0"], byname[initial].n, "plant.x0") if "x0" in raw else np.zeros(byname[initial].n)

    proto = HybridPlant("check", tuple(modes), (), initial, x0, inputs, outputs)
    transitions = []
    trs = raw.get("transitions", [])
    if not isinstance(trs, list):
        raise ConfigError(f"plant.transitions: must be an array of tables, got {trs!r}")
    for i, tr in enumerate(trs):
        w = f"plant.transitions[{i}]"
        tr = _table(tr, w)
        _keys(tr, w, required={"from", "to", "guard"}, optional={"reset", "event", "name"})
        src, dst = tr["from"], tr["to"]
        if src not in byname:
            raise ConfigError(f"{w}.from: unknown mode {src!r}; known: {', '.join(byname)}")
        if dst not in byname:
            raise ConfigError(f"{w}.to: unknown mode {dst!r}; known: {', '.join(byname)}")
        conds = _conditions(tr["guard"], f"{w}.guard", proto, byname[src], consts)
        reset = _table(tr.get("reset", {}), f"{w}.reset")
        for k in reset:
            if k not in byname[dst].state_names:
                raise ConfigError(f"{w}.reset.{k}: {k!r} is not a state of mode {dst!r}")
        R, r = parse_affine_map(reset, f"{w}.reset", byname[src].state_names, byname[dst].state_names, consts)
        event = tr.get("event")
        if event is not None and (not isinstance(event, str) or not re.fullmatch(r"[A-Za-z_]\w*", event)):
            raise ConfigError(f"{w}.event: must be a name, got {event!r}")
        name = tr.get("name", f"{src}->{dst}")
        transitions.append(Transition(src, dst, conds, R, r, event, str(name)))
    monitors = []
    mons = raw.get("monitors", [])
    if not isinstance(mons, list):
        raise ConfigError(f"plant.monitors: must be an array of tables, got {mons!r}")
    for i, mon in enumerate(mons):
        w = f"plant.monitors[{i}]"
        mon = _table(mon, w)
        _keys(mon, w, required={"name", "modes", "condition"}, optional={"message"})
        qn = _names(mon["modes"], f"{w}.modes")
        for qq in qn:
            if qq not in byname:
                raise ConfigError(f"{w}.modes: unknown mode {qq!r}")
        for qq in qn:
            conds = _conditions(mon["condition"], f"{w}.condition", proto, byname[qq], consts)
            if any(isinstance(c, TimerCondition) for c in conds):
                raise ConfigError(f"{w}.condition: timers are not allowed in monitors")
            monitors.append(Monitor(str(mon["name"]), (qq,), conds, str(mon.get("message", ""))))
    try:
        plant = HybridPlant("linear", tuple(modes), tuple(transitions), initial, x0, inputs, outputs,
                            dict(units), tuple(monitors))
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
    return plant, params


def parse_guard(value: Any, where: str, state_names, C, D, output_names, input_names,
                consts: Mapping[str, float], timer: str = "time_since"):
    """Conditions of a guard written as text, in state/input coordinates.

    ``value`` is an inequality or a list of them (all must hold), each linear in the states,
    the outputs (rewritten through ``y = Cx + Du``) and the inputs, or a timer:
    ``time_since(EVENT) op T`` (``timer = "time_since"``) or ``time_in_phase op T``
    (``timer = "time_in_phase"``, recorded as the event ``"phase"``).
    """
    texts = [value] if isinstance(value, str) else value
    if not isinstance(texts, list) or not texts or not all(isinstance(t, str) for t in texts):
        raise ConfigError(f"{where}: must be an inequality string or a list of them, got {value!r}")
    names = tuple(state_names) + tuple(output_names) + tuple(input_names)
    C, D = np.asarray(C, float), np.asarray(D, float)
    out = []
    for j, text in enumerate(texts):
        wj = f"{where}[{j}]" if len(texts) > 1 else where
        mt = _TIMER.match(text) if timer == "time_since" else _PHASE_TIMER.match(text)
        if mt:
            event, op, rhs = (mt.group(1), mt.group(2), mt.group(3)) if timer == "time_since" \
                else ("phase", mt.group(1), mt.group(2))
            try:
                dur = parse_affine(rhs, (), consts, wj)
            except ValueError as exc:
                raise ConfigError(str(exc)) from None
            out.append(TimerCondition(event, op, dur.const, text))
            continue
        try:
            form, op = parse_inequality(text, names, consts, wj)
        except ValueError as exc:
            raise ConfigError(str(exc)) from None
        wy = form.vector(output_names)
        out.append(LinearCondition(form.vector(state_names) + C.T @ wy, form.vector(input_names) + D.T @ wy,
                                   op, -form.const, text))
    return tuple(out)


def parse_affine_map(exprs: Mapping[str, Any], where: str, source_names, target_names,
                     consts: Mapping[str, float], keep_missing: bool = True):
    """``(R, r)`` of ``target = R·source + r`` from per-target affine expressions.

    Targets not named keep the source state of the same name (or 0 when ``keep_missing``;
    otherwise a missing target that is not a source state is an error).
    """
    R = np.zeros((len(target_names), len(source_names)))
    r = np.zeros(len(target_names))
    for name in exprs:
        if name not in target_names:
            raise ConfigError(f"{where}.{name}: {name!r} is not one of {', '.join(target_names)}")
    for k, name in enumerate(target_names):
        if name in exprs:
            text = exprs[name]
            if isinstance(text, (int, float)) and not isinstance(text, bool):
                text = repr(float(text))
            try:
                aff = parse_affine(text, source_names, consts, f"{where}.{name}")
            except ValueError as exc:
                raise ConfigError(str(exc)) from None
            R[k], r[k] = aff.vector(source_names), aff.const
        elif name in source_names:
            R[k, list(source_names).index(name)] = 1.0
        elif not keep_missing:
            raise ConfigError(f"{where}.{name}: {name!r} has no value (name it)")
    return R, r


def _conditions(value: Any, where: str, plant: HybridPlant, mode: Mode, consts: Mapping[str, float]):
    return parse_guard(value, where, mode.state_names, mode.C, mode.D, plant.output_names,
                       plant.input_names, consts)


# --------------------------------------------------------------------------- sensor

def _sensor(raw: dict, plant: HybridPlant, params: ParameterTable, model: str, h: float) -> Sensor:
    _keys(raw, "sensor", optional={"outputs", "delay", "noise_std", "quantum"})
    outputs = _names(raw["outputs"], "sensor.outputs") if "outputs" in raw else plant.output_names
    for o in outputs:
        if o not in plant.output_names:
            raise ConfigError(f"sensor.outputs: unknown output {o!r}; plant outputs: {', '.join(plant.output_names)}")
    if model == "nutrunner":
        from .models import nutrunner as nr
        base = nr.sensor(params, outputs)
        std0, q0, delay0 = dict(zip(outputs, base.noise_std)), dict(zip(outputs, base.quantum)), base.delay
    else:
        std0, q0, delay0 = {o: 0.0 for o in outputs}, {o: 0.0 for o in outputs}, 0.0
    delay = _number(raw.get("delay", delay0), "sensor.delay")
    if delay < 0:
        raise ConfigError(f"sensor.delay: must be ≥ 0, got {delay!r}")
    steps = delay / h
    if abs(steps - round(steps)) > 1e-6 * max(1.0, steps):
        raise ConfigError(f"sensor.delay: {delay!r} s is not a whole number of internal steps ({h!r} s)")
    for key, base in (("noise_std", std0), ("quantum", q0)):
        tab = _table(raw.get(key, {}), f"sensor.{key}")
        for o, val in tab.items():
            if o not in outputs:
                raise ConfigError(f"sensor.{key}.{o}: {o!r} is not a measured output ({', '.join(outputs)})")
            x = _number(val, f"sensor.{key}.{o}")
            if x < 0:
                raise ConfigError(f"sensor.{key}.{o}: must be ≥ 0, got {val!r}")
            base[o] = x
    return Sensor(outputs, delay, tuple(std0[o] for o in outputs), tuple(q0[o] for o in outputs))
