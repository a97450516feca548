"""Float reference of the observer step (float64, or float32 mirroring the C float variant).

One sample of the runtime, in the order the generated controller calls it:

1. :meth:`FloatObserver.step` with the reading :math:`y_k = y(t_{k-d})`: per channel, a
   NaN/±Inf or out-of-range value is not used (its innovation is set to 0, status flag
   ``MEAS_NAN``/``MEAS_RANGE``; with no valid channel the step predicts only,
   ``PREDICT_ONLY``). The delayed prior is corrected,
   :math:`\\hat x_c = \\hat x^- + L\\,\\nu`, :math:`\\nu = y - C\\hat x^- - D u_{k-d} - e`, and the
   current estimate is predicted over the delay with the buffered inputs (and any reset
   tags met on the way): one precomputed operator (:func:`delay_operators`) per run of
   inputs without a tag, then the tagged reset. ``e_now`` is the output offset that belongs
   to that estimate (``e`` is the delayed filter's).
2. optionally :meth:`FloatObserver.reset` (a mode switch): maps the returned estimate and tags
   the newest buffered input so the delayed filter applies the same map ``d`` samples later.
3. :meth:`FloatObserver.input` with the input :math:`u_k` the controller applies: propagates
   the delayed filter with :math:`u_{k-d}` (the oldest buffered input) and shifts the buffer.
"""

from __future__ import annotations

import numpy as np

from ..runtime import STATUS
from ..canonical import matmul as _mm
from .design import ObserverDesign

__all__ = ["STATUS", "FloatObserver", "measurement_validity", "delay_operators", "reset_rows",
           "output_rows", "output_mv", "tagged_window_operators"]



def measurement_validity(design: ObserverDesign, y, f32: bool = False) -> tuple[np.ndarray, int]:
    """Per-channel validity of a reading and the status bits it raises.

    A channel is valid when it is finite and ``lo ≤ y ≤ hi``. Returns ``(valid, status)``.
    With ``f32`` the bounds are rounded to float32 first, as in the C tables.
    """
    y = np.asarray(y, dtype=np.float64).ravel()
    if y.size != design.ny:
        raise ValueError(f"y: expected {design.ny} channels, got {y.size}")
    ms = design.measurement
    lo, hi = np.array(ms.lo), np.array(ms.hi)
    if f32:
        lo, hi = lo.astype(np.float32).astype(np.float64), hi.astype(np.float32).astype(np.float64)
    finite = np.isfinite(y)
    with np.errstate(invalid="ignore"):
        inr = (y >= lo) & (y <= hi)
    valid = finite & inr
    st = 0
    if not finite.all():
        st |= STATUS["MEAS_NAN"]
    if (finite & ~inr).any():
        st |= STATUS["MEAS_RANGE"]
    if not valid.any():
        st |= STATUS["PREDICT_ONLY"]
    return valid, st


def _mv(A: np.ndarray, x: np.ndarray, B: np.ndarray | None = None, u: np.ndarray | None = None,
        c: np.ndarray | None = None) -> np.ndarray:
    """``A x + B u + c`` accumulated column by column in the array dtype.

    The order (``A`` columns, then ``B`` columns, then ``c``; one rounding per product and per
    sum, starting from the first product ``A[:, 0] x_0``) is the order of the dense kernels
    (``cm_f32``) in ``c_runtime/empc_obs_kernels.h`` (which carry several rows at once but never
    reassociate a row), so with float32 the result is bit-identical to the C compiled without
    floating-point contraction. ``A`` has at least one column.
    """
    dt = A.dtype.type
    if A.shape[1] == 0:
        raise ValueError("_mv: the operator needs at least one column on x")
    acc = A[:, 0] * dt(x[0])
    for j in range(1, A.shape[1]):
        acc = acc + A[:, j] * dt(x[j])
    if B is not None:
        for j in range(B.shape[1]):
            acc = acc + B[:, j] * dt(u[j])
    if c is not None:
        acc = acc + c
    return acc


def _nonzero_or_none(c: np.ndarray) -> np.ndarray | None:
    return c if np.any(c != 0) else None


