"""The TD3 / TD3-Lagrangian agent: networks, one gradient update, acting, relabelling, state."""

from __future__ import annotations

import copy
from collections import deque
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from cospec.errors import ConfigError, CospecError
from cospec.rl.buffer import ReplayBuffer
from cospec.rl.config import ALGOS, TD3Config
from cospec.rl.costs import training_costs
from cospec.rl.multiplier import Multiplier, make_multiplier
from cospec.rl.networks import Actor, Critic


class TrainingDivergedError(CospecError):
    """A loss became NaN or infinite; the message names the loss and the last good checkpoint."""


def _adam(params: list[torch.nn.Parameter], lr: float) -> torch.optim.Adam:
    try:
        return torch.optim.Adam(params, lr=lr, fused=True)
    except (RuntimeError, TypeError):  # pragma: no cover - builds without fused CPU Adam
        return torch.optim.Adam(params, lr=lr)


class Agent:
    """A TD3 ("td3") or TD3-Lagrangian ("td3lag") agent whose cost comes from an STL formula.

    `total_steps` counts the environment steps it has been trained on over its whole life.
    """

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        act_low: np.ndarray,
        act_high: np.ndarray,
        signals: tuple[str, ...],
        config: TD3Config,
        algo: str = "td3lag",
        formula: Any = None,
        seed: int = 0,
        case: str | None = None,
    ) -> None:
        if algo not in ALGOS:
            raise ConfigError(f"algo must be one of {ALGOS}, got {algo!r}")
        config.validate()
        self.algo = algo
        self.config = config
        self.signals = tuple(signals)
        self.case = case
        self.seed = int(seed)
        self.obs_dim, self.act_dim = int(obs_dim), int(act_dim)
        self.act_low = np.asarray(act_low, dtype=np.float32)
        self.act_high = np.asarray(act_high, dtype=np.float32)
        self._act_scale = (self.act_high - self.act_low) / 2.0

        torch.manual_seed(self.seed)  # network initialisation only
        cfg = config
        low, high = torch.as_tensor(self.act_low), torch.as_tensor(self.act_high)
        self.actor = Actor(obs_dim, act_dim, cfg.hidden_sizes, cfg.activation, low, high)
        self.q1 = Critic(obs_dim, act_dim, cfg.hidden_sizes, cfg.activation)
        self.q2 = Critic(obs_dim, act_dim, cfg.hidden_sizes, cfg.activation)
        self.qc = (
            Critic(obs_dim, act_dim, cfg.hidden_sizes, cfg.activation) if self.lagrangian else None
        )
        self.actor_target = copy.deepcopy(self.actor)
        self.q1_target, self.q2_target = copy.deepcopy(self.q1), copy.deepcopy(self.q2)
        self.qc_target = copy.deepcopy(self.qc) if self.qc is not None else None
        for net in self._targets():
            net.requires_grad_(False)
        self.actor_opt = _adam(list(self.actor.parameters()), cfg.actor_lr)
        critics = [self.q1, self.q2] + ([self.qc] if self.qc is not None else [])
        self.critic_opt = _adam([p for c in critics for p in c.parameters()], cfg.critic_lr)
        self.lagrange: Multiplier | None = make_multiplier(cfg) if self.lagrangian else None
        self._online = [p for n in self._onlines() for p in n.parameters()]
        self._target_params = [p for n in self._targets() for p in n.parameters()]

        self.buffer = ReplayBuffer(cfg.buffer_size, obs_dim, act_dim, len(self.signals))
        self.rng = np.random.default_rng(self.seed)  # actions, exploration noise, episode seeds
        self.torch_gen = torch.Generator().manual_seed(self.seed)  # minibatches, smoothing noise
        self.total_steps = 0
        self.n_updates = 0
        self.n_episodes = 0
        self.formula = None
        self.recent_episodes: deque[tuple[int, int]] = deque(maxlen=cfg.cost_window)
        self.recent_costs: deque[float] = deque(maxlen=cfg.cost_window)
        self.episode: dict[str, Any] | None = None  # the episode in progress (see train.py)
        self._env: Any = None  # live training env (not saved)
        self._env_source: Any = None  # what the live env was made from
        self._obs: np.ndarray | None = None
        self._eval_envs: dict[Any, Any] = {}
        self.epoch_stats: dict[str, list[float]] = {}
        if formula is not None:
            self.set_formula(formula)

    # ------------------------------------------------------------------ structure
    @property
    def lagrangian(self) -> bool:
        """True for TD3-Lagrangian."""
        return self.algo == "td3lag"

    @property
    def lam(self) -> float:
        """Current Lagrange multiplier (0 for plain TD3)."""
        return self.lagrange.value if self.lagrange is not None else 0.0

    def _onlines(self) -> list[torch.nn.Module]:
        nets = [self.actor, self.q1, self.q2]
        return nets + ([self.qc] if self.qc is not None else [])

    def _targets(self) -> list[torch.nn.Module]:
        nets = [self.actor_target, self.q1_target, self.q2_target]
        return nets + ([self.qc_target] if self.qc_target is not None else [])

    # ------------------------------------------------------------------ formula / costs
    def _parse(self, formula: Any) -> Any:
        if formula is None or not isinstance(formula, str):
            return formula
        from cospec.stl import parse

        return parse(formula, signals=list(self.signals))

    def set_formula(self, formula: Any) -> int:
        """Use `formula` (Formula or text) as the cost from now on and relabel the whole buffer.

        Also recomputes the costs of the recent episodes that drive the multiplier. Returns the
        number of stored transitions whose cost changed.
        """
        formula = self._parse(formula)
        if formula is not None and not self.lagrangian:
            raise ConfigError("a plain 'td3' agent takes no formula; use algo 'td3lag'")
        self.formula = formula
        changed = self.buffer.relabel(self.costs)
        episodes = list(self.recent_episodes)
        costs = []
        for start, length in episodes:
            slots = self.buffer.slots(start, length)
            costs.append(float(self.buffer.cost[slots].sum()) if slots is not None else None)
        kept = [(e, c) for e, c in zip(episodes, costs) if c is not None]
        self.recent_episodes = deque((e for e, _ in kept), maxlen=self.config.cost_window)
        self.recent_costs = deque((c for _, c in kept), maxlen=self.config.cost_window)
        if self.episode is not None:
            slots = self.buffer.slots(self.episode["start"], self.episode["length"])
            if slots is not None:
                self.episode["cost"] = float(self.buffer.cost[slots].sum())
        return changed

    def costs(self, signals: np.ndarray) -> np.ndarray:
        """Training costs of states ``(..., n_signals)`` under the agent's formula and cost shape."""
        cfg = self.config
        return training_costs(self.formula, signals, cfg.cost_shape, cfg.cost_margin)

    def step_cost(self, signal: np.ndarray) -> float:
        """Training cost of one state under the agent's formula (0 without one)."""
        if self.formula is None:
            return 0.0
        return float(self.costs(signal[None, :])[0])

    # ------------------------------------------------------------------ acting
    def act(self, obs: np.ndarray, deterministic: bool = True) -> np.ndarray:
        """Action for one observation (or a batch); deterministic=False adds exploration noise."""
        obs_t = torch.as_tensor(np.asarray(obs, dtype=np.float32))
        with torch.no_grad():
            action = self.actor(obs_t).numpy()
        if not deterministic:
            noise = self.rng.normal(0.0, self.config.exploration_noise, size=action.shape)
            action = np.clip(action + noise * self._act_scale, self.act_low, self.act_high)
        return action.astype(np.float32)

    def explore(self, obs: np.ndarray) -> np.ndarray:
        """Training-time action: uniform before config.start_steps, else noisy actor."""
        if self.total_steps < self.config.start_steps:
            return self.rng.uniform(self.act_low, self.act_high).astype(np.float32)
        return self.act(obs, deterministic=False)

    # ------------------------------------------------------------------ learning
    def update(self) -> dict[str, float]:
        """One TD3(-Lagrangian) gradient step from a replay minibatch; returns its losses."""
        cfg = self.config
        b = self.buffer.sample(cfg.batch_size, self.torch_gen)
        obs, act, next_obs = b["obs"], b["act"], b["next_obs"]
        not_done = 1.0 - b["done"]
        scale = self.actor.scale
        with torch.no_grad():
            noise = torch.randn(act.shape, generator=self.torch_gen) * cfg.policy_noise
            noise = noise.clamp(-cfg.noise_clip, cfg.noise_clip) * scale
            low, high = self.actor.centre - scale, self.actor.centre + scale
            next_act = torch.max(torch.min(self.actor_target(next_obs) + noise, high), low)
            q_next = torch.min(
                self.q1_target(next_obs, next_act), self.q2_target(next_obs, next_act)
            )
            y = b["rew"] + cfg.gamma * not_done * q_next
            if self.qc is not None:
                yc = b["cost"] + cfg.effective_cost_gamma * not_done * self.qc_target(
                    next_obs, next_act
                )
        critic_loss = F.mse_loss(self.q1(obs, act), y) + F.mse_loss(self.q2(obs, act), y)
        total = critic_loss
        if self.qc is not None:  # independent parameters: one backward and one step serve both
            cost_loss = F.mse_loss(self.qc(obs, act), yc)
            total = critic_loss + cost_loss
        self.critic_opt.zero_grad(set_to_none=True)
        total.backward()
        self._clip(self.q1, self.q2)
        if self.qc is not None:
            self._clip(self.qc)
        self.critic_opt.step()
        out = {"critic_loss": critic_loss.item()}
        if self.qc is not None:
            out["cost_critic_loss"] = cost_loss.item()
        self.n_updates += 1
        if self.n_updates % cfg.policy_delay == 0:
            pi = self.actor(obs)
            q = self.q1(obs, pi)
            if cfg.actor_uses_min_q:
                q = torch.min(q, self.q2(obs, pi))
            if self.qc is not None:
                lam = self.lam
                actor_loss = ((-q + lam * self.qc(obs, pi)) / (1.0 + lam)).mean()
            else:
                actor_loss = -q.mean()
            self.actor_opt.zero_grad(set_to_none=True)
            actor_loss.backward(inputs=list(self.actor.parameters()))
            self._clip(self.actor)
            self.actor_opt.step()
            with torch.no_grad():
                torch._foreach_lerp_(self._target_params, self._online, cfg.polyak)
            out["actor_loss"] = actor_loss.item()
        for name, value in out.items():
            if not np.isfinite(value):
                raise TrainingDivergedError(
                    f"{name} is {value} at update {self.n_updates} (env step {self.total_steps})"
                )
        return out

    def _clip(self, *nets: torch.nn.Module) -> None:
        if self.config.max_grad_norm is not None:
            params = [p for n in nets for p in n.parameters()]
            torch.nn.utils.clip_grad_norm_(params, self.config.max_grad_norm, foreach=True)

    def mean_recent_cost(self) -> float | None:
        """J_C: mean cost of the recent finished episodes (None before the first one)."""
        return float(np.mean(self.recent_costs)) if self.recent_costs else None

    def update_multiplier(self) -> None:
        """One multiplier step on the recent mean episode cost (once warm-up is over)."""
        if self.lagrange is None or self.total_steps < self.config.lambda_warmup_steps:
            return
        jc = self.mean_recent_cost()
        if jc is not None:
            self.lagrange.update(jc)

    def apply_config(self, config: TD3Config) -> None:
        """Adopt a new config for further training; the network shapes must stay the same."""
        config.validate()
        for name in ("hidden_sizes", "activation", "buffer_size"):
            if getattr(config, name) != getattr(self.config, name):
                raise ConfigError(
                    f"{name} differs from the agent's ({getattr(self.config, name)})"
                    f"; a trained agent cannot change it"
                )
        for group in self.actor_opt.param_groups:
            group["lr"] = config.actor_lr
        for group in self.critic_opt.param_groups:
            group["lr"] = config.critic_lr
        if self.lagrange is not None:
            if config.multiplier != self.config.multiplier:
                raise ConfigError(
                    f"multiplier differs from the agent's ({self.config.multiplier}); "
                    "a trained agent cannot change it"
                )
            self.lagrange.apply_config(config)
        if config.cost_window != self.config.cost_window:
            self.recent_episodes = deque(self.recent_episodes, maxlen=config.cost_window)
            self.recent_costs = deque(self.recent_costs, maxlen=config.cost_window)
        reshaped = (config.cost_shape, config.cost_margin) != (
            self.config.cost_shape,
            self.config.cost_margin,
        )
        self.config = config
        if reshaped and self.formula is not None:
            self.set_formula(self.formula)  # the stored costs follow the new shape

    # ------------------------------------------------------------------ evaluation
    def evaluate(
        self,
        n_episodes: int,
        formulas: Any = None,
        seed: int | None = None,
        render_every: int = 0,
        env: Any = None,
        action_noise: float = 0.0,
    ) -> Any:
        """Rollouts (deterministic unless ``action_noise``); see cospec.rl.evaluate.evaluate."""
        from cospec.rl.evaluate import evaluate

        return evaluate(
            self, n_episodes, formulas=formulas, seed=seed, render_every=render_every, env=env,
            action_noise=action_noise,
        )  # fmt: skip

    # ------------------------------------------------------------------ persistence
    def state_dict(self, include_buffer: bool = True) -> dict[str, Any]:
        """Everything needed to continue training exactly (numpy/torch objects)."""
        nets = {
            name: getattr(self, name).state_dict()
            for name in ("actor", "q1", "q2", "actor_target", "q1_target", "q2_target")
        }
        if self.qc is not None:
            nets["qc"], nets["qc_target"] = self.qc.state_dict(), self.qc_target.state_dict()
        opts = {
            "actor_opt": self.actor_opt.state_dict(),
            "critic_opt": self.critic_opt.state_dict(),
        }
        return {
            "format": "cospec.rl.agent/1",
            "algo": self.algo,
            "config": self.config.to_dict(),
            "signals": list(self.signals),
            "case": self.case,
            "seed": self.seed,
            "dims": (self.obs_dim, self.act_dim),
            "act_low": self.act_low,
            "act_high": self.act_high,
            "formula": None if self.formula is None else str(self.formula),
            "nets": nets,
            "optimizers": opts,
            "lagrange": self.lagrange.state_dict() if self.lagrange is not None else None,
            "counters": {
                "total_steps": self.total_steps,
                "n_updates": self.n_updates,
                "n_episodes": self.n_episodes,
            },
            "recent_episodes": list(self.recent_episodes),
            "recent_costs": list(self.recent_costs),
            "episode": copy.deepcopy(self.episode),
            "epoch_stats": copy.deepcopy(self.epoch_stats),
            "rng": {
                "numpy": self.rng.bit_generator.state,
                "torch_gen": self.torch_gen.get_state(),
                "torch_global": torch.get_rng_state(),
                "numpy_global": np.random.get_state(),  # noqa: NPY002 - saved for code that uses it
            },
            "buffer": self.buffer.state_dict() if include_buffer else None,
            "buffer_added": self.buffer.added,
        }

    @classmethod
    def from_state_dict(cls, state: dict[str, Any]) -> Agent:
        """Rebuild an agent saved with state_dict."""
        if state.get("format") != "cospec.rl.agent/1":
            raise ValueError("not a cospec agent checkpoint")
        obs_dim, act_dim = state["dims"]
        agent = cls(
            obs_dim,
            act_dim,
            state["act_low"],
            state["act_high"],
            tuple(state["signals"]),
            TD3Config.from_dict(state["config"]),
            algo=state["algo"],
            seed=state["seed"],
            case=state["case"],
        )
        for name, sd in state["nets"].items():
            getattr(agent, name).load_state_dict(sd)
        for name, sd in state["optimizers"].items():
            getattr(agent, name).load_state_dict(sd)
        if agent.lagrange is not None:
            agent.lagrange.load_state_dict(state["lagrange"])
        c = state["counters"]
        agent.total_steps, agent.n_updates = c["total_steps"], c["n_updates"]
        agent.n_episodes = c["n_episodes"]
        window = agent.config.cost_window
        agent.recent_episodes = deque((tuple(e) for e in state["recent_episodes"]), maxlen=window)
        agent.recent_costs = deque(state["recent_costs"], maxlen=window)
        agent.episode = state["episode"]
        agent.epoch_stats = state["epoch_stats"]
        if state["buffer"] is not None:
            agent.buffer.load_state_dict(state["buffer"])
        else:  # transitions are gone, but keep counting so buffer slots stay consistent
            agent.buffer.added = int(state["buffer_added"])
            agent.buffer.pos = agent.buffer.added % agent.buffer.capacity
            if agent.episode is not None:
                agent.episode["no_buffer"] = True
        if state["formula"] is not None:
            agent.formula = agent._parse(state["formula"])
        rng = state["rng"]
        agent.rng.bit_generator.state = rng["numpy"]
        agent.torch_gen.set_state(rng["torch_gen"])
        torch.set_rng_state(rng["torch_global"])
        np.random.set_state(rng["numpy_global"])  # noqa: NPY002
        return agent

    def save(self, path: str | Path, include_buffer: bool = True) -> Path:
        """Write a checkpoint atomically (temp file + rename); returns the path."""
        from cospec.rl.checkpoint import save_state

        return save_state(self.state_dict(include_buffer=include_buffer), path)

    @classmethod
    def load(cls, path: str | Path) -> Agent:
        """Read a checkpoint written by save."""
        from cospec.rl.checkpoint import load_state

        return cls.from_state_dict(load_state(path))
