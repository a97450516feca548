"""Any linear plant through build and the closed loop (issue #19): tracking a nonzero
reference with a terminal cost, single-phase controllers, affine drift in a phase.

The plants are written in the README's config format; the closed loops run the Python
explicit law and the compiled C against the hybrid plant simulator.
"""

from __future__ import annotations

import numpy as np
import pytest

from empc.build import BuildError, build, check_controller_structure, python_controller
from empc.config import parse_config
from empc.mpc import Input, Interval, MPCSpec, Terminal, Track, condense
from empc.discretise import discretise
from empc.sim import Sensor, simulate

#: A double integrator (position p, speed v), one input, tracked p → r.
DI = '''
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
[sensor]
outputs = ["y"]
noise_std = { y = 0.001 }
range = { y = [-10, 10] }
[controller]
initial_phase = "run"
[controller.phases.run]
model = "a"
references = { r = 2.0 }
observer = { Qw = [1e-4, 1e-4], x_range = [10, 10] }
[controller.phases.run.mpc]
Hp = 10
inputs = [{ name = "u", lower = -1, upper = 1, R = 0.1, prev = [-1, 1, 1] }]
tracks = [{ signal = "p", weight = 1.0, reference = "r" }]
references = { r = [-3, 3, 3] }
box = { p = [-5, 5, 5], v = [-3, 3, 3] }
terminal = "dare"
'''

#: A first-order plant with an affine drift (a constant load c): ẋ = −x + u + 0.5. Tracking
#: r = 2 needs u_s = 1.5, which the u weight R must not pull towards 0.
FIRST_ORDER = '''
name = "fo"
[plant]
model = "linear"
states = ["x"]
inputs = ["u"]
outputs = ["y"]
[plant.modes.a]
A = [[-1.0]]
B = [[1.0]]
C = [[1.0]]
c = [0.5]
[sampling]
Ts = 0.1
internal_step = 0.01
[sensor]
outputs = ["y"]
noise_std = { y = 0.001 }
range = { y = [-10, 10] }
[controller]
initial_phase = "run"
[controller.phases.run]
model = "a"
references = { r = 2.0 }
observer = { Qw = [1e-4], x_range = [10] }
[controller.phases.run.mpc]
Hp = 5
inputs = [{ name = "u", lower = -3, upper = 3, R = 0.1, prev = [-3, 3, 3] }]
tracks = [{ signal = "x", weight = 1.0, reference = "r" }]
references = { r = [-2.5, 2.5, 3] }
box = { x = [-5, 5, 5] }
terminal = "dare"
'''

EPS32 = float(np.finfo(np.float32).eps)


def _local_law(law, theta, h=1e-5):
    """``u ≈ K θ + k`` of the explicit law around θ (affine inside a region: central
    differences are exact up to rounding)."""
    u0, _ = law(theta)
    K = np.zeros((u0.size, theta.size))
    for j in range(theta.size):
        e = np.zeros(theta.size)
        e[j] = h
        K[:, j] = (law(theta + e)[0] - law(theta - e)[0]) / (2 * h)
    return K, u0 - K @ theta


def _c_tolerance(d, theta, track_row):
    """Bound on the settled error of the float32 C controller.

    The C evaluates u = Kθ + k with float32 tables and arithmetic, and the float32 observer
    gives x̂ with a relative error of a few ε₃₂; both act as a constant input bias δu with
    :math:`|\\delta u| \\le c\\,(p+2)\\,\\varepsilon_{32}(|K||\\theta| + |k|)` (the dot product of p
    terms, the table rounding and the estimate's rounding through K; c = 16 a safety
    factor). A constant bias moves the closed-loop fixed point by :math:`G\\,\\delta u` with
    the DC gain :math:`G = c_t (I - A_{cl})^{-1} b` of the loop
    :math:`[x; u]^+ = A_{cl}[x; u] + b\\,\\delta u` (the law with u_prev fed back).
    """
    law = python_law(d)
    K, k = _local_law(law, theta)
    n, m = d.model.n, d.model.m
    Kx, Ku = K[:, :n], K[:, n:n + m]
    Acl = np.block([[d.model.Phi + d.model.Gamma @ Kx, d.model.Gamma @ Ku], [Kx, Ku]])
    b = np.vstack([d.model.Gamma, np.eye(m)])
    G = np.abs(np.concatenate([track_row, np.zeros(m)]) @ np.linalg.solve(np.eye(n + m) - Acl, b)).sum()
    du = 16 * (theta.size + 2) * EPS32 * (np.abs(K) @ np.abs(theta) + np.abs(k)).max()
    return G * du


