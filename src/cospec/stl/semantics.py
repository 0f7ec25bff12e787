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
from functools import lru_cache

import numpy as np

from cospec.stl import ast

INF = np.inf

# Elements per temporary array when values depend on both parameters and time.
CHUNK_ELEMENTS = 1 << 21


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

    def first_sample(self) -> Context:
        return Context(self.columns[..., :1], self.P, self.param_index, None)


# ---------------------------------------------------------------------------- expressions


def _time_invariant(e) -> bool:
    return not any(isinstance(n, ast.Signal) for n in ast.walk(e))


def eval_expr(e, ctx: Context):
    """Value of an arithmetic expression, broadcastable to (M, N, T)."""
    if isinstance(e, ast.Num):
        return np.float64(e.value)
    if isinstance(e, ast.Signal):
        return ctx.columns[e.index]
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
        result = _as_reduced(eval_expr(e, ctx))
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
        terms = separable_terms(e) if ctx.P is not None and _has_params(e) else None
        if terms is not None:
            result = _reduce_separable(e, terms, ctx, op)
        else:
            result = _masked_reduce(eval_expr(e, ctx), ctx, op)
    ctx.cache[key] = result
    return result


# -- expressions that mix parameters and signals

MAX_TERMS = 12


def _has_params(e) -> bool:
    return any(isinstance(n, ast.Param) for n in ast.walk(e))


def _times(a, b):
    """Product of two coefficients or features (None stands for the constant 1)."""
    if a is None:
        return b
    if b is None:
        return a
    return ast.BinOp("*", a, b)


def _expand(e):
    """``e`` as a list of (coefficient, feature) terms: coefficients depend on parameters only,
    features on signals only (None for 1). None when ``e`` does not split that way."""
    if _time_invariant(e):
        return [(e, None)]
    if not _has_params(e):
        return [(None, e)]
    if isinstance(e, ast.Neg):
        inner = _expand(e.arg)
        return None if inner is None else [(_times(ast.Num(-1.0), c), f) for c, f in inner]
    if isinstance(e, ast.BinOp):
        if e.op == "/" and _time_invariant(e.right):
            inner = _expand(e.left)
            if inner is None:
                return None
            return [(ast.BinOp("/", c if c is not None else ast.Num(1.0), e.right), f)
                    for c, f in inner]  # fmt: skip
        left, right = _expand(e.left), _expand(e.right)
        if left is None or right is None:
            return None
        if e.op == "+":
            return left + right
        if e.op == "-":
            return left + [(_times(ast.Num(-1.0), c), f) for c, f in right]
        if e.op == "*":
            terms = [(_times(cl, cr), _times(fl, fr)) for cl, fl in left for cr, fr in right]
            return terms if len(terms) <= 4 * MAX_TERMS else None
        return None
    if isinstance(e, ast.Pow) and isinstance(e.exponent, ast.Num):
        k = e.exponent.value
        if float(k).is_integer() and 1 <= k <= 4:
            base = _expand(e.base)
            if base is None:
                return None
            terms = base
            for _ in range(int(k) - 1):
                terms = [(_times(c1, c2), _times(f1, f2)) for c1, f1 in terms for c2, f2 in base]
            return terms
    return None


@lru_cache(maxsize=256)
def separable_terms(e):
    """``e`` as sum_k coef_k(params) * feature_k(signals), grouped, or None.

    Terms whose coefficient is a plain number are folded into one feature; the constant term is
    dropped (it does not move the arg-min/arg-max over time).
    """
    terms = _expand(e)
    if terms is None:
        return None
    fixed = []  # (number, feature): coefficient without parameters
    by_feature: dict = {}
    for coef, feat in terms:
        if feat is None:
            continue
        if coef is None or not _has_params(coef):
            fixed.append((coef, feat))
        else:
            by_feature.setdefault(feat, []).append(coef)
    out = [(_fold_sum(coefs), feat) for feat, coefs in by_feature.items()]
    if fixed:
        fixed_feature = _fold_sum([_times(c, f) for c, f in fixed])
        out.append((None, fixed_feature))
    return tuple(out) if 0 < len(out) <= MAX_TERMS else None


def _fold_sum(items):
    out = items[0]
    for item in items[1:]:
        out = ast.BinOp("+", out, item)
    return out


def _reduce_separable(e, terms, ctx: Context, op: str):
    """min or max over time of a parameter-and-signal expression.

    The arg-min over time is found with one matrix product of the coefficients (M, K) by the
    features (K, N*T); the value is then recomputed exactly from the original expression at
    that time step, so results match a plain evaluation.
    """
    M = ctx.P.shape[0]
    N, T = ctx.columns.shape[2], ctx.T
    coefs = np.empty((M, len(terms)))
    for k, (coef, _) in enumerate(terms):
        if coef is None:
            coefs[:, k] = 1.0
        else:
            coefs[:, k] = np.broadcast_to(np.asarray(eval_expr(coef, ctx)).reshape(-1), (M,))
    fkey = ("features", tuple(feat for _, feat in terms))
    feats = ctx.cache.get(fkey)
    if feats is None:  # shared by every expression with the same features (e.g. each hazard)
        feats = np.empty((len(terms), N * T))
        for k, (_, feat) in enumerate(terms):
            feats[k] = np.broadcast_to(eval_expr(feat, ctx), (1, N, T)).reshape(-1)
        ctx.cache[fkey] = feats
    approx = (coefs @ feats).reshape(M, N, T)
    if ctx.valid is not None:
        approx[:, ~ctx.valid] = np.inf if op == "min" else -np.inf
    idx = approx.argmin(axis=-1) if op == "min" else approx.argmax(axis=-1)
    picked = ctx.columns[:, 0, np.arange(N)[None, :], idx][..., None]  # (S, M, N, 1)
    exact = eval_expr(e, Context(picked, ctx.P, ctx.param_index, None))
    return np.broadcast_to(exact, (M, N, 1))[..., 0]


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
    if isinstance(node, CONNECTIVES):
        return _connective(node, [eval_formula(c, ctx) for c in ast.children(node)])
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


CONNECTIVES = (ast.Not, ast.And, ast.Or, ast.Implies)


def _connective(node, values: list):
    """Robustness of a Boolean connective from its children's robustness values."""
    if isinstance(node, ast.Not):
        return -values[0]
    if isinstance(node, ast.And):
        return _fold(np.minimum, values)
    if isinstance(node, ast.Or):
        return _fold(np.maximum, values)
    return np.maximum(-values[0], values[1])  # implies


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
    if isinstance(node, CONNECTIVES):  # pointwise: time 0 of the children is enough
        return _connective(node, [value_at_zero(c, ctx) for c in ast.children(node)])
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
