"""`empc build` on the shipped nutrunner config: explicit laws per phase checked three ways,
the generated folder reproduced byte for byte, the compiled controller in closed loop."""

import json
from pathlib import Path

import numpy as np
import pytest

from empc.build import BuildError, build
from empc.cli import main
from empc.codegen.law import law_cdef
from empc.config import load_config, parse_config
from empc.models.nutrunner.metrics import nutrunner_metrics
from empc.models import nutrunner as nr
from empc.runtime import STATUS_CLAMPED, STATUS_FALLBACK, TYPES_CDEF
from empc.toolchain import load_cffi
from empc.mpc import solve_condensed, solve_direct
from empc.sim import simulate

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    cfg = load_config()
    out = tmp_path_factory.mktemp("build") / "nutrunner"
    return cfg, build(cfg, out)


def _compile_laws(cfg, res, tmp, fmt="f32", fixed=None):
    """The generated law functions of every phase, compiled from the build folder."""
    decl = []
    for k, (d, t) in enumerate(zip(res.designs, res.trees)):
        text = law_cdef(t, f"{cfg.name}_{d.spec.name}", formats=(fmt,),
                        fixed=None if fixed is None else fixed[k])
        decl.extend(l for l in text.splitlines() if l.startswith("empc_status_t"))
    incl = "".join(f'#include "{cfg.name}_{d.spec.name}_law.h"\n' for d in res.designs)
    m = load_cffi(TYPES_CDEF + "\n".join(decl), incl, sorted(res.out_dir.glob("*.c")), [res.out_dir],
                  tmp, prefix="_empc_test_laws", strict=False)
    return m.ffi, m.lib


@pytest.fixture(scope="module")
def c_laws(built, tmp_path_factory):
    cfg, res = built
    return _compile_laws(cfg, res, tmp_path_factory.mktemp("cffi"))


class _CvxQP:
    """The condensed QP of a phase in cvxpy (parameters q = f + Fθ, rhs = b + Bθ), solved
    with Clarabel: compiled once, re-solved per θ."""

    def __init__(self, cmpc):
        import cvxpy as cp
        q = cmpc.mpqp
        self.cmpc, self.z = cmpc, cp.Variable(q.n)
        self.q, self.rhs = cp.Parameter(q.n), cp.Parameter(q.m)
        L = np.linalg.cholesky(q.H)
        self.prob = cp.Problem(cp.Minimize(0.5 * cp.sum_squares(L.T @ self.z) + self.q @ self.z),
                               [q.A @ self.z <= self.rhs])

    def first_move(self, theta):
        import cvxpy as cp
        q, th = self.cmpc.mpqp, self.cmpc.scale_theta(theta)
        self.q.value, self.rhs.value = q.f + q.F @ th, q.b + q.B @ th
        self.prob.solve(solver=cp.CLARABEL, tol_gap_abs=1e-10, tol_gap_rel=1e-10, tol_feas=1e-10)
        return self.cmpc.first_move(theta, self.z.value)


def _c_eval(ffi, lib, fname, Theta, nu, with_law=False):
    """The compiled law at each row: ``(U, status)`` (and the law index with ``with_law``)."""
    fn = getattr(lib, fname)
    with np.errstate(over="ignore", invalid="ignore"):
        X = np.ascontiguousarray(Theta, dtype=np.float32)
    U = np.zeros((X.shape[0], nu), dtype=np.float32)
    st = np.zeros(X.shape[0], dtype=np.int64)
    law = np.zeros(X.shape[0], dtype=np.int64)
    xb, ub = ffi.cast("float32_t *", ffi.from_buffer(X)), ffi.cast("float32_t *", ffi.from_buffer(U))
    li = ffi.new("uint16_t *")
    p = X.shape[1]
    for n in range(X.shape[0]):
        st[n] = fn(xb + n * p, ub + n * nu, li)
        law[n] = li[0]
    if with_law:
        return U, st, law
    return U.astype(float), st


