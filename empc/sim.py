"""Hybrid plant simulator with a sampled controller in the loop.

The plant is integrated with the exact ZOH transition of its current mode over a fixed
internal step ``h`` (5–25 µs). Within one controller sample the input is constant, so the
states at the ``n_s = T_s/h`` internal steps of the sample are

.. math::  x_{j} = \\Phi_h^{\\,j} x_0 + \\Big(\\sum_{i<j}\\Phi_h^{\\,i}\\Big)(\\Gamma_h u + \\gamma_h),
           \\qquad j = 1,\\dots,n_s,

computed at once from precomputed stacks. The guards of the current mode are evaluated on
all of them; the earliest internal step at which a transition's conditions all hold ends the
stretch, the reset is applied there and the rest of the sample continues in the new mode.
This is the same as checking the guards after every internal step, and exact for LTI modes.

At each sample instant :math:`t_k = k T_s` the controller receives a :class:`Sample`: the
sensor reading :math:`y(t_k - \\tau) + v_k` (delay ``τ``, white noise ``v_k``, optional
quantisation), the true state and mode (for full-state scenarios and logging), and returns
``u_k``. Controllers implement :class:`Controller`; the same loop drives the compiled C.
Runs are deterministic for a given seed.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from .hybrid import HybridPlant, LinearCondition
from .discretise import zoh

__all__ = ["Sensor", "Sample", "Controller", "Trajectory", "simulate", "ModeStacks"]


@dataclass(frozen=True)
class Sensor:
    """Sensor model: which outputs are measured, their delay, noise and quantisation.

    Parameters
    ----------
    outputs : tuple of str
        Names of the measured plant outputs, in the order the controller receives them.
    delay : float
        Transport delay of every measurement [s]; must be a whole number of internal steps.
    noise_std : tuple of float
        Standard deviation of additive white Gaussian noise per measured output.
    quantum : tuple of float
        Quantisation step per measured output (0 = none); applied after the noise.
    """

    outputs: tuple[str, ...]
    delay: float = 0.0
    noise_std: tuple[float, ...] = ()
    quantum: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        n = len(self.outputs)
        ns = tuple(float(s) for s in (self.noise_std or (0.0,) * n))
        q = tuple(float(s) for s in (self.quantum or (0.0,) * n))
        if len(ns) != n:
            raise ValueError(f"sensor.noise_std: {len(ns)} values for {n} outputs {self.outputs}")
        if len(q) != n:
            raise ValueError(f"sensor.quantum: {len(q)} values for {n} outputs {self.outputs}")
        for name, s in zip(self.outputs, ns):
            if not (np.isfinite(s) and s >= 0):
                raise ValueError(f"sensor.noise_std.{name}: must be finite and ≥ 0, got {s!r}")
        for name, s in zip(self.outputs, q):
            if not (np.isfinite(s) and s >= 0):
                raise ValueError(f"sensor.quantum.{name}: must be finite and ≥ 0, got {s!r}")
        if not (np.isfinite(self.delay) and self.delay >= 0):
            raise ValueError(f"sensor.delay: must be finite and ≥ 0, got {self.delay!r}")
        object.__setattr__(self, "noise_std", ns)
        object.__setattr__(self, "quantum", q)

    def noiseless(self) -> "Sensor":
        """The same sensor without noise (delay and quantisation kept)."""
        return Sensor(self.outputs, self.delay, (0.0,) * len(self.outputs), self.quantum)


@dataclass(frozen=True)
class Sample:
    """What a controller sees at sample ``k``.

    ``y`` is the sensor reading (delayed, noisy). ``x``, ``mode`` and ``events`` are the
    plant's true state, mode and event times, for full-state scenarios and for logging;
    a controller that claims to use measurements only must not read them.
    """

    k: int
    t: float
    y: np.ndarray
    x: np.ndarray
    mode: str
    events: Mapping[str, float]


@runtime_checkable
class Controller(Protocol):
    """A sampled controller: ``reset()`` once, then ``step(sample) -> u`` each sample.

    An optional attribute ``done`` (bool) ends the simulation early when it becomes true;
    an optional method ``info() -> dict[str, float]`` is logged every sample.
    """

    def reset(self) -> None: ...

    def step(self, sample: Sample) -> np.ndarray | float: ...


@dataclass(frozen=True)
class Trajectory:
    """A simulated run.

    Attributes
    ----------
    t : ndarray (N,)
        Internal-step times.
    x : ndarray (N, n_max)
        States (NaN-padded where a mode has fewer states).
    y : ndarray (N, ny)
        Noise-free plant outputs.
    u : ndarray (N, m)
        Input applied over the step ending at ``t`` (the first row: the first input).
    mode : ndarray (N,) of int
        Index into ``mode_names``.
    t_samples, u_samples, y_meas : ndarray
        Sample instants, controller outputs and sensor readings.
    events : dict
        Event name → list of times.
    flags : dict
        Monitor name → first time it held.
    info : dict
        Controller info logged per sample (name → array).
    """

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    u: np.ndarray
    mode: np.ndarray
    mode_names: tuple[str, ...]
    state_names: tuple[str, ...]
    output_names: tuple[str, ...]
    t_samples: np.ndarray
    u_samples: np.ndarray
    y_meas: np.ndarray
    measured: tuple[str, ...]
    events: Mapping[str, tuple[float, ...]]
    flags: Mapping[str, float]
    info: Mapping[str, np.ndarray] = field(default_factory=dict)

    def state(self, name: str) -> np.ndarray:
        """Time series of state ``name`` (fine grid)."""
        return self.x[:, self.state_names.index(name)]

    def output(self, name: str) -> np.ndarray:
        """Time series of output ``name`` (fine grid, noise-free)."""
        return self.y[:, self.output_names.index(name)]

    def first_event(self, name: str) -> float | None:
        """Time of the first occurrence of event ``name``, or ``None``."""
        times = self.events.get(name, ())
        return times[0] if times else None


class ModeStacks:
    """Precomputed ZOH stacks of every mode for one internal step ``h`` and ``n_s`` steps."""

    def __init__(self, plant: HybridPlant, h: float, n_s: int):
        self.P: dict[str, np.ndarray] = {}
        self.G: dict[str, np.ndarray] = {}
        self.g: dict[str, np.ndarray] = {}
        for mode in plant.modes:
            Phi, Gam, gam = zoh(mode.A, mode.B, h, mode.c)
            n = mode.n
            P = np.empty((n_s, n, n))
            G = np.empty((n_s, n, mode.m))
            g = np.empty((n_s, n))
            Pj, Gj, gj = np.eye(n), np.zeros((n, mode.m)), np.zeros(n)
            for j in range(n_s):
                Gj = Phi @ Gj + Gam
                gj = Phi @ gj + gam
                Pj = Phi @ Pj
                P[j], G[j], g[j] = Pj, Gj, gj
            self.P[mode.name], self.G[mode.name], self.g[mode.name] = P, G, g


def _whole(value: float, step: float, what: str) -> int:
    q = value / step
    k = int(round(q))
    if abs(q - k) > 1e-6 * max(1.0, abs(q)):
        raise ValueError(f"{what}: {value!r} s is not a whole number of {step!r} s steps")
    return k


def simulate(plant: HybridPlant, controller: Controller, t_final: float, Ts: float,
             sensor: Sensor, h: float = 5e-6, seed: int = 0,
             stacks: ModeStacks | None = None, stop_when_done: bool = True) -> Trajectory:
    """Simulate ``plant`` in closed loop with ``controller`` sampled at ``Ts``.

    Parameters
    ----------
    plant : HybridPlant
        The plant.
    controller : Controller
        Called at every sample instant ``k Ts`` with a :class:`Sample`.
    t_final : float
        Length of the run [s] (the run also ends when ``controller.done`` becomes true).
    Ts : float
        Controller sample time [s]; a whole number of internal steps ``h``.
    sensor : Sensor
        Measurement model.
    h : float
        Internal integration step [s].
    seed : int
        Seed of the noise generator.
    stacks : ModeStacks, optional
        Precomputed stacks (reuse across runs of the same plant, ``h`` and ``Ts``).
    stop_when_done : bool
        End the run as soon as ``controller.done`` is true (otherwise run to ``t_final``;
        the controller keeps being called).

    Returns
    -------
    Trajectory
    """
    for name, val in (("t_final", t_final), ("Ts", Ts), ("h", h)):
        if not (np.isfinite(val) and val > 0):
            raise ValueError(f"{name}: must be a positive finite number, got {val!r}")
    n_s = _whole(Ts, h, "Ts")
    if n_s < 1:
        raise ValueError(f"Ts: {Ts!r} is shorter than the internal step h={h!r}")
    d_fine = _whole(sensor.delay, h, "sensor.delay")
    n_samples = int(np.ceil(t_final / Ts - 1e-9))
    if stacks is None:
        stacks = ModeStacks(plant, h, n_s)
    out_idx = []
    for name in sensor.outputs:
        if name not in plant.output_names:
            raise ValueError(f"sensor.outputs: unknown output {name!r}; plant outputs: {plant.output_names}")
        out_idx.append(plant.output_names.index(name))
    out_idx = np.array(out_idx, dtype=int)
    noise_std = np.array(sensor.noise_std)
    quantum = np.array(sensor.quantum)
    rng = np.random.default_rng(seed)

    modes = {m.name: m for m in plant.modes}
    mode_index = {m.name: i for i, m in enumerate(plant.modes)}
    outgoing = {m.name: plant.outgoing(m.name) for m in plant.modes}
    monitors = {m.name: tuple(mon for mon in plant.monitors if m.name in mon.modes) for m in plant.modes}
    n_max = max(m.n for m in plant.modes)
    state_names = max((m.state_names for m in plant.modes), key=len)
    n_u = len(plant.input_names)

    N = n_samples * n_s + 1
    X = np.full((N, n_max), np.nan)
    U = np.zeros((N, n_u))
    M = np.zeros(N, dtype=np.int32)
    x = plant.x0.copy()
    mode = plant.initial_mode
    X[0, :x.size] = x
    M[0] = mode_index[mode]
    events: dict[str, list[float]] = {}
    last_event: dict[str, float] = {}
    flags: dict[str, float] = {}
    t_samples = np.arange(n_samples) * Ts
    u_samples = np.zeros((n_samples, n_u))
    y_meas = np.zeros((n_samples, out_idx.size))
    info: dict[str, list[float]] = {}
    u_prev = np.zeros(n_u)
    controller.reset()
    has_info = callable(getattr(controller, "info", None))
    end = N

    def true_output(idx: int) -> np.ndarray:
        q = plant.modes[M[idx]]
        xi = X[idx, :q.n]
        return q.C @ xi + q.D @ U[idx] + q.e

    for k in range(n_samples):
        base = k * n_s
        t_k = k * Ts
        # sensor: the reading taken at t_k is y(t_k - delay)
        y = true_output(max(base - d_fine, 0))[out_idx]
        if noise_std.any():
            y = y + noise_std * rng.standard_normal(out_idx.size)
        if quantum.any():
            qz = quantum > 0
            y[qz] = np.round(y[qz] / quantum[qz]) * quantum[qz]
        y_meas[k] = y
        sample = Sample(k, t_k, y, x.copy(), mode, dict(last_event))
        u = np.atleast_1d(np.asarray(controller.step(sample), dtype=float)).ravel()
        if u.shape != (n_u,) or not np.all(np.isfinite(u)):
            raise ValueError(f"controller returned {u!r} at t={t_k:.6g} s; expected {n_u} finite value(s)")
        u_samples[k] = u
        if has_info:
            for key, val in controller.info().items():
                info.setdefault(key, []).append(float(val))
        # integrate this sample, stretch by stretch
        offset = 0
        while offset < n_s:
            rem = n_s - offset
            q = modes[mode]
            P, G, g = stacks.P[mode][:rem], stacks.G[mode][:rem], stacks.g[mode][:rem]
            Xs = P @ x + G @ u + g
            first, chosen = rem, None
            tj = None
            for tr in outgoing[mode]:
                hold = np.ones(rem, dtype=bool)
                for c in tr.conditions:
                    if isinstance(c, LinearCondition):
                        hold &= c.holds(Xs, u)
                    else:
                        if tj is None:
                            tj = t_k + (offset + 1 + np.arange(rem)) * h
                        hold &= c.holds(tj, last_event)
                    if not hold.any():
                        break
                if hold.any():
                    j = int(np.argmax(hold))
                    if j < first:
                        first, chosen = j, tr
            stop = rem if chosen is None else first + 1
            rows = slice(base + offset + 1, base + offset + 1 + stop)
            X[rows, :q.n] = Xs[:stop]
            U[rows] = u
            M[rows] = mode_index[mode]
            for mon in monitors[mode]:
                if mon.name in flags:
                    continue
                hold = np.ones(stop, dtype=bool)
                for c in mon.conditions:
                    hold &= c.holds(Xs[:stop], u)
                if hold.any():
                    flags[mon.name] = t_k + (offset + 1 + int(np.argmax(hold))) * h
            if chosen is None:
                x = Xs[-1]
                break
            x = chosen.R @ Xs[first] + chosen.r
            mode = chosen.target
            t_sw = t_k + (offset + first + 1) * h
            idx = base + offset + first + 1
            X[idx] = np.nan
            X[idx, :x.size] = x
            M[idx] = mode_index[mode]
            if chosen.event:
                events.setdefault(chosen.event, []).append(t_sw)
                last_event[chosen.event] = t_sw
            offset += first + 1
        u_prev = u
        if stop_when_done and getattr(controller, "done", False):
            end = (k + 1) * n_s + 1
            n_samples = k + 1
            break
    del u_prev
    U[0] = u_samples[0] if n_samples else 0.0
    t = np.arange(end) * h
    X, U, M = X[:end], U[:end], M[:end]
    Y = np.empty((end, len(plant.output_names)))
    for i, q in enumerate(plant.modes):
        sel = M == i
        if sel.any():
            Y[sel] = X[sel, :q.n] @ q.C.T + U[sel] @ q.D.T + q.e
    return Trajectory(
        t=t, x=X, y=Y, u=U, mode=M, mode_names=plant.mode_names, state_names=tuple(state_names),
        output_names=plant.output_names, t_samples=t_samples[:n_samples],
        u_samples=u_samples[:n_samples], y_meas=y_meas[:n_samples], measured=tuple(sensor.outputs),
        events={k: tuple(v) for k, v in events.items()}, flags=flags,
        info={k: np.array(v) for k, v in info.items()})