def output_rows(C: np.ndarray, D: np.ndarray, dtype=np.float32) -> tuple[list, int, int, int, int]:
    """The structure of the output operator ``ŷ = C x + D u`` as the float runtime evaluates it
    (``empc_obs_mode_f32_t``: ``pick``, ``cd_r0``, ``cd_n``, ``cd_c0``, ``cd_nc``).

    ``C`` and ``D`` are rounded to ``dtype`` first. A *pick* channel reads one state with
    coefficient exactly 1 and has no other coefficient (a measured state): ``ŷ_j = x_i``, copied
    exactly. The other channels lie in the row range ``[r0, r1)`` (its smallest span); those
    rows are one dense block on the state columns ``[c0, c1)`` (the smallest span of their
    nonzero columns; ``[0, 1)`` when there is none) and all of ``D``, evaluated as
    :func:`_mv` does — the zero columns outside the span are left out, a pick row inside the
    range is computed as a row of the block. Returns ``(picks, r0, r1, c0, c1)``: ``picks`` the
    ``(channel, state)`` pairs of the channels outside ``[r0, r1)`` (all channels when
    ``r0 = r1 = 0``).
    """
    f = np.dtype(dtype).type
    Cf, Df = np.asarray(C).astype(f), np.asarray(D).astype(f)
    ny = Cf.shape[0]
    picked = {}
    for i in range(ny):
        nz = np.flatnonzero(Cf[i] != 0)
        if nz.size == 1 and Cf[i, nz[0]] == 1 and not np.any(Df[i] != 0):
            picked[i] = int(nz[0])
    rest = [i for i in range(ny) if i not in picked]
    if not rest:
        return [(i, picked[i]) for i in range(ny)], 0, 0, 0, 1
    r0, r1 = rest[0], rest[-1] + 1
    cols = np.flatnonzero(np.any(Cf[r0:r1] != 0, axis=0))
    c0, c1 = (int(cols[0]), int(cols[-1]) + 1) if cols.size else (0, 1)
    return [(i, picked[i]) for i in range(ny) if not r0 <= i < r1], r0, r1, c0, c1


def output_mv(structure, C: np.ndarray, x: np.ndarray, D: np.ndarray | None = None,
              u: np.ndarray | None = None) -> np.ndarray:
    """``ŷ = C x + D u`` in the order of the float runtime (``empc_obs_step_f32``): the picks
    copied, the block ``C[r0:r1, c0:c1] x[c0:c1] + D[r0:r1] u`` by :func:`_mv`; ``structure`` is
    that of :func:`output_rows` (``D`` None: left out)."""
    picks, r0, r1, c0, c1 = structure
    yh = np.zeros(C.shape[0], C.dtype)
    for j, i in picks:
        yh[j] = x[i]
    if r1 > r0:
        yh[r0:r1] = _mv(C[r0:r1, c0:c1], x[c0:c1], None if D is None else D[r0:r1], u)
    return yh


def reset_rows(reset, dtype=np.float32) -> tuple[list, list, int]:
    """The rows of a reset's operator ``[x⁺; off] = [R R_e; E E_e][x; e] + [r; s]`` as the float
    runtime stores and evaluates them (``empc_sparse_f32_t``, ``apply_reset_f32``).

    Matrices and constants are rounded to ``dtype`` first. The inputs are indexed as ``[x; e]``
    (index ``< n_x``: ``x``). Returns ``(copy, rows, n_off)``:

    * ``copy``: ``(i, j)`` for each ``x⁺`` row ``i`` that is an exact copy ``x⁺_i = in_j`` (one
      nonzero coefficient, equal to 1, and no constant);
    * ``rows``: ``(i, terms, c)`` for every other ``x⁺`` row, then for each offset row that is
      not all zero (``i = n_target + channel``): ``terms`` the nonzero ``(j, coefficient)`` in
      ascending ``j``, ``c`` the constant or ``None`` when it is zero;
    * ``n_off``: how many of ``rows`` (the last) are offset rows. An all-zero offset row is
      left out: that channel of ``e`` is kept exactly.
    """
    f = np.dtype(dtype).type
    M = np.vstack([np.hstack([reset.R, reset.R_e]), np.hstack([reset.E, reset.E_e])]).astype(f)
    c = np.concatenate([reset.r, reset.s]).astype(f)
    nt = reset.R.shape[0]
    copy, rows, n_off = [], [], 0
    for i in range(M.shape[0]):
        nz = [int(j) for j in np.flatnonzero(M[i] != 0)]
        terms = [(j, M[i, j]) for j in nz]
        const = c[i] if c[i] != 0 else None
        if i < nt:
            if len(nz) == 1 and M[i, nz[0]] == 1 and const is None:
                copy.append((i, nz[0]))
            else:
                rows.append((i, terms, const))
        elif terms or const is not None:
            rows.append((i, terms, const))
            n_off += 1
    return copy, rows, n_off


