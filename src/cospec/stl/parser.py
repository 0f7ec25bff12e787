"""Text to formula tree: a tokenizer and a recursive-descent parser.

The syntax follows rtamt where the two overlap, so specifications can be pasted from it:

    spec     := (NAME '=')? formula                            rtamt's assignment form
    formula  := implies (('iff' | '<->' | 'xor') implies)*
    implies  := or (('->' | 'implies') implies)?               right-associative
    or       := and (('or' | '|' | '||') and)*
    and      := binary (('and' | '&' | '&&') binary)*
    binary   := unary (('U' | 'until' | 'S' | 'since' | 'W' | 'unless') interval? unary)?
    unary    := ('not' | '!') unary
              | ('G' | 'always' | 'F' | 'eventually' | 'H' | 'historically' | 'O' | 'once')
                interval? unary
              | ('X' | 'next' | 's_next' | 'Y' | 'prev' | 's_prev' | 'rise' | 'fall') unary
              | 'true' | 'false' | '(' formula ')' | expr cmp expr
    interval := '[' bound (':' | ',') bound ']'                steps, a <= b
    bound    := INT | NAME                                     a named constant or a parameter
    cmp      := '<' | '<=' | '>' | '>=' | '==' | '!=='
    expr     := term (('+' | '-') term)*
    term     := factor (('*' | '/') factor)*
    factor   := '-' factor | power
    power    := primary ('**' factor)?
    primary  := NUMBER | NAME | ('abs' | 'sqrt' | 'exp') '(' expr ')'
              | 'pow' '(' expr ',' expr ')' | '(' expr ')'

A name is a signal if declared as one, a constant (replaced by its number) if declared as one,
and a parameter otherwise.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence

from cospec.stl import ast

KEYWORDS = {
    "not": "NOT",
    "and": "AND",
    "or": "OR",
    "implies": "IMPLIES",
    "iff": "IFF",
    "xor": "XOR",
    "true": "TRUE",
    "false": "FALSE",
    "G": "WINDOW",
    "always": "WINDOW",
    "F": "WINDOW",
    "eventually": "WINDOW",
    "H": "WINDOW",
    "historically": "WINDOW",
    "O": "WINDOW",
    "once": "WINDOW",
    "U": "BINARY",
    "until": "BINARY",
    "S": "BINARY",
    "since": "BINARY",
    "W": "BINARY",
    "unless": "BINARY",
    "X": "STEP",
    "next": "STEP",
    "s_next": "STEP",
    "Y": "STEP",
    "prev": "STEP",
    "s_prev": "STEP",
    "rise": "STEP",
    "fall": "STEP",
    "abs": "FUNC",
    "sqrt": "FUNC",
    "exp": "FUNC",
    "pow": "POW",
}

_WINDOWS = {
    "G": ast.Always,
    "always": ast.Always,
    "F": ast.Eventually,
    "eventually": ast.Eventually,
    "H": ast.Historically,
    "historically": ast.Historically,
    "O": ast.Once,
    "once": ast.Once,
}
_BINARIES = {
    "U": ast.Until,
    "until": ast.Until,
    "S": ast.Since,
    "since": ast.Since,
    "W": ast.Unless,
    "unless": ast.Unless,
}
_STEPS = {
    "X": lambda a: ast.Next(a),
    "next": lambda a: ast.Next(a),
    "s_next": lambda a: ast.Next(a, strong=True),
    "Y": lambda a: ast.Prev(a),
    "prev": lambda a: ast.Prev(a),
    "s_prev": lambda a: ast.Prev(a, strong=True),
    "rise": ast.Rise,
    "fall": ast.Fall,
}

_TOKEN_RE = re.compile(
    r"""
    (?P<ws>\s+)
  | (?P<NUMBER>(?:\d+\.\d*|\.\d+|\d+)(?:[eE][+-]?\d+)?)
  | (?P<NAME>[A-Za-z_][A-Za-z_0-9]*)
  | (?P<OP>\*\*|<->|->|<=|>=|!==|==|!=|&&|\|\||[-+*/()\[\]:,<>!&|=])
    """,
    re.VERBOSE,
)

_OP_KINDS = {
    "->": "IMPLIES",
    "<->": "IFF",
    "&&": "AND",
    "&": "AND",
    "||": "OR",
    "|": "OR",
    "!": "NOT",
    "<": "CMP",
    "<=": "CMP",
    ">": "CMP",
    ">=": "CMP",
    "==": "CMP",
    "!==": "CMP",
}


class STLSyntaxError(ValueError):
    """A malformed formula; the message shows the text with a caret under the column."""

    def __init__(self, message: str, text: str, column: int):
        self.message = message
        self.text = text
        self.column = column  # 0-based
        caret = " " * column + "^"
        super().__init__(f"{message} at column {column + 1}\n  {text}\n  {caret}")


class _Token:
    __slots__ = ("kind", "text", "col")

    def __init__(self, kind: str, text: str, col: int):
        self.kind, self.text, self.col = kind, text, col

    def __repr__(self) -> str:  # pragma: no cover - debugging aid
        return f"{self.kind}:{self.text}@{self.col}"


def tokenize(text: str) -> list[_Token]:
    """Split formula text into tokens; raises STLSyntaxError at the first bad character."""
    tokens: list[_Token] = []
    pos = 0
    while pos < len(text):
        m = _TOKEN_RE.match(text, pos)
        if m is None:
            raise STLSyntaxError(f"unexpected character {text[pos]!r}", text, pos)
        kind = m.lastgroup
        value = m.group(kind)
        if kind == "NAME":
            kind = KEYWORDS.get(value, "NAME")
        elif kind == "OP":
            if value == "!=":
                raise STLSyntaxError(
                    "'!=' is not an operator: not-equal is written '!==' (as in rtamt)", text, pos
                )
            kind = _OP_KINDS.get(value, value)
        if kind != "ws":
            tokens.append(_Token(kind, value, pos))
        pos = m.end()
    tokens.append(_Token("END", "", len(text)))
    return tokens


def _describe(tok: _Token) -> str:
    return "end of formula" if tok.kind == "END" else repr(tok.text)


class _Parser:
    def __init__(self, text: str, signals: Sequence[str], constants: Mapping[str, float]):
        self.text = text
        self.tokens = tokenize(text)
        self.pos = 0
        self.signal_index = {name: i for i, name in enumerate(signals)}
        self.constants = constants
        self._paren_memo: dict[int, object] = {}

    # -- helpers
    @property
    def tok(self) -> _Token:
        return self.tokens[self.pos]

    def error(self, message: str, tok: _Token | None = None) -> STLSyntaxError:
        tok = tok or self.tok
        return STLSyntaxError(message, self.text, tok.col)

    def expect(self, kind: str, what: str) -> _Token:
        tok = self.tok
        if tok.kind != kind:
            raise self.error(f"expected {what}, found {_describe(tok)}")
        self.pos += 1
        return tok

    def accept(self, kind: str) -> _Token | None:
        tok = self.tok
        if tok.kind == kind:
            self.pos += 1
            return tok
        return None

    # -- formulas
    def parse(self):
        if self.tok.kind == "NAME" and self.tokens[self.pos + 1].kind == "=":
            # rtamt's "out = formula": the output name is dropped (a formula has one value)
            name = self.tok
            if name.text in self.signal_index:
                raise self.error(f"cannot assign to the input signal {name.text!r}", name)
            self.pos += 2
        node = self.iff()
        if self.tok.kind == "=":
            raise self.error("'=' only assigns a whole formula to an output name, as 'out = ...'")
        if self.tok.kind != "END":
            raise self.error(f"unexpected {_describe(self.tok)}")
        return node

    def iff(self):
        node = self.implies()
        while self.tok.kind in ("IFF", "XOR"):
            cls = ast.Iff if self.tok.kind == "IFF" else ast.Xor
            self.pos += 1
            node = cls(node, self.implies())
        return node

    def implies(self):
        left = self.or_()
        if self.accept("IMPLIES"):
            return ast.Implies(left, self.implies())
        return left

    def or_(self):
        args = [self.and_()]
        while self.accept("OR"):
            args.append(self.and_())
        return _flat(ast.Or, args)

    def and_(self):
        args = [self.binary()]
        while self.accept("AND"):
            args.append(self.binary())
        return _flat(ast.And, args)

    def binary(self):
        left = self.unary()
        tok = self.accept("BINARY")
        if tok:
            interval = self.interval()
            return _BINARIES[tok.text](left, self.unary(), interval)
        return left

    def unary(self):
        tok = self.tok
        if self.accept("NOT"):
            return ast.Not(self.unary())
        if self.accept("WINDOW"):
            interval = self.interval()
            return _WINDOWS[tok.text](self.unary(), interval)
        if self.accept("STEP"):
            return _STEPS[tok.text](self.unary())
        if self.accept("TRUE"):
            return ast.Const(True)
        if self.accept("FALSE"):
            return ast.Const(False)
        if tok.kind == "(":
            return self.paren_formula_or_predicate()
        if tok.kind in ("NUMBER", "NAME", "FUNC", "POW", "-"):
            return self.predicate()
        raise self.error(f"expected a formula, found {_describe(tok)}")

    def paren_formula_or_predicate(self):
        """``(`` starts either a parenthesised formula or an arithmetic operand of a predicate."""
        start = self.pos
        memo = self._paren_memo.get(start)
        if memo is None:
            try:
                self.pos += 1
                node = self.iff()
                self.expect(")", "')'")
                memo = (node, self.pos)
            except STLSyntaxError as exc:
                memo = exc
            self._paren_memo[start] = memo
        if isinstance(memo, tuple) and self.tokens[memo[1]].kind != "CMP":
            self.pos = memo[1]
            return memo[0]
        # not a parenthesised formula (or one compared with something): an arithmetic operand
        self.pos = start
        try:
            return self.predicate()
        except STLSyntaxError as exc_pred:
            if isinstance(memo, STLSyntaxError) and memo.column > exc_pred.column:
                raise memo from None
            raise

    def predicate(self):
        left = self.expr()
        tok = self.tok
        if tok.kind != "CMP":
            raise self.error(
                f"expected a comparison (<, <=, >, >=, ==, !==), found {_describe(tok)}"
            )
        self.pos += 1
        right = self.expr()
        return ast.Pred(tok.text, left, right)

    def interval(self):
        if not self.accept("["):
            return None
        lo = self.bound()
        if not (self.accept(":") or self.accept(",")):
            raise self.error(f"expected ':' or ',' in the interval, found {_describe(self.tok)}")
        hi_tok = self.tok
        hi = self.bound()
        self.expect("]", "']'")
        if type(lo) is ast.Num and type(hi) is ast.Num and hi.value < lo.value:
            raise self.error(
                f"empty interval [{int(lo.value)}:{int(hi.value)}]: "
                "the lower bound exceeds the upper",
                hi_tok,
            )
        return ast.Interval(lo, hi)

    def bound(self):
        """An interval bound: a whole number of steps, a named constant or a parameter."""
        tok = self.tok
        if self.accept("NAME"):
            if tok.text in self.signal_index:
                raise self.error(f"an interval bound cannot be the signal {tok.text!r}", tok)
            if tok.text not in self.constants:
                return ast.Param(tok.text)
            value = float(self.constants[tok.text])
            what = f"constant {tok.text!r} = {value!r}"
        else:
            tok = self.expect("NUMBER", "a whole number of steps")
            value = float(tok.text)
            what = tok.text
        if not value.is_integer() or value < 0:
            raise self.error(f"interval bounds are whole numbers of steps, got {what}", tok)
        return ast.Num(value)

    # -- arithmetic
    def expr(self):
        node = self.term()
        while self.tok.kind in ("+", "-"):
            op = self.tok.text
            self.pos += 1
            node = ast.BinOp(op, node, self.term())
        return node

    def term(self):
        node = self.factor()
        while self.tok.kind in ("*", "/"):
            op = self.tok.text
            self.pos += 1
            node = ast.BinOp(op, node, self.factor())
        return node

    def factor(self):
        if self.accept("-"):
            nxt, after = self.tok, self.tokens[self.pos + 1]
            if nxt.kind == "NUMBER" and after.kind != "**":
                self.pos += 1  # a negative literal is one number
                return ast.Num(-float(nxt.text))
            return ast.Neg(self.factor())
        return self.power()

    def power(self):
        base = self.primary()
        if self.accept("**"):
            return ast.Pow(base, self.factor(), infix=True)
        return base

    def primary(self):
        tok = self.tok
        if self.accept("NUMBER"):
            return ast.Num(float(tok.text))
        if self.accept("NAME"):
            if tok.text in self.signal_index:
                return ast.Signal(tok.text, self.signal_index[tok.text])
            if tok.text in self.constants:
                return ast.Num(float(self.constants[tok.text]))
            return ast.Param(tok.text)
        if self.accept("FUNC"):
            self.expect("(", f"'(' after {tok.text}")
            arg = self.expr()
            self.expect(")", "')'")
            return ast.Func(tok.text, arg)
        if self.accept("POW"):
            self.expect("(", "'(' after pow")
            base = self.expr()
            self.expect(",", "',' between the arguments of pow")
            exponent = self.expr()
            self.expect(")", "')'")
            return ast.Pow(base, exponent, infix=False)
        if self.accept("("):
            node = self.expr()
            self.expect(")", "')'")
            return node
        if tok.text in KEYWORDS:
            raise self.error(f"expected a number, signal or parameter, found keyword {tok.text!r}")
        raise self.error(f"expected a number, signal or parameter, found {_describe(tok)}")


def _flat(cls, args: list):
    if len(args) == 1:
        return args[0]
    flat: list = []
    for a in args:
        flat.extend(a.args if type(a) is cls else (a,))
    return cls(tuple(flat))


def parse_tree(text: str, signals: Sequence[str], constants: Mapping[str, float] | None = None):
    """Parse ``text`` into a formula tree; names neither in ``signals`` nor in ``constants``
    become parameters."""
    if not isinstance(text, str):
        raise TypeError(f"a formula is text, got {type(text).__name__}")
    return _Parser(text, signals, dict(constants or {})).parse()
