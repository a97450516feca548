"""Command-line interface: a thin layer over the Python API.

``empc build [CONFIG] [-o DIR]``
``empc report [CONFIG] [-o DIR] [--seeds N] [--bench JSON] [--capability JSON]``
``empc bench [CONFIG] --json PATH [--clock-mhz 168] [--quick]``
``empc simulate [CONFIG] --scenario NAME --json PATH --plot PATH``
``empc capability [CONFIG] --json PATH [--runs 25] [--seed N] [--targets 25,50]``
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
import time
from pathlib import Path

from . import __version__

__all__ = ["main"]


def _write_atomic(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file and a rename (no partial file)."""
    path = Path(path)
    if not path.parent.exists():
        raise ValueError(f"output folder {str(path.parent)!r} does not exist")
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def _cmd_simulate(args: argparse.Namespace) -> int:
    from .config import load_config

    cfg = load_config(args.config)
    pm = cfg.plant_model
    scenarios = pm.scenarios()
    if cfg.scenarios or not scenarios:
        return _simulate_config_scenario(cfg, args)
    if args.scenario == "list":
        width = max(len(n) for n in scenarios)
        for name, desc in scenarios.items():
            print(f"{name:<{width}}  {desc}")
        return 0
    if args.scenario is None:
        args.scenario = pm.default_scenario or next(iter(scenarios))
    units = pm.metric_units()
    if args.seed is None:
        args.seed = 0
    t0 = time.perf_counter()
    res = pm.run_scenario(cfg, args.scenario, seed=args.seed)
    wall = time.perf_counter() - t0
    print(f"scenario {args.scenario}: {res.scenario.description}")
    about = pm.describe_run(res)
    print(f"config {cfg.source}" + (f" ({about})" if about else "") + f", {wall:.2f} s")
    print(f"{'metric':<22} {'value':>12}  unit")
    for k, v in res.metrics.items():
        print(f"{k:<22} {v:>12.5g}  {units.get(k, '')}")
    if res.trajectory.flags:
        for name, t in res.trajectory.flags.items():
            print(f"flag: {name} at t = {t * 1e3:.3f} ms")
    if args.json:
        doc = {"scenario": args.scenario, "config": cfg.source, "config_sha256": cfg.digest,
               "seed": args.seed, "empc_version": __version__, "preload_N": res.preload_N,
               "metrics": {k: (None if isinstance(v, float) and math.isnan(v) else v)
                           for k, v in res.metrics.items()},
               "events_s": {k: list(v) for k, v in res.trajectory.events.items()},
               "flags_s": dict(res.trajectory.flags)}
        _write_atomic(Path(args.json), (json.dumps(doc, indent=2, sort_keys=True) + "\n").encode())
        print(f"wrote {args.json}")
    if args.plot:
        plot_path = Path(args.plot)
        if not plot_path.parent.exists():
            raise ValueError(f"--plot: output folder {str(plot_path.parent)!r} does not exist")
        tmp = plot_path.with_name(f".{plot_path.name}.tmp.png")
        try:
            pm.plot_run(res.trajectory, tmp, f"{args.scenario}: {res.scenario.description}", res.params)
            os.replace(tmp, plot_path)
        finally:
            if tmp.exists():
                tmp.unlink()
        print(f"wrote {args.plot}")
    return 0


