"""Cyclic block-coordinate Bayesian optimisation for templates made of repeated parts.

The goal case's 16 parameters are 8 interchangeable hazards of 2 coordinates each. A single GP
over all 16 dimensions learns little from ~100 evaluations of a piecewise-constant rate. Here,
after a global space-filling design, the same GP + expected-improvement loop of :mod:`.bo` runs on
one block (one hazard's coordinates) at a time, the other parameters held at the incumbent, and
cycles through the blocks until the budget is spent. The incumbent moves only to a strictly
better point (a lower rate, or an equal rate with a better tie-break score).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence

import numpy as np

from cospec.mining.bo import BORun, BOSettings, bo_minimize, initial_design, warm_points
from cospec.mining.problem import select

__all__ = ["block_bo_minimize"]


def block_bo_minimize(
    objective: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]],
    lo: np.ndarray,
    hi: np.ndarray,
    blocks: Sequence[Sequence[int]],
    budget: int,
    n_init: int,
    seed: int = 0,
    settings: BOSettings | None = None,
    block_budget: int = 30,
    block_init: int = 20,
    progress: bool = False,
    x0: np.ndarray | None = None,
) -> tuple[BORun, np.ndarray]:
    """Minimise ``objective`` ((m, k) -> (rates, tie-break scores, higher better)).

    ``x0``: points evaluated first, within the ``n_init`` of the global design (phase "warm"):
    an earlier fit that is still the best becomes the incumbent the blocks start from.

    Returns the run and all tie-break scores; the incumbent is chosen by :func:`select`.
    """
    s = settings or BOSettings()
    lo = np.asarray(lo, dtype=np.float64)
    hi = np.asarray(hi, dtype=np.float64)
    k = lo.size
    run = BORun(X=np.zeros((0, k)), y=np.zeros(0))
    margins: list[np.ndarray] = []

    t0 = time.perf_counter()
    n0 = min(n_init, budget)
    warm = warm_points(x0, lo, hi, n0)
    X0 = np.vstack([warm, lo + initial_design(n0 - len(warm), k, seed, s.design) * (hi - lo)])
    y0, m0 = objective(X0)
    run.objective_s += time.perf_counter() - t0
    run.X, run.y = X0, np.asarray(y0, float)
    run.phase = ["warm"] * len(warm) + ["init"] * (len(X0) - len(warm))
    margins.append(np.asarray(m0, float))
    best_i = select(y0, m0)
    inc_x, inc_y, inc_m = X0[best_i].copy(), float(y0[best_i]), float(m0[best_i])

    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=budget, initial=len(run.y), desc="BO (blocks)", unit="eval", leave=False)
    remaining = budget - len(run.y)
    cycle = 0
    try:
        while remaining > 0:
            for j, blk in enumerate(blocks):
                if remaining <= 0:
                    break
                blk = np.asarray(blk, dtype=int)
                b = min(block_budget, remaining)
                sub_margins: list[np.ndarray] = []
                base = inc_x.copy()

                def sub(P: np.ndarray, blk=blk, base=base, sub_margins=sub_margins) -> np.ndarray:
                    full = np.repeat(base[None, :], len(P), axis=0)
                    full[:, blk] = P
                    y, m = objective(full)
                    sub_margins.append(np.asarray(m, float))
                    return y

                r = bo_minimize(
                    sub, lo[blk], hi[blk], b, min(block_init, b), seed=seed * 7919 + 101 * cycle + j,
                    settings=s,
                )  # fmt: skip
                full = np.repeat(base[None, :], len(r.X), axis=0)
                full[:, blk] = r.X
                m = np.concatenate(sub_margins)
                run.X = np.vstack([run.X, full])
                run.y = np.concatenate([run.y, r.y])
                run.phase.extend([f"block{j}"] * len(r.y))
                margins.append(m)
                run.objective_s += r.objective_s
                run.model_s += r.model_s
                run.gp_fits += r.gp_fits
                run.gp_fit_s += r.gp_fit_s
                # the incumbent comes first, so it moves only to a strictly better point
                i = select(np.r_[inc_y, r.y], np.r_[inc_m, m]) - 1
                if i >= 0:
                    inc_x, inc_y, inc_m = full[i].copy(), float(r.y[i]), float(m[i])
                remaining -= len(r.y)
                if bar is not None:
                    bar.update(len(r.y))
                    bar.set_postfix(best=f"{inc_y:.4f}")
            cycle += 1
    finally:
        if bar is not None:
            bar.close()
    return run, np.concatenate(margins)