def _samples(d, rng, n):
    """n points in the box where the QP is feasible, plus points on region boundaries."""
    lo, hi = d.cmpc.theta_min_phys, d.cmpc.theta_max_phys
    pts = []
    while len(pts) < n:
        th = lo + (hi - lo) * rng.random((4 * n, lo.size))
        z = d.solution.evaluate_batch(d.cmpc.scale_theta(th))
        pts.extend(th[~np.isnan(z).any(axis=1)])
    inside = np.array(pts[:n])
    # boundaries: bisect between consecutive feasible points that lie in different regions
    scaled = d.cmpc.scale_theta(inside)
    bnd = []
    for a, b in zip(scaled[:-1:2], scaled[1::2]):
        ia, ib = d.solution.locate(a), d.solution.locate(b)
        if ia == ib or ia < 0 or ib < 0:
            continue
        for _ in range(50):
            mid = 0.5 * (a + b)
            im = d.solution.locate(mid)
            if im < 0:
                break
            a, b = (mid, b) if im == ia else (a, mid)
        if d.solution.locate(a) >= 0:
            bnd.append(a * d.cmpc.theta_scale)
        if len(bnd) >= 500:
            break
    return inside, np.array(bnd)


@pytest.mark.slow
@pytest.mark.parametrize("phase", ["rundown", "tightening", "shutoff", "release"])
def test_three_way_per_phase(built, c_laws, phase):
    from empc.canonical import law_rounding_bound
    cfg, res = built
    k = [d.spec.name for d in res.designs].index(phase)
    d, tree = res.designs[k], res.trees[k]
    ffi, lib = c_laws
    rng = np.random.default_rng(7)
    inside, boundary = _samples(d, rng, 10_000)
    assert boundary.shape[0] >= (0 if tree.stats.n_laws == 1 else 100)
    u_lo = np.array([i.lower for i in d.spec.mpc.inputs])
    u_hi = np.array([i.upper for i in d.spec.mpc.inputs])
    scale = max(abs(u_lo).max(), abs(u_hi).max())
    for name, pts in (("inside", inside), ("boundary", boundary)):
        if not len(pts):
            continue
        # 1. the MPC solved online (DAQP on the condensed QP) at every point
        u_qp = np.array([np.clip(d.cmpc.first_move(t, solve_condensed(d.cmpc, t)[0]), u_lo, u_hi) for t in pts])
        # 2. the Python explicit law (tree walk + affine law + saturation)
        u_py, law, st_py = tree.evaluate_batch(pts)
        # 3. the compiled C law
        u_c, st_c = _c_eval(ffi, lib, f"{cfg.name}_{phase}_law_step_f32", pts, tree.n_u)
        # (plus what the canonical rounding of the tables may change: empc.canonical)
        assert np.abs(u_py - u_qp).max() <= 1e-6 * scale + law_rounding_bound(
            tree.K, tree.k, tree.law_center, tree.theta_min, tree.theta_max), name
        u32, _, st32 = tree.evaluate_batch_f32(pts)
        np.testing.assert_array_equal(u_c, u32, err_msg=name)  # bit for bit the float32 model
        np.testing.assert_array_equal(st_c, st32, err_msg=name)
        assert np.abs(u32 - u_qp).max() <= 1e-4 * scale, name  # float32 path against the MPC
        assert not (st_c & STATUS_FALLBACK).any(), f"{name}: C fell back at a feasible point"
    # the same QP in cvxpy + Clarabel (an independent interior-point solver) on 1000 points
    cvx = _CvxQP(d.cmpc)
    u_cvx = np.array([np.clip(cvx.first_move(t), u_lo, u_hi) for t in inside[:1000]])
    u_py, _, _ = tree.evaluate_batch(inside[:1000])
    # (Clarabel is an interior-point method: on the Tightening QP, cond(H) ≈ 1e5, it stops
    # within a few mA of the vertex solution; a wrong region or law would be off by amperes.)
    assert np.abs(u_cvx - u_py).max() <= 5e-5 * scale
    # the direct MPC (states as variables, cvxpy + Clarabel) agrees with the condensed QP
    for t in inside[:8]:
        u_seq, _ = solve_direct(d.spec.mpc, d.model, t, cfg.plant.output_names)
        z, _ = solve_condensed(d.cmpc, t)
        assert abs(u_seq[0, 0] - d.cmpc.first_move(t, z)[0]) <= 1e-5 * scale
    # outside the box: clamped first, then the law (C and Python agree, status says clamped)
    lo, hi = d.cmpc.theta_min_phys, d.cmpc.theta_max_phys
    out = lo - 0.5 * (hi - lo) + 2.0 * (hi - lo) * rng.random((2000, lo.size))
    u_py, _, st_py = tree.evaluate_batch(out)
    u_c, st_c = _c_eval(ffi, lib, f"{cfg.name}_{phase}_law_step_f32", out, tree.n_u)
    u32, _, st32 = tree.evaluate_batch_f32(out)
    np.testing.assert_array_equal(u_c, u32)
    np.testing.assert_array_equal(st_c, st32)
    assert (st_c & (1 << 5)).mean() > 0.9 and np.all(u_c >= u_lo - 1e-6) and np.all(u_c <= u_hi + 1e-6)
    # NaN parameters give the safe output and a flag (per channel: test_three_way_on_every_region)
    nan = np.full((1, lo.size), np.nan)
    u_c, st_c = _c_eval(ffi, lib, f"{cfg.name}_{phase}_law_step_f32", nan, tree.n_u)
    np.testing.assert_array_equal(u_c[0], np.asarray(tree.u_safe, np.float32))
    assert st_c[0] & (1 << 1)


