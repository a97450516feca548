"""Command-line interface: a thin layer over the Python API.

``empc simulate [CONFIG] --scenario NAME --json PATH --plot PATH``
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
    from .metrics import METRIC_UNITS
    from .scenarios import SCENARIOS, run_scenario

    if args.scenario == "list":
        width = max(len(n) for n in SCENARIOS)
        for name, sc in SCENARIOS.items():
            print(f"{name:<{width}}  {sc.description}")
        return 0
    cfg = load_config(args.config)
    t0 = time.perf_counter()
    res = run_scenario(cfg, args.scenario, seed=args.seed)
    wall = time.perf_counter() - t0
    print(f"scenario {args.scenario}: {res.scenario.description}")
    print(f"config {cfg.source} (k_j = {res.params.value('k_j'):g} Nm/rad, operator {res.scenario.operator}"
          + (f", preload {res.preload_N:.2f} N" if res.preload_N else "") + f"), {wall:.2f} s")
    print(f"{'metric':<22} {'value':>12}  unit")
    for k, v in res.metrics.items():
        print(f"{k:<22} {v:>12.5g}  {METRIC_UNITS.get(k, '')}")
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
        from .plots import plot_nutrunner_run

        plot_path = Path(args.plot)
        if not plot_path.parent.exists():
            raise ValueError(f"--plot: output folder {str(plot_path.parent)!r} does not exist")
        tmp = plot_path.with_name(f".{plot_path.name}.tmp.png")
        try:
            plot_nutrunner_run(res.trajectory, tmp, f"{args.scenario}: {res.scenario.description}",
                               res.params.value("N"))
            os.replace(tmp, plot_path)
        finally:
            if tmp.exists():
                tmp.unlink()
        print(f"wrote {args.plot}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="empc", description="Explicit-MPC code generator for embedded C.")
    ap.add_argument("--version", action="version", version=f"empc {__version__}")
    sub = ap.add_subparsers(dest="command", required=True)
    sp = sub.add_parser("simulate", help="run a closed-loop scenario on the Python hybrid plant")
    sp.add_argument("config", nargs="?", default=None, help="TOML config (default: the shipped nutrunner)")
    sp.add_argument("--scenario", default="two_step_stiff", help="scenario name, or 'list'")
    sp.add_argument("--seed", type=int, default=0, help="noise seed (default 0)")
    sp.add_argument("--json", default=None, metavar="PATH", help="write the metrics as JSON")
    sp.add_argument("--plot", default=None, metavar="PATH", help="write a PNG of the run")
    sp.set_defaults(func=_cmd_simulate)
    return ap


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``empc`` console script."""
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except ValueError as exc:  # includes ConfigError
        print(f"empc: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
