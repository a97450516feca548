"""Benchmark: empc's mpQP solver against PPOPT on one problem set, side by side.

Run (from the repository root)::

    python benchmarks/mpqp_vs_ppopt.py            # full set, writes docs/benchmarks/mpqp.md
    python benchmarks/mpqp_vs_ppopt.py --quick    # small subset, a couple of minutes
    python benchmarks/mpqp_vs_ppopt.py --stretch  # also the thesis-size nutrunner (30 min budget)
    python benchmarks/mpqp_vs_ppopt.py --thesis-rate 120   # thesis regions/CPU-s, LP settings before/now

PPOPT (``pip install ppopt``, the ``bench`` extra) runs in a subprocess per
problem and algorithm so that it can be killed at the timeout.  empc runs in
this process, sequentially, on the same machine, in the same run.  Each
empc solution is verified against Clarabel at random parameters.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import multiprocessing as mp
import os
import platform
import sys
import time
import traceback
import warnings
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from empc.mpqp import solve, verify  # noqa: E402
from empc.models.nutrunner.mpqp_problems import tightening_mpqp  # noqa: E402
from empc.mpqp.problems import double_integrator, chain_of_masses, random_mpqp  # noqa: E402

PPOPT_ALGOS = ("combinatorial_graph", "geometric", "graph", "combinatorial")


# ------------------------------------------------------------------ problem set
def problem_set(quick: bool, stretch: bool):
    probs = []
    Ns = [2, 5, 8] if quick else list(range(2, 16))
    for N in Ns:
        probs.append(("double integrator N=%d" % N, lambda N=N: double_integrator(N)))
    for N in ([8] if quick else [8, 10, 12]):
        for form, what in (("eq", "dynamics as equalities"), ("pairs", "dynamics as split pairs")):
            probs.append((f"double integrator N={N}, states as variables, {what}",
                          lambda N=N, form=form: double_integrator(N, form=form)))
    chains = [(1, 5)] if quick else [(1, 5), (2, 5), (1, 10), (2, 10)]
    for nu, N in chains:
        probs.append((f"chain of masses, {nu} input{'s' if nu > 1 else ''}, N={N}",
                      lambda nu=nu, N=N: chain_of_masses(2, nu, N)))
    rnd = [(2, 5, 10), (3, 8, 20)] if quick else [(2, 5, 10), (3, 8, 20), (4, 10, 25), (5, 12, 30),
                                                   (6, 10, 15), (6, 15, 20)]
    for p, n, m in rnd:
        probs.append((f"random p={p} n={n} m={m}", lambda p=p, n=n, m=m: random_mpqp(p, n, m, seed=0)))
    probs.append(("nutrunner Hp=60 (p=9 n=3 m=29)", lambda: tightening_mpqp("hp60")))
    if stretch:
        probs.append(("nutrunner thesis (p=9 n=11 m=150)", lambda: tightening_mpqp("thesis")))
    return probs


# ------------------------------------------------------------------------ PPOPT
def _ppopt_child(prob_arrays, algo, conn):
    try:
        import io
        import contextlib
        from ppopt.mpqp_program import MPQP_Program
        from ppopt.mp_solvers.solve_mpqp import solve_mpqp, mpqp_algorithm
        a = prob_arrays
        p = a["theta_min"].shape[0]
        At = np.vstack([np.eye(p), -np.eye(p)])
        bt = np.concatenate([a["theta_max"], -a["theta_min"]]).reshape(-1, 1)
        with contextlib.redirect_stdout(io.StringIO()), warnings.catch_warnings():
            warnings.simplefilter("ignore")
            t0 = time.perf_counter()
            c0 = time.process_time()
            A, b, B, eqi = a["A"], a["b"], a["B"], []
            if "Aeq" in a:        # equalities: PPOPT's equality_indices
                eqi = list(range(A.shape[0], A.shape[0] + a["Aeq"].shape[0]))
                A, b, B = np.vstack([A, a["Aeq"]]), np.concatenate([b, a["beq"]]), np.vstack([B, a["Beq"]])
            prog = MPQP_Program(A, b.reshape(-1, 1), a["f"].reshape(-1, 1), a["F"], a["H"], At, bt,
                                B, equality_indices=eqi)
            sol = solve_mpqp(prog, getattr(mpqp_algorithm, algo))
            dt = time.perf_counter() - t0
            cpu = time.process_time() - c0
        conn.send(("ok", len(sol.critical_regions), cpu, _distinct_laws([(cr.A, cr.b) for cr in sol.critical_regions]),
                   dt))
    except Exception as exc:  # report, never hide
        conn.send(("error", repr(exc)[:300], 0.0))
    finally:
        conn.close()


def _distinct_laws(laws):
    """Number of distinct affine laws z = Kθ + k (rounded to 1e-7 relative)."""
    keys = set()
    for K, k in laws:
        v = np.concatenate([np.ravel(K), np.ravel(k)])
        sc = max(1.0, np.abs(v).max())
        keys.add(tuple(np.round(v / sc, 7)))
    return len(keys)


def run_ppopt(prob, algo, timeout):
    ctx = mp.get_context("fork")
    parent, child = ctx.Pipe(duplex=False)
    arrays = {k: np.array(v) for k, v in prob.arrays().items()}
    proc = ctx.Process(target=_ppopt_child, args=(arrays, algo, child))
    t0 = time.perf_counter()
    proc.start()
    child.close()
    res = None
    if parent.poll(timeout):
        try:
            res = parent.recv()
        except EOFError:
            res = ("error", "child died", 0.0)
    proc.join(5)
    if proc.is_alive():
        proc.kill()
        proc.join()
    if res is None:
        return dict(status="timeout", regions=None, seconds=time.perf_counter() - t0)
    if res[0] == "ok":
        return dict(status="ok", regions=res[1], seconds=res[2], laws=res[3], wall=res[4])
    return dict(status="error", regions=None, seconds=None, error=res[1])


# ------------------------------------------------------------------------- empc
def time_empc(prob, repeats, time_limit=None, workers=1):
    """``repeats`` solves: (CPU seconds, wall seconds, the last solution, warning texts)."""
    cpu, walls = [], []
    sol = None
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        for _ in range(int(repeats)):
            t0 = time.perf_counter()
            c0 = time.process_time()
            sol = solve(prob, time_limit=time_limit, workers=workers)
            walls.append(time.perf_counter() - t0)
            cpu.append(time.process_time() - c0)
    return cpu, walls, sol, sorted({str(x.message) for x in w})


def run_empc(prob, time_limit=None, n_verify=10_000, workers=1, repeats=3):
    """Solve ``repeats`` times (once under a time limit) and report the median CPU seconds.

    A run of a fraction of a second is at the mercy of the shared machine (the same solve
    measured 0.19 s and 0.41 s in two runs), so empc's figure is the median of a few
    repeats; PPOPT's runs are long enough (tens of seconds) to be measured once.  The
    list of CPU times is returned too (``cpu``): :func:`main` adds the solves it times
    after PPOPT's runs.
    """
    if time_limit is not None:
        repeats = 1
    cpu, walls, sol, warned = time_empc(prob, max(1, int(repeats)), time_limit, workers)
    t1 = time.perf_counter()
    domain = "feasible" if prob.name.startswith("nutrunner") else "box"
    rep = verify(prob, sol, n_samples=n_verify, seed=0, domain=domain)
    return dict(regions=len(sol.regions), seconds=float(np.median(cpu)), wall=float(np.median(walls)), cpu=cpu,
                status=sol.status, stats=sol.stats, report=rep, certificate=sol.certificate,
                laws=_distinct_laws([(r.K, r.k) for r in sol.regions]),
                verify_seconds=time.perf_counter() - t1, warnings=warned)


def _status_text(e):
    """What the solver's status means, for the report."""
    if e["status"] == "complete":
        return "complete, certified"
    if e["status"] == "uncertified":
        return "finished but not certified: " + str((e.get("certificate") or {}).get("reason", ""))[:300]
    return "partial: " + str(e["stats"].get("queued")) + " optimal active sets still queued"


