"""Render one explicit MPC law (:class:`~empc.explicit.tree.LawTree`) into C, and build it.

Output files (law name ``ctl``):

* ``ctl_law.h`` — sizes, Q-format exponents and the entry points
  ``ctl_law_step_f32(const float32_t *theta, float32_t *u, uint16_t *law_index)`` and/or
  ``ctl_law_step_q31(const q31_t *theta, q31_t *u, uint16_t *law_index)`` (Q31 tables) and
  ``ctl_law_step_q15(...)`` (Q15 coefficient tables, same q31 arguments);
* ``ctl_law.c`` — ``static const`` tables with fixed-width types and the glue calling
  ``c_runtime/empc_law.c``;
* ``empc_types.h``, ``empc_fixed.{h,c}``, ``empc_law.{h,c}`` copied verbatim.

Every decision (tree, formats, shifts) is made in :mod:`empc.explicit`; the templates print.
The cffi ``cdef`` text (:func:`law_cdef`) is rendered by the same template as the header, so
the two cannot drift apart.
"""

from __future__ import annotations

import os
import uuid
from pathlib import Path

import numpy as np

from ..explicit.fixed import FixedLaw, quantise_tree
from ..explicit.simplify import Budget
from ..explicit.tree import LawTree
from ..runtime import TYPES_CDEF
from ..toolchain import header_cdef
from .render import banner, c_float32, c_ident, c_int, environment, runtime_sources, write_directory

__all__ = ["RUNTIME_FILES", "FORMATS", "render_law", "generate_law", "law_cdef", "build_c_law", "CLaw"]

RUNTIME_FILES = ("empc_types.h", "empc_fixed.h", "empc_fixed.c", "empc_law.h", "empc_law.c")
FORMATS = ("f32", "q31", "q15")
_BITS = {"q31": 31, "q15": 15}
_F32_MAX = float(np.finfo(np.float32).max)


def _check(tree, name, formats, fixed):
    """Validate; returns (formats, {format: FixedLaw}) with defaults quantised here."""
    if not isinstance(tree, LawTree):
        raise ValueError(f"tree must be a LawTree, got {type(tree).__name__}")
    c_ident(name, "name")
    formats = tuple(formats)
    if not formats or any(f not in FORMATS for f in formats) or len(set(formats)) != len(formats):
        raise ValueError(f"formats must be a non-empty subset of {FORMATS}, got {formats!r}")
    given = () if fixed is None else (fixed,) if isinstance(fixed, FixedLaw) else tuple(fixed)
    by_bits = {}
    for fx in given:
        if not isinstance(fx, FixedLaw) or fx.tree is not tree:
            raise ValueError("fixed must be FixedLaw(s) of this tree (quantise_tree(tree, ...))")
        by_bits[fx.coef_bits] = fx
    tabs = {}
    for f in formats:
        if f in _BITS:
            b = _BITS[f]
            tabs[f] = by_bits[b] if b in by_bits else quantise_tree(
                tree, *((next(iter(tabs.values())).theta_exp, next(iter(tabs.values())).u_exp)
                        if tabs else (None, None)), coef_bits=b)
    if len({(tuple(t.theta_exp), tuple(t.u_exp)) for t in tabs.values()}) > 1:
        raise ValueError("fixed: the q31 and q15 tables must use the same theta_exp/u_exp "
                         "(the header states one set of formats)")
    if tabs and (tree.p > 255 or tree.n_u > 255):
        raise ValueError(f"tree: fixed-point tables need p and n_u <= 255, got p={tree.p}, n_u={tree.n_u}")
    st = tree.stats
    for what, v in (("n_nodes", st.n_nodes), ("n_planes", st.n_planes), ("n_laws", st.n_laws),
                    ("n_feas", st.n_feas), ("p", st.p), ("n_u", st.n_u)):
        if v > 0xFFFF:
            raise ValueError(f"tree.{what} = {v} does not fit uint16")
    _check_nodes(tree)
    return formats, tabs


