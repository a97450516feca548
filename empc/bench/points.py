"""Parameters at which the laws are driven directly: tree leaves and critical-region centres."""

from __future__ import annotations

import numpy as np

from .tools import BenchError

__all__ = ["MAX_REGION_CENTRES", "leaf_paths", "leaf_of", "leaf_points", "clamp_pairs", "deepest_thetas", "region_centres"]

#: at most this many critical-region centres are driven per phase (evenly spread over the
#: solver's region order) so a large partition does not make the qemu run long
MAX_REGION_CENTRES = 1000


def leaf_paths(tree) -> list[tuple[int, list[tuple[int, bool]]]]:
    """Every leaf of ``tree`` as ``(node, [(plane, went_left), ...])`` from the root."""
    out, stack = [], [(0, [])]
    while stack:
        node, path = stack.pop()
        jump = int(tree.node_jump[node])
        if jump == 0:
            out.append((node, path))
            continue
        h = int(tree.node_index[node])
        stack.append((node + jump, path + [(h, True)]))
        stack.append((node + jump + 1, path + [(h, False)]))
    return out


def deepest_thetas(tree, k: int, recorded: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    r"""Parameters that reach the ``k`` deepest leaves of ``tree`` (as float32, as the C sees them).

    For each leaf, deepest first, an LP finds the Chebyshev centre of its cell — the box
    intersected with the half-spaces along its path (left: :math:`a^\top\theta \le b`,
    right: :math:`a^\top\theta > b`); leaves whose cell is empty or thinner than float32
    resolution are skipped, and every kept point is checked with ``tree.depth_of``. Rows
    of ``recorded`` are added as candidates too. Returns ``(theta (k, p), depth (k,))``.
    """
    lo, hi = np.asarray(tree.theta_min, float), np.asarray(tree.theta_max, float)
    span = np.maximum(hi - lo, 1e-12)
    leaves = sorted(leaf_paths(tree), key=lambda lp: -len(lp[1]))
    thetas, depths = [], []
    for node, path in leaves:
        if len(thetas) >= k:
            break
        if not path:
            thetas.append(((lo + hi) / 2).astype(np.float32))
            depths.append(0)
            continue
        sg = np.array([1.0 if left else -1.0 for _, left in path])
        rows = [h for h, _ in path]
        c, r = _cheb(sg[:, None] * tree.planes[rows, :-1], sg * tree.planes[rows, -1], lo, span)
        if c is None or r < 1e-6:
            continue
        th = c.astype(np.float32)
        d = int(tree.depth_of(th.astype(float))[0])
        if d == len(path):
            thetas.append(th)
            depths.append(d)
    if recorded is not None and recorded.size:
        rec = np.clip(recorded.astype(float), lo, hi).astype(np.float32)
        dr = tree.depth_of(rec.astype(float))
        i = int(np.argmax(dr))
        thetas.append(rec[i])
        depths.append(int(dr[i]))
    if not thetas:
        raise BenchError("worst-case path: no leaf of the tree has a non-empty cell")
    return np.array(thetas, np.float32), np.array(depths, int)


def region_centres(design, limit: int | None = None) -> np.ndarray:
    r"""Chebyshev centre of every critical region of ``design.solution`` (physical θ, float32).

    The solver stores each region's centre (``CriticalRegion.center``, scaled θ) and radius;
    the centre times ``theta_scale`` is the physical θ. Every region's optimal active set is
    then exercised once: an online active-set solver's work grows with the active set, so
    these points probe its worst case as the deepest leaves probe the tree's. Regions with a
    radius of at most 1e-9 (normalised units) are skipped; with ``limit``, at most that many
    regions, evenly spread over the solver's order.
    """
    regs = list(design.solution.regions)
    if limit is not None and len(regs) > limit:
        regs = [regs[i] for i in np.linspace(0, len(regs) - 1, limit).astype(int)]
    out = [np.asarray(r.center, float) * design.cmpc.theta_scale for r in regs if r.radius > 1e-9]
    return np.array(out, np.float32).reshape(-1, len(design.cmpc.theta_names))




def leaf_of(tree, theta: np.ndarray) -> np.ndarray:
    """Tree node (leaf) the walk ends at for each row of (clamped, finite) ``theta``."""
    return tree.leaf_of(theta)


def clear_of_planes(tree, theta: np.ndarray, path) -> bool:
    r"""True when float32 arithmetic cannot move ``theta`` across a plane of ``path``.

    The C evaluates :math:`a^\top\theta` in float32 from float32 coefficients: with unit
    roundoff :math:`u = 2^{-24}` its error is at most :math:`(p+1)u\sum_j|a_j\theta_j| + u|b|`
    to first order (recursive summation :math:`\gamma_p`, plus the rounding of :math:`a` and
    :math:`b`); the point must be farther than twice that from every plane.
    """
    th = np.asarray(theta, float)
    u = float(np.finfo(np.float32).eps) / 2
    k = 2.0 * (th.size + 1) * u
    for h, _ in path:
        a, b = tree.planes[h, :-1], tree.planes[h, -1]
        if abs(a @ th - b) <= k * np.abs(a * th).sum() + 2.0 * u * abs(b):
            return False
    return True


def _cheb(A_rows, b_rows, lo, span):
    """Chebyshev centre of ``{θ in box : A θ <= b}`` in scaled coordinates; ``(θ, radius)``."""
    from scipy.optimize import linprog

    p = lo.size
    A = np.asarray(A_rows, float).reshape(-1, p)
    b = np.asarray(b_rows, float).reshape(-1)
    As = A * span
    bs = b - A @ lo
    nrm = np.linalg.norm(As, axis=1)
    rows = [np.hstack([As, nrm[:, None]])] if A.shape[0] else []
    eye = np.eye(p)
    rows += [np.hstack([eye, np.ones((p, 1))]), np.hstack([-eye, np.ones((p, 1))])]
    rhs = np.concatenate([bs, np.ones(p), np.zeros(p)]) if A.shape[0] else np.concatenate([np.ones(p), np.zeros(p)])
    res = linprog(np.append(np.zeros(p), -1.0), A_ub=np.vstack(rows), b_ub=rhs,
                  bounds=[(None, None)] * p + [(0, 1)], method="highs")
    if res.status != 0:
        return None, -1.0
    return lo + span * res.x[:p], float(res.x[-1])


def leaf_points(tree, min_radius: float = 1e-6, limit: int | None = None,
                good_radius: float = 1e-3) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    r"""One parameter per leaf of ``tree`` that drives the longest path through that leaf.

    For leaf :math:`\ell` with cell :math:`C_\ell` (the box cut by the half-spaces along its
    path) and law :math:`l`, the point is the Chebyshev centre of :math:`R_i\cap C_\ell` over
    the regions :math:`R_i=\{E_i\theta\le e_i\}` of ``tree.pwa`` that carry law :math:`l`,
    the one with the largest ball (scaled coordinates :math:`(\theta-\theta_{min})/span`). Such
    a point is feasible, so the runtime checks every feasibility row (the longest check);
    it is kept only if its float32 rounding walks to :math:`\ell`, passes the tree's
    feasibility check and lies clear of every plane on the path by the float32 error bound of
    the plane's terms (:func:`clear_of_planes`: the C's float32 walk goes the same
    way). A leaf with no such point (a sliver thinner than float32 resolution) is not driven. A leaf whose cell meets no region with a ball of ``min_radius``
    (an entirely infeasible cell) is driven at the Chebyshev centre of its cell instead
    (the FALLBACK path). A region's stored interior point (``pwa.center``) that falls in the
    leaf is taken without an LP; the LPs stop at the first ball of radius ``good_radius``.
    Leaves are taken deepest first; with ``limit``, only that many. Returns
    ``(theta (L, p) float32, node (L,), depth (L,), feasible (L,))``.
    """
    lo, hi = np.asarray(tree.theta_min, float), np.asarray(tree.theta_max, float)
    span = np.maximum(hi - lo, 1e-12)
    pwa = tree.pwa
    by_law: dict[int, list[int]] = {}
    for i, law in enumerate(np.asarray(pwa.region_law).tolist()):
        by_law.setdefault(int(law), []).append(i)
    centres = np.asarray(pwa.center, float).reshape(-1, lo.size)
    c32 = centres.astype(np.float32).astype(float)
    c_leaf = leaf_of(tree, c32) if centres.size else np.zeros(0, int)
    c_ok = (tree.feasible(c32) & np.all((c32 >= lo) & (c32 <= hi), axis=1)) if centres.size else np.zeros(0, bool)
    c_ok &= np.asarray(pwa.region_law) == tree.node_index[c_leaf]
    paths = dict(leaf_paths(tree))
    from_centre = {int(n): i for i, n in enumerate(c_leaf.tolist())
                   if c_ok[i] and clear_of_planes(tree, c32[i], paths[int(n)])}
    out_th, out_node, out_depth, out_feas = [], [], [], []
    for node, path in sorted(leaf_paths(tree), key=lambda lp: -len(lp[1])):
        if limit is not None and len(out_th) >= limit:
            break
        law = int(tree.node_index[node])
        if node in from_centre:
            out_th.append(c32[from_centre[node]].astype(np.float32))
            out_node.append(node)
            out_depth.append(len(path))
            out_feas.append(True)
            continue
        A = [(1.0 if left else -1.0) * tree.planes[h, :-1] for h, left in path]
        b = [(1.0 if left else -1.0) * tree.planes[h, -1] for h, left in path]
        best, best_r = None, min_radius
        for i in by_law.get(law, []):
            th, r = _cheb([*A, *np.asarray(pwa.E[i])], [*b, *np.asarray(pwa.e[i])], lo, span)
            if th is not None and r > best_r:
                cand = th.astype(np.float32)
                if leaf_of(tree, cand.astype(float))[0] == node and tree.feasible(cand.astype(float))[0] \
                        and clear_of_planes(tree, cand, path):
                    best, best_r = cand, r
                    if r >= good_radius:
                        break
        feasible = best is not None
        if not feasible:
            th, r = _cheb(A, b, lo, span) if path else ((lo + hi) / 2, 1.0)
            if th is None or r <= 0:
                continue
            best = np.asarray(th).astype(np.float32)
            if leaf_of(tree, best.astype(float))[0] != node or not clear_of_planes(tree, best, path):
                continue
        out_th.append(best)
        out_node.append(node)
        out_depth.append(len(path))
        out_feas.append(feasible)
    if not out_th:
        raise BenchError("leaf points: no leaf of the tree could be reached")
    return (np.array(out_th, np.float32).reshape(-1, lo.size), np.array(out_node, int),
            np.array(out_depth, int), np.array(out_feas, bool))


def clamp_pairs(tree, delta: float = 0.05) -> np.ndarray:
    r"""Parameters that measure the clamp's cost per coordinate: ``(4 p, p)`` float32.

    Rows come in pairs per coordinate :math:`j` and side: :math:`\theta^{in}` on the box face
    (coordinate :math:`j` at the float32 bound the C compares with, the others near the box
    centre, moved off it in steps of 1 % of the span until the point is clear of float32
    rounding on its path, :func:`clear_of_planes`) and :math:`\theta^{out}`, the same with
    coordinate :math:`j` ``delta`` spans past the face. The runtime clamps
    :math:`\theta^{out}` to :math:`\theta^{in}` exactly and then takes the same path, so the
    difference of their counts is the clamp's cost for one coordinate on that side; order:
    for each j, (low in, low out, high in, high out).
    """
    lo = np.asarray(tree.theta_min, float)
    hi = np.asarray(tree.theta_max, float)
    lo32, hi32 = lo.astype(np.float32), hi.astype(np.float32)
    paths = dict(leaf_paths(tree))
    rows = []
    for j in range(lo.size):
        for bound, sgn in ((lo32[j], -1.0), (hi32[j], 1.0)):
            for step in range(50):
                a = ((lo + hi) / 2 + 0.01 * step * (hi - lo) * (1 if step % 2 else -1)).astype(np.float32)
                a = np.clip(a, lo32, hi32)
                a[j] = bound
                node = int(leaf_of(tree, a.astype(float))[0])
                if clear_of_planes(tree, a, paths[node]):
                    break
            else:
                raise BenchError(f"clamp pairs: no point on face {j} clear of float32 rounding")
            b = a.copy()
            b[j] = np.float32(float(bound) + sgn * delta * (hi[j] - lo[j]))
            rows += [a, b]
    return np.array(rows, np.float32)
