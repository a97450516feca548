"""Per-mode steady-state Kalman observers with an exact measurement-delay predictor.

* :mod:`.design` — the design (DARE per mode, resets as affine maps), frozen dataclasses;
* :mod:`.reference` — the float runtime (float64 reference, float32 variant);
* :mod:`.fixed` — Q-formats, quantised affine operators, the bit-exact model of the C;
* :mod:`.analysis` — the fixed-vs-float error bound and the overflow analysis.

A plant model's observer defaults live with the model (:mod:`empc.models`).
"""

from .design import (MeasurementSpec, ModeSpec, ObserverDesign, ObserverMode, ObserverReset,
                     ResetSpec, design_observer, kalman_gain)
from .reference import STATUS, FloatObserver
from .fixed import FixedObserver, FixedTables, quantise_design
from .analysis import ErrorBound, error_bound, overflow_report

__all__ = [
    "MeasurementSpec", "ModeSpec", "ResetSpec", "ObserverMode", "ObserverReset", "ObserverDesign",
    "design_observer", "kalman_gain", "STATUS", "FloatObserver", "FixedObserver", "FixedTables",
    "quantise_design", "ErrorBound", "error_bound", "overflow_report",
]
