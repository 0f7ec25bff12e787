"""Which iteration's policy a finished run hands back (cospec.loop.choice)."""

from __future__ import annotations

import numpy as np
import pytest

from cospec.loop.choice import choose_policy
from cospec.loop.queries import own_mask
from cospec.traces import TraceSet


def judged(*rows):
    return [{"iteration": i + 1, "agent_steps": 100 * (i + 1), "mean_return": ret,
             "rollouts": 50, "judged_safe": safe} for i, (ret, safe) in enumerate(rows)]  # fmt: skip


def test_the_latest_iteration_judged_safe_enough():
    # the goal at radius 0.2: iteration 5 runs fastest but through a hazard the last labels found
    rows = judged((7.6, 0.74), (11.6, 0.60), (13.8, 0.94), (15.1, 0.88), (20.8, 0.34))
    k, why = choose_policy(rows, 0.75, "last_safe")
    assert k == 4 and "iteration 4" in why and "2 iteration(s)" in why
    assert choose_policy(rows, 0.75, "last")[0] == 5
    assert choose_policy(rows, 0.9, "last_safe")[0] == 3  # only iteration 3 is 90% safe
    # the last one passing: the paper's answer, whatever an earlier one returned
    assert choose_policy(judged((4.62, 0.9), (4.60, 0.9)), 0.75, "last_safe")[0] == 2


def test_without_a_safe_enough_iteration_the_last():
    k, why = choose_policy(judged((9.0, 0.46), (2.0, 0.44), (5.0, 0.42)), 0.75, "last_safe")
    assert k == 3 and "the last" in why


def test_an_unknown_rule_or_no_iteration_is_an_error():
    with pytest.raises(ValueError, match="final_policy"):
        choose_policy(judged((1.0, 1.0)), 0.9, "best")
    with pytest.raises(ValueError, match="at least one"):
        choose_policy([], 0.9, "last_safe")


def test_own_rollouts_leave_out_the_noisy_and_the_steered_ones():
    prov = [{"action_noise": 0.0}, {"action_noise": 0.3}, {"action_noise": 0.0, "goal": [1, 0]},
            {"action_noise": 0.0}]  # fmt: skip
    pool = TraceSet(("x",), np.arange(4 * 5, dtype=float).reshape(4, 5, 1), provenance=prov)
    own = pool.select(own_mask(pool))
    np.testing.assert_array_equal(own.traces, pool.traces[[0, 3]])
