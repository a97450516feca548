"""Q-formats, the rounding rule, quantised operators, overflow and error analysis (no compiler)."""

from __future__ import annotations

import numpy as np
import pytest

from empc.observer.analysis import error_bound, overflow_report, worst_case
from empc.observer.fixed import (Q31_MAX, exponent_for, quantise_affine, quantise_design, rshift_round,
                                 round_half_away, saturate, to_q31)
from empc.models.nutrunner.observer import nutrunner_observer


@pytest.fixture(scope="module")
def design():
    return nutrunner_observer()


def test_round_half_away_from_zero():
    assert list(round_half_away([2.5, -2.5, 1.5, -1.5, 0.4999, -0.5, 0.5])) == [3, -3, 2, -2, 0, -1, 1]
    # rshift_round agrees with the float rule where the float is exact
    acc = np.array([5, -5, 3, -3, 7, -7, 1024 + 512, -(1024 + 512)], np.int64)
    assert list(rshift_round(acc, 1)) == [3, -3, 2, -2, 4, -4, 768, -768]
    assert list(rshift_round(acc, 10)) == [0, 0, 0, 0, 0, 0, 2, -2]
    rng = np.random.default_rng(0)
    a = rng.integers(-(2 ** 52), 2 ** 52, 5000, dtype=np.int64)
    k = rng.integers(1, 40, 5000)
    assert np.array_equal(rshift_round(a, k), round_half_away(a.astype(float) / np.exp2(k)).astype(np.int64))


def test_saturation_is_symmetric_and_flagged():
    v, s = saturate(np.array([2 ** 31, -(2 ** 31), 5], np.int64))
    assert s and list(v) == [Q31_MAX, -Q31_MAX, 5]
    assert list(to_q31([1e9, -1e9], [0, 0])) == [Q31_MAX, -Q31_MAX]


def test_exponents_cover_the_ranges():
    assert exponent_for(80.0) == 7 and exponent_for(128.0) == 8 and exponent_for(0.1) == -3
    assert exponent_for(400.0) == 9 and exponent_for(6000.0) == 13
    with pytest.raises(ValueError, match=r"x_range.*-1"):
        exponent_for(-1.0, "x_range")


def test_quantised_operator_is_accurate_and_cannot_overflow():
    rng = np.random.default_rng(3)
    M = rng.normal(size=(6, 9)) * np.exp2(rng.integers(-20, 20, (6, 9)))
    b = rng.normal(size=6)
    ie = rng.integers(-5, 10, 9)
    oe = rng.integers(5, 25, 6)
    op = quantise_affine(M, ie, oe, b)
    acc = np.sum(np.abs(op.F), axis=1).astype(float) * 2.0 ** 31 + np.abs(op.B).astype(float)
    assert np.all(acc <= 2.0 ** 62)
    assert np.all((op.rsh >= 0) & (op.rsh <= 62))
    # per-row error ≤ one LSB of the row fraction, relative to the scaled row norm
    scaled = M * np.exp2(np.subtract.outer(-oe.astype(float), -ie.astype(float)))
    err = np.abs(op.M_q - M) * np.exp2(np.subtract.outer(-oe.astype(float), -ie.astype(float)))
    assert np.all(err.max(axis=1) <= np.sum(np.abs(scaled), axis=1) * 2.0 ** -30)
    # worst-case inputs still fit the accumulator: evaluate with all inputs at ±(2^31-1)
    IN = np.sign(op.F[0]) * Q31_MAX
    out, _ = op.apply(IN)
    assert out.shape == (6,)


def test_inconsistent_scaling_is_a_value_error():
    with pytest.raises(ValueError, match=r"step: row 0 has scaled gain"):
        quantise_affine(np.array([[1e12]]), [10], [-20], None, "step")


def test_design_operators_and_offsets(design):
    tab = quantise_design(design)
    assert tab.y_exp == (7, 13, 7, 10, 10) and tab.u_exp == (7,)
    assert tab.modes[0].x_exp == (7, 9, 13, 4, 8, 0, 4)
    assert tab.modes[2].x_exp == (7, 7, 13, 0, 4)
    # the snug reset's bias carries N θ_snug exactly to within half an LSB of φ
    snug = tab.resets[design.reset_index("snug_slack")]
    lsb_phi = 2.0 ** (9 - 31)
    assert abs(snug.map.b_q[1] - (-55 * 2 * np.pi)) <= lsb_phi
    assert abs(snug.offset.b_q[4] - (55 * 2 * np.pi)) <= lsb_phi


def test_no_overflow_over_the_operating_boxes(design):
    rows = overflow_report(design)
    assert rows and all(r.acc_fraction <= 1.0 for r in rows)
    over = [r for r in rows if not worst_case(r) < r.limit]
    assert not over, over[:3]
    # the correlation of φ and θ (the twist) matters: the plain interval bound would overflow
    assert any(r.interval >= r.limit for r in rows)


def test_error_bound_is_finite_and_small(design):
    eb = error_bound(design)
    for md, cur in zip(design.modes, eb.current):
        assert np.all(np.isfinite(cur)) and np.all(cur > 0)
        # below the state ranges (a useful statement, not a formality): tight in the modes a
        # run starts in, looser after switches (each one is bounded by the triangle inequality)
        lim = 1e-4 if md.name == "R_slack" else 5e-2
        assert np.all(cur < lim * np.array(md.x_range)), (md.name, cur / np.array(md.x_range))
    # more switches allowed (cycles S→T→S) give a larger, still finite bound
    eb6 = error_bound(design, max_switches=6)
    assert all(np.all(b >= a * (1 - 1e-12)) for a, b in zip(eb.current, eb6.current))
    assert all(np.all(np.isfinite(b)) for b in eb6.current)
    assert all(k > 100 for k in eb.steps)
