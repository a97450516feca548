"""Benchmark and test mpQPs shared by the tests and ``benchmarks/mpqp_vs_ppopt.py``.

* :func:`sparse_mpc` — the same MPC with the states as decision variables and the dynamics as
  equality constraints (given as equalities, or as pairs of opposite inequalities).
* :func:`double_integrator` — condensed linear MPC of the double integrator.
* :func:`chain_of_masses` — condensed MPC of masses coupled by springs.
* :func:`random_mpqp` — random strictly convex mpQPs, feasible on the whole box.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.linalg import expm, solve_discrete_are

from .problem import MPQP

__all__ = ["condense_mpc", "sparse_mpc", "double_integrator", "chain_of_masses", "random_mpqp", "DATA_DIR"]

DATA_DIR = Path(__file__).resolve().parent.parent / "data"


def condense_mpc(Ad, Bd, Q, R, N, u_min, u_max, x_min=None, x_max=None, x0_min=None, x0_max=None,
                 P=None, name=""):
    """Condense ``min Σ x_kᵀQx_k + u_kᵀRu_k + x_NᵀPx_N`` into an mpQP in ``θ = x₀``.

    With ``X = Φ x₀ + Γ U`` (``X = [x₁; …; x_N]``, ``U = [u₀; …; u_{N-1}]``) the cost is
    ``½ Uᵀ H U + (F x₀)ᵀ U + const`` with ``H = 2(ΓᵀQ̄Γ + R̄)``, ``F = 2ΓᵀQ̄Φ``,
    ``Q̄ = blkdiag(Q, …, Q, P)`` (``P`` defaults to the DARE solution).  Input bounds
    hold at every step and state bounds at ``k = 1…N``.
    """
    Ad, Bd = np.atleast_2d(Ad), np.atleast_2d(Bd)
    nx, nu = Bd.shape
    if P is None:
        P = solve_discrete_are(Ad, Bd, Q, R)
    Phi = np.vstack([np.linalg.matrix_power(Ad, k) for k in range(1, N + 1)])
    Gam = np.zeros((N * nx, N * nu))
    for k in range(1, N + 1):
        for j in range(k):
            Gam[(k - 1) * nx:k * nx, j * nu:(j + 1) * nu] = np.linalg.matrix_power(Ad, k - 1 - j) @ Bd
    Qb = np.kron(np.eye(N), Q)
    Qb[-nx:, -nx:] = P
    Rb = np.kron(np.eye(N), R)
    H = 2 * (Gam.T @ Qb @ Gam + Rb)
    H = (H + H.T) / 2
    F = 2 * Gam.T @ Qb @ Phi
    f = np.zeros(N * nu)
    u_min, u_max = np.broadcast_to(u_min, (nu,)), np.broadcast_to(u_max, (nu,))
    A = [np.eye(N * nu), -np.eye(N * nu)]
    b = [np.tile(u_max, N), -np.tile(u_min, N)]
    B = [np.zeros((N * nu, nx)), np.zeros((N * nu, nx))]
    if x_max is not None:
        A.append(Gam)
        b.append(np.tile(np.broadcast_to(x_max, (nx,)), N))
        B.append(-Phi)
    if x_min is not None:
        A.append(-Gam)
        b.append(-np.tile(np.broadcast_to(x_min, (nx,)), N))
        B.append(Phi)
    if x0_min is None:
        x0_min, x0_max = x_min, x_max
    return MPQP(H, f, F, np.vstack(A), np.concatenate(b), np.vstack(B),
                np.broadcast_to(x0_min, (nx,)).astype(float), np.broadcast_to(x0_max, (nx,)).astype(float),
                name=name)


def sparse_mpc(Ad, Bd, Q, R, N, u_min, u_max, x_min=None, x_max=None, x0_min=None, x0_max=None,
               P=None, equalities: str = "eq", name=""):
    """The MPC of :func:`condense_mpc` with ``z = [u₀; …; u_{N-1}; x₁; …; x_N]``.

    Cost ``½zᵀHz`` with ``H = 2 blkdiag(R̄, Q̄)``; dynamics ``x_{k+1} − A x_k − B u_k = 0``
    (``x₀ = θ``: the first block row reads ``x₁ − B u₀ = A θ``), as ``Aeq z = Beq θ``
    (``equalities="eq"``) or as the two inequalities ``≤`` and ``≥`` of each row
    (``"pairs"``, as a modelling tool that knows no equalities writes them).  The same
    bounds as :func:`condense_mpc`; the optimal ``u`` is the condensed problem's.
    """
    if equalities not in ("eq", "pairs"):
        raise ValueError(f"equalities must be 'eq' or 'pairs', got {equalities!r}")
    Ad, Bd = np.atleast_2d(Ad), np.atleast_2d(Bd)
    nx, nu = Bd.shape
    if P is None:
        P = solve_discrete_are(Ad, Bd, Q, R)
    nU, nX = N * nu, N * nx
    Qb = np.kron(np.eye(N), Q)
    Qb[-nx:, -nx:] = P
    H = 2 * np.block([[np.kron(np.eye(N), R), np.zeros((nU, nX))], [np.zeros((nX, nU)), Qb]])
    H = (H + H.T) / 2
    n = nU + nX
    Aeq = np.zeros((nX, n))
    Beq = np.zeros((nX, nx))
    for k in range(N):
        r = slice(k * nx, (k + 1) * nx)
        Aeq[r, nX * 0 + nU + k * nx:nU + (k + 1) * nx] = np.eye(nx)
        Aeq[r, k * nu:(k + 1) * nu] = -Bd
        if k == 0:
            Beq[r] = Ad
        else:
            Aeq[r, nU + (k - 1) * nx:nU + k * nx] = -Ad
    u_min, u_max = np.broadcast_to(u_min, (nu,)), np.broadcast_to(u_max, (nu,))
    Iu = np.hstack([np.eye(nU), np.zeros((nU, nX))])
    Ix = np.hstack([np.zeros((nX, nU)), np.eye(nX)])
    A = [Iu, -Iu]
    b = [np.tile(u_max, N), -np.tile(u_min, N)]
    if x_max is not None:
        A.append(Ix)
        b.append(np.tile(np.broadcast_to(x_max, (nx,)), N))
    if x_min is not None:
        A.append(-Ix)
        b.append(-np.tile(np.broadcast_to(x_min, (nx,)), N))
    A = np.vstack(A)
    b = np.concatenate(b)
    B = np.zeros((A.shape[0], nx))
    if x0_min is None:
        x0_min, x0_max = x_min, x_max
    eq = {}
    if equalities == "eq":
        eq = dict(Aeq=Aeq, beq=np.zeros(nX), Beq=Beq)
    else:
        A = np.vstack([A, Aeq, -Aeq])
        b = np.concatenate([b, np.zeros(2 * nX)])
        B = np.vstack([B, Beq, -Beq])
    return MPQP(H, np.zeros(n), np.zeros((n, nx)), A, b, B,
                np.broadcast_to(x0_min, (nx,)).astype(float), np.broadcast_to(x0_max, (nx,)).astype(float),
                name=name, **eq)


def double_integrator(N: int, state_bounds: bool = True, form: str = "condensed") -> MPQP:
    """Double integrator ``x⁺ = [[1,1],[0,1]]x + [[0.5],[1]]u``, ``|u| ≤ 1``.

    ``Q = I``, ``R = 1``, DARE terminal cost, ``|x_k| ≤ (10, 5)`` (if ``state_bounds``),
    parameter ``x₀ ∈ [-10, 10] × [-5, 5]``.  ``form``: ``"condensed"``
    (:func:`condense_mpc`), or the states as variables with the dynamics as equalities
    (``"eq"``) or as opposite inequality pairs (``"pairs"``, :func:`sparse_mpc`).
    """
    Ad = np.array([[1.0, 1.0], [0.0, 1.0]])
    Bd = np.array([[0.5], [1.0]])
    xm = np.array([10.0, 5.0])
    if form != "condensed":
        return sparse_mpc(Ad, Bd, np.eye(2), np.eye(1), N, -1.0, 1.0,
                          -xm if state_bounds else None, xm if state_bounds else None,
                          -xm, xm, equalities=form, name=f"double_integrator_N{N}_{form}")
    return condense_mpc(Ad, Bd, np.eye(2), np.eye(1), N, -1.0, 1.0,
                        -xm if state_bounds else None, xm if state_bounds else None,
                        -xm, xm, name=f"double_integrator_N{N}")


def chain_of_masses(n_masses: int = 2, n_inputs: int = 1, N: int = 5, dt: float = 0.5) -> MPQP:
    """Masses (1 kg) in a chain between two walls, springs k = 1, no damping.

    State ``(positions, velocities)``; input ``j`` is a force on mass ``j``
    (``n_inputs ≤ n_masses``), ``|u| ≤ 0.5``, ``|position| ≤ 1``, ``|velocity| ≤ 1.5``;
    ``Q = I``, ``R = I``, DARE terminal cost; zero-order-hold discretisation with ``dt``;
    parameter box: the state bounds.
    """
    if n_inputs > n_masses:
        raise ValueError(f"n_inputs must be <= n_masses, got {n_inputs} > {n_masses}")
    M = n_masses
    Kmat = 2 * np.eye(M) - np.eye(M, k=1) - np.eye(M, k=-1)
    Ac = np.block([[np.zeros((M, M)), np.eye(M)], [-Kmat, np.zeros((M, M))]])
    Bc = np.vstack([np.zeros((M, n_inputs)), np.eye(M)[:, :n_inputs]])
    nx = 2 * M
    Z = expm(np.block([[Ac, Bc], [np.zeros((n_inputs, nx + n_inputs))]]) * dt)
    Ad, Bd = Z[:nx, :nx], Z[:nx, nx:]
    xm = np.concatenate([np.full(M, 1.0), np.full(M, 1.5)])
    return condense_mpc(Ad, Bd, np.eye(nx), np.eye(n_inputs), N, -0.5, 0.5, -xm, xm, -xm, xm,
                        name=f"chain_{M}m_{n_inputs}u_N{N}")


def random_mpqp(p: int, n: int, m: int, seed: int = 0) -> MPQP:
    """Random strictly convex mpQP on ``θ ∈ [-1, 1]^p``, feasible for every θ.

    ``H = GGᵀ + I``, ``A`` standard normal, ``b ∈ U(0.5, 1.5)``, and ``B = A T`` so that
    ``z = T θ`` is strictly feasible for all θ.
    """
    rng = np.random.default_rng(seed)
    G = rng.standard_normal((n, n))
    H = G @ G.T / n + np.eye(n)
    f = rng.standard_normal(n)
    F = rng.standard_normal((n, p))
    A = rng.standard_normal((m, n))
    b = rng.uniform(0.5, 1.5, m)
    T = 0.3 * rng.standard_normal((n, p))
    B = A @ T
    return MPQP(H, f, F, A, b, B, -np.ones(p), np.ones(p), name=f"random_p{p}_n{n}_m{m}_s{seed}")

