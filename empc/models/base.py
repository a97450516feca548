"""The plant-model interface: what the general pipeline asks of a plant.

A config's ``[plant]`` table names its model (``model = "..."``); :mod:`empc.models` maps the
name to a :class:`PlantModel` object. The pipeline (config, controller section, build,
CLI) talks to the plant only through this interface, so a user's own model — registered from
Python with :func:`empc.models.register` — is a first-class plant.

The interface, with the maths each method answers:

* :meth:`PlantModel.parse_plant` — the ``[plant]`` table :math:`\\to` a hybrid plant
  :math:`\\dot x = A_q x + B_q u + c_q`, :math:`y = C_q x + D_q u`, with guards and resets
  (:class:`empc.hybrid.HybridPlant`), its parameter table and the default sample time;
* :meth:`PlantModel.sampled_params` — the parameter table once ``Ts`` and the sensor delay are
  known (a model whose table carries them keeps one source of truth);
* :meth:`PlantModel.sensor_defaults` — per measured output the noise :math:`\\sigma`, the
  quantum, the delay and (if the model knows them) the valid measurement range
  :math:`[y_{lo}, y_{hi}]` the observer accepts;
* :meth:`PlantModel.design_model` — the continuous design model :math:`(A, B, C, D)` of a
  controller phase, named by the phase's ``model`` key and a model variant;
* :meth:`PlantModel.observer_defaults` — the observer's process noise :math:`Q_w`
  (diagonal, per sample), the fixed-point state ranges :math:`|x_i| < r_i` and the operating
  box of a phase, when the config leaves them out (``None``: the config must give them);
* :meth:`PlantModel.state_source` — the full-state map ``sample -> x`` for the Python
  reference controller;
* optional additions (``scenarios``, ``run_scenario``, ``metric_units``, ``plot_run``,
  ``run_report``, ``joint_classes``, ``run_capability``): a model that has none of them gives
  ``None``/``{}``/``()`` and the commands that need them refuse it with a clear error.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["PlantModel", "ParsedPlant", "SensorDefaults", "ObserverDefaults"]


@dataclass(frozen=True)
class ParsedPlant:
    """What :meth:`PlantModel.parse_plant` returns.

    Attributes
    ----------
    plant : empc.hybrid.HybridPlant
    params : empc.params.ParameterTable
        Every named constant a config expression may use.
    variant : str
        The model's variant (e.g. an operator model), ``""`` if it has none.
    Ts : float or None
        Default controller sample time [s] (``None``: ``sampling.Ts`` is required).
    """

    plant: Any
    params: Any
    variant: str = ""
    Ts: float | None = None


@dataclass(frozen=True)
class SensorDefaults:
    """Per-output defaults of the ``[sensor]`` table.

    ``noise_std``, ``quantum`` and ``range`` map an output name to its value; an output
    missing from ``range`` has no default range (the config must give ``sensor.range``).
    """

    noise_std: Mapping[str, float]
    quantum: Mapping[str, float]
    delay: float
    range: Mapping[str, tuple[float, float]]


@dataclass(frozen=True)
class ObserverDefaults:
    """A phase's observer defaults (``None``: the config must give the key)."""

    Qw: tuple[float, ...] | None = None
    x_range: tuple[float, ...] | None = None
    operating_box: np.ndarray | None = None


