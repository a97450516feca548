"""``empc report``: one HTML page and its Markdown twin, with plots.

Sections: the build (partition and tree statistics per phase), the closed loop of the
compiled C against the two-step baseline (trajectories; Monte-Carlo statistics), the thesis
comparison, robustness with the plant perturbed, and — when ``empc bench`` JSON is given —
the per-sample cost and the verdict against the sample period.
"""

from __future__ import annotations

import html
import json
import math
import tempfile
from pathlib import Path

import numpy as np

from .campaign import METRICS, Campaign

__all__ = ["write_report", "markdown_tables", "capability_table", "check_capability_doc"]

#: The per-class fields of ``empc capability``'s JSON that the table shows.
CAPABILITY_FIELDS = ("name", "target_Nm", "k_j_min", "k_j_max", "runs", "mean_Nm", "std_Nm", "Cm", "Cmk",
                     "tolerance_pct", "loosened", "released", "release_s_max", "peak_abs_psi_rad_max")


def check_capability_doc(doc, where: str = "--capability") -> dict:
    """``doc`` if it is an ``empc capability`` JSON document, else ``ValueError`` naming the field."""
    if not isinstance(doc, dict) or not isinstance(doc.get("classes"), list) or not doc["classes"]:
        raise ValueError(f"{where}: not an empc capability JSON (no non-empty 'classes' list)")
    if not isinstance(doc.get("mean_shift_Nm"), (int, float)):
        raise ValueError(f"{where}: mean_shift_Nm missing or not a number: {doc.get('mean_shift_Nm')!r}")
    for j, c in enumerate(doc["classes"]):
        missing = [k for k in CAPABILITY_FIELDS if not isinstance(c, dict) or k not in c]
        if missing:
            raise ValueError(f"{where}: classes[{j}].{missing[0]}: missing")
    return doc


