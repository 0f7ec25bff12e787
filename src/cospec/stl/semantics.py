"""Quantitative (robustness) semantics, batched over traces and parameter vectors with numpy.

Every value is an array broadcastable to ``(M, N, T)``: ``M`` parameter vectors, ``N`` traces,
``T`` time steps. Samples past a trace's length are replaced by the neutral element of the
operator that reads them (``+inf`` for a minimum, ``-inf`` for a maximum), which is the same as
truncating the trace there.

At time 0 under an unbounded ``G`` (or ``F``), a minimum over time is pushed through the tree
as far as it stays exact: through conjunctions (``min`` commutes with ``min``), negation
(``min`` becomes ``max``), predicates whose one side does not depend on time
(``min_t (e_t - c) = min_t e_t - c``) and monotone functions (``min_t sqrt(q_t) =
sqrt(min_t q_t)``). So for the paper's templates the reduction over time runs once per trace on
the signal expression, and each parameter vector costs ``O(N)`` instead of ``O(N T)``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from cospec.stl import ast

INF = np.inf

# Elements per temporary array when values depend on both parameters and time.
CHUNK_ELEMENTS = 1 << 21


@dataclass
class Context:
    """What one evaluation reads: signals, parameter vectors and which samples are real."""

    X: np.ndarray  # (N, T, S)
    P: np.ndarray | None  # (M, k) or None
    param_index: dict[str, int]
    valid: np.ndarray | None  # (N, T) bool, None when every sample is real
    cache: dict = field(default_factory=dict)

    @property
    def T(self) -> int:
        return self.X.shape[1]

    def first_sample(self) -> Context:
        return Context(self.X[:, :1], self.P, self.param_index, None)


# ---------------------------------------------------------------------------- expressions


def _time_invariant(e) -> bool:
    return not any(isinstance(n, ast.Signal) for n in ast.walk(e))


def eval_expr(e, ctx: Context):
    """Value of an arithmetic expression, broadcastable to (M, N, T)."""
    if isinstance(e, ast.Num):
        return np.float64(e.value)
    if isinstance(e, ast.Signal):
        return ctx.X[None, :, :, e.index]
    if isinstance(e, ast.Param):
        return ctx.P[:, ctx.param_index[e.name], None, None]
    if isinstance(e, ast.Neg):
        return -eval_expr(e.arg, ctx)
    if isinstance(e, ast.BinOp):
        left, right = eval_expr(e.left, ctx), eval_expr(e.right, ctx)
        if e.op == "+":
            return left + right
        if e.op == "-":
            return left - right
        if e.op == "*":
            return left * right
        return left / right
    if isinstance(e, ast.Func):
        arg = eval_expr(e.arg, ctx)
        if e.name == "abs":
            return np.abs(arg)
        if e.name == "sqrt":
            return np.sqrt(arg)
        return np.exp(arg)
    if isinstance(e, ast.Pow):
        return np.power(eval_expr(e.base, ctx), eval_expr(e.exponent, ctx))
    raise TypeError(f"not an expression node: {e!r}")


def _masked_reduce(arr, ctx: Context, op: str) -> np.ndarray:
    """min or max over time of a (M, N, T)-broadcastable value, honouring trace lengths."""
    arr = _full_time(arr, ctx)
    if ctx.valid is not None:
        arr = np.where(ctx.valid[None], arr, INF if op == "min" else -INF)
    return arr.min(axis=-1) if op == "min" else arr.max(axis=-1)


_FLIP = {"min": "max", "max": "min"}


def reduce_expr(e, ctx: Context, op: str):
    """min or max over time of an expression, pushed through monotone operations."""
    key = ("expr", e, op)
    if key in ctx.cache:
        return ctx.cache[key]
    if _time_invariant(e):
        value = eval_expr(e, ctx)
        value = value[..., 0] if np.ndim(value) == 3 else value
        result = value
    elif isinstance(e, ast.Neg):
        result = -reduce_expr(e.arg, ctx, _FLIP[op])
    elif isinstance(e, ast.Func) and e.name in ("sqrt", "exp"):
        inner = reduce_expr(e.arg, ctx, op)
        result = np.sqrt(inner) if e.name == "sqrt" else np.exp(inner)
    elif isinstance(e, ast.BinOp) and e.op in "+-" and _time_invariant(e.right):
        c = _as_reduced(eval_expr(e.right, ctx))
        inner = reduce_expr(e.left, ctx, op)
        result = inner + c if e.op == "+" else inner - c
    elif isinstance(e, ast.BinOp) and e.op == "+" and _time_invariant(e.left):
        result = _as_reduced(eval_expr(e.left, ctx)) + reduce_expr(e.right, ctx, op)
    elif isinstance(e, ast.BinOp) and e.op == "-" and _time_invariant(e.left):
        result = _as_reduced(eval_expr(e.left, ctx)) - reduce_expr(e.right, ctx, _FLIP[op])
    else:
        result = _masked_reduce(eval_expr(e, ctx), ctx, op)
    ctx.cache[key] = result
    return result


def _as_reduced(value):
    """A time-invariant (M, 1, 1) value as (M, 1), to combine with (M, N) reductions."""
    return value[..., 0] if np.ndim(value) == 3 else value


# ---------------------------------------------------------------------------- formulas


def _full_time(arr, ctx: Context) -> np.ndarray:
    arr = np.asarray(arr, dtype=np.float64)
    shape = (1,) * (3 - arr.ndim) + arr.shape
    return np.broadcast_to(arr.reshape(shape), shape[:2] + (ctx.T,))


def _neutral(arr, ctx: Context, fill: float) -> np.ndarray:
    arr = _full_time(arr, ctx)
    if ctx.valid is None:
        return arr
    return np.where(ctx.valid[None], arr, fill)


def _shift(arr: np.ndarray, k: int, fill: float) -> np.ndarray:
    """out[..., t] = arr[..., t + k], ``fill`` past the end."""
    if k == 0:
        return arr
    out = np.full(arr.shape, fill)
    if k < arr.shape[-1]:
        out[..., : arr.shape[-1] - k] = arr[..., k:]
    return out


def _window(arr: np.ndarray, a: int, b: int, op: str) -> np.ndarray:
    """out[t] = op of arr over [t+a, t+b], truncated at the end (empty: the neutral element)."""
    fill = INF if op == "min" else -INF
    ufunc = np.minimum if op == "min" else np.maximum
    T = arr.shape[-1]
    shifted = _shift(arr, a, fill)
    width = b - a + 1
    pad = np.full(arr.shape[:-1] + (width - 1,), fill)
    cur = np.concatenate([shifted, pad], axis=-1)
    span = 1
    while 2 * span <= width:
        cur = ufunc(cur[..., :-span], cur[..., span:])
        span *= 2
    return ufunc(cur[..., :T], cur[..., width - span : width - span + T])


def _until(left: np.ndarray, right: np.ndarray, interval) -> np.ndarray:
    """Strict until over full (M, N, T) arrays already made neutral past each trace's end."""
    if interval is None:
        # U(t) = max(right_t, min(left_t, U(t+1))): a suffix scan of the maps
        # u -> max(A, min(B, u)), which compose associatively, in log2(T) vector steps.
        A = np.array(right, dtype=np.float64, copy=True)
        B = np.array(left, dtype=np.float64, copy=True)
        T, d = A.shape[-1], 1
        while d < T:
            new_a = np.maximum(A[..., :-d], np.minimum(B[..., :-d], A[..., d:]))
            new_b = np.minimum(B[..., :-d], B[..., d:])
            A[..., :-d] = new_a
            B[..., :-d] = new_b
            d *= 2
        return A
    a, b = interval
    best = np.full(np.broadcast_shapes(left.shape, right.shape), -INF)
    left_min = np.full(best.shape, INF)  # min of left over [t, t + k)
    for k in range(b + 1):
        if k >= a:
            best = np.maximum(best, np.minimum(_shift(right, k, -INF), left_min))
        left_min = np.minimum(left_min, _shift(left, k, INF))
    return best


