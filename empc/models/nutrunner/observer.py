"""The nutrunner's observer: one caller of the generic :func:`design_observer`.

Modes ``R_<op>``, ``T_<op>`` (7 states ``[i, φ, ω, θ, θ̇, ψ, ψ̇]``) and ``S_<op>`` (5 states
``[i, φ̃, ω, ψ, ψ̇]``) for the slack and the stiff operator; measured
``y = [i, ω, T_t, ψ̈, φ_enc]`` with a 1 ms delay (model doc §2.7). The encoder reads the
physical motor angle, so the runtime output offset of the φ channel is ``0`` in R,
``N θ_snug`` in T and ``N θ_snug + N θ̂_f`` in S.

Resets (model doc §3.5), as affine maps ``x⁺ = R x + r``, ``e⁺ = e + E x + s``:

* ``snug_<op>`` (R→T): ``θ⁺ = θ − θ_snug``, ``φ⁺ = φ − N θ_snug``; ``s_φ = N θ_snug``;
* ``stop_<op>`` (T→S): ``x_S = [i, φ − N θ̂, ω, ψ, ψ̇]``; ``E_φ = N e_θ`` (the offset takes
  ``N θ̂_f``);
* ``unstick_<op>`` (S→T, the joint moves again): ``θ_f = (e_φ − Nθ_snug)/N`` is read from the
  offset, ``x_T = [i, φ̃ + Nθ_f, ω, θ_f, 0, ψ, ψ̇]``, ``e_φ⁺ = Nθ_snug``;
* ``stiffen_<phase>`` (slack→stiff operator, same phase): identity.
"""

from __future__ import annotations

import numpy as np

from ...observer.design import MeasurementSpec, ModeSpec, ObserverDesign, ResetSpec, design_observer
from ...params import ParameterTable
from .params import NUTRUNNER_PARAMETERS
from .plant import design_matrices

__all__ = ["nutrunner_measurement", "nutrunner_observer", "NUTRUNNER_X_RANGE", "NUTRUNNER_S_RANGE",
           "default_qw", "operating_boxes"]

#: State magnitude bounds (fixed-point scaling) for R/T: i ≤ 80 A (+25 %), |φ| over a whole
#: tightening ≈ 55·(2π+1) ≈ 400 rad (+20 %), |ω| ≤ 6000 rad/s (+33 %), θ ≤ 2π+1 in R,
#: θ̇ ≤ ω/N, |ψ| ≤ 0.5 rad (+50 %), ψ̇ a few rad/s.
NUTRUNNER_X_RANGE = (100.0, 480.0, 8000.0, 12.0, 200.0, 0.75, 12.0)
#: S: φ̃ = N(δ + ψ) ≤ 55·(0.1 + 0.5) ≈ 33 rad in operation; the format holds 120 rad so
#: that the T→S projection cannot saturate anywhere in T's operating box (LP bound 87 rad).
NUTRUNNER_S_RANGE = (100.0, 120.0, 8000.0, 0.75, 12.0)


def operating_boxes(p: ParameterTable = NUTRUNNER_PARAMETERS) -> dict[str, np.ndarray]:
    """Operating boxes ``[lo, hi]`` per state for the overflow analysis.

    From the constraints (|i| ≤ i_max, |ω| ≤ ω_max, |ψ| ≤ 0.5 rad, the two-step peak) and the
    scenario: R runs from engagement to a little past snug; T counts from snug and must hold
    the soft joint (11 Nm/rad: θ up to 50/11 ≈ 4.5 rad); S holds |φ̃| = N|δ + ψ| ≤ 40 rad.
    """
    v = p.v
    th = v.theta_snug
    w_max, i_max, N = v.omega_max, v.i_max, v.N
    return {
        "R": np.array([[-i_max, i_max], [-N * 0.5, N * (th + 0.6)], [-w_max, w_max],
                       [-0.5, th + 0.5], [-w_max / N, w_max / N], [-0.5, 0.5], [-8.0, 8.0]]),
        "T": np.array([[-i_max, i_max], [-N * 0.5, N * 5.5], [-w_max, w_max],
                       [-0.5, 5.0], [-w_max / N, w_max / N], [-0.5, 0.5], [-8.0, 8.0]]),
        "S": np.array([[-i_max, i_max], [-40.0, 40.0], [-w_max, w_max], [-0.5, 0.5], [-8.0, 8.0]]),
    }


