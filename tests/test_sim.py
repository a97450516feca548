"""Hybrid simulator: exactness, guards, resets, timers, sensors, determinism."""

import numpy as np
import pytest

from empc.models.nutrunner import baselines as bl
from empc.config import parse_config
from empc.models import nutrunner as nr
from empc.models.nutrunner.params import NUTRUNNER_PARAMETERS as P
from empc.sim import Sensor, simulate


def test_open_loop_full_current_reaches_1000_rpm_at_20_8_ms():
    tr = simulate(nr.build_plant(P, "slack"), bl.ConstantCurrent(80.0), 0.06, P.v.Ts,
                  nr.sensor(P, noise=False, delay=False))
    rpm = tr.state("omega") / P.v.N * 60 / (2 * np.pi)
    k = int(np.argmax(rpm >= 1000.0))
    assert tr.t[k] == pytest.approx(20.8e-3, abs=0.1e-3)
    assert tr.state("theta")[k] == pytest.approx(1.15, abs=0.01)
    assert tr.t[int(np.argmax(rpm >= 655.0))] == pytest.approx(12.8e-3, abs=0.1e-3)
    # rundown torque ≈ 1 Nm at 1000 rpm (thread friction c_j θ̇), ψ ≈ 0.4 mrad
    assert tr.output("T_t")[k] == pytest.approx(1.0, abs=0.1)
    assert abs(tr.state("psi")[k]) == pytest.approx(0.4e-3, abs=0.2e-3)


def test_snug_reset_keeps_torque_and_encoder_continuous():
    tr = simulate(nr.build_plant(P, "slack"), bl.ConstantCurrent(80.0), 0.06, P.v.Ts,
                  nr.sensor(P, noise=False, delay=False))
    t_snug = tr.first_event("snug")
    assert t_snug == pytest.approx(0.0528, abs=2e-4)
    k = int(np.searchsorted(tr.t, t_snug))
    T = tr.output("T_t")
    assert abs(T[k] - T[k - 1]) < 0.05
    assert abs(tr.state("theta")[k]) < 1e-3 and tr.state("theta")[k - 1] > 6.28
    assert np.abs(np.diff(tr.output("phi"))).max() < 0.1  # the encoder never jumps
    assert tr.mode_names[tr.mode[k]] == "T_slack" and tr.mode_names[tr.mode[k - 1]] == "R_slack"


def test_matches_a_single_exact_zoh_solution_without_guards():
    """Within one mode, the simulator equals expm of the whole interval."""
    from scipy.linalg import expm
    plant = nr.build_plant(P, "slack")
    tr = simulate(plant, bl.ConstantCurrent(10.0), 0.01, P.v.Ts, nr.sensor(P, noise=False, delay=False))
    q = plant.mode("R_slack")
    n = q.n
    M = np.zeros((n + 1, n + 1))
    M[:n, :n], M[:n, n] = q.A, q.B[:, 0] * 10.0
    x_end = expm(M * tr.t[-1])[:n, n]
    np.testing.assert_allclose(tr.x[-1], x_end, rtol=1e-7, atol=1e-9)


def test_operator_stiffens_120_ms_after_snug():
    tr = simulate(nr.build_plant(P, "slack_then_stiff"), bl.CrudeSpeedPI(P), 0.25, P.v.Ts,
                  nr.sensor(P, noise=False, delay=False))
    assert tr.first_event("operator_stiff") == pytest.approx(tr.first_event("snug") + 0.120, abs=6e-6)
    k = int(np.searchsorted(tr.t, 0.24))
    assert tr.mode_names[tr.mode[k]].endswith("_stiff")


def test_delay_noise_and_quantisation_of_the_sensor():
    sen = nr.sensor(P)  # 1 ms delay, noise, encoder quantum
    ctl = bl.ConstantCurrent(80.0)
    a = simulate(nr.build_plant(P, "slack"), ctl, 0.01, P.v.Ts, sen, seed=3)
    b = simulate(nr.build_plant(P, "slack"), ctl, 0.01, P.v.Ts, sen, seed=3)
    c = simulate(nr.build_plant(P, "slack"), ctl, 0.01, P.v.Ts, sen, seed=4)
    np.testing.assert_array_equal(a.y_meas, b.y_meas)
    assert np.abs(a.y_meas - c.y_meas).max() > 0.1
    ideal = simulate(nr.build_plant(P, "slack"), ctl, 0.01, P.v.Ts, sen.noiseless())
    i_true = ideal.output("i")[::50]
    k = 10
    assert ideal.y_meas[k, 0] == pytest.approx(i_true[k - 4], abs=1e-9)  # 4 samples late
    q = 2 * np.pi / 8000
    np.testing.assert_allclose(ideal.y_meas[:, 4] / q, np.round(ideal.y_meas[:, 4] / q), atol=1e-9)
    resid = a.y_meas[:, 2] - ideal.y_meas[:, 2]
    assert 0.1 < resid.std() < 0.3  # σ_T = 0.2 Nm


