"""The automated labeler of the paper's experiments: the case's true STL decides.

A trace is safe iff its robustness under the true formula is > 0 (paper, Eq. labeling).
Imports numpy and cospec.stl only.
"""

from __future__ import annotations

import os
from typing import TYPE_CHECKING, Any

import numpy as np

from cospec.envs.cases import Case, get_case

if TYPE_CHECKING:
    from cospec.traces import TraceSet

__all__ = ["oracle_labels"]


def _columns(signals: tuple[str, ...], wanted: tuple[str, ...]) -> list[int]:
    missing = [s for s in wanted if s not in signals]
    if missing:
        raise ValueError(f"the traces lack signal(s) {missing}: they have {signals}, need {wanted}")
    return [signals.index(s) for s in wanted]


def oracle_labels(
    case: str | os.PathLike[str] | Case,
    traces: TraceSet | Any,
    lengths: Any = None,
) -> np.ndarray:
    """Bool array, True where a trace satisfies the case's true formula (robustness > 0).

    ``traces``: a TraceSet (its signals are matched to the case's by name) or an array
    ``(n, T, S)`` / ``(T, S)`` with the case's signals in order; ``lengths`` only with an array.
    """
    from cospec.stl import satisfied

    case = get_case(case)
    formula = case.true_formula()
    if hasattr(traces, "signals") and hasattr(traces, "traces"):
        if lengths is not None:
            raise ValueError("lengths come from the TraceSet; do not pass them as well")
        arr = traces.traces
        cols = _columns(tuple(traces.signals), case.signals)
        if cols != list(range(arr.shape[2])):
            arr = arr[:, :, cols]
        if arr.shape[0] == 0:
            return np.zeros(0, dtype=bool)
        return np.asarray(satisfied(formula, arr, lengths=traces.lengths), dtype=bool).reshape(-1)
    arr = np.asarray(traces, dtype=np.float64)
    single = arr.ndim == 2
    if single:
        arr = arr[None]
    if arr.ndim != 3 or arr.shape[2] != len(case.signals):
        raise ValueError(
            f"traces have shape {np.shape(traces)}; expected (n, T, {len(case.signals)}) with "
            f"signals {case.signals}"
        )
    out = np.asarray(satisfied(formula, arr, lengths=lengths), dtype=bool).reshape(-1)
    return out
