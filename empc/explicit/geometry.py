"""Polyhedral helpers for the explicit law: normalised coordinates, vertices, Chebyshev balls.

All construction work happens in the normalised parameter :math:`t = (\\theta - c) \\oslash s`
(the box :math:`[\\theta_{\\min}, \\theta_{\\max}]` mapped to :math:`[-1, 1]^p`, with
:math:`c` the box centre and :math:`s` its half-width), where the rows of every half-space
description are scaled to unit Euclidean norm, so :math:`a^\\top t - b` is a signed
distance in those units.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import HalfspaceIntersection

from ..mpqp.lp import chebyshev

__all__ = ["box_map", "to_t", "to_theta", "vertices", "ball", "box_rows"]


def box_map(theta_min, theta_max):
    """Centre ``c`` and half-width ``s`` of the box (``θ = c + s ⊙ t``)."""
    lo = np.asarray(theta_min, float)
    hi = np.asarray(theta_max, float)
    return (hi + lo) / 2.0, (hi - lo) / 2.0


def to_t(E, e, c, s):
    """Map ``{θ : E θ <= e}`` to ``{t : E_t t <= e_t}`` with unit-norm rows.

    ``E θ = E (c + s ⊙ t)`` so ``E_t = E diag(s)``, ``e_t = e - E c``; each row is then
    divided by its norm (zero rows are kept as they are).
    """
    E = np.atleast_2d(np.asarray(E, float))
    e = np.asarray(e, float).ravel()
    Et = E * s[None, :]
    et = e - E @ c
    n = np.linalg.norm(Et, axis=1)
    n = np.where(n > 0, n, 1.0)
    return Et / n[:, None], et / n


def to_theta(Et, et, c, s):
    """Inverse of :func:`to_t` without renormalising: ``a_θ = a_t ⊘ s``, ``b_θ = b_t + a_θ·c``."""
    Et = np.atleast_2d(np.asarray(Et, float))
    Eth = Et / s[None, :]
    return Eth, np.asarray(et, float) + Eth @ c


def box_rows(p: int):
    """The rows of ``-1 <= t <= 1``."""
    I = np.eye(p)
    return np.vstack([I, -I]), np.ones(2 * p)


def vertices(Et, et, interior):
    """Vertices of ``{t : E_t t <= e_t} ∩ [-1, 1]^p`` (``None`` if qhull fails).

    ``interior`` must be strictly inside. The box rows are always added: a region's own
    description may omit box facets its other rows make redundant only numerically. Duplicate vertices of degenerate polytopes may
    appear; callers only use extremes over them.
    """
    p = Et.shape[1]
    nz = np.linalg.norm(Et, axis=1) > 1e-14   # zero rows (0 <= e) constrain nothing
    Bx, bx = box_rows(p)
    Et, et = np.vstack([Et[nz], Bx]), np.concatenate([et[nz], bx])
    if p == 1:
        lo, hi = -np.inf, np.inf
        for a, b in zip(Et[:, 0], et):
            if a > 0:
                hi = min(hi, b / a)
            elif a < 0:
                lo = max(lo, b / a)
        if not (np.isfinite(lo) and np.isfinite(hi)):
            return None
        return np.array([[lo], [hi]])
    try:
        h = HalfspaceIntersection(np.hstack([Et, -et[:, None]]), np.asarray(interior, float))
    except Exception:  # qhull: degenerate or numerically thin polytope
        return None
    V = h.intersections
    if not np.all(np.isfinite(V)):
        return None
    return V


def ball(Et, et, rmax: float = 2.0):
    """Chebyshev ball ``(centre, radius)`` of ``{t : E_t t <= e_t}`` (unit-norm rows);
    radius ``-inf`` when empty."""
    return chebyshev(np.ascontiguousarray(Et, float), np.ascontiguousarray(et, float), rmax=rmax)
