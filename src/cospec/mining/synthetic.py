"""Synthetic labelled data for measuring fits: random walks among circular hazards.

``hazard_walks`` draws planar random walks and labels each one with the true hazard formula
(safe iff it never comes within ``radius`` of a centre), the setting of the goal case with known
answers. Imports numpy only.
"""

from __future__ import annotations

import numpy as np

from cospec.traces import TraceSet

__all__ = ["HAZARD_CENTRES", "hazard_template", "hazard_walks", "hazard_truth"]

# Four well separated centres inside [-2, 2]^2 (the goal case's bounds).
HAZARD_CENTRES = np.array([[-1.0, 0.9], [0.9, 1.0], [-0.8, -1.0], [1.0, -0.7]])


def hazard_template(n_hazards: int, radius: float = 0.3) -> str:
    """``G(not(...))`` over ``n_hazards`` discs with centres ``cx1, cy1, ...``."""
    disc = " or ".join(
        f"(sqrt((x - cx{i})**2 + (y - cy{i})**2) < {radius!r})" for i in range(1, n_hazards + 1)
    )
    return f"G(not({disc}))"


def hazard_truth(centres: np.ndarray) -> dict[str, float]:
    """The parameter mapping of ``centres`` ((h, 2) array)."""
    out: dict[str, float] = {}
    for i, (cx, cy) in enumerate(np.asarray(centres, dtype=np.float64), start=1):
        out[f"cx{i}"], out[f"cy{i}"] = float(cx), float(cy)
    return out


def hazard_walks(
    n: int,
    seed: int,
    centres: np.ndarray = HAZARD_CENTRES,
    radius: float = 0.3,
    steps: int = 60,
    step_size: float = 0.08,
) -> TraceSet:
    """``n`` random walks (start uniform in [-2, 2]^2, Gaussian steps), oracle-labelled."""
    from cospec import stl

    rng = np.random.default_rng(seed)
    start = rng.uniform(-2.0, 2.0, size=(n, 1, 2))
    walk = start + np.cumsum(rng.normal(scale=step_size, size=(n, steps, 2)), axis=1)
    traces = np.concatenate([start, walk], axis=1)
    centres = np.asarray(centres, dtype=np.float64)
    f = stl.parse(hazard_template(len(centres), radius), ["x", "y"]).bind(hazard_truth(centres))
    ts = TraceSet(("x", "y"), traces, provenance={"source": "synthetic-hazard-walks"})
    return ts.with_labels(stl.satisfied(f, ts.traces), labeler="oracle")
