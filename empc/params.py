"""Parameter tables: every physical value with its unit, its source tag and a note.

A :class:`ParameterTable` is an immutable mapping ``name -> Parameter``. Models read
their numbers only from such a table, so a user's override (from a config file) and the
documentation of where a value came from live in one place.

Source tags (of the reference model's thesis; ``user`` for a config's own constants):

* ``T`` stated in the thesis in readable form;
* ``D`` decoded from garbled thesis text;
* ``R`` reconstructed from the surviving text plus physics;
* ``A`` an assumption, not in the thesis.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, replace

__all__ = ["Parameter", "ParameterTable"]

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
