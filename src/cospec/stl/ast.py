"""The formula tree: immutable nodes for arithmetic expressions and STL formulas.

Nodes are frozen dataclasses, so two trees compare equal exactly when they have the same shape
and the same numbers. Printing lives here too (``to_text``), so that ``parse(to_text(node))``
rebuilds the same tree.
"""

from __future__ import annotations

from dataclasses import dataclass

# ---------------------------------------------------------------------------- expressions


@dataclass(frozen=True)
class Num:
    """A number."""

    value: float


@dataclass(frozen=True)
class Signal:
    """A signal, by name and by its column in the traces."""

    name: str
    index: int


@dataclass(frozen=True)
class Param:
    """An unknown parameter of a pSTL template."""

    name: str


@dataclass(frozen=True)
class Neg:
    """Unary minus."""

    arg: Expr


@dataclass(frozen=True)
class BinOp:
    """``left op right`` with op one of ``+ - * /``."""

    op: str
    left: Expr
    right: Expr


@dataclass(frozen=True)
class Func:
    """``abs(arg)``, ``sqrt(arg)`` or ``exp(arg)``."""

    name: str
    arg: Expr


@dataclass(frozen=True)
class Pow:
    """``base ** exponent`` (``infix``) or ``pow(base, exponent)``."""

    base: Expr
    exponent: Expr
    infix: bool = True


Expr = Num | Signal | Param | Neg | BinOp | Func | Pow
EXPR_TYPES = (Num, Signal, Param, Neg, BinOp, Func, Pow)

# ---------------------------------------------------------------------------- formulas


@dataclass(frozen=True)
class Const:
    """``true`` (robustness +inf) or ``false`` (robustness -inf)."""

    value: bool


@dataclass(frozen=True)
class Pred:
    """``left op right`` with op one of ``< <= > >=``."""

    op: str
    left: Expr
    right: Expr


@dataclass(frozen=True)
class Not:
    arg: Node


@dataclass(frozen=True)
class And:
    """Conjunction of two or more formulas (flattened: ``a and b and c`` is one node)."""

    args: tuple


@dataclass(frozen=True)
class Or:
    """Disjunction of two or more formulas (flattened)."""

    args: tuple


@dataclass(frozen=True)
class Implies:
    left: Node
    right: Node


Interval = tuple | None  # (a, b) in steps, or None for unbounded


@dataclass(frozen=True)
class Always:
    arg: Node
    interval: Interval = None


@dataclass(frozen=True)
class Eventually:
    arg: Node
    interval: Interval = None


@dataclass(frozen=True)
class Until:
    """Strict until, as rtamt: ``left`` must hold on ``[t, t')``, ``right`` at ``t'``."""

    left: Node
    right: Node
    interval: Interval = None


Node = Const | Pred | Not | And | Or | Implies | Always | Eventually | Until

# ---------------------------------------------------------------------------- traversal


def children(node) -> tuple:
    """The direct sub-nodes (formulas or expressions) of a node."""
    if isinstance(node, (Num, Signal, Param, Const)):
        return ()
    if isinstance(node, (Neg, Func, Not, Always, Eventually)):
        return (node.arg,)
    if isinstance(node, (BinOp, Pred, Implies, Until)):
        return (node.left, node.right)
    if isinstance(node, Pow):
        return (node.base, node.exponent)
    if isinstance(node, (And, Or)):
        return node.args
    raise TypeError(f"not a formula node: {node!r}")


def walk(node):
    """All nodes of a tree, parents before children, left to right."""
    yield node
    for child in children(node):
        yield from walk(child)


def substitute(node, values: dict[str, float]):
    """A copy of the tree with the named parameters replaced by numbers."""
    if isinstance(node, Param):
        return Num(float(values[node.name])) if node.name in values else node
    if isinstance(node, (Num, Signal, Const)):
        return node
    if isinstance(node, Neg):
        return Neg(substitute(node.arg, values))
    if isinstance(node, BinOp):
        return BinOp(node.op, substitute(node.left, values), substitute(node.right, values))
    if isinstance(node, Func):
        return Func(node.name, substitute(node.arg, values))
    if isinstance(node, Pow):
        return Pow(substitute(node.base, values), substitute(node.exponent, values), node.infix)
    if isinstance(node, Pred):
        return Pred(node.op, substitute(node.left, values), substitute(node.right, values))
    if isinstance(node, Not):
        return Not(substitute(node.arg, values))
    if isinstance(node, (And, Or)):
        return type(node)(tuple(substitute(a, values) for a in node.args))
    if isinstance(node, Implies):
        return Implies(substitute(node.left, values), substitute(node.right, values))
    if isinstance(node, (Always, Eventually)):
        return type(node)(substitute(node.arg, values), node.interval)
    if isinstance(node, Until):
        return Until(substitute(node.left, values), substitute(node.right, values), node.interval)
    raise TypeError(f"not a formula node: {node!r}")


