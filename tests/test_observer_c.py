"""Generated C observer (fixed point and float32) against the Python models.

Three simulated nutrunner runs of 10 000 samples (2.5 s each, 1 ms delay, noise) are replayed
through the float64 reference, the Python fixed-point and float32 models and the compiled C
(built with -fsanitize=undefined trapping). A machine without a C compiler fails these tests.
"""

from __future__ import annotations

import dataclasses
import subprocess

import numpy as np
import pytest

from empc.codegen.observer import RUNTIME_FILES, render_observer
from empc.observer.analysis import error_bound
from empc.cosim import CObserver, build_c_observer
from empc.observer.fixed import FixedObserver, to_q31
from empc.models.nutrunner.observer import nutrunner_observer
from empc.models.nutrunner.observer_scenario import replay, run_nutrunner
from empc.observer.reference import STATUS, FloatObserver
from empc.toolchain import CompilerNotFound, compile_strict, find_compiler

RUNS = (
    dict(seed=11),
    dict(seed=12, theta_brake=0.30, operator="stiff"),
    dict(seed=14, theta_brake=0.50, omega_ref=4500.0, K_hold=0.05),
    # the two-step baseline at 300 rpm: stop, unstick (S→T) and stop again
    dict(seed=13, drive="twostep", rpm1=300.0),
)


@pytest.fixture(scope="module")
def design():
    return nutrunner_observer()


@pytest.fixture(scope="module")
def clib(design, tmp_path_factory):
    try:
        return build_c_observer(design, tmp_path_factory.mktemp("cobs"), sanitize=True)
    except CompilerNotFound as exc:  # never pass or skip silently without a compiler
        pytest.fail(str(exc))


@pytest.fixture(scope="module")
def records(design):
    out = []
    for kw in RUNS:
        rec = run_nutrunner(design, t_final=2.5, **kw)
        # the C receives float32 readings: give every implementation the same ones
        out.append(dataclasses.replace(rec, y=rec.y.astype(np.float32).astype(np.float64)))
    return out


@pytest.fixture(scope="module")
def replays(design, clib, records):
    res = []
    for rec in records:
        fx = FixedObserver(design, None, rec.initial_mode)
        X, st = replay(fx, rec, convert_u=fx.u_to_q31)
        cq = CObserver(clib, "q31", rec.initial_mode)
        Xc, stc = replay(cq, rec, convert_u=fx.u_to_q31)
        f64 = FloatObserver(design, np.float64, rec.initial_mode)
        x64, _ = replay(f64, rec)
        f32 = FloatObserver(design, np.float32, rec.initial_mode)
        x32, _ = replay(f32, rec)
        cf = CObserver(clib, "f32", rec.initial_mode)
        xc32, stf = replay(cf, rec)
        modes = np.array([design.mode_index(m) for m in rec.mode])
        xf = np.full_like(x64, np.nan)
        for q in set(modes.tolist()):
            sel = modes == q
            n = design.modes[q].n
            xf[sel, :n] = fx.estimate(Xc[sel, :n], q)
        res.append(dict(X=X, Xc=Xc, st=st, stc=stc, stf=stf, x64=x64, x32=x32, xc32=xc32, xf=xf,
                        modes=modes, e_py=fx.e_now, e_c=cq.offset()))
    return res


def test_runs_are_long_and_visit_all_phases(records):
    assert all(len(r.y) >= 10_000 for r in records)
    for r in records:
        assert {m[0] for m in r.mode} == {"R", "T", "S"}
    names = [n for rr in records[-1].resets for n in rr]
    assert "unstick_slack" in names and names.count("stop_slack") == 2


def test_fixed_c_is_bit_exact_with_the_python_model(replays):
    for r in replays:
        a, b = np.nan_to_num(r["X"], nan=-1.0), np.nan_to_num(r["Xc"], nan=-1.0)
        assert np.array_equal(a, b)
        assert r["st"] == r["stc"]
        assert np.array_equal(r["e_py"], r["e_c"])


def test_float32_c_is_bit_exact_with_the_python_float32_model(replays):
    for r in replays:
        a, b = np.nan_to_num(r["x32"], nan=-1.0), np.nan_to_num(r["xc32"], nan=-1.0)
        # the bits, so that the sign of a zero counts too
        assert np.array_equal(a.astype(np.float32).view(np.uint32), b.astype(np.float32).view(np.uint32))


