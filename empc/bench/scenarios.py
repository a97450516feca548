"""Recording the bench scenarios of a config's plant model (the interface the bench calls).

A plant model provides :meth:`empc.models.base.PlantModel.bench_scenarios`: closed-loop runs of
the compiled controller ``ctl`` on the model's plant, keeping the readings, outputs, phases and
θ of every sample (:class:`~empc.bench.recording.Recording`).
"""

from __future__ import annotations

from .recording import Recording

__all__ = ["scenarios_supported", "record_scenarios"]


def scenarios_supported(cfg) -> None:
    """Raise :class:`ValueError` naming ``plant.model`` when its model records no bench scenarios."""
    if not cfg.plant_model.provides("bench_scenarios"):
        raise ValueError(f"plant.model = {cfg.model!r}: empc bench has no closed-loop scenarios for this "
                         f"plant model (a PlantModel provides them with bench_scenarios())")


def record_scenarios(cfg, res, ctl, quick: bool = False) -> list[Recording]:
    """Record the bench scenarios of ``cfg``'s plant model with the compiled controller ``ctl``."""
    scenarios_supported(cfg)
    return cfg.plant_model.bench_scenarios(cfg, res, ctl, quick)