def _simulate_config_scenario(cfg, args: argparse.Namespace) -> int:
    """``empc simulate`` on the config's ``[[scenarios]]`` (or the default scenario): build into
    a temporary folder, run (:func:`empc.scenario.run_scenario`), print and write the metrics."""
    from .build import BuildError, build
    from .scenario import default_scenario, run_scenario

    specs = {s.name: s for s in cfg.scenarios} or {"default": default_scenario(cfg)}
    if args.scenario == "list":
        width = max(len(n) for n in specs)
        for name, sp in specs.items():
            print(f"{name:<{width}}  {sp.duration:g} s  {sp.description}")
        return 0
    name = args.scenario or next(iter(specs))
    if name not in specs:
        raise ValueError(f"--scenario: unknown scenario {name!r}; scenarios: {', '.join(specs)}")
    spec = specs[name]
    if args.seed is not None:
        from dataclasses import replace
        spec = replace(spec, seed=args.seed)
    if cfg.controller is None:
        raise ValueError(f"{cfg.source}: no [controller] section; a scenario runs the built controller")
    if args.plot:
        raise ValueError("--plot: scenarios from the config ([[scenarios]]) have no plot yet; use --json")
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        try:
            res = build(cfg, Path(tmp) / cfg.name)
        except BuildError as exc:
            print(f"empc: build failed, nothing simulated: {exc}", file=sys.stderr)
            return 1
        run = run_scenario(cfg, res, spec, workdir=Path(tmp) / "cffi")
    wall = time.perf_counter() - t0
    print(f"scenario {spec.name}: {spec.duration:g} s, seed {spec.seed}; {run.controller_reason} ({wall:.1f} s)")
    m = run.metrics
    for sig, v in m["tracking_rmse"].items():
        print(f"tracking_rmse[{sig}]          {v:.6g}")
    for key, v in m["settling_time_s"].items():
        print(f"settling_time_s[{key}]   {'not settled' if v is None else f'{v:.6g}'}")
    for key in ("max_constraint_violation", "control_effort", "infeasible_fraction", "clamped_fraction"):
        print(f"{key:<28} {m[key]:.6g}")
    for ph, r in run.reachable.items():
        if r.get("samples") and r["outside_fraction"] > 0:
            worst = {n: v["max_excess"] for n, v in r["states"].items() if v["max_excess"] > 0}
            print(f"reachable set: phase {ph}: {100 * r['outside_fraction']:.2f} % of its samples outside "
                  f"the parameter box (largest excess {worst}); the law saw the clamped parameter there")
    if args.json:
        def finite(v):  # JSON has no NaN: a metric that is undefined is null
            if isinstance(v, dict):
                return {k: finite(x) for k, x in v.items()}
            if isinstance(v, list):
                return [finite(x) for x in v]
            return None if isinstance(v, float) and not math.isfinite(v) else v

        doc = {"scenario": spec.name, "config": cfg.source, "config_sha256": cfg.digest,
               "seed": spec.seed, "empc_version": __version__, "duration_s": spec.duration,
               "controller": run.controller, "controller_reason": run.controller_reason,
               "metrics": finite(m), "reachable_set": finite(run.reachable),
               "events_s": {k: list(v) for k, v in run.trajectory.events.items()},
               "flags_s": dict(run.trajectory.flags)}
        _write_atomic(Path(args.json), (json.dumps(doc, indent=2, sort_keys=True, allow_nan=False) + "\n").encode())
        print(f"wrote {args.json}")
    return 0


def _cmd_build(args: argparse.Namespace) -> int:
    from .build import BuildError, build
    from .config import load_config

    from .outdir import OutputDirError

    cfg = load_config(args.config)
    out = Path(args.output) if args.output else Path("generated") / cfg.name
    try:
        res = build(cfg, out, progress=args.progress)
    except BuildError as exc:
        print(f"empc: build failed, nothing written: {exc}", file=sys.stderr)
        return 1
    except OutputDirError as exc:
        print(f"empc: error: {exc}", file=sys.stderr)
        return 2
    print(f"empc build {cfg.source} → {out} ({res.seconds:.1f} s)")
    head = f"{'phase':<14} {'p':>3} {'n':>3} {'m':>4} {'regions':>8} {'laws':>6} {'depth':>6} {'nodes':>6} {'planes':>7} {'bytes':>8} {'MACs':>6} {'solve s':>8}"
    print(head)
    for d, ph in zip(res.designs, res.description["phases"]):
        q = ph["mpqp_size"]
        print(f"{ph['name']:<14} {q['p']:>3} {q['n']:>3} {q['m']:>4} {ph['regions']:>8} {ph['unique_laws']:>6} "
              f"{ph['tree_depth']:>6} {ph['tree_nodes']:>6} {ph['hyperplanes']:>7} {ph['table_bytes']:>8} "
              f"{ph['worst_case_macs']:>6} {d.solve_seconds:>8.2f}")
    for ph in res.controller.phases:
        print(f"{ph.name}: the QP is {ph.feasibility}" + ("" if ph.feasibility.fraction == 1.0 else
              "; elsewhere the C holds the nearest law and reports FALLBACK"))
    print(f"law tables: {res.description['table_bytes_total']} bytes (budget {cfg.controller.max_table_bytes}); "
          f"{len(res.files)} files, description in {out / 'build.json'}")
    return 0