def test_no_saturation_on_nominal_runs(replays):
    for r in replays:
        assert not any(s & STATUS["SATURATED"] for s in r["stc"])
        assert all(s == 0 for s in r["stc"])


def test_fixed_error_within_the_analytic_bound(design, records, replays):
    n_sw = max(sum(len(x) for x in rec.resets) for rec in records)
    eb = error_bound(design, max_switches=n_sw)
    worst_ratio = 0.0
    for r in replays:
        for q in set(r["modes"].tolist()):
            sel = r["modes"] == q
            n = design.modes[q].n
            err = np.abs(r["xf"][sel, :n] - r["x64"][sel, :n]).max(axis=0)
            assert np.all(err <= eb.current[q][:n]), (design.modes[q].name, err, eb.current[q])
            worst_ratio = max(worst_ratio, float(np.max(err / eb.current[q][:n])))
    assert worst_ratio > 1e-3   # the bound is not vacuous: it is approached within 10^3


def _snr_by_state(design, r, est_key):
    sig, noise = {}, {}
    for q in set(r["modes"].tolist()):
        sel = r["modes"] == q
        md = design.modes[q]
        for j, name in enumerate(md.state_names):
            ref = r["x64"][sel, j]
            e = r[est_key][sel, j] - ref
            sig[name] = sig.get(name, 0.0) + float(np.sum(ref ** 2))
            noise[name] = noise.get(name, 0.0) + float(np.sum(e ** 2))
    return {k: 10 * np.log10(sig[k] / max(noise[k], 1e-300)) for k in sig}


def test_snr_at_least_60_db_per_state(design, replays):
    for r in replays:
        snr_q = _snr_by_state(design, r, "xf")
        snr_f = _snr_by_state(design, r, "xc32")
        assert min(snr_q.values()) >= 60.0, snr_q
        assert min(snr_f.values()) >= 60.0, snr_f
        # fixed point: also per mode and state (where the state is not identically ~0)
        for q in set(r["modes"].tolist()):
            sel = r["modes"] == q
            md = design.modes[q]
            for j, name in enumerate(md.state_names):
                ref = r["x64"][sel, j]
                if np.sqrt(np.mean(ref ** 2)) < 1e-6 * md.x_range[j]:
                    continue
                e = r["xf"][sel, j] - ref
                snr = 10 * np.log10(np.sum(ref ** 2) / max(np.sum(e ** 2), 1e-300))
                assert snr >= 80.0, (md.name, name, snr)


def _bad_sequence(design, n=120, seed=0):
    rng = np.random.default_rng(seed)
    C = design.modes[0].C
    ys = []
    for k in range(n):
        x = np.array([40.0, 0.2 * k, 800.0, 0.2 * k / 55, 14.0, 0.0, 0.0])
        ys.append(C @ x + rng.normal(0, 0.1, 5))
    ys = np.array(ys)
    ys[20, 1] = np.nan
    ys[21, 2] = np.inf
    ys[22, 3] = -np.inf
    ys[23, 0] = 1e6          # out of range
    ys[24, 4] = -1000.5      # just outside [-1000, 1000]
    ys[30:34] = np.nan       # four samples with nothing valid: predict only
    ys[40, :] = [np.inf, -np.inf, np.nan, 1e30, -1e30]
    return ys


