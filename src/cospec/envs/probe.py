"""What a short random rollout of a case's environment shows about its signals.

:func:`observability` answers whether a signal is already part of what the agent observes: the
R^2 of the best linear fit of the signal on the observation (with a constant) over random
actions. A navigation robot's x and y are not in its lidar observation (R^2 well below 1); a
MuJoCo walker's forward velocity is (R^2 about 1). :mod:`cospec.rl.derive` reads it to decide
whether the signals join the observation.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

__all__ = ["observability"]


def observability(
    case: Any, signals: Sequence[str] | None = None, steps: int = 2000, seed: int = 0
) -> dict[str, float]:
    """Per signal (all of the case's when ``signals`` is None), the R^2 of its least-squares
    fit on the observation over ``steps`` random-action steps (resets included): fitted on the
    first half of the steps and scored on the second."""
    from cospec.envs.make import make

    names = list(case.signals if signals is None else signals)
    cols = [list(case.signals).index(n) for n in names]
    env = make(case, seed=seed)
    rng = np.random.default_rng(seed)
    obs_rows, sig_rows = [], []
    try:
        obs, info = env.reset(seed=seed)
        space = env.action_space
        for _ in range(int(steps)):
            action = rng.uniform(space.low, space.high).astype(space.dtype)
            obs, _r, terminated, truncated, info = env.step(action)
            obs_rows.append(np.asarray(obs, dtype=np.float64).ravel())
            sig_rows.append(np.asarray(info["signal"], dtype=np.float64)[cols])
            if terminated or truncated:
                obs, info = env.reset()
    finally:
        env.close()
    X = np.column_stack([np.stack(obs_rows), np.ones(len(obs_rows))])
    Y = np.stack(sig_rows)
    half = len(X) // 2  # fitted on the first half, scored on the second: no credit for overfitting
    coef, *_ = np.linalg.lstsq(X[:half], Y[:half], rcond=None)
    resid = Y[half:] - X[half:] @ coef
    out = {}
    for j, name in enumerate(names):
        var = float(np.var(Y[half:, j]))
        err = float(np.mean(resid[:, j] ** 2))
        out[name] = (
            1.0 if var < 1e-12 and err < 1e-12 else float(max(0.0, 1.0 - err / max(var, 1e-12)))
        )
    return out