class PlantModel:
    """Base class of a plant model; subclass it and override what the model knows.

    Attributes
    ----------
    name : str
        The ``plant.model`` value that selects it.
    description : str
        One line for listings.
    default_variant : str
        Value of a phase's ``operator`` key when the config omits it.
    """

    name: str = ""
    description: str = ""
    default_variant: str = ""

    # ------------------------------------------------------------------ config
    def parse_plant(self, raw: Mapping[str, Any], error: type[Exception]) -> ParsedPlant:
        """Validate the ``[plant]`` table; raise ``error`` naming the field and the value."""
        raise NotImplementedError

    def sampled_params(self, params, Ts: float, delay: float):
        """The parameter table once ``Ts`` and the sensor delay are known (default: unchanged)."""
        return params

    def sensor_defaults(self, plant, params, outputs: tuple[str, ...]) -> SensorDefaults:
        """Noise, quantum, delay and range defaults of the measured ``outputs``
        (default: noiseless, unquantised, no delay, no range)."""
        return SensorDefaults({o: 0.0 for o in outputs}, {o: 0.0 for o in outputs}, 0.0, {})

    # ------------------------------------------------------------------ controller
    def design_model(self, plant, params, model: str, variant: str, where: str):
        """Continuous ``(A, B, C, D, state_names)`` of the phase design model ``model``.

        Raises ``ValueError`` naming ``where`` for an unknown model or variant.
        """
        raise NotImplementedError

    def design_drift(self, plant, params, model: str, variant: str, where: str):
        """The affine drift :math:`c` of the design model (:math:`\\dot x = Ax + Bu + c`),
        a vector of the design model's states, or ``None`` for a linear design model
        (the default). The MPC's prediction, its steady-state target and the observer use it.
        """
        return None

    def observer_defaults(self, params, model: str, variant: str) -> ObserverDefaults:
        """``Qw``, ``x_range`` and operating box of a phase on design model ``model``
        (default: none, the config must give ``observer.Qw`` and ``observer.x_range``)."""
        return ObserverDefaults()

    def state_source(self, params) -> Callable | None:
        """``sample -> x`` for the Python reference controller (``None``: the plant state)."""
        return None

    # ------------------------------------------------------------------ optional additions
    def scenarios(self) -> Mapping[str, str]:
        """Named closed-loop scenarios (name -> description); ``{}`` when the model has none."""
        return {}

    default_scenario: str | None = None

    def run_scenario(self, cfg, name: str, seed: int = 0):
        """Run scenario ``name``: an object with ``scenario`` (``.description``, ``.operator``),
        ``params``, ``trajectory``, ``metrics`` (dict) and ``preload_N``."""
        raise ValueError(f"plant.model = {self.name!r}: this model has no scenarios")

    def describe_run(self, result) -> str:
        """One line on the plant of a :meth:`run_scenario` result for ``empc simulate``'s header
        (``""``: nothing to add)."""
        return ""

    def metric_units(self) -> Mapping[str, str]:
        """Units of the metrics :meth:`run_scenario` reports."""
        return {}

    def plot_run(self, trajectory, path, title: str, params) -> None:
        """Plot one run to ``path`` (PNG)."""
        raise ValueError(f"plant.model = {self.name!r}: this model has no run plot")

    def joint_classes(self) -> tuple:
        """Named load classes of a capability test (``empc capability``); ``()`` when none."""
        return ()

    def run_capability(self, cfg, targets, runs: int, seed: int, progress=None):
        """The capability test of ``cfg``'s controller: an object with ``to_json()``."""
        raise ValueError(f"plant.model = {self.name!r}: empc capability has no test for this model")

    def run_report(self, cfg, res, seeds: int, robust_seeds: int, workdir, capability=None):
        """The model's evaluation campaign of a built controller, for ``empc report``:
        ``(campaign, markdown_tables(bench) -> str, write_report(out, bench, title))``;
        ``capability`` is an ``empc capability`` JSON document whose table the report shows."""
        raise ValueError(f"plant.model = {self.name!r}: empc report has no campaign for this model")

    def bench_scenarios(self, cfg, res, ctl, quick: bool = False):
        """Closed-loop runs of the compiled controller ``ctl`` recorded for ``empc bench``: a list of
        :class:`empc.bench.recording.Recording` (readings, outputs, phases and θ of every sample)."""
        raise ValueError(f"plant.model = {self.name!r}: empc bench has no closed-loop scenarios for this model")

    def provides(self, name: str) -> bool:
        """Whether this model overrides the optional addition ``name`` (e.g. ``"run_report"``,
        ``"bench_scenarios"``): checked by the commands before they build anything."""
        return getattr(type(self), name) is not getattr(PlantModel, name)
