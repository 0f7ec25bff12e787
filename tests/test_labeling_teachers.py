"""Simulated teachers that make mistakes: NoisyOracleLabeler."""

from __future__ import annotations

import json

import numpy as np
import pytest

from cospec.errors import ConfigError
from cospec.labeling import LABELERS, NoisyOracleLabeler, OracleLabeler, make_labeler
from cospec.labeling.teachers import boundary_flip_probabilities, trace_fingerprint
from cospec.stl import parse, robustness
from cospec.traces import TraceSet

FORMULA = parse("G(x < a)", signals=["x"]).bind(a=1.0)


def ramp_traces(n: int, T: int = 5, seed: int = 0) -> TraceSet:
    """``n`` short traces whose peaks spread over [0, 2]: about half leave x < 1."""
    rng = np.random.default_rng(seed)
    peaks = rng.uniform(0.0, 2.0, size=n)
    arr = peaks[:, None, None] * np.linspace(0.2, 1.0, T)[None, :, None]
    return TraceSet(["x"], arr)


def test_p0_equals_the_oracle():
    ts = ramp_traces(200)
    truth = OracleLabeler(FORMULA).label(ts, None)
    for mode in ("uniform", "boundary"):
        teacher = NoisyOracleLabeler(FORMULA, p=0.0, mode=mode)
        labels = teacher.label(ts)
        assert labels.dtype == bool and labels.shape == (200,)
        np.testing.assert_array_equal(labels, truth)
        assert teacher.n_asked == 200 and teacher.n_wrong == 0
    assert 0 < truth.sum() < 200  # both labels occur
    assert NoisyOracleLabeler(FORMULA).label(ramp_traces(0)).shape == (0,)


def test_uniform_error_rate_and_log():
    ts = ramp_traces(2000)
    teacher = NoisyOracleLabeler(FORMULA, p=0.2, seed=1)
    labels = teacher.label(ts)
    truth = OracleLabeler(FORMULA).label(ts, None)
    wrong = labels != truth
    assert abs(wrong.mean() - 0.2) < 0.03
    assert teacher.n_wrong == int(wrong.sum()) and teacher.n_asked == 2000
    entry = teacher.log[0]
    assert set(entry) == {"fingerprint", "ask", "robustness", "true", "given", "flipped", "p_flip"}
    assert entry["fingerprint"] == trace_fingerprint(ts, 0) and len(entry["fingerprint"]) == 16
    assert entry["p_flip"] == 0.2 and entry["ask"] == 0
    assert entry["flipped"] == (entry["given"] != entry["true"])
    json.dumps(teacher.log)  # plain data


def test_seeded_and_independent_of_batch_order():
    ts = ramp_traces(300)
    a = NoisyOracleLabeler(FORMULA, p=0.3, seed=7).label(ts)
    b = NoisyOracleLabeler(FORMULA, p=0.3, seed=7).label(ts)
    np.testing.assert_array_equal(a, b)
    c = NoisyOracleLabeler(FORMULA, p=0.3, seed=8).label(ts)
    assert (a != c).any()
    order = np.random.default_rng(0).permutation(300)
    shuffled = TraceSet(["x"], ts.traces[order])
    d = NoisyOracleLabeler(FORMULA, p=0.3, seed=7).label(shuffled)
    np.testing.assert_array_equal(d, a[order])


def test_asked_again_redraws_unless_stubborn():
    ts = ramp_traces(300)
    slips = NoisyOracleLabeler(FORMULA, p=0.3, seed=3)
    first, second = slips.label(ts), slips.label(ts)
    assert (first != second).any()
    assert [e["ask"] for e in slips.log[:1] + slips.log[300:301]] == [0, 1]
    stubborn = NoisyOracleLabeler(FORMULA, p=0.3, seed=3, stubborn=True)
    s1, s2 = stubborn.label(ts), stubborn.label(ts)
    np.testing.assert_array_equal(s1, first)  # same first draws as the non-stubborn teacher
    np.testing.assert_array_equal(s2, s1)
    # a subset asked a third time still gets the first answers
    np.testing.assert_array_equal(stubborn.label(TraceSet(["x"], ts.traces[:50])), s1[:50])
    wrong = s1 != OracleLabeler(FORMULA).label(ts, None)
    assert stubborn.n_asked == 650
    assert stubborn.n_wrong == 2 * int(wrong.sum()) + int(wrong[:50].sum())


def test_boundary_mode_errs_near_the_boundary():
    ts = ramp_traces(2000, seed=2)
    rho = robustness(FORMULA, ts.traces, lengths=ts.lengths)
    teacher = NoisyOracleLabeler(FORMULA, p=0.15, mode="boundary", seed=4)
    probs = teacher.flip_probabilities(ts)
    assert probs.mean() == pytest.approx(0.15, abs=1e-9)
    assert probs.max() <= 0.5
    labels = teacher.label(ts)
    wrong = labels != (rho > 0)
    near = np.abs(rho) < np.quantile(np.abs(rho), 0.25)
    far = np.abs(rho) > np.quantile(np.abs(rho), 0.75)
    assert wrong[near].mean() > 2 * wrong[far].mean()
    assert wrong[near].mean() > 0.15
    np.testing.assert_allclose([e["p_flip"] for e in teacher.log], probs)


