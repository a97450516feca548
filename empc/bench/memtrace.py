"""Instruction and data-address trace of a harness ELF under Unicorn (for the memory model).

qemu's ``-d exec,nochain`` log gives the executed instructions but no data addresses; qemu
here ships no TCG plugins. Unicorn (the qemu CPU core as a library, ``pip install unicorn``)
runs the same ELF on its Cortex-M4 model (Thumb-2, FPv4-SP) with hooks: one per executed
translation block (start address and byte size: the instructions inside are read from the
disassembly) and one per data read from the flash region (``[0, FLASH_END)``, where code
and ``.rodata`` live). Semihosting (``bkpt 0xab``: SYS_WRITE0, SYS_EXIT) is served by the
hook on the breakpoint exception. :func:`trace_elf` returns the trace; its instruction count
per call is checked against qemu's by :func:`empc.bench.run.run_bench`.

Unicorn 2.1.4 computes wrong load results while a memory-read hook is installed (an ``ldrb``
of the observer's reset code returned ``0x1f75c1``, and the run then read unmapped memory);
2.1.1–2.1.3 run the same ELF correctly, so ``pyproject.toml`` excludes 2.1.4. The
instruction-count cross-check against qemu is what catches such a divergence.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .tools import BenchError

__all__ = ["FLASH_END", "RAM_BASE", "RAM_SIZE", "Trace", "trace_elf"]

#: the harness's memory map (``bench_harness_an386.ld``): code and read-only data below
#: FLASH_END, RAM (data, bss, heap, stack) at RAM_BASE
FLASH_END = 0x00400000
RAM_BASE, RAM_SIZE = 0x20000000, 0x00400000
#: System Control Space (the start-up writes CPACR to enable the FPU): plain memory here
SCS_BASE, SCS_SIZE = 0xE000E000, 0x1000
SH_WRITE0, SH_EXIT = 0x04, 0x18
EXCP_BKPT = 7


@dataclass(frozen=True)
class Trace:
    """What one run executed.

    Attributes
    ----------
    pcs : (N,) uint32
        Address of every executed instruction, in order.
    data_addr : (M,) uint32
        Address of every data read below :data:`FLASH_END`, in order.
    data_at : (M,) int64
        Index into ``pcs`` of the first instruction of the block that made each read.
    console : str
        Semihosting output.
    """

    pcs: np.ndarray
    data_addr: np.ndarray
    data_at: np.ndarray
    console: str


def _load_segments(elf: Path):
    """``(entry, [(paddr, bytes)])`` of the ELF's PT_LOAD segments (ELF32, little endian)."""
    raw = elf.read_bytes()
    if raw[:4] != b"\x7fELF" or raw[4] != 1 or raw[5] != 1:
        raise BenchError(f"{elf.name}: not a 32-bit little-endian ELF")
    entry, phoff = struct.unpack_from("<II", raw, 24)[0], struct.unpack_from("<I", raw, 28)[0]
    phentsize, phnum = struct.unpack_from("<HH", raw, 42)
    segs = []
    for i in range(phnum):
        p_type, p_offset, _vaddr, p_paddr, p_filesz, _memsz, _flags, _align = struct.unpack_from(
            "<8I", raw, phoff + i * phentsize)
        if p_type == 1 and p_filesz:
            segs.append((p_paddr, raw[p_offset:p_offset + p_filesz]))
    return entry, segs


