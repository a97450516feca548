"""Issue 16: equalities, partitions that are certified or refused, a verify() to trust."""

import warnings

import numpy as np
import pytest

import empc.mpqp.reduce as reduce_mod
from empc.mpqp import (MPQP, solve, verify, MPQPSolution, InfeasibleProblemError, NotPositiveDefiniteError,
                       IncompleteSolutionWarning, LowerDimensionalFeasibleSetError)
from empc.mpqp.problems import double_integrator, random_mpqp
from empc.mpqp.solver import MAX_REGULARIZED_CONDITION


# --------------------------------------------------------------- equalities
@pytest.mark.parametrize("N, regions", [(8, 73), (10, 83), (12, 83)])
def test_dynamics_as_equalities_and_as_split_pairs_give_the_condensed_partition(N, regions):
    """The MPC with the states as variables (dynamics ``Aeq z = Beq θ``, or each equality
    written as two opposite inequalities) has the partition of the condensed MPC: same
    number of regions, the same inputs at every sample, and 0 wrong points at 2000 samples
    against DAQP."""
    cond = solve(double_integrator(N))
    assert cond.complete and len(cond) == regions
    T = np.random.default_rng(N).uniform([-10, -5], [10, 5], (2000, 2))
    Uc = cond.evaluate_batch(T)
    for form in ("eq", "pairs"):
        prob = double_integrator(N, form=form)
        assert (prob.meq, prob.m) == ((2 * N, 6 * N) if form == "eq" else (0, 10 * N))
        sol = solve(prob)
        assert sol.complete and sol.certificate["certified"], sol.certificate
        assert len(sol) == regions
        assert sol.stats["equalities"] == 2 * N
        assert sol.stats["equality_pairs"] == (2 * N if form == "pairs" else 0)
        Z = sol.evaluate_batch(T)
        np.testing.assert_array_equal(np.isnan(Z[:, 0]), np.isnan(Uc[:, 0]))
        ok = ~np.isnan(Uc[:, 0])
        np.testing.assert_allclose(Z[ok, :N], Uc[ok], atol=1e-9)
        # the states of the law satisfy the dynamics
        Aeq, Beq = double_integrator(N, form="eq").Aeq, double_integrator(N, form="eq").Beq
        np.testing.assert_allclose(Z[ok] @ Aeq.T, T[ok] @ Beq.T, atol=1e-9)
        rep = verify(prob, sol, Theta=T)
        assert rep.n_uncovered == 0 and rep.n_spurious == 0 and rep.n_overlap_conflicts == 0
        assert rep.n_unknown == 0 and rep.n_feasible == int(ok.sum())
        assert rep.max_rel_error < 1e-9 and rep.ok()


def test_split_pairs_without_the_equality_detection_give_redundant_regions(monkeypatch):
    """Without the pair detection the exploration keeps several active sets per law (the
    multiplier of an equality split over two rows): 268 regions instead of 73 at N = 8,
    still certified and exact here; the detection is what gives the condensed partition."""
    monkeypatch.setattr(reduce_mod, "opposite_pairs", lambda *a, **k: [])
    prob = double_integrator(8, form="pairs")
    sol = solve(prob)
    # 268 here; the count of redundant active sets depends on degenerate tie-breaking
    assert sol.complete and len(sol) > 2 * 73
    assert verify(prob, sol, n_samples=500).ok()


