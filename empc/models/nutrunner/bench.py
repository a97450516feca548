"""The nutrunner's bench scenarios: closed-loop runs recorded for ``empc bench``.

:meth:`NutrunnerModel.bench_scenarios <empc.models.nutrunner.model.NutrunnerModel.bench_scenarios>`
calls :func:`record_scenarios`; :mod:`empc.bench` reaches it only through the plant model.
"""

from __future__ import annotations

import numpy as np

from ...bench.recording import Recorder, Recording
from ...bench.tools import BenchError

__all__ = ["scenario_list", "record_scenarios"]


def scenario_list(cfg, quick: bool):
    """``(name, description, params, operator, sensor, seed, t_final)`` of the recorded runs."""
    t_final = 0.09 if quick else 0.2
    seeds = (1,) if quick else (1, 2, 3, 4)
    out = [("nominal", "slack then stiff operator, delayed readings without noise", cfg.params,
            "slack_then_stiff", cfg.sensor.noiseless(), 0, t_final)]
    out += [(f"noisy_seed{s}", f"slack then stiff operator, config sensor noise, seed {s}", cfg.params,
             "slack_then_stiff", cfg.sensor, s, t_final) for s in seeds]
    out.append(("soft_joint_kj11", "soft joint k_j = 11 Nm/rad, noisy readings",
                cfg.params.with_values({"k_j": 11.0}, field="bench soft joint"),
                "slack_then_stiff", cfg.sensor, 7, t_final))
    out.append(("stiff_operator", "stiff operator from the start, noisy readings", cfg.params,
                "stiff", cfg.sensor, 8, t_final))
    return out


def record_scenarios(cfg, res, ctl, quick: bool = False) -> list[Recording]:
    """Run the compiled controller ``ctl`` in closed loop on each bench scenario."""
    from ...sim import simulate

    from . import plant as nr

    p_of_phase = [len(d.cmpc.theta_names) for d in res.designs]
    out = []

    def run(name, desc, params, operator, sensor, seed, t_final, corrupt=None):
        rec = Recorder(ctl, p_of_phase, corrupt)
        tr = simulate(nr.build_plant(params, operator), rec, t_final, cfg.Ts, sensor, h=cfg.h, seed=seed)
        y, u, ph, law, st, th = (np.array(c) for c in zip(*rec.rows))
        clean = np.ones(y.shape[0], bool)
        clean[[k for k in rec.corrupt if k < y.shape[0]]] = False
        if y.shape != tr.y_meas.shape or not np.allclose(y[clean], tr.y_meas[clean], rtol=1e-6, atol=1e-5):
            raise BenchError(f"scenario {name}: recorded readings differ from Trajectory.y_meas")
        out.append(Recording(name, desc, y.astype(np.float32), u.astype(np.float32), ph.astype(int),
                             law.astype(int), st.astype(int), th.astype(np.float32)))

    for sc in scenario_list(cfg, quick):
        run(*sc)
    # bad readings: at every sample where the nominal run switched phase, and every 20th sample,
    # one channel (rotating) reads NaN, +Inf, -Inf or a huge finite value (rotating); the
    # nominal run is deterministic (no noise), so the switches are where they were
    nom = out[0]
    name, desc, params, operator, sensor, seed, t_final = scenario_list(cfg, quick)[0]
    switches = [int(k) for k in np.flatnonzero(np.diff(nom.phase) != 0) + 1]
    ks = sorted(set(switches) | set(range(5, nom.y.shape[0], 20)))
    bad = (np.nan, np.inf, -np.inf, 1e30)
    ny = nom.y.shape[1]
    corrupt = {}
    for i, k in enumerate(ks):
        y = nom.y[k].astype(float).copy()
        y[(k + i) % ny] = bad[i % len(bad)]
        corrupt[k] = y
    run("bad_readings", f"nominal, one reading NaN/±Inf/1e30 at the {len(switches)} phase switches and every "
        "20th sample", params, operator, sensor, seed, t_final, corrupt)
    return out


