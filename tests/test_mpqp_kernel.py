"""The C kernel of the mpQP solver (``c_runtime/host/empc_mpqp_kernel.c``) against its
numpy reference path: the same rows, certificates, polar facets and partitions."""

import os
import subprocess
import sys

import numpy as np
import pytest

from empc.mpqp import MPQP, solve, verify
from empc.mpqp import _ckernel
from empc.mpqp import lp as _lp
from empc.mpqp import solver as _solver
from empc.models.nutrunner.mpqp_problems import tightening_mpqp
from empc.mpqp.problems import chain_of_masses, double_integrator, random_mpqp


def _weakly_active():
    # z2 <= 0 is active with λ ≡ 0 (a constant row: the kernel's dropped-row path)
    return MPQP(np.eye(2), np.zeros(2), np.array([[-1.0, 0.0], [0.0, 0.0]]),
                np.array([[0.0, 1.0], [1.0, 0.0]]), np.zeros(2), np.array([[0.0, 0.0], [0.0, 1.0]]),
                -np.ones(2), np.ones(2))


PROBLEMS = {
    "double integrator N=10": lambda: double_integrator(10),
    "random p=3": lambda: random_mpqp(3, 8, 20, seed=0),
    "random p=6": lambda: random_mpqp(6, 10, 15, seed=0),
    "chain N=3 (degenerate)": lambda: chain_of_masses(2, 1, N=3),
    "nutrunner Hp=60 (p=9)": lambda: tightening_mpqp("hp60"),
    "weakly active (constant rows)": _weakly_active,
}


def test_kernel_is_built_and_used_here():
    mod = _ckernel.load()
    assert mod is not None, _ckernel.load_error()
    ex = _solver._Explorer(random_mpqp(3, 8, 20, seed=0))
    assert ex._kern is not None
    assert _solver._Explorer(random_mpqp(3, 8, 20, seed=0), tuning={"c_kernel": False})._kern is None


def _same_polytope(E1, e1, E2, e2, prob, what, tol=1e-7):
    """{E1 θ <= e1} and {E2 θ <= e2} (inside the parameter box) are the same set, to ``tol`` in
    the units of unit-norm rows: max over one of each row of the other is at most its bound."""
    from scipy.optimize import linprog
    bounds = list(zip(prob.theta_min, prob.theta_max))
    for (Ea, ea), (Eb, eb) in (((E1, e1), (E2, e2)), ((E2, e2), (E1, e1))):
        for row, rhs in zip(Eb, eb):
            nrm = np.linalg.norm(row)
            res = linprog(-row / nrm, A_ub=Ea, b_ub=ea, bounds=bounds, method="highs")
            assert res.status == 0, (what, res.message)
            assert -res.fun <= rhs / nrm + tol, (what, -res.fun - rhs / nrm)


@pytest.mark.parametrize("name", list(PROBLEMS))
def test_c_kernel_gives_the_numpy_partition(name):
    prob = PROBLEMS[name]()
    ref = solve(prob, tuning={"c_kernel": False})
    sol = solve(prob)
    assert sol.status == ref.status == "complete"
    a = {r.active: r for r in ref.regions}
    b = {r.active: r for r in sol.regions}
    assert set(a) == set(b)
    for AS, r in a.items():
        q = b[AS]
        scale = 1.0 + np.abs(r.K).max() + np.abs(r.k).max()
        assert np.abs(r.K - q.K).max() <= 1e-9 * scale, AS
        assert np.abs(r.k - q.k).max() <= 1e-9 * scale, AS
        # the same polytope: every facet row of one is valid on the other (an LP each way).
        # The count of facet rows is not invariant: a row that is redundant or touches the
        # region in a lower-dimensional face is kept or dropped depending on rounding at
        # the last bit of the BLAS kernel (15 vs 17 rows on Haswell vs SkylakeX).
        _same_polytope(r.E, r.e, q.E, q.e, prob, AS)
    rep = verify(prob, sol, n_samples=2000, seed=2, domain="feasible" if "nutrunner" in name else "box")
    assert rep.n_uncovered == 0 and rep.n_overlap_conflicts == 0 and rep.max_rel_error <= 1e-6, rep


@pytest.mark.parametrize("name", ["random p=3", "chain N=3 (degenerate)", "weakly active (constant rows)",
                                  "nutrunner Hp=60 (p=9)"])
