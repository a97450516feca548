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


def measurement_validity(design: ObserverDesign, y) -> tuple[np.ndarray, int]:
    """Per-channel validity of a reading and the status bits it raises.

    A channel is valid when it is finite and ``lo ≤ y ≤ hi``. Returns ``(valid, status)``.
    """
    y = np.asarray(y, dtype=np.float64).ravel()
    if y.size != design.ny:
        raise ValueError(f"y: expected {design.ny} channels, got {y.size}")
    ms = design.measurement
    finite = np.isfinite(y)
    with np.errstate(invalid="ignore"):
        inr = (y >= np.array(ms.lo)) & (y <= np.array(ms.hi))
    valid = finite & inr
    st = 0
    if not finite.all():
        st |= STATUS["MEAS_NAN"]
    if (finite & ~inr).any():
        st |= STATUS["MEAS_RANGE"]
    if not valid.any():
        st |= STATUS["PREDICT_ONLY"]
    return valid, st


class FloatObserver:
    """Runtime of an :class:`ObserverDesign` in floating point.

    Parameters
    ----------
    design : ObserverDesign
    dtype : numpy dtype
        ``np.float64`` (the reference) or ``np.float32`` (mirrors the C float variant: every
        matrix and vector is float32 and each product is rounded to float32).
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
        self._r = [dict(R=rs.R.astype(f), r=rs.r.astype(f), E=rs.E.astype(f), s=rs.s.astype(f))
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
        valid, st = measurement_validity(d, y)
        M = self._m[self.mode_delayed]
        u0 = self.ubuf[0] if d.d else np.zeros(d.m, self.dtype)
        yv = np.where(valid, np.asarray(y, np.float64), 0.0).astype(self.dtype)
        nu = yv - (M["C"] @ self.xp + M["D"] @ u0) - self.e
        nu = np.where(valid, nu, 0).astype(self.dtype)
        self.xc = (self.xp + M["L"] @ nu).astype(self.dtype)
        x, q = self.xc, self.mode_delayed
        e_now = self.e.copy()
        for j in range(d.d):
            M = self._m[q]
            x = (M["Phi"] @ x + M["Gamma"] @ self.ubuf[j] + M["gamma"]).astype(self.dtype)
            if self.tags[j] >= 0:
                rs = self._r[self.tags[j]]
                e_now = (e_now + (rs["E"] @ x + rs["s"])).astype(self.dtype)
                x = (rs["R"] @ x + rs["r"]).astype(self.dtype)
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
        out = (R["R"] @ xhat + R["r"]).astype(self.dtype)
        self.e_now = (self.e_now + (R["E"] @ xhat + R["s"])).astype(self.dtype)
        if d.d:
            if self.tags[-1] >= 0:
                raise ValueError(f"reset: {name!r}: a reset is already pending at this sample")
            self.tags[-1] = k
        else:
            self._apply_delayed(k, self.xc)
            self.xc = out.copy()
        self.mode = rs.target
        return out

    def _apply_delayed(self, k: int, x: np.ndarray) -> np.ndarray:
        R = self._r[k]
        self.e = (self.e + (R["E"] @ x + R["s"])).astype(self.dtype)
        self.mode_delayed = self.design.resets[k].target
        return (R["R"] @ x + R["r"]).astype(self.dtype)

    def input(self, u) -> None:
        """Record the applied input ``u_k`` and propagate the delayed filter one sample."""
        d = self.design
        u = np.asarray(u, self.dtype).ravel()
        if u.shape != (d.m,):
            raise ValueError(f"u: expected {d.m} values, got {u.shape}")
        M = self._m[self.mode_delayed]
        u0 = self.ubuf[0] if d.d else u
        xp = (M["Phi"] @ self.xc + M["Gamma"] @ u0 + M["gamma"]).astype(self.dtype)
        if d.d:
            if self.tags[0] >= 0:
                xp = self._apply_delayed(self.tags[0], xp)
            self.ubuf[:-1] = self.ubuf[1:]
            self.ubuf[-1] = u
            self.tags = self.tags[1:] + [-1]
        self.xp = xp
