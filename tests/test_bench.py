"""empc bench: instruction counting, the cycle model, the target build and the JSON.

Needs gcc, arm-none-eabi-gcc (+ newlib) and qemu-system-arm: missing tools fail under CI
(``CI`` set) and skip elsewhere. DAQP's sdist is fetched from PyPI (cached); only a failed
fetch skips the run, with pip's reason.
"""

from __future__ import annotations

import argparse
import json
import math

import numpy as np
import pytest

from empc import bench

REQUIRED = ("host_step_ns_median", "host_step_ns_max", "m4_instructions_max", "m4_cycles_est_max",
            "budget_fraction", "flash_bytes", "ram_bytes", "stack_bytes", "daqp_m4_instructions_max",
            "daqp_host_ns_median", "daqp_host_ns_max", "daqp_m4_cycles_est_max", "daqp_instructions_ratio",
            "clock_mhz", "per_scenario", "commands", "m4_cycles_bound", "budget_fraction_bound", "macs_worst",
            "cycles_per_mac", "m4_law_instructions_max", "daqp_m4_instructions_max_cold",
            "daqp_m4_instructions_max_warm", "daqp_ratio_law_max_cold", "daqp_ratio_law_max_warm")


TINY_C = r"""
void tiny_straight(void);
void tiny_loop(void);
__attribute__((naked)) void tiny_straight(void)
{
    __asm volatile("movs r0, #0\n adds r0, r0, #1\n adds r0, r0, #2\n ldr r1, [sp]\n ldr r2, [sp, #4]\n"
                   " bx lr\n");
}
__attribute__((naked)) void tiny_loop(void)
{
    __asm volatile("movs r0, #10\n 1:\n subs r0, r0, #1\n bne 1b\n bx lr\n");
}
"""

TINY_MAIN = r"""
#include "harness.h"
void tiny_straight(void);
void tiny_loop(void);
int main(void)
{
    bench_mark();
    tiny_straight();
    bench_mark();
    tiny_loop();
    bench_mark();
    bench_puts("END\n");
    return 0;
}
"""


def _tiny_elf(tools, tmp_path):
    for name, text in bench.harness_sources().items():
        (tmp_path / name).write_text(text)
    (tmp_path / "tiny.c").write_text(TINY_C)
    (tmp_path / "tiny_main.c").write_text(TINY_MAIN)
    flags = [*bench.STRICT_FLAGS, *bench.TARGET_OPT]
    h = bench.compile_arm(tools, [tmp_path / "startup.c", tmp_path / "tiny_main.c"], tmp_path, [tmp_path], flags, None)
    t = bench.compile_arm(tools, [tmp_path / "tiny.c"], tmp_path, [tmp_path], flags, None)
    elf = tmp_path / "tiny.elf"
    bench.link_arm(tools, [*h, *t], elf, tmp_path / "an386.ld", None)
    return elf, h, t


def test_unicorn_trace_is_qemus_trace(tools, tmp_path):
    """The memory model's emulator executes exactly the instructions qemu logs (start-up,
    semihosting and exit included), and records the data reads from flash."""
    from empc.bench import memtrace

    elf, h, t = _tiny_elf(tools, tmp_path)
    dis = bench.Disassembly.of(elf, tools)
    tr = memtrace.trace_elf(elf, dis.addr)
    pcs, _ = bench.count_instructions(tools, elf)
    assert np.array_equal(tr.pcs, pcs) and "END" in tr.console
    # tiny_straight's two loads read the stack (RAM): not flash reads; the trace's flash
    # reads are all below FLASH_END and charged to executed instructions
    assert tr.data_addr.size > 0 and np.all(tr.data_addr < memtrace.FLASH_END)
    assert np.all((tr.data_at >= 0) & (tr.data_at < tr.pcs.size))


