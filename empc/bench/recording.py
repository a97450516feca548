"""Closed-loop recordings of the compiled controller (the readings the bench replays)."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

__all__ = ["Recording", "Recorder"]


@dataclass(frozen=True)
class Recording:
    """One closed-loop run of the compiled controller.

    Attributes
    ----------
    name, description : str
    y : (N, ny) float32 array
        The readings the controller received each sample (``Trajectory.y_meas``).
    u : (N, nu) float32 array
        Its outputs.
    phase, law_index, status : (N,) int arrays
    theta : (N, max_p) float32 array
        The parameter vector the law was evaluated at (NaN-padded past the phase's size).
    """

    name: str
    description: str
    y: np.ndarray
    u: np.ndarray
    phase: np.ndarray
    law_index: np.ndarray
    status: np.ndarray
    theta: np.ndarray


class Recorder:
    """Wraps a :class:`empc.cosim.CController` and keeps what each step saw and did.

    ``corrupt`` maps a sample index ``k`` to the reading vector the controller gets instead
    of the sensor's (bad readings: NaN, ±Inf, out of range); the recording keeps what the
    controller got.
    """

    def __init__(self, ctl, p_of_phase, corrupt: dict | None = None):
        self.ctl, self.p_of_phase = ctl, p_of_phase
        self.corrupt = dict(corrupt or {})
        self.rows = []

    def reset(self):
        self.ctl.reset()
        self.rows = []

    def step(self, sample):
        if sample.k in self.corrupt:
            sample = replace(sample, y=np.asarray(self.corrupt[sample.k], float))
        u = self.ctl.step(sample)
        ph = self.ctl.phase
        th = np.full(max(self.p_of_phase), np.nan, dtype=np.float32)
        p = self.p_of_phase[ph]
        th[:p] = self.ctl.ffi.unpack(self.ctl._state.ctl.theta, p)
        self.rows.append((np.asarray(sample.y, np.float32), np.asarray(u, np.float32), ph,
                          self.ctl.law_index, self.ctl.status, th))
        return u

    def info(self):
        return self.ctl.info()


