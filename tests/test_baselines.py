"""Baselines reproduce the reference figures of the model document §7."""

import numpy as np
import pytest

from empc.models.nutrunner import baselines as bl
from empc.config import load_config
from empc.models import nutrunner as nr
from empc.models.nutrunner.params import NUTRUNNER_PARAMETERS as P
from empc.models.nutrunner.scenarios import run_scenario
from empc.sim import simulate


@pytest.fixture(scope="module")
def cfg():
    return load_config()


def test_bang_bang_bound():
    at_snug = bl.run_speed_then_brake(0.0)
    assert at_snug.final_torque == pytest.approx(33.8, abs=0.3)
    best = bl.bang_bang_bound()
    assert np.degrees(best.switch_angle) == pytest.approx(24.0, abs=1.0)
    assert best.final_torque == pytest.approx(50.0, abs=0.1)
    assert best.t_stop - best.t_snug == pytest.approx(12.7e-3, abs=0.3e-3)
    assert best.t_stop == pytest.approx(82.7e-3, abs=0.5e-3)
    assert best.psi_dot_at_stop == pytest.approx(2.07, abs=0.1)
    assert best.psi_at_stop == pytest.approx(0.018, abs=0.002)
    slow = bl.bang_bang_bound(rpm=655.0)
    assert slow.t_stop - slow.t_snug == pytest.approx(16.0e-3, abs=0.4e-3)


def test_crude_speed_pi_overshoots_to_68_nm(cfg):
    m = run_scenario(cfg, "crude_pi").metrics
    assert m["snug_s"] == pytest.approx(70.0e-3, abs=0.3e-3)
    assert m["final_torque_Nm"] == pytest.approx(68.0, abs=1.0)
    assert m["peak_abs_psi_rad"] == pytest.approx(0.18, abs=0.01)


def test_two_step_stiff_operator(cfg):
    m = run_scenario(cfg, "two_step_stiff").metrics
    assert m["final_torque_Nm"] == pytest.approx(50.05, abs=0.15)
    assert m["peak_abs_psi_rad"] == pytest.approx(0.17, abs=0.005)
    assert m["joint_stop_s"] == pytest.approx(0.146, abs=0.006)
    assert -3.0 < m["min_torque_Nm"] < 0.0
    assert m["loosened"] == 0.0


def test_two_step_slack_operator_violates_the_limit(cfg):
    m = run_scenario(cfg, "two_step_slack").metrics
    assert m["final_torque_Nm"] == pytest.approx(50.05, abs=0.15)
    assert m["peak_abs_psi_rad"] == pytest.approx(0.41, abs=0.04)


def test_two_step_step_one_overshoots_to_49_nm():
    tr = simulate(nr.build_plant(P, "stiff"), bl.TwoStep(P), 0.3, P.v.Ts, nr.sensor(P, noise=False, delay=False))
    t1 = tr.events["stick"][0]
    assert P.v.k_j * tr.state("theta")[int(np.searchsorted(tr.t, t1))] == pytest.approx(49.0, abs=0.5)


def test_pretension_calibration_matches_the_stiff_peak(cfg):
    r = run_scenario(cfg, "two_step_pretensed")
    stiff = run_scenario(cfg, "two_step_stiff").metrics
    assert r.preload_N > 0
    assert r.metrics["peak_abs_psi_rad"] == pytest.approx(stiff["peak_abs_psi_rad"], rel=2e-3)
    # the pre-stretch energy is counted: more than the stiff operator's
    assert r.metrics["operator_energy_J"] > stiff["operator_energy_J"]


def test_shutoff_pi_root_locus_limit():
    A, B, C, D, names = nr.design_matrices(P, "S", "slack")
    K = bl.shutoff_pi_gain_limit(A, B, names.index("psi_dot"))
    assert K == pytest.approx(824.0, rel=0.01)
    variant_b = P.with_values({"J_operator": 0.306})
    A, B, *_ = nr.design_matrices(variant_b, "S", "slack")
    assert bl.shutoff_pi_gain_limit(A, B, 4) == pytest.approx(1731.0, rel=0.01)


def test_shutoff_pi_after_braking(cfg):
    m = run_scenario(cfg, "brake_shutoff_pi").metrics
    assert m["final_torque_Nm"] == pytest.approx(50.0, abs=0.15)
    assert 0.04 < m["peak_abs_psi_rad"] < 0.08     # 20 ms ramp: 0.055–0.076 in the reference
    assert -21.5 < m["min_torque_Nm"] < -11.0       # inside the −37.5 Nm no-loosening bound
    assert m["loosened"] == 0.0


def test_shutoff_pi_full_ramp_exceeds_the_psi_limit():
    best = bl.bang_bang_bound()
    ctl = bl.TightenThenShutoff(bl.SpeedThenBrake(P, best.switch_angle), bl.ShutoffPI(P, Kp=20.0))
    tr = simulate(nr.build_plant(P, "slack_then_stiff"), ctl, 0.3, P.v.Ts, nr.sensor(P, noise=False, delay=False))
    assert 0.115 < np.abs(tr.state("psi")).max() < 0.135
