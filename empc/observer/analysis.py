"""Error and overflow analysis of the fixed-point observer against the float reference.

Error bound. Let :math:`\\varepsilon^c_k` be the difference between the fixed-point and the
exact (float64, unquantised coefficients) corrected delayed estimate, both fed the same
float32 readings and inputs, and :math:`A_e = (I - LC)\\Phi` the error dynamics. One sample of
the fixed-point runtime is the exact update with

* the represented matrices :math:`\\Phi_q = \\Phi + \\Delta\\Phi` (etc.) instead of the exact
  ones (``AffineQ31.M_q``), whose effect is bounded by :math:`|\\Delta\\Phi|\\,r_x` with the
  configured state ranges :math:`r_x`;
* one rounding per operator output, at most half an LSB (round half away from zero);
* the input and measurement conversions (half an LSB each).

This gives :math:`\\varepsilon^c_{k+1} = A_e\\varepsilon^c_k + \\eta_k` with the element-wise
bound :math:`|\\eta_k| \\le w = |I-LC|\\,w^p + w^c`, where

.. math::
    w^p &= |\\Delta\\Phi| r_x + |\\Gamma_q|\\tfrac12\\mathrm{lsb}_u + |\\Delta\\Gamma| r_u + |\\Delta\\gamma|
          + \\tfrac12\\mathrm{lsb}_x,\\\\
    w^c &= |L|\\,(\\mathrm{lsb}_y + |\\Delta C| r_x + |D_q|\\tfrac12\\mathrm{lsb}_u + |\\Delta D| r_u
          + |\\varepsilon^e|) + |\\Delta L|\\, r_\\nu + \\tfrac12\\mathrm{lsb}_x

(:math:`\\varepsilon^e` the error of the runtime offset, :math:`r_\\nu` the innovation bound).
Hence :math:`|\\varepsilon^c_k| \\le S w + G|\\varepsilon^c_0|` with the :math:`\\ell_1` impulse
response :math:`S = \\sum_{k\\ge 0}|A_e^k|` and :math:`G = \\max_k |A_e^k|` (element-wise,
summed until the terms fall below :math:`10^{-13}`). The current estimate adds the delay
prediction: :math:`|\\hat\\varepsilon| \\le |\\Phi^d|\\,|\\varepsilon^c| + \\sum_{j<d}|\\Phi^j| w^p`.
A reset turns a source error :math:`\\varepsilon` into a state error :math:`R\\varepsilon` and an
offset error :math:`E\\varepsilon` together; in the entered mode the state error is then
:math:`H_k\\varepsilon` with :math:`H_k = A_e^kR - \\sum_{i<k}A_e^iLE`, and the entered mode's bound is
:math:`\\max_k|H_k|\\,B_{src} + G\\,\\delta_R + S w` (``δ_R`` the reset's own quantisation). Keeping
``R`` and ``E`` in one matrix keeps their cancellation (``φ̃ = φ − Nθ̂`` and the offset ``Nθ̂``
move together, so the encoder prediction is unaffected). Bounds are propagated along the
reset graph from the initial modes.

Overflow. The accumulator bound :math:`\\sum_j|F_{ij}|2^{31} + |B_i| \\le 2^{62}` holds for every
row by construction (checked here). Saturation of an operator output is ruled out over a
region by the worst case :math:`\\sum_j |M_{q,ij}|\\,r_j + |b_{q,i}| < 2^{E^{out}_i}` — the
*interval* bound on the box of input ranges, or a linear program over the box intersected
with the measurement ranges (``|C x| ≤ y range``), which captures correlated states such as
the transmission twist ``φ/N − θ − ψ`` (bounded by the torque range).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import linprog

from .design import ObserverDesign
from .fixed import AffineQ31, FixedTables, quantise_design

__all__ = ["ErrorBound", "error_bound", "OperatorRange", "overflow_report", "innovation_bound",
           "worst_case"]


def innovation_bound(design: ObserverDesign, k_sigma: float = 8.0) -> np.ndarray:
    """Per-channel innovation bound :math:`k\\sqrt{(CPC^\\top + R_v)_{jj}}`, max over modes."""
    out = np.zeros(design.ny)
    for md in design.modes:
        S = md.C @ md.P @ md.C.T + md.Rv
        out = np.maximum(out, k_sigma * np.sqrt(np.diag(S)))
    return out


def _impulse(Ae: np.ndarray, tol: float = 1e-13, kmax: int = 2_000_000) -> tuple[np.ndarray, np.ndarray, int]:
    n = Ae.shape[0]
    P = np.eye(n)
    S = np.zeros((n, n))
    G = np.zeros((n, n))
    for k in range(kmax):
        a = np.abs(P)
        S += a
        G = np.maximum(G, a)
        if a.max() < tol:
            return S, G, k
        P = Ae @ P
    raise ValueError(f"error dynamics: impulse response has not decayed after {kmax} steps")


def _reset_response(md, Rq: np.ndarray, Eq: np.ndarray, tol: float = 1e-13) -> np.ndarray:
    """``max_k |H_k|`` with ``H_k = Ae^k R − Σ_{i<k} Ae^i L E`` (target-mode error dynamics).

    A source-mode error ``ε`` becomes a state error ``R ε`` and an offset error ``E ε``; the
    offset error then drives the state error through ``−L``. Keeping both in one matrix keeps
    their cancellation (e.g. ``φ̃ = φ − Nθ̂`` and the offset ``Nθ̂`` move together).
    """
    Ae, L = md.error_dynamics, md.L
    H = Rq.copy()
    acc = np.zeros_like(Rq)
    Pk = np.eye(Ae.shape[0])
    G = np.abs(H)
    LE = L @ Eq
    for _ in range(2_000_000):
        acc = acc + Pk @ LE
        Pk = Ae @ Pk
        H_new = Pk @ Rq - acc
        G = np.maximum(G, np.abs(H_new))
        if np.abs(Pk).max() < tol:
            return G
        H = H_new
    raise ValueError("reset response: not decayed")


@dataclass(frozen=True)
class ErrorBound:
    """Element-wise bounds per mode (physical units).

    ``corrected[q]``: on the delayed corrected estimate; ``current[q]``: on the estimate the
    controller receives; ``offset[q]``: on the runtime output offset; ``w[q]``: per-step
    injection; ``steps[q]``: length of the summed impulse response.
    """

    corrected: tuple[np.ndarray, ...]
    current: tuple[np.ndarray, ...]
    offset: tuple[np.ndarray, ...]
    w: tuple[np.ndarray, ...]
    steps: tuple[int, ...]


def error_bound(design: ObserverDesign, tables: FixedTables | None = None,
                initial: tuple[str, ...] | None = None, r_nu: np.ndarray | None = None) -> ErrorBound:
    """Bound :math:`|x^{fixed} - x^{float}|` per state and mode (module docstring).

    Parameters
    ----------
    design : ObserverDesign
    tables : FixedTables, optional
        Quantised tables (default: :func:`quantise_design`).
    initial : tuple of str, optional
        Modes the observer may start in (default: modes without an incoming reset).
    r_nu : ndarray, optional
        Innovation bound per channel (default: :func:`innovation_bound`).
    """
    tab = tables or quantise_design(design)
    nmod = len(design.modes)
    lsb_y = np.exp2(np.array(tab.y_exp, float) - 31)
    lsb_u = np.exp2(np.array(tab.u_exp, float) - 31)
    r_u = np.array(design.u_range)
    r_nu = innovation_bound(design) if r_nu is None else np.asarray(r_nu, float)
    if initial is None:
        targets = {rs.target for rs in design.resets}
        init = [q for q in range(nmod) if q not in targets] or [0]
    else:
        init = [design.mode_index(m) for m in initial]
    parts = []
    for md, fm in zip(design.modes, tab.modes):
        n = md.n
        r_x = np.array(md.x_range)
        lsb_x = np.exp2(np.array(fm.x_exp, float) - 31)
        Mq, bq = fm.step.M_q, fm.step.b_q
        dPhi = np.abs(Mq[:, :n] - md.Phi)
        dGam = np.abs(Mq[:, n:] - md.Gamma)
        wp = dPhi @ r_x + np.abs(Mq[:, n:]) @ (0.5 * lsb_u) + dGam @ r_u + np.abs(bq - md.gamma) + 0.5 * lsb_x
        Cq = fm.out.M_q
        dC = np.abs(Cq[:, :n] - md.C)
        dD = np.abs(Cq[:, n:] - md.D)
        inj_y = lsb_y + dC @ r_x + np.abs(Cq[:, n:]) @ (0.5 * lsb_u) + dD @ r_u
        dL = np.abs(fm.gain.M_q - md.L)
        IKC = np.abs(np.eye(n) - md.L @ md.C)
        S, G, K = _impulse(md.error_dynamics)
        Phij = [np.eye(n)]
        for _ in range(design.d):
            Phij.append(md.Phi @ Phij[-1])
        Phij = [np.abs(a) for a in Phij]
        parts.append(dict(wp=wp, inj_y=inj_y, dL=dL, IKC=IKC, S=S, G=G, K=K, L=np.abs(md.L),
                          lsb_x=lsb_x, Phij=Phij))

    def w_of(q, eps_e):
        P = parts[q]
        wc = P["L"] @ (P["inj_y"] + eps_e) + P["dL"] @ r_nu + 0.5 * P["lsb_x"]
        return P["IKC"] @ P["wp"] + wc

    B = [None] * nmod
    Ee = [None] * nmod   # reported offset-error bound
    Ew = [None] * nmod   # offset error acting as an independent constant input
    for q in init:
        Ee[q] = np.zeros(design.ny)
        Ew[q] = np.zeros(design.ny)
        B[q] = parts[q]["S"] @ w_of(q, Ee[q])
    for _ in range(nmod + 1):
        changed = False
        for k, rs in enumerate(design.resets):
            src, tgt = rs.source, rs.target
            if B[src] is None:
                continue
            fr = tab.resets[k]
            r_src = np.array(design.modes[src].x_range)
            lsb_t = parts[tgt]["lsb_x"]
            # quantisation injected by the reset itself
            dx0 = np.abs(fr.map.M_q - rs.R) @ r_src + np.abs(fr.map.b_q - rs.r) + 0.5 * lsb_t
            de0 = np.abs(fr.offset.M_q - rs.E) @ r_src + np.abs(fr.offset.b_q - rs.s) + 0.5 * lsb_y
            # the source error enters state and offset together: H_k = Ae^k R - sum_{i<k} Ae^i L E
            GR = _reset_response(design.modes[tgt], fr.map.M_q, fr.offset.M_q)
            ee = Ee[src] + de0
            b_new = GR @ B[src] + parts[tgt]["G"] @ dx0 + parts[tgt]["S"] @ w_of(tgt, ee)
            e_rep = ee + np.abs(fr.offset.M_q) @ B[src]
            if B[tgt] is None or np.any(b_new > B[tgt] * (1 + 1e-12)):
                B[tgt] = b_new if B[tgt] is None else np.maximum(B[tgt], b_new)
                Ee[tgt] = e_rep if Ee[tgt] is None else np.maximum(Ee[tgt], e_rep)
                Ew[tgt] = ee if Ew[tgt] is None else np.maximum(Ew[tgt], ee)
                changed = True
        if not changed:
            break
    cur, ws = [], []
    for q in range(nmod):
        P = parts[q]
        if B[q] is None:  # unreachable from the initial modes: bound it as if started there
            Ee[q] = np.zeros(design.ny)
            Ew[q] = np.zeros(design.ny)
            B[q] = P["S"] @ w_of(q, Ee[q])
        c = P["Phij"][design.d] @ B[q] + sum(P["Phij"][j] @ P["wp"] for j in range(design.d))
        # a reset inside the delay chain: the source-mode chain mapped by |R|
        for k, rs in enumerate(design.resets):
            if rs.target != q:
                continue
            Ps = parts[rs.source]
            fr = tab.resets[k]
            Rq = np.abs(fr.map.M_q)
            for j in range(design.d):
                src_part = Ps["Phij"][j + 1] @ B[rs.source] + sum(Ps["Phij"][i] @ Ps["wp"] for i in range(j + 1))
                tail = P["Phij"][design.d - 1 - j]
                cb = tail @ (Rq @ src_part + 0.5 * P["lsb_x"]) + sum(
                    P["Phij"][i] @ P["wp"] for i in range(design.d - 1 - j))
                c = np.maximum(c, cb)
        cur.append(c)
        ws.append(w_of(q, Ew[q]))
    return ErrorBound(tuple(B), tuple(cur), tuple(Ee), tuple(ws), tuple(p["K"] for p in parts))


@dataclass(frozen=True)
class OperatorRange:
    """Worst-case output of one operator row over an input region, against its format."""

    operator: str
    row: int
    acc_fraction: float      # (Σ|F|·2^31 + |B|) / 2^62, must be ≤ 1
    interval: float          # worst |out| over the input box
    lp: float                # worst |out| over the box ∩ measurement ranges (nan if not computed)
    limit: float             # 2^E_out


def _worst(row: np.ndarray, bias: float, lo: np.ndarray, hi: np.ndarray) -> float:
    top = np.sum(np.maximum(row * lo, row * hi)) + bias
    bot = np.sum(np.minimum(row * lo, row * hi)) + bias
    return float(max(abs(top), abs(bot)))


def _lp_max(row: np.ndarray, bias: float, lo: np.ndarray, hi: np.ndarray,
            Cy: np.ndarray | None, ylim: np.ndarray | None) -> float:
    best = 0.0
    bounds = list(zip(lo, hi))
    A_ub = b_ub = None
    if Cy is not None:
        A_ub = np.vstack([Cy, -Cy])
        b_ub = np.concatenate([ylim, ylim])
    for sgn in (1.0, -1.0):
        res = linprog(-sgn * row, A_ub=A_ub, b_ub=b_ub, bounds=bounds, method="highs")
        if res.status != 0:
            return float("nan")
        best = max(best, abs(-res.fun + sgn * bias))
    return best


def overflow_report(design: ObserverDesign, tables: FixedTables | None = None,
                    use_lp: bool = True) -> list[OperatorRange]:
    """Accumulator and output-range check of every operator row (module docstring).

    The input region of ``step`` and ``out`` is the mode's operating box × the input box,
    that of ``gain`` the innovation bound of :func:`innovation_bound`, that of a reset its
    domain. Where the interval bound exceeds the output format, a linear program adds
    ``|C x + D u| ≤`` the measurement range (the states a valid measurement can come from).
    """
    tab = tables or quantise_design(design)
    ms = design.measurement
    ylim = np.maximum(np.abs(ms.lo), np.abs(ms.hi))
    r_nu = innovation_bound(design)
    rows: list[OperatorRange] = []

    def check(name: str, op: AffineQ31, lo: np.ndarray, hi: np.ndarray, Cy) -> None:
        for i in range(op.F.shape[0]):
            accf = (float(np.sum(np.abs(op.F[i]))) * 2.0 ** 31 + abs(float(op.B[i]))) / 2.0 ** 62
            iv = _worst(op.M_q[i], float(op.b_q[i]), lo, hi)
            lim = 2.0 ** op.out_exp[i]
            lpv = (_lp_max(op.M_q[i], float(op.b_q[i]), lo, hi, Cy, ylim)
                   if (use_lp and Cy is not None and iv >= lim) else float("nan"))
            rows.append(OperatorRange(name, i, accf, iv, lpv, lim))

    r_u = np.array(design.u_range)
    for md, fm in zip(design.modes, tab.modes):
        lo = np.concatenate([md.x_oper[:, 0], -r_u])
        hi = np.concatenate([md.x_oper[:, 1], r_u])
        Cy = np.hstack([md.C, md.D])
        check(f"{md.name}.step", fm.step, lo, hi, Cy)
        check(f"{md.name}.out", fm.out, lo, hi, Cy)
        check(f"{md.name}.gain", fm.gain, -r_nu, r_nu, None)
    for rs, fr in zip(design.resets, tab.resets):
        src = design.modes[rs.source]
        lo, hi = rs.domain[:, 0], rs.domain[:, 1]
        check(f"{rs.name}.map", fr.map, lo, hi, src.C)
        check(f"{rs.name}.offset", fr.offset, lo, hi, src.C)
    return rows


def worst_case(row: OperatorRange) -> float:
    """The tightest computed worst case of a row (the LP when it was needed)."""
    return row.interval if not np.isfinite(row.lp) else min(row.interval, row.lp)
