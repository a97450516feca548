"""`empc build` wall time and per-phase figures, and the closed loop of the compiled C.

Builds the shipped nutrunner config (timed, --repeat times), then runs the campaign of
`empc.campaign` (compiled C, observer, 1 ms delay, noise; Monte-Carlo over --seeds noise
seeds; two-step baselines; robustness) and writes two sections of docs/benchmarks.md.

    python benchmarks/build_and_closed_loop.py --seeds 100 --repeat 3
"""

from __future__ import annotations

import argparse
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _docs import write_section  # noqa: E402

from empc.build import build  # noqa: E402
from empc.models.nutrunner.campaign import run_campaign  # noqa: E402
from empc.config import load_config  # noqa: E402
from empc.models.nutrunner.report import markdown_tables  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=100)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    cfg = load_config()
    walls = []
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.repeat):
            t0 = time.perf_counter()
            res = build(cfg, Path(tmp) / f"b{r}")
            walls.append(time.perf_counter() - t0)
        cfg_soft = load_config(Path(__file__).resolve().parents[1] / "examples" / "nutrunner_soft_joint.toml")
        res_soft = build(cfg_soft, Path(tmp) / "soft")
        camp = run_campaign(cfg, res, seeds=args.seeds, workdir=tmp, soft=(cfg_soft, res_soft))
    machine = f"{platform.machine()}, Python {platform.python_version()}, 2 cores shared with other jobs"
    tables = markdown_tables(camp, res.description)
    build_part, rest = tables.split("## Closed loop", 1)
    rows = "\n".join(f"| {d.spec.name} | {d.solve_seconds:.2f} |" for d in res.designs)
    text = (f"## empc build (the shipped nutrunner config)\n\n"
            f"Command: `python benchmarks/build_and_closed_loop.py --seeds {args.seeds} --repeat {args.repeat}` "
            f"({machine}).\n\nWall time of `empc build` (mpQP solves, trees, observer, C rendering, writing): "
            f"median {statistics.median(walls):.1f} s, min {min(walls):.1f} s over {args.repeat} builds.\n\n"
            + build_part.replace("## Build\n\n", "") + "\n| phase | mpQP solve [s] |\n|---|---|\n" + rows + "\n")
    write_section("## empc build (the shipped nutrunner config)", text)
    text2 = (f"## Closed loop of the compiled controller\n\nCommand: as above ({camp.seconds:.0f} s). "
             "The C of `generated/nutrunner` compiled through cffi, in the loop with the hybrid plant "
             "(hold mode, slack operator stiffening at t_snug + 120 ms), reading the sensors with the "
             "1 ms delay and white noise (σ = 0.5 A, 2 rad/s, 0.2 Nm, 2 rad/s², encoder 2π/8000).\n\n"
             "### Closed loop" + rest.replace("\n## ", "\n### "))
    write_section("## Closed loop of the compiled controller", text2)
    print(text + "\n" + text2)


if __name__ == "__main__":
    main()
