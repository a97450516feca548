"""Exact explicit solution of strictly convex mpQPs by active-set graph exploration.

Notation (see ``docs/mpqp.md`` for the full derivation)
-------------------------------------------------------
The parameter box is mapped to ``t ∈ [-1, 1]^p`` by ``θ = c + s ⊙ t``.  With the
Cholesky factor ``H = RᵀR`` and ``u = R z + R⁻ᵀ(f + Fθ)`` the mpQP becomes the
parametric least-distance problem (LDP)

    min ½‖u‖²   s.t.   M u ≤ d(t) = D t + d₀,

``M = diag(σ) A R⁻¹`` with the rows scaled to unit norm (σᵢ = 1/‖AᵢR⁻¹‖).  For an
active set 𝒜 with linearly independent rows (LICQ) the KKT conditions give

    λ_𝒜(t) = −G_𝒜𝒜⁻¹ d_𝒜(t),   slack_𝒩(t) = d_𝒩(t) − G_𝒩𝒜 G_𝒜𝒜⁻¹ d_𝒜(t),   G = M Mᵀ,

and the critical region ``CR_𝒜 = {t : λ_𝒜(t) ≥ 0, slack_𝒩(t) ≥ 0} ∩ Θ``.  Every
half-space of ``CR_𝒜`` carries the label of one constraint ``i``.

Exploration rule
----------------
Start from the optimal active set at an interior point of the feasible parameter
set.  For each full-dimensional region popped from the queue, find its facets;
across the facet labelled ``i`` (not a facet of Θ) the neighbour is ``𝒜 ⊕ {i}``
(add ``i`` if it was inactive, remove it if it was active) whenever that set
satisfies LICQ and gives a full-dimensional region — then it matches the facet
exactly.  Otherwise (primal degeneracy, LICQ violated, lower-dimensional
candidate, several constraints on one hyperplane) the facet is resolved
geometrically: the QP is solved just beyond a point of the facet, the strictly
active set there is the neighbour, and the part of the facet that neighbour does
not cover is split off and resolved in turn until the facet is covered or shown
to be on the boundary of the feasible set.  Each optimal active set is expanded
once (a hash set of active sets).
"""

from __future__ import annotations

import bisect
import contextlib
import dataclasses
import time
import warnings
from collections import deque

import numpy as np
import daqp
from scipy.linalg import cho_solve, solve_triangular
from scipy.linalg.lapack import dpotrf as _dpotrf, dpotrs as _dpotrs

from . import _blas
from . import _ckernel
from . import certify as _certify
from . import lp as _lp
from .problem import MPQP
from .reduce import InfeasibleProblemError, LowerDimensionalFeasibleSetError, reduce_equalities
from .solution import CriticalRegion, MPQPSolution

__all__ = ["solve", "InfeasibleProblemError", "NotPositiveDefiniteError", "IncompleteSolutionWarning",
           "LowerDimensionalFeasibleSetError", "check_hessian"]


class NotPositiveDefiniteError(ValueError):
    """H is not (numerically) positive definite (on the null space of the equalities)."""


#: positive definiteness: ``λ_min(H) > PD_TOL · λ_max(H)``
PD_TOL = 1e-13
#: the largest condition number ``λ_max/λ_min`` of ``H + regularize·max|H|·I`` that is
#: accepted: the laws' round-off grows with it (``tests/test_mpqp_trust.py``: a rank-3 H of
#: size 5 regularised to cond 1.9e10 misses the certificate by 1.4x, at 1.9e9 it holds with
#: 0.44x); issue 16's singular-H octocopter at ``regularize=1e-12`` left 46 % of the points
#: uncovered and overlapping regions with different laws
MAX_REGULARIZED_CONDITION = 1e9


def check_hessian(H, regularize=None, what="H"):
    """Check that ``H`` (plus the regularisation) is positive definite; return the matrix used.

    ``regularize = ρ`` solves with ``H + ρ·h·I``, ``h = max(max|diag H|, max|H|)``.  That is
    refused when its condition number exceeds :data:`MAX_REGULARIZED_CONDITION`; the message
    gives the figure and the smallest ``ρ`` this ``H`` allows.  Without ``regularize`` an
    indefinite or negative definite ``H`` (``λ_min < -PD_TOL·max|λ|``) is reported as a
    nonconvex QP (regularisation cannot help), a semidefinite one with the ``ρ`` to use.

    Raises
    ------
    NotPositiveDefiniteError
    ValueError
        ``regularize`` not a positive finite number.
    """
    H = np.array(H, float)
    n = H.shape[0]
    hs = max(np.abs(np.diag(H)).max(), np.abs(H).max(), 1e-300)
    w = np.linalg.eigvalsh(H)
    wabs = max(np.abs(w).max(), 1e-300)
    # the smallest rho with cond(H + rho*hs*I) <= MAX_REGULARIZED_CONDITION
    rho_min = max((w[-1] - MAX_REGULARIZED_CONDITION * w[0]) / ((MAX_REGULARIZED_CONDITION - 1) * hs), 0.0)
    if w[0] < -PD_TOL * wabs:
        kind = "negative definite" if w[-1] < 0 else "indefinite"
        raise NotPositiveDefiniteError(
            f"{what} is {kind}: smallest eigenvalue {w[0]:.3e}, largest {w[-1]:.3e}; the QP is not convex "
            f"(a minimisation with this H is unbounded or has local minima), and regularize= cannot change that. "
            f"Check the sign of the cost (a maximisation must be written as min of the negated cost).")
    if regularize is not None:
        if not (np.isfinite(regularize) and regularize > 0):
            raise ValueError(f"regularize must be a positive finite number, got {regularize!r}")
        Hr = H + float(regularize) * hs * np.eye(n)
        wr = w + float(regularize) * hs
        cond = wr[-1] / wr[0]
        if cond > MAX_REGULARIZED_CONDITION:
            raise NotPositiveDefiniteError(
                f"regularize={regularize:g} is too small for this {what}: H + {regularize:g}·{hs:.3g}·I has condition "
                f"number {cond:.3e} > {MAX_REGULARIZED_CONDITION:.0e} (smallest eigenvalue {wr[0]:.3e}, largest "
                f"{wr[-1]:.3e}), and the solver cannot certify a partition at that conditioning. "
                f"Use regularize >= {rho_min * 1.01:.3g}.")
        return Hr
    if w[0] <= PD_TOL * max(w[-1], 1e-300):
        raise NotPositiveDefiniteError(
            f"{what} is not positive definite: smallest eigenvalue {w[0]:.3e}, largest {w[-1]:.3e}; the mpQP "
            f"solver needs a strictly convex QP. Pass regularize= (solves with H + regularize·max|H|·I); "
            f"the smallest value this H allows is {rho_min * 1.01:.3g}.")
    return H


class IncompleteSolutionWarning(UserWarning):
    """The exploration stopped early (region budget or time limit)."""


_INF = 1e30

#: ufunc reductions called directly (bitwise the results of ``a.max()`` etc.):
#: ``ndarray.max()`` and ``np.flatnonzero`` add Python-level wrappers that cost more than
#: the operation itself on the small arrays of one region
_max = np.maximum.reduce
_min = np.minimum.reduce
_any = np.logical_or.reduce
_sum = np.add.reduce


class _TimeUp(Exception):
    """Raised inside the exploration when the time limit has passed (caught by ``solve``)."""