def test_certificate_refuses_a_region_stored_too_large():
    """The failure of issue 16 (a facet dropped as redundant, the region stored too large,
    overlapping a neighbour with a different law) is what the optimality certificate
    catches: drop one facet row of one region and check the partition."""
    from empc.mpqp.certify import check_regions
    from empc.mpqp.solution import CriticalRegion
    prob = double_integrator(5)
    sol = solve(prob)
    assert check_regions(prob, sol.regions)["ok"]
    k = max(range(len(sol)), key=lambda i: sol.regions[i].E.shape[0])
    r = sol.regions[k]
    s_ = (prob.theta_max - prob.theta_min) / 2
    c_ = (prob.theta_max + prob.theta_min) / 2
    Et, et = r.E * s_, r.e - r.E @ c_
    box = (np.abs(np.abs(Et).max(axis=1) - 1) < 1e-12) & (np.abs(Et).sum(axis=1) < 1 + 1e-12) & \
        (np.abs(et - 1) < 1e-12)
    assert (~box).sum() >= 3
    for j in np.flatnonzero(~box):
        keep = np.arange(r.E.shape[0]) != j
        big = CriticalRegion(r.E[keep], r.e[keep], r.K, r.k, r.L, r.l, r.active, r.center, r.radius)
        regs = list(sol.regions)
        regs[k] = big
        res = check_regions(prob, regs)
        # every facet (but those of the parameter box) is a row of the critical region;
        # without it the region reaches where its law is not optimal
        assert not res["ok"] and res["worst_region"] == k and res["max_violation"] > 1e3, (j, res)
        assert big.contains(res["worst_theta"]) and not r.contains(res["worst_theta"])
    # what solve() reports for such a partition
    import dataclasses
    from empc.mpqp.solver import _certificate
    cert = _certificate(prob, dataclasses.replace(sol, regions=tuple(regs)), prob.H, dict(sol.stats))
    assert not cert["certified"] and not cert["optimal_laws"] and cert["covered"]
    assert f"1 of {len(sol)} regions" in cert["reason"] and f"region {k}," in cert["reason"]
    assert "at θ = [" in cert["reason"]


def test_certificate_with_lps_refuses_a_region_stored_too_large():
    """p = 9 (no vertex enumeration): the rows go to LPs, whose optimal bases settle the
    other rows by weak duality.  Dropping any facet of a region must still be refused."""
    from empc.mpqp.certify import check_regions
    from empc.models.nutrunner.mpqp_problems import tightening_mpqp
    from empc.mpqp.solution import CriticalRegion
    prob = tightening_mpqp("hp60")
    sol = solve(prob)
    res = check_regions(prob, sol.regions)
    assert res["ok"] and res["lps"] > 0
    s_ = (prob.theta_max - prob.theta_min) / 2
    c_ = (prob.theta_max + prob.theta_min) / 2
    order = sorted(range(len(sol)), key=lambda i: -sol.regions[i].E.shape[0])
    tried = 0
    for k in order[:3]:
        r = sol.regions[k]
        assert check_regions(prob, [r])["ok"]
        Et, et = r.E * s_, r.e - r.E @ c_
        box = (np.abs(Et).sum(axis=1) < 1 + 1e-12) & (np.abs(et - 1) < 1e-12)
        for j in np.flatnonzero(~box):
            keep = np.arange(r.E.shape[0]) != j
            big = CriticalRegion(r.E[keep], r.e[keep], r.K, r.k, r.L, r.l, r.active, r.center, r.radius)
            res = check_regions(prob, [big])
            assert not res["ok"] and res["max_violation"] > 10, (k, j, res)
            assert big.contains(res["worst_theta"]) and not r.contains(res["worst_theta"])
            tried += 1
    assert tried >= 20


def test_dual_bound_is_an_upper_bound_and_tight_on_the_lp_basis():
    """The certificate's weak-duality bound (C kernel and numpy): never below the LP's
    maximum, equal to it (to round-off) on the LP's own optimal basis."""
    from empc.mpqp import _ckernel, lp
    from empc.mpqp.certify import dual_bound
    rng = np.random.default_rng(3)
    kern = _ckernel.load()
    p = 7
    tight = 0
    for trial in range(20):
        E = rng.normal(size=(25, p))
        E /= np.linalg.norm(E, axis=1)[:, None]
        E = np.vstack([E, np.eye(p), -np.eye(p)])
        e = np.concatenate([rng.uniform(0.05, 1.0, 25), np.ones(2 * p)])
        poly = lp.PolytopeLP(E, e)
        D = rng.normal(size=(6, p))
        for d in D:
            duals = []
            x, v = poly.max(d, duals)
            assert x is not None
            others = rng.choice(E.shape[0], p, replace=False)
            for sup in ([np.flatnonzero(duals[0] > 0)] if duals else []) + [others]:
                for k in ([kern] if kern is not None else []) + [None]:
                    ub = dual_bound(E, e, sup, d[None, :], None, k)[0]
                    assert ub >= v - 1e-9, (ub, v)
                    if sup is not others and abs(ub - v) < 1e-9:
                        tight += 1
    assert tight >= 100        # 120 LPs, each bound by its basis twice (C, numpy) or once


