"""Benchmark of the hybrid plant simulator: 200 ms of closed loop at 4 kHz, 5 µs internal step.

Runs the two-step baseline on the nutrunner (slack→stiff operator, 1 ms delay, noise), which
crosses every mode switch (R → T → S → T → S, slack → stiff). Prints the median and the best
wall time of several runs and, with --write, replaces the simulator section of
docs/benchmarks.md.

    python benchmarks/sim_speed.py --repeat 7 --write
"""

from __future__ import annotations

import argparse
import platform
import statistics
import sys
import time
from pathlib import Path

from empc.models.nutrunner.baselines import TwoStep
from empc.models import nutrunner as nr
from empc.models.nutrunner.params import NUTRUNNER_PARAMETERS as P
from empc.sim import ModeStacks, simulate

SECTION = "## Hybrid plant simulator"


def run(repeat: int) -> dict:
    plant = nr.build_plant(P, "slack_then_stiff")
    sensor = nr.sensor(P)
    h, Ts, t_final = 5e-6, P.v.Ts, 0.200
    t0 = time.perf_counter()
    stacks = ModeStacks(plant, h, round(Ts / h))
    t_stacks = time.perf_counter() - t0
    walls, walls_cold = [], []
    for r in range(repeat):
        t0 = time.perf_counter()
        tr = simulate(plant, TwoStep(P), t_final, Ts, sensor, h=h, seed=r, stacks=stacks,
                      stop_when_done=False)
        walls.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        simulate(plant, TwoStep(P), t_final, Ts, sensor, h=h, seed=r, stop_when_done=False)
        walls_cold.append(time.perf_counter() - t0)
    return {"samples": len(tr.t_samples), "steps": len(tr.t) - 1, "modes_visited": len(set(tr.mode.tolist())),
            "switches": sum(len(v) for v in tr.events.values()), "median": statistics.median(walls),
            "best": min(walls), "median_cold": statistics.median(walls_cold), "stacks": t_stacks,
            "repeat": repeat}


def markdown(res: dict) -> str:
    return f"""{SECTION}

Command: `python benchmarks/sim_speed.py --repeat {res['repeat']} --write`
(machine: {platform.processor() or platform.machine()}, Python {platform.python_version()}, 2 cores).

200 ms of closed loop, two-step baseline on the nutrunner (slack → stiff operator, 1 ms delay,
sensor noise), controller at 4 kHz ({res['samples']} samples), exact ZOH on a 5 µs internal step
({res['steps']} steps), guards checked at every internal step; {res['modes_visited']} modes visited,
{res['switches']} mode switches.

| figure | value |
|---|---|
| wall time, median of {res['repeat']} (ZOH stacks reused) | {res['median'] * 1e3:.1f} ms |
| wall time, best | {res['best'] * 1e3:.1f} ms |
| wall time, median, including the ZOH stacks of all 6 modes | {res['median_cold'] * 1e3:.1f} ms |
| per controller sample (median) | {res['median'] / res['samples'] * 1e6:.1f} µs |
| target | < 1000 ms |

The inner loop evaluates the 50 internal states of one sample at once from precomputed
powers of the one-step transition, then finds the first internal step where a guard holds.
"""


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=7)
    ap.add_argument("--write", action="store_true", help="update docs/benchmarks.md")
    args = ap.parse_args()
    res = run(args.repeat)
    text = markdown(res)
    print(text)
    if args.write:
        sys.path.insert(0, str(Path(__file__).resolve().parent))
        from _docs import write_section
        print(f"updated {write_section(SECTION, text)}")


if __name__ == "__main__":
    main()
