"""MPC specifications of the nutrunner (model doc §6.1) for :mod:`empc.mpc`.

Two formulations per mode:

* ``thesis``: Hp = 25, Hc = 10; Q = 1000 on the tracked signal, P = 1 on Δu;
  ±80 A on u; ±6000 rad/s on ω and ±0.1 rad on ψ at every step; in Tightening the soft
  torque bound :math:`T_t \\le r + 1` Nm with ρ = 1e5 at every step.
* ``hp60``: Hp = 60, Hc = 2; ±80 A; ω ≤ 6000 at steps 1, 2, 3, 5, 10, 20, 40, 60 only; in
  Tightening the soft torque bound every 5th step with ρ = 1e7.

Rundown tracks ω = ω_ref (a constant, 5760 rad/s for 1000 rpm at the tool);
Tightening tracks T_t = r with r a parameter (the target torque), and the soft bound is
relative to the same r. θ = [i, φ, ω, θ, θ̇, ψ, ψ̇, u_prev(, r)].

Not constrained, on purpose: the current state i. With :math:`i_{k+1} = a i_k + (1-a)u_k`,
:math:`0 < a = e^{-\\beta T_s} < 1`, every predicted i is a convex combination of
:math:`i_0` and past inputs, so :math:`|i_0| \\le 80` (the box) and :math:`|u| \\le 80`
imply :math:`|i_j| \\le 80`: the rows would be redundant.

Parameter boxes (physical units) cover the closed loop of each mode:

* i, u_prev ∈ ±80 A: the drive range.
* Tightening (as the shipped benchmark mpQPs): φ ∈ [−11, 66] rad, ω ∈ [−600, 6000] rad/s,
  θ ∈ [−0.1, 1] rad, θ̇ ∈ [−20, 120] rad/s, ψ ∈ ±0.1 rad, ψ̇ ∈ ±5 rad/s, r ∈ [10, 55] Nm.
  θ (from snug) reaches 50/60 = 0.83 rad at 50 Nm and 55/60 at the tool maximum, plus the
  wind-up, so 1 rad; φ/N − θ − ψ is the twist, ≤ 55/739 ≈ 0.075 rad, so φ ≤ N(1 + 0.1 +
  0.075) ≈ 65 rad; θ̇ ≤ ω_max/N = 109 rad/s plus the socket's oscillation; ω ≥ −600 and
  θ̇ ≥ −20 cover the braking undershoot; ψ is limited to ±0.1 rad and ψ̇ stays below
  ≈ 2 rad/s in the simulations of model doc §7 (5 gives margin).
* Rundown: ω ∈ [−500, 6500] rad/s covers the 5760 rad/s reference with observer noise and
  overshoot (states above ≈ 6080 rad/s cannot meet the hard ω ≤ 6000 at step 1 with −80 A,
  so that part of the box is infeasible and the runtime must fall back there); θ ∈
  [−0.1, θ_snug + 0.1], φ ∈ N·θ ± (twist margin); θ̇ ∈ [−20, 120] rad/s.

Parameter set (default on): θ is further restricted by step-0 rows to −40 ≤ T_t ≤ 80 Nm
and −40 ≤ k_t(φ/N − θ − ψ) ≤ 80 Nm (transmission and spring torque), as the benchmark
mpQPs do: the box corners combine twists and speeds no tightening reaches (T_t of
several hundred Nm), and cutting them keeps the explicit solution smaller.

Scales (θ_phys = scale·θ_scaled) follow the benchmark: i 80, φ 66, ω 6000, θ 1, θ̇ 110,
ψ 0.1, ψ̇ 5, u_prev 80, r 50; Δu moves 80 A; the slack 1 Nm.
"""

from __future__ import annotations

from ...discretise import DiscreteModel, discretise
from ...mpc import Bound, Input, Interval, LinearSignal, MPCSpec, Slack, Track
from ...params import ParameterTable
from .params import NUTRUNNER_PARAMETERS
from .plant import design_matrices, tool_speed_to_omega

__all__ = ["HP60_OMEGA_STEPS", "design_model", "tightening_spec", "rundown_spec",
           "tightening_box", "rundown_box", "spring_torque", "parameter_set"]

#: The steps at which the long-horizon variant bounds ω.
HP60_OMEGA_STEPS = (1, 2, 3, 5, 10, 20, 40, 60)


def design_model(p: ParameterTable = NUTRUNNER_PARAMETERS, phase: str = "T",
                 operator: str = "slack", k_j: float | None = None) -> DiscreteModel:
    """ZOH at ``p.Ts`` of :func:`empc.models.nutrunner.design_matrices` (outputs
    ``OUTPUT_NAMES``)."""
    A, B, C, D, names = design_matrices(p, phase, operator, k_j)
    return discretise(A, B, C, D, p.value("Ts"), state_names=names)


def tightening_box(p: ParameterTable = NUTRUNNER_PARAMETERS) -> tuple[Interval, ...]:
    """The Tightening state box (see the module docstring)."""
    v = p.v
    return (Interval("i", -v.i_max, v.i_max, 80.0),
            Interval("phi", -11.0, 66.0, 66.0),
            Interval("omega", -600.0, v.omega_max, 6000.0),
            Interval("theta", -0.1, 1.0, 1.0),
            Interval("theta_dot", -20.0, 120.0, 110.0),
            Interval("psi", -v.psi_max, v.psi_max, 0.1),
            Interval("psi_dot", -5.0, 5.0, 5.0))


