"""The fit's search methods by name; each returns the same :class:`SearchRun`.

A search function has the signature ``(problem, budget, n_init, seed, settings, groups,
progress, x0) -> SearchRun`` (``x0``: points to evaluate first, within ``n_init``) and evaluates every candidate through ``problem.evaluate`` (or
``problem.scored``), which keeps the log the result is chosen from. Add a method by adding a
function to :data:`SEARCHES`.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence

import numpy as np

from cospec.errors import ConfigError
from cospec.mining.blocks import block_bo_minimize
from cospec.mining.bo import BORun, BOSettings, bo_minimize, initial_design, warm_points
from cospec.mining.metrics import groups_by_index
from cospec.mining.problem import Problem, SearchRun

__all__ = ["SEARCHES", "METHODS", "search_bo", "search_bo_blocks", "search_random"]


def _timing(run: BORun) -> dict[str, float]:
    return {
        "objective_s": run.objective_s,
        "model_s": run.model_s,
        "gp_fit_s": run.gp_fit_s,
        "gp_fits": run.gp_fits,
    }


def search_bo(
    problem: Problem, budget: int, n_init: int, seed: int, settings: BOSettings,
    groups: Sequence[Sequence[str]] | None = None, progress: bool = False,
    x0: np.ndarray | None = None,
) -> SearchRun:  # fmt: skip
    """The paper's: GP + expected improvement over all parameters (:func:`.bo.bo_minimize`)."""
    run = bo_minimize(
        problem.evaluate, problem.lo, problem.hi, budget, n_init, seed=seed, settings=settings,
        progress=progress, x0=x0,
    )  # fmt: skip
    return SearchRun(phase=list(run.phase), timing=_timing(run))


def search_bo_blocks(
    problem: Problem, budget: int, n_init: int, seed: int, settings: BOSettings,
    groups: Sequence[Sequence[str]] | None = None, progress: bool = False,
    x0: np.ndarray | None = None,
) -> SearchRun:  # fmt: skip
    """GP + EI on one group of parameters at a time (:func:`.blocks.block_bo_minimize`)."""
    blocks = parameter_blocks(problem.names, groups)
    run, _ = block_bo_minimize(
        problem.scored, problem.lo, problem.hi, blocks, budget, n_init, seed=seed,
        settings=settings, progress=progress, x0=x0,
    )  # fmt: skip
    return SearchRun(phase=list(run.phase), timing=_timing(run))


def search_random(
    problem: Problem, budget: int, n_init: int, seed: int, settings: BOSettings,
    groups: Sequence[Sequence[str]] | None = None, progress: bool = False,
    x0: np.ndarray | None = None,
) -> SearchRun:  # fmt: skip
    """``budget`` uniform random points in one batch (a baseline), ``x0``'s first."""
    t0 = time.perf_counter()
    warm = warm_points(x0, problem.lo, problem.hi, budget)
    U = initial_design(budget - len(warm), problem.k, seed, "random")
    problem.evaluate(np.vstack([warm, problem.lo + U * (problem.hi - problem.lo)]))
    timing = {"objective_s": time.perf_counter() - t0, "model_s": 0.0, "gp_fit_s": 0.0}
    phase = ["warm"] * len(warm) + ["random"] * (budget - len(warm))
    return SearchRun(phase=phase, timing={**timing, "gp_fits": 0})


SearchFn = Callable[..., SearchRun]
SEARCHES: dict[str, SearchFn] = {
    "bo": search_bo,
    "bo_blocks": search_bo_blocks,
    "random": search_random,
}
METHODS = tuple(SEARCHES)


def parameter_blocks(
    names: tuple[str, ...], groups: Sequence[Sequence[str]] | None
) -> list[list[int]]:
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


def distinct_best(problem: Problem, n: int, min_dist: float = 0.05) -> np.ndarray:
    """Up to ``n`` logged points, best first (rate, then tie-break), pairwise at least
    ``min_dist`` apart in unit-cube max-norm; an (m, k) array."""
    X, rates, scores = problem.X, problem.rates, problem.scores
    order = np.lexsort((np.arange(len(rates)), -scores, rates))
    span = problem.hi - problem.lo
    chosen: list[np.ndarray] = []
    for i in order:
        u = (X[i] - problem.lo) / span
        if all(np.max(np.abs(u - c)) >= min_dist for c in chosen):
            chosen.append(u)
            if len(chosen) == n:
                break
    return problem.lo + np.array(chosen).reshape(-1, problem.k) * span
