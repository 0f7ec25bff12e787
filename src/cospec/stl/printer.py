"""Tree to text, in the syntax :func:`cospec.stl.parse` (and rtamt) reads.

``parse(to_text(tree))`` rebuilds the same tree. Every binary connective nested in another is
parenthesised, which reads unambiguously and pastes into tools whose precedence differs (rtamt).
"""

from __future__ import annotations

from cospec.stl import ast

_BINARY_PREC = 1  # a binary connective: parenthesised inside anything
_UNARY_PREC = 5  # not, G, F, ...: what a binary connective's operands are printed at


def _fmt_num(value: float, digits: int | None) -> str:
    if value == float("inf"):
        return "inf"
    if digits is not None:
        text = f"{value:.{digits}g}"
        if "e" not in text and "." not in text and "inf" not in text and "nan" not in text:
            text += ".0"
        return text
    return repr(float(value))


# ---------------------------------------------------------------------------- expressions

expr_text = ast.Dispatch("print expression")
"""``expr_text(e, digits, prec)``: text of an expression; ``prec`` is the binding the context needs."""


@expr_text.register(ast.Num)
def _num(e, digits, prec):
    text = _fmt_num(e.value, digits)
    return f"({text})" if e.value < 0 and prec > 1 else text  # a negative literal: unary minus


@expr_text.register(ast.Signal, ast.Param)
def _name(e, digits, prec):
    return e.name


@expr_text.register(ast.Neg)
def _neg(e, digits, prec):
    text = "-" + expr_text(e.arg, digits, 3)
    return f"({text})" if prec > 3 else text


@expr_text.register(ast.BinOp)
def _binop(e, digits, prec):
    p = 1 if e.op in "+-" else 2
    text = f"{expr_text(e.left, digits, p)} {e.op} {expr_text(e.right, digits, p + 1)}"
    return f"({text})" if prec > p else text


@expr_text.register(ast.Func)
def _func(e, digits, prec):
    return f"{e.name}({expr_text(e.arg, digits, 0)})"


@expr_text.register(ast.Pow)
def _pow(e, digits, prec):
    if not e.infix:
        return f"pow({expr_text(e.base, digits, 0)}, {expr_text(e.exponent, digits, 0)})"
    k = e.exponent
    if type(k) is ast.Num and float(k.value).is_integer():
        exp_text = str(int(k.value)) if k.value >= 0 else f"({int(k.value)})"
    else:
        exp_text = expr_text(k, digits, 4)
    text = f"{expr_text(e.base, digits, 5)}**{exp_text}"
    return f"({text})" if prec > 4 else text


# ---------------------------------------------------------------------------- formulas


def interval_text(interval: ast.Interval | None) -> str:
    """``[a:b]`` (bounds as whole numbers or parameter names), or '' when unbounded."""
    if interval is None:
        return ""

    def bound(e):
        return str(int(e.value)) if type(e) is ast.Num else expr_text(e, None, 0)

    return f"[{bound(interval.lo)}:{bound(interval.hi)}]"


formula_text = ast.Dispatch("print formula")
"""``formula_text(node, digits, prec)``: text of a formula."""


@formula_text.register(ast.Const)
def _const(n, digits, prec):
    return "true" if n.value else "false"


@formula_text.register(ast.Pred)
def _pred(n, digits, prec):
    text = f"{expr_text(n.left, digits, 0)} {n.op} {expr_text(n.right, digits, 0)}"
    return f"({text})" if prec > 0 else text


# unary operators: keyword printed before "(arg)"
_UNARY_WORDS = {
    ast.Not: "not",
    ast.Always: "G",
    ast.Eventually: "F",
    ast.Historically: "H",
    ast.Once: "O",
    ast.Rise: "rise",
    ast.Fall: "fall",
}


@formula_text.register(*_UNARY_WORDS)
def _unary(n, digits, prec):
    interval = interval_text(getattr(n, "interval", None))
    return f"{_UNARY_WORDS[type(n)]}{interval}({formula_text(n.arg, digits, 0)})"


@formula_text.register(ast.Next, ast.Prev)
def _step(n, digits, prec):
    word = "next" if type(n) is ast.Next else "prev"
    return f"{'s_' if n.strong else ''}{word}({formula_text(n.arg, digits, 0)})"


_NARY_WORDS = {ast.And: " and ", ast.Or: " or "}


@formula_text.register(*_NARY_WORDS)
def _nary(n, digits, prec):
    text = _NARY_WORDS[type(n)].join(formula_text(a, digits, _UNARY_PREC) for a in n.args)
    return f"({text})" if prec > _BINARY_PREC else text


_BINARY_WORDS = {
    ast.Implies: "->",
    ast.Iff: "iff",
    ast.Xor: "xor",
    ast.Until: "U",
    ast.Since: "S",
    ast.Unless: "W",
}


@formula_text.register(*_BINARY_WORDS)
def _binary(n, digits, prec):
    op = _BINARY_WORDS[type(n)] + interval_text(getattr(n, "interval", None))
    left = formula_text(n.left, digits, _UNARY_PREC)
    right = formula_text(n.right, digits, _UNARY_PREC)
    text = f"{left} {op} {right}"
    return f"({text})" if prec > _BINARY_PREC else text


def to_text(n, digits: int | None = None) -> str:
    """Text of a formula. ``digits`` rounds numbers to that many significant digits for display;
    the default prints every float exactly (shortest repr), so the text parses back to the same
    tree."""
    return formula_text(n, digits, 0)
