"""Signs that a run is failing, read from its run directory, with what to try.

A run that trains a policy which cannot be made safe, or that gives up its task to stay safe,
otherwise ends in a silent poor result. :func:`diagnose` reads each finished iteration (its
training metrics and its rollouts' costs under the learned formula, never the truth) and
returns one warning per sign it finds:

- ``lambda_at_cap``: after the multiplier's warm-up, lambda sat at its cap (``lambda_max``) in at
  least half of the training's epochs, and some of the policy's rollouts still broke the learned
  formula: the constraint was not met even at the largest weight. (A policy that keeps the
  formula with lambda at its cap only spends its margin: that is no failure.)
- ``return_collapse``: the policy's rollouts returned less than half of the best earlier
  iteration's (and that one returned something): the cost now outweighs the task.
- ``never_safe``: in two iterations in a row, none of the policy's own rollouts kept the learned
  formula.

The loop logs each new warning after its iteration and ``summary.json`` lists them all.
"""

from __future__ import annotations

import csv
from typing import Any

import numpy as np

__all__ = ["diagnose", "CAP_SHARE", "COLLAPSE_SHARE"]

CAP_SHARE = 0.5  # of the epochs after the warm-up with lambda at its cap
COLLAPSE_SHARE = 0.5  # of the best earlier iteration's return


def _epochs(path) -> list[dict[str, str]]:
    if not path.exists():
        return []
    with path.open(newline="") as fh:
        return list(csv.DictReader(fh))


def _float(x: Any) -> float | None:
    try:
        v = float(x)
    except (TypeError, ValueError):
        return None
    return v if np.isfinite(v) else None


def lambda_at_cap(rows: list[dict[str, str]], cfg: Any) -> float | None:
    """The share of a training's epochs, after the multiplier's warm-up (counted in the agent's
    own steps, as the agent counts it), with lambda at ``cfg.lambda_max`` (None: no cap, or no
    epoch after the warm-up)."""
    cap = getattr(cfg, "lambda_max", None)
    if cap is None or cap <= 0:
        return None
    after = max(int(cfg.lambda_warmup_steps), int(cfg.learning_starts))
    lams = [
        _float(r.get("lambda"))
        for r in rows
        if (_float(r.get("env_steps")) or 0) > after and _float(r.get("lambda")) is not None
    ]
    if not lams:
        return None
    return float(np.mean([lam >= 0.99 * cap for lam in lams]))


def diagnose(rd: Any, cfg: Any, records: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Warnings (code, iteration, message, advice) for the iterations in ``records``."""
    from cospec.fileio import read_json

    out: list[dict[str, Any]] = []
    unsafe_run = 0
    best = best_k = None
    for rec in records:
        k = rec["iteration"]
        it = rd.iteration(k)
        share = lambda_at_cap(_epochs(it / "train" / "metrics.csv"), cfg)
        info_path = it / "rollouts_eval.json"
        learned = None
        if info_path.exists():
            learned = read_json(info_path).get("costs", {}).get("learned")
        breaks = learned is not None and len(learned) > 0 and max(learned) > 0
        if share is not None and share >= CAP_SHARE and breaks:
            out.append({
                "code": "lambda_at_cap",
                "iteration": k,
                "message": f"lambda sat at its cap {cfg.lambda_max:g} in {share:.0%} of the "
                           "training's epochs after its warm-up, and "
                           f"{sum(c > 0 for c in learned)} of the policy's {len(learned)} "
                           "rollouts broke the learned formula",
                "advice": "allow more cost (--set cost_limit=...), a narrower margin (--set "
                          "cost_margin=...) or a larger cap (--set lambda_max=...); check that "
                          "the template's bounds admit a safe way to do the task",
            })  # fmt: skip
        ret = _float(rec.get("mean_return"))
        if ret is not None and best is not None and best > 0 and ret < COLLAPSE_SHARE * best:
            out.append({
                "code": "return_collapse",
                "iteration": k,
                "message": f"the policy's rollouts returned {ret:.4g}, less than "
                           f"{COLLAPSE_SHARE:.0%} of iteration {best_k}'s {best:.4g}",
                "advice": "the training cost outweighs the task: a smaller cap (--set "
                          "lambda_max=...) or a smaller margin (--set cost_margin=...)",
            })  # fmt: skip
        if ret is not None and (best is None or ret > best):
            best, best_k = ret, k
        if learned is not None and len(learned):
            unsafe_run = unsafe_run + 1 if min(learned) > 0 else 0
            if unsafe_run == 2:
                out.append({
                    "code": "never_safe",
                    "iteration": k,
                    "message": f"none of the policy's rollouts kept the learned formula in "
                               f"iterations {k - 1} and {k}",
                    "advice": "the policy cannot meet the learned constraint at this budget: "
                              "more steps (--first-steps, --later-steps), a larger cap (--set "
                              "lambda_max=...), or a template whose bounds admit the task",
                })  # fmt: skip
    return out
