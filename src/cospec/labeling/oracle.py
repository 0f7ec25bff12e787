"""The oracle labeller of the paper's experiments: the true formula's robustness decides."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from cospec.labeling.protocol import LabelContext
    from cospec.stl import Formula
    from cospec.traces import TraceSet

__all__ = ["OracleLabeler"]


class OracleLabeler:
    """Labels a trace safe iff it satisfies the (bound) true formula: robustness > 0."""

    name = "oracle"

    def __init__(self, formula: Formula) -> None:
        if formula is None:
            raise ValueError("the oracle labeller needs the true formula")
        if tuple(getattr(formula, "parameters", ())):
            raise ValueError(
                f"the oracle's formula has unbound parameters {tuple(formula.parameters)}"
            )
        self.formula = formula

    def label(self, traces: TraceSet, context: LabelContext | None = None) -> np.ndarray:
        """A bool array, True where the trace satisfies the formula."""
        from cospec.stl import satisfied

        if len(traces) == 0:
            return np.zeros(0, dtype=bool)
        return np.asarray(
            satisfied(self.formula, traces.traces, lengths=traces.lengths), dtype=bool
        ).reshape(len(traces))