def python_law(d):
    from empc.controller import SolutionLaw
    return SolutionLaw(d.cmpc, d.solution)


@pytest.fixture(scope="module", params=["di", "fo"])
def built(request, tmp_path_factory):
    text = {"di": DI, "fo": FIRST_ORDER}[request.param]
    cfg = parse_config(text)
    out = tmp_path_factory.mktemp(request.param)
    return cfg, build(cfg, out / "gen"), out


def test_terminal_cost_tracks_a_nonzero_reference_python_and_c(built):
    """Today's bug: the "dare" terminal target was fixed at 0 and r = 2 settled at 0.955."""
    from empc.cosim import compile_controller

    cfg, res, out = built
    (d,) = res.designs
    sensor = Sensor(cfg.sensor.outputs, cfg.sensor.delay)  # noiseless: the settled value is a fixed point
    py = python_controller(cfg, res.designs)
    tr = simulate(cfg.plant, py, 20.0, cfg.Ts, sensor, h=cfg.h)
    y_py = tr.output("y")[-1]
    # the Python law is float64 on the exact ZOH model: its fixed point is the target to the
    # solver's tolerance, and 200 samples of a stable loop leave no transient
    assert y_py == pytest.approx(2.0, abs=1e-6)
    assert py.status == 0

    ctl = compile_controller(cfg, res, out / "cffi")
    tr_c = simulate(cfg.plant, ctl, 20.0, cfg.Ts, sensor, h=cfg.h)
    x_end = tr_c.x[-1, :d.model.n]
    theta = np.concatenate([x_end, [tr_c.u[-1, 0] if tr_c.u.ndim > 1 else tr_c.u[-1]], [2.0]])
    tol = _c_tolerance(d, theta, np.eye(d.model.n)[0])
    assert 0 < tol < 1e-3
    assert tr_c.output("y")[-1] == pytest.approx(2.0, abs=tol)
    assert ctl.status == 0


def test_the_steady_state_target_is_affine_in_the_reference():
    """The target moves with r: the unconstrained law's fixed point is x_s(r) for every r."""
    model = discretise(np.array([[-1.0]]), np.array([[1.0]]), np.array([[1.0]]), np.zeros((1, 1)), 0.1,
                       c=np.array([0.5]), state_names=("x",))
    spec = MPCSpec(Hp=3, inputs=(Input("u", R=0.2, prev=Interval("u_prev", -5, 5)),),
                   state_box=(Interval("x", -5, 5),), tracks=(Track("x", 1.0, "r"),),
                   references=(Interval("r", -3, 3),), terminal=Terminal("dare"))
    c = condense(spec, model)
    q = c.mpqp
    for r in (-2.0, 0.0, 1.3, 2.5):
        # at the steady state x = r, u = u_s = (1 - Φ) r / Γ - γ / Γ the optimal move is 0
        u_s = ((1 - model.Phi[0, 0]) * r - model.gamma[0]) / model.Gamma[0, 0]
        th = c.scale_theta([r, u_s, r])
        z = -np.linalg.solve(q.H, q.f + q.F @ th)
        assert abs(c.unscale_z(z)[0]) < 1e-12 * max(1.0, abs(u_s))