def test_unresolved_facets_make_the_partition_uncertified():
    from empc.mpqp.solver import _certificate
    prob = double_integrator(4)
    sol = solve(prob)
    cert = _certificate(prob, sol, prob.H, dict(sol.stats, unresolved_facets=2))
    assert not cert["certified"] and cert["optimal_laws"] and not cert["covered"]
    assert "2 facet pieces could not be resolved" in cert["reason"]


def test_opposite_pairs_are_found_up_to_scaling_and_only_when_exact():
    A = np.array([[1.0, 2.0], [-2.0, -4.0], [1.0, 0.0], [-1.0, 1e-6]])
    b = np.array([1.0, -2.0, 1.0, 1.0])
    B = np.array([[0.5, 0.0], [-1.0, 0.0], [0.0, 0.0], [0.0, 0.0]])
    assert reduce_mod.opposite_pairs(A, b, B) == [(0, 1)]
    b2 = b.copy()
    b2[1] = -2.0 + 1e-6          # a slab of width 5e-7, not an equality
    assert reduce_mod.opposite_pairs(A, b2, B) == []


def test_equalities_that_fix_z_leave_constraints_on_theta():
    # z = (θ1, θ1 + θ2) fixed by the equalities; z2 <= 0.5 becomes θ1 + θ2 <= 0.5
    prob = MPQP(np.eye(2), np.zeros(2), np.zeros((2, 2)), [[0.0, 1.0]], [0.5], [[0.0, 0.0]],
                -np.ones(2), np.ones(2), Aeq=[[1.0, 0.0], [-1.0, 1.0]], beq=[0.0, 0.0],
                Beq=[[1.0, 0.0], [0.0, 1.0]])
    sol = solve(prob)
    assert sol.complete and len(sol) == 1
    r = sol.regions[0]
    np.testing.assert_allclose(r.K, [[1.0, 0.0], [1.0, 1.0]], atol=1e-12)
    np.testing.assert_allclose(r.k, 0.0, atol=1e-12)
    assert sol.locate([0.2, 0.2]) == 0 and sol.locate([0.4, 0.2]) == -1
    rep = verify(prob, sol, n_samples=1000)
    assert rep.ok() and rep.n_infeasible > 0


def test_inconsistent_equalities_are_named():
    H, f, F = np.eye(2), np.zeros(2), np.zeros((2, 1))
    A, b, B = np.eye(2), np.ones(2), np.zeros((2, 1))
    # the same z-row twice with different θ-parts: holds only on θ = 0
    with pytest.raises(LowerDimensionalFeasibleSetError, match="linearly dependent in z but not in θ"):
        solve(MPQP(H, f, F, A, b, B, [-1.0], [1.0], Aeq=[[1.0, 1.0], [2.0, 2.0]], beq=[0.0, 0.0],
                   Beq=[[1.0], [0.0]]))
    with pytest.raises(InfeasibleProblemError, match="contradict"):
        solve(MPQP(H, f, F, A, b, B, [-1.0], [1.0], Aeq=[[1.0, 1.0], [2.0, 2.0]], beq=[0.0, 1.0]))
    with pytest.raises(LowerDimensionalFeasibleSetError, match="zero z-part"):
        solve(MPQP(H, f, F, A, b, B, [-1.0], [1.0], Aeq=[[0.0, 0.0]], beq=[0.0], Beq=[[1.0]]))


def test_equality_problem_roundtrip(tmp_path):
    prob = double_integrator(3, form="eq")
    sol = solve(prob)
    sol.to_npz(tmp_path / "s.npz")
    back = MPQPSolution.from_npz(tmp_path / "s.npz")
    assert back.problem.meq == prob.meq and back.status == "complete"
    np.testing.assert_array_equal(back.problem.Beq, prob.Beq)
    assert back.certificate["certified"]