def machine():
    cpu = platform.processor() or platform.machine()
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    import numpy, scipy, daqp  # noqa: F401
    try:
        from importlib.metadata import version
        ppv = version("ppopt")
    except Exception:
        ppv = "?"
    return (f"{cpu}, {os.cpu_count()} logical cores (shared), Python {platform.python_version()}, "
            f"numpy {numpy.__version__}, scipy {scipy.__version__}, PPOPT {ppv}")


def fmt_s(x):
    if x is None:
        return "—"
    return f"{x:.3g}" if x < 100 else f"{x:.0f}"


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="small subset (minutes)")
    ap.add_argument("--stretch", action="store_true", help="add the thesis-size nutrunner (empc only, 30 min)")
    ap.add_argument("--stretch-only", action="store_true", help="run only the stretch case")
    ap.add_argument("--timeout", type=float, default=240.0, help="PPOPT timeout per problem and algorithm [s]")
    ap.add_argument("--algos", default="geometric,combinatorial_graph",
                    help="PPOPT algorithms to run (fastest completed one is compared), comma-separated")
    ap.add_argument("--no-ppopt", action="store_true", help="run empc only")
    ap.add_argument("--all-algos", action="store_true",
                    help="give every PPOPT algorithm the full timeout, even after a faster one finished")
    ap.add_argument("--only", default="", help="substring filter on problem names; several joined by '|' "
                                               "select every problem matching one of them")
    ap.add_argument("--n-verify", type=int, default=10_000)
    ap.add_argument("--repeats", type=int, default=3, help="empc solves per problem before PPOPT (and repeats - 1 after it; the median CPU time of all is reported)")
    ap.add_argument("--stretch-time", type=float, default=1800.0)
    ap.add_argument("--out", default=str(ROOT / "docs" / "benchmarks" / "mpqp.md"))
    ap.add_argument("--ablation", action="store_true",
                    help="only the ablation table (each acceleration off in turn), appended to the report")
    ap.add_argument("--thesis-rate", type=float, default=None, metavar="SECONDS",
                    help="only: regions per CPU second of the thesis-size nutrunner in SECONDS-long solves, "
                         "the LP settings before commit 7f57437 against now, alternating (printed)")
    ap.add_argument("--rounds", type=int, default=2, help="rounds of --thesis-rate")
    ap.add_argument("--rate-of", default="thesis", choices=("thesis", "hp60"),
                    help="the nutrunner problem of --thesis-rate (hp60 finishes within the limit)")
    args = ap.parse_args()
    if args.thesis_rate is not None:
        run_thesis_rate(args)
        return
    if args.ablation:
        run_ablation(args)
        return
    algos = [a.strip() for a in args.algos.split(",") if a.strip()]
    for a in algos:
        if a not in PPOPT_ALGOS:
            ap.error(f"unknown PPOPT algorithm {a!r}; choose from {PPOPT_ALGOS}")

    probs = problem_set(args.quick, args.stretch or args.stretch_only)
    if args.stretch_only:
        probs = [p for p in probs if "thesis" in p[0]]
    if args.only:
        alts = [a for a in args.only.split("|") if a]
        probs = [p for p in probs if any(a in p[0] for a in alts)]
    # warm-up: first-call costs (imports, HiGHS/Qhull/Clarabel initialisation) out of the timings
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        _w = random_mpqp(3, 5, 10, seed=99)
        verify(_w, solve(_w), n_samples=50)
    rows = []
    for label, make in probs:
        prob = make()
        stretch = "thesis" in label
        print(f"== {label}: p={prob.p} n={prob.n} m={prob.m}", flush=True)
        try:
            e = run_empc(prob, time_limit=args.stretch_time if stretch else None,
                         n_verify=2000 if stretch else args.n_verify, repeats=args.repeats)
        except Exception:
            traceback.print_exc()
            e = None
        if e:
            r = e["report"]
            print(f"   empc: {e['regions']} regions, {e['seconds']:.3f} s, {e['status']}, "
                  f"verify err {r.max_rel_error:.1e}, uncovered {r.n_uncovered}/{r.n_feasible}, "
                  f"undecided {r.n_unknown}", flush=True)
        pp = {}
        if not args.no_ppopt and not stretch:
            for a in algos:
                done_ok = [v for v in pp.values() if v["status"] == "ok"]
                # every algorithm gets the full timeout unless an earlier one has finished: then it
                # only needs to show whether it is faster, so it is stopped at 1.5× the best wall
                # time (at least 10 s) and marked "slower"
                cap = args.timeout
                if done_ok and not args.all_algos:
                    cap = min(args.timeout, max(10.0, 1.5 * min(v["wall"] for v in done_ok)))
                pp[a] = run_ppopt(prob, a, cap)
                if pp[a]["status"] == "timeout" and cap < args.timeout:
                    pp[a]["status"] = f"slower (stopped at {cap:.0f} s wall)"
                print(f"   PPOPT {a}: {pp[a]}", flush=True)
        if e and not stretch and args.repeats > 1:
            # the machine's speed drifts over minutes (both tools' times moved by up to 1.4x
            # between two runs of this script): empc is timed again right after PPOPT's runs,
            # so that its median spans the same stretch of time as PPOPT's measurement
            e["cpu"] = e["cpu"] + time_empc(prob, args.repeats - 1)[0]
            e["seconds"] = float(np.median(e["cpu"]))
            print(f"   empc after PPOPT: {', '.join(f'{x:.3f}' for x in e['cpu'])} s -> median {e['seconds']:.3f} s",
                  flush=True)
        rows.append((label, prob, e, pp))

    write_report(rows, args, algos)


