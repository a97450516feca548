"""Compatibility name (for ``tests/test_observer_c.py``, which another branch owns): the module
is :mod:`empc.models.nutrunner.observer_scenario`. Remove once it imports it from there."""

import importlib as _importlib
import sys as _sys

_sys.modules[__name__] = _importlib.import_module("empc.models.nutrunner.observer_scenario")
