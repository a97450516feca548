"""The one home of C compilation: compiler discovery, the strict flag set, cffi modules.

* :func:`find_compiler` — the host C compiler (``$CC``, ``gcc``, ``cc``);
  :func:`find_arm_toolchain` — the GNU Arm Embedded tools (``arm-none-eabi-*``).
  A missing tool raises :class:`CompilerNotFound` naming it: callers (tests) fail, never pass.
* :data:`STRICT_FLAGS` — the flags every generated source must compile cleanly with
  (C99, every warning an error); :data:`UB_TRAP_FLAGS` — the undefined-behaviour sanitizer in
  trapping mode plus ``-fno-wrapv`` (Python's own CFLAGS define signed overflow; the target
  does not, so it is switched off and any UB kills the process with SIGILL instead of passing);
  :data:`M4_FLAGS` — the Cortex-M4F target.
* :func:`compile_strict` — compile each source alone with the strict flags (objects discarded).
* :func:`load_cffi` — compile sources into a **fresh, uniquely named** cffi extension module in a
  fresh folder and load it (a module of the same name rebuilt in one process would silently be
  the old code).
* :func:`header_cdef` — the cffi declarations of a generated or handwritten header, derived from
  the header text itself (the one mechanism for every cdef); :func:`runtime_cdef` adds the
  runtime's own typedefs and struct layouts from ``c_runtime/`` (see :mod:`empc.runtime`).
"""

from __future__ import annotations

import importlib.util
import os
import re
import shutil
import subprocess
import tempfile
import uuid
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType

__all__ = ["CompilerNotFound", "STRICT_FLAGS", "UB_TRAP_FLAGS", "M4_FLAGS", "ArmToolchain",
           "find_compiler", "find_arm_toolchain", "compile_strict", "load_cffi", "header_cdef"]

#: Every generated and handwritten source compiles cleanly with these (and ``-Wconversion``
#: is checked by the tests on top).
STRICT_FLAGS = ("-std=c99", "-Wall", "-Wextra", "-Wpedantic", "-Werror")
#: Undefined behaviour traps (SIGILL) instead of passing silently.
UB_TRAP_FLAGS = ("-fno-wrapv", "-fsanitize=undefined", "-fsanitize-undefined-trap-on-error")
#: Cortex-M4F, hard float (the benchmark target and the CMake toolchain file).
M4_FLAGS = ("-mcpu=cortex-m4", "-mthumb", "-mfpu=fpv4-sp-d16", "-mfloat-abi=hard")


class CompilerNotFound(RuntimeError):
    """A C compiler or tool empc needs is not on this machine."""


def find_compiler() -> str:
    """Absolute path of the host C compiler: ``$CC``, else ``gcc``, else ``cc``.

    Raises
    ------
    CompilerNotFound
        None of them is on ``PATH``.
    """
    for cand in (os.environ.get("CC"), "gcc", "cc"):
        if cand and shutil.which(cand):
            return shutil.which(cand)
    raise CompilerNotFound("no C compiler found ($CC, gcc, cc); the C tests cannot run")


@dataclass(frozen=True)
class ArmToolchain:
    """Paths of the GNU Arm Embedded programs (``gcc``, ``objdump``, ``nm``, ``size``)."""

    gcc: str
    objdump: str
    nm: str
    size: str


def find_arm_toolchain(prefix: str = "arm-none-eabi-") -> ArmToolchain:
    """Locate ``<prefix>gcc``, ``objdump``, ``nm`` and ``size``.

    Raises
    ------
    CompilerNotFound
        Naming every missing program and the Debian packages that provide them.
    """
    found, missing = {}, []
    for key in ("gcc", "objdump", "nm", "size"):
        path = shutil.which(prefix + key)
        if path is None:
            missing.append(prefix + key)
        found[key] = path
    if missing:
        raise CompilerNotFound(f"{', '.join(missing)} not on PATH (Debian: gcc-arm-none-eabi, "
                               "libnewlib-arm-none-eabi)")
    return ArmToolchain(**found)


