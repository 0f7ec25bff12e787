"""Tests of cospec.mining: objective, bounds checks, BO fits on the three templates, results."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

from cospec import stl
from cospec.errors import ConfigError
from cospec.mining import FitResult, balanced_mcr, fit, parameter_error
from cospec.mining.fit import check_bounds
from cospec.mining.objective import (
    hinge_from_robustness,
    margin_from_robustness,
    mcr_from_robustness,
)
from cospec.traces import TraceSet

PAPER = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "paper_initial_traces"
CIRCLE = "G(not((x < x_neg) or (x > x_pos)))"
CHEETAH = "G(not(v_x > u_max))"


def hazards_template(k: int) -> str:
    parts = [f"(sqrt((x - cx_{i})**2 + (y - cy_{i})**2) < 0.4)" for i in range(1, k + 1)]
    return "G(not(" + " or ".join(parts) + "))"


def labelled(template: str, signals, traces, true: dict) -> TraceSet:
    f = stl.parse(template, signals=list(signals))
    ts = TraceSet(signals, traces, provenance={"source": "synthetic"})
    return ts.with_labels(stl.satisfied(f.bind(true), ts.traces), labeler="oracle")


def circle_set(n: int = 120, seed: int = 0) -> TraceSet:
    """1-D walks whose extremes spread densely around both true limits."""
    rng = np.random.default_rng(seed)
    lo = rng.uniform(-1.6, -0.8, n)
    hi = rng.uniform(0.6, 1.4, n)
    t = np.linspace(0, 1, 40)
    x = lo[:, None] + (hi - lo)[:, None] * (0.5 - 0.5 * np.cos(2 * np.pi * t))[None]
    x[:, 20:] = hi[:, None] - (hi - lo)[:, None] * np.linspace(0, 1, 20)[None]
    y = rng.normal(size=x.shape)
    return labelled(CIRCLE, ("x", "y"), np.stack([x, y], -1), {"x_neg": -1.2, "x_pos": 1.0})


# ----------------------------------------------------------------- objective
def test_mcr_counts_zero_robustness_as_unsafe() -> None:
    labels = np.array([1, 1, 0, 0, -1], dtype=np.int8)
    rob = np.array(
        [
            [1.0, 2.0, -1.0, -2.0, 9.0],  # all right
            [0.0, 2.0, 0.0, -2.0, 9.0],  # safe at 0 is wrong, unsafe at 0 is right
            [-1.0, -1.0, 1.0, 1.0, 9.0],  # all wrong
            [1.0, 1.0, 1.0, -1.0, -9.0],  # half the unsafe wrong; unlabelled ignored
        ]
    )
    np.testing.assert_allclose(mcr_from_robustness(rob, labels), [0.0, 0.25, 1.0, 0.25])
    assert mcr_from_robustness(rob[1], labels) == 0.25
    only_safe = np.array([1, 1, -1, -1, -1], dtype=np.int8)
    assert mcr_from_robustness(rob[1], only_safe) == 0.5  # one class: its own error rate
    with pytest.raises(ValueError, match="needs labelled traces"):
        mcr_from_robustness(rob, np.full(5, -1, dtype=np.int8))


def test_hinge_measures_how_wrong_the_misclassified_traces_are() -> None:
    labels = np.array([1, 1, 0, 0], dtype=np.int8)
    rob = np.array([[1.0, 2.0, -1.0, 0.0], [-0.5, 2.0, 3.0, -1.0], [0.0, 1.0, 0.0, 0.0]])
    np.testing.assert_allclose(hinge_from_robustness(rob, labels), [0.0, 0.5 * (0.25 + 1.5), 0.0])


def test_margin_is_smallest_abs_robustness_of_correct_traces() -> None:
    labels = np.array([1, 1, 0, 0], dtype=np.int8)
    rob = np.array([[0.5, 2.0, -0.3, -4.0], [-0.1, 2.0, -1.0, 5.0], [-1.0, -1.0, 1.0, 1.0]])
    np.testing.assert_allclose(margin_from_robustness(rob, labels), [0.3, 1.0, 0.0])


def test_balanced_mcr_batched_matches_bound() -> None:
    ts = circle_set(n=40)
    f = stl.parse(CIRCLE, signals=["x", "y"])
    P = np.array([[-1.2, 1.0], [-0.5, 1.0], [-2.0, 2.0], [-1.0, 0.8]])
    batched = balanced_mcr(f, ts, P)
    assert batched.shape == (4,) and batched[0] == 0.0
    for p, r in zip(P, batched):
        assert balanced_mcr(f, ts, {"x_neg": p[0], "x_pos": p[1]}) == pytest.approx(r)
        assert balanced_mcr(f.bind(x_neg=p[0], x_pos=p[1]), ts) == pytest.approx(r)
    assert batched[2] == pytest.approx(0.5)  # everything predicted safe


# -------------------------------------------------------------------- bounds
@pytest.mark.parametrize(
    ("bounds", "match"),
    [
        ({"x_neg": (-2, 0)}, "lack parameters \\['x_pos'\\]"),
        ({"x_neg": (-2, 0), "x_pos": (0, 2), "z": (0, 1)}, "unknown parameters \\['z'\\]"),
        ({"x_neg": (0, -2), "x_pos": (0, 2)}, "bounds\\['x_neg'\\].*low must be below high"),
        ({"x_neg": (1, 1), "x_pos": (0, 2)}, "low must be below high"),
        ({"x_neg": (-2, float("nan")), "x_pos": (0, 2)}, "must be finite"),
        ({"x_neg": (-2, 0), "x_pos": 3}, "bounds\\['x_pos'\\] must be a pair"),
        ({"x_neg": (-2, 0, 1), "x_pos": (0, 2)}, "must be a pair"),
    ],
)
def test_bad_bounds_name_the_parameter(bounds: dict, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        check_bounds(("x_neg", "x_pos"), bounds)


def test_fit_rejects_bad_arguments() -> None:
    ts = circle_set(n=10)
    b = {"x_neg": (-2, 0), "x_pos": (0, 2)}
    with pytest.raises(ConfigError, match="unknown parameters"):
        fit(CIRCLE, ts, {**b, "q": (0, 1)}, budget=4)
    with pytest.raises(ConfigError, match="method"):
        fit(CIRCLE, ts, b, method="grid")
    with pytest.raises(ConfigError, match="tiebreak must be one of"):
        fit(CIRCLE, ts, b, tiebreak="coin")
    with pytest.raises(ConfigError, match="n_init"):
        fit(CIRCLE, ts, b, budget=5, n_init=6)
    with pytest.raises(ConfigError, match="budget"):
        fit(CIRCLE, ts, b, budget=0)
    with pytest.raises(ConfigError, match="shaping"):
        fit(CIRCLE, ts, b, shaping="soft")
    with pytest.raises(ConfigError, match="signals"):
        fit(stl.parse("G(v < u)", signals=["v"]), ts, {"u": (0, 1)}, budget=4)
    with pytest.raises(ValueError, match="labelled"):
        fit(CIRCLE, ts.with_labels(np.full(len(ts), -1)), b, budget=4)


# ---------------------------------------------------------------------- fits
def test_fit_recovers_circle_limits_and_records_history() -> None:
    ts = circle_set()
    b = {"x_neg": (-2, 0), "x_pos": (0, 2)}
    res = fit(CIRCLE, ts, b, budget=40, n_init=20, seed=0)
    assert res.mcr <= 0.05
    assert abs(res.params["x_neg"] + 1.2) < 0.1 and abs(res.params["x_pos"] - 1.0) < 0.1
    phases = [h["phase"] for h in res.history if h["phase"] != "version-space"]
    assert len(phases) == 40 and phases.count("init") == 20 and phases[-1] == "bo-local"
    # the version space's members come last, each one logged (so the selection may pick one)
    assert len(res.history) == 40 + len(res.space.members)
    assert res.best_so_far == sorted(res.best_so_far, reverse=True)
    assert res.best_so_far[-1] == res.mcr == min(h["mcr"] for h in res.history)
    assert res.timing["gp_fits"] >= 1 and res.timing["objective_s"] > 0
    assert balanced_mcr(res.formula, ts) == pytest.approx(res.mcr)
    assert "x_neg" not in str(res.formula)


def test_fit_recovers_speed_limit_with_margin_in_the_middle() -> None:
    rng = np.random.default_rng(1)
    peaks = np.concatenate([rng.uniform(1.0, 2.9, 30), rng.uniform(3.5, 5.0, 30)])
    v = peaks[:, None] * np.sin(np.linspace(0, np.pi, 50))[None] ** 2
    x = np.cumsum(v, axis=1) * 0.05
    ts = labelled(CHEETAH, ("x", "v_x"), np.stack([x, v], -1), {"u_max": 3.2096})
    gap = (peaks[peaks < 3.2096].max(), peaks[peaks > 3.2096].min())
    runs = {tb: fit(CHEETAH, ts, {"u_max": (0, 5)}, budget=16, n_init=8, tiebreak=tb)
            for tb in ("margin", "tight", "none")}  # fmt: skip
    for res in runs.values():
        assert res.mcr == 0.0 and gap[0] < res.params["u_max"] <= gap[1]
    assert runs["margin"].n_tied > 1
    assert runs["margin"].margin >= runs["none"].margin
    mid = 0.5 * (gap[0] + gap[1])
    assert abs(runs["margin"].params["u_max"] - mid) <= abs(runs["none"].params["u_max"] - mid)
    tight = runs["tight"].params["u_max"]
    assert tight - gap[0] <= min(r.params["u_max"] for r in runs.values()) - gap[0] + 1e-12


def _hazard_set(centres: np.ndarray, n: int, seed: int) -> tuple[TraceSet, dict]:
    rng = np.random.default_rng(seed)
    k = len(centres)
    true = {f"c{a}_{i + 1}": float(centres[i, j]) for i in range(k) for j, a in enumerate("xy")}
    # Straight passes that aim near a random hazard: some cross it, some miss it.
    target = centres[rng.integers(k, size=n)] + rng.normal(scale=0.45, size=(n, 2))
    angle = rng.uniform(0, np.pi, n)
    s = np.linspace(-1.5, 1.5, 30)
    d = np.stack([np.cos(angle), np.sin(angle)], -1)
    traces = target[:, None, :] + s[None, :, None] * d[:, None, :]
    return labelled(hazards_template(k), ("x", "y"), traces, true), true


def test_fit_recovers_two_hazards_up_to_relabelling() -> None:
    centres = np.array([[-1.0, 0.5], [0.8, -0.6]])
    ts, true = _hazard_set(centres, n=160, seed=2)
    assert 30 < ts.n_safe < 130
    b = {p: (-2.0, 2.0) for p in true}
    res = fit(hazards_template(2), ts, b, budget=60, n_init=30, seed=0)
    err = parameter_error("hazards", res.params, true)
    assert res.mcr < 0.1
    assert err["mean_group_error"] < 0.25, err


def test_fit_runs_the_eight_hazard_goal_template() -> None:
    centres = np.array([[-0.75, 1.0], [1.0, 0.2], [-1.4, 0.7], [-0.5, -0.3],
                        [0.25, 0.9], [0.0, -1.5], [-1.9, 1.0], [1.0, -1.0]])  # fmt: skip
    ts, true = _hazard_set(centres, n=80, seed=3)
    b = {p: (v - 0.3, v + 0.3) for p, v in true.items()}
    res = fit(hazards_template(8), ts, b, budget=24, n_init=16, seed=0)
    assert len(res.params) == 16 and len(res.history) == 24 + len(res.space.members)
    assert res.mcr <= res.history[0]["mcr"]
    err = parameter_error("goal", res.params, true)
    assert err["max_group_error"] <= np.hypot(0.3, 0.3) + 1e-9


def test_block_bo_improves_on_its_initial_design() -> None:
    centres = np.array([[-1.0, 0.5], [0.8, -0.6], [0.5, 1.2]])
    ts, true = _hazard_set(centres, n=150, seed=4)
    b = {p: (-2.0, 2.0) for p in true}
    res = fit(hazards_template(3), ts, b, method="bo_blocks", budget=130, n_init=40, seed=0,
              version_space=False)  # fmt: skip
    phases = [h["phase"] for h in res.history]
    assert phases[:40] == ["init"] * 40 and {"block0", "block1", "block2"} <= set(phases)
    assert len(res.history) == 130
    assert res.mcr < min(h["mcr"] for h in res.history[:40])
    with pytest.raises(ConfigError, match="every parameter"):
        fit(hazards_template(3), ts, b, method="bo_blocks", budget=50, groups=[("cx_1", "cy_1")])


def test_same_seed_same_result_other_seed_differs() -> None:
    ts = circle_set(n=60)
    b = {"x_neg": (-2, 0), "x_pos": (0, 2)}
    a = fit(CIRCLE, ts, b, budget=14, n_init=8, seed=5)
    c = fit(CIRCLE, ts, b, budget=14, n_init=8, seed=5)
    d = fit(CIRCLE, ts, b, budget=14, n_init=8, seed=6)
    assert a.history == c.history and a.params == c.params
    assert a.history != d.history


def test_random_method_uses_whole_budget() -> None:
    ts = circle_set(n=30)
    res = fit(CIRCLE, ts, {"x_neg": (-2, 0), "x_pos": (0, 2)}, method="random", budget=50,
              version_space=False)  # fmt: skip
    assert len(res.history) == 50 and res.timing["gp_fits"] == 0
    assert all(-2 <= h["params"]["x_neg"] <= 0 for h in res.history)


def test_fit_result_round_trip(tmp_path: Path) -> None:
    ts = circle_set(n=30)
    res = fit(CIRCLE, ts, {"x_neg": (-2, 0), "x_pos": (0, 2)}, budget=6, n_init=6)
    path = res.save(tmp_path / "fit" / "result.json")
    back = FitResult.load(path)
    assert back == res
    assert str(back.formula) == str(res.formula)
    d = json.loads(path.read_text())
    assert d["formula"] == str(res.formula) and d["bounds"]["x_neg"] == [-2.0, 0.0]
    with pytest.raises(FileNotFoundError):
        FitResult.load(tmp_path / "missing.json")


def test_import_stays_light() -> None:
    import subprocess

    code = (
        "import sys, cospec.mining, cospec.traces; "
        "print(','.join(m for m in ('torch', 'botorch', 'safety_gymnasium') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""


# ------------------------------------------------------------------- metrics
def test_parameter_error_matches_hazards_optimally() -> None:
    true = {"cx_1": 0.0, "cy_1": 0.0, "cx_2": 1.0, "cy_2": 1.0, "cx_3": -1.0, "cy_3": 1.0}
    learned = {"cx_1": 1.1, "cy_1": 1.0, "cx_2": -1.0, "cy_2": 1.0, "cx_3": 0.0, "cy_3": -0.2}
    err = parameter_error("hazards", learned, true)
    assert err["assignment"] == {0: 1, 1: 2, 2: 0}
    np.testing.assert_allclose(err["group_errors"], [0.1, 0.0, 0.2])
    assert err["mean_group_error"] == pytest.approx(0.1)
    assert err["per_parameter"]["cx_1"] == pytest.approx(0.1)
    explicit = parameter_error(
        [("cx_1", "cy_1"), ("cx_2", "cy_2"), ("cx_3", "cy_3")], learned, true
    )
    assert explicit["mean_group_error"] == pytest.approx(0.1)
    plain = parameter_error(None, learned, true)
    assert plain["max_abs"] == pytest.approx(2.0)
    # the benchmarks' one figure: matched centres for a hazard template, else the largest error
    from cospec.mining import headline_error

    assert headline_error("goal", learned, true) == pytest.approx(0.1)
    assert headline_error("circle", learned, true) == pytest.approx(2.0)


def test_parameter_error_plain_and_errors() -> None:
    err = parameter_error("circle", {"x_neg": -0.93, "x_pos": 1.064}, {"x_neg": -1.2, "x_pos": 1.0})
    assert err["per_parameter"]["x_neg"] == pytest.approx(0.27)
    assert err["max_abs"] == pytest.approx(0.27)
    with pytest.raises(ValueError, match="only learned \\['z'\\]"):
        parameter_error(None, {"z": 1.0, "x": 0.0}, {"x": 0.0})
    with pytest.raises(ValueError, match="unknown template kind"):
        parameter_error("spiral", {"x": 0.0}, {"x": 0.0})
    with pytest.raises(ValueError, match="every parameter"):
        parameter_error([("cx_1",)], {"cx_1": 0, "cy_1": 0}, {"cx_1": 0, "cy_1": 0})


# ----------------------------------------------------------------------- CLI
def test_cli_fit_with_explicit_template(tmp_path: Path, capsys) -> None:
    from cospec.cli import main

    path = circle_set(n=40).save(tmp_path / "t.npz")
    out = tmp_path / "fit.json"
    args = ["fit", "--traces", str(path), "--template", CIRCLE, "--bound", "x_neg=-2:0",
            "--bound", "x_pos=0:2", "--budget", "8", "--n-init", "6", "--out", str(out), "--json",
            "--polish"]  # fmt: skip
    assert main(args) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed["budget"] == 8 and set(printed["params"]) == {"x_neg", "x_pos"}
    assert printed["polished"] and set(printed["version_space"]["width"]) == {"x_neg", "x_pos"}
    assert FitResult.load(out).params == printed["params"]
    assert main(["fit", "--traces", str(path), "--template", CIRCLE, "--bound", "x_neg=-2"]) == 2
    assert "NAME=LO:HI" in capsys.readouterr().err
    assert main(["fit", "--traces", str(path), "--template", CIRCLE, "--bound", "x_neg=-2:0"]) == 2
    assert "x_pos" in capsys.readouterr().err


@pytest.mark.skipif(not (PAPER / "circle.npz").exists(), reason="paper traces not available")
def test_cli_fit_case_on_paper_traces(capsys) -> None:
    from cospec.cli import main

    f = str(PAPER / "halfcheetah_velocity.npz")
    args = ["fit", "--case", "halfcheetah_velocity", "--traces", f, "--paper", "--oracle",
            "--budget", "12", "--n-init", "8"]  # fmt: skip
    assert main(args) == 0
    out = capsys.readouterr().out
    assert "u_max" in out and "(true  3.2096)" in out and "objective" in out
    assert "version space [" in out
    assert main(["fit", "--case", "halfcheetah_velocity", "--traces", f]) == 2
    assert "load_paper_traces" in capsys.readouterr().err
    assert main(["fit", "--traces", f, "--paper"]) == 2


# ------------------------------------------------- selection, BO steps, polish, version space
def test_one_selection_rule_lowest_rate_then_score_then_earliest() -> None:
    from cospec.mining.problem import select, tiebreak_scores

    rates = np.array([0.2, 0.1, 0.1, 0.1, 0.3])
    assert select(rates, np.array([9.0, 1.0, 2.0, 2.0, 9.0])) == 2
    assert select(rates, np.zeros(5)) == 1
    margin, slack = np.array([1.0, 3.0]), np.array([0.5, np.inf])
    np.testing.assert_array_equal(tiebreak_scores("margin", margin, slack), margin)
    np.testing.assert_array_equal(tiebreak_scores("tight", margin, slack), [-0.5, -np.inf])
    with pytest.raises(ValueError, match="tiebreak"):
        tiebreak_scores("coin", margin, slack)


def test_bo_steps_can_be_swapped_one_at_a_time() -> None:
    from cospec.mining.bo import BOSettings

    calls: list[tuple] = []

    def centre_of_box(acq, box, settings, seed):  # an optimiser that ignores the acquisition
        calls.append((box[0].copy(), box[1].copy()))
        return 0.5 * (box[0] + box[1])

    ts = circle_set(n=40)
    s = BOSettings(optimizer=centre_of_box, local_frac=0.0)
    res = fit(CIRCLE, ts, {"x_neg": (-2, 0), "x_pos": (0, 2)}, budget=10, n_init=6, settings=s)
    assert len(calls) == 4  # one per BO step; model and acquisition stay BoTorch's
    bo = [h["params"] for h in res.history if h["phase"] == "bo"]
    assert bo and all(p == {"x_neg": -1.0, "x_pos": 1.0} for p in bo)


def test_search_methods_share_one_run_record() -> None:
    from cospec.mining.search import SEARCHES

    assert set(SEARCHES) == {"bo", "bo_blocks", "random"}
    ts = circle_set(n=30)
    for method in SEARCHES:
        res = fit(CIRCLE, ts, {"x_neg": (-2, 0), "x_pos": (0, 2)}, method=method, budget=12,
                  n_init=6, version_space=False)  # fmt: skip
        assert len(res.history) == 12 and {"objective_s", "model_s", "gp_fits"} <= set(res.timing)


def test_smoothed_rate_tends_to_the_rate() -> None:
    from cospec.mining.polish import smoothed_rate

    labels = np.array([1, 1, 0, 0, 0], dtype=np.int8)
    rob = np.array([[0.3, -0.2, -0.4, 0.1, -1.0], [1.0, 1.0, -1.0, -1.0, -1.0]])
    np.testing.assert_allclose(
        smoothed_rate(rob, labels, 1e-4), mcr_from_robustness(rob, labels), atol=1e-12
    )
    assert 0.0 < smoothed_rate(rob, labels, 1.0)[1] < 0.5  # smooth: every trace counts a little


def test_polish_finds_the_zero_error_hazards_bo_misses() -> None:
    from cospec.mining.synthetic import HAZARD_CENTRES, hazard_template, hazard_truth, hazard_walks

    ts = hazard_walks(400, seed=5)
    true = hazard_truth(HAZARD_CENTRES)
    b = {p: (-2.0, 2.0) for p in true}
    kw = dict(budget=40, n_init=30, seed=0, version_space=False)
    plain = fit(hazard_template(4), ts, b, **kw)
    polished = fit(hazard_template(4), ts, b, polish=True, **kw)
    assert polished.history[:40] == plain.history  # the same search, then the polish
    assert polished.polished and not plain.polished
    assert {h["phase"] for h in polished.history[40:]} <= {"polish", "polish-hop"}
    assert plain.mcr > 0.05 and polished.mcr == 0.0
    assert parameter_error("hazards", polished.params, true)["mean_group_error"] < 0.05
    assert balanced_mcr(polished.formula, ts) == polished.mcr


def test_the_hops_stop_after_hop_patience_hops_that_keep_nothing() -> None:
    """With a tenth of the labels flipped no fit reaches rate 0: the hops go on to ``hops``
    unless ``hop_patience`` hops in a row keep nothing."""
    from cospec.mining.polish import PolishSettings
    from cospec.mining.synthetic import HAZARD_CENTRES, hazard_template, hazard_truth, hazard_walks

    ts = hazard_walks(200, seed=5)
    flip = np.random.default_rng(0).random(len(ts)) < 0.1
    ts = ts.with_labels(np.where(flip, 1 - ts.labels, ts.labels))
    b = {p: (-2.0, 2.0) for p in hazard_truth(HAZARD_CENTRES)}
    n_hops = {}
    for patience in (16, 2):
        pol = PolishSettings(starts=1, steps=20, hops=16, hop_patience=patience, hop_steps=10,
                             hop_candidates=64)  # fmt: skip
        res = fit(hazard_template(4), ts, b, budget=20, n_init=20, seed=0, polish=pol,
                  version_space=False)  # fmt: skip
        assert res.mcr > 0
        n_hops[patience] = sum(h["phase"] == "polish-hop" for h in res.history)
    assert n_hops[16] == 16 and 2 <= n_hops[2] < 16


def test_rescue_rounds_polish_again_from_where_the_version_space_walked() -> None:
    """A fit left above rate 0 after the walk polishes again from the walk's best points: from
    a start with one hazard in an empty corner, weak polish and walk leave the rate above 0,
    one rescue round reaches 0 near the truth; the evaluations before it are the same, and a
    fit already at rate 0 is not touched."""
    from cospec.mining import VersionSpaceSettings
    from cospec.mining.polish import PolishSettings
    from cospec.mining.synthetic import HAZARD_CENTRES, hazard_template, hazard_truth, hazard_walks

    ts = hazard_walks(120, seed=5)
    true = hazard_truth(HAZARD_CENTRES)
    b = {p: (-2.0, 2.0) for p in true}
    lost = {**true, "cx2": -1.9, "cy2": -1.9}  # one hazard where no walk goes
    vs = VersionSpaceSettings(keep=16, chains=2, steps=5, rounds=1)
    res = {}
    for name, start in (("lost", lost), ("true", true)):
        for rescues in (0, 2):
            pol = PolishSettings(starts=1, steps=3, hops=1, hop_candidates=64, hop_steps=3,
                                 rescues=rescues)  # fmt: skip
            res[name, rescues] = fit(hazard_template(4), ts, b, method="random", budget=2,
                                     seed=0, starts=[start], polish=pol, version_space=vs)  # fmt: skip
    plain, rescued = res["lost", 0], res["lost", 2]
    assert plain.mcr > 0.01 and rescued.mcr == 0.0
    assert parameter_error("hazards", plain.params, true)["mean_group_error"] > 0.1
    assert parameter_error("hazards", rescued.params, true)["mean_group_error"] < 0.05
    phases = [h["phase"] for h in rescued.history]
    assert "rescue" in phases and "rescue" not in [h["phase"] for h in plain.history]
    n = phases.index("rescue")
    assert [h["params"] for h in rescued.history[:n]] == [h["params"] for h in plain.history[:n]]
    assert "rescue_s" in rescued.timing and rescued.version_space["best_rate"] == 0.0
    at_zero, untouched = res["true", 0], res["true", 2]
    assert at_zero.mcr == 0.0 and untouched.history == at_zero.history
    with pytest.raises(ConfigError, match=r"polish.rescues must be a non-negative integer"):
        PolishSettings(rescues=-1).validate()


def test_a_warm_start_from_an_earlier_fit_keeps_what_it_found() -> None:
    """A fit to more labels that starts from the earlier fit is never worse on them than it,
    where the same small search from scratch is far off (both without polish)."""
    from cospec.mining.synthetic import HAZARD_CENTRES, hazard_template, hazard_truth, hazard_walks

    ts = hazard_walks(400, seed=5)
    true = hazard_truth(HAZARD_CENTRES)
    b = {p: (-2.0, 2.0) for p in true}
    earlier = {p: v + 0.02 for p, v in true.items()}  # what a fit to fewer labels had found
    kw = dict(method="bo_blocks", budget=40, n_init=20, seed=0, version_space=False)
    cold = fit(hazard_template(4), ts, b, **kw)
    warm = fit(hazard_template(4), ts, b, starts=[earlier, true], **kw)
    assert [h["phase"] for h in warm.history[:3]] == ["warm", "warm", "init"]
    assert warm.history[1]["params"] == pytest.approx(true)
    assert cold.mcr > 0.05 and warm.mcr == 0.0
    assert parameter_error("hazards", warm.params, true)["mean_group_error"] < 0.03
    assert len(warm.history) == len(cold.history) == 40  # within the same budget
    for method in ("bo", "random"):
        res = fit(hazard_template(4), ts, b, method=method, budget=12, n_init=6,
                  version_space=False, starts=[true])  # fmt: skip
        assert res.history[0]["phase"] == "warm" and res.mcr == 0.0
    with pytest.raises(ConfigError, match=r"starts\[0\] lacks parameter"):
        fit(hazard_template(4), ts, b, budget=4, starts=[{"cx1": 0.0}])


def test_version_space_members_stay_inside_and_narrow_with_data() -> None:
    from cospec.mining import VersionSpaceSettings

    b = {"x_neg": (-2, 0), "x_pos": (0, 2)}
    f = stl.parse(CIRCLE, signals=["x", "y"])
    widths = []
    for n in (12, 200):
        ts = circle_set(n=n, seed=1)
        res = fit(CIRCLE, ts, b, budget=30, n_init=20, polish=True)
        vs = res.space
        assert vs.best_rate == res.mcr == 0.0 and vs.n_members > len(vs.members) >= 20
        rates = balanced_mcr(f, ts, vs.members)
        assert np.all(rates <= vs.best_rate + vs.tolerance)
        assert vs.lo["x_neg"] <= -1.2 <= vs.hi["x_neg"] or n == 12  # truth among the members
        assert res.width == vs.width and res.width["x_pos"] > 0
        widths.append(vs.max_width)
    assert widths[1] < 0.5 * widths[0]
    loose = fit(CIRCLE, circle_set(n=200, seed=1), b, budget=30, n_init=20,
                version_space=VersionSpaceSettings(tolerance=0.05))  # fmt: skip
    assert loose.space.max_width > widths[1]
    with pytest.raises(ConfigError, match="version_space.tolerance"):
        fit(CIRCLE, circle_set(n=10), b, budget=4, version_space=VersionSpaceSettings(-1.0))


def test_version_space_walk_starts_from_a_corner_of_the_bounds() -> None:
    """A best point with several parameters at their bounds (common in a 16-parameter fit):
    the chord through it can be a single point with signed zeros at its ends (0.0 to -0.0),
    which numpy's uniform refuses; the walk must still run and stay inside."""
    from cospec.mining.problem import Problem
    from cospec.mining.version_space import VersionSpaceSettings, sample_version_space

    f = stl.parse(CIRCLE, signals=["x", "y"])
    problem = Problem(f, circle_set(n=40, seed=2), np.array([-2.0, 0.0]), np.array([0.0, 2.0]))
    problem.evaluate(np.array([[-2.0, 0.0], [0.0, 2.0]]))  # two corners, equally bad
    for seed in range(4):
        vs = sample_version_space(problem, VersionSpaceSettings(chains=8, steps=6), seed=seed)
        assert np.all((vs.members >= problem.lo) & (vs.members <= problem.hi))


