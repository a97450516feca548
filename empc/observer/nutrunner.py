"""Compatibility name (for ``empc/observer/m4cost.py`` and ``tests/test_observer_c.py``, which
other branches own): the module is :mod:`empc.models.nutrunner.observer`. Remove once they
import it from there."""

import importlib as _importlib
import sys as _sys

_sys.modules[__name__] = _importlib.import_module("empc.models.nutrunner.observer")
