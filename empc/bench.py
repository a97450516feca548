"""``empc bench``: what one sample of the generated controller costs.

Figures, all from one run:

* **Host time** — a C timing loop (``-O3``, as the target, ``clock_gettime(CLOCK_MONOTONIC)`` around every
  call) replays readings recorded from closed-loop runs of the compiled controller
  (:func:`record_scenarios`) through ``<name>_step``.
* **Cortex-M4F instructions** — the controller and ``c_runtime`` cross-compiled with the M4F
  flags, linked into a bare-metal harness for qemu's ``mps2-an386`` (start-up, vector table,
  linker script, semihosting) and run under ``qemu-system-arm -singlestep -d exec,nochain``:
  qemu logs one line per executed instruction, streamed into :func:`count_instructions`
  (never to disk), which splits the stream at the harness's ``bench_mark()`` calls and keeps
  the instructions outside the harness. Driven by the recorded readings and, directly, by the
  parameters that reach each tree's deepest leaves (:func:`deepest_thetas`).
* **Cycle estimate** — every executed instruction is classified from the ELF's disassembly
  and priced with ARM's published Cortex-M4 timings (:data:`CYCLE_MODEL`), giving a
  ``[low, high]`` range per call.
* **Memory** — ``arm-none-eabi-size`` of the controller objects, the caller-owned state,
  and the stack: worst call chain from ``-fstack-usage`` and the disassembly's call graph
  (:func:`static_stack`), cross-checked by the painted-stack high-water mark on the target.
* **DAQP** — DAQP's C sources (from its PyPI source distribution, fetched at benchmark
  time and cached) solving the same condensed QP online at the same θ as the law (recorded,
  those that reach the deepest leaves, and the Chebyshev centre of every critical region,
  :func:`region_centres`), on the host
  and on the M4F, with the same figures.

:func:`run_bench` returns the JSON document; :func:`add_parser` adds the CLI command.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import os
import re
import shutil
import subprocess
import sys
import tarfile
import tempfile
import threading
import time
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

__all__ = ["BenchError", "Tools", "find_tools", "CYCLE_MODEL", "M4_FLAGS", "Recording",
           "record_scenarios", "leaf_paths", "deepest_thetas", "measure_target", "classify", "count_instructions", "Disassembly",
           "static_stack", "fetch_daqp", "run_bench", "add_parser", "format_table"]

M4_FLAGS = ("-mcpu=cortex-m4", "-mthumb", "-mfpu=fpv4-sp-d16", "-mfloat-abi=hard")
STRICT_FLAGS = ("-std=c99", "-Wall", "-Wextra", "-Wpedantic", "-Werror")
# -fno-tree-loop-distribute-patterns: GCC would turn the runtime's short copy and zeroing
# loops (a few floats) into calls to newlib-nano's byte-wise memmove/memset, several times
# slower than the loop itself; the CMake toolchain file sets the same flag
TARGET_OPT = ("-O3", "-ffunction-sections", "-fdata-sections", "-fno-tree-loop-distribute-patterns")
DAQP_VERSION = "0.11.0"
#: at most this many critical-region centres are driven per phase (evenly spread over the
#: solver's region order) so a large partition does not make the qemu run long
MAX_REGION_CENTRES = 1000
HARNESS_PREFIX = "bench_harness_"
QEMU_MACHINE = "mps2-an386"


class BenchError(RuntimeError):
    """A benchmark step failed (tool missing, compile error, qemu fault, bad input)."""


# ----------------------------------------------------------------------------- tools

@dataclass(frozen=True)
class Tools:
    """Paths of the programs the benchmark runs."""

    cc: str
    arm_gcc: str
    arm_objdump: str
    arm_nm: str
    arm_size: str
    qemu: str


def find_tools() -> Tools:
    """Locate the host compiler, the GNU Arm toolchain and qemu; raise naming what is missing."""
    names = {"cc": os.environ.get("CC", "gcc"), "arm_gcc": "arm-none-eabi-gcc",
             "arm_objdump": "arm-none-eabi-objdump", "arm_nm": "arm-none-eabi-nm",
             "arm_size": "arm-none-eabi-size", "qemu": "qemu-system-arm"}
    found, missing = {}, []
    for key, prog in names.items():
        path = shutil.which(prog)
        if path is None:
            missing.append(prog)
        found[key] = path
    if missing:
        raise BenchError(f"empc bench needs {', '.join(missing)} on PATH (Debian: gcc, gcc-arm-none-eabi, "
                         "libnewlib-arm-none-eabi, qemu-system-arm)")
    return Tools(**found)


def _run(cmd, what: str, log: list | None = None, **kw) -> subprocess.CompletedProcess:
    cmd = [str(c) for c in cmd]
    if log is not None:
        log.append(" ".join(cmd))
    p = subprocess.run(cmd, capture_output=True, text=True, **kw)
    if p.returncode != 0:
        raise BenchError(f"{what} failed (exit {p.returncode}): {' '.join(cmd[:6])} ...\n{p.stderr[-4000:]}")
    return p


def harness_sources() -> dict[str, str]:
    """The harness files shipped with the package: ``{name without prefix: text}``."""
    out = {}
    for entry in resources.files("empc").joinpath("data").iterdir():
        if entry.name.startswith(HARNESS_PREFIX):
            out[entry.name[len(HARNESS_PREFIX):]] = entry.read_text()
    if "startup.c" not in out:
        raise BenchError("package data: the bench harness files (empc/data/bench_harness_*) are missing")
    return out


# ----------------------------------------------------------------------------- scenarios

@dataclass(frozen=True)
class Recording:
    """One closed-loop run of the compiled controller.

    Attributes
    ----------
    name, description : str
    y : (N, ny) float32 array
        The readings the controller received each sample (``Trajectory.y_meas``).
    u : (N, nu) float32 array
        Its outputs.
    phase, law_index, status : (N,) int arrays
    theta : (N, max_p) float32 array
        The parameter vector the law was evaluated at (NaN-padded past the phase's size).
    """

    name: str
    description: str
    y: np.ndarray
    u: np.ndarray
    phase: np.ndarray
    law_index: np.ndarray
    status: np.ndarray
    theta: np.ndarray


class _Recorder:
    """Wraps a :class:`empc.cosim.CController` and keeps what each step saw and did."""

    def __init__(self, ctl, p_of_phase):
        self.ctl, self.p_of_phase = ctl, p_of_phase
        self.rows = []

    def reset(self):
        self.ctl.reset()
        self.rows = []

    def step(self, sample):
        u = self.ctl.step(sample)
        ph = self.ctl.phase
        th = np.full(max(self.p_of_phase), np.nan, dtype=np.float32)
        p = self.p_of_phase[ph]
        th[:p] = self.ctl.ffi.unpack(self.ctl._state.ctl.theta, p)
        self.rows.append((np.asarray(sample.y, np.float32), np.asarray(u, np.float32), ph,
                          self.ctl.law_index, self.ctl.status, th))
        return u

    def info(self):
        return self.ctl.info()


def scenario_list(cfg, quick: bool):
    """``(name, description, params, operator, sensor, seed, t_final)`` of the recorded runs."""
    t_final = 0.09 if quick else 0.2
    seeds = (1,) if quick else (1, 2, 3, 4)
    out = [("nominal", "slack then stiff operator, delayed readings without noise", cfg.params,
            "slack_then_stiff", cfg.sensor.noiseless(), 0, t_final)]
    out += [(f"noisy_seed{s}", f"slack then stiff operator, config sensor noise, seed {s}", cfg.params,
             "slack_then_stiff", cfg.sensor, s, t_final) for s in seeds]
    if cfg.model == "nutrunner":
        out.append(("soft_joint_kj11", "soft joint k_j = 11 Nm/rad, noisy readings",
                    cfg.params.with_values({"k_j": 11.0}, field="bench soft joint"),
                    "slack_then_stiff", cfg.sensor, 7, t_final))
        out.append(("stiff_operator", "stiff operator from the start, noisy readings", cfg.params,
                    "stiff", cfg.sensor, 8, t_final))
    return out


def record_scenarios(cfg, res, ctl, quick: bool = False) -> list[Recording]:
    """Run the compiled controller ``ctl`` in closed loop on each bench scenario."""
    from .sim import simulate

    if cfg.model != "nutrunner":
        raise BenchError(f"plant.model = {cfg.model!r}: empc bench records scenarios of the nutrunner "
                         "plant only")
    from .models import nutrunner as nr

    p_of_phase = [len(d.cmpc.theta_names) for d in res.designs]
    rec = _Recorder(ctl, p_of_phase)
    out = []
    for name, desc, params, operator, sensor, seed, t_final in scenario_list(cfg, quick):
        tr = simulate(nr.build_plant(params, operator), rec, t_final, cfg.Ts, sensor, h=cfg.h, seed=seed)
        y, u, ph, law, st, th = (np.array(c) for c in zip(*rec.rows))
        if y.shape != tr.y_meas.shape or not np.allclose(y, tr.y_meas, rtol=1e-6, atol=1e-5):
            raise BenchError(f"scenario {name}: recorded readings differ from Trajectory.y_meas")
        out.append(Recording(name, desc, y.astype(np.float32), u.astype(np.float32), ph.astype(int),
                             law.astype(int), st.astype(int), th.astype(np.float32)))
    return out


def leaf_paths(tree) -> list[tuple[int, list[tuple[int, bool]]]]:
    """Every leaf of ``tree`` as ``(node, [(plane, went_left), ...])`` from the root."""
    out, stack = [], [(0, [])]
    while stack:
        node, path = stack.pop()
        jump = int(tree.node_jump[node])
        if jump == 0:
            out.append((node, path))
            continue
        h = int(tree.node_index[node])
        stack.append((node + jump, path + [(h, True)]))
        stack.append((node + jump + 1, path + [(h, False)]))
    return out


def deepest_thetas(tree, k: int, recorded: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    r"""Parameters that reach the ``k`` deepest leaves of ``tree`` (as float32, as the C sees them).

    For each leaf, deepest first, an LP finds the Chebyshev centre of its cell — the box
    intersected with the half-spaces along its path (left: :math:`a^\top\theta \le b`,
    right: :math:`a^\top\theta > b`); leaves whose cell is empty or thinner than float32
    resolution are skipped, and every kept point is checked with ``tree.depth_of``. Rows
    of ``recorded`` are added as candidates too. Returns ``(theta (k, p), depth (k,))``.
    """
    from scipy.optimize import linprog

    lo, hi = np.asarray(tree.theta_min, float), np.asarray(tree.theta_max, float)
    p = lo.size
    span = np.maximum(hi - lo, 1e-12)
    leaves = sorted(leaf_paths(tree), key=lambda lp: -len(lp[1]))
    thetas, depths = [], []
    for node, path in leaves:
        if len(thetas) >= k:
            break
        if not path:
            thetas.append(((lo + hi) / 2).astype(np.float32))
            depths.append(0)
            continue
        # scaled coordinates s = (θ - lo) / span in [0, 1]; variables [s, r], maximise r
        A, b = [], []
        for h, left in path:
            a, c = tree.planes[h, :-1] * span, tree.planes[h, -1] - tree.planes[h, :-1] @ lo
            sgn = 1.0 if left else -1.0
            A.append(np.append(sgn * a, np.linalg.norm(a)))
            b.append(sgn * c)
        for j in range(p):
            e = np.zeros(p + 1)
            e[j], e[p] = 1.0, 1.0
            A.append(e.copy())
            b.append(1.0)
            e[j] = -1.0
            A.append(e)
            b.append(0.0)
        res = linprog(np.append(np.zeros(p), -1.0), A_ub=np.array(A), b_ub=np.array(b),
                      bounds=[(None, None)] * p + [(0, 1)], method="highs")
        if res.status != 0 or res.x[-1] < 1e-6:
            continue
        th = (lo + span * res.x[:p]).astype(np.float32)
        d = int(tree.depth_of(th.astype(float))[0])
        if d == len(path):
            thetas.append(th)
            depths.append(d)
    if recorded is not None and recorded.size:
        rec = np.clip(recorded.astype(float), lo, hi).astype(np.float32)
        dr = tree.depth_of(rec.astype(float))
        i = int(np.argmax(dr))
        thetas.append(rec[i])
        depths.append(int(dr[i]))
    if not thetas:
        raise BenchError("worst-case path: no leaf of the tree has a non-empty cell")
    return np.array(thetas, np.float32), np.array(depths, int)


def region_centres(design, limit: int | None = None) -> np.ndarray:
    r"""Chebyshev centre of every critical region of ``design.solution`` (physical θ, float32).

    The solver stores each region's centre (``CriticalRegion.center``, scaled θ) and radius;
    the centre times ``theta_scale`` is the physical θ. Every region's optimal active set is
    then exercised once: an online active-set solver's work grows with the active set, so
    these points probe its worst case as the deepest leaves probe the tree's. Regions with a
    radius of at most 1e-9 (normalised units) are skipped; with ``limit``, at most that many
    regions, evenly spread over the solver's order.
    """
    regs = list(design.solution.regions)
    if limit is not None and len(regs) > limit:
        regs = [regs[i] for i in np.linspace(0, len(regs) - 1, limit).astype(int)]
    out = [np.asarray(r.center, float) * design.cmpc.theta_scale for r in regs if r.radius > 1e-9]
    return np.array(out, np.float32).reshape(-1, len(design.cmpc.theta_names))


# ----------------------------------------------------------------------------- C tables

def _c_floats(a) -> str:
    vals = [float(v) for v in np.asarray(a, np.float32).ravel()]
    if not vals:
        return "0.0f"
    parts = []
    for v in vals:
        if not math.isfinite(v):
            raise BenchError(f"non-finite value {v!r} in a benchmark table")
        parts.append(f"{float.hex(v)}f" if v != 0 else "0.0f")
    return ",\n    ".join(", ".join(parts[i:i + 6]) for i in range(0, len(parts), 6))


def _write_ctl_tables(dst: Path, name: str, ny: int, nu: int, recs, law_sets) -> None:
    """bench_config.h and bench_data.c for the controller harnesses (host and target)."""
    n_samples = sum(r.y.shape[0] for r in recs)
    out_words = n_samples * (nu + 2) + sum(th.shape[0] * (n_out + 2) for _, th, n_out, _ in law_sets)
    max_out = max([n_out for _, _, n_out, _ in law_sets] + [1])
    laws_h = "".join(f'#include "{fn.rsplit("_step_f32", 1)[0]}.h"\n' for fn, *_ in law_sets
                     if fn.endswith("_step_f32"))
    (dst / "bench_config.h").write_text(
        "/* written by empc bench */\n#ifndef BENCH_CONFIG_H\n#define BENCH_CONFIG_H\n"
        f'#include <stdint.h>\n#include "{name}.h"\n{laws_h}'
        f"#define BENCH_STATE_T {name}_state_t\n#define BENCH_MEAS_T {name}_meas_t\n"
        f"#define BENCH_OUT_T {name}_out_t\n#define BENCH_INIT {name}_init\n#define BENCH_STEP {name}_step\n"
        f"#define BENCH_NY {ny}u\n#define BENCH_NU {nu}u\n#define BENCH_N_SAMPLES {n_samples}u\n"
        f"#define BENCH_LAW_MAX_OUT {max_out}u\n"
        "typedef empc_status_t (*bench_law_fn_t)(const float32_t *, float32_t *, uint16_t *);\n"
        "extern const uint32_t bench_n_runs;\nextern const uint32_t bench_run_len[];\n"
        "extern const float bench_y[];\nextern const uint32_t bench_n_law_sets;\n"
        "extern const bench_law_fn_t bench_law_fn[];\nextern const uint32_t bench_law_n_theta[];\n"
        "extern const uint32_t bench_law_p[];\nextern const uint32_t bench_law_n_out[];\n"
        "extern const float *const bench_law_theta[];\n"
        f"extern uint32_t bench_out[{max(out_words, 1)}];\n#endif\n")
    y = np.vstack([r.y for r in recs])
    n_sets = len(law_sets)
    body = ["/* written by empc bench: recorded readings and worst-case parameters */",
            '#include "bench_config.h"',
            f"const uint32_t bench_n_runs = {len(recs)}u;",
            f"const uint32_t bench_run_len[{len(recs)}] = {{ {', '.join(f'{r.y.shape[0]}u' for r in recs)} }};",
            f"const float bench_y[{y.size}] = {{\n    {_c_floats(y)}\n}};",
            f"const uint32_t bench_n_law_sets = {n_sets}u;"]
    for i, (_, th, _, _) in enumerate(law_sets):
        body.append(f"static const float bench_theta_{i}[{max(th.size, 1)}] = {{\n    {_c_floats(th)}\n}};")
    for fn, _, _, ph_i in law_sets:
        if fn.startswith("bench_phase_law_"):
            body.append(f"static empc_status_t {fn}(const float32_t *t, float32_t *u, uint16_t *li)\n"
                        f"{{\n    return {name}_phase_law({ph_i}u, t, u, li);\n}}")
    if n_sets:
        body += [f"const bench_law_fn_t bench_law_fn[{n_sets}] = {{ {', '.join(fn for fn, *_ in law_sets)} }};",
                 f"const uint32_t bench_law_n_theta[{n_sets}] = {{ {', '.join(f'{th.shape[0]}u' for _, th, _, _ in law_sets)} }};",
                 f"const uint32_t bench_law_p[{n_sets}] = {{ {', '.join(f'{th.shape[1]}u' for _, th, _, _ in law_sets)} }};",
                 f"const uint32_t bench_law_n_out[{n_sets}] = {{ {', '.join(f'{n}u' for _, _, n, _ in law_sets)} }};",
                 f"const float *const bench_law_theta[{n_sets}] = {{ {', '.join(f'bench_theta_{i}' for i in range(n_sets))} }};"]
    else:
        body += ["const bench_law_fn_t bench_law_fn[1] = { 0 };", "const uint32_t bench_law_n_theta[1] = { 0u };",
                 "const uint32_t bench_law_p[1] = { 0u };", "const uint32_t bench_law_n_out[1] = { 0u };",
                 "const float *const bench_law_theta[1] = { 0 };"]
    body.append(f"uint32_t bench_out[{max(out_words, 1)}];")
    (dst / "bench_data.c").write_text("\n".join(body) + "\n")


def _write_daqp_tables(dst: Path, cmpc, theta_phys: np.ndarray, cold: np.ndarray | None = None) -> None:
    """daqp_data.h: the condensed QP with the parameter scaling folded into F and B, the θ
    to solve it at and, per θ, whether DAQP starts cold (working set cleared) or warm."""
    q = cmpc.mpqp
    inv = 1.0 / np.asarray(cmpc.theta_scale, float)
    F = np.asarray(q.F, float) * inv[None, :]
    B = np.asarray(q.B, float) * inv[None, :]
    n, m, p = q.H.shape[0], q.A.shape[0], F.shape[1]
    tabs = {"H": q.H, "A": q.A, "f": q.f, "b": q.b, "F": F, "B": B,
            "theta_min": cmpc.theta_min_phys, "theta_max": cmpc.theta_max_phys, "theta": theta_phys}
    lines = ["/* written by empc bench: the condensed QP solved online by DAQP */",
             "#ifndef DAQP_DATA_H", "#define DAQP_DATA_H",
             f"#define BENCH_QP_N {n}", f"#define BENCH_QP_M {m}", f"#define BENCH_QP_P {p}",
             f"#define BENCH_QP_N_THETA {theta_phys.shape[0]}u"]
    for key, a in tabs.items():
        a = np.asarray(a, float)
        lines.append(f"static const float bench_qp_{key}[{max(a.size, 1)}] = {{\n    {_c_floats(a)}\n}};")
    c = np.zeros(theta_phys.shape[0], np.uint8) if cold is None else np.asarray(cold, np.uint8)
    lines.append(f"static const unsigned char bench_qp_cold[{max(c.size, 1)}] = {{ "
                 f"{', '.join(str(int(v)) for v in c) or '0'} }};")
    lines.append("#endif")
    (dst / "daqp_data.h").write_text("\n".join(lines) + "\n")


# ----------------------------------------------------------------------------- disassembly and cycles

#: ARM Cortex-M4 Technical Reference Manual (r0p1, table 3-1 "Cortex-M4 instruction set
#: summary") and the FPU chapter (table 7-1), zero wait-state memory. Entries are
#: ``(low, high)`` cycles; P (pipeline refill after a taken branch) is 1 to 3.
CYCLE_MODEL = {
    "alu": (1, 1),          # data processing, moves, shifts, compares, extends, bit-field
    "mul": (1, 1),          # MUL, MLA, MLS, (S|U)MULL, (S|U)MLAL, DSP multiplies
    "div": (2, 12),         # SDIV, UDIV (early termination)
    "ls": (2, 2),           # LDR*/STR* single: 2; a load/store right after another: 1
    "ls_pipelined": (1, 2),
    "ls_literal": (2, 3),   # PC-relative literal load: may contend with the fetch
    "lsd": (3, 3),          # LDRD, STRD: 1 + N, N = 2
    "lsm": (1, 1),          # LDM/STM/PUSH/POP: 1 + N (N added per register)
    "branch_taken": (2, 4),  # B, BL, BX, BLX, CBZ/CBNZ taken: 1 + P
    "branch_not_taken": (1, 1),
    "table_branch": (3, 5),  # TBB, TBH: 2 + P
    "it": (0, 1),           # IT is usually folded into the previous instruction
    "vfp": (1, 1),          # VADD/VSUB/VMUL/VNMUL/VABS/VNEG/VCVT/VCMP/VMOV/VMRS (.F32)
    "vmov2": (2, 2),        # VMOV of two core registers
    "vmac": (3, 3),         # VMLA/VMLS/VNMLA/VNMLS/VFMA/VFMS/VFNMA/VFNMS
    "vdiv": (14, 14),       # VDIV, VSQRT
    "vls": (2, 2),          # VLDR, VSTR
    "vlsm": (1, 1),         # VLDM/VSTM/VPUSH/VPOP: 1 + N (N added per single register)
    "other": (1, 2),        # anything else (barriers, hints)
}

_CONDS = ("eq", "ne", "cs", "hs", "cc", "lo", "mi", "pl", "vs", "vc", "hi", "ls", "ge", "lt", "gt", "le", "al")
_ALU = {"add", "adc", "sub", "sbc", "rsb", "and", "orr", "orn", "eor", "bic", "mov", "mvn", "cmp", "cmn",
        "tst", "teq", "lsl", "lsr", "asr", "ror", "rrx", "movw", "movt", "adr", "addw", "subw", "neg",
        "sxtb", "sxth", "uxtb", "uxth", "sxtab", "sxtah", "uxtab", "uxtah", "ubfx", "sbfx", "bfi", "bfc",
        "clz", "rbit", "rev", "rev16", "revsh", "ssat", "usat", "nop", "cpy", "qadd", "qsub", "qdadd",
        "qdsub", "sel", "uadd8", "usub8", "sadd8", "ssub8", "uqadd8", "uqsub8", "shadd8", "uhadd8",
        "sadd16", "ssub16", "uadd16", "usub16", "pkhbt", "pkhtb", "mrs", "msr", "cpsid", "cpsie"}
_MUL = {"mul", "mla", "mls", "smull", "umull", "smlal", "umlal", "smulbb", "smulbt", "smultb", "smultt",
        "smlabb", "smlabt", "smlatb", "smlatt", "smulwb", "smulwt", "smlawb", "smlawt", "smmul", "smmla",
        "smmls", "smlad", "smlsd", "smuad", "smusd", "smlald", "smlsld", "umaal", "smmulr", "smmlar"}
_LS = {"ldr", "ldrb", "ldrh", "ldrsb", "ldrsh", "str", "strb", "strh", "ldrex", "strex", "ldrt", "strt",
       "ldrbt", "strbt", "ldrht", "strht", "ldrsbt", "ldrsht", "ldrexb", "ldrexh", "strexb", "strexh", "pld"}
_LSM = {"ldm", "ldmia", "ldmdb", "ldmfd", "stm", "stmia", "stmdb", "stmfd", "stmea", "push", "pop"}
_BR = {"b", "bl", "bx", "blx", "cbz", "cbnz"}
_VFP = {"vadd", "vsub", "vmul", "vnmul", "vabs", "vneg", "vcvt", "vcvtr", "vcvtb", "vcvtt", "vcmp", "vcmpe",
        "vmov", "vmrs", "vmsr", "vsel", "vmaxnm", "vminnm"}
_VMAC = {"vmla", "vmls", "vnmla", "vnmls", "vfma", "vfms", "vfnma", "vfnms"}
_V_ALL = _VFP | _VMAC | {"vdiv", "vsqrt", "vldr", "vstr", "vldm", "vldmia", "vldmdb", "vstm", "vstmia",
                         "vstmdb", "vpush", "vpop"}

KIND_CODES = {k: i for i, k in enumerate(("alu", "mul", "div", "ls", "ls_literal", "lsd", "lsm", "branch",
                                          "table_branch", "it", "vfp", "vmov2", "vmac", "vdiv", "vls", "vlsm",
                                          "other", "data"))}


def _reglist_count(ops: str) -> int:
    m = re.search(r"\{([^}]*)\}", ops)
    if not m:
        return 1
    n = 0
    for part in m.group(1).split(","):
        part = part.strip()
        r = re.fullmatch(r"([rsd])(\d+)-[rsd](\d+)", part)
        if r:
            k = int(r.group(3)) - int(r.group(2)) + 1
            n += 2 * k if r.group(1) == "d" else k
        elif part:
            n += 2 if part.startswith("d") and part[1:].isdigit() else 1
    return n


def _base(mnem: str, table) -> str | None:
    """Mnemonic without width suffix, condition and flag-setting 's' (if it is in ``table``)."""
    m = mnem.split(".")[0]
    cands = [m]
    if m.endswith("s"):
        cands.append(m[:-1])
    for c in _CONDS:
        if m.endswith(c):
            cands.append(m[:-2])
            if m[:-2].endswith("s"):
                cands.append(m[:-3])
    for c in cands:
        if c in table:
            return c
    return None


def classify(mnem: str, ops: str) -> tuple[str, int, int, bool]:
    """``(kind, extra_low, extra_high, writes_pc)`` of one instruction (see :data:`CYCLE_MODEL`)."""
    mn = mnem.lower()
    if mn.startswith(".") or mn in ("", "udf"):
        return "data", 0, 0, False
    if mn.startswith("v"):
        b = _base(mn.split(".")[0], _V_ALL) or mn.split(".")[0]
        if b in _VMAC:
            return "vmac", 0, 0, False
        if b in ("vdiv", "vsqrt"):
            return "vdiv", 0, 0, False
        if b in ("vldr", "vstr"):
            return "vls", 0, 0, False
        if b in ("vldm", "vldmia", "vldmdb", "vstm", "vstmia", "vstmdb", "vpush", "vpop"):
            n = _reglist_count(ops)
            return "vlsm", n, n, False
        if b == "vmov" and len([o for o in ops.split(",") if re.match(r"\s*(r\d|ip|lr|sp|fp|sl)", o)]) >= 2:
            return "vmov2", 0, 0, False
        return ("vfp" if b in _VFP else "other"), 0, 0, False
    if mn.startswith("it") and set(mn[2:]) <= {"t", "e"} and len(mn) <= 5:
        return "it", 0, 0, False
    if mn.split(".")[0] in ("tbb", "tbh"):
        return "table_branch", 0, 0, True
    m0 = mn.split(".")[0]
    if m0 in _BR or (m0[-2:] in _CONDS and m0[:-2] in ("b", "bl", "bx", "blx")):
        return "branch", 0, 0, True
    b = _base(mn, _LSM)
    if b is not None:
        n = _reglist_count(ops)
        pc = "pc" in ops.split("}")[0]
        return "lsm", n, n, pc
    b = _base(mn, {"ldrd", "strd"})
    if b is not None:
        return "lsd", 0, 0, False
    b = _base(mn, _LS)
    if b is not None:
        writes_pc = ops.strip().startswith("pc")
        if "[pc" in ops.replace(" ", ""):
            return "ls_literal", 0, 0, writes_pc
        return "ls", 0, 0, writes_pc
    b = _base(mn, _MUL)
    if b is not None:
        return "mul", 0, 0, False
    b = _base(mn, {"sdiv", "udiv"})
    if b is not None:
        return "div", 0, 0, False
    b = _base(mn, _ALU)
    if b is not None:
        return "alu", 0, 0, ops.strip().startswith("pc")
    return "other", 0, 0, False


@dataclass
class Disassembly:
    """Every instruction of an ELF: address, size, function, kind and cycle extras."""

    addr: np.ndarray
    size: np.ndarray
    func: np.ndarray     # index into ``funcs``
    kind: np.ndarray     # KIND_CODES
    extra_lo: np.ndarray
    extra_hi: np.ndarray
    writes_pc: np.ndarray
    funcs: list
    func_start: dict
    calls: dict          # function -> set of direct callees
    indirect: set        # functions that make an indirect call
    prologue_bytes: dict  # function -> bytes its push / vpush / sub sp make (first 8 instructions)

    @classmethod
    def of(cls, elf: Path, tools: Tools, log=None) -> "Disassembly":
        text = _run([tools.arm_objdump, "-d", str(elf)], "arm-none-eabi-objdump", log).stdout
        addr, size, func, kind, elo, ehi, wpc = [], [], [], [], [], [], []
        funcs, fidx, start, calls, indirect = [], {}, {}, {}, set()
        cur = -1
        prologue, n_in = {}, 0
        head = re.compile(r"^([0-9a-f]+) <([^>]+)>:$")
        line_re = re.compile(r"^\s*([0-9a-f]+):\t([0-9a-f ]+?)\s*\t([^\t]+)(?:\t(.*))?$")
        for line in text.splitlines():
            m = head.match(line)
            if m:
                name = m.group(2)
                fidx[name] = cur = len(funcs)
                funcs.append(name)
                start[int(m.group(1), 16)] = name
                calls.setdefault(name, set())
                prologue[name], n_in = 0, 0
                continue
            m = line_re.match(line)
            if not m or cur < 0:
                continue
            raw = m.group(2).replace(" ", "")
            mnem, ops = m.group(3).strip(), (m.group(4) or "").split(";")[0].split("@")[0]
            k, lo, hi, pc = classify(mnem, ops)
            addr.append(int(m.group(1), 16))
            size.append(len(raw) // 2)
            func.append(cur)
            kind.append(KIND_CODES[k])
            elo.append(lo)
            ehi.append(hi)
            wpc.append(pc)
            name = funcs[cur]
            n_in += 1
            if n_in <= 8:
                base0 = mnem.split(".")[0]
                if base0 in ("push", "vpush") or (base0 == "stmdb" and ops.startswith("sp!")):
                    prologue[name] += 4 * _reglist_count(ops)
                elif base0 in ("sub", "subw") and ops.replace(" ", "").startswith("sp,sp,#"):
                    prologue[name] += int(ops.split("#")[1], 0)
                elif base0 == "sub" and ops.replace(" ", "").startswith("sp,#"):
                    prologue[name] += int(ops.split("#")[1], 0)
            tgt = re.search(r"<([^>+]+)>", m.group(4) or "")
            base = mnem.split(".")[0]
            if k == "branch" and tgt and tgt.group(1) != name:
                calls[name].add(tgt.group(1))       # a call, or a tail call (b.w)
            if k == "branch" and not tgt and base.startswith("blx"):
                indirect.add(name)
            if k == "branch" and not tgt and base.startswith("bx") and "lr" not in ops:
                indirect.add(name)                  # indirect tail call
        order = np.argsort(np.array(addr, dtype=np.int64), kind="stable")
        arr = lambda v, dt: np.asarray(v, dtype=dt)[order]  # noqa: E731
        return cls(arr(addr, np.int64), arr(size, np.int64), arr(func, np.int64), arr(kind, np.int64),
                   arr(elo, np.int64), arr(ehi, np.int64), arr(wpc, bool), funcs, start, calls, indirect, prologue)

    def index_of(self, pcs: np.ndarray) -> np.ndarray:
        i = np.searchsorted(self.addr, pcs)
        i = np.clip(i, 0, self.addr.size - 1)
        bad = self.addr[i] != pcs
        if bad.any():
            raise BenchError(f"executed address {int(pcs[bad][0]):#x} is not an instruction of the ELF")
        return i


def cycles_of(dis: Disassembly, idx: np.ndarray, next_pc: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per executed instruction ``(low, high)`` cycles by :data:`CYCLE_MODEL`."""
    kinds = {v: k for k, v in KIND_CODES.items()}
    kind = dis.kind[idx]
    lo = np.zeros(idx.size, np.int64)
    hi = np.zeros(idx.size, np.int64)
    for code, name in kinds.items():
        sel = kind == code
        if not sel.any() or name in ("branch", "data"):
            continue
        a, b = CYCLE_MODEL.get(name, CYCLE_MODEL["other"])
        lo[sel], hi[sel] = a, b
    # a load/store single right after another pipelines its address phase
    ls = (kind == KIND_CODES["ls"])
    prev_ls = np.zeros_like(ls)
    prev_ls[1:] = np.isin(kind[:-1], [KIND_CODES["ls"], KIND_CODES["ls_literal"]])
    lo[ls & prev_ls] = CYCLE_MODEL["ls_pipelined"][0]
    lo += dis.extra_lo[idx]
    hi += dis.extra_hi[idx]
    taken = next_pc != (dis.addr[idx] + dis.size[idx])
    br = kind == KIND_CODES["branch"]
    lo[br & taken], hi[br & taken] = CYCLE_MODEL["branch_taken"]
    lo[br & ~taken], hi[br & ~taken] = CYCLE_MODEL["branch_not_taken"]
    # an instruction that loads or writes the PC (POP {..., pc}, LDR pc, MOV pc) refills: + P
    wp = dis.writes_pc[idx] & ~br & (kind != KIND_CODES["table_branch"])
    lo[wp] += 1
    hi[wp] += 3
    return lo, hi


# ----------------------------------------------------------------------------- qemu counting

_TRACE = re.compile(rb"Trace \d+: 0x[0-9a-f]+ \[[0-9a-f]+/([0-9a-f]{8})/")
_HEXVAL = np.full(256, 0, np.int64)
for _i, _c in enumerate(b"0123456789abcdef"):
    _HEXVAL[_c] = _i


def _hex8(found: list[bytes]) -> np.ndarray:
    if not found:
        return np.zeros(0, np.int64)
    a = np.frombuffer(b"".join(found), np.uint8).reshape(-1, 8)
    return (_HEXVAL[a] * (16 ** np.arange(7, -1, -1, dtype=np.int64))).sum(axis=1)


def qemu_command(tools: Tools, elf: Path, console: Path) -> list[str]:
    """qemu: one log line per executed instruction (``-singlestep -d exec,nochain``) on stderr,
    the semihosting console into the file ``console``."""
    return [tools.qemu, "-M", QEMU_MACHINE, "-cpu", "cortex-m4", "-nographic", "-monitor", "none",
            "-serial", "none", "-chardev", f"file,id=empc_con,path={console}",
            "-semihosting-config", "enable=on,target=native,chardev=empc_con", "-singlestep",
            "-d", "exec,nochain", "-kernel", str(elf)]


def count_instructions(tools: Tools, elf: Path, timeout: float = 900.0, log=None) -> tuple[np.ndarray, str]:
    """Run ``elf`` under qemu, streaming its per-instruction log into a PC trace.

    Returns ``(pcs, console)``: the address of every executed instruction in order, and
    the semihosting console output. The log (≈70 bytes per instruction) is parsed from a
    pipe in chunks and never stored.
    """
    con = elf.with_suffix(".console.txt")
    if con.exists():
        con.unlink()
    cmd = qemu_command(tools, elf, con)
    if log is not None:
        log.append(" ".join(cmd) + " 2>&1 | <counter: PC of every 'Trace' line>")
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, stdin=subprocess.DEVNULL)
    chunks, tail = [], b""
    timer = threading.Timer(timeout, proc.kill)
    timer.start()
    try:
        while True:
            buf = proc.stderr.read(1 << 22)
            if not buf:
                break
            buf = tail + buf
            cut = buf.rfind(b"\n") + 1
            tail = buf[cut:]
            chunks.append(_hex8(_TRACE.findall(buf, 0, cut)).astype(np.uint32))
        rc = proc.wait()
    finally:
        timer.cancel()
    console = con.read_text(errors="replace") if con.exists() else ""
    if rc != 0 or "END" not in console:
        raise BenchError(f"qemu run of {elf.name} failed (exit {rc}); console: {console[-2000:]!r}")
    return (np.concatenate(chunks) if chunks else np.zeros(0, np.uint32)), console


