"""The multipliers (gradient Lagrangian, PID) and the shaped training costs, without an env."""

from __future__ import annotations

import numpy as np
import pytest

from cospec.errors import ConfigError
from cospec.rl import TD3Config, preset
from cospec.rl.costs import formula_costs, training_costs
from cospec.rl.multiplier import GradientLagrange, PIDLagrange, make_multiplier
from cospec.stl import parse


def test_gradient_lagrange_at_limit_zero_never_falls():
    """The paper's ratchet: with d = 0, J_C >= 0 gives a gradient that never lowers lambda."""
    lag = GradientLagrange(init=0.0, lr=0.01, cost_limit=0.0)
    up = [lag.update(5.0) for _ in range(20)]
    flat = [lag.update(0.0) for _ in range(200)]
    assert up[-1] > 0.1
    assert min(flat) >= up[-1] - 1e-6  # zero cost: lambda does not come back down


def test_pid_follows_the_cost_up_and_back_down_with_a_positive_limit():
    pid = PIDLagrange(init=0.0, cost_limit=5.0, kp=0.1, ki=1e-3, kd=0.0, upper=50.0)
    high = [pid.update(50.0) for _ in range(200)]
    assert high[-1] > 4.0  # P term 0.1 * 45 plus the integral
    assert all(b >= a for a, b in zip(high, high[1:]))
    low = [pid.update(0.0) for _ in range(2000)]
    assert low[-1] == 0.0  # below the limit both P and I fall back, never below zero
    assert pid.integral == 0.0


def test_pid_at_limit_zero_keeps_its_integral_but_drops_its_p_term():
    pid = PIDLagrange(init=0.0, cost_limit=0.0, kp=1.0, ki=1e-3, kd=0.0)
    peak = max(pid.update(20.0) for _ in range(100))
    for _ in range(500):
        pid.update(0.0)
    assert pid.value < peak / 2  # the proportional part is gone
    assert pid.value == pytest.approx(pid.integral) and pid.integral > 0  # the integral stays


def test_pid_is_bounded_and_its_derivative_reacts_to_a_rise():
    pid = PIDLagrange(init=0.0, cost_limit=0.0, kp=0.0, ki=1.0, kd=0.0, upper=3.0)
    assert max(pid.update(100.0) for _ in range(10)) == 3.0  # clamped, integral too
    assert pid.integral == 3.0
    d_only = PIDLagrange(init=0.0, cost_limit=100.0, kp=0.0, ki=0.0, kd=1.0, d_delay=5)
    values = [d_only.update(10.0 * i) for i in range(20)]  # a rising cost, still below d
    assert values[-1] > 0.0
    flat = [d_only.update(190.0) for _ in range(600)]
    assert flat[-1] < 1e-6  # no rise, no derivative term


def test_pid_state_round_trips_exactly():
    a = PIDLagrange(init=0.1, cost_limit=2.0, kp=0.1, ki=1e-3, kd=0.5, d_delay=3)
    for c in (10.0, 3.0, 8.0, 0.0):
        a.update(c)
    b = PIDLagrange(init=0.0, cost_limit=0.0, kp=0.1, ki=1e-3, kd=0.5)
    b.load_state_dict(a.state_dict())
    assert [a.update(c) for c in (7.0, 1.0, 9.0)] == [b.update(c) for c in (7.0, 1.0, 9.0)]


def test_make_multiplier_follows_the_config():
    assert isinstance(make_multiplier(TD3Config()), GradientLagrange)
    pid = make_multiplier(TD3Config(multiplier="pid", lambda_max=7.0, cost_limit=1.0))
    assert isinstance(pid, PIDLagrange) and pid.upper == 7.0 and pid.cost_limit == 1.0


def test_bad_multiplier_and_cost_settings_are_named():
    with pytest.raises(ConfigError, match="multiplier"):
        TD3Config(multiplier="adam")
    with pytest.raises(ConfigError, match="cost_shape"):
        TD3Config(cost_shape="smooth")
    with pytest.raises(ConfigError, match="cost_margin"):
        TD3Config(cost_shape="hinge", cost_margin=0.0)
    with pytest.raises(ConfigError, match="pid_ema"):
        TD3Config(pid_ema=1.5)


# ---------------------------------------------------------------- shaped costs

F = parse("G(not(v > 3.0))", signals=["v"])
V = np.array([[1.0], [2.5], [2.8], [3.0], [3.2], [5.0]])  # robustness 2, .5, .2, 0, -.2, -2


def test_indicator_without_margin_is_the_papers_cost():
    assert training_costs(F, V).tolist() == [0, 0, 0, 0, 1, 1]
    assert training_costs(F, V).tolist() == formula_costs(F, V).tolist()


def test_indicator_with_a_margin_tightens_the_constraint():
    assert training_costs(F, V, "indicator", 0.3).tolist() == [0, 0, 1, 1, 1, 1]


def test_hinge_ramps_from_zero_at_the_margin_to_one_at_the_boundary():
    c = training_costs(F, V, "hinge", 0.4)
    np.testing.assert_allclose(c, [0.0, 0.0, 0.5, 1.0, 1.0, 1.0], atol=1e-6)
    assert training_costs(None, V, "hinge", 0.4).tolist() == [0.0] * 6


def test_cpu_presets_train_on_a_tightened_cost_and_the_paper_preset_does_not():
    paper = preset("paper", "halfcheetah_velocity")
    assert (paper.cost_limit, paper.cost_margin, paper.multiplier) == (0.0, 0.0, "lagrange")
    for name in ("quick", "standard"):
        cfg = preset(name, "halfcheetah_velocity")
        assert cfg.multiplier == "pid" and cfg.cost_limit > 0 and cfg.cost_margin > 0
        assert cfg.lambda_max is not None
    assert preset("standard", "circle").total_steps > preset("quick", "circle").total_steps


def test_apply_config_moves_every_setting_a_trained_multiplier_can_take():
    pid = make_multiplier(TD3Config(multiplier="pid"))
    pid.update(10.0)
    before = pid.integral
    pid.apply_config(
        TD3Config(
            multiplier="pid", pid_kp=0.5, pid_integral_clip=1.0, cost_limit=2.0, lambda_max=3.0
        )
    )
    assert (pid.kp, pid.integral_clip, pid.cost_limit, pid.upper) == (0.5, 1.0, 2.0, 3.0)
    assert pid.integral == before  # the controller's state is kept
    lag = make_multiplier(TD3Config())
    lag.apply_config(TD3Config(lambda_lr=0.2, cost_limit=4.0))
    assert lag.optimizer.param_groups[0]["lr"] == 0.2 and lag.cost_limit == 4.0


def test_depth_grows_with_the_depth_of_a_violation_up_to_its_cap():
    # robustness 2, .5, .2, 0, -.2, -2 with margin .4: inside the margin 1, beyond the
    # boundary 1 + depth / margin (1 + .2/.4 = 1.5; 1 + 2/.4 = 6, capped at 4)
    c = training_costs(F, V, "depth", 0.4, cap=4.0)
    np.testing.assert_allclose(c, [0.0, 0.0, 1.0, 1.0, 1.5, 4.0], atol=1e-6)
    with pytest.raises(ConfigError, match="cost_margin"):
        TD3Config(cost_shape="depth", cost_margin=0.0)
    with pytest.raises(ConfigError, match="cost_cap"):
        TD3Config(cost_shape="depth", cost_margin=0.1, cost_cap=0.5)
