"""The Lagrange multiplier of TD3-Lagrangian, learned by gradient descent on -lambda (J_C - d)."""

from __future__ import annotations

from typing import Any

import torch


class Lagrange:
    """A non-negative multiplier that grows while the episode cost J_C is above the limit d."""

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

    def set_lr(self, lr: float) -> None:
        """Change the learning rate (keeps the optimiser's moments)."""
        for group in self.optimizer.param_groups:
            group["lr"] = lr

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
