"""The quantitative (robustness) semantics: the definition, at every time step, with numpy.

``evaluate(node, ctx)`` is the robustness signal of a formula, an array broadcastable to
``(M, N, T)``: ``M`` parameter vectors, ``N`` traces, ``T`` time steps. It equals rtamt 0.4.10's
discrete-time offline output at every step. Samples past a trace's length are replaced by the
neutral element of the operator that reads them (``+inf`` for a minimum, ``-inf`` for a
maximum), which is the same as truncating the trace there.

No Python loop runs over time steps: windows and the until/since recurrences are computed by
doubling, in ``log2`` of the window (or trace) length vectorised passes. The exact shortcuts
that avoid computing the whole signal (for the value at time 0) live in :mod:`cospec.stl.fast`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from cospec.stl import ast

INF = np.inf


@dataclass
class Context:
    """What one evaluation reads: signals, parameter vectors and which samples are real."""

    columns: np.ndarray  # (S, M or 1, N, T): each signal's values (a view of the traces)
    P: np.ndarray | None  # (M, k) or None
    param_index: dict[str, int]
    valid: np.ndarray | None  # (N, T) bool, None when every sample is real
    cache: dict = field(default_factory=dict)

    @classmethod
    def from_traces(cls, X: np.ndarray, P, param_index, valid) -> Context:
        """A context over traces ``X`` shaped (N, T, S)."""
        columns = np.moveaxis(X, -1, 0)[:, None]
        return cls(columns, P, param_index, valid)

    @property
    def T(self) -> int:
        return self.columns.shape[-1]

    @property
    def N(self) -> int:
        return self.columns.shape[2]

    @property
    def M(self) -> int:
        return 1 if self.P is None else self.P.shape[0]

    def first_sample(self) -> Context:
        return Context(self.columns[..., :1], self.P, self.param_index, None)


# ---------------------------------------------------------------------------- expressions

eval_expr = ast.Dispatch("evaluate expression")
"""``eval_expr(e, ctx)``: value of an arithmetic expression, broadcastable to (M, N, T)."""


@eval_expr.register(ast.Num)
def _num(e, ctx):
    return np.float64(e.value)


@eval_expr.register(ast.Signal)
def _signal(e, ctx):
    return ctx.columns[e.index]


@eval_expr.register(ast.Param)
def _param(e, ctx):
    return ctx.P[:, ctx.param_index[e.name], None, None]


@eval_expr.register(ast.Neg)
def _neg(e, ctx):
    return -eval_expr(e.arg, ctx)


_BINOPS = {"+": np.add, "-": np.subtract, "*": np.multiply, "/": np.divide}
_FUNCS = {"abs": np.abs, "sqrt": np.sqrt, "exp": np.exp}


@eval_expr.register(ast.BinOp)
def _binop(e, ctx):
    return _BINOPS[e.op](eval_expr(e.left, ctx), eval_expr(e.right, ctx))


@eval_expr.register(ast.Func)
def _func(e, ctx):
    return _FUNCS[e.name](eval_expr(e.arg, ctx))


@eval_expr.register(ast.Pow)
def _pow(e, ctx):
    # squares (every distance template) by multiplication: np.power with a float exponent
    # takes 40-70 times as long, and its result is within an ulp of the square
    if e.exponent == ast.Num(2.0):
        return np.square(eval_expr(e.base, ctx))
    return np.power(eval_expr(e.base, ctx), eval_expr(e.exponent, ctx))


# ---------------------------------------------------------------------------- time helpers


def full_time(arr, ctx: Context) -> np.ndarray:
    """A value as a 3-D array with the full time axis (a broadcast view, not a copy)."""
    arr = np.asarray(arr, dtype=np.float64)
    shape = (1,) * (3 - arr.ndim) + arr.shape
    return np.broadcast_to(arr.reshape(shape), shape[:2] + (ctx.T,))


def neutral(arr, ctx: Context, fill: float) -> np.ndarray:
    """The value over the full time axis with ``fill`` past each trace's length."""
    arr = full_time(arr, ctx)
    if ctx.valid is None:
        return arr
    return np.where(ctx.valid[None], arr, fill)


def shift(arr: np.ndarray, k: int, fill: float) -> np.ndarray:
    """out[..., t] = arr[..., t + k] (``k`` of either sign), ``fill`` outside the trace."""
    if k == 0:
        return arr
    T = arr.shape[-1]
    out = np.full(arr.shape, fill)
    if abs(k) < T:
        if k > 0:
            out[..., : T - k] = arr[..., k:]
        else:
            out[..., -k:] = arr[..., : T + k]
    return out


