"""Tests of the exact mpQP solver (empc.mpqp).

Every solved problem is checked with ``verify`` against Clarabel at 10⁴ random
parameters unless stated otherwise: relative error ≤ 1e-6, no uncovered
feasible sample, no overlap with different laws.
"""


import numpy as np
import pytest

from empc.mpqp import (MPQP, solve, verify, load_npz, MPQPSolution, InfeasibleProblemError,
                       NotPositiveDefiniteError, IncompleteSolutionWarning)
from empc.models.nutrunner.mpqp_problems import tightening_mpqp
from empc.mpqp.problems import double_integrator, chain_of_masses, random_mpqp, DATA_DIR


def check(prob, sol, n=10_000, domain="box", **kw):
    rep = verify(prob, sol, n_samples=n, seed=1, domain=domain, **kw)
    assert rep.n_feasible > 0
    assert rep.max_rel_error <= 1e-6, rep
    assert rep.n_uncovered == 0, rep
    assert rep.n_overlap_conflicts == 0, rep
    assert sol.complete and sol.status == "complete"
    return rep


def laws(sol):
    """{active set: (K, k)} of a solution."""
    return {r.active: (r.K, r.k) for r in sol.regions}


# --------------------------------------------------------------- hand partitions
def test_1d_box_constraint_by_hand():
    # min ½z² − θz  s.t. −1 ≤ z ≤ 1, θ ∈ [−2, 2]:  z = clip(θ, −1, 1)
    prob = MPQP([[1.0]], [0.0], [[-1.0]], [[1.0], [-1.0]], [1.0, 1.0], [[0.0], [0.0]], [-2.0], [2.0])
    sol = solve(prob)
    assert len(sol.regions) == 3
    L = laws(sol)
    assert set(L) == {(), (0,), (1,)}
    np.testing.assert_allclose(L[()][0], [[1.0]], atol=1e-12)       # z = θ on [−1, 1]
    np.testing.assert_allclose(L[()][1], [0.0], atol=1e-12)
    np.testing.assert_allclose(L[(0,)][0], [[0.0]], atol=1e-12)     # z = 1 on [1, 2]
    np.testing.assert_allclose(L[(0,)][1], [1.0], atol=1e-12)
    np.testing.assert_allclose(L[(1,)][1], [-1.0], atol=1e-12)
    reg = {r.active: r for r in sol.regions}
    # dual law on (0,): λ = θ − 1 ;  on (1,): λ = −θ − 1
    np.testing.assert_allclose(reg[(0,)].L, [[1.0]], atol=1e-12)
    np.testing.assert_allclose(reg[(0,)].l, [-1.0], atol=1e-12)
    np.testing.assert_allclose(reg[(1,)].L, [[-1.0]], atol=1e-12)
    # region (0,) is exactly θ ∈ [1, 2]
    r0 = reg[(0,)]
    assert r0.contains([1.5]) and r0.contains([1.0 + 1e-10]) and not r0.contains([0.99])
    assert r0.contains([2.0]) and not r0.contains([2.01])
    for th, z in [(-1.7, -1.0), (-0.3, -0.3), (0.8, 0.8), (1.9, 1.0)]:
        np.testing.assert_allclose(sol.evaluate([th]), [z], atol=1e-12)
    check(prob, sol)


def test_1d_infeasible_part_of_box_by_hand():
    # min ½z²  s.t.  z ≥ θ, z ≤ 1,  θ ∈ [−2, 2]: z = max(θ, 0) for θ ≤ 1, infeasible for θ > 1
    prob = MPQP([[1.0]], [0.0], [[0.0]], [[-1.0], [1.0]], [0.0, 1.0], [[-1.0], [0.0]], [-2.0], [2.0])
    sol = solve(prob)
    L = laws(sol)
    assert set(L) == {(), (0,)}
    np.testing.assert_allclose(L[(0,)][0], [[1.0]], atol=1e-12)
    reg = {r.active: r for r in sol.regions}
    np.testing.assert_allclose(reg[(0,)].L, [[1.0]], atol=1e-12)  # λ = θ
    assert sol.locate([1.5]) == -1 and sol.evaluate([1.5]) is None
    assert sol.locate([3.0]) == -1                                  # outside the box
    np.testing.assert_allclose(sol.evaluate([0.7]), [0.7], atol=1e-12)
    Z = sol.evaluate_batch(np.array([[-1.0], [0.5], [1.2]]))
    np.testing.assert_allclose(Z[:2, 0], [0.0, 0.5], atol=1e-12)
    assert np.isnan(Z[2, 0])
    rep = check(prob, sol)
    assert abs(rep.n_feasible / rep.n_samples - 0.75) < 0.02       # θ ∈ [−2, 1] is 3/4 of the box


