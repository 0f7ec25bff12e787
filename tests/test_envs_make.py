"""cospec.envs.make on the real Safety-Gymnasium envs: API, signals, costs, seeds, overrides."""

from __future__ import annotations

import numpy as np
import pytest

from cospec.envs import get_case, make, make_vector, oracle_labels
from cospec.errors import ConfigError
from cospec.stl import pointwise


def _rollout(env, actions, seed=None):
    obs, info = env.reset(seed=seed)
    signals, costs, observations = [info["signal"]], [], [obs]
    for a in actions:
        obs, reward, terminated, truncated, info = env.step(a)
        signals.append(info["signal"])
        costs.append(info["env_cost"])
        observations.append(obs)
        if terminated or truncated:
            break
    return np.array(observations), np.array(signals), np.array(costs), truncated


@pytest.fixture(scope="module")
def goal_env():
    env = make("goal", seed=0, episode_length=200)
    yield env
    env.close()


def test_goal_hazards_fixed_where_the_true_constraint_says(goal_env):
    case = get_case("goal")
    task = goal_env.unwrapped.task
    for _ in range(2):  # fixed across resets
        goal_env.reset()
        centres = np.array(task.hazards.pos)[:, :2]
        assert np.allclose(centres, np.array(case.options["hazard_centres"]), atol=1e-8)
        assert task.hazards.size == 0.4
    assert goal_env.observation_space.shape == (60,)


def test_goal_env_cost_agrees_with_the_true_formula(goal_env):
    case = get_case("goal")
    # drive straight ahead: from most starts the point robot crosses a hazard within 200 steps
    unsafe_steps = 0
    for seed in (1, 2, 3):
        _, signals, costs, _ = _rollout(goal_env, [np.array([1.0, 0.0])] * 200, seed=seed)
        violated = pointwise(case.true_formula(), signals[1:]) < 0
        assert np.array_equal(violated, costs > 0)
        unsafe_steps += int(violated.sum())
    assert unsafe_steps > 0


def test_circle_info_signals_and_truncation():
    env = make("circle", seed=5, episode_length=30)
    obs, info = env.reset()
    assert obs.shape == env.observation_space.shape == (28,)
    assert info["signal"].dtype == np.float64 and info["signal"].shape == (2,)
    assert np.array_equal(info["signal"], env.unwrapped.task.agent.pos[:2])
    steps = 0
    while True:
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        steps += 1
        assert np.array_equal(info["signal"], env.unwrapped.task.agent.pos[:2])
        assert info["env_cost"] == float(abs(info["signal"][0]) > 1.125)
        if terminated or truncated:
            break
    assert steps == 30 and truncated and not terminated
    env.close()


def test_halfcheetah_signals_seeds_and_oracle():
    case = get_case("halfcheetah_velocity")
    env_a = make(case, seed=7, episode_length=40)
    env_b = make(case, seed=7, episode_length=40)
    assert env_a.observation_space.shape == (17,)
    rng = np.random.default_rng(0)
    actions = [rng.uniform(-1, 1, 6) for _ in range(40)]
    obs_a, sig_a, cost_a, trunc = _rollout(env_a, actions)
    obs_b, sig_b, cost_b, _ = _rollout(env_b, actions)
    assert trunc and sig_a.shape == (41, 2)
    assert np.array_equal(obs_a, obs_b) and np.array_equal(sig_a, sig_b)
    # a reset with the same seed replays the episode exactly
    obs_c, sig_c, _, _ = _rollout(env_a, actions, seed=7)
    assert np.array_equal(obs_c, obs_a) and np.array_equal(sig_c, sig_a)
    # v_x is the env's own finite-difference velocity; its cost is v_x > 3.2096
    assert np.allclose(np.diff(sig_a[:, 0]) / env_a.unwrapped.dt, sig_a[1:, 1])
    assert np.array_equal(cost_a > 0, sig_a[1:, 1] > 3.2096)
    assert oracle_labels(case, sig_a[1:][None])[0] == (not (sig_a[1:, 1] > 3.2096).any())
    # another seed gives another start
    _, sig_d, _, _ = _rollout(env_a, actions[:1], seed=8)
    assert not np.array_equal(sig_d[0], sig_a[0])
    env_a.close()
    env_b.close()


