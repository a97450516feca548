"""SRAM placement: the hot functions and tables of a traced run, and the linker script that
puts them in RAM (``.ramcode``, loaded from flash and copied at reset by the start-up)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .cycles import Disassembly
from .memtrace import FLASH_END, Trace
from .tools import Tools, run_tool

__all__ = ["HOT_MARKER", "rodata_symbols", "hot_set", "sram_script", "SRAM_DEFINES"]

HOT_MARKER = "/* EMPC_BENCH_HOT_SECTIONS */"
#: the generated C's placement macros (``c_runtime/empc_types.h``) as the SRAM variant sets them
SRAM_DEFINES = ("-DEMPC_RAMFUNC=__attribute__((section(\".ramfunc\"),noinline))",
                "-DEMPC_RAMDATA=__attribute__((section(\".ramdata\")))")


def rodata_symbols(tools: Tools, objs) -> set[str]:
    """Names of the read-only data objects (``nm`` types r/R) defined in ``objs``."""
    out = set()
    for o in objs:
        for ln in run_tool([tools.arm_nm, "--defined-only", str(o)], "arm-none-eabi-nm").stdout.splitlines():
            p = ln.split()
            if len(p) == 3 and p[1] in "rR":
                out.add(p[2])
    return out


def hot_set(tools: Tools, elf: Path, dis: Disassembly, trace: Trace, cat_of_func: np.ndarray,
            mark_addr: int, table_names: set[str]) -> tuple[list[str], list[str], int, int]:
    """Functions executed and read-only tables read by the measured calls of ``trace``.

    Everything between the first and the last ``bench_mark`` that is not harness (category
    0): the functions executed, and the read-only tables of ``table_names`` (the linked
    image keeps ``.rodata`` inside the text segment, so the ELF's symbol types cannot tell
    them from code) that a non-harness instruction read. Returns ``(functions, tables, code bytes, table
    bytes)``.
    """
    pcs = trace.pcs.astype(np.int64)
    marks = np.flatnonzero(pcs == mark_addr)
    a, b = int(marks[0]), int(marks[-1])
    idx = dis.index_of(pcs[a:b])
    fidx = np.unique(dis.func[idx])
    funcs = sorted(dis.funcs[f] for f in fidx if cat_of_func[f] != 0)
    rd = (trace.data_at >= a) & (trace.data_at < b)
    at_idx = dis.index_of(pcs[trace.data_at[rd]])
    reads = trace.data_addr[rd].astype(np.int64)[cat_of_func[dis.func[at_idx]] != 0]
    nm = run_tool([tools.arm_nm, "-S", "--defined-only", str(elf)], "arm-none-eabi-nm").stdout
    syms, fsize = [], {}
    for ln in nm.splitlines():
        p = ln.split()
        if len(p) == 4:
            addr, size, kind, name = int(p[0], 16), int(p[1], 16), p[2], p[3]
            if name in table_names and addr < FLASH_END:
                syms.append((addr, size, name))
            elif kind in "tTwW":
                fsize[name] = size
    syms.sort()
    starts = np.array([s[0] for s in syms], np.int64)
    tables, tbytes = set(), 0
    if reads.size and starts.size:
        k = np.searchsorted(starts, np.unique(reads), side="right") - 1
        for i, r in zip(k.tolist(), np.unique(reads).tolist()):
            if i >= 0 and r < syms[i][0] + syms[i][1] and syms[i][2] not in tables:
                tables.add(syms[i][2])
                tbytes += syms[i][1]
    return funcs, sorted(tables), int(sum(fsize.get(f, 0) for f in funcs)), int(tbytes)


def sram_script(base: str, funcs: list[str], tables: list[str]) -> str:
    """``base`` (the harness linker script) with the hot input sections at :data:`HOT_MARKER`."""
    if HOT_MARKER not in base:
        raise ValueError("linker script: no hot-section marker in .ramcode")
    lines = [f"*(.text.{f})" for f in funcs] + [f"*(.rodata.{t}) *(.rodata.{t}.*)" for t in tables]
    return base.replace(HOT_MARKER, "\n        ".join(lines) or HOT_MARKER)