def eval_formula(node, ctx: Context) -> np.ndarray:
    """Robustness signal of a formula at every time step, broadcastable to (M, N, T)."""
    if isinstance(node, ast.Const):
        return np.float64(INF if node.value else -INF)
    if isinstance(node, ast.Pred):
        left, right = eval_expr(node.left, ctx), eval_expr(node.right, ctx)
        return right - left if node.op in ("<", "<=") else left - right
    if isinstance(node, ast.Not):
        return -eval_formula(node.arg, ctx)
    if isinstance(node, ast.And):
        return _fold(np.minimum, (eval_formula(a, ctx) for a in node.args))
    if isinstance(node, ast.Or):
        return _fold(np.maximum, (eval_formula(a, ctx) for a in node.args))
    if isinstance(node, ast.Implies):
        return np.maximum(-eval_formula(node.left, ctx), eval_formula(node.right, ctx))
    if isinstance(node, (ast.Always, ast.Eventually)):
        op = "min" if isinstance(node, ast.Always) else "max"
        fill = INF if op == "min" else -INF
        arr = _neutral(eval_formula(node.arg, ctx), ctx, fill)
        if node.interval is None:
            acc = np.minimum if op == "min" else np.maximum
            return acc.accumulate(arr[..., ::-1], axis=-1)[..., ::-1]
        return _window(arr, node.interval[0], node.interval[1], op)
    if isinstance(node, ast.Until):
        left = _neutral(eval_formula(node.left, ctx), ctx, INF)
        right = _neutral(eval_formula(node.right, ctx), ctx, -INF)
        left, right = np.broadcast_arrays(left, right)
        return _until(left, right, node.interval)
    raise TypeError(f"not a formula node: {node!r}")


