"""Write the figures of an `empc bench` JSON into docs/benchmarks/bench.md.

    empc bench --json bench.json && python benchmarks/bench_doc.py bench.json

Replaces the ``## Figures`` and ``## JSON keys of this run`` sections; the method prose of
the page is written by hand.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _docs import write_section  # noqa: E402

DOC = Path(__file__).resolve().parents[1] / "docs" / "benchmarks" / "bench.md"


def _range(vals) -> str:
    lo, hi = min(vals), max(vals)
    return f"{lo:.0f}" if lo == hi else f"{lo:.0f}–{hi:.0f}"


def figures(d: dict) -> str:
    parts = d["m4_instructions_by_part"]
    met = lambda ok: "met" if ok else "**not met**"  # noqa: E731
    lines = [
        "## Figures", "",
        f"| | explicit controller (empc) | DAQP {d['daqp_version']} online ({d['daqp_phase']} QP) |",
        "|---|---|---|",
        f"| host ns per call, median | {d['host_step_ns_median']:.0f} full step (law alone "
        f"{d['host_law_ns_median']:.0f}) | {d['daqp_host_ns_median']:.0f} |",
        f"| host ns per call, max | {d['host_step_ns_max']} full step (law alone {d['host_law_ns_max']}) "
        f"| {d['daqp_host_ns_max']} |",
        f"| M4 instructions, worst case | **{d['m4_instructions_max']}** (law {d['m4_law_instructions_max']}, "
        f"rest {d['m4_rest_instructions_max']}) | **{d['daqp_m4_instructions_max']}** (solve only) |",
        f"| M4 instructions, median | {d['m4_instructions_median']:.0f} | {d['daqp_m4_instructions_median']:.0f} |",
        f"| M4 cycles (estimate), worst | {d['m4_cycles_est_low_of_max']}–**{d['m4_cycles_est_max']}** "
        f"| {d['daqp_m4_cycles_est_low_of_max']}–{d['daqp_m4_cycles_est_max']} |",
        f"| budget fraction at {d['clock_mhz']:g} MHz ({d['budget_cycles']:.0f} cycles) "
        f"| **{d['budget_fraction']:.4f}** | {d['daqp_budget_fraction']:.3f} (solve only) |",
        f"| flash (object files: text + data) | {d['flash_bytes']} B (linked after `--gc-sections`: "
        f"{d['flash_linked_bytes']} B, + {d['flash_library_bytes']} B libc) | {d['daqp_flash_bytes']} B "
        f"(linked: {d['daqp_flash_linked_bytes']} B, + {d['daqp_flash_library_bytes']} B libc/libm) |",
        f"| RAM | {d['ram_bytes']} B (state struct; data + bss = {d['ram_static_bytes']}) "
        f"| {d['daqp_ram_bytes']} B ({d['daqp_ram_static_bytes']} B static + {d['daqp_heap_bytes']} B heap) |",
        f"| stack | {d['stack_bytes']} B (static worst chain) / {d['stack_measured_bytes']} B measured "
        f"| {d['daqp_stack_measured_bytes']} B measured |",
        "",
        f"Verdict: **{d['verdict']}** with a margin of {100 * d['budget_margin']:.1f} % (`budget_fraction` "
        f"{d['budget_fraction']:.4f}; {d['budget_fraction_low']:.4f} at the low end of the cycle range). "
        f"Goal `budget_fraction ≤ 0.10`: {met(d['goal_budget_fraction_le_0_10'])}. "
        f"DAQP needs {d['daqp_instructions_ratio_law']:.1f}× the worst-case instructions of the explicit "
        f"law (`daqp_instructions_ratio_law`; goal ≥ 20×: {met(d['goal_daqp_ratio_ge_20'])}), and an "
        f"online-MPC step (the same observer and supervisor, DAQP for the law) "
        f"{d['daqp_instructions_ratio']:.1f}× the explicit step (`daqp_instructions_ratio`). DAQP's worst "
        f"case at the {d['daqp_n_theta_recorded']} recorded θ is {d['daqp_m4_instructions_max_recorded']} "
        f"instructions, at the {d['daqp_n_theta'] - d['daqp_n_theta_recorded']} worst-case-path and "
        f"region-centre θ {d['daqp_m4_instructions_max_worst_case_thetas']} "
        f"({d['daqp_iterations_max']} iterations at most).",
        "",
        "Where the instructions of a step go (by the object file of each executed function: law = "
        "`<name>_<phase>_law.c`; observer = `empc_obs_f32.c`, `empc_obs_q31.c`, `empc_fixed.c`, `<name>_obs.c`; "
        "supervisor = `empc_supervisor.c`, `empc_controller.c`, `<name>.c`; library = libc):", "",
        "| part | worst recorded step | max over steps | median |", "|---|---|---|---|",
    ]
    for c in parts["max"]:
        lines.append(f"| {c} | {parts['worst_recorded_step'][c]} | {parts['max'][c]} | {parts['median'][c]:.0f} |")
    if "m4_cycles_bound" in d:
        lines += ["", "### Worst-case bound", "",
                  "The step bound (`empc.bench.bound`): worst rest of any recorded sample + the largest law "
                  "bound of any phase (every leaf at a feasible interior point, + the clamp of every "
                  "coordinate, + the FALLBACK excess). Under each memory model (`empc.bench.memory`; "
                  "assumptions in \"Memory model\" below):", "",
                  "| memory | cycles (range) | `budget_fraction_bound` | rest cycles max | law cycles bound "
                  "(per phase) | recorded step max |", "|---|---|---|---|---|---|",
                  f"| zero-wait | {d['m4_cycles_bound_zero_wait_low']}–**{d['m4_cycles_bound_zero_wait']}** | "
                  f"**{d['budget_fraction_bound_zero_wait']:.4f}** | – | "
                  + ", ".join(f"{w['phase']} {w['cycles_est_bound']['bound']}" for w in d["worst_case_laws"])
                  + f" | {d['m4_cycles_est_max']} (composed) |"]
        for key, v in d["memory"].items():
            lines.append(f"| {key} | {v['cycles_bound_low']}–**{v['cycles_bound']}** | "
                         f"**{v['budget_fraction_bound']:.4f}** | {v['rest_cycles_max']} | "
                         + ", ".join(f"{k} {x}" for k, x in v["law_cycles_bound"].items())
                         + f" | {v['recorded_cycles_max']} |")
        lines += ["", f"Instructions: bound **{d['m4_instructions_bound']}** (law {d['m4_law_instructions_bound']}, "
                  f"rest {d['m4_rest_instructions_bound']}); multiply-adds in the bounding step "
                  f"`macs_worst` = {d['macs_worst']}: {d['instructions_per_mac']:.2f} instructions and "
                  f"**{d['cycles_per_mac']:.2f}** cycles (zero wait) per multiply-add (`cycles_per_mac`; "
                  f"{d['cycles_per_mac_memory_model']:.2f} under {d['memory_model']}). Goals: "
                  f"`budget_fraction_bound` ≤ 0.10 under {d['memory_model']}: "
                  f"{met(d['goal_budget_fraction_bound_le_0_10'])}"
                  + (f"; ≤ 0.06 with SRAM placement: {met(d['goal_budget_fraction_bound_sram_le_0_06'])}"
                     if "goal_budget_fraction_bound_sram_le_0_06" in d else "")
                  + f"; `cycles_per_mac` ≤ 6: {met(d['goal_cycles_per_mac_le_6'])}."]
        sr = next((v for k, v in d["memory"].items() if k.endswith("_sram")), None)
        if sr is not None:
            lines += ["", f"SRAM placement: {len(sr['sram_functions'])} functions ({sr['sram_code_bytes']} B) and "
                      f"{len(sr['sram_tables'])} tables ({sr['sram_table_bytes']} B) in `.ramcode` "
                      f"({sr['sram_ramcode_bytes']} B of RAM, copied from flash at reset)."]
        lines += ["", "| per phase | leaves (depth) | leaves driven (at a feasible point) | deepest leaf not driven "
                  "| law instr. driven max | clamp extra | fallback extra | law instr. bound |",
                  "|---|---|---|---|---|---|---|---|"]
        for w in d["worst_case_laws"]:
            b = w["instructions_bound"]
            nd = w.get("leaf_depth_max_not_driven")
            lines.append(f"| {w['phase']} | {w['n_leaves']} ({w['tree_depth']}) | {w['n_leaves_driven']} "
                         f"({w['n_leaves_feasible_point']}) | {'–' if nd is None else nd} "
                         f"| {b['driven_max']} | {b['clamp_extra']} | {b['fallback_extra']} | {b['bound']} |")
        f1 = lambda v: "n/a" if v is None else f"{v:.1f}×"  # noqa: E731
        lines += ["", "### DAQP side by side", "",
                  "| | cold start | warm start |", "|---|---|---|",
                  f"| DAQP instructions, max | {d['daqp_m4_instructions_max_cold']} | {d['daqp_m4_instructions_max_warm']} |",
                  f"| DAQP instructions, median | {d['daqp_m4_instructions_median_cold']:.0f} | "
                  f"{d['daqp_m4_instructions_median_warm']:.0f} |",
                  f"| ÷ worst law driven ({d['m4_law_instructions_max']}) | **{f1(d['daqp_ratio_law_max_cold'])}** | "
                  f"**{f1(d['daqp_ratio_law_max_warm'])}** |",
                  f"| ÷ law bound ({d['m4_law_instructions_bound']}) | {f1(d['daqp_ratio_law_bound_cold'])} | "
                  f"{f1(d['daqp_ratio_law_bound_warm'])} |",
                  f"| full step: rest bound + DAQP | {d['daqp_step_instructions_cold']} | "
                  f"{d['daqp_step_instructions_warm']} |",
                  f"| ÷ explicit step bound ({d['m4_instructions_bound']}) | {f1(d['daqp_ratio_step_bound_cold'])} | "
                  f"{f1(d['daqp_ratio_step_bound_warm'])} |", "",
                  f"Goal `daqp_m4_instructions_max / m4_law_instructions_max` ≥ 20 cold and warm: "
                  f"{met(d['goal_daqp_ratio_ge_20_cold_and_warm'])}."]
    lines += ["", f"Per scenario ({d['per_scenario'][0]['samples']} samples each):", "",
              "| scenario | host median ns | host max ns | M4 instr. max | M4 cycles max |",
              "|---|---|---|---|---|"]
    for s in d["per_scenario"]:
        lines.append(f"| {s['name']} | {s['host_step_ns_median']:.0f} | {s['host_step_ns_max']} | "
                     f"{s['m4_instructions_max']} | {s['m4_cycles_est_max']} |")
    lines += ["", "Law evaluations driven directly (the deepest leaves and every critical region's "
              "Chebyshev centre):", "",
              "| phase | function | tree depth | deepest depths driven | region centres | instructions max "
              "| cycles max | max rel. diff. vs float64 |", "|---|---|---|---|---|---|---|---|"]
    for w in d["worst_case_laws"]:
        dd = w["depths_driven"]
        lines.append(f"| {w['phase']} | `{w['function']}` | {w['tree_depth']} | {_range(dd)} ({len(dd)}) | "
                     f"{w.get('n_region_centres', 0)} | {w['instructions_max']} | {w['cycles_est_max']} | "
                     f"{w.get('u_max_rel_diff_vs_python', float('nan')):.1e} |")
    return "\n".join(lines) + "\n"


def json_keys(d: dict) -> str:
    skip = {"per_scenario", "worst_case_laws", "commands", "host_step_ns_samples", "m4_instructions_samples",
            "m4_cycles_est_samples", "stack_frames", "size", "m4_instructions_by_part", "daqp_exitflag_counts",
            "memory"}
    items = []
    for k, v in d.items():
        if k in skip:
            continue
        if isinstance(v, float):
            v = f"{v:.4g}"
        elif isinstance(v, (list, dict)):
            v = json.dumps(v, ensure_ascii=False)
        items.append(f"`{k}` {v}")
    return ("## JSON keys of this run\n\n" + ", ".join(items)
            + "; plus `memory` (per memory-model variant: bounds, stall counts, SRAM placement), "
            "`per_scenario`, `worst_case_laws`, `m4_instructions_by_part`, `stack_frames`, `size`, "
            "`daqp_exitflag_counts`, the per-sample arrays `host_step_ns_samples`, `m4_instructions_samples`, "
            "`m4_cycles_est_samples` (the report's histograms) and `commands` (every compiler, qemu and pip "
            "command line).\n")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("json", type=Path)
    args = ap.parse_args()
    d = json.loads(args.json.read_text())
    write_section("## Figures", figures(d), DOC)
    write_section("## JSON keys of this run", json_keys(d), DOC)
    print(f"wrote {DOC}")


if __name__ == "__main__":
    main()
