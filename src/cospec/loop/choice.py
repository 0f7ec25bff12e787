"""Which iteration's policy a finished run hands back.

The paper hands back the last iteration's policy. When the loop stops on its iteration budget
rather than on alpha, that policy may have trained under a fit that had just lost a hazard, and
the labels it then earned showed it driving through one (the goal at radius 0.2: the last
policy's rollouts 34% safe, the one before 90%). By then the run knows more than any of its
trainings did: the final fit is made from every label, the last iteration's included. Rule
``last_safe`` judges each iteration's own rollouts (the policy's, without pool noise or a
placed goal) by that final specification and hands back the latest policy judged at least
``delta`` safe; where none is, the last (a fit that passes no iteration tells them apart no
better: on the goal's 3-iteration run at radius 0.2 it judged all three 42-46% safe, truly
72-80%). So it departs from the paper's answer only where the final fit has seen the last
policy fail and an earlier one pass. The judgement costs no labels and no env steps: the rollouts are
those the iteration already made. (Taking the highest return among the iterations judged safe
enough instead traded cost for returns within noise of each other: docs/run-directory.md.)
"""

from __future__ import annotations

from typing import Any

import numpy as np

from cospec.loop.queries import own_mask
from cospec.traces import TraceSet

POLICY_RULES = ("last_safe", "last")


def judge_iterations(rd: Any, records: list[dict[str, Any]], formula: Any) -> list[dict[str, Any]]:
    """Per iteration: its policy's own rollouts judged by ``formula`` (the final fit).

    Each entry: ``iteration``, ``agent_steps``, ``mean_return`` (of those rollouts, from the
    iteration's record), ``rollouts`` and ``judged_safe`` (the share ``formula`` calls safe)."""
    from cospec.mining.objective import robustness_matrix

    out = []
    for rec in records:
        k = rec["iteration"]
        pool = TraceSet.load(rd.iteration(k) / "rollouts.npz")
        own = pool.select(own_mask(pool))
        safe = float(np.mean(robustness_matrix(formula, own) > 0.0)) if len(own) else 0.0
        out.append({"iteration": k, "agent_steps": int(rec["agent_steps"]),
                    "mean_return": float(rec["mean_return"]), "rollouts": len(own),
                    "judged_safe": safe})  # fmt: skip
    return out


def choose_policy(judged: list[dict[str, Any]], delta: float, rule: str) -> tuple[int, str]:
    """(iteration, sentence): the policy a run with these judged iterations hands back."""
    if rule not in POLICY_RULES:
        raise ValueError(f"final_policy must be one of {', '.join(POLICY_RULES)}, got {rule!r}")
    if not judged:
        raise ValueError("choose_policy needs at least one iteration")
    last = judged[-1]
    if rule == "last":
        return last["iteration"], f"the last iteration's policy (iteration {last['iteration']})"
    safe = [j for j in judged if j["judged_safe"] >= delta]
    if safe:
        best = safe[-1]
        why = (f"the latest of the {len(safe)} iteration(s) whose own rollouts the final fit "
               f"judges >= {delta:.2f} safe")  # fmt: skip
    else:
        best = last
        why = f"no iteration's own rollouts are judged >= {delta:.2f} safe; the last"
    return best["iteration"], (
        f"iteration {best['iteration']}'s policy ({best['judged_safe']:.0%} of its own rollouts "
        f"judged safe by the final fit): {why}"
    )