def _fold(ufunc, arrays):
    it = iter(arrays)
    out = next(it)
    for arr in it:
        out = ufunc(out, arr)
    return out


def reduce_formula(node, ctx: Context, op: str):
    """min or max over the whole (valid) time axis of a formula's robustness signal."""
    if op == "min" and isinstance(node, ast.And) or op == "max" and isinstance(node, ast.Or):
        ufunc = np.minimum if op == "min" else np.maximum
        return _fold(ufunc, (reduce_formula(a, ctx, op) for a in node.args))
    if isinstance(node, ast.Not):
        return -reduce_formula(node.arg, ctx, _FLIP[op])
    unbounded_same = ast.Always if op == "min" else ast.Eventually
    if isinstance(node, unbounded_same) and node.interval is None:
        # the minimum over t of suffix minima is the minimum over everything
        return reduce_formula(node.arg, ctx, op)
    if isinstance(node, ast.Pred):
        greater = node.op in (">", ">=")
        pos, neg = (node.left, node.right) if greater else (node.right, node.left)
        # robustness = pos - neg
        if _time_invariant(neg):
            return reduce_expr(pos, ctx, op) - _as_reduced(eval_expr(neg, ctx))
        if _time_invariant(pos):
            return _as_reduced(eval_expr(pos, ctx)) - reduce_expr(neg, ctx, _FLIP[op])
    return _masked_reduce(eval_formula(node, ctx), ctx, op)


def value_at_zero(node, ctx: Context):
    """Robustness at time 0, broadcastable to (M, N)."""
    if isinstance(node, ast.Const):
        return eval_formula(node, ctx)
    if isinstance(node, ast.Pred):
        first = ctx.first_sample()
        return _full_time(eval_formula(node, first), first)[..., 0]
    if isinstance(node, ast.Not):
        return -value_at_zero(node.arg, ctx)
    if isinstance(node, ast.And):
        return _fold(np.minimum, (value_at_zero(a, ctx) for a in node.args))
    if isinstance(node, ast.Or):
        return _fold(np.maximum, (value_at_zero(a, ctx) for a in node.args))
    if isinstance(node, ast.Implies):
        return np.maximum(-value_at_zero(node.left, ctx), value_at_zero(node.right, ctx))
    if isinstance(node, (ast.Always, ast.Eventually)):
        op = "min" if isinstance(node, ast.Always) else "max"
        if node.interval is None:
            return reduce_formula(node.arg, ctx, op)
        a, b = node.interval
        if a >= ctx.T:
            return np.float64(INF if op == "min" else -INF)
        arr = _full_time(eval_formula(node.arg, ctx), ctx)[..., a : b + 1]
        if ctx.valid is not None:
            arr = np.where(ctx.valid[None, :, a : b + 1], arr, INF if op == "min" else -INF)
        return arr.min(axis=-1) if op == "min" else arr.max(axis=-1)
    return _full_time(eval_formula(node, ctx), ctx)[..., 0]