@pytest.mark.parametrize("variant", ["q31", "f32"])
def test_bad_measurements_give_flags_and_match_the_model(design, clib, variant):
    ys = _bad_sequence(design)
    if variant == "q31":
        py = FixedObserver(design, None, "R_slack")
        conv = py.u_to_q31
    else:
        py = FloatObserver(design, np.float32, "R_slack")
        conv = lambda u: np.asarray(u, np.float32)  # noqa: E731
    c = CObserver(clib, variant, "R_slack")
    for k, y in enumerate(ys):
        xp_before = py.xp.copy()
        a = py.step(y)
        b = c.step(y)
        assert c.status == py.status, k
        assert np.array_equal(np.asarray(a, float), np.asarray(b, float)), k
        assert np.all(np.isfinite(np.asarray(b, float)))
        if k in (30, 31, 32, 33, 40):
            assert c.status & STATUS["PREDICT_ONLY"]
            assert np.array_equal(py.xc, xp_before)      # the correction was skipped
        u = [10.0]
        py.input(conv(u))
        c.input(conv(u))
    # channel-wise flags
    stat = {}
    for k in (20, 21, 22, 23, 24):
        py2 = FloatObserver(design, np.float32, "R_slack")
        py2.step(ys[k])
        stat[k] = py2.status
    assert stat[20] == STATUS["MEAS_NAN"] and stat[21] == STATUS["MEAS_NAN"] and stat[22] == STATUS["MEAS_NAN"]
    assert stat[23] == STATUS["MEAS_RANGE"] and stat[24] == STATUS["MEAS_RANGE"]


def test_bad_reset_requests_change_nothing(design, clib):
    c = CObserver(clib, "q31", "R_slack")
    c.step(np.zeros(5))
    snapshot = bytes(clib.ffi.buffer(c.state))
    assert c.reset_status(99) == STATUS["BAD_ARG"]                       # no such reset
    assert c.reset_status(design.reset_index("stop_slack")) == STATUS["BAD_ARG"]  # not from R
    assert bytes(clib.ffi.buffer(c.state)) == snapshot
    assert c.reset_status(design.reset_index("snug_slack")) == 0
    assert c.mode == design.mode_index("T_slack")
    snap2 = bytes(clib.ffi.buffer(c.state))
    # a second reset at the same sample is refused (one tag per sample)
    assert c.reset_status(design.reset_index("stiffen_T")) == STATUS["BAD_ARG"]
    assert bytes(clib.ffi.buffer(c.state)) == snap2


@pytest.mark.parametrize("variant", ["q31", "f32"])
def test_initial_estimate_and_offset_can_be_set(design, clib, records, variant):
    rec = records[0]
    x0 = np.array([10.0, 3.0, 200.0, 0.05, 5.0, 0.02, 0.5])
    e0 = np.array([0.0, 0.0, 0.0, 0.0, 0.25])
    if variant == "q31":
        py = FixedObserver(design, None, "R_slack")
        X0 = to_q31(x0, py.tab.modes[0].x_exp)
        E0 = to_q31(e0, py.tab.y_exp)
        py.init("R_slack", X0, E0)
        conv = py.u_to_q31
    else:
        py = FloatObserver(design, np.float32, "R_slack")
        X0, E0 = x0.astype(np.float32), e0.astype(np.float32)
        py.init("R_slack", X0, E0)
        conv = None
    c = CObserver(clib, variant, "R_slack")
    assert c.set(X0, E0) == 0
    short = dataclasses.replace(rec, y=rec.y[:400], u=rec.u[:400], resets=rec.resets[:400])
    a, sa = replay(py, short, convert_u=conv)
    b, sb = replay(c, short, convert_u=conv)
    assert np.array_equal(np.nan_to_num(a, nan=-1.0), np.nan_to_num(b, nan=-1.0)) and sa == sb
    # refused while a switch is still inside the delay window
    c2 = CObserver(clib, variant, "R_slack")
    c2.step(np.zeros(5))
    assert c2.reset_status(design.reset_index("snug_slack")) == 0
    assert c2.set(None, E0) == STATUS["BAD_ARG"]


def test_corrupted_header_is_refused(design, clib):
    c = CObserver(clib, "f32", "R_slack")
    # the header is the state's first member and its mode its first byte
    clib.ffi.buffer(c.state)[0:1] = bytes([200])
    assert c.mode == 200
    st = clib.fn("step", "f32")(c.state, c._y, c._x)
    assert st == STATUS["BAD_ARG"]
    # a reset tag outside the table is refused too (it would index past the resets)
    c = CObserver(clib, "q31", "R_slack")
    clib.ffi.buffer(c.state)[2:3] = bytes([100])       # tag[0] = 100
    assert clib.fn("step", "q31")(c.state, c._y, c._x) == STATUS["BAD_ARG"]
    assert clib.fn("input", "q31")(c.state, c._x) == STATUS["BAD_ARG"]