class _Explorer:
    """Problem data in normalised LDP form plus the per-region machinery."""

    TUNING = ("ray_shooting", "polar_hull", "bounding_box", "facet_vertices", "dual_rows_only", "boundary_lp",
              "boundary_cache", "known_neighbours", "exchange", "dual_bases", "c_kernel", "blas_single_thread")

    def __init__(self, prob: MPQP, regularize: float | None = None, min_radius: float = 1e-8,
                 seed: int = 0, tuning: dict | None = None, hessian_name: str = "H"):
        tuning = dict(tuning or {})
        bad = set(tuning) - set(self.TUNING)
        if bad:
            raise ValueError(f"tuning has unknown keys {sorted(bad)}; known: {list(self.TUNING)}")
        self.tune = {k: bool(tuning.get(k, True)) for k in self.TUNING}
        self.prob = prob
        n, p, m = prob.n, prob.p, prob.m
        self.n, self.p = n, p
        self.rng = np.random.default_rng(seed)
        self.min_radius = float(min_radius)
        self.tol_facet = 0.1 * self.min_radius
        self.tol_in = 1e-9
        self.qhull_max_p = 6 if self.tune["polar_hull"] else 0

        H = check_hessian(prob.H, regularize, what=hessian_name)
        self.H = H
        Lc = np.linalg.cholesky(H)
        R = Lc.T
        self.R = R
        self.cth = (prob.theta_max + prob.theta_min) / 2
        self.sth = (prob.theta_max - prob.theta_min) / 2
        q0 = prob.f + prob.F @ self.cth
        Q = prob.F * self.sth
        w0 = prob.b + prob.B @ self.cth
        W = prob.B * self.sth
        Hq = cho_solve((Lc, True), np.column_stack([Q, q0]))   # H^{-1}[Q q0]
        self.Hq = Hq
        Rinv = solve_triangular(R, np.eye(n))
        MA = prob.A @ Rinv
        rn = np.linalg.norm(MA, axis=1)
        Dfull = np.column_stack([W, w0]) + prob.A @ Hq          # d(t) unscaled
        rscale = rn.max() if m else 1.0
        zero = rn <= 1e-12 * max(rscale, 1e-300)
        # --- parameter-only constraints from zero rows:  0 <= w0 + W t
        PE, Pe = [], []
        for i in np.flatnonzero(zero):
            a = -Dfull[i, :p]
            g = Dfull[i, p]
            na = np.linalg.norm(a)
            if na <= 1e-12 * max(abs(g), np.abs(W).max(), 1e-300):
                if g < -1e-12 * max(np.abs(prob.b).max(), 1e-300):
                    raise InfeasibleProblemError(
                        f"constraint row {i} has A[{i}] = 0 and reads 0 <= {g:.6g} for every θ: "
                        f"the QP is infeasible everywhere")
                continue
            PE.append(a / na)
            Pe.append(g / na)
        box_E = np.vstack([np.eye(p), -np.eye(p)])
        box_e = np.ones(2 * p)
        if PE:
            PE = np.array(PE)
            Pe = np.array(Pe)
            PE, Pe = _dedupe_rows(PE, Pe)
            keep = np.array([np.abs(r).sum() > g + 1e-12 for r, g in zip(PE, Pe)], bool)
            PE, Pe = PE[keep], Pe[keep]
        else:
            PE, Pe = np.zeros((0, p)), np.zeros(0)
        self.TE = np.vstack([PE, box_E])
        self.Te = np.concatenate([Pe, box_e])
        self.n_param_rows = self.TE.shape[0]
        # --- kept constraints: scale rows, drop duplicates
        kept = np.flatnonzero(~zero)
        sig = 1.0 / rn[kept]
        M = MA[kept] * sig[:, None]
        Dbar = Dfull[kept] * sig[:, None]
        if kept.size:
            key = np.column_stack([M, Dbar / max(np.abs(Dbar).max(), 1e-300)])
            uniq = _unique_rows(key, 1e-10)
            kept, sig, M, Dbar = kept[uniq], sig[uniq], M[uniq], Dbar[uniq]
        self.kept = kept
        self.sig = sig
        self.M = M
        self.Dbar = Dbar
        self.Dt = np.ascontiguousarray(Dbar[:, :p])
        self.d0 = np.ascontiguousarray(Dbar[:, p])
        self._qp_I = np.eye(n)
        self._qp_z0 = np.zeros(n)
        self._qp_bl = np.full(kept.size, -_INF)
        self._Y0 = np.zeros((0, p + 1))
        self._all_rows = np.arange(kept.size, dtype=np.intp)
        self._labels_all = np.concatenate([self._all_rows, np.full(self.TE.shape[0], -1, dtype=np.intp)])
        self._labels_all.setflags(write=False)
        #: read-only one-row index arrays (the duplicate group of a row that has none)
        self._one = [np.array([j], dtype=np.intp) for j in range(kept.size + self.TE.shape[0])]
        for a in self._one:
            a.setflags(write=False)
        self.mk = kept.size
        self.G = M @ M.T
        #: the C kernel (``_ckernel``) and the C-contiguous arrays it reads, or None
        self._kern = None
        self._kmod = None
        if self.tune["c_kernel"] and p + 1 <= 64:
            mod = _ckernel.load()
            if mod is not None:
                self._kmod = mod
                fb = mod.ffi.from_buffer
                self._kG = np.ascontiguousarray(self.G, dtype=np.float64)
                self._kD = np.ascontiguousarray(self.Dbar, dtype=np.float64)
                self._kTE = np.ascontiguousarray(self.TE, dtype=np.float64)
                self._kTe = np.ascontiguousarray(self.Te, dtype=np.float64)
                self._kern = (mod.lib, fb, fb(self._kG), fb(self._kD), fb(self._kTE), fb(self._kTe))
        self._inv_s = 1.0 / self.sth
        W = np.zeros((p + 1, p + 1))
        W[:p, :p] = np.diag(self._inv_s)
        W[:p, p] = -self.cth * self._inv_s
        W[p, p] = 1.0
        self._W = W                              # t-law -> θ-law, see record()
        self._HqW = self.Hq @ W
        self.RinvMt = Rinv @ M.T
        self.dscale = max(np.abs(Dbar).max() if kept.size else 0.0, 1e-300)
        self.n_zero_rows = int(zero.sum())
        self.n_duplicate_rows = int((~zero).sum() - kept.size)
        # fixed ray directions for the facet test: 24p + 32 random unit vectors and ±axes
        Dd = self.rng.standard_normal((24 * p + 32, p))
        Dd /= np.linalg.norm(Dd, axis=1, keepdims=True)
        self.ray_dirs = np.ascontiguousarray(np.vstack([Dd, np.eye(p), -np.eye(p)]).T)
        self.cache = {}
        self.cache_order = deque()
        self.n_fallback = 0
        self.n_unresolved = 0
        #: facet pieces whose neighbour is a region thinner than ``min_radius`` (dropped)
        self.n_thin = 0
        self.n_qp = 0
        self.n_boundary_lp = 0
        self._bnd_A = None
        # supporting hyperplanes of the feasible parameter set found by the boundary LP:
        # normals (rows) and their LP values max n·t over K (step 5, ``boundary_cache``)
        self._bnd_N = np.zeros((16, p))
        self._bnd_v = np.zeros(16)
        self._bnd_k = 0
        self.n_boundary_cached = 0
        #: active set -> active sets whose expansion returned it (``known_neighbours``)
        self.adj = {}
        #: rounded hyperplane (n, o) -> active sets found beyond a degenerate facet n·t = o
        self.hidx = {}
        self.n_known_cover = 0
        self.n_exchange = 0
        #: ``time.perf_counter()`` value after which long inner work stops (``None``: no limit)
        self.deadline = None
        self.stop = None

    def tick(self):
        """Stop (raise ``_TimeUp``) once the deadline has passed or the master asked a pool
        worker to stop (``self.stop``, a shared flag); called inside every inner loop."""
        if self.deadline is not None and time.perf_counter() > self.deadline:
            raise _TimeUp
        if self.stop is not None and self.stop.value:
            raise _TimeUp

    # ------------------------------------------------------------ QP oracle
    def qp_active_set(self, t, warm=None):
        """Solve the LDP at t with DAQP and return its strictly active set.

        ``warm`` (an active set, e.g. of the region next door) seeds DAQP's working
        set.  DAQP can cycle at heavily degenerate points; it is then retried
        cold and with the constraints in random orders.  Returns the active set,
        ``None`` if infeasible, or ``"failed"``.
        """
        self.n_qp += 1
        if self.mk == 0:
            return ()
        d = self.Dt.dot(t)
        d += self.d0
        I, z0, bl = self._qp_I, self._qp_z0, self._qp_bl
        attempts = []
        if warm:
            sense = np.zeros(self.mk, dtype=np.intc)
            sense[list(warm)] = 1
            attempts.append(sense)
        attempts += [None, "perm", "perm", "perm"]
        for att in attempts:
            perm = None
            if att is None:
                x, _, flag, info = daqp.solve(I, z0, self.M, d, bl, primal_tol=1e-11)
            elif isinstance(att, str):
                perm = self.rng.permutation(self.mk)
                x, _, flag, info = daqp.solve(I, z0, self.M[perm], d[perm], bl, primal_tol=1e-11)
            else:
                x, _, flag, info = daqp.solve(I, z0, self.M, d, bl, att, primal_tol=1e-11)
            if flag == -1:
                return None
            if flag < 0:
                continue
            lam = info["lam"]
            if perm is not None:
                lam_full = np.empty(self.mk)
                lam_full[perm] = lam
                lam = lam_full
            lmax = _max(np.abs(lam))
            S = (lam > 1e-10 * max(lmax, 1e-6 * self.dscale)).nonzero()[0]
            return tuple(S.tolist())
        return self._qp_active_set_ipm(d)

    def _qp_active_set_ipm(self, d):
        """Fallback when DAQP cycles: Clarabel for u*, then a basic multiplier by NNLS.

        The LDP optimum u* is unique; on the constraints tight at u* the
        nonnegative least-squares problem ``min ‖M_Tᵀλ + u*‖, λ ≥ 0`` returns a
        basic (linearly independent) multiplier whose support is the active set.
        """
        import clarabel
        import scipy.sparse as sp
        from scipy.optimize import nnls
        self.n_ipm = getattr(self, "n_ipm", 0) + 1
        st = clarabel.DefaultSettings()
        st.verbose = False
        st.tol_gap_abs = st.tol_gap_rel = st.tol_feas = 1e-12
        st.presolve_enable = False
        solver = clarabel.DefaultSolver(sp.identity(self.n, format="csc"), np.zeros(self.n),
                                        sp.csc_matrix(self.M), d, [clarabel.NonnegativeConeT(self.mk)], st)
        r = solver.solve()
        name = str(r.status)
        if "Infeasible" in name:
            return None
        if name not in ("Solved", "AlmostSolved"):
            return "failed"
        u = np.array(r.x)
        sl = d - self.M @ u
        T = np.flatnonzero(sl <= 1e-7 * max(1.0, np.linalg.norm(u)))
        if T.size == 0:
            return ()
        lam, res = nnls(self.M[T].T, -u)
        if res > 1e-6 * max(1.0, np.linalg.norm(u)):
            return "failed"
        S = T[lam > 1e-10 * max(lam.max(), 1e-300)]
        return tuple(sorted(int(i) for i in S))

    # --------------------------------------------------------- region data
    def region(self, AS):
        """Rows of CR_AS in t.  Returns None (LICQ broken / empty) or a dict."""
        hit = self.cache.get(AS)
        if hit is not None:
            return hit if hit is not False else None
        data = self._region(AS)
        self.cache[AS] = data if data is not None else False
        self.cache_order.append(AS)
        if len(self.cache_order) > 20000:
            self.cache.pop(self.cache_order.popleft(), None)
        return data

    def _region(self, AS):
        p = self.p
        k = len(AS)
        if k > self.n:
            return None
        if self._kern is not None:
            return self._region_c(AS, k)
        Dbar = self.Dbar
        if k:
            a = np.array(AS, dtype=np.intp)
            Ga = self.G[:, a]
            Gaa = Ga[a]
            # LAPACK directly (numpy.linalg's wrappers cost ~10x the factorisation here)
            Lc, info = _dpotrf(Gaa, lower=1, clean=0)
            if info != 0 or _min(Lc.diagonal()) ** 2 < 1e-10:
                return None
            Y, info = _dpotrs(Lc, Dbar[a], lower=1)
            if info != 0:
                return None
            # rows N: slack = d_N - G_Na Y  (E row: -slack_t);  rows a: λ = -Y  (E row: Y_t)
            S = Dbar - Ga.dot(Y)
            S[a] = -Y
        else:
            Y = self._Y0
            S = Dbar
            Lc = None
        h = S[:, :p]                     # E rows are -h / |h|, e = g / |h|
        g = S[:, p]
        nh = np.sqrt(np.einsum("ij,ij->i", h, h))
        npr = self.n_param_rows
        const = nh <= 1e-10 * np.maximum(np.abs(g), self.dscale)
        if _any(const):
            if _any(g[const] < -1e-9 * self.dscale):
                return None
            lab = (~const).nonzero()[0]
            h, g, nh = h[lab], g[lab], nh[lab]
            nl = lab.size
            labels = np.empty(nl + npr, dtype=np.intp)
            labels[:nl] = lab
            labels[nl:] = -1
        else:
            nl = self.mk
            labels = self._labels_all
        # the Chebyshev LP matrix [E 1; 0 1] and bounds [e; 1], built once; E is a view
        # of it (RegionLP.facet changes only the last column and the bounds, and
        # restores them), e a copy
        m = nl + npr
        A = np.empty((m + 1, p + 1))
        np.divide(h, -nh[:, None], out=A[:nl, :p])
        A[nl:m, :p] = self.TE
        A[:, p] = 1.0
        A[m, :p] = 0.0
        bu = np.empty(m + 1)
        np.divide(g, nh, out=bu[:nl])
        bu[nl:m] = self.Te
        bu[m] = 1.0
        return self._region_lp(AS, Y, A, bu, m, labels, Lc)

    def _region_lp(self, AS, Y, A, bu, m, labels, Lc):
        """Region data from its Chebyshev LP matrix ``A = [E 1; 0 1]`` (m + 1 rows) and
        bounds ``bu``, or ``None`` if its radius is below ``min_radius``."""
        rlp = _lp.RegionLP.from_matrix(A, bu)
        center, r = rlp.center()
        if r < self.min_radius:
            return None
        return dict(AS=AS, Y=Y, E=A[:m, :self.p], e=bu[:m].copy(), labels=labels, center=center, radius=r,
                    rlp=rlp, L=Lc)

    def _region_c(self, AS, k):
        """:meth:`_region` with the rows computed by the C kernel
        (``empc_mpqp_region``, the same maths and tolerances)."""
        p = self.p
        lib, fb, Gp, Dp, TEp, Tep = self._kern
        npr = self.n_param_rows
        mk = self.mk
        a = np.array(AS, dtype=_CLONG)
        Lt = np.empty((k, k))           # the kernel writes L column-major: Lt is Lᵀ row-major
        Y = np.empty((k, p + 1))
        A = np.empty((mk + npr + 1, p + 1))
        bu = np.empty(mk + npr + 1)
        lab = np.empty(mk + npr, dtype=_CLONG)
        nl = lib.empc_mpqp_region(mk, p, Gp, Dp, k, fb(a), npr, TEp, Tep, self.dscale,
                                  fb(Lt), fb(Y), fb(A), fb(bu), fb(lab))
        if nl < 0:
            return None
        if nl == mk:
            labels = self._labels_all
            m = mk + npr
        else:
            m = nl + npr
            A = A[:m + 1]
            bu = bu[:m + 1]
            labels = lab[:m].astype(np.intp)
        Lc = Lt.T if k else None
        if k == 0:
            Y = self._Y0
        return self._region_lp(AS, Y, A, bu, m, labels, Lc)

    def is_full(self, AS):
        return self.region(AS) is not None

    # -------------------------------------------------------------- facets
    def facets(self, data):
        """Non-redundant rows of a region: {row: (duplicate group, facet centre, facet radius)}.

        The centre/radius are None for rows known to be facets without an LP.
        """
        E, e, c = data["E"], data["e"], data["center"]
        p = self.p
        nrow = E.shape[0]
        use_hull = 2 <= p <= self.qhull_max_p
        if use_hull and self._kern is not None:
            res = self._qhull_facets_c(data, E, e, c, nrow)
            if res is not None:
                return self._hull_facet_rows(data, E, e, nrow, *res)
            use_hull = False                                # Qhull failed: rays and LPs
        slack = e - E.dot(c)
        # cheap filter: rows implied by the box
        cand = _sum(np.abs(E), axis=1) > e + 1e-12
        cand[-2 * p:] = True
        if use_hull:
            res = self._qhull_facets(data, E, slack, cand)
            if res is not None:
                return self._hull_facet_rows(data, E, e, nrow, *res)
        is_hit = np.zeros(nrow, bool)
        rest = cand.copy()
        if self.tune["ray_shooting"]:
            # ray shooting from the Chebyshev centre: the first row a ray t = c + s·dir hits
            # (smallest s_j = slack_j / (E_j·dir) over E_j·dir > 0, i.e. the largest
            # (E_j·dir) / slack_j, slack_j >= radius > 0) is a facet.  With the polar hull
            # (p <= 6) every facet is a hull vertex already, so rays only replace it when
            # Qhull fails or for larger p.
            is_hit[np.argmax(E.dot(self.ray_dirs) / slack[:, None], axis=0)] = True
            rest &= ~is_hit
        if self.tune["bounding_box"] and np.count_nonzero(rest) > 2 * p:
            rest = self._bounding_box_filter(E, e, rest)
        return self._facet_rows(data, is_hit.nonzero()[0], rest.nonzero()[0])

    def _hull_facet_rows(self, data, E, e, nrow, hitrows, restrows):
        """Facet dictionary from the polar hull's facets and undecided rows (the latter
        thinned by the bounding box first when there are many)."""
        if restrows.size > 2 * self.p and self.tune["bounding_box"]:
            rest = np.zeros(nrow, bool)
            rest[restrows] = True
            restrows = self._bounding_box_filter(E, e, rest).nonzero()[0]
        return self._facet_rows(data, hitrows, restrows, hull=True)

    def _bounding_box_filter(self, E, e, rest):
        """``rest`` without the rows implied by the region's bounding box (2p LPs)."""
        p = self.p
        lo = np.empty(p)
        hi = np.empty(p)
        plp = _lp.PolytopeLP(E, e)          # the LP data once for the 2p objectives ±e_k
        duals = [] if self.tune["dual_bases"] else None
        for k in range(p):
            ek = np.zeros(p)
            ek[k] = 1.0
            _, hi[k] = plp.max(ek, duals)
            _, v = plp.max(-ek, duals)
            lo[k] = -v
        if np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)):
            mid, half = (hi + lo) / 2, (hi - lo) / 2 + 1e-12
            rest = rest & (E @ mid + np.abs(E) @ half > e + 1e-12)
        if duals:
            # each LP's optimal basis S bounds the other rows by weak duality
            # (:func:`empc.mpqp.certify.dual_bound`): a row j ∉ S with max E_j·t <= e_j
            # over {E_S t <= e_S} ∩ box ⊇ P is implied by the rows S and the box, so it is
            # no facet (its facet LP would find a radius <= 0)
            Ec = np.ascontiguousarray(E)
            nfree = E.shape[0] - 2 * p          # not the box rows themselves: the bound uses |t| <= 1
            seen = set()
            for y in duals:
                sup = (y > 0).nonzero()[0]
                key = sup.tobytes()
                if sup.size == 0 or key in seen:
                    continue
                seen.add(key)
                und = rest[:nfree].nonzero()[0]
                und = und[~np.isin(und, sup)]
                if und.size == 0:
                    break
                ub = _certify.dual_bound(Ec, e, sup, Ec, und, self._kmod)
                rest[und[ub <= e[und] + 1e-12]] = False
        return rest

    def _facet_rows(self, data, hitrows, restrows, hull=False):
        """Facet dictionary from rows known to be facets (``hitrows``: polar hull vertices
        if ``hull``, else ray hits) and undecided rows (``restrows``, one facet LP each);
        rows on one hyperplane are grouped."""
        order = np.concatenate([hitrows, restrows]) if restrows.size else hitrows
        facet_rows = {}
        if order.size == 0:
            return facet_rows
        one = self._one
        self.tick()
        if hull and restrows.size == 0:
            # every candidate row is a polar hull vertex.  Two rows on one hyperplane
            # (to 1e-10) have the same polar point, and of coincident points at most one
            # is a hull vertex; the other would lie on hull facets (distance ~0 > -1e-7)
            # and be undecided.  So no facet here shares its hyperplane with another row.
            for j in hitrows.tolist():
                facet_rows[j] = (one[j], None, None)
            return facet_rows
        E, e = data["E"], data["e"]
        # rows on the same hyperplane as each candidate (one product for all candidates)
        same = (E[order] @ E.T > 1 - 1e-10) & (np.abs(e[order][:, None] - e[None, :]) < 1e-10)
        nhit = hitrows.size
        if np.count_nonzero(same) == order.size:
            # no two rows on one hyperplane (the usual case): every group is the row itself
            for j in hitrows.tolist():
                facet_rows[j] = (one[j], None, None)
            if restrows.size:
                rlp = data["rlp"]
                for j in restrows.tolist():
                    self.tick()
                    fc, fr = rlp.facet(j, one[j])
                    if fr > self.tol_facet:
                        facet_rows[j] = (one[j], fc, fr)
            return facet_rows
        done = np.zeros(E.shape[0], bool)
        rlp = data["rlp"]
        for q, j in enumerate(order.tolist()):
            if done[j]:
                continue
            self.tick()
            dup = same[q].nonzero()[0]
            done[dup] = True
            if q < nhit and dup.size == 1:
                facet_rows[j] = (dup, None, None)
                continue
            fc, fr = rlp.facet(j, dup)
            if fr > self.tol_facet:
                facet_rows[j] = (dup, fc, fr)
        return facet_rows

    def _qhull_facets(self, data, E, slack, cand):
        """Facets and undecided rows by polar duality (Qhull), a filter before any LP.

        With the interior point c and slacks s = e − E c > 0, row j is redundant iff
        its polar point q_j = E_j r / s_j lies in the convex hull of the others.  The
        hull vertices are facets; a row is declared redundant only if q_j is not a hull
        vertex and lies inside every hull facet by a margin (1e-7 relative); all other
        rows go on to the LPs.  Only the ``cand`` rows enter the hull: the others are
        implied by the box, whose rows are among the candidates, so their polar points
        are inside it.  Returns (facet rows, undecided rows), or ``None`` if Qhull
        fails; the hull's facets are kept for :meth:`region_vertices`.
        """
        ci = cand.nonzero()[0]
        radius = data["radius"]
        Q = E[ci] * (radius / slack[ci])[:, None]
        try:
            simplices, eq = _convex_hull(Q)                 # eq: n·x + o <= 0 inside
        except Exception:                                   # Qhull: degenerate / flat input
            return None
        data["hull_eq"] = eq
        isv = np.zeros(ci.size, bool)
        isv[simplices.ravel()] = True
        hit = ci[isv]
        if hit.size == ci.size:
            return hit, hit[:0]
        und = ~isv
        # Qhull's facet normals are unit vectors: n·q + o is the signed distance
        dist = Q[und].dot(eq[:, :-1].T)
        dist += eq[:, -1]
        return hit, ci[und][_max(dist, axis=1) >= -1e-7]    # signed distances, < 0 inside

    def _qhull_facets_c(self, data, E, e, c, nrow):
        """:meth:`_qhull_facets` with the polar points and the reading of Qhull's answer
        in the C kernel (``empc_mpqp_polar_points``, ``empc_mpqp_polar_classify``: the
        same formulas and margins)."""
        lib, fb = self._kern[0], self._kern[1]
        p = self.p
        slack = np.empty(nrow)
        ci = np.empty(nrow, dtype=_CLONG)
        Q = np.empty((nrow, p))
        nc = lib.empc_mpqp_polar_points(nrow, p, p + 1, fb(data["rlp"].A), fb(e), fb(c), data["radius"],
                                        2 * p, fb(slack), fb(ci), fb(Q))
        Q = Q[:nc]
        try:
            simplices, eq = _convex_hull(Q)                 # eq: n·x + o <= 0 inside
        except Exception:                                   # Qhull: degenerate / flat input
            return None
        data["hull_eq"] = eq
        simplices = np.ascontiguousarray(simplices, dtype=np.intc)
        eq = np.ascontiguousarray(eq)
        hit = np.empty(nc, dtype=_CLONG)
        und = np.empty(nc, dtype=_CLONG)
        nund = np.zeros(1, dtype=np.intc)
        mark = np.empty(nc, dtype=np.intc)
        nh = lib.empc_mpqp_polar_classify(nc, p, fb(Q), fb(ci), simplices.shape[0], fb(simplices),
                                          eq.shape[0], fb(eq), fb(hit), fb(und), fb(nund), fb(mark))
        return hit[:nh].astype(np.intp, copy=False), und[:int(nund[0])].astype(np.intp, copy=False)

    def region_vertices(self, data):
        """Vertices of a region from its polar hull (``None`` if not known).

        A facet ``n·x + o = 0`` (``o < 0``) of the hull of the polar points is the
        vertex ``t = c − r n / o`` of the region.
        """
        V = data.get("vertices")
        if V is None:
            eq = data.get("hull_eq")
            if eq is None:
                return None
            if self._kern is not None:
                lib, fb = self._kern[0], self._kern[1]
                eq = np.ascontiguousarray(eq)
                V = np.empty((eq.shape[0], self.p))
                if lib.empc_mpqp_region_vertices(eq.shape[0], self.p, fb(eq), fb(data["center"]),
                                                 data["radius"], fb(V)) < 0:
                    return None
            else:
                if not np.all(eq[:, -1] < -1e-12):
                    return None
                V = data["center"] + data["radius"] * (-eq[:, :-1] / eq[:, -1:])
            data["vertices"] = V
        return V

    def facet_ball(self, data, j, dup):
        return data["rlp"].facet(j, dup)

    # ----------------------------------------------------------- expansion
    def expand(self, AS):
        """Region record of AS and the optimal active sets adjacent to it."""
        data = self.region(AS)
        if data is None:
            raise RuntimeError(f"active set {AS} is not a full-dimensional region")
        facets = self.facets(data)
        labels = data["labels"]
        E, e = data["E"], data["e"]
        p = self.p
        neighbours = []
        timed = self.deadline is not None or self.stop is not None
        cache = self.cache
        for j, (dup, fc, fr) in facets.items():
            if timed:
                self.tick()
            if dup.size == 1:
                i = int(labels[j])
                if i < 0:
                    continue      # facet of the parameter set Θ
                A2 = _toggle(AS, i)
                hit = cache.get(A2)            # region(A2) without the call when cached
                if (self.region(A2) is not None) if hit is None else (hit is not False):
                    neighbours.append(A2)
                    continue
            elif _any(labels[dup] < 0):
                continue
            if self.tune["boundary_cache"] and self.on_known_boundary(E[j], e[j]):
                continue
            key = None
            if self.tune["known_neighbours"]:
                # the rounded hyperplane indexes the regions found beyond it (a key that
                # misses across a rounding boundary only means the usual geometric step)
                kr = np.empty(p + 1)
                kr[:p] = E[j]
                kr[p] = e[j]
                key = tuple(np.round(kr, 7, out=kr).tolist())
            if dup.size == 1 and self.tune["exchange"]:
                B = self.exchange_neighbour(data, j, i, dup)
                if B is not None:
                    if B != "boundary":
                        neighbours.append(B)
                        self._note_beyond(key, [B])
                    continue
            if key is not None:
                B = self.covering_known_neighbour(data, j, dup, key)
                if B is not None:
                    neighbours.append(B)
                    continue
            if fc is None:
                fc, fr = self.facet_ball(data, j, dup)
                if fr <= self.tol_facet:
                    continue
            self.n_fallback += 1
            found = self.cover_facet(data, j, dup, fc, fr)
            neighbours.extend(found)
            self._note_beyond(key, found)
        rows = np.array(sorted(facets), dtype=np.intp)
        adj = self.adj
        for A2 in neighbours:
            lst = adj.get(A2)
            if lst is None:
                adj[A2] = [AS]
            else:
                lst.append(AS)
        return self.record(data, rows), neighbours

    def _note_beyond(self, key, found):
        """Index the active sets ``found`` beyond a degenerate facet under its rounded
        hyperplane ``key`` (for :meth:`covering_known_neighbour`; ``None``: not indexed)."""
        if key is None or not found:
            return
        lst = self.hidx.get(key)
        if lst is None:
            self.hidx[key] = list(found)
        else:
            lst.extend(x for x in found if x not in lst)

    def on_known_boundary(self, nrm, off):
        """True if the hyperplane ``nrm·t = off`` is certainly a supporting hyperplane of
        the feasible parameter set K, from the supporting hyperplanes found so far.

        For a stored normal ``n`` with LP value ``v = max_{t∈K} n·t`` and every t in the
        box ``[-1, 1]^p ⊇ K``, ``nrm·t = n·t + (nrm − n)·t ≤ v + ‖nrm − n‖₁``; so if
        ``v + ‖nrm − n‖₁ ≤ off + 1e-9`` the boundary LP of :meth:`on_feasible_boundary`
        would accept this hyperplane too (same tolerance), and the facet lies on ∂K.
        """
        k = self._bnd_k
        if not k:
            return False
        bound = _sum(np.abs(self._bnd_N[:k] - nrm), axis=1)
        bound += self._bnd_v[:k]
        if _min(bound) <= off + 1e-9:
            self.n_boundary_cached += 1
            return True
        return False

    def facet_vertices(self, data, j, dup):
        """Vertices of facet ``j`` from the polar hull (``None`` if unknown or inaccurate)."""
        memo = data.get("facet_vertices")
        if memo is None:
            memo = data["facet_vertices"] = {}
        elif j in memo:
            return memo[j]
        memo[j] = VF = self._facet_vertices(data, j)
        return VF

    def _facet_vertices(self, data, j):
        V = self.region_vertices(data)
        if V is None:
            return None
        E, e = data["E"], data["e"]
        if self._kern is not None:
            lib, fb = self._kern[0], self._kern[1]
            VF = np.empty_like(V)
            n = lib.empc_mpqp_facet_vertices(V.shape[0], self.p, fb(V), E.shape[0], self.p + 1,
                                             fb(data["rlp"].A), fb(e), int(j), fb(VF))
            return VF[:n] if n >= 0 else None
        nrm, off = E[j], e[j]
        onH = np.abs(V.dot(nrm) - off) <= 1e-8
        if np.count_nonzero(onH) < self.p:
            return None
        VF = V[onH]
        # every row must hold at the facet's vertices (the rows of the facet's own
        # hyperplane hold to 1e-8 by the selection above)
        if _max(E.dot(VF.T) - e[:, None], axis=None) > 1e-7:
            return None                               # inaccurate vertices: do not use
        return VF

    def exchange_neighbour(self, data, j, i, dup):
        """Neighbour across the facet of constraint ``i ∉ 𝒜`` when ``𝒜 ∪ {i}`` breaks LICQ.

        If the unit row ``M_i`` is a combination ``M_i = M_𝒜ᵀ α`` (``α = G_𝒜𝒜⁻¹ G_𝒜i``,
        residual ``G_ii − G_i𝒜 α ≈ 0``), then on the facet, where ``u*`` satisfies every
        row of 𝒜 ∪ {i} with equality, the multipliers ``(λ_𝒜 − sα, s)`` represent the
        same ``u*`` for every ``s``.  Entering ``i`` while keeping them nonnegative drops
        a row ``k`` with ``α_k > 0`` (the ratio test ``min λ_k/α_k``, which may pick
        different ``k`` along the facet), so the candidates are ``𝒜 ∪ {i} ∖ {k}``,
        ``α_k > 0``.  The ratio test is evaluated at every vertex of the facet (polar hull,
        ``p ≤ 6``); the set where one ``k`` wins is convex, so if every vertex picks the same
        ``k`` the whole facet does, and that one candidate is accepted by the exact test of
        :meth:`covering_known_neighbour` (its region contains every facet vertex and its
        centre lies beyond the facet): the facet is then covered by it alone.  Vertices that
        disagree mean a facet split between several neighbours (left to the geometric step).

        If no ``α_k`` is positive, ``μ = (−α, 1) ≥ 0`` gives ``μᵀM_{𝒜∪i} = 0`` and
        ``μᵀd = slack_i(t) < 0`` beyond the facet: the QP is infeasible there (Farkas), so
        the facet lies on the boundary of the feasible parameter set; the boundary LP
        confirms it (and caches the hyperplane).

        Returns the neighbour, ``"boundary"``, or ``None`` (undecided: the usual steps follow).
        """
        Lc = data["L"]
        AS = data["AS"]
        if Lc is None or i < 0 or i in AS:
            return None
        kern = self._kern
        if kern is not None:
            lib, fb = kern[0], kern[1]
            k = len(AS)
            a = np.array(AS, dtype=_CLONG)
            alpha = np.empty(k)
            pos = np.empty(k, dtype=_CLONG)
            npos = lib.empc_mpqp_exchange_alpha(k, self.mk, fb(Lc.T), kern[2], fb(a), int(i), fb(alpha), fb(pos))
            if npos < 0:
                return None                     # 𝒜 ∪ {i} is independent
            pos = pos[:npos]
        else:
            a = np.array(AS, dtype=np.intp)
            g = self.G[a, i]
            alpha, info = _dpotrs(Lc, g, lower=1)
            if info != 0 or 1.0 - g.dot(alpha) > 1e-10:     # G_ii = 1 (unit rows): 𝒜 ∪ {i} is independent
                return None
            amax = _max(np.abs(alpha))
            pos = (alpha > 1e-9 * max(amax, 1.0)).nonzero()[0]
        nrm, off = data["E"][j], data["e"][j]
        if pos.size == 0:
            return "boundary" if (self.tune["boundary_lp"] and self.on_feasible_boundary(nrm, off)) else None
        VF = self.facet_vertices(data, j, dup)
        if VF is None:
            return None
        # the ratio test at every facet vertex; the set of t where one k wins is convex
        # (λ_𝒜(t) = −Y [t; 1] is affine), so if every vertex picks the same k the whole
        # facet does
        if kern is not None:
            w = lib.empc_mpqp_exchange_winner(pos.size, fb(pos), fb(alpha), self.p, fb(data["Y"]), VF.shape[0], fb(VF))
            if w < 0:
                return None                 # the facet is split between several neighbours
        else:
            Yp = data["Y"][pos]
            lam = VF.dot(Yp[:, :self.p].T)
            lam += Yp[:, self.p]
            lam /= alpha[pos]
            win = (-lam).argmin(axis=1)
            if _min(win) != _max(win):
                return None                 # the facet is split between several neighbours
            w = win[0]
        B = _toggle(_toggle(AS, int(a[pos[w]])), i)
        d2 = self.region(B)
        if d2 is not None and self._covers(d2, nrm, off, VF.T):
            self.n_exchange += 1
            return B
        return None

    def _covers(self, d2, nrm, off, VFT):
        """True if region ``d2`` lies beyond the hyperplane ``nrm·t = off`` (its centre) and
        contains every facet vertex (columns of ``VFT``) to 1e-7: by convexity it then
        contains the whole facet and a full-dimensional set just beyond it."""
        if self._kern is not None:
            lib, fb = self._kern[0], self._kern[1]
            VF = VFT.T
            if not VF.flags.c_contiguous:
                VF = np.ascontiguousarray(VF)
            nrm = np.ascontiguousarray(nrm)
            return bool(lib.empc_mpqp_covers(d2["E"].shape[0], self.p, self.p + 1, fb(d2["rlp"].A), fb(d2["e"]),
                                             fb(d2["center"]), fb(nrm), float(off), self.tol_in, VF.shape[0], fb(VF)))
        if nrm.dot(d2["center"]) - off <= self.tol_in:
            return False
        X = d2["E"].dot(VFT)
        X -= d2["e"][:, None]
        return _max(X, axis=None) <= 1e-7

    def covering_known_neighbour(self, data, j, dup, key):
        """A region already expanded next to this one that covers facet ``j`` entirely.

        Candidates are the regions whose expansion returned this active set and the
        regions found before beyond a degenerate facet on the same hyperplane (same
        orientation) of another region (``self.hidx[key]``).  A
        full-dimensional region B whose Chebyshev centre lies beyond the facet's
        hyperplane and that contains every vertex of the facet (to 1e-7, the acceptance
        tolerance of the geometric step) contains, by convexity, the facet and a
        full-dimensional set just beyond it: B is the neighbour across the whole
        facet, and nothing of the facet is left to cover.  Returns B or ``None``.
        """
        nrm, off = data["E"][j], data["e"][j]
        cands = self.adj.get(data["AS"]) or []
        beyond = self.hidx.get(key)
        if beyond:
            cands = cands + beyond
        if not cands:
            return None
        if beyond and len(cands) > 1:
            cands = dict.fromkeys(cands)        # a repeated candidate fails again: test once
        VF = None
        VFT = None
        cache = self.cache
        for B in cands:
            d2 = cache.get(B)
            if not d2:
                continue
            if nrm.dot(d2["center"]) - off <= self.tol_in:
                continue                        # (checked before the facet's vertices are made)
            if VF is None:
                VF = self.facet_vertices(data, j, dup)
                if VF is None:
                    return None
                VFT = VF.T
            if self._covers(d2, nrm, off, VFT):
                self.n_known_cover += 1
                return B
        return None

    def on_feasible_boundary(self, nrm, off):
        """True if the hyperplane ``nrm·t = off`` supports the feasible parameter set.

        One LP in (u, t):  max nrm·t  s.t.  M u − D t ≤ d₀,  Θ rows.  The feasible
        parameter set K is convex, so a facet of a region (a subset of K) has a
        relative-interior point on ∂K only if its hyperplane supports K, and then the
        whole facet lies on ∂K.  Returns None if the LP is not certified.
        """
        self.n_boundary_lp += 1
        if self._bnd_A is None:
            n, p = self.n, self.p
            ntr = self.TE.shape[0]
            A = np.zeros((self.mk + ntr, n + p))
            A[:self.mk, :n] = self.M
            A[:self.mk, n:] = -self.Dt
            A[self.mk:, n:] = self.TE
            self._bnd_A = A
            self._bnd_bu = np.concatenate([self.d0, self.Te])
            self._bnd_bl = np.full(A.shape[0], -_INF)
            self._bnd_sense = np.zeros(A.shape[0], dtype=np.intc)
            self._bnd_c = np.zeros(n + p)
        c = self._bnd_c
        c[self.n:] = -nrm
        x, flag = _lp._daqp_lp(c, self._bnd_A, self._bnd_bu, self._bnd_sense, bl=self._bnd_bl)
        if flag != 1 and flag != 2:
            return None
        v = float(nrm @ x[self.n:])
        if v <= off + 1e-9:
            k = self._bnd_k
            if k == self._bnd_v.size:
                self._bnd_N = np.vstack([self._bnd_N, np.zeros_like(self._bnd_N)])
                self._bnd_v = np.concatenate([self._bnd_v, np.zeros_like(self._bnd_v)])
            self._bnd_N[k] = nrm
            self._bnd_v[k] = v
            self._bnd_k = k + 1
            return True
        return False

    def neighbour_at(self, c, r, nrm, warm=None, off=None):
        """Optimal active set just beyond the facet point c (normal nrm, offset off).

        Points ``t_on`` near ``c`` on the facet are pushed a step ``δ`` along the normal
        and the QP there gives a candidate set S, accepted if its region contains both
        points (to 1e-7).  ``δ = max(0.02 r σ, 50·tol_in)`` with ``σ = 1, 0.1, …, 1e-4``,
        two random points each; if every QP was infeasible the facet lies on the boundary
        of the feasible parameter set.  Otherwise, if nothing was accepted, two tries
        each follow with the smaller floors ``20, 10, 5 × tol_in`` (``σ = 1e-3``): a
        neighbour thinner than 5e-8 beyond a facet piece of radius 1e-8…2e-7 is reached
        only by a smaller step, and a too small one lands in a lower-dimensional active
        set (those tries do not count towards the infeasibility verdict, which the larger
        steps give).
        ``warm`` is the active set of the region whose facet this is: it seeds the QP.  The
        usual tries accept it too: if the QP 5e-8 or more beyond the facet still gives it
        (a row that changes very slowly across the hyperplane, on pieces of radius ~3e-8
        of the chain of masses N = 10), its law holds there and its region contains the
        points to 1e-7, so the piece is covered.  The smaller steps never accept it: that
        close to the facet the containment test would pass for any QP answer of ``warm``.
        If nothing is accepted but a QP answer's region is full-dimensional, thinner than
        ``min_radius`` and contains its two points, the result is ``"thin"``.
        """
        infeasible = 0
        tries = 0
        asked = False
        rejected = []                 # (S, t_on, t_out) whose S gave no region
        p = self.p
        TE, Te = self.TE, self.Te
        for sc, floor, small in _NEIGHBOUR_STEPS:
            if small and infeasible == tries:
                return "infeasible"          # (reached only before the first small step)
            dmin = floor * self.tol_in
            for _ in range(2):
                self.tick()
                tries += 1
                v = self.rng.standard_normal(p)
                v -= v.dot(nrm) * nrm
                nv = np.sqrt(v.dot(v))
                t_on = c + (0.3 * r * sc * self.rng.random() / nv) * v if nv > 0 else c.copy()
                delta = max(0.02 * r * sc, dmin)
                t_out = t_on + delta * nrm
                if _max(TE.dot(t_out) - Te) > 1e-12:
                    S = None
                else:
                    S = self.qp_active_set(t_out, warm)
                if S is None:
                    infeasible += 1
                    if not asked and off is not None and self.tune["boundary_lp"]:
                        # one LP decides whether the facet is on the boundary of the
                        # feasible parameter set, instead of trying ever smaller steps
                        asked = True
                        if self.on_feasible_boundary(nrm, off):
                            return "infeasible"
                    continue
                if S == "failed" or (small and S == warm):
                    continue
                d2 = self.region(S)
                if d2 is None:
                    if len(rejected) < 4 and S not in (x[0] for x in rejected):
                        rejected.append((S, t_on, t_out))
                    continue
                E2, e2 = d2["E"], d2["e"]
                if _max(E2.dot(t_out) - e2) <= 1e-7 and _max(E2.dot(t_on) - e2) <= 1e-7:
                    return S, d2
        for S, t_on, t_out in rejected:
            if self._thin_region_contains(S, t_on, t_out):
                return "thin"
        return None

    def _thin_region_contains(self, S, t_on, t_out):
        """True if the critical region of S is full-dimensional but thinner than
        ``min_radius`` (so :meth:`region` drops it) and contains both points to 1e-7:
        the facet piece then borders a region the exploration leaves out by design."""
        mr = self.min_radius
        self.min_radius = 0.0
        try:
            d = self._region(S)                 # not cached: the cache keeps the verdict "no region"
        finally:
            self.min_radius = mr
        if d is None or not (0.0 < d["radius"] < mr):
            return False
        E, e = d["E"], d["e"]
        return bool(_max(E.dot(t_out) - e) <= 1e-7 and _max(E.dot(t_on) - e) <= 1e-7)

    def cover_facet(self, data, j, dup, fc, fr):
        """Neighbours covering the facet j of region data (degenerate case)."""
        E, e = data["E"], data["e"]
        nrm, off = E[j], e[j]
        others = np.ones(E.shape[0], bool)
        others[dup] = False
        Eo, eo = E[others], e[others]
        p = self.p
        stack = [(np.zeros((0, p)), np.zeros(0), fc, fr)]
        found = []
        VF = self.facet_vertices(data, j, dup) if self.tune["facet_vertices"] else None
        pieces = 0
        while stack:
            self.tick()
            pieces += 1
            if pieces > 200:
                self.n_unresolved += 1
                break
            XE, xe, c, r = stack.pop()
            PEf = np.concatenate([Eo, XE])
            Pef = np.concatenate([eo, xe])
            if c is None:
                c, r = _lp.chebyshev(PEf, Pef, eq_row=nrm, eq_rhs=off)
            if r <= self.tol_facet:
                continue
            res = self.neighbour_at(c, r, nrm, data["AS"], off)
            if res == "infeasible":
                # the facet lies on the boundary of the feasible parameter set
                continue
            if res == "thin":
                # beyond lies a region thinner than min_radius, left out by design (a
                # sliver of the partition of that width is not covered)
                self.n_thin += 1
                continue
            if res is None:
                self.n_unresolved += 1
                continue
            S, d2 = res
            if S in found:
                # accepted at this piece within the acceptance tolerance (1e-7), so the
                # piece is covered by S up to that tolerance: do not split it again
                continue
            found.append(S)
            E2, e2, lab2 = d2["E"], d2["e"], d2["labels"]
            # z*(θ) is continuous, so the laws of S and of this region agree on the whole
            # hyperplane; slack rows of constraints outside S therefore coincide there
            # with rows of this region and cannot cut the facet: only the dual rows
            # λ_S ≥ 0 can.
            inS = np.zeros(self.mk + 1, bool)
            inS[list(S)] = True
            cand = ((lab2 >= 0) & inS[np.where(lab2 >= 0, lab2, self.mk)]).nonzero()[0]
            if not self.tune["dual_rows_only"]:
                cand = np.flatnonzero(np.abs(E2).sum(axis=1) > e2 + 1e-12)
            cand = cand[np.abs(E2[cand].dot(nrm)) < 1 - 1e-9]
            if VF is not None and cand.size:
                # rows that stay inside at every vertex of the facet cannot cut it
                mx = _max(VF.dot(E2[cand].T) - e2[cand], axis=0)
                keep = mx > -1e-9
                cand, mx = cand[keep], mx[keep]
            cutE, cute = [], []
            whole = XE.shape[0] == 0 and VF is not None
            plp = None
            for q, k in enumerate(cand):
                self.tick()
                # does row k of the neighbour cut this piece of the facet?  On the whole
                # facet the maximum of a linear function is its maximum over the facet's
                # vertices (known from the polar hull); on a split piece it is an LP.
                if whole:
                    val = mx[q] + e2[k]
                else:
                    if plp is None:
                        plp = _lp.PolytopeLP(PEf, Pef, eq_row=nrm, eq_rhs=off)
                    _, val = plp.max(E2[k])
                if val - e2[k] > 1e-7:          # same tolerance as the acceptance in neighbour_at
                    XEn = np.concatenate([XE] + cutE + [-E2[k][None, :]])
                    xen = np.concatenate([xe] + cute + [np.array([-e2[k]])])
                    stack.append((XEn, xen, None, None))
                    cutE.append(E2[k][None, :])
                    cute.append(np.array([e2[k]]))
        return found

    # ------------------------------------------------------------- output
    def record(self, data, rows):
        """Region in θ coordinates (primal and dual laws, non-redundant rows).

        With ``t = (θ − c)/s`` a law ``Z_t t + Z_0`` in t is ``[K k] = [Z_t Z_0] W`` in θ,
        ``W = [[diag(1/s), −c/s], [0, 1]]``; a row ``E_t t ≤ e_t`` is
        ``(E_t/s) θ ≤ e_t + (E_t/s)·c``.  Returns fresh arrays (the region owns them).
        """
        p = self.p
        a = np.array(data["AS"], dtype=np.intp)
        Y = data["Y"]
        Eth = data["E"][rows] * self._inv_s
        eth = Eth.dot(self.cth)
        eth += data["e"][rows]
        if a.size:
            YW = Y.dot(self._W)
            Z = self.RinvMt[:, a].dot(YW)
            Z -= self._HqW
            Lt = YW * (-self.sig[a])[:, None]
        else:
            Z = -self._HqW
            Lt = np.zeros((0, p + 1))
        return (Eth, eth, Z[:, :p].copy(), Z[:, p].copy(), Lt[:, :p].copy(), Lt[:, p].copy(),
                tuple(self.kept[a].tolist()), self.cth + self.sth * data["center"], data["radius"])

    # ------------------------------------------------------------ start
    def initial_active_set(self):
        """Optimal active set at an interior point of the feasible parameter set."""
        p, n = self.p, self.n
        mk = self.mk
        if mk:
            # max s  s.t.  M u - D t + s <= d0,  TE t + s <= Te,  s <= 1
            nv = n + p + 1
            rows = np.vstack([
                np.hstack([self.M, -self.Dbar[:, :p], np.ones((mk, 1))]),
                np.hstack([np.zeros((self.TE.shape[0], n)), self.TE, np.ones((self.TE.shape[0], 1))]),
            ])
            rhs = np.concatenate([self.Dbar[:, p], self.Te])
            c = np.zeros(nv)
            c[-1] = 1.0
            ub = np.full(nv, np.inf)
            ub[-1] = 1.0
            x, st = _lp._highs_solve(-c, rows, rhs, ub=ub)
            if st == "infeasible" or (st == "optimal" and x[-1] < -1e-9):
                # the LP with a free margin s is always feasible unless Θ itself is empty
                raise InfeasibleProblemError(
                    "the QP is infeasible for every θ in the parameter box "
                    f"(largest constraint margin {x[-1] if x is not None else float('nan'):.3e})")
            t0 = x[n:n + p] if st == "optimal" else np.zeros(p)
            smax = x[-1] if st == "optimal" else 0.0
        else:
            t0, smax = np.zeros(p), 1.0
        pts = [t0]
        if smax > 1e-9:
            for k in range(30):
                pts.append(t0 + 0.5 * smax * self.rng.uniform(-1, 1, p) / np.sqrt(p) * 10 ** (-k % 3))
        pts += list(self.rng.uniform(-1, 1, (400, p)))
        feasible_seen = False
        for t in pts:
            self.tick()
            if np.any(self.TE @ t > self.Te):
                continue
            S = self.qp_active_set(t)
            if S is None or S == "failed":
                continue
            feasible_seen = True
            d = self.region(S)
            if d is not None and np.max(d["E"] @ t - d["e"]) <= 1e-7:
                return S
        if not feasible_seen:
            raise LowerDimensionalFeasibleSetError(
                "the QP is infeasible at every θ tried in the parameter box although the constraints are "
                f"satisfiable with margin {smax:.3e}: the feasible parameter set has no interior (an implicit "
                "equality on θ); remove that parameter direction or the constraint that fixes it")
        raise LowerDimensionalFeasibleSetError(
            "no full-dimensional critical region found at 431 feasible points of the parameter box: the "
            f"feasible parameter set has no interior (constraint margin {smax:.3e}); remove the parameter "
            "direction the constraints fix, or check for an equality written as two inequalities with "
            "slightly different offsets")


