"""The ``empc bench`` command: a thin layer over :func:`empc.bench.run_bench`."""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
from pathlib import Path

from .memory import MEMORY_MODELS
from .report import format_table
from .tools import BenchError

__all__ = ["add_parser", "main"]


def _cmd_bench(args: argparse.Namespace) -> int:
    from ..config import load_config

    if args.clock_mhz is not None and not (math.isfinite(args.clock_mhz) and args.clock_mhz > 0):
        raise ValueError(f"--clock-mhz: must be a positive number, got {args.clock_mhz!r}")
    json_path = Path(args.json) if args.json else None
    if json_path is not None and not json_path.parent.exists():
        raise ValueError(f"--json: output folder {str(json_path.parent)!r} does not exist")
    cfg = load_config(args.config)
    with tempfile.TemporaryDirectory(prefix="empc_bench_") as tmp:
        from .. import bench  # looked up at call time (tests replace bench.run_bench)

        doc = bench.run_bench(cfg, args.clock_mhz, args.quick, Path(tmp), daqp_phase=args.daqp_phase,
                              memory=args.memory,
                        progress=lambda s: print(s, file=sys.stderr, flush=True))
    print(format_table(doc))
    if json_path is not None:
        data = (json.dumps(doc, indent=2, sort_keys=True) + "\n").encode()
        fd, tmpf = tempfile.mkstemp(dir=json_path.parent, prefix=f".{json_path.name}.", suffix=".tmp")
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        os.replace(tmpf, json_path)
        print(f"wrote {json_path}")
    return 0


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Add ``empc bench [CONFIG] --json PATH [--clock-mhz 168] [--quick] [--memory MODEL]`` to ``subparsers``."""
    p = subparsers.add_parser("bench", help="per-sample cost: host time, Cortex-M4F instructions and cycles "
                                            "(qemu), flash/RAM/stack, and DAQP online for comparison")
    p.add_argument("config", nargs="?", default=None, help="config TOML (default: the shipped example config)")
    p.add_argument("--json", metavar="PATH", help="write the figures as JSON")
    p.add_argument("--clock-mhz", type=float, default=168.0, help="target clock for the verdict (default 168)")
    p.add_argument("--quick", action="store_true", help="shorter runs and fewer worst-case points")
    p.add_argument("--daqp-phase", metavar="NAME", default=None,
                   help="phase whose QP DAQP solves online (default: the law with the most regions)")
    p.add_argument("--memory", choices=tuple(MEMORY_MODELS), default="stm32f4-flash",
                   help="memory model of the *_bound figures: zero-wait, or an STM32F407's flash at the "
                        "clock's wait states behind its ART accelerator, also with the hot code and tables "
                        "in SRAM (default stm32f4-flash; needs the Python package unicorn)")
    p.set_defaults(func=_cmd_bench)
    return p


def main(argv: list[str] | None = None) -> int:
    """``python -m empc.bench [CONFIG] --json PATH ...`` (the same as ``empc bench``)."""
    parser = argparse.ArgumentParser(prog="python -m empc.bench")
    sub = parser.add_subparsers(dest="command")
    add_parser(sub)
    args = parser.parse_args(["bench", *(sys.argv[1:] if argv is None else argv)])
    try:
        return args.func(args)
    except (ValueError, BenchError) as exc:
        print(f"empc bench: error: {exc}", file=sys.stderr)
        return 2