def _check_nodes(tree: LawTree) -> None:
    """Refuse node arrays the generated walk could leave (it runs without index tests).

    Node ``i`` is a leaf when ``node_jump[i] == 0`` and then needs ``node_index[i] < n_laws``;
    an inner node needs ``node_index[i] < n_planes`` and both children ``i + node_jump[i]``,
    ``i + node_jump[i] + 1`` inside the array. Since every jump is at least 1 the walk from
    node 0 then ends at a leaf, whatever the parameter.
    """
    idx, jump = np.asarray(tree.node_index), np.asarray(tree.node_jump)
    n, n_planes = idx.size, min(tree.stats.n_planes, tree.planes.shape[0])
    n_laws = min(tree.stats.n_laws, tree.K.shape[0])
    if n == 0 or jump.size != n:
        raise ValueError(f"tree: node_index and node_jump must have the same nonzero length, got {n} and {jump.size}")
    i = np.arange(n)
    leaf = jump == 0
    bad = np.flatnonzero(leaf & (idx >= n_laws))
    if bad.size:
        raise ValueError(f"tree: leaf node {bad[0]} has law {idx[bad[0]]} >= n_laws = {n_laws}")
    bad = np.flatnonzero(~leaf & ((idx >= n_planes) | (i + jump + 1 >= n)))
    if bad.size:
        k = bad[0]
        raise ValueError(f"tree: inner node {k} (hyperplane {idx[k]}, jump {jump[k]}) is outside the "
                         f"tables (n_planes = {n_planes}, n_nodes = {n})")


def _f32(v):
    x = float(v)
    if np.isinf(x):
        x = _F32_MAX if x > 0 else -_F32_MAX
    return c_float32(x)


def _array(arrays, ctype, name, values, fmt):
    """Add a table; returns its C name, or ``"0"`` for an empty one (C has no empty arrays)."""
    values = list(np.ravel(values))
    if not values:
        return "0"
    f = {"f32": _f32, "i16": lambda v: c_int(v, 16), "i32": lambda v: c_int(v, 32),
         "i64": lambda v: c_int(v, 64),
         "u16": lambda v: f"{int(v)}u", "u8": lambda v: f"{int(v)}u"}[fmt]
    vals = [f(v) for v in values]
    arrays.append(dict(ctype=ctype, name=name, n=len(vals),
                       lines=[", ".join(vals[i:i + 6]) for i in range(0, len(vals), 6)]))
    return name