def trace_elf(elf: Path, instr_addr: np.ndarray, max_instructions: int = 200_000_000) -> Trace:
    """Run ``elf`` under Unicorn from its reset vector and record the trace.

    ``instr_addr`` is the sorted array of instruction addresses of the ELF
    (:attr:`empc.bench.cycles.Disassembly.addr`); a block's instructions are those in
    ``[start, start + size)``.
    """
    try:
        import unicorn as uc
        from unicorn import arm_const as A
    except ImportError:
        raise BenchError("--memory stm32f4-flash needs the Python package unicorn (pip install unicorn)") from None
    _, segs = _load_segments(elf)
    mu = uc.Uc(uc.UC_ARCH_ARM, uc.UC_MODE_THUMB | uc.UC_MODE_MCLASS)
    mu.ctl_set_cpu_model(A.UC_CPU_ARM_CORTEX_M4)
    mu.mem_map(0, FLASH_END)
    mu.mem_map(RAM_BASE, RAM_SIZE)
    mu.mem_map(SCS_BASE, SCS_SIZE)
    for addr, data in segs:
        mu.mem_write(addr, data)
    sp0, reset = struct.unpack("<II", bytes(mu.mem_read(0, 8)))
    blocks: list[tuple[int, int]] = []
    reads: list[tuple[int, int]] = []
    console: list[str] = []
    state = {"exit": None}

    def on_block(m, address, size, _u):
        blocks.append((address, size))

    def on_read(m, _access, address, _size, _value, _u):
        reads.append((len(blocks) - 1, address))

    def read_cstr(addr):
        out = bytearray()
        while len(out) < 1 << 16:
            b = bytes(m_read(addr + len(out), 64))
            z = b.find(b"\0")
            if z >= 0:
                out += b[:z]
                break
            out += b
        return out.decode(errors="replace")

    m_read = mu.mem_read

    def on_intr(m, intno, _u):
        pc = m.reg_read(A.UC_ARM_REG_PC)
        if intno != EXCP_BKPT:
            state["exit"] = f"exception {intno} at {pc:#x}"
            m.emu_stop()
            return
        op, arg = m.reg_read(A.UC_ARM_REG_R0), m.reg_read(A.UC_ARM_REG_R1)
        if op == SH_WRITE0:
            console.append(read_cstr(arg))
            m.reg_write(A.UC_ARM_REG_R0, 0)
        elif op == SH_EXIT:
            state["exit"] = arg
            m.emu_stop()
            return
        else:
            state["exit"] = f"semihosting call {op:#x}"
            m.emu_stop()
            return
        # continue after the 2-byte bkpt (Unicorn leaves the PC on it)
        if bytes(m_read(pc, 2)) == b"\xab\xbe":
            m.reg_write(A.UC_ARM_REG_PC, (pc + 2) | 1)

    mu.hook_add(uc.UC_HOOK_BLOCK, on_block)
    mu.hook_add(uc.UC_HOOK_MEM_READ, on_read, begin=0, end=FLASH_END - 1)
    mu.hook_add(uc.UC_HOOK_INTR, on_intr)
    mu.reg_write(A.UC_ARM_REG_SP, sp0)
    try:
        mu.emu_start(reset | 1, 0xFFFFFFFF, count=max_instructions)
    except uc.UcError as exc:
        raise BenchError(f"Unicorn run of {elf.name} failed: {exc} at pc "
                         f"{mu.reg_read(A.UC_ARM_REG_PC):#x}") from None
    text = "".join(console)
    if state["exit"] != 0x20026 or "END" not in text:
        raise BenchError(f"Unicorn run of {elf.name} did not exit cleanly ({state['exit']!r}); "
                         f"console: {text[-500:]!r}")
    b = np.array(blocks, np.int64).reshape(-1, 2)
    i0 = np.searchsorted(instr_addr, b[:, 0])
    i1 = np.searchsorted(instr_addr, b[:, 0] + b[:, 1])
    if np.any(instr_addr[np.minimum(i0, instr_addr.size - 1)] != b[:, 0]):
        raise BenchError(f"{elf.name}: a Unicorn block starts off an instruction boundary")
    counts = i1 - i0
    starts = np.repeat(i0 - np.concatenate([[0], np.cumsum(counts)[:-1]]), counts)
    pcs = instr_addr[np.arange(counts.sum()) + starts].astype(np.uint32)
    first_of_block = np.concatenate([[0], np.cumsum(counts)[:-1]])
    r = np.array(reads, np.int64).reshape(-1, 2)
    return Trace(pcs, r[:, 1].astype(np.uint32), first_of_block[r[:, 0]].astype(np.int64), text)
