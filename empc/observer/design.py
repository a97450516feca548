"""Steady-state Kalman observer design per mode, with a whole-sample measurement delay.

For each mode :math:`q` the observer uses the ZOH model at :math:`T_s`

.. math::  x_{k+1} = \\Phi_q x_k + \\Gamma_q u_k + \\gamma_q + w_k, \\qquad
           y_k = C_q x_k + D_q u_k + e_q + v_k,

with :math:`w_k \\sim \\mathcal N(0, Q_w)`, :math:`v_k \\sim \\mathcal N(0, R_v)`,
:math:`R_v = \\mathrm{diag}(\\sigma^2)`. The prior covariance :math:`P` solves the discrete
algebraic Riccati equation

.. math::  P = \\Phi P \\Phi^\\top - \\Phi P C^\\top (C P C^\\top + R_v)^{-1} C P \\Phi^\\top + Q_w,

and the filter-form gain is :math:`L = P C^\\top (C P C^\\top + R_v)^{-1}`, so the corrected
estimate is :math:`\\hat x_{k|k} = \\hat x_{k|k-1} + L(y_k - C\\hat x_{k|k-1} - D u_k - e)` and the
estimation error of the corrected estimate evolves with :math:`(I - LC)\\Phi`.

Delay. The reading received at sample :math:`k` is :math:`y(t_{k-d})`. The filter runs on the
delayed time :math:`k-d`; the last :math:`d` inputs are kept in a buffer and the estimate of
the current state is the prediction over the delay with the inputs already applied,

.. math::  \\hat x_k = \\Phi^d \\hat x_{k-d|k-d} + \\sum_{j=0}^{d-1}\\Phi^{d-1-j}(\\Gamma u_{k-d+j} + \\gamma).

The state the controller sees is the plant state :math:`\\hat x_k` (not enlarged).

Resets. A mode switch :math:`q \\to q'` maps the estimate by an affine map
:math:`x^+ = R x + R_e e + r` and the runtime output offset by :math:`e^+ = e + E x + E_e e + s`
(``x``, ``e`` the pre-switch estimate and offset). A switch requested at sample :math:`k` acts between :math:`u_{k-1}` and
:math:`u_k`; it is stored as a tag on the newest buffered input and applied again inside the
delay prediction and, :math:`d` samples later, to the delayed filter itself, so the estimate the
controller sees jumps by exactly the reset and the filter meets the switch at the right
(delayed) time.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.linalg import solve_discrete_are

from ..canonical import GAIN_ROW_BITS, canonical_rows, refine_dare
from ..discretise import delay_samples, zoh

__all__ = [
    "MeasurementSpec", "ModeSpec", "ResetSpec", "ObserverMode", "ObserverReset",
    "ObserverDesign", "kalman_gain", "design_observer",
]


def _finite(a, shape, where: str) -> np.ndarray:
    try:
        arr = np.array(a, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{where}: not numeric: {a!r}") from None
    if shape is not None:
        if arr.ndim == 1 and len(shape) == 2 and shape[1] == 1 and arr.size == shape[0]:
            arr = arr.reshape(shape)
        if arr.shape != tuple(shape):
            raise ValueError(f"{where}: expected shape {tuple(shape)}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{where}: contains a non-finite value: {arr!r}")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True)
class MeasurementSpec:
    """The measured channels.

    Parameters
    ----------
    names : tuple of str
        Channel names, in the order of the measurement vector.
    sigma : tuple of float
        Noise standard deviation per channel (> 0), so :math:`R_v = \\mathrm{diag}(\\sigma^2)`.
    lo, hi : tuple of float
        Valid range per channel. A reading outside ``[lo, hi]`` (or NaN/Inf) is not used
        for the correction at that sample.
    delay : float
        Measurement delay [s]; must be a whole number of samples.
    """

    names: tuple[str, ...]
    sigma: tuple[float, ...]
    lo: tuple[float, ...]
    hi: tuple[float, ...]
    delay: float = 0.0

    def __post_init__(self) -> None:
        n = len(self.names)
        if n == 0:
            raise ValueError("measurement.names: at least one channel is needed")
        for fld in ("sigma", "lo", "hi"):
            vals = tuple(float(v) for v in getattr(self, fld))
            if len(vals) != n:
                raise ValueError(f"measurement.{fld}: {len(vals)} values for {n} channels {self.names}")
            for nm, v in zip(self.names, vals):
                if not np.isfinite(v):
                    raise ValueError(f"measurement.{fld}.{nm}: must be finite, got {v!r}")
            object.__setattr__(self, fld, vals)
        for nm, s, lo, hi in zip(self.names, self.sigma, self.lo, self.hi):
            if not s > 0:
                raise ValueError(f"measurement.sigma.{nm}: must be > 0, got {s!r}")
            if not lo < hi:
                raise ValueError(f"measurement.lo/hi.{nm}: need lo < hi, got [{lo!r}, {hi!r}]")
        if not (np.isfinite(self.delay) and self.delay >= 0):
            raise ValueError(f"measurement.delay: must be finite and >= 0, got {self.delay!r}")

    @property
    def ny(self) -> int:
        return len(self.names)


@dataclass(frozen=True)
class ModeSpec:
    """One continuous-time mode given to :func:`design_observer`.

    ``dx/dt = A x + B u + c``, ``y = C x + D u`` (rows of ``C`` in the order of the
    :class:`MeasurementSpec`). ``x_range`` is the symmetric magnitude bound of each state used
    for the fixed-point scaling; ``Qw`` the discrete process-noise covariance per sample
    (n×n, or a vector of its diagonal). ``x_oper`` (n × 2, ``[lo, hi]`` per state, inside
    ``±x_range``) is the operating box over which the overflow analysis must show that no
    operator saturates (default: ``±x_range``).
    """

    name: str
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    Qw: np.ndarray
    x_range: tuple[float, ...]
    state_names: tuple[str, ...] = ()
    c: np.ndarray | None = None
    x_oper: np.ndarray | None = None


@dataclass(frozen=True)
class ResetSpec:
    """A mode switch ``source → target``, affine in the estimate and the output offset:

    ``x⁺ = R x + R_e e + r``, ``e⁺ = e + E x + E_e e + s``.

    ``R_e``/``E_e`` (default 0) let a switch read information kept in the offset, e.g. the
    frozen joint angle ``θ_f`` when leaving a hold mode. ``domain`` (n_source × 2,
    ``[lo, hi]`` per state) and ``e_domain`` (ny × 2) bound the states and offsets where the
    supervisor applies the switch (used only by the overflow analysis; defaults: the source's
    operating box and the measurement ranges).
    """

    name: str
    source: str
    target: str
    R: np.ndarray
    r: np.ndarray | None = None
    E: np.ndarray | None = None
    s: np.ndarray | None = None
    domain: np.ndarray | None = None
    R_e: np.ndarray | None = None
    E_e: np.ndarray | None = None
    e_domain: np.ndarray | None = None


@dataclass(frozen=True)
class ObserverMode:
    """A designed mode: discrete model, noise covariances and the steady-state gain.

    Attributes
    ----------
    name : str
    Phi, Gamma, gamma : ndarray
        ZOH model :math:`x^+ = \\Phi x + \\Gamma u + \\gamma`.
    C, D : ndarray
        Output map :math:`y = Cx + Du + e` (``e`` is the runtime offset).
    Qw, Rv : ndarray
        Process and measurement noise covariances.
    P : ndarray
        Stabilising DARE solution (prior covariance).
    L : ndarray
        Filter-form gain :math:`PC^\\top(CPC^\\top+R_v)^{-1}`.
    Phi_d : ndarray
        :math:`\\Phi^d` (delay prediction).
    x_range : tuple of float
        Magnitude bound per state (fixed-point scaling).
    state_names : tuple of str
    rho : float
        Spectral radius of the error dynamics :math:`(I-LC)\\Phi` (< 1).
    x_oper : ndarray (n, 2)
        Operating box ``[lo, hi]`` per state (overflow analysis).
    """

    name: str
    Phi: np.ndarray
    Gamma: np.ndarray
    gamma: np.ndarray
    C: np.ndarray
    D: np.ndarray
    Qw: np.ndarray
    Rv: np.ndarray
    P: np.ndarray
    L: np.ndarray
    Phi_d: np.ndarray
    x_range: tuple[float, ...]
    state_names: tuple[str, ...]
    rho: float
    x_oper: np.ndarray

    @property
    def n(self) -> int:
        return self.Phi.shape[0]

    @property
    def error_dynamics(self) -> np.ndarray:
        """:math:`(I - LC)\\Phi`, the error map of the corrected (delayed) estimate."""
        return (np.eye(self.n) - self.L @ self.C) @ self.Phi


@dataclass(frozen=True)
class ObserverReset:
    """A designed reset ``source → target`` (indices into :attr:`ObserverDesign.modes`)."""

    name: str
    source: int
    target: int
    R: np.ndarray
    r: np.ndarray
    E: np.ndarray
    s: np.ndarray
    domain: np.ndarray
    R_e: np.ndarray
    E_e: np.ndarray
    e_domain: np.ndarray


@dataclass(frozen=True)
class ObserverDesign:
    """All modes, resets and the measurement description of one observer.

    Attributes
    ----------
    name : str
        Identifier (C prefix of generated code).
    modes : tuple of ObserverMode
    resets : tuple of ObserverReset
    measurement : MeasurementSpec
    Ts : float
    d : int
        Delay in samples.
    u_range : tuple of float
        Magnitude bound per input (fixed-point scaling of the input buffer).
    """

    name: str
    modes: tuple[ObserverMode, ...]
    resets: tuple[ObserverReset, ...]
    measurement: MeasurementSpec
    Ts: float
    d: int
    u_range: tuple[float, ...]
    inputs: Mapping[str, object] = field(default_factory=dict, compare=False, repr=False)

    @property
    def ny(self) -> int:
        return self.measurement.ny

    @property
    def m(self) -> int:
        return len(self.u_range)

    @property
    def nx_max(self) -> int:
        return max(md.n for md in self.modes)

    def mode_index(self, name: str) -> int:
        for i, md in enumerate(self.modes):
            if md.name == name:
                return i
        raise ValueError(f"mode: unknown mode {name!r}; known: {[md.name for md in self.modes]}")

    def reset_index(self, name: str) -> int:
        for i, rs in enumerate(self.resets):
            if rs.name == name:
                return i
        raise ValueError(f"reset: unknown reset {name!r}; known: {[rs.name for rs in self.resets]}")


def kalman_gain(Phi: np.ndarray, C: np.ndarray, Qw: np.ndarray, Rv: np.ndarray,
                scale: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Steady-state Kalman filter for :math:`(\\Phi, C, Q_w, R_v)`.

    The DARE is solved in the scaled coordinates :math:`z = S^{-1}x`, ``S = diag(scale)``
    (default: the state ranges' role is played by ``sqrt(diag Qw)``), because the physical
    states span several decades.

    Returns
    -------
    L : ndarray (n, ny)
        Filter-form gain :math:`P C^\\top (C P C^\\top + R_v)^{-1}`.
    P : ndarray (n, n)
        Prior covariance, the stabilising solution of the DARE (module docstring).

    Raises
    ------
    ValueError
        If the DARE has no stabilising solution (undetectable pair, or a unit-circle mode
        not reached by the process noise) or the error dynamics are not stable.
    """
    n = Phi.shape[0]
    # A state scaling makes the Riccati solve well conditioned (states span 1e-1 .. 1e4).
    if scale is None:
        scale = np.sqrt(np.maximum(np.abs(np.diag(Qw)), 1e-300))
    scale = np.asarray(scale, float)
    Tm = np.diag(1.0 / scale)  # x = S z with S = diag(scale)
    Ps = np.diag(scale)
    Phi_s = Tm @ Phi @ Ps
    C_s = C @ Ps
    Q_s = Tm @ Qw @ Tm
    try:
        Pz = solve_discrete_are(Phi_s.T, C_s.T, Q_s, Rv)
        Pz = refine_dare(Phi_s, C_s, Q_s, Rv, Pz)  # QZ is kernel-dependent at 1e-7: empc.canonical
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise ValueError(f"Qw/Rv: the Riccati equation has no stabilising solution ({exc})") from None
    P = Ps @ Pz @ Ps
    P = 0.5 * (P + P.T)
    S = C @ P @ C.T + Rv
    L = np.linalg.solve(S, C @ P).T
    Ae = (np.eye(n) - L @ C) @ Phi
    rho = float(max(abs(np.linalg.eigvals(Ae))))
    if not rho < 1.0:
        raise ValueError(f"Qw/Rv: error dynamics not stable (spectral radius {rho!r})")
    return L, P


