"""Parameter tables: every physical value with its unit, its source tag and a note.

A :class:`ParameterTable` is an immutable mapping ``name -> Parameter``. Models read
their numbers only from such a table, so a user's override (from a config file) and the
documentation of where a value came from live in one place.

Source tags (see the nutrunner model document):

* ``T`` stated in the thesis in readable form;
* ``D`` decoded from garbled thesis text;
* ``R`` reconstructed from the surviving text plus physics;
* ``A`` an assumption, not in the thesis.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, replace

__all__ = ["Parameter", "ParameterTable", "NUTRUNNER_PARAMETERS"]

_TAGS = frozenset({"T", "D", "R", "A", "T/D", "user"})


@dataclass(frozen=True)
class Parameter:
    """One named physical value.

    Parameters
    ----------
    name : str
        Identifier used in code and in config files.
    value : float
        The value in SI units (``unit``).
    unit : str
        SI unit string, e.g. ``"Nm/rad"``.
    tag : str
        Source tag: ``T``, ``D``, ``R``, ``A``, ``T/D`` or ``user`` (overridden by a config).
    note : str
        Where the value comes from or what it means.
    """

    name: str
    value: float
    unit: str
    tag: str
    note: str = ""

    def __post_init__(self) -> None:
        if not isinstance(self.value, (int, float)) or isinstance(self.value, bool):
            raise ValueError(f"parameter {self.name!r}: value must be a number, got {self.value!r}")
        if not math.isfinite(self.value):
            raise ValueError(f"parameter {self.name!r}: value must be finite, got {self.value!r}")
        if self.tag not in _TAGS:
            raise ValueError(f"parameter {self.name!r}: unknown tag {self.tag!r}")
        object.__setattr__(self, "value", float(self.value))


class ParameterTable(Mapping[str, Parameter]):
    """Immutable ordered table of :class:`Parameter` objects.

    ``table["k_j"]`` gives the :class:`Parameter`; ``table.v.k_j`` or ``table.value("k_j")``
    gives its float value.
    """

    def __init__(self, params: tuple[Parameter, ...] | list[Parameter]):
        names = [p.name for p in params]
        dup = {n for n in names if names.count(n) > 1}
        if dup:
            raise ValueError(f"duplicate parameter names: {sorted(dup)}")
        self._params = {p.name: p for p in params}

    def __getitem__(self, name: str) -> Parameter:
        try:
            return self._params[name]
        except KeyError:
            raise KeyError(f"unknown parameter {name!r}; known: {', '.join(self._params)}") from None

    def __iter__(self) -> Iterator[str]:
        return iter(self._params)

    def __len__(self) -> int:
        return len(self._params)

    def __hash__(self) -> int:
        return hash(tuple((p.name, p.value) for p in self._params.values()))

    def value(self, name: str) -> float:
        """Return the float value of parameter ``name``."""
        return self[name].value

    @property
    def v(self) -> "_Values":
        """Attribute access to values: ``table.v.k_j``."""
        return _Values(self)

    def with_values(self, overrides: Mapping[str, float], tag: str = "user",
                    field: str = "parameters") -> "ParameterTable":
        """Return a copy with some values replaced.

        Parameters
        ----------
        overrides : mapping
            ``name -> new value``. Unknown names raise ``ValueError`` naming the field.
        tag : str
            Tag given to the replaced values.
        field : str
            Name of the config field, for error messages.
        """
        out = dict(self._params)
        for name, val in overrides.items():
            if name not in out:
                raise ValueError(
                    f"{field}.{name}: unknown parameter {name!r}; known: {', '.join(self._params)}")
            if isinstance(val, bool) or not isinstance(val, (int, float)) or not math.isfinite(val):
                raise ValueError(f"{field}.{name}: must be a finite number, got {val!r}")
            out[name] = replace(out[name], value=float(val), tag=tag)
        return ParameterTable(tuple(out.values()))

    def to_markdown(self) -> str:
        """Render the table as Markdown (name, value, unit, tag, note)."""
        lines = ["| name | value | unit | tag | note |", "|---|---|---|---|---|"]
        for p in self._params.values():
            lines.append(f"| `{p.name}` | {p.value:.6g} | {p.unit} | [{p.tag}] | {p.note} |")
        return "\n".join(lines)


class _Values:
    __slots__ = ("_t",)

    def __init__(self, table: ParameterTable):
        self._t = table

    def __getattr__(self, name: str) -> float:
        return self._t.value(name)


def _p(name: str, value: float, unit: str, tag: str, note: str) -> Parameter:
    return Parameter(name, value, unit, tag, note)


#: The nutrunner (Atlas Copco ETV ST61-50 class) parameter table, nominal values.
NUTRUNNER_PARAMETERS = ParameterTable((
    # drive and motor
    _p("i_max", 80.0, "A", "T", "drive current range ±i_max; also the clamp on i_ref"),
    _p("beta", 2 * math.pi * 1000.0, "rad/s", "A", "closed current-loop bandwidth, di/dt = β(i_ref − i)"),
    _p("k_m", 0.0125, "Nm/A", "A", "motor torque constant: 80 A ↔ 1 Nm ↔ 55 Nm at the spindle"),
    _p("J_m", 3.0e-6, "kg m^2", "A", "equivalent motor-shaft inertia (rotor + referred gears)"),
    _p("c_m", 5.0e-5, "Nm s/rad", "D", "motor + transmission viscous friction, motor shaft"),
    # transmission
    _p("N", 55.0, "-", "T", "total gear ratio"),
    _p("k_t", 739.0, "Nm/rad", "T/D", "transmission stiffness, spindle side (39.9 Nm / 0.054 rad)"),
    _p("c_t", 3.0, "Nm s/rad", "D", "transmission damping, spindle side"),
    # joint
    _p("J_j", 5.0e-6, "kg m^2", "A", "bolt + socket inertia"),
    _p("c_j", 0.01, "Nm s/rad", "A", "thread friction (viscous)"),
    _p("k_j", 60.0, "Nm/rad", "T", "joint stiffness after snug (MPC scenario: 60; soft joint: 11)"),
    _p("theta_snug", 2 * math.pi, "rad", "D", "joint angle from engagement to snug"),
    _p("a_loosen", 0.75, "-", "T", "no-loosening factor: model valid while T_t > −a k_j θ_f"),
    # operator and tool body
    _p("J_tool", 0.10, "kg m^2", "A", "tool body inertia about the spindle axis"),
    _p("J_cable", 0.07, "kg m^2", "D", "cable inertia"),
    _p("J_operator", 0.032, "kg m^2", "D", "operator inertia (variant B: m_o l_o^2 = 0.306)"),
    _p("l_o", 0.35, "m", "A", "lever of the rear hand from the spindle (0.1 rad ≙ 3.5 cm)"),
    _p("k_o_slack", 140.0, "N/m", "D", "operator arm stiffness, slack"),
    _p("k_o_stiff", 1900.0, "N/m", "D", "operator arm stiffness, stiff (after the reaction time)"),
    _p("c_o", 25.0, "N s/m", "D", "operator arm damping (slack and stiff)"),
    _p("t_react", 0.120, "s", "T", "operator reaction time; slack → stiff at t_snug + t_react"),
    # limits
    _p("psi_max", 0.1, "rad", "T/D", "tool-body angle limit ±0.1 rad ≙ 3.5 cm at the hand"),
    _p("omega_max", 6000.0, "rad/s", "D", "motor speed limit ±6000 rad/s"),
    # sensors and sampling
    _p("Ts", 0.25e-3, "s", "T", "controller sample time (4 kHz)"),
    _p("delay", 1.0e-3, "s", "T", "measurement delay (4 samples)"),
    _p("encoder_counts", 8000.0, "counts/rev", "T", "motor encoder resolution"),
    _p("sigma_i", 0.5, "A", "A", "current measurement noise std"),
    _p("sigma_omega", 2.0, "rad/s", "A", "motor speed measurement noise std"),
    _p("sigma_T", 0.2, "Nm", "A", "torque transducer noise std"),
    _p("sigma_psiddot", 2.0, "rad/s^2", "A", "handle angular acceleration noise std"),
    # scenario
    _p("T_target", 50.0, "Nm", "T", "target torque"),
    _p("tool_speed_rpm", 1000.0, "rpm", "T", "rundown tool speed of the MPC demonstration"),
))
