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
  into parameter coefficients times signal features. One float32 matrix product ranks the
  steps of every trace for every parameter vector; the original expression is then evaluated
  at the best-ranked step and at every step ranked within a bound on the rounding error of
  it, so near-ties are settled by the original expression and the result is exact.
- For a batch of parameter vectors, children of a conjunction (disjunction) that come down to
  the closest approach to a parametric point (the goal template's hazards) are first
  bracketed from one exact pass over an anchor point per child; a child that provably cannot
  decide the min (max) for a vector and trace is not ranked there (section "distances").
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
#
# A "step" says how the min (or max) over time of a node passes to one child: the child, the
# reduction it takes (the same or flipped), whether it is an expression, and how the child's
# reduction gives the node's. ``reduce_formula`` and ``reduce_expr`` follow the steps; where a
# node has none, its whole signal is reduced. The same steps tell ``_prefetch_separable`` which
# expressions a conjunction's children come down to.

formula_step = ast.Dispatch("reduction step of a formula", lambda n, op: None)
expr_step = ast.Dispatch("reduction step of an expression", lambda e, op: None)


def _negate(value, ctx):
    return -value


@formula_step.register(ast.Not)
def _not_step(n, op):
    return n.arg, _FLIP[op], False, _negate


def _accumulating_step(kind: str):
    # min over t of an unbounded suffix (G) or prefix (H) minimum is the minimum of everything
    def step(n, op):
        if op == kind and n.interval is None:
            return n.arg, op, False, lambda value, ctx: value
        return None

    return step


formula_step.register(ast.Always, ast.Historically)(_accumulating_step("min"))
formula_step.register(ast.Eventually, ast.Once)(_accumulating_step("max"))


@formula_step.register(ast.Pred)
def _pred_step(n, op):
    if n.op not in (">", ">=", "<", "<="):
        return None
    pos, neg = (n.left, n.right) if n.op in (">", ">=") else (n.right, n.left)  # pos - neg
    if _time_invariant(neg):
        return pos, op, True, lambda value, ctx: value - _as_reduced(eval_expr(neg, ctx))
    if _time_invariant(pos):
        return neg, _FLIP[op], True, lambda value, ctx: _as_reduced(eval_expr(pos, ctx)) - value
    return None


@expr_step.register(ast.Neg)
def _neg_step(e, op):
    return e.arg, _FLIP[op], True, _negate


_MONOTONE = {"sqrt": np.sqrt, "exp": np.exp}


@expr_step.register(ast.Func)
def _func_step(e, op):
    f = _MONOTONE.get(e.name)
    return None if f is None else (e.arg, op, True, lambda value, ctx: f(value))


@expr_step.register(ast.BinOp)
def _binop_step(e, op):
    if e.op not in "+-":
        return None
    if _time_invariant(e.right):
        if e.op == "+":
            return e.left, op, True, lambda value, ctx: value + _as_reduced(eval_expr(e.right, ctx))
        return e.left, op, True, lambda value, ctx: value - _as_reduced(eval_expr(e.right, ctx))
    if _time_invariant(e.left):
        if e.op == "+":
            return e.right, op, True, lambda value, ctx: _as_reduced(eval_expr(e.left, ctx)) + value
        return (
            e.right,
            _FLIP[op],
            True,
            lambda value, ctx: _as_reduced(eval_expr(e.left, ctx)) - value,
        )
    return None


def _follow(step, ctx: Context):
    child, child_op, is_expr, outer = step
    return outer((reduce_expr if is_expr else reduce_formula)(child, ctx, child_op), ctx)


def _reduce_by_step(n, ctx, op):
    step = formula_step(n, op)
    if step is None:
        return masked_reduce(evaluate(n, ctx), ctx, op)
    return _follow(step, ctx)


reduce_formula = ast.Dispatch("reduce over time", _reduce_by_step)
"""``reduce_formula(node, ctx, op)``: min or max over the whole (valid) time axis."""


@reduce_formula.register(ast.And, ast.Or)
def _reduce_nary(n, ctx, op):
    if (op == "min") != (type(n) is ast.And):
        return masked_reduce(evaluate(n, ctx), ctx, op)
    ufunc = np.minimum if op == "min" else np.maximum
    out, rest = _reduce_distances(n.args, ctx, op)
    _prefetch_separable(rest, ctx, op)
    for a in rest:
        value = reduce_formula(a, ctx, op)
        out = value if out is None else ufunc(out, value)
    return out


# ---------------------------------------------------------------------------- distances
#
# Children of a conjunction (under min) or disjunction (under max) that come down to the
# closest approach of the trace to a parametric point, min over t of sum_j (s_j - a_j)**2 with
# each a_j free of signals (the goal template's hazards), are reduced together for a batch of
# parameter vectors by the compiled search of ``closest.py``, which picks the closest step of
# each trace; the original expression is evaluated there (and, where the search saw a near-tie,
# at every step), so the result is the number a plain evaluation gives. When the children are
# one formula of their distance, all of a vector's points are searched at once. Otherwise each
# child is searched on its own, after brackets: per child i, the points a_i of all vectors are
# bracketed by one anchor point; the closest approach to the anchor, D_i, is found once, and
# then for vector m the closest approach to a_mi lies within D_i -+ |a_mi - anchor_i| (the
# distance to a set moves no faster than the point), while the value at the step closest to
# the anchor is an upper end. Mapped through the (monotone) steps from the child down to the
# distance, these brackets bound each child's value, and a child whose bracket cannot reach the
# best bound of another child is not searched for that vector and trace: it cannot change the
# min (max).

# Batches smaller than this, or shorter traces, are ranked instead (the search's anchor pass
# costs about what ranking one vector does; measured in docs/stl.md).
DISTANCE_MIN_VECTORS = 2
DISTANCE_MIN_STEPS = 64
# Relative allowance for rounding in the brackets (far more than the few ulps they take).
DISTANCE_SLACK = 2.0**-30
# Bound, against ``_abs_bound``, on the float64 rounding of a sum of a few squares.
ROUNDING64 = 2.0**-40


def _square_of_difference(term):
    """(signal, offset) when ``term`` is ``(s - a)**2``, ``pow(s - a, 2)``, ``(s - a) * (s - a)``
    or the same with ``a - s``, ``a`` free of signals; else None."""
    if type(term) is ast.Pow and term.exponent == ast.Num(2.0):
        base = term.base
    elif type(term) is ast.BinOp and term.op == "*" and term.left == term.right:
        base = term.left
    else:
        return None
    if type(base) is not ast.BinOp or base.op != "-":
        return None
    for s, a in ((base.left, base.right), (base.right, base.left)):
        if type(s) is ast.Signal and _time_invariant(a):
            return s, a
    return None


@lru_cache(maxsize=256)
def squared_distance(e):
    """``e`` as ``sum_j (s_j - a_j)**2`` over distinct signals: ((signal, offset), ...) or None."""
    terms, stack = [], [e]
    while stack:
        t = stack.pop()
        if type(t) is ast.BinOp and t.op == "+":
            stack += [t.right, t.left]
        else:
            terms.append(t)
    pairs = [_square_of_difference(t) for t in terms]
    if any(p is None for p in pairs) or len({p[0] for p in pairs}) != len(pairs):
        return None
    if not any(ast.has_params(a) for _, a in pairs):
        return None
    return tuple(sorted(pairs, key=lambda pair: pair[0].index))


def pairs_signals(pairs) -> tuple:
    """The signals a squared distance reads, in column order."""
    return tuple(s.index for s, _ in pairs)


def _chain(n, op: str):
    """The expression that reducing formula ``n`` by ``op`` comes down to, its reduction, and
    the functions (outermost first) that turn that reduction back into ``n``'s; else None."""
    outers, is_expr = [], False
    while True:
        step = (
            None
            if is_expr and _time_invariant(n)
            else (expr_step if is_expr else formula_step)(n, op)
        )
        if step is None:
            break
        n, op, is_expr, outer = step
        outers.append(outer)
    return (n, op, outers) if is_expr else None


def _through(outers, value, ctx: Context):
    for outer in reversed(outers):
        value = outer(value, ctx)
    return value


@lru_cache(maxsize=256)
def _distance_children(children: tuple, op: str):
    """The children that come down to a squared distance to a parametric point, as (distance,
    steps back up, (signal, offset) pairs, expansion), and the others; no distance children
    unless at least two, over the same signals. Third: whether those children are one formula
    of their distance (the same tree once the distance is taken out, like the goal template's
    hazards of one radius), so that the min (max) over them is that formula of the smallest
    distance."""
    found, rest, shapes = [], [], set()
    for child in children:
        chain = _chain(child, op)
        pairs = None if chain is None or chain[1] != "min" else squared_distance(chain[0])
        terms = None if pairs is None else separable_terms(chain[0])
        if terms is None:
            rest.append(child)
        else:
            found.append((chain[0], chain[2], pairs, terms))
            shapes.add(_without(child, chain[0]))
    if len(found) < 2 or len({pairs_signals(pairs) for _, _, pairs, _ in found}) != 1:
        return (), children, False
    return tuple(found), tuple(rest), len(shapes) == 1


_DISTANCE = ast.Param(" distance")  # not a parsable name


def _without(tree, part):
    """``tree`` with every occurrence of ``part`` replaced by one placeholder."""
    return _DISTANCE if tree == part else ast.rebuild(tree, lambda c: _without(c, part))


def _reduce_distances(children, ctx: Context, op: str):
    """The min (max) over ``children`` of those that come down to the closest approach to a
    parametric point (the section's comment), and the children left to reduce otherwise."""
    if ctx.P is None or ctx.M < DISTANCE_MIN_VECTORS or ctx.T < DISTANCE_MIN_STEPS:
        return None, list(children)
    found, rest, alike = _distance_children(tuple(children), op)
    if not found:
        return None, list(children)
    points = _points(found, ctx)
    samples = ctx.columns[list(pairs_signals(found[0][2])), 0]  # (S, N, T)
    real = samples if ctx.valid is None else samples[:, ctx.valid]
    if not (np.isfinite(points).all() and np.isfinite(real).all()):
        return None, list(children)  # NaN or inf: the ranking path settles them exactly
    if alike:  # one search over all the points: the smallest distance decides
        value = _closest_values(found, points, samples, None, None, ctx, union=True)[0]
        return _through(found[0][1], value, ctx), list(rest)
    anchors = _anchors(points)
    if _brackets_pay(anchors):
        keep, start = _kept(found, anchors, samples, ctx, op)
    else:
        keep, start = np.ones((len(found), ctx.M, ctx.N), dtype=bool), None
    values = _closest_values(found, points, samples, keep, start, ctx)
    ufunc = np.minimum if op == "min" else np.maximum
    out = None
    for i, (_, outers, _, _) in enumerate(found):
        value = np.where(keep[i], _through(outers, values[i], ctx), _FILL[op])
        out = value if out is None else ufunc(out, value)
    return out, list(rest)


def _points(found, ctx: Context) -> np.ndarray:
    """(H, M, S): each child's parametric point for each vector, in its signals' order."""
    return np.array(
        [
            [np.broadcast_to(_as_reduced(eval_expr(a, ctx)), (ctx.M, 1))[:, 0] for _, a in pairs]
            for _, _, pairs, _ in found
        ]
    ).transpose(0, 2, 1)


def _closest_values(found, points, samples, keep, start, ctx: Context, union=False):
    """(H, M, N): each kept child's distance at its closest step, as the definition computes
    it; ``union``: (1, M, N), the smallest over the children. ``closest.closest_steps`` picks
    the steps; where another step came within rounding of the one picked, the distance is
    evaluated at every step of that trace (of every child, for ``union``). ``start`` (H, N) or
    None: the step of each trace to try first for each child."""
    from cospec.stl.closest import closest_steps  # numba: imported on first use

    hpick, tpick, close, _ = closest_steps(
        np.moveaxis(samples, 0, -1), ctx.valid, points, keep, start, union
    )
    if keep is None:
        keep = np.ones(hpick.shape, dtype=bool)
    out = np.full(keep.shape, INF)
    for r in range(len(keep)):
        children = range(len(found)) if union else (r,)
        for i in children:
            m, n = np.nonzero(keep[r] & (hpick[r] == i) & ~close[r])
            if len(m):
                picked = ctx.columns[:, 0, n, tpick[r][m, n]][:, :, None, None]  # (S, E, 1, 1)
                values = eval_expr(found[i][0], Context(picked, ctx.P[m], ctx.param_index, None))
                out[r, m, n] = np.broadcast_to(values, (len(m), 1, 1))[:, 0, 0]
        m, n = np.nonzero(keep[r] & close[r])
        if not len(m):
            continue
        whole = ctx.columns[:, 0, n][:, :, None, :]  # (S, E, 1, T)
        for i in children:
            values = eval_expr(found[i][0], Context(whole, ctx.P[m], ctx.param_index, None))
            values = np.broadcast_to(values, (len(m), 1, ctx.T))[:, 0]
            if ctx.valid is not None:
                values = np.where(ctx.valid[n], values, INF)
            out[r, m, n] = np.minimum(out[r, m, n], values.min(axis=-1))
    return out


def _anchors(points: np.ndarray):
    """Per child: the anchor point (the middle of the box around its points over the vectors)
    as a list of coordinates, and each vector's distance from it (M,)."""
    out = []
    for coords in points:  # (M, S)
        centre = (coords.min(axis=0) + coords.max(axis=0)) / 2
        out.append((list(centre), np.sqrt(((coords - centre) ** 2).sum(axis=1))))
    return out


def _brackets_pay(anchors) -> bool:
    """Whether the vectors' points sit close enough to their anchors, against how far apart
    the anchors are, for the brackets to tell the children apart (a guess from the parameters
    alone; either way the result is exact)."""
    centres = np.array([centre for centre, _ in anchors])
    apart = np.sqrt(((centres[:, None] - centres[None]) ** 2).sum(-1))
    np.fill_diagonal(apart, INF)
    offsets = np.concatenate([offset for _, offset in anchors])
    return bool(np.median(offsets) < np.median(apart.min(axis=1)))


def _kept(found, anchors, samples, ctx: Context, op: str):
    """(H, M, N): False where the brackets show child i cannot decide the min (max); and the
    step of each trace closest to each child's anchor (H, N)."""
    with np.errstate(invalid="ignore", over="ignore"):
        # each (H, M, N): the closest approach lies within
        low, high, start = _brackets(found, anchors, samples, ctx)
    lo = [_through(outers, low[i], ctx) for i, (_, outers, _, _) in enumerate(found)]
    hi = [_through(outers, high[i], ctx) for i, (_, outers, _, _) in enumerate(found)]
    if op == "max":  # each child's value falls as the distance grows
        lo, hi = hi, lo
        best = np.max(lo, axis=0)  # some child reaches at least this
        slack = DISTANCE_SLACK * np.abs(best) + 1e-300
        return np.stack([~(h < best - slack) for h in hi]), start
    best = np.min(hi, axis=0)  # some child reaches at most this
    slack = DISTANCE_SLACK * np.abs(best) + 1e-300
    return np.stack([~(low > best + slack) for low in lo]), start


def _brackets(found, anchors, samples, ctx: Context):
    """Lower and upper ends (H, M, N) of each child's closest approach (its expression's min
    over time), from one pass over the anchors (section comment); and the step of each trace
    closest to each anchor (H, N), -1 where none is valid."""
    from cospec.stl.closest import closest_steps

    M, N = ctx.M, ctx.N
    centres = np.array([centre for centre, _ in anchors])[:, None, :]  # (H, 1, S)
    _, idx, _, closest = closest_steps(np.moveaxis(samples, 0, -1), ctx.valid, centres)
    start, closest = idx[:, 0], closest[:, 0]  # (H, N); no valid step: -1, inf
    idx = np.maximum(start, 0)
    grow, shrink = 1 + DISTANCE_SLACK, 1 - DISTANCE_SLACK
    low, high = [], []
    traces = np.arange(N)[None, :]
    for i, (core, _, pairs, _) in enumerate(found):
        bound = _abs_bound(core, ctx)
        # computed squares are off the real ones by at most ROUNDING64 * sum_j (|s_j| + |z_j|)**2
        # over the trace's largest sample and the anchor's coordinates z
        scale = sum((_largest_sample(ctx) + abs(z)) ** 2 for z in anchors[i][0])
        real = closest[i] - ROUNDING64 * scale
        reach = np.sqrt(np.maximum(real, 0.0)) * shrink - anchors[i][1][:, None] * grow  # (M, N)
        real = (np.maximum(reach, 0.0) * shrink) ** 2 * shrink
        low.append(np.maximum(real - ROUNDING64 * bound, 0.0))
        # the value at the anchor's closest step (as numpy computes it, within the rounding)
        at_step = 0.0
        for s, a in pairs:
            diff = ctx.columns[s.index, 0, traces, idx[i][None]] - _as_reduced(eval_expr(a, ctx))
            at_step = at_step + diff * diff
        high.append(np.broadcast_to(at_step + 2 * ROUNDING64 * bound, (M, N)))
    return np.array(low), np.array(high), start


# ---------------------------------------------------------------------------- expressions


def reduce_expr(e, ctx: Context, op: str):
    """min or max over time of an expression, pushed through monotone operations."""
    key = ("expr", e, op)
    if key in ctx.cache:
        return ctx.cache[key]
    step = None if _time_invariant(e) else expr_step(e, op)
    if _time_invariant(e):
        result = _as_reduced(eval_expr(e, ctx))
    elif step is not None:
        result = _follow(step, ctx)
    else:
        rank = ctx.P is not None and ctx.T >= RANK_MIN_STEPS and ast.has_params(e)
        terms = separable_terms(e) if rank else None
        if terms is not None:
            result = _reduce_separable([(e, terms)], ctx, op)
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


_expand_mixed = ast.Dispatch("expand into coefficients and features", lambda e: None)


def _expand(e):
    """``e`` as a list of (coefficient, feature) terms: coefficients depend on parameters only,
    features on signals only (None for 1). None when ``e`` does not split that way."""
    if _time_invariant(e):
        return [(e, None)]
    if not ast.has_params(e):
        return [(None, e)]
    return _expand_mixed(e)


def _negated(terms):
    return [(_times(ast.Num(-1.0), c), f) for c, f in terms]


@_expand_mixed.register(ast.Neg)
def _expand_neg(e):
    inner = _expand(e.arg)
    return None if inner is None else _negated(inner)


@_expand_mixed.register(ast.BinOp)
def _expand_binop(e):
    if e.op == "/":
        if not _time_invariant(e.right):
            return None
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
        return left + _negated(right)
    terms = [(_times(cl, cr), _times(fl, fr)) for cl, fl in left for cr, fr in right]  # *
    return terms if len(terms) <= 4 * MAX_TERMS else None


@_expand_mixed.register(ast.Pow)
def _expand_pow(e):
    k = e.exponent
    if type(k) is not ast.Num or not float(k.value).is_integer() or not 1 <= k.value <= 4:
        return None
    base = _expand(e.base)
    if base is None:
        return None
    terms = base
    for _ in range(int(k.value) - 1):
        terms = [(_times(c1, c2), _times(f1, f2)) for c1, f1 in terms for c2, f2 in base]
    return terms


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


def _separable_core(n, op: str, is_expr: bool = False):
    """The parameter-and-signal expression (and min or max) that reducing ``n`` by ``op`` comes
    down to, following the steps of ``reduce_formula`` and ``reduce_expr``; else None."""
    if is_expr and _time_invariant(n):
        return None
    step = (expr_step if is_expr else formula_step)(n, op)
    if step is not None:
        return _separable_core(step[0], step[1], step[2])
    return (n, op) if is_expr and ast.has_params(n) else None


def _prefetch_separable(children, ctx: Context, op: str) -> None:
    """Reduce together the children's parameter-and-signal expressions that share features
    (the hazards of the goal template): one matrix product for them all, results cached for
    ``reduce_expr``."""
    if ctx.P is None or ctx.T < RANK_MIN_STEPS:
        return
    groups: dict = {}
    for child in children:
        core = _separable_core(child, op)
        if core is None or ("expr", core[0], core[1]) in ctx.cache:
            continue
        terms = separable_terms(core[0])
        if terms is not None:
            key = (tuple(feat for _, feat in terms), core[1])
            groups.setdefault(key, {})[core[0]] = terms
    for (_, core_op), members in groups.items():
        if len(members) > 1:  # the product is computed a few traces at a time (``_rank``)
            _reduce_separable(list(members.items()), ctx, core_op)


# The precision the steps are ranked in (the result is exact either way; a narrower type ranks
# faster but leaves more near-ties to settle with the original expression).
RANK_DTYPE = np.float32
_RANK_INFO = np.finfo(RANK_DTYPE)


def _rounding(K: int) -> float:
    """Relative bound, against ``_abs_bound``, on how far the ranking of ``K`` terms can be
    from the expression's value (each coefficient and feature rounded to ``RANK_DTYPE``, ``K``
    products, ``K - 1`` additions), plus the float64 rounding of the original expression."""
    return (K + 4) * float(_RANK_INFO.eps) / 2 + 2.0**-40


# Traces shorter than this evaluate the expression at every step instead of ranking (a single
# state, as ``pointwise`` passes them, has nothing to rank).
RANK_MIN_STEPS = 2
# Elements of the ranking product computed at a time (1 or 2 MiB, inside L2).
RANK_CHUNK = 1 << 18
# Absolute allowance for underflow (values below the smallest normal number of the ranking).
UNDERFLOW = 16 * float(_RANK_INFO.tiny)
# Beyond this bound the ranking could overflow: every step is evaluated.
RANK_LIMIT = float(_RANK_INFO.max) / 2**16


def _reduce_separable(items, ctx: Context, op: str):
    """min or max over time of parameter-and-signal expressions sharing their features
    (``_ranked_reduce``), cached for ``reduce_expr``; the first item's is returned."""
    values, _ = _ranked_reduce(items, ctx, op)
    for (e, _), value in zip(items, values):
        ctx.cache[("expr", e, op)] = value
    return values[0]


def _ranked_reduce(items, ctx: Context, op: str):
    """min or max over time of parameter-and-signal expressions sharing their features.

    ``items``: (expression, terms) pairs. A float32 matrix product of the coefficients
    (G*M, K) by the features (K, N*T) ranks the steps of every trace for every parameter vector.
    The ranking differs from the expression's value (less the constant term it drops) by at
    most ``_rounding(K) * _abs_bound``, and so does the expression as numpy computes it, so a
    step ranked worse than the best by more than twice that cannot hold the min (max). The
    original expression is evaluated at the best-ranked step and, where others come that close,
    at those steps too: the result is the number a plain evaluation gives.

    Returns one (M, N) array per item and the best-ranked step of each row (G*M, N).
    """
    M, N = ctx.M, ctx.N
    features = tuple(feat for _, feat in items[0][1])
    K = len(features)
    sign = 1.0 if op == "min" else -1.0  # rank by argmin in both cases
    coefs = np.empty((len(items) * M, K))
    reach = np.empty((len(items) * M, N))  # how much worse than the best a step may rank
    for g, (e, terms) in enumerate(items):
        rows = slice(g * M, (g + 1) * M)
        for k, (coef, _) in enumerate(terms):
            if coef is None:
                coefs[rows, k] = sign
            else:
                value = np.broadcast_to(np.asarray(eval_expr(coef, ctx)).reshape(-1), (M,))
                coefs[rows, k] = sign * value
        bound = _abs_bound(e, ctx)
        reach[rows] = 2.0 * (_rounding(K) * bound + K * UNDERFLOW)
        reach[rows][~(reach[rows] < RANK_LIMIT)] = INF  # overflow or NaN: every step
    idx, near = _rank(coefs.astype(RANK_DTYPE), features, reach, ctx)
    traces = np.arange(N)[None, :]
    ufunc = np.minimum if op == "min" else np.maximum
    out = []
    for g, (e, _) in enumerate(items):
        rows = slice(g * M, (g + 1) * M)
        picked = ctx.columns[:, 0, traces, idx[rows]][..., None]  # (S, M, N, 1)
        exact = eval_expr(e, Context(picked, ctx.P, ctx.param_index, None))
        exact = np.array(np.broadcast_to(exact, (M, N, 1))[..., 0])
        row, n, t = (part[near[0] // M == g] for part in near)
        if len(row):
            m = row - g * M
            samples = ctx.columns[:, 0, n, t][:, :, None, None]  # (S, E, 1, 1)
            values = eval_expr(e, Context(samples, ctx.P[m], ctx.param_index, None))
            values = np.broadcast_to(values, (len(m), 1, 1))[:, 0, 0]
            pair = m * N + n
            first = np.flatnonzero(np.r_[True, pair[1:] != pair[:-1]])
            flat = exact.reshape(-1)
            flat[pair[first]] = ufunc(flat[pair[first]], ufunc.reduceat(values, first))
        out.append(exact)
    return out, idx


def _rank(coefs, features, reach, ctx: Context):
    """Rank the valid steps of each trace by each row of ``coefs @ features``, a few traces at
    a time so that the product stays in cache.

    Returns the best step of each (row, trace) (rows, N), and the (row, trace, step) index
    arrays of every other valid step ranked within ``reach`` (rows, N) of the best (an
    infinite or NaN ranking reaches every step), ordered by row then trace.
    """
    N, T = ctx.N, ctx.T
    R, K = coefs.shape
    idx = np.zeros((R, N), dtype=np.intp)
    near = []
    per = max(1, RANK_CHUNK // (max(R, K) * T))
    if per == 1:  # many rows: the features of all traces at once (small next to the product)
        feats = _features(features, ctx, 0, N)
    else:
        buffer = np.empty((K, per * T), dtype=RANK_DTYPE)
    for n0 in range(0, N, per):
        n1 = min(N, n0 + per)
        rows = np.arange(R)
        chunk = feats[:, n0 * T : n1 * T] if per == 1 else _features(features, ctx, n0, n1, buffer)
        rank = (coefs[rows] @ chunk).reshape(len(rows) * (n1 - n0), T)  # (row, trace) by step
        valid = None if ctx.valid is None else ctx.valid[n0:n1]
        if valid is not None:
            rank.reshape(len(rows), n1 - n0, T)[:, ~valid] = INF
        pairs = np.arange(len(rank))
        first = rank.argmin(axis=-1)
        limit = rank[pairs, first] + reach[rows, n0:n1].reshape(-1)
        rank[pairs, first] = INF
        second = rank[pairs, rank.argmin(axis=-1)]  # the runner-up
        close = ~(second > limit)  # NaN anywhere counts as close
        if close.any():
            p = np.flatnonzero(close)
            steps = rank[p] <= limit[p, None]
            steps |= ~np.isfinite(limit[p])[:, None]
            steps[np.arange(len(p)), first[p]] = False
            r, n = np.divmod(p, n1 - n0)
            if valid is not None:
                steps &= valid[n]
            pair, t = np.nonzero(steps)
            near.append((rows[r[pair]], n[pair] + n0, t))
        idx[rows, n0:n1] = first.reshape(len(rows), n1 - n0)
    if not near:
        empty = np.empty(0, dtype=np.intp)
        return idx, (empty, empty, empty)
    row, n, t = (np.concatenate(parts) for parts in zip(*near))
    order = np.lexsort((t, n, row))
    return idx, (row[order], n[order], t[order])


def _features(features, ctx: Context, n0: int, n1: int, out=None) -> np.ndarray:
    """The features of traces ``n0:n1`` as rows (K, (n1 - n0) * T) of ``RANK_DTYPE``."""
    T = ctx.T
    if out is None:
        out = np.empty((len(features), (n1 - n0) * T), dtype=RANK_DTYPE)
    sub = Context(ctx.columns[:, :, n0:n1], None, ctx.param_index, None)
    for k, feat in enumerate(features):
        value = np.broadcast_to(eval_expr(feat, sub), (1, n1 - n0, T))
        out[k, : (n1 - n0) * T] = value.reshape(-1)
    return out[:, : (n1 - n0) * T]


# -- a bound on the rounding error of a parameter-and-signal expression

_abs_mixed = ast.Dispatch("absolute-value bound", lambda e, ctx: np.float64(INF))


def _abs_bound(e, ctx: Context):
    """``e`` evaluated on absolute values (``-`` as ``+``), each signal at its largest absolute
    value over the trace's valid steps: broadcastable to (M, N), at least ``|e|`` at every
    step. Any evaluation order of ``e`` (or of its expansion) rounds it by at most a few ulps
    per operation times this bound. Infinite where the bound overflows."""
    key = ("abs bound", e)
    if key not in ctx.cache:
        ctx.cache[key] = _abs_value(e, ctx)
    return ctx.cache[key]


def _abs_value(e, ctx: Context):
    if _time_invariant(e):
        return np.abs(_as_reduced(eval_expr(e, ctx)))
    if type(e) is ast.Signal:
        return _largest_sample(ctx)
    if not ast.has_params(e):  # a feature: its largest |value| per trace
        key = ("absmax", e)
        if key not in ctx.cache:
            values = np.abs(full_time(eval_expr(e, ctx), ctx)[0])
            if ctx.valid is not None:
                values = np.where(ctx.valid, values, 0.0)
            ctx.cache[key] = values.max(axis=-1)
        return ctx.cache[key]
    return _abs_mixed(e, ctx)


def _largest_sample(ctx: Context) -> np.ndarray:
    """The largest |sample| of each trace over its valid steps and all its signals (N,): one
    pass over the traces, shared by every signal (a bound for each of them)."""
    key = ("largest sample",)
    if key not in ctx.cache:
        X = np.moveaxis(ctx.columns[:, 0], 0, -1)  # (N, T, S), the traces as given
        if ctx.valid is not None:
            X = np.where(ctx.valid[..., None], X, 0.0)
        X = X.reshape(ctx.N, -1)
        ctx.cache[key] = np.maximum(X.max(axis=-1), -X.min(axis=-1))
    return ctx.cache[key]


@_abs_mixed.register(ast.Neg)
def _abs_neg(e, ctx):
    return _abs_value(e.arg, ctx)


@_abs_mixed.register(ast.BinOp)
def _abs_binop(e, ctx):
    left = _abs_value(e.left, ctx)
    if e.op == "/":  # the expansion only divides by time-invariant values
        return left / np.abs(_as_reduced(eval_expr(e.right, ctx)))
    right = _abs_value(e.right, ctx)
    return left * right if e.op == "*" else left + right


@_abs_mixed.register(ast.Pow)
def _abs_pow(e, ctx):  # the expansion only takes whole exponents 1..4
    base = _abs_value(e.base, ctx)
    out = base
    for _ in range(int(e.exponent.value) - 1):
        out = out * base
    return out
