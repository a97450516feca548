"""Tools the benchmark runs, the flags it compiles with, and its error type."""

from __future__ import annotations

import shutil
import subprocess
from dataclasses import dataclass

from ..toolchain import M4_FLAGS, STRICT_FLAGS, CompilerNotFound, find_arm_toolchain, find_compiler

__all__ = ["BenchError", "Tools", "find_tools", "run_tool", "M4_FLAGS", "STRICT_FLAGS", "TARGET_OPT",
           "QEMU_MACHINE"]


# -fno-tree-loop-distribute-patterns: GCC would turn the runtime's short copy and zeroing
# loops (a few floats) into calls to newlib-nano's byte-wise memmove/memset, several times
# slower than the loop itself; the CMake toolchain file sets the same flag
TARGET_OPT = ("-O3", "-ffunction-sections", "-fdata-sections", "-fno-tree-loop-distribute-patterns")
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
    """Locate the host compiler, the GNU Arm toolchain (:mod:`empc.toolchain`) and qemu; raise
    :class:`BenchError` naming what is missing."""
    missing = []
    try:
        cc = find_compiler()
    except CompilerNotFound:
        cc, missing = None, ["a host C compiler ($CC, gcc or cc)"]
    try:
        arm = find_arm_toolchain()
    except CompilerNotFound as exc:
        arm, missing = None, [*missing, str(exc).split(" not on PATH")[0]]
    qemu = shutil.which("qemu-system-arm")
    if qemu is None:
        missing.append("qemu-system-arm")
    if missing:
        raise BenchError(f"empc bench needs {', '.join(missing)} on PATH (Debian: gcc, gcc-arm-none-eabi, "
                         "libnewlib-arm-none-eabi, qemu-system-arm)")
    return Tools(cc=cc, arm_gcc=arm.gcc, arm_objdump=arm.objdump, arm_nm=arm.nm, arm_size=arm.size, qemu=qemu)


def run_tool(cmd, what: str, log: list | None = None, **kw) -> subprocess.CompletedProcess:
    cmd = [str(c) for c in cmd]
    if log is not None:
        log.append(" ".join(cmd))
    p = subprocess.run(cmd, capture_output=True, text=True, **kw)
    if p.returncode != 0:
        raise BenchError(f"{what} failed (exit {p.returncode}): {' '.join(cmd[:6])} ...\n{p.stderr[-4000:]}")
    return p
