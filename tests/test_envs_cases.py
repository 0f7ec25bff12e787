"""cospec.envs without environments: the case registry, YAML cases, signal sources, the oracle."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from cospec.envs import CASES, Case, get_case, load_case, oracle_labels
from cospec.envs.cases import GOAL_HAZARD_CENTRES, goal_template
from cospec.envs.signals import parse_source
from cospec.errors import ConfigError, InputFileError
from cospec.stl import robustness
from cospec.traces import TraceSet, load_paper_traces

PAPER_DIR = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "paper_initial_traces"


def test_importing_envs_does_not_import_simulators():
    code = (
        "import sys, cospec.envs, cospec.envs.cases; cospec.envs.get_case('goal').true_formula();"
        "print(sorted(m for m in ('safety_gymnasium', 'mujoco', 'torch', 'gymnasium') "
        "if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_builtin_cases_match_the_paper():
    assert set(CASES) == {"circle", "goal", "halfcheetah_velocity"}
    c, g, h = CASES["circle"], CASES["goal"], CASES["halfcheetah_velocity"]
    assert (c.delta, g.delta, h.delta) == (0.90, 0.75, 0.90)
    assert (c.total_steps, g.total_steps, h.total_steps) == (1_000_000, 1_500_000, 1_000_000)
    assert (c.steps_per_epoch, g.steps_per_epoch, h.steps_per_epoch) == (500, 1000, 1000)
    assert (c.episode_length, g.episode_length, h.episode_length) == (500, 1000, 1000)
    assert all(case.rollouts_per_iteration == 50 and case.gamma == 0.9 for case in CASES.values())
    assert (c.fit_n_init, c.fit_budget, h.fit_n_init, h.fit_budget) == (50, 100, 50, 100)
    assert c.template == "G(not((x < x_neg) or (x > x_pos)))"
    assert c.bounds == {"x_neg": (-2.0, 0.0), "x_pos": (0.0, 2.0)}
    assert h.template == "G(not(v_x > u_max))" and h.signals == ("x", "v_x")
    assert h.true_params == {"u_max": 3.2096}
    assert g.parameters == tuple(f"c{a}{i}" for i in range(1, 9) for a in "xy")
    assert g.options["hazard_radius"] == 0.4 and "< 0.4)" in g.template
    assert [g.true_params[f"cx{i}"] for i in range(1, 9)] == [p[0] for p in GOAL_HAZARD_CENTRES]
    assert g.scene["hazards"][0] == [-0.75, 1.0, 0.4]
    assert c.scene["walls_x"] == [-1.125, 1.125] and h.scene == {"kind": "time", "signal": "v_x"}


def test_formulas_parse_and_bind():
    c = get_case("circle")
    assert c.template_formula().parameters == ("x_neg", "x_pos")
    assert c.template_formula().signals == ("x", "y")
    f = c.true_formula()
    assert tuple(f.parameters) == ()
    inside = np.array([[[0.5, 0.0]] * 3])
    outside = np.array([[[0.5, 0.0], [1.1, 0.0], [0.0, 0.0]]])
    assert robustness(f, inside)[0] == pytest.approx(0.5)
    assert robustness(f, outside)[0] == pytest.approx(-0.1)


def test_get_case_errors_and_options():
    with pytest.raises(ConfigError, match="circle, goal, halfcheetah_velocity"):
        get_case("cirlce")
    case = CASES["goal"]
    assert get_case(case) is case
    small = get_case("goal", hazard_radius=0.2)
    assert "< 0.2)" in small.template and small.env_setup["task.hazards.size"] == 0.2
    assert small.scene["hazards"][3][2] == 0.2
    with pytest.raises(ConfigError, match="hazard_radius"):
        get_case("goal", hazard_radius=0.6)
    with pytest.raises(ConfigError, match="bad option"):
        get_case("circle", hazard_radius=0.2)
    assert goal_template(2, 0.3) == (
        "G(not((sqrt((x - cx1)**2 + (y - cy1)**2) < 0.3) or "
        "(sqrt((x - cx2)**2 + (y - cy2)**2) < 0.3)))"
    )


def test_case_validation_names_the_field():
    base = CASES["circle"]
    with pytest.raises(ConfigError, match="bounds"):
        base.replace(bounds={"x_neg": (-2, 0)})
    with pytest.raises(ConfigError, match="delta"):
        base.replace(delta=1.5)
    with pytest.raises(ConfigError, match="true_params"):
        base.replace(true_params={"x_neg": -1.0})
    with pytest.raises(ConfigError, match="template"):
        base.replace(template="G(not(x <))")
    with pytest.raises(ConfigError, match="unknown field"):
        base.replace(colour="red")
    with pytest.raises(ConfigError, match="fit_budget"):
        base.replace(fit_budget=10)
    no_truth = base.replace(true_params=None)
    with pytest.raises(ConfigError, match="no true constraint"):
        no_truth.true_formula()
    assert hash(base) == hash(get_case("circle")) and base == get_case("circle")


YAML_CASE = """
name: cheetah_slow
env_id: SafetyHalfCheetahVelocity-v1
signals:
  x: data.qpos[0]
  v_x: {source: "info:x_velocity", at_reset: "data.qvel[0]"}
