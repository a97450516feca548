"""Float reference of the observer step (float64, or float32 mirroring the C float variant).

One sample of the runtime, in the order the generated controller calls it:

1. :meth:`FloatObserver.step` with the reading :math:`y_k = y(t_{k-d})`: per channel, a
   NaN/±Inf or out-of-range value is not used (its innovation is set to 0, status flag
   ``MEAS_NAN``/``MEAS_RANGE``; with no valid channel the step predicts only,
   ``PREDICT_ONLY``). The delayed prior is corrected,
   :math:`\\hat x_c = \\hat x^- + L\\,\\nu`, :math:`\\nu = y - C\\hat x^- - D u_{k-d} - e`, and the
   current estimate is predicted over the delay with the buffered inputs (and any reset
   tags met on the way). ``e_now`` is the output offset that belongs to that estimate
   (``e`` is the delayed filter's).
2. optionally :meth:`FloatObserver.reset` (a mode switch): maps the returned estimate and tags
   the newest buffered input so the delayed filter applies the same map ``d`` samples later.
3. :meth:`FloatObserver.input` with the input :math:`u_k` the controller applies: propagates
   the delayed filter with :math:`u_{k-d}` (the oldest buffered input) and shifts the buffer.
"""

from __future__ import annotations

import numpy as np

from .design import ObserverDesign

__all__ = ["STATUS", "FloatObserver", "measurement_validity"]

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
    sum) is the order of ``matvec_f32`` in ``c_runtime/empc_observer.c``, so with float32 the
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
        self._m = [dict(Phi=md.Phi.astype(f), Gamma=md.Gamma.astype(f), gamma=md.gamma.astype(f),
                        C=md.C.astype(f), D=md.D.astype(f), L=md.L.astype(f)) for md in design.modes]
        self._r = [dict(R=rs.R.astype(f), r=rs.r.astype(f), E=rs.E.astype(f), s=rs.s.astype(f),
                        Re=rs.R_e.astype(f), Ee=rs.E_e.astype(f)) for rs in design.resets]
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
        if d.d:
            yh = _mv(M["C"], self.xp, M["D"], self.ubuf[0])
        else:
            yh = _mv(M["C"], self.xp)
        yv = np.where(valid, np.asarray(y, self.dtype), 0).astype(self.dtype)
        nu = np.where(valid, (yv - yh) - self.e, f(0)).astype(self.dtype)
        if valid.any():
            self.xc = self.xp + _mv(M["L"], nu)
        else:
            self.xc = self.xp.copy()
        x, q = self.xc, self.mode_delayed
        e_now = self.e.copy()
        for j in range(d.d):
            M = self._m[q]
            x = _mv(M["Phi"], x, M["Gamma"], self.ubuf[j], M["gamma"])
            if self.tags[j] >= 0:
                rs = self._r[self.tags[j]]
                x, e_now = _mv(rs["R"], x, rs["Re"], e_now, rs["r"]), e_now + _mv(rs["E"], x, rs["Ee"], e_now, rs["s"])
                q = d.resets[self.tags[j]].target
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
        R = self._r[k]
        xhat = np.asarray(xhat, self.dtype)
        out = _mv(R["R"], xhat, R["Re"], self.e_now, R["r"])
        self.e_now = self.e_now + _mv(R["E"], xhat, R["Ee"], self.e_now, R["s"])
        if d.d:
            if self.tags[-1] >= 0:
                raise ValueError(f"reset: {name!r}: a reset is already pending at this sample")
            self.tags[-1] = k
        else:
            self.e = self.e_now.copy()
            self.mode_delayed = rs.target
            self.xc = out.copy()
        self.mode = rs.target
        return out

    def _apply_delayed(self, k: int, x: np.ndarray) -> np.ndarray:
        R = self._r[k]
        out = _mv(R["R"], x, R["Re"], self.e, R["r"])
        self.e = self.e + _mv(R["E"], x, R["Ee"], self.e, R["s"])
        self.mode_delayed = self.design.resets[k].target
        return out

    def input(self, u) -> None:
        """Record the applied input ``u_k`` and propagate the delayed filter one sample."""
        d = self.design
        u = np.asarray(u, self.dtype).ravel()
        if u.shape != (d.m,):
            raise ValueError(f"u: expected {d.m} values, got {u.shape}")
        if not np.all(np.isfinite(u)):   # as the C: a non-finite input is recorded as 0
            u = np.where(np.isfinite(u), u, 0).astype(self.dtype)
            self.status |= STATUS["BAD_ARG"]
        M = self._m[self.mode_delayed]
        u0 = self.ubuf[0] if d.d else u
        xp = _mv(M["Phi"], self.xc, M["Gamma"], u0, M["gamma"])
        if d.d:
            if self.tags[0] >= 0:
                xp = self._apply_delayed(self.tags[0], xp)
            self.ubuf[:-1] = self.ubuf[1:]
            self.ubuf[-1] = u
            self.tags = self.tags[1:] + [-1]
        self.xp = xp
