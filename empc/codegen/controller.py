"""Render a whole hybrid controller: one law per phase, the observer, the supervisor, the glue.

Output files for a controller ``ctl`` with phases ``a``, ``b``:

* ``ctl.h``/``ctl.c`` — the API (``ctl_init``, ``ctl_step`` over the caller-owned
  ``ctl_state_t``), the supervisor tables and the binding of the observer and the laws
  (``controller.{h,c}.j2``);
* ``ctl_a_law.{h,c}``, ``ctl_b_law.{h,c}`` — each phase's explicit law (:mod:`.law`);
* ``ctl_obs.{h,c}`` — the per-phase observer (:mod:`.observer`);
* the ``c_runtime`` files, copied verbatim, and ``CMakeSources.txt`` (the C sources, for
  ``CMakeLists.txt``).

The supervisor's switch ``i`` is the observer's reset ``i`` and phase ``j`` its mode ``j``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..explicit.tree import LawTree
from ..hybrid import LinearCondition
from ..observer import ObserverDesign
from ..runtime import CTL_MAX_THETA, CTL_MAX_U, CTL_MAX_X, runtime_cdef
from ..toolchain import header_cdef
from .law import render_law
from .observer import observer_cdef, render_observer
from .render import banner, c_float32, c_ident, environment, runtime_sources

__all__ = ["ControllerPhase", "ControllerSwitch", "check_structure", "render_controller", "render_description",
           "controller_cdef", "RUNTIME_FILES", "OP_CODES"]

RUNTIME_FILES = ("empc_types.h", "empc_fixed.h", "empc_fixed.c", "empc_law.h", "empc_law.c",
                 "empc_observer.h", "empc_obs_layout.h", "empc_obs_kernels.h", "empc_obs_f32.h", "empc_obs_q31.c",
                 "empc_obs_f32.c", "empc_supervisor.h", "empc_supervisor.c",
                 "empc_controller.h", "empc_controller.c")
#: Comparison operators as coded in ``empc_supervisor.h``.
OP_CODES = {">=": 0, "<=": 1, ">": 2, "<": 3}


@dataclass(frozen=True)
class ControllerPhase:
    """A phase as the renderer needs it: its name, states, references and law tree."""

    name: str
    nx: int
    references: tuple[float, ...]
    tree: LawTree
    fixed: object = None  # empc.explicit.FixedLaw: render and use the Q31 tables


@dataclass(frozen=True)
class ControllerSwitch:
    """A supervisor switch (indices into the phase list)."""

    name: str
    source: int
    target: int
    conditions: tuple


def check_structure(phases: Sequence[tuple[str, int, int]], nu: int, n_switches: int) -> None:
    """Refuse a controller the runtime cannot hold, from its sizes alone (before any solve).

    ``phases`` is ``(name, n_x, n_ref)`` per phase. A phase needs
    :math:`n_x \\le` ``EMPC_CTL_MAX_X`` and :math:`n_x + n_u + n_{ref} \\le`
    ``EMPC_CTL_MAX_THETA``; :math:`n_u \\le` ``EMPC_CTL_MAX_U``; a controller of more than
    one phase needs a switch (without one, every phase but the initial is unreachable); a
    single-phase controller may have none. ``ValueError`` naming the field otherwise.
    """
    for pname, nx, nref in phases:
        if nx > CTL_MAX_X or nx + nu + nref > CTL_MAX_THETA:
            raise ValueError(f"phase {pname!r}: {nx} states and {nref} references exceed "
                             f"the runtime limits (EMPC_CTL_MAX_X = {CTL_MAX_X}, "
                             f"EMPC_CTL_MAX_THETA = {CTL_MAX_THETA})")
    if nu > CTL_MAX_U:
        raise ValueError(f"inputs: {nu} exceed EMPC_CTL_MAX_U = {CTL_MAX_U}")
    if n_switches == 0 and len(phases) != 1:
        raise ValueError(f"controller.switches: {len(phases)} phases and no switch; only a single-phase "
                         f"controller may have none")


def _context(name, phases, switches, observer, Ts, y_names, u_names, initial):
    nu = len(u_names)
    check_structure([(p.name, p.nx, len(p.references)) for p in phases], nu, len(switches))
    conds, weights, sw = [], [], []
    for s in switches:
        first = len(conds)
        n_s = phases[s.source].nx + nu
        for c in s.conditions:
            if isinstance(c, LinearCondition):
                w = np.concatenate([c.wx, c.wu])
                if w.size != n_s:
                    raise ValueError(f"switch {s.name!r}: condition {c.text!r} has {w.size} weights, phase needs {n_s}")
                # the span of nonzero weights (the runtime leaves the zero products out)
                nz = np.flatnonzero(w)
                lo, n = (int(nz[0]), int(nz[-1] - nz[0] + 1)) if nz.size else (0, 0)
                conds.append(dict(kind=0, op=OP_CODES[c.op], first=lo, n=n, offset=len(weights),
                                  rhs=c_float32(c.rhs), text=c.text))
                weights.extend(c_float32(x) for x in w[lo:lo + n])
            else:
                if c.event != "phase":
                    raise ValueError(f"switch {s.name!r}: timer on {c.event!r}; the controller has time_in_phase only")
                conds.append(dict(kind=1, op=OP_CODES[c.op], first=0, n=0, offset=0, rhs=c_float32(c.duration / Ts),
                                  text=c.text))
        if len(conds) - first > 255 or len(weights) > 65535:
            raise ValueError(f"switch {s.name!r}: too many conditions for the supervisor tables")
        sw.append(dict(name=s.name, source=s.source, target=s.target, first=first, n_cond=len(conds) - first))
    if not weights:
        weights = ["0.0f"]
    ph = []
    for p in phases:
        st = p.tree.stats
        d = dict(name=p.name, law_name=f"{name}_{p.name}", nx=p.nx,
                 refs=[c_float32(r) for r in p.references], n_regions=st.n_regions,
                 n_laws=st.n_laws, depth=st.depth, q31=p.fixed is not None, p=st.p)
        if p.fixed is not None:
            d["theta_scale"] = [c_float32(2.0 ** (31 - int(e))) for e in p.fixed.theta_exp]
            d["u_unscale"] = [c_float32(2.0 ** (int(e) - 31)) for e in p.fixed.u_exp]
        ph.append(d)
    u_safe = phases[initial].tree.u_safe
    inputs = dict(name=name, switches=sw, conditions=conds, weights=weights, phases=ph,
                  obs=observer.name, Ts=Ts, y=list(y_names), u=list(u_names), initial=initial)
    return dict(banner=banner(inputs), name=name, NAME=name.upper(), obs_name=observer.name,
                phases=ph, switches=sw, conditions=conds, weights=weights,
                nu=nu, ny=len(y_names), y_names=list(y_names), u_names=list(u_names), initial=initial,
                Ts_us=f"{Ts * 1e6:g}", delay=int(observer.d),
                u_safe=[c_float32(v) for v in np.ravel(u_safe)])


def render_controller(name: str, phases: Sequence[ControllerPhase], switches: Sequence[ControllerSwitch],
                      observer: ObserverDesign, Ts: float, y_names, u_names, initial: int = 0,
                      observer_tables=None) -> dict[str, str]:
    """Render every file of the controller folder; returns ``{file name: text}``.

    ``observer_tables`` are the observer's quantised tables (:class:`empc.observer.FixedTables`;
    ``None``: quantised here). Deterministic: the same inputs give byte-identical files.
    """
    c_ident(name, "name")
    files: dict[str, str] = {}
    for p in phases:
        c_ident(p.name, "phase name")
        if p.fixed is not None:
            files.update(render_law(p.tree, f"{name}_{p.name}", formats=("q31",), fixed=p.fixed,
                                    with_runtime=False))
        else:
            files.update(render_law(p.tree, f"{name}_{p.name}", with_runtime=False))
    files.update(render_observer(observer, observer_tables, with_runtime=False))
    ctx = _context(name, phases, switches, observer, Ts, y_names, u_names, initial)
    env = environment()
    files[f"{name}.h"] = env.get_template("controller.h.j2").render(**ctx)
    files[f"{name}.c"] = env.get_template("controller.c.j2").render(**ctx)
    files.update(runtime_sources(RUNTIME_FILES))
    sources = sorted(f for f in files if f.endswith(".c"))
    files["CMakeSources.txt"] = "\n".join(sources) + "\n"
    return files


def render_description(desc) -> dict[str, str]:
    """Render a :class:`empc.description.ControllerDescription` (the frozen output of design)."""
    phases = [ControllerPhase(p.name, p.nx, p.references, p.tree, p.fixed) for p in desc.phases]
    switches = [ControllerSwitch(s.name, s.source, s.target, s.conditions) for s in desc.switches]
    return render_controller(desc.name, phases, switches, desc.observer, desc.Ts, desc.measured,
                             desc.inputs, desc.initial, desc.observer_tables)


def controller_cdef(name: str, phases, switches, observer, Ts, y_names, u_names, initial: int = 0) -> str:
    """cffi ``cdef`` text of the controller API: the observer's (:func:`.observer.observer_cdef`),
    the runtime's ``empc_ctl_hdr_t`` (cut from ``empc_controller.h``) and the generated header's
    own declarations (:func:`empc.toolchain.header_cdef`)."""
    ctx = _context(name, phases, switches, observer, Ts, y_names, u_names, initial)
    text = environment().get_template("controller.h.j2").render(**ctx)
    return (observer_cdef(observer) + runtime_cdef(types=("empc_ctl_hdr_t",), typedefs=False)
            + header_cdef(text))