def test_rounding_helpers_match_python(clib):
    from empc.observer.fixed import rshift_round, round_half_away

    lib, ffi = clib.lib, clib.ffi
    cases = [(5, 1), (-5, 1), (3, 1), (-3, 1), (6, 2), (-6, 2), (2 ** 62, 62), (-(2 ** 62), 62),
             (7, 0), (-(2 ** 63), 3), (2 ** 63 - 1, 1), (12345678901, 17), (-12345678901, 17)]
    for acc, k in cases:
        assert lib.empc_rshift_round_q63(acc, k) == int(rshift_round(np.int64(acc), k)), (acc, k)
    assert lib.empc_rshift_round_q63(5, 1) == 3 and lib.empc_rshift_round_q63(-5, 1) == -3  # ±2.5 -> ±3
    assert lib.empc_rshift_round_q63(3, 1) == 2 and lib.empc_rshift_round_q63(-3, 1) == -2  # ±1.5 -> ±2
    assert lib.empc_rshift_round_q63(-(2 ** 63), 0) == -(2 ** 63 - 1)                     # defined, clamped
    rng = np.random.default_rng(1)
    accs = rng.integers(-(2 ** 62), 2 ** 62, 2000, dtype=np.int64)
    ks = rng.integers(0, 63, 2000)
    for acc, k in zip(accs, ks):
        assert lib.empc_rshift_round_q63(int(acc), int(k)) == int(rshift_round(acc, k))
    out = ffi.new("int32_t *")
    scale = 2.0 ** 24
    for v in (2.5 / scale, -2.5 / scale, 1.5 / scale, -1.5 / scale, 99.99, -100.0, 0.0):
        st = lib.empc_q31_from_f32(v, scale, -100.0, 100.0, out)
        assert st == 0
        assert out[0] == int(round_half_away(np.float64(np.float32(v)) * scale))
    assert lib.empc_q31_from_f32(float("nan"), scale, -100.0, 100.0, out) == STATUS["MEAS_NAN"] and out[0] == 0
    assert lib.empc_q31_from_f32(100.5, scale, -100.0, 100.0, out) == STATUS["MEAS_RANGE"]
    st = ffi.new("empc_status_t *", 0)
    assert lib.empc_sat_q31(2 ** 40, st) == 2 ** 31 - 1 and st[0] == STATUS["SATURATED"]
    st[0] = 0
    assert lib.empc_sat_q31(-(2 ** 31), st) == -(2 ** 31 - 1) and st[0] == STATUS["SATURATED"]


def test_generated_sources_compile_strictly_at_several_levels(design, clib):
    files = sorted(clib.out_dir.glob("*.c"))
    for opt in ("-O0", "-O2", "-Os"):
        compile_strict(files, clib.out_dir, (opt,))
    # the runtime on its own (it compiles and is tested without generated code)
    compile_strict([clib.out_dir / n for n in ("empc_fixed.c", "empc_obs_q31.c", "empc_obs_f32.c")], clib.out_dir)


def test_runtime_copied_verbatim_and_render_deterministic(design, clib):
    from empc.codegen.render import RUNTIME_DIR

    for name in RUNTIME_FILES:
        assert (clib.out_dir / name).read_bytes() == (RUNTIME_DIR / name).read_bytes()
    a = render_observer(design)
    b = render_observer(nutrunner_observer())
    assert a == b
    assert (clib.out_dir / "nutrunner_obs.c").read_text() == a["nutrunner_obs.c"]


def test_missing_compiler_is_an_error_not_a_pass(monkeypatch):
    monkeypatch.setenv("PATH", "/nonexistent")
    monkeypatch.delenv("CC", raising=False)
    with pytest.raises(CompilerNotFound):
        find_compiler()
    with pytest.raises(CompilerNotFound):
        compile_strict([], __import__("pathlib").Path("."))


def test_compiler_really_is_used():
    cc = find_compiler()
    res = subprocess.run([cc, "--version"], capture_output=True, text=True)
    assert res.returncode == 0


