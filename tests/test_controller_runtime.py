"""c_runtime/empc_controller.c: the float32 <-> Q31 conversion of the Q31 law adapter.

The conversion runs in float32 only (a Cortex-M4F has no double unit). Checked here against
the exact definition computed in float64: q = round_half_away(theta * 2^k) saturated to
±(2^31 - 1), and u = float32(U * 2^-k).
"""

from __future__ import annotations

import numpy as np

from empc.codegen.render import RUNTIME_DIR
from empc.runtime import STATUS_FALLBACK, STATUS_MEAS_NAN, runtime_cdef
from empc.toolchain import load_cffi

_FILES = ("empc_types.h", "empc_fixed.h", "empc_fixed.c", "empc_supervisor.h", "empc_supervisor.c",
          "empc_controller.h", "empc_controller.c")


def _lib(tmp_path):
    for n in _FILES:
        (tmp_path / n).write_text((RUNTIME_DIR / n).read_text())
    srcs = [tmp_path / n for n in _FILES if n.endswith(".c")]
    return load_cffi(runtime_cdef(functions=("empc_ctl_theta_q31", "empc_ctl_u_f32")),
                     '#include "empc_controller.h"\n', srcs, [tmp_path], tmp_path / "b",
                     prefix="_empc_ctl_rt")


def _reference(theta: np.ndarray, k: int) -> np.ndarray:
    x = theta.astype(np.float64) * 2.0 ** k
    r = np.where(x >= 0, np.floor(x + 0.5), np.ceil(x - 0.5))   # half away from zero, exact in float64
    return np.clip(r, -(2 ** 31 - 1), 2 ** 31 - 1).astype(np.int64)


def test_theta_to_q31_is_exact_rounding_half_away_from_zero(tmp_path):
    m = _lib(tmp_path)
    ffi = m.ffi
    rng = np.random.default_rng(3)
    below_half = np.nextafter(np.float32(0.5), np.float32(0))
    for k in (0, 5, 20, 24, 31, 40):
        s = np.float32(2.0 ** k)
        base = np.array([0.0, -0.0, 0.5, -0.5, 1.5, -1.5, 2.5, below_half, -below_half,
                         2.0 ** 22 - 0.25, 2.0 ** 23 + 1, 2.0 ** 31 - 128, -(2.0 ** 31 - 128),
                         2.0 ** 31, -(2.0 ** 31), 3e38, -3e38], np.float64) / 2.0 ** k
        vals = np.concatenate([base, rng.normal(0, 2.0 ** (31 - k) / 3, 4000),
                               rng.uniform(-4, 4, 2000)]).astype(np.float32)
        tq = ffi.new("q31_t[1]")
        u = ffi.new("float32_t[1]")
        li = ffi.new("uint16_t[1]")
        got = np.empty(vals.size, np.int64)
        for i, v in enumerate(vals):
            st = m.lib.empc_ctl_theta_q31(1, ffi.new("float32_t[1]", [s]), ffi.new("float32_t[1]", [v]), tq, 1, u, li)
            assert st == 0
            got[i] = tq[0]
        np.testing.assert_array_equal(got, _reference(vals, k), err_msg=f"k = {k}")


def test_non_finite_parameter_gives_zero_output_and_no_law(tmp_path):
    m = _lib(tmp_path)
    ffi = m.ffi
    for bad in (np.nan, np.inf, -np.inf):
        tq = ffi.new("q31_t[2]")
        u = ffi.new("float32_t[2]", [7.0, 7.0])
        li = ffi.new("uint16_t[1]", [3])
        st = m.lib.empc_ctl_theta_q31(2, ffi.new("float32_t[2]", [1.0, 1.0]),
                                      ffi.new("float32_t[2]", [0.25, bad]), tq, 2, u, li)
        assert st == STATUS_FALLBACK | STATUS_MEAS_NAN
        assert list(u) == [0.0, 0.0] and li[0] == 0xFFFF


def test_q31_to_float_is_one_rounding(tmp_path):
    m = _lib(tmp_path)
    ffi = m.ffi
    rng = np.random.default_rng(4)
    U = np.concatenate([rng.integers(-2 ** 31 + 1, 2 ** 31 - 1, 5000), [0, 1, -1, 2 ** 31 - 1, -(2 ** 31 - 1),
                                                                          2 ** 24 + 1, 2 ** 25 + 3]])
    for k in (0, 10, 31):
        sc = np.float32(2.0 ** -k)
        out = ffi.new("float32_t[1]")
        got = np.empty(U.size, np.float32)
        for i, q in enumerate(U):
            m.lib.empc_ctl_u_f32(1, ffi.new("float32_t[1]", [sc]), ffi.new("q31_t[1]", [int(q)]), out)
            got[i] = out[0]
        np.testing.assert_array_equal(got, (U.astype(np.float64) * 2.0 ** -k).astype(np.float32))