def window(arr: np.ndarray, a: int, b: int, op: str) -> np.ndarray:
    """out[t] = op of arr over [t+a, t+b], truncated at the end (empty: the neutral element)."""
    fill = INF if op == "min" else -INF
    ufunc = np.minimum if op == "min" else np.maximum
    T = arr.shape[-1]
    shifted = shift(arr, a, fill)
    width = b - a + 1
    pad = np.full(arr.shape[:-1] + (width - 1,), fill)
    cur = np.concatenate([shifted, pad], axis=-1)
    span = 1
    while 2 * span <= width:  # sparse table: min over two overlapping power-of-two blocks
        cur = ufunc(cur[..., :-span], cur[..., span:])
        span *= 2
    return ufunc(cur[..., :T], cur[..., width - span : width - span + T])


def _compose(outer, inner):
    """Composition of the maps u -> max(A, min(B, u)): ``outer(inner(u))``, as (A, B)."""
    (a1, b1), (a2, b2) = outer, inner
    return np.maximum(a1, np.minimum(b1, a2)), np.minimum(b1, b2)


def until(left: np.ndarray, right: np.ndarray, a: int | None, b: int | None) -> np.ndarray:
    """Strict until over full (M, N, T) arrays already made neutral past each trace's end.

    ``U(t) = max over t' in [t+a, t+b] of min(right(t'), min of left over [t, t'))``. Each step
    is the map ``f_t(u) = max(right_t, min(left_t, u))``; ``U(t)`` is ``f_t o ... o f_{t'}``
    applied to ``-inf``, and these maps compose associatively as (A, B) pairs, so the windows are
    built by doubling.
    """
    T = left.shape[-1]
    step = (right, left)
    if a is None:  # unbounded: a suffix scan, ceil(log2 T) passes
        A, B = np.array(right, dtype=np.float64), np.array(left, dtype=np.float64)
        d = 1
        while d < T:
            A[..., :-d], B[..., :-d] = _compose(
                (A[..., :-d], B[..., :-d]), (A[..., d:], B[..., d:])
            )
            d *= 2
        return A
    # U[a:b](t) = min(G[0:a-1] left (t), U[0:b-a](t + a)): left must hold before t + a
    n = b - a + 1  # U[0:n-1](s) = f_s o ... o f_{s+n-1} (-inf); past the end f is the identity
    blocks = [step]  # blocks[k]: the composition of 2**k consecutive maps from each position
    while 2 ** len(blocks) <= n:
        k = 2 ** (len(blocks) - 1)
        prev = blocks[-1]
        blocks.append(_compose(prev, (shift(prev[0], k, -INF), shift(prev[1], k, INF))))
    acc_a, acc_b, offset = np.full(left.shape, -INF), np.full(left.shape, INF), 0
    for k in range(len(blocks) - 1, -1, -1):
        if n >> k & 1:
            blk = (shift(blocks[k][0], offset, -INF), shift(blocks[k][1], offset, INF))
            acc_a, acc_b = _compose((acc_a, acc_b), blk)
            offset += 2**k
    out = shift(acc_a, a, -INF)
    if a > 0:
        out = np.minimum(out, window(left, 0, a - 1, "min"))
    return out


def _reverse(arr: np.ndarray) -> np.ndarray:
    return arr[..., ::-1]


# ---------------------------------------------------------------------------- intervals


def interval_bounds(interval: ast.Interval, ctx: Context):
    """``(a, b)`` as ints, or as (M,) int arrays when a bound is a parameter."""
    out = []
    for e in (interval.lo, interval.hi):
        if type(e) is ast.Num:
            out.append(int(e.value))
            continue
        values = ctx.P[:, ctx.param_index[e.name]]
        bad = (values != np.floor(values)) | (values < 0)
        if bad.any():
            raise ValueError(
                f"interval bound {e.name!r} must be a whole number of steps >= 0, "
                f"got {values[bad][0]!r}"
            )
        out.append(values.astype(np.int64))
    a, b = out
    if np.any(np.asarray(a) > np.asarray(b)):
        raise ValueError(
            f"empty interval [{a if np.ndim(a) == 0 else a.max()}:"
            f"{b if np.ndim(b) == 0 else b.min()}]: the lower bound exceeds the upper"
        )
    return a, b


def by_interval(interval, ctx: Context, fn, *arrays) -> np.ndarray:
    """``fn(*arrays, a, b)`` with the interval's bounds; ``a = b = None`` when unbounded.

    Parametric bounds split the parameter vectors into groups of equal bounds, one call each.
    """
    if interval is None:
        return fn(*arrays, None, None)
    a, b = interval_bounds(interval, ctx)
    if np.ndim(a) == 0 and np.ndim(b) == 0:
        return fn(*arrays, a, b)
    M = ctx.M
    pairs = np.stack(np.broadcast_arrays(np.asarray(a), np.asarray(b)), axis=1)
    shape = np.broadcast_shapes(*(x.shape for x in arrays), (M, 1, 1))
    full = [np.broadcast_to(x, shape) for x in arrays]
    out = np.empty(shape)
    for lo, hi in np.unique(pairs, axis=0):
        rows = np.flatnonzero((pairs[:, 0] == lo) & (pairs[:, 1] == hi))
        out[rows] = fn(*(x[rows] for x in full), int(lo), int(hi))
    return out


