"""Generated C of the explicit law (empc.codegen.law + c_runtime/empc_law.c) through cffi.

Three-way oracle: the MPC solved online (cvxpy ``solve_direct`` and the condensed QP by
DAQP), the Python evaluation of the explicit law (tree + laws), and the compiled C. Every
build is a fresh, uniquely named cffi module in a fresh folder. A machine without a C compiler
fails these tests (the build raises CompilerNotFound), it never passes them.
"""

from __future__ import annotations

import re
import warnings

import numpy as np
import pytest

from empc.codegen.law import FORMATS, RUNTIME_FILES, build_c_law, law_cdef, render_law
from empc.codegen.render import RUNTIME_DIR
from empc.discretise import discretise
from empc.explicit import (NO_LAW, STATUS_CLAMPED, STATUS_FALLBACK, STATUS_MEAS_NAN, Budget,
                           BudgetExceededError, build_tree, simplify)
from empc.explicit.fixed import quantise_tree
from empc.explicit.sampling import facet_samples, region_samples
from empc.mpc import Bound, Input, Interval, MPCSpec, Track, condense, solve_condensed, solve_direct
from empc.mpqp import solve, verify
from empc.mpqp.problems import double_integrator
from empc.runtime import STATUS_BAD_ARG
from empc.toolchain import M4_FLAGS, STRICT_FLAGS, CompilerNotFound, find_arm_toolchain, find_compiler, load_cffi



def _solve(prob):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return solve(prob)


class Case:
    def __init__(self, sol, pwa, tree, fx, clib, cmpc=None, spec=None, model=None):
        self.sol, self.pwa, self.tree, self.fx, self.c = sol, pwa, tree, fx, clib
        self.cmpc, self.spec, self.model = cmpc, spec, model


def di_mpc():
    A = np.array([[0.0, 1.0], [0.0, 0.0]])
    B = np.array([[0.0], [1.0]])
    model = discretise(A, B, np.eye(2), np.zeros((2, 1)), 0.5, state_names=("p", "v"))
    spec = MPCSpec(Hp=5, inputs=(Input("u", -1.0, 1.0, R_delta=0.1, prev=Interval("u_prev", -1, 1)),),
                   state_box=(Interval("p", -5.0, 5.0, 5.0), Interval("v", -2.0, 2.0, 2.0)),
                   tracks=(Track("p", 1.0), Track("v", 0.1)), bounds=(Bound("v", -2.0, 2.0),))
    return spec, model


@pytest.fixture(scope="module")
def mpc(tmp_path_factory):
    spec, model = di_mpc()
    cm = condense(spec, model)
    sol = _solve(cm.mpqp)
    rep = verify(cm.mpqp, sol, n_samples=4000)
    assert rep.n_overlap_conflicts == 0 and rep.max_abs_error < 1e-8, rep  # precondition
    pwa = simplify(sol, cm)
    tree = build_tree(pwa)
    fx = quantise_tree(tree)
    clib = build_c_law(tree, tmp_path_factory.mktemp("law_mpc"), "dimpc", fixed=fx)
    return Case(sol, pwa, tree, fx, clib, cm, spec, model)


@pytest.fixture(scope="module")
def di5(tmp_path_factory):
    sol = _solve(double_integrator(5))
    pwa = simplify(sol, u_min=[-1.0], u_max=[1.0])
    tree = build_tree(pwa)
    fx = quantise_tree(tree)
    return Case(sol, pwa, tree, fx, build_c_law(tree, tmp_path_factory.mktemp("law_di5"), "di5", fixed=fx))


@pytest.fixture(scope="module")
def hp60(tmp_path_factory):
    """The nutrunner tightening MPC (Hp = 60, Hc = 2) in physical units through CondensedMPC."""
    from empc.models.nutrunner import OUTPUT_NAMES
    from empc.models.nutrunner.mpc import design_model, tightening_spec
    spec, model = tightening_spec(variant="hp60"), design_model()
    cm = condense(spec, model, OUTPUT_NAMES)
    sol = _solve(cm.mpqp)
    pwa = simplify(sol, cm)
    tree = build_tree(pwa)
    fx = quantise_tree(tree)
    clib = build_c_law(tree, tmp_path_factory.mktemp("law_hp60"), "nut", fixed=fx)
    case = Case(sol, pwa, tree, fx, clib, cm, spec, model)
    case.outputs = OUTPUT_NAMES
    return case


