"""The Lagrange multiplier of TD3-Lagrangian: one interface, two controllers.

Both are fed J_C (the mean cost of the recent finished episodes) after every gradient update and
answer lambda, which weighs the cost critic in the actor's loss ``(-Q_r + lambda Q_c) / (1 +
lambda)``.

- :class:`GradientLagrange` is the paper's: one optimiser step (Adam by default) on
  ``-lambda (J_C - d)``. With d = 0 the gradient is never negative, so lambda only rises.
- :class:`PIDLagrange` is the PID controller of Stooke, Achiam and Abbeel (2020), "Responsive
  safety in reinforcement learning by PID Lagrangian methods", as OmniSafe ships it for TD3PID:
  ``lambda = Kp * P + I + Kd * D`` with P an exponential average of ``J_C - d``, I the running
  sum of ``Ki (J_C - d)`` kept in ``[0, lambda_max]``, and D the rise of an averaged J_C over the
  last ``d_delay`` updates. Its P term falls back as soon as the cost does; its I term only falls
  while ``J_C < d``, so it needs a positive limit (see the shaped cost in :mod:`cospec.rl.costs`).
  With a small d the integral would rise hundreds of times faster during a burst of violations
  than it can fall at zero cost; ``integral_clip`` bounds the error the integral sees to
  ``[-clip, clip]`` so that both directions move at the same pace.
"""

from __future__ import annotations

from collections import deque
from typing import Any, Protocol

import torch


class Multiplier(Protocol):
    """What the agent needs of a multiplier."""

    cost_limit: float
    upper: float | None

    @property
    def value(self) -> float: ...

    def update(self, mean_episode_cost: float) -> float: ...

    def state_dict(self) -> dict[str, Any]: ...

    def load_state_dict(self, state: dict[str, Any]) -> None: ...

    def apply_config(self, cfg: Any) -> None: ...