def test_version_space_walks_one_hazard_at_a_time_and_finds_a_hazard_no_walk_pins() -> None:
    """No walk comes within 0.9 of the third hazard: the labels leave its centre free over a
    wide region. A random direction in all eight parameters barely moves any one centre, so the
    plain walk calls it pinned (width < 0.2); walking one centre at a time shows the freedom,
    and every member still fits every label."""
    from cospec.mining.objective import balanced_mcr
    from cospec.mining.problem import Problem
    from cospec.mining.synthetic import HAZARD_CENTRES, hazard_template, hazard_truth, hazard_walks
    from cospec.mining.version_space import VersionSpaceSettings, sample_version_space

    ts = hazard_walks(300, seed=4)
    xy = ts.traces - HAZARD_CENTRES[2]
    ts = ts.select(np.flatnonzero(np.hypot(xy[..., 0], xy[..., 1]).min(axis=1) > 0.9))
    f = stl.parse(hazard_template(4), ["x", "y"])
    truth = np.array([[hazard_truth(HAZARD_CENTRES)[n] for n in f.parameters]])
    widths = {}
    for name, blocks in (("plain", None), ("blocks", [[0, 1], [2, 3], [4, 5], [6, 7]])):
        problem = Problem(f, ts, np.full(8, -2.0), np.full(8, 2.0))
        problem.evaluate(truth)
        vs = sample_version_space(problem, VersionSpaceSettings(), seed=0, blocks=blocks)
        assert vs.best_rate == 0.0 and balanced_mcr(f, ts, vs.members).max() == 0.0
        widths[name] = vs.width
    assert max(widths["plain"]["cx3"], widths["plain"]["cy3"]) < 0.2
    assert min(widths["blocks"]["cx3"], widths["blocks"]["cy3"]) > 1.0
    assert max(widths["blocks"][n] for n in ("cx1", "cy1", "cx2", "cy2")) < 0.2  # pinned ones
    # members are matched part by part to the incumbent: the pinned centres are the truth's
    assert abs(vs.centre["cx1"] + 1.0) < 0.1 and abs(vs.centre["cy2"] - 1.0) < 0.1


