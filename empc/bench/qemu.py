"""qemu runs: the per-instruction trace, the harness console, and the calls between marks."""

from __future__ import annotations

import re
import subprocess
import threading
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .cycles import Disassembly, cycles_of
from .sizes import symbols_of
from .tools import QEMU_MACHINE, BenchError, Tools

__all__ = ["qemu_command", "count_instructions", "parse_console", "Segments", "split_segments",
           "split_init_calls", "categories_of", "measure_target"]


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
    by_category: dict    # category -> (instructions, cycles_lo, cycles_hi, multiplies) arrays
    macs: np.ndarray = None  # multiplies (Disassembly.mac) per call, outside the harness


def split_segments(dis: Disassembly, pcs: np.ndarray, mark_addr: int, category_of_func: np.ndarray,
                   categories: tuple[str, ...], chunk: int = 1 << 21, extra: np.ndarray | None = None) -> Segments:
    """Cut the trace at every entry of ``bench_mark`` and sum what lies between, outside the harness.

    ``category_of_func[f]`` is the index into ``categories`` of function ``f``; category 0 is
    the harness (not counted). Instructions after the last mark are dropped. Works through
    the trace in chunks (each with one instruction of context either side, for the branch
    and load-pipelining rules) so memory stays proportional to ``chunk``. ``extra`` (one
    entry per instruction of ``pcs``) is added to both ends of the cycle range: the stalls
    of a memory model (:func:`empc.bench.memory.flash_stalls`).
    """
    marks = np.flatnonzero(pcs == mark_addr)
    if marks.size < 2:
        raise BenchError("fewer than two bench_mark() calls in the trace")
    n_seg, n_cat, N = marks.size - 1, len(categories), pcs.size
    ins = np.zeros((n_cat, n_seg + 2), np.int64)
    clo = np.zeros((n_cat, n_seg + 2), np.int64)
    chi = np.zeros((n_cat, n_seg + 2), np.int64)
    nmac = np.zeros((n_cat, n_seg + 2), np.int64)
    for a in range(0, N, chunk):
        b = min(a + chunk, N)
        a0, b1 = max(a - 1, 0), min(b + 1, N)
        win = pcs[a0:b1].astype(np.int64)
        idx = dis.index_of(win)
        nxt = np.append(win[1:], -1)
        lo, hi = cycles_of(dis, idx, nxt)
        inner = slice(a - a0, a - a0 + (b - a))
        lo, hi, idx = lo[inner], hi[inner], idx[inner]
        if extra is not None:
            lo = lo + extra[a:b]
            hi = hi + extra[a:b]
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
        if dis.mac is not None:
            nmac += np.bincount(key, weights=dis.mac[idx], minlength=size).astype(np.int64).reshape(n_cat, n_seg + 2)
    sl = slice(1, n_seg + 1)
    by = {categories[c]: (ins[c, sl], clo[c, sl], chi[c, sl], nmac[c, sl]) for c in range(1, n_cat)}
    return Segments(ins[1:, sl].sum(axis=0), clo[1:, sl].sum(axis=0), chi[1:, sl].sum(axis=0), by,
                    nmac[1:, sl].sum(axis=0))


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
                        {c: tuple(a[mask] for a in v) for c, v in seg.by_category.items()},
                        None if seg.macs is None else seg.macs[mask])
    return pick(keep), pick(~keep)


def categories_of(dis: Disassembly, groups: dict, tools: Tools) -> tuple[np.ndarray, tuple, int]:
    """``(category of each function of dis, category names, address of bench_mark)``.

    ``groups`` maps a category name to the object files whose functions belong to it; the
    first group is the harness (never counted), functions in no group are ``"library"``.
    """
    syms = [set().union(set(), *(symbols_of(o, tools) for o in objs)) for objs in groups.values()]
    cats = (*groups, "library")
    cat_of_func = np.array([next((i for i, sy in enumerate(syms) if f in sy), len(syms)) for f in dis.funcs],
                           np.int64)
    marks = [a for a, f in dis.func_start.items() if f == "bench_mark"]
    if len(marks) != 1:
        raise BenchError(f"expected one bench_mark function, found {len(marks)}")
    return cat_of_func, cats, marks[0]


def measure_target(tools: Tools, elf: Path, groups: dict, log=None):
    """Run ``elf`` under qemu and count every call between ``bench_mark()`` calls.

    ``groups`` maps a category name to the object files whose functions belong to it; the
    first group is the harness (never counted), functions in no group are ``"library"``.
    Returns ``(Segments, console, Disassembly, instructions logged)``.
    """
    dis = Disassembly.of(elf, tools, log)
    cat_of_func, cats, mark = categories_of(dis, groups, tools)
    pcs, console = count_instructions(tools, elf, log=log)
    return split_segments(dis, pcs, mark, cat_of_func, cats), console, dis, int(pcs.size)
