r"""Memory models: the extra cycles a real part's flash adds to the zero-wait-state cycle model.

``zero-wait``
    Every fetch and load as from zero-wait-state memory (what the AN386 under qemu has, and
    what :data:`empc.bench.cycles.CYCLE_MODEL` prices). No extra cycles.

``stm32f4-flash``
    An STM32F407 at 168 MHz: flash at 5 wait states (RM0090 table 10, 2.7–3.6 V, 150–168 MHz),
    read through the ART accelerator in 128-bit lines, with its instruction cache (64 lines),
    data cache (8 lines) and instruction prefetch buffer all enabled. The model
    (:func:`flash_stalls`) is driven by the executed instruction addresses and the data
    addresses of every read below :data:`~empc.bench.memtrace.FLASH_END` (Unicorn trace,
    :mod:`empc.bench.memtrace`):

    * a line is 16 bytes (``addr >> 4``); reading one from flash takes ``WS + 1`` = 6 cycles,
      of which the zero-wait model already counts 1: a miss stalls the core ``WS`` = 5 cycles;
    * **instruction side**: each time execution enters a new line — a hit in the I-cache
      (fully associative, LRU; RM0090 gives the size, not the organisation) costs nothing; the
      line the prefetch buffer fetched (the one after the last line entered, fetched from the
      moment that line was entered) costs what is left of its 6 cycles,
      :math:`\max(0, t_{ready} - t - 1)`; any other line is a miss, 5 cycles; every line
      read from flash is put in the I-cache;
    * **data side**: a read of a line in the D-cache (8 lines, fully associative, LRU) costs
      nothing, otherwise 5 cycles and the line is cached (literal pools and ``const`` tables
      both go this way);
    * time :math:`t` of an instruction is the sum of the zero-wait cycles (high end of
      :data:`~empc.bench.cycles.CYCLE_MODEL`) and of the stalls before it;
    * every measured call starts with both caches and the prefetch buffer empty (the bench
      calls a law many times in a row, which a controller never does; a step's code and
      tables are several times the caches, so the previous step leaves little behind);
    * not modelled: contention between an instruction-side prefetch and a data-side miss
      on the one flash interface (each is priced as if alone, which is optimistic), the
      Cortex-M4's own 3-word fetch buffer (it can hide part of a stall; pessimistic), and
      wait states of SRAM (zero on the STM32F4's 168 MHz bus matrix) — code and data placed
      in SRAM (the ``sram`` variant) cost no stalls.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass, replace

import numpy as np

__all__ = ["FlashModel", "MEMORY_MODELS", "memory_model", "flash_stalls"]


@dataclass(frozen=True)
class FlashModel:
    """Flash behind an ART-like accelerator (see the module docstring).

    Attributes
    ----------
    name : str
    clock_mhz : float
        The clock the wait states are for.
    wait_states : int
    line_bytes : int
    icache_lines, dcache_lines : int
    prefetch : bool
    flash_end : int
        Addresses below this are flash; everything else is zero-wait SRAM.
    """

    name: str
    clock_mhz: float
    wait_states: int
    line_bytes: int
    icache_lines: int
    dcache_lines: int
    prefetch: bool
    flash_end: int

    def __post_init__(self):
        if self.line_bytes & (self.line_bytes - 1) or self.line_bytes < 4:
            raise ValueError(f"line_bytes must be a power of two >= 4, got {self.line_bytes}")
        for k in ("wait_states", "icache_lines", "dcache_lines"):
            if getattr(self, k) < 0:
                raise ValueError(f"{k} must be >= 0, got {getattr(self, k)}")


#: ``--memory`` choices; ``None`` is the zero-wait-state model (no extra cycles)
MEMORY_MODELS = {
    "zero-wait": None,
    "stm32f4-flash": FlashModel("stm32f4-flash", 168.0, 5, 16, 64, 8, True, 0x00400000),
}


def _lru_touch(cache: OrderedDict, line: int, size: int) -> bool:
    """True on a hit; on a miss insert ``line`` (evicting the least recently used)."""
    if line in cache:
        cache.move_to_end(line)
        return True
    if size > 0:
        cache[line] = None
        if len(cache) > size:
            cache.popitem(last=False)
    return False


def flash_stalls(model: FlashModel, pcs: np.ndarray, cycles: np.ndarray, data_addr: np.ndarray,
                 data_at: np.ndarray, flush_at: np.ndarray | None = None) -> tuple[np.ndarray, dict]:
    """Stall cycles per executed instruction under ``model``.

    Parameters
    ----------
    pcs : (N,) ints
        Executed instruction addresses in order.
    cycles : (N,) ints
        Zero-wait cycles of each instruction (the time base for the prefetch buffer).
    data_addr, data_at : (M,) ints
        Address of every data read and the index (into ``pcs``) of the instruction it is
        charged to; reads at or above ``model.flash_end`` cost nothing.
    flush_at : (K,) ints, optional
        Instruction indices before which both caches and the prefetch buffer are emptied:
        each measured call starts cold (the bench drives a law many times in a row, which a
        controller never does; cold at every call is the bound's assumption).

    Returns
    -------
    stalls : (N,) int64
        Extra cycles charged to each instruction (instruction side at the instruction that
        enters a line, data side at ``data_at``).
    counts : dict
        ``i_hits``, ``i_prefetch``, ``i_misses``, ``d_hits``, ``d_misses`` over the trace.
    """
    pcs = np.asarray(pcs, np.int64)
    n = pcs.size
    ws = model.wait_states
    shift = int(model.line_bytes).bit_length() - 1
    stalls = np.zeros(n, np.int64)
    counts = dict(i_hits=0, i_prefetch=0, i_misses=0, d_hits=0, d_misses=0)
    # data side first: its stalls shift the instruction side's clock
    dc: OrderedDict = OrderedDict()
    da = np.asarray(data_addr, np.int64)
    dat = np.asarray(data_at, np.int64)
    inflash = da < model.flash_end
    flush = np.zeros(0, np.int64) if flush_at is None else np.unique(np.asarray(flush_at, np.int64))
    # epoch of each event: the number of flushes at or before it
    d_epoch = np.searchsorted(flush, dat[inflash], side="right").tolist()
    cur = 0
    for line, at, ep in zip((da[inflash] >> shift).tolist(), dat[inflash].tolist(), d_epoch):
        if ep != cur:
            dc.clear()
            cur = ep
        if _lru_touch(dc, line, model.dcache_lines):
            counts["d_hits"] += 1
        else:
            counts["d_misses"] += 1
            stalls[at] += ws
    # instruction side: only where execution enters a new line in flash
    line = pcs >> shift
    enter = np.ones(n, bool)
    enter[1:] = line[1:] != line[:-1]
    enter[flush[flush < n]] = True
    enter &= pcs < model.flash_end
    ev = np.flatnonzero(enter)
    # start time of each instruction without the instruction-side stalls (added as we go)
    t0 = np.concatenate([[0], np.cumsum(np.asarray(cycles, np.int64) + stalls)[:-1]])
    ic: OrderedDict = OrderedDict()
    pf_line, pf_ready, extra = -1, 0, 0
    i_epoch = np.searchsorted(flush, ev, side="right").tolist()
    cur = 0
    for i, ln, t, ep in zip(ev.tolist(), line[ev].tolist(), t0[ev].tolist(), i_epoch):
        t += extra
        if ep != cur:
            ic.clear()
            pf_line, cur = -1, ep
        if _lru_touch(ic, ln, model.icache_lines):
            counts["i_hits"] += 1
            s = 0
        elif model.prefetch and ln == pf_line:
            counts["i_prefetch"] += 1
            s = max(0, pf_ready - t - 1)
        else:
            counts["i_misses"] += 1
            s = ws
        if s:
            stalls[i] += s
            extra += s
        if model.prefetch and pf_line != ln + 1:
            # the prefetch buffer reads the next line from when this one is delivered
            pf_line, pf_ready = ln + 1, t + s + ws + 1
    return stalls, counts


def memory_model(name: str, clock_mhz: float) -> FlashModel | None:
    """The model ``--memory name`` at ``clock_mhz`` (``None``: zero wait states).

    ``stm32f4-flash``: the wait states follow RM0090 table 10 (2.7–3.6 V): one per started
    30 MHz above the first, 5 at 150–168 MHz; a clock above 168 MHz is refused (the part's
    maximum).
    """
    if name not in MEMORY_MODELS:
        raise ValueError(f"--memory: unknown model {name!r}; choose one of {', '.join(MEMORY_MODELS)}")
    base = MEMORY_MODELS[name]
    if base is None:
        return None
    if clock_mhz > base.clock_mhz:
        raise ValueError(f"--memory {name}: the STM32F407 runs at most {base.clock_mhz:g} MHz, "
                         f"--clock-mhz is {clock_mhz:g}")
    ws = max(0, int(np.ceil(clock_mhz / 30.0)) - 1)
    return replace(base, clock_mhz=float(clock_mhz), wait_states=ws)
