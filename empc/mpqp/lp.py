"""Small dense LPs for the exploration: DAQP first, HiGHS as a fallback.

All LPs here are tiny (a few parameters, tens of rows) and there are many of
them, so the per-call overhead dominates: ``daqp.solve`` costs ~10 µs a call,
HiGHS through ``highspy`` ~0.5 ms.  DAQP solves LPs by proximal-point
iterations on a dual active-set QP solver; when it reports anything but
success (or infeasibility) the LP is re-solved with HiGHS' dual simplex.
"""

from __future__ import annotations

import contextlib

import numpy as np
import daqp
import highspy

__all__ = ["chebyshev", "lp_max", "LPStats"]

_INF = 1e30
#: DAQP's proximal LP iterations are capped; a capped LP goes to HiGHS, which is
#: faster on the large, badly conditioned LPs of big problems (m ~ 150, p ~ 9).  On the
#: thesis-size benchmark problem (p = 9, m = 150) half of DAQP's successful LPs take <= 41 iterations and 6.5 % more
#: than 100, while a capped LP at 400 cost 2.4 ms before HiGHS took it (1.4 ms): at 100,
#: 1.6x the regions per CPU second (docs/benchmarks/mpqp.md); on the Hp = 60 tightening problem 0.26 % of
#: the LPs go to HiGHS instead.
DAQP_LP_ITER_LIMIT = 100
#: DAQP's primal feasibility tolerance for the LPs.  Its default, 1e-6, lets it stop on
#: points that violate rows by up to ~4e-7 (seen on the chain of masses); the certificate
#: (rows to 1e-10) rejects those and HiGHS re-solves them at ~2 ms each.  At 1e-9 DAQP
#: iterates on instead (chain N=5: HiGHS LPs 70 -> 21; Hp = 60 tightening problem: 57 -> 37).
DAQP_LP_PRIMAL_TOL = 1e-9


#: ``(empc_mpqp_lp_certify, ffi.from_buffer)`` of the C kernel while a solve that uses it
#: runs (:func:`kernel_certificates`), else ``None``: the numpy quick certificate
_KERN = None


@contextlib.contextmanager
def kernel_certificates(mod):
    """Within the block, :func:`_certify` runs its quick test in the C kernel ``mod``
    (:mod:`empc.mpqp._ckernel`; ``None``: numpy)."""
    global _KERN
    old = _KERN
    _KERN = None if mod is None else (mod.lib.empc_mpqp_lp_certify, mod.ffi.from_buffer)
    try:
        yield
    finally:
        _KERN = old


class LPStats:
    """Counters for the LPs solved (process-local)."""

    daqp = 0
    highs = 0
    highs_retries = 0


_HIGHS_QUIET = False


def _new_highs():
    """A silent ``highspy.Highs``.

    HiGHS prints its copyright banner to the C-level stdout in the first
    constructor call of a process, before any option can switch output off;
    that one call runs with file descriptor 1 pointed at /dev/null.
    """
    global _HIGHS_QUIET
    if _HIGHS_QUIET:
        h = highspy.Highs()
    else:
        import os
        import sys
        try:
            sys.stdout.flush()
            saved = os.dup(1)
        except (OSError, ValueError, AttributeError):
            saved = None
        if saved is None:
            h = highspy.Highs()
        else:
            devnull = os.open(os.devnull, os.O_WRONLY)
            try:
                os.dup2(devnull, 1)
                h = highspy.Highs()
            finally:
                os.dup2(saved, 1)
                os.close(saved)
                os.close(devnull)
        _HIGHS_QUIET = True
    h.setOptionValue("output_flag", False)
    return h


_HIGHS = (None, None)


