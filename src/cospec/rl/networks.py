"""Actor and critic networks (plain MLPs)."""

from __future__ import annotations

import contextlib
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

_ACTIVATIONS = {"relu": nn.ReLU, "tanh": nn.Tanh, "elu": nn.ELU}


def full_precision(x: torch.Tensor) -> Any:
    """A context in which autocast is off on `x`'s device (a no-op where it is off already)."""
    kind = x.device.type
    if torch.is_autocast_enabled(kind):
        return torch.autocast(kind, enabled=False)
    return contextlib.nullcontext()


class FullLinear(nn.Linear):
    """A Linear layer that stays float32 under autocast. A network's input and output layers
    are these, so that observations enter and values, actions and predictions leave at full
    precision when the hidden layers run in bfloat16 (TD3Config.precision); they hold few of
    the network's multiplications. Its state dict is a Linear's."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        with full_precision(x):
            return F.linear(x.float(), self.weight, self.bias)


def mlp(sizes: list[int], activation: str) -> nn.Sequential:
    """Linear layers of the given sizes with the activation between them (none at the end); the
    first and the last are FullLinear."""
    layers: list[nn.Module] = []
    for i in range(len(sizes) - 1):
        layer = FullLinear if i in (0, len(sizes) - 2) else nn.Linear
        layers.append(layer(sizes[i], sizes[i + 1]))
        if i < len(sizes) - 2:
            layers.append(_ACTIVATIONS[activation]())
    return nn.Sequential(*layers)


class Actor(nn.Module):
    """Deterministic policy: observation -> action inside the box [low, high]."""

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        hidden: tuple[int, ...],
        activation: str,
        low: torch.Tensor,
        high: torch.Tensor,
    ) -> None:
        super().__init__()
        self.net = mlp([obs_dim, *hidden, act_dim], activation)
        self.register_buffer("scale", (high - low) / 2.0)
        self.register_buffer("centre", (high + low) / 2.0)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.squash(self.net(obs))

    def squash(self, pre: torch.Tensor) -> torch.Tensor:
        """The action for the network's pre-tanh output ``pre``."""
        return torch.tanh(pre) * self.scale + self.centre


class Critic(nn.Module):
    """Action-value function: (observation, action) -> scalar per row."""

    def __init__(
        self, obs_dim: int, act_dim: int, hidden: tuple[int, ...], activation: str
    ) -> None:
        super().__init__()
        self.net = mlp([obs_dim + act_dim, *hidden, 1], activation)

    def forward(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        return self.net(torch.cat([obs, act], dim=-1)).squeeze(-1)