def test_cross_compiles_for_cortex_m_without_ram_globals(clib, tmp_path):
    """Strict cross build (Cortex-M4F and M0): all tables land in flash, nothing in .data/.bss."""
    import shutil

    cc = shutil.which("arm-none-eabi-gcc")
    size = shutil.which("arm-none-eabi-size")
    if cc is None or size is None:
        pytest.fail("arm-none-eabi-gcc/-size not found: the target build cannot be checked")
    targets = (("-mcpu=cortex-m4", "-mthumb", "-mfloat-abi=hard", "-mfpu=fpv4-sp-d16", "-O2"),
               ("-mcpu=cortex-m0", "-mthumb", "-Os"))
    for flags in targets:
        for src in sorted(clib.out_dir.glob("*.c")):
            obj = tmp_path / (src.stem + flags[0][6:] + ".o")
            res = subprocess.run([cc, "-std=c99", "-Wall", "-Wextra", "-Wpedantic", "-Werror", *flags,
                                  "-I", str(clib.out_dir), "-c", str(src), "-o", str(obj)],
                                 capture_output=True, text=True)
            assert res.returncode == 0, res.stderr
            out = subprocess.run([size, str(obj)], capture_output=True, text=True, check=True).stdout
            text, data, bss = (int(v) for v in out.splitlines()[1].split()[:3])
            assert data == 0 and bss == 0, (src.name, flags, out)
            assert text > 0


def test_sram_placement_macros_put_the_sample_in_their_sections(tmp_path):
    """EMPC_RAMFUNC / EMPC_RAMDATA (empc_types.h): empty by default (no such sections, .data and
    .bss empty); defined as section attributes they move the out-of-line functions of one sample
    of the generated controller (its step, the float32 observer's step/reset/input and kernels,
    the laws' steps with their tree walk) and the tables they read into those sections, and
    leave the rest (init, the fixed-point observer, the generic entry points the generated
    controller does not call) where it was."""
    import shutil
    from pathlib import Path

    cc, objdump = shutil.which("arm-none-eabi-gcc"), shutil.which("arm-none-eabi-objdump")
    if cc is None or objdump is None:
        pytest.fail("arm-none-eabi-gcc/-objdump not found: the target build cannot be checked")
    gen = Path(__file__).resolve().parents[1] / "generated" / "nutrunner"
    flags = ["-std=c99", "-Wall", "-Wextra", "-Wpedantic", "-Werror", "-mcpu=cortex-m4", "-mthumb",
             "-mfloat-abi=hard", "-mfpu=fpv4-sp-d16", "-O2", "-ffunction-sections", "-fdata-sections"]
    ram = ['-DEMPC_RAMFUNC=__attribute__((section(".ramfunc"),noinline))',
           '-DEMPC_RAMDATA=__attribute__((section(".ramdata")))']
    where = {}   # (build, object, symbol) -> section
    for tag, extra in (("flash", []), ("ram", ram)):
        for src in sorted(gen.glob("*.c")):
            obj = tmp_path / f"{src.stem}_{tag}.o"
            res = subprocess.run([cc, *flags, *extra, "-I", str(gen), "-c", str(src), "-o", str(obj)],
                                 capture_output=True, text=True)
            assert res.returncode == 0, (tag, src.name, res.stderr)
            hdr = subprocess.run([objdump, "-h", str(obj)], capture_output=True, text=True, check=True).stdout
            secs = {ln.split()[1]: int(ln.split()[2], 16) for ln in hdr.splitlines() if ln.strip()[:1].isdigit()}
            assert sum(v for k, v in secs.items() if k.startswith((".data", ".bss"))) == 0, (tag, src.name)
            if tag == "flash":
                assert ".ramfunc" not in secs and ".ramdata" not in secs, src.name
            syms = subprocess.run([objdump, "-t", str(obj)], capture_output=True, text=True, check=True).stdout
            for ln in syms.splitlines():
                parts = ln.split()
                if len(parts) >= 6 and parts[-3].startswith("."):
                    where[(tag, src.stem, parts[-1])] = parts[-3]

    def sec(tag, obj, prefix):
        found = {v for (t, o, n), v in where.items() if t == tag and o == obj and n.split(".")[0] == prefix}
        assert len(found) == 1, (tag, obj, prefix, found)
        return found.pop()

    for obj, f in (("nutrunner", "nutrunner_step"), ("nutrunner_obs", "nutrunner_obs_step_f32"),
                   ("nutrunner_obs", "nutrunner_obs_reset_f32"), ("nutrunner_obs", "nutrunner_obs_input_f32"),
                   ("nutrunner_obs", "cm2_rows7"), ("nutrunner_obs", "apply_reset_f32"),
                   ("nutrunner_tightening_law", "nutrunner_tightening_law_step_f32"),
                   ("nutrunner_shutoff_law", "nutrunner_shutoff_law_step_f32")):
        assert sec("ram", obj, f) == ".ramfunc" and sec("flash", obj, f).startswith(".text"), f
    for obj, f in (("empc_obs_f32", "empc_obs_init_f32"), ("empc_obs_f32", "empc_obs_step_f32"),
                   ("empc_obs_f32", "cm2_rows7"), ("empc_controller", "empc_ctl_step"),
                   ("empc_supervisor", "empc_supervisor_select"), ("empc_obs_q31", "empc_obs_step_q31"),
                   ("nutrunner_obs", "nutrunner_obs_step_q31"), ("nutrunner", "nutrunner_init")):
        assert sec("ram", obj, f).startswith(".text"), f
    for obj, d in (("nutrunner_obs", "nutrunner_obs_f32_table"), ("nutrunner_obs", "nutrunner_obs_m1_M_f32"),
                   ("nutrunner_obs", "nutrunner_obs_m1_CD_f32"), ("nutrunner", "nutrunner_ctl"),
                   ("nutrunner_tightening_law", "nutrunner_tightening_law_f32_plane"),
                   ("nutrunner_tightening_law", "nutrunner_tightening_law_node_jump")):
        assert sec("ram", obj, d) == ".ramdata" and sec("flash", obj, d).startswith(".rodata"), d
    assert sec("ram", "nutrunner_obs", "nutrunner_obs_m1_step_coef").startswith(".rodata")   # fixed point