ABL_BEGIN = "<!-- ablation-begin -->"
ABL_END = "<!-- ablation-end -->"
TUNING_KEYS = ("ray_shooting", "polar_hull", "bounding_box", "facet_vertices", "dual_rows_only", "boundary_lp",
               "boundary_cache", "known_neighbours", "exchange", "c_kernel", "blas_single_thread")


def run_thesis_rate(args):
    """Regions per CPU second of the thesis-size nutrunner, the LP settings before commit
    7f57437 (DAQP capped at 400 iterations, HiGHS with presolve, no ``dual_bases``) and now,
    alternating in one process, each solve stopped by its time limit (printed, not written)."""
    from empc.mpqp import lp as _lp
    prob = tightening_mpqp(args.rate_of)
    h = _lp._highs_instance()
    configs = [("before 7f57437 (DAQP cap 400, HiGHS presolve, no dual_bases)", 400, "on", {"dual_bases": False}),
               ("now", _lp.DAQP_LP_ITER_LIMIT, "off", {})]
    print(f"nutrunner {args.rate_of} (p={prob.p} n={prob.n} m={prob.m}), time limit {args.thesis_rate:g} s per solve")
    try:
        for rnd in range(args.rounds):
            for name, cap, pre, tune in configs:
                _lp.DAQP_LP_ITER_LIMIT = cap
                h.setOptionValue("presolve", pre)
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    c0, w0 = time.process_time(), time.perf_counter()
                    sol = solve(prob, time_limit=args.thesis_rate, tuning=tune)
                    cpu, wall = time.process_time() - c0, time.perf_counter() - w0
                st = sol.stats
                print(f"round {rnd + 1} {name}: {len(sol)} regions, {cpu:.1f} s CPU ({wall:.1f} s wall), "
                      f"{len(sol) / cpu:.2f} regions per CPU s; LPs {st['lps_daqp']} DAQP + {st['lps_highs']} HiGHS, "
                      f"unresolved facets {st['unresolved_facets']}", flush=True)
    finally:
        _lp.DAQP_LP_ITER_LIMIT = configs[1][1]
        h.setOptionValue("presolve", "off")


