"""Settings derived from a case (cospec.rl.derive), the reward scale lambda is weighed in, and
the warnings of a failing run (cospec.loop.health)."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest
from tests.test_rl import Cheetah, tiny

from cospec.envs import get_case
from cospec.fileio import write_json
from cospec.loop.health import diagnose
from cospec.loop.rundir import RunDir
from cospec.rl import Agent, TD3Config, preset, train
from cospec.rl.config import derived_settings
from cospec.rl.derive import derive
from cospec.stl import parse

ZOO = Path(__file__).resolve().parents[1] / "examples" / "zoo"


def _case(tmp_path, **fields):
    body = {
        "env_id": "SafetyHalfCheetahVelocity-v1",
        "signals": {"v_x": {"source": "info:x_velocity", "at_reset": "data.qvel[0]"}},
        "template": "G(not(v_x > u_max))",
        "bounds": {"u_max": [0.0, 4.0]},
        "true_params": {"u_max": 3.2},
        "episode_length": 400,
        **fields,
    }
    import yaml

    path = tmp_path / "mine.yaml"
    path.write_text(yaml.safe_dump(body))
    return get_case(str(path))


def test_rules_read_the_case_and_leave_its_own_values(tmp_path):
    case = _case(tmp_path)
    d = {x.name: x for x in derive(case, "quick", 50_000, probe=False)}
    assert d["cost_margin"].value == pytest.approx(0.05 * 4.0)
    assert d["cost_limit"].value == pytest.approx(0.005 * 400)
    assert d["pid_integral_clip"].value == d["cost_limit"].value
    assert d["pid_kp"].value == pytest.approx(0.1 / 2.0)
    assert d["pid_ki"].value == pytest.approx(5e-4 / 2.0)
    assert d["lambda_warmup_steps"].value == 10_000
    assert d["reward_normalise"].value is True and d["cost_critics"].value == 2
    assert "median_bound_width 4" in d["cost_margin"].line()
    assert derive(case, "paper", 50_000) == []  # the paper keeps its table
    own = _case(tmp_path, presets={"quick": {"rl": {"cost_margin": 0.5, "lambda_max": 2.0}}})
    names = {x.name for x in derive(own, "quick", 50_000, probe=False)}
    assert "cost_margin" not in names and "lambda_max" not in names and "cost_limit" in names
    cfg = preset("quick", own)
    assert cfg.cost_margin == 0.5 and cfg.lambda_max == 2.0 and cfg.cost_limit == 2.0
    assert cfg.reward_normalise is True


@pytest.mark.parametrize("name", ["circle", "goal", "halfcheetah_velocity"])
def test_the_paper_cases_keep_every_value_they_were_measured_with(name):
    """Each built-in case sets every derived field itself, so no rule changes its figures."""
    assert derived_settings(name, "quick") == [] and derived_settings(name, "standard") == []
    assert preset("quick", name).reward_normalise is False


def test_the_probe_tells_a_signal_in_the_observation_from_one_outside_it():
    from cospec.envs.probe import observability

    hopper = observability(get_case(str(ZOO / "hopper_velocity.yaml")), steps=600)
    car = observability(get_case(str(ZOO / "car_band.yaml")), ["x"], steps=600)
    assert hopper["v_x"] > 0.9  # the hopper's forward velocity is in its observation
    assert car["x"] < 0.5  # the car's x is not in its lidar and sensors
    d = {x.name: x.value for x in derived_settings(get_case(str(ZOO / "car_band.yaml")), "quick")}
    assert d["observe_signals"] is True


def test_the_reward_scale_is_the_mean_absolute_reward_of_recent_episodes_and_resumes(tmp_path):
    f = parse("G(not(v > 0.2))", signals=["v"])
    cfg = tiny(multiplier="pid", cost_limit=1.0, reward_normalise=True, cost_window=3)
    agent = train(Cheetah(max_steps=60), f, 300, cfg, seed=1, progress=False)
    want = []
    for start, length, stride in agent.recent_episodes:
        slots = agent.buffer.slots(start, length, stride)
        want.append(np.abs(agent.buffer.rew[slots]).mean())
    assert len(want) == 3 and agent.reward_scale == pytest.approx(np.mean(want), rel=1e-6)
    assert agent.reward_scale != 1.0
    agent.save(tmp_path / "a.pt")
    assert Agent.load(tmp_path / "a.pt").reward_scale == agent.reward_scale


def _metrics(path: Path, rows: list[dict]) -> None:
    path.mkdir(parents=True, exist_ok=True)
    with (path / "metrics.csv").open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=["env_steps", "lambda"])
        w.writeheader()
        w.writerows(rows)


def test_a_failing_run_says_what_happened_and_what_to_try(tmp_path):
    rd = RunDir(tmp_path)
    cfg = TD3Config(lambda_max=5.0, lambda_warmup_steps=1000, learning_starts=500)
    capped = [{"env_steps": s, "lambda": 5.0 if s > 2000 else 0.0} for s in range(1000, 6000, 1000)]
    settled = [{"env_steps": s, "lambda": 1.0} for s in range(6000, 9000, 1000)]
    records = []
    for k, (rows, ret, learned) in enumerate(
        [(capped, 900.0, [3, 5, 1]), (settled, 300.0, [2, 4, 8]), (settled, 800.0, [0, 3, 1])],
        start=1,
    ):
        it = rd.iteration(k)
        _metrics(it / "train", rows)
        write_json(it / "rollouts_eval.json", {"costs": {"learned": learned, "true": [0, 0, 0]}})
        records.append({"iteration": k, "mean_return": ret, "agent_steps": rows[-1]["env_steps"]})
    warnings = diagnose(rd, cfg, records)
    codes = [(w["code"], w["iteration"]) for w in warnings]
    assert codes == [("lambda_at_cap", 1), ("return_collapse", 2), ("never_safe", 2)]
    assert all(w["advice"] and w["message"] for w in warnings)
    assert "75%" in warnings[0]["message"]  # 3 of the 4 epochs past the warm-up
    assert "3 of the policy's 3 rollouts" in warnings[0]["message"]
    # lambda at its cap while every rollout keeps the learned formula spends only the margin
    write_json(rd.iteration(1) / "rollouts_eval.json", {"costs": {"learned": [0, 0, 0]}})
    assert [w["code"] for w in diagnose(rd, cfg, records[:1])] == []
    # the warm-up's epochs do not count, and a cap that is never reached says nothing
    assert diagnose(rd, cfg.replace(lambda_max=50.0), records[:1]) == []


@pytest.mark.slow
def test_a_case_of_ones_own_records_its_derived_settings_and_tunes_once(tmp_path, capsys):
    from cospec.fileio import read_json
    from cospec.loop import LoopSettings, run
    from cospec.rl import Agent
    from cospec.sweep.tune import SPACE

    case = _case(tmp_path, episode_length=150)
    settings = LoopSettings(
        case=str(case.source), seed=1, max_iterations=1, first_steps=900, later_steps=300,
        rollouts=3, n_initial_safe=3, n_initial_unsafe=3, fit_budget=12, fit_n_init=6,
        eval_episodes=2, baselines=False, tune_trials=2, tune_steps=600,
        rl_overrides={"hidden_sizes": (16, 16), "batch_size": 32, "start_steps": 200,
                      "learning_starts": 200},
    )  # fmt: skip
    out = tmp_path / "run"
    logged: list[str] = []
    summary = run(settings, out, progress=False, log=logged.append)
    derived = read_json(out / "derived.json")["settings"]
    by_name = {d["name"]: d for d in derived}
    assert by_name["cost_margin"]["value"] == pytest.approx(0.2)  # 5% of bounds 4 wide
    assert by_name["cost_limit"]["inputs"] == {"episode_length": 150}
    assert any("cost_margin = 0.2" in line for line in logged)  # printed once
    tuned = read_json(out / "tuned.json")
    assert len(tuned["trials"]) == 2
    assert tuned["settings"]["lambda_max"] in SPACE["lambda_max"]
    agent = Agent.load(out / "iter_001" / "agent.pt")
    assert agent.config.lambda_max == tuned["settings"]["lambda_max"]
    assert agent.config.cost_margin == pytest.approx(tuned["settings"]["cost_margin"])
    assert agent.config.reward_normalise is True
    assert summary["derived_settings"]["cost_limit"] == pytest.approx(0.75)
    assert isinstance(summary["warnings"], list)
    # a resumed run reads both files back and searches no more
    before = (out / "tuned.json").stat().st_mtime_ns
    more = LoopSettings.from_dict({**settings.to_dict(), "max_iterations": 2})
    again = run(more, out, resume=True, progress=False, log=logged.append)
    assert (out / "tuned.json").stat().st_mtime_ns == before
    assert again["iterations"] >= 1


@pytest.mark.slow
def test_a_td3_learner_supplies_the_kind_of_initial_trace_simple_policies_miss(tmp_path):
    from cospec.envs import oracle_labels
    from cospec.loop.history import learner_traces

    case = _case(tmp_path, episode_length=100, true_params={"u_max": 0.05})
    cfg = tiny(start_steps=500, learning_starts=500)
    data, steps = learner_traces(case, 1, 2, cfg, seed=0, max_steps=10_000, log=lambda m: None)
    assert data is not None and data.n_unsafe == 2 and data.n_safe <= 1
    assert steps <= 10_000 and steps % 5_000 == 0
    assert all(p["policy"] == "td3_history" and p["agent_steps"] > 0 for p in data.provenance)
    # the labels are the oracle's
    np.testing.assert_array_equal(oracle_labels(case, data), data.labels == 1)


def test_a_run_directory_from_before_derived_settings_resumes_without_them(tmp_path):
    from cospec.loop import LoopSettings
    from cospec.loop.algorithm import Run

    case = _case(tmp_path)
    settings = LoopSettings(case=str(case.source), baselines=False)
    new = Run(settings, tmp_path / "new")
    assert {d["name"] for d in new.derived} >= {"cost_margin", "cost_limit", "lambda_max"}
    assert new.rl_config.cost_margin == pytest.approx(0.2)
    old = tmp_path / "old"
    old.mkdir()
    write_json(old / "settings.json", settings.to_dict())  # no derived.json beside it
    resumed = Run(settings, old)
    assert resumed.derived == [] and resumed.rl_config.cost_margin == 0.0