#: the scales σ of neighbour_at, with the floor of its step (in units of tol_in) and
#: whether it is one of the small steps: the usual σ = 1 … 1e-4 with the floor 50, then
#: the floors 20, 10, 5 (σ = 1e-3) tried only if those accept nothing (on the thesis-size
#: benchmark problem the region beyond some facet pieces of radius 1e-8…2e-7 holds the points
#: 1e-8 beyond the facet, but not those 5e-8 or 1e-9 beyond)
_NEIGHBOUR_STEPS = tuple((10.0 ** (-a), 50, False) for a in range(5)) + tuple((1e-3, f, True) for f in (20, 10, 5))


#: numpy dtype of C ``long`` (the kernel's index type; not ``np.int_`` on every platform)
_CLONG = np.dtype("l")


def _toggle(AS, i):
    """The sorted tuple AS with i removed if present, else inserted."""
    k = bisect.bisect_left(AS, i)
    if k < len(AS) and AS[k] == i:
        return AS[:k] + AS[k + 1:]
    return AS[:k] + (i,) + AS[k:]


def _convex_hull(Q):
    """(simplices, equations) of the convex hull of the points Q (Qhull, as ConvexHull).

    Calls scipy's Qhull wrapper directly with ConvexHull's own options, which
    skips ConvexHull's Python bookkeeping (a third of the cost on ~20 points);
    falls back to ConvexHull if that private interface is not there.
    """
    global _QHULL_DIRECT, _qhull
    if _QHULL_DIRECT:
        try:
            if _qhull is None:
                from scipy.spatial import _qhull
            opts = b"Qx" if Q.shape[1] > 4 else b""
            qh = _qhull._Qhull(b"i", np.ascontiguousarray(Q, dtype=np.double), opts, required_options=b"Qt")
        except (ImportError, AttributeError, TypeError):
            _QHULL_DIRECT = False
        else:
            try:
                qh.triangulate()
                simplices, _, equations, _, _ = qh.get_simplex_facet_array()
            finally:
                qh.close()
            return simplices, equations
    from scipy.spatial import ConvexHull
    hull = ConvexHull(Q)
    return hull.simplices, hull.equations