def test_2d_separable_by_hand():
    # min ½‖z‖² − θᵀz s.t. z ≤ 1 : z = min(θ, 1), four regions
    prob = MPQP(np.eye(2), np.zeros(2), -np.eye(2), np.eye(2), np.ones(2), np.zeros((2, 2)),
                -2 * np.ones(2), 2 * np.ones(2))
    sol = solve(prob)
    L = laws(sol)
    assert set(L) == {(), (0,), (1,), (0, 1)}
    np.testing.assert_allclose(L[(0,)][0], [[0, 0], [0, 1]], atol=1e-12)
    np.testing.assert_allclose(L[(0,)][1], [1, 0], atol=1e-12)
    np.testing.assert_allclose(L[(0, 1)][0], np.zeros((2, 2)), atol=1e-12)
    np.testing.assert_allclose(L[(0, 1)][1], [1, 1], atol=1e-12)
    reg = {r.active: r for r in sol.regions}
    np.testing.assert_allclose(reg[(0, 1)].L, np.eye(2), atol=1e-12)
    np.testing.assert_allclose(reg[(0, 1)].l, [-1, -1], atol=1e-12)
    # each region is a box quarter: 1.5 is in (0,) iff θ1 ≥ 1 and θ2 ≤ 1
    assert sol.regions[sol.locate([1.5, 0.0])].active == (0,)
    assert sol.regions[sol.locate([1.5, 1.5])].active == (0, 1)
    assert sol.regions[sol.locate([-1.0, 1.2])].active == (1,)
    check(prob, sol)


def test_2d_coupled_by_hand():
    # min ½z² − (θ1+θ2) z  s.t. |z| ≤ 1 : z = clip(θ1 + θ2, −1, 1) — hyperplanes θ1+θ2 = ±1
    prob = MPQP([[1.0]], [0.0], [[-1.0, -1.0]], [[1.0], [-1.0]], [1.0, 1.0], np.zeros((2, 2)),
                -np.ones(2), np.ones(2))
    sol = solve(prob)
    reg = {r.active: r for r in sol.regions}
    assert set(reg) == {(), (0,), (1,)}
    np.testing.assert_allclose(reg[()].K, [[1, 1]], atol=1e-12)
    E = reg[(0,)].E
    # the only non-box facet of region (0,) is θ1 + θ2 ≥ 1
    inner = [row / np.linalg.norm(row) for row in E if abs(abs(row[0]) - abs(row[1])) < 1e-12
             and row[0] != 0]
    assert len(inner) == 1
    np.testing.assert_allclose(inner[0], -np.ones(2) / np.sqrt(2), atol=1e-12)
    check(prob, sol)


# ----------------------------------------------------------- double integrator
@pytest.mark.parametrize("N, expected", [(2, 9), (5, 43), (10, None), (15, None)])
def test_double_integrator(N, expected):
    prob = double_integrator(N)
    sol = solve(prob)
    if expected is not None:
        assert len(sol.regions) == expected      # PPOPT finds the same numbers
    assert len(sol.regions) >= 9
    # each active set once
    assert len({r.active for r in sol.regions}) == len(sol.regions)
    check(prob, sol)
    # unconstrained LQR law near the origin: the region of the empty active set contains 0
    r0 = sol.regions[sol.locate([0.0, 0.0])]
    assert r0.active == ()


def test_chain_of_masses_small():
    prob = chain_of_masses(2, 1, N=5)
    sol = solve(prob)
    check(prob, sol, n=10_000)
    # 1844 facets where 𝒜 ⊕ i breaks LICQ and no boundary hyperplane is known: the exchange
    # step settles all but the facets split between several neighbours
    st = sol.stats
    assert len(sol.regions) == 857
    assert st["exchange_facets"] >= 1500
    assert st["degenerate_facets"] <= 300
    assert st["unresolved_facets"] == 0


# ------------------------------------------------------------------ degeneracy
def test_primal_degenerate_licq_broken_corner():
    # z1 ≤ 1, z2 ≤ 1 and the redundant z1 + z2 ≤ 2 through their corner: three
    # constraints active at z = (1,1) in R² (LICQ broken); z = min(θ, 1)
    A = np.array([[1.0, 0], [0, 1], [1, 1]])
    prob = MPQP(np.eye(2), np.zeros(2), -np.eye(2), A, [1.0, 1, 2], np.zeros((3, 2)),
                -3 * np.ones(2), 3 * np.ones(2))
    sol = solve(prob)
    rng = np.random.default_rng(3)
    T = rng.uniform(-3, 3, (2000, 2))
    np.testing.assert_allclose(sol.evaluate_batch(T), np.minimum(T, 1), atol=1e-10)
    check(prob, sol)


def test_primal_degenerate_mpqp_facets_through_one_point():
    # Three constraints whose hyperplanes in θ all pass through θ = 0
    H = np.eye(2)
    A = np.array([[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]])
    B = np.array([[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]])
    prob = MPQP(H, np.array([-1.0, -1.0]), np.zeros((2, 2)), A, np.zeros(3), B, -np.ones(2), np.ones(2))
    sol = solve(prob)
    check(prob, sol)


