"""Fixed-point observer: Q-formats, quantised affine operators, a bit-exact model of the C.

Scaling. Every vector entry is a signed 32-bit integer ``X`` standing for the value
:math:`x = X\\,2^{E-31}` (a Q31 fraction of the power-of-two range :math:`2^E`). The exponent
of each state, input and measurement channel is chosen from its configured magnitude bound
``r``: :math:`E = \\lfloor\\log_2 r\\rfloor + 1`, so :math:`r < 2^E` (per-state power-of-two
scaling: a 0.1 rad angle and a 6000 rad/s speed both use the full 32 bits).

Affine operators. Each matrix step of the observer is ``out = M in + b`` with physical
``M`` (n_out×n_in). In integer units the entries are :math:`M'_{ij} = M_{ij}2^{E^{in}_j -
E^{out}_i}` and the bias :math:`b'_i = b_i 2^{31-E^{out}_i}`. Row ``i`` is stored as Q31
fractions with one shift (fraction plus shift),

.. math::  F_{ij} = \\mathrm{rnd}(M'_{ij} 2^{31-s_i}),\\quad
           B_i = \\mathrm{rnd}(b'_i 2^{62 - s_i}),\\quad
           \\mathrm{OUT}_i = \\mathrm{sat}\\big(\\mathrm{rnd}((\\textstyle\\sum_j F_{ij}IN_j + B_i)\\,2^{-(31-s_i)})\\big),

where :math:`s_i` is the smallest integer with :math:`\\sum_j|F_{ij}|\\,2^{31} + |B_i| \\le 2^{62}`.
The int64 accumulator therefore **cannot overflow for any input**
(:math:`|IN_j| < 2^{31}`), whatever the data. The right shift ``31 − s_i`` is in ``[0, 62]``.

Rounding rule (the only one, mirrored in ``c_runtime/empc_fixed.c``): **round half away from
zero, then saturate** symmetrically to :math:`[-(2^{31}-1), 2^{31}-1]`, raising the
``SATURATED`` status bit. For an integer accumulator ``a`` and shift ``k ≥ 1``:
:math:`\\mathrm{rnd}(a 2^{-k}) = \\mathrm{sign}(a)\\lfloor(|a| + 2^{k-1})2^{-k}\\rfloor`.
Coefficients are rounded from float64 with the same rule. Measurements are converted from
float32 by :math:`Y = \\mathrm{rnd}(y\\,2^{31-E})` in double precision (exact: the product
by a power of two is exact and :math:`|y 2^{31-E}| < 2^{31}` after the range check).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..runtime import Q31_MAX, round_half_away, rshift_round, sat_q31
from .design import ObserverDesign
from .reference import STATUS, delay_operators, measurement_validity

__all__ = [
    "Q31_MAX", "exponent_for", "round_half_away", "rshift_round", "saturate",
    "AffineQ31", "quantise_affine", "FixedMode", "FixedReset", "FixedTables", "quantise_design",
    "FixedObserver", "to_q31", "from_q31",
]

_ACC_MAX = 1 << 62


def exponent_for(r: float, where: str = "range") -> int:
    """Smallest ``E`` with ``r < 2^E`` (``E = floor(log2 r) + 1``)."""
    if not (np.isfinite(r) and r > 0):
        raise ValueError(f"{where}: must be a positive finite bound, got {r!r}")
    e = int(np.floor(np.log2(r))) + 1
    while 2.0 ** (e - 1) > r:  # guard against log2 rounding
        e -= 1
    while not r < 2.0 ** e:
        e += 1
    if not -60 <= e <= 60:
        raise ValueError(f"{where}: bound {r!r} gives exponent {e} outside [-60, 60]")
    return e


def saturate(v) -> tuple[np.ndarray, bool]:
    """:func:`empc.runtime.sat_q31` with one flag: ``(values, any value was clipped)``."""
    v, s = sat_q31(v)
    return v, bool(np.any(s))


def to_q31(x, exps) -> np.ndarray:
    """Convert physical values to Q31 integers in the given exponents (round, saturate)."""
    v = round_half_away(np.asarray(x, np.float64) * np.exp2(31 - np.asarray(exps, np.float64)))
    return np.clip(v, -Q31_MAX, Q31_MAX).astype(np.int64)


def from_q31(X, exps) -> np.ndarray:
    """Physical values of Q31 integers ``X`` in exponents ``exps``."""
    return np.asarray(X, np.float64) * np.exp2(np.asarray(exps, np.float64) - 31)


@dataclass(frozen=True)
class AffineQ31:
    """A quantised affine operator ``OUT = sat(rnd((F·IN + B) 2^-rsh))`` (module docstring).

    Attributes
    ----------
    F : ndarray of int64 (n_out, n_in)
        Q31 fractions, :math:`\\sum_j |F_{ij}| \\le 2^{31}`.
    B : ndarray of int64 (n_out,)
        Bias in accumulator units.
    rsh : ndarray of int64 (n_out,)
        Right shift per row, in ``[0, 62]``.
    M_q : ndarray (n_out, n_in)
        The physical matrix that the integers represent (for the error analysis).
    b_q : ndarray (n_out,)
        The physical bias represented.
    in_exp, out_exp : tuple of int
    """

    F: np.ndarray
    B: np.ndarray
    rsh: np.ndarray
    M_q: np.ndarray
    b_q: np.ndarray
    in_exp: tuple[int, ...]
    out_exp: tuple[int, ...]

    def apply(self, IN: np.ndarray) -> tuple[np.ndarray, bool]:
        """Bit-exact evaluation (``empc_affine_q31``); returns ``(OUT, saturated)``.

        Scaling and overflow: ``IN`` are Q31 values in ``in_exp``; the products ``F·IN`` are
        exact int64 (|·| < 2^62) and their sum with ``B`` stays within ±2^62 by the table
        bound, so the int64 accumulator cannot overflow; one rounding (half away from zero)
        by ``rsh`` and one symmetric saturation at the end give Q31 values in ``out_exp``.
        """
        acc = self.F @ np.asarray(IN, np.int64) + self.B
        return saturate(rshift_round(acc, self.rsh))


def quantise_affine(M, in_exp, out_exp, b=None, where: str = "operator") -> AffineQ31:
    """Quantise ``out = M in + b`` to an :class:`AffineQ31` (module docstring).

    Raises ``ValueError`` naming ``where`` and the row if a row needs a left shift (its scaled
    gain exceeds 2^31: the ranges are inconsistent with the matrix).
    """
    M = np.asarray(M, np.float64)
    n_out, n_in = M.shape
    in_exp = tuple(int(e) for e in in_exp)
    out_exp = tuple(int(e) for e in out_exp)
    b = np.zeros(n_out) if b is None else np.asarray(b, np.float64)
    Ms = M * np.exp2(np.subtract.outer(-np.array(out_exp, float), -np.array(in_exp, float)))
    bs = b * np.exp2(31 - np.array(out_exp, float))
    F = np.zeros((n_out, n_in), np.int64)
    B = np.zeros(n_out, np.int64)
    rsh = np.zeros(n_out, np.int64)
    for i in range(n_out):
        w = np.sum(np.abs(Ms[i])) + abs(bs[i]) / 2.0 ** 31
        if w == 0.0:
            rsh[i] = 31
            continue
        s = int(np.ceil(np.log2(w)))
        s = max(s, -31)
        while True:
            if s > 31:
                raise ValueError(f"{where}: row {i} has scaled gain {w:.6g} >= 2^31 "
                                 f"(output exponent {out_exp[i]} too small for its inputs)")
            Fi = round_half_away(Ms[i] * 2.0 ** (31 - s))
            Bi = round_half_away(bs[i] * 2.0 ** (31 - s))
            if (np.sum(np.abs(Fi)) * 2.0 ** 31 + abs(Bi) <= float(_ACC_MAX)
                    and np.all(np.abs(Fi) <= Q31_MAX)):
                break
            s += 1
        F[i] = Fi.astype(np.int64)
        B[i] = int(Bi)
        rsh[i] = 31 - s
    # physical values represented by the integers:
    # out_i = sum_j F_ij 2^(Eo_i - Ei_j - rsh_i) in_j + B_i 2^(Eo_i - 31 - rsh_i)
    eo = np.array(out_exp, float)
    ei = np.array(in_exp, float)
    Mq = F.astype(float) * np.exp2(np.subtract.outer(eo - rsh, ei))
    bq = B.astype(float) * np.exp2(eo - 31 - rsh)
    return AffineQ31(F, B, rsh, Mq, bq, in_exp, out_exp)


@dataclass(frozen=True)
class FixedMode:
    """Quantised operators of one mode.

    ``out``: ``ŷ = [C D][x⁻; u]``; ``gain``: ``L ν``; ``step``: ``[Φ Γ][x; u] + γ``;
    ``pred[L-1]``: the ``L``-sample delay operator ``[Φ^L  Φ^(L-1)Γ … Γ][x; u_0; …; u_(L-1)] + c_L``
    (:func:`~empc.observer.reference.delay_operators`, quantised once from float64;
    ``pred[0]`` equals ``step``).
    """

    x_exp: tuple[int, ...]
    out: AffineQ31
    gain: AffineQ31
    step: AffineQ31
    pred: tuple[AffineQ31, ...] = ()


@dataclass(frozen=True)
class FixedReset:
    """Quantised reset on ``[x; e]``: ``map``: ``[R R_e][x; e] + r``; ``offset``:
    ``[E E_e][x; e] + s`` (added to ``e``)."""

    source: int
    target: int
    map: AffineQ31
    offset: AffineQ31


@dataclass(frozen=True)
class FixedTables:
    """Everything the fixed-point runtime needs (and the C tables are rendered from)."""

    y_exp: tuple[int, ...]
    u_exp: tuple[int, ...]
    modes: tuple[FixedMode, ...]
    resets: tuple[FixedReset, ...]


def quantise_design(design: ObserverDesign) -> FixedTables:
    """Choose Q-formats from the ranges and quantise every operator of ``design``."""
    ms = design.measurement
    y_exp = tuple(exponent_for(max(abs(lo), abs(hi)), f"measurement.range.{n}")
                  for n, lo, hi in zip(ms.names, ms.lo, ms.hi))
    u_exp = tuple(exponent_for(r, f"u_range[{j}]") for j, r in enumerate(design.u_range))
    modes = []
    for md in design.modes:
        x_exp = tuple(exponent_for(r, f"modes.{md.name}.x_range.{sn}")
                      for r, sn in zip(md.x_range, md.state_names))
        out = quantise_affine(np.hstack([md.C, md.D]), x_exp + u_exp, y_exp, None, f"{md.name}.out")
        gain = quantise_affine(md.L, y_exp, x_exp, None, f"{md.name}.gain")
        step = quantise_affine(np.hstack([md.Phi, md.Gamma]), x_exp + u_exp, x_exp, md.gamma,
                               f"{md.name}.step")
        P, W, c = delay_operators(md, design.d)
        dd, m = P.shape[0], design.m
        pred = tuple(quantise_affine(np.hstack([P[L - 1], W[:, (dd - L) * m:]]), x_exp + u_exp * L, x_exp,
                                     c[L - 1], f"{md.name}.pred{L}") for L in range(1, dd + 1))
        modes.append(FixedMode(x_exp, out, gain, step, pred))
    resets = []
    for rs in design.resets:
        xs, xt = modes[rs.source].x_exp, modes[rs.target].x_exp
        resets.append(FixedReset(rs.source, rs.target,
                                 quantise_affine(np.hstack([rs.R, rs.R_e]), xs + y_exp, xt, rs.r,
                                                 f"{rs.name}.map"),
                                 quantise_affine(np.hstack([rs.E, rs.E_e]), xs + y_exp, y_exp, rs.s,
                                                 f"{rs.name}.offset")))
    return FixedTables(y_exp, u_exp, tuple(modes), tuple(resets))


class FixedObserver:
    """Bit-exact Python model of ``empc_obs_*_q31`` (same API as
    :class:`~empc.observer.reference.FloatObserver`, states as Q31 integers).

    ``step(y)`` takes float32 readings and returns the current estimate as int64 Q31 values
    in the current mode's exponents; ``input(U)`` takes the input in Q31 (``u_exp``);
    :meth:`estimate` converts to physical units.
    """

    def __init__(self, design: ObserverDesign, tables: FixedTables | None = None,
                 mode: str | None = None):
        self.design = design
        self.tab = tables if tables is not None else quantise_design(design)
        self.init(mode or design.modes[0].name)

    def init(self, mode: str, X0=None, E0=None) -> None:
        d = self.design
        q = d.mode_index(mode)
        n = d.modes[q].n
        self.mode = self.mode_delayed = q
        self.xp = np.zeros(n, np.int64) if X0 is None else np.asarray(X0, np.int64).copy()
        self.xc = self.xp.copy()
        self.e = np.zeros(d.ny, np.int64) if E0 is None else np.asarray(E0, np.int64).copy()
        self.e_now = self.e.copy()
        self.ubuf = np.zeros((d.d, d.m), np.int64)
        self.tags = [-1] * d.d
        self.status = 0

    def measure(self, y) -> tuple[np.ndarray, np.ndarray, int]:
        """Convert float32 readings to Q31 (``Y``, ``valid``, status) as the C does."""
        y32 = np.asarray(y, np.float32).astype(np.float64)
        valid, st = measurement_validity(self.design, y32, True)
        Y = np.zeros(self.design.ny, np.int64)
        Y[valid] = round_half_away(y32[valid] * np.exp2(31 - np.array(self.tab.y_exp, float)[valid])
                                   ).astype(np.int64)
        Y = np.clip(Y, -Q31_MAX, Q31_MAX)
        return Y, valid, st

    def step(self, y) -> np.ndarray:
        """Correct with float32 readings ``y`` and return the current estimate (Q31).

        Scaling and overflow: readings are converted by :meth:`measure`; ``ŷ``, ``Lν`` and each
        run of the delay prediction (``FixedMode.pred``) are :class:`AffineQ31` operators; the innovation ``Y − Ŷ − e`` and the
        correction ``x⁻ + Lν`` are exact int64 sums saturated once. Any saturation sets
        ``STATUS["SATURATED"]`` in :attr:`status`.
        """
        d, tab = self.design, self.tab
        Y, valid, st = self.measure(y)
        M = tab.modes[self.mode_delayed]
        u0 = self.ubuf[0] if d.d else np.zeros(d.m, np.int64)
        yh, s1 = M.out.apply(np.concatenate([self.xp, u0]))
        nu, s2 = saturate(Y - yh - self.e)
        nu = np.where(valid, nu, 0)
        ln, s3 = M.gain.apply(nu)
        xc, s4 = saturate(self.xp + ln)
        sat = s1 or s2 or s3 or s4
        self.xc = xc
        # delay prediction: one L-sample operator per run of inputs without a reset tag, then
        # the tagged reset (the order of empc_obs_step_q31)
        x, q, e_now = xc, self.mode_delayed, self.e.copy()
        pos = 0
        while pos < d.d:
            end = pos
            while end + 1 < d.d and self.tags[end] < 0:
                end += 1
            x, s = tab.modes[q].pred[end - pos].apply(np.concatenate([x, self.ubuf[pos:end + 1].ravel()]))
            sat |= s
            if self.tags[end] >= 0:
                rs = tab.resets[self.tags[end]]
                xe = np.concatenate([x, e_now])
                off, s5 = rs.offset.apply(xe)
                x, s7 = rs.map.apply(xe)
                e_now, s6 = saturate(e_now + off)
                sat |= s5 or s6 or s7
                q = rs.target
            pos = end + 1
        self.e_now = e_now
        self.status = st | (STATUS["SATURATED"] if sat else 0)
        return x

    def reset(self, name: str, X) -> np.ndarray:
        """Apply reset ``name`` to the Q31 estimate ``X`` and schedule it for the delayed filter.

        Scaling and overflow: the map and the offset are :class:`AffineQ31` operators on
        ``[X; e_now]`` (source-mode and channel exponents in, target-mode/channel out).
        """
        d = self.design
        k = d.reset_index(name)
        rs = self.tab.resets[k]
        if rs.source != self.mode:
            raise ValueError(f"reset: {name!r} starts in {d.modes[rs.source].name!r}, "
                             f"the observer is in {d.modes[self.mode].name!r}")
        X = np.asarray(X, np.int64)
        xe = np.concatenate([X, self.e_now])
        out, s1 = rs.map.apply(xe)
        off, s2 = rs.offset.apply(xe)
        self.e_now, s3 = saturate(self.e_now + off)
        if d.d:
            if self.tags[-1] >= 0:
                raise ValueError(f"reset: {name!r}: a reset is already pending at this sample")
            self.tags[-1] = k
        else:
            self.e = self.e_now.copy()
            self.mode_delayed = rs.target
            self.xc = out.copy()
        self.mode = rs.target
        if s1 or s2 or s3:
            self.status |= STATUS["SATURATED"]
        return out

    def input(self, U) -> None:
        """Record the input ``U`` (Q31 in ``u_exp``) and propagate the delayed filter.

        Scaling and overflow: one :class:`AffineQ31` step (plus a tagged reset's two).
        """
        d, tab = self.design, self.tab
        U = np.asarray(U, np.int64).ravel()
        if U.shape != (d.m,):
            raise ValueError(f"u: expected {d.m} values, got {U.shape}")
        u0 = self.ubuf[0] if d.d else U
        xp, sat = tab.modes[self.mode_delayed].step.apply(np.concatenate([self.xc, u0]))
        if d.d:
            k = self.tags[0]
            if k >= 0:
                rs = tab.resets[k]
                xe = np.concatenate([xp, self.e])
                off, s1 = rs.offset.apply(xe)
                xp, s3 = rs.map.apply(xe)
                self.e, s2 = saturate(self.e + off)
                self.mode_delayed = rs.target
                sat = sat or s1 or s2 or s3
            self.ubuf[:-1] = self.ubuf[1:]
            self.ubuf[-1] = U
            self.tags = self.tags[1:] + [-1]
        self.xp = xp
        if sat:
            self.status |= STATUS["SATURATED"]

    def u_to_q31(self, u) -> np.ndarray:
        """Input in physical units → Q31 (round half away, saturate)."""
        return to_q31(np.asarray(u, np.float64).ravel(), self.tab.u_exp)

    def estimate(self, X, mode: int | None = None) -> np.ndarray:
        """Physical values of a Q31 estimate of ``mode`` (default: the current mode)."""
        q = self.mode if mode is None else mode
        return from_q31(X, self.tab.modes[q].x_exp)
