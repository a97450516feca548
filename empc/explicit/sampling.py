"""Test points for explicit laws: inside every region and on the facets between regions.

Uniform sampling of the box rarely hits a small region, and never a facet; the oracle tests
of the tree and the generated C use these instead.
"""

from __future__ import annotations

import numpy as np

from ..mpqp.lp import chebyshev
from .geometry import box_map, to_t, vertices
from .simplify import PiecewiseAffineLaw

__all__ = ["region_samples", "facet_samples"]


def region_samples(pwa: PiecewiseAffineLaw, per_region: int, seed: int = 0) -> np.ndarray:
    """``per_region`` points in every region: random convex combinations (Dirichlet
    weights) of its vertices, so strictly inside for any dimension.

    Regions whose vertices cannot be enumerated contribute their interior point ``center``.
    """
    if int(per_region) != per_region or per_region < 1:
        raise ValueError(f"per_region must be a positive integer, got {per_region!r}")
    rng = np.random.default_rng(seed)
    c, s = box_map(pwa.theta_min, pwa.theta_max)
    out = []
    for Ei, ei, ci in zip(pwa.E, pwa.e, pwa.center):
        Et, et = to_t(Ei, ei, c, s)
        V = vertices(Et, et, (ci - c) / s)
        if V is None:
            out.append(ci[None, :])
            continue
        W = rng.dirichlet(np.ones(V.shape[0]), int(per_region))
        out.append(c + s * (W @ V))
    return np.vstack(out)


def facet_samples(pwa: PiecewiseAffineLaw, per_facet: int, seed: int = 0,
                  min_radius: float = 1e-6) -> np.ndarray:
    """``per_facet`` points on every region facet that is not a box facet: the facet's
    Chebyshev centre (within its hyperplane) plus a random in-plane offset of half the
    facet radius. Facets whose radius is below ``min_radius`` (normalised units) are skipped.
    """
    if int(per_facet) != per_facet or per_facet < 1:
        raise ValueError(f"per_facet must be a positive integer, got {per_facet!r}")
    rng = np.random.default_rng(seed)
    c, s = box_map(pwa.theta_min, pwa.theta_max)
    pts = []
    for Ei, ei in zip(pwa.E, pwa.e):
        Et, et = to_t(Ei, ei, c, s)
        for j in range(Et.shape[0]):
            if np.linalg.norm(Et[j]) == 0:
                continue
            keep = np.arange(Et.shape[0]) != j
            ctr, r = chebyshev(np.ascontiguousarray(Et[keep]), np.ascontiguousarray(et[keep]),
                               eq_row=Et[j], eq_rhs=float(et[j]), rmax=2.0)
            if ctr is None or not r > min_radius or np.any(np.abs(ctr) >= 1 - 1e-9):
                continue
            for _ in range(int(per_facet)):
                d = rng.standard_normal(ctr.size)
                d -= (d @ Et[j]) * Et[j]
                pt = ctr + 0.5 * r * d / max(np.linalg.norm(d), 1e-300)
                pts.append(c + s * pt)
    return np.array(pts).reshape(-1, pwa.p)