def test_duplicated_and_zero_rows():
    base = random_mpqp(2, 4, 8, seed=5)
    A = np.vstack([base.A, base.A[:3], np.zeros((3, 4))])
    b = np.concatenate([base.b, base.b[:3], [1.0, 0.9, 5.0]])
    # zero rows: 0 ≤ 1 − θ1 + 0.2θ2 (cuts the box), 0 ≤ 0.9 + θ2 (cuts), 0 ≤ 5 (void)
    B = np.vstack([base.B, base.B[:3], [[-1.0, 0.2], [0.0, 1.0], [0.0, 0.0]]])
    prob = MPQP(base.H, base.f, base.F, A, b, B, base.theta_min, base.theta_max)
    sol = solve(prob)
    assert sol.stats["zero_rows"] == 3 and sol.stats["duplicate_rows"] == 3
    ref = solve(MPQP(base.H, base.f, base.F, A[:8], b[:8], B[:8], base.theta_min, base.theta_max))
    # same partition restricted to the parameter constraints: every region law of sol is one of ref
    refl = laws(ref)
    for r in sol.regions:
        assert r.active in refl
        np.testing.assert_allclose(r.K, refl[r.active][0], atol=1e-9)
    assert sol.locate([0.95, -0.95]) == -1 and sol.locate([0.0, 0.0]) >= 0
    rep = check(prob, sol)
    # the two zero rows remove the parts θ1 > 1 + 0.2θ2 and θ2 < −0.9 of the box
    T = np.random.default_rng(1).uniform(-1, 1, (10_000, 2))
    frac = np.mean((T[:, 0] <= 1 + 0.2 * T[:, 1]) & (T[:, 1] >= -0.9))
    assert abs(rep.n_feasible / 10_000 - frac) < 1e-3


def test_dual_degenerate_weakly_active():
    # z2 ≤ 0 is active with λ ≡ 0 everywhere (weakly active); z1 ≤ θ2
    prob = MPQP(np.eye(2), np.zeros(2), np.array([[-1.0, 0.0], [0.0, 0.0]]),
                np.array([[0.0, 1.0], [1.0, 0.0]]), np.zeros(2), np.array([[0.0, 0.0], [0.0, 1.0]]),
                -np.ones(2), np.ones(2))
    sol = solve(prob)
    T = np.random.default_rng(0).uniform(-1, 1, (3000, 2))
    Z = sol.evaluate_batch(T)
    np.testing.assert_allclose(Z[:, 0], np.minimum(T[:, 0], T[:, 1]), atol=1e-10)
    np.testing.assert_allclose(Z[:, 1], 0.0, atol=1e-10)
    check(prob, sol)


def test_equality_as_two_inequalities_lower_dimensional_regions():
    # z1 = 0.5 written as z1 ≤ 0.5, −z1 ≤ −0.5 (LICQ broken when both active,
    # the region of {z1 ≤ .5} alone is lower-dimensional); |z2| ≤ 1
    A = np.array([[1.0, 0], [-1, 0], [0, 1], [0, -1]])
    prob = MPQP(np.eye(2), np.zeros(2), -np.eye(2), A, [0.5, -0.5, 1, 1], np.zeros((4, 2)),
                -2 * np.ones(2), 2 * np.ones(2))
    sol = solve(prob)
    T = np.random.default_rng(0).uniform(-2, 2, (3000, 2))
    Z = sol.evaluate_batch(T)
    np.testing.assert_allclose(Z[:, 0], 0.5, atol=1e-10)
    np.testing.assert_allclose(Z[:, 1], np.clip(T[:, 1], -1, 1), atol=1e-10)
    check(prob, sol)


@pytest.mark.parametrize("p, n, m, seed", [(2, 5, 10, 0), (3, 6, 15, 1), (4, 8, 20, 2), (2, 10, 30, 3)])
def test_random(p, n, m, seed):
    prob = random_mpqp(p, n, m, seed)
    sol = solve(prob)
    assert len(sol.regions) > 1
    check(prob, sol)


def test_badly_scaled_problem():
    base = random_mpqp(3, 5, 12, seed=7)
    sz = np.array([1e3, 1e-2, 1.0, 10.0, 1e-3])           # z = Sz ẑ
    sth = np.array([1e4, 1e-3, 1.0])                     # θ = Sθ θ̂
    H = base.H / np.outer(sz, sz)
    F = (base.F / sz[:, None]) / sth[None, :]
    f = base.f / sz
    rs = np.logspace(-3, 3, 12)[:, None]                # row scaling of the constraints
    A = rs * base.A / sz[None, :]
    b = rs[:, 0] * base.b
    B = rs * base.B / sth[None, :]
    prob = MPQP(H, f, F, A, b, B, base.theta_min * sth, base.theta_max * sth)
    sol = solve(prob)
    ref = solve(base)
    assert len(sol.regions) == len(ref.regions)
    assert {r.active for r in sol.regions} == {r.active for r in ref.regions}
    check(prob, sol)


# ------------------------------------------------- thin regions, LP certificates
def _di_delta_u_mpc(Ts, Hp):
    """Double integrator MPC in Δu form with |v| ≤ 2 at every step (θ = [p, v, u_prev])."""
    from empc.discretise import discretise
    from empc.mpc import Bound, Input, Interval, MPCSpec, Track, condense
    model = discretise(np.array([[0.0, 1.0], [0.0, 0.0]]), np.array([[0.0], [1.0]]), np.eye(2),
                       np.zeros((2, 1)), Ts, state_names=("p", "v"))
    spec = MPCSpec(Hp=Hp, inputs=(Input("u", -1.0, 1.0, R_delta=0.1, prev=Interval("u_prev", -1, 1)),),
                   state_box=(Interval("p", -5.0, 5.0, 5.0), Interval("v", -2.0, 2.0, 2.0)),
                   tracks=(Track("p", 1.0), Track("v", 0.1)), bounds=(Bound("v", -2.0, 2.0),))
    return condense(spec, model).mpqp


