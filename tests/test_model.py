"""Nutrunner model: matrices (model doc §3.3) and eigenvalues (§7)."""

import numpy as np
import pytest

from empc.models import nutrunner as nr
from empc.models.nutrunner.params import NUTRUNNER_PARAMETERS as P
from empc.params import Parameter, ParameterTable


def test_parameter_table_has_units_and_tags():
    for name, par in P.items():
        assert par.unit, name
        assert par.tag in {"T", "D", "R", "A", "T/D"}, name
    assert P.v.k_t == 739.0 and P["k_m"].tag == "A" and P["N"].tag == "T"


def test_parameter_overrides_are_validated():
    q = P.with_values({"k_j": 11.0})
    assert q.value("k_j") == 11.0 and q["k_j"].tag == "user" and P.value("k_j") == 60.0
    with pytest.raises(ValueError, match="parameters.k_jj: unknown parameter"):
        P.with_values({"k_jj": 1.0})
    with pytest.raises(ValueError, match="parameters.k_j: must be a finite number, got nan"):
        P.with_values({"k_j": float("nan")})
    with pytest.raises(ValueError, match="value must be finite"):
        Parameter("x", float("inf"), "m", "A")
    with pytest.raises(ValueError, match="duplicate"):
        ParameterTable((Parameter("x", 1, "m", "A"), Parameter("x", 2, "m", "A")))


def test_tightening_matrices_match_the_model_document():
    A, B, C, D, names = nr.design_matrices(P, "T", "slack")
    assert names == nr.STATE_NAMES
    np.testing.assert_allclose(A[2], [4.1667e3, -8.1433e4, -3.4725e2, 4.4788e6, 1.8182e4, 4.4788e6, 1.8182e4], rtol=1e-4)
    np.testing.assert_allclose(A[4], [0, 2.6873e6, 1.0909e4, -1.5980e8, -6.0200e5, -1.4780e8, -6.0000e5], rtol=1e-4)
    np.testing.assert_allclose(A[6], [0, 66.517, 0.27003, -3658.4, -14.851, -3743.3, -30.012], rtol=1e-4)
    np.testing.assert_allclose(C[2], [0, 13.436, 0.054545, -739, -3, -739, -3], rtol=1e-4)
    np.testing.assert_allclose(C[3], A[6])
    assert A[0, 0] == pytest.approx(-6283.185, rel=1e-6) and B[0, 0] == pytest.approx(6283.185, rel=1e-6)
    assert not D.any()
    # Rundown = the same with k_j = 0
    AR = nr.design_matrices(P, "R", "slack")[0]
    assert AR[4, 3] == pytest.approx(-P.v.k_t / P.v.J_j) and A[4, 3] == pytest.approx(-(P.v.k_t + 60) / P.v.J_j)


def _osc(ev, lo, hi):
    """(|λ|, ζ) of the complex pair with |λ| in [lo, hi]."""
    pair = [l for l in ev if l.imag > 0 and lo <= abs(l) <= hi]
    assert len(pair) == 1, ev
    l = pair[0]
    return abs(l), -l.real / abs(l)


@pytest.mark.parametrize("phase,op,res,zeta,arm,arm_zeta", [
    ("T", "slack", 80.2, 0.12, 9.0, 0.85),
    ("T", "stiff", 80.6, 0.12, 33.1, 0.23),
])
def test_tightening_eigenvalues(phase, op, res, zeta, arm, arm_zeta):
    ev = np.linalg.eigvals(nr.design_matrices(P, phase, op)[0])
    real = sorted(l.real for l in ev if abs(l.imag) < 1e-9)
    assert real[0] == pytest.approx(-6.02e5, rel=2e-3)
    assert real[1] == pytest.approx(-6283.2, rel=1e-4)
    assert real[2] == pytest.approx(-263.8, rel=2e-3)
    w, z = _osc(ev, 60, 100)
    assert w == pytest.approx(res, abs=0.15) and z == pytest.approx(zeta, abs=0.005)
    w, z = _osc(ev, 5, 40)
    assert w == pytest.approx(arm, abs=0.15) and z == pytest.approx(arm_zeta, abs=0.01)


