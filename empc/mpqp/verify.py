"""Verification of an explicit solution against an independent online QP solver."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import clarabel

from .problem import MPQP
from .solution import MPQPSolution

__all__ = ["verify", "VerificationReport", "online_solve"]


@dataclass(frozen=True)
class VerificationReport:
    """Outcome of :func:`verify`.

    Attributes
    ----------
    n_samples : int
        Parameters drawn uniformly from the box.
    n_feasible : int
        Samples where the online solver (Clarabel, interior point) found the QP feasible.
    n_uncovered : int
        Feasible samples that no region contains.
    frac_uncovered : float
        ``n_uncovered / n_feasible``.
    n_spurious : int
        Samples the online solver finds infeasible but a region claims.
    n_overlap_conflicts : int
        Samples strictly inside two or more regions whose primal laws differ.
    max_abs_error : float
        ``max |z(θ) − z_online(θ)|`` over the covered feasible samples.
    max_rel_error : float
        ``max_abs_error`` divided by the problem's scale ``max(1, max |z_online|)``.
    z_scale : float
    """

    n_samples: int
    n_feasible: int
    n_uncovered: int
    frac_uncovered: float
    n_spurious: int
    n_overlap_conflicts: int
    max_abs_error: float
    max_rel_error: float
    z_scale: float

    def ok(self, tol: float = 1e-6) -> bool:
        """True when the relative error is at most ``tol`` and nothing is uncovered or conflicting."""
        return (self.max_rel_error <= tol and self.n_uncovered == 0 and self.n_overlap_conflicts == 0
                and self.n_spurious == 0)


def _polish(H, q, A, b, z, y):
    """Refine an interior-point solution on its active set (accepted only if KKT holds).

    A few guesses of the active set (small slack and/or clearly positive
    multiplier) are tried; the equality-constrained QP on a guess is solved by
    least squares and replaces ``z`` when it is primal feasible with nonnegative
    multipliers (to 1e-10 relative) and close to ``z``.  Otherwise the
    interior-point answer is returned unchanged.
    """
    sl = b - A @ z
    sc = 1.0 + np.abs(b).max()
    ys = 1.0 + np.abs(y).max()
    n = z.shape[0]
    guesses = []
    for st, yt in ((1e-6, 1e-9), (1e-4, 1e-7), (1e-3, 1e-6), (1e-8, None), (None, 1e-6)):
        mask = np.ones(A.shape[0], bool)
        if st is not None:
            mask &= sl <= st * sc
        if yt is not None:
            mask &= y >= yt * ys
        act = tuple(np.flatnonzero(mask))
        if act not in guesses:
            guesses.append(act)
    for act in guesses:
        act = np.array(act, dtype=np.intp)
        k = act.size
        if k == 0:
            zp = np.linalg.solve(H, -q)
            lam = np.zeros(0)
        else:
            Aa = A[act]
            KKT = np.block([[H, Aa.T], [Aa, np.zeros((k, k))]])
            rhs = np.concatenate([-q, b[act]])
            sol = np.linalg.lstsq(KKT, rhs, rcond=None)[0]
            zp, lam = sol[:n], sol[n:]
            if np.abs(KKT @ sol - rhs).max() > 1e-9 * (sc + np.abs(q).max()):
                continue
        if np.max(A @ zp - b, initial=-np.inf) > 1e-10 * sc:
            continue
        if np.any(lam < -1e-10 * (1 + np.abs(lam).max(initial=0))):
            continue
        if np.abs(zp - z).max() > 1e-3 * (1 + np.abs(z).max()):
            continue
        return zp
    return z


def online_solve(prob: MPQP, Theta, regularize: float | None = None):
    """Solve the QP at each row of ``Theta`` with Clarabel.

    Returns
    -------
    Z : (N, n) array, NaN rows where Clarabel reports infeasibility.
    """
    Theta = np.atleast_2d(np.asarray(Theta, float))
    H = np.array(prob.H)
    if regularize is not None:
        H = H + regularize * max(np.abs(np.diag(H)).max(), np.abs(H).max()) * np.eye(prob.n)
    # scale rows for the interior-point solver; does not change the QP
    A = np.array(prob.A)
    rn = np.linalg.norm(np.column_stack([A, prob.b, prob.B]), axis=1)
    rn[rn == 0] = 1.0
    A = A / rn[:, None]
    b = prob.b / rn
    Bm = prob.B / rn[:, None]
    n, m = prob.n, prob.m
    P = sp.csc_matrix(np.triu(H))
    st = clarabel.DefaultSettings()
    st.verbose = False
    st.tol_gap_abs = 1e-11
    st.tol_gap_rel = 1e-11
    st.tol_feas = 1e-11
    st.tol_ktratio = 1e-9
    st.presolve_enable = False
    st.max_iter = 400
    Z = np.full((Theta.shape[0], n), np.nan)
    if m == 0:
        for s, th in enumerate(Theta):
            Z[s] = -np.linalg.solve(H, prob.f + prob.F @ th)
        return Z
    Asp = sp.csc_matrix(A)
    cones = [clarabel.NonnegativeConeT(m)]
    solver = None
    for s, th in enumerate(Theta):
        q = prob.f + prob.F @ th
        bb = b + Bm @ th
        if solver is None:
            solver = clarabel.DefaultSolver(P, q, Asp, bb, cones, st)
        else:
            solver.update(q=q, b=bb)
        r = solver.solve()
        name = str(r.status)
        if name in ("Solved", "AlmostSolved"):
            Z[s] = _polish(H, q, A, bb, np.array(r.x), np.array(r.z))
        elif "Infeasible" in name:
            pass
        else:
            # retry from scratch once (fresh factorisation)
            solver = clarabel.DefaultSolver(P, q, Asp, bb, cones, st)
            r = solver.solve()
            if str(r.status) in ("Solved", "AlmostSolved"):
                Z[s] = _polish(H, q, A, bb, np.array(r.x), np.array(r.z))
    return Z


def feasible_box(prob: MPQP):
    """Bounding box of the feasible parameter set ``{θ in box : ∃z, Az <= b + Bθ}`` (2p LPs)."""
    from .lp import _highs_solve
    n, p = prob.n, prob.p
    rows = np.hstack([prob.A, -prob.B])
    lo, hi = prob.theta_min.copy(), prob.theta_max.copy()
    lb = np.concatenate([np.full(n, -np.inf), prob.theta_min])
    ub = np.concatenate([np.full(n, np.inf), prob.theta_max])
    for k in range(p):
        for sgn in (1.0, -1.0):
            c = np.zeros(n + p)
            c[n + k] = sgn
            x, st = _highs_solve(c, rows, prob.b, lb=lb, ub=ub)
            if st != "optimal":
                raise ValueError("the QP is infeasible for every θ in the box")
            if sgn > 0:
                lo[k] = max(lo[k], x[n + k])
            else:
                hi[k] = min(hi[k], x[n + k])
    return lo, hi


def verify(prob: MPQP, sol: MPQPSolution, n_samples: int = 10_000, seed: int = 0,
           regularize: float | None = None, Theta=None, domain: str = "box") -> VerificationReport:
    """Compare ``sol`` with an online QP solver at random parameters.

    Samples ``θ`` uniformly in the box (or uses ``Theta``), solves each QP with
    Clarabel and compares with ``sol``: the largest deviation of ``z``, feasible
    samples not covered by any region, infeasible samples claimed by a region,
    and samples strictly inside (by 1e-7 normalised units) two regions whose
    laws ``K θ + k`` differ there by more than 1e-7 relative to the scale.

    Parameters
    ----------
    prob : MPQP
    sol : MPQPSolution
    n_samples : int
    seed : int
    regularize : float, optional
        Pass the value given to :func:`solve` when H was regularised.
    Theta : (N, p) array, optional
        Explicit sample points (overrides ``n_samples``/``seed``).
    domain : {"box", "feasible"}
        Sample the parameter box, or the bounding box of the feasible parameter
        set (useful when the QP is feasible on a small part of the box).
    """
    if not isinstance(sol, MPQPSolution):
        raise ValueError(f"sol must be an MPQPSolution, got {type(sol).__name__}")
    if Theta is None:
        if int(n_samples) != n_samples or n_samples < 1:
            raise ValueError(f"n_samples must be a positive integer, got {n_samples!r}")
        rng = np.random.default_rng(seed)
        if domain == "box":
            lo, hi = prob.theta_min, prob.theta_max
        elif domain == "feasible":
            lo, hi = feasible_box(prob)
        else:
            raise ValueError(f"domain must be 'box' or 'feasible', got {domain!r}")
        Theta = lo + (hi - lo) * rng.random((int(n_samples), prob.p))
    Theta = np.atleast_2d(np.asarray(Theta, float))
    Zon = online_solve(prob, Theta, regularize)
    feas = ~np.isnan(Zon[:, 0])
    N = Theta.shape[0]
    idx = np.full(N, -1, dtype=np.intp)
    conflicts = 0
    Kall, kall = sol._laws
    zsc = max(1.0, float(np.nanmax(np.abs(Zon))) if feas.any() else 1.0)
    if sol.regions:
        step = max(1, min(2048, 20_000_000 // max(len(sol.regions), 1)))
        for s0 in range(0, N, step):
            T = Theta[s0:s0 + step]
            V = sol.violations(T)
            best = np.argmin(V, axis=1)
            ok = V[np.arange(T.shape[0]), best] <= 1e-8
            sel = np.arange(s0, s0 + T.shape[0])
            idx[sel[ok]] = best[ok]
            inside = V <= -1e-7
            multi = np.flatnonzero(inside.sum(axis=1) >= 2)
            for r in multi:
                regs = np.flatnonzero(inside[r])
                zz = np.einsum("rij,j->ri", Kall[regs], T[r]) + kall[regs]
                if np.abs(zz - zz[0]).max() > 1e-7 * zsc:
                    conflicts += 1
    covered = idx >= 0
    Zex = np.full_like(Zon, np.nan)
    if covered.any():
        Zex[covered] = np.einsum("nij,nj->ni", Kall[idx[covered]], Theta[covered]) + kall[idx[covered]]
    both = feas & covered
    err = float(np.abs(Zex[both] - Zon[both]).max()) if both.any() else 0.0
    nfeas = int(feas.sum())
    nunc = int((feas & ~covered).sum())
    return VerificationReport(
        n_samples=N, n_feasible=nfeas, n_uncovered=nunc,
        frac_uncovered=nunc / nfeas if nfeas else 0.0,
        n_spurious=int((~feas & covered).sum()), n_overlap_conflicts=int(conflicts),
        max_abs_error=err, max_rel_error=err / zsc, z_scale=zsc)
