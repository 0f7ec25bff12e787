"""Exact shortcuts for the robustness at time 0, apart from the definition in ``semantics``.

Each rule here returns what ``semantics.evaluate(node, ctx)[..., 0]`` returns, without computing
the whole signal where it can; a node type without a rule falls back to the definition.

- Pointwise connectives at time 0 need their children at time 0 only.
- Past-time operators at time 0 see one sample (``prev`` sees none).
- Under an unbounded ``G`` (or ``F``) a minimum over time is pushed through the tree as far as it
  stays exact: through conjunctions (``min`` commutes with ``min``), negation, predicates whose
  one side does not depend on time (``min_t (e_t - c) = min_t e_t - c``) and monotone functions
  (``min_t sqrt(q_t) = sqrt(min_t q_t)``).
- An expression mixing parameters and signals, like ``(x - cx)**2 + (y - cy)**2``, is expanded
  into parameter coefficients times signal features. Bounds over blocks of time steps rule out
  most blocks for each parameter vector; the remaining steps whose expanded value lies within a
  rounding margin of the best are recomputed from the original expression, and the least of
  those is the result, the same number a plain evaluation gives.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from cospec.stl import ast
from cospec.stl.semantics import (
    CONNECTIVES,
    INF,
    Context,
    eval_expr,
    evaluate,
    full_time,
)

# Elements per temporary array when values depend on both parameters and time.
CHUNK_ELEMENTS = 1 << 21

_FLIP = {"min": "max", "max": "min"}
_FILL = {"min": INF, "max": -INF}


def _time_invariant(e) -> bool:
    return not ast.has_signals(e)


def _const_interval(interval) -> bool:
    return interval is None or (type(interval.lo) is ast.Num and type(interval.hi) is ast.Num)


def _as_reduced(value):
    """A time-invariant (M, 1, 1) value as (M, 1), to combine with (M, N) reductions."""
    return value[..., 0] if np.ndim(value) == 3 else value


def masked_reduce(arr, ctx: Context, op: str) -> np.ndarray:
    """min or max over time of a (M, N, T)-broadcastable value, honouring trace lengths."""
    arr = full_time(arr, ctx)
    if ctx.valid is not None:
        arr = np.where(ctx.valid[None], arr, _FILL[op])
    return arr.min(axis=-1) if op == "min" else arr.max(axis=-1)


def _definition_at_zero(n, ctx: Context):
    return full_time(evaluate(n, ctx), ctx)[..., 0]


# ---------------------------------------------------------------------------- time 0

value_at_zero = ast.Dispatch("robustness at time 0", _definition_at_zero)
"""``value_at_zero(node, ctx)``: robustness at time 0, broadcastable to (M, N)."""


@value_at_zero.register(ast.Const)
def _const(n, ctx):
    return evaluate(n, ctx)


@value_at_zero.register(ast.Pred)
def _pred(n, ctx):
    first = ctx.first_sample()
    return full_time(evaluate(n, first), first)[..., 0]


@value_at_zero.register(*CONNECTIVES)
def _connective(n, ctx):
    return CONNECTIVES[type(n)]([value_at_zero(c, ctx) for c in ast.children(n)])


def _future_at_zero(op: str):
    def rule(n, ctx):
        if n.interval is None:
            return reduce_formula(n.arg, ctx, op)
        if not _const_interval(n.interval):
            return _definition_at_zero(n, ctx)
        a, b = int(n.interval.lo.value), int(n.interval.hi.value)
        if a >= ctx.T:
            return np.float64(_FILL[op])
        arr = full_time(evaluate(n.arg, ctx), ctx)[..., a : b + 1]
        if ctx.valid is not None:
            arr = np.where(ctx.valid[None, :, a : b + 1], arr, _FILL[op])
        return arr.min(axis=-1) if op == "min" else arr.max(axis=-1)

    return rule


value_at_zero.register(ast.Always)(_future_at_zero("min"))
value_at_zero.register(ast.Eventually)(_future_at_zero("max"))


def _past_at_zero(op: str):
    # over [0-b, 0-a]: the sample at 0 when a = 0, else nothing (the neutral element)
    def rule(n, ctx):
        if n.interval is None or n.interval.lo == ast.Num(0.0):
            return value_at_zero(n.arg, ctx)
        if not _const_interval(n.interval):
            return _definition_at_zero(n, ctx)
        return np.float64(_FILL[op])

    return rule


value_at_zero.register(ast.Historically)(_past_at_zero("min"))
value_at_zero.register(ast.Once)(_past_at_zero("max"))


@value_at_zero.register(ast.Since)
def _since(n, ctx):
    # only t' = 0 is in reach, where the left side's range (0, 0] is empty
    if n.interval is None or n.interval.lo == ast.Num(0.0):
        return value_at_zero(n.right, ctx)
    if not _const_interval(n.interval):
        return _definition_at_zero(n, ctx)
    return np.float64(-INF)


@value_at_zero.register(ast.Prev)
def _prev(n, ctx):
    return np.float64(-INF if n.strong else INF)


@value_at_zero.register(ast.Rise)
def _rise(n, ctx):
    return value_at_zero(n.arg, ctx)  # min(-(-inf), arg(0))


@value_at_zero.register(ast.Fall)
def _fall(n, ctx):
    return -value_at_zero(n.arg, ctx)  # min(+inf, -arg(0))


# ---------------------------------------------------------------------------- min/max over time

reduce_formula = ast.Dispatch(
    "reduce over time", lambda n, ctx, op: masked_reduce(evaluate(n, ctx), ctx, op)
)
"""``reduce_formula(node, ctx, op)``: min or max over the whole (valid) time axis."""


@reduce_formula.register(ast.And, ast.Or)
def _reduce_nary(n, ctx, op):
    if (op == "min") != (type(n) is ast.And):
        return masked_reduce(evaluate(n, ctx), ctx, op)
    ufunc = np.minimum if op == "min" else np.maximum
    out = None
    for a in n.args:
        value = reduce_formula(a, ctx, op)
        out = value if out is None else ufunc(out, value)
    return out


@reduce_formula.register(ast.Not)
def _reduce_not(n, ctx, op):
    return -reduce_formula(n.arg, ctx, _FLIP[op])


def _reduce_accumulating(kind: str):
    # min over t of an unbounded suffix (G) or prefix (H) minimum is the minimum of everything
    def rule(n, ctx, op):
        if op == kind and n.interval is None:
            return reduce_formula(n.arg, ctx, op)
        return masked_reduce(evaluate(n, ctx), ctx, op)

    return rule


reduce_formula.register(ast.Always, ast.Historically)(_reduce_accumulating("min"))
reduce_formula.register(ast.Eventually, ast.Once)(_reduce_accumulating("max"))


@reduce_formula.register(ast.Pred)
def _reduce_pred(n, ctx, op):
    if n.op in (">", ">=", "<", "<="):
        greater = n.op in (">", ">=")
        pos, neg = (n.left, n.right) if greater else (n.right, n.left)  # robustness = pos - neg
        if _time_invariant(neg):
            return reduce_expr(pos, ctx, op) - _as_reduced(eval_expr(neg, ctx))
        if _time_invariant(pos):
            return _as_reduced(eval_expr(pos, ctx)) - reduce_expr(neg, ctx, _FLIP[op])
    return masked_reduce(evaluate(n, ctx), ctx, op)


# ---------------------------------------------------------------------------- expressions


def reduce_expr(e, ctx: Context, op: str):
    """min or max over time of an expression, pushed through monotone operations."""
    key = ("expr", e, op)
    if key in ctx.cache:
        return ctx.cache[key]
    if _time_invariant(e):
        result = _as_reduced(eval_expr(e, ctx))
    elif type(e) is ast.Neg:
        result = -reduce_expr(e.arg, ctx, _FLIP[op])
    elif type(e) is ast.Func and e.name in ("sqrt", "exp"):
        inner = reduce_expr(e.arg, ctx, op)
        result = np.sqrt(inner) if e.name == "sqrt" else np.exp(inner)
    elif type(e) is ast.BinOp and e.op in "+-" and _time_invariant(e.right):
        c = _as_reduced(eval_expr(e.right, ctx))
        inner = reduce_expr(e.left, ctx, op)
        result = inner + c if e.op == "+" else inner - c
    elif type(e) is ast.BinOp and e.op == "+" and _time_invariant(e.left):
        result = _as_reduced(eval_expr(e.left, ctx)) + reduce_expr(e.right, ctx, op)
    elif type(e) is ast.BinOp and e.op == "-" and _time_invariant(e.left):
        result = _as_reduced(eval_expr(e.left, ctx)) - reduce_expr(e.right, ctx, _FLIP[op])
    else:
        terms = separable_terms(e) if ctx.P is not None and ast.has_params(e) else None
        if terms is not None:
            result = _reduce_separable(e, terms, ctx, op)
        else:
            result = masked_reduce(eval_expr(e, ctx), ctx, op)
    ctx.cache[key] = result
    return result


# -- expressions that mix parameters and signals

MAX_TERMS = 12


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
    if not ast.has_params(e):
        return [(None, e)]
    if type(e) is ast.Neg:
        inner = _expand(e.arg)
        return None if inner is None else [(_times(ast.Num(-1.0), c), f) for c, f in inner]
    if type(e) is ast.BinOp:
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
    if type(e) is ast.Pow and type(e.exponent) is ast.Num:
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
        if coef is None or not ast.has_params(coef):
            fixed.append((coef, feat))
        else:
            by_feature.setdefault(feat, []).append(coef)
    out = [(_fold_sum(coefs), feat) for feat, coefs in by_feature.items()]
    if fixed:
        out.append((None, _fold_sum([_times(c, f) for c, f in fixed])))
    return tuple(out) if 0 < len(out) <= MAX_TERMS else None


def _fold_sum(items):
    out = items[0]
    for item in items[1:]:
        out = ast.BinOp("+", out, item)
    return out


BLOCK = 25  # time steps per block of the bounds
# Relative rounding margin between the expanded sum and the original expression: far above
# double rounding of a dozen terms (~1e-15), so no step that could be the minimum is dropped.
MARGIN = 1e-9


def _feature_blocks(features: tuple, ctx: Context):
    """Features (K, N, nb, B) over blocks of ``BLOCK`` steps, with their per-block min, max and
    magnitude. Steps past a trace's length (and the padding of the last block) repeat the
    trace's first sample, a real value, so every step of a block is one the trace takes."""
    key = ("feature blocks", features)
    if key in ctx.cache:
        return ctx.cache[key]
    N, T = ctx.N, ctx.T
    nb = -(-T // BLOCK)
    F = np.empty((len(features), N, nb * BLOCK))
    for k, feat in enumerate(features):
        F[k, :, :T] = np.broadcast_to(eval_expr(feat, ctx), (1, N, T))[0]
        F[k, :, T:] = F[k, :, :1]
        if ctx.valid is not None:
            F[k, :, :T] = np.where(ctx.valid, F[k, :, :T], F[k, :, :1])
    F = F.reshape(len(features), N, nb, BLOCK)
    lo, hi = F.min(axis=-1), F.max(axis=-1)
    out = (F, lo, hi, np.maximum(np.abs(lo), np.abs(hi)))
    ctx.cache[key] = out
    return out


def _segments(sorted_keys: np.ndarray):
    """Start of each run of equal keys in a sorted array, and the keys."""
    starts = np.flatnonzero(np.r_[True, sorted_keys[1:] != sorted_keys[:-1]])
    return starts, sorted_keys[starts]


def _reduce_separable(e, terms, ctx: Context, op: str):
    """min or max over time of a parameter-and-signal expression, exactly (see module doc)."""
    M, N, T = ctx.M, ctx.N, ctx.T
    coefs = np.empty((M, len(terms)))
    for k, (coef, _) in enumerate(terms):
        if coef is None:
            coefs[:, k] = 1.0
        else:
            coefs[:, k] = np.broadcast_to(np.asarray(eval_expr(coef, ctx)).reshape(-1), (M,))
    if op == "max":  # max of c.f is -(min of -c.f): find the steps as a minimum
        coefs = -coefs
    F, lo, hi, mag = _feature_blocks(tuple(feat for _, feat in terms), ctx)
    if not (np.isfinite(coefs).all() and np.isfinite(mag).all()):
        return masked_reduce(eval_expr(e, ctx), ctx, op)  # no finite bounds: the plain way
    K, nb = F.shape[0], F.shape[2]
    # per block: a lower bound of c.f, a margin, and c.f at the block's first step (attained)
    lower = np.maximum(coefs, 0) @ lo.reshape(K, -1) + np.minimum(coefs, 0) @ hi.reshape(K, -1)
    scale = np.abs(coefs) @ mag.reshape(K, -1)
    first = coefs @ F[..., 0].reshape(K, -1)
    lower, scale, first = (a.reshape(M, N, nb) for a in (lower, scale, first))
    upper = first.min(axis=-1, keepdims=True)
    margin = MARGIN * scale.max(axis=-1, keepdims=True) + 1e-300
    m_i, n_i, j_i = np.nonzero(lower <= upper + 2 * margin)  # sorted by (m, n)
    # the expanded value at every step of the remaining blocks
    values = np.einsum("ck,kcb->cb", coefs[m_i], F[:, n_i, j_i], optimize=False)
    pair = m_i * N + n_i
    starts, pairs = _segments(pair)
    best = np.minimum.reduceat(values.min(axis=1), starts)
    best_of = np.repeat(best, np.diff(np.r_[starts, len(pair)]))
    near = values <= (best_of + 2 * margin[m_i, n_i, 0])[:, None]
    c_i, b_i = np.nonzero(near)
    t_i = j_i[c_i] * BLOCK + b_i
    t_i = np.where(t_i < T, t_i, 0)  # block padding repeats step 0
    m_s, n_s = m_i[c_i], n_i[c_i]
    if ctx.valid is not None:
        t_i = np.where(ctx.valid[n_s, t_i], t_i, 0)  # invalid steps repeat step 0
    # the original expression at those steps, one (parameter vector, trace, step) per row
    picked = ctx.columns[:, 0, n_s, t_i][:, :, None, None]  # (S, L, 1, 1)
    P = None if ctx.P is None else ctx.P[m_s]
    exact = np.broadcast_to(
        eval_expr(e, Context(picked, P, ctx.param_index, None)), (len(m_s), 1, 1)
    )
    exact = exact[:, 0, 0]
    starts, pairs = _segments(m_s * N + n_s)
    ufunc = np.minimum if op == "min" else np.maximum
    out = np.empty(M * N)
    out[pairs] = ufunc.reduceat(exact, starts)
    return out.reshape(M, N)
