"""Explicit law (empc.explicit): first move, merging, clipping, tree exactness, budgets."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

from empc.explicit import (NO_LAW, STATUS_CLAMPED, STATUS_FALLBACK, STATUS_MEAS_NAN, Budget,
                           BudgetExceededError, build_tree, clip_saturated, first_move_law,
                           merge_laws, simplify)
from empc.canonical import law_rounding_bound
from empc.explicit.geometry import box_map, to_t
from empc.explicit.sampling import facet_samples, region_samples
from empc.mpqp import MPQPSolution, solve
from empc.models.nutrunner.mpqp_problems import tightening_mpqp
from empc.mpqp.problems import double_integrator


def _solve(prob):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return solve(prob)


def _canon_tol(tree):
    """What the canonical rounding of the tree's laws may change (empc.canonical)."""
    return law_rounding_bound(tree.K, tree.k, tree.law_center, tree.theta_min, tree.theta_max)


@pytest.fixture(scope="module")
def di5():
    sol = _solve(double_integrator(5))
    pwa = simplify(sol, u_min=[-1.0], u_max=[1.0])
    return sol, pwa, build_tree(pwa)


@pytest.fixture(scope="module")
def hp60():
    sol = _solve(tightening_mpqp("hp60"))
    pwa = simplify(sol)
    return sol, pwa, build_tree(pwa)


# ---------------------------------------------------------------------------------------
# simplification


def test_first_move_law_of_a_condensed_mpc_matches_the_first_move():
    from empc.discretise import discretise
    from empc.mpc import Bound, Input, Interval, MPCSpec, Track, condense
    A = np.array([[0.0, 1.0], [0.0, 0.0]])
    B = np.array([[0.0], [1.0]])
    model = discretise(A, B, np.eye(2), np.zeros((2, 1)), 0.5, state_names=("p", "v"))
    spec = MPCSpec(Hp=5, inputs=(Input("u", -1.0, 1.0, R_delta=0.1, prev=Interval("u_prev", -1, 1)),),
                   state_box=(Interval("p", -5.0, 5.0, 5.0), Interval("v", -2.0, 2.0, 2.0)),
                   tracks=(Track("p", 1.0), Track("v", 0.1)), bounds=(Bound("v", -2.0, 2.0),))
    cm = condense(spec, model)
    sol = _solve(cm.mpqp)
    pwa = first_move_law(sol, cm)
    assert pwa.n_laws == pwa.n_regions == len(sol.regions)
    np.testing.assert_array_equal(pwa.u_min, [-1.0])
    np.testing.assert_array_equal(pwa.u_max, [1.0])
    rng = np.random.default_rng(3)
    Th = cm.theta_min_phys + (cm.theta_max_phys - cm.theta_min_phys) * rng.random((2000, 3))
    Z = sol.evaluate_batch(cm.scale_theta(Th))
    ok = ~np.isnan(Z[:, 0])
    assert ok.sum() > 1500
    u_ref = np.array([cm.first_move(t, z) for t, z in zip(Th[ok], Z[ok])])
    u = pwa.evaluate_batch(Th[ok])
    assert np.abs(u - u_ref).max() < 1e-9


def test_merge_keeps_every_output_and_reduces_the_law_count(di5):
    sol, pwa, _ = di5
    raw = first_move_law(sol, u_min=[-1.0], u_max=[1.0])
    assert raw.n_laws == 43
    merged = merge_laws(raw)
    assert merged.n_laws == pwa.n_laws == 9
    Th = region_samples(raw, 30, seed=1)
    a = raw.evaluate_batch(Th)
    b = merged.evaluate_batch(Th)
    assert not np.isnan(a).any()
    assert np.abs(a - b).max() < 1e-9


def test_clipping_hands_saturated_regions_an_unsaturated_law(di5):
    sol, pwa, _ = di5
    clipped = simplify(sol, u_min=[-1.0], u_max=[1.0], clip=True)
    assert clipped.n_laws == 7 < pwa.n_laws
    # the constant laws ±1 are gone: every remaining law has a non-zero gain
    assert np.all(np.abs(clipped.K).sum(axis=(1, 2)) > 1e-6)
    Th = region_samples(pwa, 30, seed=2)
    assert np.abs(clipped.evaluate_batch(Th) - pwa.evaluate_batch(Th)).max() < 1e-7


def test_clip_without_saturation_bounds_changes_nothing(hp60):
    _, pwa, _ = hp60
    assert clip_saturated(pwa) is pwa