@pytest.mark.parametrize("tracks, message", [
    # two inputs, one tracked signal: a line of steady states
    ((Track("p", 1.0, "r"),), r"MPCSpec.terminal: the steady-state target .* is not unique"),
    # the same signal tracked to two different references: no steady state
    ((Track("p", 1.0, "r"), Track("p", 1.0, 0.5), Track("v", 1.0)),
     r"MPCSpec.terminal: no steady state reaches the references"),
])
def test_a_terminal_target_that_is_not_unique_or_absent_is_refused(tracks, message):
    A, B = np.array([[0.0, 1.0], [0.0, 0.0]]), np.array([[0.0, 0.0], [1.0, 1.0]])
    model = discretise(A, B, np.eye(2), np.zeros((2, 2)), 0.1, state_names=("p", "v"))
    inputs = (Input("u1", -1, 1, R=0.1), Input("u2", -1, 1, R=0.1))
    if len(tracks) > 1:  # make the two-input case square again: the references conflict
        inputs = (Input("u1", -1, 1, R=0.1),)
        model = discretise(A, B[:, :1], np.eye(2), np.zeros((2, 1)), 0.1, state_names=("p", "v"))
    spec = MPCSpec(Hp=3, inputs=inputs, state_box=(Interval("p", -5, 5), Interval("v", -3, 3)),
                   tracks=tracks, references=(Interval("r", -3, 3),), terminal=Terminal("dare"))
    with pytest.raises(ValueError, match=message):
        condense(spec, model)


def test_the_refusal_comes_from_the_config_before_any_solve(monkeypatch):
    import empc.build as eb

    def no_solve(*a, **k):
        raise AssertionError("the mpQP was solved before the structural refusal")

    monkeypatch.setattr(eb, "solve", no_solve)
    text = DI.replace('inputs = ["u"]', 'inputs = ["u", "w"]').replace("B = [[0], [1]]", "B = [[0, 0], [1, 1]]")
    text = text.replace('prev = [-1, 1, 1] }]', 'prev = [-1, 1, 1] }, { name = "w", lower = -1, upper = 1, R = 0.1 }]')
    with pytest.raises(BuildError, match=r"controller.phases.run.mpc: MPCSpec.terminal: .* not unique"):
        build(parse_config(text))
    # two phases and no switch: refused from the sizes alone
    two = DI + '''
[controller.phases.hold]
model = "a"
references = { r = 0.0 }
observer = { Qw = [1e-4, 1e-4], x_range = [10, 10] }
[controller.phases.hold.mpc]
Hp = 3
inputs = [{ name = "u", lower = -1, upper = 1, R = 0.1, prev = [-1, 1, 1] }]
tracks = [{ signal = "p", weight = 1.0, reference = "r" }]
references = { r = [-3, 3, 3] }
box = { p = [-5, 5, 5], v = [-3, 3, 3] }
'''
    # a sensor channel the observer cannot use (no noise, no quantum)
    with pytest.raises(BuildError, match=r"sensor.noise_std.y: the observer needs a noise level > 0"):
        build(parse_config(DI.replace("noise_std = { y = 0.001 }", "noise_std = { y = 0.0 }")))
    cfg = parse_config(two)
    with pytest.raises(BuildError, match=r"controller: controller.switches: 2 phases and no switch"):
        check_controller_structure(cfg)
    with pytest.raises(BuildError, match=r"2 phases and no switch"):
        build(cfg)


def test_a_single_phase_controller_renders_no_switch_table(built):
    cfg, res, out = built
    c_text = res.files[f"{cfg.name}.c"]
    assert "single-phase controller" in c_text and f"{cfg.name}_switches[" not in c_text
    assert res.description["switches"] == []


