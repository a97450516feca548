"""Which plant models have bench scenarios, and recording them (the interface the bench calls).

A provider is a module with ``record_scenarios(cfg, res, ctl, quick) -> list[Recording]``:
closed-loop runs of the compiled controller ``ctl`` on the model's plant, keeping the
readings, outputs, phases and θ of every sample (:class:`~empc.bench.recording.Recording`).
"""

from __future__ import annotations

import importlib

from .recording import Recording

__all__ = ["PROVIDERS", "scenarios_supported", "record_scenarios"]

#: ``plant.model`` -> module (relative to this package) that records its bench scenarios
PROVIDERS = {"nutrunner": ".nutrunner"}


def scenarios_supported(cfg) -> None:
    """Raise :class:`ValueError` naming ``plant.model`` when no provider records its scenarios."""
    if cfg.model not in PROVIDERS:
        raise ValueError(f"plant.model = {cfg.model!r}: empc bench has closed-loop scenarios for "
                         f"{', '.join(repr(k) for k in PROVIDERS)} only")


def record_scenarios(cfg, res, ctl, quick: bool = False) -> list[Recording]:
    """Record the bench scenarios of ``cfg``'s plant model with the compiled controller ``ctl``."""
    scenarios_supported(cfg)
    return importlib.import_module(PROVIDERS[cfg.model], __package__).record_scenarios(cfg, res, ctl, quick)
