"""The upper level: fit pSTL parameters to safe/unsafe labelled traces.

``import cospec.mining`` needs numpy and scipy only; BoTorch (and torch) are imported when a
Bayesian-optimisation fit runs.
"""

from cospec.mining.fit import fit
from cospec.mining.metrics import headline_error, parameter_error
from cospec.mining.objective import balanced_mcr
from cospec.mining.polish import PolishSettings
from cospec.mining.result import FitResult
from cospec.mining.suspects import suspect_labels
from cospec.mining.version_space import VersionSpace, VersionSpaceSettings, auto_tolerance

__all__ = [
    "auto_tolerance",
    "balanced_mcr",
    "fit",
    "FitResult",
    "headline_error",
    "parameter_error",
    "PolishSettings",
    "suspect_labels",
    "VersionSpace",
    "VersionSpaceSettings",
]
