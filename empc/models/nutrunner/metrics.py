"""Closed-loop quality metrics of a nutrunner tightening (model doc §6.5, §2.6).

All metrics are computed from a :class:`empc.sim.Trajectory` on the internal-step grid.

* ``final_torque_Nm`` — the torque held in the joint at the end, :math:`k_j\\theta_f`.
* ``joint_stop_s`` — time of the joint's last stop (plant event ``stick`` not followed by
  ``unstick``); ``nan`` if the joint is still turning at the end.
* ``peak_abs_psi_rad`` — :math:`\\max|\\psi|` (limit 0.1 rad ≙ 3.5 cm at the hand).
* ``tto_s`` — total time of operation: from the trigger to the instant after which the
  current is released (:math:`|i| \\le i_{tol}`) and the tool–arm is at rest
  (:math:`|\\dot\\psi| \\le \\dot\\psi_{tol}`) for the rest of the run; ``nan`` if that
  never happens within the run.
* ``operator_energy_J`` — :math:`E_{op} = \\tfrac12 k_s (y_0 + y_{max})^2 + \\int c_o \\dot y^2 dt`,
  :math:`y = l_o\\psi`, :math:`k_s` the arm stiffness in force when :math:`|y|` peaks,
  :math:`y_0 = F_{pre}/k_s` the pre-stretch (0 without pre-tension).
* ``min_torque_Nm`` and ``loosening_bound_Nm`` — :math:`\\min T_t` after snug against
  :math:`-a k_j \\theta_f`; ``loosened`` is true when the plant's monitor fired.
"""

from __future__ import annotations

import math

import numpy as np

from ...params import ParameterTable
from ...sim import Trajectory
from .params import NUTRUNNER_PARAMETERS

__all__ = ["nutrunner_metrics", "METRIC_UNITS"]

METRIC_UNITS = {
    "final_torque_Nm": "Nm", "joint_stop_s": "s", "peak_abs_psi_rad": "rad", "tto_s": "s",
    "operator_energy_J": "J", "min_torque_Nm": "Nm", "loosening_bound_Nm": "Nm",
    "snug_s": "s", "peak_torque_Nm": "Nm", "loosened": "-",
}


def nutrunner_metrics(tr: Trajectory, p: ParameterTable = NUTRUNNER_PARAMETERS,
                      preload_N: float = 0.0, i_tol: float = 1.0, psi_dot_tol: float = 0.1
                      ) -> dict[str, float]:
    """Metrics of one nutrunner run (see the module docstring for definitions).

    Parameters
    ----------
    tr : Trajectory
        The run (plant states ``[i, φ, ω, θ, θ̇, ψ, ψ̇]``).
    p : ParameterTable
        The plant's parameters (``k_j``, ``l_o``, ``c_o``, operator stiffnesses).
    preload_N : float
        Pre-tension force of the operator model (0 if none).
    i_tol, psi_dot_tol : float
        Thresholds of "current released" [A] and "tool–arm at rest" [rad/s] for the TTO.
    """
    v = p.v
    theta = tr.state("theta")
    psi = tr.state("psi")
    psi_dot = tr.state("psi_dot")
    i = tr.state("i")
    T = tr.output("T_t")
    t = tr.t
    t_snug = tr.first_event("snug")
    sticks, unsticks = tr.events.get("stick", ()), tr.events.get("unstick", ())
    still = sticks and (not unsticks or sticks[-1] > unsticks[-1])
    joint_stop = sticks[-1] if still else math.nan
    final_torque = v.k_j * theta[-1] if t_snug is not None else 0.0

    busy = (np.abs(i) > i_tol) | (np.abs(psi_dot) > psi_dot_tol)
    if t_snug is None or busy[-1]:
        tto = math.nan
    else:
        last = np.flatnonzero(busy)
        tto = float(t[last[-1] + 1]) if last.size else 0.0

    y = v.l_o * psi
    k_max = int(np.argmax(np.abs(y)))
    mode_at_peak = tr.mode_names[tr.mode[k_max]]
    k_s = v.k_o_stiff if mode_at_peak.endswith("stiff") else v.k_o_slack
    y0 = preload_N / k_s if preload_N else 0.0
    y_dot = v.l_o * psi_dot
    dt = np.diff(t)
    diss = float(np.sum(v.c_o * 0.5 * (y_dot[1:] ** 2 + y_dot[:-1] ** 2) * dt))
    energy = 0.5 * k_s * (y0 + abs(y[k_max])) ** 2 + diss

    after = t >= (t_snug if t_snug is not None else 0.0)
    return {
        "final_torque_Nm": float(final_torque),
        "joint_stop_s": float(joint_stop),
        "peak_abs_psi_rad": float(np.max(np.abs(psi))),
        "tto_s": float(tto),
        "operator_energy_J": float(energy),
        "min_torque_Nm": float(T[after].min()),
        "loosening_bound_Nm": float(-v.a_loosen * final_torque),
        "snug_s": float(t_snug) if t_snug is not None else math.nan,
        "peak_torque_Nm": float(T.max()),
        "loosened": float("loosened" in tr.flags),
    }