def test_bad_inputs_name_the_field():
    with pytest.raises(ValueError, match="max_depth"):
        Budget(max_depth=0)
    with pytest.raises(ValueError, match="sol must be an MPQPSolution"):
        first_move_law("not a solution")
    sol = _solve(double_integrator(3))
    with pytest.raises(ValueError, match="u_map"):
        first_move_law(sol, u_map=(np.ones((1, 2)), [0.0]))
    part = MPQPSolution(sol.problem, sol.regions[:3], "max_regions")
    with pytest.raises(ValueError, match="incomplete"):
        first_move_law(part)
    with pytest.raises(ValueError, match="rtol"):
        merge_laws(first_move_law(sol), rtol=-1.0)
    with pytest.raises(ValueError, match="u_safe"):
        build_tree(simplify(sol), u_safe=[np.nan])


# ---------------------------------------------------------------------------------------
# tree


def test_tree_is_exact_on_random_feasible_points(di5):
    sol, pwa, tree = di5
    pr = sol.problem
    rng = np.random.default_rng(0)
    Th = pr.theta_min + (pr.theta_max - pr.theta_min) * rng.random((20000, pr.p))
    idx = sol.locate_batch(Th)
    ok = idx >= 0
    assert ok.sum() >= 10_000
    np.testing.assert_array_equal(tree.walk(Th[ok]), pwa.region_law[idx[ok]])
    U, law, st = tree.evaluate_batch(Th)
    z = np.clip(sol.evaluate_batch(Th[ok])[:, 0], -1, 1)
    # the tables are canonical (empc.canonical: rows kept to 2^-28 of their scale, so that every
    # BLAS kernel writes the same bytes): exact to that rounding, and it is not zero
    tol = _canon_tol(tree)
    assert 1e-12 < tol < 1e-6
    assert np.abs(U[ok, 0] - z).max() <= tol
    # the runtime flags exactly the infeasible part of the box
    assert (~ok).sum() > 1000
    np.testing.assert_array_equal((st & STATUS_FALLBACK) > 0, ~ok)
    assert np.all(st & STATUS_CLAMPED == 0)


def test_tree_is_exact_on_the_nutrunner_regions(hp60):
    sol, pwa, tree = hp60
    Th = region_samples(pwa, 100, seed=4)
    assert Th.shape[0] >= 10_000
    idx = sol.locate_batch(Th)
    assert np.all(idx >= 0)
    np.testing.assert_array_equal(tree.walk(Th), pwa.region_law[idx])
    U, _, st = tree.evaluate_batch(Th)
    assert np.all(st == 0)
    # merged laws agree to the merge tolerance (1e-7 of the law scale)
    err = np.abs(U[:, 0] - sol.evaluate_batch(Th)[:, 0]).max()
    assert err <= 1e-7 * pwa.law_scale()[0]


def test_on_facets_the_tree_picks_one_of_the_two_laws_and_the_law_is_continuous(di5):
    sol, pwa, tree = di5
    Th = facet_samples(pwa, 3, seed=5)
    assert Th.shape[0] > 100
    U, law, st = tree.evaluate_batch(Th)
    z = np.clip(sol.evaluate_batch(Th)[:, 0], -1, 1)
    feas = ~np.isnan(z)
    assert feas.sum() > 100
    assert np.abs(U[feas, 0] - z[feas]).max() <= _canon_tol(tree)  # canonical tables (see above)
    assert np.all(st[feas] & STATUS_FALLBACK == 0)


def test_depth_nodes_and_each_hyperplane_once(di5, hp60):
    for sol, pwa, tree in (di5, hp60):
        st = tree.stats
        R = pwa.n_regions
        assert st.depth <= 2 * math.ceil(math.log2(R)), (st.depth, R)
        assert st.n_leaves == st.n_nodes - (st.n_nodes - 1) // 2 and st.n_nodes % 2 == 1
        # stored hyperplanes are distinct up to sign (normalised rows) and all used
        c, s = box_map(pwa.theta_min, pwa.theta_max)
        Pt_a, Pt_b = to_t(tree.planes[:, :-1], tree.planes[:, -1], c, s)
        P = np.hstack([Pt_a, Pt_b[:, None]])
        D = np.minimum(np.abs(P[:, None] - P[None]).max(axis=2), np.abs(P[:, None] + P[None]).max(axis=2))
        np.fill_diagonal(D, np.inf)
        assert D.min() > 1e-9
        inner = tree.node_jump > 0
        assert set(tree.node_index[inner].tolist()) == set(range(st.n_planes))
        assert np.all(tree.node_index[~inner] < pwa.n_laws)
        assert st.macs == st.depth * st.p + st.n_feas * st.p + st.n_u * st.p
        # measured walk depth never exceeds the reported depth
        Th = region_samples(pwa, 5, seed=6)
        assert tree.depth_of(Th).max() <= st.depth
    assert (di5[2].stats.n_laws, di5[2].stats.depth) == (9, 8)


