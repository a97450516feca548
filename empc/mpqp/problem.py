"""The multi-parametric QP data type and its loader.

An mpQP is

.. math::

    \\min_z \\tfrac12 z^\\top H z + (f + F\\theta)^\\top z
    \\quad\\text{s.t.}\\quad A z \\le b + B\\theta,\\quad
    A_{eq} z = b_{eq} + B_{eq}\\theta,
    \\qquad \\theta_{\\min} \\le \\theta \\le \\theta_{\\max}.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

__all__ = ["MPQP", "load_npz"]


def _as_array(name: str, value, ndim: int) -> np.ndarray:
    try:
        arr = np.array(value, dtype=float, copy=True)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a real numeric array, got {value!r}") from exc
    if arr.ndim != ndim:
        raise ValueError(f"{name} must be {ndim}-D, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        bad = np.argwhere(~np.isfinite(arr))[0]
        raise ValueError(f"{name} must be finite; {name}[{', '.join(map(str, bad))}] = {arr[tuple(bad)]}")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True)
class MPQP:
    """A multi-parametric quadratic program.

    .. math::

        z^*(\\theta) = \\arg\\min_z \\tfrac12 z^\\top H z + (f + F\\theta)^\\top z
        \\quad\\text{s.t.}\\quad A z \\le b + B\\theta,\\quad A_{eq} z = b_{eq} + B_{eq}\\theta,

    for parameters in the box :math:`\\theta_{\\min} \\le \\theta \\le \\theta_{\\max}`.

    Parameters
    ----------
    H : (n, n) array
        Symmetric Hessian.  :func:`empc.mpqp.solve` requires it positive definite
        (or an explicit ``regularize=`` request).
    f : (n,) array
    F : (n, p) array
    A : (m, n) array
        Constraint matrix; zero rows are allowed and act as constraints on θ only.
    b : (m,) array
    B : (m, p) array
    theta_min, theta_max : (p,) arrays
        Parameter box, ``theta_min < theta_max`` element-wise.
    name : str, optional
    Aeq : (q, n) array, optional
        Equality constraints ``Aeq z = beq + Beq θ`` in the notation of ``A z <= b + B θ``
        (default: none).  :func:`empc.mpqp.solve` eliminates them exactly (particular
        solution plus an orthonormal null-space basis, see ``docs/mpqp.md`` §1); the laws it
        returns are for the original ``z``.  Linearly dependent rows are allowed if they are
        consistent.
    beq : (q,) array, optional
    Beq : (q, p) array, optional
        Default zeros when ``Aeq`` is given.

    Raises
    ------
    ValueError
        On wrong shapes, non-finite entries, asymmetric ``H`` or an empty box;
        the message names the field and the offending value.
    """

    H: np.ndarray
    f: np.ndarray
    F: np.ndarray
    A: np.ndarray
    b: np.ndarray
    B: np.ndarray
    theta_min: np.ndarray
    theta_max: np.ndarray
    name: str = field(default="", compare=False)
    Aeq: np.ndarray | None = None
    beq: np.ndarray | None = None
    Beq: np.ndarray | None = None

    def __post_init__(self):
        H = _as_array("H", self.H, 2)
        if H.shape[0] != H.shape[1] or H.shape[0] == 0:
            raise ValueError(f"H must be square and non-empty, got shape {H.shape}")
        n = H.shape[0]
        asym = np.abs(H - H.T).max()
        if asym > 1e-9 * max(1.0, np.abs(H).max()):
            i, j = np.unravel_index(np.argmax(np.abs(H - H.T)), H.shape)
            raise ValueError(f"H must be symmetric; H[{i},{j}] = {H[i, j]} but H[{j},{i}] = {H[j, i]}")
        f = _as_array("f", self.f, 1)
        if f.shape != (n,):
            raise ValueError(f"f must have shape ({n},), got {f.shape}")
        tmin = _as_array("theta_min", self.theta_min, 1)
        tmax = _as_array("theta_max", self.theta_max, 1)
        p = tmin.shape[0]
        if p == 0:
            raise ValueError("theta_min must have at least one entry (p >= 1)")
        if tmax.shape != (p,):
            raise ValueError(f"theta_max must have shape ({p},) like theta_min, got {tmax.shape}")
        bad = np.flatnonzero(~(tmin < tmax))
        if bad.size:
            i = bad[0]
            raise ValueError(
                f"theta_max must exceed theta_min element-wise; theta_min[{i}] = {tmin[i]}, "
                f"theta_max[{i}] = {tmax[i]}")
        F = _as_array("F", self.F, 2)
        if F.shape != (n, p):
            raise ValueError(f"F must have shape ({n}, {p}), got {F.shape}")
        A = _as_array("A", np.reshape(self.A, (-1, n)) if np.size(self.A) == 0 else self.A, 2)
        if A.shape[1] != n:
            raise ValueError(f"A must have {n} columns, got shape {A.shape}")
        m = A.shape[0]
        b = _as_array("b", self.b, 1)
        if b.shape != (m,):
            raise ValueError(f"b must have shape ({m},), got {b.shape}")
        B = _as_array("B", np.reshape(self.B, (-1, p)) if np.size(self.B) == 0 else self.B, 2)
        if B.shape != (m, p):
            raise ValueError(f"B must have shape ({m}, {p}), got {B.shape}")
        if self.Aeq is None and (self.beq is not None or self.Beq is not None):
            raise ValueError("beq/Beq given without Aeq")
        Aeq = _as_array("Aeq", np.zeros((0, n)) if self.Aeq is None or np.size(self.Aeq) == 0
                        else self.Aeq, 2)
        if Aeq.shape[1] != n:
            raise ValueError(f"Aeq must have {n} columns, got shape {Aeq.shape}")
        q = Aeq.shape[0]
        beq = _as_array("beq", np.zeros(q) if self.beq is None or q == 0 else self.beq, 1)
        if beq.shape != (q,):
            raise ValueError(f"beq must have shape ({q},), got {beq.shape}")
        Beq = _as_array("Beq", np.zeros((q, p)) if self.Beq is None or q == 0 else self.Beq, 2)
        if Beq.shape != (q, p):
            raise ValueError(f"Beq must have shape ({q}, {p}), got {Beq.shape}")
        for k, v in dict(H=H, f=f, F=F, A=A, b=b, B=B, theta_min=tmin, theta_max=tmax,
                         Aeq=Aeq, beq=beq, Beq=Beq).items():
            object.__setattr__(self, k, v)

    @property
    def n(self) -> int:
        """Number of decision variables."""
        return self.H.shape[0]

    @property
    def m(self) -> int:
        """Number of constraints."""
        return self.A.shape[0]

    @property
    def meq(self) -> int:
        """Number of equality constraints."""
        return self.Aeq.shape[0]

    @property
    def p(self) -> int:
        """Number of parameters."""
        return self.theta_min.shape[0]

    def arrays(self) -> dict:
        """The defining arrays, by field name (``Aeq, beq, Beq`` only when there are equalities)."""
        d = dict(H=self.H, f=self.f, F=self.F, A=self.A, b=self.b, B=self.B,
                 theta_min=self.theta_min, theta_max=self.theta_max)
        if self.meq:
            d.update(Aeq=self.Aeq, beq=self.beq, Beq=self.Beq)
        return d

    def to_npz(self, path) -> None:
        """Write the problem to ``path`` (``numpy.savez_compressed``)."""
        np.savez_compressed(path, **self.arrays(), name=np.array(self.name))


def load_npz(path, name: str | None = None) -> MPQP:
    """Load an mpQP from an ``.npz`` holding ``H, f, F, A, b, B, theta_min, theta_max``
    (and optionally ``Aeq, beq, Beq``).

    Other entries (e.g. ``theta_scale``, ``z_scale``, ``note``) are ignored.

    Parameters
    ----------
    path : str or Path
    name : str, optional
        Name stored in the problem (default: the file stem).
    """
    path = Path(path)
    with np.load(path, allow_pickle=False) as d:
        missing = [k for k in ("H", "f", "F", "A", "b", "B", "theta_min", "theta_max") if k not in d.files]
        if missing:
            raise ValueError(f"{path}: missing arrays {missing}")
        eq = {k: d[k] for k in ("Aeq", "beq", "Beq") if k in d.files}
        return MPQP(d["H"], d["f"], d["F"], d["A"], d["b"], d["B"], d["theta_min"], d["theta_max"],
                    name=name if name is not None else path.stem, **eq)