def parse_console(console: str) -> tuple[np.ndarray, np.ndarray]:
    """``(stack words, OUT words)`` printed by a harness."""
    stack, words = None, []
    for line in console.splitlines():
        if line.startswith("STACK "):
            stack = np.array([int(w, 16) for w in line.split()[1:]], np.int64)
        elif line.startswith("OUT "):
            words += [int(w, 16) for w in line.split()[1:]]
    if stack is None:
        raise BenchError("harness printed no STACK line")
    return stack, np.array(words, np.uint32)


@dataclass(frozen=True)
class Segments:
    """Per measured call: instructions and cycle range, total and per category."""

    instructions: np.ndarray
    cycles_lo: np.ndarray
    cycles_hi: np.ndarray
    by_category: dict    # category -> (instructions, cycles_lo, cycles_hi) arrays


def split_segments(dis: Disassembly, pcs: np.ndarray, mark_addr: int, category_of_func: np.ndarray,
                   categories: tuple[str, ...], chunk: int = 1 << 21) -> Segments:
    """Cut the trace at every entry of ``bench_mark`` and sum what lies between, outside the harness.

    ``category_of_func[f]`` is the index into ``categories`` of function ``f``; category 0 is
    the harness (not counted). Instructions after the last mark are dropped. Works through
    the trace in chunks (each with one instruction of context either side, for the branch
    and load-pipelining rules) so memory stays proportional to ``chunk``.
    """
    marks = np.flatnonzero(pcs == mark_addr)
    if marks.size < 2:
        raise BenchError("fewer than two bench_mark() calls in the trace")
    n_seg, n_cat, N = marks.size - 1, len(categories), pcs.size
    ins = np.zeros((n_cat, n_seg + 2), np.int64)
    clo = np.zeros((n_cat, n_seg + 2), np.int64)
    chi = np.zeros((n_cat, n_seg + 2), np.int64)
    for a in range(0, N, chunk):
        b = min(a + chunk, N)
        a0, b1 = max(a - 1, 0), min(b + 1, N)
        win = pcs[a0:b1].astype(np.int64)
        idx = dis.index_of(win)
        nxt = np.append(win[1:], -1)
        lo, hi = cycles_of(dis, idx, nxt)
        inner = slice(a - a0, a - a0 + (b - a))
        lo, hi, idx = lo[inner], hi[inner], idx[inner]
        cat = category_of_func[dis.func[idx]]
        # segment of each instruction: 0 before the first mark, k + 1 between mark k and k + 1,
        # n_seg + 1 after the last mark
        seg = np.searchsorted(marks, np.arange(a, b), side="right")
        seg = np.minimum(seg, n_seg + 1)
        key = cat * (n_seg + 2) + seg
        size = n_cat * (n_seg + 2)
        ins += np.bincount(key, minlength=size).reshape(n_cat, n_seg + 2)
        clo += np.bincount(key, weights=lo, minlength=size).astype(np.int64).reshape(n_cat, n_seg + 2)
        chi += np.bincount(key, weights=hi, minlength=size).astype(np.int64).reshape(n_cat, n_seg + 2)
    sl = slice(1, n_seg + 1)
    by = {categories[c]: (ins[c, sl], clo[c, sl], chi[c, sl]) for c in range(1, n_cat)}
    return Segments(ins[1:, sl].sum(axis=0), clo[1:, sl].sum(axis=0), chi[1:, sl].sum(axis=0), by)


