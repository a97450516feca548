"""Observer design and the float reference on simulated nutrunner runs (1 ms delay, noise)."""

from __future__ import annotations

import numpy as np
import pytest

from empc.models.nutrunner import design_matrices
from empc.observer.design import MeasurementSpec, ModeSpec, ResetSpec, design_observer
from empc.models.nutrunner.observer import nutrunner_observer
from empc.observer.reference import STATUS, FloatObserver
from empc.models.nutrunner.observer_scenario import run_nutrunner


@pytest.fixture(scope="module")
def design():
    return nutrunner_observer()


@pytest.fixture(scope="module")
def run(design):
    return run_nutrunner(design, t_final=0.4, seed=3)


def test_gains_stable_and_delay_in_samples(design):
    assert design.d == 4
    assert [m.name for m in design.modes] == ["R_slack", "T_slack", "S_slack", "R_stiff", "T_stiff", "S_stiff"]
    for md in design.modes:
        rho = max(abs(np.linalg.eigvals(md.error_dynamics)))
        assert rho < 0.999, md.name
        # DARE residual (relative)
        P, Phi, C, R = md.P, md.Phi, md.C, md.Rv
        res = Phi @ P @ Phi.T - Phi @ P @ C.T @ np.linalg.solve(C @ P @ C.T + R, C @ P @ Phi.T) + md.Qw - P
        assert np.abs(res).max() <= 1e-6 * np.abs(P).max(), md.name


def test_run_visits_every_phase_and_switches_from_the_estimate(run):
    modes = set(run.mode)
    assert {"R_slack", "T_slack", "S_slack", "S_stiff"} <= modes
    names = [r for rr in run.resets for r in rr]
    assert names == ["snug_slack", "stop_slack", "stiffen_S"]


def test_estimation_error_small_per_mode(run):
    # RMS physical error per state over each observer mode (excluding the first 4 samples
    # after a switch, where the delayed filter still runs the old mode).
    sw = {k for k, r in enumerate(run.resets) if r}
    keep = np.ones(len(run.mode), bool)
    for k in sw:
        keep[k:k + 5] = False
    limits = {"i": 1e-6, "phi": 2e-3, "omega": 3.0, "theta": 1e-3, "theta_dot": 0.3, "psi": 1e-3, "psi_dot": 0.2}
    for m in set(run.mode):
        sel = np.array([mm == m for mm in run.mode]) & keep
        e = run.phys_err[sel]
        for j, (name, lim) in enumerate(limits.items()):
            if np.isfinite(e[:, j]).any():
                rms = float(np.sqrt(np.nanmean(e[:, j] ** 2)))
                assert rms < lim, (m, name, rms)


def test_error_converges_from_a_wrong_initial_estimate(design):
    # A slow rundown that stays in mode R for 0.4 s; the observer starts with a wrong estimate.
    run = run_nutrunner(design, t_final=0.4, seed=5, omega_ref=300.0)
    assert set(run.mode) == {"R_slack"}
    obs = FloatObserver(design, np.float64, "R_slack")
    x0 = np.array([10.0, 3.0, 200.0, 0.05, 5.0, 0.02, 0.5])
    obs.init("R_slack", x0)
    err = []
    for k in range(len(run.y)):
        x = obs.step(run.y[k])
        obs.input(run.u[k])
        err.append(np.abs(x - run.x_true[k]))
    err = np.array(err)
    # fast states (current, angle, speed) join the truth within 12.5 ms (50 samples)
    assert err[0, 2] > 100 and err[50:, 2].max() < 1.0 and err[50:, 1].max() < 1e-3
    # θ and ψ are told apart only through the tool-arm mode (the slowest error pole,
    # ρ ≈ 0.9986): their error decays at that rate
    rho = design.modes[0].rho
    assert err[-50:, 3].mean() < 3 * rho ** (len(err) - 100) * err[50:100, 3].mean() + 1e-3
    assert err[-50:, 3].mean() < 0.3 * err[50:100, 3].mean()


def test_delay_compensation_beats_the_delayed_estimate(design, run):
    # The filter's own (delayed) estimate lags 1 ms: its speed error is much larger.
    obs = FloatObserver(design, np.float64, "R_slack")
    lag, cur = [], []
    for k in range(len(run.y)):
        x = obs.step(run.y[k])
        if run.mode[k].startswith("R") and not any(run.resets[k]) and obs.mode_delayed == obs.mode:
            truth = run.x_true[k, :7]
            lag.append(obs.xc[2] - truth[2])
            cur.append(x[2] - truth[2])
        for r in run.resets[k]:
            x = obs.reset(r, x)
        obs.input(run.u[k])
    assert np.sqrt(np.mean(np.square(cur))) * 20 < np.sqrt(np.mean(np.square(lag)))


