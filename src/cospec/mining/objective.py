"""The upper level's objective: balanced misclassification rate of a bound pSTL formula.

A trace is predicted safe iff its robustness at time 0 is strictly positive, the rule the paper
uses to label traces (Eq. labeling) and that ``cospec.stl.satisfied`` implements. Robustness
exactly 0 therefore counts as predicted *unsafe*: a safe trace at 0 is a false negative, an
unsafe trace at 0 is correctly classified.

The rate is the mean of the per-class error rates over the classes present: half of (false
negative rate on safe traces + false positive rate on unsafe traces) when both are present (the
paper's Eq. objective); the one class's error rate when only one is.

Imports numpy only (and ``cospec.stl`` for robustness).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from cospec.traces import SAFE, UNSAFE, TraceSet

__all__ = [
    "balanced_mcr",
    "hinge_from_robustness",
    "mcr_from_robustness",
    "margin_from_robustness",
    "robustness_matrix",
    "slack_from_robustness",
]

# Upper bound on candidates x traces x steps evaluated in one call to the STL engine.
_CHUNK_ELEMENTS = 4_000_000


def _as_2d(rob: np.ndarray) -> tuple[np.ndarray, bool]:
    rob = np.asarray(rob, dtype=np.float64)
    if rob.ndim == 1:
        return rob[None, :], True
    if rob.ndim != 2:
        raise ValueError(f"robustness must be (n,) or (m, n), got shape {rob.shape}")
    return rob, False


def mcr_from_robustness(rob: np.ndarray, labels: np.ndarray) -> np.ndarray | float:
    """Balanced misclassification rate from robustness (n,) or (m, n) and labels (n,)."""
    r, single = _as_2d(rob)
    labels = np.asarray(labels)
    if labels.shape != (r.shape[1],):
        raise ValueError(f"labels shape {labels.shape} does not match {r.shape[1]} traces")
    safe = labels == SAFE
    unsafe = labels == UNSAFE
    if not (safe.any() or unsafe.any()):
        raise ValueError("the balanced misclassification rate needs labelled traces; none are")
    pred_safe = r > 0.0
    rates = []
    if safe.any():
        rates.append((~pred_safe[:, safe]).mean(axis=1))
    if unsafe.any():
        rates.append(pred_safe[:, unsafe].mean(axis=1))
    out = np.mean(rates, axis=0)
    return float(out[0]) if single else out


def margin_from_robustness(rob: np.ndarray, labels: np.ndarray) -> np.ndarray | float:
    """Smallest |robustness| over the correctly classified labelled traces (0 if none are).

    Larger is better: the decision boundary keeps further away from every trace it gets right.
    """
    r, single = _as_2d(rob)
    labels = np.asarray(labels)
    sign = np.where(labels == SAFE, 1.0, np.where(labels == UNSAFE, -1.0, np.nan))
    keep = ~np.isnan(sign)
    signed = r[:, keep] * sign[keep]
    # Correct: safe with rho > 0 (signed > 0), unsafe with rho <= 0 (signed >= 0).
    correct = np.where(sign[keep] > 0, signed > 0, signed >= 0)
    masked = np.where(correct, np.abs(signed), np.inf)
    out = masked.min(axis=1) if masked.shape[1] else np.full(r.shape[0], np.inf)
    out = np.where(np.isinf(out), 0.0, out)
    return float(out[0]) if single else out


def slack_from_robustness(rob: np.ndarray, labels: np.ndarray) -> np.ndarray | float:
    """Mean robustness over the correctly classified safe traces (inf if there are none).

    Smaller is tighter: the formula hugs the safe traces on every side at once, the most
    restrictive choice the safe data allows.
    """
    r, single = _as_2d(rob)
    safe = np.asarray(labels) == SAFE
    rs = r[:, safe]
    ok = rs > 0.0
    count = ok.sum(axis=1)
    total = np.where(ok, rs, 0.0).sum(axis=1)
    out = np.where(count > 0, total / np.maximum(count, 1), np.inf)
    return float(out[0]) if single else out


def hinge_from_robustness(rob: np.ndarray, labels: np.ndarray) -> np.ndarray | float:
    """How wrong the misclassified traces are: balanced mean of their |robustness|.

    Per class, the sum of |robustness| over its misclassified traces divided by the class size;
    averaged over the classes present. 0 exactly when the rate is 0. Continuous in the
    parameters, so it shows a search which way the next misclassified trace is won back.
    """
    r, single = _as_2d(rob)
    labels = np.asarray(labels)
    safe = labels == SAFE
    unsafe = labels == UNSAFE
    terms = []
    if safe.any():
        rs = r[:, safe]
        terms.append(np.where(rs > 0.0, 0.0, -rs).mean(axis=1))
    if unsafe.any():
        ru = r[:, unsafe]
        terms.append(np.where(ru > 0.0, ru, 0.0).mean(axis=1))
    out = np.mean(terms, axis=0)
    return float(out[0]) if single else out


def robustness_matrix(formula: Any, traceset: TraceSet, params: Any = None) -> np.ndarray:
    """Robustness of every trace, (n,) for a bound formula or a mapping, (m, n) for an array.

    Large parameter batches are split so one call to the STL engine stays within memory.
    """
    from cospec import stl

    if params is None or isinstance(params, Mapping):
        return np.asarray(
            stl.robustness(formula, traceset.traces, params=params, lengths=traceset.lengths),
            dtype=np.float64,
        )
    P = np.asarray(params, dtype=np.float64)
    if P.ndim != 2:
        raise ValueError(f"params array must be (m, k), got shape {P.shape}")
    n = len(traceset)
    per_candidate = max(1, n * traceset.T)
    chunk = max(1, _CHUNK_ELEMENTS // per_candidate)
    out = np.empty((P.shape[0], n), dtype=np.float64)
    for start in range(0, P.shape[0], chunk):
        block = P[start : start + chunk]
        out[start : start + len(block)] = stl.robustness(
            formula, traceset.traces, params=block, lengths=traceset.lengths
        )
    return out


def balanced_mcr(formula: Any, traceset: TraceSet, params: Any = None) -> np.ndarray | float:
    """The paper's balanced misclassification rate of ``formula`` on the labelled traces.

    ``params``: None (bound formula), a mapping name -> value (a float back), or an (m, k)
    array in ``formula.parameters`` order (an (m,) array back).
    """
    labelled = traceset.labelled
    if len(labelled) == 0:
        raise ValueError("the balanced misclassification rate needs labelled traces; none are")
    rob = robustness_matrix(formula, labelled, params)
    return mcr_from_robustness(rob, labelled.labels)
