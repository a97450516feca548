"""Config validation: one clear error naming the field and the value."""

import math

import pytest

from empc.config import ConfigError, load_config, parse_config

LINEAR = '''
name = "di"
[plant]
model = "linear"
states = ["p", "v"]
inputs = ["u"]
outputs = ["y"]
[plant.modes.a]
A = [[0, 1], [0, 0]]
B = [[0], [1]]
C = [[1, 0]]
[sampling]
Ts = 0.1
internal_step = 0.01
'''


def test_default_config_is_the_nutrunner():
    cfg = load_config()
    assert cfg.name == "nutrunner" and cfg.model == "nutrunner"
    assert cfg.Ts == 0.25e-3 and cfg.h == 5e-6 and cfg.sensor.delay == 1e-3
    assert cfg.sensor.outputs == ("i", "omega", "T_t", "psi_ddot", "phi")
    assert cfg.sensor.noise_std == (0.5, 2.0, 0.2, 2.0, 0.0)
    assert cfg.sensor.quantum[4] == pytest.approx(2 * math.pi / 8000)
    assert cfg.params.value("k_j") == 60.0 and cfg.params["k_j"].tag == "user"
    assert len(cfg.digest) == 64


def test_linear_config_builds():
    cfg = parse_config(LINEAR)
    assert cfg.plant.mode_names == ("a",) and cfg.Ts == 0.1 and cfg.plant.x0.tolist() == [0, 0]


@pytest.mark.parametrize("edit,message", [
    (lambda s: s.replace('model = "linear"', 'model = "quadcopter"'), "plant.model: unknown model 'quadcopter'"),
    (lambda s: s.replace("A = [[0, 1], [0, 0]]", "A = [[0, 1, 2], [0, 0, 1]]"), r"plant.modes.a.A: expected shape 2x2, got 2x3"),
    (lambda s: s.replace("A = [[0, 1], [0, 0]]", "A = [[0, nan], [0, 0]]"), r"plant.modes.a.A\[0\]\[1\]: must be finite, got nan"),
    (lambda s: s.replace("A = [[0, 1], [0, 0]]", "A = [[0, inf], [0, 0]]"), r"plant.modes.a.A\[0\]\[1\]: must be finite, got inf"),
    (lambda s: s.replace("A = [[0, 1], [0, 0]]", "A = [[0, \"x\"], [0, 0]]"), r"plant.modes.a.A\[0\]\[1\]: must be a number, got 'x'"),
    (lambda s: s.replace("Ts = 0.1", "Ts = -0.1"), r"sampling.Ts: must be > 0, got -0.1"),
    (lambda s: s.replace("Ts = 0.1", "Ts = 0"), r"sampling.Ts: must be > 0, got 0"),
    (lambda s: s.replace("internal_step = 0.01", "internal_step = 0.03"), r"sampling.internal_step: 0.03 s does not divide"),
    (lambda s: s.replace("[sampling]", "[sampling]\nTz = 1"), r"sampling.Tz: unknown key"),
    (lambda s: s.replace("[plant]", "colour = 'red'\n[plant]"), r"colour: unknown key"),
    (lambda s: s + "\n[[plant.transitions]]\nfrom='a'\nto='a'\nguard='speed > 1'\n", r"plant.transitions\[0\].guard \('speed > 1'\): unknown signal 'speed'"),
    (lambda s: s + "\n[[plant.transitions]]\nfrom='a'\nto='b'\nguard='p > 1'\n", r"plant.transitions\[0\].to: unknown mode 'b'"),
    (lambda s: s + "\n[[plant.transitions]]\nfrom='a'\nto='a'\nguard='p*v > 1'\n", r"product of two signals is not affine"),
    (lambda s: s + "\n[[plant.transitions]]\nfrom='a'\nto='a'\nguard='p + 1'\n", r"has no comparison operator"),
    (lambda s: s + "\n[[plant.transitions]]\nfrom='a'\nto='a'\nguard='p > 1'\nreset={w='0'}\n", r"reset.w: 'w' is not a state of mode 'a'"),
    (lambda s: s.replace('name = "di"', 'name = "9lives"'), r"name: must be a C identifier"),
    (lambda s: s.replace('states = ["p", "v"]', 'states = ["p", "p"]'), r"plant.states: duplicate names"),
    (lambda s: s + "\n[sensor]\noutputs=['z']\n", r"sensor.outputs: unknown output 'z'"),
    (lambda s: s + "\n[sensor]\nnoise_std={y=-1}\n", r"sensor.noise_std.y: must be ≥ 0, got -1"),
    (lambda s: s + "\n[sensor]\ndelay=0.015\n", r"sensor.delay: 0.015 s is not a whole number of internal steps"),
    (lambda s: s.replace('outputs = ["y"]', 'outputs = ["u"]'), r"signal names used twice"),
])
def test_linear_config_errors(edit, message):
    text = edit(LINEAR)
    with pytest.raises(ConfigError, match=message):
        parse_config(text)


