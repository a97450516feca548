"""Exact elimination of equality constraints (given, or written as opposite row pairs).

The problem :class:`~empc.mpqp.MPQP` may carry ``Aeq z = beq + Beq θ``; a pair of
inequality rows ``a z <= β + bθ`` and ``-a z <= -β - bθ`` (opposite up to a positive
factor, to the tolerances of :data:`PAIR_TOL`) is the same equality written twice.
Both kinds are eliminated before the exploration:

.. math::

    A_{eq} = U S V^\\top,\\quad r = \\operatorname{rank}A_{eq},\\quad
    z = N y + Z_p\\theta + z_0,\\quad N = V_{:, r:},\\quad
    [z_0\\;Z_p] = V_{:, :r} S_r^{-1} U_{:, :r}^\\top [b_{eq}\\;B_{eq}],

so every ``z`` with ``A_eq z = b_eq + B_eq θ`` is ``N y + Z_p θ + z_0`` for one ``y``
(``N`` orthonormal, the null space of ``A_eq``).  The reduced mpQP in ``y`` is

.. math::

    \\min_y \\tfrac12 y^\\top N^\\top H N y + (N^\\top(H z_0 + f) + N^\\top(H Z_p + F)\\theta)^\\top y
    \\quad\\text{s.t.}\\quad A N y \\le (b - A z_0) + (B - A Z_p)\\theta,

which needs ``H`` positive definite only on the null space.  A law ``y = K_r θ + k_r`` maps
back to ``z = (N K_r + Z_p) θ + N k_r + z_0``.  The multipliers of the inequality rows are
those of the reduced problem (the equality rows do not enter the reduced KKT system);
the equalities' own multipliers are not part of the solution.

If the equalities fix ``z`` completely (``r = n``), the reduced problem keeps one dummy
variable with unit cost and no constraint entries (its law is 0), so the inequalities
become constraints on θ alone.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .problem import MPQP

__all__ = ["Reduction", "reduce_equalities", "PAIR_TOL", "RANK_TOL", "LowerDimensionalFeasibleSetError",
           "InfeasibleProblemError"]

#: two inequality rows, each divided by the norm of its ``A`` part, are an equality
#: pair when their ``A`` parts sum to at most this (∞-norm) and their ``[b, B]``
#: parts sum to at most this times ``1 + max|[b, B]|`` of the two
PAIR_TOL = 1e-9
#: singular values of ``Aeq`` below this times the largest count as zero
RANK_TOL = 1e-10


class InfeasibleProblemError(ValueError):
    """The QP is infeasible for every θ in the box."""


class LowerDimensionalFeasibleSetError(InfeasibleProblemError):
    """The set of parameters where the QP is feasible has no interior in the box.

    Raised for implicit equalities on θ (e.g. inconsistent ``Aeq``/``Beq`` rows, or
    inequalities that hold only on a hyperplane of the parameter box); the explicit
    solution would consist of lower-dimensional regions only.  Remove the parameter
    direction the message names (or fix the constraint) and solve again.
    """


@dataclass(frozen=True)
class Reduction:
    """The inequality-only mpQP :func:`empc.mpqp.solve` explores, and the map back.

    Attributes
    ----------
    problem : MPQP
        The reduced problem in ``y`` (``problem is original`` when nothing was eliminated).
    N : (n, n_r) array, Zp : (n, p) array, z0 : (n,) array
        ``z = N y + Zp θ + z0``.
    rows : (m_r,) int array
        Row ``i`` of the reduced ``A`` is row ``rows[i]`` of the original ``A``.
    pairs : tuple of (int, int)
        Original inequality rows taken as one equality (the first carries it).
    n_equalities : int
        Rows of ``Aeq`` plus pairs; ``rank`` their rank.
    """

    problem: MPQP
    N: np.ndarray
    Zp: np.ndarray
    z0: np.ndarray
    rows: np.ndarray
    pairs: tuple
    n_equalities: int
    rank: int

    @property
    def identity(self) -> bool:
        """True when the reduced problem is the original one."""
        return self.n_equalities == 0

    def law(self, K, k):
        """Map a reduced law ``y = K θ + k`` to ``z``: ``(N K + Zp, N k + z0)``."""
        return self.N @ K + self.Zp, self.N @ k + self.z0


def opposite_pairs(A, b, B, tol: float = PAIR_TOL):
    """Pairs ``(i, j)``, ``i < j``, of rows of ``A z <= b + B θ`` that together are one equality.

    Rows are compared after division by ``‖A_i‖``; each row is in at most one pair.
    """
    m = A.shape[0]
    if m < 2:
        return []
    nrm = np.linalg.norm(A, axis=1)
    ok = nrm > 0
    idx = np.flatnonzero(ok)
    if idx.size < 2:
        return []
    Ah = A[idx] / nrm[idx, None]
    Oh = np.column_stack([b[idx], B[idx]]) / nrm[idx, None]
    # candidates: A parts opposite (cosine -1); exact test below
    C = Ah @ Ah.T
    ii, jj = np.nonzero(np.triu(C <= -1 + 1e-12, 1))
    used = set()
    out = []
    for a, c in zip(ii.tolist(), jj.tolist()):
        if a in used or c in used:
            continue
        if np.abs(Ah[a] + Ah[c]).max() > tol:
            continue
        sc = 1.0 + max(np.abs(Oh[a]).max(), np.abs(Oh[c]).max())
        if np.abs(Oh[a] + Oh[c]).max() > tol * sc:
            continue
        used.update((a, c))
        out.append((int(idx[a]), int(idx[c])))
    return out


def reduce_equalities(prob: MPQP) -> Reduction:
    """Eliminate ``prob``'s equalities and opposite inequality pairs (module docstring).

    Raises
    ------
    InfeasibleProblemError
        The equalities contradict each other for every θ.
    LowerDimensionalFeasibleSetError
        They are consistent only on a lower-dimensional set of θ.
    """
    n, p, m = prob.n, prob.p, prob.m
    pairs = opposite_pairs(prob.A, prob.b, prob.B)
    q = prob.meq + len(pairs)
    if q == 0:
        return Reduction(prob, np.eye(n), np.zeros((n, p)), np.zeros(n), np.arange(m, dtype=np.intp), (), 0, n)
    drop = np.zeros(m, bool)
    for i, j in pairs:
        drop[[i, j]] = True
    first = [i for i, _ in pairs]
    Ae = np.vstack([prob.Aeq, prob.A[first]])
    Oe = np.vstack([np.column_stack([prob.beq, prob.Beq]), np.column_stack([prob.b[first], prob.B[first]])])
    # scale each equality row to unit norm (does not change the set)
    rn = np.linalg.norm(Ae, axis=1)
    zero = rn <= 1e-300
    for i in np.flatnonzero(zero):
        lab = f"Aeq row {i}" if i < prob.meq else f"inequality rows {pairs[i - prob.meq]}"
        o = Oe[i]
        if np.abs(o[1:]).max(initial=0.0) > 0:
            raise LowerDimensionalFeasibleSetError(
                f"{lab} has a zero z-part and reads 0 = {o[0]:.6g} + Beq·θ with Beq = {o[1:]}: it holds only on a "
                f"hyperplane of θ, so the feasible parameter set is lower-dimensional")
        if o[0] != 0:
            raise InfeasibleProblemError(f"{lab} has a zero z-part and reads 0 = {o[0]:.6g}: infeasible for every θ")
    Ae, Oe, rn = Ae[~zero], Oe[~zero], rn[~zero]
    Ae = Ae / rn[:, None]
    Oe = Oe / rn[:, None]
    if Ae.shape[0] == 0:
        U = np.zeros((0, 0)); S = np.zeros(0); Vt = np.eye(n)
    else:
        U, S, Vt = np.linalg.svd(Ae, full_matrices=True)
    r = int(np.sum(S > RANK_TOL * S[0])) if S.size else 0
    Ur, Sr, Vr = U[:, :r], S[:r], Vt[:r].T
    sol = Vr @ ((Ur.T @ Oe) / Sr[:, None])            # (n, 1 + p): [z0 Zp]
    resid = Oe - Ae @ sol
    osc = 1.0 + np.abs(Oe).max()
    if resid.size and np.abs(resid).max() > 1e-9 * osc:
        k = int(np.argmax(np.abs(resid).max(axis=1)))
        if np.abs(resid[:, 1:]).max(initial=0.0) > 1e-9 * osc:
            raise LowerDimensionalFeasibleSetError(
                f"the equality constraints are linearly dependent in z but not in θ (residual "
                f"{np.abs(resid[:, 1:]).max():.3e} in the θ-part of equality {k}): they hold only on a "
                f"lower-dimensional set of parameters; remove the dependent rows or the parameter direction")
        raise InfeasibleProblemError(
            f"the equality constraints contradict each other (residual {np.abs(resid[:, 0]).max():.3e} in "
            f"equality {k}): the QP is infeasible for every θ")
    z0, Zp = sol[:, 0], sol[:, 1:]
    if r < n:
        Nb = Vt[r:].T
        Hr = Nb.T @ prob.H @ Nb
        Hr = (Hr + Hr.T) / 2
    else:
        Nb = np.zeros((n, 1))
        Hr = np.ones((1, 1))
    keep = np.flatnonzero(~drop)
    A = prob.A[keep]
    red = MPQP(Hr, Nb.T @ (prob.H @ z0 + prob.f), Nb.T @ (prob.H @ Zp + prob.F), A @ Nb,
               prob.b[keep] - A @ z0, prob.B[keep] - A @ Zp, prob.theta_min, prob.theta_max,
               name=prob.name)
    return Reduction(red, Nb, Zp, z0, keep.astype(np.intp), tuple(pairs), q, r)