def _region_points(tree, inset=1e-5):
    """Every region of the tree's partition (within the box): its Chebyshev centre, and per
    facet (box faces included) a point ``inset`` (normalised units) inside the region from the facet's own
    Chebyshev centre. Returns ``(centres, region index per centre, near-facet points, the
    centres' radii)``."""
    from empc.explicit.geometry import box_map, to_t
    from empc.mpqp.lp import chebyshev
    pwa = tree.pwa
    c, s = box_map(pwa.theta_min, pwa.theta_max)
    centres, which, near, radius = [], [], [], []
    for i, (Ei, ei) in enumerate(zip(pwa.E, pwa.e)):
        Et, et = to_t(Ei, ei, c, s)
        # the region inside the box |t| <= 1 (a region's rows leave the box faces out)
        I = np.eye(pwa.p)
        Et, et = np.vstack([Et, I, -I]), np.concatenate([et, np.ones(2 * pwa.p)])
        ctr, r = chebyshev(np.ascontiguousarray(Et), np.ascontiguousarray(et), rmax=2.0)
        assert ctr is not None and r > 0, f"region {i} has no interior"
        centres.append(c + s * ctr)
        which.append(i)
        radius.append(r)
        for j in range(Et.shape[0]):
            a = Et[j]
            if np.linalg.norm(a) == 0:
                continue
            keep = np.arange(Et.shape[0]) != j
            fc, fr = chebyshev(np.ascontiguousarray(Et[keep]), np.ascontiguousarray(et[keep]),
                               eq_row=a, eq_rhs=float(et[j]), rmax=2.0)
            if fc is None or not fr > 2 * inset:
                continue  # a facet piece thinner than the inset
            pt = fc - inset * a
            if np.all(Et @ pt <= et):
                near.append(c + s * pt)
    return np.array(centres), np.array(which), np.array(near).reshape(-1, pwa.p), np.array(radius)