def test_feasibility_report_matches_the_exact_fraction(tmp_path, capsys):
    """A hard bound x ≤ 3 on the first-order plant: from x the QP is feasible iff
    x₁ = Φx + Γu₀ + γ ≤ 3 for some u₀ ≥ −3, i.e. x ≤ x* = (3 − γ + 3Γ)/Φ (later steps then hold:
    u = −3 holds x below its steady state −2.5). u_prev and r do not matter (no rate limit),
    so the exact feasible fraction of the box is (x* + 5)/10."""
    from empc.cli import main
    import json

    text = FIRST_ORDER.replace('tracks = [', 'bounds = [{ signal = "x", upper = 3.0 }]\ntracks = [')
    cfg_path = tmp_path / "fo.toml"
    cfg_path.write_text(text)
    out = tmp_path / "gen"
    assert main(["build", str(cfg_path), "-o", str(out)]) == 0
    printed = capsys.readouterr().out
    doc = json.loads((out / "build.json").read_text())["phases"][0]["feasible_fraction"]
    model = discretise(np.array([[-1.0]]), np.array([[1.0]]), np.array([[1.0]]), np.zeros((1, 1)), 0.1,
                       c=np.array([0.5]))
    x_star = (3 - model.gamma[0] + 3 * model.Gamma[0, 0]) / model.Phi[0, 0]
    exact = (x_star + 5) / 10
    assert doc["method"] == "sampled" and doc["samples"] == 16384 and doc["confidence"] == 0.95
    assert doc["lower"] <= exact <= doc["upper"]
    assert doc["upper"] - doc["lower"] < 0.02 and abs(doc["fraction"] - exact) < 0.01
    assert "run: the QP is feasible on" in printed and "FALLBACK" in printed
    # without the bound: feasible on the whole box, exactly
    cfg_path.write_text(FIRST_ORDER)
    assert main(["build", str(cfg_path), "-o", str(out)]) == 0
    doc = json.loads((out / "build.json").read_text())["phases"][0]["feasible_fraction"]
    assert doc == {"fraction": 1.0, "lower": 1.0, "upper": 1.0, "samples": 0, "confidence": 1.0, "method": "exact"}


# ------------------------------------------------------------------ scenarios and simulate

SCENARIOS = '''
[[scenarios]]
name = "hold"
duration = 8.0
references = { r = [{ at = 0.0, step = 2.0 }] }

[[scenarios]]
name = "steps"
duration = 16.0
x0 = [6.0, 0.0]
references = { r = [{ at = 0.0, step = 2.0 }, { at = 8.0, step = -1.0 }, { at = 12.0, ramp = 0.0, over = 2.0 }] }
input_disturbance = { u = [{ at = 14.0, step = 0.05 }] }
noise_std = { y = 0.0 }
seed = 3
'''


@pytest.mark.parametrize("edit, message", [
    (lambda s: s.replace('r = [{ at = 0.0, step = 2.0 }] }', 'q = [{ at = 0.0, step = 2.0 }] }'),
     r"scenarios.hold.references.q: not a reference parameter of the controller; known: r"),
    (lambda s: s.replace("x0 = [6.0, 0.0]", "x0 = [6.0]"), r"scenarios.steps.x0: expected 2 values"),
    (lambda s: s.replace("{ at = 8.0, step = -1.0 }", "{ at = 1.0, step = -1.0 }").replace("{ at = 0.0, step = 2.0 }, ", "{ at = 3.0, step = 2.0 }, "),
     r"scenarios.steps.references.r\[1\].at: 1.0 s is before the previous event's end \(3.0 s\)"),
    (lambda s: s.replace("ramp = 0.0, over = 2.0", "ramp = 0.0"), r"scenarios.steps.references.r\[2\].over: missing \(required\)"),
    (lambda s: s.replace("u = [{ at = 14.0", "w = [{ at = 14.0"), r"scenarios.steps.input_disturbance.w: not a plant input"),
    (lambda s: s.replace("noise_std = { y = 0.0 }", "noise_std = { y = -1.0 }"), r"scenarios.steps.noise_std.y: must be ≥ 0, got -1.0"),
    (lambda s: s.replace("seed = 3", "seed = -3"), r"scenarios.steps.seed: must be an integer ≥ 0, got -3"),
    (lambda s: s.replace("duration = 8.0", "duration = 0"), r"scenarios\[0\].duration|scenarios.hold.duration: must be > 0"),
    (lambda s: s + '\n[[scenarios]]\nname = "hold"\nduration = 1.0\n', r"scenarios\[2\].name: duplicate scenario 'hold'"),
])
def test_scenario_config_errors_name_the_field(edit, message):
    from empc.config import ConfigError
    with pytest.raises(ConfigError, match=message):
        parse_config(edit(DI + SCENARIOS))


