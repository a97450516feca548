"""Nutrunner Tightening MPC formulations compared: mpQP size, explicit regions, closed loop.

For each formulation: condense (Tightening model, k_j = 60, slack operator, Ts = 0.25 ms),
solve the mpQP with empc (time limit), and run the closed loop on the hybrid plant (with the
hold mode) from trigger to stop with the shipped rundown phase, the MPC solved online (DAQP)
and the full state, no delay. Writes docs/benchmarks/nutrunner_formulations.md.

    python benchmarks/nutrunner_formulations.py [--time-limit 120]
"""

from __future__ import annotations

import argparse
import time
import warnings
from dataclasses import replace
from pathlib import Path

from empc.build import design_phase, python_controller, PhaseDesign
from empc.config import load_config
from empc.models.nutrunner.metrics import nutrunner_metrics
from empc.models import nutrunner as nr
from empc.models.nutrunner import mpc as nm
from empc.mpc import Bound, LinearSignal, MPCSpec, Slack, Track, Interval, condense
from empc.mpqp import solve
from empc.sim import simulate


def joint_spec(p, Hp=60, Hc=2, dT=0.3, every=5, rho=1e7):
    v = p.v
    return MPCSpec(
        Hp=Hp, Hc=Hc, inputs=(nm._input(p),), state_box=nm.tightening_box(p),
        tracks=(Track("T_joint", 1000.0, "r"),),
        bounds=(Bound("omega", upper=v.omega_max, steps=tuple(s for s in nm.HP60_OMEGA_STEPS if s <= Hp)),
                Bound("T_joint", upper=dT, steps=tuple(range(every, Hp + 1, every)), relative_to="r", soft="torque"))
        + nm.parameter_set(),
        signals=(nm.spring_torque(p), LinearSignal("T_joint", (("theta", v.k_j),))),
        slacks=(Slack("torque", rho, 0.0, 1.0),), references=(Interval("r", 10.0, 55.0, 50.0),),
        name="tightening")


FORMULATIONS = {
    "thesis (Hp 25, Hc 10, T_t tracked, soft T_t ≤ r+1 every step, ±ω, ±ψ)": lambda p: nm.tightening_spec(p, "thesis"),
    "shipped hp60 (Hp 60, Hc 2, T_t tracked, soft T_t ≤ r+1 every 5th step)": lambda p: nm.tightening_spec(p, "hp60"),
    "empc default (Hp 60, Hc 2, k_j θ tracked, soft k_j θ ≤ r+0.3 every 5th step)": lambda p: joint_spec(p),
    "k_j θ, soft ≤ r+0.1": lambda p: joint_spec(p, dT=0.1),
    "k_j θ, Hc 3": lambda p: joint_spec(p, Hc=3),
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--time-limit", type=float, default=120.0)
    args = ap.parse_args()
    cfg = load_config()
    p = cfg.params
    rundown = design_phase(cfg, cfg.controller.phase("rundown"))
    tight0 = cfg.controller.phase("tightening")
    rows = []
    for label, make in FORMULATIONS.items():
        spec = make(p)
        model = nm.design_model(p, "T", "slack")
        cmpc = condense(spec, model, nr.OUTPUT_NAMES)
        t0 = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            sol = solve(cmpc.mpqp, time_limit=args.time_limit)
        secs = time.perf_counter() - t0
        d = PhaseDesign(replace(tight0, mpc=spec), model, cmpc, sol, secs)
        res = {}
        for op in ("slack_then_stiff", "stiff"):
            ctl = python_controller(cfg, (rundown, d), law="online")
            tr = simulate(nr.build_plant(p, op), ctl, 0.12, cfg.Ts, cfg.sensor.noiseless().__class__(
                cfg.sensor.outputs, 0.0, (), cfg.sensor.quantum), h=cfg.h)
            res[op] = nutrunner_metrics(tr, p)
        rows.append((label, cmpc.sizes, len(sol.regions), sol.status, secs, res))
        print(rows[-1][:5], {k: round(v["final_torque_Nm"], 3) for k, v in res.items()}, flush=True)
    out = Path(__file__).resolve().parents[1] / "docs" / "benchmarks" / "nutrunner_formulations.md"
    lines = [
        "# Nutrunner Tightening formulations", "",
        f"Command: `python benchmarks/nutrunner_formulations.py --time-limit {args.time_limit:g}` "
        "(2-core machine, shared). Closed loop: rundown phase of the shipped config, then the "
        "formulation's MPC solved online (DAQP) at every sample, full state, no delay, on the hybrid "
        "plant with the hold mode; k_j = 60 Nm/rad, target 50 Nm, 1000 rpm.", "",
        "| formulation | p, n, m | regions (status, s) | final torque, slack→stiff / stiff [Nm] | joint stop [ms] |",
        "|---|---|---|---|---|",
    ]
    for label, sz, nreg, status, secs, res in rows:
        a, b = res["slack_then_stiff"], res["stiff"]
        lines.append(f"| {label} | {sz[0]}, {sz[1]}, {sz[2]} | {nreg} ({status}, {secs:.1f}) | "
                     f"{a['final_torque_Nm']:.3f} / {b['final_torque_Nm']:.3f} | "
                     f"{a['joint_stop_s'] * 1e3:.1f} / {b['joint_stop_s'] * 1e3:.1f} |")
    out.write_text("\n".join(lines) + "\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
