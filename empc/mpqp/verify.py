"""Verification of an explicit solution against an independent online QP solver."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import clarabel
import daqp

from .problem import MPQP
from .solution import MPQPSolution

__all__ = ["verify", "VerificationReport", "online_solve"]


@dataclass(frozen=True)
class VerificationReport:
    """Outcome of :func:`verify`.

    Attributes
    ----------
    n_samples : int
        Parameters drawn uniformly from the box (or given).
    n_feasible : int
        Samples where the oracle solved the QP (a KKT-certified optimum, see :func:`online_solve`).
    n_infeasible : int
        Samples the oracle proved infeasible (DAQP or Clarabel, confirmed by HiGHS' simplex).
    n_unknown : int
        Samples where no oracle gave a certified answer: neither counted as feasible nor as
        infeasible.
    n_uncovered : int
        Feasible samples that no region contains.
    frac_uncovered : float
        ``n_uncovered / n_feasible``.
    n_spurious : int
        Samples proved infeasible that a region claims.
    n_overlap_conflicts : int
        Samples strictly inside two or more regions whose primal laws differ.
    max_abs_error : float
        ``max |z(θ) − z_oracle(θ)|`` over the covered feasible samples.
    max_rel_error : float
        ``max_abs_error / z_scale``.
    z_scale : float
        The problem's own scale of ``z``: ``max |z_oracle|`` over the feasible samples (1 if
        that is 0).
    max_h_error : float
        ``max ‖R(z − z_oracle)‖ / (1 + max ‖R z_oracle‖)`` with ``H = RᵀR``: the error in the
        norm the cost measures, insensitive to directions the cost hardly sees.
    oracle_kkt : float
        Largest relative KKT residual of the accepted oracle answers.
    cond_H : float
        Condition number of ``H`` (as verified, with ``regularize``).
    oracle_counts : dict
        How many samples each oracle settled (``daqp``, ``clarabel``, ``highs``).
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
    n_infeasible: int = 0
    n_unknown: int = 0
    max_h_error: float = 0.0
    oracle_kkt: float = 0.0
    cond_H: float = 1.0
    oracle_counts: dict = None

    def ok(self, tol: float = 1e-6, max_unknown_frac: float = 0.01) -> bool:
        """True when the relative error is at most ``tol``, nothing is uncovered, spurious or
        conflicting, and the oracle left at most ``max_unknown_frac`` of the samples undecided."""
        return (self.max_rel_error <= tol and self.n_uncovered == 0 and self.n_overlap_conflicts == 0
                and self.n_spurious == 0 and self.n_unknown <= max_unknown_frac * self.n_samples)


def _polish(H, q, A, b, z, y, Ae=None, be=None):
    """Refine an interior-point solution on its active set (accepted only if KKT holds).

    A few guesses of the active set (small slack and/or clearly positive
    multiplier; the equality rows ``Ae z = be`` always) are tried; the
    equality-constrained QP on a guess is solved by least squares and replaces
    ``z`` when it is primal feasible with nonnegative inequality multipliers (to
    1e-10 relative) and close to ``z``.  Otherwise the interior-point answer is
    returned unchanged.
    """
    n = z.shape[0]
    if Ae is None:
        Ae, be = np.zeros((0, n)), np.zeros(0)
    sl = b - A @ z
    sc = 1.0 + max(np.abs(b).max(initial=0), np.abs(be).max(initial=0))
    ys = 1.0 + np.abs(y).max(initial=0)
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
        Aa = np.vstack([A[act], Ae])
        k = Aa.shape[0]
        if k == 0:
            zp = np.linalg.solve(H, -q)
            lam = np.zeros(0)
        else:
            KKT = np.block([[H, Aa.T], [Aa, np.zeros((k, k))]])
            rhs = np.concatenate([-q, b[act], be])
            sol = np.linalg.lstsq(KKT, rhs, rcond=None)[0]
            zp, lam = sol[:n], sol[n:n + act.size]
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