def test_kernel_region_rows_match_numpy(name):
    prob = PROBLEMS[name]()
    sol = solve(prob)
    ex_c = _solver._Explorer(prob)
    ex_n = _solver._Explorer(prob, tuning={"c_kernel": False})
    rng = np.random.default_rng(0)
    idx = {int(i): j for j, i in enumerate(ex_n.kept)}         # constraint -> kept row
    sets = [tuple(sorted(idx[i] for i in r.active)) for r in sol.regions]
    # also candidates that are no region: one row toggled (LICQ broken, empty, thin)
    sets += [_solver._toggle(AS, int(rng.integers(ex_n.mk))) for AS in sets[:40]]
    n_none = 0
    for AS in sets:
        dn, dc = ex_n._region(AS), ex_c._region(AS)
        assert (dn is None) == (dc is None), AS
        if dn is None:
            n_none += 1
            continue
        assert np.array_equal(dn["labels"], dc["labels"])
        sc = 1.0 + np.abs(dn["e"]).max()
        # round-off only (the rows are scaled by |S_i[:p]|, which can be small)
        assert np.abs(dn["E"] - dc["E"]).max() <= 1e-9 * sc
        assert np.abs(dn["e"] - dc["e"]).max() <= 1e-9 * sc
        assert np.abs(dn["radius"] - dc["radius"]) <= 1e-10
        if len(AS):
            assert np.abs(dn["Y"] - dc["Y"]).max() <= 1e-10 * (1.0 + np.abs(dn["Y"]).max())
            # the same lower Cholesky factor (LAPACK leaves the upper triangle as it was)
            Ln = np.tril(dn["L"])
            assert np.array_equal(np.tril(dc["L"]), dc["L"])
            assert np.abs(Ln - dc["L"]).max() <= 1e-12 * np.abs(Ln).max()
    if "weakly" not in name:     # (its 2 constraints give 4 regions, no other candidate)
        assert n_none > 0        # the toggled sets include non-regions


@pytest.mark.parametrize("name", ["random p=3", "random p=6", "chain N=3 (degenerate)"])
def test_kernel_polar_facets_match_numpy(name):
    prob = PROBLEMS[name]()
    ex = _solver._Explorer(prob)
    idx = {int(i): j for j, i in enumerate(ex.kept)}
    n_hit = 0
    for r in solve(prob).regions[:150]:
        AS = tuple(sorted(idx[i] for i in r.active))
        data = ex.region(AS)
        E, e, c = data["E"], data["e"], data["center"]
        slack = e - E.dot(c)
        cand = np.abs(E).sum(axis=1) > e + 1e-12
        cand[-2 * ex.p:] = True
        hn, un = ex._qhull_facets(dict(data), E, slack, cand)
        hc, uc = ex._qhull_facets_c(dict(data), E, e, c, E.shape[0])
        assert np.array_equal(hn, hc) and np.array_equal(un, uc), r.active
        n_hit += hc.size
    assert n_hit >= 150 * (ex.p + 1)          # every region has at least p + 1 facets


def test_kernel_lp_certificate():
    mod = _ckernel.load()
    A = np.array([[1.0, 0], [-1, 0], [0, 1], [0, -1], [1, 1]])
    bu = np.array([1.0, 1, 1, 1, 1e8])
    bl = np.full(5, -1e30)
    c = np.array([-1.0, 0.0])
    lam = np.array([1.0, 0, 0, 0, 0])
    with _lp.kernel_certificates(mod):
        assert _lp._KERN is not None
        # (the far-row cases run through the kernel in test_mpqp.py)
        # a violated lower bound of an equality row is caught by the kernel's quick test
        Ae = np.vstack([A, [[0.0, 1.0]]])
        bue = np.append(bu, 0.5)
        ble = np.append(bl, 0.5)
        ok, x = _lp._certify(c, Ae, bue, ble, np.array([1.0, 0.5 - 1e-6]), np.append(lam, 0.0))
        assert not ok or abs(x[1] - 0.5) <= 1e-10
        # NaN in the answer is never certified
        ok, _ = _lp._certify(c, A, bu, bl, np.array([np.nan, 0.3]), lam)
        assert not ok
    assert _lp._KERN is None
    # random Chebyshev LPs: kernel and numpy certify the same DAQP answers
    rng = np.random.default_rng(4)
    agree = 0
    for _ in range(200):
        p = int(rng.integers(2, 7))
        E = rng.standard_normal((20, p))
        E /= np.linalg.norm(E, axis=1, keepdims=True)
        e = rng.uniform(0.1, 1.0, 20)
        A = np.vstack([np.column_stack([E, np.ones(20)]), np.eye(p + 1)[-1:]])
        b = np.append(e, 1.0)
        rlp = _lp.RegionLP.from_matrix(A, b)
        cc, sense, bll = rlp.c, rlp.sense, rlp.bl
        import daqp
        xs, _, flag, info = daqp.solve(None, cc, A, b, bll, sense, eta_prox=1e-12)
        assert flag == 1
        xs = xs + rng.choice([0.0, 1e-12, 1e-8], size=xs.size) * rng.standard_normal(xs.size)
        ok_n, _ = _lp._certify(cc, A, b, bll, xs, info["lam"], sc=2.0)
        with _lp.kernel_certificates(mod):
            ok_c, _ = _lp._certify(cc, A, b, bll, xs, info["lam"], sc=2.0)
        agree += ok_n == ok_c
    assert agree == 200


