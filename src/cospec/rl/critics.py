"""The reward critics Q1, Q2 and the cost critic Q_c, as separate MLPs or as one batched ensemble.

Both kinds answer the same questions (values of all members on one batch, the parameter groups
whose gradients are clipped together, per-member state dicts), and both save the same checkpoint
layout: one ``Critic`` state dict per member and the critic optimiser's state as if each member
had its own parameters. A checkpoint written with one kind therefore loads into the other.
"""

from __future__ import annotations

from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from cospec.rl.networks import Critic, full_precision

_ACT = {"relu": F.relu, "tanh": torch.tanh, "elu": F.elu}


class PlainCritics(nn.Module):
    """Members as separate ``Critic`` modules: q1, q2 and, for TD3-Lagrangian, qc (and qc2
    with two cost critics)."""

    fused = False

    def __init__(self, members: list[Critic]) -> None:
        super().__init__()
        self.members = nn.ModuleList(members)

    def forward(self, obs: torch.Tensor, act: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """Values of every member, one (batch,) tensor each (not stacked: no copy)."""
        return tuple(m(obs, act) for m in self.members)

    def some(self, obs: torch.Tensor, act: torch.Tensor, which: tuple[int, ...]) -> list:
        """Values of the members `which` only (the others are not computed)."""
        return [self.members[i](obs, act) for i in which]

    def groups(self) -> list[list[nn.Parameter]]:
        """Parameters clipped together: the reward critics, then the cost critic."""
        reward = [p for m in self.members[:2] for p in m.parameters()]
        return [reward] + [list(m.parameters()) for m in self.members[2:]]

    def member_states(self) -> list[dict[str, torch.Tensor]]:
        """One ``Critic`` state dict per member."""
        return [m.state_dict() for m in self.members]

    def load_member_states(self, states: list[dict[str, torch.Tensor]]) -> None:
        """Inverse of member_states."""
        for m, sd in zip(self.members, states):
            m.load_state_dict(sd)

    def plain_optimizer_state(self, state: dict[str, Any]) -> dict[str, Any]:
        """The optimiser state in the per-member layout (already so)."""
        return state

    def own_optimizer_state(self, state: dict[str, Any]) -> dict[str, Any]:
        """Inverse of plain_optimizer_state."""
        return state


class EnsembleCritics(nn.Module):
    """All members in one module: layer l's weights of every member stacked into one tensor,
    so each layer of every member is one batched matmul (``torch.baddbmm``)."""

    fused = True

    def __init__(self, members: list[Critic], activation: str) -> None:
        super().__init__()
        self.n = len(members)
        self.activation = activation
        layers = [[m for m in c.net if isinstance(m, nn.Linear)] for c in members]
        self.weights = nn.ParameterList(
            nn.Parameter(torch.stack([ls[j].weight.detach() for ls in layers]).clone())
            for j in range(len(layers[0]))
        )
        self.biases = nn.ParameterList(
            nn.Parameter(torch.stack([ls[j].bias.detach() for ls in layers]).clone())
            for j in range(len(layers[0]))
        )
        # state-dict keys of one member's Critic, in its parameter order
        self._keys = [k for k, _ in members[0].named_parameters()]

    def forward(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        """Values of every member, shape (members, batch): row i is member i's."""
        x = torch.cat([obs, act], dim=-1).expand(self.n, -1, -1)
        act_fn = _ACT[self.activation]
        last = len(self.weights) - 1
        for j, (w, b) in enumerate(zip(self.weights, self.biases)):
            if j in (0, last):  # float32 under autocast, as the plain critics' FullLinear layers
                with full_precision(x):
                    x = torch.baddbmm(b.unsqueeze(1), x.float(), w.transpose(1, 2))
            else:
                x = torch.baddbmm(b.unsqueeze(1), x, w.transpose(1, 2))
            if j < last:
                x = act_fn(x)
        return x.squeeze(-1)

    def some(self, obs: torch.Tensor, act: torch.Tensor, which: tuple[int, ...]) -> list:
        """Values of the members `which` (all are computed in the one batched pass)."""
        q = self(obs, act)
        return [q[i] for i in which]

    def _member_params(self, k: int) -> list[torch.Tensor]:
        out = []
        for w, b in zip(self.weights, self.biases):
            out += [w[k], b[k]]
        return out

    def groups(self) -> list[list[nn.Parameter]]:
        """Whole stacked parameters; clipping splits them by member (see clip_groups)."""
        return [list(self.parameters())]

    def clip_groups(self, max_norm: float) -> None:
        """Clip the gradient norm of the reward critics together and of each cost critic alone,
        as PlainCritics' groups are clipped."""
        sets = [(0, 2)] + [(i, i + 1) for i in range(2, self.n)]
        params = list(self.weights) + list(self.biases)
        for lo, hi in sets:
            grads = [p.grad[lo:hi] for p in params if p.grad is not None]
            norm = torch.linalg.vector_norm(
                torch.stack([torch.linalg.vector_norm(g) for g in grads])
            )
            scale = torch.clamp(max_norm / (norm + 1e-6), max=1.0)
            torch._foreach_mul_(grads, scale)

    def member_states(self) -> list[dict[str, torch.Tensor]]:
        """One ``Critic`` state dict per member."""
        return [
            dict(zip(self._keys, (t.detach().clone() for t in self._member_params(k))))
            for k in range(self.n)
        ]

    def load_member_states(self, states: list[dict[str, torch.Tensor]]) -> None:
        """Inverse of member_states."""
        with torch.no_grad():
            for j, (w, b) in enumerate(zip(self.weights, self.biases)):
                for k, sd in enumerate(states):
                    w[k].copy_(sd[self._keys[2 * j]])
                    b[k].copy_(sd[self._keys[2 * j + 1]])

    def _order(self) -> list[int]:
        """Own parameter index of each per-member parameter slot (weights first, then biases)."""
        n_layers = len(self.weights)
        return [j // 2 if j % 2 == 0 else n_layers + j // 2 for j in range(2 * n_layers)]

    def plain_optimizer_state(self, state: dict[str, Any]) -> dict[str, Any]:
        """The optimiser state as if every member had its own parameters (checkpoint layout)."""
        order, per = self._order(), 2 * len(self.weights)
        own = state["state"]
        plain = {}
        for k in range(self.n):
            for j, i in enumerate(order):
                if i in own:
                    plain[k * per + j] = {
                        key: (v[k].clone() if torch.is_tensor(v) and v.dim() > 0 else _copy(v))
                        for key, v in own[i].items()
                    }
        groups = [dict(g, params=list(range(self.n * per))) for g in state["param_groups"]]
        return {"state": plain, "param_groups": groups}

    def own_optimizer_state(self, state: dict[str, Any]) -> dict[str, Any]:
        """Inverse of plain_optimizer_state."""
        order, per = self._order(), 2 * len(self.weights)
        plain = state["state"]
        own = {}
        for j, i in enumerate(order):
            if j not in plain:
                continue
            first = plain[j]
            own[i] = {
                key: (
                    torch.stack([plain[k * per + j][key] for k in range(self.n)])
                    if torch.is_tensor(v) and v.dim() > 0
                    else _copy(v)
                )
                for key, v in first.items()
            }
        groups = [dict(g, params=list(range(2 * len(self.weights)))) for g in state["param_groups"]]
        return {"state": own, "param_groups": groups}


def _copy(value: Any) -> Any:
    """A scalar optimiser entry (Adam's step) for one parameter alone: optimisers update it in
    place, so parameters must not share it."""
    return value.clone() if torch.is_tensor(value) else value


def make_critics(members: list[Critic], activation: str, fused: bool) -> nn.Module:
    """PlainCritics or EnsembleCritics of freshly built members."""
    return EnsembleCritics(members, activation) if fused else PlainCritics(members)