def _highs_instance():
    """One silent HiGHS object per process with the LP tolerances set, reused.

    ``passModel`` replaces the previous model (and its basis), so each LP is solved
    from scratch as with a fresh object; constructing one costs ~0.3 ms, a third of
    solving these LPs.  A forked child makes its own (the parent's may hold threads).
    """
    global _HIGHS
    import os
    pid = os.getpid()
    if _HIGHS[0] != pid:
        h = _new_highs()
        h.setOptionValue("primal_feasibility_tolerance", 1e-10)
        h.setOptionValue("dual_feasibility_tolerance", 1e-10)
        # presolve costs more than it saves on LPs of ~10 columns (captured thesis-size
        # benchmark LPs: 2.1 -> 1.4 ms each without it, the same answers)
        h.setOptionValue("presolve", "off")
        _HIGHS = (pid, h)
    return _HIGHS[1]


def _highs_solve(c, A_ub, b_ub, A_eq=None, b_eq=None, lb=None, ub=None):
    """min c'x s.t. A_ub x <= b_ub, A_eq x = b_eq, lb <= x <= ub via HiGHS.

    Returns (x, status) with status 'optimal', 'infeasible' or 'failed'.
    """
    LPStats.highs += 1
    nv = c.shape[0]
    rows = [A_ub] + ([A_eq] if A_eq is not None else [])
    Amat = np.vstack(rows) if rows else np.zeros((0, nv))
    rl = np.concatenate([np.full(A_ub.shape[0], -highspy.kHighsInf)]
                        + ([b_eq] if A_eq is not None else []))
    ru = np.concatenate([b_ub] + ([b_eq] if A_eq is not None else []))
    h = _highs_instance()
    lp = highspy.HighsLp()
    lp.num_col_ = nv
    lp.num_row_ = Amat.shape[0]
    lp.col_cost_ = np.asarray(c, float)
    lp.col_lower_ = np.full(nv, -highspy.kHighsInf) if lb is None else np.where(np.isfinite(lb), lb, -highspy.kHighsInf)
    lp.col_upper_ = np.full(nv, highspy.kHighsInf) if ub is None else np.where(np.isfinite(ub), ub, highspy.kHighsInf)
    lp.row_lower_ = rl
    lp.row_upper_ = ru
    Ac = np.asfortranarray(Amat)
    nz = Ac != 0
    lp.a_matrix_.format_ = highspy.MatrixFormat.kColwise
    lp.a_matrix_.start_ = np.concatenate([[0], np.cumsum(nz.sum(axis=0))]).astype(np.int32)
    idx = [np.flatnonzero(nz[:, j]) for j in range(nv)]
    lp.a_matrix_.index_ = np.concatenate(idx).astype(np.int32) if idx else np.zeros(0, np.int32)
    lp.a_matrix_.value_ = np.concatenate([Ac[ix, j] for j, ix in enumerate(idx)]) if idx else np.zeros(0)
    h.passModel(lp)
    h.run()
    st = h.getModelStatus()
    if st == highspy.HighsModelStatus.kOptimal:
        return np.array(h.getSolution().col_value), "optimal"
    if st == highspy.HighsModelStatus.kInfeasible:
        return None, "infeasible"
    # HiGHS can stop without a status at the 1e-10 tolerances on LPs with a wide range
    # of row scales (thesis-size benchmark problem: a region of Chebyshev radius 1.7e-6 came back
    # unsolved, was taken as empty, and left a gap).  One retry at 1e-8; its point is
    # accepted only if it satisfies every row to 1e-8 (1 + |A_i|·|x|).
    LPStats.highs_retries += 1
    try:
        h.setOptionValue("primal_feasibility_tolerance", 1e-8)
        h.setOptionValue("dual_feasibility_tolerance", 1e-8)
        h.passModel(lp)
        h.run()
        st = h.getModelStatus()
    finally:
        h.setOptionValue("primal_feasibility_tolerance", 1e-10)
        h.setOptionValue("dual_feasibility_tolerance", 1e-10)
    if st == highspy.HighsModelStatus.kOptimal:
        x = np.array(h.getSolution().col_value)
        Ax = Amat @ x
        tol = 1e-8 * (1.0 + np.abs(Amat) @ np.abs(x))
        if np.all(Ax - ru <= tol) and np.all(rl - Ax <= tol) and \
                (lb is None or np.all(x >= np.asarray(lb) - 1e-8)) and (ub is None or np.all(x <= np.asarray(ub) + 1e-8)):
            return x, "optimal"
    elif st == highspy.HighsModelStatus.kInfeasible:
        return None, "infeasible"
    return None, "failed"


