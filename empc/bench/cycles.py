"""Disassembly of an ELF and the Cortex-M4 cycle model (zero wait-state memory)."""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .tools import BenchError, Tools, run_tool

__all__ = ["CYCLE_MODEL", "KIND_CODES", "classify", "is_multiply", "Disassembly", "cycles_of", "instruction_cycles"]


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


_MULTIPLY = {"vmul", "vnmul"} | _VMAC | _MUL


def is_multiply(mnem: str) -> bool:
    """True for an instruction that performs one multiply(-add) of the maths (float or integer)."""
    m = mnem.lower()
    if m.startswith("v"):
        return (_base(m.split(".")[0], _MULTIPLY) or m.split(".")[0]) in _MULTIPLY
    return _base(m, _MUL) is not None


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
    mac: np.ndarray = None  # True for a multiply (one multiply-add of the maths: VMUL/VMLA/VFMA..., MUL/MLA/SMULL...)

    @classmethod
    def of(cls, elf: Path, tools: Tools, log=None) -> "Disassembly":
        text = run_tool([tools.arm_objdump, "-d", str(elf)], "arm-none-eabi-objdump", log).stdout
        addr, size, func, kind, elo, ehi, wpc, mac = [], [], [], [], [], [], [], []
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
            mac.append(is_multiply(mnem))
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
                   arr(elo, np.int64), arr(ehi, np.int64), arr(wpc, bool), funcs, start, calls, indirect, prologue,
                   arr(mac, bool))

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




def instruction_cycles(dis: Disassembly, pcs: np.ndarray, chunk: int = 1 << 21) -> np.ndarray:
    """High-end zero-wait cycles of every executed instruction of the trace ``pcs`` (int32)."""
    pcs = np.asarray(pcs, np.int64)
    out = np.zeros(pcs.size, np.int32)
    for a in range(0, pcs.size, chunk):
        b = min(a + chunk, pcs.size)
        a0 = max(a - 1, 0)
        win = pcs[a0:min(b + 1, pcs.size)]
        idx = dis.index_of(win)
        _, hi = cycles_of(dis, idx, np.append(win[1:], -1))
        out[a:b] = hi[a - a0:a - a0 + b - a]
    return out