def _context(tree: LawTree, name: str, formats, fixed: dict) -> dict:
    st = tree.stats
    p, nu = tree.p, tree.n_u
    pre = f"{name}_law"
    arrays, tables = [], []
    sizes = [p, nu, st.n_nodes, st.n_planes, st.n_laws, st.n_feas]
    ni = _array(arrays, "uint16_t", f"{pre}_node_index", tree.node_index, "u16")
    nj = _array(arrays, "uint16_t", f"{pre}_node_jump", tree.node_jump, "u16")
    inputs = dict(name=name, formats=list(formats), theta_min=tree.theta_min, theta_max=tree.theta_max,
                  planes=tree.planes, node_index=tree.node_index, node_jump=tree.node_jump,
                  K=tree.K, k=tree.k, law_center=tree.law_center, feas=tree.feas, feas_tol=tree.feas_tol,
                  u_min=np.nan_to_num(tree.u_min, posinf=_F32_MAX, neginf=-_F32_MAX),
                  u_max=np.nan_to_num(tree.u_max, posinf=_F32_MAX, neginf=-_F32_MAX),
                  u_safe=tree.u_safe)
    if "f32" in formats:
        q = f"{pre}_f32"
        T = tree.f32_tables()
        ptrs = [_array(arrays, "float32_t", f"{q}_{key}", T[key], "f32")
                for key in ("theta_min", "theta_max", "u_min", "u_max", "u_safe", "plane", "feas",
                            "law", "law_center")] + [ni, nj]
        tables.append(dict(ctype="empc_law_f32_t", name=q, sizes=sizes, pointers=ptrs))
    for fmt, fx in fixed.items():
        q = f"{pre}_{fmt}"
        ct, cf = ("q31_t", "i32") if fmt == "q31" else ("q15_t", "i16")
        ptrs = [_array(arrays, "q31_t", f"{q}_theta_min", fx.theta_min_q, "i32"),
                _array(arrays, "q31_t", f"{q}_theta_max", fx.theta_max_q, "i32"),
                _array(arrays, "q31_t", f"{q}_u_min", fx.u_min_q, "i32"),
                _array(arrays, "q31_t", f"{q}_u_max", fx.u_max_q, "i32"),
                _array(arrays, "q31_t", f"{q}_u_safe", fx.u_safe_q, "i32"),
                _array(arrays, ct, f"{q}_plane_coef", fx.plane_coef, cf),
                _array(arrays, "q63_t", f"{q}_plane_off", fx.plane_off, "i64"),
                _array(arrays, ct, f"{q}_feas_coef", fx.feas_coef, cf),
                _array(arrays, "q63_t", f"{q}_feas_off", fx.feas_off, "i64"),
                _array(arrays, ct, f"{q}_law_coef", fx.law_coef, cf),
                _array(arrays, "q63_t", f"{q}_law_bias", fx.law_bias, "i64"),
                _array(arrays, "uint8_t", f"{q}_law_rsh", fx.law_rsh, "u8"), ni, nj]
        tables.append(dict(ctype=f"empc_law_{fmt}_t", name=q, sizes=sizes, pointers=ptrs))
        inputs[fmt] = dict(theta_exp=fx.theta_exp, u_exp=fx.u_exp, plane_coef=fx.plane_coef,
                           plane_off=[int(v) for v in fx.plane_off], law_coef=fx.law_coef,
                           law_bias=[int(v) for v in fx.law_bias.ravel()], law_rsh=fx.law_rsh,
                           feas_coef=fx.feas_coef, feas_off=[int(v) for v in fx.feas_off])
    pwa = tree.pwa
    return dict(
        banner=banner(inputs), name=name, NAME=name.upper(), formats=list(formats), p=p, n_u=nu,
        n_regions=st.n_regions, n_laws=st.n_laws, depth=st.depth, n_nodes=st.n_nodes,
        n_planes=st.n_planes, n_feas=st.n_feas,
        theta_names=list(pwa.theta_names) or [f"theta{j}" for j in range(p)],
        u_names=list(pwa.u_names) or [f"u{i}" for i in range(nu)],
        theta_exp=[int(v) for v in next(iter(fixed.values())).theta_exp] if fixed else [],
        u_exp=[int(v) for v in next(iter(fixed.values())).u_exp] if fixed else [],
        arrays=arrays, tables=tables)


def render_law(tree: LawTree, name: str, *, formats=("f32",), fixed=None,
               budget: Budget | None = None, with_runtime: bool = True) -> dict[str, str]:
    """Render the law; returns ``{file name: text}`` (deterministic: same input, same bytes).

    Parameters
    ----------
    tree : LawTree
    name : str
        Controller name (a C identifier), the prefix of every generated symbol.
    formats : subset of ``("f32", "q31", "q15")``
        Table formats to emit (float32 by default; ``q15`` = Q15 coefficient tables with q31
        parameters and outputs).
    fixed : FixedLaw or sequence of FixedLaw, optional
        Fixed-point tables (default ``quantise_tree(tree, coef_bits=31 or 15)``).
    budget : Budget, optional
        ``max_bytes`` is checked against the tables of every emitted format.
    """
    formats, fixed = _check(tree, name, formats, fixed)
    if budget is not None:
        if "f32" in formats:
            budget.check("max_bytes", tree.stats.bytes_f32)
        if "q31" in formats:
            budget.check("max_bytes", tree.stats.bytes_q31)
        if "q15" in formats:
            budget.check("max_bytes", tree.stats.bytes_q15)
    ctx = _context(tree, name, formats, fixed)
    env = environment()
    files = {
        f"{name}_law.h": env.get_template("law.h.j2").render(**ctx),
        f"{name}_law.c": env.get_template("law.c.j2").render(**ctx),
    }
    if with_runtime:
        files.update(runtime_sources(RUNTIME_FILES))
    return files


def generate_law(tree: LawTree, out_dir: str | os.PathLike, name: str, **kw) -> Path:
    """Render and write a complete, compilable law folder into ``out_dir`` (atomically)."""
    return write_directory(out_dir, render_law(tree, name, **kw))


