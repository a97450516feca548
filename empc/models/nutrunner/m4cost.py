"""Cortex-M4 cost of the float observer per call and function (``python -m empc.models.nutrunner.m4cost``).

The nutrunner observer and the runtime are cross-compiled with the flags of ``empc bench``
(:data:`empc.bench.M4_FLAGS`, :data:`~empc.bench.TARGET_OPT`) and driven under qemu through a
scripted sequence of 24 samples (readings, the snug reset requested after the step of sample 10,
inputs), one ``bench_mark()`` before every call. Each executed instruction is priced with the
bench's Cortex-M4 model (:func:`empc.bench.cycles_of`, high end). Printed per sample kind
(no tag, a reset requested, a tag inside the delay window, the tag after the oldest input):
the cycles of step, reset and input, and per function instructions and cycles. Needs
arm-none-eabi-gcc and qemu-system-arm (as ``empc bench``). Usage:
``python -m empc.models.nutrunner.m4cost [WORKDIR]``.
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import numpy as np

__all__ = ["MAIN_C", "SAMPLES", "measure", "main"]

#: the driver: samples 0..23, the snug reset after the step of sample 10
MAIN_C = r"""
#include <stdint.h>
#include <string.h>
#include "harness.h"
#include "nutrunner_obs.h"

static nutrunner_obs_f32_state_t st;
static float xh[NUTRUNNER_OBS_NX_MAX];
static uint32_t outw[24u * NUTRUNNER_OBS_NX_MAX];

int main(void)
{
    uint32_t k, j, o = 0u;
    float y[5];
    float u[1];
    if (nutrunner_obs_init_f32(&st, NUTRUNNER_OBS_MODE_R_SLACK) != 0u) {
        bench_puts("init failed\n");
        return 1;
    }
    for (k = 0u; k < 24u; ++k) {
        y[0] = 40.0f + 0.1f * (float)k; y[1] = 800.0f + (float)k; y[2] = 0.5f * (float)k;
        y[3] = 3.0f - 0.2f * (float)k; y[4] = 0.2f * (float)k;
        u[0] = 10.0f + (float)(k % 3u);
        bench_mark();
        (void)nutrunner_obs_step_f32(&st, y, xh);
        if (k == 10u) {
            bench_mark();
            (void)nutrunner_obs_reset_f32(&st, NUTRUNNER_OBS_RESET_SNUG_SLACK, xh);
        }
        bench_mark();
        (void)nutrunner_obs_input_f32(&st, u);
        for (j = 0u; j < NUTRUNNER_OBS_NX_MAX; ++j) {
            memcpy(&outw[o++], &xh[j], 4);
        }
    }
    bench_mark();
    bench_puts("END\n");
    return 0;
}
"""

#: sample kinds reported: (label, sample index); the reset is requested at 10 (d = 4)
SAMPLES = (("no tag in the window", 5), ("a reset requested", 10), ("a tag inside the window", 12),
           ("the tag after the oldest input", 13))


def measure(workdir: Path) -> dict:
    """Build, run and price; returns ``{label: {"calls": {call: cycles}, "functions": {f: (ins, cyc)}}}``
    and ``"flash"``: the text bytes of the runtime and of the generated observer objects."""
    from ... import bench as b
    from ...codegen.observer import generate_observer
    from .observer import nutrunner_observer

    workdir.mkdir(parents=True, exist_ok=True)
    gen = workdir / "gen"
    generate_observer(nutrunner_observer(), gen)
    tools = b.find_tools()
    for fn, text in b.harness_sources().items():
        (workdir / fn).write_text(text)
    (workdir / "m4cost_main.c").write_text(MAIN_C)
    flags = [*b.STRICT_FLAGS, *b.TARGET_OPT]
    inc = [gen, workdir]
    objs = {o: "h" for o in b.compile_arm(tools, [workdir / "m4cost_main.c", workdir / "startup.c"], workdir,
                                          inc, flags, None)}
    objs.update({o: "o" for o in b.compile_arm(tools, [gen / "empc_obs_q31.c", gen / "empc_obs_f32.c", gen / "nutrunner_obs.c"], workdir,
                                               inc, flags, None)})
    elf = workdir / "m4cost.elf"
    b.link_arm(tools, list(objs), elf, workdir / "an386.ld", None)
    dis = b.Disassembly.of(elf, tools)
    pcs, _ = b.count_instructions(tools, elf)
    mark = [a for a, f in dis.func_start.items() if f == "bench_mark"][0]
    marks = np.flatnonzero(pcs == mark)
    idx = dis.index_of(pcs.astype(np.int64))
    _, hi = b.cycles_of(dis, idx, np.append(pcs[1:].astype(np.int64), -1))
    func = dis.func[idx]
    harness = set().union(*(b.symbols_of(o, tools) for o, g in objs.items() if g == "h"))
    labels = [(k, c) for k in range(24) for c in (("step", "reset", "input") if k == 10 else ("step", "input"))]
    if len(labels) != marks.size - 1:
        raise RuntimeError(f"m4cost: {marks.size - 1} measured calls, expected {len(labels)}")
    out = {}
    for name, k in SAMPLES:
        calls, funcs = {}, {}
        for s, (kk, call) in enumerate(labels):
            if kk != k:
                continue
            f, h = func[marks[s]:marks[s + 1]], hi[marks[s]:marks[s + 1]]
            for fi in np.unique(f):
                fn = dis.funcs[fi]
                if fn in harness:
                    continue
                m = f == fi
                calls[call] = calls.get(call, 0) + int(h[m].sum())
                i0, c0 = funcs.get(fn, (0, 0))
                funcs[fn] = (i0 + int(m.sum()), c0 + int(h[m].sum()))
        out[name] = {"calls": calls, "functions": funcs}
    size = b.run_tool([tools.arm_size, *[o for o, g in objs.items() if g == "o"]],
                      "arm-none-eabi-size").stdout.splitlines()[1:]
    out["flash"] = {Path(ln.split()[-1]).stem: int(ln.split()[0]) for ln in size}
    return out


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    wd = Path(argv[0]) if argv else Path(tempfile.mkdtemp(prefix="empc_m4cost_"))
    res = measure(wd)
    for name, _ in SAMPLES:
        r = res[name]
        calls = ", ".join(f"{c} {v}" for c, v in r["calls"].items())
        print(f"{name}: {sum(r['calls'].values())} cycles ({calls})")
        for fn, (i, c) in sorted(r["functions"].items(), key=lambda kv: -kv[1][1]):
            print(f"    {fn:32s} {i:5d} instructions {c:6d} cycles")
    print("flash (text bytes):", res["flash"])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
