"""Binary search tree for point location over the unique laws of a piecewise-affine law.

Construction (in the spirit of Tøndel, Johansen & Bemporad 2003 and ParametricDAQP)
-----------------------------------------------------------------------------------
Work in the normalised parameter :math:`t\\in[-1,1]^p` (see :mod:`empc.explicit.geometry`).
The candidate hyperplanes :math:`a^\\top t = b` are the facets of the regions, sign-
canonicalised (first non-zero entry of :math:`a` positive) and de-duplicated, so a facet
shared by two regions, or by many, is one hyperplane stored once; box facets are not
candidates (the parameter is clamped to the box before the walk).

Every region is classified once against every hyperplane from its vertices: left
(:math:`a^\\top v \\le b` for all vertices), right, or straddling. A tree node holds its cell
:math:`C` (the box cut by the half-spaces on the path) and the set :math:`S` of regions whose
interior meets :math:`C`. A node is a leaf when the regions of :math:`S` carry a single law.
Otherwise the split is the hyperplane minimising, lexicographically, (no region leaves
:math:`S`, the larger region count of the two children, the number of straddling regions, the
larger number of distinct laws in the children, their sum) — the region count first, as in
Tøndel et al., gave the shallowest trees on the test problems (double integrator N = 5:
depth 8 against 15 when the law count comes first); it is accepted only if it cuts :math:`C` (both sides have a Chebyshev
ball of radius > ``tol_radius``) and some region leaves a child. Straddling regions are
refined exactly with one Chebyshev LP per side on :math:`R_i\\cap C\\cap\\{\\pm(a^\\top t-b)\\le0\\}`
and go to every child they meet. A split always exists: any unused facet of a region of
:math:`S` that cuts :math:`C` removes that region from one child.

Exactness: at a leaf, :math:`C\\cap\\Theta_f` (:math:`\\Theta_f` the feasible set) is covered
by the regions of :math:`S` (the regions tile :math:`\\Theta_f`), which all carry the leaf's law.

Infeasible parameters
---------------------
:math:`\\Theta_f` of an mpQP is a convex polyhedron; its facets are the region facets with no
region behind them. The tree stores them once more as feasibility rows :math:`G\\theta\\le h`
and checks them after the walk (tolerance ``feas_tol`` in normalised units). A parameter that
fails the check gets the leaf's law — the law of a region in the same tree cell, a
neighbour of the parameter — saturated as always, and the status bit ``FALLBACK``. A child
cell that meets no region (entirely infeasible) gets the law of the parent's region nearest
to its Chebyshev centre. A non-finite parameter (NaN or ±Inf in any entry) gives the output
``u_safe`` (default :math:`\\operatorname{sat}(0)`) with ``FALLBACK | MEAS_NAN`` and law
index ``0xFFFF``.

Node layout (as the C runtime reads it)
---------------------------------------
Nodes are numbered breadth-first and the two children of a node are adjacent.
``node_jump[i] == 0`` marks a leaf whose law is ``node_index[i]``; otherwise
``node_index[i]`` is a hyperplane and the walk goes to ``i + node_jump[i]`` when
:math:`a^\\top\\theta\\le b` and to ``i + node_jump[i] + 1`` otherwise.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np

from ..runtime import LAW_NONE, STATUS_CLAMPED, STATUS_FALLBACK, STATUS_MEAS_NAN
from .geometry import ball, box_map, box_rows, to_t, to_theta, vertices
from .simplify import Budget, BudgetExceededError, PiecewiseAffineLaw

__all__ = ["LawTree", "TreeStats", "build_tree", "STATUS_CLAMPED", "STATUS_FALLBACK",
           "STATUS_MEAS_NAN", "NO_LAW", "UINT16_MAX"]

#: Law index reported for a non-finite parameter (``EMPC_LAW_NONE``).
NO_LAW = LAW_NONE
UINT16_MAX = 0xFFFF


def _ro(a, dtype=float):
    a = np.array(a, dtype=dtype, copy=True)
    a.setflags(write=False)
    return a


@dataclass(frozen=True)
class TreeStats:
    """Sizes and worst-case cost of a :class:`LawTree`.

    Attributes
    ----------
    n_regions, n_laws : int
        Regions of the partition and unique laws (leaves refer to laws).
    depth : int
        Longest root-to-leaf path (hyperplane tests per sample, worst case).
    n_nodes, n_leaves, n_planes, n_feas : int
        Tree nodes, leaves, stored hyperplanes (each once) and feasibility rows.
    bytes_f32, bytes_q31, bytes_q15 : int
        Bytes of the constant tables in the float32, Q31 and Q15-coefficient layouts (see
        ``docs/explicit.md``).
    macs : int
        Worst-case multiply-adds per sample: ``depth·p + n_feas·p + n_u·p``.
    """

    n_regions: int
    n_laws: int
    depth: int
    n_nodes: int
    n_leaves: int
    n_planes: int
    n_feas: int
    p: int
    n_u: int
    bytes_f32: int
    bytes_q31: int
    bytes_q15: int
    macs: int

    @staticmethod
    def compute(p, n_u, n_regions, n_laws, depth, n_nodes, n_leaves, n_planes, n_feas):
        f32 = 4 * (2 * p + 3 * n_u + (n_planes + n_feas) * (p + 1) + n_laws * (n_u * (p + 1) + p)) \
            + 4 * n_nodes
        q31 = (4 * (2 * p + 3 * n_u) + (n_planes + n_feas) * (4 * p + 8)
               + n_laws * n_u * (4 * p + 8 + 1) + 4 * n_nodes)
        q15 = (4 * (2 * p + 3 * n_u) + (n_planes + n_feas) * (2 * p + 8)
               + n_laws * n_u * (2 * p + 8 + 1) + 4 * n_nodes)
        return TreeStats(n_regions, n_laws, depth, n_nodes, n_leaves, n_planes, n_feas, p, n_u,
                         f32, q31, q15, depth * p + n_feas * p + n_u * p)


@dataclass(frozen=True)
class LawTree:
    """Point-location tree plus the laws it selects: everything the C tables hold.

    Attributes
    ----------
    theta_min, theta_max : (p,) arrays
        The box the parameter is clamped to.
    planes : (H, p+1) array
        Hyperplanes ``[a | b]`` in physical θ (each stored once); rows have unit norm in the
        normalised parameter, so ``a·θ - b`` is a distance in normalised units.
    node_index, node_jump : (N,) int arrays
        See the module docstring.
    K, k : (L, n_u, p), (L, n_u) arrays
        Unique laws.
    law_center : (L, p) array
        Middle of the bounding box of each law's regions; the float32 runtime evaluates
        ``K (θ - c) + (K c + k)`` to keep the terms small (same value in exact arithmetic).
    feas : (F, p+1) array
        Feasibility rows ``[g | h]``: θ is feasible when ``g·θ <= h + feas_tol`` for all rows.
    feas_tol : float
        Tolerance of the feasibility check (normalised units).
    u_min, u_max, u_safe : (n_u,) arrays
        Output saturation and the output for a non-finite parameter.
    stats : TreeStats
    pwa : PiecewiseAffineLaw
        The partition the tree was built for (the test oracle).
    """

    theta_min: np.ndarray
    theta_max: np.ndarray
    planes: np.ndarray
    node_index: np.ndarray
    node_jump: np.ndarray
    K: np.ndarray
    k: np.ndarray
    law_center: np.ndarray
    feas: np.ndarray
    feas_tol: float
    u_min: np.ndarray
    u_max: np.ndarray
    u_safe: np.ndarray
    stats: TreeStats
    pwa: PiecewiseAffineLaw = field(compare=False, repr=False)

    def __post_init__(self):
        for name in ("theta_min", "theta_max", "planes", "K", "k", "law_center", "feas", "u_min",
                     "u_max", "u_safe"):
            object.__setattr__(self, name, _ro(getattr(self, name)))
        for name in ("node_index", "node_jump"):
            v = _ro(getattr(self, name), np.int64)
            if v.size and (v.min() < 0 or v.max() > UINT16_MAX):
                raise ValueError(f"{name} must fit uint16, got range [{v.min()}, {v.max()}]")
            object.__setattr__(self, name, v)
        # the C walk tests finiteness only for values outside the box (empc_law_eval_f32_p)
        for name in ("theta_min", "theta_max"):
            v = getattr(self, name)
            if not np.all(np.isfinite(v)):
                raise ValueError(f"{name} must be finite, got {v.tolist()}")

    @property
    def p(self) -> int:
        return self.theta_min.shape[0]

    @property
    def n_u(self) -> int:
        return self.K.shape[1]

    def walk(self, Theta) -> np.ndarray:
        """Law index at each row of (already clamped, finite) ``Theta`` by the tree walk."""
        return self.node_index[self.walk_nodes(Theta)[0]]

    def leaf_of(self, Theta) -> np.ndarray:
        """Leaf node the walk ends at for each row of (clamped, finite) ``Theta``."""
        return self.walk_nodes(Theta)[0]

    def walk_nodes(self, Theta) -> tuple[np.ndarray, np.ndarray]:
        """``(leaf, depth)``: the node the walk ends at and the hyperplane tests it makes, for
        each row of (clamped, finite) ``Theta`` (the C's walk: left when ``a·θ <= b``)."""
        Theta = np.atleast_2d(np.asarray(Theta, float))
        node = np.zeros(Theta.shape[0], dtype=np.int64)
        d = np.zeros(Theta.shape[0], dtype=np.int64)
        while True:
            jump = self.node_jump[node]
            inner = jump > 0
            if not inner.any():
                return node, d
            ni = node[inner]
            P = self.planes[self.node_index[ni]]
            left = np.einsum("ij,ij->i", P[:, :-1], Theta[inner]) <= P[:, -1]
            node[inner] = ni + jump[inner] + np.where(left, 0, 1)
            d[inner] += 1

    def depth_of(self, Theta) -> np.ndarray:
        """Hyperplane tests the walk makes for each row of ``Theta``."""
        return self.walk_nodes(Theta)[1]

    def feasible(self, Theta) -> np.ndarray:
        """The feasibility check of the runtime (on clamped θ)."""
        Theta = np.atleast_2d(np.asarray(Theta, float))
        if self.feas.shape[0] == 0:
            return np.ones(Theta.shape[0], dtype=bool)
        return np.all(Theta @ self.feas[:, :-1].T <= self.feas[:, -1] + self.feas_tol, axis=1)

    def evaluate_batch(self, Theta):
        """Python mirror of the C runtime (float64).

        Returns
        -------
        U : (N, n_u) array
            Saturated outputs.
        law : (N,) int array
            Law index (``NO_LAW`` for non-finite rows).
        status : (N,) int array
            ``CLAMPED``, ``FALLBACK``, ``MEAS_NAN`` bits as in the C runtime.
        """
        Theta = np.atleast_2d(np.asarray(Theta, float))
        if Theta.shape[1] != self.p:
            raise ValueError(f"Theta must have {self.p} columns, got shape {Theta.shape}")
        finite = np.all(np.isfinite(Theta), axis=1)
        Tc = np.clip(np.where(np.isfinite(Theta), Theta, 0.0), self.theta_min, self.theta_max)
        status = np.where(np.any(Tc != Theta, axis=1), STATUS_CLAMPED, 0)
        law = self.walk(Tc)
        status = status | np.where(self.feasible(Tc), 0, STATUS_FALLBACK)
        U = np.einsum("nij,nj->ni", self.K[law], Tc) + self.k[law]
        U = np.clip(U, self.u_min, self.u_max)
        U[~finite] = self.u_safe
        law = np.where(finite, law, NO_LAW)
        status = np.where(finite, status, STATUS_FALLBACK | STATUS_MEAS_NAN)
        return U, law.astype(np.int64), status.astype(np.int64)

    def f32_tables(self) -> dict:
        """The float32 tables exactly as the renderer writes them into C.

        ``plane`` ``[a | b]``, ``feas`` ``[g | h + feas_tol]``, ``law`` ``[K | K c + k]`` per
        law and output, ``law_center`` ``c``; ``±inf`` output bounds become ``±FLT_MAX``.
        """
        fmax = float(np.finfo(np.float32).max)

        def f(a):
            a = np.asarray(a, float)
            a = np.where(np.isinf(a), np.sign(a) * fmax, a)
            if np.any(np.abs(a) > fmax):
                raise ValueError("a table value overflows float32")
            return a.astype(np.float32)

        feas = self.feas.copy()
        feas[:, -1] += self.feas_tol
        kc = np.einsum("lij,lj->li", self.K, self.law_center) + self.k
        return dict(theta_min=f(self.theta_min), theta_max=f(self.theta_max), u_min=f(self.u_min),
                    u_max=f(self.u_max), u_safe=f(self.u_safe), plane=f(self.planes), feas=f(feas),
                    law=f(np.concatenate([self.K, kc[:, :, None]], axis=2)),
                    law_center=f(self.law_center))

    def evaluate_batch_f32(self, Theta):
        """Bit-exact model of ``empc_law_eval_f32`` on the :meth:`f32_tables` (IEEE float32,
        products and sums rounded one at a time in index order, as C99 computes them with
        ``FLT_EVAL_METHOD == 0`` and no contraction). Returns ``(U float32, law, status)``."""
        Theta = np.atleast_2d(np.asarray(Theta, float))
        if Theta.shape[1] != self.p:
            raise ValueError(f"Theta must have {self.p} columns, got shape {Theta.shape}")
        T = self.f32_tables()
        p, nu = self.p, self.n_u
        with np.errstate(over="ignore", invalid="ignore"):
            X = Theta.astype(np.float32)
        N = X.shape[0]
        finite = np.all(np.isfinite(X), axis=1)
        X = np.where(np.isfinite(X), X, np.float32(0))
        Xc = np.where(X < T["theta_min"], T["theta_min"], np.where(X > T["theta_max"], T["theta_max"], X))
        status = np.where(np.any(Xc != X, axis=1), STATUS_CLAMPED, 0).astype(np.int64)

        def dot(rows, x):
            # from the first product on, as the C does (no 0 + first product)
            if p == 0:
                return np.zeros(x.shape[0], np.float32)
            acc = rows[:, 0] * x[:, 0]
            for j in range(1, p):
                acc = acc + rows[:, j] * x[:, j]
            return acc

        node = np.zeros(N, dtype=np.int64)
        while True:
            jump = self.node_jump[node]
            inner = jump > 0
            if not inner.any():
                break
            ni = node[inner]
            P = T["plane"][self.node_index[ni]]
            left = dot(P, Xc[inner]) <= P[:, p]
            node[inner] = ni + jump[inner] + np.where(left, 0, 1)
        law = self.node_index[node]
        ok = np.ones(N, dtype=bool)
        for row in T["feas"]:
            ok &= dot(np.broadcast_to(row, (N, p + 1)), Xc) <= row[p]
        status |= np.where(ok, 0, STATUS_FALLBACK)
        D = Xc - T["law_center"][law]
        U = np.empty((N, nu), np.float32)
        for i in range(nu):
            R = T["law"][law, i]
            v = dot(R, D) + R[:, p]
            U[:, i] = np.where(v < T["u_min"][i], T["u_min"][i], np.where(v > T["u_max"][i], T["u_max"][i], v))
        U[~finite] = T["u_safe"]
        law = np.where(finite, law, NO_LAW)
        status = np.where(finite, status, STATUS_FALLBACK | STATUS_MEAS_NAN)
        return U, law.astype(np.int64), status.astype(np.int64)

    def evaluate(self, theta):
        """One parameter: ``(u, law, status)``."""
        U, law, st = self.evaluate_batch(np.asarray(theta, float).reshape(1, -1))
        return U[0], int(law[0]), int(st[0])


def _canonical(a, b, tol=1e-12):
    nz = np.flatnonzero(np.abs(a) > tol)
    if nz.size and a[nz[0]] < 0:
        return -a, -b, -1
    return a, b, 1


class _Planes:
    """De-duplicated hyperplanes (normalised coordinates)."""

    def __init__(self, p, tol):
        self.rows = np.zeros((0, p + 1))
        self.tol = tol

    def add(self, a, b):
        a, b, sgn = _canonical(a, b)
        row = np.append(a, b)
        if self.rows.shape[0]:
            d = np.abs(self.rows - row).max(axis=1)
            j = int(np.argmin(d))
            if d[j] <= self.tol:
                return j, sgn
        self.rows = np.vstack([self.rows, row])
        return self.rows.shape[0] - 1, sgn


def _is_box_row(a, b, tol=1e-9):
    j = int(np.argmax(np.abs(a)))
    return abs(abs(a[j]) - 1.0) <= tol and abs(b - 1.0) <= tol and np.abs(np.delete(a, j)).max(initial=0) <= tol


def build_tree(pwa: PiecewiseAffineLaw, *, u_safe=None, budget: Budget | None = None,
               tol_vertex: float = 1e-9, tol_radius: float = 1e-9, tol_plane: float = 1e-9,
               feas_tol: float = 1e-6, feasibility: bool = True) -> LawTree:
    """Build the point-location tree of ``pwa`` (see the module docstring).

    Parameters
    ----------
    pwa : PiecewiseAffineLaw
        Normally the output of :func:`empc.explicit.simplify`.
    u_safe : array_like, optional
        Output for a non-finite parameter; default ``sat(0)``.
    budget : Budget, optional
        ``max_depth`` is checked while building (and ``max_regions``, ``max_laws``);
        ``max_bytes`` is checked on ``stats.bytes_f32`` here — the Q31 renderer checks
        ``bytes_q31`` itself.
    tol_vertex, tol_radius, tol_plane : float
        Vertex classification slack, smallest Chebyshev radius of a cell piece that counts,
        and hyperplane de-duplication tolerance (normalised units).
    feas_tol : float
        Tolerance of the runtime feasibility check (normalised units).
    feasibility : bool
        Store the facets of the feasible set and flag infeasible parameters
        (``FALLBACK``). Costs ``n_feas · p`` multiply-adds a sample, which can exceed the
        tree walk when the feasible set has many facets (chain of masses: 156 rows against
        depth 25); ``False`` drops the check (infeasible parameters then get the law of their
        tree cell without a flag).

    Raises
    ------
    BudgetExceededError
        A budget is exceeded, or an index does not fit ``uint16``.
    """
    if not isinstance(pwa, PiecewiseAffineLaw):
        raise ValueError(f"pwa must be a PiecewiseAffineLaw, got {type(pwa).__name__}")
    budget = budget or Budget()
    budget.check("max_regions", pwa.n_regions)
    budget.check("max_laws", pwa.n_laws)
    for name, tol in (("tol_vertex", tol_vertex), ("tol_radius", tol_radius),
                      ("tol_plane", tol_plane), ("feas_tol", feas_tol)):
        if not (tol >= 0 and np.isfinite(tol)):
            raise ValueError(f"{name} must be a finite non-negative number, got {tol!r}")
    p, nu, R = pwa.p, pwa.n_u, pwa.n_regions
    if u_safe is None:
        u_safe = np.clip(np.zeros(nu), pwa.u_min, pwa.u_max)
    u_safe = np.asarray(u_safe, float).ravel()
    if u_safe.shape != (nu,) or not np.all(np.isfinite(u_safe)):
        raise ValueError(f"u_safe must be a finite ({nu},) array, got {u_safe!r}")
    if pwa.n_laws > UINT16_MAX:
        raise BudgetExceededError(f"n_laws = {pwa.n_laws} does not fit the uint16 law index")
    c, s = box_map(pwa.theta_min, pwa.theta_max)
    Bx, bx = box_rows(p)
    regions = []
    planes = _Planes(p, tol_plane)
    facets = []
    for Ei, ei, ci in zip(pwa.E, pwa.e, pwa.center):
        Et, et = to_t(Ei, ei, c, s)
        Et, et = np.vstack([Et, Bx]), np.concatenate([et, bx])
        regions.append((Et, et, (ci - c) / s))
        f = []
        for a, b in zip(Et, et):
            if np.linalg.norm(a) == 0 or _is_box_row(a, b):
                continue
            f.append(planes.add(a, b))
        facets.append(f)
    Pt = planes.rows
    H = Pt.shape[0]
    # classification: -1 left (a t <= b), +1 right, 0 straddling / unknown
    cls = np.zeros((R, H), dtype=np.int8)
    lo = np.full((pwa.n_laws, p), np.inf)
    hi = np.full((pwa.n_laws, p), -np.inf)
    for i, (Et, et, ct) in enumerate(regions):
        V = vertices(Et, et, ct)
        Vb = ct[None, :] if V is None else V
        l = pwa.region_law[i]
        lo[l] = np.minimum(lo[l], Vb.min(axis=0))
        hi[l] = np.maximum(hi[l], Vb.max(axis=0))
        if V is not None and H:
            vals = V @ Pt[:, :-1].T - Pt[:, -1]
            cls[i] = np.where(vals.max(axis=0) <= tol_vertex, -1,
                              np.where(vals.min(axis=0) >= -tol_vertex, 1, 0))
        for h, sgn in facets[i]:
            cls[i, h] = -1 if sgn > 0 else 1   # the region lies on the side a_row t <= b_row
    onehot = np.zeros((R, pwa.n_laws), dtype=np.int32)
    onehot[np.arange(R), pwa.region_law] = 1

    # feasible-set facets: Θ_f is convex, so a region facet is a facet of Θ_f exactly when
    # every region lies on its inner side (a supporting hyperplane of the union)
    feas_rows = []
    seen = set()
    for i in range(R if feasibility else 0):
        for h, sgn in facets[i]:
            inner = -1 if sgn > 0 else 1
            if (h, sgn) in seen or not np.all(cls[:, h] == inner):
                continue
            seen.add((h, sgn))
            feas_rows.append(sgn * Pt[h])
    feas_t = np.array(feas_rows).reshape(-1, p + 1)

    # breadth-first construction
    nodes_index = [0]
    nodes_jump = [0]
    queue = deque([(0, [], np.arange(R), 0, None)])  # node id, path [(h, side)], S, depth, fallback
    depth_max = 0
    n_leaves = 0
    while queue:
        nid, path, S, depth, fb = queue.popleft()
        depth_max = max(depth_max, depth)
        if budget.max_depth is not None and depth > budget.max_depth:
            raise BudgetExceededError(f"budget max_depth = {budget.max_depth} exceeded: the tree "
                                      f"needs depth > {budget.max_depth} (node {nid}, {len(S)} regions)")
        laws_S = np.unique(pwa.region_law[S]) if S.size else np.array([fb])
        if laws_S.size == 1:
            nodes_index[nid] = int(laws_S[0])
            nodes_jump[nid] = 0
            n_leaves += 1
            continue
        cellA, cellb = _cell(Pt, path, Bx, bx)
        used = {h for h, _ in path}
        sub = cls[S]
        li, ri = sub <= 0, sub >= 0
        nSL, nSR = li.sum(axis=0), ri.sum(axis=0)
        useless = (nSL == S.size) & (nSR == S.size)
        strad = (sub == 0).sum(axis=0)
        big = np.maximum(nSL, nSR)
        order = np.lexsort((strad, big, useless))
        # law counts only break ties among the best candidates (they cost |S|·H·L)
        top = order[:64]
        O = onehot[S]
        nl = ((li[:, top].T.astype(np.int32) @ O) > 0).sum(axis=1)
        nr = ((ri[:, top].T.astype(np.int32) @ O) > 0).sum(axis=1)
        top = top[np.lexsort((nl + nr, np.maximum(nl, nr), strad[top], big[top], useless[top]))]
        order = np.concatenate([top, order[64:]])
        # regions of S (whose interiors meet the cell) strictly on both sides: h cuts the cell
        sure_cut = (sub < 0).any(axis=0) & (sub > 0).any(axis=0)
        chosen = None
        for h in order:
            if h in used:
                continue
            a, b = Pt[h, :-1], Pt[h, -1]
            if not (sure_cut[h]):
                _, rl = ball(np.vstack([cellA, a]), np.append(cellb, b))
                if not rl > tol_radius:
                    continue
                _, rr = ball(np.vstack([cellA, -a]), np.append(cellb, -b))
                if not rr > tol_radius:
                    continue
            L_, R_ = [], []
            for i in S:
                ci_ = cls[i, h]
                if ci_ < 0:
                    L_.append(i)
                elif ci_ > 0:
                    R_.append(i)
                else:
                    Et, et, _ = regions[i]
                    inl = ball(np.vstack([Et, cellA, a]), np.concatenate([et, cellb, [b]]))[1] > tol_radius
                    inr = ball(np.vstack([Et, cellA, -a]), np.concatenate([et, cellb, [-b]]))[1] > tol_radius
                    if inl or not inr:
                        L_.append(i)
                    if inr or not inl:
                        R_.append(i)
            if len(L_) == S.size and len(R_) == S.size:
                continue
            chosen = (int(h), np.array(L_, dtype=np.intp), np.array(R_, dtype=np.intp))
            break
        if chosen is None:
            raise ValueError(_no_split_message(pwa, regions, S, cellA, cellb, tol_radius))
        h, SL, SR = chosen
        first = len(nodes_index)
        if first + 2 > UINT16_MAX + 1:
            raise BudgetExceededError(f"the tree needs more than {UINT16_MAX + 1} nodes (uint16 index)")
        nodes_index[nid] = h
        nodes_jump[nid] = first - nid
        if first - nid > UINT16_MAX:
            raise BudgetExceededError(f"node jump {first - nid} does not fit uint16")
        nodes_index += [0, 0]
        nodes_jump += [0, 0]
        for side, Sc, cid in ((-1, SL, first), (1, SR, first + 1)):
            cpath = path + [(h, side)]
            cfb = None
            if Sc.size == 0:
                cfb = _nearest_law(pwa, regions, S, Pt, cpath, Bx, bx)
            queue.append((cid, cpath, Sc, depth + 1, cfb))

    # compact the planes actually used, in first-use order
    node_index = np.array(nodes_index, dtype=np.int64)
    node_jump = np.array(nodes_jump, dtype=np.int64)
    inner = node_jump > 0
    used_planes = []
    remap = {}
    for h in node_index[inner]:
        if int(h) not in remap:
            remap[int(h)] = len(used_planes)
            used_planes.append(int(h))
    node_index[inner] = [remap[int(h)] for h in node_index[inner]]
    Pu = Pt[used_planes] if used_planes else np.zeros((0, p + 1))
    a_th, b_th = to_theta(Pu[:, :-1], Pu[:, -1], c, s)
    g_th, h_th = to_theta(feas_t[:, :-1], feas_t[:, -1], c, s)
    if max(len(used_planes), feas_t.shape[0]) > UINT16_MAX:
        raise BudgetExceededError("more than 65535 hyperplanes or feasibility rows (uint16 count)")
    law_center = c + s * np.where(np.isfinite(lo), (lo + hi) / 2.0, 0.0)
    # canonical tables (empc.canonical): rows rounded at 2^-28 of their scale over the box,
    # the (arbitrary) law centres to 2^-16 of the box: the same bytes on every BLAS kernel
    a_th, b_th, g_th, h_th, K, k, law_center = _canonical_tables(
        pwa, a_th, b_th, g_th, h_th, law_center, s * (hi - lo) / 2.0)
    stats = TreeStats.compute(p, nu, R, pwa.n_laws, depth_max, len(nodes_index), n_leaves,
                              len(used_planes), feas_t.shape[0])
    budget.check("max_bytes", stats.bytes_f32)
    return LawTree(theta_min=pwa.theta_min, theta_max=pwa.theta_max,
                   planes=np.hstack([a_th, b_th[:, None]]), node_index=node_index,
                   node_jump=node_jump, K=K, k=k, law_center=law_center,
                   feas=np.hstack([g_th, h_th[:, None]]), feas_tol=float(feas_tol),
                   u_min=pwa.u_min, u_max=pwa.u_max, u_safe=u_safe, stats=stats, pwa=pwa)


def _canonical_tables(pwa, a_th, b_th, g_th, h_th, law_center, half_width):
    """The tree's tables made canonical (:func:`empc.canonical.canonical_rows`).

    Each row of ``a·θ - b`` and ``g·θ - h`` keeps its terms to 2^-28 of the row's scale over
    the box ``|θ_j| <= r_j`` (the C evaluates them so). The laws are evaluated centred,
    ``K (θ - c) + (K c + k)``, so their rows are rounded in that form with the half-widths
    ``w_j`` of the law's regions as the scales (``k`` is then ``(K c + k) - K c``). The law
    centres are rounded first, to 2^-16 of the box widths (any centre near the regions will do).
    """
    from ..canonical import canonical_center, canonical_rows

    lo, hi = np.asarray(pwa.theta_min, float), np.asarray(pwa.theta_max, float)
    r = np.maximum(np.abs(lo), np.abs(hi))
    r = np.where(np.isfinite(r) & (r > 0), r, 1.0)
    a_th, b_th = canonical_rows(a_th, r, b_th) if a_th.size else (a_th, b_th)
    g_th, h_th = canonical_rows(g_th, r, h_th) if g_th.size else (g_th, h_th)
    centre = canonical_center(law_center, lo, hi)
    K, k = np.array(pwa.K, float), np.array(pwa.k, float)
    for l in range(K.shape[0]):
        w = np.where(np.isfinite(half_width[l]) & (half_width[l] > 0), half_width[l], r)
        kc = np.einsum("ij,j->i", K[l], centre[l]) + k[l]
        K[l], kc = canonical_rows(K[l], w, kc)
        k[l] = kc - np.einsum("ij,j->i", K[l], centre[l])
    return a_th, b_th, g_th, h_th, K, k, centre


def _cell(Pt, path, Bx, bx):
    if not path:
        return Bx, bx
    A = np.array([side * -Pt[h, :-1] for h, side in path])
    b = np.array([side * -Pt[h, -1] for h, side in path])
    # side -1 means a t <= b (row +a), side +1 means a t >= b (row -a)
    return np.vstack([Bx, A]), np.concatenate([bx, b])


def _nearest_law(pwa, regions, S, Pt, path, Bx, bx):
    """Law of the region of ``S`` least violated at the Chebyshev centre of the cell."""
    A, b = _cell(Pt, path, Bx, bx)
    ctr, _ = ball(A, b)
    if ctr is None:
        ctr = np.zeros(Bx.shape[1])
    viol = [float((regions[i][0] @ ctr - regions[i][1]).max()) for i in S]
    return int(pwa.region_law[S[int(np.argmin(viol))]])


def _no_split_message(pwa, regions, S, cellA, cellb, tol_radius):
    """Explain why a node cannot be split: normally two regions overlap with different laws."""
    for x in range(S.size):
        for y in range(x + 1, S.size):
            i, j = int(S[x]), int(S[y])
            if pwa.region_law[i] == pwa.region_law[j]:
                continue
            A = np.vstack([regions[i][0], regions[j][0], cellA])
            b = np.concatenate([regions[i][1], regions[j][1], cellb])
            _, r = ball(A, b)
            if r > tol_radius:
                return (f"pwa: regions {i} and {j} overlap (a ball of radius {r:.3g} in normalised "
                        f"units lies in both) but carry different laws {pwa.region_law[i]} and "
                        f"{pwa.region_law[j]}: the mpQP solution is inconsistent "
                        f"(empc.mpqp.verify reports such overlaps)")
    return (f"pwa: no hyperplane splits a tree cell holding regions {S.tolist()} with laws "
            f"{np.unique(pwa.region_law[S]).tolist()}; the partition is degenerate")