def law_cdef(tree: LawTree, name: str, *, formats=("f32",), fixed=None) -> str:
    """cffi ``cdef`` text of the generated API: the runtime's typedefs
    (:data:`empc.runtime.TYPES_CDEF`) and the generated header's own declarations
    (:func:`empc.toolchain.header_cdef`)."""
    formats, fixed = _check(tree, name, formats, fixed)
    ctx = _context(tree, name, formats, fixed)
    return TYPES_CDEF + header_cdef(environment().get_template("law.h.j2").render(**ctx))


class CLaw:
    """A compiled law loaded through cffi, with batch evaluation helpers.

    ``fixed`` maps ``"q31"``/``"q15"`` to the :class:`FixedLaw` the tables came from.
    """

    def __init__(self, tree, fixed, name, formats, ffi, lib, out_dir):
        self.tree, self.fixed, self.name, self.formats = tree, fixed, name, formats
        self.ffi, self.lib, self.out_dir = ffi, lib, out_dir

    def _run(self, fn, X, ctype, dtype):
        ffi = self.ffi
        with np.errstate(over="ignore", invalid="ignore"):  # |θ| > FLT_MAX is +-inf in C too
            X = np.ascontiguousarray(np.atleast_2d(X), dtype=dtype)
        N, p = X.shape
        if p != self.tree.p:
            raise ValueError(f"theta must have {self.tree.p} columns, got {X.shape}")
        nu = self.tree.n_u
        U = np.zeros((N, nu), dtype=dtype)
        law = np.zeros(N, dtype=np.int64)
        st = np.zeros(N, dtype=np.int64)
        xb = ffi.cast(f"{ctype} *", ffi.from_buffer(X))
        ub = ffi.cast(f"{ctype} *", ffi.from_buffer(U))
        li = ffi.new("uint16_t *")
        for n in range(N):
            st[n] = fn(xb + n * p, ub + n * nu, li)
            law[n] = li[0]
        return U, law, st

    def eval_f32(self, Theta):
        """``(U float32, law, status)`` of ``<name>_law_step_f32`` row by row."""
        return self._run(getattr(self.lib, f"{self.name}_law_step_f32"), Theta, "float32_t", np.float32)

    def eval_q31(self, X):
        """``(U int32, law, status)`` of ``<name>_law_step_q31`` on q31 rows."""
        return self._run(getattr(self.lib, f"{self.name}_law_step_q31"), X, "q31_t", np.int32)

    def eval_q15(self, X):
        """``(U int32, law, status)`` of ``<name>_law_step_q15`` (Q15 tables) on q31 rows."""
        return self._run(getattr(self.lib, f"{self.name}_law_step_q15"), X, "q31_t", np.int32)


def build_c_law(tree: LawTree, workdir: str | os.PathLike, name: str, *, formats=FORMATS,
                fixed=None,
                extra_compile_args: tuple[str, ...] = ("-O2", "-ffp-contract=off"),
                sanitize: bool = True) -> CLaw:
    """Generate, strictly compile (``-std=c99 -Wall -Wextra -Wpedantic -Werror``) and load
    the law as a fresh, uniquely named cffi module in a new sub-directory of ``workdir``.

    A missing compiler raises :class:`empc.toolchain.CompilerNotFound` (callers must
    fail, not pass). With ``sanitize`` undefined behaviour traps (``-fsanitize=undefined``,
    ``-fno-wrapv``).
    """
    from ..toolchain import find_compiler, load_cffi

    find_compiler()
    formats, fixed = _check(tree, name, formats, fixed)
    root = Path(workdir) / f"law_{uuid.uuid4().hex[:12]}"
    out = generate_law(tree, root / "gen", name, formats=formats, fixed=tuple(fixed.values()))
    mod = load_cffi(law_cdef(tree, name, formats=formats, fixed=tuple(fixed.values())),
                    f'#include "{name}_law.h"\n', sorted(out.glob("*.c")), [out], root,
                    prefix=f"_empc_law_{name}", extra_compile_args=extra_compile_args,
                    sanitize=sanitize)
    return CLaw(tree, fixed, name, formats, mod.ffi, mod.lib, out)