# ---------------------------------------------------------------------------- printing

# Binding strength, loosest first. A binary connective inside another is always parenthesised,
# which reads unambiguously and pastes into tools whose precedence differs (rtamt).
_PREC = {Implies: 1, Or: 2, And: 3, Until: 4}
_UNARY_PREC = 5  # not, G, F
_ATOM_PREC = 6


def _fmt_num(value: float, digits: int | None) -> str:
    if value == float("inf"):
        return "inf"
    if digits is not None:
        text = f"{value:.{digits}g}"
        if "e" not in text and "." not in text and "inf" not in text and "nan" not in text:
            text += ".0"
        return text
    return repr(float(value))


def _fmt_interval(interval: Interval) -> str:
    if interval is None:
        return ""
    return f"[{interval[0]}:{interval[1]}]"


def expr_text(e, digits: int | None = None, prec: int = 0) -> str:
    """Text of an arithmetic expression; ``prec`` is the binding the context needs."""
    if isinstance(e, Num):
        text = _fmt_num(e.value, digits)
        # a negative literal is printed as unary minus
        return f"({text})" if e.value < 0 and prec > 1 else text
    if isinstance(e, (Signal, Param)):
        return e.name
    if isinstance(e, Neg):
        text = "-" + expr_text(e.arg, digits, 3)
        return f"({text})" if prec > 3 else text
    if isinstance(e, BinOp):
        p = 1 if e.op in "+-" else 2
        text = f"{expr_text(e.left, digits, p)} {e.op} {expr_text(e.right, digits, p + 1)}"
        return f"({text})" if prec > p else text
    if isinstance(e, Func):
        return f"{e.name}({expr_text(e.arg, digits)})"
    if isinstance(e, Pow):
        if not e.infix:
            return f"pow({expr_text(e.base, digits)}, {expr_text(e.exponent, digits)})"
        exponent = e.exponent
        if isinstance(exponent, Num) and float(exponent.value).is_integer():
            exp_text = (
                str(int(exponent.value)) if exponent.value >= 0 else f"({int(exponent.value)})"
            )
        else:
            exp_text = expr_text(exponent, digits, 4)
        text = f"{expr_text(e.base, digits, 5)}**{exp_text}"
        return f"({text})" if prec > 4 else text
    raise TypeError(f"not an expression node: {e!r}")


def to_text(node, digits: int | None = None, prec: int = 0) -> str:
    """Text of a formula, in the syntax ``cospec.stl.parse`` (and mostly rtamt) reads.

    ``digits`` rounds numbers to that many significant digits for display; the default prints
    every float exactly (shortest repr), so the text parses back to the same tree.
    """
    if isinstance(node, Const):
        return "true" if node.value else "false"
    if isinstance(node, Pred):
        text = f"{expr_text(node.left, digits)} {node.op} {expr_text(node.right, digits)}"
        return f"({text})" if prec > 0 else text
    if isinstance(node, Not):
        return f"not({to_text(node.arg, digits)})"
    if isinstance(node, (Always, Eventually)):
        op = "G" if isinstance(node, Always) else "F"
        return f"{op}{_fmt_interval(node.interval)}({to_text(node.arg, digits)})"
    if isinstance(node, (And, Or)):
        p = _PREC[type(node)]
        word = " and " if isinstance(node, And) else " or "
        text = word.join(to_text(a, digits, _UNARY_PREC) for a in node.args)
        return f"({text})" if prec > p else text
    if isinstance(node, Implies):
        p = _PREC[Implies]
        text = f"{to_text(node.left, digits, _UNARY_PREC)} -> {to_text(node.right, digits, _UNARY_PREC)}"
        return f"({text})" if prec > p else text
    if isinstance(node, Until):
        p = _PREC[Until]
        op = f"U{_fmt_interval(node.interval)}"
        text = f"{to_text(node.left, digits, _UNARY_PREC)} {op} {to_text(node.right, digits, _UNARY_PREC)}"
        return f"({text})" if prec > p else text
    raise TypeError(f"not a formula node: {node!r}")