def test_reset_is_bumpless(design):
    obs = FloatObserver(design, np.float64, "R_slack")
    p = 2 * np.pi
    x0 = np.array([50.0, 55 * p + 2.0, 5000.0, p + 0.001, 90.0, 0.001, 0.1])
    obs.init("R_slack", x0)
    for _ in range(6):
        y = design.modes[0].C @ obs.xp
        x = obs.step(y)
        obs.input([60.0])
    x = obs.step(design.modes[0].C @ obs.xp)
    yhat_before = design.modes[0].C @ x
    x2 = obs.reset("snug_slack", x)
    # The encoder prediction of the mapped estimate (with the new offset) is unchanged.
    yhat_after = design.modes[1].C @ x2 + obs.e_now
    assert abs(yhat_after[4] - yhat_before[4]) < 1e-9
    assert abs(yhat_after[2] - yhat_before[2]) < 1e-6  # torque continuous (twist kept)
    obs.input([60.0])
    # Recomputing the prediction from the delayed filter gives the mapped estimate again.
    x3 = obs.step(design.modes[0].C @ obs.xp)
    assert obs.mode == 1 and obs.mode_delayed == 0
    step = design.modes[1].Phi @ x2 + design.modes[1].Gamma[:, 0] * 60.0
    assert np.allclose(x3, step, rtol=1e-9, atol=1e-9)


def test_bad_measurements_skip_the_channel_and_flag(design):
    obs = FloatObserver(design, np.float64, "R_slack")
    y = np.zeros(5)
    obs.step(y)
    assert obs.status == 0
    y[1] = np.nan
    obs.step(y)
    assert obs.status & STATUS["MEAS_NAN"] and not obs.status & STATUS["PREDICT_ONLY"]
    y[:] = [np.inf, -np.inf, 1e9, np.nan, -1e9]
    xc_before = obs.xp.copy()
    obs.step(y)
    assert obs.status & STATUS["MEAS_NAN"] and obs.status & STATUS["MEAS_RANGE"]
    assert obs.status & STATUS["PREDICT_ONLY"]
    assert np.array_equal(obs.xc, xc_before)   # predict only


def test_validation_names_field_and_value():
    A, B, C, D, names = design_matrices(phase="T")
    meas = MeasurementSpec(("i", "omega", "T_t", "psi_ddot", "phi"), (0.5, 2, 0.2, 2, 1e-3),
                           (-100,) * 5, (100,) * 5, 1e-3)
    good = ModeSpec("T", A, B, C, D, np.full(7, 1e-2), (100.0,) * 7, names)
    with pytest.raises(ValueError, match=r"measurement\.sigma\.omega.*-2"):
        MeasurementSpec(("i", "omega"), (0.5, -2), (0, 0), (1, 1))
    with pytest.raises(ValueError, match=r"measurement\.delay.*0\.0003"):
        design_observer("o", [good], MeasurementSpec(meas.names, meas.sigma, meas.lo, meas.hi, 3e-4),
                        0.25e-3, (100.0,))
    with pytest.raises(ValueError, match=r"modes\[0\]\(T\)\.x_range"):
        design_observer("o", [ModeSpec("T", A, B, C, D, np.full(7, 1e-2), (1.0,) * 6, names)], meas,
                        0.25e-3, (100.0,))
    with pytest.raises(ValueError, match=r"name: must be an ASCII C identifier.*'9x'"):
        design_observer("9x", [good], meas, 0.25e-3, (100.0,))
    with pytest.raises(ValueError, match=r"resets\[0\]\(bad\)\.target: unknown mode 'Q'"):
        design_observer("o", [good], meas, 0.25e-3, (100.0,), [ResetSpec("bad", "T", "Q", np.eye(7))])
    with pytest.raises(ValueError, match=r"modes\[0\]\(T\)\.C: expected shape \(5, 7\)"):
        design_observer("o", [ModeSpec("T", A, B, C[:4], D, np.full(7, 1e-2), (100.0,) * 7, names)],
                        meas, 0.25e-3, (100.0,))
    obs = FloatObserver(design_observer("o", [good], meas, 0.25e-3, (100.0,)))
    with pytest.raises(ValueError, match=r"y: expected 5 channels, got 3"):
        obs.step([1.0, 2.0, 3.0])


def test_delay_operators_equal_stepping_the_model(design):
    """P_L x + W_L [u_0..u_(L-1)] + c_L is L samples of x+ = Phi x + Gamma u + gamma."""
    from empc.observer.reference import delay_operators

    rng = np.random.default_rng(3)
    for md in design.modes:
        P, W, c = delay_operators(md, design.d)
        assert P.shape == (design.d, md.n, md.n) and W.shape == (md.n, design.d * design.m)
        assert np.array_equal(P[0], md.Phi) and np.array_equal(W[:, -design.m:], md.Gamma)
        assert np.array_equal(c[0], md.gamma)
        for L in range(1, design.d + 1):
            x0 = rng.normal(size=md.n) * np.array(md.x_range) * 0.1
            U = rng.normal(size=(L, design.m)) * 50.0
            x = x0.copy()
            for i in range(L):
                x = md.Phi @ x + md.Gamma @ U[i] + md.gamma
            y = P[L - 1] @ x0 + W[:, (design.d - L) * design.m:] @ U.ravel() + c[L - 1]
            assert np.allclose(y, x, rtol=1e-12, atol=1e-12 * np.max(np.abs(x)))
    # d = 0 still has the one-step operator (the input is used at once)
    P, W, c = delay_operators(design.modes[0], 0)
    assert P.shape[0] == 1 and np.array_equal(P[0], design.modes[0].Phi)