def _box_points(case, n, seed, spread=0.0):
    rng = np.random.default_rng(seed)
    lo, hi = case.tree.theta_min, case.tree.theta_max
    w = hi - lo
    return lo - spread * w + (1 + 2 * spread) * w * rng.random((n, case.tree.p))


def _canon_tol(tree):
    """The canonical rounding of the law tables (empc.canonical: every BLAS kernel writes the
    same bytes) moves the law by at most this bound; the QP is solved to ~1e-9 besides."""
    from empc.canonical import law_rounding_bound
    return law_rounding_bound(tree.K, tree.k, tree.law_center, tree.theta_min, tree.theta_max)


def _rel(a, b, scale):
    return float((np.abs(a - b) / np.maximum(np.abs(b), scale)).max())


# ---------------------------------------------------------------------------------------
# three-way


def test_three_way_inside_the_box(mpc):
    cm = mpc.cmpc
    Th = _box_points(mpc, 10_000, seed=0)
    U_py, law_py, st_py = mpc.tree.evaluate_batch(Th)
    # online: the condensed QP (DAQP) at every point
    U_qp = np.array([cm.first_move(th, solve_condensed(cm, th)[0]) for th in Th])
    assert np.abs(U_py - U_qp).max() < 1e-8 + _canon_tol(mpc.tree)
    # C float32 against the Python law: 1e-4 relative (scale: the output range)
    U_c, law_c, st_c = mpc.c.eval_f32(Th)
    assert _rel(U_c, U_py, 1.0) < 1e-4
    assert np.mean(law_c == law_py) > 0.999  # float32 may pick the neighbour within ~1e-7 of a facet
    np.testing.assert_array_equal(st_c, st_py)
    assert np.all(st_c == 0)
    # cvxpy on a subset (40 ms a solve)
    for th, u_py, u_c in zip(Th[:150], U_py[:150], U_c[:150]):
        u_cvx, _ = solve_direct(mpc.spec, mpc.model, th)
        assert abs(u_cvx[0, 0] - u_py[0]) < 1e-5  # Clarabel (interior point) accuracy
        assert abs(u_cvx[0, 0] - u_c[0]) < 1e-4


def test_three_way_on_region_boundaries(mpc):
    Th = facet_samples(mpc.pwa, 4, seed=1)
    assert Th.shape[0] >= 500
    cm = mpc.cmpc
    U_py, _, st_py = mpc.tree.evaluate_batch(Th)
    U_qp = np.array([cm.first_move(th, solve_condensed(cm, th)[0]) for th in Th])
    assert np.abs(U_py - U_qp).max() < 1e-8 + _canon_tol(mpc.tree)
    U_c, _, st_c = mpc.c.eval_f32(Th)
    assert _rel(U_c, U_py, 1.0) < 1e-4
    np.testing.assert_array_equal(st_c, st_py)
    for th, u_py in zip(Th[:60], U_py[:60]):
        u_cvx, _ = solve_direct(mpc.spec, mpc.model, th)
        assert abs(u_cvx[0, 0] - u_py[0]) < 1e-5  # Clarabel (interior point) accuracy


def test_three_way_outside_the_box_is_clamped(mpc):
    Th = _box_points(mpc, 10_000, seed=2, spread=0.5)
    out = np.any((Th < mpc.tree.theta_min) | (Th > mpc.tree.theta_max), axis=1)
    assert out.sum() > 5000
    Tc = np.clip(Th, mpc.tree.theta_min, mpc.tree.theta_max)
    U_py, _, st_py = mpc.tree.evaluate_batch(Th)
    U_c, _, st_c = mpc.c.eval_f32(Th)
    np.testing.assert_array_equal((st_c & STATUS_CLAMPED) > 0, out)
    np.testing.assert_array_equal(st_c, st_py)
    assert _rel(U_c, U_py, 1.0) < 1e-4
    cm = mpc.cmpc
    sel = np.flatnonzero(out)[:40]
    for i in sel:
        u_cvx, _ = solve_direct(mpc.spec, mpc.model, Tc[i])
        assert abs(u_cvx[0, 0] - U_c[i, 0]) < 1e-4
    U_qp = np.array([cm.first_move(th, solve_condensed(cm, th)[0]) for th in Tc[out]])
    assert np.abs(U_py[out] - U_qp).max() < 1e-8 + _canon_tol(mpc.tree)