#: ufunc reductions called directly: ``ndarray.max()`` goes through two Python-level
#: wrappers (``_methods._amax``) that cost more than the reduction of a 50-vector;
#: ``np.maximum.reduce(a)`` is the same reduction (bitwise the same result)
_max = np.maximum.reduce
_min = np.minimum.reduce


def _certify(c, A, bu, bl, x, lam, bscale=None, absA=None, sc=None):
    """Polish a DAQP LP answer on its active set and certify optimality.

    First DAQP's own multipliers are checked: dual residual ``‖c + Aᵀλ‖∞``
    below 1e-10 relative to ``1 + ‖c‖∞``, every row feasible to
    ``1e-10 (1 + |A_i|·|x|)`` (relative to the size of the row's own terms, so
    rows with a large right-hand side far away do not loosen the test), and a
    duality gap below 1e-10 relative.  Otherwise multipliers of the
    (nonzero-λ) active rows are recomputed by least squares, the point is
    projected onto those rows, and the answer is accepted only if it passes the
    same tests.  ``absA`` is ``|A|`` if the caller keeps it (``bscale`` is accepted for
    backward compatibility and unused); ``sc`` is ``1 + ‖c‖∞`` if the caller knows it
    (a fixed objective).
    """
    lam = np.asarray(lam)
    if sc is None:
        sc = 1.0 + _max(np.abs(c))
    kern = _KERN
    if kern is not None and A.shape[1] <= 64 and A.flags.c_contiguous:
        # the quick test below in one C call (the same tolerances; lower bounds checked too)
        fn, fb = kern
        try:
            ok = fn(A.shape[0], A.shape[1], fb(c), fb(A), fb(bu), fb(bl), fb(x), fb(lam), sc)
        except (TypeError, ValueError, BufferError):      # an argument that is no plain buffer
            ok = None
        if ok is not None:
            return (True, x) if ok else _certify_full(c, A, bu, bl, x, lam, absA, sc)
    # quick certificate with DAQP's own multipliers (the same tests as below, with the
    # reductions and products called directly: this path is taken for almost every LP)
    res = A.T.dot(lam)
    res += c
    if _max(np.abs(res, out=res)) <= 1e-10 * sc:
        viol = A.dot(x)
        viol -= bu
        # the per-row tolerance 1e-10 (1 + |A_i|·|x|) is at least 1e-10: only rows
        # violated by more than that need the finer test (and |A| at all)
        feas = _max(viol) <= 1e-10
        if not feas:
            if absA is None:
                absA = np.abs(A)
            feas = (viol - 1e-10 * (absA @ np.abs(x))).max() <= 1e-10
        if feas:
            cx = c.dot(x)
            if lam.size and _min(lam) >= 0.0:
                # every multiplier belongs to an upper bound (zero ones add nothing; the
                # bound 1e30 of a switched-off row is finite and has λ = 0)
                dual = lam.dot(bu)
            else:
                used = lam != 0
                lu = lam[used]
                dual = lu @ np.where(lu >= 0, bu[used], bl[used])
            if abs(cx + dual) <= 1e-10 * (sc + abs(cx)):
                return True, x
    return _certify_full(c, A, bu, bl, x, lam, absA, sc)