def design_observer(name: str, modes: Sequence[ModeSpec], measurement: MeasurementSpec,
                    Ts: float, u_range: Sequence[float], resets: Sequence[ResetSpec] = ()
                    ) -> ObserverDesign:
    """Design a steady-state Kalman observer for every mode.

    Parameters
    ----------
    name : str
        A C identifier (prefix of the generated code).
    modes : sequence of ModeSpec
        Continuous-time modes; all must have the same number of inputs, and ``C`` rows must
        match ``measurement``.
    measurement : MeasurementSpec
        Channels, noise, valid ranges and the delay (a whole number of samples).
    Ts : float
        Sample time [s].
    u_range : sequence of float
        Magnitude bound of each input.
    resets : sequence of ResetSpec
        Mode switches the supervisor may request.

    Returns
    -------
    ObserverDesign

    Raises
    ------
    ValueError
        Naming the field and the value for any inconsistent input.
    """
    if not (isinstance(name, str) and name.isidentifier() and name.isascii()):
        raise ValueError(f"name: must be an ASCII C identifier, got {name!r}")
    if not (np.isfinite(Ts) and Ts > 0):
        raise ValueError(f"Ts: must be a positive finite number, got {Ts!r}")
    d, rem = delay_samples(measurement.delay, Ts)
    if rem != 0.0:
        raise ValueError(f"measurement.delay: {measurement.delay!r} s is not a whole number of Ts={Ts!r} s")
    if d > 32:
        raise ValueError(f"measurement.delay: {d} samples exceeds the runtime limit of 32")
    if not modes:
        raise ValueError("modes: at least one mode is needed")
    u_range = tuple(float(v) for v in u_range)
    m = len(u_range)
    if m == 0 or not all(np.isfinite(v) and v > 0 for v in u_range):
        raise ValueError(f"u_range: need positive finite bounds, got {u_range!r}")
    ny = measurement.ny
    Rv = np.diag(np.square(measurement.sigma))
    out: list[ObserverMode] = []
    names: list[str] = []
    for k, ms in enumerate(modes):
        where = f"modes[{k}]({ms.name})"
        if ms.name in names:
            raise ValueError(f"{where}.name: duplicate mode name {ms.name!r}")
        names.append(ms.name)
        A = _finite(ms.A, None, f"{where}.A")
        if A.ndim != 2 or A.shape[0] != A.shape[1]:
            raise ValueError(f"{where}.A: must be square, got shape {A.shape}")
        n = A.shape[0]
        B = _finite(ms.B, (n, m), f"{where}.B")
        C = _finite(ms.C, (ny, n), f"{where}.C")
        D = _finite(ms.D, (ny, m), f"{where}.D")
        c = None if ms.c is None else _finite(ms.c, (n,), f"{where}.c")
        if d == 0 and np.any(D != 0):
            raise ValueError(f"{where}.D: must be 0 without a measurement delay (u_k is not known "
                             f"when y_k is read), got {D.tolist()!r}")
        Qw = np.array(ms.Qw, dtype=float)
        if Qw.ndim == 1:
            Qw = np.diag(Qw)
        Qw = _finite(Qw, (n, n), f"{where}.Qw")
        if not np.allclose(Qw, Qw.T) or np.min(np.linalg.eigvalsh(Qw)) < 0:
            raise ValueError(f"{where}.Qw: must be symmetric positive semidefinite, got {Qw!r}")
        xr = tuple(float(v) for v in ms.x_range)
        if len(xr) != n or not all(np.isfinite(v) and v > 0 for v in xr):
            raise ValueError(f"{where}.x_range: need {n} positive finite bounds, got {ms.x_range!r}")
        sn = tuple(ms.state_names) or tuple(f"x{j}" for j in range(n))
        if len(sn) != n:
            raise ValueError(f"{where}.state_names: {len(sn)} names for {n} states")
        if ms.x_oper is None:
            xo = np.array([[-v, v] for v in xr])
        else:
            xo = np.array(_finite(ms.x_oper, (n, 2), f"{where}.x_oper"))
            if np.any(xo[:, 0] > xo[:, 1]) or np.any(np.abs(xo).max(axis=1) > np.array(xr)):
                raise ValueError(f"{where}.x_oper: need lo <= hi inside ±x_range, got {xo.tolist()!r}")
        xo.setflags(write=False)
        Phi, Gam, gam = zoh(A, B, Ts, c)
        try:
            L, P = kalman_gain(Phi, C, Qw, Rv, np.array(xr))
        except ValueError as exc:
            raise ValueError(f"{where}.{exc}") from None
        # the gain's rows on a grid of their scale over the innovation range: empc.canonical
        ylim = np.maximum(np.abs(measurement.lo), np.abs(measurement.hi))
        L, _ = canonical_rows(L, np.where(ylim > 0, ylim, 1.0), bits=GAIN_ROW_BITS)
        Ae = (np.eye(n) - L @ C) @ Phi
        rho = float(max(abs(np.linalg.eigvals(Ae))))
        arrs = [Phi, Gam, gam, L, P, np.linalg.matrix_power(Phi, d)]
        for a in arrs:
            a.setflags(write=False)
        out.append(ObserverMode(ms.name, Phi, Gam, gam, C, D, Qw, Rv, P, L, arrs[-1], xr, sn, rho, xo))
    rs_out: list[ObserverReset] = []
    rnames: list[str] = []
    for k, rs in enumerate(resets):
        where = f"resets[{k}]({rs.name})"
        if rs.name in rnames:
            raise ValueError(f"{where}.name: duplicate reset name {rs.name!r}")
        rnames.append(rs.name)
        if rs.source not in names:
            raise ValueError(f"{where}.source: unknown mode {rs.source!r}")
        if rs.target not in names:
            raise ValueError(f"{where}.target: unknown mode {rs.target!r}")
        i, j = names.index(rs.source), names.index(rs.target)
        ns, nt = out[i].n, out[j].n
        R = _finite(rs.R, (nt, ns), f"{where}.R")
        r = _finite(np.zeros(nt) if rs.r is None else rs.r, (nt,), f"{where}.r")
        E = _finite(np.zeros((ny, ns)) if rs.E is None else rs.E, (ny, ns), f"{where}.E")
        s = _finite(np.zeros(ny) if rs.s is None else rs.s, (ny,), f"{where}.s")
        dom = out[i].x_oper if rs.domain is None else _finite(rs.domain, (ns, 2), f"{where}.domain")
        Re = _finite(np.zeros((nt, ny)) if rs.R_e is None else rs.R_e, (nt, ny), f"{where}.R_e")
        Ee = _finite(np.zeros((ny, ny)) if rs.E_e is None else rs.E_e, (ny, ny), f"{where}.E_e")
        ylim = np.maximum(np.abs(measurement.lo), np.abs(measurement.hi))
        edom = (np.column_stack([-ylim, ylim]) if rs.e_domain is None
                else _finite(rs.e_domain, (ny, 2), f"{where}.e_domain"))
        rs_out.append(ObserverReset(rs.name, i, j, R, r, E, s, dom, Re, Ee, edom))
    inputs = {
        "name": name, "Ts": float(Ts), "u_range": list(u_range),
        "measurement": {"names": list(measurement.names), "sigma": list(measurement.sigma),
                        "lo": list(measurement.lo), "hi": list(measurement.hi),
                        "delay": float(measurement.delay)},
        "modes": [{"name": ms.name, "A": np.asarray(ms.A, float).tolist(),
                   "B": np.asarray(ms.B, float).tolist(), "C": np.asarray(ms.C, float).tolist(),
                   "D": np.asarray(ms.D, float).tolist(), "Qw": np.asarray(md.Qw).tolist(),
                   "c": None if ms.c is None else np.asarray(ms.c, float).tolist(),
                   "x_range": list(md.x_range), "state_names": list(md.state_names),
                   "x_oper": md.x_oper.tolist()}
                  for ms, md in zip(modes, out)],
        "resets": [{"name": r.name, "source": out[r.source].name, "target": out[r.target].name,
                    "R": r.R.tolist(), "r": r.r.tolist(), "E": r.E.tolist(), "s": r.s.tolist(),
                    "domain": r.domain.tolist(), "R_e": r.R_e.tolist(), "E_e": r.E_e.tolist(),
                    "e_domain": np.asarray(r.e_domain).tolist()}
                   for r in rs_out],
    }
    return ObserverDesign(name, tuple(out), tuple(rs_out), measurement, float(Ts), d, u_range, inputs)