def test_boundary_probabilities_with_clipping_and_scale():
    rho = np.array([0.0, 0.0, 0.0, 5.0, 10.0, -3.0])
    probs, scale = boundary_flip_probabilities(rho, 0.4)
    assert scale == 1.5  # the median |rho|
    assert probs.mean() == pytest.approx(0.4) and probs.max() == 0.5  # the clip binds
    probs, scale = boundary_flip_probabilities(np.zeros(4), 0.1)
    assert scale == 1.0 and probs == pytest.approx([0.1] * 4)
    probs, _ = boundary_flip_probabilities(rho, 0.1, scale=0.5)
    assert probs.mean() == pytest.approx(0.1) and probs[0] > probs[5] > probs[3]
    # traces of infinite robustness are never misjudged: the mean falls short of p
    probs, _ = boundary_flip_probabilities(np.array([0.1, np.inf, np.inf, np.inf]), 0.3)
    assert probs.tolist() == [0.5, 0.0, 0.0, 0.0]


def test_state_dict_round_trip_continues_the_answers():
    ts = ramp_traces(200)
    for stubborn in (False, True):
        whole = NoisyOracleLabeler(FORMULA, p=0.3, seed=5, stubborn=stubborn)
        whole.label(ts)
        expected = whole.label(ts)
        part = NoisyOracleLabeler(FORMULA, p=0.3, seed=5, stubborn=stubborn)
        part.label(ts)
        state = json.loads(json.dumps(part.state_dict()))
        resumed = NoisyOracleLabeler(FORMULA, p=0.3, seed=5, stubborn=stubborn)
        resumed.load_state_dict(state)
        np.testing.assert_array_equal(resumed.label(ts), expected)
        assert resumed.n_asked == whole.n_asked and resumed.n_wrong == whole.n_wrong
    with pytest.raises(ValueError, match="seed"):
        NoisyOracleLabeler(FORMULA, seed=6).load_state_dict(state)
    with pytest.raises(ValueError, match="state"):
        NoisyOracleLabeler(FORMULA).load_state_dict({"format": "other"})


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"p": 0.6}, "p"),
        ({"p": -0.1}, "p"),
        ({"p": "0.1"}, "p"),
        ({"mode": "sloppy"}, "mode"),
        ({"scale": 0.0}, "scale"),
        ({"scale": -1.0}, "scale"),
        ({"stubborn": "yes"}, "stubborn"),
        ({"seed": -1}, "seed"),
    ],
)
def test_bad_arguments_name_the_argument(kwargs, name):
    with pytest.raises(ValueError, match=rf"^{name} "):
        NoisyOracleLabeler(FORMULA, **kwargs)


def test_formula_checked_like_the_oracle():
    with pytest.raises(ValueError, match="unbound"):
        NoisyOracleLabeler(parse("G(x < a)", signals=["x"]))


def test_make_labeler_noisy():
    assert "noisy" in LABELERS
    lab = make_labeler("noisy", formula=FORMULA, p=0.1)
    assert isinstance(lab, NoisyOracleLabeler) and lab.name == "noisy-oracle" and lab.p == 0.1
    lab = make_labeler("noisy", formula=FORMULA, mode="boundary", scale=None, stubborn=True)
    assert lab.mode == "boundary" and lab.scale is None and lab.stubborn
    with pytest.raises(ConfigError, match="no option 'rate'"):
        make_labeler("noisy", formula=FORMULA, rate=0.1)
    with pytest.raises(ConfigError, match="labeler 'noisy' needs the true formula"):
        make_labeler("noisy", p=0.1)
    with pytest.raises(ConfigError, match="labeler 'noisy': p must"):
        make_labeler("noisy", formula=FORMULA, p=0.9)


def test_a_run_takes_the_noisy_teacher_from_the_command_line(tmp_path):
    from cospec.cli import build_parser
    from cospec.cli.run_cmd import settings_from_args
    from cospec.errors import ConfigError
    from cospec.labeling import NoisyOracleLabeler
    from cospec.loop.algorithm import Run

    parser = build_parser()
    args = parser.parse_args(["run", "halfcheetah_velocity", "--labeler", "noisy",
                              "--label-noise", "0.2", "--label-noise-mode", "boundary"])  # fmt: skip
    settings = settings_from_args(args, args.case, 4)
    assert settings.labeler_options == {"p": 0.2, "mode": "boundary"}
    teacher = Run(settings, tmp_path / "run").labeler
    assert isinstance(teacher, NoisyOracleLabeler)
    assert (teacher.p, teacher.mode, teacher.seed) == (0.2, "boundary", 4)
    plain = parser.parse_args(["run", "halfcheetah_velocity", "--label-noise", "0.2"])
    with pytest.raises(ConfigError, match="--labeler noisy"):
        settings_from_args(plain, plain.case, 0)
