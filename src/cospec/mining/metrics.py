"""How far learned parameters are from the true ones.

For templates made of interchangeable parts (the goal case's eight hazards), a learned hazard
may sit at any true hazard's place; parts are matched one-to-one by the assignment that
minimises the summed Euclidean distance (Hungarian method, scipy) before measuring.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

__all__ = ["parameter_error", "headline_error", "groups_by_index", "HAZARD_KINDS"]

# Names accepted for "match the numbered groups of this template" (the goal case).
HAZARD_KINDS = ("hazards", "goal")
_PLAIN_KINDS = (None, "plain", "none", "circle", "halfcheetah_velocity")
_INDEX = re.compile(r"^(.*?)_?(\d+)$")


def groups_by_index(names: Sequence[str]) -> list[tuple[str, ...]]:
    """Group parameter names by their trailing number: cx_1, cy_1 | cx_2, cy_2 | ..."""
    groups: dict[str, list[str]] = {}
    for name in names:
        m = _INDEX.match(name)
        if not m:
            raise ValueError(
                f"parameter {name!r} has no trailing index, so it cannot be grouped as a hazard"
            )
        groups.setdefault(m.group(2), []).append(name)
    out = [tuple(g) for _, g in sorted(groups.items(), key=lambda kv: int(kv[0]))]
    shapes = {tuple(_INDEX.match(n).group(1) for n in g) for g in out}
    if len(shapes) != 1:
        raise ValueError(f"hazard groups do not all have the same coordinates: {out}")
    return out


def parameter_error(
    kind_or_groups: Any, learned: Mapping[str, float], true: Mapping[str, float]
) -> dict[str, Any]:
    """Errors of ``learned`` against ``true``.

    ``kind_or_groups``: None / "plain" / "circle" / "halfcheetah_velocity" for parameter-wise
    absolute errors; "hazards" / "goal" to match groups found by trailing index; or an explicit
    list of name tuples, each one interchangeable part. Always returns ``per_parameter``
    (absolute error of each learned name against the true value it was matched to),
    ``mean_abs`` and ``max_abs``; with groups also ``assignment`` (learned group -> true group),
    ``group_errors`` (Euclidean distance per learned group), ``mean_group_error`` and
    ``max_group_error``.
    """
    learned = {k: float(v) for k, v in learned.items()}
    true = {k: float(v) for k, v in true.items()}
    if set(learned) != set(true):
        raise ValueError(
            f"learned and true name different parameters: only learned "
            f"{sorted(set(learned) - set(true))}, only true {sorted(set(true) - set(learned))}"
        )
    if isinstance(kind_or_groups, str) or kind_or_groups is None:
        kind = kind_or_groups.lower() if isinstance(kind_or_groups, str) else None
        if kind in _PLAIN_KINDS:
            per = {k: abs(learned[k] - true[k]) for k in true}
            return _summary(per)
        if kind not in HAZARD_KINDS:
            raise ValueError(
                f"unknown template kind {kind_or_groups!r}; use one of "
                f"{[k for k in _PLAIN_KINDS if k] + list(HAZARD_KINDS)} or a list of groups"
            )
        groups = groups_by_index(list(true))
    else:
        groups = [tuple(g) for g in kind_or_groups]
        flat = [n for g in groups for n in g]
        if sorted(flat) != sorted(true) or len(set(flat)) != len(flat):
            raise ValueError(f"groups {groups} must list every parameter {sorted(true)} once")
        if len({len(g) for g in groups}) != 1:
            raise ValueError(f"groups must all have the same size: {groups}")

    from scipy.optimize import linear_sum_assignment

    L = np.array([[learned[n] for n in g] for g in groups])
    R = np.array([[true[n] for n in g] for g in groups])
    dist = np.linalg.norm(L[:, None, :] - R[None, :, :], axis=2)
    rows, cols = linear_sum_assignment(dist)
    per: dict[str, float] = {}
    for r, c in zip(rows, cols):
        for j, name in enumerate(groups[r]):
            per[name] = abs(L[r, j] - R[c, j])
    out = _summary(per)
    g_err = [float(dist[r, c]) for r, c in zip(rows, cols)]
    out["assignment"] = {int(r): int(c) for r, c in zip(rows, cols)}
    out["group_errors"] = g_err
    out["mean_group_error"] = float(np.mean(g_err))
    out["max_group_error"] = float(np.max(g_err))
    return out


def headline_error(
    kind: str | None, learned: Mapping[str, float], true: Mapping[str, float]
) -> float:
    """The one figure the benchmarks and docs quote: the mean matched centre error for a hazard
    template (``kind`` "goal" / "hazards"), else the largest absolute parameter error."""
    err = parameter_error(kind if kind in HAZARD_KINDS else None, learned, true)
    return float(err["mean_group_error"] if "mean_group_error" in err else err["max_abs"])


def _summary(per: dict[str, float]) -> dict[str, Any]:
    vals = np.array(list(per.values()), dtype=np.float64)
    return {
        "per_parameter": {k: float(v) for k, v in per.items()},
        "mean_abs": float(vals.mean()) if vals.size else 0.0,
        "max_abs": float(vals.max()) if vals.size else 0.0,
    }
