"""From an mpQP solution to a piecewise-affine first-move law with few unique laws.

Notation
--------
The explicit MPC law acts on the physical parameter :math:`\\theta \\in \\mathbb R^p` in the
box :math:`[\\theta_{\\min}, \\theta_{\\max}]`. Region :math:`i` is the polyhedron
:math:`R_i = \\{\\theta : E_i\\theta \\le e_i\\}` and carries the index :math:`\\ell(i)` of one
unique affine law

.. math::

    u(\\theta) = \\operatorname{sat}_{[u_{\\min}, u_{\\max}]}\\big(K_{\\ell}\\theta + k_{\\ell}\\big),
    \\qquad K_\\ell \\in \\mathbb R^{n_u\\times p},\\ k_\\ell \\in \\mathbb R^{n_u}.

Output saturation is part of the law (it is applied in the C runtime as well), which is what
lets :func:`clip_saturated` hand a saturated region the law of an unsaturated neighbour.

Stages (each a function from frozen dataclass to frozen dataclass):

1. :func:`first_move_law` keeps the first move of every region's primal law
   (via :meth:`empc.mpc.CondensedMPC.first_move_law`, or a given affine map
   :math:`u_0 = M z + m_0`).
2. :func:`clip_saturated` (optional) gives a region whose law is constant at a bound the law
   of another region whose saturated value equals it on the whole region.
3. :func:`merge_laws` merges laws equal to a tolerance relative to the law's scale.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from .geometry import box_map, to_t, vertices

__all__ = ["PiecewiseAffineLaw", "Budget", "BudgetExceededError", "first_move_law",
           "merge_laws", "clip_saturated", "law_distance", "simplify"]


class BudgetExceededError(ValueError):
    """A size budget (regions, laws, bytes, depth) was exceeded."""


@dataclass(frozen=True)
class Budget:
    """Size limits that fail loudly (:class:`BudgetExceededError`).

    Attributes
    ----------
    max_regions : int or None
        Critical regions accepted from the mpQP solution.
    max_laws : int or None
        Unique laws after merging.
    max_bytes : int or None
        Bytes of the constant tables of the chosen number format (see
        :attr:`empc.explicit.tree.TreeStats.bytes_f32` / ``bytes_q31``).
    max_depth : int or None
        Depth of the point-location tree.
    """

    max_regions: int | None = None
    max_laws: int | None = None
    max_bytes: int | None = None
    max_depth: int | None = None

    def __post_init__(self):
        for name in ("max_regions", "max_laws", "max_bytes", "max_depth"):
            v = getattr(self, name)
            if v is not None and (isinstance(v, bool) or int(v) != v or v < 1):
                raise ValueError(f"Budget.{name} must be a positive integer or None, got {v!r}")

    def check(self, name: str, figure: int) -> None:
        """Raise :class:`BudgetExceededError` if ``figure`` exceeds ``self.<name>``."""
        limit = getattr(self, name)
        if limit is not None and figure > limit:
            raise BudgetExceededError(f"budget {name} = {limit} exceeded: the explicit law needs {figure}")


def _ro(a, dtype=float):
    a = np.array(a, dtype=dtype, copy=True)
    a.setflags(write=False)
    return a


@dataclass(frozen=True)
class PiecewiseAffineLaw:
    """A saturated piecewise-affine law over a polyhedral partition of (part of) a box.

    Attributes
    ----------
    theta_min, theta_max : (p,) arrays
        The parameter box (physical units).
    E, e : tuples of arrays
        Region ``i`` is ``{θ : E[i] θ <= e[i]}``.
    center : (R, p) array
        A strictly interior point of each region.
    region_law : (R,) int array
        Index of each region's law.
    K, k : (L, n_u, p) and (L, n_u) arrays
        The laws ``K[l] θ + k[l]``.
    u_min, u_max : (n_u,) arrays
        Output saturation (``±inf``: none).
    n_regions_solution : int
        Regions of the mpQP solution this came from (for reports).
    """

    theta_min: np.ndarray
    theta_max: np.ndarray
    E: tuple
    e: tuple
    center: np.ndarray
    region_law: np.ndarray
    K: np.ndarray
    k: np.ndarray
    u_min: np.ndarray
    u_max: np.ndarray
    n_regions_solution: int = 0
    theta_names: tuple = field(default=(), compare=False)
    u_names: tuple = field(default=(), compare=False)

    def __post_init__(self):
        tmin, tmax = _ro(self.theta_min), _ro(self.theta_max)
        p = tmin.shape[0]
        if tmin.ndim != 1 or tmax.shape != (p,) or not np.all(tmin < tmax):
            raise ValueError(f"theta_min/theta_max must be (p,) with theta_min < theta_max, got "
                             f"{tmin} / {tmax}")
        E = tuple(_ro(x) for x in self.E)
        e = tuple(_ro(x) for x in self.e)
        R = len(E)
        if len(e) != R or any(Ei.ndim != 2 or Ei.shape[1] != p or ei.shape != (Ei.shape[0],)
                              for Ei, ei in zip(E, e)):
            raise ValueError("E/e must be matching tuples of (r_i, p)/(r_i,) arrays")
        c = _ro(self.center).reshape(R, p)
        K, k = _ro(self.K), _ro(self.k)
        if K.ndim != 3 or K.shape[2] != p or k.shape != K.shape[:2]:
            raise ValueError(f"K/k must be (L, n_u, {p})/(L, n_u), got {K.shape}/{k.shape}")
        L, nu = K.shape[:2]
        rl = _ro(self.region_law, np.intp)
        if rl.shape != (R,) or (R and (rl.min() < 0 or rl.max() >= L)):
            raise ValueError(f"region_law must be ({R},) indices into {L} laws, got {rl}")
        umin = _ro(np.broadcast_to(np.asarray(self.u_min, float), (nu,)))
        umax = _ro(np.broadcast_to(np.asarray(self.u_max, float), (nu,)))
        if not np.all(umin < umax):
            raise ValueError(f"u_min must be below u_max element-wise, got {umin} / {umax}")
        for name, v in dict(theta_min=tmin, theta_max=tmax, K=K, k=k, center=c).items():
            if not np.all(np.isfinite(v)):
                raise ValueError(f"PiecewiseAffineLaw.{name} has non-finite entries")
        for name, v in dict(theta_min=tmin, theta_max=tmax, E=E, e=e, center=c, region_law=rl,
                            K=K, k=k, u_min=umin, u_max=umax).items():
            object.__setattr__(self, name, v)

    @property
    def p(self) -> int:
        return self.theta_min.shape[0]

    @property
    def n_u(self) -> int:
        return self.K.shape[1]

    @property
    def n_regions(self) -> int:
        return len(self.E)

    @property
    def n_laws(self) -> int:
        return self.K.shape[0]

    def clamp(self, Theta) -> np.ndarray:
        """Clamp parameters to the box."""
        return np.clip(np.asarray(Theta, float), self.theta_min, self.theta_max)

    def locate_batch(self, Theta, tol: float = 1e-8) -> np.ndarray:
        """Region of each row of ``Theta`` (max row violation, in normalised units, at most
        ``tol``; the least violated region wins), ``-1`` if none."""
        Theta = np.atleast_2d(np.asarray(Theta, float))
        c, s = box_map(self.theta_min, self.theta_max)
        T = (Theta - c) / s
        best = np.full(Theta.shape[0], np.inf)
        idx = np.full(Theta.shape[0], -1, dtype=np.intp)
        for i, (Ei, ei) in enumerate(zip(self.E, self.e)):
            Et, et = to_t(Ei, ei, c, s)
            v = (T @ Et.T - et).max(axis=1)
            better = v < best
            best[better] = v[better]
            idx[better] = i
        idx[best > tol] = -1
        return idx

    def law_values(self, law, Theta) -> np.ndarray:
        """``sat(K[law] θ + k[law])`` row by row (``law`` broadcast against ``Theta``)."""
        Theta = np.atleast_2d(np.asarray(Theta, float))
        law = np.broadcast_to(np.asarray(law, np.intp), (Theta.shape[0],))
        U = np.einsum("nij,nj->ni", self.K[law], Theta) + self.k[law]
        return np.clip(U, self.u_min, self.u_max)

    def evaluate_batch(self, Theta) -> np.ndarray:
        """The law at each row of ``Theta`` by exhaustive search (NaN rows where no region)."""
        Theta = np.atleast_2d(np.asarray(Theta, float))
        idx = self.locate_batch(Theta)
        U = np.full((Theta.shape[0], self.n_u), np.nan)
        ok = idx >= 0
        if ok.any():
            U[ok] = self.law_values(self.region_law[idx[ok]], Theta[ok])
        return U

    def law_scale(self) -> np.ndarray:
        """Per output, the largest ``sup_box |K_l θ + k_l|`` over the laws (and the finite
        output range), at least 1e-300: the scale that tolerances are relative to."""
        c, s = box_map(self.theta_min, self.theta_max)
        sup = np.abs(self.K) @ s + np.abs(self.K @ c + self.k)  # (L, n_u)
        sc = sup.max(axis=0) if self.n_laws else np.zeros(self.n_u)
        rng = np.where(np.isfinite(self.u_max), np.abs(self.u_max), 0.0)
        rng = np.maximum(rng, np.where(np.isfinite(self.u_min), np.abs(self.u_min), 0.0))
        return np.maximum(np.maximum(sc, rng), 1e-300)


def law_distance(K1, k1, K2, k2, c, s) -> np.ndarray:
    """Per output, :math:`\\sup_{\\theta\\in\\text{box}} |(K_1-K_2)\\theta + k_1 - k_2|`
    :math:`= |\\Delta K| s + |\\Delta K c + \\Delta k|`."""
    dK = np.asarray(K1) - np.asarray(K2)
    dk = np.asarray(k1) - np.asarray(k2)
    return np.abs(dK) @ s + np.abs(dK @ c + dk)


def first_move_law(sol, cmpc=None, *, u_map=None, u_min=None, u_max=None,
                   budget: Budget | None = None) -> PiecewiseAffineLaw:
    """Keep the first move of every region of an mpQP solution.

    Parameters
    ----------
    sol : empc.mpqp.MPQPSolution
    cmpc : empc.mpc.CondensedMPC, optional
        When given, laws are mapped with ``cmpc.first_move_law`` to
        :math:`u_0 = K_u\\theta_{phys} + k_u` and regions to physical parameters
        (:math:`E_{phys} = E\\,\\mathrm{diag}(\\theta_{scale})^{-1}`); ``u_min``/``u_max``
        default to the spec's input bounds.
    u_map : (M, m0), optional
        Without ``cmpc``: :math:`u_0 = M z + m_0` (``M`` of shape ``(n_u, n)``); default the
        first decision variable. θ is the mpQP's own parameter.
    u_min, u_max : array_like, optional
        Output saturation (default none: ``∓inf``).
    budget : Budget, optional
        ``max_regions`` is checked here.

    Returns
    -------
    PiecewiseAffineLaw
        One law per region (``region_law = arange(R)``).
    """
    from ..mpqp import MPQPSolution
    if not isinstance(sol, MPQPSolution):
        raise ValueError(f"sol must be an MPQPSolution, got {type(sol).__name__}")
    if not sol.regions:
        raise ValueError("sol has no regions: nothing to build a law from")
    if not sol.complete:
        raise ValueError(f"sol.status is {sol.status!r}: the partition is incomplete, an explicit "
                         f"law built from it would not cover the feasible set")
    budget = budget or Budget()
    budget.check("max_regions", len(sol.regions))
    prob = sol.problem
    names_t, names_u = (), ()
    if cmpc is not None:
        if cmpc.mpqp.p != prob.p or cmpc.mpqp.n != prob.n:
            raise ValueError(f"cmpc: its mpQP has (p, n) = ({cmpc.mpqp.p}, {cmpc.mpqp.n}) but the "
                             f"solution's problem has ({prob.p}, {prob.n})")
        ts = np.asarray(cmpc.theta_scale, float)
        laws = [cmpc.first_move_law(r.K, r.k) for r in sol.regions]
        E = [r.E / ts[None, :] for r in sol.regions]
        centers = np.array([r.center * ts for r in sol.regions])
        tmin, tmax = cmpc.theta_min_phys, cmpc.theta_max_phys
        if u_min is None:
            u_min = [i.lower for i in cmpc.spec.inputs]
        if u_max is None:
            u_max = [i.upper for i in cmpc.spec.inputs]
        names_t = tuple(cmpc.theta_names)
        names_u = tuple(i.name for i in cmpc.spec.inputs)
    else:
        if u_map is None:
            M = np.zeros((1, prob.n))
            M[0, 0] = 1.0
            m0 = np.zeros(1)
        else:
            try:
                M, m0 = u_map
            except (TypeError, ValueError) as exc:
                raise ValueError(f"u_map must be a pair (M, m0), got {u_map!r}") from exc
            M = np.atleast_2d(np.asarray(M, float))
            m0 = np.asarray(m0, float).ravel()
            if M.shape[1] != prob.n or m0.shape != (M.shape[0],):
                raise ValueError(f"u_map: M must be (n_u, {prob.n}) and m0 (n_u,), got "
                                 f"{M.shape} and {m0.shape}")
        laws = [(M @ r.K, M @ r.k + m0) for r in sol.regions]
        E = [r.E for r in sol.regions]
        centers = np.array([r.center for r in sol.regions])
        tmin, tmax = prob.theta_min, prob.theta_max
    nu = laws[0][0].shape[0]
    u_min = np.full(nu, -np.inf) if u_min is None else np.asarray(u_min, float)
    u_max = np.full(nu, np.inf) if u_max is None else np.asarray(u_max, float)
    for name, v in (("u_min", u_min), ("u_max", u_max)):
        if v.shape not in ((nu,), ()) or np.any(np.isnan(v)):
            raise ValueError(f"{name} must be a real ({nu},) array, got {v!r}")
    return PiecewiseAffineLaw(
        theta_min=tmin, theta_max=tmax, E=tuple(E), e=tuple(r.e for r in sol.regions),
        center=centers, region_law=np.arange(len(laws)),
        K=np.stack([K for K, _ in laws]), k=np.stack([k for _, k in laws]),
        u_min=u_min, u_max=u_max, n_regions_solution=len(sol.regions),
        theta_names=names_t, u_names=names_u)


def merge_laws(pwa: PiecewiseAffineLaw, rtol: float = 1e-7,
               budget: Budget | None = None) -> PiecewiseAffineLaw:
    """Merge laws that are equal to ``rtol`` relative to the law scale.

    Laws :math:`a, b` are merged when, for every output :math:`i`,
    :math:`\\sup_{\\text{box}} |(K_a-K_b)_i\\theta + (k_a-k_b)_i| \\le
    \\text{rtol}\\cdot\\sigma_i` with :math:`\\sigma_i` from
    :meth:`PiecewiseAffineLaw.law_scale`. Greedy in law order: each law joins the first
    earlier representative within tolerance, and the representative's coefficients are kept,
    so the result depends only on the input order. Laws not used by any region are dropped.
    """
    if not (rtol >= 0 and math.isfinite(rtol)):
        raise ValueError(f"rtol must be a finite non-negative number, got {rtol!r}")
    budget = budget or Budget()
    c, s = box_map(pwa.theta_min, pwa.theta_max)
    tol = rtol * pwa.law_scale()
    used = np.unique(pwa.region_law)
    reps = []          # indices (into pwa laws) of representatives
    new_of_old = {}
    for l in used:
        hit = -1
        if reps:
            R = np.array(reps)
            d = law_distance(pwa.K[R], pwa.k[R], pwa.K[l][None], pwa.k[l][None], c, s)  # (nr, n_u)
            ok = np.flatnonzero(np.all(d <= tol, axis=1))
            if ok.size:
                hit = int(ok[0])
        if hit < 0:
            reps.append(int(l))
            hit = len(reps) - 1
        new_of_old[int(l)] = hit
    region_law = np.array([new_of_old[int(l)] for l in pwa.region_law], dtype=np.intp)
    budget.check("max_laws", len(reps))
    return replace(pwa, region_law=region_law, K=pwa.K[reps], k=pwa.k[reps])


def _region_vertices(pwa: PiecewiseAffineLaw):
    c, s = box_map(pwa.theta_min, pwa.theta_max)
    out = []
    for Ei, ei, ci in zip(pwa.E, pwa.e, pwa.center):
        Et, et = to_t(Ei, ei, c, s)
        V = vertices(Et, et, (ci - c) / s)
        out.append(None if V is None else c + s * V)
    return out


def clip_saturated(pwa: PiecewiseAffineLaw, rtol: float = 1e-7) -> PiecewiseAffineLaw:
    """Hand saturated regions the law of an unsaturated one whose saturated value agrees.

    A region :math:`R` with law :math:`\\ell` is *saturated* when some output is constant at a
    finite bound on :math:`R`. It may take law :math:`m` when, for every output :math:`i`,
    either :math:`(K_m, k_m)_i` equals :math:`(K_\\ell, k_\\ell)_i` (to ``rtol`` of the scale),
    or output :math:`i` of :math:`\\ell` is constant at :math:`u_{\\max,i}` and
    :math:`K_{m,i} v + k_{m,i} \\ge u_{\\max,i}` at every vertex :math:`v` of :math:`R`
    (likewise at :math:`u_{\\min,i}`). Since the law is affine and :math:`R` is the convex hull
    of its vertices, :math:`\\operatorname{sat}(K_m\\theta+k_m) = \\operatorname{sat}(K_\\ell\\theta+k_\\ell)`
    on all of :math:`R`: the partition's output is unchanged, only the law index moves.
    Among admissible laws the one already used by most regions is taken. Regions whose
    vertices cannot be enumerated keep their law. Follow with :func:`merge_laws` to drop the
    laws no region uses any more.
    """
    if not (rtol >= 0 and math.isfinite(rtol)):
        raise ValueError(f"rtol must be a finite non-negative number, got {rtol!r}")
    c, s = box_map(pwa.theta_min, pwa.theta_max)
    tol = rtol * pwa.law_scale()
    slope = np.abs(pwa.K) @ s                 # (L, n_u)
    mid = pwa.K @ c + pwa.k                   # value at the box centre
    at_hi = (slope <= tol) & (np.abs(mid - pwa.u_max) <= tol) & np.isfinite(pwa.u_max)
    at_lo = (slope <= tol) & (np.abs(mid - pwa.u_min) <= tol) & np.isfinite(pwa.u_min)
    sat_law = at_hi.any(axis=1) | at_lo.any(axis=1)
    if not sat_law[pwa.region_law].any():
        return pwa
    counts = np.bincount(pwa.region_law, minlength=pwa.n_laws)
    cand = [l for l in np.argsort(-counts, kind="stable") if not sat_law[l] and counts[l] > 0]
    verts = _region_vertices(pwa)
    region_law = pwa.region_law.copy()
    for r in np.flatnonzero(sat_law[pwa.region_law]):
        V = verts[r]
        if V is None:
            continue
        l = pwa.region_law[r]
        for m in cand:
            ok = True
            for i in range(pwa.n_u):
                same = law_distance(pwa.K[m][i:i + 1], pwa.k[m][i:i + 1],
                                    pwa.K[l][i:i + 1], pwa.k[l][i:i + 1], c, s)[0] <= tol[i]
                if same:
                    continue
                vals = V @ pwa.K[m][i] + pwa.k[m][i]
                if at_hi[l, i] and np.all(vals >= pwa.u_max[i] - tol[i]):
                    continue
                if at_lo[l, i] and np.all(vals <= pwa.u_min[i] + tol[i]):
                    continue
                ok = False
                break
            if ok:
                region_law[r] = m
                break
    return replace(pwa, region_law=region_law)


def simplify(sol, cmpc=None, *, u_map=None, u_min=None, u_max=None, clip: bool = False,
             rtol: float = 1e-7, budget: Budget | None = None) -> PiecewiseAffineLaw:
    """:func:`first_move_law` → :func:`merge_laws` → (:func:`clip_saturated` → :func:`merge_laws`).

    Budgets ``max_regions`` and ``max_laws`` are checked (the latter on the final law count).
    """
    budget = budget or Budget()
    pwa = first_move_law(sol, cmpc, u_map=u_map, u_min=u_min, u_max=u_max, budget=budget)
    pwa = merge_laws(pwa, rtol)
    if clip:
        pwa = merge_laws(clip_saturated(pwa, rtol), rtol)
    budget.check("max_laws", pwa.n_laws)
    return pwa
