"""Nutrunner MPC formulations: cross-check against the shipped benchmark mpQPs, oracle, sizes."""

from __future__ import annotations

from dataclasses import replace
from importlib.resources import files

import numpy as np
import pytest

from empc.models.nutrunner import OUTPUT_NAMES
from empc.models.nutrunner.mpc import (design_model, rundown_spec, spring_torque,
                                       tightening_spec)
from empc.mpc import condense, solve_condensed, solve_direct
from empc.mpqp.problem import load_npz
from empc.models.nutrunner.params import NUTRUNNER_PARAMETERS

SHIPPED = {
    "hp60": "nutrunner_tightening_hp60_hc2_mpqp.npz",
    "thesis": "nutrunner_tightening_thesis_mpqp.npz",
}


@pytest.fixture(scope="module")
def model():
    return design_model(NUTRUNNER_PARAMETERS, "T", "slack")


def _shipped(variant):
    path = files("empc") / "data" / SHIPPED[variant]
    with np.load(path) as d:
        extra = {k: d[k] for k in ("theta_scale", "z_scale")}
    return load_npz(path), extra


def reachable_theta(rng, c, near_target=False, p=NUTRUNNER_PARAMETERS):
    """Random θ in the box and in the parameter set (−40 ≤ T_t, T_spring ≤ 80 Nm), drawn
    by choosing the two torques and solving for φ and θ̇. ``near_target`` draws states
    close to holding the target torque r (where the first move is not saturated)."""
    v = p.v
    lo, hi = c.theta_min_phys, c.theta_max_phys
    while True:
        th = rng.uniform(lo, hi)
        if near_target:
            r = th[8]
            th[3] = r / v.k_j + rng.normal(0.0, 0.01)
            th[2] = rng.normal(0.0, 100.0)
            th[6] = rng.normal(0.0, 0.5)
            th[0] = th[7] = r / (v.N * v.k_m) + rng.normal(0.0, 3.0)
            Ts = r + rng.normal(0.0, 1.0)
            Tt = Ts + rng.normal(0.0, 1.0)
        else:
            Ts = rng.uniform(-40.0, 80.0)
            Tt = rng.uniform(-40.0, 80.0)
        i, phi, om, tht, thd, psi, psd = th[:7]
        phi = v.N * (Ts / v.k_t + tht + psi)
        thd = om / v.N - psd - (Tt - Ts) / v.c_t
        th[1], th[4] = phi, thd
        if np.all(th >= lo) and np.all(th <= hi):
            return th


@pytest.mark.parametrize("variant, sizes", [("hp60", (9, 3, 29)), ("thesis", (9, 11, 150))])
def test_rebuilt_tightening_mpqp_equals_the_shipped_one(model, variant, sizes):
    c = condense(tightening_spec(variant=variant), model, OUTPUT_NAMES)
    ref, extra = _shipped(variant)
    assert c.sizes == sizes == (ref.p, ref.n, ref.m)
    np.testing.assert_array_equal(c.theta_scale, extra["theta_scale"])
    np.testing.assert_array_equal(c.z_scale, extra["z_scale"])
    np.testing.assert_allclose(c.mpqp.theta_min, ref.theta_min, rtol=1e-15)
    np.testing.assert_allclose(c.mpqp.theta_max, ref.theta_max, rtol=1e-15)
    # Same cost normalisation (largest diagonal of the scaled Hessian = 1), same row order
    # and row normalisation: every array agrees to rounding. Its entries are sums of up to
    # Hp·n ≈ 420 products with powers Φ^k, k ≤ Hp = 60: the float64 forward error of such a
    # sum is about k·n·u·Σ|terms| ≈ 60·7·1.1e-16·(Σ|terms| ≲ 1e3 of the array's largest
    # entry) ≈ 5e-11 of that entry, whatever the BLAS kernel or ZOH method (measured: 4e-12
    # to 8e-12 between the Haswell and SkylakeX kernels); 1e-10 of the array's largest entry.
    for k in ("H", "f", "F", "A", "b", "B"):
        r = getattr(ref, k)
        np.testing.assert_allclose(getattr(c.mpqp, k), r, rtol=0, atol=1e-10 * max(np.abs(r).max(), 1e-300),
                                   err_msg=k)
    # The reference's four zero rows of A are our step-0 parameter-set rows.
    assert c.row_labels[-4:] == ("T_t[0] <= 80 (hard)", "T_t[0] >= -40 (hard)",
                                 "T_spring[0] <= 80 (hard)", "T_spring[0] >= -40 (hard)")
    assert np.all(ref.A[-4:] == 0)


