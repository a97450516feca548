"""Canonical numbers: tables that do not depend on the BLAS kernel, the thread count or the CPU.

The generated tables are functions of float64 results of LAPACK/BLAS calls. Those results
carry a rounding error that depends on the kernel OpenBLAS picks for the CPU (``Haswell``,
``SkylakeX``, ...) and on the thread count: a matrix product is backward stable, its
computed entry is :math:`\\hat c_{ij} = \\sum_k a_{ik} b_{kj} + \\delta_{ij}` with
:math:`|\\delta_{ij}| \\le \\gamma_n \\sum_k |a_{ik}||b_{kj}|`, :math:`\\gamma_n \\approx n u`,
:math:`u = 2^{-53}`, i.e. an error *relative to the row's scale*, not to the entry. An entry that
is zero in exact arithmetic (a structural zero, a cancellation) comes out as a kernel-dependent
``±1e-18``; a table written from it differs in bytes between machines while the controller is
the same. Three tools make the output canonical:

* :func:`refine_dare` — the Riccati solution of :func:`scipy.linalg.solve_discrete_are` (a
  QZ method) is only accurate to about :math:`10^{-7}` of a row of the Kalman gain on the
  shipped example config (measured between the ``Haswell`` and ``SkylakeX`` kernels on identical inputs);
  Newton's method with residuals in extended precision brings it to the solution of the
  float64 data to about :math:`10^{-16}`, far below the Q31 step :math:`2^{-31}`.
* :func:`matmul` and :func:`expm` — products and the matrix exponential formed outside BLAS,
  in ``numpy.longdouble`` (numpy's own loops, a fixed summation order) and rounded once to
  float64: the same bits for the same data on every kernel and thread count. They are used
  where a small product feeds a table directly (the ZOH model, the delay operators).
* :func:`canonical_rows` — entries of an affine table row below the table's precision at the
  row's scale are rounded onto a grid tied to that scale (and exact zeros come out as
  ``+0.0``). The rule (for row :math:`i` of :math:`y = M x + g`, inputs bounded by
  :math:`|x_j| \\le r_j`):

  .. math::

     s_i = \\sum_j |M_{ij}| r_j + |g_i|, \\qquad
     q_{ij} = 2^{\\lfloor \\log_2 (s_i / r_j) \\rfloor - K}, \\qquad
     M_{ij} \\leftarrow q_{ij} \\,\\mathrm{round}(M_{ij} / q_{ij}),

  and the same for :math:`g_i` with :math:`r = 1`. Each term :math:`M_{ij} x_j` is then exact to
  :math:`2^{-K}` of the row's output scale :math:`s_i`, and a term below half a grid step —
  numerically zero at the row's scale — becomes exactly 0.

  The grid must be finer than the table's precision and much coarser than the kernel noise.
  For the float32 law tables :data:`ROW_BITS` ``K = 28``: a factor :math:`2^4` finer than a
  float32 entry at the row's scale (:math:`2^{-24} s_i`), so the change is at most 1/32 of a
  float32 rounding of the largest term (and far below the float32 evaluation error of the
  dot product), and a factor :math:`2^{14}` coarser than the largest noise measured between
  the ``Haswell`` and ``SkylakeX`` kernels (:math:`2^{-42} s_i`, in the hyperplanes of the
  shipped example's tightening law, which come out of the mpQP solver's LAPACK calls; most entries
  carry far less). Two kernels' values round to different grid points only if one lies within
  the noise of a grid midpoint: a probability of at most :math:`2^{-13}` for the noisiest entry.
  The Kalman gain (noise :math:`2^{-52}` of its rows after :func:`refine_dare`) keeps
  :data:`GAIN_ROW_BITS` ``= 36`` bits, finer than its Q31 table (:math:`2^{-31}`).
  The law tables are made canonical where the tree is built, so the Python models evaluate
  exactly the tables the C holds; a law row is rounded in the centred form the float32 C
  evaluates, ``K (θ - c) + (K c + k)``, with the half-widths of the law's regions as the
  :math:`r_j` (:func:`law_rounding_bound` bounds the change).

  For the tables that come out of the mpQP solver this is a guarantee in probability, not a
  proof: the solver's LAPACK calls stay kernel-dependent, and an entry that lands within
  their noise of a grid midpoint still rounds differently. The ZOH, the delay operators and
  the observer (whose Q31 tables are the finest, :math:`2^{-31}`) are deterministic or
  refined to far below their grid.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg as sla

__all__ = ["ROW_BITS", "GAIN_ROW_BITS", "canonical_rows", "canonical_zero", "canonical_center", "expm",
           "matmul", "refine_dare", "law_rounding_bound"]

#: Bits of a row's output scale kept in the law tables by :func:`canonical_rows` (module docstring).
ROW_BITS = 28
#: The same for the Kalman gain (module docstring).
GAIN_ROW_BITS = 36


def canonical_zero(a: np.ndarray) -> np.ndarray:
    """``a`` with ``-0.0`` replaced by ``+0.0`` (a copy; the sign of a zero is kernel noise)."""
    a = np.array(a, dtype=np.float64, copy=True)
    a[a == 0.0] = 0.0
    return a


def canonical_rows(M, x_range, g=None, bits: int = ROW_BITS):
    """Round the rows of the affine map ``y = M x + g`` onto grids tied to each row's scale.

    Parameters
    ----------
    M : array_like (m, n)
        The linear part (rows are outputs).
    x_range : array_like (n,)
        Bound :math:`r_j > 0` on :math:`|x_j|` (the scale each column multiplies).
    g : array_like (m,), optional
        The offset.
    bits : int
        :math:`K`: each term is kept to :math:`2^{-K}` of the row scale :math:`s_i`.

    Returns
    -------
    M, g : ndarray
        The canonical map (``g`` is ``None`` when not given). A row of zeros stays zero.

    Notes
    -----
    The rule and its justification are in the module docstring. The rounding is
    idempotent: applying it twice gives the same arrays.
    """
    M = np.asarray(M, dtype=np.float64)
    if M.ndim != 2:
        raise ValueError(f"M: must be 2-D, got shape {M.shape}")
    r = np.asarray(x_range, dtype=np.float64).reshape(-1)
    if r.shape != (M.shape[1],) or not np.all(np.isfinite(r)) or np.any(r <= 0):
        raise ValueError(f"x_range: need {M.shape[1]} positive finite bounds, got {r.tolist()!r}")
    gg = np.zeros(M.shape[0]) if g is None else np.asarray(g, dtype=np.float64).reshape(-1)
    if gg.shape != (M.shape[0],):
        raise ValueError(f"g: need {M.shape[0]} entries, got shape {gg.shape}")
    if not (np.all(np.isfinite(M)) and np.all(np.isfinite(gg))):
        raise ValueError("M, g: must be finite")
    # s_i by an exactly rounded sum (math.fsum): the same on every kernel for the same data
    import math
    s = np.array([math.fsum(np.abs(M[i]) * r) + abs(gg[i]) for i in range(M.shape[0])])
    out, gout = np.zeros_like(M), np.zeros_like(gg)
    for i in range(M.shape[0]):
        if s[i] == 0.0:
            continue
        # grid exponent per column: floor(log2(s_i / r_j)) - K, via frexp (exact)
        _, e = np.frexp(s[i] / r)
        q = np.ldexp(1.0, (e - 1) - bits)
        out[i] = np.round(M[i] / q) * q
        _, eg = np.frexp(s[i])
        qg = np.ldexp(1.0, int(eg - 1) - bits)
        gout[i] = np.round(gg[i] / qg) * qg
    out = canonical_zero(out)
    gout = canonical_zero(gout)
    return out, (None if g is None else gout)


def matmul(*mats) -> np.ndarray:
    """``mats[0] @ mats[1] @ ...`` in ``numpy.longdouble`` without BLAS, rounded once to float64.

    numpy multiplies ``longdouble`` arrays with its own triple loop (no BLAS kernel, no
    threads), so the result depends only on the data. With the 64-bit significand of x86's
    extended precision the float64 result is also more accurate than a float64 product.
    """
    if not mats:
        raise ValueError("matmul: need at least one matrix")
    out = np.asarray(mats[0], dtype=np.longdouble)
    for m in mats[1:]:
        out = out @ np.asarray(m, dtype=np.longdouble)
    return np.asarray(out, dtype=np.float64)


def expm(M) -> np.ndarray:
    """Matrix exponential by scaling and squaring of a Taylor series, in ``numpy.longdouble``.

    With :math:`s` chosen so that :math:`\\|M\\|_1 / 2^s \\le 1/2`, the series of
    :math:`X = M/2^s` is summed until a term is below :math:`2^{-70}` of the sum (the
    remainder of the series is then below that bound, since :math:`\\|X\\| \\le 1/2`), and the
    result is squared ``s`` times. All products are :func:`matmul`'s (no BLAS), so the
    float64 result is the same on every kernel; its accuracy is that of scipy's Padé method
    or better for the small, well-scaled matrices of a ZOH (tested against
    :func:`scipy.linalg.expm`).
    """
    ld = np.longdouble
    A = np.asarray(M, dtype=ld)
    if A.ndim != 2 or A.shape[0] != A.shape[1]:
        raise ValueError(f"expm: need a square matrix, got shape {A.shape}")
    if not np.all(np.isfinite(A)):
        raise ValueError("expm: the matrix must be finite")
    n = A.shape[0]
    norm = float(np.max(np.sum(np.abs(A), axis=0))) if n else 0.0
    s = 0
    if norm > 0.5:
        s = int(np.ceil(np.log2(norm / 0.5)))
    X = A / ld(2.0) ** s
    E = np.eye(n, dtype=ld)
    term = np.eye(n, dtype=ld)
    for k in range(1, 60):
        term = (term @ X) / ld(k)
        E = E + term
        if float(np.max(np.abs(term))) <= 2.0 ** -70 * float(np.max(np.abs(E))):
            break
    for _ in range(s):
        E = E @ E
    return np.asarray(E, dtype=np.float64)


def canonical_center(c, lo, hi, bits: int = 16) -> np.ndarray:
    """A point ``c`` of the box ``[lo, hi]`` rounded to a grid of ``2^-bits`` of each width.

    For centres that are arbitrary in exact arithmetic (the law centre of the float32 law
    ``K (θ - c) + (K c + k)`` is any point near the law's regions), a coarse grid removes
    the kernel noise of the computed value (measured: :math:`10^{-11}` of the width on the
    shipped example's laws): it lies within the noise of a grid midpoint with probability about
    :math:`2 \\cdot 10^{-11} \\cdot 2^{16} \\approx 10^{-6}` per entry.
    """
    c = np.asarray(c, dtype=np.float64)
    w = np.asarray(hi, dtype=np.float64) - np.asarray(lo, dtype=np.float64)
    w = np.broadcast_to(w, c.shape)
    scale = np.where(np.isfinite(w) & (w > 0), w, np.maximum(np.abs(c), 1.0))
    _, e = np.frexp(scale)
    q = np.ldexp(1.0, (e - 1) - bits)
    return canonical_zero(np.round(c / q) * q)


def law_rounding_bound(K, k, center, theta_min, theta_max, bits: int = ROW_BITS) -> float:
    """Bound on what :func:`canonical_rows` changed in a centred law ``K (θ - c) + (K c + k)``.

    A law's rows are rounded with the half-widths :math:`w_j` of the law's regions as the
    scales (:func:`empc.explicit.tree.build_tree`): the grid of a term is
    :math:`q_{ij} \\le 2^{-K} s_i / w_j`, :math:`s_i = \\sum_j |K_{ij}| w_j + |(Kc+k)_i|`, and for
    θ in the law's regions :math:`|θ_j - c_j| \\le w_j` (to the 2^-16 rounding of ``c``), so a
    term moves by at most :math:`2^{-K-1} s_i` (doubled here for the rounding of ``c``) and a
    row by at most :math:`(p+1)\\,2^{-K} s_i`. With the box widths :math:`\\ge w_j` in
    :math:`s_i` this is an upper bound that needs only the tree's tables.

    Returns
    -------
    float
        The largest bound over the laws and outputs (the unit of ``u``).
    """
    K, k, c = (np.asarray(a, dtype=np.float64) for a in (K, k, center))
    width = np.asarray(theta_max, dtype=np.float64) - np.asarray(theta_min, dtype=np.float64)
    kc = np.einsum("lij,lj->li", K, c) + k
    S = np.einsum("lij,j->li", np.abs(K), width) + np.abs(kc)
    return float((K.shape[2] + 1) * 2.0 ** -bits * S.max()) if S.size else 0.0


def refine_dare(Phi, C, Q, R, P, iters: int = 3) -> np.ndarray:
    """Newton refinement of the filter DARE's stabilising solution, residuals in extended precision.

    The equation (filter form) is

    .. math::

        P = \\Phi P \\Phi^\\top - \\Phi P C^\\top (C P C^\\top + R)^{-1} C P \\Phi^\\top + Q .

    With :math:`K = \\Phi P C^\\top S^{-1}`, :math:`S = C P C^\\top + R`, :math:`A_c = \\Phi - K C`,
    the residual :math:`\\mathcal R(P) = \\Phi P \\Phi^\\top - K S K^\\top + Q - P` and the Newton
    step solves the Stein equation :math:`\\Delta - A_c \\Delta A_c^\\top = \\mathcal R(P)` (the
    Fréchet derivative of the Riccati map at :math:`P` is :math:`\\Delta \\mapsto A_c \\Delta
    A_c^\\top`). The residual is formed in ``numpy.longdouble`` (products outside BLAS); the
    step itself is solved in float64 — an inexact Newton step, whose relative error
    (:math:`\\kappa u`) multiplies the current error, so each step gains about
    :math:`\\log_{10} (1/\\kappa u)` digits until the extended-precision residual is reached.
    Near the solution Newton converges quadratically, so ``iters = 3`` takes a QZ result
    accurate to :math:`10^{-7}` to the float64 limit.

    Parameters
    ----------
    Phi, C, Q, R : ndarray
        The (scaled) model and noise covariances.
    P : ndarray
        A stabilising solution to refine (e.g. from :func:`scipy.linalg.solve_discrete_are`).
    iters : int
        Newton steps.

    Returns
    -------
    ndarray
        The refined, symmetric solution (float64).

    Raises
    ------
    ValueError
        If a step does not reduce the residual (``P`` is not near a stabilising solution).
    """
    ld = np.longdouble
    F, Cl, Ql, Rl = (np.asarray(x, dtype=ld) for x in (Phi, C, Q, R))
    Pl = np.asarray(P, dtype=ld)
    Pl = (Pl + Pl.T) / 2

    def residual(Pl):
        S = Cl @ Pl @ Cl.T + Rl
        G = F @ Pl @ Cl.T
        Sf = S.astype(np.float64)
        K = np.linalg.solve(Sf.T, G.astype(np.float64).T).T.astype(ld)
        K = K + np.linalg.solve(Sf.T, (G - K @ S).astype(np.float64).T).T.astype(ld)
        Res = F @ Pl @ F.T - K @ S @ K.T + Ql - Pl
        return (Res + Res.T) / 2, (F - K @ Cl).astype(np.float64)

    res, Acl = residual(Pl)
    norm0 = float(np.abs(res).max())
    for _ in range(iters):
        if not np.any(res):
            break
        D = sla.solve_discrete_lyapunov(Acl, res.astype(np.float64))
        Pn = Pl + np.asarray((D + D.T) / 2, dtype=ld)
        rn, An = residual(Pn)
        if not float(np.abs(rn).max()) <= max(norm0, float(np.abs(res).max())):
            raise ValueError("refine_dare: the Newton step does not reduce the Riccati residual "
                             f"({float(np.abs(res).max()):.3g} → {float(np.abs(rn).max()):.3g})")
        Pl, res, Acl = Pn, rn, An
    out = Pl.astype(np.float64)
    return (out + out.T) / 2