def rundown_box(p: ParameterTable = NUTRUNNER_PARAMETERS) -> tuple[Interval, ...]:
    """The Rundown state box (see the module docstring)."""
    v = p.v
    th_hi = v.theta_snug + 0.1
    return (Interval("i", -v.i_max, v.i_max, 80.0),
            Interval("phi", -11.0, v.N * th_hi + 11.0, v.N * th_hi + 11.0),
            Interval("omega", -500.0, 6500.0, 6000.0),
            Interval("theta", -0.1, th_hi, th_hi),
            Interval("theta_dot", -20.0, 120.0, 110.0),
            Interval("psi", -v.psi_max, v.psi_max, 0.1),
            Interval("psi_dot", -5.0, 5.0, 5.0))


def _input(p: ParameterTable) -> Input:
    i_max = p.value("i_max")
    return Input("i_ref", -i_max, i_max, R_delta=1.0, prev=Interval("i_ref_prev", -i_max, i_max, 80.0),
                 scale=80.0)


def _variant(variant: str):
    if variant not in ("thesis", "hp60"):
        raise ValueError(f"variant: must be 'thesis' or 'hp60', got {variant!r}")
    return variant == "thesis"


def spring_torque(p: ParameterTable = NUTRUNNER_PARAMETERS) -> LinearSignal:
    """The transmission spring torque :math:`k_t(\\varphi/N - \\theta - \\psi)` as a derived signal."""
    v = p.v
    return LinearSignal("T_spring", (("phi", v.k_t / v.N), ("theta", -v.k_t), ("psi", -v.k_t)))


def parameter_set(T_range: tuple[float, float] = (-40.0, 80.0)) -> tuple[Bound, ...]:
    """Step-0 bounds restricting θ to physically reachable torques: ``T_range`` on the
    transmission torque T_t and on the spring torque (the benchmark's four A = 0 rows)."""
    lo, hi = T_range
    return (Bound("T_t", lo, hi, steps=(0,)), Bound("T_spring", lo, hi, steps=(0,)))


def _common_bounds(p: ParameterTable, thesis: bool) -> tuple[Bound, ...]:
    v = p.v
    if thesis:
        return (Bound("omega", -v.omega_max, v.omega_max), Bound("psi", -v.psi_max, v.psi_max))
    return (Bound("omega", upper=v.omega_max, steps=HP60_OMEGA_STEPS),)


def tightening_spec(p: ParameterTable = NUTRUNNER_PARAMETERS, variant: str = "thesis",
                    Q: float = 1000.0, dT: float = 1.0, rho: float | None = None,
                    r_box: tuple[float, float] = (10.0, 55.0),
                    T_range: tuple[float, float] | None = (-40.0, 80.0)) -> MPCSpec:
    """Tightening: track T_t = r (a parameter), soft T_t ≤ r + dT.

    Parameters
    ----------
    variant : {"thesis", "hp60"}
    Q : float
        Weight on T_t (Δu has weight 1).
    dT : float
        Soft torque margin above r [Nm].
    rho : float, optional
        Quadratic slack penalty; default 1e5 (thesis) or 1e7 (hp60).
    r_box : (float, float)
        The target-torque box [Nm].
    T_range : (float, float) or None
        The parameter set (see :func:`parameter_set`); ``None`` for the plain box.
    """
    thesis = _variant(variant)
    rho = (1e5 if thesis else 1e7) if rho is None else rho
    soft_steps = None if thesis else tuple(range(5, 61, 5))
    return MPCSpec(
        Hp=25 if thesis else 60, Hc=10 if thesis else 2, inputs=(_input(p),),
        state_box=tightening_box(p),
        tracks=(Track("T_t", Q, "r"),),
        bounds=_common_bounds(p, thesis) + (
            Bound("T_t", upper=dT, steps=soft_steps, relative_to="r", soft="torque"),)
        + (parameter_set(T_range) if T_range is not None else ()),
        signals=(spring_torque(p),),
        slacks=(Slack("torque", rho, 0.0, 1.0),),
        references=(Interval("r", r_box[0], r_box[1], 50.0),),
        name=f"nutrunner_tightening_{variant}")


def rundown_spec(p: ParameterTable = NUTRUNNER_PARAMETERS, variant: str = "thesis",
                 Q: float = 1000.0, omega_ref: float | None = None,
                 T_range: tuple[float, float] | None = (-40.0, 80.0)) -> MPCSpec:
    """Rundown: track ω = ω_ref (constant; default the table's tool speed, 5760 rad/s)."""
    thesis = _variant(variant)
    w = tool_speed_to_omega(p.value("tool_speed_rpm"), p) if omega_ref is None else omega_ref
    return MPCSpec(
        Hp=25 if thesis else 60, Hc=10 if thesis else 2, inputs=(_input(p),),
        state_box=rundown_box(p), tracks=(Track("omega", Q, float(w)),),
        bounds=_common_bounds(p, thesis) + (parameter_set(T_range) if T_range is not None else ()),
        signals=(spring_torque(p),), name=f"nutrunner_rundown_{variant}")

