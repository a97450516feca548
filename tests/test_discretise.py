"""Exact ZOH and measurement-delay augmentation, against scipy."""

import numpy as np
import pytest
from scipy.signal import cont2discrete

from empc.discretise import delay_samples, discretise, with_output_delay, zoh
from empc.models import nutrunner as nr
from empc.models.nutrunner.params import NUTRUNNER_PARAMETERS as P


@pytest.mark.parametrize("phase", ["R", "T", "S"])
def test_zoh_matches_scipy(phase):
    A, B, C, D, _ = nr.design_matrices(P, phase, "stiff")
    Ad, Bd, Cd, Dd, _ = cont2discrete((A, B, C, D), P.v.Ts, method="zoh")
    dm = discretise(A, B, C, D, P.v.Ts)
    np.testing.assert_allclose(dm.Phi, Ad, rtol=1e-9, atol=1e-9 * np.abs(Ad).max())
    np.testing.assert_allclose(dm.Gamma, Bd, rtol=1e-9, atol=1e-9 * np.abs(Bd).max())
    assert dm.Phi[0, 0] == pytest.approx(np.exp(-P.v.beta * P.v.Ts))  # 0.208: the current pole
    assert dm.Phi[0, 0] == pytest.approx(0.208, abs=1e-3)


def test_affine_term():
    A = np.array([[0.0, 1.0], [0.0, 0.0]])
    B = np.array([[0.0], [1.0]])
    Phi, Gam, gam = zoh(A, B, 0.5, c=np.array([0.0, -9.81]))
    np.testing.assert_allclose(gam, [-9.81 * 0.125, -9.81 * 0.5])
    np.testing.assert_allclose(Gam.ravel(), [0.125, 0.5])
    with pytest.raises(ValueError, match="sample time must be a positive"):
        zoh(A, B, 0.0)


def _response(dm, u, steps):
    x = np.zeros(dm.n)
    ys = []
    for k in range(steps):
        ys.append(dm.output(x, u[k]))
        x = dm.step(x, u[k])
    return np.array(ys)


def test_integer_delay_shifts_the_output():
    A, B, C, D, names = nr.design_matrices(P, "T", "slack")
    Ts = P.v.Ts
    plain = discretise(A, B, C, D, Ts)
    delayed = with_output_delay(A, B, C, D, Ts, 1e-3, state_names=names, output_names=nr.OUTPUT_NAMES)
    assert delay_samples(1e-3, Ts) == (4, 0.0)
    assert delayed.n == 7 + 4 * 5 and delayed.n_plant == 7
    assert delayed.state_names[7] == "i[-1]" and delayed.state_names[-1] == "phi[-4]"
    rng = np.random.default_rng(1)
    u = rng.uniform(-80, 80, size=60)
    y0, yd = _response(plain, u, 60), _response(delayed, u, 60)
    np.testing.assert_allclose(yd[4:], y0[:-4], rtol=1e-10, atol=1e-9)
    assert not yd[:4].any()


def test_fractional_delay_is_exact():
    # first-order lag; the output delayed by 1.5 samples equals the analytic response
    a, Ts = 50.0, 0.01
    A, B, C, D = np.array([[-a]]), np.array([[a]]), np.array([[1.0]]), np.array([[0.0]])
    dm = with_output_delay(A, B, C, D, Ts, 1.5 * Ts)
    assert dm.n == 1 + 2
    steps = 30
    y = _response(dm, np.ones(steps), steps)[:, 0]
    t = np.arange(steps) * Ts - 1.5 * Ts
    exact = np.where(t > 0, 1.0 - np.exp(-a * np.clip(t, 0, None)), 0.0)
    np.testing.assert_allclose(y, exact, atol=1e-12)


def test_delay_validation():
    with pytest.raises(ValueError, match="delay must be a finite number ≥ 0, got -0.001"):
        delay_samples(-1e-3, 0.25e-3)