def capability_table(doc: dict) -> str:
    """The capability table (Markdown) of an ``empc capability`` JSON document."""
    check_capability_doc(doc, "capability")
    tol = doc["classes"][0]["tolerance_pct"]
    lines = [f"## Capability (ISO 5393-style, compiled C, 1 ms delay, noise; Cm, Cmk at ±{tol:g} %)", "",
             "| class | target [Nm] | k_j [Nm/rad] | runs | mean [Nm] | std [Nm] | Cm | Cmk | loosened | "
             "released | slowest release [ms] | max peak ψ [rad] |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for c in doc["classes"]:
        rel = "—" if c["release_s_max"] is None else f"{c['release_s_max'] * 1e3:.0f}"
        lines.append(f"| {c['name']} | {c['target_Nm']:g} | {c['k_j_min']:.1f}–{c['k_j_max']:.1f} | {c['runs']} | "
                     f"{c['mean_Nm']:.3f} | {c['std_Nm']:.3f} | {c['Cm']:.2f} | {c['Cmk']:.2f} | "
                     f"{c['loosened']}/{c['runs']} | {c['released']}/{c['runs']} | {rel} | "
                     f"{c['peak_abs_psi_rad_max']:.3f} |")
    lines += ["", f"Largest difference of class means at one target (`mean_shift_Nm`): {doc['mean_shift_Nm']:.3f} Nm."]
    return "\n".join(lines) + "\n"

_UNITS = {"final_torque_Nm": ("final torque", "Nm", 1.0), "peak_abs_psi_rad": ("peak |ψ|", "rad", 1.0),
          "joint_stop_s": ("joint stop", "ms", 1e3), "tto_s": ("TTO", "ms", 1e3),
          "operator_energy_J": ("operator energy", "J", 1.0), "min_torque_Nm": ("min T_t", "Nm", 1.0),
          "loosened": ("loosened (fraction of runs)", "-", 1.0)}


def _fmt(v: float, scale: float = 1.0, digits: int = 4) -> str:
    return "—" if v is None or not math.isfinite(v) else f"{v * scale:.{digits}g}"


def _trajectory_plot(camp: Campaign, path: Path, N: float) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(4, 1, sharex=True, figsize=(8.5, 9), constrained_layout=True)
    for tr, label, style in ((camp.example, "explicit MPC (C, observer, delay, noise)", "-"),
                             (camp.baseline_example, "two-step baseline (stiff operator)", "--")):
        t = tr.t * 1e3
        ax[0].plot(t, tr.output("T_t"), style, lw=1, label=label)
        ax[1].plot(t, tr.state("omega") / N * 60 / (2 * np.pi), style, lw=1)
        ax[2].plot(t, tr.state("i"), style, lw=1)
        ax[3].plot(t, tr.state("psi"), style, lw=1)
    for a, lab in zip(ax, ("T_t [Nm]", "tool speed [rpm]", "current [A]", "ψ [rad]")):
        a.set_ylabel(lab)
        a.grid(alpha=0.3)
    ax[3].axhline(0.1, color="k", ls=":", lw=0.8)
    ax[3].axhline(-0.1, color="k", ls=":", lw=0.8)
    ax[0].legend(fontsize=8)
    ax[3].set_xlabel("time [ms]")
    ax[3].set_xlim(0, 400)
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _robust_plot(camp: Campaign, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = [l for l, _ in camp.robust]
    vals = [s.mean["final_torque_Nm"] for _, s in camp.robust]
    fig, ax = plt.subplots(figsize=(8.5, 3.6), constrained_layout=True)
    ax.barh(labels, vals, color="tab:blue")
    ax.axvline(50.0, color="k", lw=0.8)
    ax.set_xlim(min(vals) - 1, max(vals) + 1)
    ax.set_xlabel("final torque [Nm] (controller nominal, plant perturbed)")
    ax.invert_yaxis()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _timing_plot(bench: dict, path: Path) -> bool:
    """Histograms of the per-sample cost from ``empc bench``: host ns and estimated M4 cycles
    (with the sample-period budget at the bench clock)."""
    host = bench.get("host_step_ns_samples")
    cyc = bench.get("m4_cycles_est_samples")
    if not host and not cyc:
        return False
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = [(h, lab) for h, lab in ((host, "host time per step [ns]"),
                                      (cyc, "Cortex-M4 cycles per step (estimate, high end)")) if h]
    fig, axes = plt.subplots(1, len(panels), figsize=(8.5 if len(panels) == 1 else 11, 3.2),
                             constrained_layout=True, squeeze=False)
    for ax, (vals, lab) in zip(axes[0], panels):
        ax.hist(np.asarray(vals, float), bins=60, color="tab:green")
        ax.set_xlabel(lab)
        ax.set_ylabel("samples")
        if vals is cyc and "budget_cycles" in bench:
            b = float(bench["budget_cycles"])
            ax.axvline(0.10 * b, color="tab:orange", ls="--", label="10 % of the sample period")
            ax.legend(loc="upper right", fontsize=8)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return True


def markdown_tables(camp: Campaign, build_desc: dict, bench: dict | None = None) -> str:
    """The report's tables as Markdown (also used for ``docs/benchmarks.md``)."""
    lines = ["## Build", "",
             "| phase | p, n, m | regions | unique laws | tree depth | nodes | hyperplanes | table bytes | worst-case MACs |",
             "|---|---|---|---|---|---|---|---|---|"]
    for ph in build_desc["phases"]:
        q = ph["mpqp_size"]
        lines.append(f"| {ph['name']} | {q['p']}, {q['n']}, {q['m']} | {ph['regions']} | {ph['unique_laws']} | "
                     f"{ph['tree_depth']} | {ph['tree_nodes']} | {ph['hyperplanes']} | {ph['table_bytes']} | "
                     f"{ph['worst_case_macs']} |")
    lines += ["", f"Law tables in all: {build_desc['table_bytes_total']} bytes.", "",
              f"## Closed loop ({camp.seeds} noise seeds, k_j = 60 Nm/rad, target 50 Nm, operator slack → stiff)", "",
              "| run | " + " | ".join(f"{_UNITS[k][0]} [{_UNITS[k][1]}]" for k in METRICS) + " |",
              "|---|" + "---|" * len(METRICS)]

    def row(label, s, with_std=True):
        cells = []
        for k in METRICS:
            sc = _UNITS[k][2]
            cell = _fmt(s.mean[k], sc, 5 if k == "final_torque_Nm" else 4)
            if with_std and s.n > 1 and math.isfinite(s.std[k]):
                cell += f" ± {_fmt(s.std[k], sc, 2)}"
            cells.append(cell)
        return f"| {label} | " + " | ".join(cells) + " |"

    lines.append(row(camp.mc.label, camp.mc))
    lines.append(row(camp.full_state.label, camp.full_state, False))
    for name, s, pre in camp.baselines:
        lab = s.label + (f" (preload {pre:.1f} N)" if pre else "")
        lines.append(row(lab, s, s.n > 1))
    stiff = dict((n, s) for n, s, _ in camp.baselines)["two_step_stiff"]
    pre = dict((n, s) for n, s, _ in camp.baselines)["two_step_pretensed"]
    m = camp.mc.mean
    lines += ["", "## Against the thesis (model doc §6.6) and the goals", "",
              "| figure | thesis | goal | empc (compiled C, delay, noise) | two-step (stiff) |", "|---|---|---|---|---|",
              f"| final torque mean error | small overshoot | ≤ 0.1 Nm | {m['final_torque_Nm'] - 50:+.3f} Nm | {stiff.mean['final_torque_Nm'] - 50:+.3f} Nm |",
              f"| final torque spread (std) | ≈ 1 Nm | ≤ 0.05 Nm | {camp.mc.std['final_torque_Nm']:.3f} Nm | — |",
              f"| peak ψ | lower than two-step | ≤ 0.1 rad | {m['peak_abs_psi_rad']:.4f} rad | {stiff.mean['peak_abs_psi_rad']:.4f} rad |",
              f"| joint stop after trigger | — | ≤ 85 ms | {m['joint_stop_s'] * 1e3:.1f} ms | {stiff.mean['joint_stop_s'] * 1e3:.1f} ms |",
              f"| TTO | shorter than two-step | — | {m['tto_s'] * 1e3:.0f} ms | {stiff.mean['tto_s'] * 1e3:.0f} ms |",
              f"| operator energy ÷ two-step (stiff) | ≈ 1/3 | ≤ 0.1 | {m['operator_energy_J'] / stiff.mean['operator_energy_J']:.3f} | 1 |",
              f"| operator energy ÷ two-step (pre-tensed) | ≈ 1/3 | — | {m['operator_energy_J'] / pre.mean['operator_energy_J']:.3f} | — |",
              f"| shutoff | MPC failed, PI used | arm at rest, no loosening | explicit MPC; min T_t {m['min_torque_Nm']:.1f} Nm ≥ bound {-0.75 * m['final_torque_Nm']:.1f} Nm | — |",
              "", "## Robustness (controller nominal, plant perturbed)", "",
              "| plant | " + " | ".join(f"{_UNITS[k][0]} [{_UNITS[k][1]}]" for k in METRICS) + " |",
              "|---|" + "---|" * len(METRICS)]
    for label, s in camp.robust:
        lines.append(row(f"{label} ({s.n} seeds)", s))
    if bench:
        lines += ["", "## Per-sample cost (`empc bench`)", "", "| figure | value |", "|---|---|"]
        for k in ("host_step_ns_median", "host_step_ns_max", "m4_instructions_max", "m4_law_instructions_max",
                  "m4_cycles_est_max", "budget_fraction", "flash_bytes", "ram_bytes", "stack_bytes",
                  "daqp_m4_instructions_max", "daqp_instructions_ratio_law", "daqp_instructions_ratio",
                  "clock_mhz"):
            if k in bench:
                v = bench[k]
                lines.append(f"| `{k}` | {v:.4g} |" if isinstance(v, float) else f"| `{k}` | {v} |")
        parts = bench.get("m4_instructions_by_part")
        if parts:
            lines += ["", "M4 instructions by part of the step:", "", "| part | worst recorded step | max | median |",
                      "|---|---|---|---|"]
            for c in parts["max"]:
                lines.append(f"| {c} | {parts['worst_recorded_step'][c]} | {parts['max'][c]} | {parts['median'][c]:.0f} |")
        if "budget_fraction" in bench:
            bf = float(bench["budget_fraction"])
            verdict = "inside" if bf <= 1.0 else "OVER"
            lines += ["", f"Verdict: the worst-case step takes {bf * 100:.1f} % of the sample period — {verdict} the budget."]
    cap = camp.extra.get("capability")
    if cap:
        lines += ["", capability_table(cap).rstrip("\n")]
    return "\n".join(lines) + "\n"


def write_report(out_dir, camp: Campaign, build_desc: dict, N: float, bench: dict | None = None,
                 title: str = "empc report") -> Path:
    """Write ``report.html``, ``report.md``, ``campaign.json`` and the PNGs as the folder ``out_dir``.

    Written by :func:`empc.outdir.write_output_dir` (atomically; ``campaign.json`` is the folder's
    marker, listing the files): an existing folder is replaced only when empc wrote it, never a
    folder holding anything else (:class:`empc.outdir.OutputDirError`).
    """
    from ... import __version__
    from ...outdir import write_output_dir

    files: dict[str, str | bytes] = {}
    with tempfile.TemporaryDirectory() as tmp_name:  # matplotlib writes to paths
        tmp = Path(tmp_name)
        _trajectory_plot(camp, tmp / "trajectories.png", N)
        _robust_plot(camp, tmp / "robustness.png")
        has_timing = bool(bench) and _timing_plot(bench, tmp / "timing.png")
        for png in sorted(tmp.glob("*.png")):
            files[png.name] = png.read_bytes()
    md = f"# {title}\n\n![trajectories](trajectories.png)\n\n" + markdown_tables(camp, build_desc, bench)
    md += "\n![robustness](robustness.png)\n" + ("\n![timing](timing.png)\n" if has_timing else "")
    files["report.md"] = md
    files["report.html"] = _html(md, title)
    names = sorted([*files, "campaign.json"])
    files["campaign.json"] = json.dumps({
        "empc_version": __version__, "files": names,
        "monte_carlo": camp.mc.__dict__, "full_state": camp.full_state.__dict__,
        "baselines": [{"scenario": n, **s.__dict__, "preload_N": p} for n, s, p in camp.baselines],
        "robustness": [s.__dict__ for _, s in camp.robust], "seconds": camp.seconds,
    }, indent=2, default=float) + "\n"
    return write_output_dir(out_dir, files, what="-o", marker="campaign.json")


def _html(md: str, title: str) -> str:
    """A small Markdown → HTML conversion for the report's own subset (headings, tables, images)."""
    body, in_table = [], False
    for line in md.splitlines():
        if line.startswith("|"):
            cells = [c.strip() for c in line.strip("|").split("|")]
            if all(set(c) <= set("-:") for c in cells):
                continue
            tag = "th" if not in_table else "td"
            if not in_table:
                body.append("<table>")
                in_table = True
            body.append("<tr>" + "".join(f"<{tag}>{html.escape(c).replace('`', '')}</{tag}>" for c in cells) + "</tr>")
            continue
        if in_table:
            body.append("</table>")
            in_table = False
        if line.startswith("!["):
            src = line[line.index("(") + 1:line.rindex(")")]
            body.append(f'<p><img src="{html.escape(src)}" alt="{html.escape(src)}"></p>')
        elif line.startswith("#"):
            level = len(line) - len(line.lstrip("#"))
            body.append(f"<h{level}>{html.escape(line.lstrip('#').strip())}</h{level}>")
        elif line.strip():
            body.append(f"<p>{html.escape(line).replace('`', '')}</p>")
    if in_table:
        body.append("</table>")
    style = ("body{font-family:sans-serif;max-width:1000px;margin:2em auto;padding:0 1em}"
             "table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #ccc;padding:3px 8px;"
             "font-size:90%}th{background:#eee}img{max-width:100%}")
    return (f"<!DOCTYPE html>\n<html><head><meta charset=\"utf-8\"><title>{html.escape(title)}</title>"
            f"<style>{style}</style></head><body>\n" + "\n".join(body) + "\n</body></html>\n")
