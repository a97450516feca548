"""The frozen controller description: what design hands to rendering.

:func:`describe_controller` collects, after the design stages of :mod:`empc.build`, every
decision the generated C carries:

* per phase (:class:`PhaseDescription`): the design model's name and variant, the law's
  parameter :math:`\\theta = [\\hat x; u_{prev}; r]` (names, run-time references), the mpQP size,
  the point-location tree (float32 tables) and, with ``law_format = "q31"``, the quantised law
  (:class:`empc.explicit.FixedLaw`: Q31 formats :math:`E_j`, :math:`F_i`, coefficients and
  shifts) with its output error bound;
* the supervisor's switches (:class:`SwitchDescription`: source and target phase indices,
  guard conditions);
* the observer design and its quantised tables (:class:`empc.observer.FixedTables`: the
  Q-formats and Q31 operators), computed here once rather than while rendering;
* the runtime limits the build was checked against (:mod:`empc.runtime`).

:meth:`ControllerDescription.to_json` is ``build.json``; :func:`empc.codegen.controller.render_description`
formats the description into C.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from . import runtime
from .explicit.fixed import q31_float_bound

__all__ = ["PhaseDescription", "SwitchDescription", "ControllerDescription", "describe_controller"]


@dataclass(frozen=True)
class PhaseDescription:
    """One phase's law as the C carries it (see the module docstring)."""

    name: str
    model: str
    operator: str
    nx: int
    theta_names: tuple[str, ...]
    references: tuple[float, ...]
    mpqp_size: tuple[int, int, int]
    tree: Any
    fixed: Any
    law_format: str
    solver_warnings: tuple[str, ...]
    feasibility: Any = None  # empc.build.Feasibility: where in the box the QP is feasible

    @property
    def table_bytes(self) -> int:
        """Bytes of the law's tables in its format."""
        return self.tree.stats.bytes_q31 if self.fixed is not None else self.tree.stats.bytes_f32


@dataclass(frozen=True)
class SwitchDescription:
    """A supervisor switch: phase indices and the guard's conditions (all must hold)."""

    name: str
    source: int
    target: int
    source_name: str
    target_name: str
    conditions: tuple


@dataclass(frozen=True)
class ControllerDescription:
    """Everything the generated controller is made of (see the module docstring)."""

    empc_version: str
    name: str
    config_sha256: str
    Ts: float
    measured: tuple[str, ...]
    delay_samples: int
    inputs: tuple[str, ...]
    initial: int
    phases: tuple[PhaseDescription, ...]
    switches: tuple[SwitchDescription, ...]
    observer: Any
    observer_tables: Any
    limits: tuple[tuple[str, int], ...]

    @property
    def table_bytes_total(self) -> int:
        return sum(p.table_bytes for p in self.phases)

    def to_json(self, files) -> dict:
        """The ``build.json`` document (``files``: the names of the files written)."""
        return {
            "empc_version": self.empc_version, "name": self.name, "config_sha256": self.config_sha256,
            "Ts": self.Ts, "measured": list(self.measured), "delay_samples": self.delay_samples,
            "inputs": list(self.inputs), "initial_phase": self.phases[self.initial].name,
            "phases": [{
                "name": p.name, "model": p.model, "operator": p.operator,
                "theta": list(p.theta_names), "references": list(p.references),
                "mpqp_size": {"p": p.mpqp_size[0], "n": p.mpqp_size[1], "m": p.mpqp_size[2]},
                "regions": p.tree.stats.n_regions, "unique_laws": p.tree.stats.n_laws,
                "tree_depth": p.tree.stats.depth, "tree_nodes": p.tree.stats.n_nodes,
                "hyperplanes": p.tree.stats.n_planes, "table_bytes": p.table_bytes,
                "law_format": p.law_format,
                **({"q31_error_bound": [float(b) for b in q31_float_bound(p.fixed)]} if p.fixed is not None else {}),
                "worst_case_macs": p.tree.stats.macs, "solver_warnings": list(p.solver_warnings),
                **({"feasible_fraction": p.feasibility.to_json()} if p.feasibility is not None else {}),
            } for p in self.phases],
            "switches": [{"name": s.name, "from": s.source_name, "to": s.target_name,
                          "guard": [c.text for c in s.conditions]} for s in self.switches],
            "table_bytes_total": self.table_bytes_total,
            "files": sorted(files),
        }


def describe_controller(cfg, designs, trees, fixed, observer, feasibility=None) -> ControllerDescription:
    """The description of a designed controller (after stages 1–3 of :mod:`empc.build`).

    Quantises the observer (:func:`empc.observer.quantise_design`) and checks the phases
    against the runtime limits (``EMPC_CTL_MAX_X``, ``EMPC_CTL_MAX_U``,
    ``EMPC_CTL_MAX_THETA``); raises ``ValueError`` naming the phase and the limit.
    """
    from . import __version__
    from .codegen.controller import check_structure
    from .observer import quantise_design

    ctl = cfg.controller
    names = [d.spec.name for d in designs]
    fixed = fixed or (None,) * len(designs)
    nu = len(cfg.plant.input_names)
    check_structure([(d.spec.name, len(d.spec.state_names), len(d.spec.references)) for d in designs],
                    nu, len(ctl.switches))
    phases = []
    feasibility = feasibility or (None,) * len(designs)
    for d, t, f, fz in zip(designs, trees, fixed, feasibility):
        nx = len(d.spec.state_names)
        phases.append(PhaseDescription(d.spec.name, d.spec.model, d.spec.operator, nx,
                                       tuple(d.cmpc.theta_names), tuple(d.spec.references),
                                       tuple(int(v) for v in d.cmpc.sizes), t, f,
                                       ctl.law_format, tuple(d.warnings), fz))
    switches = tuple(SwitchDescription(s.name, names.index(s.source), names.index(s.target), s.source,
                                       s.target, tuple(s.conditions)) for s in ctl.switches)
    limits = tuple((k, runtime.DEFINES[k]) for k in ("EMPC_CTL_MAX_X", "EMPC_CTL_MAX_U", "EMPC_CTL_MAX_THETA",
                                                     "EMPC_OBS_MAX_DELAY"))
    return ControllerDescription(__version__, cfg.name, cfg.digest, cfg.Ts, tuple(cfg.sensor.outputs),
                                 int(round(cfg.sensor.delay / cfg.Ts)), tuple(cfg.plant.input_names),
                                 names.index(ctl.initial), tuple(phases), switches, observer,
                                 quantise_design(observer), limits)
