"""One definition of each runtime fact: the C headers, read by empc.runtime; C and Python agree.

A C program compiled against ``empc/c_runtime/`` prints every status bit, the limits and the struct
layouts; the test compares them with what Python uses. A second test scans empc's sources for
a re-declared status bit or limit.
"""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import numpy as np

from empc import runtime as rt
from empc.toolchain import STRICT_FLAGS, find_compiler, load_cffi

ROOT = Path(__file__).resolve().parents[1]

_PROGRAM = r"""
#include <stddef.h>
#include <stdio.h>
#include "empc_types.h"
#include "empc_law.h"
#include "empc_observer.h"
#include "empc_controller.h"
#define P(name, v) printf("%s %lld\n", name, (long long)(v))
int main(void)
{
@BITS@
    P("EMPC_CTL_MAX_X", EMPC_CTL_MAX_X);
    P("EMPC_CTL_MAX_U", EMPC_CTL_MAX_U);
    P("EMPC_CTL_MAX_THETA", EMPC_CTL_MAX_THETA);
    P("EMPC_OBS_MAX_DELAY", EMPC_OBS_MAX_DELAY);
    P("EMPC_LAW_NONE", EMPC_LAW_NONE);
    P("EMPC_Q31_MAX", EMPC_Q31_MAX);
    P("sizeof empc_ctl_hdr_t", sizeof(empc_ctl_hdr_t));
    P("offsetof empc_ctl_hdr_t.theta", offsetof(empc_ctl_hdr_t, theta));
    P("sizeof empc_obs_hdr_t", sizeof(empc_obs_hdr_t));
    P("offsetof empc_obs_hdr_t.status", offsetof(empc_obs_hdr_t, status));
    return 0;
}
"""


def _c_facts(tmp_path) -> dict[str, int]:
    bits = "\n".join(f'    P("EMPC_STATUS_{n}", EMPC_STATUS_{n});' for n in rt.STATUS)
    src = tmp_path / "facts.c"
    src.write_text(_PROGRAM.replace("@BITS@", bits))
    exe = tmp_path / "facts"
    cc = find_compiler()
    r = subprocess.run([cc, *STRICT_FLAGS, "-I", str(rt.RUNTIME_DIR), str(src), "-o", str(exe)],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    out = subprocess.run([str(exe)], capture_output=True, text=True, check=True).stdout
    return {k: int(v) for k, v in (l.rsplit(" ", 1) for l in out.splitlines())}


def test_c_and_python_agree_on_status_bits_limits_and_layouts(tmp_path):
    c = _c_facts(tmp_path)
    # every bit, each a distinct power of two (OK = 0)
    assert {n: c[f"EMPC_STATUS_{n}"] for n in rt.STATUS} == rt.STATUS
    assert rt.STATUS_FALLBACK == c["EMPC_STATUS_FALLBACK"] == 64
    assert rt.STATUS_BAD_ARG == c["EMPC_STATUS_BAD_ARG"] == 16
    bits = [b for b in rt.STATUS.values() if b]
    assert len(set(bits)) == len(bits) == 7 and all(b & (b - 1) == 0 for b in bits)
    for k in ("EMPC_CTL_MAX_X", "EMPC_CTL_MAX_U", "EMPC_CTL_MAX_THETA", "EMPC_OBS_MAX_DELAY",
              "EMPC_LAW_NONE", "EMPC_Q31_MAX"):
        assert rt.DEFINES[k] == c[k], k
    assert (rt.CTL_MAX_X, rt.CTL_MAX_U, rt.CTL_MAX_THETA) == (32, 4, 48)
    # the struct layouts cffi is given (cut from the headers) are the compiler's
    m = load_cffi(rt.runtime_cdef(types=("empc_ctl_hdr_t", "empc_obs_hdr_t")),
                  '#include "empc_controller.h"\n#include "empc_observer.h"\n', [], [rt.RUNTIME_DIR],
                  tmp_path, prefix="_empc_facts")
    assert m.ffi.sizeof("empc_ctl_hdr_t") == c["sizeof empc_ctl_hdr_t"]
    assert m.ffi.offsetof("empc_ctl_hdr_t", "theta") == c["offsetof empc_ctl_hdr_t.theta"]
    assert m.ffi.sizeof("empc_obs_hdr_t") == c["sizeof empc_obs_hdr_t"]
    assert m.ffi.offsetof("empc_obs_hdr_t", "status") == c["offsetof empc_obs_hdr_t.status"]
    assert m.ffi.sizeof(m.ffi.typeof("empc_ctl_hdr_t").fields[-1][1].type) == 4 * rt.CTL_MAX_THETA


def test_the_rounding_rule_is_the_c_one(tmp_path):
    m = load_cffi(rt.runtime_cdef(functions=("empc_rshift_round_q63", "empc_sat_q31")),
                  '#include "empc_fixed.h"\n', [rt.RUNTIME_DIR / "empc_fixed.c"], [rt.RUNTIME_DIR],
                  tmp_path, prefix="_empc_round")
    rng = np.random.default_rng(7)
    acc = np.concatenate([rng.integers(-2 ** 63, 2 ** 63 - 1, 300, dtype=np.int64),
                          np.array([-2 ** 63, 2 ** 63 - 1, -1, 1, 0, -3, 3, -2, 2], np.int64)])
    st = m.ffi.new("empc_status_t *")
    for k in (0, 1, 2, 17, 31, 62, 63, 200):
        py = rt.rshift_round(acc, np.full(acc.shape, k))
        cc = [m.lib.empc_rshift_round_q63(int(a), k) for a in acc]
        assert py.tolist() == cc, k
        v, sat = rt.sat_q31(py)
        assert v.tolist() == [m.lib.empc_sat_q31(int(a), st) for a in py]
        assert sat.tolist() == [abs(int(a)) > rt.Q31_MAX for a in py]
    # half away from zero, both signs
    assert rt.rnd([0.5, -0.5, 1.5, -1.5, 2.49]).tolist() == [1, -1, 2, -2, 2]


def test_no_python_file_redeclares_a_runtime_fact():
    """The bits and limits are imported from empc.runtime, never written as literals."""
    bad = []
    pat = re.compile(r"^\s*(STATUS_\w+|MAX_X|MAX_U|MAX_THETA|CTL_MAX_\w+|Q31_MAX|NO_LAW)\s*=\s*[-\d(]", re.M)
    for p in sorted((ROOT / "empc").rglob("*.py")):
        if p.name in ("runtime.py", "bench.py"):  # bench: its own branch
            continue
        text = p.read_text()
        bad += [f"{p.relative_to(ROOT)}: {m.group(0).strip()}" for m in pat.finditer(text)]
        bad += [f"{p.relative_to(ROOT)}: STATUS dict" for _ in re.finditer(r'"BAD_ARG"\s*:\s*1', text)]
    assert not bad, bad