def run_ablation(args):
    """Each acceleration switched off in turn, side by side in one run (CPU seconds)."""
    probs = [("double integrator N=10", lambda: double_integrator(10)),
             ("chain of masses, 2 inputs, N=5", lambda: chain_of_masses(2, 2, 5)),
             ("random p=4 n=10 m=25", lambda: random_mpqp(4, 10, 25, seed=0)),
             ("nutrunner Hp=60", lambda: tightening_mpqp("hp60"))]
    configs = [("all on", {})] + [(f"no {k}", {k: False}) for k in TUNING_KEYS] + \
              [("all off", {k: False for k in TUNING_KEYS})]
    cmd = "python benchmarks/mpqp_vs_ppopt.py " + " ".join(sys.argv[1:])
    lines = [ABL_BEGIN, "## Optimisation log (ablation, one run)", "",
             f"Run {_dt.datetime.now().strftime('%Y-%m-%d %H:%M')} by `{cmd.strip()}`: every acceleration of "
             "`empc.mpqp.solve` switched off in turn with `solve(prob, tuning={...: False})`, "
             "same problems, same process, CPU seconds; 'LPs' = DAQP + HiGHS LPs. "
             "'QPs' = QPs solved at points beyond degenerate facets (and at the start). "
             "'all off' is the plain algorithm: one LP per undecided row and per dual row, the "
             "geometric step at every degenerate facet. "
             "`boundary_lp` spends one LP on a facet of the feasible set where "
             "the plain rule spends up to 10 infeasible QPs.", "",
             "| configuration | " + " | ".join(p[0] for p in probs) + " |",
             "|---|" + "---|" * len(probs)]
    made = [(lab, mk()) for lab, mk in probs]
    for name, tune in configs:
        cells = []
        for lab, prob in made:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                c0 = time.process_time()
                sol = solve(prob, tuning=tune)
                cpu = time.process_time() - c0
            st = sol.stats
            cells.append(f"{cpu:.2f} s, {st['lps_daqp'] + st['lps_highs']} LPs, {st['qp_solves']} QPs, "
                         f"{len(sol.regions)} regions")
            print(name, lab, cells[-1], flush=True)
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    lines.append(ABL_END)
    sec = "\n".join(lines)
    out = Path(args.out)
    old = out.read_text() if out.exists() else ""
    if ABL_BEGIN in old and ABL_END in old:
        old = old[:old.index(ABL_BEGIN)] + sec + old[old.index(ABL_END) + len(ABL_END):]
    else:
        old = old.rstrip() + "\n\n" + sec + "\n"
    out.write_text(old)
    print(sec)