@pytest.mark.slow
@pytest.mark.parametrize("Ts", [1.0, 0.5])
def test_delta_u_mpc_with_state_bounds_has_no_overlaps(Ts):
    # reported: 8 overlap conflicts (samples in two regions with different laws) at Ts = 1, Hp = 6
    prob = _di_delta_u_mpc(Ts, 6)
    sol = solve(prob)
    rep = verify(prob, sol, n_samples=10_000, seed=0)
    assert rep.n_overlap_conflicts == 0 and rep.n_uncovered == 0 and rep.max_rel_error <= 1e-6, rep
    check(prob, sol)


def _true_cr_rows(prob, active):
    """Rows ``Gt t <= gt`` (unit rows, normalised t, box rows included) of the critical region
    of ``active`` rebuilt from the KKT system of the problem data: independent of the
    solver's own code."""
    a = list(active)
    n, p, k = prob.n, prob.p, len(a)
    N = np.setdiff1d(np.arange(prob.m), a)
    KKT = np.block([[prob.H, prob.A[a].T], [prob.A[a], np.zeros((k, k))]])
    s0 = np.linalg.solve(KKT, np.concatenate([-prob.f, prob.b[a]]))
    sT = np.linalg.solve(KKT, np.vstack([-prob.F, prob.B[a]]))
    G = np.vstack([-sT[n:], prob.A[N] @ sT[:n] - prob.B[N]])       # G θ <= g: λ >= 0, slack >= 0
    g = np.concatenate([s0[n:], prob.b[N] - prob.A[N] @ s0[:n]])
    sc, c = (prob.theta_max - prob.theta_min) / 2, (prob.theta_max + prob.theta_min) / 2
    Gt, gt = G * sc, g - G @ c
    nr = np.linalg.norm(Gt, axis=1)
    Gt = np.vstack([Gt[nr > 1e-12] / nr[nr > 1e-12, None], np.eye(p), -np.eye(p)])
    gt = np.concatenate([gt[nr > 1e-12] / nr[nr > 1e-12], np.ones(2 * p)])
    return Gt, gt


def _true_chebyshev_radius(prob, active):
    """Chebyshev radius (normalised t) of CR_active rebuilt from the KKT system of the problem
    data, by scipy's linprog: independent of the solver's own LP code."""
    from scipy.optimize import linprog
    Gt, gt = _true_cr_rows(prob, active)
    p = prob.p
    res = linprog(np.r_[np.zeros(p), -1.0], A_ub=np.hstack([Gt, np.ones((Gt.shape[0], 1))]), b_ub=gt,
                  bounds=[(None, None)] * p + [(None, 1.0)], method="highs")
    return -res.fun if res.status == 0 else -np.inf


@pytest.mark.parametrize("make", [lambda: chain_of_masses(2, 1, N=5), lambda: tightening_mpqp("hp60")],
                         ids=["chain N=5", "nutrunner Hp=60"])
def test_stored_regions_lie_inside_their_true_critical_regions(make):
    # the stored rows of a region are the facets the solver found; if it missed one, the
    # stored polytope is larger than the critical region and overlaps its neighbours by a
    # sliver that random samples rarely hit (a facet oracle that dropped facets of radius
    # ~1e-6 passed verify with 3000 samples, with rows violated by up to 0.46 here).  Each
    # region's vertices (scipy's Qhull halfspace intersection) must satisfy every row of
    # the critical region rebuilt from the KKT system.
    from scipy.spatial import HalfspaceIntersection
    prob = make()
    sol = solve(prob)
    sc, c0 = (prob.theta_max - prob.theta_min) / 2, (prob.theta_max + prob.theta_min) / 2
    eye = np.eye(prob.p)
    worst = -np.inf
    for r in sol.regions:
        Es = np.vstack([r.E * sc, eye, -eye])
        es = np.concatenate([r.e - r.E @ c0, np.ones(2 * prob.p)])
        V = HalfspaceIntersection(np.hstack([Es, -es[:, None]]), (r.center - c0) / sc).intersections
        Gt, gt = _true_cr_rows(prob, r.active)
        worst = max(worst, float((Gt @ V.T - gt[:, None]).max()))
    assert worst <= 1e-8, worst


