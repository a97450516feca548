"""empc.canonical: canonical tables (the same bytes on every BLAS kernel and thread count)."""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg as sla

from empc.canonical import (GAIN_ROW_BITS, ROW_BITS, canonical_center, canonical_rows, expm,
                            law_rounding_bound, matmul, refine_dare)

ROOT = Path(__file__).resolve().parents[1]


def test_canonical_rows_rule():
    M = np.array([[1.0, 3e-20, -2.5e-3], [0.0, 0.0, 0.0], [-0.0, 1e-30, 0.0]])
    r = np.array([1.0, 1e4, 10.0])
    g = np.array([0.5, 0.0, 0.0])
    Mc, gc = canonical_rows(M, r, g)
    s0 = 1.0 + 3e-20 * 1e4 + 2.5e-3 * 10 + 0.5
    # a term far below 2^-28 of the row scale is exactly zero (positive zero)
    assert Mc[0, 1] == 0.0 and not np.signbit(Mc[0, 1])
    # the others move by at most half a grid step of their column: 2^(floor(log2(s/r_j)) - K - 1)
    for j in (0, 2):
        q = 2.0 ** (np.floor(np.log2(s0 / r[j])) - ROW_BITS)
        assert abs(Mc[0, j] - M[0, j]) <= q / 2 and Mc[0, j] / q == np.round(Mc[0, j] / q)
    assert abs(gc[0] - 0.5) <= 2.0 ** (np.floor(np.log2(s0)) - ROW_BITS - 1)
    # zero rows stay zero, -0.0 becomes +0.0, a term tiny *relative to its own row* of tiny
    # terms is kept (the rule is relative to the row, not absolute)
    assert np.all(Mc[1] == 0) and not np.signbit(Mc[2, 0]) and Mc[2, 1] == pytest.approx(1e-30, rel=1e-7)
    # idempotent, and deterministic under noise far below the grid
    Mc2, gc2 = canonical_rows(Mc, r, gc)
    np.testing.assert_array_equal(Mc2, Mc)
    np.testing.assert_array_equal(gc2, gc)
    rng = np.random.default_rng(0)
    A = rng.standard_normal((50, 6)) * np.exp(rng.uniform(-8, 8, (50, 6)))
    rr = np.exp(rng.uniform(-3, 3, 6))
    noisy = A * (1 + 1e-15 * rng.standard_normal(A.shape))
    a1, _ = canonical_rows(A, rr)
    a2, _ = canonical_rows(noisy, rr)
    assert np.mean(a1 == a2) > 0.999  # a straddle needs a value within 1e-15 of a midpoint
    # every term is kept to 2^-28 of its row's scale (well inside float32's 2^-24)
    s = (np.abs(A) * rr).sum(axis=1)
    assert np.all(np.abs(a1 - A) * rr <= 2.0 ** -(ROW_BITS + 1) * s[:, None] * (1 + 1e-12))
    with pytest.raises(ValueError, match="x_range"):
        canonical_rows(A, -rr)
    with pytest.raises(ValueError, match="finite"):
        canonical_rows(np.array([[np.nan]]), [1.0])
    assert ROW_BITS > 24 and GAIN_ROW_BITS > 31  # finer than float32 and than Q31


def test_expm_and_matmul_agree_with_scipy_and_numpy():
    rng = np.random.default_rng(1)
    for n, sc in ((3, 0.01), (7, 1.0), (9, 5.0)):
        M = rng.standard_normal((n, n)) * sc
        ref = sla.expm(M)
        assert np.abs(expm(M) - ref).max() <= 1e-13 * np.abs(ref).max()
        B = rng.standard_normal((n, 4))
        np.testing.assert_allclose(matmul(M, B), M @ B, rtol=0, atol=1e-14 * np.abs(M).max() * np.abs(B).max() * n)
    np.testing.assert_array_equal(expm(np.zeros((3, 3))), np.eye(3))
    # a ZOH augmented matrix with the nutrunner's spread of scales (1e-1 .. 1e4) at 0.25 ms
    A = np.diag([-1e4, -50.0, -0.1])
    A[0, 1] = 3e3
    ref = sla.expm(A * 2.5e-4)
    assert np.abs(expm(A * 2.5e-4) - ref).max() <= 1e-14


def test_refine_dare_reaches_the_float64_solution():
    rng = np.random.default_rng(2)
    n, ny = 6, 2
    A = rng.standard_normal((n, n))
    A *= 0.98 / max(abs(np.linalg.eigvals(A)))
    C = rng.standard_normal((ny, n))
    Q = np.diag(rng.uniform(0.1, 1, n))
    R = np.diag(rng.uniform(0.1, 1, ny))
    P0 = sla.solve_discrete_are(A.T, C.T, Q, R)

    def res(P):
        S = C @ P @ C.T + R
        K = A @ P @ C.T @ np.linalg.inv(S)
        return np.abs(A @ P @ A.T - K @ S @ K.T + Q - P).max() / np.abs(P).max()

    # a perturbed start (as a different kernel's QZ result) refines to the same solution
    P1 = P0 * (1 + 1e-7 * rng.standard_normal((n, n)))
    P1 = (P1 + P1.T) / 2
    Pa, Pb = refine_dare(A, C, Q, R, P0), refine_dare(A, C, Q, R, P1)
    assert res(Pa) < 1e-14 and res(Pb) < 1e-14
    assert np.abs(Pa - Pb).max() <= 1e-14 * np.abs(Pa).max()
    np.testing.assert_array_equal(Pa, Pa.T)


def test_canonical_center_and_law_bound():
    c = np.array([0.3, -7.123456789, 1e3])
    lo, hi = np.array([0.0, -10.0, 0.0]), np.array([1.0, 0.0, 2e3])
    cc = canonical_center(c, lo, hi)
    assert np.all(np.abs(cc - c) <= 2.0 ** -17 * (hi - lo))
    np.testing.assert_array_equal(canonical_center(cc, lo, hi), cc)
    K = np.array([[[1.0, 0.0, 0.0]]])
    k = np.array([[0.0]])
    b = law_rounding_bound(K, k, c[None, :], lo, hi)
    assert b == pytest.approx(4 * 2.0 ** -ROW_BITS * (1.0 + 0.3))


@pytest.mark.parametrize("coretype", ["Haswell", "SkylakeX"])
def test_kernel_choice_is_visible_and_takes_effect(coretype):
    """The CI runs the numerics tests under these kernels: check that OPENBLAS_CORETYPE is honoured
    here (threadpoolctl names the kernel numpy's OpenBLAS picked)."""
    flags = Path("/proc/cpuinfo").read_text() if Path("/proc/cpuinfo").exists() else ""
    need = {"Haswell": "avx2", "SkylakeX": "avx512f"}[coretype]
    if f" {need}" not in flags:
        pytest.skip(f"this CPU has no {need}: the {coretype} kernel cannot run here")
    pytest.importorskip("threadpoolctl")
    code = ("import numpy, threadpoolctl; print([i.get('architecture') for i in "
            "threadpoolctl.threadpool_info() if i['internal_api'] == 'openblas'])")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                       env={**os.environ, "OPENBLAS_CORETYPE": coretype})
    assert coretype in r.stdout, r.stdout
