r"""The linear hybrid plant written in the config (``plant.model = "linear"``).

Modes with continuous :math:`\dot x = A_q x + B_q u + c_q`, :math:`y = C_q x + D_q u`,
transitions with guards and resets as text, monitors (README, config reference). A controller
phase's design model is a plant mode (``model = "<mode>"``, linear: :math:`c_q = 0`). The model
knows no observer defaults: every phase gives ``observer.Qw`` and ``observer.x_range`` and the
sensor gives ``sensor.range`` (the valid measurement range per output), or the config is
refused naming the missing key.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from typing import Any

import numpy as np

from ..configtext import (ConfigError, _keys, _matrix, _names, _number, _table, _vector,
                          parse_affine_map, parse_guard)
from ..hybrid import HybridPlant, Mode, Monitor, TimerCondition, Transition
from ..params import Parameter, ParameterTable
from .base import ParsedPlant, PlantModel

__all__ = ["LinearHybridModel", "MODEL"]


class LinearHybridModel(PlantModel):
    """The config's own linear hybrid plant."""

    name = "linear"
    description = "linear hybrid plant written in the config (modes, guards, resets)"

    def parse_plant(self, raw, error=ConfigError) -> ParsedPlant:
        try:
            plant, params = _linear_plant(raw)
        except ConfigError as exc:
            raise error(str(exc)) from None
        return ParsedPlant(plant, params, "", None)

    def design_model(self, plant, params, model, variant, where):
        if model not in plant.mode_names:
            raise ValueError(f"{where}.model: unknown plant mode {model!r}; modes: {', '.join(plant.mode_names)}")
        q = plant.mode(model)
        if q.e is not None and np.any(q.e):
            raise ValueError(f"{where}.model: mode {model!r} has an output offset e ≠ 0; the observer "
                             f"has no output offset term (an affine drift c is supported)")
        return q.A, q.B, q.C, q.D, q.state_names

    def design_drift(self, plant, params, model, variant, where):
        """The mode's affine drift ``c`` (``None`` when it is zero)."""
        self.design_model(plant, params, model, variant, where)  # the same checks
        c = np.asarray(plant.mode(model).c, float)
        return c if c.any() else None


def _linear_plant(raw: Mapping) -> tuple[HybridPlant, ParameterTable]:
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



def _conditions(value: Any, where: str, plant: HybridPlant, mode: Mode, consts: Mapping[str, float]):
    return parse_guard(value, where, mode.state_names, mode.C, mode.D, plant.output_names,
                       plant.input_names, consts)




MODEL = LinearHybridModel()