def _kkt_residual(H, q, A, bu, Ae, be, z, lam, lam_eq, Rc=None):
    """Relative KKT residual of ``(z, λ, λ_eq)`` for ``min ½zᵀHz + qᵀz, Az <= bu, Ae z = be``:
    the largest of stationarity, primal feasibility, dual feasibility and complementarity,
    each relative to the size of its own terms.  Stationarity is measured in the cost's
    metric ``u = R z`` (``H = RᵀR``, ``Rc = R``), where it does not grow with ``cond(H)``."""
    Hz = H @ z
    g = Hz + q + A.T @ lam + Ae.T @ lam_eq
    if Rc is not None:
        def m(v):
            return np.linalg.solve(Rc.T, v)
        sc = 1.0 + np.abs(Rc @ z).max() + np.abs(m(q)).max() + np.abs(m(A.T @ lam)).max(initial=0) + \
            np.abs(m(Ae.T @ lam_eq)).max(initial=0)
        r = np.abs(m(g)).max() / sc
    else:
        sc = 1.0 + np.abs(Hz).max() + np.abs(q).max() + np.abs(A.T @ lam).max(initial=0) + \
            np.abs(Ae.T @ lam_eq).max(initial=0)
        r = np.abs(g).max() / sc
    if A.shape[0]:
        Az = A @ z
        rs = 1.0 + np.abs(A) @ np.abs(z) + np.abs(bu)
        r = max(r, float(np.max((Az - bu) / rs)), float(np.max(-lam)) / (1.0 + np.abs(lam).max()),
                float(np.max(np.abs(lam * (bu - Az)) / (rs * (1.0 + np.abs(lam).max())))))
    if Ae.shape[0]:
        Az = Ae @ z
        r = max(r, float(np.max(np.abs(Az - be) / (1.0 + np.abs(Ae) @ np.abs(z) + np.abs(be)))))
    return r


#: an oracle answer is accepted when its relative KKT residual is at most this
ORACLE_KKT_TOL = 1e-8


def online_solve(prob: MPQP, Theta, regularize: float | None = None, details: bool = False):
    """Solve the QP at each row of ``Theta`` with oracles whose answers are checked.

    1. DAQP (dual active set, exact on its active set) on the problem with its equalities
       (and with each exact opposite pair of inequality rows as one equality row); its
       answer is accepted when the KKT conditions hold to :data:`ORACLE_KKT_TOL` (relative,
       each condition against the size of its own terms, stationarity in the metric of
       the cost).
    2. Otherwise Clarabel (interior point, rows scaled) with its status read: ``Solved`` /
       ``AlmostSolved`` are refined on their active set and accepted under the same KKT test.
    3. A claim of infeasibility (DAQP's or Clarabel's) is accepted only when HiGHS' dual
       simplex finds the constraints infeasible too.
    Anything else is *unknown*, never infeasible.

    Returns
    -------
    Z : (N, n) array, NaN rows where there is no certified optimum.
    With ``details=True`` also ``status`` (``"optimal"``, ``"infeasible"``, ``"unknown"``
    per row), the KKT residuals and the counts per oracle.
    """
    from .solver import check_hessian

    Theta = np.atleast_2d(np.asarray(Theta, float))
    # the solver's one regularisation rule (and its checks) when regularize is given
    H = np.array(prob.H, float) if regularize is None else check_hessian(prob.H, regularize)
    n, m, q = prob.n, prob.m, prob.meq
    N = Theta.shape[0]
    Z = np.full((N, n), np.nan)
    status = np.array(["unknown"] * N, dtype=object)
    kkt = np.full(N, np.nan)
    counts = dict(daqp=0, clarabel=0, highs=0)
    try:
        Rc = np.linalg.cholesky(H).T
    except np.linalg.LinAlgError:
        from .solver import NotPositiveDefiniteError
        w0 = float(np.linalg.eigvalsh(H)[0])
        raise NotPositiveDefiniteError(
            f"H: the online oracles (DAQP, Clarabel) need H positive definite, smallest eigenvalue "
            f"{w0:.3e} (with equality constraints the solver needs it only on their null space); "
            f"pass the regularize= the problem was solved with") from None
    # DAQP gets an equality written as two opposite inequalities as one equality row (the
    # same feasible set; its multiplier goes to the first row or, negated, the second)
    from .reduce import opposite_pairs
    pairs = opposite_pairs(prob.A, prob.b, prob.B)
    second = np.zeros(m, bool)
    first = np.zeros(m, bool)
    for i, j in pairs:
        first[i] = True
        second[j] = True
    rows_d = np.flatnonzero(~second)
    Aall = np.vstack([prob.A[rows_d], prob.Aeq])
    sense = np.concatenate([np.where(first[rows_d], 5, 0).astype(np.intc), np.full(q, 5, dtype=np.intc)])
    pair_of = {i: j for i, j in pairs}
    Ae = prob.Aeq
    clar = None
    for s, th in enumerate(Theta):
        qv = prob.f + prob.F @ th
        bu = prob.b + prob.B @ th
        be = prob.beq + prob.Beq @ th
        if m + q == 0:
            Z[s] = np.linalg.solve(H, -qv)
            status[s] = "optimal"
            kkt[s] = 0.0
            counts["daqp"] += 1
            continue
        bud = np.concatenate([bu[rows_d], be])
        bl = np.concatenate([np.where(first[rows_d], bu[rows_d], -1e30), be])
        x, _, flag, info = daqp.solve(H, qv, Aall, bud, bl, sense, primal_tol=1e-10)
        claim_inf = False
        if flag in (1, 2):
            ld = np.asarray(info["lam"])
            lam = np.zeros(m)
            lam[rows_d] = ld[:rows_d.size]
            for i, j in pair_of.items():
                if lam[i] < 0:       # the equality's multiplier belongs to the opposite row
                    lam[j] = -lam[i] * np.linalg.norm(prob.A[i]) / np.linalg.norm(prob.A[j])
                    lam[i] = 0.0
            r = _kkt_residual(H, qv, prob.A, bu, Ae, be, np.asarray(x), lam, ld[rows_d.size:], Rc)
            if r <= ORACLE_KKT_TOL:
                Z[s], status[s], kkt[s] = x, "optimal", r
                counts["daqp"] += 1
                continue
        elif flag == -1:
            claim_inf = True
        if claim_inf and _highs_infeasible(prob, bu, be):
            status[s] = "infeasible"
            counts["highs"] += 1
            continue
        if clar is None:
            clar = _Clarabel(prob, H, pairs)
        res = clar.solve(qv, bu, be)
        if res[0] == "optimal":
            z, lam, lam_eq = res[1:]
            r = _kkt_residual(H, qv, prob.A, bu, Ae, be, z, lam, lam_eq, Rc)
            if r <= ORACLE_KKT_TOL:
                Z[s], status[s], kkt[s] = z, "optimal", r
                counts["clarabel"] += 1
                continue
        elif res[0] == "infeasible" and not claim_inf and _highs_infeasible(prob, bu, be):
            status[s] = "infeasible"
            counts["highs"] += 1
    if details:
        return Z, status, kkt, counts
    return Z


