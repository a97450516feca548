"""The facts of the C runtime, read from its headers: the one definition Python uses.

The handwritten headers in ``c_runtime/`` are the single source. At import this module parses

* the status bits (the ``EMPC_STATUS_*`` enum of ``empc_types.h``): :data:`STATUS` and one
  constant per bit (:data:`STATUS_SATURATED` ... :data:`STATUS_FALLBACK`);
* the integer ``#define`` constants of every header (:data:`DEFINES`), among them the runtime
  limits :data:`CTL_MAX_X`, :data:`CTL_MAX_U`, :data:`CTL_MAX_THETA` (controller),
  :data:`OBS_MAX_DELAY` (observer), :data:`LAW_NONE` (no law) and :data:`Q31_MAX`;
* the struct layouts and function prototypes, for cffi (:func:`runtime_cdef`).

It also models, once, the runtime's rounding rule (``empc_fixed.c``): :func:`round_half_away`
(:math:`\\operatorname{rnd}(v) = \\operatorname{sign}(v)\\lfloor |v| + 1/2 \\rfloor`),
:func:`rshift_round` (``empc_rshift_round_q63``: :math:`\\operatorname{rnd}(a\\,2^{-k})` on the
unsigned magnitude, :math:`k` clamped to 62, the result to :math:`2^{63}-1`) and
:func:`sat_q31` (symmetric saturation to :math:`\\pm(2^{31}-1)`).
``tests/test_runtime_facts.py`` compiles C that prints the same facts and compares.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

__all__ = ["RUNTIME_DIR", "STATUS", "DEFINES", "STATUS_OK", "STATUS_SATURATED", "STATUS_MEAS_NAN",
           "STATUS_MEAS_RANGE", "STATUS_PREDICT_ONLY", "STATUS_BAD_ARG", "STATUS_CLAMPED",
           "STATUS_FALLBACK", "CTL_MAX_X", "CTL_MAX_U", "CTL_MAX_THETA", "OBS_MAX_DELAY",
           "LAW_NONE", "Q31_MAX", "TYPES_CDEF", "runtime_cdef", "round_half_away", "rnd",
           "rshift_round", "sat_q31", "status_names"]

#: ``c_runtime/`` (handwritten C, copied verbatim into every build).
RUNTIME_DIR = Path(__file__).resolve().parent / "c_runtime"

_COMMENT = re.compile(r"/\*.*?\*/|//[^\n]*", re.S)
_INT = r"(-?(?:0x[0-9A-Fa-f]+|\d+))[uUlL]*"


def _headers() -> dict[str, str]:
    out = {p.name: _COMMENT.sub("", p.read_text()) for p in sorted(RUNTIME_DIR.glob("*.h"))}
    if "empc_types.h" not in out:
        raise ImportError(f"empc.runtime: empc_types.h not found in {RUNTIME_DIR}")
    return out


_H = _headers()


def _parse_defines(texts) -> dict[str, int]:
    d: dict[str, int] = {}
    pat = re.compile(r"^[ \t]*#[ \t]*define[ \t]+(\w+)[ \t]+\(*(?:\([\w ]+\))?" + _INT + r"\)*[ \t]*$", re.M)
    for t in texts:
        for m in pat.finditer(t):
            d[m.group(1)] = int(m.group(2), 0)
    return d


def _parse_status(text: str) -> dict[str, int]:
    m = re.search(r"enum\s*\{([^}]*EMPC_STATUS_OK[^}]*)\}", text)
    if m is None:
        raise ImportError("empc.runtime: the EMPC_STATUS_* enum is missing from empc_types.h")
    bits: dict[str, int] = {}
    for name, expr in re.findall(r"EMPC_STATUS_(\w+)\s*=\s*([^,]+)", m.group(1)):
        e = expr.strip()
        sh = re.fullmatch(r"1\s*<<\s*(\d+)", e)
        bits[name] = 1 << int(sh.group(1)) if sh else int(e, 0)
    return bits


#: ``{"SATURATED": 1, ...}``: every ``EMPC_STATUS_*`` bit of ``empc_types.h``.
STATUS: dict[str, int] = _parse_status(_H["empc_types.h"])
#: Every integer ``#define`` of the runtime headers.
DEFINES: dict[str, int] = _parse_defines(_H.values())

STATUS_OK = STATUS["OK"]
STATUS_SATURATED = STATUS["SATURATED"]
STATUS_MEAS_NAN = STATUS["MEAS_NAN"]
STATUS_MEAS_RANGE = STATUS["MEAS_RANGE"]
STATUS_PREDICT_ONLY = STATUS["PREDICT_ONLY"]
STATUS_BAD_ARG = STATUS["BAD_ARG"]
STATUS_CLAMPED = STATUS["CLAMPED"]
STATUS_FALLBACK = STATUS["FALLBACK"]

CTL_MAX_X = DEFINES["EMPC_CTL_MAX_X"]
CTL_MAX_U = DEFINES["EMPC_CTL_MAX_U"]
CTL_MAX_THETA = DEFINES["EMPC_CTL_MAX_THETA"]
OBS_MAX_DELAY = DEFINES["EMPC_OBS_MAX_DELAY"]
LAW_NONE = DEFINES["EMPC_LAW_NONE"]
Q31_MAX = DEFINES["EMPC_Q31_MAX"]


def status_names(st: int) -> list[str]:
    """Names of the bits set in status word ``st`` (``[]`` for OK)."""
    return [n for n, b in STATUS.items() if b and int(st) & b]


def _all() -> str:
    return "\n".join(_H.values())


def _sizes(text: str) -> str:
    pat = re.compile(r"\[\s*(" + "|".join(map(re.escape, sorted(DEFINES, key=len, reverse=True))) + r")\s*\]")
    return pat.sub(lambda m: f"[{DEFINES[m.group(1)]}]", text)


#: The runtime's scalar typedefs (``empc_types.h``), as cffi declarations.
TYPES_CDEF = "".join(f"typedef {t} {n};\n" for t, n in
                     re.findall(r"typedef\s+(\w+)\s+(\w+)\s*;", _H["empc_types.h"]))


def runtime_cdef(types=(), functions=(), *, typedefs: bool = True) -> str:
    """cffi declarations of runtime structs and functions, cut from the headers.

    Returns :data:`TYPES_CDEF` (unless ``typedefs`` is false), then the ``typedef struct {...} NAME;`` of each of ``types``
    (array sizes given by runtime constants replaced by their values), then the prototype of
    each of ``functions``. Raises ``KeyError`` naming a type or function no header declares.
    """
    text = _all()
    parts = [TYPES_CDEF] if typedefs else []
    for t in types:
        m = re.search(r"typedef\s+struct\s*\{[^{}]*\}\s*" + re.escape(t) + r"\s*;", text)
        if m is None:
            raise KeyError(f"runtime_cdef: no struct {t!r} in {RUNTIME_DIR}")
        parts.append(" ".join(_sizes(m.group(0)).split()) + "\n")
    for f in functions:
        m = re.search(r"(?:^|[;}\n])\s*([A-Za-z_][\w \*]*?\b" + re.escape(f) + r"\s*\([^;{)]*\)\s*;)", text)
        if m is None:
            raise KeyError(f"runtime_cdef: no prototype of {f!r} in {RUNTIME_DIR}")
        parts.append(" ".join(m.group(1).split()) + "\n")
    return "".join(parts)


# ----------------------------------------------------------------- the rounding rule (empc_fixed.c)

def round_half_away(v) -> np.ndarray:
    """:math:`\\operatorname{sign}(v)\\lfloor |v| + 1/2\\rfloor` as float64 (exact for |v| < 2^52)."""
    v = np.asarray(v, dtype=np.float64)
    return np.sign(v) * np.floor(np.abs(v) + 0.5)


def rnd(v) -> np.ndarray:
    """:func:`round_half_away` as int64 (no clamping: callers saturate with :func:`sat_q31`)."""
    return round_half_away(v).astype(np.int64)


def rshift_round(acc, k) -> np.ndarray:
    """``empc_rshift_round_q63``: :math:`\\operatorname{rnd}(acc\\cdot 2^{-k})`, int64 arrays.

    On the unsigned magnitude ``m``: ``(m >> k) + ((m >> (k-1)) & 1)`` (which is
    :math:`\\lfloor (m + 2^{k-1}) / 2^k \\rfloor` without overflow); ``k`` is clamped to 62,
    the result to :math:`2^{63}-1` (so ``INT64_MIN`` is defined), then the sign is put back.
    """
    acc = np.asarray(acc, dtype=np.int64)
    k = np.minimum(np.asarray(k, dtype=np.uint64), np.uint64(62))
    with np.errstate(over="ignore"):
        u = acc.astype(np.uint64)
        mag = np.where(acc < 0, np.uint64(0) - u, u)
    km1 = np.maximum(k, np.uint64(1)) - np.uint64(1)
    r = np.where(k > 0, (mag >> k) + ((mag >> km1) & np.uint64(1)), mag)
    r = np.minimum(r, np.uint64(2 ** 63 - 1)).astype(np.int64)
    return np.where(acc < 0, -r, r)


def sat_q31(v) -> tuple[np.ndarray, np.ndarray]:
    """``empc_sat_q31``: clip int64 values to :math:`\\pm(2^{31}-1)`; returns ``(values, saturated)``
    with ``saturated`` a boolean array of the same shape."""
    v = np.asarray(v, dtype=np.int64)
    return np.clip(v, -Q31_MAX, Q31_MAX), np.abs(v) > Q31_MAX
