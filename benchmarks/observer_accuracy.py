"""Observer accuracy on simulated nutrunner runs (1 ms delay, noise): the figures of docs/observer.md.

Usage::

    python benchmarks/observer_accuracy.py            # 4 runs x 2.5 s (10 000 samples each)
    python benchmarks/observer_accuracy.py --t-final 0.5 --runs 2 --no-c

For every run it reports, per observer mode,

1. the RMS error of the float64 observer against the true plant state (physical quantities:
   ``[i, φ_enc, ω, θ, θ̇, ψ, ψ̇]``; the first 5 samples after a switch are left out), and the
   RMS error of the delayed filter's own estimate (no delay compensation) for comparison;
2. fixed point (compiled C if a compiler is found, else the bit-exact Python model) against
   the float64 observer: max |error| against the analytic bound, and the SNR per state;
3. float32 C against float64: SNR per state.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from empc.observer.analysis import error_bound  # noqa: E402
from empc.observer.fixed import FixedObserver  # noqa: E402
from empc.models.nutrunner.observer import nutrunner_observer  # noqa: E402
from empc.observer.reference import FloatObserver  # noqa: E402
from empc.models.nutrunner.observer_scenario import replay, run_nutrunner  # noqa: E402

RUNS = (
    ("script, slack→stiff", dict(seed=11)),
    ("script, stiff operator, early brake", dict(seed=12, theta_brake=0.30, operator="stiff")),
    ("script, 4500 rad/s, late brake", dict(seed=14, theta_brake=0.50, omega_ref=4500.0, K_hold=0.05)),
    ("two-step baseline (empc.baselines.TwoStep), 655 rpm", dict(seed=13, drive="twostep")),
    ("two-step baseline, 300 rpm: stop, unstick, stop", dict(seed=13, drive="twostep", rpm1=300.0)),
)
PHYS = ("i", "φ", "ω", "θ", "θ̇", "ψ", "ψ̇")


def lagged_error(design, rec):
    """Physical error of the delayed filter's estimate x̂_{k-d|k-d} taken as the current state."""
    obs = FloatObserver(design, np.float64, rec.initial_mode)
    out = np.full((len(rec.y), 7), np.nan)
    for k in range(len(rec.y)):
        x = obs.step(rec.y[k])
        same = obs.mode_delayed == obs.mode and not rec.resets[k]
        xc = obs.xc
        if same and rec.mode[k][0] in "RT":
            out[k] = xc - rec.x_true[k]
        for r in rec.resets[k]:
            x = obs.reset(r, x)
        obs.input(rec.u[k])
    return out


def snr(ref: np.ndarray, est: np.ndarray) -> float:
    e = est - ref
    return float(10 * np.log10(np.sum(ref ** 2) / max(np.sum(e ** 2), 1e-300)))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--t-final", type=float, default=2.5)
    ap.add_argument("--runs", type=int, default=len(RUNS))
    ap.add_argument("--no-c", action="store_true", help="use the Python fixed/float32 models only")
    args = ap.parse_args(argv)
    design = nutrunner_observer()
    clib = None
    if not args.no_c:
        from empc.cosim import CObserver, build_c_observer
        from empc.toolchain import CompilerNotFound
        try:
            clib = build_c_observer(design, tempfile.mkdtemp(prefix="empc_obs_bench_"))
        except CompilerNotFound as exc:
            print(f"(no compiler: {exc}; using the Python models)")
    print(f"# Observer accuracy ({args.t_final} s per run, Ts = {design.Ts * 1e3} ms, delay {design.d} samples)\n")
    worst_ratio: dict[str, float] = {}
    for title, kw in RUNS[:args.runs]:
        t0 = time.perf_counter()
        rec = run_nutrunner(design, t_final=args.t_final, **kw)
        rec = dataclasses.replace(rec, y=rec.y.astype(np.float32).astype(np.float64))
        x64, _ = replay(FloatObserver(design, np.float64, rec.initial_mode), rec)
        fx = FixedObserver(design, None, rec.initial_mode)
        if clib is not None:
            X, st = replay(CObserver(clib, "q31", rec.initial_mode), rec, convert_u=fx.u_to_q31)
            x32, _ = replay(CObserver(clib, "f32", rec.initial_mode), rec)
            src = "C"
        else:
            X, st = replay(fx, rec, convert_u=fx.u_to_q31)
            x32, _ = replay(FloatObserver(design, np.float32, rec.initial_mode), rec)
            src = "Python model"
        lag = lagged_error(design, rec)
        # the bound for runs with as many mode switches as this one
        n_sw = sum(len(r) for r in rec.resets)
        eb = error_bound(design, max_switches=n_sw)
        modes = np.array([design.mode_index(m) for m in rec.mode])
        keep = np.ones(len(modes), bool)
        for k, r in enumerate(rec.resets):
            if r:
                keep[k:k + 5] = False
        print(f"## {title} — {len(rec.y)} samples, {time.perf_counter() - t0:.1f} s, "
              f"switches: {', '.join(f'{r}@{k}' for k, rr in enumerate(rec.resets) for r in rr)}\n")
        print("RMS error of the float64 observer against the true state (physical units):\n")
        print("| mode | samples | " + " | ".join(PHYS) + " |")
        print("|---|---|" + "---|" * 7)
        for q in sorted(set(modes.tolist())):
            sel = (modes == q) & keep
            e = rec.phys_err[sel]
            cells = [("—" if not np.isfinite(e[:, j]).any() else f"{np.sqrt(np.nanmean(e[:, j] ** 2)):.3g}")
                     for j in range(7)]
            print(f"| {design.modes[q].name} | {sel.sum()} | " + " | ".join(cells) + " |")
        lsel = np.isfinite(lag[:, 2]) & keep
        if lsel.any():
            cells = [f"{np.sqrt(np.mean(lag[lsel, j] ** 2)):.3g}" for j in range(7)]
            print("| R/T, no delay compensation (x̂ₖ₋ₐ|ₖ₋ₐ) | " + f"{lsel.sum()} | " + " | ".join(cells) + " |")
        print(f"\nFixed point ({src}) and float32 ({src}) against float64; saturation flags: "
              f"{sum(1 for s in st if s & 1)}; bound for runs with ≤ {n_sw} switches\n")
        print("| mode | state | max abs err q31 | bound | ratio | SNR q31 [dB] | SNR f32 [dB] |")
        print("|---|---|---|---|---|---|---|")
        for q in sorted(set(modes.tolist())):
            sel = modes == q
            md = design.modes[q]
            xf = fx.estimate(X[sel, :md.n], q)
            for j, name in enumerate(md.state_names):
                ref = x64[sel, j]
                err = float(np.max(np.abs(xf[:, j] - ref)))
                b = float(eb.current[q][j])
                worst_ratio[md.name] = max(worst_ratio.get(md.name, 0.0), err / b)
                print(f"| {md.name} | {name} | {err:.3g} | {b:.3g} | {err / b:.2g} | "
                      f"{snr(ref, xf[:, j]):.0f} | {snr(ref, x32[sel, j]):.0f} |")
        print()
    print("Worst observed / bound per mode: " + ", ".join(f"{k} {v:.2g}" for k, v in worst_ratio.items()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