_QHULL_DIRECT = True
_qhull = None          # scipy.spatial._qhull, imported on first use


def _unique_rows(X, tol):
    """Indices of the first occurrence of each row of X (up to tol, inf-norm)."""
    keep = []
    for i in range(X.shape[0]):
        if keep:
            d = np.abs(X[keep] - X[i]).max(axis=1)
            if d.min() <= tol:
                continue
        keep.append(i)
    return np.array(keep, dtype=np.intp)


def _dedupe_rows(E, e):
    idx = _unique_rows(np.column_stack([E, e]), 1e-10)
    return E[idx], e[idx]


# --------------------------------------------------------------- parallel
_WORKER = None


def _worker_init(prob, regularize, min_radius, seed, tuning, deadline, stop):
    global _WORKER
    _WORKER = _Explorer(prob, regularize, min_radius, seed, tuning)
    _WORKER.deadline = deadline       # perf_counter is system-wide (CLOCK_MONOTONIC) under fork
    _WORKER.stop = stop               # shared flag: the master stops the batches in progress


def _worker_expand(batch):
    """Expand a batch; on the deadline return what was done and the unexpanded rest."""
    ex = _WORKER
    l0, h0, f0, u0, x0, t0 = (_lp.LPStats.daqp, _lp.LPStats.highs, ex.n_fallback, ex.n_unresolved, ex.n_exchange,
                              ex.n_thin)
    out = []
    rest = []
    for i, AS in enumerate(batch):
        try:
            out.append(ex.expand(AS))
        except _TimeUp:
            rest = list(batch[i:])
            break
    return out, rest, (_lp.LPStats.daqp - l0, _lp.LPStats.highs - h0, ex.n_fallback - f0,
                       ex.n_unresolved - u0, ex.n_exchange - x0, ex.n_thin - t0)