def delay_operators(mode, d: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Multi-sample prediction operators of one mode, in float64.

    Parameters
    ----------
    mode : ObserverMode
        Supplies :math:`\\Phi, \\Gamma, \\gamma` (``n`` states, ``m`` inputs).
    d : int
        Delay in samples; the operators cover ``1 ≤ L ≤ dd = max(d, 1)`` samples.

    Returns
    -------
    P : ndarray (dd, n, n)
        ``P[L-1]`` :math:`= \\Phi^L`.
    W : ndarray (n, dd·m)
        :math:`[\\Phi^{dd-1}\\Gamma\\;\\cdots\\;\\Phi\\Gamma\\;\\;\\Gamma]`; its last ``L·m``
        columns are :math:`W_L = [\\Phi^{L-1}\\Gamma\\;\\cdots\\;\\Gamma]`.
    c : ndarray (dd, n)
        ``c[L-1]`` :math:`= \\sum_{i<L}\\Phi^i\\gamma`.

    Notes
    -----
    ``L`` samples of :math:`x_{i+1} = \\Phi x_i + \\Gamma u_i + \\gamma` are the single affine map

    .. math:: x_L = \\Phi^L x_0 + \\sum_{i<L}\\Phi^{L-1-i}(\\Gamma u_i + \\gamma)
                  = P_L x_0 + W_L\\,[u_0; \\dots; u_{L-1}] + c_L ,

    so the delay prediction of a window without a reset is one ``n×n`` matvec, ``L·m``
    input columns and a constant instead of ``L`` successive steps. The powers are formed in
    float64 (:math:`\\Phi^{k+1} = \\Phi\\,\\Phi^k`, by :func:`empc.canonical.matmul`: the same bits on
    every BLAS kernel) and rounded once to the runtime's precision.
    ``P[0]``, the last block of ``W`` and ``c[0]`` are :math:`\\Phi, \\Gamma, \\gamma` exactly.
    """
    Phi = np.asarray(mode.Phi, np.float64)
    Gam = np.asarray(mode.Gamma, np.float64)
    gam = np.asarray(mode.gamma, np.float64)
    n, m = Gam.shape
    dd = max(int(d), 1)
    P = np.zeros((dd, n, n))
    c = np.zeros((dd, n))
    W = np.zeros((n, dd * m))
    Pk = np.eye(n)             # Phi^(L-1)
    ck = np.zeros(n)
    for L in range(1, dd + 1):
        W[:, (dd - L) * m:(dd - L + 1) * m] = _mm(Pk, Gam)      # Phi^(L-1) Gamma
        ck = ck + _mm(Pk, gam[:, None])[:, 0]
        c[L - 1] = ck
        Pk = _mm(Phi, Pk)
        P[L - 1] = Pk
    return P, W, c


def tagged_window_operators(design: ObserverDesign, k: int, dtype=np.float32):
    """The delay window with reset ``k`` as its only tag, as one operator per tag position.

    For a reset without ``R_e`` and ``E_e`` (in ``dtype``; otherwise ``None`` is returned: the
    window is then run as runs and the sparse reset). With the tag after buffered input ``j``
    (``L₁ = j + 1`` samples of the source mode, the reset, ``L₂ = d − L₁`` of the target):

    .. math:: \\hat x = P'_{L_2} (R (P_{L_1} x_c + W_{L_1} u_{0..j} + c_{L_1}) + r)
                       + W'_{L_2} u_{j+1..d-1} + c'_{L_2} = G_j [x_c; u_0; …; u_{d-1}] + g_j,

    and ``e_now = e + O_j [x_c; u] + o_j`` (``O_j = [E P_{L_1}, E W_{L_1}, 0]``, ``o_j = E c_{L_1} + s``),
    formed in float64 and rounded once to ``dtype``. Returns a list over ``j`` of
    ``(G_j, g_j, offsets)``: ``G_j`` (n_target × (n_source + d·m)), ``g_j`` (n_target), ``offsets``
    the ``(channel, row, constant)`` of the offset channels whose row or constant is not all
    zero (the same channels for every ``j``: those of ``[E s]``), so a tagged window costs one
    matvec instead of two plus the reset; and ``(Q, q)``, the delayed filter's sample that meets
    the reset, ``x⁺ = R (Φ x_c + Γ u_0 + γ) + r = Q [x_c; u_0] + q`` (its offsets are those of
    ``j = 0``). Returns ``(windows, (Q, q))``.
    """
    f = np.dtype(dtype).type
    rs = design.resets[k]
    if np.any(rs.R_e.astype(f) != 0) or np.any(rs.E_e.astype(f) != 0) or design.d < 1:
        return None
    src, tgt = design.modes[rs.source], design.modes[rs.target]
    d, m = design.d, design.m
    Ps, Ws, cs = delay_operators(src, d)
    Pt, Wt, ct = delay_operators(tgt, d)
    R, r, E, s = (np.asarray(a, np.float64) for a in (rs.R, rs.r, rs.E, rs.s))
    chans = [i for i in range(design.ny) if np.any(E[i].astype(f) != 0) or f(s[i]) != 0]
    out = []
    for j in range(d):
        L1, L2 = j + 1, d - 1 - j
        P1, W1, c1 = Ps[L1 - 1], Ws[:, (d - L1) * m:], cs[L1 - 1]
        if L2:
            P2, W2, c2 = Pt[L2 - 1], Wt[:, (d - L2) * m:], ct[L2 - 1]
        else:
            P2, W2, c2 = np.eye(tgt.n), np.zeros((tgt.n, 0)), np.zeros(tgt.n)
        G = np.hstack([_mm(P2, R, P1), _mm(P2, R, W1), W2])
        g = _mm(P2, _mm(R, c1[:, None])[:, 0][:, None] + r[:, None])[:, 0] + c2
        O = np.hstack([_mm(E, P1), _mm(E, W1), np.zeros((design.ny, L2 * m))])
        o = _mm(E, c1[:, None])[:, 0] + s
        out.append((G.astype(f), g.astype(f), [(i, O[i].astype(f), f(o[i])) for i in chans]))
    Q = np.hstack([_mm(R, Ps[0]), _mm(R, Ws[:, (d - 1) * m:])])
    q = _mm(R, cs[0][:, None])[:, 0] + r
    return out, (Q.astype(f), q.astype(f))


class FloatObserver:
    """Runtime of an :class:`ObserverDesign` in floating point.

    Parameters
    ----------
    design : ObserverDesign
    dtype : numpy dtype
        ``np.float64`` (the reference) or ``np.float32`` (mirrors the C float variant
        bit-exactly: float32 tables, the C summation order, one rounding per operation).
    mode : str
        Initial mode.
    """

    def __init__(self, design: ObserverDesign, dtype=np.float64, mode: str | None = None):
        self.design = design
        self.dtype = np.dtype(dtype)
        if self.dtype not in (np.float64, np.float32):
            raise ValueError(f"dtype: must be float64 or float32, got {dtype!r}")
        f = self.dtype.type
        self._m = []
        for md in design.modes:
            P, W, c = delay_operators(md, design.d)
            c = c.astype(f)
            self._m.append(dict(P=P.astype(f), W=W.astype(f), c=c if np.any(c != 0) else None,
                                C=md.C.astype(f), D=_nonzero_or_none(md.D.astype(f)), L=md.L.astype(f),
                                out=output_rows(md.C, md.D, self.dtype)))
        # resets on (x, e): map R x + R_e e + r, offset E x + E_e e + s, as the runtime's rows
        self._r = [reset_rows(rs, self.dtype) for rs in design.resets]
        # a window whose only tag is such a reset: one operator (None: runs and the reset)
        self._w, self._wq = [], []
        for k in range(len(design.resets)):
            w = tagged_window_operators(design, k, self.dtype)
            self._w.append(None if w is None else w[0])
            self._wq.append(None if w is None else w[1])
        self._w_const = [w is not None and any(np.any(g != 0) for _, g, _ in w) for w in self._w]
        self.init(mode or design.modes[0].name)

    def init(self, mode: str, x0=None, e0=None) -> None:
        """Start in ``mode`` with prior ``x0`` (zeros) and output offset ``e0`` (zeros)."""
        d = self.design
        q = d.mode_index(mode)
        n = d.modes[q].n
        self.mode = q            # mode of the current estimate
        self.mode_delayed = q    # mode of the delayed filter
        self.xp = np.zeros(n, self.dtype) if x0 is None else np.asarray(x0, self.dtype).copy()
        if self.xp.shape != (n,):
            raise ValueError(f"x0: expected {n} values for mode {mode!r}, got {np.shape(x0)}")
        self.xc = self.xp.copy()
        self.e = np.zeros(d.ny, self.dtype) if e0 is None else np.asarray(e0, self.dtype).copy()
        self.ubuf = np.zeros((d.d, d.m), self.dtype)
        self.tags = [-1] * d.d
        self.e_now = self.e.copy()
        self.status = 0

    def step(self, y) -> np.ndarray:
        """Correct the delayed filter with the reading ``y`` and return the current estimate."""
        d = self.design
        f = self.dtype.type
        valid, st = measurement_validity(d, np.asarray(y, self.dtype), self.dtype == np.float32)
        M = self._m[self.mode_delayed]
        # D u_{k-d} is left out when D = 0 (as the C table does; with d = 0 it must be)
        # (the measured states copied, the other channels as one block: output_rows)
        yh = output_mv(M["out"], M["C"], self.xp, M["D"], self.ubuf[0] if M["D"] is not None else None)
        yv = np.where(valid, np.asarray(y, self.dtype), 0).astype(self.dtype)
        nu = np.where(valid, (yv - yh) - self.e, f(0)).astype(self.dtype)
        if valid.any():
            self.xc = self.xp + _mv(M["L"], nu)
        else:
            self.xc = self.xp.copy()
        # delay prediction: one operator per run of inputs without a reset tag (see
        # delay_operators), then the tagged reset; the order of empc_obs_step_f32
        x, q = self.xc, self.mode_delayed
        e_now = self.e.copy()
        pos = 0
        tagged = [(j, t) for j, t in enumerate(self.tags) if t >= 0]
        if len(tagged) == 1 and self._w[tagged[0][1]] is not None:
            # the window with its only tag as one operator (tagged_window_operators)
            j, k = tagged[0]
            G, g, offsets = self._w[k][j]
            n = self.xc.size
            x = _mv(G[:, :n], self.xc, G[:, n:], np.ravel(self.ubuf), g if self._w_const[k] else None)
            e_now = self._window_offsets(offsets, e_now)
            pos = d.d
        while pos < d.d:
            end = pos
            while end + 1 < d.d and self.tags[end] < 0:
                end += 1
            x = self._segment(q, end + 1 - pos, x, self.ubuf[pos:end + 1])
            if self.tags[end] >= 0:
                x, e_now, q = self._reset(self.tags[end], x, e_now)
            pos = end + 1
        self.e_now = e_now
        self.status = st
        return x

    def reset(self, name: str, xhat) -> np.ndarray:
        """Switch mode by reset ``name``; returns the mapped estimate ``R x̂ + r``.

        Raises ``ValueError`` when the reset does not start from the current mode or a reset
        is already pending at this sample.
        """
        d = self.design
        k = d.reset_index(name)
        rs = d.resets[k]
        if rs.source != self.mode:
            raise ValueError(f"reset: {name!r} starts in {d.modes[rs.source].name!r}, "
                             f"the observer is in {d.modes[self.mode].name!r}")
        if d.d and self.tags[-1] >= 0:
            raise ValueError(f"reset: {name!r}: a reset is already pending at this sample")
        out, self.e_now, _ = self._reset(k, np.asarray(xhat, self.dtype), self.e_now)
        if d.d:
            self.tags[-1] = k
        else:
            self.e = self.e_now.copy()
            self.mode_delayed = rs.target
            self.xc = out.copy()
        self.mode = rs.target
        return out

    def _segment(self, q: int, L: int, x: np.ndarray, U: np.ndarray) -> np.ndarray:
        """``L`` samples of mode ``q`` from ``x`` with inputs ``U`` (L×m) as one operator:
        :math:`P_L x + W_L\\,\\mathrm{vec}(U) + c_L` (``segment_f32``)."""
        M = self._m[q]
        m = self.design.m
        dd = M["P"].shape[0]
        c = None if M["c"] is None else M["c"][L - 1]
        return _mv(M["P"][L - 1], x, M["W"][:, (dd - L) * m:], np.ravel(U), c)

    def _reset(self, k: int, x: np.ndarray, e: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
        """Reset ``k`` on ``(x, e)``: returns ``(x⁺, e⁺, target)`` (``apply_reset_f32``): the rows
        of :func:`reset_rows`, each a sequential sum from +0 over its nonzero terms (the order
        of the dense row, the exact zeros left out) plus its constant; copy rows are exact
        copies and all-zero offset rows leave ``e`` as it is."""
        copy, rows, _ = self._r[k]
        dt = self.dtype.type
        inp = np.concatenate([np.asarray(x, self.dtype), np.asarray(e, self.dtype)])
        nt = self.design.modes[self.design.resets[k].target].n
        out = np.zeros(nt, self.dtype)
        e_new = np.array(e, self.dtype, copy=True)
        for i, j in copy:
            out[i] = inp[j]
        for i, terms, c in rows:
            acc = dt(0)
            for j, v in terms:
                acc = dt(acc + dt(v * inp[j]))
            if c is not None:
                acc = dt(acc + c)
            if i < nt:
                out[i] = acc
            else:
                e_new[i - nt] = dt(e[i - nt] + acc)
        return out, e_new, self.design.resets[k].target

    def _window_offsets(self, offsets, e: np.ndarray) -> np.ndarray:
        """``e + O [x_c; u] + o`` on the rows of :func:`tagged_window_operators` (``composed_window_f32``):
        each a sequential sum from +0 over the nonzero coefficients, then the constant."""
        inp = np.concatenate([self.xc, np.ravel(self.ubuf)])
        dt = self.dtype.type
        e = np.array(e, self.dtype, copy=True)
        for i, row, c in offsets:
            acc = dt(0)
            for v, xin in zip(row, inp):
                if v != 0:     # the exact zeros are left out (as the C)
                    acc = dt(acc + dt(v * xin))
            if c != 0:
                acc = dt(acc + c)
            e[i] = dt(e[i] + acc)
        return e

    def input(self, u) -> None:
        """Record the applied input ``u_k`` and propagate the delayed filter one sample."""
        d = self.design
        u = np.asarray(u, self.dtype).ravel()
        if u.shape != (d.m,):
            raise ValueError(f"u: expected {d.m} values, got {u.shape}")
        if not np.all(np.isfinite(u)):   # as the C: a non-finite input is recorded as 0
            u = np.where(np.isfinite(u), u, 0).astype(self.dtype)
            self.status |= STATUS["BAD_ARG"]
        u0 = self.ubuf[0] if d.d else u
        k = self.tags[0] if d.d else -1
        if k >= 0 and self._w[k] is not None:
            # a reset without R_e/E_e: the sample and the reset as one operator (Q, q), the
            # offsets as in the window with the tag after u_{k-d}
            Q, q = self._wq[k]
            n = self.xc.size
            xp = _mv(Q[:, :n], self.xc, Q[:, n:], u0, q if np.any(q != 0) else None)
            self.e = self._window_offsets(self._w[k][0][2], self.e)
            self.mode_delayed = d.resets[k].target
            k = -1
        else:
            xp = self._segment(self.mode_delayed, 1, self.xc, u0)      # Φ x_c + Γ u_{k-d} + γ
        if d.d:
            if k >= 0:
                xp, self.e, self.mode_delayed = self._reset(self.tags[0], xp, self.e)
            self.ubuf[:-1] = self.ubuf[1:]
            self.ubuf[-1] = u
            self.tags = self.tags[1:] + [-1]
        self.xp = xp
