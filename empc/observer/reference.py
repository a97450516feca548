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

from .design import ObserverDesign

__all__ = ["STATUS", "FloatObserver", "measurement_validity", "delay_operators"]

#: Status bits, mirrored from ``c_runtime/empc_types.h``.
STATUS = {
    "OK": 0,
    "SATURATED": 1 << 0,
    "MEAS_NAN": 1 << 1,
    "MEAS_RANGE": 1 << 2,
    "PREDICT_ONLY": 1 << 3,
    "BAD_ARG": 1 << 4,
}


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
    sum, starting from ``+0``) is the order of ``mv_f32`` in ``c_runtime/empc_observer.c``
    (which carries several rows at once but never reassociates a row), so with float32 the
    result is bit-identical to the C compiled without floating-point contraction.
    """
    dt = A.dtype.type
    acc = np.zeros(A.shape[0], A.dtype)
    for j in range(A.shape[1]):
        acc = acc + A[:, j] * dt(x[j])
    if B is not None:
        for j in range(B.shape[1]):
            acc = acc + B[:, j] * dt(u[j])
    if c is not None:
        acc = acc + c
    return acc


def _mv_sparse(A: np.ndarray, a: np.ndarray, B: np.ndarray, b: np.ndarray,
               c: np.ndarray | None) -> np.ndarray:
    """``A a + B b + c`` as ``sp_f32`` in ``c_runtime/empc_observer.c`` evaluates a sparse operator.

    Column by column like :func:`_mv` (``A`` columns, then ``B`` columns, then ``c``), but a
    product is added only where the matrix entry is not exactly zero (the C stores only
    those entries); ``c`` is ``None`` when it is all zero (the C table leaves it out).
    """
    dt = A.dtype.type
    acc = np.zeros(A.shape[0], A.dtype)
    for M, v in ((A, a), (B, b)):
        for j in range(M.shape[1]):
            nz = M[:, j] != 0
            if nz.any():
                acc = np.where(nz, acc + M[:, j] * dt(v[j]), acc)
    if c is not None:
        acc = acc + c
    return acc


def _nonzero_or_none(c: np.ndarray) -> np.ndarray | None:
    return c if np.any(c != 0) else None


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
    float64 (:math:`\\Phi^{k+1} = \\Phi\\,\\Phi^k`) and rounded once to the runtime's precision.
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
        W[:, (dd - L) * m:(dd - L + 1) * m] = Pk @ Gam      # Phi^(L-1) Gamma
        ck = ck + Pk @ gam
        c[L - 1] = ck
        Pk = Phi @ Pk
        P[L - 1] = Pk
    return P, W, c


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
                                C=md.C.astype(f), D=_nonzero_or_none(md.D.astype(f)), L=md.L.astype(f)))
        # resets on (x, e): map R x + R_e e + r, offset E x + E_e e + s (sparse in the C)
        self._r = [dict(R=rs.R.astype(f), Re=rs.R_e.astype(f), r=_nonzero_or_none(rs.r.astype(f)),
                        E=rs.E.astype(f), Ee=rs.E_e.astype(f), s=_nonzero_or_none(rs.s.astype(f)))
                   for rs in design.resets]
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
        yh = _mv(M["C"], self.xp, M["D"], self.ubuf[0]) if M["D"] is not None else _mv(M["C"], self.xp)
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
        """Reset ``k`` on ``(x, e)``: returns ``(x⁺, e⁺, target)`` (``apply_reset_f32``)."""
        R = self._r[k]
        out = _mv_sparse(R["R"], x, R["Re"], e, R["r"])
        e_new = e + _mv_sparse(R["E"], x, R["Ee"], e, R["s"])
        return out, e_new, self.design.resets[k].target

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
        xp = self._segment(self.mode_delayed, 1, self.xc, u0)      # Φ x_c + Γ u_{k-d} + γ
        if d.d:
            if self.tags[0] >= 0:
                xp, self.e, self.mode_delayed = self._reset(self.tags[0], xp, self.e)
            self.ubuf[:-1] = self.ubuf[1:]
            self.ubuf[-1] = u
            self.tags = self.tags[1:] + [-1]
        self.xp = xp
