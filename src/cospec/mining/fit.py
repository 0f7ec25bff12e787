"""Fit the parameters of a pSTL template to labelled traces (the paper's upper level)."""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from cospec.errors import ConfigError
from cospec.mining.blocks import block_bo_minimize
from cospec.mining.bo import BOSettings, bo_minimize, initial_design
from cospec.mining.metrics import groups_by_index
from cospec.mining.objective import (
    hinge_from_robustness,
    margin_from_robustness,
    mcr_from_robustness,
    robustness_matrix,
    slack_from_robustness,
)
from cospec.mining.result import FitResult
from cospec.traces import TraceSet

__all__ = ["fit", "check_bounds", "DEFAULT_BUDGET", "METHODS", "TIEBREAKS"]

DEFAULT_BUDGET = 100
METHODS = ("bo", "bo_blocks", "random")
TIEBREAKS = ("margin", "tight", "none")
SHAPINGS = ("hinge", "none")


def check_bounds(
    parameters: tuple[str, ...], bounds: Mapping[str, Any]
) -> tuple[np.ndarray, np.ndarray]:
    """Low and high arrays in ``parameters`` order; ConfigError naming any bad entry."""
    if not isinstance(bounds, Mapping):
        raise ConfigError(f"bounds must be a mapping parameter -> (low, high), got {bounds!r}")
    missing = [p for p in parameters if p not in bounds]
    unknown = [p for p in bounds if p not in parameters]
    if unknown:
        raise ConfigError(
            f"bounds name unknown parameters {unknown}; the template has {list(parameters)}"
        )
    if missing:
        raise ConfigError(f"bounds lack parameters {missing}; every template parameter needs one")
    lo, hi = [], []
    for p in parameters:
        b = bounds[p]
        try:
            a, c = (float(v) for v in b)
        except (TypeError, ValueError):
            raise ConfigError(f"bounds[{p!r}] must be a pair (low, high), got {b!r}") from None
        if not (math.isfinite(a) and math.isfinite(c)):
            raise ConfigError(f"bounds[{p!r}] = {b!r} must be finite")
        if not a < c:
            raise ConfigError(f"bounds[{p!r}] = {b!r}: low must be below high")
        lo.append(a)
        hi.append(c)
    return np.array(lo), np.array(hi)


def _as_formula(template: Any, signals: tuple[str, ...]) -> Any:
    from cospec import stl

    if isinstance(template, str):
        return stl.parse(template, signals=list(signals))
    f_signals = tuple(getattr(template, "signals", signals))
    if f_signals != tuple(signals):
        raise ConfigError(
            f"the template speaks about signals {f_signals} but the traces have {signals}"
        )
    return template