STRETCH_BEGIN = "<!-- stretch-begin -->"
STRETCH_END = "<!-- stretch-end -->"


def stretch_section(rows, args):
    cmd = "python benchmarks/mpqp_vs_ppopt.py " + " ".join(sys.argv[1:])
    out = [STRETCH_BEGIN, "## Stretch case: thesis-size nutrunner", "",
           f"Run {_dt.datetime.now().strftime('%Y-%m-%d %H:%M')} by `{cmd.strip()}` "
           f"(empc only, time limit {args.stretch_time:.0f} s; PPOPT found 1,261 regions in 5 minutes "
           "according to the problem's notes, not re-run here).", ""]
    for label, prob, e, pp in rows:
        if "thesis" not in label:
            continue
        if e is None:
            out.append(f"- {label}: empc raised an error (see the log)")
            continue
        r = e["report"]
        st = e["stats"]
        out.append(f"- {label}: **{e['regions']} regions** in {e['seconds']:.0f} s, status `{e['status']}` "
                   f"({_status_text(e)}); "
                   f"{st.get('lps_daqp')} DAQP LPs, {st.get('lps_highs')} HiGHS LPs, "
                   f"{st.get('degenerate_facets')} degenerate facets resolved geometrically, "
                   f"{st.get('unresolved_facets')} facet pieces left unresolved, "
                   f"{st.get('thin_facet_pieces')} next to regions thinner than min_radius.")
        out.append(f"  Verification ({r.n_samples} samples in the feasible bounding box): max rel. error "
                   f"{r.max_rel_error:.1e}, uncovered {r.n_uncovered} / {r.n_feasible} feasible samples"
                   f"{' (expected for a partial partition)' if e['status'] != 'complete' else ''}, "
                   f"overlap conflicts {r.n_overlap_conflicts}, oracle undecided {r.n_unknown}.")
    out.append(STRETCH_END)
    return "\n".join(out)


