"""Validation helpers shared by the config readers: one error type, one way to read each value.

Every reader raises :class:`ConfigError` with a message that names the field and the value.
Guards and resets are text (:mod:`empc.expr`): :func:`parse_guard` turns inequalities linear in
states, outputs and inputs (or timers) into conditions, :func:`parse_affine_map` turns per-target
affine expressions into :math:`x^+ = R x + r`.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from typing import Any

import numpy as np

from .expr import parse_affine, parse_inequality
from .hybrid import LinearCondition, TimerCondition

__all__ = ["ConfigError", "parse_guard", "parse_affine_map", "table", "keys", "number", "positive",
           "names", "matrix", "vector"]


class ConfigError(ValueError):
    """A config file is invalid; the message names the field and the value."""


# --------------------------------------------------------------------------- helpers

def _table(value: Any, where: str) -> dict:
    if not isinstance(value, dict):
        raise ConfigError(f"{where}: must be a table, got {value!r}")
    return value


def _keys(table: Mapping, where: str, required: set[str] = frozenset(), optional: set[str] = frozenset()) -> None:
    prefix = f"{where}." if where else ""
    for key in table:
        if key not in required and key not in optional:
            allowed = ", ".join(sorted(set(required) | set(optional)))
            raise ConfigError(f"{prefix}{key}: unknown key; allowed here: {allowed}")
    for key in required:
        if key not in table:
            raise ConfigError(f"{prefix}{key}: missing (required)")


def _number(value: Any, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"{where}: must be a number, got {value!r}")
    if not math.isfinite(value):
        raise ConfigError(f"{where}: must be finite, got {value!r}")
    return float(value)


def _positive(value: Any, where: str) -> float:
    if value is None:
        raise ConfigError(f"{where}: missing (required for this model)")
    v = _number(value, where)
    if v <= 0:
        raise ConfigError(f"{where}: must be > 0, got {value!r}")
    return v


def _names(value: Any, where: str) -> tuple[str, ...]:
    if not isinstance(value, list) or not value or not all(isinstance(v, str) for v in value):
        raise ConfigError(f"{where}: must be a non-empty list of names, got {value!r}")
    for v in value:
        if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", v):
            raise ConfigError(f"{where}: {v!r} is not a valid signal name")
    if len(set(value)) != len(value):
        raise ConfigError(f"{where}: duplicate names in {value!r}")
    return tuple(value)


def _matrix(value: Any, shape: tuple[int, int], where: str) -> np.ndarray:
    if isinstance(value, (int, float)) and not isinstance(value, bool) and shape == (1, 1):
        value = [[value]]
    if not isinstance(value, list):
        raise ConfigError(f"{where}: must be a list of rows, got {value!r}")
    if value and not isinstance(value[0], list):
        value = [value] if shape[0] == 1 else [[v] for v in value]
    for r, row in enumerate(value):
        if not isinstance(row, list):
            raise ConfigError(f"{where}[{r}]: must be a row (list), got {row!r}")
        for c, x in enumerate(row):
            if isinstance(x, bool) or not isinstance(x, (int, float)):
                raise ConfigError(f"{where}[{r}][{c}]: must be a number, got {x!r}")
            if not math.isfinite(x):
                raise ConfigError(f"{where}[{r}][{c}]: must be finite, got {x!r}")
    arr = np.array(value, dtype=float) if value else np.zeros((0, 0))
    if arr.shape != shape:
        raise ConfigError(f"{where}: expected shape {shape[0]}x{shape[1]}, got "
                          f"{'x'.join(str(s) for s in arr.shape) if arr.ndim == 2 else 'ragged rows'}")
    return arr


def _vector(value: Any, n: int, where: str) -> np.ndarray:
    if not isinstance(value, list):
        raise ConfigError(f"{where}: must be a list of {n} numbers, got {value!r}")
    if len(value) != n:
        raise ConfigError(f"{where}: expected {n} values, got {len(value)}")
    return np.array([_number(x, f"{where}[{i}]") for i, x in enumerate(value)])


_TIMER = re.compile(r"^\s*time_since\(\s*([A-Za-z_][A-Za-z0-9_]*)\s*\)\s*(>=|<=|>|<)\s*(.+)$")
_PHASE_TIMER = re.compile(r"^\s*time_in_phase\s*(>=|<=|>|<)\s*(.+)$")


def parse_guard(value: Any, where: str, state_names, C, D, output_names, input_names,
                consts: Mapping[str, float], timer: str = "time_since"):
    """Conditions of a guard written as text, in state/input coordinates.

    ``value`` is an inequality or a list of them (all must hold), each linear in the states,
    the outputs (rewritten through ``y = Cx + Du``) and the inputs, or a timer:
    ``time_since(EVENT) op T`` (``timer = "time_since"``) or ``time_in_phase op T``
    (``timer = "time_in_phase"``, recorded as the event ``"phase"``).
    """
    texts = [value] if isinstance(value, str) else value
    if not isinstance(texts, list) or not texts or not all(isinstance(t, str) for t in texts):
        raise ConfigError(f"{where}: must be an inequality string or a list of them, got {value!r}")
    names = tuple(state_names) + tuple(output_names) + tuple(input_names)
    C, D = np.asarray(C, float), np.asarray(D, float)
    out = []
    for j, text in enumerate(texts):
        wj = f"{where}[{j}]" if len(texts) > 1 else where
        mt = _TIMER.match(text) if timer == "time_since" else _PHASE_TIMER.match(text)
        if mt:
            event, op, rhs = (mt.group(1), mt.group(2), mt.group(3)) if timer == "time_since" \
                else ("phase", mt.group(1), mt.group(2))
            try:
                dur = parse_affine(rhs, (), consts, wj)
            except ValueError as exc:
                raise ConfigError(str(exc)) from None
            out.append(TimerCondition(event, op, dur.const, text))
            continue
        try:
            form, op = parse_inequality(text, names, consts, wj)
        except ValueError as exc:
            raise ConfigError(str(exc)) from None
        wy = form.vector(output_names)
        out.append(LinearCondition(form.vector(state_names) + C.T @ wy, form.vector(input_names) + D.T @ wy,
                                   op, -form.const, text))
    return tuple(out)


def parse_affine_map(exprs: Mapping[str, Any], where: str, source_names, target_names,
                     consts: Mapping[str, float], keep_missing: bool = True):
    """``(R, r)`` of ``target = R·source + r`` from per-target affine expressions.

    Targets not named keep the source state of the same name (or 0 when ``keep_missing``;
    otherwise a missing target that is not a source state is an error).
    """
    R = np.zeros((len(target_names), len(source_names)))
    r = np.zeros(len(target_names))
    for name in exprs:
        if name not in target_names:
            raise ConfigError(f"{where}.{name}: {name!r} is not one of {', '.join(target_names)}")
    for k, name in enumerate(target_names):
        if name in exprs:
            text = exprs[name]
            if isinstance(text, (int, float)) and not isinstance(text, bool):
                text = repr(float(text))
            try:
                aff = parse_affine(text, source_names, consts, f"{where}.{name}")
            except ValueError as exc:
                raise ConfigError(str(exc)) from None
            R[k], r[k] = aff.vector(source_names), aff.const
        elif name in source_names:
            R[k, list(source_names).index(name)] = 1.0
        elif not keep_missing:
            raise ConfigError(f"{where}.{name}: {name!r} has no value (name it)")
    return R, r


table, keys, number, positive, names, matrix, vector = _table, _keys, _number, _positive, _names, _matrix, _vector