# ------------------------------------------------------------------ Hessian
def _singular_problem():
    """A rank-deficient H (rank 3 of 5) as in a move-blocked or over-parametrised MPC."""
    rng = np.random.default_rng(3)
    G = rng.standard_normal((5, 3))
    H = G @ G.T
    base = random_mpqp(3, 5, 12, seed=4)
    return MPQP((H + H.T) / 2, base.f, base.F, base.A, base.b, base.B, base.theta_min, base.theta_max)


def test_too_small_regularize_is_refused_with_the_figure():
    prob = _singular_problem()
    with pytest.raises(NotPositiveDefiniteError, match=r"regularize=1e-12 is too small.*condition number") as ei:
        solve(prob, regularize=1e-12)
    msg = str(ei.value)
    rho = float(msg.rsplit("regularize >= ", 1)[1].rstrip("."))
    assert 1e-10 < rho < 1e-8
    sol = solve(prob, regularize=rho)
    assert sol.complete
    rep = verify(prob, sol, n_samples=1000, regularize=rho)
    assert rep.ok() and rep.cond_H <= MAX_REGULARIZED_CONDITION


def test_semidefinite_H_suggests_a_regularize_that_works():
    prob = _singular_problem()
    with pytest.raises(NotPositiveDefiniteError, match="smallest value this H allows"):
        solve(prob)


@pytest.mark.parametrize("H, kind", [(-np.eye(2), "negative definite"), (np.diag([1.0, -1.0]), "indefinite")])
def test_nonconvex_H_is_named_and_regularize_is_not_advised(H, kind):
    prob = MPQP(H, np.zeros(2), np.eye(2), np.vstack([np.eye(2), -np.eye(2)]), np.ones(4), np.zeros((4, 2)),
                -np.ones(2), np.ones(2))
    for reg in (None, 1e-6):
        with pytest.raises(NotPositiveDefiniteError, match=kind) as ei:
            solve(prob, regularize=reg)
        assert "cannot change that" in str(ei.value) and "e+30" not in str(ei.value)


# ------------------------------------------------------ lower-dimensional Θ
@pytest.mark.parametrize("case", ["zero_rows", "inequalities"])
def test_lower_dimensional_feasible_set_is_one_error_type(case):
    if case == "zero_rows":
        # 0 <= θ1 and 0 <= -θ1: feasible only on θ1 = 0
        H, f, F = np.eye(1), np.zeros(1), np.zeros((1, 2))
        A, b, B = [[0.0], [0.0], [1.0]], [0.0, 0.0, 1.0], [[1.0, 0.0], [-1.0, 0.0], [0.0, 0.0]]
    else:
        # θ1 + θ2 <= z1 <= θ1 - θ2 needs θ2 <= 0, and 0 <= z2 <= θ2 needs θ2 >= 0
        H, f, F = np.eye(2), np.zeros(2), np.zeros((2, 2))
        A, b = [[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]], np.zeros(4)
        B = [[1.0, -1.0], [-1.0, -1.0], [0.0, 1.0], [0.0, 0.0]]
    prob = MPQP(H, f, F, A, b, B, -np.ones(2), np.ones(2))
    with pytest.raises(LowerDimensionalFeasibleSetError):
        solve(prob)


