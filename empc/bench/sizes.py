"""Sizes of objects and linked ELFs, and the static worst-case stack."""

from __future__ import annotations

import re
from pathlib import Path

from .cycles import Disassembly
from .tools import BenchError, Tools, run_tool

__all__ = ["symbols_of", "object_sizes", "all_symbols", "linked_of", "linked_size", "static_stack", "address_taken"]


def symbols_of(obj: Path, tools: Tools) -> set[str]:
    out = run_tool([tools.arm_nm, "--defined-only", str(obj)], "arm-none-eabi-nm").stdout
    return {ln.split()[-1] for ln in out.splitlines() if len(ln.split()) == 3 and ln.split()[1] in "tTwW"}


def object_sizes(tools, objs, log=None) -> dict:
    out = run_tool([tools.arm_size, "-t", *[str(o) for o in objs]], "arm-none-eabi-size", log).stdout
    tot = out.strip().splitlines()[-1].split()
    text, data, bss = int(tot[0]), int(tot[1]), int(tot[2])
    return {"text": text, "data": data, "bss": bss, "flash": text + data, "ram": data + bss}


def all_symbols(objs, tools) -> set[str]:
    names = set()
    for o in objs:
        out = run_tool([tools.arm_nm, "--defined-only", str(o)], "arm-none-eabi-nm").stdout
        names |= {ln.split()[-1] for ln in out.splitlines() if len(ln.split()) == 3}
    return names


def linked_of(tools, elf: Path, symbols: set[str]) -> dict:
    """Bytes the linked ELF keeps of ``symbols`` (after --gc-sections): flash and RAM."""
    out = run_tool([tools.arm_nm, "-S", "--defined-only", str(elf)], "arm-none-eabi-nm").stdout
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


def linked_size(tools, elf: Path, symbols: set[str]) -> int:
    """Bytes of the linked symbols (code and read-only data) not in ``symbols``: what the C
    library and libgcc add (memcpy, sqrtf, malloc ...)."""
    out = run_tool([tools.arm_nm, "-S", "--defined-only", str(elf)], "arm-none-eabi-nm").stdout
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


def address_taken(tools, objs) -> set[str]:
    """Functions referenced from data (function-pointer tables) in ``objs``."""
    out = set()
    for o in objs:
        txt = run_tool([tools.arm_objdump, "-r", str(o)], "arm-none-eabi-objdump -r").stdout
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