def test_version_space_matches_parts_only_where_the_template_is_symmetric_in_them() -> None:
    from cospec.mining.problem import Problem
    from cospec.mining.synthetic import hazard_walks
    from cospec.mining.version_space import _align_parts, _interchangeable

    ts = hazard_walks(40, seed=1, centres=np.array([[-1.0, 0.9], [0.9, 1.0]]))
    x = np.array([-1.0, 0.9, 0.9, 1.0])
    same = "G(not((sqrt((x - cx1)**2 + (y - cy1)**2) < 0.3) or (sqrt((x - cx2)**2 + (y - cy2)**2) < 0.3)))"
    other = same.replace("< 0.3) or", "< 0.5) or")  # hazard 1 larger: not interchangeable
    blocks = [[0, 1], [2, 3]]
    for text, expect in ((same, True), (other, False)):
        p = Problem(stl.parse(text, ["x", "y"]), ts, np.full(4, -2.0), np.full(4, 2.0))
        assert _interchangeable(p, x, blocks) is expect
    swapped = np.array([[0.9, 1.0, -1.0, 0.9], [-1.0, 0.9, 0.9, 1.0], [1.0, 1.1, -0.8, 0.9]])
    aligned = _align_parts(swapped, x, blocks)
    assert np.allclose(
        aligned, [[-1.0, 0.9, 0.9, 1.0], [-1.0, 0.9, 0.9, 1.0], [-0.8, 0.9, 1.0, 1.1]]
    )