def test_soft_joint_resonance():
    ev = np.linalg.eigvals(nr.design_matrices(P, "T", "slack", k_j=11.0)[0])
    w, z = _osc(ev, 20, 60)
    assert w == pytest.approx(35.4, abs=0.15) and z == pytest.approx(0.25, abs=0.01)


@pytest.mark.parametrize("op,arm,arm_zeta", [("slack", 9.2, 0.83), ("stiff", 33.9, 0.22)])
def test_rundown_eigenvalues_include_the_integrator(op, arm, arm_zeta):
    ev = np.linalg.eigvals(nr.design_matrices(P, "R", op)[0])
    assert min(abs(ev)) < 1e-6  # the unobservable common rotation
    real = sorted(l.real for l in ev if abs(l.imag) < 1e-9)
    assert real[2] == pytest.approx(-245.6, rel=2e-3)
    assert real[3] == pytest.approx(-17.8, rel=5e-3)
    w, z = _osc(ev, 5, 40)
    assert w == pytest.approx(arm, abs=0.15) and z == pytest.approx(arm_zeta, abs=0.01)


@pytest.mark.parametrize("op,arm", [("slack", 9.0), ("stiff", 33.2)])
def test_shutoff_eigenvalues(op, arm):
    A, B, C, D, names = nr.design_matrices(P, "S", op)
    assert names == nr.S_STATE_NAMES and A.shape == (5, 5) and C.shape == (5, 5)
    ev = np.linalg.eigvals(A)
    w, z = _osc(ev, 200, 400)
    assert w == pytest.approx(291.7, abs=0.3) and z == pytest.approx(0.62, abs=0.005)
    w, _ = _osc(ev, 5, 40)
    assert w == pytest.approx(arm, abs=0.15)


def test_discrete_spectral_radius_and_observability():
    from empc.discretise import discretise
    for phase, rho in (("T", 0.998), ("S", 0.998), ("R", 1.0)):
        A, B, C, D, _ = nr.design_matrices(P, phase, "slack")
        dm = discretise(A, B, C, D, P.v.Ts)
        ev = np.abs(np.linalg.eigvals(dm.Phi))
        assert ev.max() == pytest.approx(rho, abs=5e-4), phase
    # PBH: in R the integrator is unobservable from [i, ω, T_t, ψ̈] and observable with φ
    A, B, C, D, _ = nr.design_matrices(P, "R", "slack")
    scale = np.diag(1.0 / np.array([80, 400, 6000, 7, 110, 0.1, 2]))
    As, Cs = scale @ A @ np.linalg.inv(scale), C @ np.linalg.inv(scale)
    lam = [l for l in np.linalg.eigvals(As) if abs(l) < 1e-6][0]
    def rank(Cm):
        return np.linalg.matrix_rank(np.vstack([As - lam * np.eye(7), Cm]), tol=1e-8 * np.abs(As).max())
    assert rank(Cs[:4]) == 6 and rank(Cs) == 7


def test_plant_modes_and_transitions():
    plant = nr.build_plant(P, "slack_then_stiff")
    assert plant.mode_names == ("R_slack", "T_slack", "S_slack", "R_stiff", "T_stiff", "S_stiff")
    assert plant.initial_mode == "R_slack"
    names = [t.name for t in plant.transitions]
    assert "snug_slack" in names and "operator_stiffens_T" in names
    snug = plant.transitions[0]
    x = np.array([1.0, 400.0, 5000.0, 2 * np.pi + 0.001, 100.0, 0.01, 0.1])
    xp = snug.R @ x + snug.r
    T_row = nr.design_matrices(P, "T", "slack")[2][2]
    assert T_row @ xp == pytest.approx(T_row @ x)  # the twist and T_t are continuous
    assert xp[3] == pytest.approx(0.001)
    S = plant.mode("S_slack")
    assert not S.A[3].any() and not S.A[4].any()
    with pytest.raises(ValueError, match="unknown operator model 'tired'"):
        nr.build_plant(P, "tired")


def test_docs_parameter_table_is_the_code_table():
    from pathlib import Path
    doc = (Path(__file__).resolve().parents[1] / "docs" / "nutrunner.md").read_text()
    block = doc.split("<!-- parameter-table:begin -->\n")[1].split("\n<!-- parameter-table:end -->")[0]
    assert block.strip() == P.to_markdown().strip()
