"""Hand-held electric nutrunner: three-mode hybrid model (Rundown, Tightening, Shutoff/Hold).

State (modes R and T), in this order::

    x = [ i [A], φ [rad], ω = φ̇ [rad/s], θ [rad], θ̇ [rad/s], ψ [rad], ψ̇ [rad/s] ]

with the transmission torque (the measured tool torque), referred to the spindle,

.. math::  T_t = k_t(\\varphi/N - \\theta - \\psi) + c_t(\\omega/N - \\dot\\theta - \\dot\\psi),

and the dynamics

.. math::
    \\dot i = \\beta(u - i),\\quad
    J_m\\dot\\omega = k_m i - c_m\\omega - T_t/N,\\quad
    J_j\\ddot\\theta = T_t - c_j\\dot\\theta - k_j\\theta,\\quad
    J_t\\ddot\\psi = T_t - C_o\\dot\\psi - K_o\\psi,

with :math:`k_j := 0` in Rundown, :math:`K_o = k_o l_o^2`, :math:`C_o = c_o l_o^2`,
:math:`J_t = J_{tool} + J_{cable} + J_{operator}`. Measured outputs
``y = [i, ω, T_t, ψ̈, φ_enc]`` (the encoder angle makes every mode observable). The
encoder reads the physical motor angle relative to the body, which does not jump at snug:
in the plant's T and S modes ``φ_enc = φ + N θ_snug`` (an output offset ``e``).

Two views of mode S are provided:

* the **plant** keeps the 7-state vector in S with θ frozen (its two rows of ``A`` are
  zero and θ̇ is set to 0 on entry), so the held torque :math:`k_j\\theta` stays in the
  state and the stick/unstick guards are linear;
* the **controller design model** of S is the 5-state ``[i, φ̃, ω, ψ, ψ̇]`` with
  :math:`\\tilde\\varphi = \\varphi - N\\theta_f` (model doc §3.4).

Guards and resets (model doc §3.5): R→T at θ ≥ θ_snug (θ⁺ = θ − θ_snug,
φ⁺ = φ − N θ_snug, event ``snug``); T→S (physical stick) when θ̇ ≤ 0 and
:math:`T_t < k_j\\theta`; S→T when :math:`T_t > k_j\\theta`; operator slack→stiff at
``t_snug + t_react``. The monitor ``loosened`` flags :math:`T_t < -a k_j\\theta` in S.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ...hybrid import HybridPlant, LinearCondition, Mode, Monitor, TimerCondition, Transition
from ...params import ParameterTable
from .params import NUTRUNNER_PARAMETERS

__all__ = [
    "STATE_NAMES", "S_STATE_NAMES", "OUTPUT_NAMES", "INPUT_NAMES", "UNITS", "OPERATORS",
    "Operator", "operator_values", "design_matrices", "build_plant", "tool_speed_to_omega",
]

STATE_NAMES = ("i", "phi", "omega", "theta", "theta_dot", "psi", "psi_dot")
S_STATE_NAMES = ("i", "phi_tilde", "omega", "psi", "psi_dot")
OUTPUT_NAMES = ("i", "omega", "T_t", "psi_ddot", "phi")
INPUT_NAMES = ("i_ref",)
UNITS = {
    "i": "A", "phi": "rad", "omega": "rad/s", "theta": "rad", "theta_dot": "rad/s",
    "psi": "rad", "psi_dot": "rad/s", "phi_tilde": "rad", "T_t": "Nm", "psi_ddot": "rad/s^2",
    "i_ref": "A",
}
#: Operator models accepted by :func:`build_plant`.
OPERATORS = ("slack_then_stiff", "slack", "stiff", "pretensed")

I, PHI, OMEGA, THETA, THETA_DOT, PSI, PSI_DOT = range(7)


def tool_speed_to_omega(rpm: float, p: ParameterTable = NUTRUNNER_PARAMETERS) -> float:
    """Motor speed ω [rad/s] for a tool (spindle) speed in rpm: ω = N·2π·rpm/60."""
    return p.value("N") * 2.0 * np.pi * rpm / 60.0


@dataclass(frozen=True)
class Operator:
    """One operator-arm variant: rotational stiffness/damping and an optional preload.

    ``K_o = k_o l_o²`` [Nm/rad], ``C_o = c_o l_o²`` [Nm s/rad]. A ``braced`` variant holds
    the tool body still (ψ = ψ̇ = 0); ``preload_Nm = l_o F_pre`` acts against +ψ in the
    free variant of the pre-tension model.
    """

    name: str
    K_o: float
    C_o: float
    braced: bool = False
    preload_Nm: float = 0.0


def operator_values(p: ParameterTable, stiffness: str) -> Operator:
    """The slack or stiff operator of table ``p``."""
    if stiffness not in ("slack", "stiff"):
        raise ValueError(f"operator stiffness must be 'slack' or 'stiff', got {stiffness!r}")
    v = p.v
    k_o = v.k_o_slack if stiffness == "slack" else v.k_o_stiff
    return Operator(stiffness, k_o * v.l_o ** 2, v.c_o * v.l_o ** 2)


def _J_t(p: ParameterTable) -> float:
    v = p.v
    return v.J_tool + v.J_cable + v.J_operator


def _torque_row(p: ParameterTable) -> np.ndarray:
    """Row ``r`` with T_t = r·x (7 states)."""
    v = p.v
    return np.array([0.0, v.k_t / v.N, v.c_t / v.N, -v.k_t, -v.c_t, -v.k_t, -v.c_t])


def _A7(p: ParameterTable, op: Operator, k_j: float) -> np.ndarray:
    v = p.v
    J_t = _J_t(p)
    T = _torque_row(p)
    A = np.zeros((7, 7))
    A[I, I] = -v.beta
    A[PHI, OMEGA] = 1.0
    A[OMEGA] = -T / (v.N * v.J_m)
    A[OMEGA, I] += v.k_m / v.J_m
    A[OMEGA, OMEGA] -= v.c_m / v.J_m
    A[THETA, THETA_DOT] = 1.0
    A[THETA_DOT] = T / v.J_j
    A[THETA_DOT, THETA_DOT] -= v.c_j / v.J_j
    A[THETA_DOT, THETA] -= k_j / v.J_j
    A[PSI, PSI_DOT] = 1.0
    if not op.braced:
        A[PSI_DOT] = T / J_t
        A[PSI_DOT, PSI] -= op.K_o / J_t
        A[PSI_DOT, PSI_DOT] -= op.C_o / J_t
    else:
        A[PSI, PSI_DOT] = 0.0
    return A


def _outputs7(p: ParameterTable, A: np.ndarray) -> np.ndarray:
    """C for y = [i, ω, T_t, ψ̈, φ] on the 7-state vector (ψ̈ is row 7 of A)."""
    C = np.zeros((5, 7))
    C[0, I] = 1.0
    C[1, OMEGA] = 1.0
    C[2] = _torque_row(p)
    C[3] = A[PSI_DOT]
    C[4, PHI] = 1.0
    return C


def design_matrices(p: ParameterTable = NUTRUNNER_PARAMETERS, phase: str = "T",
                    operator: str = "slack", k_j: float | None = None
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, tuple[str, ...]]:
    """Continuous-time ``(A, B, C, D, state_names)`` of one controller design model.

    Parameters
    ----------
    p : ParameterTable
        Parameters.
    phase : {"R", "T", "S"}
        Rundown (7 states, k_j = 0), Tightening (7 states) or Shutoff/Hold (5 states
        ``[i, φ̃, ω, ψ, ψ̇]``).
    operator : {"slack", "stiff"}
        Operator arm stiffness.
    k_j : float, optional
        Joint stiffness; defaults to the table's ``k_j``.

    Returns
    -------
    A, B, C, D, state_names
        ``C`` maps to ``y = [i, ω, T_t, ψ̈, φ]`` (for S, the last output is φ̃).
    """
    op = operator_values(p, operator)
    kj = p.value("k_j") if k_j is None else float(k_j)
    if phase == "R":
        A = _A7(p, op, 0.0)
    elif phase == "T":
        A = _A7(p, op, kj)
    elif phase == "S":
        A7 = _A7(p, op, kj)
        keep = [I, PHI, OMEGA, PSI, PSI_DOT]
        # With θ frozen at θ_f and φ̃ = φ − Nθ_f, the θ columns vanish from the remaining rows.
        A = A7[np.ix_(keep, keep)]
        C = _outputs7(p, A7)[:, keep]
        B = np.zeros((5, 1))
        B[0, 0] = p.value("beta")
        return A, B, C, np.zeros((5, 1)), S_STATE_NAMES
    else:
        raise ValueError(f"phase must be 'R', 'T' or 'S', got {phase!r}")
    B = np.zeros((7, 1))
    B[I, 0] = p.value("beta")
    return A, B, _outputs7(p, A), np.zeros((5, 1)), STATE_NAMES


def _plant_mode(p: ParameterTable, phase: str, op: Operator, name: str) -> Mode:
    v = p.v
    A = _A7(p, op, 0.0 if phase == "R" else v.k_j)
    if phase == "S":
        A[THETA] = 0.0
        A[THETA_DOT] = 0.0
    c = np.zeros(7)
    if op.preload_Nm and not op.braced:
        c[PSI_DOT] = -op.preload_Nm / _J_t(p)
    B = np.zeros((7, 1))
    B[I, 0] = v.beta
    C = _outputs7(p, A)
    e = np.zeros(5)
    e[3] = c[PSI_DOT]
    if phase != "R":
        # The encoder reads the physical motor angle; the model's φ was shifted by
        # −N θ_snug at snug, so the output adds it back and stays continuous.
        e[4] = v.N * v.theta_snug
    return Mode(name, STATE_NAMES, A, B, C, np.zeros((5, 1)), c, e)


def _lin(w: np.ndarray, op: str, rhs: float, text: str) -> LinearCondition:
    return LinearCondition(np.asarray(w, float), np.zeros(1), op, rhs, text)


def build_plant(p: ParameterTable = NUTRUNNER_PARAMETERS, operator: str = "slack_then_stiff",
                preload_N: float = 0.0) -> HybridPlant:
    """Build the nutrunner hybrid plant.

    Parameters
    ----------
    p : ParameterTable
        Parameters (``k_j``, operator values, ``theta_snug`` ...).
    operator : str
        ``"slack_then_stiff"`` (slack until ``t_snug + t_react``, then stiff), ``"slack"``,
        ``"stiff"``, or ``"pretensed"`` (model doc §2.6: slack arm with a preload force
        ``preload_N`` [N] at the hand; braced at ψ = 0 while :math:`l_o F_{pre} \\ge T_t`).
    preload_N : float
        Pre-tension force for ``"pretensed"``.

    Returns
    -------
    HybridPlant
        Modes named ``R_<op>``, ``T_<op>``, ``S_<op>`` for each operator variant.
    """
    if operator not in OPERATORS:
        raise ValueError(f"operator: unknown operator model {operator!r}; choose one of {OPERATORS}")
    v = p.v
    slack, stiff = operator_values(p, "slack"), operator_values(p, "stiff")
    if operator == "slack_then_stiff":
        variants = [slack, stiff]
    elif operator == "slack":
        variants = [slack]
    elif operator == "stiff":
        variants = [stiff]
    else:
        if not preload_N >= 0.0 or not np.isfinite(preload_N):
            raise ValueError(f"preload_N: must be a finite force ≥ 0, got {preload_N!r}")
        pre = preload_N * v.l_o
        variants = [Operator("braced", slack.K_o, slack.C_o, True, pre),
                    Operator("free", slack.K_o, slack.C_o, False, pre)]

    modes, transitions = [], []
    T_row = _torque_row(p)
    eye = np.eye(7)
    for op in variants:
        for phase in "RTS":
            modes.append(_plant_mode(p, phase, op, f"{phase}_{op.name}"))
        w_snug = np.zeros(7)
        w_snug[THETA] = 1.0
        R_snug = eye.copy()
        r_snug = np.zeros(7)
        r_snug[THETA] = -v.theta_snug
        r_snug[PHI] = -v.N * v.theta_snug
        transitions.append(Transition(
            f"R_{op.name}", f"T_{op.name}", (_lin(w_snug, ">=", v.theta_snug, "theta >= theta_snug"),),
            R_snug, r_snug, event="snug", name=f"snug_{op.name}"))
        w_back = np.zeros(7)
        w_back[THETA_DOT] = 1.0
        w_stick = T_row.copy()
        w_stick[THETA] -= v.k_j
        R_stick = eye.copy()
        R_stick[THETA_DOT, THETA_DOT] = 0.0
        transitions.append(Transition(
            f"T_{op.name}", f"S_{op.name}",
            (_lin(w_back, "<=", 0.0, "theta_dot <= 0"), _lin(w_stick, "<", 0.0, "T_t - k_j*theta < 0")),
            R_stick, np.zeros(7), event="stick", name=f"stick_{op.name}"))
        transitions.append(Transition(
            f"S_{op.name}", f"T_{op.name}", (_lin(w_stick, ">", 0.0, "T_t - k_j*theta > 0"),),
            eye, np.zeros(7), event="unstick", name=f"unstick_{op.name}"))
    if operator == "slack_then_stiff":
        for phase in "RTS":
            transitions.append(Transition(
                f"{phase}_slack", f"{phase}_stiff",
                (TimerCondition("snug", ">=", v.t_react, "time_since(snug) >= t_react"),),
                eye, np.zeros(7), event="operator_stiff", name=f"operator_stiffens_{phase}"))
    if operator == "pretensed":
        w_free = T_row.copy()
        w_psi = np.zeros(7)
        w_psi[PSI] = 1.0
        w_psidot = np.zeros(7)
        w_psidot[PSI_DOT] = 1.0
        R_brace = eye.copy()
        R_brace[PSI, PSI] = 0.0
        R_brace[PSI_DOT, PSI_DOT] = 0.0
        pre = variants[0].preload_Nm
        for phase in "RTS":
            transitions.append(Transition(
                f"{phase}_braced", f"{phase}_free", (_lin(w_free, ">", pre, "T_t > l_o*F_pre"),),
                eye, np.zeros(7), name=f"unbrace_{phase}"))
            transitions.append(Transition(
                f"{phase}_free", f"{phase}_braced",
                (_lin(w_psi, "<=", 0.0, "psi <= 0"), _lin(w_psidot, "<=", 0.0, "psi_dot <= 0")),
                R_brace, np.zeros(7), name=f"brace_{phase}"))
    w_loose = T_row.copy()
    w_loose[THETA] += v.a_loosen * v.k_j
    monitors = (Monitor("loosened", tuple(m.name for m in modes if m.name.startswith("S_")),
                        (_lin(w_loose, "<", 0.0, "T_t < -a*k_j*theta"),),
                        "joint loosened (T_t < -a k_j θ_f): outside the model's validity"),)
    x0 = np.zeros(7)
    return HybridPlant(
        name="nutrunner", modes=tuple(modes), transitions=tuple(transitions),
        initial_mode=f"R_{variants[0].name}", x0=x0, input_names=INPUT_NAMES,
        output_names=OUTPUT_NAMES, units=dict(UNITS), monitors=monitors)


def sensor(p: ParameterTable = NUTRUNNER_PARAMETERS,
           outputs: tuple[str, ...] = OUTPUT_NAMES, noise: bool = True, delay: bool = True):
    """The nutrunner sensor set (model doc §2.7).

    1 ms delay, white noise σ = (0.5 A, 2 rad/s, 0.2 Nm, 2 rad/s²) on ``[i, ω, T_t, ψ̈]``,
    and the encoder angle φ quantised to 2π/8000 (no additive noise).
    """
    from ...sim import Sensor

    v = p.v
    std = {"i": v.sigma_i, "omega": v.sigma_omega, "T_t": v.sigma_T, "psi_ddot": v.sigma_psiddot, "phi": 0.0}
    qnt = {"phi": 2 * np.pi / v.encoder_counts}
    for o in outputs:
        if o not in std:
            raise ValueError(f"sensor.outputs: unknown nutrunner output {o!r}; known: {OUTPUT_NAMES}")
    return Sensor(tuple(outputs), v.delay if delay else 0.0,
                  tuple(std[o] if noise else 0.0 for o in outputs),
                  tuple(qnt.get(o, 0.0) for o in outputs))


def absolute_state(sample, p: ParameterTable = NUTRUNNER_PARAMETERS) -> np.ndarray:
    """The true plant state of a :class:`empc.sim.Sample` in absolute coordinates.

    The plant's T and S modes count θ from snug and φ shifted by −N θ_snug; a full-state
    controller sees θ from engagement and the physical motor angle instead, and applies its
    own resets (as an observer-based one does).
    """
    x = np.array(sample.x, dtype=float)
    if not sample.mode.startswith("R_"):
        v = p.v
        x[THETA] += v.theta_snug
        x[PHI] += v.N * v.theta_snug
    return x