# ---------------------------------------------------------------------------- formulas

evaluate = ast.Dispatch("evaluate formula")
"""``evaluate(node, ctx)``: robustness of a formula at every step, broadcastable to (M, N, T)."""


@evaluate.register(ast.Const)
def _const(n, ctx):
    return np.float64(INF if n.value else -INF)


@evaluate.register(ast.Pred)
def _pred(n, ctx):
    left, right = eval_expr(n.left, ctx), eval_expr(n.right, ctx)
    if n.op in ("<", "<="):
        return right - left
    if n.op in (">", ">="):
        return left - right
    if n.op == "==":
        return -np.abs(left - right)
    return np.abs(left - right)  # !==


def _fold(ufunc, arrays):
    it = iter(arrays)
    out = next(it)
    for arr in it:
        out = ufunc(out, arr)
    return out


# Boolean connectives: robustness from the children's robustness at the same step. Shared by
# the definition and by the time-0 shortcut.
CONNECTIVES = {
    ast.Not: lambda v: -v[0],
    ast.And: lambda v: _fold(np.minimum, v),
    ast.Or: lambda v: _fold(np.maximum, v),
    ast.Implies: lambda v: np.maximum(-v[0], v[1]),
    ast.Iff: lambda v: -np.abs(v[0] - v[1]),
    ast.Xor: lambda v: np.abs(v[0] - v[1]),
}


@evaluate.register(*CONNECTIVES)
def _connective(n, ctx):
    return CONNECTIVES[type(n)]([evaluate(c, ctx) for c in ast.children(n)])


def _future_window(op: str):
    def rule(n, ctx):
        fill = INF if op == "min" else -INF
        arr = neutral(evaluate(n.arg, ctx), ctx, fill)

        def fn(x, a, b):
            if a is None:
                acc = np.minimum if op == "min" else np.maximum
                return _reverse(acc.accumulate(_reverse(x), axis=-1))
            return window(x, a, b, op)

        return by_interval(n.interval, ctx, fn, arr)

    return rule


def _past_window(op: str):
    def rule(n, ctx):
        arr = full_time(evaluate(n.arg, ctx), ctx)  # reads only t' <= t: no padding reached

        def fn(x, a, b):
            if a is None:
                acc = np.minimum if op == "min" else np.maximum
                return acc.accumulate(x, axis=-1)
            # op over [t-b, t-a] is the future window [s+a, s+b] on the reversed axis
            return _reverse(window(_reverse(x), a, b, op))

        return by_interval(n.interval, ctx, fn, arr)

    return rule


evaluate.register(ast.Always)(_future_window("min"))
evaluate.register(ast.Eventually)(_future_window("max"))
evaluate.register(ast.Historically)(_past_window("min"))
evaluate.register(ast.Once)(_past_window("max"))


@evaluate.register(ast.Until)
def _until(n, ctx):
    left = neutral(evaluate(n.left, ctx), ctx, INF)
    right = neutral(evaluate(n.right, ctx), ctx, -INF)
    return by_interval(n.interval, ctx, until, *np.broadcast_arrays(left, right))


@evaluate.register(ast.Since)
def _since(n, ctx):
    # since over [t-b, t-a] with left on (t', t] is until on the reversed time axis
    left = full_time(evaluate(n.left, ctx), ctx)
    right = full_time(evaluate(n.right, ctx), ctx)
    left, right = np.broadcast_arrays(left, right)

    def fn(lft, rgt, a, b):
        return _reverse(until(_reverse(lft), _reverse(rgt), a, b))

    return by_interval(n.interval, ctx, fn, left, right)


@evaluate.register(ast.Unless)
def _unless(n, ctx):
    # rtamt: left W[a:b] right = G[0:b](left) or (left U[a:b] right); unbounded: G and U
    hold = n.interval and ast.Interval(ast.Num(0.0), n.interval.hi)
    always = evaluate(ast.Always(n.left, hold), ctx)
    return np.maximum(always, evaluate(ast.Until(n.left, n.right, n.interval), ctx))


@evaluate.register(ast.Next)
def _next(n, ctx):
    fill = -INF if n.strong else INF
    return shift(neutral(evaluate(n.arg, ctx), ctx, fill), 1, fill)


def _prev(arr, ctx, fill):
    return shift(full_time(arr, ctx), -1, fill)


@evaluate.register(ast.Prev)
def _prev_rule(n, ctx):
    return _prev(evaluate(n.arg, ctx), ctx, -INF if n.strong else INF)


@evaluate.register(ast.Rise)
def _rise(n, ctx):
    arr = evaluate(n.arg, ctx)
    return np.minimum(-_prev(arr, ctx, -INF), arr)


@evaluate.register(ast.Fall)
def _fall(n, ctx):
    arr = evaluate(n.arg, ctx)
    return np.minimum(_prev(arr, ctx, INF), -arr)