# ------------------------------------------------- degenerate / ill-conditioned
def _hard_problem(seed):
    """Random mpQPs made degenerate and ill-conditioned on purpose: duplicated rows, rows
    duplicated up to 1e-9…1e-7, equalities written as opposite pairs, rows through one
    point, H with condition number up to 1e8, θ and z badly scaled."""
    rng = np.random.default_rng(1000 + seed)
    p = int(rng.integers(2, 4))
    n = int(rng.integers(3, 7))
    m = int(rng.integers(6, 14))
    base = random_mpqp(p, n, m, seed=seed)
    A, b, B = base.A.copy(), base.b.copy(), base.B.copy()
    kind = seed % 4
    if kind == 0:          # exact and near duplicates
        k = rng.integers(0, m, 3)
        eps = 10.0 ** rng.uniform(-9, -7, 3)
        A = np.vstack([A, A[k], A[k] * (1 + eps[:, None])])
        b = np.concatenate([b, b[k], b[k] + eps])
        B = np.vstack([B, B[k], B[k]])
    elif kind == 1:        # an equality as an opposite pair (scaled), through a feasible z = Tθ
        a = rng.standard_normal(n)
        T = 0.3 * rng.standard_normal((n, p))
        A = np.vstack([A, a, -2.0 * a])
        b = np.concatenate([b, [0.0, 0.0]])
        B = np.vstack([B, a @ T, -2.0 * (a @ T)])
    elif kind == 2:        # several rows through θ = 0, z = 0
        C = rng.standard_normal((4, n))
        A = np.vstack([A, C])
        b = np.concatenate([b, np.zeros(4)])
        B = np.vstack([B, rng.standard_normal((4, p)) * 0.0 + C @ (0.3 * rng.standard_normal((n, p)))])
    H = base.H
    if kind in (1, 3):     # ill-conditioned H
        w, V = np.linalg.eigh(H)
        w = np.geomspace(1.0, 10.0 ** -rng.uniform(5, 8), n)
        H = (V * w) @ V.T
        H = (H + H.T) / 2
    sz = 10.0 ** rng.uniform(-2, 2, n)       # z = diag(sz) ẑ
    sth = 10.0 ** rng.uniform(-2, 2, p)      # θ = diag(sth) θ̂
    Hs = sz[:, None] * H * sz[None, :]
    return MPQP(Hs, sz * base.f, sz[:, None] * base.F / sth[None, :], A * sz[None, :], b, B / sth[None, :],
                base.theta_min * sth, base.theta_max * sth, name=f"hard_{seed}")


@pytest.mark.parametrize("seed", range(12))
def test_degenerate_and_ill_conditioned_family_is_exact_or_refused(seed):
    prob = _hard_problem(seed)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", IncompleteSolutionWarning)
            sol = solve(prob, time_limit=60)
    except (NotPositiveDefiniteError, InfeasibleProblemError):
        return                                      # refused with a named error
    if not sol.complete:
        assert sol.certificate is not None and sol.certificate["reason"]
        return                                      # refused: status says so
    rep = verify(prob, sol, n_samples=600, seed=seed)
    assert rep.n_unknown == 0
    assert rep.n_uncovered == 0 and rep.n_spurious == 0 and rep.n_overlap_conflicts == 0, rep
    assert rep.max_rel_error < 1e-6, rep


def test_failed_certificate_lps_never_pass_a_row(monkeypatch):
    """A row LP that fails is never read at the region's centre (which could pass a violated
    row): DAQP's "infeasible" on a region holding its Chebyshev ball goes to HiGHS, and when
    HiGHS fails too the row is bounded over the parameter box, which refuses a too-large region
    and can only err towards refusing."""
    from empc.mpqp import lp as lp_mod
    from empc.mpqp.certify import check_regions
    from empc.models.nutrunner.mpqp_problems import tightening_mpqp
    from empc.mpqp.solution import CriticalRegion
    prob = tightening_mpqp("hp60")
    sol = solve(prob)
    r = max(sol.regions, key=lambda q: q.E.shape[0])
    s_ = (prob.theta_max - prob.theta_min) / 2
    c_ = (prob.theta_max + prob.theta_min) / 2
    Et, et = r.E * s_, r.e - r.E @ c_
    j = int(np.flatnonzero(~((np.abs(Et).sum(axis=1) < 1 + 1e-12) & (np.abs(et - 1) < 1e-12)))[0])
    keep = np.arange(r.E.shape[0]) != j
    big = CriticalRegion(r.E[keep], r.e[keep], r.K, r.k, r.L, r.l, r.active, r.center, r.radius)
    # every DAQP LP claims "infeasible": HiGHS answers instead, and the certificate is unchanged
    monkeypatch.setattr(lp_mod.PolytopeLP, "max", lambda self, c, duals=None: (None, -np.inf))
    good = check_regions(prob, [r])
    assert good["ok"], good
    bad = check_regions(prob, [big])
    assert not bad["ok"] and bad["max_violation"] > 10
    # HiGHS fails too: the box bound refuses the too-large region (never passes it)
    monkeypatch.setattr(lp_mod, "_highs_solve", lambda *a, **k: (None, "failed"))
    assert not check_regions(prob, [big])["ok"]
