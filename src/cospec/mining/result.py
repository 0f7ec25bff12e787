"""The outcome of one parameter fit, readable as JSON."""

from __future__ import annotations

import os
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from cospec.errors import InputFileError
from cospec.fileio import read_json_object, write_json

__all__ = ["FitResult"]


@dataclass
class FitResult:
    """Best parameters, their rate, the evaluation history and timings of one fit."""

    params: dict[str, float]  # the chosen parameter values
    mcr: float  # balanced misclassification rate of ``params`` on the fitting traces
    template: str  # the pSTL template as text
    signals: tuple[str, ...]  # signal names the template speaks about
    history: list[dict[str, Any]]  # per evaluation, in order: params, mcr, margin, phase
    best_so_far: list[float]  # running minimum of the rate (the paper's BO learning curve)
    wall_time_s: float  # whole fit
    margin: float = 0.0  # smallest |robustness| over correctly classified traces at ``params``
    method: str = "bo"
    tiebreak: str = "tight"
    seed: int = 0
    budget: int = 0
    n_init: int = 0
    bounds: dict[str, tuple[float, float]] = field(default_factory=dict)
    n_safe: int = 0  # labelled traces used
    n_unsafe: int = 0
    n_tied: int = 1  # evaluations that reached the best rate
    timing: dict[str, float] = field(default_factory=dict)  # objective_s, model_s, gp_fits...
    polished: bool = False  # whether the gradient polish ran after the search
    version_space: dict[str, Any] | None = None  # VersionSpace.to_dict(), None if not sampled
    # labels every member of the version space contradicts, most suspicious first: dicts of
    # index (into the traces given to fit), label (1 safe, 0 unsafe) and margin (the smallest
    # contradicting robustness); None where the version space was not sampled (or the fit was
    # saved before suspects were kept)
    suspects: list[dict[str, Any]] | None = None

    @property
    def space(self) -> Any:
        """The version space (a ``cospec.mining.version_space.VersionSpace``), or None."""
        if self.version_space is None:
            return None
        from cospec.mining.version_space import VersionSpace

        return VersionSpace.from_dict(self.version_space)

    def choice(self, tiebreak: str) -> dict[str, float]:
        """The parameters ``tiebreak`` would have chosen among this fit's logged evaluations
        (the same selection as the fit's own; "centre" needs the version space)."""
        from cospec.mining.problem import TIEBREAKS, centre_scores, select, tiebreak_scores

        if tiebreak not in TIEBREAKS:
            raise ValueError(f"tiebreak must be one of {TIEBREAKS}, got {tiebreak!r}")
        names = list(self.params)
        X = np.array([[h["params"][p] for p in names] for h in self.history])
        rates = np.array([h["mcr"] for h in self.history])
        if tiebreak == "centre":
            if self.version_space is None:
                raise ValueError('tiebreak "centre" needs the fit\'s version space')
            lo, hi = (np.array([self.bounds[p][j] for p in names]) for j in (0, 1))
            c = np.array([self.version_space["centre"][p] for p in names])
            scores = centre_scores(X, c, lo, hi)
        else:
            margin = np.array([h["margin"] for h in self.history])
            slack = np.array([np.inf if h["slack"] is None else h["slack"] for h in self.history])
            scores = tiebreak_scores(tiebreak, margin, slack)
        return dict(zip(names, X[select(rates, scores)].tolist()))

    @property
    def width(self) -> dict[str, float] | None:
        """Width of the version space per parameter (None if it was not sampled)."""
        return None if self.version_space is None else dict(self.version_space["width"])

    @property
    def formula(self) -> Any:
        """The template bound to ``params`` (a ``cospec.stl.Formula``)."""
        from cospec import stl

        return stl.parse(self.template, signals=list(self.signals)).bind(self.params)

    def history_arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """The history as (n_eval, k) parameters in template order and (n_eval,) rates."""
        names = list(self.params)
        X = np.array([[h["params"][p] for p in names] for h in self.history], dtype=np.float64)
        return X.reshape(len(self.history), len(names)), np.array(
            [h["mcr"] for h in self.history], dtype=np.float64
        )

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-ready dict (the bound formula included as text)."""
        d = asdict(self)
        d["signals"] = list(self.signals)
        d["bounds"] = {k: [float(a), float(b)] for k, (a, b) in self.bounds.items()}
        try:
            d["formula"] = str(self.formula)
        except Exception:  # the STL engine refusing should not block saving the numbers
            d["formula"] = None
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> FitResult:
        """Inverse of :meth:`to_dict`."""
        d = dict(d)
        d.pop("formula", None)
        d["signals"] = tuple(d["signals"])
        d["bounds"] = {k: (float(v[0]), float(v[1])) for k, v in d.get("bounds", {}).items()}
        known = set(cls.__dataclass_fields__)
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"fit result has unknown fields {sorted(unknown)}")
        return cls(**d)

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write as indented JSON, atomically."""
        return write_json(path, self.to_dict(), indent=1)

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> FitResult:
        """Read a result written by :meth:`save`."""
        p = Path(path)
        d = read_json_object(p)
        try:
            return cls.from_dict(d)
        except (KeyError, TypeError, ValueError) as exc:
            raise InputFileError(p, f"not a cospec fit result ({exc!r})") from None
