"""The nutrunner as an :class:`empc.models.base.PlantModel` (``plant.model = "nutrunner"``).

The ``[plant]`` table takes ``operator``, ``parameters`` (overrides of
:data:`~empc.models.nutrunner.params.NUTRUNNER_PARAMETERS`) and ``preload_N``; the phase design
models are ``R``/``T``/``S`` with an operator variant ``slack``/``stiff`` (model doc §3); the
sensor, observer and scenario defaults come from the parameter table.
"""

from __future__ import annotations

from collections.abc import Mapping

from ...configtext import ConfigError, _keys, _number, _table
from ...hybrid import HybridPlant
from ...params import ParameterTable
from ..base import ObserverDefaults, ParsedPlant, PlantModel, SensorDefaults
from . import observer as on
from . import plant as nr
from .params import NUTRUNNER_PARAMETERS

__all__ = ["NutrunnerModel", "MODEL"]


class NutrunnerModel(PlantModel):
    """The hand-held nutrunner of ``/work/shared/docs/nutrunner-model.md``."""

    name = "nutrunner"
    description = "hand-held nutrunner: motor, transmission, joint, operator (model doc)"
    default_variant = "slack"
    default_scenario = "two_step_stiff"

    def parse_plant(self, raw, error=ConfigError) -> ParsedPlant:
        try:
            plant, params, operator = _nutrunner_plant(raw)
        except ConfigError as exc:
            raise error(str(exc)) from None
        return ParsedPlant(plant, params, operator, params.value("Ts"))

    def sampled_params(self, params, Ts, delay):
        # the parameter table stays the one source of truth for Ts and the delay
        return params.with_values({"Ts": Ts, "delay": delay}, field="sampling")

    def sensor_defaults(self, plant, params, outputs):
        base = nr.sensor(params, outputs)
        ms = on.nutrunner_measurement(params)
        rng = {o: (ms.lo[ms.names.index(o)], ms.hi[ms.names.index(o)]) for o in outputs}
        return SensorDefaults(dict(zip(outputs, base.noise_std)), dict(zip(outputs, base.quantum)),
                              base.delay, rng)

    def design_model(self, plant, params, model, variant, where):
        if model not in ("R", "T", "S"):
            raise ValueError(f"{where}.model: nutrunner design models are 'R', 'T', 'S'; got {model!r}")
        if variant not in ("slack", "stiff"):
            raise ValueError(f"{where}.operator: must be 'slack' or 'stiff', got {variant!r}")
        return nr.design_matrices(params, model, variant)

    def observer_defaults(self, params, model, variant):
        xr = on.NUTRUNNER_S_RANGE if model == "S" else on.NUTRUNNER_X_RANGE
        return ObserverDefaults(tuple(on.default_qw(model)), tuple(xr), on.operating_boxes(params)[model])

    def state_source(self, params):
        return lambda s: nr.absolute_state(s, params)

    # ------------------------------------------------------------------ additions
    def scenarios(self):
        from .scenarios import SCENARIOS
        return {k: sc.description for k, sc in SCENARIOS.items()}

    def run_scenario(self, cfg, name, seed=0):
        from .scenarios import run_scenario
        return run_scenario(cfg, name, seed=seed)

    def describe_run(self, result):
        return (f"k_j = {result.params.value('k_j'):g} Nm/rad, operator {result.scenario.operator}"
                + (f", preload {result.preload_N:.2f} N" if result.preload_N else ""))

    def metric_units(self):
        from .metrics import METRIC_UNITS
        return METRIC_UNITS

    def plot_run(self, trajectory, path, title, params):
        from .plots import plot_nutrunner_run
        plot_nutrunner_run(trajectory, path, title, params.value("N"))

    def bench_scenarios(self, cfg, res, ctl, quick=False):
        from .bench import record_scenarios
        return record_scenarios(cfg, res, ctl, quick)

    def joint_classes(self):
        from .capability import joint_classes
        return joint_classes()

    def run_capability(self, cfg, targets, runs, seed, progress=None):
        from .capability import run_capability
        return run_capability(cfg, targets, runs, seed, progress=progress)

    def run_report(self, cfg, res, seeds, robust_seeds, workdir, capability=None):
        from .campaign import run_campaign
        from .report import check_capability_doc, markdown_tables, write_report

        if capability is not None:
            check_capability_doc(capability)
        camp = run_campaign(cfg, res, seeds=seeds, robust_seeds=robust_seeds, workdir=workdir)
        if capability is not None:
            camp.extra["capability"] = capability
        return (camp, lambda bench: markdown_tables(camp, res.description, bench),
                lambda out, bench, title: write_report(out, camp, res.description, cfg.params.value("N"),
                                                       bench, title))


def _nutrunner_plant(raw: Mapping) -> tuple[HybridPlant, ParameterTable, str]:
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


MODEL = NutrunnerModel()