def fit(
    template: Any,
    traceset: TraceSet,
    bounds: Mapping[str, Any],
    method: str = "bo",
    budget: int | None = None,
    n_init: int | None = None,
    seed: int = 0,
    tiebreak: str = "tight",
    progress: bool = False,
    settings: BOSettings | None = None,
    groups: Sequence[Sequence[str]] | None = None,
    shaping: str = "hinge",
) -> FitResult:
    """Parameters of ``template`` minimising the balanced misclassification rate on the set.

    ``template``: a pSTL string (parsed against ``traceset.signals``) or a ``Formula``.
    ``method``: "bo" (GP + expected improvement over all parameters, the paper's), "bo_blocks"
    (the same GP + EI applied to one group of parameters at a time after a global initial
    design; groups from ``groups`` or the parameters' trailing numbers, e.g. cx1/cy1), or
    "random" (the same budget of uniform random points). ``budget``: evaluations in all,
    default 100; ``n_init``: points of the initial Sobol design, default half the budget.
    ``tiebreak``: among the evaluations that reach the best rate, "margin" takes the one whose
    boundary is furthest from the nearest correctly classified trace, "tight" the one closest
    to the safe traces (the most restrictive), "none" the first one found (the paper's plain
    argmin). ``shaping``: "hinge" lets the search see how wrong misclassified traces are (the
    result is still chosen by the rate), "none" searches the plain rate.
    """
    t_start = time.perf_counter()
    if not isinstance(traceset, TraceSet):
        raise TypeError(f"traceset must be a cospec.traces.TraceSet, got {type(traceset).__name__}")
    if method not in METHODS:
        raise ConfigError(f"method must be one of {METHODS}, got {method!r}")
    if tiebreak not in TIEBREAKS:
        raise ConfigError(f"tiebreak must be one of {TIEBREAKS}, got {tiebreak!r}")
    if shaping not in SHAPINGS:
        raise ConfigError(f"shaping must be one of {SHAPINGS}, got {shaping!r}")
    budget = DEFAULT_BUDGET if budget is None else int(budget)
    if budget < 1:
        raise ConfigError(f"budget must be at least 1, got {budget}")
    if method == "random":
        n_init = budget
    elif n_init is None:
        n_init = max(1, budget // 2)
    n_init = int(n_init)
    if not 1 <= n_init <= budget:
        raise ConfigError(f"n_init must be between 1 and budget={budget}, got {n_init}")

    formula = _as_formula(template, traceset.signals)
    names = tuple(formula.parameters)
    if not names:
        raise ConfigError("the template has no parameters to fit")
    lo, hi = check_bounds(names, bounds)
    data = traceset.labelled
    if data.n_safe + data.n_unsafe == 0:
        raise ValueError("fit needs labelled traces; none of the set's traces carry a label")
    labels = data.labels

    margins: list[np.ndarray] = []
    slacks: list[np.ndarray] = []
    rates: list[np.ndarray] = []
    # One misclassified trace's worth of rate: the shaping term never outweighs more than that.
    eps = 1.0 / (2.0 * max(data.n_safe, data.n_unsafe, 1))

    def objective(P: np.ndarray) -> np.ndarray:
        rob = robustness_matrix(formula, data, P)
        rate = np.atleast_1d(mcr_from_robustness(rob, labels))
        rates.append(rate)
        margins.append(np.atleast_1d(margin_from_robustness(rob, labels)))
        slacks.append(np.atleast_1d(slack_from_robustness(rob, labels)))
        if shaping == "hinge":
            h = np.atleast_1d(hinge_from_robustness(rob, labels))
            return rate + eps * h / (1.0 + h)
        return rate

    s = settings or BOSettings()
    if method == "bo":
        run = bo_minimize(
            objective, lo, hi, budget, n_init, seed=seed, settings=s, progress=progress
        )
        X, y, phase = run.X, run.y, run.phase
        timing = {
            "objective_s": run.objective_s,
            "model_s": run.model_s,
            "gp_fit_s": run.gp_fit_s,
            "gp_fits": run.gp_fits,
        }
    elif method == "bo_blocks":
        blocks = _blocks(names, groups)

        def objective2(P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            seen = objective(P)
            if tiebreak == "margin":
                return seen, margins[-1]
            if tiebreak == "tight":
                return seen, -slacks[-1]
            return seen, np.zeros_like(seen)

        run, _ = block_bo_minimize(
            objective2, lo, hi, blocks, budget, n_init, seed=seed, settings=s,
            use_margin=tiebreak != "none", progress=progress,
        )  # fmt: skip
        X, y, phase = run.X, run.y, run.phase
        timing = {
            "objective_s": run.objective_s,
            "model_s": run.model_s,
            "gp_fit_s": run.gp_fit_s,
            "gp_fits": run.gp_fits,
        }
    else:
        t0 = time.perf_counter()
        X = lo + initial_design(budget, lo.size, seed, "random") * (hi - lo)
        y = objective(X)
        phase = ["random"] * budget
        timing = {"objective_s": time.perf_counter() - t0, "model_s": 0.0, "gp_fit_s": 0.0}
        timing["gp_fits"] = 0
    margin = np.concatenate(margins)
    slack = np.concatenate(slacks)
    y = np.concatenate(rates)  # the true rates (the search may have seen shaped values)

    best = float(y.min())
    tied = np.flatnonzero(y == best)
    if tiebreak == "margin":
        i = int(tied[np.argmax(margin[tied])])  # argmax keeps the earliest among equal margins
    elif tiebreak == "tight":
        i = int(tied[np.argmin(slack[tied])])
    else:
        i = int(tied[0])
    params = {p: float(v) for p, v in zip(names, X[i])}
    history = [
        {
            "params": {p: float(v) for p, v in zip(names, x)},
            "mcr": float(r),
            "margin": float(mg),
            "slack": float(sl) if np.isfinite(sl) else None,
            "phase": ph,
        }
        for x, r, mg, sl, ph in zip(X, y, margin, slack, phase)
    ]
    formula_text = template if isinstance(template, str) else str(formula)
    return FitResult(
        params=params,
        mcr=float(y[i]),
        template=formula_text,
        signals=tuple(data.signals),
        history=history,
        best_so_far=[float(v) for v in np.minimum.accumulate(y)],
        wall_time_s=time.perf_counter() - t_start,
        margin=float(margin[i]),
        method=method,
        tiebreak=tiebreak,
        seed=int(seed),
        budget=budget,
        n_init=n_init,
        bounds={p: (float(a), float(b)) for p, a, b in zip(names, lo, hi)},
        n_safe=data.n_safe,
        n_unsafe=data.n_unsafe,
        n_tied=int(tied.size),
        timing={k: float(v) for k, v in timing.items()},
    )


def _blocks(names: tuple[str, ...], groups: Sequence[Sequence[str]] | None) -> list[list[int]]:
    """Index blocks for block-coordinate BO: given groups, numbered groups, or one per name."""
    if groups is None:
        try:
            groups = groups_by_index(list(names))
        except ValueError:
            groups = [(n,) for n in names]
    flat = [n for g in groups for n in g]
    if sorted(flat) != sorted(names) or len(set(flat)) != len(flat):
        raise ConfigError(f"groups {list(groups)} must list every parameter {list(names)} once")
    return [[names.index(n) for n in g] for g in groups]