template: "G(not(v_x > u))"
bounds: {u: [0, 4]}
true_params: {u: 1.5}
episode_length: 50
delta: 0.8
total_steps: 1e4
"""


def test_load_case_from_yaml(tmp_path):
    path = tmp_path / "cheetah_slow.yaml"
    path.write_text(YAML_CASE)
    case = get_case(str(path))
    assert isinstance(case, Case) and case == load_case(path)
    assert case.name == "cheetah_slow" and case.signals == ("x", "v_x")
    assert case.signal_sources == ("data.qpos[0]", "info:x_velocity")
    assert case.reset_sources == (None, "data.qvel[0]")
    assert case.total_steps == 10_000 and case.delta == 0.8 and case.rollouts_per_iteration == 50
    assert case.scene == {"kind": "time", "signal": "x"}
    assert str(case.true_formula()) == str(case.template_formula().bind(u=1.5))


def test_each_case_says_how_it_runs_under_each_preset(tmp_path):
    from cospec.loop import settings_for
    from cospec.rl import preset

    hc = get_case("halfcheetah_velocity")
    assert hc.preset_settings("quick", "rl")["hidden_sizes"] == (64, 64)
    assert preset("quick", hc).hidden_sizes == (64, 64)
    assert preset("standard", "circle").total_steps == 150_000
    assert get_case("goal").fit_method == "bo_blocks"
    assert settings_for(get_case("goal"), "quick").fit_method == "bo_blocks"
    # 16 unknowns ask more per iteration; the paper preset keeps the loop's default
    assert settings_for(get_case("goal"), "standard").n_queries == 20
    assert settings_for(get_case("goal"), "quick").version_members == 256
    assert settings_for(get_case("circle"), "quick").version_members == 64
    assert settings_for(get_case("goal"), "paper").n_queries == settings_for(hc, "quick").n_queries
    assert settings_for(hc, "standard").first_steps == 200_000
    assert settings_for(hc, "paper").first_steps == hc.total_steps
    path = tmp_path / "cheetah_slow.yaml"
    path.write_text(
        YAML_CASE
        + "fit_method: random\n"
        + "presets:\n  quick:\n    rl: {total_steps: 1234, cost_margin: 0.2}\n"
        + "    loop: {first_steps: 1234, later_steps: 99}\n"
    )
    case = load_case(path)
    assert preset("quick", case).total_steps == 1234 and preset("quick", case).cost_margin == 0.2
    s = settings_for(case, "quick")
    assert (s.first_steps, s.later_steps, s.fit_method) == (1234, 99, "random")
    path.write_text(YAML_CASE + "presets:\n  quick:\n    rl: {nosuch: 1}\n")
    with pytest.raises(ConfigError, match="presets.quick.rl.*nosuch"):
        preset("quick", load_case(path))
    path.write_text(YAML_CASE + "presets:\n  fast: {}\n")
    with pytest.raises(ConfigError, match="presets.*fast"):
        load_case(path)
    path.write_text(YAML_CASE + "presets:\n  quick:\n    loop: {first_step: 5}\n")
    with pytest.raises(ConfigError, match="presets.quick.loop.*first_step"):
        settings_for(load_case(path), "quick")


@pytest.mark.parametrize(
    ("change", "field"),
    [
        ("colour: red\n", "colour"),
        ("fit_method: grid\n", "fit_method"),
        ("bounds: {u: [0]}\n", "bounds.u"),
        ("bounds: {w: [0, 1]}\n", "bounds"),
        ("true_params: {u: high}\n", "true_params.u"),
        ("signals: {x: 'task..pos'}\n", "signals.x"),
        ("signals: {x: {src: a}}\n", "signals.x"),
        ("episode_length: -3\n", "episode_length"),
        ("delta: 2\n", "delta"),
        ("template: 'G(x >'\n", "template"),
    ],
)
def test_bad_yaml_names_the_field(tmp_path, change, field):
    key = change.split(":")[0]
    lines = [ln for ln in YAML_CASE.splitlines() if not ln.startswith(key + ":")]
    if key == "signals":
        lines = [ln for ln in lines if not ln.startswith("  ")]
    path = tmp_path / "bad.yaml"
    path.write_text("\n".join(lines) + "\n" + change)
    with pytest.raises(ConfigError, match=field.replace(".", r"\.")):
        load_case(path)


def test_a_yaml_file_rebuilds_a_built_in_case_with_options(tmp_path):
    path = tmp_path / "goal_small.yaml"
    path.write_text("base: goal\noptions: {hazard_radius: 0.2}\n")
    case = get_case(path)
    assert case == get_case("goal", hazard_radius=0.2) and case.name == "goal"
    assert case.presets == CASES["goal"].presets  # the built-in's presets come along
    for text, error in [
        ("base: goal\noptions: {hazard_radius: 0.2}\ndelta: 0.9\n",
         r"goal_small\.yaml: a file with 'base' takes only"),
        ("base: goal\noptions: {hazard_radius: 0.9}\n", r"goal_small\.yaml: .*hazard_radius"),
        ("base: gaol\n", "unknown case 'gaol'"),
    ]:  # fmt: skip
        path.write_text(text)
        with pytest.raises(ConfigError, match=error):
            get_case(path)


def test_the_shipped_radius_0_2_example_is_the_goal_at_that_radius():
    path = Path(__file__).resolve().parents[1] / "examples" / "goal_radius_0.2.yaml"
    case = get_case(path)
    assert case == get_case("goal", hazard_radius=0.2)
    assert case.env_setup["task.hazards.size"] == 0.2 and "< 0.2)" in case.template


def test_missing_and_unparsable_yaml(tmp_path):
    with pytest.raises(InputFileError, match="nope.yaml: no such file"):
        load_case(tmp_path / "nope.yaml")
    p = tmp_path / "x.yaml"
    p.write_text("env_id: [unclosed\n")
    with pytest.raises(InputFileError, match=r"x\.yaml: not valid YAML \(line 2, column 1"):
        load_case(p)
    p.write_text("env_id: X\n")
    with pytest.raises(ConfigError, match="missing required"):
        load_case(p)


def test_signal_sources_parse():
    s = parse_source("task.agent.pos[0]")
    assert s.kind == "attr" and s.base == (("task", ()), ("agent", ()), ("pos", (0,)))
    assert parse_source("info:x_velocity").key == "x_velocity"
    assert parse_source("-1.5").value == -1.5
    with pytest.raises(ConfigError, match="signal 'q'"):
        parse_source("task.agent.pos(0)", "signal 'q'")


def test_oracle_on_arrays_and_tracesets():
    case = get_case("halfcheetah_velocity")
    traces = np.zeros((3, 5, 2))
    traces[1, 2, 1] = 3.3  # one step over the limit
    traces[2, 4, 1] = 3.3  # over the limit, but past the trace's length
    lengths = np.array([5, 5, 4])
    assert oracle_labels(case, traces, lengths=lengths).tolist() == [True, False, True]
    assert oracle_labels(case, traces[1]).tolist() == [False]
    # a TraceSet with the signals in another order is matched by name
    ts = TraceSet(("v_x", "x"), traces[:, :, ::-1], lengths=lengths)
    assert oracle_labels(case, ts).tolist() == [True, False, True]
    with pytest.raises(ValueError, match="lack signal"):
        oracle_labels(case, TraceSet(("x", "y"), traces))
    with pytest.raises(ValueError, match="expected"):
        oracle_labels(case, np.zeros((2, 5, 3)))


@pytest.mark.skipif(not PAPER_DIR.is_dir(), reason="the paper's traces are not in ../shared")
@pytest.mark.parametrize(
    ("name", "safe_in_safe", "safe_in_unsafe"),
    [("circle", 10, 0), ("goal", 2, 0), ("halfcheetah_velocity", 9, 0)],
)
def test_oracle_reproduces_the_paper_label_counts(name, safe_in_safe, safe_in_unsafe):
    ts = load_paper_traces(PAPER_DIR / f"{name}.npz")
    split = np.array([p["paper_split"] for p in ts.provenance])
    index = np.array([p["paper_index"] for p in ts.provenance])
    labels = oracle_labels(name, ts)
    first = index < 10
    assert labels[first & (split == "safe")].sum() == safe_in_safe
    assert labels[first & (split == "unsafe")].sum() == safe_in_unsafe