def _certify_full(c, A, bu, bl, x, lam, absA, sc):
    """The full test of :func:`_certify` (multipliers by least squares on the active rows,
    the point projected onto them).  A non-finite answer is never certified."""
    if not np.all(np.isfinite(x)) or not np.all(np.isfinite(lam)):
        return False, x
    if absA is None:
        absA = np.abs(A)
    lmax = np.abs(lam).max() if lam.size else 0.0
    act = np.flatnonzero(np.abs(lam) > 1e-12 * max(lmax, 1.0))
    if act.size == 0:
        return bool(np.abs(c).max() <= 1e-12), x
    Aa = A[act]
    upper = lam[act] > 0
    ra = np.where(upper, bu[act], bl[act])
    la, *_ = np.linalg.lstsq(Aa.T, -c, rcond=None)
    if np.abs(Aa.T @ la + c).max() > 1e-10 * sc:
        return False, x
    eq = bu[act] - bl[act] <= 1e-14 * (1 + np.abs(bu[act]))
    if np.any((la * np.where(upper, 1.0, -1.0) < -1e-12 * sc) & ~eq):
        return False, x
    xp = x + np.linalg.lstsq(Aa, ra - Aa @ x, rcond=None)[0]
    Ax = A @ xp
    tol = 1e-10 * (1.0 + absA @ np.abs(xp))
    if np.any(Ax - bu > tol) or np.any(bl - Ax > tol):
        return False, x
    gap = c @ xp + la @ ra
    if abs(gap) > 1e-10 * (sc + abs(c @ xp)):
        return False, x
    return True, xp


def _daqp_lp(c, A, bu, sense, nbounds=0, bl=None, bscale=None, absA=None, sc=None, duals=None):
    """DAQP LP; an 'optimal' answer is accepted only with a certificate.

    DAQP's proximal-point LP iterations can stop slightly short of the optimum
    on thin polytopes, so its multipliers are checked: dual residual
    ``‖c + Aᵀλ‖∞`` and duality gap must be below 1e-9 (relative), else the
    flag 0 sends the caller to HiGHS.  ``sc = 1 + ‖c‖∞`` may be passed by callers
    with a fixed objective (see :func:`_certify`).  If ``duals`` is a list, DAQP's
    multipliers ``λ`` of a certified answer (``c + Aᵀλ = 0``) are appended to it.
    """
    LPStats.daqp += 1
    if bl is None:
        bl = np.full(bu.shape[0], -_INF)
    x, _, flag, info = daqp.solve(None, c, A, bu, bl, sense, eta_prox=1e-12, iter_limit=DAQP_LP_ITER_LIMIT,
                                  primal_tol=DAQP_LP_PRIMAL_TOL)
    if flag == 1 or flag == 2:
        ok, x = _certify(c, A, bu, bl, x, info["lam"], bscale, absA, sc)
        if not ok:
            return x, 0
        if duals is not None:
            duals.append(np.asarray(info["lam"]))
    return x, flag