def solve(prob: MPQP, *, max_regions: int | None = None, time_limit: float | None = None,
          progress: bool = False, workers: int = 1, regularize: float | None = None,
          min_radius: float = 1e-8, seed: int = 0, tuning: dict | None = None) -> MPQPSolution:
    """Explicit solution of a strictly convex mpQP.

    Parameters
    ----------
    prob : MPQP
    max_regions : int, optional
        Region budget; when reached the exploration stops with a warning and
        ``sol.status == "max_regions"`` (the regions found so far are kept).
    time_limit : float, optional
        Wall-clock seconds; when exceeded, stops likewise with ``sol.status == "time_limit"``
        and an ``IncompleteSolutionWarning``.  Checked inside long inner work too, so the
        overrun is a fraction of a second; the region being expanded at the limit is not
        kept (it counts in ``sol.stats["queued"]``).
    progress : bool
        Show a tqdm bar (regions, queue size, rate).
    workers : int
        Number of processes expanding regions (1 = in-process).
    regularize : float, optional
        Solve with ``H + regularize·max|H|·I`` (needed when H is only semidefinite); refused
        when the result's condition number exceeds :data:`MAX_REGULARIZED_CONDITION`.
    min_radius : float
        Regions whose Chebyshev radius in normalised parameters ``t ∈ [-1,1]^p``
        is below this are treated as lower-dimensional.
    seed : int
        Seed for the random directions and facet points (results do not depend on it
        beyond round-off).
    tuning : dict, optional
        Switch individual accelerations off (for benchmarking them), e.g.
        ``{"polar_hull": False}``; keys ``ray_shooting``, ``polar_hull``,
        ``bounding_box``, ``facet_vertices``, ``dual_rows_only``, ``boundary_lp``,
        ``boundary_cache``, ``known_neighbours``, ``exchange``, ``dual_bases``, ``c_kernel``,
        ``blas_single_thread`` (all on by default; ``c_kernel`` computes each region's
        rows, its LP certificate and its polar points in compiled C, see
        :mod:`empc.mpqp._ckernel`; the last runs the call with single-threaded BLAS,
        see ``docs/mpqp.md`` §4).
        The result does not depend on them.

    Returns
    -------
    MPQPSolution
        Laws for the original ``z`` (equalities and opposite inequality pairs are
        eliminated first, :mod:`empc.mpqp.reduce`).  ``status == "complete"`` only with the
        certificate of ``docs/mpqp.md`` §8 (every law optimal on its whole region, every
        facet piece resolved); a finished exploration without it is ``"uncertified"``
        (``sol.certificate["reason"]`` names what failed and what to change, and an
        ``IncompleteSolutionWarning`` carries it).

    Raises
    ------
    NotPositiveDefiniteError
        H is not positive definite (on the null space of the equalities) and no
        ``regularize`` was given, H is indefinite or negative definite, or ``regularize``
        leaves a condition number above :data:`MAX_REGULARIZED_CONDITION`; the message
        gives the figures.
    InfeasibleProblemError
        The QP is infeasible for every θ in the box.
    LowerDimensionalFeasibleSetError
        The feasible parameter set has no interior (a subclass of the above).
    """
    if not isinstance(prob, MPQP):
        raise ValueError(f"prob must be an MPQP, got {type(prob).__name__}")
    if max_regions is not None and (int(max_regions) != max_regions or max_regions < 1):
        raise ValueError(f"max_regions must be a positive integer, got {max_regions!r}")
    if time_limit is not None and not (time_limit > 0):
        raise ValueError(f"time_limit must be positive seconds, got {time_limit!r}")
    if int(workers) != workers or workers < 1:
        raise ValueError(f"workers must be a positive integer, got {workers!r}")
    if not (min_radius > 0):
        raise ValueError(f"min_radius must be positive, got {min_radius!r}")
    t_start = time.perf_counter()
    tuning = dict(tuning or {})
    one_thread = bool(tuning.pop("blas_single_thread", True))
    kernel = _ckernel.load() if tuning.get("c_kernel", True) else None
    red = reduce_equalities(prob)
    reg = regularize
    hname = "H"
    if not red.identity:
        hname = "H on the null space of the equality constraints (NᵀHN)"
        if regularize is not None:
            # regularise the original H (the same matrix verify() uses), then reduce
            red = reduce_equalities(dataclasses.replace(prob, H=check_hessian(prob.H, regularize)))
            reg = None
    inner = red.problem
    with (_blas.single_threaded() if one_thread else contextlib.nullcontext()), \
            _lp.kernel_certificates(kernel):
        sol = _solve(inner, max_regions, time_limit, progress, workers, reg, min_radius, seed,
                     tuning, t_start, hname)
        stats = dict(sol.stats)
        status = sol.status
        cert = _certificate(inner, sol, check_hessian(inner.H, reg, what=hname), stats, kernel)
    if status == "complete" and not cert["certified"]:
        status = "uncertified"
        warnings.warn(f"mpQP partition not certified: {cert['reason']}", IncompleteSolutionWarning, stacklevel=2)
    stats["equalities"] = red.n_equalities
    stats["equality_pairs"] = len(red.pairs)
    stats["seconds"] = time.perf_counter() - t_start
    regions = sol.regions
    if not red.identity:
        regions = tuple(CriticalRegion._trusted(r.E, r.e, *red.law(r.K, r.k), r.L, r.l,
                                                tuple(red.rows[list(r.active)].tolist()), r.center, r.radius,
                                                copy=False) for r in regions)
    return MPQPSolution(prob, regions, status, stats, certificate=cert)


