"""The readable summary printed by ``empc bench``."""

from __future__ import annotations

__all__ = ["format_table"]


def _fmt(v) -> str:
    return "n/a" if v is None else f"{v:.1f}"


def format_table(doc: dict) -> str:
    """The readable summary printed by ``empc bench``."""
    f = doc
    rows = [
        ("", "explicit (empc)", f"DAQP {f['daqp_version']} online"),
        ("host ns / call, median", f"{f['host_step_ns_median']:.0f} (law {f['host_law_ns_median']:.0f})",
         f"{f['daqp_host_ns_median']:.0f}"),
        ("host ns / call, max", f"{f['host_step_ns_max']} (law {f['host_law_ns_max']})", f"{f['daqp_host_ns_max']}"),
        ("M4 instructions, worst", f"{f['m4_instructions_max']} (law {f['m4_law_instructions_max']})",
         f"{f['daqp_m4_instructions_max']}"),
        ("M4 cycles est., worst", f"{f['m4_cycles_est_low_of_max']}–{f['m4_cycles_est_max']}",
         f"{f['daqp_m4_cycles_est_low_of_max']}–{f['daqp_m4_cycles_est_max']}"),
        ("budget fraction", f"{f['budget_fraction']:.4f}", f"{f['daqp_budget_fraction']:.4f}"),
        ("flash bytes", f"{f['flash_bytes']}", f"{f['daqp_flash_bytes']}"),
        ("RAM bytes", f"{f['ram_bytes']}", f"{f['daqp_ram_bytes']}"),
        ("stack bytes", f"{f['stack_bytes']} (measured {f['stack_measured_bytes']})",
         f"measured {f['daqp_stack_measured_bytes']}"),
    ]
    w0 = max(len(r[0]) for r in rows)
    w1 = max(len(r[1]) for r in rows)
    lines = [f"{a:<{w0}}  {b:>{w1}}  {c}" for a, b, c in rows]
    lines.append(f"verdict: {f['verdict']}: budget_fraction {f['budget_fraction']:.4f} "
                 f"(margin {100 * f['budget_margin']:.1f} %; goal ≤ 0.10: "
                 f"{'met' if f['goal_budget_fraction_le_0_10'] else 'NOT met'})")
    lines.append(f"DAQP / explicit worst-case instructions: law {f['daqp_instructions_ratio_law']:.1f}×, "
                 f"whole step {f['daqp_instructions_ratio']:.1f}× (goal ≥ 20×: "
                 f"{'met' if f['goal_daqp_ratio_ge_20'] else 'NOT met'})")
    if "m4_cycles_bound" in f:
        lines.append(f"worst-case bound (every leaf, clamp, fallback, recorded switches and bad readings): "
                     f"{f['m4_instructions_bound']} instructions (law {f['m4_law_instructions_bound']}, rest "
                     f"{f['m4_rest_instructions_bound']}), {f['m4_cycles_bound_zero_wait']} cycles at zero wait "
                     f"states ({f['budget_fraction_bound_zero_wait']:.4f})")
        for key, v in f.get("memory", {}).items():
            lines.append(f"  memory {key}: {v['cycles_bound_low']}–{v['cycles_bound']} cycles, "
                         f"budget_fraction_bound {v['budget_fraction_bound']:.4f}")
        lines.append(f"budget_fraction_bound ({f['memory_model']}): {f['budget_fraction_bound']:.4f} (goal ≤ 0.10: "
                     f"{'met' if f['goal_budget_fraction_bound_le_0_10'] else 'NOT met'})"
                     + (f"; SRAM placement {f['budget_fraction_bound_sram']:.4f} (goal ≤ 0.06: "
                        f"{'met' if f['goal_budget_fraction_bound_sram_le_0_06'] else 'NOT met'})"
                        if "budget_fraction_bound_sram" in f else ""))
        lines.append(f"multiply-adds in the bounding step: {f['macs_worst']}; {f['instructions_per_mac']:.2f} "
                     f"instructions and {f['cycles_per_mac']:.2f} cycles (zero wait) per multiply-add (goal ≤ 6: "
                     f"{'met' if f['goal_cycles_per_mac_le_6'] else 'NOT met'})")
        lines.append(f"DAQP / law bound: cold {_fmt(f['daqp_ratio_law_bound_cold'])}×, warm "
                     f"{_fmt(f['daqp_ratio_law_bound_warm'])}×; DAQP / worst law driven: cold "
                     f"{_fmt(f['daqp_ratio_law_max_cold'])}×, warm {_fmt(f['daqp_ratio_law_max_warm'])}×; "
                     f"full step (same rest + DAQP) / step bound: cold {_fmt(f['daqp_ratio_step_bound_cold'])}×, "
                     f"warm {_fmt(f['daqp_ratio_step_bound_warm'])}×")
    parts = f["m4_instructions_by_part"]
    lines.append("M4 instructions by part (worst recorded step / max over steps / median): " + ", ".join(
        f"{c} {parts['worst_recorded_step'][c]}/{parts['max'][c]}/{parts['median'][c]:.0f}"
        for c in parts["max"]))
    lines.append(f"{'scenario':<18} {'samples':>7} {'host med ns':>11} {'host max ns':>11} {'M4 instr max':>12} {'M4 cyc max':>10}")
    for s in f["per_scenario"]:
        lines.append(f"{s['name']:<18} {s['samples']:>7} {s['host_step_ns_median']:>11.0f} {s['host_step_ns_max']:>11} "
                     f"{s['m4_instructions_max']:>12} {s['m4_cycles_est_max']:>10}")
    return "\n".join(lines)