def split_init_calls(seg: Segments, run_lengths: list[int]) -> tuple[Segments, Segments]:
    """Separate the init calls from a controller trace: ``(the other calls, the inits)``.

    The controller harness measures ``<name>_init`` before each run as a call of its own, then
    the run's steps: init ``r`` is call ``r + sum(run_lengths[:r])``. Init runs once before a
    run, not in a sample, so it belongs to no sample's cost.
    """
    starts = np.cumsum([0, *run_lengths[:-1]]) + np.arange(len(run_lengths))
    keep = np.ones(seg.instructions.size, bool)
    keep[starts] = False

    def pick(mask):
        return Segments(seg.instructions[mask], seg.cycles_lo[mask], seg.cycles_hi[mask],
                        {c: tuple(a[mask] for a in v) for c, v in seg.by_category.items()})
    return pick(keep), pick(~keep)


def measure_target(tools: Tools, elf: Path, groups: dict, log=None):
    """Run ``elf`` under qemu and count every call between ``bench_mark()`` calls.

    ``groups`` maps a category name to the object files whose functions belong to it; the
    first group is the harness (never counted), functions in no group are ``"library"``.
    Returns ``(Segments, console, Disassembly, instructions logged)``.
    """
    dis = Disassembly.of(elf, tools, log)
    syms = [set().union(set(), *(_symbols_of(o, tools) for o in objs)) for objs in groups.values()]
    cats = (*groups, "library")
    cat_of_func = np.array([next((i for i, sy in enumerate(syms) if f in sy), len(syms)) for f in dis.funcs],
                           np.int64)
    marks = [a for a, f in dis.func_start.items() if f == "bench_mark"]
    if len(marks) != 1:
        raise BenchError(f"{elf.name}: expected one bench_mark function, found {len(marks)}")
    pcs, console = count_instructions(tools, elf, log=log)
    return split_segments(dis, pcs, marks[0], cat_of_func, cats), console, dis, int(pcs.size)


