"""DAQP, the online QP solver the explicit law is compared with: its sources and tables."""

from __future__ import annotations

import os
import subprocess
import sys
import tarfile
from pathlib import Path

import numpy as np

from .harness import c_floats
from .tools import BenchError

__all__ = ["DAQP_VERSION", "fetch_daqp", "write_daqp_tables"]

DAQP_VERSION = "0.11.0"


def write_daqp_tables(dst: Path, cmpc, theta_phys: np.ndarray, cold: np.ndarray | None = None) -> None:
    """daqp_data.h: the condensed QP with the parameter scaling folded into F and B, the θ
    to solve it at and, per θ, whether DAQP starts cold (working set cleared) or warm."""
    q = cmpc.mpqp
    inv = 1.0 / np.asarray(cmpc.theta_scale, float)
    F = np.asarray(q.F, float) * inv[None, :]
    B = np.asarray(q.B, float) * inv[None, :]
    n, m, p = q.H.shape[0], q.A.shape[0], F.shape[1]
    tabs = {"H": q.H, "A": q.A, "f": q.f, "b": q.b, "F": F, "B": B,
            "theta_min": cmpc.theta_min_phys, "theta_max": cmpc.theta_max_phys, "theta": theta_phys}
    lines = ["/* written by empc bench: the condensed QP solved online by DAQP */",
             "#ifndef DAQP_DATA_H", "#define DAQP_DATA_H",
             f"#define BENCH_QP_N {n}", f"#define BENCH_QP_M {m}", f"#define BENCH_QP_P {p}",
             f"#define BENCH_QP_N_THETA {theta_phys.shape[0]}u"]
    for key, a in tabs.items():
        a = np.asarray(a, float)
        lines.append(f"static const float bench_qp_{key}[{max(a.size, 1)}] = {{\n    {c_floats(a)}\n}};")
    c = np.zeros(theta_phys.shape[0], np.uint8) if cold is None else np.asarray(cold, np.uint8)
    lines.append(f"static const unsigned char bench_qp_cold[{max(c.size, 1)}] = {{ "
                 f"{', '.join(str(int(v)) for v in c) or '0'} }};")
    lines.append("#endif")
    (dst / "daqp_data.h").write_text("\n".join(lines) + "\n")


def fetch_daqp(cache_dir: Path | None = None, log=None) -> Path:
    """DAQP's C sources (``csrc``) from its PyPI source distribution, cached.

    Runs ``pip download daqp==VERSION --no-binary daqp --no-deps`` into the cache the first
    time (``EMPC_BENCH_CACHE``, default ``~/.cache/empc/bench``); raises :class:`BenchError` with pip's reason when that fails.
    """
    cache = Path(cache_dir or os.environ.get("EMPC_BENCH_CACHE") or
                 Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "empc" / "bench")
    cache.mkdir(parents=True, exist_ok=True)
    src = cache / f"daqp-{DAQP_VERSION}" / "csrc"
    if (src / "src" / "daqp.c").is_file():
        return src
    tarballs = sorted(cache.glob(f"daqp-{DAQP_VERSION}.tar.gz"))
    if not tarballs:
        # --no-binary daqp (not :all:): pip still prepares the sdist's metadata, and with
        # :all: it would first build setuptools and Cython from source as well (minutes)
        cmd = [sys.executable, "-m", "pip", "download", f"daqp=={DAQP_VERSION}", "--no-binary", "daqp",
               "--no-deps", "-d", str(cache)]
        if log is not None:
            log.append(" ".join(cmd))
        p = subprocess.run(cmd, capture_output=True, text=True)
        tarballs = sorted(cache.glob(f"daqp-{DAQP_VERSION}.tar.gz"))
        if p.returncode != 0 or not tarballs:
            raise BenchError(f"DAQP source distribution could not be fetched from PyPI "
                             f"(pip exit {p.returncode}): {(p.stderr or p.stdout)[-1500:]}")
    with tarfile.open(tarballs[0]) as tf:
        members = [m for m in tf.getmembers() if "/csrc/" in m.name and (m.isfile() or m.isdir())
                   and ".." not in m.name and not m.name.startswith("/")]
        tf.extractall(cache, members=members)
    if not (src / "src" / "daqp.c").is_file():
        raise BenchError(f"DAQP sdist {tarballs[0].name}: no csrc/src/daqp.c inside")
    return src


