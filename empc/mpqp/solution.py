"""Critical regions, the explicit solution and its serialisation."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from .problem import MPQP

__all__ = ["CriticalRegion", "MPQPSolution"]


def _ro(a, dtype=float):
    a = np.array(a, dtype=dtype, copy=True)
    a.setflags(write=False)
    return a


@dataclass(frozen=True)
class CriticalRegion:
    """One critical region of an mpQP and its affine laws.

    For the optimal active set :math:`\\mathcal A` (linearly independent rows
    :math:`A_{\\mathcal A}`), the KKT conditions

    .. math::

        H z + f + F\\theta + A_{\\mathcal A}^\\top \\lambda = 0,\\quad
        A_{\\mathcal A} z = b_{\\mathcal A} + B_{\\mathcal A}\\theta,\\quad
        \\lambda \\ge 0,\\quad A_{\\mathcal N} z \\le b_{\\mathcal N} + B_{\\mathcal N}\\theta

    give :math:`z^*(\\theta) = K\\theta + k` and :math:`\\lambda(\\theta) = L\\theta + l`
    on the polyhedron ``{θ : E θ <= e}`` (its non-redundant rows only, including
    facets of the parameter box and of the parameter-only constraints).

    Attributes
    ----------
    E : (r, p) array, e : (r,) array
        Region ``{θ : E θ <= e}``; rows are scaled to unit norm in the
        normalised parameter ``t = (θ - c)/s`` (box mapped to ``[-1, 1]^p``),
        so ``E θ - e`` is a distance in those units.
    K : (n, p) array, k : (n,) array
        Primal law.
    L : (|A|, p) array, l : (|A|,) array
        Dual law of the active constraints, in the order of ``active``.
    active : tuple of int
        Indices (into the rows of the problem's ``A``) of the active set.
    center : (p,) array
        Chebyshev centre of the region (in θ).
    radius : float
        Chebyshev radius in normalised units ``t``.
    """

    E: np.ndarray
    e: np.ndarray
    K: np.ndarray
    k: np.ndarray
    L: np.ndarray
    l: np.ndarray
    active: tuple
    center: np.ndarray
    radius: float

    def __post_init__(self):
        E = _ro(self.E)
        e = _ro(self.e)
        K = _ro(self.K)
        k = _ro(self.k)
        L = _ro(self.L)
        l = _ro(self.l)
        c = _ro(self.center)
        if E.ndim != 2 or e.shape != (E.shape[0],):
            raise ValueError(f"E/e must be (r, p)/(r,), got {E.shape}/{e.shape}")
        p = E.shape[1]
        if K.ndim != 2 or K.shape[1] != p or k.shape != (K.shape[0],):
            raise ValueError(f"K/k must be (n, {p})/(n,), got {K.shape}/{k.shape}")
        act = tuple(int(i) for i in self.active)
        if L.shape != (len(act), p) or l.shape != (len(act),):
            raise ValueError(f"L/l must be ({len(act)}, {p})/({len(act)},), got {L.shape}/{l.shape}")
        if c.shape != (p,):
            raise ValueError(f"center must have shape ({p},), got {c.shape}")
        for name, v in dict(E=E, e=e, K=K, k=k, L=L, l=l, center=c).items():
            if not np.all(np.isfinite(v)):
                raise ValueError(f"region field {name} has non-finite entries")
            object.__setattr__(self, name, v)
        object.__setattr__(self, "active", act)
        object.__setattr__(self, "radius", float(self.radius))

    @classmethod
    def _trusted(cls, E, e, K, k, L, l, active, center, radius, copy=True):
        """Construct from the solver's own (finite, consistently shaped) arrays without the checks.

        ``copy=False``: the arrays are fresh float arrays that the region may own (made
        read-only in place)."""
        self = object.__new__(cls)
        for name, v in (("E", E), ("e", e), ("K", K), ("k", k), ("L", L), ("l", l), ("center", center)):
            if copy:
                v = np.array(v, dtype=float, copy=True)
            v.setflags(write=False)
            object.__setattr__(self, name, v)
        object.__setattr__(self, "active", tuple(active))
        object.__setattr__(self, "radius", float(radius))
        return self

    def contains(self, theta, tol: float = 1e-9) -> bool:
        """True if ``E θ <= e + tol``."""
        return bool(np.all(self.E @ np.asarray(theta, float) <= self.e + tol))

    def z(self, theta) -> np.ndarray:
        """Primal law ``K θ + k``."""
        return self.K @ np.asarray(theta, float) + self.k

    def dual(self, theta) -> np.ndarray:
        """Dual law ``L θ + l`` of the active constraints."""
        return self.L @ np.asarray(theta, float) + self.l


@dataclass(frozen=True)
class MPQPSolution:
    """Explicit solution of an mpQP: a polyhedral partition with affine laws.

    Attributes
    ----------
    problem : MPQP
    regions : tuple of CriticalRegion
        The full-dimensional critical regions found (each optimal active set once).
    status : str
        ``"complete"`` (finished and certified), ``"uncertified"`` (finished, but the
        certificate failed: ``certificate["reason"]`` says what and what to change),
        ``"max_regions"`` or ``"time_limit"`` (the last two mean the partition is partial).
    stats : dict
        Counters (LPs, candidate active sets, seconds, ...).
    certificate : dict, optional
        What :func:`empc.mpqp.solve` proved (``docs/mpqp.md`` §8): ``certified``,
        ``optimal_laws`` (every law satisfies the KKT conditions on its whole region),
        ``covered`` (every facet piece resolved), ``max_violation``, ``unresolved_facets``,
        ``thin_facet_pieces``, ``lps``, ``seconds``, ``reason``.
    """

    problem: MPQP
    regions: tuple
    status: str = "complete"
    stats: dict = field(default_factory=dict, compare=False)
    certificate: dict | None = field(default=None, compare=False)

    STATUSES = ("complete", "uncertified", "max_regions", "time_limit")

    def __post_init__(self):
        if not isinstance(self.problem, MPQP):
            raise ValueError(f"problem must be an MPQP, got {type(self.problem).__name__}")
        object.__setattr__(self, "regions", tuple(self.regions))
        if self.status not in self.STATUSES:
            raise ValueError(f"status must be one of {self.STATUSES}, got {self.status!r}")

    @property
    def complete(self) -> bool:
        """True when the exploration finished and the partition is certified."""
        return self.status == "complete"

    def __len__(self):
        return len(self.regions)

    # ------------------------------------------------------------------ lookup
    @cached_property
    def _stack(self):
        p = self.problem.p
        if not self.regions:
            return np.zeros((0, p)), np.zeros(0), np.zeros(0, dtype=np.intp), np.zeros(1, dtype=np.intp)
        E = np.vstack([r.E for r in self.regions])
        e = np.concatenate([r.e for r in self.regions])
        counts = np.array([r.E.shape[0] for r in self.regions], dtype=np.intp)
        starts = np.concatenate([[0], np.cumsum(counts)])
        owner = np.repeat(np.arange(len(self.regions)), counts)
        return E, e, owner, starts

    @cached_property
    def _laws(self):
        n, p = self.problem.n, self.problem.p
        if not self.regions:
            return np.zeros((0, n, p)), np.zeros((0, n))
        return np.stack([r.K for r in self.regions]), np.stack([r.k for r in self.regions])

    def _in_box(self, Theta, tol):
        pr = self.problem
        s = (pr.theta_max - pr.theta_min) / 2
        return np.all((Theta >= pr.theta_min - tol * s) & (Theta <= pr.theta_max + tol * s), axis=1)

    def violations(self, Theta, chunk_rows: int = 4_000_000):
        """Max row violation ``max_i (E θ - e)_i`` for every (sample, region): (N, R) array."""
        Theta = np.atleast_2d(np.asarray(Theta, float))
        E, e, owner, starts = self._stack
        N = Theta.shape[0]
        out = np.empty((N, len(self.regions)))
        if not self.regions:
            return out
        # process regions in blocks so the (N, rows) temporary stays bounded
        block = max(1, chunk_rows // max(N, 1))
        r0 = 0
        nreg = len(self.regions)
        while r0 < nreg:
            r1 = r0
            while r1 < nreg and starts[r1 + 1] - starts[r0] <= block:
                r1 += 1
            r1 = max(r1, r0 + 1)
            a, b_ = starts[r0], starts[r1]
            V = Theta @ E[a:b_].T - e[a:b_]
            out[:, r0:r1] = np.maximum.reduceat(V, starts[r0:r1] - a, axis=1)
            r0 = r1
        return out

    def locate_batch(self, Theta, tol: float = 1e-8) -> np.ndarray:
        """Region index for each row of ``Theta`` (``-1`` if none).

        The region with the smallest maximal violation is returned when it is
        at most ``tol`` (normalised units).
        """
        Theta = np.atleast_2d(np.asarray(Theta, float))
        if Theta.shape[1] != self.problem.p:
            raise ValueError(f"Theta must have {self.problem.p} columns, got shape {Theta.shape}")
        idx = np.full(Theta.shape[0], -1, dtype=np.intp)
        if not self.regions:
            return idx
        inbox = self._in_box(Theta, tol)
        rows = np.flatnonzero(inbox)
        # chunk the samples too
        step = 2048
        for s0 in range(0, rows.size, step):
            sel = rows[s0:s0 + step]
            V = self.violations(Theta[sel])
            best = np.argmin(V, axis=1)
            ok = V[np.arange(sel.size), best] <= tol
            idx[sel[ok]] = best[ok]
        return idx

    def locate(self, theta, tol: float = 1e-8) -> int:
        """Index of a region containing ``theta``, or ``-1`` (infeasible or outside the box)."""
        theta = np.asarray(theta, float).ravel()
        if theta.shape != (self.problem.p,):
            raise ValueError(f"theta must have shape ({self.problem.p},), got {theta.shape}")
        return int(self.locate_batch(theta[None, :], tol)[0])

    def evaluate(self, theta):
        """``z*(θ)`` as an ndarray, or ``None`` where infeasible / outside the box."""
        i = self.locate(theta)
        if i < 0:
            return None
        return self.regions[i].z(np.asarray(theta, float).ravel())

    def evaluate_batch(self, Theta) -> np.ndarray:
        """``z*(θ)`` for each row of an ``(N, p)`` array; NaN rows where infeasible."""
        Theta = np.atleast_2d(np.asarray(Theta, float))
        idx = self.locate_batch(Theta)
        K, k = self._laws
        Z = np.full((Theta.shape[0], self.problem.n), np.nan)
        ok = idx >= 0
        if ok.any():
            Z[ok] = np.einsum("nij,nj->ni", K[idx[ok]], Theta[ok]) + k[idx[ok]]
        return Z

    # ------------------------------------------------------------ persistence
    def to_npz(self, path) -> None:
        """Write problem and partition to one ``.npz`` (no pickles)."""
        R = self.regions
        p, n = self.problem.p, self.problem.n
        def cat(attr, width):
            return np.vstack([getattr(r, attr) for r in R]) if R else np.zeros((0, width))
        np.savez_compressed(
            path,
            **{f"problem_{k}": v for k, v in self.problem.arrays().items()},
            problem_name=np.array(self.problem.name),
            status=np.array(self.status),
            certificate=np.array(json.dumps(self.certificate, default=str)),
            E=cat("E", p), e=np.concatenate([r.e for r in R]) if R else np.zeros(0),
            E_count=np.array([r.E.shape[0] for r in R], dtype=np.int64),
            K=np.stack([r.K for r in R]) if R else np.zeros((0, n, p)),
            k=np.stack([r.k for r in R]) if R else np.zeros((0, n)),
            L=cat("L", p), l=np.concatenate([r.l for r in R]) if R else np.zeros(0),
            active=np.concatenate([np.array(r.active, dtype=np.int64) for r in R]) if R else np.zeros(0, np.int64),
            active_count=np.array([len(r.active) for r in R], dtype=np.int64),
            center=np.stack([r.center for r in R]) if R else np.zeros((0, p)),
            radius=np.array([r.radius for r in R]),
        )

    @classmethod
    def from_npz(cls, path) -> "MPQPSolution":
        """Read a solution written by :meth:`to_npz`."""
        with np.load(path, allow_pickle=False) as d:
            prob = MPQP(**{k: d[f"problem_{k}"] for k in
                           ("H", "f", "F", "A", "b", "B", "theta_min", "theta_max", "Aeq", "beq", "Beq")
                           if f"problem_{k}" in d.files},
                        name=str(d["problem_name"]))
            es = np.concatenate([[0], np.cumsum(d["E_count"])])
            as_ = np.concatenate([[0], np.cumsum(d["active_count"])])
            regions = []
            for i in range(d["E_count"].shape[0]):
                a0, a1 = as_[i], as_[i + 1]
                regions.append(CriticalRegion(
                    E=d["E"][es[i]:es[i + 1]], e=d["e"][es[i]:es[i + 1]], K=d["K"][i], k=d["k"][i],
                    L=d["L"][a0:a1], l=d["l"][a0:a1], active=tuple(d["active"][a0:a1].tolist()),
                    center=d["center"][i], radius=float(d["radius"][i])))
            cert = json.loads(str(d["certificate"])) if "certificate" in d.files else None
            return cls(prob, tuple(regions), str(d["status"]), certificate=cert)
