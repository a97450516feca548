"""Plots of simulated runs (matplotlib, non-interactive backend)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ...sim import Trajectory

__all__ = ["plot_nutrunner_run"]


def plot_nutrunner_run(tr: Trajectory, path: str | Path, title: str = "", N: float = 55.0) -> Path:
    """Write a PNG of torque, tool speed, current and tool-body angle against time.

    Parameters
    ----------
    tr : Trajectory
        A nutrunner run.
    path : str or Path
        Output PNG file; its folder must exist.
    title : str
        Figure title.
    N : float
        Gear ratio, to show the tool (spindle) speed in rpm.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    t_ms = tr.t * 1e3
    fig, ax = plt.subplots(4, 1, sharex=True, figsize=(8, 9), constrained_layout=True)
    ax[0].plot(t_ms, tr.output("T_t"), lw=1.0, label="transmission torque $T_t$")
    ax[0].set_ylabel("torque [Nm]")
    ax[1].plot(t_ms, tr.state("omega") / N * 60 / (2 * np.pi), lw=1.0, label="tool speed ω/N")
    ax[1].set_ylabel("tool speed [rpm]")
    ax[2].plot(t_ms, tr.state("i"), lw=1.0, label="current i")
    ax[2].step(tr.t_samples * 1e3, tr.u_samples[:, 0], where="post", lw=0.6, alpha=0.7, label="$i_{ref}$")
    ax[2].set_ylabel("current [A]")
    ax[3].plot(t_ms, tr.state("psi"), lw=1.0, label="tool-body angle ψ")
    ax[3].axhline(0.1, color="k", ls=":", lw=0.8)
    ax[3].axhline(-0.1, color="k", ls=":", lw=0.8)
    ax[3].set_ylabel("ψ [rad]")
    ax[3].set_xlabel("time [ms]")
    for name, style in (("snug", "--"), ("stick", ":")):
        for te in tr.events.get(name, ()):
            for a in ax:
                a.axvline(te * 1e3, color="gray", ls=style, lw=0.7)
    for a in ax:
        a.grid(True, alpha=0.3)
        a.legend(loc="best", fontsize=8)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
