"""The nutrunner's parameter table (``/work/shared/docs/nutrunner-model.md`` §2), nominal values.

Every number of the plant, the design models, the observer defaults and the scenarios is read
from :data:`NUTRUNNER_PARAMETERS` (a :class:`empc.params.ParameterTable`); a config's
``[plant.parameters]`` overrides entries by name.
"""

from __future__ import annotations

import math

from ...params import Parameter, ParameterTable

__all__ = ["NUTRUNNER_PARAMETERS"]


def _p(name: str, value: float, unit: str, tag: str, note: str) -> Parameter:
    return Parameter(name, value, unit, tag, note)


#: The nutrunner (Atlas Copco ETV ST61-50 class) parameter table, nominal values.
NUTRUNNER_PARAMETERS = ParameterTable((
    # drive and motor
    _p("i_max", 80.0, "A", "T", "drive current range ±i_max; also the clamp on i_ref"),
    _p("beta", 2 * math.pi * 1000.0, "rad/s", "A", "closed current-loop bandwidth, di/dt = β(i_ref − i)"),
    _p("k_m", 0.0125, "Nm/A", "A", "motor torque constant: 80 A ↔ 1 Nm ↔ 55 Nm at the spindle"),
    _p("J_m", 3.0e-6, "kg m^2", "A", "equivalent motor-shaft inertia (rotor + referred gears)"),
    _p("c_m", 5.0e-5, "Nm s/rad", "D", "motor + transmission viscous friction, motor shaft"),
    # transmission
    _p("N", 55.0, "-", "T", "total gear ratio"),
    _p("k_t", 739.0, "Nm/rad", "T/D", "transmission stiffness, spindle side (39.9 Nm / 0.054 rad)"),
    _p("c_t", 3.0, "Nm s/rad", "D", "transmission damping, spindle side"),
    # joint
    _p("J_j", 5.0e-6, "kg m^2", "A", "bolt + socket inertia"),
    _p("c_j", 0.01, "Nm s/rad", "A", "thread friction (viscous)"),
    _p("k_j", 60.0, "Nm/rad", "T", "joint stiffness after snug (MPC scenario: 60; soft joint: 11)"),
    _p("theta_snug", 2 * math.pi, "rad", "D", "joint angle from engagement to snug"),
    _p("a_loosen", 0.75, "-", "T", "no-loosening factor: model valid while T_t > −a k_j θ_f"),
    # operator and tool body
    _p("J_tool", 0.10, "kg m^2", "A", "tool body inertia about the spindle axis"),
    _p("J_cable", 0.07, "kg m^2", "D", "cable inertia"),
    _p("J_operator", 0.032, "kg m^2", "D", "operator inertia (variant B: m_o l_o^2 = 0.306)"),
    _p("l_o", 0.35, "m", "A", "lever of the rear hand from the spindle (0.1 rad ≙ 3.5 cm)"),
    _p("k_o_slack", 140.0, "N/m", "D", "operator arm stiffness, slack"),
    _p("k_o_stiff", 1900.0, "N/m", "D", "operator arm stiffness, stiff (after the reaction time)"),
    _p("c_o", 25.0, "N s/m", "D", "operator arm damping (slack and stiff)"),
    _p("t_react", 0.120, "s", "T", "operator reaction time; slack → stiff at t_snug + t_react"),
    # limits
    _p("psi_max", 0.1, "rad", "T/D", "tool-body angle limit ±0.1 rad ≙ 3.5 cm at the hand"),
    _p("omega_max", 6000.0, "rad/s", "D", "motor speed limit ±6000 rad/s"),
    # sensors and sampling
    _p("Ts", 0.25e-3, "s", "T", "controller sample time (4 kHz)"),
    _p("delay", 1.0e-3, "s", "T", "measurement delay (4 samples)"),
    _p("encoder_counts", 8000.0, "counts/rev", "T", "motor encoder resolution"),
    _p("sigma_i", 0.5, "A", "A", "current measurement noise std"),
    _p("sigma_omega", 2.0, "rad/s", "A", "motor speed measurement noise std"),
    _p("sigma_T", 0.2, "Nm", "A", "torque transducer noise std"),
    _p("sigma_psiddot", 2.0, "rad/s^2", "A", "handle angular acceleration noise std"),
    # scenario
    _p("T_target", 50.0, "Nm", "T", "target torque"),
    _p("tool_speed_rpm", 1000.0, "rpm", "T", "rundown tool speed of the MPC demonstration"),
))
