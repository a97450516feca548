"""The certificate of an explicit solution: every stored law is optimal on its whole region.

For a region ``P = {θ : E θ <= e}`` with active set 𝒜, primal law ``z = Kθ + k`` and dual
law ``λ_𝒜 = Lθ + l``, the KKT conditions of the (convex) QP,

.. math::

    H z + f + F\\theta + A_{\\mathcal A}^\\top\\lambda_{\\mathcal A} = 0,\\quad
    A_{\\mathcal A} z = b_{\\mathcal A} + B_{\\mathcal A}\\theta,\\quad
    \\lambda_{\\mathcal A} \\ge 0,\\quad A_j z \\le b_j + B_j\\theta\\ (j \\notin \\mathcal A),

are sufficient for optimality.  The first two are affine identities in θ and are checked
on the coefficients (relative 1e-8; stationarity in the metric ``u = R z`` of the cost,
``H = RᵀR``, where the law's round-off does not grow with ``cond(H)``).  The last two are affine functions ``g(θ) <= 0`` that
must hold on all of ``P``: a row is settled without an LP when the parameter box bounds it
or it is one of the region's stored facets (and, for ``p <= 6``, by the region's vertices);
each row left gets an LP, and the optimal basis of each LP bounds the rows still to do by
weak duality (:func:`dual_bound`: multipliers ``y >= 0`` on that basis, checked on the
region's own rows), so rows maximised at the same vertex need no LP of their own.  Each ``g`` is measured in the solver's normal form (``t ∈ [-1, 1]^p``, rows
``A_j R⁻¹`` of unit norm, ``H = RᵀR``; multipliers likewise), and accepted when

    max_P g  <=  DIST_TOL · ‖∇_t g‖ + REL_TOL · S_g,

i.e. the region reaches at most ``DIST_TOL`` (in ``t``) beyond the hyperplane ``g = 0``, or
the violation is at most ``REL_TOL`` of ``S_g``, the size of the terms ``g`` is made of
(``|A_j||K||θ| + |A_j||k| + |b_j| + |B_j||θ|`` over the box, or the region's largest
multiplier).  With that, two regions whose laws
differ cannot overlap in a full-dimensional set (the QP's minimiser is unique), and every
point of every region gets the optimal ``z`` to the same tolerance.
"""

from __future__ import annotations

import numpy as np

from . import lp as _lp

__all__ = ["check_regions", "dual_bound", "DIST_TOL", "REL_TOL"]

#: how far (normalised parameter units) a region may reach beyond a row of its true critical region
DIST_TOL = 1e-7
#: allowance relative to the size of the terms a row is made of (``|A_j||K||θ| + |A_j||k| +
#: |b_j| + |B_j||θ|``, or the region's largest multiplier): an optimality error of this
#: relative size is accepted (rows within ~1e-8 of each other, e.g. near-duplicates, leave
#: violations of that size that no double-precision solver resolves)
REL_TOL = 1e-8
#: relative tolerance of the KKT identities (stationarity, active rows)
ID_TOL = 1e-8


#: regions of up to this many parameters get their vertices enumerated (Qhull)
VERTEX_MAX_P = 6
#: a row whose maximum over the vertices is above this fraction of its tolerance gets an LP
VERTEX_MARGIN = 0.5


def _vertices(Et, et, tc):
    """Vertices of ``{t : Et t <= et}`` (bounded; ``tc`` strictly inside), or ``None``."""
    p = Et.shape[1]
    if p == 1:
        a = Et[:, 0]
        up = et[a > 0] / a[a > 0]
        dn = et[a < 0] / a[a < 0]
        if not up.size or not dn.size:
            return None
        return np.array([[up.min()], [dn.max()]])
    from scipy.spatial import HalfspaceIntersection
    try:
        hs = HalfspaceIntersection(np.column_stack([Et, -et]), tc)
    except Exception:       # Qhull precision errors: fall back to LPs
        return None
    V = hs.intersections
    if not np.all(np.isfinite(V)):
        return None
    return V


