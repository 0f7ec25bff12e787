"""initial_traces on all three cases: labelled by the oracle, deterministic, clear failures."""

from __future__ import annotations

import numpy as np
import pytest

from cospec.envs import get_case, initial_traces, oracle_labels
from cospec.envs.initial import InitialTracesError


@pytest.mark.parametrize(
    ("name", "n_safe", "n_unsafe", "seed"),
    [("circle", 4, 4, 1), ("halfcheetah_velocity", 3, 3, 1), ("goal", 2, 2, 0)],
)
def test_initial_traces_have_the_asked_labels(name, n_safe, n_unsafe, seed):
    case = get_case(name)
    ts = initial_traces(name, n_safe=n_safe, n_unsafe=n_unsafe, seed=seed)
    assert ts.signals == case.signals
    assert (ts.n_safe, ts.n_unsafe, len(ts)) == (n_safe, n_unsafe, n_safe + n_unsafe)
    assert ts.labels.tolist() == [1] * n_safe + [0] * n_unsafe
    assert np.array_equal(oracle_labels(case, ts), ts.labels == 1)
    assert ts.T == case.episode_length and (ts.lengths == case.episode_length).all()
    prov = ts.provenance[0]
    assert prov["source"] == "initial" and prov["labeler"] == "oracle"
    assert prov["policy"] in ("noise", "constant", "gait") and prov["seed"] == seed


def test_initial_traces_are_deterministic_per_seed():
    a = initial_traces("halfcheetah_velocity", n_safe=2, n_unsafe=1, seed=5)
    b = initial_traces("halfcheetah_velocity", n_safe=2, n_unsafe=1, seed=5)
    c = initial_traces("halfcheetah_velocity", n_safe=2, n_unsafe=0, seed=6)
    assert np.array_equal(a.traces, b.traces) and a.provenance == b.provenance
    assert len(c) == 2 and not np.array_equal(a.traces[:2], c.traces)


def test_initial_traces_say_when_a_kind_cannot_be_found():
    # a limit no simple policy reaches: every trace is safe
    never = get_case("halfcheetah_velocity").replace(true_params={"u_max": 1e6})
    with pytest.raises(InitialTracesError, match=r"0/1 unsafe traces in 3 episodes"):
        initial_traces(never, n_safe=1, n_unsafe=1, max_episodes=3)
    no_truth = get_case("circle").replace(true_params=None)
    with pytest.raises(ValueError, match="no true constraint"):
        initial_traces(no_truth, n_safe=1, n_unsafe=1)