def nutrunner_measurement(p: ParameterTable = NUTRUNNER_PARAMETERS) -> MeasurementSpec:
    """Channels ``[i, ω, T_t, ψ̈, φ]``: σ from the table, valid ranges and the 1 ms delay.

    The encoder range ±1000 rad covers a whole tightening of the soft joint too
    (``N(θ_snug + 50/11) ≈ 600`` rad).

    The encoder has no additive noise but is quantised to ``2π/8000``; its σ is the
    quantisation's standard deviation ``q/√12``.
    """
    v = p.v
    q_phi = 2 * np.pi / v.encoder_counts
    return MeasurementSpec(
        names=("i", "omega", "T_t", "psi_ddot", "phi"),
        sigma=(v.sigma_i, v.sigma_omega, v.sigma_T, v.sigma_psiddot, q_phi / np.sqrt(12.0)),
        lo=(-100.0, -8000.0, -120.0, -1000.0, -1000.0),
        hi=(100.0, 8000.0, 120.0, 1000.0, 1000.0),
        delay=v.delay)


def default_qw(phase: str, q_vel: float = 1e-2, q_floor: float = 1e-8) -> np.ndarray:
    """Process noise per sample (diagonal): ``q_vel`` on the ω, θ̇, ψ̇ rows (model doc §5)
    and a small floor ``q_floor`` (relative to the squared state range) on the other rows
    so that the Riccati equation is well posed (the R-mode integrator is then reached)."""
    rng = np.array(NUTRUNNER_S_RANGE if phase == "S" else NUTRUNNER_X_RANGE)
    q = q_floor * rng ** 2 * 1e-6
    vel = [2, 4] if phase == "S" else [2, 4, 6]
    q[vel] = q_vel
    return q


def nutrunner_observer(p: ParameterTable = NUTRUNNER_PARAMETERS, name: str = "nutrunner_obs",
                       operators: tuple[str, ...] = ("slack", "stiff"), q_vel: float = 1e-2,
                       q_floor: float = 1e-8) -> ObserverDesign:
    """Design the nutrunner observer (all phases × operators) at ``Ts`` from the table."""
    v = p.v
    modes, resets = [], []
    boxes = operating_boxes(p)
    for op in operators:
        for phase in "RTS":
            A, B, C, D, names = design_matrices(p, phase, op)
            rng = NUTRUNNER_S_RANGE if phase == "S" else NUTRUNNER_X_RANGE
            modes.append(ModeSpec(f"{phase}_{op}", A, B, C, D, default_qw(phase, q_vel, q_floor),
                                  rng, names, None, boxes[phase]))
        r = np.zeros(7)
        r[1] = -v.N * v.theta_snug
        r[3] = -v.theta_snug
        s = np.zeros(5)
        s[4] = v.N * v.theta_snug
        dom = boxes["R"].copy()
        dom[3] = [v.theta_snug, v.theta_snug + 0.5]          # applied when θ̂ ≥ θ_snug
        dom[1] = [v.N * (v.theta_snug - 0.2), v.N * (v.theta_snug + 0.6)]  # twist <= 0.2 rad
        resets.append(ResetSpec(f"snug_{op}", f"R_{op}", f"T_{op}", np.eye(7), r, None, s, dom))
        Rs = np.zeros((5, 7))
        for row, col in enumerate([0, 1, 2, 5, 6]):
            Rs[row, col] = 1.0
        Rs[1, 3] = -v.N
        E = np.zeros((5, 7))
        E[4, 3] = v.N
        resets.append(ResetSpec(f"stop_{op}", f"T_{op}", f"S_{op}", Rs, None, E, None))
        # S→T (the joint moves again, e.g. the second step of a two-step tightening):
        # θ_f = (e_φ − Nθ_snug)/N is read from the offset; x_T = [i, φ̃ + Nθ_f, ω, θ_f, 0, ψ, ψ̇]
        Ru = np.zeros((7, 5))
        for row, col in ((0, 0), (1, 1), (2, 2), (5, 3), (6, 4)):
            Ru[row, col] = 1.0
        Re = np.zeros((7, 5))
        Re[1, 4] = 1.0
        Re[3, 4] = 1.0 / v.N
        ru = np.zeros(7)
        ru[1] = -v.N * v.theta_snug
        ru[3] = -v.theta_snug
        Ee = np.zeros((5, 5))
        Ee[4, 4] = -1.0
        su = np.zeros(5)
        su[4] = v.N * v.theta_snug
        edom = np.zeros((5, 2))
        edom[4] = [v.N * (v.theta_snug - 0.5), v.N * (v.theta_snug + 5.0)]
        resets.append(ResetSpec(f"unstick_{op}", f"S_{op}", f"T_{op}", Ru, ru, None, su, None,
                                Re, Ee, edom))
    if "slack" in operators and "stiff" in operators:
        for phase, n in (("R", 7), ("T", 7), ("S", 5)):
            resets.append(ResetSpec(f"stiffen_{phase}", f"{phase}_slack", f"{phase}_stiff", np.eye(n)))
    return design_observer(name, modes, nutrunner_measurement(p), v.Ts, (100.0,), resets)