def chebyshev(E, e, eq_row=None, eq_rhs=0.0, rmax=1.0):
    """Chebyshev ball of ``{t : E t <= e}`` (rows of ``E`` of unit norm).

    Solves  max r  s.t.  E t + r <= e,  r <= rmax  (and ``eq_row · t = eq_rhs`` if
    given, which gives the ball of a facet inside its hyperplane).

    Returns
    -------
    (center, radius) ; radius is ``-inf`` when the set is empty.
    """
    m, p = E.shape
    c = np.zeros(p + 1)
    c[p] = -1.0
    rows = [np.hstack([E, np.ones((m, 1))])]
    bu = [e]
    sense = [np.zeros(m, dtype=np.intc)]
    if eq_row is not None:
        rows.append(np.append(eq_row, 0.0)[None, :])
        bu.append(np.array([eq_rhs]))
        sense.append(np.array([5], dtype=np.intc))
    Acat = np.vstack(rows)
    bcat = np.concatenate(bu)
    bl = np.full(bcat.shape[0], -_INF)
    if eq_row is not None:
        bl[-1] = eq_rhs
    # bound on r as an explicit row (DAQP: rows after simple bounds)
    rb = np.zeros((1, p + 1))
    rb[0, p] = 1.0
    Acat = np.vstack([Acat, rb])
    bcat = np.append(bcat, rmax)
    bl = np.append(bl, -_INF)
    sn = np.concatenate(sense + [np.zeros(1, dtype=np.intc)])
    x, flag = _daqp_lp(c, Acat, bcat, sn, bl=bl)
    if flag == 1 or flag == 2:
        return x[:p], float(x[p])
    if flag == -1:
        return None, -np.inf
    # fallback
    x, st = _highs_solve(c, np.hstack([E, np.ones((m, 1))]), e,
                         A_eq=None if eq_row is None else np.append(eq_row, 0.0)[None, :],
                         b_eq=None if eq_row is None else np.array([eq_rhs]),
                         ub=np.append(np.full(p, np.inf), rmax))
    if st == "optimal":
        return x[:p], float(x[p])
    return None, -np.inf


def lp_max(cobj, E, e, eq_row=None, eq_rhs=0.0):
    """max cobj·t s.t. E t <= e (and eq_row·t = eq_rhs).

    Returns (t, value), or (None, -inf) when infeasible.  The feasible set must
    be bounded in the direction ``cobj`` (callers include the parameter box).
    """
    cobj = np.asarray(cobj, float)
    sense = np.zeros(E.shape[0], dtype=np.intc)
    bl = None
    if eq_row is not None:
        E = np.vstack([E, eq_row[None, :]])
        e = np.append(e, eq_rhs)
        sense = np.append(sense, np.intc(5)).astype(np.intc)
        bl = np.full(E.shape[0], -_INF)
        bl[-1] = eq_rhs
    x, flag = _daqp_lp(-cobj, E, e, sense, bl=bl)
    if flag == 1 or flag == 2:
        return x, float(cobj @ x)
    if flag == -1:
        return None, -np.inf
    if eq_row is not None:
        x, st = _highs_solve(-cobj, E[:-1], e[:-1], A_eq=E[-1:], b_eq=e[-1:])
    else:
        x, st = _highs_solve(-cobj, E, e)
    if st == "optimal":
        return x, float(cobj @ x)
    return None, -np.inf


class PolytopeLP:
    """``max cobj·t`` over one polytope ``{t : E t <= e, eq_row·t = eq_rhs}`` for many objectives.

    The LP matrix is assembled once (the objective changes between calls);
    same answers as :func:`lp_max`.
    """

    def __init__(self, E, e, eq_row=None, eq_rhs=0.0):
        m, p = E.shape
        k = m + (eq_row is not None)
        A = np.empty((k, p))
        A[:m] = E
        bu = np.empty(k)
        bu[:m] = e
        self.sense = np.zeros(k, dtype=np.intc)
        self.bl = np.full(k, -_INF)
        if eq_row is not None:
            A[m] = eq_row
            bu[m] = eq_rhs
            self.sense[m] = 5
            self.bl[m] = eq_rhs
        self.A, self.bu, self.m = A, bu, m
        self.eq = eq_row is not None

    def max(self, cobj, duals=None):
        """``(t, value)`` of ``max cobj·t``, ``(None, -inf)`` if infeasible.  If ``duals`` is a
        list and DAQP answered, its multipliers ``y >= 0`` (``Aᵀy = cobj``) are appended."""
        x, flag = _daqp_lp(-cobj, self.A, self.bu, self.sense, bl=self.bl, duals=duals)
        if flag == 1 or flag == 2:
            return x, float(cobj @ x)
        if flag == -1:
            return None, -np.inf
        m = self.m
        if self.eq:
            x, st = _highs_solve(-cobj, self.A[:m], self.bu[:m], A_eq=self.A[m:], b_eq=self.bu[m:])
        else:
            x, st = _highs_solve(-cobj, self.A, self.bu)
        if st == "optimal":
            return x, float(cobj @ x)
        return None, -np.inf