def test_float32_c_is_bit_exact_with_the_python_float32_model(mpc, di5, hp60):
    for case in (mpc, di5, hp60):
        Th = np.vstack([region_samples(case.pwa, 10_000 // case.pwa.n_regions + 1, seed=7),
                        facet_samples(case.pwa, 2, seed=8),
                        _box_points(case, 3000, seed=9, spread=0.3)])
        Th[:4, 0] = [np.nan, np.inf, -np.inf, 1e39]  # 1e39 is +inf in float32
        assert Th.shape[0] >= 10_000
        U_c, law_c, st_c = case.c.eval_f32(Th)
        U_m, law_m, st_m = case.tree.evaluate_batch_f32(Th)
        np.testing.assert_array_equal(U_c, U_m)
        np.testing.assert_array_equal(law_c, law_m)
        np.testing.assert_array_equal(st_c, st_m)
        assert np.all(st_c[:4] == STATUS_FALLBACK | STATUS_MEAS_NAN)


@pytest.mark.parametrize("fmt", ["q31", "q15"])
def test_fixed_point_is_bit_exact_and_within_its_bound(mpc, di5, hp60, fmt):
    cases = ((mpc, 0.3), (di5, 0.3)) + (((hp60, 0.0),) if fmt == "q31" else ())
    for case, spread in cases:
        fx = case.c.fixed[fmt]
        assert fx.coef_bits == (31 if fmt == "q31" else 15)
        if case is hp60:
            Th = region_samples(case.pwa, 90, seed=3)
        else:
            Th = _box_points(case, 10_000, seed=3, spread=spread)
        X = fx.quantise_theta(Th)
        U_c, law_c, st_c = getattr(case.c, f"eval_{fmt}")(X)
        U_m, law_m, st_m = fx.evaluate_batch(X)
        np.testing.assert_array_equal(U_c, U_m)
        np.testing.assert_array_equal(law_c, law_m)
        np.testing.assert_array_equal(st_c, st_m)
        U_ex, _, st_ex = case.tree.evaluate_batch(fx.theta_of(X))
        err = np.abs(fx.u_of(U_c) - U_ex).max(axis=0)
        assert np.all(err <= fx.bound), (err, fx.bound)
        assert np.all(err > 0)  # a real quantisation error, not a copy of the float law
        # flags agree with the float law except where a tree test may flip
        assert np.mean(st_c == st_ex) > 0.99
    # the stated bounds (output units): Q31 far below the float32 resolution of |u| <= 1,
    # Q15 coefficients ~1e-3
    assert mpc.c.fixed["q31"].bound[0] < 1e-7 and mpc.c.fixed["q15"].bound[0] < 3e-3


def test_infeasible_parameters_are_flagged_in_c(di5):
    Th = _box_points(di5, 10_000, seed=4)
    feas = di5.sol.locate_batch(Th) >= 0
    assert 1000 < (~feas).sum() < 9000
    U_c, law_c, st_c = di5.c.eval_f32(Th)
    fb = (st_c & STATUS_FALLBACK) > 0
    # feasibility rows carry a 1e-6 tolerance: compare away from the boundary
    V = np.min(np.abs(Th @ di5.tree.feas[:, :-1].T - di5.tree.feas[:, -1]), axis=1)
    far = V > 1e-4
    np.testing.assert_array_equal(fb[far], ~feas[far])
    assert np.all(np.abs(U_c) <= 1.0)
    X = di5.fx.quantise_theta(Th)
    _, _, sq = di5.c.eval_q31(X)
    np.testing.assert_array_equal(((sq & STATUS_FALLBACK) > 0)[far], ~feas[far])


def test_three_way_nutrunner_on_the_regions(hp60):
    assert hp60.pwa.theta_names[-2:] == ("i_ref_prev", "r")
    np.testing.assert_array_equal(hp60.tree.u_max, [80.0])
    Th = region_samples(hp60.pwa, 90, seed=5)
    assert Th.shape[0] >= 10_000
    U_py, law_py, st_py = hp60.tree.evaluate_batch(Th)
    assert np.all(st_py == 0)
    cm = hp60.cmpc
    U_qp = np.array([cm.first_move(th, solve_condensed(cm, th)[0]) for th in Th])
    assert np.abs(U_py - U_qp).max() < 1e-6 * 80
    U_c, law_c, st_c = hp60.c.eval_f32(Th)
    assert _rel(U_c, U_py, 80.0) < 1e-4
    np.testing.assert_array_equal(st_c, st_py)
    for th, u_py in zip(Th[::4000], U_py[::4000]):  # 1.5 s a solve at Hp = 60
        u_cvx, _ = solve_direct(hp60.spec, hp60.model, th, hp60.outputs)
        assert abs(u_cvx[0, 0] - u_py[0]) < 1e-4 * 80


@pytest.mark.parametrize("bad", [[np.nan, 0.0, 0.0], [0.0, np.inf, 0.0], [0.0, 0.0, -np.inf]])
def test_non_finite_parameter_gives_the_safe_output(mpc, bad):
    U_c, law_c, st_c = mpc.c.eval_f32(np.array([bad]))
    assert st_c[0] == STATUS_FALLBACK | STATUS_MEAS_NAN
    assert law_c[0] == NO_LAW
    np.testing.assert_array_equal(U_c[0], mpc.tree.u_safe.astype(np.float32))
    U_py, law_py, st_py = mpc.tree.evaluate_batch(np.array([bad]))
    assert (law_py[0], st_py[0]) == (law_c[0], st_c[0])


# ---------------------------------------------------------------------------------------
# the generated folder


def test_rendering_is_deterministic_and_the_runtime_is_copied_verbatim(mpc):
    a = render_law(mpc.tree, "dimpc", formats=FORMATS, fixed=tuple(mpc.c.fixed.values()))
    b = render_law(mpc.tree, "dimpc", formats=FORMATS)  # quantised afresh
    assert a == b
    for n in RUNTIME_FILES:
        assert a[n] == (RUNTIME_DIR / n).read_text()
    on_disk = {p.name: p.read_text() for p in mpc.c.out_dir.iterdir()}
    assert on_disk == a
    h, c = a["dimpc_law.h"], a["dimpc_law.c"]
    assert "generated by empc" in h and "do not edit" in c
    assert h.count("#ifndef DIMPC_LAW_H") == 1 and "#endif" in h
    # tables are static const with fixed-width types and prefixed with the name
    decls = re.findall(r"^static const (\w+) (\w+)", c, flags=re.M)
    assert len(decls) > 10
    for ctype, sym in decls:
        assert sym.startswith("dimpc_law_"), sym
        assert ctype in ("float32_t", "q31_t", "q15_t", "q63_t", "uint16_t", "uint8_t",
                         "empc_law_f32_t", "empc_law_q31_t", "empc_law_q15_t")
    assert not re.search(r"^(?!static const)\w.*=\s*\{", c, flags=re.M)  # no non-const tables
    for forbidden in ("malloc", "printf", "stdio", "double"):
        assert forbidden not in c
    # another name changes only names, a different tree changes the banner hash
    other = render_law(mpc.tree, "ctl2", formats=FORMATS)
    assert other["ctl2_law.c"].replace("ctl2", "dimpc").replace("CTL2", "DIMPC").split("\n")[1:] \
        == c.split("\n")[1:]


def test_cdef_is_plain_and_matches_the_header(mpc):
    cd = law_cdef(mpc.tree, "dimpc", formats=FORMATS)
    assert "#include" not in cd and "#if" not in cd
    assert not re.search(r"#define \w+\(", cd)
    h = render_law(mpc.tree, "dimpc", formats=FORMATS)["dimpc_law.h"]
    for fmt in FORMATS:
        assert f"dimpc_law_step_{fmt}(" in cd
    for line in cd.splitlines():
        if line and not line.startswith("typedef"):
            assert line in h, line
    assert f"#define DIMPC_LAW_N_PARAM {mpc.tree.p}" in cd
    assert f"#define DIMPC_LAW_DEPTH {mpc.tree.stats.depth}" in cd


def test_generated_sources_compile_strictly(mpc):
    import subprocess

    cc = find_compiler()
    out = mpc.c.out_dir
    for opt in ("-O0", "-O2", "-Os"):
        for src in sorted(out.glob("*.c")):
            r = subprocess.run([cc, *STRICT_FLAGS, "-Wconversion", opt, "-I", str(out), "-c",
                                str(src), "-o", "/dev/null"], capture_output=True, text=True)
            assert r.returncode == 0, r.stderr


def test_byte_budget_and_bad_arguments(mpc, tmp_path):
    st = mpc.tree.stats
    with pytest.raises(BudgetExceededError, match=rf"max_bytes = {st.bytes_q31 - 1} .* {st.bytes_q31}"):
        render_law(mpc.tree, "x", formats=("q31",), fixed=mpc.fx, budget=Budget(max_bytes=st.bytes_q31 - 1))
    assert st.bytes_q15 < st.bytes_q31
    render_law(mpc.tree, "x", formats=("q15",), budget=Budget(max_bytes=st.bytes_q15))
    render_law(mpc.tree, "x", formats=("f32",), budget=Budget(max_bytes=st.bytes_f32))
    with pytest.raises(ValueError, match="name"):
        render_law(mpc.tree, "1bad-name")
    with pytest.raises(ValueError, match="formats"):
        render_law(mpc.tree, "x", formats=("f64",))
    with pytest.raises(ValueError, match="fixed"):
        render_law(mpc.tree, "x", formats=("q31",), fixed=quantise_tree(build_tree(mpc.pwa)))


def test_inconsistent_node_arrays_are_refused_by_the_generator(mpc):
    """The generated walk has no index tests, so the generator must refuse what it relies on."""
    import dataclasses
    t = mpc.tree
    inner = int(np.flatnonzero(t.node_jump > 0)[0])
    leaf = int(np.flatnonzero(t.node_jump == 0)[0])
    idx = t.node_index.copy()
    idx[inner] = t.stats.n_planes
    with pytest.raises(ValueError, match=rf"inner node {inner} \(hyperplane {t.stats.n_planes}"):
        render_law(dataclasses.replace(t, node_index=idx), "x")
    jump = t.node_jump.copy()
    jump[inner] = t.node_jump.size
    with pytest.raises(ValueError, match=rf"inner node {inner} .* n_nodes = {t.node_jump.size}"):
        render_law(dataclasses.replace(t, node_jump=jump), "x")
    idx = t.node_index.copy()
    idx[leaf] = t.stats.n_laws
    with pytest.raises(ValueError, match=rf"leaf node {leaf} has law {t.stats.n_laws}"):
        render_law(dataclasses.replace(t, node_index=idx), "x")


def test_each_build_is_a_fresh_module(mpc, tmp_path):
    a = build_c_law(mpc.tree, tmp_path, "dimpc", formats=("f32",))
    b = build_c_law(mpc.tree, tmp_path, "dimpc", formats=("f32",))
    assert a.out_dir != b.out_dir and a.lib is not b.lib
    Th = _box_points(mpc, 50, seed=6)
    np.testing.assert_array_equal(a.eval_f32(Th)[0], b.eval_f32(Th)[0])


def test_missing_compiler_is_an_error_not_a_pass(mpc, tmp_path, monkeypatch):
    monkeypatch.setenv("PATH", str(tmp_path))
    monkeypatch.delenv("CC", raising=False)
    with pytest.raises(CompilerNotFound):
        build_c_law(mpc.tree, tmp_path, "nocc")


def test_generated_sources_cross_compile_for_cortex_m4f(mpc, tmp_path):
    import subprocess
    try:
        arm = find_arm_toolchain()
    except CompilerNotFound as exc:  # a test that needs a compiler fails without one
        pytest.fail(str(exc))
    out = mpc.c.out_dir
    for src in sorted(out.glob("*.c")):
        obj = tmp_path / (src.stem + ".o")
        r = subprocess.run([arm.gcc, *STRICT_FLAGS, "-Os", *M4_FLAGS, "-I", str(out), "-c", str(src), "-o", str(obj)],
                           capture_output=True, text=True)
        assert r.returncode == 0, r.stderr
        nm = subprocess.run([arm.nm, str(obj)],
                            capture_output=True, text=True)
        assert nm.returncode == 0, nm.stderr
        # no writable data (tables in flash), no heap, no stdio
        assert not re.search(r" [dDbB] ", nm.stdout), nm.stdout
        assert not re.search(r"\b(malloc|free|printf|puts)\b", nm.stdout)


_BROKEN_C = r"""
#include "empc_law.h"
static const float32_t lo[1] = {-1.0f}, hi[1] = {1.0f}, umin[1] = {-2.0f}, umax[1] = {2.0f};
static const float32_t usafe[1] = {0.25f};
static const float32_t plane[2] = {1.0f, 0.0f};
static const float32_t law[2] = {1.0f, 0.0f}, centre[1] = {0.0f};
static const uint16_t idx_ok[3] = {0u, 0u, 0u}, jump_ok[3] = {1u, 0u, 0u};
static const uint16_t idx_bad_plane[3] = {7u, 0u, 0u};
static const uint16_t jump_far[3] = {9u, 0u, 0u};
static const uint16_t idx_bad_law[3] = {0u, 3u, 3u};
static const q31_t qlo[1] = {-1000}, qhi[1] = {1000}, qu[1] = {5}, qumin[1] = {-100}, qumax[1] = {100};
static const q31_t qplane[1] = {1}, qlaw[1] = {1};
static const q63_t qoff[1] = {0}, qbias[1] = {0};
static const uint8_t qrsh[1] = {0};
empc_status_t run_f32(int which, float x, float *u, uint16_t *law_index)
{
    const uint16_t *idx = which == 1 ? idx_bad_plane : which == 3 ? idx_bad_law : idx_ok;
    const uint16_t *jmp = which == 2 ? jump_far : jump_ok;
    empc_law_f32_t t = {1u, 1u, 3u, 1u, 1u, 0u, lo, hi, umin, umax, usafe, plane, 0, law,
                        centre, 0, 0};
    float32_t th[1], tc[1];
    t.node_index = idx;
    t.node_jump = jmp;
    th[0] = x;
    if (which == 4) {  /* the inlined evaluator told a parameter count the table does not have */
        return empc_law_eval_f32_p(&t, th, tc, u, law_index, 2u, 0u, 0);
    }
    if (which == 6) {  /* ... or a feasibility row count the table does not have */
        return empc_law_eval_f32_p(&t, th, tc, u, law_index, 1u, 1u, 0);
    }
    if (which == 5) {  /* the inlined evaluator with the table's constant p and row count */
        return empc_law_eval_f32_p(&t, th, tc, u, law_index, 1u, 0u, 1);
    }
    return empc_law_eval_f32(&t, th, tc, u, law_index);
}
empc_status_t run_q31(int which, int32_t x, int32_t *u, uint16_t *law_index)
{
    const uint16_t *idx = which == 1 ? idx_bad_plane : which == 3 ? idx_bad_law : idx_ok;
    const uint16_t *jmp = which == 2 ? jump_far : jump_ok;
    empc_law_q31_t t = {1u, 1u, 3u, 1u, 1u, 0u, qlo, qhi, qumin, qumax, qu, qplane, qoff, 0, 0,
                        qlaw, qbias, qrsh, 0, 0};
    q31_t th[1], tc[1];
    t.node_index = idx;
    t.node_jump = jmp;
    th[0] = x;
    return empc_law_eval_q31(&t, th, tc, u, law_index);
}
"""


def test_inconsistent_tables_give_the_safe_output_not_a_crash(tmp_path):
    src = tmp_path / "broken.c"
    src.write_text(_BROKEN_C)
    for n in ("empc_types.h", "empc_fixed.h", "empc_fixed.c", "empc_law.h", "empc_law.c"):
        (tmp_path / n).write_text((RUNTIME_DIR / n).read_text())
    from empc.toolchain import compile_strict
    compile_strict([src], tmp_path)
    m = load_cffi("typedef uint32_t empc_status_t;\n"
                  "empc_status_t run_f32(int which, float x, float *u, uint16_t *law_index);\n"
                  "empc_status_t run_q31(int which, int32_t x, int32_t *u, uint16_t *law_index);\n",
                  '#include "empc_law.h"\n' + _BROKEN_C.split('#include "empc_law.h"', 1)[1],
                  [tmp_path / "empc_law.c", tmp_path / "empc_fixed.c"], [tmp_path], tmp_path / "b",
                  prefix="_empc_law_broken", extra_compile_args=())
    u = m.ffi.new("float *")
    uq = m.ffi.new("int32_t *")
    li = m.ffi.new("uint16_t *")
    # consistent table: a.θ <= 0 goes left (law 0 at node 1); u = θ
    assert m.lib.run_f32(0, -0.5, u, li) == 0 and u[0] == -0.5 and li[0] == 0
    assert m.lib.run_f32(0, 5.0, u, li) == STATUS_CLAMPED and u[0] == 1.0
    assert m.lib.run_q31(0, -7, uq, li) == 0 and uq[0] == -7
    # the specialised (inlined, unrolled) evaluator agrees with the generic one
    for x in (-0.5, 0.5, 5.0, -7.0):
        ug = m.ffi.new("float *")
        sg = m.lib.run_f32(0, x, ug, li)
        lg = li[0]
        assert m.lib.run_f32(5, x, u, li) == sg and u[0] == ug[0] and li[0] == lg
    for which in (1, 2, 3, 4, 6):
        assert m.lib.run_f32(which, 0.5, u, li) & STATUS_BAD_ARG
        assert u[0] == 0.25 and li[0] == NO_LAW
        if which in (4, 6):
            continue
        assert m.lib.run_q31(which, 3, uq, li) & (1 << 4)
        assert uq[0] == 5 and li[0] == NO_LAW