# ----------------------------------------------------------------------------- building

def _symbols_of(obj: Path, tools: Tools) -> set[str]:
    out = _run([tools.arm_nm, "--defined-only", str(obj)], "arm-none-eabi-nm").stdout
    return {ln.split()[-1] for ln in out.splitlines() if len(ln.split()) == 3 and ln.split()[1] in "tTwW"}


def _compile_arm(tools, sources, obj_dir: Path, includes, flags, log) -> list[Path]:
    objs = []
    for src in sources:
        obj = obj_dir / (Path(src).stem + ".o")
        _run([tools.arm_gcc, *M4_FLAGS, *flags, *[f"-I{i}" for i in includes], "-c", str(src), "-o", str(obj)],
             f"cross-compiling {Path(src).name}", log, cwd=obj_dir)
        objs.append(obj)
    return objs


def _link_arm(tools, objs, elf: Path, ld: Path, log) -> None:
    _run([tools.arm_gcc, *M4_FLAGS, "-nostartfiles", "--specs=nano.specs", f"-T{ld}", "-Wl,--gc-sections",
          *[str(o) for o in objs], "-lm", "-lc", "-lgcc", "-o", str(elf)], f"linking {elf.name}", log)


def _size(tools, objs, log=None) -> dict:
    out = _run([tools.arm_size, "-t", *[str(o) for o in objs]], "arm-none-eabi-size", log).stdout
    tot = out.strip().splitlines()[-1].split()
    text, data, bss = int(tot[0]), int(tot[1]), int(tot[2])
    return {"text": text, "data": data, "bss": bss, "flash": text + data, "ram": data + bss}


