"""TOML configuration: a user's hybrid plant, sampling and sensors, validated.

``plant.model`` names a plant model of the registry (:mod:`empc.models`): the linear hybrid
plant written in the config (``model = "linear"``: modes with continuous ``A, B, C, D``,
transitions with guards and resets as text), a built-in model with a parameter table, or a
model the user registered from Python. The model parses the rest of ``[plant]`` and gives the
sensor defaults; this module reads the common tables. See the README's config reference for
every key. Validation fails on the first problem with a
:class:`ConfigError` whose message names the field and the bad value; unknown keys are
errors, so a typo never passes silently.
"""

from __future__ import annotations

import hashlib
import json
import re
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any


from . import models as _models
from .config_controller import parse_controller
from .configtext import (ConfigError, _keys, _names, _number, _positive, _table, parse_affine_map,
                         parse_guard)
from .hybrid import HybridPlant
from .params import ParameterTable
from .sim import Sensor

__all__ = ["ConfigError", "Config", "load_config", "parse_config", "parse_config_mapping",
           "default_config_path",
           "parse_guard", "parse_affine_map"]


@dataclass(frozen=True)
class Config:
    """A validated configuration.

    Attributes
    ----------
    name : str
        Name of the project (prefix of generated C symbols).
    model : str
        Name of the plant model (:func:`empc.models.get_model`; :attr:`plant_model` is it).
    plant : HybridPlant
        The plant.
    params : ParameterTable
        Parameter table (the built-in model's with overrides, or the user's constants).
    operator : str
        The plant model's variant (e.g. an operator model; ``""`` if it has none).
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
    sensor_range : tuple of (lo, hi) or None
        Valid measurement range of each sensor output (``sensor.range`` or the model's
        default); ``None`` when neither gives every output (a config with a controller
        must have it).
    scenarios : tuple of empc.scenario.ScenarioSpec
        The ``[[scenarios]]`` of the config (``()`` when none: ``empc simulate`` then runs
        :func:`empc.scenario.default_scenario`).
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
    sensor_range: tuple[tuple[float, float], ...] | None = None
    scenarios: tuple = ()

    @property
    def plant_model(self) -> _models.PlantModel:
        """The :class:`empc.models.base.PlantModel` named by ``plant.model``."""
        return _models.get_model(self.model)


def default_config_path() -> Path:
    """Path of the shipped default config (the reference model's)."""
    return _models.default_config_path()


def load_config(path: str | Path | None = None) -> Config:
    """Read and validate a TOML config file (default: the shipped reference config)."""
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
    return parse_config_mapping(raw, source)


def parse_config_mapping(raw: Mapping[str, Any], source: str = "<mapping>") -> Config:
    """Validate an already parsed TOML document ``raw`` (e.g. a config's ``raw`` with a
    parameter overridden); see :func:`load_config`."""
    digest = hashlib.sha256(json.dumps(raw, sort_keys=True, default=str).encode()).hexdigest()
    _keys(raw, "", required={"plant"}, optional={"name", "description", "sampling", "sensor", "controller",
                                                 "scenarios"})
    name = raw.get("name", "empc")
    if not isinstance(name, str) or not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]{0,31}", name):
        raise ConfigError(f"name: must be a C identifier of at most 32 characters, got {name!r}")
    if "description" in raw and not isinstance(raw["description"], str):
        raise ConfigError(f"description: must be a string, got {raw['description']!r}")
    plant_raw = _table(raw["plant"], "plant")
    model = plant_raw.get("model")
    try:
        pm = _models.get_model(model)
    except (KeyError, TypeError):
        raise ConfigError(f"plant.model: unknown model {model!r}; choose one of {_models.model_names()}") from None

    sampling = _table(raw.get("sampling", {}), "sampling")
    _keys(sampling, "sampling", optional={"Ts", "internal_step"})

    parsed = pm.parse_plant(plant_raw, ConfigError)
    plant, params, operator = parsed.plant, parsed.params, parsed.variant
    Ts = _positive(sampling.get("Ts", parsed.Ts), "sampling.Ts")
    h = _positive(sampling.get("internal_step", 5e-6), "sampling.internal_step")
    n_s = Ts / h
    if abs(n_s - round(n_s)) > 1e-6 * n_s or round(n_s) < 1:
        raise ConfigError(f"sampling.internal_step: {h!r} s does not divide sampling.Ts = {Ts!r} s")
    sensor, ranges = _sensor(_table(raw.get("sensor", {}), "sensor"), plant, params, pm, h)
    params = pm.sampled_params(params, Ts, sensor.delay)
    controller = None
    if "controller" in raw:
        controller = parse_controller(raw["controller"], pm, plant, params, ConfigError)
        missing = [o for o in sensor.outputs if o not in ranges]
        if missing:
            raise ConfigError(f"sensor.range.{missing[0]}: missing (the observer's valid measurement range "
                              f"[lo, hi] of output {missing[0]!r}; plant.model = {model!r} has no default)")
    sensor_range = tuple(ranges[o] for o in sensor.outputs) if all(o in ranges for o in sensor.outputs) else None
    scenarios = ()
    if "scenarios" in raw:
        from .scenario_spec import parse_scenarios
        scenarios = parse_scenarios(raw["scenarios"], plant, sensor, controller, float(h))
    return Config(name, model, plant, params, operator, float(Ts), float(h), sensor, source, digest, raw,
                  controller, sensor_range, scenarios)


# --------------------------------------------------------------------------- sensor

def _sensor(raw: dict, plant: HybridPlant, params: ParameterTable, pm, h: float):
    """``(Sensor, {output: (lo, hi)})`` of the ``[sensor]`` table over the model's defaults."""
    _keys(raw, "sensor", optional={"outputs", "delay", "noise_std", "quantum", "range"})
    outputs = _names(raw["outputs"], "sensor.outputs") if "outputs" in raw else plant.output_names
    for o in outputs:
        if o not in plant.output_names:
            raise ConfigError(f"sensor.outputs: unknown output {o!r}; plant outputs: {', '.join(plant.output_names)}")
    try:
        base = pm.sensor_defaults(plant, params, outputs)
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
    std0, q0, delay0 = dict(base.noise_std), dict(base.quantum), float(base.delay)
    ranges = {o: tuple(map(float, base.range[o])) for o in outputs if o in base.range}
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
    rtab = _table(raw.get("range", {}), "sensor.range")
    for o, val in rtab.items():
        w = f"sensor.range.{o}"
        if o not in outputs:
            raise ConfigError(f"{w}: {o!r} is not a measured output ({', '.join(outputs)})")
        if not isinstance(val, list) or len(val) != 2:
            raise ConfigError(f"{w}: must be [lo, hi], got {val!r}")
        lo, hi = _number(val[0], f"{w}[0]"), _number(val[1], f"{w}[1]")
        if not lo < hi:
            raise ConfigError(f"{w}: needs lo < hi, got {val!r}")
        ranges[o] = (lo, hi)
    return (Sensor(outputs, delay, tuple(std0[o] for o in outputs), tuple(q0[o] for o in outputs)),
            ranges)