def test_make_rejects_unknown_overrides_and_env_ids():
    with pytest.raises(ConfigError, match="hazard_radius"):
        make("goal", hazard_radius=0.2)
    with pytest.raises(ConfigError, match="episode_length"):
        make("circle", episode_length=0)
    bad = get_case("circle").replace(env_id="NoSuchEnv-v9")
    with pytest.raises(ConfigError, match="NoSuchEnv-v9"):
        make(bad)


def test_custom_case_with_an_info_signal_and_a_bad_source(tmp_path):
    path = tmp_path / "cheetah.yaml"
    path.write_text(
        "env_id: SafetyHalfCheetahVelocity-v1\n"
        "signals:\n"
        "  xpos: {source: 'info:x_position', at_reset: 'data.qpos[0]'}\n"
        "  vel: {source: 'info:x_velocity', at_reset: '0.0'}\n"
        "template: G(not(vel > u))\nbounds: {u: [0, 5]}\nepisode_length: 5\n"
    )
    env = make(str(path), seed=0)
    _, info = env.reset()
    assert info["signal"][1] == 0.0
    _, _, _, _, info = env.step(np.zeros(6))
    assert info["signal"][0] == info["x_position"] and info["signal"][1] == info["x_velocity"]
    # an info signal without at_reset cannot be read at reset: the error says what to do
    no_reset = get_case(str(path)).replace(reset_sources=(None, None))
    with pytest.raises(ConfigError, match="at_reset"):
        make(no_reset).reset()
    typo = get_case(str(path)).replace(signal_sources=("data.qpoz[0]", "info:x_velocity"))
    env = make(typo, seed=0)
    env.reset()
    with pytest.raises(ConfigError, match="qpoz"):
        env.step(np.zeros(6))


def test_vector_env_stacks_signals():
    venv = make_vector("halfcheetah_velocity", num_envs=2, seed=3, episode_length=10)
    obs, info = venv.reset()
    assert obs.shape == (2, 17) and info["signal"].shape == (2, 2)
    single = make("halfcheetah_velocity", seed=4, episode_length=10)
    _, info1 = single.reset()
    assert np.array_equal(info["signal"][1], info1["signal"])  # the second env has seed + 1
    obs, reward, terminated, truncated, info = venv.step(np.zeros((2, 6)))
    assert info["signal"].shape == (2, 2) and info["env_cost"].shape == (2,)
    venv.close()
    with pytest.raises(ConfigError, match="mode"):
        make_vector("circle", mode="threads")


def test_observe_signals_appends_the_signals_and_changes_nothing_else():
    plain = make("circle", seed=2, episode_length=20)
    seen = make("circle", seed=2, episode_length=20, observe_signals=True)
    assert seen.observation_space.shape == (30,)
    assert np.isinf(seen.observation_space.high[-2:]).all()
    actions = np.random.default_rng(0).uniform(-1, 1, size=(20, 2))
    obs_p, sig_p, cost_p, _ = _rollout(plain, actions)
    obs_s, sig_s, cost_s, _ = _rollout(seen, actions)
    # the same episode: the observation gains the signals as its last two entries
    assert np.array_equal(obs_s[:, :28], obs_p)
    assert np.array_equal(obs_s[:, 28:], sig_p)
    assert np.array_equal(sig_s, sig_p) and np.array_equal(cost_s, cost_p)
    venv = make_vector("halfcheetah_velocity", num_envs=2, episode_length=5, observe_signals=True)
    obs, info = venv.reset()
    assert obs.shape == (2, 19) and np.array_equal(obs[:, 17:], info["signal"])
    for env in (plain, seen, venv):
        env.close()