@pytest.mark.parametrize("phase", ["rundown", "tightening", "shutoff", "release"])
def test_three_way_on_every_region(built, c_laws, phase):
    """Every region of the phase: at its Chebyshev centre and near each of its facets, the MPC
    solved online, the Python explicit law and the compiled C agree — the C bit for bit with
    the float32 model of the law (tables, tree walk, one rounding per operation); a NaN or
    ±Inf in any single channel gives the safe output and the flag."""
    from empc.canonical import law_rounding_bound
    from empc.explicit.tree import STATUS_FALLBACK, STATUS_MEAS_NAN
    cfg, res = built
    k = [d.spec.name for d in res.designs].index(phase)
    d, tree = res.designs[k], res.trees[k]
    ffi, lib = c_laws
    fname = f"{cfg.name}_{phase}_law_step_f32"
    centres, which, near, radius = _region_points(tree)
    assert len(which) == tree.stats.n_regions == len(tree.pwa.E)  # every region, once
    assert near.shape[0] >= (0 if tree.stats.n_regions == 1 else 2 * tree.stats.n_regions)
    u_lo = np.array([i.lower for i in d.spec.mpc.inputs])
    u_hi = np.array([i.upper for i in d.spec.mpc.inputs])
    scale = max(abs(u_lo).max(), abs(u_hi).max())
    # the tree walk finds each region's own law at its centre
    np.testing.assert_array_equal(tree.walk(centres), tree.pwa.region_law[which])
    tol = 1e-6 * scale + law_rounding_bound(tree.K, tree.k, tree.law_center, tree.theta_min, tree.theta_max)
    for name, pts in (("centres", centres), ("near facets", near)):
        if not len(pts):
            continue
        # 1. the MPC solved online (DAQP on the condensed QP), saturated like the law
        u_qp = np.array([np.clip(d.cmpc.first_move(t, solve_condensed(d.cmpc, t)[0]), u_lo, u_hi) for t in pts])
        # 2. the Python explicit law (float64) and its float32 model
        u_py, _, st_py = tree.evaluate_batch(pts)
        u32, law32, st32 = tree.evaluate_batch_f32(pts)
        # 3. the compiled C law
        u_c, st_c, law_c = _c_eval(ffi, lib, fname, pts, tree.n_u, with_law=True)
        assert np.abs(u_py - u_qp).max() <= tol, name
        assert np.all(st_py == 0) and np.all(st_c == 0), f"{name}: a flag at a feasible point"
        np.testing.assert_array_equal(u_c, u32, err_msg=name)      # bit for bit
        np.testing.assert_array_equal(law_c, law32, err_msg=name)
        np.testing.assert_array_equal(st_c, st32, err_msg=name)
        # float32 against float64 evaluation of the law float32 chose: K (θ - c) + (K c + k)
        # with θ, the tables and each product and sum rounded to float32 (p + 4 roundings of
        # at most 2^-24 of the terms' magnitudes); saturation only shrinks the difference
        Kl, cl = tree.K[law32], tree.law_center[law32]
        kc = np.einsum("nij,nj->ni", Kl, cl) + tree.k[law32]
        u64 = np.clip(np.einsum("nij,nj->ni", Kl, pts - cl) + kc, u_lo, u_hi)
        mag = np.einsum("nij,nj->ni", np.abs(Kl), np.abs(pts) + np.abs(pts - cl)) + np.abs(kc)
        assert np.all(np.abs(u32 - u64) <= (tree.p + 4) * 2.0 ** -24 * mag), name
        # float32 walks to the float64 law: always at the centres of regions that are not
        # thin (radius > 1e-3 normalised), nearly always elsewhere (a float32 plane test
        # flips within its rounding of a hyperplane, where the laws agree by continuity)
        _, law64, _ = tree.evaluate_batch(pts)
        if name == "centres":
            np.testing.assert_array_equal(law32[radius > 1e-3], law64[radius > 1e-3])
        assert np.mean(law32 == law64) >= 0.99, name
        # the whole float32 path against the MPC: within 1e-4 of the output range
        assert np.abs(u32 - u_qp).max() <= 1e-4 * scale, name
    # a non-finite reading in any one channel: the safe output, exactly, and the flag
    safe = np.asarray(tree.u_safe, np.float32)
    for j in range(tree.p):
        for bad in (np.nan, np.inf, -np.inf):
            th = centres[:1].copy()
            th[0, j] = bad
            u_c, st_c, law_c = _c_eval(ffi, lib, fname, th, tree.n_u, with_law=True)
            u32, _, st32 = tree.evaluate_batch_f32(th)
            np.testing.assert_array_equal(u_c[0], safe, err_msg=f"channel {j} = {bad}")
            np.testing.assert_array_equal(u32[0], safe)
            assert st_c[0] & STATUS_MEAS_NAN and st_c[0] & STATUS_FALLBACK, (j, bad, st_c[0])
            assert st_c[0] == st32[0]