def _cmd_report(args: argparse.Namespace) -> int:
    import json as _json

    from .build import BuildError, build
    from .config import load_config

    cfg = load_config(args.config)
    pm = cfg.plant_model
    if not pm.provides("run_report"):
        raise ValueError(f"{cfg.source}: plant.model = {cfg.model!r} has no report campaign")
    if args.seeds < 1:
        raise ValueError(f"--seeds: must be ≥ 1, got {args.seeds}")
    bench = None
    if args.bench:
        try:
            bench = _json.loads(Path(args.bench).read_text())
        except (OSError, ValueError) as exc:
            raise ValueError(f"--bench: cannot read {args.bench!r}: {exc}") from None
    cap = None
    if args.capability:
        try:
            cap = _json.loads(Path(args.capability).read_text())
        except (OSError, ValueError) as exc:
            raise ValueError(f"--capability: cannot read {args.capability!r}: {exc}") from None
        if not pm.provides("run_capability"):
            raise ValueError(f"--capability: plant.model = {cfg.model!r} has no capability test")
        # the model checks the document's fields before its campaign starts
    out = Path(args.output) if args.output else Path("report")
    from .outdir import check_output_dir
    check_output_dir(out, "-o", marker="campaign.json")  # refuse a foreign folder before the campaign
    with tempfile.TemporaryDirectory() as tmp:
        try:
            res = build(cfg, Path(tmp) / cfg.name)
        except BuildError as exc:
            print(f"empc: build failed, no report written: {exc}", file=sys.stderr)
            return 1
        camp, tables, write = pm.run_report(cfg, res, args.seeds, args.robust_seeds, tmp,
                                            **({"capability": cap} if cap is not None else {}))
        write(out, bench, f"empc report: {cfg.name}")
    print(tables(bench))
    print(f"wrote {out / 'report.html'} and {out / 'report.md'} ({camp.seconds:.0f} s of simulation)")
    return 0


def _parse_targets(text: str) -> tuple[float, ...]:
    """``"25,50"`` -> ``(25.0, 50.0)``; an error names ``--targets`` and the bad value."""
    out = []
    for part in text.split(","):
        try:
            v = float(part)
        except ValueError:
            raise ValueError(f"--targets: {part.strip()!r} is not a number (give Nm, e.g. 25,50)") from None
        if not (math.isfinite(v) and v > 0):
            raise ValueError(f"--targets: each target must be a positive finite torque in Nm, got {part.strip()!r}")
        out.append(v)
    if len(set(out)) != len(out):
        raise ValueError(f"--targets: a target is repeated in {text!r}")
    return tuple(out)


