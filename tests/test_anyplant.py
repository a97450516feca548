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