def _committed_generated():
    """``{file name: text}`` of generated/nutrunner as committed (``git HEAD``), not as the
    working tree holds it: the README runs `empc build` first, which rewrites the folder."""
    import subprocess
    git = ["git", "-C", str(ROOT)]
    try:
        names = subprocess.run(git + ["ls-tree", "--name-only", "HEAD", "generated/nutrunner/"],
                               capture_output=True, text=True, check=True).stdout.split()
    except (OSError, subprocess.CalledProcessError) as exc:
        pytest.skip(f"not a git checkout, the committed generated/nutrunner cannot be read: {exc}")
    out = {}
    for path in names:
        out[Path(path).name] = subprocess.run(git + ["show", f"HEAD:{path}"], capture_output=True,
                                              check=True).stdout.decode("utf-8")
    return out


def test_generated_folder_is_reproduced_byte_for_byte(built):
    """A fresh build equals the committed folder on any BLAS kernel and thread count (.ci/run
    runs this under two OPENBLAS_CORETYPE values; empc.canonical makes the tables canonical)."""
    _, res = built
    committed = _committed_generated()
    assert committed, "generated/nutrunner is not committed"
    assert sorted(committed) == sorted(res.files)
    for name, text in res.files.items():
        assert committed[name] == text, f"generated/nutrunner/{name} (committed) differs from a rebuild"
    # and what the build wrote is what it returned
    for name, text in res.files.items():
        assert (res.out_dir / name).read_text(encoding="utf-8") == text


def test_build_description(built):
    cfg, res = built
    doc = json.loads((res.out_dir / "build.json").read_text())
    ph = {p["name"]: p for p in doc["phases"]}
    assert set(ph) == {"rundown", "tightening", "shutoff", "release"}
    t = ph["tightening"]
    assert t["mpqp_size"] == {"p": 9, "n": 3, "m": 29}
    assert t["regions"] == len(res.designs[1].solution.regions) and 50 < t["regions"] < 1000
    assert t["unique_laws"] <= t["regions"] and t["tree_depth"] >= 1
    assert doc["table_bytes_total"] <= 256 * 1024 and doc["delay_samples"] == 4


def test_build_json_is_the_serialised_controller_description(built):
    """Design hands rendering one frozen description; build.json is its serialisation."""
    import dataclasses

    from empc.codegen.controller import render_description
    from empc.observer import quantise_design
    cfg, res = built
    d = res.controller
    doc = json.loads((res.out_dir / "build.json").read_text())
    assert json.loads(json.dumps(d.to_json(set(res.files) - {"build.json"}))) == doc
    assert [p.name for p in d.phases] == [p["name"] for p in doc["phases"]] and d.initial == 0
    assert d.table_bytes_total == doc["table_bytes_total"]
    assert dict(d.limits) == {"EMPC_CTL_MAX_X": 32, "EMPC_CTL_MAX_U": 4, "EMPC_CTL_MAX_THETA": 48,
                              "EMPC_OBS_MAX_DELAY": 32}
    # the observer's quantised tables are made by design, not while rendering
    q = quantise_design(res.observer)
    assert [m.x_exp for m in d.observer_tables.modes] == [m.x_exp for m in q.modes]
    assert d.observer_tables.y_exp == q.y_exp
    with pytest.raises(dataclasses.FrozenInstanceError):
        d.Ts = 1.0
    # rendering only formats it: the same description gives the same files
    files = render_description(d)
    assert all(files[k] == res.files[k] for k in files)