def _highs_infeasible(prob, bu, be):
    """True when HiGHS' simplex finds ``A z <= bu, Aeq z = be`` infeasible."""
    from .lp import _highs_solve
    q = prob.meq
    _, st = _highs_solve(np.zeros(prob.n), prob.A, bu, A_eq=prob.Aeq if q else None, b_eq=be if q else None)
    return st == "infeasible"


class _Clarabel:
    """Clarabel on the QP with rows scaled (does not change the QP); refined on its active set."""

    def __init__(self, prob, H, pairs=()):
        self.prob, self.H, self.pairs = prob, H, tuple(pairs)
        n, m, q = prob.n, prob.m, prob.meq
        A = np.vstack([prob.A, prob.Aeq])
        rn = np.linalg.norm(A, axis=1)
        rn[rn == 0] = 1.0
        self.rn = rn
        self.A = A / rn[:, None]
        self.P = sp.csc_matrix(np.triu(H))
        st = clarabel.DefaultSettings()
        st.verbose = False
        st.tol_gap_abs = 1e-11
        st.tol_gap_rel = 1e-11
        st.tol_feas = 1e-11
        st.tol_ktratio = 1e-9
        st.presolve_enable = False
        st.max_iter = 400
        self.st = st
        self.Asp = sp.csc_matrix(self.A)
        self.cones = ([clarabel.ZeroConeT(q)] if q else []) + ([clarabel.NonnegativeConeT(m)] if m else [])
        # Clarabel wants the zero cone rows first
        self.order = np.concatenate([np.arange(m, m + q), np.arange(m)]).astype(np.intp)
        self.Asp = sp.csc_matrix(self.A[self.order])
        self.solver = None

    def solve(self, qv, bu, be):
        prob = self.prob
        m, q = prob.m, prob.meq
        bb = (np.concatenate([bu, be]) / self.rn)[self.order]
        for attempt in range(2):
            if self.solver is None or attempt:
                self.solver = clarabel.DefaultSolver(self.P, qv, self.Asp, bb, self.cones, self.st)
            else:
                self.solver.update(q=qv, b=bb)
            r = self.solver.solve()
            name = str(r.status)
            if name in ("Solved", "AlmostSolved"):
                zs = np.array(r.z)
                y = np.empty(m + q)
                y[self.order] = zs
                y = y / self.rn
                z = _polish(self.H, qv, prob.A, bu, np.array(r.x), y[:m], prob.Aeq, be)
                lam, lam_eq = _multipliers(self.H, qv, prob.A, bu, prob.Aeq, z, y[:m], self.pairs)
                return "optimal", z, lam, lam_eq
            if name in ("PrimalInfeasible", "AlmostPrimalInfeasible"):
                return ("infeasible",)
        return ("unknown",)


