"""Fast resets against the stock Safety-Gymnasium rebuild, in lock-step.

Stock navigation resets cost ~1.1 s each, so the episodes here are short and few.
"""

from __future__ import annotations

import numpy as np
import pytest
import safety_gymnasium

from cospec.envs import get_case, make
from cospec.envs.fast_reset import is_installed, model_differences


def _lockstep(stock, fast, n_episodes: int, steps: int, seed: int) -> int:
    """Run both envs with the same seeds and actions; assert equality; return steps compared."""
    rng = np.random.default_rng(seed)
    compared = 0
    for episode in range(n_episodes):
        reset_seed = seed + episode if episode % 2 == 0 else None  # seeded and unseeded resets
        obs_s, info_s = stock.reset(seed=reset_seed)
        obs_f, info_f = fast.reset(seed=reset_seed)
        model_s, model_f = stock.unwrapped.task.model, fast.unwrapped.task.model
        assert model_differences(model_s, model_f, textures=episode == 0) == []
        assert np.array_equal(obs_s, obs_f)
        assert np.array_equal(info_s["signal"], info_f["signal"])
        for _ in range(steps):
            action = rng.uniform(-1.0, 1.0, 2)
            out_s, out_f = stock.step(action), fast.step(action)
            for a, b in zip(out_s[:4], out_f[:4]):  # obs, reward, terminated, truncated
                assert np.array_equal(a, b)
            assert out_s[4]["env_cost"] == out_f[4]["env_cost"]
            assert np.array_equal(out_s[4]["signal"], out_f[4]["signal"])
            compared += 1
            if out_s[2] or out_s[3]:
                break
    return compared


@pytest.mark.parametrize("name", ["circle", "goal"])
def test_fast_reset_is_bit_identical_to_stock(name):
    case = get_case(name)
    stock = make(case, seed=11, fast_reset=False, episode_length=120)
    fast = make(case, seed=11, fast_reset=True, episode_length=120)
    assert is_installed(fast) and not is_installed(stock)
    assert _lockstep(stock, fast, n_episodes=3, steps=120, seed=11) == 3 * 120
    stats = fast.fast_reset_stats
    assert stats.fast == 2 and stats.full + stats.cached == 1
    if name == "goal":
        # a structure change (a ninth hazard) falls back to a full compile, still identical
        for env in (stock, fast):
            env.unwrapped.task.hazards.num = 9
            env.unwrapped.task.placements_conf.placements = None
        assert _lockstep(stock, fast, n_episodes=2, steps=40, seed=5) == 80
        assert stats.full + stats.cached == 2 and stats.fast == 3
        assert stats.fallback_reasons[-1] == "structure or textures changed"
        assert fast.unwrapped.task.model.nbody == stock.unwrapped.task.model.nbody
    stock.close()
    fast.close()


def test_cospec_env_matches_plain_safety_gymnasium():
    """make(case) observes exactly what safety_gymnasium.make(env_id) does (same seed)."""
    plain = safety_gymnasium.make("SafetyPointCircle1-v0")
    ours = make("circle", seed=3)
    obs_p, _ = plain.reset(seed=3)
    obs_o, info = ours.reset(seed=3)
    assert np.array_equal(obs_p, obs_o)
    assert np.array_equal(info["signal"], plain.unwrapped.task.agent.pos[:2])
    for _ in range(25):
        a = np.array([0.7, -0.3])
        obs_p, reward_p, cost_p, *_ = plain.step(a)
        obs_o, reward_o, _, _, info = ours.step(a)
        assert np.array_equal(obs_p, obs_o) and reward_p == reward_o
        assert cost_p == info["env_cost"]
    # a second env of the same task starts from the process's cached model, not a recompile
    again = make("circle", seed=3)
    again.reset(seed=3)
    assert again.fast_reset_stats.cached == 1 and again.fast_reset_stats.full == 0
    assert model_differences(again.unwrapped.task.model, plain.unwrapped.task.model) == []
    plain.close()
    ours.close()
    again.close()


def test_light_compile_failure_falls_back_to_a_full_compile(monkeypatch):
    from cospec.envs import fast_reset

    monkeypatch.setattr(fast_reset, "_light_xml", lambda xml: "<mujoco><broken")
    env = make("circle", seed=0, episode_length=5)
    obs, info = env.reset()
    assert obs.shape == (28,) and info["signal"].shape == (2,)
    env.step(np.zeros(2))
    env.reset()
    stats = env.fast_reset_stats
    assert (stats.fast, stats.full) == (0, 2)
    assert all("light compile failed" in r for r in stats.fallback_reasons)
    env.close()