_CLONG = np.dtype("l")


def dual_bound(Et, et, idx, D, rows=None, kernel=None):
    """Upper bounds of ``max d·t`` over ``{t : Et t <= et} ⊆ [-1, 1]^p`` for each row ``d``
    of ``D`` (or of ``D[rows]``), from multipliers on the rows ``idx`` only (weak duality).

    For any ``y >= 0`` and ``t`` in the polytope, with ``r = Et[idx]ᵀy − d``,
    ``d·t = yᵀ(Et[idx] t) − rᵀt <= yᵀet[idx] + ‖r‖₁`` (``|t_i| <= 1``).  Here
    ``y = max(0, (E_S E_Sᵀ)⁻¹E_S d)`` (least squares on the rows ``S = idx``, by the
    Cholesky factor of the Gram matrix) and a generous round-off allowance
    ``1e-14 (|e_S|·y + Σ y_i‖E_i‖₁) + 1e-12`` is added.  The bound holds for every ``y``;
    it is tight when ``idx`` is the optimal basis of the LP of ``d``, and only a weak bound
    otherwise.  ``+inf`` if the Gram matrix is singular (a pivot² ≤ 1e-12).  ``kernel``: the
    C kernel module (:mod:`empc.mpqp._ckernel`, the same formulas) or ``None`` (numpy).
    """
    if rows is None:
        rows = np.arange(D.shape[0])
    nd = rows.size
    if kernel is not None and Et.shape[1] <= 64 and idx.size <= 64 and Et.flags.c_contiguous \
            and D.flags.c_contiguous:
        ub = np.empty(nd)
        fb = kernel.ffi.from_buffer
        sup = np.ascontiguousarray(idx, dtype=_CLONG)
        dr = np.ascontiguousarray(rows, dtype=_CLONG)
        et = np.ascontiguousarray(et, dtype=float)
        rc = kernel.lib.empc_mpqp_dual_bound(Et.shape[1], Et.shape[1], fb(Et), fb(et), sup.size, fb(sup),
                                             D.shape[1], fb(D), nd, fb(dr), fb(ub))
        if rc == 0:
            return ub
        if rc == -1:
            return np.full(nd, np.inf)
    Ei = Et[idx]
    Dr = D[rows]
    G = Ei @ Ei.T
    try:
        Lg = np.linalg.cholesky(G)
    except np.linalg.LinAlgError:
        return np.full(nd, np.inf)
    if not np.all(np.diag(Lg) ** 2 > 1e-12):
        return np.full(nd, np.inf)
    Y = np.linalg.solve(Lg.T, np.linalg.solve(Lg, Ei @ Dr.T))
    np.maximum(Y, 0.0, out=Y)
    R = Ei.T @ Y - Dr.T
    ey = et[idx] @ Y
    return ey + np.abs(R).sum(axis=0) + 1e-14 * (np.abs(et[idx]) @ Y + np.abs(Ei).sum(axis=1) @ Y) + 1e-12