def test_flash_model_prices_lines_by_hand():
    from empc.bench.memory import FlashModel, flash_stalls, memory_model

    m = FlashModel("t", 168.0, 5, 16, 2, 1, True, 0x1000)
    # sequential code over two lines, then back to the first: miss (5), the prefetched line
    # (ready 5 + 6 = 11 cycles after the start, entered at t = 4 + 5 = 9: 11 - 9 - 1 = 1), hit
    pcs = np.array([0x0, 0x4, 0x8, 0xC, 0x10, 0x14, 0x0])
    st, c = flash_stalls(m, pcs, np.ones(7, int), np.zeros(0, int), np.zeros(0, int))
    assert st.tolist() == [5, 0, 0, 0, 1, 0, 0]
    assert (c["i_misses"], c["i_prefetch"], c["i_hits"]) == (1, 1, 1)
    # data side, code in SRAM: a one-line D-cache; the read above flash_end costs nothing
    pcs = np.full(4, 0x2000)
    st, c = flash_stalls(m, pcs, np.ones(4, int), np.array([0x100, 0x104, 0x200, 0x100, 0x3000]),
                         np.array([0, 1, 2, 3, 3]))
    assert st.tolist() == [5, 0, 5, 5] and (c["d_hits"], c["d_misses"]) == (1, 3)
    # a flush (each measured call starts cold) empties both caches: the same line misses again
    st, c = flash_stalls(m, np.array([0x0, 0x4, 0x0]), np.ones(3, int), np.array([0x100, 0x100]),
                         np.array([0, 2]), flush_at=np.array([2]))
    assert st.tolist() == [10, 0, 10] and c["i_misses"] == 2 and c["d_misses"] == 2
    # the wait states follow the clock (RM0090: 5 at 150-168 MHz, 4 at 120-150); above 168 refused
    assert memory_model("stm32f4-flash", 168.0).wait_states == 5
    assert memory_model("stm32f4-flash", 150.0).wait_states == 4
    assert memory_model("zero-wait", 400.0) is None
    with pytest.raises(ValueError, match="168"):
        memory_model("stm32f4-flash", 180.0)
    with pytest.raises(ValueError, match="--memory"):
        memory_model("sdram", 168.0)


def test_law_bound_adds_the_clamp_per_coordinate():
    from empc.bench.bound import law_bound, step_bound

    # 2 deepest-leaf points (leaves 7, 9), 3 leaf points (7 and 9 feasible, 11 not), clamp
    # pairs of p = 2 (in/out low, in/out high per coordinate), 1 region centre
    cost = np.array([90, 101, 100, 95, 80, 10, 25, 10, 20, 10, 12, 10, 30, 99])
    b = law_bound(cost, (2, 3, 8, 1), np.array([7, 9, 11]), np.array([True, True, False]), np.array([7, 9]))
    # clamp: coordinate 0 max(15, 10), coordinate 1 max(2, 20); fallback: 101 - 95 at leaf 9
    assert b == {"driven_max": 101, "clamp_extra": 35, "fallback_extra": 6, "bound": 142}
    assert step_bound(np.array([50, 70]), np.array([120, 160]), [142, 10]) == 212
    assert step_bound(np.array([50, 70]), np.array([120, 260]), [142]) == 260


def test_tiny_functions_count_as_by_hand(tools, tmp_path):
    for name, text in bench.harness_sources().items():
        (tmp_path / name).write_text(text)
    (tmp_path / "tiny.c").write_text(TINY_C)
    (tmp_path / "tiny_main.c").write_text(TINY_MAIN)
    flags = [*bench.STRICT_FLAGS, *bench.TARGET_OPT]
    h = bench.compile_arm(tools, [tmp_path / "startup.c", tmp_path / "tiny_main.c"], tmp_path, [tmp_path], flags, None)
    t = bench.compile_arm(tools, [tmp_path / "tiny.c"], tmp_path, [tmp_path], flags, None)
    elf = tmp_path / "tiny.elf"
    bench.link_arm(tools, [*h, *t], elf, tmp_path / "an386.ld", None)
    runs = [bench.measure_target(tools, elf, {"harness": h, "tiny": t}) for _ in range(2)]
    seg = runs[0][0]
    # movs, adds, adds, ldr, ldr, bx lr
    assert seg.instructions.tolist() == [6, 22]  # loop: movs + 10 subs + 10 bne + bx lr
    # straight: 1+1+1 + ldr 2 + pipelined ldr 1..2 + bx lr 1+P (P = 1..3)
    # loop: 1 + 10 + 9 taken bne (2..4) + 1 not taken + bx lr (2..4)
    assert seg.cycles_lo.tolist() == [8, 32] and seg.cycles_hi.tolist() == [11, 52]
    assert seg.by_category["tiny"][0].tolist() == [6, 22]
    # deterministic: the same counts run to run
    assert np.array_equal(runs[1][0].instructions, seg.instructions) and runs[1][3] == runs[0][3]


