"""MPC formulation and condensing (empc.mpc): laws, options, validation, oracle agreement."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.linalg import solve_discrete_are

from empc.discretise import DiscreteModel, discretise
from empc.mpc import (Bound, Input, Interval, LinearSignal, MPCSpec, Slack, Terminal, Track,
                      condense, solve_condensed, solve_direct)


def double_integrator(Ts: float = 1.0) -> DiscreteModel:
    A = np.array([[0.0, 1.0], [0.0, 0.0]])
    B = np.array([[0.0], [1.0]])
    return discretise(A, B, np.eye(2), np.zeros((2, 1)), Ts, state_names=("p", "v"))


DI_BOX = (Interval("p", -5.0, 5.0), Interval("v", -2.0, 2.0))


def unconstrained_law(c):
    """z = Kθ + k of an mpQP without active constraints, mapped to u_0 = K_u θ + k_u."""
    q = c.mpqp
    K = -np.linalg.solve(q.H, q.F)
    k = -np.linalg.solve(q.H, q.f)
    return c.first_move_law(K, k)


def batch_lq_gain(model, Hp, Qx, R):
    """u = -(ΓbᵀQbΓb + Rb)⁻¹ ΓbᵀQb Φb x0 for x_1..x_Hp, u_0..u_{Hp-1} (the first row)."""
    n, m = model.n, model.m
    Phib = np.vstack([np.linalg.matrix_power(model.Phi, j) for j in range(1, Hp + 1)])
    Gb = np.zeros((Hp * n, Hp * m))
    for j in range(1, Hp + 1):
        for i in range(j):
            Gb[(j - 1) * n:j * n, i * m:(i + 1) * m] = np.linalg.matrix_power(model.Phi, j - 1 - i) @ model.Gamma
    Qb = np.kron(np.eye(Hp), Qx)
    Rb = np.kron(np.eye(Hp), R)
    G = np.linalg.solve(Gb.T @ Qb @ Gb + Rb, Gb.T @ Qb @ Phib)
    return -G[:m]


# ---------------------------------------------------------------------------------------
# Unconstrained laws


def test_one_step_double_integrator_law_by_hand():
    # Ts = 1: Φ = [[1, 1], [0, 1]], Γ = [1/2, 1]. J = ‖x_1‖² + u_0²  ⇒
    # u_0 = -(ΓᵀΓ + 1)⁻¹ ΓᵀΦ x = -[1/2, 3/2]/(9/4) x = [-2/9, -2/3] x.
    spec = MPCSpec(Hp=1, inputs=(Input("u", R=1.0, prev=Interval("u_prev", -1, 1)),),
                   state_box=DI_BOX, tracks=(Track("p", 1.0), Track("v", 1.0)))
    c = condense(spec, double_integrator())
    Ku, ku = unconstrained_law(c)
    np.testing.assert_allclose(Ku, [[-2 / 9, -2 / 3, 0.0]], atol=1e-13)
    np.testing.assert_allclose(ku, [0.0], atol=1e-13)
    assert c.sizes == (3, 1, 0)
    assert c.theta_names == ("p", "v", "u_prev") and c.z_names == ("du[0]",)


@pytest.mark.parametrize("Hp", [3, 12])
def test_u_weighted_law_equals_batch_lq(Hp):
    model = double_integrator(0.2)
    spec = MPCSpec(Hp=Hp, inputs=(Input("u", R=0.3, prev=Interval("u_prev", -1, 1)),),
                   state_box=DI_BOX, tracks=(Track("p", 2.0), Track("v", 0.5)))
    Ku, _ = unconstrained_law(condense(spec, model))
    K = batch_lq_gain(model, Hp, np.diag([2.0, 0.5]), np.array([[0.3]]))
    np.testing.assert_allclose(Ku[:, :2], K, rtol=1e-10)
    # With R on u only, u_prev does not enter the law.
    assert abs(Ku[0, 2]) < 1e-12


@pytest.mark.parametrize("Hp", [2, 7])
def test_dare_terminal_gives_the_lqr_gain(Hp):
    model = double_integrator(0.2)
    Qx, R = np.diag([2.0, 0.5]), np.array([[0.3]])
    spec = MPCSpec(Hp=Hp, inputs=(Input("u", R=0.3, prev=Interval("u_prev", -1, 1)),),
                   state_box=DI_BOX, tracks=(Track("p", 2.0), Track("v", 0.5)),
                   terminal=Terminal("dare"))
    Ku, _ = unconstrained_law(condense(spec, model))
    P = solve_discrete_are(model.Phi, model.Gamma, Qx, R)
    K_lqr = np.linalg.solve(R + model.Gamma.T @ P @ model.Gamma, model.Gamma.T @ P @ model.Phi)
    np.testing.assert_allclose(Ku[:, :2], -K_lqr, rtol=1e-9)
    # Without the terminal cost a short horizon is a different (less aggressive) law.
    spec0 = MPCSpec(Hp=Hp, inputs=spec.inputs, state_box=DI_BOX, tracks=spec.tracks)
    Ku0, _ = unconstrained_law(condense(spec0, model))
    assert np.abs(Ku0[:, :2] + K_lqr).max() > 1e-3


def test_dare_terminal_in_delta_u_form_gives_the_augmented_lqr_gain():
    model = double_integrator(0.2)
    R, Rd = 0.1, 0.7
    spec = MPCSpec(Hp=4, inputs=(Input("u", R=R, R_delta=Rd, prev=Interval("u_prev", -1, 1)),),
                   state_box=DI_BOX, tracks=(Track("p", 1.0), Track("v", 0.2)),
                   terminal=Terminal("dare"))
    Ku, _ = unconstrained_law(condense(spec, model))
    # ξ = [x; u_{-1}], input Δu: ξ⁺ = [Φ Γ; 0 1] ξ + [Γ; 1] Δu, stage ξᵀ diag(Qx, R) ξ + Rd Δu².
    Pa = np.block([[model.Phi, model.Gamma], [np.zeros((1, 2)), np.eye(1)]])
    Ga = np.vstack([model.Gamma, np.eye(1)])
    Qa = np.diag([1.0, 0.2, R])
    P = solve_discrete_are(Pa, Ga, Qa, np.array([[Rd]]))
    Kd = -np.linalg.solve(Rd + Ga.T @ P @ Ga, Ga.T @ P @ Pa)  # Δu_0 = Kd ξ
    expected = Kd + np.array([[0.0, 0.0, 1.0]])               # u_0 = u_{-1} + Δu_0
    np.testing.assert_allclose(Ku, expected, rtol=1e-9, atol=1e-12)


def test_given_terminal_weight_enters_the_cost():
    model = double_integrator(0.5)
    base = dict(Hp=3, inputs=(Input("u", R=1.0, prev=Interval("u_prev", -1, 1)),),
                state_box=DI_BOX, tracks=(Track("p", 1.0),))
    Pt = np.diag([10.0, 1.0])
    c = condense(MPCSpec(**base, terminal=Terminal(Pt, target=(1.0, 0.0))), model)
    Ku, ku = unconstrained_law(c)
    # Batch solution with the terminal weight on x_Hp - [1, 0] added by hand.
    Qb = np.zeros((6, 6))
    Qb[np.ix_([0, 2, 4], [0, 2, 4])] = np.eye(3)
    Qb[4:, 4:] += Pt
    Phib = np.vstack([np.linalg.matrix_power(model.Phi, j) for j in (1, 2, 3)])
    Gb = np.zeros((6, 3))
    for j in range(1, 4):
        for i in range(j):
            Gb[2 * (j - 1):2 * j, i] = (np.linalg.matrix_power(model.Phi, j - 1 - i) @ model.Gamma)[:, 0]
    tgt = np.zeros(6)
    tgt[4] = 1.0
    Hb = Gb.T @ Qb @ Gb + np.eye(3)
    K = -np.linalg.solve(Hb, Gb.T @ Qb @ Phib)[0]
    Qt = np.zeros((6, 6))
    Qt[4:, 4:] = Pt  # the target enters only through the terminal term
    k = np.linalg.solve(Hb, Gb.T @ Qt @ tgt)[0]
    np.testing.assert_allclose(Ku[0, :2], K, rtol=1e-10)
    np.testing.assert_allclose(ku, [k], rtol=1e-10)
    assert abs(k) > 0.05


# ---------------------------------------------------------------------------------------
# Options


def test_control_horizon_equals_its_blocking_pattern_and_blocks_hold_u():
    model = double_integrator(0.2)
    common = dict(Hp=10, inputs=(Input("u", -1.0, 1.0, R_delta=0.1),), state_box=DI_BOX,
                  tracks=(Track("p", 1.0, "r"),), references=(Interval("r", -2, 2),))
    a = condense(MPCSpec(**common, Hc=3), model)
    b = condense(MPCSpec(**common, blocks=(1, 1, 8)), model)
    for k, v in a.mpqp.arrays().items():
        np.testing.assert_array_equal(v, b.mpqp.arrays()[k], err_msg=k)
    spec = MPCSpec(**common, blocks=(2, 3, 5))
    c = condense(spec, model)
    assert c.sizes == (4, 3, 6)  # 3 moves, u bounds once per block
    th = np.array([1.5, -0.5, 0.2, -1.0])
    z, _ = solve_condensed(c, th)
    u = c.inputs(th, z)[:, 0]
    assert np.all(u[0:2] == u[0]) and np.all(u[2:5] == u[2]) and np.all(u[5:] == u[5])
    ud, _ = solve_direct(spec, model, th)
    np.testing.assert_allclose(u, ud[:, 0], atol=1e-7)


def first_order():
    # x⁺ = 0.5 x + 0.5 u, y = x: static gain 1, so holding y = r needs u = r.
    return DiscreteModel(np.array([[0.5]]), np.array([[0.5]]), np.eye(1), np.zeros((1, 1)),
                         np.zeros(1), np.zeros(1), 1.0, state_names=("x",))


@pytest.mark.parametrize("weight, expect_offset", [("R_delta", False), ("R", True)])
def test_delta_u_weighting_holds_the_steady_state_u_weighting_does_not(weight, expect_offset):
    inp = Input("u", -5.0, 5.0, **{weight: 1.0})
    spec = MPCSpec(Hp=8, Hc=2, inputs=(inp,), state_box=(Interval("x", -5, 5),),
                   tracks=(Track("x", 1.0, 2.0),))
    c = condense(spec, first_order())
    th = np.array([2.0, 2.0])  # at the target, holding u = 2
    z, J = solve_condensed(c, th)
    u0 = c.first_move(th, z)[0]
    if expect_offset:
        assert u0 < 1.95 and J > 1.0  # penalising u pulls it off the holding value
    else:
        assert abs(u0 - 2.0) < 1e-12 and abs(J) < 1e-12


def scalar_soft(rho: float, lam: float):
    # x⁺ = x + u, Hp = 1, |u| ≤ 1 hard, x_1 ≤ 0 soft, cost (Δu)² + ρ ε² + λ ε.
    m = DiscreteModel(np.eye(1), np.eye(1), np.eye(1), np.zeros((1, 1)), np.zeros(1), np.zeros(1),
                      1.0, state_names=("x",))
    spec = MPCSpec(Hp=1, inputs=(Input("u", -1.0, 1.0, R_delta=1.0),),
                   state_box=(Interval("x", -3, 3),), bounds=(Bound("x", upper=0.0, soft="s"),),
                   slacks=(Slack("s", rho, lam),))
    return spec, m, condense(spec, m)


@pytest.mark.parametrize("rho, lam, x0, u_exp, eps_exp", [
    (1.0, 0.0, -0.5, 0.0, 0.0),      # feasible: no slack
    (1.0, 0.0, 0.5, -0.25, 0.25),    # min u² + (0.5+u)²
    (1.0, 0.5, 0.5, -0.375, 0.125),  # min u² + (0.5+u)² + 0.5(0.5+u)
    (1e6, 0.0, 3.0, -1.0, 2.0),      # u saturates, the rest is slack
])
def test_soft_constraint_slack_by_hand(rho, lam, x0, u_exp, eps_exp):
    spec, m, c = scalar_soft(rho, lam)
    th = np.array([x0, 0.0])
    z, J = solve_condensed(c, th)
    assert c.first_move(th, z)[0] == pytest.approx(u_exp, abs=1e-9)
    assert c.unscale_z(z)[-1] == pytest.approx(eps_exp, abs=1e-9)
    assert J == pytest.approx(u_exp ** 2 + rho * eps_exp ** 2 + lam * eps_exp, rel=1e-9, abs=1e-12)
    ud, Jd = solve_direct(spec, m, th)
    assert ud[0, 0] == pytest.approx(u_exp, abs=1e-7) and Jd == pytest.approx(J, rel=1e-7, abs=1e-9)


def test_hard_infeasible_is_reported():
    m = DiscreteModel(np.eye(1), np.eye(1), np.eye(1), np.zeros((1, 1)), np.zeros(1), np.zeros(1),
                      1.0, state_names=("x",))
    spec = MPCSpec(Hp=1, inputs=(Input("u", -1.0, 1.0, R_delta=1.0),),
                   state_box=(Interval("x", -3, 3),), bounds=(Bound("x", upper=0.0),))
    c = condense(spec, m)
    assert solve_condensed(c, [3.0, 0.0]) == (None, math.inf)
    assert solve_direct(spec, m, [3.0, 0.0]) == (None, math.inf)


def test_chosen_step_constraints():
    model = double_integrator(0.5)
    spec = MPCSpec(Hp=6, inputs=(Input("u", -1.0, 1.0, R_delta=0.01),), state_box=DI_BOX,
                   tracks=(Track("p", 1.0, 3.0),), bounds=(Bound("p", upper=1.0, steps=(2, 6)),))
    c = condense(spec, model)
    labels = [l for l in c.row_labels if l.startswith("p[")]
    assert labels == ["p[2] <= 1 (hard)", "p[6] <= 1 (hard)"]
    th = np.array([0.0, 0.0, 0.0])
    z, _ = solve_condensed(c, th)
    u = c.inputs(th, z)[:, 0]
    x = np.zeros(2)
    p = []
    for j in range(6):
        x = model.Phi @ x + model.Gamma[:, 0] * u[j]
        p.append(x[0])
    assert p[1] <= 1 + 1e-9 and p[5] <= 1 + 1e-9
    assert p[5] == pytest.approx(1.0, abs=1e-9)   # active at step 6
    assert max(p[2], p[3], p[4]) > 1.05            # free in between


def test_reference_relative_soft_bound_and_output_signals():
    # An output y = 2x with a bound y ≤ r + 0.5 (soft), r a parameter.
    m = DiscreteModel(np.array([[0.9]]), np.array([[0.1]]), np.array([[2.0]]), np.zeros((1, 1)),
                      np.zeros(1), np.zeros(1), 1.0, state_names=("x",))
    spec = MPCSpec(Hp=5, inputs=(Input("u", -10, 10, R_delta=1e-3),), state_box=(Interval("x", -5, 5),),
                   tracks=(Track("y", 1.0, "r"),), bounds=(Bound("y", upper=0.5, relative_to="r", soft="g"),),
                   slacks=(Slack("g", 1e4),), references=(Interval("r", -1, 1),))
    c = condense(spec, m, output_names=("y",))
    assert c.theta_names == ("x", "u_prev", "r")
    th = np.array([2.0, 0.0, 1.0])  # y_0 = 4 > r + 0.5: y_1 ≥ 2(1.8 − 1) = 1.6 > 1.5 → slack
    z, J = solve_condensed(c, th)
    assert c.unscale_z(z)[-1] > 0.05
    ud, Jd = solve_direct(spec, m, th, output_names=("y",))
    assert c.first_move(th, z)[0] == pytest.approx(ud[0, 0], rel=1e-6)
    assert J == pytest.approx(Jd, rel=1e-7)


def test_constant_rows_are_dropped_or_rejected():
    # The output y = e = 0.5 depends on nothing: y ≤ 1 always holds, y ≤ 0 never.
    m = DiscreteModel(np.array([[0.5]]), np.array([[1.0]]), np.zeros((1, 1)), np.zeros((1, 1)),
                      np.zeros(1), np.array([0.5]), 1.0, state_names=("x",))
    common = dict(Hp=2, inputs=(Input("u", -1, 1, R_delta=1.0),), state_box=(Interval("x", -1, 1),),
                  tracks=(Track("x", 1.0),))
    c = condense(MPCSpec(**common, bounds=(Bound("y", upper=1.0),)), m, ("y",))
    assert c.dropped_rows == ("y[1] <= 1 (hard)", "y[2] <= 1 (hard)")
    assert c.sizes == (2, 2, 4)
    with pytest.raises(ValueError, match=r"y\[1\] <= 0 \(hard\) cannot hold"):
        condense(MPCSpec(**common, bounds=(Bound("y", upper=0.0),)), m, ("y",))


def test_step_zero_rows_restrict_theta_and_derived_signals():
    model = double_integrator(0.5)
    sum_pv = LinearSignal("pv", (("p", 1.0), ("v", 2.0)))
    common = dict(Hp=3, inputs=(Input("u", -1, 1, R_delta=1.0),), state_box=DI_BOX,
                  tracks=(Track("pv", 1.0),), signals=(sum_pv,))
    # p + 2v ≤ 3 at step 0: a θ-only row (A = 0), kept since the box reaches p + 2v = 9.
    c = condense(MPCSpec(**common, bounds=(Bound("pv", upper=3.0, steps=(0,)),)), model)
    q = c.mpqp
    assert c.row_labels[-1] == "pv[0] <= 3 (hard)"
    assert np.all(q.A[-1] == 0)
    np.testing.assert_allclose(q.B[-1] / q.b[-1] / c.theta_scale, [-1 / 3, -2 / 3, 0.0], atol=1e-14)
    assert solve_condensed(c, [2.0, 1.0, 0.0])[0] is None      # p + 2v = 4 > 3
    assert solve_condensed(c, [2.0, 0.4, 0.0])[0] is not None
    assert solve_direct(c.spec, model, [2.0, 1.0, 0.0])[0] is None
    # p + 2v ≤ 10 holds over the whole box: dropped.
    c2 = condense(MPCSpec(**common, bounds=(Bound("pv", upper=10.0, steps=(0,)),)), model)
    assert c2.dropped_rows == ("pv[0] <= 10 (hard)",)
    with pytest.raises(ValueError, match=r"pv\[0\] <= -10 \(hard\) cannot hold for any θ in the box"):
        condense(MPCSpec(**common, bounds=(Bound("pv", upper=-10.0, steps=(0,)),)), model)
    with pytest.raises(ValueError, match=r"signals\[bad\]\.terms\[0\]: unknown signal 'q'"):
        condense(MPCSpec(**common | dict(signals=(sum_pv, LinearSignal("bad", (("q", 1.0),))))), model)


def test_first_move_law_matches_the_qp_in_an_active_region():
    model = double_integrator(0.2)
    spec = MPCSpec(Hp=8, Hc=3, inputs=(Input("u", -1.0, 1.0, R_delta=0.1),), state_box=DI_BOX,
                   tracks=(Track("p", 1.0, "r"),), bounds=(Bound("v", -1.0, 1.0),),
                   references=(Interval("r", -2, 2),))
    c = condense(spec, model)
    q = c.mpqp
    th = np.array([-1.0, 0.9, 0.0, 2.0])
    z, _ = solve_condensed(c, th)
    ths = c.scale_theta(th)
    act = np.flatnonzero(q.A @ z - q.b - q.B @ ths > -1e-9)
    assert act.size > 0
    # Region law from the KKT system with the active set fixed.
    na = act.size
    KKT = np.block([[q.H, q.A[act].T], [q.A[act], np.zeros((na, na))]])
    rhs_t = np.vstack([-q.F, q.B[act]])
    rhs_c = np.concatenate([-q.f, q.b[act]])
    K = np.linalg.solve(KKT, rhs_t)[:q.n]
    k = np.linalg.solve(KKT, rhs_c)[:q.n]
    Ku, ku = c.first_move_law(K, k)
    for d in ([0, 0, 0, 0], [0.002, -0.001, 0.003, 0.0]):
        t2 = th + np.array(d)
        z2, _ = solve_condensed(c, t2)
        assert Ku @ t2 + ku == pytest.approx(c.first_move(t2, z2), abs=1e-10)


# ---------------------------------------------------------------------------------------
# Oracle: condensed mpQP against the MPC written with states as variables


def oracle_case():
    # Two inputs, three states, blocking, two soft groups, chosen steps, a parameter
    # reference and a constant one, u and Δu weights, rate bounds, terminal weight.
    A = np.array([[0.0, 1.0, 0.0], [-2.0, -0.4, 1.0], [0.0, 0.0, -3.0]])
    B = np.array([[0.0, 0.0], [0.5, 0.0], [1.0, 2.0]])
    C = np.array([[1.0, 0.0, 0.0], [1.0, 0.0, 0.5]])
    D = np.array([[0.0, 0.0], [0.0, 0.1]])
    model = discretise(A, B, C, D, 0.1, state_names=("q", "qd", "w"))
    spec = MPCSpec(
        Hp=12, blocks=(1, 2, 3, 6),
        inputs=(Input("u1", -2.0, 2.0, -0.8, 0.8, R=0.05, R_delta=0.5),
                Input("u2", -1.0, 1.5, R_delta=0.2, prev=Interval("u2_prev", -1.0, 1.5, 1.5))),
        state_box=(Interval("q", -2, 2), Interval("qd", -3, 3), Interval("w", -1, 1)),
        tracks=(Track("q", 4.0, "r"), Track("y2", 0.5, 0.3)),
        bounds=(Bound("qd", -1.5, 1.5, soft="speed"), Bound("q", upper=1.2, steps=(3, 6, 12)),
                Bound("y2", -1.0, 1.0, steps=(2, 4, 8, 12), relative_to="r", soft="out")),
        slacks=(Slack("speed", 50.0, 2.0, 0.5), Slack("out", 200.0)),
        references=(Interval("r", -1.0, 1.0),),
        terminal=Terminal(np.diag([3.0, 1.0, 0.5])))
    return spec, model


@pytest.mark.slow
def test_oracle_agreement_at_random_parameters():
    spec, model = oracle_case()
    names = ("y1", "y2")
    c = condense(spec, model, names)
    p, n, m = c.sizes
    assert (p, n) == (6, 10)
    rng = np.random.default_rng(7)
    q = c.mpqp
    n_cmp = n_active = n_soft = 0
    for _ in range(60):
        th = rng.uniform(c.theta_min_phys, c.theta_max_phys)
        z, J = solve_condensed(c, th)
        ud, Jd = solve_direct(spec, model, th, names)
        if z is None:
            assert ud is None
            continue
        n_cmp += 1
        u0 = c.first_move(th, z)
        assert np.abs(u0 - ud[0]).max() <= 1e-6 * max(1.0, np.abs(ud[0]).max()), th
        assert J == pytest.approx(Jd, rel=1e-6, abs=1e-9)
        np.testing.assert_allclose(c.inputs(th, z), ud, atol=1e-5)
        slack_row = np.array([lab.startswith("eps_") for lab in c.row_labels])
        active = (q.A @ z - q.b - q.B @ c.scale_theta(th) > -1e-8) & ~slack_row
        n_active += bool(active.any())
        n_soft += bool(c.unscale_z(z)[-2:].max() > 1e-6)
    assert n_cmp >= 50 and n_active >= 20 and n_soft >= 10, (n_cmp, n_active, n_soft)


# ---------------------------------------------------------------------------------------
# Validation


@pytest.mark.parametrize("make, match", [
    (lambda: Track("p", -1.0), r"Track\(p\)\.weight: must be ≥ 0"),
    (lambda: Track("p", float("nan")), r"Track\(p\)\.weight: must not be NaN"),
    (lambda: Bound("p", 2.0, 1.0), r"Bound\(p\): lower = 2.0 > upper = 1.0"),
    (lambda: Bound("p"), r"both limits are infinite"),
    (lambda: Bound("p", upper=1.0, steps=(-1, 2)), r"Bound\(p\)\.steps: entries must be integers ≥ 0"),
    (lambda: Bound("p", upper=1.0, steps=(2, 2)), r"Bound\(p\)\.steps: duplicate steps"),
    (lambda: LinearSignal("s", ()), r"LinearSignal\(s\)\.terms: empty"),
    (lambda: Interval("x", 1.0, 1.0), r"box\[x\]: empty or degenerate"),
    (lambda: Interval("x", 2.0, 1.0), r"box\[x\]: empty"),
    (lambda: Interval("x", float("nan"), 1.0), r"box\[x\]\.lower: must not be NaN"),
    (lambda: Input("u", 1.0, -1.0), r"Input\(u\): lower = 1.0 > upper = -1.0"),
    (lambda: Input("u", -1.0, 1.0, R_delta=-2.0), r"Input\(u\)\.R_delta: must be ≥ 0"),
    (lambda: Input("u"), r"Input\(u\)\.prev: needed"),
    (lambda: Slack("s", 0.0), r"Slack\(s\)\.quadratic: must be > 0"),
    (lambda: MPCSpec(Hp=5, Hc=6, inputs=(Input("u", -1, 1),), state_box=DI_BOX),
     r"MPCSpec\.Hc: must be ≤ Hp = 5, got 6"),
    (lambda: MPCSpec(Hp=5, blocks=(2, 2), inputs=(Input("u", -1, 1),), state_box=DI_BOX),
     r"MPCSpec\.blocks: lengths \(2, 2\) sum to 4, not Hp = 5"),
    (lambda: MPCSpec(Hp=0, inputs=(Input("u", -1, 1),), state_box=DI_BOX), r"MPCSpec\.Hp"),
    (lambda: MPCSpec(Hp=5, inputs=(Input("u", -1, 1),), state_box=DI_BOX, tracks=(Track("p", 1, "rr"),)),
     r"tracks\[0\]\.reference: unknown reference parameter 'rr'"),
    (lambda: MPCSpec(Hp=5, inputs=(Input("u", -1, 1),), state_box=DI_BOX,
                     bounds=(Bound("p", upper=1, soft="g"),)), r"bounds\[0\]\.soft: unknown slack group 'g'"),
    (lambda: MPCSpec(Hp=5, inputs=(Input("u", -1, 1),), state_box=DI_BOX,
                     bounds=(Bound("p", upper=1, steps=(3, 9)),)), r"bounds\[0\]\.steps: step 9 > Hp = 5"),
    (lambda: MPCSpec(Hp=5, inputs=(Input("u", -1, 1),), state_box=DI_BOX, slacks=(Slack("g", 1.0),)),
     r"MPCSpec\.slacks: groups \['g'\] are used by no bound"),
    (lambda: Terminal("lqr"), r"Terminal\.weight: must be 'dare' or a matrix"),
    (lambda: Terminal(np.array([[1.0, 0.0], [0.0, -1.0]])), r"positive semidefinite"),
])
def test_spec_validation_names_the_field(make, match):
    with pytest.raises(ValueError, match=match):
        make()


@pytest.mark.parametrize("kw, match", [
    (dict(tracks=(Track("speed", 1.0),)), r"tracks\[0\]\.signal: unknown signal 'speed'; known: p, v"),
    (dict(bounds=(Bound("acc", upper=1.0),)), r"bounds\[0\]\.signal: unknown signal 'acc'"),
    (dict(state_box=(Interval("p", -1, 1),)), r"state_box: must name every state once; missing \['v'\]"),
    (dict(tracks=(Track("p", 0.0),), inputs=(Input("u", -1, 1),)), r"no weight on the decision variables"),
    (dict(inputs=(Input("u", -1, 1), Input("w", -1, 1))), r"MPCSpec\.inputs: 2 inputs for a model with m = 1"),
    (dict(tracks=(Track("p", 1.0),), inputs=(Input("u", -1, 1),), terminal=Terminal("dare")),
     r"'dare' needs R > 0"),
])
def test_model_dependent_validation(kw, match):
    base = dict(Hp=4, inputs=(Input("u", -1, 1, R_delta=1.0),), state_box=DI_BOX, tracks=(Track("p", 1.0),))
    base.update(kw)
    with pytest.raises(ValueError, match=match):
        condense(MPCSpec(**base), double_integrator())