def test_compiled_controller_closes_the_loop(built, tmp_path):
    """Observer + supervisor + four explicit laws, compiled, against the hybrid plant with the
    1 ms delay and sensor noise (slack operator stiffening at t_snug + 120 ms)."""
    cfg, res = built
    from empc.models.nutrunner.campaign import compile_controller
    ctl = compile_controller(cfg, res, tmp_path)
    finals = []
    for seed in range(3):
        tr = simulate(nr.build_plant(cfg.params, "slack_then_stiff"), ctl, 0.35, cfg.Ts, cfg.sensor, h=cfg.h, seed=seed)
        m = nutrunner_metrics(tr, cfg.params)
        finals.append(m["final_torque_Nm"])
        ph = tr.info["phase"].astype(int)
        t_switch = [tr.t_samples[int(np.argmax(ph >= k))] for k in (1, 2, 3)]
        assert t_switch[0] - m["snug_s"] < 1.5e-3      # the estimate sees snug within a sample or two
        assert abs(t_switch[1] - m["joint_stop_s"]) < 1e-3  # the stop is detected, braking not cut short
        assert (ph[1:] >= ph[:-1]).all() and ph[-1] == 3  # rundown → tightening → shutoff → release
        rpm = tr.state("omega")[int(np.searchsorted(tr.t, 0.06))] / cfg.params.v.N * 60 / (2 * np.pi)
        assert rpm == pytest.approx(1000.0, abs=15.0)  # full speed in rundown
        assert m["joint_stop_s"] < 0.085 and m["peak_abs_psi_rad"] < 0.06
        assert m["min_torque_Nm"] > m["loosening_bound_Nm"] + 1.0 and not m["loosened"]
        assert m["tto_s"] < 0.32 and m["operator_energy_J"] < 0.5
        st = tr.info["status"].astype(int)
        assert not (st & (STATUS_CLAMPED | STATUS_FALLBACK)).any()  # never clamped, never a fallback
    assert np.mean(finals) == pytest.approx(50.0, abs=0.1) and np.std(finals) < 0.05


def test_a_corrupted_observer_state_gives_the_safe_output_not_the_law(built, tmp_path):
    """BAD_ARG from the observer (a corrupted header) must not leave the law running on the
    frozen estimate (issue 20: 80 A for good): every such call gives u_safe and BAD_ARG, and
    re-initialising recovers."""
    from empc.sim import Sample
    from empc.models.nutrunner.campaign import compile_controller
    from empc.runtime import STATUS_BAD_ARG
    cfg, res = built
    ctl = compile_controller(cfg, res, tmp_path)
    u_safe = np.asarray(res.trees[int(ctl._state.ctl.phase)].u_safe, float)  # the initial phase's
    # drive it into tightening-like readings so that the law's output is far from u_safe
    y = np.array([40.0, 50.0, 0.0, 0.0, 0.0])
    for _ in range(5):
        u_ok = ctl.step(Sample(0, 0.0, y, np.zeros(0), "", {}))
    assert not ctl.status & STATUS_BAD_ARG
    ctl._state.obs.hdr.mode = 200   # corrupted: no such observer mode
    for _ in range(3):
        u = ctl.step(Sample(0, 0.0, y, np.zeros(0), "", {}))
        assert ctl.status & STATUS_BAD_ARG
        np.testing.assert_array_equal(u, u_safe)
    assert not np.array_equal(u_ok, u_safe)  # the law would have given something else
    ctl.reset()
    ctl.step(Sample(0, 0.0, y, np.zeros(0), "", {}))
    assert not ctl.status & STATUS_BAD_ARG


def test_failed_build_leaves_nothing(tmp_path, capsys):
    text = (ROOT / "examples" / "nutrunner.toml").read_text().replace("max_regions = 20000", "max_regions = 20")
    cfg_path = tmp_path / "small.toml"
    cfg_path.write_text(text)
    out = tmp_path / "out"
    assert main(["build", str(cfg_path), "-o", str(out)]) == 1
    err = capsys.readouterr().err
    assert "controller.max_regions = 20" in err and "nothing written" in err
    assert not out.exists() and sorted(p.name for p in tmp_path.iterdir()) == ["small.toml"]
    with pytest.raises(BuildError, match="controller.max_regions = 20"):
        build(parse_config(text), None)


