"""Linear MPC for one mode, and its condensing into an mpQP.

Notation (see ``docs/mpc.md`` for the full derivation). The mode's discrete model is

.. math::  x_{j+1} = \\Phi x_j + \\Gamma u_j + \\gamma,\\qquad y_j = C x_j + D u_j + e .

A *signal* is any state (by ``model.state_names``) or output (by the ``output_names``
given to :func:`condense`); a name that is both refers to the state. The input is
parametrised by **moves**: the horizon :math:`H_p` is split into blocks of lengths
:math:`L_0,\\dots,L_{n_b-1}` (:math:`\\sum L_b = H_p`; a control horizon :math:`H_c` is the
pattern :math:`[1,\\dots,1,H_p-H_c+1]`) starting at steps :math:`s_b`; the input is constant
on each block and changes by :math:`\\Delta u_b` at :math:`s_b`:

.. math::  u_j = u_{-1} + \\sum_{b:\\,s_b \\le j} \\Delta u_b,\\qquad j = 0,\\dots,H_p,

(:math:`u_{-1}` is the previous input; :math:`u_{H_p} = u_{H_p-1}` is only used by outputs
with :math:`D \\ne 0` at step :math:`H_p`). The cost is

.. math::
    J = \\sum_{j=1}^{H_p}\\sum_{t} q_t (s_{t,j} - r_t)^2
      + \\sum_{j=0}^{H_p-1} u_j^\\top R u_j
      + \\sum_{b} \\Delta u_b^\\top R_\\Delta \\Delta u_b
      + \\sum_g (\\rho_g \\varepsilon_g^2 + \\lambda_g \\varepsilon_g)
      + (\\xi_{H_p} - \\xi^\\star)^\\top P (\\xi_{H_p} - \\xi^\\star),

with :math:`\\xi = x` or :math:`\\xi = [x; u_{H_p-1}]` for the terminal term. Constraints:
:math:`u^- \\le u_j \\le u^+` (one row per block, exact because :math:`u` is constant on a
block), :math:`\\Delta u^- \\le \\Delta u_b \\le \\Delta u^+`, and signal bounds
:math:`\\ell \\le s_{j} \\le h` at every step :math:`j = 1..H_p` or at chosen steps, the limits
optionally offset by a reference parameter (:math:`s_j \\le r + h`) and optionally soft
(:math:`s_j \\le h + \\varepsilon_g`, one slack :math:`\\varepsilon_g \\ge 0` per group).
A bound at step 0 restricts θ itself (a parameter set, rows with :math:`A = 0`). Signals may
also be derived linear combinations (:class:`LinearSignal`).

Condensing eliminates the states: with the parameter
:math:`\\theta = [\\hat x;\\ u_{-1};\\ r]` and the decision :math:`z = [\\Delta u_0;\\dots;
\\Delta u_{n_b-1};\\ \\varepsilon]` the problem is the mpQP

.. math::  \\min_z \\tfrac12 z^\\top H z + (f + F\\theta)^\\top z \\ \\ \\text{s.t.}\\ \\ Az \\le b + B\\theta,

in scaled variables :math:`\\theta_{phys} = \\theta_{scale}\\odot\\theta`,
:math:`z_{phys} = z_{scale}\\odot z`, and the cost divided by ``cost_scale``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Mapping

import numpy as np

from .discretise import DiscreteModel

try:  # the solver package exports MPQP at the top once its __init__ lands
    from .mpqp import MPQP
except ImportError:  # pragma: no cover - interim, while empc/mpqp/__init__.py is missing
    from .mpqp.problem import MPQP

__all__ = [
    "Track", "Bound", "LinearSignal", "Slack", "Input", "Interval", "Terminal", "MPCSpec",
    "CondensedMPC", "condense", "solve_direct", "solve_condensed",
]

_INF = math.inf


def _num(field_name: str, value, *, allow_inf: bool = False, nonneg: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise ValueError(f"{field_name}: must be a number, got {value!r}")
    v = float(value)
    if math.isnan(v):
        raise ValueError(f"{field_name}: must not be NaN")
    if not allow_inf and not math.isfinite(v):
        raise ValueError(f"{field_name}: must be finite, got {v!r}")
    if nonneg and v < 0:
        raise ValueError(f"{field_name}: must be ≥ 0, got {v!r}")
    return v


def _name(field_name: str, value) -> str:
    if not isinstance(value, str) or not value:
        raise ValueError(f"{field_name}: must be a non-empty string, got {value!r}")
    return value


@dataclass(frozen=True)
class Track:
    """A tracked signal: the cost term :math:`q\\sum_{j=1}^{H_p}(s_j - r)^2`.

    Parameters
    ----------
    signal : str
        State or output name.
    weight : float
        :math:`q \\ge 0`.
    reference : float or str
        A constant reference, or the name of a reference parameter (an entry of
        :attr:`MPCSpec.references`), which then becomes part of θ.
    """

    signal: str
    weight: float
    reference: float | str = 0.0

    def __post_init__(self):
        _name("Track.signal", self.signal)
        object.__setattr__(self, "weight", _num(f"Track({self.signal}).weight", self.weight, nonneg=True))
        if not isinstance(self.reference, str):
            object.__setattr__(self, "reference",
                               _num(f"Track({self.signal}).reference", self.reference))


@dataclass(frozen=True)
class Bound:
    """Bounds :math:`\\ell \\le s_j \\le h` on a state or output over the prediction.

    Parameters
    ----------
    signal : str
        State or output name.
    lower, upper : float
        Limits; ``±inf`` for none (no constraint row is made for an infinite limit).
    steps : tuple of int, optional
        Prediction steps (1..Hp) at which the bound applies; ``None`` for every step 1..Hp.
        Step 0 is allowed: it bounds the current signal, i.e. restricts θ to a parameter
        set (for states and D = 0 outputs a row with A = 0; such rows are put last).
    relative_to : str, optional
        A reference parameter name: the limits become :math:`r + \\ell` and :math:`r + h`.
    soft : str, optional
        Name of a :class:`Slack` group: the bound becomes
        :math:`\\ell - \\varepsilon \\le s_j \\le h + \\varepsilon`. ``None`` = hard.
    """

    signal: str
    lower: float = -_INF
    upper: float = _INF
    steps: tuple[int, ...] | None = None
    relative_to: str | None = None
    soft: str | None = None

    def __post_init__(self):
        _name("Bound.signal", self.signal)
        tag = f"Bound({self.signal})"
        lo = _num(f"{tag}.lower", self.lower, allow_inf=True)
        hi = _num(f"{tag}.upper", self.upper, allow_inf=True)
        if lo > hi:
            raise ValueError(f"{tag}: lower = {lo} > upper = {hi}")
        if lo == _INF or hi == -_INF:
            raise ValueError(f"{tag}: lower = {lo}, upper = {hi} admit no value")
        if lo == -_INF and hi == _INF:
            raise ValueError(f"{tag}: both limits are infinite; the bound constrains nothing")
        object.__setattr__(self, "lower", lo)
        object.__setattr__(self, "upper", hi)
        if self.steps is not None:
            steps = tuple(self.steps)
            for s in steps:
                if isinstance(s, bool) or not isinstance(s, (int, np.integer)) or s < 0:
                    raise ValueError(f"{tag}.steps: entries must be integers ≥ 0, got {s!r}")
            if len(set(steps)) != len(steps):
                raise ValueError(f"{tag}.steps: duplicate steps in {steps}")
            if not steps:
                raise ValueError(f"{tag}.steps: empty; use None for every step")
            object.__setattr__(self, "steps", tuple(sorted(int(s) for s in steps)))
        if self.relative_to is not None:
            _name(f"{tag}.relative_to", self.relative_to)
        if self.soft is not None:
            _name(f"{tag}.soft", self.soft)


@dataclass(frozen=True)
class LinearSignal:
    """A derived signal :math:`s = \\sum_k c_k s_k + c_0` of states/outputs (e.g. a spring
    torque that is not a model output), usable in tracks and bounds by ``name``."""

    name: str
    terms: tuple[tuple[str, float], ...]
    offset: float = 0.0

    def __post_init__(self):
        _name("LinearSignal.name", self.name)
        terms = tuple(self.terms.items()) if isinstance(self.terms, Mapping) else tuple(self.terms)
        if not terms:
            raise ValueError(f"LinearSignal({self.name}).terms: empty")
        out = []
        for k, t in enumerate(terms):
            if not (isinstance(t, tuple) and len(t) == 2):
                raise ValueError(f"LinearSignal({self.name}).terms[{k}]: must be (signal, coefficient), got {t!r}")
            out.append((_name(f"LinearSignal({self.name}).terms[{k}]", t[0]),
                        _num(f"LinearSignal({self.name}).terms[{k}]", t[1])))
        object.__setattr__(self, "terms", tuple(out))
        object.__setattr__(self, "offset", _num(f"LinearSignal({self.name}).offset", self.offset))


@dataclass(frozen=True)
class Slack:
    """A soft-constraint group with one slack :math:`\\varepsilon \\ge 0`.

    Cost :math:`\\rho\\varepsilon^2 + \\lambda\\varepsilon`; ``scale`` is the slack's
    z-scaling (:math:`\\varepsilon_{phys} = scale\\cdot\\varepsilon_{scaled}`), in the unit
    of the group's signals.
    """

    name: str
    quadratic: float
    linear: float = 0.0
    scale: float = 1.0

    def __post_init__(self):
        _name("Slack.name", self.name)
        q = _num(f"Slack({self.name}).quadratic", self.quadratic, nonneg=True)
        if q <= 0:
            raise ValueError(f"Slack({self.name}).quadratic: must be > 0 (the mpQP needs a "
                             f"positive definite Hessian), got {q!r}")
        object.__setattr__(self, "quadratic", q)
        object.__setattr__(self, "linear", _num(f"Slack({self.name}).linear", self.linear, nonneg=True))
        s = _num(f"Slack({self.name}).scale", self.scale)
        if s <= 0:
            raise ValueError(f"Slack({self.name}).scale: must be > 0, got {s!r}")
        object.__setattr__(self, "scale", s)


@dataclass(frozen=True)
class Interval:
    """A parameter's box :math:`[lower, upper]` and its scale (:math:`\\theta_{phys} =
    scale\\cdot\\theta_{scaled}`; default :math:`\\max(|lower|, |upper|)`)."""

    name: str
    lower: float
    upper: float
    scale: float | None = None

    def __post_init__(self):
        _name("Interval.name", self.name)
        lo = _num(f"box[{self.name}].lower", self.lower)
        hi = _num(f"box[{self.name}].upper", self.upper)
        if not lo < hi:
            raise ValueError(f"box[{self.name}]: empty or degenerate, lower = {lo} ≥ upper = {hi}")
        object.__setattr__(self, "lower", lo)
        object.__setattr__(self, "upper", hi)
        if self.scale is None:
            object.__setattr__(self, "scale", max(abs(lo), abs(hi)))
        else:
            s = _num(f"box[{self.name}].scale", self.scale)
            if s <= 0:
                raise ValueError(f"box[{self.name}].scale: must be > 0, got {s!r}")
            object.__setattr__(self, "scale", s)


@dataclass(frozen=True)
class Input:
    """One input channel: hard bounds on :math:`u` and :math:`\\Delta u`, its weights and
    the box of its previous value :math:`u_{-1}` (a parameter).

    Parameters
    ----------
    name : str
    lower, upper : float
        :math:`u^- \\le u_j \\le u^+` (``±inf`` for none).
    rate_lower, rate_upper : float
        :math:`\\Delta u^- \\le \\Delta u_b \\le \\Delta u^+` (per move).
    R, R_delta : float
        Weights on :math:`u_j^2` (steps 0..Hp-1) and on :math:`\\Delta u_b^2` (moves).
    prev : Interval, optional
        Box and scale of :math:`u_{-1}`; default ``[lower, upper]`` (which must then be finite).
    scale : float, optional
        z-scaling of this input's moves; default ``max(|lower|, |upper|)`` when finite,
        else the rate limits, else 1.
    """

    name: str
    lower: float = -_INF
    upper: float = _INF
    rate_lower: float = -_INF
    rate_upper: float = _INF
    R: float = 0.0
    R_delta: float = 0.0
    prev: Interval | None = None
    scale: float | None = None

    def __post_init__(self):
        _name("Input.name", self.name)
        t = f"Input({self.name})"
        lo, hi = (_num(f"{t}.{k}", getattr(self, k), allow_inf=True) for k in ("lower", "upper"))
        rlo, rhi = (_num(f"{t}.{k}", getattr(self, k), allow_inf=True) for k in ("rate_lower", "rate_upper"))
        if lo > hi:
            raise ValueError(f"{t}: lower = {lo} > upper = {hi}")
        if rlo > rhi:
            raise ValueError(f"{t}: rate_lower = {rlo} > rate_upper = {rhi}")
        if rlo > 0 or rhi < 0:
            raise ValueError(f"{t}: the rate limits [{rlo}, {rhi}] must contain 0 (holding u)")
        for k, v in dict(lower=lo, upper=hi, rate_lower=rlo, rate_upper=rhi).items():
            object.__setattr__(self, k, v)
        object.__setattr__(self, "R", _num(f"{t}.R", self.R, nonneg=True))
        object.__setattr__(self, "R_delta", _num(f"{t}.R_delta", self.R_delta, nonneg=True))
        if self.prev is None:
            if not (math.isfinite(lo) and math.isfinite(hi)):
                raise ValueError(f"{t}.prev: needed (the box of u_prev) when the bounds are not finite")
            object.__setattr__(self, "prev", Interval(f"{self.name}_prev", lo, hi))
        elif not isinstance(self.prev, Interval):
            raise ValueError(f"{t}.prev: must be an Interval, got {self.prev!r}")
        if self.scale is None:
            cands = [abs(v) for v in (lo, hi) if math.isfinite(v)] or \
                    [abs(v) for v in (rlo, rhi) if math.isfinite(v)] or [1.0]
            s = max(cands) if max(cands) > 0 else 1.0
            object.__setattr__(self, "scale", s)
        else:
            s = _num(f"{t}.scale", self.scale)
            if s <= 0:
                raise ValueError(f"{t}.scale: must be > 0, got {s!r}")
            object.__setattr__(self, "scale", s)


@dataclass(frozen=True)
class Terminal:
    """Terminal cost :math:`(\\xi_{H_p}-\\xi^\\star)^\\top P(\\xi_{H_p}-\\xi^\\star)`.

    ``weight = "dare"`` computes :math:`P` so that, with :math:`H_c = H_p` and no active
    constraints, the MPC equals the infinite-horizon LQ controller of the same stage cost
    (``docs/mpc.md``): on :math:`\\xi = [x; u_{H_p-1}]` from the DARE of the
    :math:`\\Delta u` form when any ``R_delta > 0``, else on :math:`\\xi = x` from the DARE
    with :math:`R`; in both cases :math:`P = P_{DARE} - Q_\\xi` because step :math:`H_p`'s stage
    cost is already in the sum. A given matrix is ``(n, n)`` (on :math:`x`) or
    ``(n+m, n+m)`` (on :math:`[x; u_{H_p-1}]`). ``target`` fixes :math:`\\xi^\\star`; by default
    it is the steady state :math:`(x_s, u_s)` the references imply, affine in θ (see
    :func:`_steady_target`), and the u weight :math:`R` then acts on :math:`u_j - u_s`.
    """

    weight: str | tuple = "dare"
    target: tuple[float, ...] | None = None

    def __post_init__(self):
        if isinstance(self.weight, str):
            if self.weight != "dare":
                raise ValueError(f"Terminal.weight: must be 'dare' or a matrix, got {self.weight!r}")
        else:
            P = np.array(self.weight, dtype=float)
            if P.ndim != 2 or P.shape[0] != P.shape[1]:
                raise ValueError(f"Terminal.weight: must be a square matrix, got shape {P.shape}")
            if not np.all(np.isfinite(P)):
                raise ValueError("Terminal.weight: must be finite")
            if np.abs(P - P.T).max() > 1e-9 * max(1.0, np.abs(P).max()):
                raise ValueError("Terminal.weight: must be symmetric")
            if np.linalg.eigvalsh(0.5 * (P + P.T)).min() < -1e-9 * max(1.0, np.abs(P).max()):
                raise ValueError("Terminal.weight: must be positive semidefinite")
            object.__setattr__(self, "weight", tuple(map(tuple, P)))
        if self.target is not None:
            t = tuple(_num(f"Terminal.target[{k}]", v) for k, v in enumerate(self.target))
            object.__setattr__(self, "target", t)


@dataclass(frozen=True)
class MPCSpec:
    """One mode's MPC (general, not plant specific). See the module docstring for the maths.

    Parameters
    ----------
    Hp : int
        Prediction horizon (steps).
    inputs : tuple of Input
        One entry per model input, in the model's input order.
    state_box : tuple of Interval
        The box (and scale) of every state of the model, by state name (θ's first block).
    Hc : int, optional
        Control horizon (``1 ≤ Hc ≤ Hp``); the input is held after ``Hc`` moves.
    blocks : tuple of int, optional
        Move-blocking pattern (block lengths ≥ 1 summing to ``Hp``); exclusive with ``Hc``.
        Neither given means ``Hc = Hp``.
    tracks : tuple of Track
    bounds : tuple of Bound
    slacks : tuple of Slack
        The soft-constraint groups named by ``Bound.soft``; every group must be used.
    references : tuple of Interval
        Reference parameters (θ's last block), by name, with their box and scale.
    signals : tuple of LinearSignal
        Derived signals (linear combinations of states and outputs).
    terminal : Terminal, optional
    name : str
    """

    Hp: int
    inputs: tuple[Input, ...]
    state_box: tuple[Interval, ...]
    Hc: int | None = None
    blocks: tuple[int, ...] | None = None
    tracks: tuple[Track, ...] = ()
    bounds: tuple[Bound, ...] = ()
    slacks: tuple[Slack, ...] = ()
    references: tuple[Interval, ...] = ()
    signals: tuple[LinearSignal, ...] = ()
    terminal: Terminal | None = None
    name: str = ""

    def __post_init__(self):
        if isinstance(self.Hp, bool) or not isinstance(self.Hp, (int, np.integer)) or self.Hp < 1:
            raise ValueError(f"MPCSpec.Hp: must be an integer ≥ 1, got {self.Hp!r}")
        Hp = int(self.Hp)
        object.__setattr__(self, "Hp", Hp)
        if self.Hc is not None and self.blocks is not None:
            raise ValueError("MPCSpec: give Hc or blocks, not both")
        if self.Hc is not None:
            if isinstance(self.Hc, bool) or not isinstance(self.Hc, (int, np.integer)) or self.Hc < 1:
                raise ValueError(f"MPCSpec.Hc: must be an integer ≥ 1, got {self.Hc!r}")
            if self.Hc > Hp:
                raise ValueError(f"MPCSpec.Hc: must be ≤ Hp = {Hp}, got {self.Hc}")
            object.__setattr__(self, "Hc", int(self.Hc))
        if self.blocks is not None:
            blocks = tuple(self.blocks)
            for L in blocks:
                if isinstance(L, bool) or not isinstance(L, (int, np.integer)) or L < 1:
                    raise ValueError(f"MPCSpec.blocks: block lengths must be integers ≥ 1, got {L!r}")
            if sum(blocks) != Hp:
                raise ValueError(f"MPCSpec.blocks: lengths {blocks} sum to {sum(blocks)}, not Hp = {Hp}")
            object.__setattr__(self, "blocks", tuple(int(L) for L in blocks))
        for fld, typ in (("inputs", Input), ("state_box", Interval), ("tracks", Track),
                         ("bounds", Bound), ("slacks", Slack), ("references", Interval),
                         ("signals", LinearSignal)):
            val = tuple(getattr(self, fld))
            for k, v in enumerate(val):
                if not isinstance(v, typ):
                    raise ValueError(f"MPCSpec.{fld}[{k}]: must be a {typ.__name__}, got {v!r}")
            object.__setattr__(self, fld, val)
        if not self.inputs:
            raise ValueError("MPCSpec.inputs: at least one input is needed")
        for fld in ("inputs", "state_box", "slacks", "references", "signals"):
            names = [v.name for v in getattr(self, fld)]
            dup = sorted({n for n in names if names.count(n) > 1})
            if dup:
                raise ValueError(f"MPCSpec.{fld}: duplicate names {dup}")
        refs = {r.name for r in self.references}
        groups = {s.name for s in self.slacks}
        for k, t in enumerate(self.tracks):
            if isinstance(t.reference, str) and t.reference not in refs:
                raise ValueError(f"MPCSpec.tracks[{k}].reference: unknown reference parameter "
                                 f"{t.reference!r}; known: {sorted(refs)}")
        used = set()
        for k, b in enumerate(self.bounds):
            if b.relative_to is not None and b.relative_to not in refs:
                raise ValueError(f"MPCSpec.bounds[{k}].relative_to: unknown reference parameter "
                                 f"{b.relative_to!r}; known: {sorted(refs)}")
            if b.soft is not None:
                if b.soft not in groups:
                    raise ValueError(f"MPCSpec.bounds[{k}].soft: unknown slack group {b.soft!r}; "
                                     f"known: {sorted(groups)}")
                used.add(b.soft)
            if b.steps is not None and b.steps[-1] > Hp:
                raise ValueError(f"MPCSpec.bounds[{k}].steps: step {b.steps[-1]} > Hp = {Hp}")
        unused = sorted(groups - used)
        if unused:
            raise ValueError(f"MPCSpec.slacks: groups {unused} are used by no bound")
        if self.terminal is not None and not isinstance(self.terminal, Terminal):
            raise ValueError(f"MPCSpec.terminal: must be a Terminal, got {self.terminal!r}")

    @property
    def block_lengths(self) -> tuple[int, ...]:
        """The move-blocking pattern (``Hc`` expressed as blocks)."""
        if self.blocks is not None:
            return self.blocks
        Hc = self.Hp if self.Hc is None else self.Hc
        return (1,) * (Hc - 1) + (self.Hp - Hc + 1,)

    @property
    def block_starts(self) -> tuple[int, ...]:
        """The steps :math:`s_b` at which moves happen (0-based)."""
        return tuple(int(s) for s in np.concatenate([[0], np.cumsum(self.block_lengths)[:-1]]))


# ---------------------------------------------------------------------------------------
# Signals


@dataclass(frozen=True)
class _Signals:
    """Row selectors: signal = Cs x + Ds u + es."""

    names: tuple[str, ...]
    Cs: np.ndarray
    Ds: np.ndarray
    es: np.ndarray

    def index(self, name: str, field_name: str) -> int:
        try:
            return self.names.index(name)
        except ValueError:
            raise ValueError(f"{field_name}: unknown signal {name!r}; known: {', '.join(self.names)}") from None


def _signals(model: DiscreteModel, output_names, derived=()) -> _Signals:
    n, m = model.n, model.m
    snames = tuple(model.state_names) if model.state_names else tuple(f"x{k}" for k in range(n))
    if len(snames) != n:
        raise ValueError(f"model.state_names: {len(snames)} names for {n} states")
    onames = tuple(output_names) if output_names is not None else tuple(f"y{k}" for k in range(model.ny))
    if len(onames) != model.ny:
        raise ValueError(f"output_names: {len(onames)} names for {model.ny} outputs")
    names, rows_C, rows_D, rows_e = [], [], [], []
    for k, s in enumerate(snames):
        names.append(s)
        rows_C.append(np.eye(n)[k])
        rows_D.append(np.zeros(m))
        rows_e.append(0.0)
    for k, s in enumerate(onames):
        if s in names:  # the state of the same name wins (documented)
            continue
        names.append(s)
        rows_C.append(model.C[k])
        rows_D.append(model.D[k])
        rows_e.append(model.e[k])
    for d in derived:
        if d.name in names:
            raise ValueError(f"MPCSpec.signals: {d.name!r} is already a state or output name")
        c, dd, ee = np.zeros(n), np.zeros(m), d.offset
        for k, (s, w) in enumerate(d.terms):
            if s not in names:
                raise ValueError(f"MPCSpec.signals[{d.name}].terms[{k}]: unknown signal {s!r}; "
                                 f"known: {', '.join(names)}")
            i = names.index(s)
            c, dd, ee = c + w * rows_C[i], dd + w * rows_D[i], ee + w * rows_e[i]
        names.append(d.name)
        rows_C.append(c)
        rows_D.append(dd)
        rows_e.append(ee)
    return _Signals(tuple(names), np.array(rows_C), np.array(rows_D).reshape(len(names), m),
                    np.array(rows_e))


def _check_against_model(spec: MPCSpec, model: DiscreteModel, sig: _Signals) -> None:
    if len(spec.inputs) != model.m:
        raise ValueError(f"MPCSpec.inputs: {len(spec.inputs)} inputs for a model with m = {model.m}")
    snames = sig.names[:model.n]
    box = [b.name for b in spec.state_box]
    missing = [s for s in snames if s not in box]
    extra = [s for s in box if s not in snames]
    if missing or extra:
        raise ValueError(f"MPCSpec.state_box: must name every state once; missing {missing}, "
                         f"unknown {extra}")
    for k, t in enumerate(spec.tracks):
        sig.index(t.signal, f"MPCSpec.tracks[{k}].signal")
    for k, b in enumerate(spec.bounds):
        sig.index(b.signal, f"MPCSpec.bounds[{k}].signal")
    if spec.terminal is not None and not isinstance(spec.terminal.weight, str):
        P = np.array(spec.terminal.weight)
        if P.shape[0] not in (model.n, model.n + model.m):
            raise ValueError(f"MPCSpec.terminal.weight: shape {P.shape}, expected ({model.n}, {model.n}) "
                             f"or ({model.n + model.m}, {model.n + model.m})")
    if spec.terminal is not None and spec.terminal.target is not None:
        nt = len(spec.terminal.target)
        if nt not in (model.n, model.n + model.m):
            raise ValueError(f"MPCSpec.terminal.target: length {nt}, expected {model.n} or {model.n + model.m}")


def _terminal_weight(spec: MPCSpec, model: DiscreteModel, sig: _Signals) -> np.ndarray | None:
    """The terminal weight matrix on x (n×n) or on [x; u] ((n+m)×(n+m))."""
    if spec.terminal is None:
        return None
    if not isinstance(spec.terminal.weight, str):
        return np.array(spec.terminal.weight, dtype=float)
    from scipy.linalg import solve_discrete_are
    n, m = model.n, model.m
    Qx = np.zeros((n, n))
    for t in spec.tracks:
        k = sig.index(t.signal, "tracks")
        if np.any(sig.Ds[k] != 0):
            raise ValueError(f"MPCSpec.terminal: 'dare' needs tracked signals without feedthrough; "
                             f"{t.signal!r} has D ≠ 0")
        Qx += t.weight * np.outer(sig.Cs[k], sig.Cs[k])
    R = np.diag([i.R for i in spec.inputs])
    Rd = np.diag([i.R_delta for i in spec.inputs])
    if np.any(np.diag(Rd) > 0):
        if np.any(np.diag(Rd) <= 0):
            raise ValueError("MPCSpec.terminal: 'dare' in the Δu form needs R_delta > 0 on every input")
        Phi_a = np.block([[model.Phi, model.Gamma], [np.zeros((m, n)), np.eye(m)]])
        Gam_a = np.vstack([model.Gamma, np.eye(m)])
        Q_a = np.block([[Qx, np.zeros((n, m))], [np.zeros((m, n)), R]])
        P = solve_discrete_are(Phi_a, Gam_a, Q_a, Rd)
        return 0.5 * (P + P.T) - Q_a
    if np.any(np.diag(R) <= 0):
        raise ValueError("MPCSpec.terminal: 'dare' needs R > 0 on every input (or R_delta > 0)")
    P = solve_discrete_are(model.Phi, model.Gamma, Qx, R)
    return 0.5 * (P + P.T) - Qx


def _steady_target(spec: MPCSpec, model: DiscreteModel, sig: _Signals, W: int, one: int,
                   ref_row) -> tuple[np.ndarray, np.ndarray]:
    """The steady-state target :math:`(x_s, u_s)` the references imply, as rows over w.

    It solves

    .. math::  \\begin{bmatrix}\\Phi - I & \\Gamma\\\\ C_t & D_t\\end{bmatrix}
               \\begin{bmatrix}x_s\\\\ u_s\\end{bmatrix}
             = \\begin{bmatrix}-\\gamma\\\\ r_t - e_t\\end{bmatrix}

    over the tracked signals :math:`t` with a positive weight (``r_t`` a constant or a
    reference parameter, so the right side, and the target, are affine in θ: each
    returned row is :math:`a^\\top w`). The target must be unique (the matrix has full
    column rank :math:`n + m`) and exist for every θ (each column of the right side lies in
    the matrix's range); otherwise ``ValueError`` naming ``MPCSpec.terminal``. The one
    exception is the trivial case: with a zero right side for every θ (zero constant
    references, γ = 0, e_t = 0) the target is 0 even when it is not unique.
    """
    n, m = model.n, model.m
    rows = [(sig.index(t.signal, "tracks"), t) for t in spec.tracks if t.weight > 0]
    Mss = np.zeros((n + len(rows), n + m))
    Mss[:n, :n] = model.Phi - np.eye(n)
    Mss[:n, n:] = model.Gamma
    rhs = np.zeros((n + len(rows), W))
    rhs[:n, one] = -model.gamma
    for i, (k, t) in enumerate(rows):
        Mss[n + i, :n] = sig.Cs[k]
        Mss[n + i, n:] = sig.Ds[k]
        rhs[n + i] = ref_row(t.reference)
        rhs[n + i, one] -= sig.es[k]
    if not np.any(rhs):
        return np.zeros((n, W)), np.zeros((m, W))
    tracked = ", ".join(t.signal for _, t in rows) or "none"
    sv = np.linalg.svd(Mss, compute_uv=False)
    tol = max(Mss.shape) * np.finfo(float).eps * max(sv.max(initial=0.0), 1.0) * 1e3
    if sv.size < n + m or sv.min() <= tol:
        raise ValueError(
            f"MPCSpec.terminal: the steady-state target (x_s, u_s) of the references is not unique "
            f"(tracked signals with weight > 0: {tracked}; {m} input(s), {n} state(s): the steady-"
            f"state equations have rank {int(np.sum(sv > tol))} < {n + m}); track as many "
            f"independent signals as there are inputs, or give terminal.target")
    S, *_ = np.linalg.lstsq(Mss, rhs, rcond=None)
    resid = Mss @ S - rhs
    scale = np.abs(rhs).max(axis=0) + np.abs(Mss).max() * np.abs(S).max(axis=0) + 1.0
    bad = np.abs(resid).max(axis=0) > 1e-9 * scale
    if np.any(bad):
        raise ValueError(
            f"MPCSpec.terminal: no steady state reaches the references of the tracked signals "
            f"({tracked}) for every parameter (the steady-state equations are inconsistent); "
            f"track signals a steady state can reach together, or give terminal.target")
    return S[:n], S[n:]


# ---------------------------------------------------------------------------------------
# Condensing


@dataclass(frozen=True)
class CondensedMPC:
    """An MPC condensed into a scaled mpQP, with what is needed to map results back.

    Attributes
    ----------
    spec : MPCSpec
    mpqp : MPQP
        The scaled problem in (z, θ) scaled.
    theta_names, z_names : tuple of str
        θ = [states; ``<input>_prev``; references], z = [``d<input>[b]`` per block; ``eps_<group>``].
    theta_scale, z_scale : ndarray
        :math:`\\theta_{phys} = \\theta_{scale}\\odot\\theta`, :math:`z_{phys} = z_{scale}\\odot z`.
    cost_scale : float
        :math:`J_{phys} = cost_{scale}\\,(\\tfrac12 z^\\top Hz + (f+F\\theta)^\\top z) + c(\\theta_{phys})`.
    cost_const : tuple (Y, y, y0)
        :math:`c(\\theta_{phys}) = \\theta^\\top Y\\theta + y^\\top\\theta + y_0` (physical θ).
    row_labels : tuple of str
        What each constraint row of ``mpqp`` is.
    dropped_rows : tuple of str
        Rows removed because they do not depend on (z, θ) and hold for every θ.
    n_inputs, n_moves, n_slacks : int
    """

    spec: MPCSpec
    mpqp: MPQP
    theta_names: tuple[str, ...]
    z_names: tuple[str, ...]
    theta_scale: np.ndarray
    z_scale: np.ndarray
    cost_scale: float
    cost_const: tuple
    row_labels: tuple[str, ...]
    dropped_rows: tuple[str, ...]
    n_inputs: int
    n_moves: int
    n_slacks: int
    n_states: int = field(default=0)

    @property
    def sizes(self) -> tuple[int, int, int]:
        """``(p, n, m)``: parameters, decision variables, constraint rows."""
        return self.mpqp.p, self.mpqp.n, self.mpqp.m

    @property
    def theta_min_phys(self) -> np.ndarray:
        return self.theta_scale * self.mpqp.theta_min

    @property
    def theta_max_phys(self) -> np.ndarray:
        return self.theta_scale * self.mpqp.theta_max

    def scale_theta(self, theta_phys) -> np.ndarray:
        """θ (scaled) = θ_phys ⊘ θ_scale."""
        return np.asarray(theta_phys, float) / self.theta_scale

    def unscale_z(self, z_scaled) -> np.ndarray:
        """z_phys = z_scale ⊙ z."""
        return self.z_scale * np.asarray(z_scaled, float)

    def theta(self, x, u_prev, r=()) -> np.ndarray:
        """Assemble the physical θ = [x; u_prev; r]."""
        return np.concatenate([np.ravel(x), np.ravel(u_prev), np.ravel(r)]).astype(float)

    def first_move(self, theta_phys, z_scaled) -> np.ndarray:
        """The first input :math:`u_0 = u_{-1} + \\Delta u_0` (physical)."""
        th = np.asarray(theta_phys, float)
        m, n = self.n_inputs, self.n_states
        return th[n:n + m] + self.unscale_z(z_scaled)[:m]

    def first_move_law(self, K, k) -> tuple[np.ndarray, np.ndarray]:
        """Map a region's law :math:`z = K\\theta + k` (scaled) to
        :math:`u_0 = K_u\\theta_{phys} + k_u`.

        :math:`K_u = E_{u_{-1}} + \\mathrm{diag}(z_{scale,1:m})K_{1:m}\\mathrm{diag}(\\theta_{scale})^{-1}`,
        :math:`k_u = z_{scale,1:m}\\odot k_{1:m}`, where :math:`E_{u_{-1}}` selects
        :math:`u_{-1}` from θ.
        """
        K = np.asarray(K, float)
        k = np.asarray(k, float).ravel()
        m, n = self.n_inputs, self.n_states
        zs = self.z_scale[:m]
        Ku = zs[:, None] * K[:m] / self.theta_scale[None, :]
        Ku[:, n:n + m] += np.eye(m)
        return Ku, zs * k[:m]

    def cost(self, theta_phys, z_scaled) -> float:
        """The MPC cost :math:`J` (physical units) of the decision ``z_scaled`` at θ."""
        th = np.asarray(theta_phys, float)
        z = np.asarray(z_scaled, float)
        q = self.mpqp
        J = 0.5 * z @ q.H @ z + (q.f + q.F @ self.scale_theta(th)) @ z
        Y, y, y0 = self.cost_const
        return float(self.cost_scale * J + th @ Y @ th + y @ th + y0)

    def inputs(self, theta_phys, z_scaled) -> np.ndarray:
        """The predicted input sequence :math:`u_0..u_{H_p-1}` (shape ``(Hp, m)``)."""
        th = np.asarray(theta_phys, float)
        m, n = self.n_inputs, self.n_states
        dz = self.unscale_z(z_scaled)[:m * self.n_moves].reshape(self.n_moves, m)
        u = np.empty((self.spec.Hp, m))
        cur = th[n:n + m].copy()
        starts = self.spec.block_starts
        for b, L in enumerate(self.spec.block_lengths):
            cur = cur + dz[b]
            u[starts[b]:starts[b] + L] = cur
        return u


def condense(spec: MPCSpec, model: DiscreteModel, output_names=None,
             row_tol: float = 1e-12) -> CondensedMPC:
    """Condense one mode's MPC into a scaled mpQP.

    Parameters
    ----------
    spec : MPCSpec
    model : DiscreteModel
        The mode's discrete model (its ``state_names`` name the states).
    output_names : sequence of str, optional
        Names of the model's outputs (default ``y0, y1, ...``).
    row_tol : float
        Coefficients below ``row_tol`` times a row's largest magnitude count as zero.
        A row without decision variables (it restricts θ only, e.g. a step-0 bound or a
        signal that no input reaches) is dropped when it holds over the whole θ box, and
        recorded in ``dropped_rows``; it is an error when it holds nowhere in the box.
        No other row is removed (duplicates and rows redundant for other reasons stay).

    Returns
    -------
    CondensedMPC

    Notes
    -----
    Built on the extended vector :math:`w = [z_{phys}; \\theta_{phys}; 1]`: every predicted
    signal is a row :math:`a^\\top w`, the cost is :math:`J = w^\\top M w` with
    :math:`M = \\sum q\\,a a^\\top`, and every constraint is :math:`g^\\top w \\le 0`. Then
    :math:`H = 2M_{zz}`, :math:`F = 2M_{z\\theta}`, :math:`f = 2M_{z1}`, :math:`A = g_z`,
    :math:`B = -g_\\theta`, :math:`b = -g_1`. Scaling: :math:`H_s = Z H Z / c_J`,
    :math:`F_s = Z F \\Theta / c_J`, :math:`f_s = Zf/c_J`, :math:`A_s = AZ`,
    :math:`B_s = B\\Theta` with :math:`Z, \\Theta` the diagonal scales and :math:`c_J` the
    largest diagonal entry of :math:`ZHZ`; each constraint row is then divided by the
    2-norm of its :math:`[A_s\\ B_s]` row (a positive row scaling, same feasible set).
    """
    if not isinstance(model, DiscreteModel):
        raise ValueError(f"model: must be a DiscreteModel, got {type(model).__name__}")
    sig = _signals(model, output_names, spec.signals)
    _check_against_model(spec, model, sig)
    n, m, Hp = model.n, model.m, spec.Hp
    lengths, starts = spec.block_lengths, spec.block_starts
    nb = len(lengths)
    ng = len(spec.slacks)
    nz = nb * m + ng
    snames = sig.names[:n]
    box_by_name = {b.name: b for b in spec.state_box}
    theta_iv = [box_by_name[s] for s in snames] + [i.prev for i in spec.inputs] + list(spec.references)
    p = len(theta_iv)
    W = nz + p + 1
    iz_eps = {g.name: nb * m + k for k, g in enumerate(spec.slacks)}
    i_x, i_u, i_r = nz, nz + n, nz + n + m
    ref_idx = {r.name: i_r + k for k, r in enumerate(spec.references)}
    one = W - 1

    # Inputs u_j (j = 0..Hp) and states x_j (j = 0..Hp) as rows over w.
    U = np.zeros((Hp + 1, m, W))
    for j in range(Hp + 1):
        U[j][:, i_u:i_u + m] = np.eye(m)
        for b in range(nb):
            if starts[b] <= j:
                U[j][:, b * m:(b + 1) * m] += np.eye(m)
    X = np.zeros((Hp + 1, n, W))
    X[0][:, i_x:i_x + n] = np.eye(n)
    for j in range(Hp):
        X[j + 1] = model.Phi @ X[j] + model.Gamma @ U[j]
        X[j + 1][:, one] += model.gamma

    def signal(k: int, j: int) -> np.ndarray:
        a = sig.Cs[k] @ X[j] + sig.Ds[k] @ U[min(j, Hp)]
        a = a.copy()
        a[one] += sig.es[k]
        return a

    def ref_row(r) -> np.ndarray:
        a = np.zeros(W)
        if isinstance(r, str):
            a[ref_idx[r]] = 1.0
        else:
            a[one] = r
        return a

    # Cost J = wᵀ M w.
    M = np.zeros((W, W))
    for t in spec.tracks:
        k = sig.index(t.signal, "tracks")
        if t.weight == 0:
            continue
        rr = ref_row(t.reference)
        for j in range(1, Hp + 1):
            a = signal(k, j) - rr
            M += t.weight * np.outer(a, a)
    P = _terminal_weight(spec, model, sig)
    # The terminal target ξ* (rows over w): the steady state the references imply, unless given.
    Xs = Us = None
    if P is not None and spec.terminal.target is None:
        Xs, Us = _steady_target(spec, model, sig, W, one, ref_row)
    for c, inp in enumerate(spec.inputs):
        if inp.R > 0:
            for j in range(Hp):
                a = U[j][c] if Us is None else U[j][c] - Us[c]
                M += inp.R * np.outer(a, a)
        if inp.R_delta > 0:
            for b in range(nb):
                M[b * m + c, b * m + c] += inp.R_delta
    for g in spec.slacks:
        e = iz_eps[g.name]
        M[e, e] += g.quadratic
        M[e, one] += 0.5 * g.linear
        M[one, e] += 0.5 * g.linear
    if P is not None:
        Xi = X[Hp] if P.shape[0] == n else np.vstack([X[Hp], U[Hp - 1]])
        Xi = Xi.copy()
        if Xs is not None:
            Xi -= Xs if P.shape[0] == n else np.vstack([Xs, Us])
        else:
            tgt = np.array(spec.terminal.target)
            if tgt.size != P.shape[0]:
                raise ValueError(f"MPCSpec.terminal.target: length {tgt.size} does not match the "
                                 f"terminal weight of size {P.shape[0]}")
            Xi[:, one] -= tgt
        M += Xi.T @ P @ Xi

    # Constraints gᵀw ≤ 0.
    rows, labels, last_rows, last_labels = [], [], [], []

    def add(g: np.ndarray, label: str, last: bool = False) -> None:
        (last_rows if last else rows).append(g)
        (last_labels if last else labels).append(label)

    for c, inp in enumerate(spec.inputs):
        for b in range(nb):
            if math.isfinite(inp.upper):
                g = U[starts[b]][c].copy()
                g[one] -= inp.upper
                add(g, f"{inp.name}[{starts[b]}] <= {inp.upper:g}")
            if math.isfinite(inp.lower):
                g = -U[starts[b]][c]
                g[one] += inp.lower
                add(g, f"{inp.name}[{starts[b]}] >= {inp.lower:g}")
        for b in range(nb):
            for lim, sgn, op in ((inp.rate_upper, 1.0, "<="), (inp.rate_lower, -1.0, ">=")):
                if math.isfinite(lim):
                    g = np.zeros(W)
                    g[b * m + c] = sgn
                    g[one] = -sgn * lim
                    add(g, f"d{inp.name}[{starts[b]}] {op} {lim:g}")
    for bd in spec.bounds:
        k = sig.index(bd.signal, "bounds")
        steps = bd.steps if bd.steps is not None else range(1, Hp + 1)
        off = ref_row(bd.relative_to) if bd.relative_to else np.zeros(W)
        rel = f"{bd.relative_to} + " if bd.relative_to else ""
        kind = f"soft {bd.soft}" if bd.soft else "hard"
        for j in steps:
            a = signal(k, j)
            for lim, sgn, op in ((bd.upper, 1.0, "<="), (bd.lower, -1.0, ">=")):
                if not math.isfinite(lim):
                    continue
                g = sgn * (a - off)
                g[one] -= sgn * lim
                if bd.soft:
                    g[iz_eps[bd.soft]] -= 1.0
                add(g, f"{bd.signal}[{j}] {op} {rel}{lim:g} ({kind})", last=(j == 0))
    for g_ in spec.slacks:
        g = np.zeros(W)
        g[iz_eps[g_.name]] = -1.0
        add(g, f"eps_{g_.name} >= 0")
    rows += last_rows
    labels += last_labels

    G = np.array(rows).reshape(len(rows), W)
    th_lo = np.array([iv.lower for iv in theta_iv])
    th_hi = np.array([iv.upper for iv in theta_iv])
    keep, dropped = [], []
    for r in range(G.shape[0]):
        big = row_tol * max(np.abs(G[r]).max(initial=0.0), 1.0)
        if np.abs(G[r, :nz]).max(initial=0.0) <= big:
            # No decision variable: the row restricts θ only. Its largest value over the
            # box (interval arithmetic, exact for one row) decides whether it is redundant.
            gt = np.where(np.abs(G[r, nz:one]) <= big, 0.0, G[r, nz:one])
            worst = G[r, one] + np.sum(np.maximum(gt * th_lo, gt * th_hi))
            if worst <= 0:
                dropped.append(labels[r])
                continue
            best = G[r, one] + np.sum(np.minimum(gt * th_lo, gt * th_hi))
            if best > 0:
                raise ValueError(f"constraint {labels[r]} cannot hold for any θ in the box "
                                 f"(its least value over the box is {best:g} > 0)")
        keep.append(r)
    G = G[keep]
    labels = [labels[r] for r in keep]

    # Physical mpQP pieces.
    Hph = 2.0 * M[:nz, :nz]
    Fph = 2.0 * M[:nz, nz:nz + p]
    fph = 2.0 * M[:nz, one]
    Aph, Bph, bph = G[:, :nz], -G[:, nz:nz + p], -G[:, one]
    const = (M[nz:nz + p, nz:nz + p].copy(), 2.0 * M[nz:nz + p, one].copy(), float(M[one, one]))

    theta_scale = np.array([iv.scale for iv in theta_iv])
    z_scale = np.concatenate([np.tile([i.scale for i in spec.inputs], nb),
                              [g.scale for g in spec.slacks]])
    Hz = z_scale[:, None] * Hph * z_scale[None, :]
    cJ = float(np.max(np.diag(Hz)))
    if not cJ > 0:
        raise ValueError("MPCSpec: the cost has no weight on the decision variables "
                         "(all track weights, R and R_delta are zero)")
    Hs = Hz / cJ
    Hs = 0.5 * (Hs + Hs.T)
    if np.linalg.eigvalsh(Hs).min() <= 1e-12:
        raise ValueError("MPCSpec: the condensed Hessian is not positive definite; add R_delta "
                         "or R weight, or weight a signal that every move affects")
    Fs = z_scale[:, None] * Fph * theta_scale[None, :] / cJ
    fs = z_scale * fph / cJ
    As = Aph * z_scale[None, :]
    Bs = Bph * theta_scale[None, :]
    nrm = np.linalg.norm(np.hstack([As, Bs]), axis=1)
    As, Bs, bs = As / nrm[:, None], Bs / nrm[:, None], bph / nrm
    tmin = np.array([iv.lower for iv in theta_iv]) / theta_scale
    tmax = np.array([iv.upper for iv in theta_iv]) / theta_scale
    qp = MPQP(Hs, fs, Fs, As, bs, Bs, tmin, tmax, name=spec.name)
    theta_names = tuple(snames) + tuple(f"{i.name}_prev" for i in spec.inputs) + \
        tuple(r.name for r in spec.references)
    z_names = tuple(f"d{i.name}[{starts[b]}]" for b in range(nb) for i in spec.inputs) + \
        tuple(f"eps_{g.name}" for g in spec.slacks)
    return CondensedMPC(spec, qp, theta_names, z_names, theta_scale, z_scale, cJ, const,
                        tuple(labels), tuple(dropped), m, nb, ng, n)


# ---------------------------------------------------------------------------------------
# Online solutions (oracles)


def solve_condensed(cmpc: CondensedMPC, theta_phys, tol: float = 1e-10):
    """Solve the condensed QP at one physical θ (DAQP, dual active set).

    Returns
    -------
    z_scaled : ndarray or None
        ``None`` when the QP is infeasible at θ.
    cost : float
        The physical MPC cost :math:`J` (``inf`` when infeasible).
    """
    import daqp
    q = cmpc.mpqp
    th = cmpc.scale_theta(theta_phys)
    f = np.array(q.f + q.F @ th, dtype=float)
    bu = np.array(q.b + q.B @ th, dtype=float)
    bl = np.full_like(bu, -1e30)
    z, _, flag, _ = daqp.solve(np.array(q.H, dtype=float), f, np.array(q.A, dtype=float), bu, bl,
                               np.zeros(bu.size, dtype=np.int32), primal_tol=tol)
    if flag == -1:  # DAQP: primal infeasible
        return None, math.inf
    if flag < 1:
        raise RuntimeError(f"solve_condensed: DAQP exit flag {flag} at θ = {np.asarray(theta_phys)}")
    return np.asarray(z), cmpc.cost(theta_phys, z)


def solve_direct(spec: MPCSpec, model: DiscreteModel, theta_phys, output_names=None,
                 solver_opts: Mapping | None = None):
    """The same MPC written directly (states as variables), solved by cvxpy + Clarabel.

    This is the oracle for :func:`condense`: it shares only the signal look-up, not the
    prediction algebra. Constraints are in physical units; each signal row is divided by
    the signal's box/limit magnitude only for the solver's benefit.

    Parameters
    ----------
    theta_phys : array
        ``[x̂; u_prev; r]`` in physical units, in the order of :func:`condense`'s θ.

    Returns
    -------
    u : ndarray, shape (Hp, m)
        The optimal input sequence, or ``None`` if infeasible.
    cost : float
        The optimal cost :math:`J` (``inf`` if infeasible).
    """
    import cvxpy as cp
    sig = _signals(model, output_names, spec.signals)
    _check_against_model(spec, model, sig)
    n, m, Hp = model.n, model.m, spec.Hp
    th = np.asarray(theta_phys, float)
    box = {b.name: b for b in spec.state_box}
    snames = sig.names[:n]
    xs = np.array([box[s].scale for s in snames])
    x0, u_prev = th[:n], th[n:n + m]
    r = {ref.name: th[n + m + k] for k, ref in enumerate(spec.references)}
    us = np.array([i.scale for i in spec.inputs])
    # Variables in scaled units (x = xs ⊙ ξ, u = us ⊙ ν) for the solver's conditioning.
    xi = cp.Variable((Hp + 1, n))
    nu = cp.Variable((Hp, m))
    eps = {g.name: cp.Variable(nonneg=True) for g in spec.slacks}
    Phi_s = model.Phi * (1.0 / xs)[:, None] * xs[None, :]
    Gam_s = model.Gamma * (1.0 / xs)[:, None] * us[None, :]
    gam_s = model.gamma / xs
    cons = [xi[0] == x0 / xs]
    for j in range(Hp):
        cons.append(xi[j + 1] == Phi_s @ xi[j] + Gam_s @ nu[j] + gam_s)
    starts = set(spec.block_starts)
    for j in range(1, Hp):
        if j not in starts:
            cons.append(nu[j] == nu[j - 1])

    def sig_expr(k, j):
        uj = nu[min(j, Hp - 1)]  # u_Hp is held at u_{Hp-1}
        return (sig.Cs[k] * xs) @ xi[j] + (sig.Ds[k] * us) @ uj + sig.es[k]

    def ref_val(ref):
        return r[ref] if isinstance(ref, str) else ref

    P = _terminal_weight(spec, model, sig)
    x_s, u_s = np.zeros(n), np.zeros(m)
    if P is not None and spec.terminal.target is None:
        # the steady state at this θ, from the equations written out at the point (the
        # condensing maps the same equations to an affine function of θ)
        act = [t for t in spec.tracks if t.weight > 0]
        Mss = np.block([[model.Phi - np.eye(n), model.Gamma],
                        [np.array([sig.Cs[sig.names.index(t.signal)] for t in act]).reshape(len(act), n),
                         np.array([sig.Ds[sig.names.index(t.signal)] for t in act]).reshape(len(act), m)]])
        rhs = np.concatenate([-model.gamma, [ref_val(t.reference) - sig.es[sig.names.index(t.signal)]
                                             for t in act]])
        if np.any(rhs):
            sol = np.linalg.lstsq(Mss, rhs, rcond=None)[0]
            x_s, u_s = sol[:n], sol[n:]
    terms = []
    for t in spec.tracks:
        k = sig.names.index(t.signal)
        for j in range(1, Hp + 1):
            terms.append(t.weight * cp.square(sig_expr(k, j) - ref_val(t.reference)))
    du = [cp.multiply(nu[0], us) - u_prev] + [cp.multiply(nu[j] - nu[j - 1], us) for j in range(1, Hp)]
    for c, inp in enumerate(spec.inputs):
        for j in range(Hp):
            if inp.R:
                terms.append(inp.R * cp.square(nu[j, c] * us[c] - u_s[c]))
            if inp.R_delta:
                terms.append(inp.R_delta * cp.square(du[j][c]))
            if math.isfinite(inp.upper):
                cons.append(nu[j, c] * us[c] <= inp.upper)
            if math.isfinite(inp.lower):
                cons.append(nu[j, c] * us[c] >= inp.lower)
            if math.isfinite(inp.rate_upper):
                cons.append(du[j][c] <= inp.rate_upper)
            if math.isfinite(inp.rate_lower):
                cons.append(du[j][c] >= inp.rate_lower)
    for g in spec.slacks:
        terms.append(g.quadratic * cp.square(eps[g.name]) + g.linear * eps[g.name])
    for bd in spec.bounds:
        k = sig.names.index(bd.signal)
        off = r[bd.relative_to] if bd.relative_to else 0.0
        e = eps[bd.soft] if bd.soft else 0.0
        for j in (bd.steps if bd.steps is not None else range(1, Hp + 1)):
            s = sig_expr(k, j)
            if math.isfinite(bd.upper):
                cons.append(s <= off + bd.upper + e)
            if math.isfinite(bd.lower):
                cons.append(s >= off + bd.lower - e)
    if P is not None:
        xiH = cp.multiply(xs, xi[Hp])
        if P.shape[0] != n:
            xiH = cp.hstack([xiH, cp.multiply(us, nu[Hp - 1])])
        if spec.terminal.target is not None:
            xiH = xiH - np.array(spec.terminal.target)
        else:
            xiH = xiH - (x_s if P.shape[0] == n else np.concatenate([x_s, u_s]))
        Ps = 0.5 * (P + P.T)
        terms.append(cp.quad_form(xiH, Ps, assume_PSD=True))
    # A positive factor on the objective changes no minimiser; it keeps Clarabel's
    # termination tests meaningful when ρ or Q·r² are 1e7 (the reference plant).
    refmag = [1.0] + [abs(v) for v in r.values()] + \
        [abs(t.reference) for t in spec.tracks if not isinstance(t.reference, str)]
    wmax = max([1.0] + [t.weight * max(refmag) ** 2 for t in spec.tracks]
               + [(i.R + i.R_delta) * i.scale ** 2 for i in spec.inputs]
               + [g.quadratic * g.scale ** 2 for g in spec.slacks])
    obj_scale = 1.0 / wmax
    obj = cp.Minimize(obj_scale * cp.sum(cp.hstack(terms)) if terms else 0)
    prob = cp.Problem(obj, cons)
    opts = dict(tol_gap_abs=1e-10, tol_gap_rel=1e-10, tol_feas=1e-10, tol_ktratio=1e-8,
                max_iter=500)
    opts.update(solver_opts or {})
    prob.solve(solver=cp.CLARABEL, **opts)
    if prob.status in (cp.INFEASIBLE, cp.INFEASIBLE_INACCURATE):
        return None, math.inf
    if prob.status != cp.OPTIMAL:
        raise RuntimeError(f"solve_direct: Clarabel returned {prob.status!r} at θ = {th}")
    return np.asarray(nu.value) * us[None, :], float(prob.value) / obj_scale
