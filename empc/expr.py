"""Affine expressions and linear inequalities over named signals.

Config files write guards and resets as text, for example ``"T_t - 60*theta < 0"`` or
``"phi - 55*theta_snug"``. This module parses such text into coefficient vectors with a
whitelist parser over Python's ``ast`` (numbers, names, ``+ - * /`` and parentheses; the
result must be affine in the signals), so nothing is ever evaluated.
"""

from __future__ import annotations

import ast
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

__all__ = ["Affine", "parse_affine", "parse_inequality", "OPS"]

#: Comparison operators accepted in inequalities.
OPS = (">=", "<=", ">", "<")


@dataclass(frozen=True)
class Affine:
    """An affine form ``Σ coef[name]·name + const``."""

    coef: Mapping[str, float]
    const: float

    def vector(self, names: Sequence[str]) -> np.ndarray:
        """Coefficients laid out in the order of ``names`` (missing names are zero)."""
        return np.array([self.coef.get(n, 0.0) for n in names], dtype=float)


def _combine(a: Affine, b: Affine, sign: float) -> Affine:
    coef = dict(a.coef)
    for k, v in b.coef.items():
        coef[k] = coef.get(k, 0.0) + sign * v
    return Affine({k: v for k, v in coef.items() if v != 0.0}, a.const + sign * b.const)


def _scale(a: Affine, s: float) -> Affine:
    return Affine({k: v * s for k, v in a.coef.items() if v * s != 0.0}, a.const * s)


def _eval(node: ast.AST, names: frozenset[str], constants: Mapping[str, float], where: str) -> Affine:
    if isinstance(node, ast.Expression):
        return _eval(node.body, names, constants, where)
    if isinstance(node, ast.Constant) and isinstance(node.value, (int, float)) and not isinstance(node.value, bool):
        return Affine({}, float(node.value))
    if isinstance(node, ast.Name):
        if node.id in names:
            return Affine({node.id: 1.0}, 0.0)
        if node.id in constants:
            return Affine({}, float(constants[node.id]))
        raise ValueError(f"{where}: unknown signal {node.id!r}; known: {', '.join(sorted(names))}")
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.USub, ast.UAdd)):
        v = _eval(node.operand, names, constants, where)
        return _scale(v, -1.0) if isinstance(node.op, ast.USub) else v
    if isinstance(node, ast.BinOp):
        lhs = _eval(node.left, names, constants, where)
        rhs = _eval(node.right, names, constants, where)
        if isinstance(node.op, ast.Add):
            return _combine(lhs, rhs, 1.0)
        if isinstance(node.op, ast.Sub):
            return _combine(lhs, rhs, -1.0)
        if isinstance(node.op, ast.Mult):
            if not lhs.coef:
                return _scale(rhs, lhs.const)
            if not rhs.coef:
                return _scale(lhs, rhs.const)
            raise ValueError(f"{where}: product of two signals is not affine")
        if isinstance(node.op, ast.Div):
            if rhs.coef:
                raise ValueError(f"{where}: division by a signal is not affine")
            if rhs.const == 0.0:
                raise ValueError(f"{where}: division by zero")
            return _scale(lhs, 1.0 / rhs.const)
    raise ValueError(f"{where}: unsupported syntax {ast.dump(node)[:60]!r}; "
                     "use numbers, signal names, + - * / and parentheses")


def parse_affine(text: str, names: Sequence[str], constants: Mapping[str, float] | None = None,
                 where: str = "expression", shown: str | None = None) -> Affine:
    """Parse ``text`` into an :class:`Affine` over ``names``.

    ``constants`` (e.g. model parameters, ``pi``) may appear as numbers. Errors name
    ``where`` (the config field) and the offending text.
    """
    if not isinstance(text, str) or not text.strip():
        raise ValueError(f"{where}: expected an expression string, got {text!r}")
    consts = {"pi": math.pi}
    consts.update(constants or {})
    try:
        tree = ast.parse(text.strip(), mode="eval")
    except SyntaxError as exc:
        raise ValueError(f"{where}: cannot parse {text!r}: {exc.msg}") from None
    out = _eval(tree, frozenset(names), consts, f"{where} ({(shown or text.strip())!r})")
    if not all(math.isfinite(v) for v in out.coef.values()) or not math.isfinite(out.const):
        raise ValueError(f"{where}: {text!r} has a non-finite coefficient")
    return out


def parse_inequality(text: str, names: Sequence[str], constants: Mapping[str, float] | None = None,
                     where: str = "guard") -> tuple[Affine, str]:
    """Parse ``"lhs OP rhs"`` into ``(lhs − rhs, OP)`` with OP one of :data:`OPS`.

    The inequality is then ``form(signals) OP 0``.
    """
    if not isinstance(text, str):
        raise ValueError(f"{where}: expected an inequality string, got {text!r}")
    for op in OPS:  # two-character operators first
        if op in text:
            lhs, _, rhs = text.partition(op)
            if any(o in rhs for o in OPS) or "=" in rhs or "=" in lhs.replace(op, ""):
                raise ValueError(f"{where}: {text!r} must contain exactly one comparison")
            a = parse_affine(lhs, names, constants, where, shown=text)
            b = parse_affine(rhs, names, constants, where, shown=text)
            return _combine(a, b, -1.0), op
    raise ValueError(f"{where}: {text!r} has no comparison operator (one of {', '.join(OPS)})")