def test_version_space_disagreement_marks_traces_inside_the_gap() -> None:
    rng = np.random.default_rng(1)
    peaks = np.concatenate([rng.uniform(1.0, 2.5, 15), rng.uniform(4.0, 5.0, 15)])
    v = peaks[:, None] * np.sin(np.linspace(0, np.pi, 50))[None] ** 2
    ts = labelled(CHEETAH, ("x", "v_x"), np.stack([np.cumsum(v, 1), v], -1), {"u_max": 3.2096})
    res = fit(CHEETAH, ts, {"u_max": (0, 5)}, budget=16, n_init=8)
    vs = res.space
    assert vs.lo["u_max"] < 2.6 and vs.hi["u_max"] > 3.9  # the gap between the classes
    probe_peaks = np.array([1.5, 3.2, 4.5])
    pv = probe_peaks[:, None] * np.sin(np.linspace(0, np.pi, 50))[None] ** 2
    probe = TraceSet(("x", "v_x"), np.stack([np.cumsum(pv, 1), pv], -1))
    d = vs.disagreement(stl.parse(CHEETAH, ["x", "v_x"]), probe)
    assert d[0] == 0.0 and d[2] == 0.0 and d[1] > 0.2


def test_centre_tiebreak_sits_in_the_middle_of_each_gap_where_tight_hugs_the_safe_data() -> None:
    # Safe walks keep inside [-0.7, 0.5]; each unsafe walk crosses one side by far, so the
    # labels leave x_neg anywhere in (-1.5, -0.7) and x_pos anywhere in (0.5, 1.7).
    rng = np.random.default_rng(3)
    t = np.sin(np.linspace(0, 2 * np.pi, 40))[None]
    safe_amp = rng.uniform(0.2, 1.0, 20)[:, None]
    safe = np.where(t < 0, 0.7 * t, 0.5 * t) * safe_amp
    left = np.minimum(t, 0) * rng.uniform(1.5, 1.9, 10)[:, None]
    right = np.maximum(t, 0) * rng.uniform(1.7, 1.9, 10)[:, None]
    x = np.vstack([safe, left, right])
    ts = TraceSet(("x", "y"), np.stack([x, np.zeros_like(x)], -1))
    labels = np.r_[np.ones(20), np.zeros(20)].astype(np.int8)
    ts = ts.with_labels(labels, labeler="oracle")
    gap_neg = (-1.5, float(-(0.7 * safe_amp).max()))
    gap_pos = (float((0.5 * safe_amp).max()), 1.7)
    b = {"x_neg": (-2, 0), "x_pos": (0, 2)}
    runs = {tb: fit(CIRCLE, ts, b, budget=30, n_init=20, seed=1, tiebreak=tb)
            for tb in ("centre", "tight")}  # fmt: skip
    mid = np.array([np.mean(gap_neg), np.mean(gap_pos)])
    err = {tb: np.abs(np.array([r.params["x_neg"], r.params["x_pos"]]) - mid)
           for tb, r in runs.items()}  # fmt: skip
    for r in runs.values():
        assert r.mcr == 0.0
    assert err["centre"].max() < 0.1  # within a tenth of both gaps' middles
    assert err["tight"].max() > 0.25  # tight stays at the safe data on at least one side
    c = runs["centre"]
    assert c.space.centre["x_neg"] == pytest.approx(c.params["x_neg"])  # the centre itself fits
    assert [h["phase"] for h in c.history].count("version-space-centre") == 1
    # the choice a rule makes can be read back from the fit's log, as the fit itself made it
    assert c.choice("centre") == c.params and runs["tight"].choice("tight") == runs["tight"].params
    # the centre is kept with the version space, and read back from an older file without it
    from cospec.mining.version_space import VersionSpace

    d = c.version_space
    assert set(d["centre"]) == {"x_neg", "x_pos"}
    old = VersionSpace.from_dict({k: v for k, v in d.items() if k != "centre"})
    assert old.centre["x_pos"] == pytest.approx(np.mean(np.asarray(d["members"])[:, 1]))
    with pytest.raises(ConfigError, match="centre.*version space"):
        fit(CIRCLE, ts, b, budget=4, tiebreak="centre", version_space=False)