class GradientLagrange:
    """A non-negative multiplier that grows while the episode cost J_C is above the limit d."""

    kind = "lagrange"

    def __init__(
        self,
        init: float,
        lr: float,
        cost_limit: float,
        optimizer: str = "adam",
        upper: float | None = None,
    ) -> None:
        self.cost_limit = float(cost_limit)
        self.upper = upper
        self.param = torch.nn.Parameter(torch.tensor(float(init), dtype=torch.float32))
        opt_cls = torch.optim.Adam if optimizer == "adam" else torch.optim.SGD
        self.optimizer = opt_cls([self.param], lr=lr)

    @property
    def value(self) -> float:
        """Current multiplier."""
        return float(self.param.detach())

    def apply_config(self, cfg: Any) -> None:
        """Adopt a TD3Config's limit, bound and learning rate (keeps the optimiser's moments)."""
        self.cost_limit, self.upper = float(cfg.cost_limit), cfg.lambda_max
        for group in self.optimizer.param_groups:
            group["lr"] = cfg.lambda_lr

    def update(self, mean_episode_cost: float) -> float:
        """One optimiser step on -lambda (J_C - d), then clamp to [0, upper]; returns lambda."""
        self.optimizer.zero_grad(set_to_none=True)
        loss = -self.param * (float(mean_episode_cost) - self.cost_limit)
        loss.backward()
        self.optimizer.step()
        with torch.no_grad():
            self.param.clamp_(min=0.0, max=self.upper)
        return self.value

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to continue exactly."""
        return {
            "kind": self.kind,
            "param": self.param.detach().clone(),
            "optimizer": self.optimizer.state_dict(),
            "cost_limit": self.cost_limit,
            "upper": self.upper,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Inverse of state_dict."""
        with torch.no_grad():
            self.param.copy_(state["param"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.cost_limit = float(state["cost_limit"])
        self.upper = state["upper"]


class PIDLagrange:
    """lambda from a PID controller on J_C - d (Stooke et al. 2020; OmniSafe's PIDLagrangian)."""

    kind = "pid"

    def __init__(
        self,
        init: float,
        cost_limit: float,
        kp: float,
        ki: float,
        kd: float,
        d_delay: int = 10,
        ema_p: float = 0.95,
        ema_d: float = 0.95,
        upper: float | None = None,
        integral_clip: float | None = None,
    ) -> None:
        self.cost_limit = float(cost_limit)
        self.upper = upper
        self.integral_clip = integral_clip
        self.kp, self.ki, self.kd = float(kp), float(ki), float(kd)
        self.ema_p, self.ema_d = float(ema_p), float(ema_d)
        self.integral = float(init)  # starts at lambda_init, so lambda starts there too
        self.p_avg = 0.0
        self.cost_avg = 0.0
        self.history: deque[float] = deque([0.0], maxlen=max(int(d_delay), 1))
        self._value = float(init)

    @property
    def value(self) -> float:
        """Current multiplier."""
        return self._value

    def apply_config(self, cfg: Any) -> None:
        """Adopt a TD3Config's limit, bound, gains, smoothing and clip (keeps the controller's
        state; a new ``pid_d_delay`` applies to a fresh agent only)."""
        self.cost_limit, self.upper = float(cfg.cost_limit), cfg.lambda_max
        self.kp, self.ki, self.kd = float(cfg.pid_kp), float(cfg.pid_ki), float(cfg.pid_kd)
        self.ema_p = self.ema_d = float(cfg.pid_ema)
        self.integral_clip = cfg.pid_integral_clip

    def _clamp(self, x: float) -> float:
        x = max(0.0, x)
        return x if self.upper is None else min(x, float(self.upper))

    def update(self, mean_episode_cost: float) -> float:
        """One controller step on the current J_C; returns lambda."""
        jc = float(mean_episode_cost)
        error = jc - self.cost_limit
        e_i = error
        if self.integral_clip is not None:  # as fast down (at J_C = 0) as up, for a small d
            e_i = min(max(error, -self.integral_clip), self.integral_clip)
        self.integral = self._clamp(self.integral + self.ki * e_i)  # anti-windup: [0, upper]
        self.p_avg = self.ema_p * self.p_avg + (1.0 - self.ema_p) * error
        self.cost_avg = self.ema_d * self.cost_avg + (1.0 - self.ema_d) * jc
        rise = max(0.0, self.cost_avg - self.history[0])
        self.history.append(self.cost_avg)
        self._value = self._clamp(self.kp * self.p_avg + self.integral + self.kd * rise)
        return self._value

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to continue exactly."""
        return {
            "kind": self.kind,
            "integral": self.integral,
            "p_avg": self.p_avg,
            "cost_avg": self.cost_avg,
            "history": list(self.history),
            "d_delay": self.history.maxlen,
            "value": self._value,
            "cost_limit": self.cost_limit,
            "upper": self.upper,
            "integral_clip": self.integral_clip,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Inverse of state_dict."""
        self.integral_clip = state.get("integral_clip")
        self.integral = float(state["integral"])
        self.p_avg = float(state["p_avg"])
        self.cost_avg = float(state["cost_avg"])
        self.history = deque(state["history"], maxlen=int(state["d_delay"]))
        self._value = float(state["value"])
        self.cost_limit = float(state["cost_limit"])
        self.upper = state["upper"]


def make_multiplier(cfg: Any) -> GradientLagrange | PIDLagrange:
    """The multiplier a TD3Config asks for."""
    if cfg.multiplier == "pid":
        return PIDLagrange(
            cfg.lambda_init,
            cfg.cost_limit,
            cfg.pid_kp,
            cfg.pid_ki,
            cfg.pid_kd,
            d_delay=cfg.pid_d_delay,
            ema_p=cfg.pid_ema,
            ema_d=cfg.pid_ema,
            upper=cfg.lambda_max,
            integral_clip=cfg.pid_integral_clip,
        )
    return GradientLagrange(
        cfg.lambda_init, cfg.lambda_lr, cfg.cost_limit, cfg.lambda_optimizer, cfg.lambda_max
    )