@pytest.mark.parametrize("mnem, ops, kind", [
    ("ldr.w", "r3, [r2, #4]", "ls"), ("ldr", "r3, [pc, #16]", "ls_literal"), ("bls.n", "1c <f+0x1c>", "branch"),
    ("vmla.f32", "s0, s1, s2", "vmac"), ("vldrgt", "s15, [r3]", "vls"), ("vdiv.f32", "s0, s1, s2", "vdiv"),
    ("pop", "{r4, r5, pc}", "lsm"), ("itte", "ne", "it"), ("smull", "r0, r1, r2, r3", "mul"),
    ("vmov", "r0, r1, d0", "vmov2"), ("vpush", "{d8-d9}", "vlsm"), ("adds", "r0, #1", "alu"),
])
def test_classify(mnem, ops, kind):
    assert bench.classify(mnem, ops)[0] == kind


def test_register_lists_price_per_register():
    assert bench.classify("push", "{r4, r5, r6, lr}")[1:3] == (4, 4)
    assert bench.classify("vpush", "{d8-d9}")[1] == 4
    assert bench.classify("pop", "{r4, pc}")[3] is True


def test_leaf_points_reach_their_leaves_feasibly():
    from empc.build import design_phases, explicit_law
    from empc.config import load_config

    cfg = load_config()
    designs = design_phases(cfg)
    tree = max((explicit_law(d, cfg.controller.max_table_bytes) for d in designs), key=lambda t: t.stats.depth)
    th, node, depth, feas = bench.leaf_points(tree, limit=40)
    t64 = th.astype(float)
    # deepest first, each point walks to its own leaf; feasible ones pass the runtime's check
    assert depth[0] == tree.stats.depth and np.all(np.diff(depth) <= 0)
    assert np.array_equal(bench.leaf_of(tree, t64), node) and len(set(node.tolist())) == node.size
    assert feas.sum() >= 30 and np.all(tree.feasible(t64[feas]))
    assert np.all(tree.depth_of(t64) == depth)
    cp = bench.clamp_pairs(tree)
    assert cp.shape == (4 * tree.p, tree.p)
    # the out point of each pair clamps to its in point (float32 bounds, as the C compares)
    lo32, hi32 = tree.theta_min.astype(np.float32), tree.theta_max.astype(np.float32)
    assert np.array_equal(np.clip(cp[1::2], lo32, hi32), cp[0::2])


def test_deepest_thetas_reach_the_tree_depth():
    from empc.build import design_phases, explicit_law
    from empc.config import load_config

    cfg = load_config()
    designs = design_phases(cfg)
    tree = max((explicit_law(d, cfg.controller.max_table_bytes) for d in designs), key=lambda t: t.stats.depth)
    th, depth = bench.deepest_thetas(tree, 5)
    assert depth[0] == tree.stats.depth and np.all(tree.depth_of(th.astype(float)) == depth)
    assert np.all(th >= tree.theta_min - 1e-6) and np.all(th <= tree.theta_max + 1e-6)


def test_bench_json_keys_and_consistency(quick_run):
    doc, _ = quick_run
    for k in REQUIRED:
        assert k in doc, k
    json.dumps(doc, allow_nan=False)
    assert math.isclose(doc["budget_fraction"], doc["m4_cycles_est_max"] / (168e6 * doc["Ts_s"]))
    assert doc["m4_cycles_est_max"] >= doc["m4_cycles_est_low_of_max"] >= doc["m4_instructions_max"] // 2
    assert doc["m4_cycles_est_max"] >= doc["m4_instructions_max"] > doc["m4_law_instructions_max"] > 0
    assert doc["m4_instructions_max"] >= max(s["m4_instructions_max"] for s in doc["per_scenario"])
    assert doc["m4_instructions_max"] <= doc["m4_rest_instructions_max"] + doc["m4_law_instructions_max"]
    assert doc["host_step_ns_max"] >= doc["host_step_ns_median"] > 0
    # init is measured as a call of its own, outside every sample
    assert len(doc["m4_instructions_samples"]) == sum(s["samples"] for s in doc["per_scenario"])
    assert doc["m4_init_cycles_est_max"] >= doc["m4_init_instructions_max"] > 0
    names = {s["name"] for s in doc["per_scenario"]}
    assert {"nominal", "soft_joint_kj11", "stiff_operator"} <= names and any(n.startswith("noisy") for n in names)
    assert doc["flash_bytes"] > doc["size"]["text"] // 2 and doc["ram_bytes"] >= doc["state_bytes"] > 0
    assert math.isclose(doc["daqp_instructions_ratio_law"],
                        doc["daqp_m4_instructions_max"] / doc["m4_law_instructions_max"])
    # the parts of a step add up to the step, at the worst recorded step
    parts = doc["m4_instructions_by_part"]
    assert set(parts["max"]) == {"law", "observer", "supervisor", "library"}
    assert sum(parts["worst_recorded_step"].values()) == doc["m4_instructions_recorded_max"]
    assert parts["max"]["observer"] > 0 and parts["max"]["supervisor"] > 0 and parts["max"]["law"] > 0
    # DAQP is driven at the recorded θ and at the law's deepest-leaf θ
    assert doc["daqp_n_theta"] > doc["daqp_n_theta_recorded"] > 0
    # cold starts: every driven (isolated) point, and at least the first recorded one
    assert doc["daqp_n_cold_starts"] >= doc["daqp_n_theta"] - doc["daqp_n_theta_recorded"] + 1
    assert doc["daqp_m4_instructions_max"] == max(doc["daqp_m4_instructions_max_recorded"],
                                                  doc["daqp_m4_instructions_max_worst_case_thetas"])