@pytest.mark.parametrize("variant", ["q31", "f32"])
def test_resets_close_together_and_irregular_calls_match_the_models(design, clib, variant):
    """Several reset tags inside one delay window (one run per untagged stretch), a step
    repeated without input, an input repeated without step: C and Python agree bit for bit."""
    rng = np.random.default_rng(5)
    if variant == "q31":
        py = FixedObserver(design, None, "R_slack")
        conv = py.u_to_q31
    else:
        py = FloatObserver(design, np.float32, "R_slack")
        conv = lambda u: np.asarray(u, np.float32)  # noqa: E731
    c = CObserver(clib, variant, "R_slack")
    # sample -> resets requested after its step: steps 33 and 34 see three tags in the window
    plan = {30: ["snug_slack"], 31: ["stiffen_T"], 32: ["stop_stiff"], 33: ["unstick_stiff"],
            36: ["stop_stiff"]}
    n_tags = 0
    x_true = np.array([40.0, 0.0, 800.0, 0.0, 14.0, 0.0, 0.0])
    for k in range(60):
        x_true[1] += 0.2
        x_true[3] = x_true[1] / 55.0
        q = py.mode_delayed
        C = design.modes[q].C
        n = design.modes[q].n
        y = C @ x_true[:n] + rng.normal(0, 0.1, design.ny)
        n_tags = max(n_tags, sum(t >= 0 for t in py.tags))
        reps = 2 if k in (20, 32) else 1          # a step repeated without input
        for _ in range(reps):
            a = py.step(y)
            b = c.step(y)
            assert c.status == py.status, k
            assert np.array_equal(np.asarray(a, float), np.asarray(b, float)), (k, a, b)
        for name in plan.get(k, []):
            a = py.reset(name, a)
            b = c.reset(name, b)
            assert np.array_equal(np.asarray(a, float), np.asarray(b, float)), (k, name)
        assert np.array_equal(np.asarray(py.e_now, float), np.asarray(c.offset(), float)), k
        u = [float(rng.uniform(-50, 50))]
        for _ in range(2 if k in (25, 45) else 1):  # an input repeated without step (no switch due)
            py.input(conv(u))
            c.input(conv(u))
        assert c.mode == py.mode
    assert py.mode == design.mode_index("S_stiff") and n_tags == 3
