"""``Formula``: a parsed (p)STL formula over named signals, and its evaluation entry points."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from cospec.stl import ast
from cospec.stl.fast import CHUNK_ELEMENTS, value_at_zero
from cospec.stl.parser import KEYWORDS, parse_tree
from cospec.stl.printer import to_text
from cospec.stl.semantics import Context, evaluate, full_time


class Formula:
    """A formula tree with the signal names it reads and its free parameters.

    ``parameters`` are the names that are neither signals nor bound, in order of first
    appearance. Formulas are immutable and compare by structure.
    """

    __slots__ = ("tree", "signals", "parameters")

    def __init__(self, tree, signals: Sequence[str]):
        self.tree = tree
        self.signals = tuple(signals)
        names = (n.name for n in ast.walk(tree) if type(n) is ast.Param)
        self.parameters = tuple(dict.fromkeys(names))

    @property
    def step_parameters(self) -> tuple[str, ...]:
        """The parameters that stand as interval bounds (they take whole numbers of steps)."""
        names = (
            b.name
            for n in ast.walk(self.tree)
            if type(n) is ast.Interval
            for b in (n.lo, n.hi)
            if type(b) is ast.Param
        )
        return tuple(dict.fromkeys(names))

    def bind(self, values: Mapping[str, float] | None = None, /, **kw: float) -> Formula:
        """A copy with the given parameters replaced by numbers; unknown names are an error."""
        merged = {**(dict(values) if values is not None else {}), **kw}
        unknown = [name for name in merged if name not in self.parameters]
        if unknown:
            free = ", ".join(self.parameters) or "none"
            raise ValueError(
                f"unknown parameter(s) {', '.join(map(repr, unknown))}; "
                f"the formula's free parameters are: {free}"
            )
        steps = self.step_parameters
        for name, value in merged.items():
            if not np.isfinite(float(value)):
                raise ValueError(f"parameter {name!r} must be a finite number, got {value!r}")
            if name in steps and (float(value) < 0 or not float(value).is_integer()):
                raise ValueError(
                    f"parameter {name!r} is an interval bound: it must be a whole number of "
                    f"steps >= 0, got {value!r}"
                )
        tree = ast.substitute(self.tree, merged)
        for n in ast.walk(tree):
            if type(n) is ast.Interval and type(n.lo) is ast.Num and type(n.hi) is ast.Num:
                if n.lo.value > n.hi.value:
                    raise ValueError(
                        f"empty interval [{int(n.lo.value)}:{int(n.hi.value)}] after binding: "
                        "the lower bound exceeds the upper"
                    )
        return Formula(tree, self.signals)

    @property
    def is_bound(self) -> bool:
        return not self.parameters

    def to_text(self, digits: int | None = None) -> str:
        """The formula as text; ``digits`` rounds numbers for display."""
        return to_text(self.tree, digits)

    def __str__(self) -> str:
        return to_text(self.tree)

    def __repr__(self) -> str:
        return f"Formula({str(self)!r}, signals={self.signals!r})"

    def __eq__(self, other: object) -> bool:
        return (
            isinstance(other, Formula) and self.tree == other.tree and self.signals == other.signals
        )

    def __hash__(self) -> int:
        return hash((self.tree, self.signals))

    def __reduce__(self):
        return (parse, (str(self), self.signals))


def parse(
    text: str, signals: Sequence[str], constants: Mapping[str, float] | None = None
) -> Formula:
    """Parse a (p)STL formula over ``signals``; every other name is a parameter.

    ``constants`` declares named numbers (rtamt's ``declare_const``): each is replaced by its
    value, so it is neither a signal nor a parameter. An interval bound may be a constant whose
    value is a whole number.
    """
    if isinstance(signals, str):
        signals = [s.strip() for s in signals.split(",") if s.strip()]
    signals = list(signals)
    seen = set()
    for name in signals:
        if not isinstance(name, str) or not name.isidentifier():
            raise ValueError(f"signal name {name!r} is not an identifier")
        if name in KEYWORDS:
            raise ValueError(f"signal name {name!r} is a keyword of the formula language")
        if name in seen:
            raise ValueError(f"signal {name!r} is declared twice")
        seen.add(name)
    constants = dict(constants or {})
    for name, value in constants.items():
        if not isinstance(name, str) or not name.isidentifier() or name in KEYWORDS:
            raise ValueError(f"constant name {name!r} is not an identifier (or is a keyword)")
        if name in seen:
            raise ValueError(f"{name!r} is declared both as a signal and as a constant")
        try:
            number = float(value)
        except (TypeError, ValueError):
            raise ValueError(f"constant {name!r} must be a number, got {value!r}") from None
        if not np.isfinite(number):
            raise ValueError(f"constant {name!r} must be a finite number, got {value!r}")
    return Formula(parse_tree(text, signals, constants), signals)


# ---------------------------------------------------------------------------- evaluation


def _as_traces(formula: Formula, traces, lengths):
    X = np.asarray(traces, dtype=np.float64)
    single = X.ndim == 2
    if single:
        X = X[None]
    if X.ndim != 3:
        raise ValueError(
            f"traces must be shaped (n_traces, T, n_signals) or (T, n_signals), got {X.shape}"
        )
    n, T, S = X.shape
    if S != len(formula.signals):
        raise ValueError(
            f"the formula reads {len(formula.signals)} signal(s) ({', '.join(formula.signals)}) "
            f"but the traces have {S} column(s)"
        )
    if T == 0:
        raise ValueError("traces have no time steps")
    valid = None
    if lengths is not None:
        L = np.asarray(lengths)
        if L.shape != (n,):
            raise ValueError(f"lengths must have one entry per trace ({n}), got shape {L.shape}")
        if not np.issubdtype(L.dtype, np.integer):
            if not np.all(np.mod(L, 1) == 0):
                raise ValueError("lengths must be whole numbers of steps")
            L = L.astype(np.int64)
        if (L < 1).any() or (L > T).any():
            bad = int(np.flatnonzero((L < 1) | (L > T))[0])
            raise ValueError(f"length of trace {bad} is {int(L[bad])}, outside 1..{T}")
        if (L < T).any():
            valid = np.arange(T)[None, :] < L[:, None]
    nan = np.isnan(X) if valid is None else np.isnan(X) & valid[:, :, None]
    if nan.any():
        i, t, s = (int(v) for v in np.argwhere(nan)[0])
        raise ValueError(
            f"NaN in trace {i} at step {t}, signal {formula.signals[s]!r}; "
            "clean or drop the trace first"
        )
    return X, valid, single


def _as_params(formula: Formula, params):
    """Parameter vectors as an (M, k) array and whether a single vector was given."""
    names = formula.parameters
    if params is None:
        if names:
            raise ValueError(
                f"the formula has unbound parameter(s) {', '.join(names)}: "
                "pass params= or call bind() first"
            )
        return None, True
    if isinstance(params, Mapping):
        unknown = [k for k in params if k not in names]
        if unknown:
            raise ValueError(
                f"unknown parameter(s) {', '.join(map(repr, unknown))}; "
                f"the formula's free parameters are: {', '.join(names) or 'none'}"
            )
        missing = [k for k in names if k not in params]
        if missing:
            raise ValueError(f"no value for parameter(s) {', '.join(missing)}")
        cols = [np.atleast_1d(np.asarray(params[k], dtype=np.float64)) for k in names]
        sizes = {c.shape for c in cols}
        if len(sizes) != 1 or cols[0].ndim != 1:
            raise ValueError("parameter values must be numbers or 1-D arrays of one length")
        P = np.stack(cols, axis=1)
        single = all(np.ndim(params[k]) == 0 for k in names)
    else:
        P = np.asarray(params, dtype=np.float64)
        single = P.ndim == 1
        if single:
            P = P[None]
        if P.ndim != 2 or P.shape[1] != len(names):
            raise ValueError(
                f"params must be shaped (m, {len(names)}) in the order {names}, got {P.shape}"
            )
    if not np.isfinite(P).all():
        raise ValueError("parameter values must be finite numbers")
    return P, single


# Elements per temporary array of the whole robustness signal: small enough that the doubling
# passes of the windows and of until/since stay in cache.
SIGNAL_CHUNK_ELEMENTS = 1 << 17


def _chunks(X: np.ndarray, valid, P, per_vector_steps: int, limit: int):
    """(traces, valid, params) blocks that bound the temporary arrays to ``limit`` elements."""
    N = X.shape[0]
    M = 1 if P is None else P.shape[0]
    n_chunk = max(1, min(N, limit // max(1, M * per_vector_steps)))
    m_chunk = M if n_chunk > 1 else max(1, min(M, limit // per_vector_steps))
    for n0 in range(0, N, n_chunk):
        vc = None if valid is None else valid[n0 : n0 + n_chunk]
        for m0 in range(0, M, m_chunk):
            Pc = None if P is None else P[m0 : m0 + m_chunk]
            yield slice(m0, m0 + m_chunk), slice(n0, n0 + n_chunk), X[n0 : n0 + n_chunk], vc, Pc


def _evaluate(formula: Formula, X: np.ndarray, valid, P, at) -> np.ndarray:
    """Robustness at time 0 as (M, N), or at every step as (M, N, T) with NaN past the ends."""
    N, T, _ = X.shape
    M = 1 if P is None else P.shape[0]
    index = {name: i for i, name in enumerate(formula.parameters)}
    out = np.empty((M, N) if at == 0 else (M, N, T))
    limit = CHUNK_ELEMENTS if at == 0 else SIGNAL_CHUNK_ELEMENTS
    for rows, cols, Xc, vc, Pc in _chunks(X, valid, P, T, limit):
        ctx = Context.from_traces(Xc, Pc, index, vc)
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            if at == 0:
                out[rows, cols] = value_at_zero(formula.tree, ctx)
            else:
                out[rows, cols] = full_time(evaluate(formula.tree, ctx), ctx)
    if at != 0 and valid is not None:
        out[:, ~valid] = np.nan
    return out


def robustness(formula: Formula, traces, params=None, lengths=None, at=0) -> np.ndarray:
    """Robustness of each trace at time 0 (``at=0``) or at every step (``at="all"``).

    ``traces``: ``(n, T, n_signals)``, or one ``(T, n_signals)`` trace. ``params``: None (the
    formula must be bound), a mapping of parameter values, one vector ``(k,)`` or ``m`` vectors
    ``(m, k)`` in ``formula.parameters`` order. Returns ``(n,)``, or ``(m, n)`` for ``m``
    vectors; a single trace drops the trace axis. ``at="all"`` adds a last axis of ``T`` steps,
    the robustness signal (rtamt's offline output), NaN past a trace's length. ``lengths``:
    per-trace number of valid steps.
    """
    if not (isinstance(at, str) and at == "all") and not (
        isinstance(at, (int, np.integer)) and not isinstance(at, bool) and at == 0
    ):
        raise ValueError(f"at must be 0 (time 0) or 'all' (every step), got {at!r}")
    at = "all" if isinstance(at, str) else 0
    X, valid, single_trace = _as_traces(formula, traces, lengths)
    P, single_vector = _as_params(formula, params)
    out = _evaluate(formula, X, valid, P, at)
    if single_vector:
        out = out[0]
    if single_trace:
        out = out[..., 0] if at == 0 else out[..., 0, :]
    return out


def pointwise(formula: Formula, states, params=None) -> np.ndarray:
    """Robustness of the formula on each single state taken as a one-sample trace.

    ``states``: ``(..., n_signals)``; returns ``(...)`` (so ``(n, T, S)`` gives ``(n, T)``), or
    ``(m, ...)`` for ``m`` parameter vectors. For ``G(not psi)`` this is ``rho(not psi, s_t)``,
    the per-step quantity of the paper's cost.
    """
    S = np.asarray(states, dtype=np.float64)
    if S.ndim == 0 or S.shape[-1] != len(formula.signals):
        raise ValueError(
            f"states must end with one column per signal ({len(formula.signals)}: "
            f"{', '.join(formula.signals)}), got shape {S.shape}"
        )
    batch = S.shape[:-1]
    X, _, _ = _as_traces(formula, S.reshape(-1, 1, S.shape[-1]), None)
    P, single_vector = _as_params(formula, params)
    out = _evaluate(formula, X, None, P, 0)
    if single_vector:
        return out[0].reshape(batch)
    return out.reshape((out.shape[0],) + batch)


def cost(formula: Formula, states, params=None) -> np.ndarray:
    """The paper's per-step cost: 1.0 where the pointwise robustness is negative, else 0.0."""
    return (pointwise(formula, states, params) < 0).astype(np.float32)


def satisfied(formula: Formula, traces, lengths=None, params=None) -> np.ndarray:
    """True where a trace satisfies the formula, i.e. robustness > 0 (the paper's labelling)."""
    return robustness(formula, traces, params=params, lengths=lengths) > 0
