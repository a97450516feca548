"""Q31 tables for a :class:`~empc.explicit.tree.LawTree` and their bit-exact Python model.

Formats
-------
Parameter :math:`j` is the q31 integer :math:`X_j` with :math:`\\theta_j = X_j 2^{E_j-31}`,
:math:`2^{E_j} \\ge \\max(|\\theta_{\\min,j}|, |\\theta_{\\max,j}|)` (the box is rounded inward, so a
bound of exactly :math:`2^{E_j}` becomes :math:`2^{31}-1`); output :math:`i` is
:math:`U_i` with :math:`u_i = U_i 2^{F_i-31}`, :math:`2^{F_i}` above the output bounds and
above the largest value any law takes on its own regions (so nominal samples never hit the
q31 saturation).

Hyperplanes (tree nodes and feasibility rows)
---------------------------------------------
:math:`a^\\top\\theta \\le b` becomes :math:`\\sum_j C_j X_j \\le D` with
:math:`C_j = \\operatorname{rnd}(a_j 2^{E_j-31+\\sigma})`, :math:`D = \\operatorname{rnd}(b\\,2^{\\sigma})`
and the per-row shift :math:`\\sigma` the largest with :math:`\\sum_j|a_j|2^{E_j-31+\\sigma}\\le 2^{30}`
and :math:`|C_j| \\le 2^{b}-1` (:math:`b` = ``coef_bits``, 31 or 15);
then :math:`|\\sum_j C_jX_j| < 2^{62}` and the test is exact integer arithmetic in 64 bits.
Its error against the exact test is at most :math:`\\tfrac12(\\sum_j \\max|X_j| + 1)` units,
i.e. :math:`\\delta = \\tfrac12(\\sum_j\\max|X_j|+1)2^{-\\sigma}` in normalised parameter units
(rows have unit norm there).

Laws
----
:math:`U_i = \\operatorname{sat}_{q31}(\\operatorname{rnd}((\\sum_j C_{ij}X_j + B_i)2^{-r_i}))`,
:math:`C_{ij} = \\operatorname{rnd}(K_{ij}2^{E_j-F_i+r_i})`,
:math:`B_i = \\operatorname{rnd}(k_i 2^{31-F_i+r_i})` with :math:`r_i\\in[0,62]` the largest shift
with :math:`\\sum_j|C_{ij}|2^{31}+|B_i|\\le 2^{62}` (``empc_affine_q31``'s table bound) and
:math:`|C_{ij}|\\le 2^{b}-1`, then
clipped to the output bounds rounded inward. rnd is round half away from zero — the one rule
of ``c_runtime/empc_fixed.h``.

Error bound
-----------
At a parameter :math:`\\theta = X 2^{E-31}` in the box, when no tree test flips,

.. math::

    |u_i^{C} - \\operatorname{sat}(K_\\ell\\theta + k_\\ell)_i| \\le
    \\big(\\tfrac32 + 2^{-r_i}\\,\\tfrac12(\\textstyle\\sum_j\\max|X_j| + 1)\\big)\\,2^{F_i-31}

(½ LSB output rounding, coefficient and bias rounding, 1 LSB for the inward-rounded bounds).
A test can flip only within :math:`\\delta` of a tree hyperplane; there the law of the
neighbouring region is used, and since the first-move law of a strictly convex mpQP is
continuous the extra error is at most :math:`2\\Lambda_i\\delta`,
:math:`\\Lambda_i = \\max_\\ell \\sum_j |K_{\\ell ij}| s_j` (``s`` the box half-widths).
:attr:`FixedLaw.bound` is the sum of both terms.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .geometry import box_map, to_t, vertices
from ..runtime import Q31_MAX, STATUS_CLAMPED, STATUS_FALLBACK, STATUS_SATURATED, rnd, rshift_round
from .tree import LawTree

__all__ = ["FixedLaw", "quantise_tree", "q31_float_bound", "rnd", "rshift_round", "STATUS_SATURATED", "Q31_MAX"]


def _exp_above(m: float, strict: bool = True) -> int:
    """Smallest integer E with 2^E > m (``strict``) or 2^E >= m (m > 0)."""
    if not (m > 0 and math.isfinite(m)):
        raise ValueError(f"range must be positive and finite, got {m!r}")
    E = int(math.floor(math.log2(m))) + 1
    if not strict and 2.0 ** (E - 1) >= m:
        E -= 1
    return E


def _ro(a):
    a = np.array(a, copy=True)
    a.setflags(write=False)
    return a


@dataclass(frozen=True)
class FixedLaw:
    """Quantised tables (integers as int64 arrays) and the bit-exact model of the C runtime.

    Attributes
    ----------
    theta_exp, u_exp : int arrays
        :math:`E_j`, :math:`F_i` (see the module docstring).
    theta_min_q, theta_max_q : (p,) int arrays
        The box, rounded inward.
    u_min_q, u_max_q, u_safe_q : (n_u,) int arrays
    plane_coef, plane_off : (H, p), (H,) ; feas_coef, feas_off : (F, p), (F,)
    law_coef, law_bias, law_rsh : (L, n_u, p), (L, n_u), (L, n_u)
    bound : (n_u,) array
        Error bound in physical output units (module docstring).
    bound_law_lsb : (n_u,) array
        The first term in output LSB.
    plane_delta : float
        :math:`\\delta`, normalised units.
    coef_bits : int
        31 (``q31_t`` coefficient tables) or 15 (``q15_t``).
    tree : LawTree
    """

    theta_exp: np.ndarray
    u_exp: np.ndarray
    theta_min_q: np.ndarray
    theta_max_q: np.ndarray
    u_min_q: np.ndarray
    u_max_q: np.ndarray
    u_safe_q: np.ndarray
    plane_coef: np.ndarray
    plane_off: np.ndarray
    feas_coef: np.ndarray
    feas_off: np.ndarray
    law_coef: np.ndarray
    law_bias: np.ndarray
    law_rsh: np.ndarray
    bound: np.ndarray
    bound_law_lsb: np.ndarray
    plane_delta: float
    coef_bits: int = 31
    tree: LawTree = field(compare=False, repr=False, default=None)

    def __post_init__(self):
        for n in ("theta_exp", "u_exp", "theta_min_q", "theta_max_q", "u_min_q", "u_max_q",
                  "u_safe_q", "plane_coef", "plane_off", "feas_coef", "feas_off", "law_coef",
                  "law_bias", "law_rsh", "bound", "bound_law_lsb"):
            object.__setattr__(self, n, _ro(getattr(self, n)))

    def quantise_theta(self, Theta) -> np.ndarray:
        """q31 parameters ``rnd(θ 2^(31-E))`` saturated to ±(2^31-1) (finite θ only)."""
        Theta = np.atleast_2d(np.asarray(Theta, float))
        if not np.all(np.isfinite(Theta)):
            raise ValueError("Theta: q31 parameters must come from finite values")
        return np.clip(rnd(Theta * 2.0 ** (31 - self.theta_exp)), -Q31_MAX, Q31_MAX)

    def theta_of(self, X) -> np.ndarray:
        """θ represented by q31 parameters."""
        return np.asarray(X, float) * 2.0 ** (self.theta_exp - 31)

    def u_of(self, U) -> np.ndarray:
        """Physical outputs of q31 outputs."""
        return np.asarray(U, float) * 2.0 ** (self.u_exp - 31)

    def evaluate_batch(self, X):
        """Bit-exact model of ``empc_law_eval_q31``: ``(U, law, status)`` for q31 rows ``X``."""
        X = np.atleast_2d(np.asarray(X, np.int64))
        if X.shape[1] != self.theta_exp.shape[0] or np.any(np.abs(X) > Q31_MAX + 1):
            raise ValueError(f"X must be q31 rows of length {self.theta_exp.shape[0]}")
        Xc = np.clip(X, self.theta_min_q, self.theta_max_q)
        status = np.where(np.any(Xc != X, axis=1), STATUS_CLAMPED, 0).astype(np.int64)
        t = self.tree
        node = np.zeros(X.shape[0], dtype=np.int64)
        while True:
            jump = t.node_jump[node]
            inner = jump > 0
            if not inner.any():
                break
            ni = node[inner]
            h = t.node_index[ni]
            acc = np.einsum("ij,ij->i", self.plane_coef[h], Xc[inner])
            left = acc <= self.plane_off[h]
            node[inner] = ni + jump[inner] + np.where(left, 0, 1)
        law = t.node_index[node]
        if self.feas_off.size:
            ok = np.all(Xc @ self.feas_coef.T <= self.feas_off, axis=1)
            status |= np.where(ok, 0, STATUS_FALLBACK)
        acc = np.einsum("nij,nj->ni", self.law_coef[law], Xc) + self.law_bias[law]
        r = rshift_round(acc, self.law_rsh[law])
        sat = np.any(np.abs(r) > Q31_MAX, axis=1)
        status |= np.where(sat, STATUS_SATURATED, 0)
        U = np.clip(np.clip(r, -Q31_MAX, Q31_MAX), self.u_min_q, self.u_max_q)
        return U, law.astype(np.int64), status


def _plane_q(A, b, E, coef_max=Q31_MAX):
    """Quantise rows ``A θ <= b`` (see the module docstring); returns (C, D, sigma)."""
    H, p = A.shape
    C = np.zeros((H, p), np.int64)
    D = np.zeros(H, np.int64)
    sig = np.zeros(H, np.int64)
    for h in range(H):
        g = A[h] * 2.0 ** (E - 31)
        tot = np.abs(g).sum()
        if tot == 0:
            raise ValueError(f"hyperplane {h} has a zero normal")
        s = min(int(math.floor(math.log2(2.0 ** 30 / tot))),
                int(math.floor(math.log2(coef_max / np.abs(g).max()))))
        while int(np.abs(rnd(g * 2.0 ** s)).max()) > coef_max:
            s -= 1
        C[h] = rnd(g * 2.0 ** s)
        d = b[h] * 2.0 ** s
        if abs(d) >= 2.0 ** 62:
            raise ValueError(f"hyperplane {h}: offset {b[h]!r} is outside the q31 range of the "
                             f"parameters (the plane misses the representable box)")
        D[h] = int(rnd(d))
        sig[h] = s
    return C, D, sig


def quantise_tree(tree: LawTree, theta_exp=None, u_exp=None, coef_bits: int = 31) -> FixedLaw:
    """Fixed-point tables of ``tree`` (module docstring); exponents chosen unless given.

    ``coef_bits`` is 31 (``q31_t`` coefficients) or 15 (``q15_t`` coefficients: half the
    coefficient bytes, each row's shift then limited by its largest coefficient, so the
    error bound grows by about ``2^16 / p``). Parameters and outputs are q31 either way.

    Raises
    ------
    ValueError
        When a given exponent does not cover the box/outputs, or a law's gain is too large
        for its formats (no shift ``r >= 0`` satisfies the accumulator bound).
    """
    if not isinstance(tree, LawTree):
        raise ValueError(f"tree must be a LawTree, got {type(tree).__name__}")
    if coef_bits not in (15, 31) or isinstance(coef_bits, bool):
        raise ValueError(f"coef_bits must be 15 or 31, got {coef_bits!r}")
    cmax = (1 << coef_bits) - 1
    p, nu = tree.p, tree.n_u
    pwa = tree.pwa
    mth = np.maximum(np.abs(tree.theta_min), np.abs(tree.theta_max))
    if theta_exp is None:
        E = np.array([_exp_above(m, strict=False) for m in mth], np.int64)
    else:
        E = np.asarray(theta_exp, np.int64).ravel()
        if E.shape != (p,) or np.any(2.0 ** E < mth):
            raise ValueError(f"theta_exp must be ({p},) with 2^E above the box magnitudes {mth}, got {theta_exp!r}")
    # the largest value each output takes on the regions of its law
    c, s = box_map(tree.theta_min, tree.theta_max)
    umag = np.zeros(nu)
    for Ei, ei, ci, l in zip(pwa.E, pwa.e, pwa.center, pwa.region_law):
        Et, et = to_t(Ei, ei, c, s)
        V = vertices(Et, et, (ci - c) / s)
        if V is None:
            vals = np.abs(tree.K[l]) @ s + np.abs(tree.K[l] @ c + tree.k[l])
        else:
            vals = np.abs((c + s * V) @ tree.K[l].T + tree.k[l]).max(axis=0)
        umag = np.maximum(umag, vals)
    for bnd in (tree.u_min, tree.u_max):
        umag = np.maximum(umag, np.where(np.isfinite(bnd), np.abs(bnd), 0.0))
    umag = np.maximum(umag, np.abs(tree.u_safe))
    umag = np.where(umag > 0, umag, 1.0)
    if u_exp is None:
        F = np.array([_exp_above(m) for m in umag], np.int64)
    else:
        F = np.asarray(u_exp, np.int64).ravel()
        if F.shape != (nu,) or np.any(2.0 ** F <= umag):
            raise ValueError(f"u_exp must be ({nu},) with 2^F above the output magnitudes {umag}, got {u_exp!r}")
    # box (inward) and output bounds
    tq = 2.0 ** (31 - E)
    tmin_q = np.clip(np.ceil(tree.theta_min * tq), -Q31_MAX, Q31_MAX).astype(np.int64)
    tmax_q = np.clip(np.floor(tree.theta_max * tq), -Q31_MAX, Q31_MAX).astype(np.int64)
    uq = 2.0 ** (31 - F)
    umin_q = np.where(np.isfinite(tree.u_min), np.ceil(np.where(np.isfinite(tree.u_min), tree.u_min, 0) * uq),
                      -Q31_MAX)
    umax_q = np.where(np.isfinite(tree.u_max), np.floor(np.where(np.isfinite(tree.u_max), tree.u_max, 0) * uq),
                      Q31_MAX)
    umin_q = np.clip(umin_q, -Q31_MAX, Q31_MAX).astype(np.int64)
    umax_q = np.clip(umax_q, -Q31_MAX, Q31_MAX).astype(np.int64)
    usafe_q = np.clip(rnd(tree.u_safe * uq), umin_q, umax_q)
    # hyperplanes
    Pc, Pd, Ps = _plane_q(tree.planes[:, :-1], tree.planes[:, -1], E, cmax)
    fh = tree.feas[:, -1] + tree.feas_tol
    Fc, Fd, _ = _plane_q(tree.feas[:, :-1], fh, E, cmax)
    xmax = np.maximum(np.abs(tmin_q), np.abs(tmax_q)).astype(float)
    delta = float(((0.5 * (xmax.sum() + 1.0)) * 2.0 ** (-Ps.astype(float))).max()) if Ps.size else 0.0
    # laws
    L = tree.K.shape[0]
    LC = np.zeros((L, nu, p), np.int64)
    LB = np.zeros((L, nu), np.int64)
    LR = np.zeros((L, nu), np.int64)
    lsb = np.zeros(nu)
    lim = 1 << 62
    for l in range(L):
        for i in range(nu):
            G = tree.K[l, i] * 2.0 ** (E - F[i])
            kb = tree.k[l, i] * 2.0 ** (31 - F[i])
            den = np.abs(G).sum() + abs(kb) * 2.0 ** -31
            r = 62 if den == 0 else min(62, int(math.floor(math.log2(2.0 ** 31 / den))))
            while r >= 0:
                Cq = rnd(G * 2.0 ** r)
                Bq = int(rnd(kb * 2.0 ** r))
                if int(np.abs(Cq).max(initial=0)) <= cmax and \
                        int(np.abs(Cq).sum()) * (1 << 31) + abs(Bq) <= lim:
                    break
                r -= 1
            if r < 0:
                raise ValueError(f"law {l}, output {i}: gain too large for the formats "
                                 f"(theta_exp={E.tolist()}, u_exp={F.tolist()})")
            LC[l, i], LB[l, i], LR[l, i] = Cq, Bq, r
            lsb[i] = max(lsb[i], 1.5 + 2.0 ** -r * 0.5 * (xmax.sum() + 1.0))
    Lam = (np.abs(tree.K) @ s).max(axis=0) if L else np.zeros(nu)
    bound = lsb * 2.0 ** (F - 31) + 2.0 * Lam * delta
    return FixedLaw(theta_exp=E, u_exp=F, theta_min_q=tmin_q, theta_max_q=tmax_q,
                    u_min_q=umin_q, u_max_q=umax_q, u_safe_q=usafe_q,
                    plane_coef=Pc, plane_off=Pd, feas_coef=Fc.reshape(-1, p), feas_off=Fd,
                    law_coef=LC, law_bias=LB, law_rsh=LR, bound=bound, bound_law_lsb=lsb,
                    plane_delta=delta, coef_bits=coef_bits, tree=tree)


def q31_float_bound(fixed) -> np.ndarray:
    """Bound on the output error of a Q31 law as the controller calls it, through its float adapter.

    The adapter (``templates/controller.c.j2``, ``empc_ctl_theta_q31``/``empc_ctl_u_f32``) rounds
    each float32 parameter to its Q31 integer, :math:`X_j = \\mathrm{rnd}(\\theta_j 2^{31-E_j})`,
    runs the Q31 law and returns :math:`u_i = \\mathrm{fl}_{32}(U_i)\\,2^{F_i-31}`. Against the
    float64 law at the float32 parameter,

    .. math::

        |u_i - u_i^{\\mathrm{law}}(\\theta)| \\le b_i
            + \\max_\\ell \\sum_j |K_{\\ell ij}|\\, 2^{E_j-32} + 2^{F_i-25},

    with :math:`b_i` the Q31 law's own bound at Q31 parameters (:attr:`FixedLaw.bound`), the
    second term the parameter rounding (half a Q31 step, through the largest gain: the law is
    continuous and piecewise affine) and the third the float32 rounding of :math:`|U_i| < 2^{31}`
    (half an ulp, :math:`2^{6}` Q31 steps; the power-of-two unscaling is exact). The sum is
    rounded *up* to 20 significant bits, so that the figure in ``build.json`` does not depend
    on the last bits of a BLAS product (and stays an upper bound).
    """
    K = np.abs(np.asarray(fixed.tree.K, float))
    step = 2.0 ** (np.asarray(fixed.theta_exp, float) - 32)
    theta_term = (K @ step).max(axis=0) if K.size else np.zeros(len(fixed.u_exp))
    b = np.asarray(fixed.bound, float) + theta_term + 2.0 ** (np.asarray(fixed.u_exp, float) - 25)
    _, e = np.frexp(b)
    q = np.ldexp(1.0, e - 20)
    return np.ceil(b / q) * q
