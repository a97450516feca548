"""The bare-metal and host harnesses: shipped sources, generated tables, compile, link and run."""

from __future__ import annotations

import math
from importlib import resources
from pathlib import Path

import numpy as np

from .tools import M4_FLAGS, STRICT_FLAGS, BenchError, run_tool

__all__ = ["HARNESS_PREFIX", "harness_sources", "c_floats", "write_ctl_tables", "compile_arm", "link_arm",
           "host_build", "host_run"]

HARNESS_PREFIX = "bench_harness_"


def harness_sources() -> dict[str, str]:
    """The harness files shipped with the package: ``{name without prefix: text}``."""
    out = {}
    for entry in resources.files("empc").joinpath("data").iterdir():
        if entry.name.startswith(HARNESS_PREFIX):
            out[entry.name[len(HARNESS_PREFIX):]] = entry.read_text()
    if "startup.c" not in out:
        raise BenchError("package data: the bench harness files (empc/data/bench_harness_*) are missing")
    return out


def c_floats(a, allow_nonfinite: bool = False) -> str:
    """C initialiser of the float32 values of ``a`` (exact hex literals); NaN and ±Inf become
    ``NAN`` / ``INFINITY`` (``<math.h>``) only with ``allow_nonfinite`` (bad readings)."""
    vals = [float(v) for v in np.asarray(a, np.float32).ravel()]
    if not vals:
        return "0.0f"
    parts = []
    for v in vals:
        if not math.isfinite(v):
            if not allow_nonfinite:
                raise BenchError(f"non-finite value {v!r} in a benchmark table")
            parts.append("NAN" if v != v else ("INFINITY" if v > 0 else "(-INFINITY)"))
            continue
        parts.append(f"{float.hex(v)}f" if v != 0 else "0.0f")
    return ",\n    ".join(", ".join(parts[i:i + 6]) for i in range(0, len(parts), 6))


def write_ctl_tables(dst: Path, name: str, ny: int, nu: int, recs, law_sets) -> None:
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
            "#include <math.h>", '#include "bench_config.h"',
            f"const uint32_t bench_n_runs = {len(recs)}u;",
            f"const uint32_t bench_run_len[{len(recs)}] = {{ {', '.join(f'{r.y.shape[0]}u' for r in recs)} }};",
            f"const float bench_y[{y.size}] = {{\n    {c_floats(y, allow_nonfinite=True)}\n}};",
            f"const uint32_t bench_n_law_sets = {n_sets}u;"]
    for i, (_, th, _, _) in enumerate(law_sets):
        body.append(f"static const float bench_theta_{i}[{max(th.size, 1)}] = {{\n    {c_floats(th)}\n}};")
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


def compile_arm(tools, sources, obj_dir: Path, includes, flags, log) -> list[Path]:
    objs = []
    for src in sources:
        obj = obj_dir / (Path(src).stem + ".o")
        run_tool([tools.arm_gcc, *M4_FLAGS, *flags, *[f"-I{i}" for i in includes], "-c", str(src), "-o", str(obj)],
             f"cross-compiling {Path(src).name}", log, cwd=obj_dir)
        objs.append(obj)
    return objs


def link_arm(tools, objs, elf: Path, ld: Path, log) -> None:
    run_tool([tools.arm_gcc, *M4_FLAGS, "-nostartfiles", "--specs=nano.specs", f"-T{ld}", "-Wl,--gc-sections",
          *[str(o) for o in objs], "-lm", "-lc", "-lgcc", "-o", str(elf)], f"linking {elf.name}", log)


def host_build(tools, sources, includes, exe: Path, defines=(), strict=True, log=None):
    flags = ["-O3", *(STRICT_FLAGS if strict else ("-std=c99",))]
    run_tool([tools.cc, *flags, *defines, *[f"-I{i}" for i in includes], *[str(s) for s in sources], "-lm",
          "-o", str(exe)], f"host build of {exe.name}", log)


def host_run(exe: Path, reps: int, log=None) -> tuple[int, np.ndarray, np.ndarray]:
    p = run_tool([str(exe), str(reps)], f"host run of {exe.name}", log)
    lines = p.stdout.strip().splitlines()
    timer = int(lines[0].split()[1])
    rows = [ln.split() for ln in lines[1:]]
    ns = np.array([[int(r[0]), int(r[1])] for r in rows], np.int64)
    words = np.array([[int(w, 16) for w in r[2:]] for r in rows], np.uint32)
    return timer, ns, words