def test_simulate_runs_config_scenarios_and_reports_generic_metrics(tmp_path, capsys):
    """`empc simulate` on a linear plant: the constant-reference scenario runs the compiled C,
    the one with reference steps the Python law; metrics recomputed here from the trajectory."""
    import json

    from empc.cli import main
    from empc.scenario import run_scenario

    cfg_path = tmp_path / "di.toml"
    cfg_path.write_text(DI + SCENARIOS)
    assert main(["simulate", str(cfg_path), "--scenario", "list"]) == 0
    assert "hold" in capsys.readouterr().out
    js = tmp_path / "hold.json"
    assert main(["simulate", str(cfg_path), "--scenario", "hold", "--json", str(js)]) == 0
    doc = json.loads(js.read_text())
    assert doc["controller"] == "c" and doc["seed"] == 0 and doc["duration_s"] == 8.0
    m = doc["metrics"]
    assert set(m) == {"tracking_rmse", "max_constraint_violation", "settling_time_s", "control_effort",
                      "infeasible_fraction", "clamped_fraction"}
    assert m["max_constraint_violation"] == 0.0 and m["infeasible_fraction"] == 0.0
    # from rest to r = 2 with |u| ≤ 1: at least the bang-bang time 2·sqrt(2/1) ≈ 2.83 s
    assert 2.8 < m["settling_time_s"]["p@0s"] < 8.0
    assert doc["reachable_set"]["run"]["outside_fraction"] == 0.0

    # the same through the API, the reference-step scenario (Python law, full state)
    cfg = parse_config(DI + SCENARIOS)
    res = build(cfg)
    run = run_scenario(cfg, res, cfg.scenarios[1])
    assert run.controller == "python" and "references built in" in run.controller_reason
    tr, m = run.trajectory, run.metrics
    n_s = round(cfg.Ts / cfg.h)
    t = tr.t_samples
    p = tr.state("p")[::n_s][:t.size]
    r = np.where(t < 8.0, 2.0, np.where(t < 12.0, -1.0, np.clip(-1.0 + (t - 12.0) / 2.0, -1.0, 0.0)))
    assert m["tracking_rmse"]["p"] == pytest.approx(np.sqrt(np.mean((p - r) ** 2)), rel=1e-12)
    u = run.log["u"][:, 0]
    assert m["control_effort"] == pytest.approx(cfg.Ts * np.sum(u ** 2), rel=1e-12)
    # the applied input is the law's plus the disturbance from 14 s
    np.testing.assert_allclose(tr.u_samples[:, 0] - u, np.where(t >= 14.0, 0.05, 0.0), atol=1e-15)
    for at, start, target in ((0.0, 6.0, 2.0), (8.0, 2.0, -1.0)):
        sel = (t >= at) & (t < at + 8.0 if at == 0.0 else t < 12.0)
        out = np.flatnonzero(np.abs(p[sel] - target) > 0.02 * abs(target - start))
        if out.size and out[-1] == sel.sum() - 1:  # still outside the band when the window ends
            assert m["settling_time_s"][f"p@{at:g}s"] is None
        else:
            expected = t[sel][out[-1] + 1] - at if out.size else 0.0
            assert m["settling_time_s"][f"p@{at:g}s"] == pytest.approx(expected, abs=1e-9)
    assert m["settling_time_s"]["p@0s"] is not None
    # x0 = 6 lies outside the box p ∈ [-5, 5]: the reachable-set check reports it
    rs = run.reachable["run"]
    assert rs["states"]["p"]["max_excess"] == pytest.approx(1.0, abs=1e-12)
    assert 0 < rs["outside_fraction"] < 0.2 and m["clamped_fraction"] == pytest.approx(rs["outside_fraction"])


def test_simulate_without_scenarios_runs_the_default(tmp_path):
    import json

    from empc.cli import main

    cfg_path = tmp_path / "fo.toml"
    cfg_path.write_text(FIRST_ORDER)
    js = tmp_path / "out.json"
    assert main(["simulate", str(cfg_path), "--json", str(js)]) == 0
    doc = json.loads(js.read_text())
    assert doc["scenario"] == "default" and doc["controller"] == "c"
    assert doc["duration_s"] == pytest.approx(200 * 0.1)
    # from x = 0 to r = 2 (with the drift): tracked, and settled well within the run
    assert doc["metrics"]["settling_time_s"]["x@0s"] < 5.0
    assert doc["metrics"]["tracking_rmse"]["x"] > 0.05


