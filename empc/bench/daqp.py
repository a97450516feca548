"""DAQP, the online QP solver the explicit law is compared with: its sources and tables."""

from __future__ import annotations

import os
import subprocess
import sys
import tarfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .harness import c_floats
from .tools import BenchError

__all__ = ["DAQP_VERSION", "fetch_daqp", "write_daqp_tables", "DaqpRun", "measure_daqp"]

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


@dataclass(frozen=True)
class DaqpRun:
    """DAQP solving one phase's condensed QP online, on the host and on the M4F (qemu).

    ``theta`` (float32, physical) are the points solved in order, ``cold`` whether each starts
    cold (working set cleared) or warm (from the previous solve); the first ``n_recorded`` are
    the recorded θ of the phase, the rest the driven points. Per point: ``instructions``,
    ``cycles_lo``/``cycles_hi`` (M4F), ``exitflags``, ``iterations``; ``host_ns`` (DAQP) and
    ``law_host_ns`` (the explicit law at the same points) are ``[fastest, raw]`` per point;
    ``u_diffs`` the first-move differences to the Python DAQP on the feasible points,
    ``disagreements`` the points whose feasibility the two judge differently.
    """

    design: object
    theta: np.ndarray
    cold: np.ndarray
    n_recorded: int
    host_ns: np.ndarray
    law_host_ns: np.ndarray
    instructions: np.ndarray
    cycles_lo: np.ndarray
    cycles_hi: np.ndarray
    exitflags: np.ndarray
    iterations: np.ndarray
    u_diffs: list
    disagreements: int
    size: dict
    library_bytes: int
    linked: dict
    stack: np.ndarray
    n_logged: int