@pytest.mark.slow
def test_thin_regions_are_real_and_do_not_overlap():
    # chain of masses N = 10 has regions ~1e-7 thin.  DAQP's proximal LP returned Chebyshev
    # "balls" violating rows by ~4e-7 there, which the certificate accepted because its
    # feasibility tolerance was scaled by the largest |e| of the region (rows with a tiny
    # t-part have huge offsets): 5 empty active sets were kept as regions, and centres outside
    # their region gave negative slacks to the facet tests, which then dropped true facets
    # (an overlap with a wrong law, error 3.6e3, depending on the ray directions).
    prob = chain_of_masses(2, 1, N=10)
    sol = solve(prob)
    # pieces of radius ~3e-8 where the QP 5e-8 beyond the facet still gives the region's own
    # active set are covered by it (refusing that left 3 pieces unresolved)
    assert sol.stats["unresolved_facets"] == 0
    thin = [r for r in sol.regions if r.radius < 1e-5]
    assert thin                                   # the case this test is about
    for r in thin:
        assert _true_chebyshev_radius(prob, r.active) > 1e-9, r.active
    for r in sol.regions:                         # the stored centre is inside the stored rows
        assert np.all(r.E @ r.center <= r.e + 1e-9)
    rep = verify(prob, sol, n_samples=3000, seed=1)
    assert rep.n_overlap_conflicts == 0 and rep.n_uncovered == 0 and rep.max_rel_error <= 1e-6, rep


@pytest.mark.parametrize("kernel", [False, True], ids=["numpy", "C kernel"])
def test_lp_certificate_is_not_loosened_by_far_rows(kernel):
    from empc.mpqp import lp as _lp, _ckernel
    with _lp.kernel_certificates(_ckernel.load() if kernel else None):
        _far_row_cases(_lp)


def _far_row_cases(_lp):
    # max x1 s.t. x1 <= 1, -x1 <= 1, x2 <= 1, -x2 <= 1 and a far row x1 + x2 <= 1e8;
    # a point that violates x1 <= 1 by 3e-7 (with exact multipliers) must not be accepted as
    # it is: either rejected or polished onto its active rows
    A = np.array([[1.0, 0], [-1, 0], [0, 1], [0, -1], [1, 1]])
    bu = np.array([1.0, 1, 1, 1, 1e8])
    bl = np.full(5, -1e30)
    c = np.array([-1.0, 0.0])
    lam = np.array([1.0, 0, 0, 0, 0])
    ok, x = _lp._certify(c, A, bu, bl, np.array([1.0 + 3e-7, 0.3]), lam)
    assert not ok or (A @ x - bu).max() <= 1e-10
    # a violation the active rows cannot repair (x2 <= 1 violated, not active) is rejected
    ok, x = _lp._certify(c, A, bu, bl, np.array([1.0, 1.0 + 3e-7]), lam)
    assert not ok
    ok, x = _lp._certify(c, A, bu, bl, np.array([1.0, 0.3]), lam)
    assert ok and np.array_equal(x, [1.0, 0.3])


def test_unsolved_highs_lp_is_retried_not_taken_as_empty(monkeypatch):
    # thesis nutrunner: the Chebyshev LP of the critical region of {8, 87} (rows in
    # normalised t, offsets up to 6) hits DAQP's iteration limit, and HiGHS at 1e-10
    # tolerances stopped without a status; the region (radius 1.68e-6) was taken as
    # empty, and facets of its neighbours were left unresolved (a gap in the partition)
    from empc.mpqp import lp as _lp
    from empc.mpqp.solver import _Explorer
    prob = tightening_mpqp("thesis")
    # the LP as captured: the numpy rows bit for bit, DAQP at its default primal tolerance
    # (and DAQP's iteration cap, and HiGHS' presolve, of that time: without presolve
    # HiGHS solves this LP at 1e-10 at once, checked below)
    monkeypatch.setattr(_lp, "DAQP_LP_PRIMAL_TOL", 1e-6)
    monkeypatch.setattr(_lp, "DAQP_LP_ITER_LIMIT", 400)
    h = _lp._highs_instance()
    h.setOptionValue("presolve", "on")
    try:
        ex = _Explorer(prob, tuning={"c_kernel": False})
        r0 = _lp.LPStats.highs_retries
        d = ex._region((8, 87))
    finally:
        h.setOptionValue("presolve", "off")
    assert d is not None
    assert _lp.LPStats.highs_retries > r0                  # the path this test is about
    ex = _Explorer(prob, tuning={"c_kernel": False})
    d0 = ex._region((8, 87))
    assert d0 is not None and d0["radius"] == pytest.approx(d["radius"], abs=2e-10)
    orig = tuple(int(i) for i in ex.kept[[8, 87]])
    assert d["radius"] == pytest.approx(_true_chebyshev_radius(prob, orig), rel=1e-6)
    assert d["radius"] == pytest.approx(1.6775e-6, rel=1e-4)
    assert np.all(d["E"] @ d["center"] + d["radius"] <= d["e"] + 1e-8)
    # the C kernel's rows (equal up to round-off) and DAQP's tolerance of the solver give
    # the same region; there DAQP's answer passes the certificate, whose rows hold to
    # 1e-10 (1 + |A_i|·|x|)
    monkeypatch.undo()
    dk = _Explorer(prob)._region((8, 87))
    assert dk is not None and dk["radius"] == pytest.approx(d["radius"], abs=2e-10)