#: A genuinely hybrid plant: free motion, then (guard p > 1) a loaded mode with more damping
#: and an affine load; one controller phase per mode, switched on the same guard.
TWO_MODE = '''name = "two"
[plant]
model = "linear"
states = ["p", "v"]
inputs = ["u"]
outputs = ["y"]
[plant.modes.free]
A = [[0, 1], [0, -1]]
B = [[0], [1]]
C = [[1, 0]]
[plant.modes.loaded]
A = [[0, 1], [0, -3]]
B = [[0], [1]]
C = [[1, 0]]
c = [0, -0.5]
[[plant.transitions]]
from = "free"
to = "loaded"
guard = "p > 1"
event = "contact"
[sampling]
Ts = 0.1
internal_step = 0.01
[sensor]
outputs = ["y"]
noise_std = { y = 0.001 }
range = { y = [-10, 10] }
[controller]
initial_phase = "far"
[controller.phases.far]
model = "free"
references = { r = 2.0 }
observer = { Qw = [1e-4, 1e-4], x_range = [10, 10] }
[controller.phases.far.mpc]
Hp = 8
inputs = [{ name = "u", lower = -2, upper = 2, R = 0.1, prev = [-2, 2, 2] }]
tracks = [{ signal = "p", weight = 1.0, reference = "r" }]
references = { r = [-3, 3, 3] }
box = { p = [-5, 5, 5], v = [-4, 4, 4] }
terminal = "dare"
[controller.phases.near]
model = "loaded"
references = { r = 2.0 }
observer = { Qw = [1e-4, 1e-4], x_range = [10, 10] }
[controller.phases.near.mpc]
Hp = 8
inputs = [{ name = "u", lower = -2, upper = 2, R = 0.1, prev = [-2, 2, 2] }]
tracks = [{ signal = "p", weight = 1.0, reference = "r" }]
bounds = [{ signal = "v", upper = 1.5 }]
references = { r = [-3, 3, 3] }
box = { p = [-5, 5, 5], v = [-4, 4, 4] }
terminal = "dare"
[[controller.switches]]
name = "contact"
from = "far"
to = "near"
guard = "p > 1"

[[scenarios]]
name = "contact"
duration = 10.0
noise_std = { y = 0.0 }
'''


def test_a_two_mode_plant_switches_phase_and_settles_in_the_affine_mode(tmp_path):
    from empc.scenario import run_scenario

    cfg = parse_config(TWO_MODE)
    res = build(cfg, tmp_path / "gen")
    run = run_scenario(cfg, res, cfg.scenarios[0], workdir=tmp_path / "cffi")
    assert run.controller == "c"
    tr, log = run.trajectory, run.log
    (t_contact,) = tr.events["contact"]
    k = int(np.argmax(log["phase"] == 1))
    # the supervisor switches on its estimate at the first sample after the plant's guard
    assert 0 < k and t_contact <= k * cfg.Ts < t_contact + 2 * cfg.Ts and np.all(log["phase"][k:] == 1)
    # settled at r = 2 in the loaded mode (drift c: u_s = 0.5); the float32 C's offset is
    # bounded as in the single-phase test (~1e-4 here), 1e-3 leaves room for the observer's
    # fixed-point estimate
    assert tr.state("p")[-1] == pytest.approx(2.0, abs=1e-3)
    assert run.log["u"][-1, 0] == pytest.approx(0.5, abs=1e-2)
    m = run.metrics
    assert m["max_constraint_violation"] <= 1e-6 and m["infeasible_fraction"] == 0.0
    assert m["settling_time_s"]["p@0s"] is not None and m["settling_time_s"]["p@0s"] < 8.0
    assert run.reachable["near"]["samples"] + run.reachable["far"]["samples"] == log["phase"].size