def test_bound_composes_leaves_clamp_and_memory_models(quick_run):
    doc, _ = quick_run
    budget = 168e6 * doc["Ts_s"]
    # the bound covers every measured step and is the worst rest plus the largest law bound
    assert doc["m4_instructions_bound"] >= doc["m4_instructions_max"]
    assert doc["m4_instructions_bound"] == max(doc["m4_instructions_recorded_max"],
                                               doc["m4_rest_instructions_bound"] + doc["m4_law_instructions_bound"])
    for w in doc["worst_case_laws"]:
        b = w["instructions_bound"]
        assert b["bound"] == b["driven_max"] + b["clamp_extra"] + b["fallback_extra"] >= w["instructions_max"]
        assert b["clamp_extra"] > 0 and w["n_leaves_driven"] >= min(w["n_leaves"], 16)
        assert w["law_index_matches_python"], w
    # the bad-reading scenario is recorded, and a bad reading costs more than none
    assert "bad_readings" in {s["name"] for s in doc["per_scenario"]}
    # memory models: Unicorn runs what qemu ran; flash stalls only add; SRAM placement in between
    fl, sr = doc["memory"]["stm32f4_flash"], doc["memory"]["stm32f4_flash_sram"]
    assert fl["instructions_match_qemu"] and fl["instructions_bound"] == doc["m4_instructions_bound"]
    assert fl["cycles_bound"] > sr["cycles_bound"] >= doc["m4_cycles_bound_zero_wait"] > doc["m4_instructions_bound"]
    assert fl["counts"]["i_misses"] > 0 and fl["counts"]["d_misses"] > 0
    assert sr["sram_code_bytes"] > 0 and sr["sram_table_bytes"] > 0
    assert sr["sram_ramcode_bytes"] >= sr["sram_code_bytes"] + sr["sram_table_bytes"]
    assert doc["memory_model"] == "stm32f4-flash" and doc["m4_cycles_bound"] == fl["cycles_bound"]
    assert math.isclose(doc["budget_fraction_bound"], doc["m4_cycles_bound"] / budget)
    assert math.isclose(doc["budget_fraction_bound_sram"], sr["cycles_bound"] / budget)
    # multiply-adds of the bounding step: the law's planes alone are depth x p
    tight = next(w for w in doc["worst_case_laws"] if w["phase"] == "tightening")
    assert doc["macs_worst"] > tight["tree_depth"] * 9
    assert math.isclose(doc["cycles_per_mac"], doc["m4_cycles_bound_zero_wait"] / doc["macs_worst"])
    # DAQP cold and warm, each against the worst law driven
    assert math.isclose(doc["daqp_ratio_law_max_cold"],
                        doc["daqp_m4_instructions_max_cold"] / doc["m4_law_instructions_max"])
    assert doc["daqp_m4_instructions_max"] == max(doc["daqp_m4_instructions_max_cold"],
                                                  doc["daqp_m4_instructions_max_warm"])


def test_target_computes_what_the_cffi_build_computes(quick_run):
    doc, _ = quick_run
    # the qemu run of the cross-compiled controller gives bit-identical outputs to the cffi
    # build that closed the loop, and to the host timing build
    assert doc["m4_u_matches_cffi"] and doc["host_u_matches_cffi"] and doc["m4_outputs_match_host"]
    for w in doc["worst_case_laws"]:
        assert w["law_index_matches_python"] and w["deepest_leaf_reached"], w
        # float32 tables and sums against float64, relative to the size of the summed terms
        assert w["u_max_rel_diff_vs_python"] < 1e-5, w