@pytest.mark.parametrize("c, nrm, warm, off, r", [
    # a facet piece of radius 1.9e-8 of region {11, 75}; beyond it the region of {11, 73}
    # (radius 4.1e-8) reaches less than 5e-8 past the facet, the old smallest step
    ([-0.9999999808556056, 0.3776683765592424, -0.36968989938508134, 0.5564882177052901,
      -0.3277249053508049, -0.9995503683135086, -0.02994822855023557, 0.9999999808556056, 0.70383145412724],
     [-5.7873569333816066e-08, -2.101507726560888e-05, -7.461640447063999e-06, -7.697605400043934e-05,
      6.7136790929428025e-06, -0.9998082672771781, -0.019581169945969208, -7.194077347919239e-09,
      2.342438988807087e-07], (11, 75), 0.9998951439563821, 1.9e-8),
    # a facet of {8,} (piece radius 8.7e-5) with the region of {8, 87} beyond it (the LP above)
    ([-0.9999127011396347, 0.41795864706788194, -0.5578057554321011, 0.8885305188970891,
      -0.47772495481390614, -0.9927747435584307, -0.12947275588539728, 0.9999127011396347, 0.9999127011396347],
     [-4.486507423003389e-06, -0.0008953763953851467, -0.000345272362168746, -0.0030010931092350943,
      3.708714052488332e-05, -0.9939340117002625, -0.10993275875751139, -8.002554389762164e-06,
      -0.000200015038403648], (8,), 0.9979164518346504, 8.7e-5),
    # a piece of radius 1.8e-7 of region {75, 128}: the region of {73, 128} (radius 4.5e-8)
    # contains the points 1e-8 beyond it, but not those 5e-8 or 5e-9 beyond
    ([0.9999998215058475, 0.5965843119083721, -0.6207046514720324, 0.8350941535276154,
      -0.54249382861277, -0.9994700403995814, -0.03535973713854519, -0.9999998215058475, 0.9999998215058475],
     [-5.40887981499011e-08, -2.0019915970800987e-05, -7.104793427953524e-06, -7.092022973942836e-05,
      6.587480699175184e-06, -0.9998154405359584, -0.019211437766201375, -6.223771302011698e-09,
      7.00637938358906e-07], (75, 128), 0.9998952105805479, 1.78e-7),
])
def test_neighbour_across_thin_facet_pieces(c, nrm, warm, off, r):
    # facet pieces (Chebyshev centre c, radius r) of the thesis nutrunner that the
    # geometric step left unresolved (possible partition gaps) before the HiGHS retry and
    # the smaller steps of neighbour_at
    from empc.mpqp.solver import _Explorer
    ex = _Explorer(tightening_mpqp("thesis"))
    c, nrm = np.array(c), np.array(nrm)
    res = ex.neighbour_at(c, r, nrm, warm, off)
    assert isinstance(res, tuple), res
    S, d2 = res
    assert S != warm
    assert np.max(d2["E"] @ c - d2["e"]) <= 1e-7                 # contains the facet point
    assert d2["radius"] >= ex.min_radius
    assert nrm @ d2["center"] > off                               # lies beyond the facet
    assert ex.qp_active_set(d2["center"]) == S                    # and is S's critical region


def test_facet_piece_next_to_a_region_below_min_radius_is_thin_not_unresolved():
    # captured from a thesis solve: region {0, 4, 119} (radius 1.07e-8) has a facet piece
    # (radius 9.0e-9) beyond which the QP gives {0, 4, 119, 120}, whose region is real but
    # of radius 9.0e-9 < min_radius = 1e-8, so the exploration drops it.  That piece is
    # counted as "thin" (a sliver of the partition thinner than min_radius), not as an
    # unresolved piece (a possible gap of unknown size)
    from empc.mpqp.solver import _Explorer
    prob = tightening_mpqp("thesis")
    ex = _Explorer(prob)
    AS, j = (0, 4, 119), 117
    data = ex.region(AS)
    assert data is not None and data["radius"] == pytest.approx(1.067e-8, rel=1e-2)
    fac = ex.facets(data)
    dup, fc, fr = fac[j]
    if fc is None:
        fc, fr = ex.facet_ball(data, j, dup)
    nrm, off = data["E"][j], data["e"][j]
    assert ex.neighbour_at(fc, fr, nrm, AS, off) == "thin"
    beyond = (0, 4, 119, 120)
    assert ex.region(beyond) is None
    assert ex._thin_region_contains(beyond, fc, fc + 1e-8 * nrm)
    found = ex.cover_facet(data, j, dup, fc, fr)
    assert found == [] and ex.n_thin == 1 and ex.n_unresolved == 0
    # with min_radius below that region's radius it is kept, and the piece is covered by it
    ex2 = _Explorer(prob, min_radius=5e-9)
    res = ex2.neighbour_at(fc, fr, nrm, AS, off)
    assert isinstance(res, tuple) and res[0] == beyond
    assert res[1]["radius"] == pytest.approx(9.0e-9, rel=1e-2)


# ------------------------------------------------------------------- errors
def test_semidefinite_H_error_and_regularisation():
    H = np.array([[1.0, 0.0], [0.0, 0.0]])
    prob = MPQP(H, np.zeros(2), -np.eye(2), np.vstack([np.eye(2), -np.eye(2)]), np.ones(4),
                np.zeros((4, 2)), -2 * np.ones(2), 2 * np.ones(2))
    with pytest.raises(NotPositiveDefiniteError, match="regularize"):
        solve(prob)
    sol = solve(prob, regularize=1e-8)
    assert len(sol.regions) >= 3
    check(prob, sol, regularize=1e-8)