def _all_symbols(objs, tools) -> set[str]:
    names = set()
    for o in objs:
        out = _run([tools.arm_nm, "--defined-only", str(o)], "arm-none-eabi-nm").stdout
        names |= {ln.split()[-1] for ln in out.splitlines() if len(ln.split()) == 3}
    return names


def _linked_of(tools, elf: Path, symbols: set[str]) -> dict:
    """Bytes the linked ELF keeps of ``symbols`` (after --gc-sections): flash and RAM."""
    out = _run([tools.arm_nm, "-S", "--defined-only", str(elf)], "arm-none-eabi-nm").stdout
    flash = ram = 0
    for ln in out.splitlines():
        p = ln.split()
        if len(p) == 4 and p[3] in symbols:
            if p[2] in "tTrRwW":
                flash += int(p[1], 16)
            elif p[2] in "dD":
                flash += int(p[1], 16)
                ram += int(p[1], 16)
            elif p[2] in "bB":
                ram += int(p[1], 16)
    return {"flash": flash, "ram": ram}


def _linked_size(tools, elf: Path, symbols: set[str]) -> int:
    """Bytes of the linked symbols (code and read-only data) not in ``symbols``: what the C
    library and libgcc add (memcpy, sqrtf, malloc ...)."""
    out = _run([tools.arm_nm, "-S", "--defined-only", str(elf)], "arm-none-eabi-nm").stdout
    total = 0
    for ln in out.splitlines():
        p = ln.split()
        if len(p) == 4 and p[2] in "tTrRdDwW" and p[3] not in symbols:
            total += int(p[1], 16)
    return total


def static_stack(dis: Disassembly, su_files: list[Path], root: str, address_taken: set[str]) -> dict:
    """Worst stack depth of the call tree under ``root``.

    Each function's frame comes from GCC's ``-fstack-usage`` (``.su``); the call graph is the
    disassembly's direct ``bl``/``b`` targets, and an indirect call (``blx rN``) may call any
    function whose address the controller's tables take. Library functions without a
    ``.su`` (newlib's memcpy ...) get the frame their prologue makes (registers pushed,
    ``sub sp``). The worst chain is the maximum over
    paths of the sum of frames (a recursive cycle is an error).
    """
    frames, kinds = {}, {}
    for su in su_files:
        for ln in su.read_text().splitlines():
            parts = ln.split("\t")
            if len(parts) >= 3:
                fname = parts[0].rsplit(":", 1)[-1]
                frames[fname] = int(parts[1])
                kinds[fname] = parts[2]
    unknown, memo, chain_of = set(), {}, {}
    for f, b in dis.prologue_bytes.items():
        if f not in frames:
            frames[f] = b
            kinds[f] = "prologue"
            unknown.add(f)

    def depth(f, stack):
        if f in memo:
            return memo[f]
        if f in stack:
            raise BenchError(f"stack: recursion through {f} ({' -> '.join(stack)})")
        callees = set(dis.calls.get(f, ()))
        if f in dis.indirect:
            callees |= address_taken
        best, best_chain = 0, []
        for c in sorted(callees):
            d = depth(c, stack + (f,))
            if d > best:
                best, best_chain = d, chain_of[c]
        if f not in frames:
            raise BenchError(f"stack: no frame size for {f} (neither -fstack-usage nor a prologue)")
        memo[f] = frames.get(f, 0) + best
        chain_of[f] = [f] + best_chain
        return memo[f]

    total = depth(root, ())
    not_static = sorted(f for f in chain_of[root] if kinds.get(f) not in ("static", "prologue"))
    if not_static:
        raise BenchError(f"stack: dynamic frames in the worst chain: {not_static}")
    return {"bytes": total, "chain": chain_of[root],
            "frames": {f: frames.get(f) for f in chain_of[root]},
            "functions_without_su": sorted(unknown & set(chain_of[root]))}


def _address_taken(tools, objs) -> set[str]:
    """Functions referenced from data (function-pointer tables) in ``objs``."""
    out = set()
    for o in objs:
        txt = _run([tools.arm_objdump, "-r", str(o)], "arm-none-eabi-objdump -r").stdout
        section = None
        for ln in txt.splitlines():
            m = re.match(r"RELOCATION RECORDS FOR \[(.+)\]:", ln)
            if m:
                section = m.group(1)
                continue
            p = ln.split()
            sec = (section[len(".rel"):] if section.startswith(".rel.") else section) if section else ""
            if sec.startswith((".rodata", ".data")) \
                    and len(p) == 3 and p[1] == "R_ARM_ABS32":
                sym = p[2].split("+")[0]
                out.add(sym[len(".text."):] if sym.startswith(".text.") else sym)
    return out


# ----------------------------------------------------------------------------- DAQP

