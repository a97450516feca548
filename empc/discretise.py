"""Exact zero-order-hold discretisation, with measurement delay as shift states.

For :math:`\\dot x = A x + B u + c` with :math:`u` held over :math:`[kT, (k+1)T)`,

.. math::
    x_{k+1} = \\Phi x_k + \\Gamma u_k + \\gamma, \\qquad
    \\begin{bmatrix}\\Phi & \\Gamma & \\gamma\\\\ 0 & I & 0\\\\ 0 & 0 & 1\\end{bmatrix}
    = \\exp\\left(\\begin{bmatrix}A & B & c\\\\ 0 & 0 & 0\\\\ 0 & 0 & 0\\end{bmatrix} T\\right).

A measurement delay :math:`\\tau = d\\,T + \\tau'` (:math:`0 \\le \\tau' < T`) on the outputs
:math:`y = Cx + Du` is represented exactly by shift states. The sensor value taken at
:math:`t_k` is :math:`y(t_k - \\tau)`. With :math:`\\tau' = 0` the augmented state is
:math:`[x_k; w^1_k; \\dots; w^d_k]` with :math:`w^1_{k+1} = C x_k + D u_k`,
:math:`w^{j+1}_{k+1} = w^j_k`, and the delayed output is :math:`w^d_k`. With
:math:`\\tau' > 0` one more shift state is used whose update is the output at
:math:`t_k + (T - \\tau')`, i.e. :math:`w^1_{k+1} = C\\Phi(T-\\tau') x_k +
(C\\Gamma(T-\\tau') + D) u_k`, which is exact under ZOH.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .canonical import expm  # deterministic (no BLAS): the same bits on every CPU

__all__ = ["DiscreteModel", "zoh", "discretise", "with_output_delay", "delay_samples"]


@dataclass(frozen=True)
class DiscreteModel:
    """Discrete LTI model :math:`x^+ = \\Phi x + \\Gamma u + \\gamma,\\ y = C x + D u + e`.

    Attributes
    ----------
    Phi, Gamma, C, D : ndarray
        Matrices; shapes (n,n), (n,m), (ny,n), (ny,m).
    gamma, e : ndarray
        Affine terms (n,), (ny,).
    Ts : float
        Sample time [s].
    delay : float
        Output delay represented in the model [s] (0 for an undelayed model).
    n_plant : int
        Number of leading states that are the physical state (the rest are shift states).
    state_names : tuple of str
    """

    Phi: np.ndarray
    Gamma: np.ndarray
    C: np.ndarray
    D: np.ndarray
    gamma: np.ndarray
    e: np.ndarray
    Ts: float
    delay: float = 0.0
    n_plant: int = 0
    state_names: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        for name in ("Phi", "Gamma", "C", "D", "gamma", "e"):
            a = np.array(getattr(self, name), dtype=float)
            a.setflags(write=False)
            object.__setattr__(self, name, a)
        if self.n_plant == 0:
            object.__setattr__(self, "n_plant", self.Phi.shape[0])

    @property
    def n(self) -> int:
        return self.Phi.shape[0]

    @property
    def m(self) -> int:
        return self.Gamma.shape[1]

    @property
    def ny(self) -> int:
        return self.C.shape[0]

    def step(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """One step :math:`\\Phi x + \\Gamma u + \\gamma`."""
        return self.Phi @ x + self.Gamma @ np.atleast_1d(u) + self.gamma

    def output(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """:math:`C x + D u + e`."""
        return self.C @ x + self.D @ np.atleast_1d(u) + self.e


def zoh(A: np.ndarray, B: np.ndarray, T: float, c: np.ndarray | None = None
        ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact ZOH of :math:`\\dot x = Ax + Bu + c` over ``T``: returns ``(Phi, Gamma, gamma)``."""
    if not (np.isfinite(T) and T > 0):
        raise ValueError(f"sample time must be a positive finite number, got {T!r}")
    A = np.asarray(A, float)
    B = np.asarray(B, float).reshape(A.shape[0], -1)
    n, m = B.shape
    c = np.zeros(n) if c is None else np.asarray(c, float).ravel()
    M = np.zeros((n + m + 1, n + m + 1))
    M[:n, :n] = A
    M[:n, n:n + m] = B
    M[:n, -1] = c
    E = expm(M * T)
    return E[:n, :n], E[:n, n:n + m], E[:n, -1]