_RLP_C = {}
_RLP_SHARED = {}


class RegionLP:
    """Chebyshev LPs of one polytope ``{t : E t <= e}`` and of its facets, built once.

    The LP matrix ``[E 1; 0 1]`` is assembled once per region; the facet LP of
    row ``j`` turns that row into the equality ``E_j t = e_j`` (no radius
    term) and switches off the rows of its duplicate group by an infinite
    bound, in place, and restores them afterwards.
    """

    def __init__(self, E, e, rmax=1.0):
        m, p = E.shape
        self.m, self.p = m, p
        A = np.empty((m + 1, p + 1))
        A[:m, :p] = E
        A[:m, p] = 1.0
        A[m, :p] = 0.0
        A[m, p] = 1.0
        self.A = A
        bu = np.empty(m + 1)
        bu[:m] = e
        bu[m] = rmax
        self.bu = bu
        self.bl = np.full(m + 1, -_INF)
        self.sense = np.zeros(m + 1, dtype=np.intc)
        self.c = np.zeros(p + 1)
        self.c[p] = -1.0

    @classmethod
    def from_matrix(cls, A, bu):
        """Wrap an LP matrix ``A = [E 1; 0 1]`` and bounds ``bu = [e; rmax]`` the caller built
        (no copies: ``E = A[:-1, :-1]`` may be the region's own row matrix, a view)."""
        self = object.__new__(cls)
        m1, p1 = A.shape
        self.m, self.p = m1 - 1, p1 - 1
        self.A, self.bu = A, bu
        # lower bounds and senses are the same for every region of one size: shared
        # (facet() changes one entry and restores it before returning)
        shared = _RLP_SHARED.get(m1)
        if shared is None:
            shared = _RLP_SHARED[m1] = (np.full(m1, -_INF), np.zeros(m1, dtype=np.intc))
        self.bl, self.sense = shared
        c = _RLP_C.get(p1)
        if c is None:
            c = np.zeros(p1)
            c[-1] = -1.0            # shared, never written (DAQP needs a writable buffer)
            _RLP_C[p1] = c
        self.c = c
        return self

    def _solve(self):
        # the objective is -e_r: 1 + ‖c‖∞ = 2
        x, flag = _daqp_lp(self.c, self.A, self.bu, self.sense, bl=self.bl, sc=2.0)
        if flag == 1 or flag == 2:
            return x[:self.p], float(x[self.p])
        if flag == -1:
            return None, -np.inf
        eq = self.sense == 5
        ineq = ~eq & (self.bu < 1e29)
        x, st = _highs_solve(self.c, self.A[ineq], self.bu[ineq],
                             A_eq=self.A[eq] if eq.any() else None, b_eq=self.bu[eq] if eq.any() else None)
        if st == "optimal":
            return x[:self.p], float(x[self.p])
        return None, -np.inf

    def center(self):
        """Chebyshev centre and radius of the polytope."""
        return self._solve()

    def facet(self, j, dup):
        """Chebyshev centre and radius of the facet ``E_j t = e_j`` (rows ``dup`` share it)."""
        A, bu, bl, sense = self.A, self.bu, self.bl, self.sense
        # a row alone on its hyperplane (the usual case) has no other rows to switch off
        alone = dup.size == 1 and dup[0] == j
        if not alone:
            saved = bu[dup].copy()
            bu[dup] = _INF
            bu[j] = saved[list(dup).index(j)] if j in dup else bu[j]
        bl[j] = bu[j]
        sense[j] = 5
        A[j, self.p] = 0.0
        try:
            return self._solve()
        finally:
            A[j, self.p] = 1.0
            sense[j] = 0
            bl[j] = -_INF
            if not alone:
                bu[dup] = saved