def write_report(rows, args, algos):
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    old = out.read_text() if out.exists() else ""
    old_stretch = ""
    if STRETCH_BEGIN in old and STRETCH_END in old:
        old_stretch = old[old.index(STRETCH_BEGIN):old.index(STRETCH_END) + len(STRETCH_END)]
    if args.stretch_only:
        sec = stretch_section(rows, args)
        text = old.replace(old_stretch, sec) if old_stretch else (old.rstrip() + "\n\n" + sec + "\n")
        # (the ablation section, if any, is untouched)
        out.write_text(text)
        print(sec)
        print(f"wrote {out}")
        return
    cmd = "python benchmarks/mpqp_vs_ppopt.py " + " ".join(sys.argv[1:])
    lines = ["# mpQP benchmark: empc vs PPOPT", "",
             f"Generated {_dt.datetime.now().strftime('%Y-%m-%d %H:%M')} by `{cmd.strip()}`.", "",
             f"Machine: {machine()}.", "",
             "empc and PPOPT run sequentially in the same invocation on the same problems. "
             f"PPOPT runs in a killable subprocess per algorithm with a {args.timeout:.0f} s timeout "
             f"(algorithms tried in this order: {', '.join(algos)}; each gets the full timeout unless an "
             "earlier one has finished, and then it is stopped once it runs 1.5× longer (wall, ≥ 10 s) than "
             "the best so far, marked 'slower'; the fastest completed run is compared and its region count "
             "is the one shown). "
             "PPOPT time includes building its `MPQP_Program` (which removes redundant constraints). "
             f"empc time is `empc.mpqp.solve` (single process), the median of {2 * args.repeats - 1} solves: "
             f"{args.repeats} before PPOPT's runs and {args.repeats - 1} right after them, so that empc's figure "
             "spans the same stretch of time as PPOPT's (a solve of a fraction of a second varies by 2× on "
             "this shared machine, and its speed drifts over minutes; PPOPT's runs of tens of seconds are "
             "timed once). "
             "**Seconds are CPU seconds of the solving process** (`time.process_time`, all its threads), "
             "because the 2-core machine was shared with other jobs during the run; PPOPT's timeout is "
             "wall-clock. "
             "'laws' is the number of distinct affine laws z = Kθ + k: PPOPT sometimes returns the same "
             "region twice (active sets 𝒜 and 𝒜 ∪ {i} with i weakly active), which counts as two regions "
             "but one law. Verification (not timed): Clarabel at "
             f"{args.n_verify} random θ (for the nutrunner problems in the bounding box of the feasible "
             "parameter set), error relative to max(1, max|z|).", "",
             "| problem | p | n | m | regions empc (laws) | regions PPOPT (laws) | s empc | s PPOPT | speed-up | "
             "max rel. err | uncovered / feasible samples | PPOPT runs |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    ratios_100 = []
    ratios_all = []
    for label, prob, e, pp in rows:
        if "thesis" in label:
            continue
        ok = {a: v for a, v in pp.items() if v["status"] == "ok"}
        best = min(ok.items(), key=lambda kv: kv[1]["seconds"]) if ok else None
        runs = "; ".join(f"{a}: " + (f"{v['regions']} in {v['seconds']:.3g} s" if v["status"] == "ok"
                                     else v["status"] + (f" ({v.get('error', '')[:60]})" if v["status"] == "error" else ""))
                         for a, v in pp.items()) or "not run"
        if e is None:
            lines.append(f"| {label} | {prob.p} | {prob.n} | {prob.m} | error | | | | | | | {runs} |")
            continue
        r = e["report"]
        es = e["seconds"]
        if best:
            ratio = best[1]["seconds"] / es
            ratios_all.append(ratio)
            if max(best[1]["regions"], e["regions"]) >= 100:
                ratios_100.append(ratio)
            pr_regions = f"{best[1]['regions']} ({best[1]['laws']})"
            pr_s = fmt_s(best[1]["seconds"])
            rat = f"{ratio:.0f}×" if ratio >= 10 else f"{ratio:.1f}×"
        elif pp and any(v["status"] == "timeout" for v in pp.values()):
            pr_regions, pr_s, rat = "timeout", f"> {args.timeout:.0f} (wall)", "—"
        else:
            pr_regions, pr_s, rat = "—", "—", "—"
        status = "" if e["status"] == "complete" else f", {e['status']}"
        lines.append(f"| {label} | {prob.p} | {prob.n} | {prob.m} | {e['regions']} ({e['laws']}{status}) | "
                     f"{pr_regions} | {fmt_s(es)} | {pr_s} | {rat} | {r.max_rel_error:.1e} | "
                     f"{r.n_uncovered} / {r.n_feasible} | {runs} |")
    lines.append("")
    if ratios_all:
        lines.append(f"Median speed-up over all problems PPOPT finished: {np.median(ratios_all):.1f}× "
                     f"(min {min(ratios_all):.1f}×, max {max(ratios_all):.0f}×).")
    if ratios_100:
        lines.append(f"Median speed-up over problems with ≥ 100 regions that PPOPT finished: "
                     f"{np.median(ratios_100):.1f}× ({len(ratios_100)} problems, min {min(ratios_100):.1f}×).")
    lines.append("")
    for label, prob, e, pp in rows:
        if e and e["warnings"]:
            lines.append(f"- {label}: warnings: " + "; ".join(e["warnings"]))
    text = "\n".join(lines) + "\n"
    if any("thesis" in r[0] for r in rows):
        text += "\n" + stretch_section(rows, args) + "\n"
    elif old_stretch:
        text += "\n" + old_stretch + "\n"
    if ABL_BEGIN in old and ABL_END in old:
        text += "\n" + old[old.index(ABL_BEGIN):old.index(ABL_END) + len(ABL_END)] + "\n"
    if args.only:
        text = (old.rstrip() + "\n\n## Partial run\n\n" + "\n".join(lines[2:]) + "\n") if old else text
    out.write_text(text)
    print(text)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
