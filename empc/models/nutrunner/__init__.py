"""The nutrunner, empc's reference plant, as one plug-in (``plant.model = "nutrunner"``).

* :mod:`.params` — the parameter table (model doc §2);
* :mod:`.plant` — the hybrid plant, design models R/T/S, sensor set;
* :mod:`.mpc` — MPC specs of the thesis (tightening, rundown, shutoff);
* :mod:`.observer` — observer defaults (measurement ranges, state ranges, operating boxes);
* :mod:`.observer_scenario` — closed-loop runs and replay for the observer tests;
* :mod:`.baselines`, :mod:`.scenarios`, :mod:`.metrics`, :mod:`.plots` — the thesis
  baselines, the named ``empc simulate`` scenarios, their metrics and plots;
* :mod:`.campaign`, :mod:`.report` — the ``empc report`` evaluation of a built controller;
* :mod:`.bench` — the closed-loop runs ``empc bench`` records;
* :mod:`.model` — :class:`~.model.NutrunnerModel`, the :class:`empc.models.base.PlantModel`.

``from empc.models import nutrunner as nr`` gives the plant functions (:mod:`.plant`).
"""

from .params import NUTRUNNER_PARAMETERS
from .plant import *  # noqa: F401,F403
from .plant import __all__ as _plant_all
from .plant import absolute_state, sensor

__all__ = ["NUTRUNNER_PARAMETERS", "absolute_state", "sensor", *_plant_all]
