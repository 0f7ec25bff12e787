"""A learned model of where the signals go, and the shield's look-ahead on it.

The training cost is a known function of the signals (the formula's pointwise robustness), so a
safety layer does not have to learn the cost: it only needs to know where an action takes the
signals. :class:`SignalModel` learns that from the replay buffer. From an observation (which ends
with the signals: ``observe_signals``) and an action held for ``action_repeat`` env steps it
predicts the signals after each of those steps and the next observation. :func:`lookahead_margin`
rolls it out one or two decisions ahead and scores each proposed action by the least robustness
the formula has along the predicted path, the second decision taking the best of the shield's
candidate actions (a backup that keeps the agent safe, if one exists).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from torch import nn

from cospec.rl.networks import mlp


class SignalModel(nn.Module):
    """(observation, held action) -> (next observation, the signals after each held step).

    Both are predicted as offsets (from the observation, and from the current signals, the last
    ``signal_dim`` entries of the observation), and the loss weighs every output by a running
    estimate of its target's spread, so that metres and lidar bins count alike.
    """

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        signal_dim: int,
        steps: int,
        hidden: tuple[int, ...],
        activation: str,
    ) -> None:
        super().__init__()
        self.obs_dim, self.signal_dim, self.steps = int(obs_dim), int(signal_dim), int(steps)
        n_out = self.obs_dim + self.steps * self.signal_dim
        self.net = mlp([obs_dim + act_dim, *hidden, n_out], activation)
        self.register_buffer("spread", torch.ones(n_out))  # running std of the targets
        self.register_buffer("batches", torch.zeros((), dtype=torch.long))

    def forward(self, obs: torch.Tensor, act: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Predicted next observation ``(..., obs_dim)`` and signal path ``(..., steps, d)``."""
        out = self.net(torch.cat([obs, act], dim=-1)) * self.spread
        d_obs, d_path = out[..., : self.obs_dim], out[..., self.obs_dim :]
        here = obs[..., -self.signal_dim :].unsqueeze(-2)
        path = here + d_path.reshape(*d_path.shape[:-1], self.steps, self.signal_dim)
        return obs + d_obs, path

    def loss(
        self, obs: torch.Tensor, act: torch.Tensor, next_obs: torch.Tensor, path: torch.Tensor
    ) -> torch.Tensor:
        """Mean squared error of a minibatch in units of each target's spread (the observation
        and the path weigh the same); updates the running spread first."""
        here = obs[:, -self.signal_dim :].unsqueeze(1)
        target = torch.cat([next_obs - obs, (path - here).flatten(1)], dim=1)
        with torch.no_grad():
            spread = target.std(dim=0).clamp_min(1e-4)
            # the first batch sets the spread; a tensor rate, so that no device sync is needed
            rate = torch.where(self.batches == 0, 1.0, 0.01).to(spread.dtype)
            self.spread.lerp_(spread, rate)
            self.batches += 1
        pred = self.net(torch.cat([obs, act], dim=-1))
        err = (pred - target / self.spread).square()
        return err[:, : self.obs_dim].mean() + err[:, self.obs_dim :].mean()


def lookahead_margin(
    model: SignalModel,
    formula: Any,
    obs: torch.Tensor,
    acts: torch.Tensor,
    backups: torch.Tensor,
    decisions: int,
) -> torch.Tensor:
    """Score ``(b, k)`` of actions ``acts`` ``(b, k, act_dim)`` at observations ``obs``
    ``(b, obs_dim)``: the least pointwise robustness of `formula` along the predicted signals of
    the action held, and with ``decisions`` = 2 then of the best of ``backups`` ``(K, act_dim)``
    held after it (the largest such least robustness)."""
    b, k, a = acts.shape
    o = obs.unsqueeze(1).expand(b, k, obs.shape[-1]).reshape(b * k, -1)
    with torch.no_grad():
        nxt, path = model(o, acts.reshape(b * k, a))
        score = _least_robustness(formula, path)  # (b * k,)
        if decisions == 2:
            n_b = len(backups)
            o2 = nxt.unsqueeze(1).expand(b * k, n_b, nxt.shape[-1]).reshape(b * k * n_b, -1)
            _, path2 = model(o2, backups.repeat(b * k, 1))
            then = _least_robustness(formula, path2).reshape(b * k, n_b).max(axis=1)
            score = np.minimum(score, then)
    return torch.as_tensor(score.reshape(b, k), dtype=torch.float32, device=obs.device)


def _least_robustness(formula: Any, path: torch.Tensor) -> np.ndarray:
    """The least pointwise robustness of `formula` over each predicted path ``(n, steps, d)``."""
    from cospec.stl import pointwise

    rho = pointwise(formula, path.detach().cpu().numpy().astype(np.float64))
    return rho.min(axis=-1)