def _certificate(inner, sol, H, stats, kernel="auto"):
    """The certificate of a finished exploration (``docs/mpqp.md`` §8).

    Optimality: :func:`empc.mpqp.certify.check_regions` (every law satisfies the KKT
    conditions on its whole stored region).  Coverage by construction: the exploration
    finished and every facet piece of every region was resolved (a neighbour across it,
    the boundary of the feasible set, or the parameter box).
    """
    t0 = time.perf_counter()
    if sol.status != "complete":
        return dict(certified=False, optimal_laws=None, covered=False, max_violation=None,
                    unresolved_facets=stats.get("unresolved_facets", 0),
                    thin_facet_pieces=stats.get("thin_facet_pieces", 0), lps=0, seconds=0.0,
                    reason=f"the exploration stopped early ({sol.status}); raise max_regions / time_limit")
    chk = _certify.check_regions(inner, sol.regions, H, kernel)
    unres = int(stats.get("unresolved_facets", 0))
    reasons = []
    if not chk["ok"]:
        ri = chk["worst_region"]
        act = sol.regions[ri].active if ri >= 0 else ()
        reasons.append(
            f"{chk['failed_regions']} of {len(sol.regions)} regions hold a law that is not optimal on the whole "
            f"region (worst: region {ri}, active set {act}, row {chk['worst_row']}, "
            f"{chk['max_violation']:.3g}x the tolerance at θ = {np.array2string(np.asarray(chk['worst_theta']), precision=6)}): "
            f"a facet was taken for redundant or a region is "
            f"numerically singular; check for nearly coincident or nearly opposite constraint rows, or "
            f"rescale the problem")
    if unres:
        reasons.append(
            f"{unres} facet pieces could not be resolved numerically, so the partition may have gaps there; "
            f"check for nearly coincident constraint rows or ill-conditioning (a smaller min_radius keeps "
            f"thinner regions)")
    return dict(certified=not reasons, optimal_laws=bool(chk["ok"]), covered=unres == 0,
                max_violation=chk["max_violation"], unresolved_facets=unres,
                thin_facet_pieces=int(stats.get("thin_facet_pieces", 0)), lps=chk["lps"],
                seconds=time.perf_counter() - t0, reason="; ".join(reasons))


