"""The formula tree: immutable nodes for arithmetic expressions and STL formulas.

Nodes are frozen dataclasses, so two trees compare equal exactly when they have the same shape
and the same numbers. Each node type is registered with the names of its child fields, in the
order they are written; the generic traversal (``children``, ``walk``, ``rebuild``) reads that
table, and every other operation on trees (printing in :mod:`cospec.stl.printer`, the robustness definition in
:mod:`cospec.stl.semantics`, the exact speed-ups in :mod:`cospec.stl.fast`) is a
:class:`Dispatch` table from node type to a function.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from functools import lru_cache

# Child fields of each registered node type. A field holds a node, a tuple of nodes (And, Or)
# or None (an unbounded interval).
CHILD_FIELDS: dict[type, tuple[str, ...]] = {}


def node(*child_fields: str):
    """Class decorator: a frozen dataclass node whose children live in ``child_fields``."""

    def register(cls):
        cls = dataclass(frozen=True)(cls)
        field_hash = cls.__hash__

        def cached_hash(self):  # trees are immutable: hash each node once, not per lookup
            try:
                return self.__dict__["_hash"]
            except KeyError:
                h = field_hash(self)
                object.__setattr__(self, "_hash", h)
                return h

        cls.__hash__ = cached_hash
        CHILD_FIELDS[cls] = child_fields
        return cls

    return register


class Dispatch:
    """A table from node type to a function, called as ``table(node, *args)``.

    ``default`` (if given) handles types without an entry of their own.
    """

    def __init__(self, name: str, default: Callable | None = None):
        self.name = name
        self.table: dict[type, Callable] = {}
        self.default = default

    def register(self, *types: type):
        def add(fn):
            for t in types:
                self.table[t] = fn
            return fn

        return add

    def __call__(self, n, *args, **kwargs):
        fn = self.table.get(type(n), self.default)
        if fn is None:
            raise TypeError(f"{self.name}: no rule for {type(n).__name__} ({n!r})")
        return fn(n, *args, **kwargs)


# ---------------------------------------------------------------------------- expressions


@node()
class Num:
    """A number."""

    value: float


@node()
class Signal:
    """A signal, by name and by its column in the traces."""

    name: str
    index: int


@node()
class Param:
    """An unknown parameter of a pSTL template."""

    name: str


@node("arg")
class Neg:
    """Unary minus."""

    arg: Expr


@node("left", "right")
class BinOp:
    """``left op right`` with op one of ``+ - * /``."""

    op: str
    left: Expr
    right: Expr


@node("arg")
class Func:
    """``abs(arg)``, ``sqrt(arg)`` or ``exp(arg)``."""

    name: str
    arg: Expr


@node("base", "exponent")
class Pow:
    """``base ** exponent`` (``infix``) or ``pow(base, exponent)``."""

    base: Expr
    exponent: Expr
    infix: bool = True


Expr = Num | Signal | Param | Neg | BinOp | Func | Pow
EXPR_TYPES = (Num, Signal, Param, Neg, BinOp, Func, Pow)

# ---------------------------------------------------------------------------- intervals


@node("lo", "hi")
class Interval:
    """A step interval ``[lo:hi]``; each bound is a whole ``Num`` or a ``Param``."""

    lo: Expr
    hi: Expr


# ---------------------------------------------------------------------------- formulas


@node()
class Const:
    """``true`` (robustness +inf) or ``false`` (robustness -inf)."""

    value: bool


@node("left", "right")
class Pred:
    """``left op right`` with op one of ``< <= > >= == !==``."""

    op: str
    left: Expr
    right: Expr


@node("arg")
class Not:
    arg: Node


@node("args")
class And:
    """Conjunction of two or more formulas (flattened: ``a and b and c`` is one node)."""

    args: tuple


@node("args")
class Or:
    """Disjunction of two or more formulas (flattened)."""

    args: tuple


@node("left", "right")
class Implies:
    left: Node
    right: Node


@node("left", "right")
class Iff:
    """``left iff right``: robustness ``-|left - right|``."""

    left: Node
    right: Node


@node("left", "right")
class Xor:
    """``left xor right``: robustness ``|left - right|``."""

    left: Node
    right: Node


@node("interval", "arg")
class Always:
    """``G``: minimum over ``[t+a, t+b]`` (unbounded: to the end)."""

    arg: Node
    interval: Interval | None = None


@node("interval", "arg")
class Eventually:
    """``F``: maximum over ``[t+a, t+b]``."""

    arg: Node
    interval: Interval | None = None


@node("interval", "arg")
class Historically:
    """``H``: minimum over ``[t-b, t-a]`` (unbounded: from the start)."""

    arg: Node
    interval: Interval | None = None


@node("interval", "arg")
class Once:
    """``O``: maximum over ``[t-b, t-a]``."""

    arg: Node
    interval: Interval | None = None


@node("left", "interval", "right")
class Until:
    """Strict until, as rtamt: ``left`` must hold on ``[t, t')``, ``right`` at ``t'``."""

    left: Node
    right: Node
    interval: Interval | None = None


@node("left", "interval", "right")
class Since:
    """Past mirror of until: ``right`` at ``t' <= t``, ``left`` on ``(t', t]``."""

    left: Node
    right: Node
    interval: Interval | None = None


@node("left", "interval", "right")
class Unless:
    """Weak until, as rtamt: ``G[0:b](left) or (left U[a:b] right)``."""

    left: Node
    right: Node
    interval: Interval | None = None


@node("arg")
class Next:
    """``next``: the value at ``t+1``; past the end ``+inf`` (``strong``: ``-inf``)."""

    arg: Node
    strong: bool = False


@node("arg")
class Prev:
    """``prev``: the value at ``t-1``; before the start ``+inf`` (``strong``: ``-inf``)."""

    arg: Node
    strong: bool = False


@node("arg")
class Rise:
    """``rise``: ``min(-prev_strong(arg), arg)``: false before, true now."""

    arg: Node


@node("arg")
class Fall:
    """``fall``: ``min(prev(arg), -arg)``: true before, false now."""

    arg: Node


Node = (
    Const | Pred | Not | And | Or | Implies | Iff | Xor | Always | Eventually | Historically
    | Once | Until | Since | Unless | Next | Prev | Rise | Fall
)  # fmt: skip

# ---------------------------------------------------------------------------- traversal


def _fields(n) -> tuple[str, ...]:
    try:
        return CHILD_FIELDS[type(n)]
    except KeyError:
        raise TypeError(f"not a formula node: {n!r}") from None


def children(n) -> tuple:
    """The direct sub-nodes (formulas, expressions, intervals) of a node."""
    out: list = []
    for name in _fields(n):
        value = getattr(n, name)
        if type(value) is tuple:
            out.extend(value)
        elif value is not None:
            out.append(value)
    return tuple(out)


def walk(n):
    """All nodes of a tree, parents before children, left to right."""
    yield n
    for child in children(n):
        yield from walk(child)


def rebuild(n, fn: Callable):
    """A copy of ``n`` with ``fn`` applied to each direct child (the node itself if unchanged)."""
    changes = {}
    for name in _fields(n):
        value = getattr(n, name)
        if type(value) is tuple:
            new = tuple(fn(v) for v in value)
        elif value is not None:
            new = fn(value)
        else:
            continue
        if new != value:
            changes[name] = new
    return replace(n, **changes) if changes else n


_substitute = Dispatch("substitute", lambda n, values: rebuild(n, lambda c: _substitute(c, values)))


@_substitute.register(Param)
def _substitute_param(n: Param, values: dict):
    return Num(float(values[n.name])) if n.name in values else n


def substitute(n, values: dict[str, float]):
    """A copy of the tree with the named parameters replaced by numbers."""
    return _substitute(n, values)


@lru_cache(maxsize=4096)
def has_signals(n) -> bool:
    """Whether an expression reads any signal (i.e. depends on time)."""
    return type(n) is Signal or any(has_signals(c) for c in children(n))


@lru_cache(maxsize=4096)
def has_params(n) -> bool:
    """Whether a tree contains a free parameter."""
    return type(n) is Param or any(has_params(c) for c in children(n))