def compile_strict(sources, include_dir, extra: tuple[str, ...] = ()) -> None:
    """Compile each source alone with :data:`STRICT_FLAGS` (+ ``extra``); objects are discarded.

    Raises
    ------
    CompilerNotFound
        No host compiler.
    RuntimeError
        With the compiler's output, on any warning or error.
    """
    cc = find_compiler()
    with tempfile.TemporaryDirectory() as tmp:
        for src in sources:
            cmd = [cc, *STRICT_FLAGS, *extra, "-I", str(include_dir), "-c", str(src),
                   "-o", str(Path(tmp) / (Path(src).stem + ".o"))]
            res = subprocess.run(cmd, capture_output=True, text=True)
            if res.returncode != 0:
                raise RuntimeError(f"strict compile of {src} failed:\n{res.stdout}{res.stderr}")


def load_cffi(cdef: str, source: str, sources, include_dirs, workdir, *, prefix: str = "_empc",
              extra_compile_args: tuple[str, ...] = ("-O2",), sanitize: bool = True,
              strict: bool = True) -> ModuleType:
    """Build and import a fresh cffi extension module; returns it (``mod.ffi``, ``mod.lib``).

    Parameters
    ----------
    cdef : str
        The declarations Python sees (:func:`header_cdef`).
    source : str
        The C text of the module itself (usually ``#include`` lines).
    sources, include_dirs : sequences of paths
        C files compiled into the module and the include path.
    workdir : path or None
        The module goes into a new uniquely named sub-folder of it (``None``: a new temporary
        folder).
    prefix : str
        Start of the module name; a random tag makes it unique.
    extra_compile_args : tuple of str
        Added to ``-std=c99``.
    sanitize : bool
        Build with :data:`UB_TRAP_FLAGS` (else only ``-fno-wrapv``).
    strict : bool
        First compile every source alone with :data:`STRICT_FLAGS` (the module's own cffi glue
        is not pedantic-clean, so the module is built without them).

    Raises
    ------
    CompilerNotFound
        No host compiler.
    """
    import cffi

    find_compiler()
    sources = [Path(s) for s in sources]
    include_dirs = [Path(i) for i in include_dirs]
    if strict and sources:
        compile_strict(sources, include_dirs[0], tuple(f"-I{i}" for i in include_dirs[1:]))
    tag = uuid.uuid4().hex[:12]
    root = Path(workdir) if workdir is not None else Path(tempfile.mkdtemp(prefix="empc_cffi_"))
    build_dir = root / f"cffi_{tag}"
    build_dir.mkdir(parents=True)
    ffi = cffi.FFI()
    ffi.cdef(cdef)
    modname = f"{prefix}_{tag}"
    flags = UB_TRAP_FLAGS if sanitize else UB_TRAP_FLAGS[:1]
    ffi.set_source(modname, source, sources=[str(s) for s in sources],
                   include_dirs=[str(i) for i in include_dirs],
                   extra_compile_args=["-std=c99", *flags[:1], *extra_compile_args, *flags[1:]])
    path = ffi.compile(tmpdir=str(build_dir), verbose=False)
    spec = importlib.util.spec_from_file_location(modname, path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


_COMMENT = re.compile(r"/\*.*?\*/|//[^\n]*", re.S)


def header_cdef(text: str, defines: dict[str, int] | None = None) -> str:
    """cffi declarations of a C header, taken from the header's own text.

    Comments, include guards, ``#include``/``#if*``/``#endif`` lines are dropped; every
    ``#define NAME <integer>`` is kept (cffi exposes it as a constant) and substituted where it
    sizes an array (cffi needs literal sizes); other ``#define`` lines (macros) are dropped.
    ``defines`` gives the values of constants defined in other headers (e.g. the runtime
    limits of :mod:`empc.runtime`).
    """
    consts = dict(defines or {})
    out: list[str] = []
    for line in _COMMENT.sub("", text).splitlines():
        s = line.strip()
        if not s:
            continue
        if s.startswith("#"):
            m = re.match(r"#\s*define\s+(\w+)\s+\(?(?:\(\w+\))?\s*(-?(?:0x[0-9A-Fa-f]+|\d+))[uUlL]*\)?\s*$", s)
            if m and not m.group(1).endswith("_H"):
                consts[m.group(1)] = int(m.group(2), 0)
                out.append(f"#define {m.group(1)} {consts[m.group(1)]}")
            continue
        out.append(line.rstrip())
    body = "\n".join(out)
    if consts:
        pat = re.compile(r"\[\s*(" + "|".join(map(re.escape, sorted(consts, key=len, reverse=True))) + r")\s*\]")
        body = pat.sub(lambda m: f"[{consts[m.group(1)]}]", body)
    return body + "\n"