def _solve(prob, max_regions, time_limit, progress, workers, regularize, min_radius, seed, tuning,
           t_start, hessian_name="H"):
    """The exploration of :func:`solve` (arguments validated there)."""
    deadline = None if time_limit is None else t_start + float(time_limit)
    ex = _Explorer(prob, regularize, min_radius, seed, tuning, hessian_name)
    ex.deadline = deadline
    lp0 = (_lp.LPStats.daqp, _lp.LPStats.highs)
    records = []
    status = "complete"
    try:
        AS0 = ex.initial_active_set()
    except _TimeUp:
        AS0 = None
        status = "time_limit"
    seen = {AS0}
    queue = deque([AS0] if AS0 is not None else [])
    bar = None
    if progress:
        from tqdm.auto import tqdm
        bar = tqdm(desc=f"mpQP {prob.name or ''}".strip(), unit=" regions")
    extra = [0, 0, 0, 0, 0, 0]

    def budget_hit():
        if max_regions is not None and len(records) >= max_regions:
            return "max_regions"
        if deadline is not None and time.perf_counter() > deadline:
            return "time_limit"
        return None

    def absorb(rec, nbs):
        records.append(rec)
        for A2 in nbs:
            if A2 not in seen:
                seen.add(A2)
                queue.append(A2)
        if bar is not None:
            bar.update(1)
            bar.set_postfix(queue=len(queue), refresh=False)

    if workers == 1:
        while queue:
            why = budget_hit()
            if why:
                status = why
                break
            AS = queue.popleft()
            try:
                rec, nbs = ex.expand(AS)
            except _TimeUp:
                # stopped inside the expansion: the region is not kept and stays queued
                queue.appendleft(AS)
                status = "time_limit"
                break
            absorb(rec, nbs)
        extra = [0, 0, ex.n_fallback, ex.n_unresolved, ex.n_exchange, ex.n_thin]
    elif queue:
        import concurrent.futures as cf
        import multiprocessing as mp
        ctx = mp.get_context("fork") if "fork" in mp.get_all_start_methods() else mp.get_context()
        stop = ctx.RawValue("b", 0)
        pool = cf.ProcessPoolExecutor(max_workers=int(workers), mp_context=ctx, initializer=_worker_init,
                                      initargs=(prob, regularize, min_radius, seed, tuning, deadline, stop))
        try:
            pending = set()
            while queue or pending:
                why = budget_hit()
                if why:
                    status = why
                    break
                while queue and len(pending) < 4 * workers:
                    bs = max(1, min(32, len(queue) // (2 * workers) or 1))
                    batch = [queue.popleft() for _ in range(min(bs, len(queue)))]
                    fu = pool.submit(_worker_expand, batch)
                    fu.batch = batch
                    pending.add(fu)
                wait = None if deadline is None else max(0.0, deadline - time.perf_counter()) + 0.05
                done, pending = cf.wait(pending, timeout=wait, return_when=cf.FIRST_COMPLETED)
                for fu in done:
                    out, rest, cnt = fu.result()
                    for i in range(6):
                        extra[i] += cnt[i]
                    for rec, nbs in out:
                        absorb(rec, nbs)
                    queue.extend(rest)
            # batches still running or not started stay queued (their results are not used)
            for fu in pending:
                queue.extend(fu.batch)
        finally:
            # running batches stop at their next check of the flag (within milliseconds), so
            # the pool shuts down cleanly; killing the workers instead could leave the pool's
            # manager thread blocked on a half-written result (a hang at interpreter exit)
            stop.value = 1
            pool.shutdown(wait=True, cancel_futures=True)
    if bar is not None:
        bar.close()
    if max_regions is not None and len(records) > max_regions:
        records = records[:max_regions]
    regions = tuple(CriticalRegion._trusted(*r, copy=False) for r in records)
    elapsed = time.perf_counter() - t_start
    stats = dict(seconds=elapsed, regions=len(regions), queued=len(queue),
                 lps_daqp=_lp.LPStats.daqp - lp0[0] + extra[0], lps_highs=_lp.LPStats.highs - lp0[1] + extra[1],
                 qp_solves=ex.n_qp, qp_ipm_fallbacks=getattr(ex, "n_ipm", 0), degenerate_facets=extra[2], unresolved_facets=extra[3], exchange_facets=extra[4], thin_facet_pieces=extra[5],
                 zero_rows=ex.n_zero_rows, duplicate_rows=ex.n_duplicate_rows, workers=int(workers))
    if status != "complete":
        limit = (f"time limit {time_limit:g} s, stopped after {elapsed:.1f} s" if status == "time_limit"
                 else f"region budget {max_regions}")
        warnings.warn(f"mpQP exploration stopped early ({status}: {limit}): {len(regions)} regions kept, "
                      f"{len(queue)} optimal active sets still queued; the partition is partial",
                      IncompleteSolutionWarning, stacklevel=3)
    return MPQPSolution(prob, regions, status, stats)