def test_generic_linear_plant_with_guard_reset_timer_and_monitor():
    cfg = parse_config('''
name = "ball"
[plant]
model = "linear"
states = ["h", "v"]
inputs = ["f"]
outputs = ["height"]
x0 = [1.0, 0.0]
parameters = { g = 9.81, e = 0.5 }
[plant.modes.fly]
A = [[0, 1], [0, 0]]
B = [[0], [1]]
C = [[1, 0]]
c = [0, -9.81]
[plant.modes.rest]
A = [[0, 0], [0, 0]]
B = [[0], [0]]
C = [[1, 0]]
[[plant.transitions]]
from = "fly"
to = "rest"
guard = ["height <= 0", "v > -1.0"]
reset = { h = 0, v = 0 }
event = "landed"
[[plant.transitions]]
from = "fly"
to = "fly"
guard = ["height <= 0", "v < 0"]
reset = { h = "0", v = "-e*v" }
event = "bounce"
[[plant.transitions]]
from = "rest"
to = "fly"
guard = "time_since(landed) >= 0.5"
reset = { v = "3*g/g" }
event = "kick"
[[plant.monitors]]
name = "below_ground"
modes = ["fly"]
condition = "h < -0.01"
[sampling]
Ts = 0.01
internal_step = 1e-4
''')
    class Zero:
        def reset(self): pass
        def step(self, s): return 0.0
    tr = simulate(cfg.plant, Zero(), 2.5, cfg.Ts, cfg.sensor, h=cfg.h)
    g, e = 9.81, 0.5
    t1, v1 = np.sqrt(2 / g), np.sqrt(2 * g)
    expect = [t1, t1 + 2 * e * v1 / g, t1 + 2 * e * v1 / g + 2 * e * e * v1 / g]
    # each impact is detected within one internal step (1e-4 s) after it happens
    np.testing.assert_allclose(tr.events["bounce"][:3], expect, atol=6e-4)
    assert tr.events["bounce"][3] == pytest.approx(expect[-1] + 2 * e ** 3 * v1 / g + 0.5 + 6 / g, abs=1e-3)
    t_land = expect[-1] + 2 * e ** 3 * v1 / g
    assert tr.first_event("landed") == pytest.approx(t_land, abs=8e-4)
    assert tr.first_event("kick") - tr.first_event("landed") == pytest.approx(0.5, abs=1.1e-4)
    k = int(np.searchsorted(tr.t, t_land + 0.25))
    assert tr.mode_names[tr.mode[k]] == "rest" and tr.x[k, 0] == 0.0
    assert "below_ground" not in tr.flags and tr.x[:, 0].min() > -0.01
    # the kick launches the ball at 3 m/s: apex 3²/(2g) above the ground
    assert tr.x[:, 0][tr.t > t_land + 0.5].max() == pytest.approx(9 / (2 * g), abs=1e-3)


def test_bad_controller_output_and_arguments():
    class Bad:
        def reset(self): pass
        def step(self, s): return float("nan")
    plant = nr.build_plant(P, "slack")
    with pytest.raises(ValueError, match="controller returned"):
        simulate(plant, Bad(), 0.001, P.v.Ts, nr.sensor(P))
    with pytest.raises(ValueError, match="Ts: 0.00025 s is not a whole number of 3e-05 s steps"):
        simulate(plant, bl.ConstantCurrent(0.0), 0.001, P.v.Ts, nr.sensor(P), h=3e-5)
    with pytest.raises(ValueError, match="unknown output 'torque'"):
        simulate(plant, bl.ConstantCurrent(0.0), 0.001, P.v.Ts, Sensor(("torque",)))
    with pytest.raises(ValueError, match="sensor.noise_std: 1 values for 2 outputs"):
        Sensor(("i", "omega"), noise_std=(1.0,))
