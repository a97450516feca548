"""Runs under a memory model: the controller ELF traced by Unicorn and priced with flash
stalls, and the same controller with its hot code and tables placed in SRAM."""

from __future__ import annotations

import time

import numpy as np

from .cycles import Disassembly, instruction_cycles
from .harness import compile_arm, link_arm
from .memory import FlashModel, flash_stalls
from .memtrace import trace_elf
from .placement import SRAM_DEFINES, hot_set, rodata_symbols, sram_script
from .qemu import Segments, categories_of, split_segments
from .tools import STRICT_FLAGS, TARGET_OPT, BenchError, run_tool

__all__ = ["priced_run", "memory_runs"]


def priced_run(elf, dis: Disassembly, groups: dict, tools, model: FlashModel):
    """Trace ``elf`` under Unicorn and split it into calls priced with ``model``'s stalls.

    Returns ``(Segments, counts, trace, cat_of_func, mark)``.
    """
    cat_of_func, cats, mark = categories_of(dis, groups, tools)
    tr = trace_elf(elf, dis.addr)
    cyc = instruction_cycles(dis, tr.pcs)
    # every measured call starts with empty caches (at each bench_mark entry)
    stalls, counts = flash_stalls(model, tr.pcs, cyc, tr.data_addr, tr.data_at,
                                  flush_at=np.flatnonzero(tr.pcs == mark))
    seg = split_segments(dis, tr.pcs, mark, cat_of_func, cats, extra=stalls)
    counts["stall_cycles"] = int(stalls.sum())
    return seg, counts, tr, cat_of_func, mark


def _section_size(tools, elf, section: str, log=None) -> int:
    """Bytes of ``section`` in ``elf`` (``arm-none-eabi-size -A``)."""
    for ln in run_tool([tools.arm_size, "-A", str(elf)], "arm-none-eabi-size", log).stdout.splitlines():
        p = ln.split()
        if len(p) >= 2 and p[0] == section:
            return int(p[1])
    return 0


def memory_runs(tools, model: FlashModel, elf, dis: Disassembly, groups: dict, seg_qemu: Segments,
                ctl_sources, ctl_dir, tdir, h_objs, progress, log) -> dict:
    """``{variant: {"seg", "counts", ...}}`` for ``model`` (flash) and ``model`` with SRAM placement.

    The flash variant runs the ELF qemu counted; its per-call instruction counts must equal
    qemu's (else :class:`BenchError`: the two emulators disagree). The SRAM variant recompiles
    the controller with the placement macros (:data:`~empc.bench.placement.SRAM_DEFINES`) and
    links it with every function and read-only table the flash run's measured calls touched
    in ``.ramcode`` (RAM, copied from flash at reset).
    """
    t0 = time.perf_counter()
    progress(f"memory model {model.name}: Unicorn trace of {elf.name} ...")
    seg, counts, tr, cat_of_func, mark = priced_run(elf, dis, groups, tools, model)
    if not np.array_equal(seg.instructions, seg_qemu.instructions):
        bad = int(np.flatnonzero(seg.instructions != seg_qemu.instructions)[0]) \
            if seg.instructions.size == seg_qemu.instructions.size else -1
        raise BenchError(f"Unicorn and qemu count different instructions for {elf.name} (call {bad}): "
                         "the memory model would price another program")
    names = rodata_symbols(tools, [o for k, v in groups.items() if k != "harness" for o in v])
    funcs, tables, code_b, table_b = hot_set(tools, elf, dis, tr, cat_of_func, mark, names)
    out = {model.name: {"seg": seg, "counts": counts, "instructions_match_qemu": True,
                        "unicorn_instructions": int(tr.pcs.size), "data_reads_flash": int(tr.data_addr.size)}}
    progress(f"SRAM placement: {len(funcs)} functions ({code_b} B) and {len(tables)} tables ({table_b} B) ...")
    sdir = tdir / "sram"
    sdir.mkdir()
    obj = sdir / "obj_ctl"
    obj.mkdir()
    s_objs = compile_arm(tools, ctl_sources, obj, [ctl_dir], [*STRICT_FLAGS, *TARGET_OPT, *SRAM_DEFINES], log)
    ld = sdir / "an386_sram.ld"
    ld.write_text(sram_script((tdir / "an386.ld").read_text(), funcs, tables))
    s_elf = sdir / elf.name.replace(".elf", "_sram.elf")
    link_arm(tools, [*h_objs, *s_objs], s_elf, ld, log)
    by_name = {o.name: o for o in s_objs}
    s_groups = {k: (v if k == "harness" else [by_name[o.name] for o in v]) for k, v in groups.items()}
    s_dis = Disassembly.of(s_elf, tools, log)
    s_seg, s_counts, _, _, _ = priced_run(s_elf, s_dis, s_groups, tools, model)
    out[model.name + "+sram"] = {"seg": s_seg, "counts": s_counts, "sram_functions": funcs, "sram_tables": tables,
                                 "sram_code_bytes": code_b, "sram_table_bytes": table_b,
                                 "sram_ramcode_bytes": _section_size(tools, s_elf, ".ramcode", log)}
    out[model.name]["seconds"] = time.perf_counter() - t0
    return out