def test_kernel_switched_off_by_environment():
    code = ("from empc.mpqp import _ckernel, solve; from empc.mpqp.problems import double_integrator; "
            "print(_ckernel.load(), _ckernel.load_error()); print(len(solve(double_integrator(4)).regions))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env={**os.environ, "EMPC_MPQP_KERNEL": "0"}, check=True).stdout.split("\n")
    assert out[0] == "None switched off by EMPC_MPQP_KERNEL=0"
    assert out[1] == "33"


def test_kernel_that_cannot_be_built_falls_back_to_numpy(tmp_path, monkeypatch):
    bad = tmp_path / "broken.c"
    bad.write_text("int empc_mpqp_region(void) { this is not C }\n")
    monkeypatch.setattr(_ckernel, "SOURCE", bad)
    monkeypatch.setattr(_ckernel, "_STATE", {"tried": False, "module": None, "error": None})
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    assert _ckernel.load() is None
    assert "Error" in _ckernel.load_error()
    sol = solve(double_integrator(4))
    assert len(sol.regions) == 33 and sol.status == "complete"
    assert not list((tmp_path / "cache" / "empc").glob("*.so"))       # nothing half-built left


def test_qhull_failure_falls_back_to_rays_and_lps(monkeypatch):
    prob = random_mpqp(3, 8, 20, seed=0)
    ref = {r.active for r in solve(prob).regions}

    def flat(Q):
        raise RuntimeError("QH6154 Qhull precision error: initial simplex is flat")
    monkeypatch.setattr(_solver, "_convex_hull", flat)
    sol = solve(prob)
    assert {r.active for r in sol.regions} == ref
    assert sol.stats["lps_daqp"] > 3 * len(ref)        # the facet LPs that the hull saved


def _same_points(X, Y, tol=1e-9):
    """X and Y hold the same points (rows), in any order."""
    if X.shape != Y.shape:
        return False
    d = np.abs(X[:, None, :] - Y[None, :, :]).max(axis=2)
    return d.min(axis=1).max() <= tol and d.min(axis=0).max() <= tol


def test_kernel_exchange_and_facet_vertices_match_numpy():
    # chain of masses: most facets break LICQ, and the exchange settles them from the
    # facet's vertices (region_vertices, facet_vertices, the ratio test, _covers)
    prob = chain_of_masses(2, 1, N=3)
    ex_n = _solver._Explorer(prob, tuning={"c_kernel": False})
    ex_c = _solver._Explorer(prob)
    idx = {int(i): j for j, i in enumerate(ex_n.kept)}
    n_exchange = n_vertices = n_none = 0
    for r in solve(prob).regions:
        AS = tuple(sorted(idx[i] for i in r.active))
        dn, dc = ex_n.region(AS), ex_c.region(AS)
        fn, fc = ex_n.facets(dn), ex_c.facets(dc)
        assert set(fn) == set(fc)
        Vn, Vc = ex_n.region_vertices(dn), ex_c.region_vertices(dc)
        assert (Vn is None) == (Vc is None)
        if Vn is not None:
            assert _same_points(Vn, Vc)
        for j, (dup, _, _) in fn.items():
            VFn, VFc = ex_n.facet_vertices(dn, j, dup), ex_c.facet_vertices(dc, j, dup)
            assert (VFn is None) == (VFc is None), (AS, j)
            if VFn is not None:
                assert _same_points(VFn, VFc)
                n_vertices += 1
            i = int(dn["labels"][j])
            if dup.size != 1 or i < 0 or i in AS:
                continue
            Bn = ex_n.exchange_neighbour(dn, j, i, dup)
            Bc = ex_c.exchange_neighbour(dc, j, i, dup)
            assert Bn == Bc, (AS, j, i)
            n_exchange += Bn not in (None, "boundary")
            n_none += Bn is None
    assert n_exchange >= 50 and n_vertices >= 100 and n_none >= 1