def test_feasibility_rows_can_be_dropped(di5):
    sol, pwa, tree = di5
    t2 = build_tree(pwa, feasibility=False)
    assert t2.stats.n_feas == 0 and tree.stats.n_feas == 10
    assert t2.stats.macs == tree.stats.macs - 10 * 2
    Th = np.random.default_rng(9).uniform(-10, 10, (2000, 2))
    U1, l1, s1 = tree.evaluate_batch(Th)
    U2, l2, s2 = t2.evaluate_batch(Th)
    np.testing.assert_array_equal(U1, U2)
    assert (s1 & STATUS_FALLBACK).any() and not (s2 & STATUS_FALLBACK).any()


def test_outside_the_box_is_clamped_and_nan_gives_the_safe_output(di5):
    sol, pwa, tree = di5
    rng = np.random.default_rng(7)
    Th = rng.uniform(-30, 30, (3000, 2))
    out = np.any((Th < pwa.theta_min) | (Th > pwa.theta_max), axis=1)
    U, law, st = tree.evaluate_batch(Th)
    Tc = np.clip(Th, pwa.theta_min, pwa.theta_max)
    U2, law2, st2 = tree.evaluate_batch(Tc)
    np.testing.assert_array_equal(U, U2)
    np.testing.assert_array_equal((st & STATUS_CLAMPED) > 0, out)
    assert np.all(st2 & STATUS_CLAMPED == 0)
    for bad in ([np.nan, 0.0], [0.0, np.inf], [-np.inf, np.nan]):
        u, l, s_ = tree.evaluate(bad)
        assert l == NO_LAW and s_ == STATUS_FALLBACK | STATUS_MEAS_NAN
        np.testing.assert_array_equal(u, [0.0])


def test_budgets_fail_loudly_with_the_figure(di5):
    sol, pwa, tree = di5
    with pytest.raises(BudgetExceededError, match=r"max_regions = 10 .* 43"):
        simplify(sol, budget=Budget(max_regions=10))
    with pytest.raises(BudgetExceededError, match=r"max_laws = 5 .* 9"):
        simplify(sol, budget=Budget(max_laws=5))
    with pytest.raises(BudgetExceededError, match=r"max_depth = 3"):
        build_tree(pwa, budget=Budget(max_depth=3))
    with pytest.raises(BudgetExceededError, match=rf"max_bytes = 500 .* {tree.stats.bytes_f32}"):
        build_tree(pwa, budget=Budget(max_bytes=500))
    # within budget: no error, same tree
    t2 = build_tree(pwa, budget=Budget(max_regions=43, max_laws=9, max_depth=8,
                                        max_bytes=tree.stats.bytes_f32))
    np.testing.assert_array_equal(t2.node_index, tree.node_index)


def test_quantisation_and_sampling_reject_bad_arguments(di5):
    from empc.explicit import quantise_tree
    _, pwa, tree = di5
    with pytest.raises(ValueError, match="coef_bits"):
        quantise_tree(tree, coef_bits=16)
    with pytest.raises(ValueError, match="theta_exp"):
        quantise_tree(tree, theta_exp=[3, 3])  # 2^3 < 10: does not cover the box
    with pytest.raises(ValueError, match="u_exp"):
        quantise_tree(tree, u_exp=[0])         # 2^0 = 1 is not above |u| = 1
    with pytest.raises(ValueError, match="tree must be a LawTree"):
        quantise_tree(pwa)
    with pytest.raises(ValueError, match="Theta must have 2 columns"):
        tree.evaluate_batch(np.zeros((3, 3)))
    with pytest.raises(ValueError, match="per_region"):
        region_samples(pwa, 0)
    with pytest.raises(ValueError, match="pwa must be a PiecewiseAffineLaw"):
        build_tree(tree)
    fx = quantise_tree(tree, theta_exp=[5, 4], u_exp=[2])  # wider formats than needed work
    assert fx.bound[0] > quantise_tree(tree).bound[0]
