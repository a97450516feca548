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
prediction, one quantised operator per run (``FixedMode.pred``):
:math:`|\\hat\\varepsilon| \\le |\\Phi^d|\\,|\\varepsilon^c| + w^{(d)}` with
:math:`w^{(L)} = |\\Delta P_L| r_x + |W_{L,q}|\\tfrac12\\mathrm{lsb}_u + |\\Delta W_L| r_u + |\\Delta c_L| + \\tfrac12\\mathrm{lsb}_x`.
A reset turns a source error :math:`\\varepsilon` into a state error :math:`R\\varepsilon` and an
offset error :math:`E\\varepsilon` together; in the entered mode the state error is then
:math:`H_k\\varepsilon` with :math:`H_k = A_e^kR - \\sum_{i<k}A_e^iLE`, and the entered mode's bound is
:math:`\\max_k|H_k|\\,B_{src} + G\\,\\delta_R + S w` (``δ_R`` the reset's own quantisation). Keeping
``R`` and ``E`` in one matrix keeps their cancellation (``φ̃ = φ − Nθ̂`` and the offset ``Nθ̂``
move together, so the encoder prediction is unaffected). Bounds are propagated along the
reset graph from the initial modes, for at most ``max_switches`` switches per run.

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
from .reference import delay_operators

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


def _aug_power_sup(Ae: np.ndarray, L: np.ndarray, C: np.ndarray, M: np.ndarray,
                   tol: float = 1e-13, kmax: int = 2_000_000) -> np.ndarray:
    """``max_k |T A_aug^k T^{-1} M|`` element-wise (module docstring, output coordinates)."""
    n, ny = Ae.shape[0], C.shape[0]
    T = np.block([[np.eye(n), np.zeros((n, ny))], [C, np.eye(ny)]])
    Ti = np.block([[np.eye(n), np.zeros((n, ny))], [-C, np.eye(ny)]])
    X = Ti @ M                       # A_aug^k applied to this, in original coordinates
    G = np.abs(T @ X)
    top, bot = X[:n], X[n:]
    LB = L @ bot
    for _ in range(kmax):
        top = Ae @ top - LB          # [Ae -L; 0 I] @ [top; bot]
        cur = np.vstack([top, bot])
        G = np.maximum(G, np.abs(T @ cur))
        if np.abs(top - (Ae @ top - LB)).max() < tol * max(1.0, np.abs(top).max()):
            return G
    raise ValueError("error dynamics: augmented response has not converged")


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


def _longest_simple_path(design: ObserverDesign) -> int:
    """Number of resets on the longest path through the reset graph that visits no mode twice."""
    adj: dict[int, list[int]] = {}
    for rs in design.resets:
        adj.setdefault(rs.source, []).append(rs.target)
    best = 0

    def dfs(q: int, seen: frozenset, depth: int) -> None:
        nonlocal best
        best = max(best, depth)
        for t in adj.get(q, []):
            if t not in seen:
                dfs(t, seen | {t}, depth + 1)

    for q in range(len(design.modes)):
        dfs(q, frozenset({q}), 0)
    return best


def error_bound(design: ObserverDesign, tables: FixedTables | None = None,
                initial: tuple[str, ...] | None = None, r_nu: np.ndarray | None = None,
                max_switches: int | None = None) -> ErrorBound:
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
    max_switches : int, optional
        Largest number of mode switches in a run (default: the longest path through the reset
        graph that visits no mode twice). With cycles in the reset graph (S→T→S …) the bound
        holds for runs with at most this many switches.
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
        # l1 impulse response of the output-coordinate error [ε; Cε]
        SC = np.zeros((design.ny, n))
        P = np.eye(n)
        for _ in range(K + 1):
            SC += np.abs(md.C @ P)
            P = md.error_dynamics @ P
        w = IKC @ wp + np.abs(md.L) @ inj_y + dL @ r_nu + 0.5 * lsb_x
        Phij = [np.eye(n)]
        for _ in range(design.d):
            Phij.append(md.Phi @ Phij[-1])
        Phij = [np.abs(a) for a in Phij]
        Tabs = np.abs(np.block([[np.eye(n), np.zeros((n, design.ny))], [md.C, np.eye(design.ny)]]))
        Gid = _aug_power_sup(md.error_dynamics, md.L, md.C, np.eye(n + design.ny))
        parts.append(dict(wp=wp, w=w, S=S, SC=SC, K=K, lsb_x=lsb_x, Phij=Phij, Tabs=Tabs, Gid=Gid,
                          steady=np.concatenate([S @ w, SC @ w])))

    def split(q: int, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """State and offset error bounds from an output-coordinate bound z = [ε; Cε + ε_e]."""
        n = design.modes[q].n
        bx = z[:n]
        return bx, z[n:] + np.abs(design.modes[q].C) @ bx

    def enter(k: int, z_src: np.ndarray) -> np.ndarray:
        """Output-coordinate bound in the target of reset ``k`` entered with ``z_src``."""
        rs, fr = design.resets[k], tab.resets[k]
        src, tgt = rs.source, rs.target
        ns = design.modes[src].n
        ms, mt = design.modes[src], design.modes[tgt]
        r_src = np.array(ms.x_range)
        r_e = np.max(np.abs(rs.e_domain), axis=1)
        Rq, Req = fr.map.M_q[:, :ns], fr.map.M_q[:, ns:]
        Eq, Eeq = fr.offset.M_q[:, :ns], fr.offset.M_q[:, ns:]
        # quantisation injected by the reset itself (original coordinates)
        dx0 = (np.abs(Rq - rs.R) @ r_src + np.abs(Req - rs.R_e) @ r_e + np.abs(fr.map.b_q - rs.r)
               + 0.5 * parts[tgt]["lsb_x"])
        de0 = (np.abs(Eq - rs.E) @ r_src + np.abs(Eeq - rs.E_e) @ r_e + np.abs(fr.offset.b_q - rs.s)
               + 0.5 * lsb_y)
        ny = design.ny
        Maug = np.block([[Rq, Req], [Eq, np.eye(ny) + Eeq]])
        Ts = np.block([[np.eye(ns), np.zeros((ns, ny))], [ms.C, np.eye(ny)]])
        Tt = np.block([[np.eye(mt.n), np.zeros((mt.n, ny))], [mt.C, np.eye(ny)]])
        Mt = Tt @ Maug @ np.linalg.inv(Ts)       # the map in output coordinates
        G = _aug_power_sup(mt.error_dynamics, mt.L, mt.C, Mt)
        return G @ z_src + parts[tgt]["Gid"] @ (parts[tgt]["Tabs"] @ np.concatenate([dx0, de0])) \
            + parts[tgt]["steady"]

    # round r holds the bounds after exactly r switches (a run has at most max_switches)
    cur: dict[int, np.ndarray] = {q: parts[q]["steady"].copy() for q in init}
    Z = [cur.get(q) for q in range(nmod)]
    n_sw = _longest_simple_path(design) if max_switches is None else int(max_switches)
    for _ in range(n_sw):
        nxt: dict[int, np.ndarray] = {}
        for k, rs in enumerate(design.resets):
            if rs.source not in cur:
                continue
            z = enter(k, cur[rs.source])
            t = rs.target
            nxt[t] = z if t not in nxt else np.maximum(nxt[t], z)
            Z[t] = z if Z[t] is None else np.maximum(Z[t], z)
        if not nxt:
            break
        cur = nxt
    for q in range(nmod):
        if Z[q] is None:  # unreachable from the initial modes: bound it as if started there
            Z[q] = parts[q]["steady"].copy()
    B, Ee = [], []
    for q in range(nmod):
        bx, be = split(q, Z[q])
        B.append(bx)
        Ee.append(be)
    ny = design.ny

    def Tm(q: int) -> tuple[np.ndarray, np.ndarray]:
        md = design.modes[q]
        T = np.block([[np.eye(md.n), np.zeros((md.n, ny))], [md.C, np.eye(ny)]])
        Ti = np.block([[np.eye(md.n), np.zeros((md.n, ny))], [-md.C, np.eye(ny)]])
        return T, Ti

    def pred(q: int, j: int) -> np.ndarray:
        """``j`` prediction steps of mode ``q`` in output coordinates (offset unchanged)."""
        md = design.modes[q]
        T, Ti = Tm(q)
        Pa = np.block([[np.linalg.matrix_power(md.Phi, j), np.zeros((md.n, ny))],
                       [np.zeros((ny, md.n)), np.eye(ny)]])
        return T @ Pa @ Ti

    def inj(q: int, L: int) -> np.ndarray:
        """Injection of one ``L``-sample delay operator ``pred[L-1]`` in output coordinates:
        ``|ΔP_L| r_x + |W_L,q| ½lsb_u + |ΔW_L| r_u + |Δc_L| + ½lsb_x`` (0 for ``L = 0``)."""
        md, fm = design.modes[q], tab.modes[q]
        n = md.n
        if L == 0:
            return np.zeros(n + ny)
        P, W, c = delay_operators(md, design.d)
        dd = P.shape[0]
        op = fm.pred[L - 1]
        Wq = op.M_q[:, n:]
        w = (np.abs(op.M_q[:, :n] - P[L - 1]) @ np.array(md.x_range)
             + np.abs(Wq) @ np.tile(0.5 * lsb_u, L) + np.abs(Wq - W[:, (dd - L) * design.m:]) @ np.tile(r_u, L)
             + np.abs(op.b_q - c[L - 1]) + parts[q]["lsb_x"] * 0.5)
        return np.concatenate([w, np.abs(md.C) @ w])

    cur_b = []
    for q in range(nmod):
        n = design.modes[q].n
        zc = np.abs(pred(q, design.d)) @ Z[q] + inj(q, design.d)
        c = zc[:n]
        # a reset inside the delay chain, after j + 1 steps of the source mode
        for k, rs in enumerate(design.resets):
            if rs.target != q:
                continue
            src = rs.source
            fr = tab.resets[k]
            ns = design.modes[src].n
            Maug = np.block([[fr.map.M_q[:, :ns], fr.map.M_q[:, ns:]],
                             [fr.offset.M_q[:, :ns], np.eye(ny) + fr.offset.M_q[:, ns:]]])
            Mt = Tm(q)[0] @ Maug @ Tm(src)[1]
            rnd = Tm(q)[0] @ np.concatenate([0.5 * parts[q]["lsb_x"], 0.5 * lsb_y])
            for j in range(design.d):
                tail = pred(q, design.d - 1 - j)
                zc = (np.abs(tail @ Mt @ pred(src, j + 1)) @ Z[src]
                      + np.abs(tail @ Mt) @ inj(src, j + 1)
                      + np.abs(tail) @ np.abs(rnd)
                      + inj(q, design.d - 1 - j))
                c = np.maximum(c, zc[:n])
        cur_b.append(c)
    ws = [parts[q]["w"] for q in range(nmod)]
    return ErrorBound(tuple(B), tuple(cur_b), tuple(Ee), tuple(ws), tuple(p["K"] for p in parts))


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
        for L, op in enumerate(fm.pred[1:], start=2):     # pred[0] is step
            check(f"{md.name}.pred{L}", op, np.concatenate([lo] + [-r_u] * (L - 1)),
                  np.concatenate([hi] + [r_u] * (L - 1)), np.hstack([Cy] + [np.zeros((design.ny, design.m))] * (L - 1)))
        check(f"{md.name}.out", fm.out, lo, hi, Cy)
        check(f"{md.name}.gain", fm.gain, -r_nu, r_nu, None)
    for rs, fr in zip(design.resets, tab.resets):
        src = design.modes[rs.source]
        lo = np.concatenate([rs.domain[:, 0], rs.e_domain[:, 0]])
        hi = np.concatenate([rs.domain[:, 1], rs.e_domain[:, 1]])
        Cy = np.hstack([src.C, np.zeros((design.ny, design.ny))])
        check(f"{rs.name}.map", fr.map, lo, hi, Cy)
        check(f"{rs.name}.offset", fr.offset, lo, hi, Cy)
    return rows


def worst_case(row: OperatorRange) -> float:
    """The tightest computed worst case of a row (the LP when it was needed)."""
    return row.interval if not np.isfinite(row.lp) else min(row.interval, row.lp)