def delay_samples(delay: float, Ts: float) -> tuple[int, float]:
    """Split ``delay`` into whole samples ``d`` and a remainder ``τ'`` with ``0 ≤ τ' < Ts``.

    A remainder within 1e-9·Ts of a whole sample counts as a whole sample.
    """
    if not (np.isfinite(delay) and delay >= 0):
        raise ValueError(f"delay must be a finite number ≥ 0, got {delay!r}")
    q = delay / Ts
    d = int(np.floor(q + 1e-9))
    rem = delay - d * Ts
    if abs(rem) <= 1e-9 * Ts:
        rem = 0.0
    return d, max(rem, 0.0)


def discretise(A, B, C, D, Ts: float, c=None, e=None, state_names: tuple[str, ...] = ()
               ) -> DiscreteModel:
    """ZOH discretisation of one continuous mode (no delay)."""
    Phi, Gamma, gamma = zoh(A, B, Ts, c)
    C = np.asarray(C, float)
    D = np.asarray(D, float).reshape(C.shape[0], -1)
    e = np.zeros(C.shape[0]) if e is None else np.asarray(e, float)
    return DiscreteModel(Phi, Gamma, C, D, gamma, e, Ts, 0.0, Phi.shape[0], tuple(state_names))


def with_output_delay(A, B, C, D, Ts: float, delay: float, c=None, e=None,
                      state_names: tuple[str, ...] = (), output_names: tuple[str, ...] = ()
                      ) -> DiscreteModel:
    """ZOH discretisation with the outputs delayed by ``delay`` (exact, see module doc).

    The augmented state is ``[x; w¹; …; w^d]`` where each ``w^j`` is a copy of the output
    vector; the model's output is the oldest copy, so ``C`` of the result selects it and
    ``D`` is zero (for ``delay > 0``).
    """
    base = discretise(A, B, C, D, Ts, c, e, state_names)
    d, rem = delay_samples(delay, Ts)
    if d == 0 and rem == 0.0:
        return base
    n, m, ny = base.n, base.m, base.ny
    nshift = d + (1 if rem > 0 else 0)
    N = n + nshift * ny
    Phi = np.zeros((N, N))
    Gam = np.zeros((N, m))
    gam = np.zeros(N)
    Phi[:n, :n] = base.Phi
    Gam[:n] = base.Gamma
    gam[:n] = base.gamma
    if rem > 0:
        P_r, G_r, g_r = zoh(A, B, Ts - rem, c)
        C1, D1, e1 = base.C @ P_r, base.C @ G_r + base.D, base.C @ g_r + base.e
    else:
        C1, D1, e1 = base.C, base.D, base.e
    Phi[n:n + ny, :n] = C1
    Gam[n:n + ny] = D1
    gam[n:n + ny] = e1
    for j in range(1, nshift):
        Phi[n + j * ny:n + (j + 1) * ny, n + (j - 1) * ny:n + j * ny] = np.eye(ny)
    Cd = np.zeros((ny, N))
    Cd[:, N - ny:] = np.eye(ny)
    names = tuple(state_names) + tuple(
        f"{(output_names[k] if k < len(output_names) else f'y{k}')}[-{j + 1}]"
        for j in range(nshift) for k in range(ny)) if state_names else ()
    return DiscreteModel(Phi, Gam, Cd, np.zeros((ny, m)), gam, np.zeros(ny), Ts, float(delay), n, names)