def test_x0_dimension_is_checked():
    text = LINEAR.replace('outputs = ["y"]', 'outputs = ["y"]\nx0 = [1, 2, 3]')
    with pytest.raises(ConfigError, match=r"plant.x0: expected 2 values, got 3"):
        parse_config(text)


@pytest.mark.parametrize("plant,message", [
    ('[plant]\nmodel="nutrunner"\n[plant.parameters]\nk_jj=1\n', r"plant.parameters.k_jj: unknown parameter 'k_jj'"),
    ('[plant]\nmodel="nutrunner"\n[plant.parameters]\nJ_m=-1e-6\n', r"plant.parameters.J_m: must be > 0, got -1e-06"),
    ('[plant]\nmodel="nutrunner"\n[plant.parameters]\nk_j=nan\n', r"plant.parameters.k_j: must be a finite number, got nan"),
    ('[plant]\nmodel="nutrunner"\noperator="tired"\n', r"plant.operator: unknown operator model 'tired'"),
    ('[plant]\nmodel="nutrunner"\npreload_N=10\n', r"plant.preload_N: only used with operator = 'pretensed'"),
    ('[plant]\nmodel="nutrunner"\n[sensor]\nnoise_std={torque=1}\n', r"sensor.noise_std.torque: 'torque' is not a measured output"),
])
def test_nutrunner_config_errors(plant, message):
    with pytest.raises(ConfigError, match=message):
        parse_config(plant)


def test_unreadable_and_malformed_files(tmp_path):
    with pytest.raises(ConfigError, match="does not exist"):
        load_config(tmp_path / "nope.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[plant\nmodel=1")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(bad)


def test_sampling_overrides_reach_the_parameter_table():
    cfg = parse_config('[plant]\nmodel="nutrunner"\n[sampling]\nTs=0.5e-3\n[sensor]\ndelay=0.5e-3\n')
    assert cfg.params.value("Ts") == 0.5e-3 and cfg.params.value("delay") == 0.5e-3


LINEAR_CTL = LINEAR + '''
[controller]
initial_phase = "a"
[controller.phases.a]
model = "a"
observer = { Qw = [1e-6, 1e-4], x_range = [4.0, 4.0] }
[controller.phases.a.mpc]
Hp = 3
inputs = [ { name = "u", lower = -1.0, upper = 1.0, R = 0.1 } ]
box = { p = [-2.0, 2.0], v = [-2.0, 2.0] }
tracks = [ { signal = "y", weight = 1.0 } ]
'''


def test_linear_measurement_ranges_are_a_config_key():
    """A linear plant has no default measurement range: with a controller the config must give
    sensor.range (never a silent ±1e6)."""
    with pytest.raises(ConfigError, match=r"sensor.range.y: missing \(the observer's valid measurement range"):
        parse_config(LINEAR_CTL)
    cfg = parse_config(LINEAR_CTL + "\n[sensor]\nrange = { y = [-3.0, 3.5] }\n")
    assert cfg.sensor_range == ((-3.0, 3.5),) and cfg.plant_model.name == "linear"
    for bad, msg in (("{ y = [3.0, -3.0] }", r"sensor.range.y: needs lo < hi"),
                     ("{ y = [1.0] }", r"sensor.range.y: must be \[lo, hi\]"),
                     ("{ z = [0.0, 1.0] }", r"sensor.range.z: 'z' is not a measured output"),
                     ("{ y = [0.0, nan] }", r"sensor.range.y\[1\]: must be finite")):
        with pytest.raises(ConfigError, match=msg):
            parse_config(LINEAR_CTL + f"\n[sensor]\nrange = {bad}\n")
    # without a controller the range is optional (simulation only)
    assert parse_config(LINEAR).sensor_range is None
    # a phase without observer keys names the missing key and the model
    with pytest.raises(ConfigError, match=r"controller.phases.a.observer.Qw: missing \(plant.model = 'linear' has no default\)"):
        parse_config(LINEAR_CTL.replace("observer = { Qw = [1e-6, 1e-4], x_range = [4.0, 4.0] }\n", ""))


def test_the_reference_model_gives_its_measurement_ranges():
    cfg = load_config()
    assert cfg.plant_model.name == "nutrunner"
    assert cfg.sensor_range == ((-100.0, 100.0), (-8000.0, 8000.0), (-120.0, 120.0), (-1000.0, 1000.0),
                                (-1000.0, 1000.0))