@pytest.mark.parametrize("variant", ["hp60", "thesis"])
def test_first_move_equals_the_shipped_mpqp_at_random_theta(model, variant):
    c = condense(tightening_spec(variant=variant), model, OUTPUT_NAMES)
    ref_qp, extra = _shipped(variant)
    ref = replace(c, mpqp=ref_qp, theta_scale=extra["theta_scale"], z_scale=extra["z_scale"])
    rng = np.random.default_rng(11)
    n_interior = n_soft = 0
    worst = 0.0
    for k in range(200):
        th = reachable_theta(rng, c, near_target=k % 2 == 1)
        z, _ = solve_condensed(c, th)
        zr, _ = solve_condensed(ref, th)
        assert (z is None) == (zr is None)
        if z is None:
            continue
        u0, ur = c.first_move(th, z)[0], ref.first_move(th, zr)[0]
        worst = max(worst, abs(u0 - ur))
        n_interior += abs(u0) < 79.0
        n_soft += c.unscale_z(z)[-1] > 1e-6
    assert worst <= 1e-7  # A, 80 A range
    print(variant, "max |Δu_0| vs shipped:", worst, "interior:", n_interior, "soft:", n_soft)
    assert n_interior >= 30 and n_soft >= 10, (n_interior, n_soft)


@pytest.mark.parametrize("variant", ["hp60", "thesis"])
def test_nutrunner_condensed_qp_agrees_with_the_direct_mpc(model, variant):
    spec = tightening_spec(variant=variant)
    c = condense(spec, model, OUTPUT_NAMES)
    rng = np.random.default_rng(5)
    done = 0
    while done < 6:
        th = reachable_theta(rng, c, near_target=done % 2 == 1)
        z, J = solve_condensed(c, th)
        if z is None:
            continue
        ud, Jd = solve_direct(spec, model, th, OUTPUT_NAMES)
        assert abs(c.first_move(th, z)[0] - ud[0, 0]) <= 1e-6 * max(1.0, abs(ud[0, 0]))
        assert J == pytest.approx(Jd, rel=1e-6)
        done += 1


def test_rundown_specs_condense_with_their_sizes(model):
    mR = design_model(NUTRUNNER_PARAMETERS, "R", "slack")
    th = condense(rundown_spec(variant="thesis"), mR, OUTPUT_NAMES)
    h60 = condense(rundown_spec(variant="hp60"), mR, OUTPUT_NAMES)
    # θ = 7 states + u_prev (ω_ref is a constant); rows: u (2 per move), ω, ψ, parameter set.
    assert th.sizes == (8, 10, 20 + 50 + 50 + 4)
    assert h60.sizes == (8, 2, 4 + 8 + 4)
    assert th.theta_names[-1] == "i_ref_prev"
    # Cruising at ω_ref = 5760 rad/s with the rundown friction current: the MPC holds it.
    v = NUTRUNNER_PARAMETERS.v
    w = rundown_spec().tracks[0].reference  # N·2π·1000 rpm/60 ≈ 5759.6 rad/s
    T_run = v.c_j * w / v.N                      # joint viscous torque at the spindle
    i_hold = (v.c_m * w + T_run / v.N) / v.k_m
    x = np.array([i_hold, v.N * (T_run / v.k_t), w, 0.0, w / v.N, 0.0, 0.0])
    # ψ settles at T_run/K_o; start the tool body there so nothing moves.
    K_o = v.k_o_slack * v.l_o ** 2
    x[5] = T_run / K_o
    x[1] += v.N * x[5]
    theta = np.concatenate([x, [i_hold]])
    z, J = solve_condensed(th, theta)
    assert th.first_move(theta, z)[0] == pytest.approx(i_hold, abs=1e-3)
    assert J < 1e-3


def test_spring_torque_signal_is_the_twist_torque():
    v = NUTRUNNER_PARAMETERS.v
    s = spring_torque()
    assert dict(s.terms) == pytest.approx({"phi": v.k_t / v.N, "theta": -v.k_t, "psi": -v.k_t})