def test_stack_static_chain_covers_the_measured_high_water(quick_run):
    doc, _ = quick_run
    assert doc["stack_chain"][0] == f"{doc['controller']}_step"
    assert doc["stack_bytes"] >= doc["stack_measured_bytes"] > 0
    assert sum(doc["stack_frames"].values()) == doc["stack_bytes"]


def test_daqp_solves_the_same_qp(quick_run):
    doc, _ = quick_run
    # DAQP (float32) and the Python DAQP (float64) agree on which θ are feasible
    assert doc["daqp_feasibility_disagreements_vs_python"] == 0, doc["daqp_exitflag_counts"]
    assert doc["daqp_u_max_abs_diff_vs_python"] < 0.1  # single precision vs double, amperes
    assert doc["daqp_m4_instructions_max"] > doc["m4_law_instructions_max"]


@pytest.mark.slow
def test_counts_are_deterministic(quick_run, tools):
    doc, wd = quick_run
    elf = next((wd / "m4").glob("bench_*.elf"))
    objs = sorted((wd / "m4" / "obj_harness").glob("*.o"))
    a = bench.measure_target(tools, elf, {"harness": objs})
    assert a[3] == bench.measure_target(tools, elf, {"harness": objs})[3]
    n = sum(s["samples"] for s in doc["per_scenario"])
    assert int(a[0].instructions[:n].max()) == doc["m4_instructions_recorded_max"]


def test_cli_writes_json_and_rejects_bad_input(quick_run, tmp_path, monkeypatch):
    doc, _ = quick_run
    parser = argparse.ArgumentParser(prog="empc")
    bench.add_parser(parser.add_subparsers(dest="command"))
    seen = {}
    monkeypatch.setattr(bench, "run_bench", lambda *a, **k: seen.update(k) or doc)
    out = tmp_path / "b.json"
    args = parser.parse_args(["bench", "--json", str(out), "--quick", "--memory", "zero-wait"])
    assert args.func(args) == 0
    assert json.loads(out.read_text())["m4_instructions_max"] == doc["m4_instructions_max"]
    assert seen["memory"] == "zero-wait"
    with pytest.raises(SystemExit):
        parser.parse_args(["bench", "--memory", "sdram"])
    bad = parser.parse_args(["bench", "--clock-mhz", "-5"])
    with pytest.raises(ValueError, match="--clock-mhz"):
        bad.func(bad)
    bad = parser.parse_args(["bench", "--json", str(tmp_path / "nope" / "b.json")])
    with pytest.raises(ValueError, match="--json"):
        bad.func(bad)


def test_bad_clock_in_api():
    from empc.config import load_config

    with pytest.raises(ValueError, match="clock-mhz"):
        bench.run_bench(load_config(), clock_mhz=float("nan"))


@pytest.mark.slow
def test_bench_runs_a_q31_controller(tools, tmp_path):
    """law_format = "q31": the laws are driven through the controller's float adapter (the
    path the step takes), and the target computes what the cffi build computes."""
    from empc.config import default_config_path, parse_config

    text = default_config_path().read_text().replace("[controller]\n", '[controller]\nlaw_format = "q31"\n', 1)
    cfg = parse_config(text, source="nutrunner_q31")
    doc = bench.run_bench(cfg, 168.0, quick=True, workdir=tmp_path, progress=lambda s: None, memory="zero-wait")
    assert doc["m4_u_matches_cffi"] and doc["host_u_matches_cffi"] and doc["m4_outputs_match_host"]
    assert "memory" in doc and not doc["memory"] and doc["m4_cycles_bound"] == doc["m4_cycles_bound_zero_wait"]
    fns = {w["phase"]: w["function"] for w in doc["worst_case_laws"]}
    assert fns["tightening"].startswith("bench_phase_law_")
    for w in doc["worst_case_laws"]:
        assert w["law_index_matches_python"], w
        assert w["u_max_rel_diff_vs_python"] < 1e-5, w   # Q31 tables: bound 2.8e-3 A on terms of ~1e4
    # no double-precision arithmetic on the M4F path: the library share stays small
    assert doc["m4_instructions_by_part"]["max"]["library"] < 1000