def fetch_daqp(cache_dir: Path | None = None, log=None) -> Path:
    """DAQP's C sources (``csrc``) from its PyPI source distribution, cached.

    Runs ``pip download daqp==VERSION --no-binary daqp --no-deps`` into the cache the first
    time (``EMPC_BENCH_CACHE``, default ``~/.cache/empc/bench``); raises :class:`BenchError` with pip's reason when that fails.
    """
    cache = Path(cache_dir or os.environ.get("EMPC_BENCH_CACHE") or
                 Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "empc" / "bench")
    cache.mkdir(parents=True, exist_ok=True)
    src = cache / f"daqp-{DAQP_VERSION}" / "csrc"
    if (src / "src" / "daqp.c").is_file():
        return src
    tarballs = sorted(cache.glob(f"daqp-{DAQP_VERSION}.tar.gz"))
    if not tarballs:
        # --no-binary daqp (not :all:): pip still prepares the sdist's metadata, and with
        # :all: it would first build setuptools and Cython from source as well (minutes)
        cmd = [sys.executable, "-m", "pip", "download", f"daqp=={DAQP_VERSION}", "--no-binary", "daqp",
               "--no-deps", "-d", str(cache)]
        if log is not None:
            log.append(" ".join(cmd))
        p = subprocess.run(cmd, capture_output=True, text=True)
        tarballs = sorted(cache.glob(f"daqp-{DAQP_VERSION}.tar.gz"))
        if p.returncode != 0 or not tarballs:
            raise BenchError(f"DAQP source distribution could not be fetched from PyPI "
                             f"(pip exit {p.returncode}): {(p.stderr or p.stdout)[-1500:]}")
    with tarfile.open(tarballs[0]) as tf:
        members = [m for m in tf.getmembers() if "/csrc/" in m.name and (m.isfile() or m.isdir())
                   and ".." not in m.name and not m.name.startswith("/")]
        tf.extractall(cache, members=members)
    if not (src / "src" / "daqp.c").is_file():
        raise BenchError(f"DAQP sdist {tarballs[0].name}: no csrc/src/daqp.c inside")
    return src


# ----------------------------------------------------------------------------- the benchmark

def _stats(a) -> dict:
    a = np.asarray(a, float)
    return {"median": float(np.median(a)), "max": float(np.max(a)), "min": float(np.min(a)), "n": int(a.size)}


def _host_build(tools, sources, includes, exe: Path, defines=(), strict=True, log=None):
    flags = ["-O3", *(STRICT_FLAGS if strict else ("-std=c99",))]
    _run([tools.cc, *flags, *defines, *[f"-I{i}" for i in includes], *[str(s) for s in sources], "-lm",
          "-o", str(exe)], f"host build of {exe.name}", log)


def _host_run(exe: Path, reps: int, log=None) -> tuple[int, np.ndarray, np.ndarray]:
    p = _run([str(exe), str(reps)], f"host run of {exe.name}", log)
    lines = p.stdout.strip().splitlines()
    timer = int(lines[0].split()[1])
    rows = [ln.split() for ln in lines[1:]]
    ns = np.array([[int(r[0]), int(r[1])] for r in rows], np.int64)
    words = np.array([[int(w, 16) for w in r[2:]] for r in rows], np.uint32)
    return timer, ns, words