def _cmd_capability(args: argparse.Namespace) -> int:
    from .config import load_config

    targets = _parse_targets(args.targets)
    if args.runs < 2:
        raise ValueError(f"--runs: must be ≥ 2 (Cm needs a spread), got {args.runs}")
    out = Path(args.json)
    if not out.parent.exists():   # before the long run, not after it
        raise ValueError(f"--json: output folder {str(out.parent)!r} does not exist")
    cfg = load_config(args.config)
    pm = cfg.plant_model
    if not pm.provides("run_capability"):
        raise ValueError(f"{cfg.source}: plant.model = {cfg.model!r} has no capability test")
    res = pm.run_capability(cfg, targets, args.runs, args.seed,
                            progress=lambda m: print(f"capability: {m}", file=sys.stderr, flush=True))
    doc = {"config": cfg.source, "config_sha256": cfg.digest, "empc_version": __version__,
           "runs": args.runs, "targets_Nm": list(targets), **res.to_json()}
    _write_atomic(out, (json.dumps(doc, indent=2, sort_keys=True, allow_nan=False) + "\n").encode())
    print(res.table())
    print(f"wrote {out} ({res.seconds:.0f} s)")
    return 0


def _capability_parser(sub) -> None:
    cp = sub.add_parser("capability", help="ISO 5393-style capability test of the compiled C on joint classes")
    cp.add_argument("config", nargs="?", default=None, help="TOML config (default: the shipped reference config)")
    cp.add_argument("--json", required=True, metavar="PATH", help="write the statistics (and every run) as JSON")
    cp.add_argument("--runs", type=int, default=25, help="runs per joint class and target (default 25)")
    cp.add_argument("--seed", type=int, default=0, help="seed of the stiffness draws and the noise (default 0)")
    cp.add_argument("--targets", default="25,50", help="target torques in Nm, comma separated (default 25,50)")
    cp.set_defaults(func=_cmd_capability)


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="empc", description="Explicit-MPC code generator for embedded C.")
    ap.add_argument("--version", action="version", version=f"empc {__version__}")
    sub = ap.add_subparsers(dest="command", required=True)
    sp = sub.add_parser("simulate", help="run a closed-loop scenario on the Python hybrid plant")
    sp.add_argument("config", nargs="?", default=None, help="TOML config (default: the shipped reference config)")
    sp.add_argument("--scenario", default=None, help="scenario name, or 'list' (default: the model's)")
    sp.add_argument("--seed", type=int, default=None, help="noise seed (default: the scenario's, else 0)")
    sp.add_argument("--json", default=None, metavar="PATH", help="write the metrics as JSON")
    sp.add_argument("--plot", default=None, metavar="PATH", help="write a PNG of the run")
    sp.set_defaults(func=_cmd_simulate)
    bp = sub.add_parser("build", help="generate the explicit-MPC controller C from a config")
    bp.add_argument("config", nargs="?", default=None, help="TOML config (default: the shipped reference config)")
    bp.add_argument("-o", "--output", default=None, metavar="DIR",
                    help="output folder (default: generated/<name>): new, empty, or one empc wrote (its build.json); "
                         "replaced atomically")
    bp.add_argument("--progress", action="store_true", help="show the mpQP solver's progress bar")
    bp.set_defaults(func=_cmd_build)
    rp = sub.add_parser("report", help="co-simulate the built C and write an HTML/Markdown report")
    rp.add_argument("config", nargs="?", default=None, help="TOML config (default: the shipped reference config)")
    rp.add_argument("-o", "--output", default=None, metavar="DIR", help="report folder (default: report)")
    rp.add_argument("--seeds", type=int, default=100, help="Monte-Carlo noise seeds (default 100)")
    rp.add_argument("--robust-seeds", type=int, default=3, help="seeds per robustness case (default 3)")
    rp.add_argument("--bench", default=None, metavar="JSON", help="empc bench output to include")
    rp.add_argument("--capability", default=None, metavar="JSON", help="empc capability output to include")
    rp.set_defaults(func=_cmd_report)
    _capability_parser(sub)
    from . import bench
    bench.add_parser(sub)
    return ap


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``empc`` console script."""
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except ValueError as exc:  # includes ConfigError
        print(f"empc: error: {exc}", file=sys.stderr)
        return 2
    except RuntimeError as exc:  # a tool failed (bench: qemu, the cross compiler, pip download)
        from .bench import BenchError
        if not isinstance(exc, BenchError):
            raise
        print(f"empc: bench failed: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