def test_infeasible_everywhere_error():
    prob = MPQP([[1.0]], [0.0], [[0.0]], [[1.0], [-1.0]], [-1.0, -1.0], [[0.1], [0.1]], [-1.0], [1.0])
    with pytest.raises(InfeasibleProblemError, match="infeasible"):
        solve(prob)
    prob0 = MPQP([[1.0]], [0.0], [[0.0]], [[0.0]], [-1.0], [[0.0]], [-1.0], [1.0])
    with pytest.raises(InfeasibleProblemError, match="row 0"):
        solve(prob0)


@pytest.mark.parametrize("field, value, msg", [
    ("H", np.array([[1.0, 2.0], [0.0, 1.0]]), "symmetric"),
    ("H", np.array([[1.0, np.nan], [np.nan, 1.0]]), "finite"),
    ("f", np.zeros(3), "f must have shape"),
    ("F", np.zeros((2, 3)), "F must have shape"),
    ("b", np.zeros(3), "b must have shape"),
    ("B", np.zeros((3, 2)), "B must have shape"),
    ("theta_max", np.array([1.0, -5.0]), "theta_max must exceed theta_min"),
])
def test_bad_input_names_field(field, value, msg):
    args = dict(H=np.eye(2), f=np.zeros(2), F=np.zeros((2, 2)), A=np.eye(2), b=np.ones(2),
                B=np.zeros((2, 2)), theta_min=-np.ones(2), theta_max=np.ones(2))
    args[field] = value
    with pytest.raises(ValueError, match=msg):
        MPQP(**args)


def test_bad_options():
    prob = double_integrator(2)
    with pytest.raises(ValueError, match="max_regions"):
        solve(prob, max_regions=0)
    with pytest.raises(ValueError, match="time_limit"):
        solve(prob, time_limit=-1)
    with pytest.raises(ValueError, match="workers"):
        solve(prob, workers=0)


# ------------------------------------------------------------ budget / time
def test_region_budget_partial_result():
    prob = double_integrator(10)
    with pytest.warns(IncompleteSolutionWarning, match="max_regions"):
        sol = solve(prob, max_regions=7)
    assert len(sol.regions) == 7 and not sol.complete and sol.status == "max_regions"
    full = solve(prob)
    fl = laws(full)
    for r in sol.regions:                       # the partial regions are true regions
        np.testing.assert_allclose(r.K, fl[r.active][0], atol=1e-9)
    rep = verify(prob, sol, n_samples=2000)
    assert rep.max_rel_error <= 1e-6 and rep.n_uncovered > 0


def test_time_limit_partial_result():
    prob = chain_of_masses(2, 2, N=10)                  # ~14 000 regions, ~20 CPU s in full
    with pytest.warns(IncompleteSolutionWarning, match="time_limit"):
        sol = solve(prob, time_limit=1.0)
    assert sol.status == "time_limit" and not sol.complete
    assert len(sol.regions) >= 1 and sol.stats["queued"] > 0
    assert sol.stats["seconds"] < 1.0 + 2.0
    rep = verify(prob, sol, n_samples=2000)              # what is kept is exact
    assert rep.max_rel_error <= 1e-6 and rep.n_overlap_conflicts == 0 and rep.n_uncovered > 0


@pytest.mark.parametrize("workers", [1, 2])
def test_time_limit_is_checked_inside_long_expansions(workers):
    # thesis-size nutrunner (m = 150, p = 9): one region expansion can take seconds
    # (hundreds of facet LPs, degenerate facets resolved piece by piece), so the limit
    # must be checked inside it; a run with time_limit=120 used to overrun to 324 s
    import time
    prob = tightening_mpqp("thesis")
    limit = 3.0
    t0 = time.perf_counter()
    with pytest.warns(IncompleteSolutionWarning, match=r"time_limit: time limit 3 s"):
        sol = solve(prob, time_limit=limit, workers=workers)
    elapsed = time.perf_counter() - t0
    assert elapsed < limit + 2.0, elapsed
    assert sol.status == "time_limit" and not sol.complete
    assert sol.stats["seconds"] < limit + 2.0
    assert sol.stats["queued"] > 0
    assert all(r.radius >= 1e-8 for r in sol.regions)   # partial result: the regions expanded in time


# ----------------------------------------------------------- parallel, io
def test_parallel_matches_serial():
    prob = double_integrator(10)
    s1 = solve(prob)
    s2 = solve(prob, workers=2)
    assert {r.active for r in s1.regions} == {r.active for r in s2.regions}


def test_serialisation_roundtrip(tmp_path):
    prob = random_mpqp(3, 5, 12, seed=4)
    sol = solve(prob)
    path = tmp_path / "sol.npz"
    sol.to_npz(path)
    back = MPQPSolution.from_npz(path)
    assert len(back.regions) == len(sol.regions) and back.status == "complete"
    T = np.random.default_rng(0).uniform(-1, 1, (500, 3))
    np.testing.assert_array_equal(back.evaluate_batch(T), sol.evaluate_batch(T))
    for a, b in zip(sol.regions, back.regions):
        assert a.active == b.active
        np.testing.assert_array_equal(a.L, b.L)