def run_bench(cfg, clock_mhz: float = 168.0, quick: bool = False, workdir: Path | None = None,
              daqp_cache: Path | None = None, daqp_phase: str | None = None, progress=print) -> dict:
    """Run every measurement and return the JSON document (see the module docstring).

    Parameters
    ----------
    cfg : Config
    clock_mhz : float
        Target clock for the verdict: ``budget_fraction`` = worst-case cycle estimate ÷
        (clock × Ts).
    quick : bool
        Shorter runs, fewer worst-case points and DAQP parameters (for tests).
    workdir : path, optional
        Where builds and ELFs go (default: a new temporary folder, left in place).
    daqp_cache : path, optional
        Cache of DAQP's sdist (default ``EMPC_BENCH_CACHE`` or ``~/.cache/empc/bench``).
    daqp_phase : str, optional
        The phase whose condensed QP DAQP solves online (default: the phase whose explicit
        law has the most regions).
    """
    if not (isinstance(clock_mhz, (int, float)) and math.isfinite(clock_mhz) and clock_mhz > 0):
        raise ValueError(f"--clock-mhz: must be a positive number, got {clock_mhz!r}")
    from .build import build, controller_parts
    from .codegen.controller import controller_cdef
    from .cosim import build_c_controller
    from .mpc import solve_condensed

    if cfg.model != "nutrunner":
        raise ValueError(f"plant.model = {cfg.model!r}: empc bench records its closed-loop scenarios on the "
                         "nutrunner plant model only")
    t_start = time.perf_counter()
    tools = find_tools()
    cmds: list[str] = []
    root = Path(workdir) if workdir is not None else Path(tempfile.mkdtemp(prefix="empc_bench_"))
    root.mkdir(parents=True, exist_ok=True)
    daqp_src = fetch_daqp(daqp_cache, cmds)          # fail early on the network
    progress(f"building {cfg.name} ...")
    res = build(cfg, root / "ctl")
    ctl_dir = res.out_dir
    name, ny, nu = cfg.name, len(cfg.sensor.outputs), len(cfg.plant.input_names)
    phases, switches, initial = controller_parts(cfg, res.designs, res.trees, res.fixed)
    cdef = controller_cdef(name, phases, switches, res.observer, cfg.Ts, cfg.sensor.outputs,
                           cfg.plant.input_names, initial)
    ctl = build_c_controller(ctl_dir, cdef, name, ny, nu, workdir=root)
    progress("recording closed-loop scenarios ...")
    recs = record_scenarios(cfg, res, ctl, quick)

    # worst-case parameters per phase with a tree
    law_sets, law_meta = [], []
    for ph_i, (d, tree) in enumerate(zip(res.designs, res.trees)):
        p = len(d.cmpc.theta_names)
        rec_th = np.vstack([r.theta[r.phase == ph_i, :p] for r in recs])
        th, depth = deepest_thetas(tree, 4 if quick else 16, rec_th)
        n_deep = th.shape[0]
        if tree.stats.n_regions > 1:
            # and every critical region's centre (where DAQP is driven too)
            cen = region_centres(d, 20 if quick else MAX_REGION_CENTRES)
            th = np.vstack([th, cen])
        # float32 laws are driven directly; Q31 laws through the controller's float adapter
        # (the path the step takes), wrapped in bench_data.c
        q31_law = res.fixed is not None and res.fixed[ph_i] is not None
        fn = f"bench_phase_law_{ph_i}" if q31_law else f"{name}_{d.spec.name}_law_step_f32"
        law_sets.append((fn, th, tree.n_u, ph_i))
        law_meta.append({"phase": d.spec.name, "tree_depth": int(tree.stats.depth),
                         "depths_driven": [int(x) for x in depth],
                         "n_region_centres": int(th.shape[0] - n_deep)})

    # ---------------- host timing of the controller
    hdir = root / "host"
    hdir.mkdir()
    files = harness_sources()
    for fn, text in files.items():
        (hdir / fn).write_text(text)
    _write_ctl_tables(hdir, name, ny, nu, recs, law_sets)
    ctl_sources = sorted(ctl_dir.glob("*.c"))
    reps = 30 if quick else 200
    progress("host timing ...")
    exe = hdir / "bench_host_ctl"
    _host_build(tools, [*ctl_sources, hdir / "bench_data.c", hdir / "host_main.c"], [ctl_dir, hdir], exe, log=cmds)
    timer_ns, host_ns, host_words = _host_run(exe, reps, cmds)
    u_cffi = np.vstack([r.u for r in recs]).view(np.uint32)
    host_u = host_words[:, :nu]
    host_matches = bool(np.array_equal(host_u, u_cffi))

    # ---------------- target build of the controller
    tdir = root / "m4"
    tdir.mkdir()
    for fn, text in files.items():
        (tdir / fn).write_text(text)
    _write_ctl_tables(tdir, name, ny, nu, recs, law_sets)
    obj_ctl = tdir / "obj_ctl"
    obj_ctl.mkdir()
    progress("cross-compiling for the Cortex-M4F ...")
    ctl_objs = _compile_arm(tools, ctl_sources, obj_ctl, [ctl_dir], [*STRICT_FLAGS, *TARGET_OPT, "-fstack-usage"], cmds)
    obj_h = tdir / "obj_harness"
    obj_h.mkdir()
    h_objs = _compile_arm(tools, [tdir / "startup.c", tdir / "ctl_main.c", tdir / "bench_data.c"], obj_h,
                          [ctl_dir, tdir], [*STRICT_FLAGS, *TARGET_OPT], cmds)
    elf = tdir / f"bench_{name}.elf"
    _link_arm(tools, [*h_objs, *ctl_objs], elf, tdir / "an386.ld", cmds)
    size_ctl = _size(tools, ctl_objs, cmds)
    law_objs = [o for o in ctl_objs if o.stem.endswith("_law")]
    progress("counting Cortex-M4 instructions under qemu ...")
    t0 = time.perf_counter()
    obs_objs = [o for o in ctl_objs if o.stem.endswith("_obs") or o.stem.startswith("empc_obs_") or o.stem == "empc_fixed"]
    seg, console, dis, n_logged = measure_target(
        tools, elf, {"harness": h_objs, "law": law_objs, "observer": obs_objs,
                     "supervisor": [o for o in ctl_objs if o not in law_objs and o not in obs_objs]}, cmds)
    qemu_s = time.perf_counter() - t0
    stack_words, out_words = parse_console(console)
    n_samples = sum(r.y.shape[0] for r in recs)
    n_law = sum(th.shape[0] for _, th, _, _ in law_sets)
    n_calls = len(recs) + n_samples + n_law
    if seg.instructions.size != n_calls:
        raise BenchError(f"qemu trace: {seg.instructions.size} measured calls, expected {n_calls}")
    # the harness measures the controller's init before each run as a call of its own
    seg, seg_init = split_init_calls(seg, [r.y.shape[0] for r in recs])
    step_words = out_words[: n_samples * (nu + 2)].reshape(n_samples, nu + 2)
    m4_u_matches = bool(np.array_equal(step_words[:, :nu], u_cffi))
    m4_matches_host = bool(np.array_equal(step_words, host_words))

    # law driven directly: compare with the Python tree
    o = n_samples * (nu + 2)
    law_direct = []
    k0 = n_samples
    for (fn, th, n_out, ph_i), meta in zip(law_sets, law_meta):
        w = out_words[o: o + th.shape[0] * (n_out + 2)].reshape(th.shape[0], n_out + 2)
        o += th.shape[0] * (n_out + 2)
        tr = res.trees[ph_i]
        U, law_py, _ = tr.evaluate_batch(th.astype(float))
        # size of the terms the float32 law sums, sum_j |K_j theta_j| + |k|: float32 rounding
        # of tables and sums is relative to it
        thc = np.clip(th.astype(float), tr.theta_min, tr.theta_max)
        mag = np.abs(tr.K[law_py] * thc[:, None, :]).sum(axis=2) + np.abs(tr.k[law_py])
        cnt = seg.instructions[k0: k0 + th.shape[0]]
        clo, chi = seg.cycles_lo[k0: k0 + th.shape[0]], seg.cycles_hi[k0: k0 + th.shape[0]]
        k0 += th.shape[0]
        meta.update({"function": fn, "n_theta": int(th.shape[0]),
                     "deepest_leaf_reached": bool(max(meta["depths_driven"]) == meta["tree_depth"]),
                     "instructions_max": int(cnt.max()), "instructions_min": int(cnt.min()),
                     "cycles_est_max": int(chi.max()), "cycles_est_low_of_max": int(clo[np.argmax(chi)]),
                     "law_index_matches_python": bool(np.array_equal(w[:, n_out + 1].astype(int), law_py)),
                     "u_max_abs_diff_vs_python": float(np.max(np.abs(w[:, :n_out].view(np.float32) - U))),
                     "u_max_rel_diff_vs_python": float(np.max(np.abs(w[:, :n_out].view(np.float32) - U)
                                                              / np.maximum(mag, 1e-30)))})
        law_direct.append(meta)

    steps = slice(0, n_samples)
    ins_step = seg.instructions[steps]
    lo_step, hi_step = seg.cycles_lo[steps], seg.cycles_hi[steps]
    law_i, law_lo, law_hi = (a[steps] for a in seg.by_category["law"])
    # where the instructions of a step go: law, observer (empc_obs_*, empc_fixed and the
    # generated observer glue), supervisor (empc_supervisor, empc_controller and the generated
    # controller glue), library (memcpy and friends)
    by_cat = {c: v[0][steps] for c, v in seg.by_category.items()}
    k_worst = int(np.argmax(ins_step))
    breakdown = {"worst_recorded_step": {c: int(v[k_worst]) for c, v in by_cat.items()},
                 "max": {c: int(v.max()) for c, v in by_cat.items()},
                 "median": {c: float(np.median(v)) for c, v in by_cat.items()}}
    rest_i, rest_lo, rest_hi = ins_step - law_i, lo_step - law_lo, hi_step - law_hi
    law_dir_i = max(m["instructions_max"] for m in law_direct) if law_direct else 0
    law_dir_hi = max(m["cycles_est_max"] for m in law_direct) if law_direct else 0
    law_dir_lo = max(m["cycles_est_low_of_max"] for m in law_direct) if law_direct else 0
    worst_i = int(max(ins_step.max(), rest_i.max() + max(law_i.max(), law_dir_i)))
    worst_hi = int(max(hi_step.max(), rest_hi.max() + max(law_hi.max(), law_dir_hi)))
    worst_lo = int(max(lo_step.max(), rest_lo.max() + max(law_lo.max(), law_dir_lo)))

    # memory
    su = sorted(obj_ctl.glob("*.su"))
    taken = _address_taken(tools, ctl_objs)
    stk = static_stack(dis, su, f"{name}_step", {t for t in taken if t in dis.calls})
    state_bytes = int(stack_words[2])
    stack_measured = int(stack_words[0] - stack_words[1])

    # ---------------- DAQP
    names = [d.spec.name for d in res.designs]
    if daqp_phase is None:
        qp_phase = max(range(len(names)), key=lambda i: res.trees[i].stats.n_regions)
    elif daqp_phase in names:
        qp_phase = names.index(daqp_phase)
    else:
        raise ValueError(f"--daqp-phase: unknown phase {daqp_phase!r}; phases: {', '.join(names)}")
    dq = res.designs[qp_phase]
    pq = len(dq.cmpc.theta_names)
    theta_qp = np.vstack([r.theta[r.phase == qp_phase, :pq] for r in recs]).astype(np.float32)
    # DAQP warm-starts from the previous sample's working set, except where the phase's QP is
    # entered (a switch into the phase: nothing to warm-start from), which is a cold start
    cold = np.concatenate([np.diff(np.concatenate([[0], (r.phase == qp_phase).astype(int)]))[r.phase == qp_phase] > 0
                           for r in recs]).astype(np.uint8)
    if quick and theta_qp.shape[0] > 200:
        keep = np.linspace(0, theta_qp.shape[0] - 1, 200).astype(int)
        theta_qp, cold = theta_qp[keep], cold[keep]
    if cold.size:
        cold[0] = 1
    # DAQP is driven at the same points as the law: the recorded θ, the θ that reach the
    # deepest leaves of the phase's tree and the centre of every critical region — each of
    # those an isolated point, so a cold start (as at the switch into the phase)
    n_qp_recorded = theta_qp.shape[0]
    extra = law_sets[qp_phase][1][:, :pq].astype(np.float32)
    theta_qp = np.vstack([theta_qp, extra])
    cold = np.concatenate([cold, np.ones(extra.shape[0], np.uint8)])
    progress(f"DAQP on {n_qp_recorded} recorded θ and {theta_qp.shape[0] - n_qp_recorded} "
             f"worst-case-path and region-centre θ of phase {dq.spec.name} ...")
    ddir = root / "daqp"
    ddir.mkdir()
    for fn, text in files.items():
        (ddir / fn).write_text(text)
    _write_daqp_tables(ddir, dq.cmpc, theta_qp, cold)
    daqp_c = sorted((daqp_src / "src").glob("*.c"))
    dinc = [daqp_src / "include", ddir]
    dexe = ddir / "bench_host_daqp"
    _host_build(tools, [*daqp_c, ddir / "daqp_glue.c", ddir / "host_main.c"], dinc, dexe,
                defines=("-DBENCH_HOST_DAQP", "-DDAQP_SINGLE_PRECISION"), strict=False, log=cmds)
    _, dhost_ns, dhost_words = _host_run(dexe, max(3, reps // 4), cmds)
    lexe = ddir / "bench_host_law"
    _host_build(tools, [*ctl_sources, ddir / "host_main.c"], [ctl_dir, ddir], lexe,
                defines=("-DBENCH_HOST_LAW", f'-DBENCH_LAW_HEADER="{name}.h"',
                         f"-DBENCH_LAW_FN(t,z,li)={name}_phase_law({qp_phase}u,t,z,li)"), log=cmds)
    _, lhost_ns, _ = _host_run(lexe, max(3, reps // 4), cmds)
    dobj = ddir / "obj_daqp"
    dobj.mkdir()
    daqp_objs = _compile_arm(tools, [*daqp_c, ddir / "daqp_glue.c"], dobj, dinc,
                             ["-std=c99", *TARGET_OPT, "-DDAQP_SINGLE_PRECISION", "-fstack-usage"], cmds)
    dh_objs = _compile_arm(tools, [ddir / "startup.c", ddir / "daqp_main.c"], dobj, dinc,
                           [*STRICT_FLAGS, *TARGET_OPT], cmds)
    delf = ddir / "bench_daqp.elf"
    _link_arm(tools, [*dh_objs, *daqp_objs], delf, ddir / "an386.ld", cmds)
    dseg, dconsole, ddis, n_dlogged = measure_target(tools, delf, {"harness": dh_objs, "daqp": daqp_objs}, cmds)
    dstack, dwords = parse_console(dconsole)
    nq = dq.cmpc.mpqp.H.shape[0]
    dwords = dwords.reshape(theta_qp.shape[0], nq + 2)
    # segment 0 is the set-up; the solves follow
    d_ins, d_lo, d_hi = dseg.instructions[1:], dseg.cycles_lo[1:], dseg.cycles_hi[1:]
    z_m4 = dwords[:, :nq].view(np.float32).astype(float)
    flags = dwords[:, nq].astype(np.int32)
    iters = dwords[:, nq + 1].astype(np.int64)
    du, disagree = [], 0
    for th, z, fl in zip(theta_qp.astype(float), z_m4, flags):
        thc = np.clip(th, dq.cmpc.theta_min_phys, dq.cmpc.theta_max_phys)
        zr, _ = solve_condensed(dq.cmpc, thc)
        disagree += int((zr is None) != (fl < 0))
        if zr is not None and fl > 0:
            du.append(float(np.max(np.abs(dq.cmpc.first_move(thc, z) - dq.cmpc.first_move(thc, zr)))))
    size_daqp = _size(tools, daqp_objs, cmds)
    daqp_lib = _linked_size(tools, delf, _all_symbols([*daqp_objs, *dh_objs], tools))
    daqp_linked = _linked_of(tools, delf, _all_symbols(daqp_objs, tools))
    ctl_linked = _linked_of(tools, elf, _all_symbols(ctl_objs, tools))
    ctl_lib = _linked_size(tools, elf, _all_symbols([*ctl_objs, *h_objs], tools))

    budget_cycles = clock_mhz * 1e6 * cfg.Ts
    budget_fraction = worst_hi / budget_cycles
    daqp_worst_i = int(d_ins.max())
    daqp_worst_hi = int(d_hi.max())
    law_worst_i = int(max(law_i.max(), law_dir_i))
    # an online-MPC controller: the same observer and supervisor, DAQP instead of the law
    daqp_step_i = int(rest_i.max()) + daqp_worst_i
    host_lo = host_ns[:, 0]

    per_scenario = []
    k = 0
    for r in recs:
        n = r.y.shape[0]
        sl = slice(k, k + n)
        per_scenario.append({
            "name": r.name, "description": r.description, "samples": int(n),
            "samples_in_phase": {d.spec.name: int(np.sum(r.phase == i)) for i, d in enumerate(res.designs)},
            "host_step_ns_median": float(np.median(host_lo[sl])), "host_step_ns_max": int(host_lo[sl].max()),
            "m4_instructions_median": float(np.median(ins_step[sl])), "m4_instructions_max": int(ins_step[sl].max()),
            "m4_law_instructions_max": int(law_i[sl].max()),
            "m4_cycles_est_max": int(hi_step[sl].max()),
            "m4_instructions_max_at": {"sample": int(np.argmax(ins_step[sl])),
                                       "phase": names[int(r.phase[int(np.argmax(ins_step[sl]))])]},
            "m4_instructions_max_by_phase": {names[i]: int(ins_step[sl][r.phase == i].max())
                                             for i in range(len(names)) if np.any(r.phase == i)},
            "final_u": float(r.u[-1, 0]),
        })
        k += n

    doc = {
        "empc_version": _version(), "config": str(cfg.source), "config_sha256": cfg.digest,
        "controller": name, "quick": bool(quick), "clock_mhz": float(clock_mhz), "Ts_s": cfg.Ts,
        "budget_cycles": float(budget_cycles),
        "host_step_ns_median": float(np.median(host_lo)), "host_step_ns_max": int(host_lo.max()),
        "host_step_ns_max_raw": int(host_ns[:, 1].max()), "host_reps": reps, "host_timer_overhead_ns": timer_ns,
        "host_u_matches_cffi": host_matches,
        # per sample of every scenario, in order (the report's histograms)
        "host_step_ns_samples": [int(v) for v in host_lo],
        "m4_instructions_samples": [int(v) for v in ins_step],
        "m4_cycles_est_samples": [int(v) for v in hi_step],
        "m4_instructions_max": worst_i, "m4_instructions_recorded_max": int(ins_step.max()),
        "m4_instructions_median": float(np.median(ins_step)),
        "m4_law_instructions_max": law_worst_i, "m4_rest_instructions_max": int(rest_i.max()),
        "m4_cycles_est_max": worst_hi, "m4_cycles_est_low_of_max": worst_lo,
        "m4_cycles_est_median": float(np.median(hi_step)),
        # the controller's init before each run, measured on its own (no sample's cost)
        "m4_init_instructions_max": int(seg_init.instructions.max()),
        "m4_init_cycles_est_max": int(seg_init.cycles_hi.max()),
        "m4_u_matches_cffi": m4_u_matches, "m4_outputs_match_host": m4_matches_host,
        "m4_instructions_by_part": breakdown,
        "worst_case_laws": law_direct,
        "budget_fraction": budget_fraction, "budget_margin": 1.0 - budget_fraction,
        "budget_fraction_low": worst_lo / budget_cycles,
        "verdict": ("fits" if budget_fraction <= 1.0 else "does not fit") + f" in {cfg.Ts * 1e3:g} ms at {clock_mhz:g} MHz",
        "goal_budget_fraction_le_0_10": bool(budget_fraction <= 0.10),
        "flash_bytes": size_ctl["flash"], "ram_bytes": size_ctl["ram"] + state_bytes,
        "ram_static_bytes": size_ctl["ram"], "state_bytes": state_bytes,
        "flash_library_bytes": ctl_lib, "size": size_ctl, "flash_linked_bytes": ctl_linked["flash"],
        "stack_bytes": stk["bytes"], "stack_chain": stk["chain"], "stack_frames": stk["frames"],
        "stack_functions_without_su": stk["functions_without_su"],
        "stack_measured_bytes": stack_measured,
        "daqp_version": DAQP_VERSION, "daqp_sdist_sha256": _sha256(daqp_src.parent.parent / f"daqp-{DAQP_VERSION}.tar.gz"), "daqp_phase": dq.spec.name, "daqp_precision": "single",
        "daqp_n_theta": int(theta_qp.shape[0]),
        "daqp_host_ns_median": float(np.median(dhost_ns[:, 0])), "daqp_host_ns_max": int(dhost_ns[:, 0].max()),
        "host_law_ns_median": float(np.median(lhost_ns[:, 0])), "host_law_ns_max": int(lhost_ns[:, 0].max()),
        "daqp_m4_instructions_max": daqp_worst_i,
        "daqp_n_theta_recorded": int(n_qp_recorded),
        "daqp_n_cold_starts": int(cold.sum()),
        "daqp_m4_instructions_max_recorded": int(d_ins[:n_qp_recorded].max()),
        "daqp_m4_instructions_max_worst_case_thetas": int(d_ins[n_qp_recorded:].max()),
        "daqp_m4_instructions_max_feasible": int(d_ins[flags > 0].max()) if np.any(flags > 0) else None, "daqp_m4_instructions_median": float(np.median(d_ins)),
        "daqp_m4_cycles_est_max": daqp_worst_hi, "daqp_m4_cycles_est_low_of_max": int(d_lo[np.argmax(d_hi)]),
        "daqp_budget_fraction": daqp_worst_hi / budget_cycles,
        "daqp_iterations_max": int(iters.max()), "daqp_exitflags": sorted({int(f) for f in flags}),
        "daqp_u_max_abs_diff_vs_python": float(max(du)) if du else None,
        "daqp_feasibility_disagreements_vs_python": disagree,
        "daqp_exitflag_counts": {str(int(f)): int(np.sum(flags == f)) for f in np.unique(flags)},
        "daqp_flash_bytes": size_daqp["flash"], "daqp_ram_static_bytes": size_daqp["ram"],
        "daqp_heap_bytes": int(dstack[2]), "daqp_ram_bytes": size_daqp["ram"] + int(dstack[2]),
        "daqp_flash_library_bytes": daqp_lib, "daqp_flash_linked_bytes": daqp_linked["flash"],
        "daqp_stack_measured_bytes": int(dstack[0] - dstack[1]),
        "daqp_instructions_ratio_law": daqp_worst_i / law_worst_i,
        "daqp_instructions_ratio": daqp_step_i / worst_i,
        "goal_daqp_ratio_ge_20": bool(daqp_worst_i / law_worst_i >= 20.0),
        "per_scenario": per_scenario,
        "qemu_instructions_logged": n_logged + n_dlogged, "qemu_seconds": qemu_s,
        "commands": cmds, "seconds": time.perf_counter() - t_start,
    }
    return doc


def _sha256(path: Path) -> str | None:
    return hashlib.sha256(path.read_bytes()).hexdigest() if path.is_file() else None


def _version() -> str:
    from . import __version__
    return __version__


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
    parts = f["m4_instructions_by_part"]
    lines.append("M4 instructions by part (worst recorded step / max over steps / median): " + ", ".join(
        f"{c} {parts['worst_recorded_step'][c]}/{parts['max'][c]}/{parts['median'][c]:.0f}"
        for c in parts["max"]))
    lines.append(f"{'scenario':<18} {'samples':>7} {'host med ns':>11} {'host max ns':>11} {'M4 instr max':>12} {'M4 cyc max':>10}")
    for s in f["per_scenario"]:
        lines.append(f"{s['name']:<18} {s['samples']:>7} {s['host_step_ns_median']:>11.0f} {s['host_step_ns_max']:>11} "
                     f"{s['m4_instructions_max']:>12} {s['m4_cycles_est_max']:>10}")
    return "\n".join(lines)


# ----------------------------------------------------------------------------- CLI

def _cmd_bench(args: argparse.Namespace) -> int:
    from .config import load_config

    if args.clock_mhz is not None and not (math.isfinite(args.clock_mhz) and args.clock_mhz > 0):
        raise ValueError(f"--clock-mhz: must be a positive number, got {args.clock_mhz!r}")
    json_path = Path(args.json) if args.json else None
    if json_path is not None and not json_path.parent.exists():
        raise ValueError(f"--json: output folder {str(json_path.parent)!r} does not exist")
    cfg = load_config(args.config)
    with tempfile.TemporaryDirectory(prefix="empc_bench_") as tmp:
        doc = run_bench(cfg, args.clock_mhz, args.quick, Path(tmp), daqp_phase=args.daqp_phase,
                        progress=lambda s: print(s, file=sys.stderr, flush=True))
    print(format_table(doc))
    if json_path is not None:
        data = (json.dumps(doc, indent=2, sort_keys=True) + "\n").encode()
        fd, tmpf = tempfile.mkstemp(dir=json_path.parent, prefix=f".{json_path.name}.", suffix=".tmp")
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        os.replace(tmpf, json_path)
        print(f"wrote {json_path}")
    return 0


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Add ``empc bench [CONFIG] --json PATH [--clock-mhz 168] [--quick]`` to ``subparsers``."""
    p = subparsers.add_parser("bench", help="per-sample cost: host time, Cortex-M4F instructions and cycles "
                                            "(qemu), flash/RAM/stack, and DAQP online for comparison")
    p.add_argument("config", nargs="?", default=None, help="config TOML (default: the nutrunner example)")
    p.add_argument("--json", metavar="PATH", help="write the figures as JSON")
    p.add_argument("--clock-mhz", type=float, default=168.0, help="target clock for the verdict (default 168)")
    p.add_argument("--quick", action="store_true", help="shorter runs and fewer worst-case points")
    p.add_argument("--daqp-phase", metavar="NAME", default=None,
                   help="phase whose QP DAQP solves online (default: the law with the most regions)")
    p.set_defaults(func=_cmd_bench)
    return p


def main(argv: list[str] | None = None) -> int:
    """``python -m empc.bench [CONFIG] --json PATH ...`` (the same as ``empc bench``)."""
    parser = argparse.ArgumentParser(prog="python -m empc.bench")
    sub = parser.add_subparsers(dest="command")
    add_parser(sub)
    args = parser.parse_args(["bench", *(sys.argv[1:] if argv is None else argv)])
    try:
        return args.func(args)
    except (ValueError, BenchError) as exc:
        print(f"empc bench: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