def _multipliers(H, q, A, bu, Ae, z, y, pairs=()):
    """Least-squares multipliers on the rows tight at ``z`` (``y`` picks them).

    For an equality written as the opposite rows ``(i, j)`` only the difference of their
    multipliers is determined; it is given to the row it belongs to (the other gets 0)."""
    n = z.shape[0]
    sl = bu - A @ z
    tight = np.flatnonzero((sl <= 1e-8 * (1 + np.abs(bu))) | (y > 1e-9 * (1 + np.abs(y).max(initial=0))))
    M = np.vstack([A[tight], Ae]).T
    lam = np.zeros(A.shape[0])
    if M.shape[1] == 0:
        return lam, np.zeros(0)
    sol = np.linalg.lstsq(M, -(H @ z + q), rcond=None)[0]
    lam[tight] = sol[:tight.size]
    for i, j in pairs:
        ni, nj = np.linalg.norm(A[i]), np.linalg.norm(A[j])
        net = lam[i] * ni - lam[j] * nj
        lam[i], lam[j] = max(net, 0.0) / ni, max(-net, 0.0) / nj
    return lam, sol[tight.size:]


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

    Samples ``θ`` uniformly in the box (or uses ``Theta``), solves each QP with the
    checked oracles of :func:`online_solve` (DAQP, then Clarabel; infeasibility confirmed
    by HiGHS; undecided samples counted apart as ``n_unknown``) and compares with
    ``sol``: the largest deviation of ``z`` (absolute, relative to the problem's own
    scale ``max |z|``, and in the cost's norm ``‖R·‖``), feasible samples not covered
    by any region, infeasible samples claimed by a region, and samples strictly inside
    (by 1e-7 normalised units) two regions whose laws ``K θ + k`` differ there by more
    than 1e-7 relative to the scale.  The report carries ``cond(H)`` and the oracle's
    largest KKT residual.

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
    Zon, ost, kkt, counts = online_solve(prob, Theta, regularize, details=True)
    feas = ost == "optimal"
    infeas = ost == "infeasible"
    N = Theta.shape[0]
    idx = np.full(N, -1, dtype=np.intp)
    conflicts = 0
    Kall, kall = sol._laws
    zmax = float(np.abs(Zon[feas]).max()) if feas.any() else 0.0
    zsc = zmax if zmax > 0 else 1.0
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
    from .solver import check_hessian

    H = np.array(prob.H, float) if regularize is None else check_hessian(prob.H, regularize)  # as online_solve
    w = np.linalg.eigvalsh(H)
    cond = float(w[-1] / w[0]) if w[0] > 0 else np.inf
    herr = 0.0
    if both.any() and w[0] > 0:
        Rc = np.linalg.cholesky(H).T
        dz = (Zex[both] - Zon[both]) @ Rc.T
        zn = np.linalg.norm(Zon[feas] @ Rc.T, axis=1).max()
        herr = float(np.linalg.norm(dz, axis=1).max() / (1.0 + zn))
    nfeas = int(feas.sum())
    nunc = int((feas & ~covered).sum())
    return VerificationReport(
        n_samples=N, n_feasible=nfeas, n_uncovered=nunc,
        frac_uncovered=nunc / nfeas if nfeas else 0.0,
        n_spurious=int((infeas & covered).sum()), n_overlap_conflicts=int(conflicts),
        max_abs_error=err, max_rel_error=err / zsc, z_scale=zsc,
        n_infeasible=int(infeas.sum()), n_unknown=int((~feas & ~infeas).sum()), max_h_error=herr,
        oracle_kkt=float(np.nanmax(kkt)) if feas.any() else 0.0, cond_H=cond, oracle_counts=counts)