def test_against_cvxpy_spot_check():
    import cvxpy as cp
    prob = chain_of_masses(2, 2, N=5)
    sol = solve(prob)
    z = cp.Variable(prob.n)
    th = cp.Parameter(prob.p)
    qp = cp.Problem(cp.Minimize(0.5 * cp.quad_form(z, cp.psd_wrap(prob.H)) + (prob.f + prob.F @ th) @ z),
                    [prob.A @ z <= prob.b + prob.B @ th])
    rng = np.random.default_rng(2)
    checked = 0
    for _ in range(40):
        th.value = rng.uniform(prob.theta_min, prob.theta_max)
        qp.solve(solver=cp.CLARABEL)
        ze = sol.evaluate(th.value)
        if qp.status == "optimal":
            assert ze is not None
            np.testing.assert_allclose(ze, z.value, atol=1e-5)
            checked += 1
        else:
            assert ze is None
    assert checked >= 10


def test_dual_law_satisfies_kkt():
    prob = double_integrator(5)
    sol = solve(prob)
    for r in sol.regions:
        th = r.center
        z = r.z(th)
        lam = r.dual(th)
        a = list(r.active)
        grad = prob.H @ z + prob.f + prob.F @ th + prob.A[a].T @ lam
        assert np.abs(grad).max() <= 1e-9 * (1 + np.abs(prob.F).max())
        assert np.all(lam >= -1e-9)
        np.testing.assert_allclose(prob.A[a] @ z, prob.b[a] + prob.B[a] @ th, atol=1e-9)


# ------------------------------------------------------------------ nutrunner
def test_nutrunner_hp60():
    prob = load_npz(DATA_DIR / "nutrunner_tightening_hp60_hc2_mpqp.npz")
    assert (prob.p, prob.n, prob.m) == (9, 3, 29)
    sol = solve(prob)
    assert sol.stats["zero_rows"] == 4
    assert 115 <= len(sol.regions) <= 130
    rep = check(prob, sol, n=10_000, domain="feasible")
    assert rep.n_feasible >= 200


def test_tuning_switches_do_not_change_the_partition():
    prob = double_integrator(8)
    ref = {r.active for r in solve(prob).regions}
    off = dict(ray_shooting=False, polar_hull=False, bounding_box=False, facet_vertices=False,
               dual_rows_only=False, boundary_lp=False, boundary_cache=False, known_neighbours=False,
               exchange=False, blas_single_thread=False)
    sol = solve(prob, tuning=off)
    assert {r.active for r in sol.regions} == ref
    assert sol.stats["lps_daqp"] > solve(prob).stats["lps_daqp"]
    with pytest.raises(ValueError, match="tuning"):
        solve(prob, tuning={"warp_drive": True})


def test_dual_bases_prune_facet_lps_without_changing_the_partition():
    # p = 9 (rays and the bounding box, no polar hull): the bounding-box LPs' optimal bases
    # discard rows by weak duality before their facet LPs
    prob = tightening_mpqp("hp60")
    on = solve(prob)
    off = solve(prob, tuning={"dual_bases": False})
    assert on.complete and off.complete
    assert {r.active for r in on.regions} == {r.active for r in off.regions}
    assert on.stats["lps_daqp"] < 0.9 * off.stats["lps_daqp"]


def test_degenerate_facet_shortcuts_do_not_change_the_partition():
    # chain of masses: most facets are degenerate (LICQ broken across them).  A facet on a
    # known supporting hyperplane of the feasible set, one whose exchange 𝒜 ∪ {i} ∖ {k}
    # covers it, or one covered by a region that found this one is settled without the
    # geometric step (its facet ball, QPs and piece LPs)
    prob = chain_of_masses(2, 1, N=3)
    on = solve(prob)
    ref = {r.active for r in on.regions}
    assert on.stats["exchange_facets"] > 0
    no_cache = solve(prob, tuning={"boundary_cache": False})
    assert {r.active for r in no_cache.regions} == ref
    assert no_cache.stats["lps_daqp"] > on.stats["lps_daqp"]
    no_exchange = solve(prob, tuning={"exchange": False})
    assert {r.active for r in no_exchange.regions} == ref
    assert no_exchange.stats["exchange_facets"] == 0
    assert no_exchange.stats["qp_solves"] > 2 * on.stats["qp_solves"]
    assert no_exchange.stats["degenerate_facets"] > 3 * on.stats["degenerate_facets"]
    # known neighbours cover what the exchange would, so measure them without it
    neither = solve(prob, tuning={"exchange": False, "known_neighbours": False})
    assert {r.active for r in neither.regions} == ref
    assert neither.stats["qp_solves"] > no_exchange.stats["qp_solves"]
    assert verify(prob, on, n_samples=2000).max_rel_error <= 1e-6


def test_single_threaded_blas_is_restored():
    from empc.mpqp import _blas
    with _blas.single_threaded():            # finds the libraries on first use
        pass
    controls = _blas._CONTROLS or []
    before = [get() for _, get in controls]
    with _blas.single_threaded():
        inside = [get() for _, get in controls]
    assert all(n == 1 for n in inside)
    assert [get() for _, get in controls] == before