@pytest.mark.slow
def test_q31_law_tables_option(built, tmp_path):
    """law_format = "q31": Q31 tables with a stated bound; the compiled controller behaves like
    the float32 one in closed loop."""
    cfg, res = built
    text = (ROOT / "examples" / "nutrunner.toml").read_text().replace(
        "max_regions = 20000", 'law_format = "q31"\nmax_regions = 20000', 1)
    cfg_q = parse_config(text)
    res_q = build(cfg_q, tmp_path / "q31")
    desc = json.loads((tmp_path / "q31" / "build.json").read_text())
    for ph in desc["phases"]:
        assert ph["law_format"] == "q31" and 0 < ph["q31_error_bound"][0] < 0.01  # A, of ±80 A
    src = (tmp_path / "q31" / "nutrunner.c").read_text()
    assert "nutrunner_tightening_law_step_q31" in src and "_law_step_f32" not in src
    # the Q31 C laws against the float64 Python laws, within the stated bound, on 1e4 points
    ffi, lib = _compile_laws(cfg_q, res_q, tmp_path / "cffi_q31", "q31", res_q.fixed)
    rng = np.random.default_rng(3)
    for k, (d, t, fx) in enumerate(zip(res_q.designs, res_q.trees, res_q.fixed)):
        lo, hi = d.cmpc.theta_min_phys, d.cmpc.theta_max_phys
        th = lo + (hi - lo) * rng.random((10_000, lo.size))
        th = th[t.feasible(th)]
        X = np.ascontiguousarray(fx.quantise_theta(th), dtype=np.int32)
        U = np.zeros((X.shape[0], t.n_u), dtype=np.int32)
        fn = getattr(lib, f"{cfg_q.name}_{d.spec.name}_law_step_q31")
        xb, ub = ffi.cast("q31_t *", ffi.from_buffer(X)), ffi.cast("q31_t *", ffi.from_buffer(U))
        li = ffi.new("uint16_t *")
        for n in range(X.shape[0]):
            fn(xb + n * lo.size, ub + n * t.n_u, li)
        u_q = fx.u_of(U)
        u_py, _, _ = t.evaluate_batch(th)
        assert np.abs(u_q - u_py).max() <= fx.bound.max() * (1 + 1e-9), d.spec.name
    from empc.build import q31_float_bound
    from empc.models.nutrunner.campaign import compile_controller, run_mpc
    c_q = compile_controller(cfg_q, res_q, tmp_path)
    c_f = compile_controller(cfg, res, tmp_path)
    # the float adapter the controller calls (float32 θ → Q31 → law → float32 u), at every
    # region's centre and near its facets and at random points: bit for bit the Q31 model
    # with the adapter's roundings, and within build.json's bound (which includes them)
    nu = len(cfg_q.plant.input_names)
    exceeded = []
    for k, (d, t, fx) in enumerate(zip(res_q.designs, res_q.trees, res_q.fixed)):
        bound = np.array(desc["phases"][k]["q31_error_bound"])
        np.testing.assert_array_equal(bound, q31_float_bound(fx))
        assert np.all(bound > fx.bound) and np.all(bound >= 2.0 ** (fx.u_exp - 25.0))
        centres, _, near, _ = _region_points(t)
        lo, hi = d.cmpc.theta_min_phys, d.cmpc.theta_max_phys
        th = lo + (hi - lo) * rng.random((2000, lo.size))
        th = np.vstack([centres, near, th[t.feasible(th)]]).astype(np.float32)
        U = np.zeros((th.shape[0], nu), np.float32)
        tb, ub = c_q.ffi.cast("float32_t *", c_q.ffi.from_buffer(th)), c_q.ffi.cast("float32_t *", c_q.ffi.from_buffer(U))
        li = c_q.ffi.new("uint16_t *")
        for n in range(th.shape[0]):
            getattr(c_q.lib, f"{cfg_q.name}_phase_law")(k, tb + n * lo.size, ub + n * nu, li)
        Uq, _, _ = fx.evaluate_batch(fx.quantise_theta(th.astype(float)))
        expect = Uq.astype(np.float32) * np.float32(2.0) ** (fx.u_exp - 31).astype(np.float32)
        np.testing.assert_array_equal(U, expect, err_msg=d.spec.name)
        u_law, _, _ = t.evaluate_batch(th.astype(float))
        err = np.abs(U.astype(float) - u_law)
        assert np.all(err <= bound), (d.spec.name, err.max(), bound)
        exceeded.append(bool(err.max() > fx.bound.max()))
    # the adapter's roundings are really needed: the Q31 law's own bound is exceeded somewhere
    assert any(exceeded), exceeded
    for seed in (0, 1):
        _, mq = run_mpc(cfg_q, c_q, seed=seed, t_final=0.3)
        _, mf = run_mpc(cfg, c_f, seed=seed, t_final=0.3)
        assert mq["final_torque_Nm"] == pytest.approx(mf["final_torque_Nm"], abs=0.05)
        assert mq["joint_stop_s"] == pytest.approx(mf["joint_stop_s"], abs=1e-3)