def measure_daqp(tools, res, recs, driven, daqp_phase, quick, root: Path, files: dict, daqp_src: Path,
                 ctl_sources, ctl_dir: Path, name: str, reps: int, progress, cmds) -> DaqpRun:
    """Build and run DAQP on the QP of ``daqp_phase`` (default: the law with the most regions).

    Solved at the recorded θ of that phase (warm-started along each trajectory, cold at the
    switch into the phase and after a θ the controller could not form) and at ``driven[phase]``
    (the deepest-leaf and region-centre θ, each cold).
    """
    from ..mpc import solve_condensed
    from .harness import compile_arm, host_build, host_run, link_arm
    from .qemu import measure_target, parse_console
    from .sizes import all_symbols, linked_of, linked_size, object_sizes
    from .tools import STRICT_FLAGS, TARGET_OPT

    names = [d.spec.name for d in res.designs]
    if daqp_phase is None:
        qp_phase = max(range(len(names)), key=lambda i: res.trees[i].stats.n_regions)
    elif daqp_phase in names:
        qp_phase = names.index(daqp_phase)
    else:
        raise ValueError(f"--daqp-phase: unknown phase {daqp_phase!r}; phases: {', '.join(names)}")
    dq = res.designs[qp_phase]
    pq = len(dq.cmpc.theta_names)
    theta_qp = np.vstack([r.theta[r.phase == qp_phase, :pq] for r in recs]).astype(np.float32)
    # DAQP warm-starts from the previous sample's working set, except where the phase's QP is
    # entered (a switch into the phase: nothing to warm-start from), which is a cold start
    cold = np.concatenate([np.diff(np.concatenate([[0], (r.phase == qp_phase).astype(int)]))[r.phase == qp_phase] > 0
                           for r in recs]).astype(np.uint8)
    # a θ the controller could not form (bad readings) is no QP to solve; the next one is cold
    fin = np.all(np.isfinite(theta_qp), axis=1)
    after_gap = np.concatenate([[False], ~fin[:-1]])
    cold = (cold.astype(bool) | after_gap)[fin].astype(np.uint8)
    theta_qp = theta_qp[fin]
    if quick and theta_qp.shape[0] > 200:
        keep = np.linspace(0, theta_qp.shape[0] - 1, 200).astype(int)
        theta_qp, cold = theta_qp[keep], cold[keep]
    if cold.size:
        cold[0] = 1
    # DAQP is driven at the same points as the law: the recorded θ, the θ that reach the
    # deepest leaves of the phase's tree and the centre of every critical region — each of
    # those an isolated point, so a cold start (as at the switch into the phase)
    n_qp_recorded = theta_qp.shape[0]
    extra = driven[qp_phase][:, :pq].astype(np.float32)
    theta_qp = np.vstack([theta_qp, extra])
    cold = np.concatenate([cold, np.ones(extra.shape[0], np.uint8)])
    progress(f"DAQP on {n_qp_recorded} recorded θ and {theta_qp.shape[0] - n_qp_recorded} "
             f"worst-case-path and region-centre θ of phase {dq.spec.name} ...")
    ddir = root / "daqp"
    ddir.mkdir()
    for fn, text in files.items():
        (ddir / fn).write_text(text)
    write_daqp_tables(ddir, dq.cmpc, theta_qp, cold)
    daqp_c = sorted((daqp_src / "src").glob("*.c"))
    dinc = [daqp_src / "include", ddir]
    dexe = ddir / "bench_host_daqp"
    host_build(tools, [*daqp_c, ddir / "daqp_glue.c", ddir / "host_main.c"], dinc, dexe,
                defines=("-DBENCH_HOST_DAQP", "-DDAQP_SINGLE_PRECISION"), strict=False, log=cmds)
    _, dhost_ns, dhost_words = host_run(dexe, max(3, reps // 4), cmds)
    lexe = ddir / "bench_host_law"
    host_build(tools, [*ctl_sources, ddir / "host_main.c"], [ctl_dir, ddir], lexe,
                defines=("-DBENCH_HOST_LAW", f'-DBENCH_LAW_HEADER="{name}.h"',
                         f"-DBENCH_LAW_FN(t,z,li)={name}_phase_law({qp_phase}u,t,z,li)"), log=cmds)
    _, lhost_ns, _ = host_run(lexe, max(3, reps // 4), cmds)
    dobj = ddir / "obj_daqp"
    dobj.mkdir()
    daqp_objs = compile_arm(tools, [*daqp_c, ddir / "daqp_glue.c"], dobj, dinc,
                             ["-std=c99", *TARGET_OPT, "-DDAQP_SINGLE_PRECISION", "-fstack-usage"], cmds)
    dh_objs = compile_arm(tools, [ddir / "startup.c", ddir / "daqp_main.c"], dobj, dinc,
                           [*STRICT_FLAGS, *TARGET_OPT], cmds)
    delf = ddir / "bench_daqp.elf"
    link_arm(tools, [*dh_objs, *daqp_objs], delf, ddir / "an386.ld", cmds)
    dseg, dconsole, ddis, n_dlogged = measure_target(tools, delf, {"harness": dh_objs, "daqp": daqp_objs}, cmds)
    dstack, dwords = parse_console(dconsole)
    nq = dq.cmpc.mpqp.H.shape[0]
    dwords = dwords.reshape(theta_qp.shape[0], nq + 2)
    # segment 0 is the set-up; the solves follow
    d_ins, d_lo, d_hi = dseg.instructions[1:], dseg.cycles_lo[1:], dseg.cycles_hi[1:]
    z_m4 = dwords[:, :nq].view(np.float32).astype(float)
    flags = dwords[:, nq].astype(np.int32)
    iters = dwords[:, nq + 1].astype(np.int64)
    du, disagree = [], 0
    for th, z, fl in zip(theta_qp.astype(float), z_m4, flags):
        thc = np.clip(th, dq.cmpc.theta_min_phys, dq.cmpc.theta_max_phys)
        zr, _ = solve_condensed(dq.cmpc, thc)
        disagree += int((zr is None) != (fl < 0))
        if zr is not None and fl > 0:
            du.append(float(np.max(np.abs(dq.cmpc.first_move(thc, z) - dq.cmpc.first_move(thc, zr)))))
    size_daqp = object_sizes(tools, daqp_objs, cmds)
    daqp_lib = linked_size(tools, delf, all_symbols([*daqp_objs, *dh_objs], tools))
    daqp_linked = linked_of(tools, delf, all_symbols(daqp_objs, tools))
    return DaqpRun(dq, theta_qp, cold, int(n_qp_recorded), dhost_ns, lhost_ns, d_ins, d_lo, d_hi, flags, iters, du,
                   int(disagree), size_daqp, int(daqp_lib), daqp_linked, dstack, int(n_dlogged))
