"""Render an :class:`~empc.observer.design.ObserverDesign` into C (tables + thin glue).

Output files (for observer name ``obs``):

* ``obs.h`` — sizes, mode/reset indices, the caller-owned state structs
  ``obs_q31_state_t`` / ``obs_f32_state_t`` and the API
  ``obs_init_{q31,f32}``, ``obs_set_*``, ``obs_step_*``, ``obs_reset_*``, ``obs_input_*``, ``obs_offset_*``,
  ``obs_mode_*``;
* ``obs.c`` — the ``static const`` tables (fixed-width types) and the glue calling
  observer runtime (``c_runtime/empc_obs_f32.c``, ``c_runtime/empc_obs_q31.c``);
* the runtime files ``empc_types.h``, ``empc_fixed.{h,c}``, ``empc_observer.h`` (the API),
  ``empc_obs_layout.h``, ``empc_obs_kernels.h``, ``empc_obs_f32.h`` (internal), ``empc_obs_q31.c``,
  ``empc_obs_f32.c``, copied verbatim.

Every decision (Q-formats, shifts, layout) is made in Python; the templates only print.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..observer.design import ObserverDesign
from ..observer.fixed import AffineQ31, FixedTables, quantise_design
from ..observer.reference import delay_operators, output_rows, reset_rows, tagged_window_operators
from ..runtime import runtime_cdef
from ..toolchain import header_cdef
from .render import banner, c_float32, c_ident, c_int, environment, runtime_sources, write_directory

__all__ = ["RUNTIME_FILES", "render_observer", "generate_observer", "observer_cdef", "mem_len"]

RUNTIME_FILES = ("empc_types.h", "empc_fixed.h", "empc_fixed.c", "empc_observer.h", "empc_obs_layout.h",
                 "empc_obs_kernels.h", "empc_obs_f32.h", "empc_obs_q31.c", "empc_obs_f32.c")


def mem_len(design: ObserverDesign) -> int:
    """Length of the runtime memory array (``empc_obs_mem_len``): ``[xp | xc | ubuf | e | e_now |
    w1 | w2 | xn]`` = ``2 nx + d nu + 2 ny + (nx + ny) + (nx + ny + nu) + (nx + ny)``."""
    return 5 * design.nx_max + (design.d + 1) * design.m + 5 * design.ny


def off_now(design: ObserverDesign) -> int:
    """Index of ``e_now`` in the memory array (``empc_obs_off_now``)."""
    return 2 * design.nx_max + design.d * design.m + design.ny


def layout(design: ObserverDesign) -> dict:
    """Offsets of the memory array's parts (``obs_layout`` in ``c_runtime/empc_obs_layout.h``;
    the float table carries them, ``empc_obs_layout_t``): ``xp`` at 0, ``xc`` at ``nx_max``."""
    nx, ny, nu, d = design.nx_max, design.ny, design.m, design.d
    ub = 2 * nx
    e = ub + d * nu
    en = e + ny
    w1 = en + ny
    w2 = w1 + nx + ny
    xn = w2 + nx + ny + nu
    assert xn + nx + ny == mem_len(design)
    return dict(ub=ub, e=e, en=en, w1=w1, w2=w2, xn=xn)


def _check_sizes(design: ObserverDesign) -> None:
    if design.ny > 255 or design.m > 255 or design.nx_max > 255:
        raise ValueError(f"design: sizes must fit uint8 (ny={design.ny}, nu={design.m}, nx={design.nx_max})")
    if len(design.modes) > 255 or len(design.resets) > 127:
        raise ValueError(f"design: at most 255 modes and 127 resets, got {len(design.modes)}/{len(design.resets)}")
    if design.nx_max + max(design.d, 1) * design.m > 255:
        raise ValueError(f"design: a delay operator has nx + d*nu = {design.nx_max + max(design.d, 1) * design.m} "
                         "input columns, more than the 255 of its uint8 sizes")
    if mem_len(design) > 65535:
        raise ValueError(f"design: memory length {mem_len(design)} exceeds uint16")


def _affine(prefix: str, op: AffineQ31, arrays: list) -> dict:
    coef = f"{prefix}_coef"
    rsh = f"{prefix}_rsh"
    arrays.append(dict(ctype="q31_t", name=coef, values=[int(v) for v in op.F.ravel()], fmt="i32"))
    arrays.append(dict(ctype="uint8_t", name=rsh, values=[int(v) for v in op.rsh], fmt="i32"))
    bias = "0"
    if np.any(op.B != 0):
        bias = f"{prefix}_bias"
        arrays.append(dict(ctype="q63_t", name=bias, values=[int(v) for v in op.B], fmt="i64"))
    return dict(n_out=op.F.shape[0], n_in=op.F.shape[1], coef=coef, bias=bias, rsh=rsh)


def _sparse(prefix: str, reset, nx_source: int, farrays: list) -> dict:
    """Float32 reset operator (``empc_sparse_f32_t``) from :func:`~empc.observer.reference.reset_rows`.

    The computed rows (the offset rows that are not all zero, then the x⁺ rows that are not
    copies) with their terms (on ``x``, then on ``e``) and constants; then the copy rows: of an
    ``x`` entry (those of another row first, then the ``n_same`` of their own row, x⁺ᵢ = xᵢ),
    then of an ``e`` entry. ``apply_reset_f32`` evaluates them in this order.

    ``in_place`` is 1 when that evaluation may write x⁺ over its input ``x``: no row reads an
    ``x`` entry that an earlier row has written (a row reads all its inputs before it writes).
    Then every row reads what the copying evaluation reads, the result is the same bit for bit,
    and the ``n_same`` copies of a row onto itself can be skipped.
    """
    copy, rows, n_off = reset_rows(reset, np.float32)
    nx = nx_source
    nt = reset.R.shape[0]
    rows = rows[len(rows) - n_off:] + rows[:len(rows) - n_off]     # offset rows first
    cx = [(i, j) for i, j in copy if j < nx and i != j] + [(i, j) for i, j in copy if j < nx and i == j]
    ce = [(i, j - nx) for i, j in copy if j >= nx]
    n_same = sum(1 for i, j in cx if i == j)
    written: set[int] = set()
    in_place = True
    for i, terms, _ in rows:
        in_place &= not any(j in written for j, _ in terms if j < nx)
        if i < nt:
            written.add(i)
    for i, j in cx[:len(cx) - n_same]:
        in_place &= j not in written
        written.add(i)
    cp, rw, col, v = [], [], [], []
    for i, j in cx + ce:
        cp += [i, j]
    for i, terms, c in rows:
        tx = [(j, x) for j, x in terms if j < nx]
        te = [(j - nx, x) for j, x in terms if j >= nx]
        rw += [i, len(tx), len(te), 0 if c is None else 1]
        col += [j for j, _ in tx + te]
        v += [float(x) for _, x in tx + te] + ([] if c is None else [float(c)])
    if max([len(copy), len(rows), nx_source] + cp + rw + col) > 255:
        raise ValueError(f"{prefix}: reset operator with more than 255 rows, terms or inputs")
    farrays += [dict(ctype="uint8_t", name=f"{prefix}_copy", values=cp, fmt="u8"),
                dict(ctype="uint8_t", name=f"{prefix}_row", values=rw, fmt="u8"),
                dict(ctype="uint8_t", name=f"{prefix}_col", values=col, fmt="u8"),
                dict(ctype="float32_t", name=f"{prefix}_v", values=v, fmt="f32")]
    return dict(n_x=nx_source, n_copy_x=len(cx), n_copy_e=len(ce), n_row=len(rows), n_off=n_off,
                n_same=n_same, in_place=int(in_place),
                copies=f"{prefix}_copy", row=f"{prefix}_row", col=f"{prefix}_col", v=f"{prefix}_v")


def _colmajor(M: np.ndarray) -> np.ndarray:
    """``M`` in column-major order (the layout of the dense kernels ``cm_f32``)."""
    return np.asarray(M, np.float64).T.ravel()


def _context(design: ObserverDesign, tab: FixedTables) -> dict:
    name = c_ident(design.name, "name")
    _check_sizes(design)
    ms = design.measurement
    arrays: list[dict] = []
    farrays: list[dict] = []
    P = name
    arrays += [
        dict(ctype="int8_t", name=f"{P}_y_exp", values=list(tab.y_exp), fmt="i32"),
        dict(ctype="float32_t", name=f"{P}_y_scale", values=[2.0 ** (31 - e) for e in tab.y_exp], fmt="f32"),
        dict(ctype="float32_t", name=f"{P}_y_lo", values=list(ms.lo), fmt="f32"),
        dict(ctype="float32_t", name=f"{P}_y_hi", values=list(ms.hi), fmt="f32"),
        dict(ctype="int8_t", name=f"{P}_u_exp", values=list(tab.u_exp), fmt="i32"),
    ]
    qmodes, fmodes = [], []
    for k, (md, fm) in enumerate(zip(design.modes, tab.modes)):
        pre = f"{P}_m{k}"
        arrays.append(dict(ctype="int8_t", name=f"{pre}_x_exp", values=list(fm.x_exp), fmt="i32"))
        qmodes.append(dict(nx=md.n, x_exp=f"{pre}_x_exp", comment=md.name,
                           out=_affine(f"{pre}_out", fm.out, arrays),
                           gain=_affine(f"{pre}_gain", fm.gain, arrays),
                           step=_affine(f"{pre}_step", fm.step, arrays),
                           pred_name=f"{pre}_pred",
                           pred=[_affine(f"{pre}_pred{L + 1}", op, arrays) for L, op in enumerate(fm.pred)]))
        fm_ = dict(nx=md.n, comment=md.name)
        Pw, Ww, cw = delay_operators(md, design.d)
        dd, m = Pw.shape[0], design.m
        ops = [_colmajor(np.hstack([Pw[L - 1], Ww[:, (dd - L) * m:]])) for L in range(1, dd + 1)]
        farrays.append(dict(ctype="float32_t", name=f"{pre}_M_f32", values=[float(v) for v in np.concatenate(ops)],
                            fmt="f32"))
        fm_["M"] = f"{pre}_M_f32"
        fm_["c"] = "0"
        if np.any(cw.astype(np.float32) != 0):
            fm_["c"] = f"{pre}_c_f32"
            farrays.append(dict(ctype="float32_t", name=f"{pre}_c_f32",
                                values=[float(v) for v in np.ravel(cw)], fmt="f32"))
        nd = design.m if np.any(md.D.astype(np.float32) != 0) else 0
        # the output operator: measured states copied, the other rows one block (output_rows)
        picks, r0, r1, c0, c1 = output_rows(md.C, md.D, np.float32)
        fm_.update(CD="0", nd=nd, cd_r0=r0, cd_n=r1 - r0, cd_c0=c0, cd_nc=c1 - c0, n_pick=len(picks), pick="0")
        if r1 > r0:
            farrays.append(dict(ctype="float32_t", name=f"{pre}_CD_f32", fmt="f32",
                                values=[float(v) for v in _colmajor(np.hstack([md.C[r0:r1, c0:c1],
                                                                               md.D[r0:r1, :nd]]))]))
            fm_["CD"] = f"{pre}_CD_f32"
        if picks:
            fm_["pick"] = f"{pre}_pick"
            farrays.append(dict(ctype="uint8_t", name=f"{pre}_pick", fmt="u8",
                                values=[int(v) for p in picks for v in p]))
        farrays.append(dict(ctype="float32_t", name=f"{pre}_L_f32", values=[float(v) for v in _colmajor(md.L)],
                            fmt="f32"))
        fm_["L"] = f"{pre}_L_f32"
        fmodes.append(fm_)
    qresets, fresets = [], []
    for k, (rs, fr) in enumerate(zip(design.resets, tab.resets)):
        pre = f"{P}_r{k}"
        qresets.append(dict(source=rs.source, target=rs.target, comment=rs.name,
                            map=_affine(f"{pre}_map", fr.map, arrays),
                            offset=_affine(f"{pre}_offset", fr.offset, arrays)))
        fr_ = dict(source=rs.source, target=rs.target, comment=rs.name,
                   op=_sparse(f"{pre}_f32", rs, design.modes[rs.source].n, farrays),
                   G="0", g="0", n_goff=0, goff_ch="0", goff_n="0", goff_col="0", goff="0", Q="0", q="0")
        win = tagged_window_operators(design, k, np.float32)
        if win is not None:
            win, (Q, q) = win
            fr_["Q"] = f"{pre}_Q_f32"
            farrays.append(dict(ctype="float32_t", name=fr_["Q"], fmt="f32",
                                values=[float(v) for v in _colmajor(Q)]))
            if np.any(q != 0):
                fr_["q"] = f"{pre}_q_f32"
                farrays.append(dict(ctype="float32_t", name=fr_["q"], fmt="f32", values=[float(v) for v in q]))
            # the window with this reset as its only tag: one operator per tag position
            fr_["G"] = f"{pre}_G_f32"
            farrays.append(dict(ctype="float32_t", name=fr_["G"], fmt="f32",
                                values=[float(v) for G, _, _ in win for v in _colmajor(G)]))
            if any(np.any(g != 0) for _, g, _ in win):
                fr_["g"] = f"{pre}_g_f32"
                farrays.append(dict(ctype="float32_t", name=fr_["g"], fmt="f32",
                                    values=[float(v) for _, g, _ in win for v in g]))
            chans = [i for i, _, _ in win[0][2]]
            if chans:
                # the offset rows: their nonzero coefficients (columns into [xc; u]) and constant
                n_, col_, v_ = [], [], []
                for _, _, offs in win:
                    for _, row, c in offs:
                        nz = [int(i) for i in np.flatnonzero(row != 0)]
                        n_.append(len(nz))
                        col_ += nz
                        v_ += [float(row[i]) for i in nz] + [float(c)]
                fr_.update(n_goff=len(chans), goff_ch=f"{pre}_goff_ch", goff_n=f"{pre}_goff_n",
                           goff_col=f"{pre}_goff_col", goff=f"{pre}_goff_f32")
                farrays += [dict(ctype="uint8_t", name=fr_["goff_ch"], values=chans, fmt="u8"),
                            dict(ctype="uint8_t", name=fr_["goff_n"], values=n_, fmt="u8"),
                            dict(ctype="uint8_t", name=fr_["goff_col"], values=col_, fmt="u8"),
                            dict(ctype="float32_t", name=fr_["goff"], values=v_, fmt="f32")]
        fresets.append(fr_)
    fmt = {"i32": lambda v: c_int(v, 32), "i64": lambda v: c_int(v, 64), "u8": lambda v: f"{int(v)}u",
           "f32": c_float32}
    for a in arrays + farrays:
        vals = [fmt[a["fmt"]](v) for v in a["values"]] or ["0"]  # C forbids empty arrays
        a["n"] = len(vals)
        a["lines"] = [", ".join(vals[i:i + 6]) for i in range(0, len(vals), 6)]
    return dict(
        _header_context(design), off_now=off_now(design), at=layout(design),
        arrays=arrays, farrays=farrays, qmodes=qmodes, fmodes=fmodes, qresets=qresets,
        fresets=fresets,
    )


def _header_context(design: ObserverDesign) -> dict:
    """What ``observer.h.j2`` prints (sizes and names; no tables)."""
    name = c_ident(design.name, "name")
    return dict(
        banner=banner(design.inputs), name=name, NAME=name.upper(),
        ny=design.ny, nu=design.m, delay=design.d, nx_max=design.nx_max,
        n_modes=len(design.modes), n_resets=len(design.resets), mem_len=mem_len(design),
        modes=[md.name for md in design.modes], resets=[rs.name for rs in design.resets],
        nx=[md.n for md in design.modes], channels=list(design.measurement.names),
    )


def render_observer(design: ObserverDesign, tables: FixedTables | None = None,
                    with_runtime: bool = True) -> dict[str, str]:
    """Render the observer; returns ``{file name: text}`` (deterministic)."""
    tab = tables if tables is not None else quantise_design(design)
    ctx = _context(design, tab)
    env = environment()
    for n in ctx["modes"] + ctx["resets"]:
        c_ident(n, "mode/reset name")
    files = {
        f"{ctx['name']}.h": env.get_template("observer.h.j2").render(**ctx),
        f"{ctx['name']}.c": env.get_template("observer.c.j2").render(**ctx),
    }
    if with_runtime:
        files.update(runtime_sources(RUNTIME_FILES))
    return files


def generate_observer(design: ObserverDesign, out_dir: str | os.PathLike,
                      tables: FixedTables | None = None) -> Path:
    """Render and write the observer (and the runtime) into ``out_dir`` atomically."""
    return write_directory(out_dir, render_observer(design, tables))


def observer_cdef(design: ObserverDesign) -> str:
    """cffi ``cdef`` text of the generated API: the runtime's typedefs and ``empc_obs_hdr_t``
    (cut from ``empc_observer.h``) and the generated header's own declarations
    (:func:`empc.toolchain.header_cdef`; no ``#include``/``#if``)."""
    text = environment().get_template("observer.h.j2").render(**_header_context(design))
    return runtime_cdef(types=("empc_obs_hdr_t",)) + header_cdef(text)