def check_regions(prob, regions, H=None, kernel="auto"):
    """KKT check of every region (module docstring).

    Parameters
    ----------
    prob : MPQP
        The inequality-only problem the regions solve.
    regions : sequence of CriticalRegion
    H : (n, n) array, optional
        The Hessian used (regularised), default ``prob.H``.
    kernel : module or None or "auto"
        The C kernel for :func:`dual_bound` (``"auto"``: :func:`empc.mpqp._ckernel.load`;
        ``None``: numpy).

    Returns
    -------
    dict
        ``ok`` (bool), ``max_violation`` (largest ``max_P g`` divided by its tolerance; ≤ 1
        when ok), ``worst_region`` (index or -1), ``worst_row`` (constraint index, or
        ``("lambda", i)``), ``worst_theta`` (the maximiser of that row over the region),
        ``failed_regions`` (count), ``failed`` (their indices), ``lps``.
    """
    if kernel == "auto":
        from . import _ckernel
        kernel = _ckernel.load()
    H = np.array(prob.H if H is None else H, float)
    n, p, m = prob.n, prob.p, prob.m
    c = (prob.theta_max + prob.theta_min) / 2
    s = (prob.theta_max - prob.theta_min) / 2
    Rc = np.linalg.cholesky(H).T
    ARinv = np.linalg.solve(Rc.T, prob.A.T).T if m else np.zeros((0, n))
    rs = np.linalg.norm(ARinv, axis=1)
    # rows with (numerically) no z-part are constraints on θ alone (as in the solver): unscaled
    rs[rs <= 1e-12 * max(rs.max(initial=0.0), 1e-300)] = 1.0
    Hn = np.abs(H).max()
    Ob = np.column_stack([prob.F, prob.f])
    HiOb = np.linalg.solve(Rc, np.linalg.solve(Rc.T, Ob))       # H⁻¹[F f]
    thmax = np.maximum(np.abs(prob.theta_min), np.abs(prob.theta_max))
    boxE = np.vstack([np.eye(p), -np.eye(p)])
    boxe = np.ones(2 * p)
    RinvT = np.linalg.inv(Rc.T)                                 # R⁻ᵀ
    RObmax = np.abs(RinvT @ Ob).max(initial=0)
    RAt = RinvT @ prob.A.T                                      # R⁻ᵀAᵀ
    Bb = np.column_stack([prob.B, prob.b])
    AHiOb = np.abs(prob.A @ HiOb).max(axis=1) if m else np.zeros(0)
    absA = np.abs(prob.A)
    absBb = np.abs(prob.B) @ thmax + np.abs(prob.b)
    mask = np.ones(m, bool)
    worst = (0.0, -1, None, None)
    failed = 0
    failed_list = []
    lps = 0
    for ri, r in enumerate(regions):
        a = np.array(r.active, dtype=np.intp)
        Kk = np.column_stack([r.K, r.k])
        Ll = np.column_stack([r.L, r.l])
        # identities; stationarity in the cost's own metric u = R z (so an ill-conditioned H
        # is not held to digits the law cannot have): R⁻ᵀ(H[K k] + [F f] + A_𝒜ᵀ[L l])
        RAL = RAt[:, a] @ Ll
        Su = RinvT @ (H @ Kk + Ob) + RAL
        sc = np.abs(Rc @ Kk).max(initial=0) + RObmax + np.abs(RAL).max(initial=0) + 1e-300
        bad_id = np.abs(Su).max(initial=0) > ID_TOL * sc
        if a.size:
            # active rows, against the size of the terms the law cancels: z = R⁻¹u − H⁻¹[F f]
            Aa = prob.A[a]
            Ab = Aa @ Kk - Bb[a]
            sc2 = absA[a].max() * np.abs(Kk).max(initial=0) + np.abs(Bb[a]).max() + AHiOb[a].max() + 1e-300
            bad_id |= np.abs(Ab).max() > ID_TOL * sc2
        if bad_id:
            failed += 1
            failed_list.append(ri)
            worst = max(worst, (np.inf, ri, "identity", r.center), key=lambda w: w[0])
            continue
        # affine functions g(θ) = G θ + g0 <= 0, in normal form units
        mask[:] = True
        mask[a] = False
        na = np.flatnonzero(mask)
        G = np.empty((na.size + a.size, p + 1))
        if na.size:
            G[:na.size] = (prob.A[na] @ Kk - Bb[na]) / rs[na, None]
        if a.size:
            G[na.size:] = -Ll * rs[a, None]
        labels = list(na.tolist()) + [("lambda", int(i)) for i in a]
        # size of the terms each g is made of (before they cancel), over the box
        Sz = np.abs(r.K) @ thmax + np.abs(r.k)
        S = np.empty(G.shape[0])
        if na.size:
            S[:na.size] = (absA[na] @ Sz + absBb[na]) / rs[na]
        if a.size:
            S[na.size:] = ((np.abs(r.L) @ thmax + np.abs(r.l)) * rs[a]).max()
        # to t: θ = c + s t
        Gt = G[:, :p] * s
        g0 = G[:, p] + G[:, :p] @ c
        gn = np.linalg.norm(Gt, axis=1)
        tol = DIST_TOL * gn + REL_TOL * S
        # the stored rows leave out those the parameter box implies: intersect with it
        Et = np.vstack([r.E * s, boxE])
        et = np.concatenate([r.e - r.E @ c, boxe])
        poly = None
        tc = (r.center - c) / s
        # rows settled without an LP: by the parameter box, or because they are a stored
        # facet of the region (same unit normal to 1e-9, offset not smaller by more than
        # 1e-9: then max g <= 1e-9‖∇g‖ <= DIST_TOL‖∇g‖)
        ub = g0 + np.abs(Gt).sum(axis=1)
        todo = np.flatnonzero(ub > tol)
        if todo.size:
            nz = gn[todo] > 0
            ghat = Gt[todo[nz]] / gn[todo[nz], None]
            goff = -g0[todo[nz]] / gn[todo[nz]]
            Es, es = Et[:r.E.shape[0]], et[:r.E.shape[0]]
            if Es.shape[0] and ghat.shape[0]:
                close = np.abs(ghat[:, None, :] - Es[None, :, :]).max(axis=2) <= 1e-9
                close &= goff[:, None] >= es[None, :] - 1e-9
                done = np.zeros(todo.size, bool)
                done[np.flatnonzero(nz)[close.any(axis=1)]] = True
                todo = todo[~done]
        if todo.size and p <= VERTEX_MAX_P:
            # the region's vertices (exact enumeration): max g over P is max over them; a
            # row within VERTEX_MARGIN of its tolerance still gets its LP (Qhull round-off)
            V = _vertices(Et, et, tc)
            if V is not None:
                vmax = (Gt[todo] @ V.T).max(axis=1) + g0[todo]
                todo = todo[vmax > VERTEX_MARGIN * tol[todo]]
        if todo.size:
            poly = _lp.PolytopeLP(Et, et)
        viol_ratio = 0.0
        wrow = None
        wpt = None
        left = np.ones(todo.size, bool)
        for q, j in enumerate(todo):
            if not left[q]:
                continue
            duals = []
            x, v = poly.max(Gt[j], duals)
            lps += 1
            if x is None:
                # the region is not empty (it holds its Chebyshev ball), so "infeasible" is a
                # solver failure (DAQP claims it on thin regions): ask HiGHS; failing that, bound g
                # by the parameter box (t in [-1, 1]^p: an upper bound over the region, so the
                # certificate stays sound; it can only refuse where an LP might have passed)
                xh, st = _lp._highs_solve(-Gt[j], Et, et)
                lps += 1
                if st == "optimal":
                    x, v = xh, float(Gt[j] @ xh)
                else:
                    x, v = tc, float(np.abs(Gt[j]).sum())
            v += g0[j]
            ratio = v / tol[j] if tol[j] > 0 else (np.inf if v > 0 else 0.0)
            if ratio > viol_ratio:
                viol_ratio, wrow, wpt = ratio, labels[j], c + s * x
            if duals and q + 1 < todo.size:
                # this LP's optimal basis bounds the rows still to do (often the same vertex)
                sup = np.flatnonzero(duals[0] > 0)
                rest = q + 1 + np.flatnonzero(left[q + 1:])
                if sup.size and rest.size:
                    tj = todo[rest]
                    left[rest[dual_bound(Et, et, sup, Gt, tj, kernel) + g0[tj] <= tol[tj]]] = False
        if viol_ratio > 1.0:
            failed += 1
            failed_list.append(ri)
        if viol_ratio > worst[0]:
            worst = (viol_ratio, ri, wrow, wpt)
    return dict(ok=failed == 0, max_violation=float(worst[0]), worst_region=int(worst[1]),
                worst_row=worst[2], worst_theta=worst[3], failed_regions=int(failed),
                failed=tuple(failed_list), lps=int(lps))
