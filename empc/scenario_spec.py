"""Closed-loop scenarios as the config gives them (``[[scenarios]]``): the frozen specs and
their validation (the runner and the metrics: :mod:`empc.scenario`).

A profile is a list of events ``{at, step}`` (the value jumps to ``step`` at ``at`` s) and
``{at, ramp, over}`` (the value goes linearly to ``ramp`` over ``over`` s from ``at``), in
increasing ``at``; before the first event the value is the base: the phase's configured
reference (``controller.phases.NAME.references``), 0 for a disturbance.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from .configtext import ConfigError, _keys, _number, _positive, _table

__all__ = ["Profile", "ScenarioSpec", "parse_scenarios", "default_scenario", "DEFAULT_SAMPLES"]

#: Samples of the default scenario.
DEFAULT_SAMPLES = 200


@dataclass(frozen=True)
class Profile:
    """A piecewise-linear signal: events ``(kind, at, value, over)``, ``kind`` in
    ``{"step", "ramp"}`` (``over`` = 0 for a step), in increasing ``at``."""

    events: tuple[tuple[str, float, float, float], ...] = ()

    def value(self, t: float, base: float) -> float:
        """The value at ``t`` (``base`` before the first event)."""
        v = base
        for kind, at, val, over in self.events:
            if t < at:
                break
            if kind == "step" or t >= at + over:
                v = val
            else:
                v = v + (val - v) * (t - at) / over
                break
        return float(v)

    def values(self, t: np.ndarray, base: float) -> np.ndarray:
        return np.array([self.value(float(s), base) for s in np.ravel(t)])

    @property
    def starts(self) -> tuple[float, ...]:
        return tuple(e[1] for e in self.events)


def _profile(raw: Any, where: str) -> Profile:
    if not isinstance(raw, list):
        raise ConfigError(f"{where}: must be a list of {{at, step}} or {{at, ramp, over}} tables, got {raw!r}")
    events, last = [], -math.inf
    for k, ev in enumerate(raw):
        w = f"{where}[{k}]"
        ev = _table(ev, w)
        if "step" in ev:
            _keys(ev, w, required={"at", "step"})
            kind, val, over = "step", _number(ev["step"], f"{w}.step"), 0.0
        elif "ramp" in ev:
            _keys(ev, w, required={"at", "ramp", "over"})
            kind, val, over = "ramp", _number(ev["ramp"], f"{w}.ramp"), _positive(ev["over"], f"{w}.over")
        else:
            raise ConfigError(f"{w}: needs 'step' (a jump) or 'ramp' with 'over' (a ramp), got keys {sorted(ev)}")
        at = _number(ev["at"], f"{w}.at")
        if at < 0:
            raise ConfigError(f"{w}.at: must be ≥ 0, got {at!r}")
        if at < last:
            raise ConfigError(f"{w}.at: {at!r} s is before the previous event's end ({last!r} s)")
        last = at + over
        events.append((kind, at, val, over))
    return Profile(tuple(events))


@dataclass(frozen=True)
class ScenarioSpec:
    """One closed-loop scenario (see the module docstring).

    ``x0``/``mode`` ``None``: the plant's; ``noise_std``/``delay`` ``None``: the config's
    sensor; ``references``, ``input_disturbance``, ``output_disturbance``: ``(name, Profile)``.
    """

    name: str
    duration: float
    x0: tuple[float, ...] | None = None
    mode: str | None = None
    references: tuple[tuple[str, Profile], ...] = ()
    input_disturbance: tuple[tuple[str, Profile], ...] = ()
    output_disturbance: tuple[tuple[str, Profile], ...] = ()
    noise_std: tuple[float, ...] | None = None
    delay: float | None = None
    seed: int = 0
    description: str = ""


_SCENARIO_KEYS = {"name", "description", "duration", "x0", "mode", "references", "input_disturbance",
                  "output_disturbance", "noise_std", "delay", "seed"}


def parse_scenarios(raw: Any, plant, sensor, controller, h: float) -> tuple[ScenarioSpec, ...]:
    """Validate the ``[[scenarios]]`` array; ``ConfigError`` naming the field otherwise."""
    if not isinstance(raw, list):
        raise ConfigError(f"scenarios: must be an array of tables ([[scenarios]]), got {raw!r}")
    refs = sorted({r.name for p in controller.phases for r in p.mpc.references}) if controller else []
    out, seen = [], set()
    for k, sc in enumerate(raw):
        w = f"scenarios[{k}]"
        sc = _table(sc, w)
        _keys(sc, w, required={"name", "duration"}, optional=_SCENARIO_KEYS)
        name = sc["name"]
        if not isinstance(name, str) or not name or name == "list":
            raise ConfigError(f"{w}.name: must be a non-empty string other than 'list', got {name!r}")
        if name in seen:
            raise ConfigError(f"{w}.name: duplicate scenario {name!r}")
        seen.add(name)
        w = f"scenarios.{name}"
        duration = _positive(sc["duration"], f"{w}.duration")
        mode = sc.get("mode")
        if mode is not None and mode not in plant.mode_names:
            raise ConfigError(f"{w}.mode: unknown plant mode {mode!r}; modes: {', '.join(plant.mode_names)}")
        x0 = None
        if "x0" in sc:
            n = plant.mode(mode or plant.initial_mode).n
            v = sc["x0"]
            if not isinstance(v, list) or len(v) != n:
                raise ConfigError(f"{w}.x0: expected {n} values (the states of mode "
                                  f"{mode or plant.initial_mode!r}), got {v!r}")
            x0 = tuple(_number(x, f"{w}.x0[{i}]") for i, x in enumerate(v))

        def profiles(key, known, what):
            t = _table(sc.get(key, {}), f"{w}.{key}")
            res = []
            for nm, pr in t.items():
                if nm not in known:
                    raise ConfigError(f"{w}.{key}.{nm}: not {what}; known: {', '.join(known) or 'none'}")
                res.append((nm, _profile(pr, f"{w}.{key}.{nm}")))
            return tuple(res)

        references = profiles("references", refs, "a reference parameter of the controller")
        d_in = profiles("input_disturbance", list(plant.input_names), "a plant input")
        d_out = profiles("output_disturbance", list(sensor.outputs), "a measured output")
        noise = None
        if "noise_std" in sc:
            t = _table(sc["noise_std"], f"{w}.noise_std")
            nd = dict(zip(sensor.outputs, sensor.noise_std))
            for o, s in t.items():
                if o not in nd:
                    raise ConfigError(f"{w}.noise_std.{o}: not a measured output; measured: {', '.join(sensor.outputs)}")
                s = _number(s, f"{w}.noise_std.{o}")
                if s < 0:
                    raise ConfigError(f"{w}.noise_std.{o}: must be ≥ 0, got {s!r}")
                nd[o] = s
            noise = tuple(nd[o] for o in sensor.outputs)
        delay = None
        if "delay" in sc:
            delay = _number(sc["delay"], f"{w}.delay")
            steps = delay / h
            if delay < 0 or abs(steps - round(steps)) > 1e-6 * max(1.0, steps):
                raise ConfigError(f"{w}.delay: {delay!r} s is not a whole number ≥ 0 of internal steps ({h!r} s)")
        seed = sc.get("seed", 0)
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise ConfigError(f"{w}.seed: must be an integer ≥ 0, got {seed!r}")
        desc = sc.get("description", "")
        if not isinstance(desc, str):
            raise ConfigError(f"{w}.description: must be a string, got {desc!r}")
        out.append(ScenarioSpec(name, duration, x0, mode, references, d_in, d_out, noise, delay, seed, desc))
    return tuple(out)


def default_scenario(cfg) -> ScenarioSpec:
    """The scenario run when the config has none: :data:`DEFAULT_SAMPLES` samples from the
    plant's initial state and mode, the configured references, the config's sensor."""
    return ScenarioSpec("default", DEFAULT_SAMPLES * cfg.Ts,
                        description=f"{DEFAULT_SAMPLES} samples from the plant's x0 in mode "
                                    f"{cfg.plant.initial_mode!r}, configured references, config sensor")