def test_thesis_formulation_config_rebuilds_the_benchmark_mpqp():
    """examples/nutrunner_thesis.toml keeps the thesis's Tightening MPC as a comparison: its
    condensed mpQP is the shipped thesis-size benchmark (9 parameters, 11 variables, 150 rows)."""
    from empc.config_controller import phase_model
    from empc.discretise import discretise
    from empc.mpc import condense
    from empc.mpqp.problem import load_npz
    cfg = load_config(ROOT / "examples" / "nutrunner_thesis.toml")
    ph = cfg.controller.phase("tightening")
    A, B, C, D, names = phase_model(cfg.model, cfg.plant, cfg.params, ph.model, ph.operator, "t")
    cm = condense(ph.mpc, discretise(A, B, C, D, cfg.Ts, state_names=names), cfg.plant.output_names)
    ref = load_npz(ROOT / "empc" / "data" / "nutrunner_tightening_thesis_mpqp.npz")
    assert cm.sizes == (9, 11, 150)
    # to the forward error of the condensation, relative to each array's largest entry (see
    # tests/test_mpc_nutrunner.py::test_rebuilt_tightening_mpqp_equals_the_shipped_one), not
    # at the last bit of one BLAS kernel (an entry-wise rtol fails on near-zero entries)
    for f in ("H", "f", "F", "A", "b", "B", "theta_min", "theta_max"):
        r = getattr(ref, f)
        np.testing.assert_allclose(getattr(cm.mpqp, f), r, rtol=0, atol=1e-10 * max(np.abs(r).max(), 1e-300),
                                   err_msg=f)


@pytest.mark.slow
def test_soft_joint_config_closes_the_loop(tmp_path):
    """The thesis's soft joint (k_j = 11 Nm/rad) with its own controller, compiled C, delay and noise."""
    from empc.models.nutrunner.campaign import compile_controller, run_mpc
    cfg = load_config(ROOT / "examples" / "nutrunner_soft_joint.toml")
    res = build(cfg, tmp_path / "soft")
    c = compile_controller(cfg, res, tmp_path)
    tr, m = run_mpc(cfg, c, seed=0, t_final=0.45)
    assert m["final_torque_Nm"] == pytest.approx(50.0, abs=0.4)
    assert m["joint_stop_s"] < 0.13 and not m["loosened"]
    assert (tr.info["phase"].astype(int) == 3).any()  # released


def test_the_header_states_the_true_measurement_delay(built):
    """``<name>.h`` says how many samples the readings are delayed by: the observer's ``d``, the
    config's sensor delay over ``Ts`` and ``build.json``'s ``delay_samples`` (it once said 0 for
    a 1 ms delay: wired as the header said, the tool stopped at 46.8 Nm)."""
    import re

    cfg, res = built
    d = res.observer.d
    assert d == round(cfg.sensor.delay / cfg.Ts) == res.description["delay_samples"]
    assert d > 0  # the shipped config has a 1 ms delay at 4 kHz
    m = re.search(r"delayed by (\d+) samples", res.files[f"{cfg.name}.h"])
    assert m and int(m.group(1)) == d
