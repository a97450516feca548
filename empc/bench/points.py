"""Parameters at which the laws are driven directly: tree leaves and critical-region centres."""

from __future__ import annotations

import numpy as np

from .tools import BenchError

__all__ = ["MAX_REGION_CENTRES", "leaf_paths", "deepest_thetas", "region_centres"]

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
    from scipy.optimize import linprog

    lo, hi = np.asarray(tree.theta_min, float), np.asarray(tree.theta_max, float)
    p = lo.size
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
        # scaled coordinates s = (θ - lo) / span in [0, 1]; variables [s, r], maximise r
        A, b = [], []
        for h, left in path:
            a, c = tree.planes[h, :-1] * span, tree.planes[h, -1] - tree.planes[h, :-1] @ lo
            sgn = 1.0 if left else -1.0
            A.append(np.append(sgn * a, np.linalg.norm(a)))
            b.append(sgn * c)
        for j in range(p):
            e = np.zeros(p + 1)
            e[j], e[p] = 1.0, 1.0
            A.append(e.copy())
            b.append(1.0)
            e[j] = -1.0
            A.append(e)
            b.append(0.0)
        res = linprog(np.append(np.zeros(p), -1.0), A_ub=np.array(A), b_ub=np.array(b),
                      bounds=[(None, None)] * p + [(0, 1)], method="highs")
        if res.status != 0 or res.x[-1] < 1e-6:
            continue
        th = (lo + span * res.x[:p]).astype(np.float32)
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


