"""Hyper-parameters of TD3 / TD3-Lagrangian and the named presets."""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass, field
from typing import Any

from cospec.errors import ConfigError

ALGOS = ("td3", "td3lag")
ACTIVATIONS = ("relu", "tanh", "elu")


@dataclass
class TD3Config:
    """Everything that shapes a TD3 / TD3-Lagrangian run; one line of documentation per field."""

    hidden_sizes: tuple[int, ...] = (256, 256)  # widths of the hidden layers of actor and critics
    activation: str = "relu"  # hidden-layer activation of actor and critics: relu | tanh | elu
    actor_lr: float = 3e-4  # Adam learning rate of the actor
    critic_lr: float = 1e-3  # Adam learning rate of the two reward critics and the cost critic
    gamma: float = 0.99  # discount factor of the reward critics
    cost_gamma: float | None = None  # discount factor of the cost critic; None: same as gamma
    polyak: float = 0.005  # target networks move this fraction towards the online ones per update
    batch_size: int = 256  # transitions per gradient step
    buffer_size: int = 1_000_000  # replay capacity in transitions (oldest overwritten first)
    start_steps: int = 25_000  # env steps of uniformly random actions before the actor acts
    learning_starts: int = 25_000  # env steps before the first gradient update
    update_every: int = 1  # env steps between update rounds; each round does this many updates
    policy_delay: int = 2  # critic updates per actor (and target) update
    exploration_noise: float = 0.1  # std of Gaussian action noise while collecting, x action scale
    policy_noise: float = 0.2  # std of target-policy smoothing noise, x action scale
    noise_clip: float = 0.5  # smoothing noise is clipped to +-this, x action scale
    actor_uses_min_q: bool = (
        True  # actor maximises min(Q1, Q2) (paper) instead of Q1 (TD3/OmniSafe)
    )
    cost_limit: float = 0.0  # d: allowed mean episode cost (violating steps per episode)
    lambda_init: float = 0.001  # initial Lagrange multiplier
    lambda_lr: float = 5e-7  # learning rate of the multiplier's optimiser
    lambda_optimizer: str = "adam"  # optimiser of the multiplier: adam | sgd
    lambda_max: float | None = None  # upper clamp of the multiplier; None: unbounded
    lambda_warmup_steps: int = 0  # env steps before the multiplier starts to move
    cost_window: int = 10  # J_C is the mean cost of this many most recent finished episodes
    steps_per_epoch: int = 1000  # env steps per metrics row (an epoch)
    total_steps: int = 1_000_000  # default training length of one run (CLI default for --steps)
    torch_threads: int = 0  # torch intra-op threads; 0: min(2, number of CPUs)
    max_grad_norm: float | None = None  # clip gradient norms of all networks; None: no clipping
    extra: dict[str, Any] = field(default_factory=dict)  # free notes kept with the config

    def __post_init__(self) -> None:
        self.hidden_sizes = tuple(int(h) for h in self.hidden_sizes)
        self.validate()

    def validate(self) -> None:
        """Raise ConfigError naming the first field with a bad value."""
        if not self.hidden_sizes or any(h <= 0 for h in self.hidden_sizes):
            raise ConfigError(f"hidden_sizes must be positive widths, got {self.hidden_sizes}")
        if self.activation not in ACTIVATIONS:
            raise ConfigError(f"activation must be one of {ACTIVATIONS}, got {self.activation!r}")
        if self.lambda_optimizer not in ("adam", "sgd"):
            raise ConfigError(
                f"lambda_optimizer must be adam or sgd, got {self.lambda_optimizer!r}"
            )
        positive = (
            "actor_lr",
            "critic_lr",
            "batch_size",
            "buffer_size",
            "update_every",
            "policy_delay",
            "steps_per_epoch",
            "total_steps",
            "cost_window",
        )
        for name in positive:
            if not getattr(self, name) > 0:
                raise ConfigError(f"{name} must be > 0, got {getattr(self, name)}")
        nonneg = (
            "start_steps",
            "learning_starts",
            "exploration_noise",
            "policy_noise",
            "noise_clip",
            "cost_limit",
            "lambda_init",
            "lambda_lr",
            "lambda_warmup_steps",
            "torch_threads",
        )
        for name in nonneg:
            if not getattr(self, name) >= 0:
                raise ConfigError(f"{name} must be >= 0, got {getattr(self, name)}")
        for name in ("gamma", "polyak"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ConfigError(f"{name} must be in [0, 1], got {getattr(self, name)}")
        if self.cost_gamma is not None and not 0.0 <= self.cost_gamma <= 1.0:
            raise ConfigError(f"cost_gamma must be in [0, 1] or None, got {self.cost_gamma}")
        if self.lambda_max is not None and self.lambda_max < self.lambda_init:
            raise ConfigError(f"lambda_max ({self.lambda_max}) is below lambda_init")

    @property
    def effective_cost_gamma(self) -> float:
        """The cost critic's discount."""
        return self.gamma if self.cost_gamma is None else self.cost_gamma

    @property
    def threads(self) -> int:
        """The number of torch threads a run uses."""
        return self.torch_threads or min(2, os.cpu_count() or 1)

    def replace(self, **changes: Any) -> TD3Config:
        """A copy with some fields changed; unknown field names raise ConfigError."""
        names = {f.name for f in dataclasses.fields(self)}
        unknown = sorted(set(changes) - names)
        if unknown:
            raise ConfigError(f"unknown TD3Config field(s): {', '.join(unknown)}")
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-friendly dict."""
        d = dataclasses.asdict(self)
        d["hidden_sizes"] = list(self.hidden_sizes)
        return d

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TD3Config:
        """Inverse of to_dict; unknown keys raise ConfigError naming them."""
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - names)
        if unknown:
            raise ConfigError(f"unknown TD3Config field(s): {', '.join(unknown)}")
        return cls(**data)


# The paper's Table "Training Hyper-parameters"; its total steps and steps per epoch are per case.
_PAPER_STEPS = {  # case name -> (total steps, steps per epoch)
    "circle": (1_000_000, 500),
    "goal": (1_500_000, 1000),
    "halfcheetah_velocity": (1_000_000, 1000),
}

# Quick CPU runs: large enough that plain TD3 breaks the true constraint (MEASUREMENTS.md).
_QUICK_STEPS = {
    # measured (128x128): at 30k steps plain TD3 is outside the true band 346 of 500 steps
    "circle": (40_000, 500),
    "goal": (60_000, 1000),
    # measured (128x128): plain TD3 first breaks v_x <= 3.2096 at ~15k steps, 100-160 of 1000
    # steps per episode from ~23k on
    "halfcheetah_velocity": (40_000, 1000),
}
# Hidden sizes of the quick preset where 128x128 is not the best choice. Measured on half cheetah
# (G(not(v_x > 3.0)), lambda lr 0.02, 20 deterministic rollouts scored by the true limit): 64x64
# is 1.4x faster and at 40k steps 100% safe with return 938, where 128x128 is 100% safe with 150.
_QUICK_HIDDEN = {"halfcheetah_velocity": (64, 64)}
# Multiplier learning rate of the quick preset. With cost limit 0 the multiplier only grows: on
# half cheetah 2e-3 reached ~90 after 55k steps while the policy still broke the limit, 2e-2 made
# it safe by 40k. On circle 2e-2 drove it past 500 within 40k steps and the point stopped moving
# (return ~0: trivially safe), while 2e-3 keeps it moving (docs/rl.md learning check).
_QUICK_LAMBDA_LR = {"halfcheetah_velocity": 2e-2}


def _case_name(case: Any) -> str | None:
    if case is None:
        return None
    return case if isinstance(case, str) else getattr(case, "name", None)


def _case_steps(case: Any, table: dict[str, tuple[int, int]], default: tuple[int, int]):
    name = _case_name(case)
    if name in table:
        return table[name]
    if case is not None and not isinstance(case, str):
        total = getattr(case, "total_steps", None)
        spe = getattr(case, "steps_per_epoch", None)
        if total and spe:
            return int(total), int(spe)
    return default


def paper_config(case: Any = None) -> TD3Config:
    """The paper's table; OmniSafe 0.5.0 TD3Lag defaults where the paper says nothing."""
    total, spe = _case_steps(case, _PAPER_STEPS, (1_000_000, 1000))
    return TD3Config(
        # from the paper's table
        actor_lr=5e-6,
        critic_lr=1e-3,
        gamma=0.9,
        batch_size=256,
        policy_delay=2,
        exploration_noise=0.1,
        policy_noise=0.2,
        noise_clip=0.5,
        activation="relu",
        cost_limit=0.0,
        lambda_lr=5e-7,
        lambda_optimizer="adam",
        total_steps=total,
        steps_per_epoch=spe,
        actor_uses_min_q=True,  # the paper's text: Q^V is the minimum of the two critics
        # OmniSafe 0.5.0 TD3Lag defaults (the paper is silent on these)
        hidden_sizes=(256, 256),
        buffer_size=1_000_000,
        polyak=0.005,
        start_steps=25_000,
        learning_starts=25_000,
        update_every=1,
        lambda_init=0.0,  # OmniSafe's value for the Point/Car envs, whose lrs the paper's table matches
        lambda_warmup_steps=100 * spe,  # OmniSafe: warmup_epochs 100 (counted in the case's epochs)
        cost_window=10,  # OmniSafe: logger window_lens 10
        cost_gamma=None,  # OmniSafe: the cost critic uses the same gamma
        max_grad_norm=40.0,
    )


def quick_config(case: Any = None) -> TD3Config:
    """Small CPU runs (minutes) that still learn a policy that meets or breaks the limit."""
    total, spe = _case_steps(case, _QUICK_STEPS, (50_000, 1000))
    return TD3Config(
        # about half the update time of 256x256 on one CPU thread
        hidden_sizes=_QUICK_HIDDEN.get(_case_name(case), (128, 128)),
        torch_threads=1,  # as fast as 2 at this size, and no oversubscription beside other jobs
        actor_lr=3e-4,
        critic_lr=1e-3,
        gamma=0.99,
        batch_size=256,
        buffer_size=200_000,
        start_steps=5_000,
        learning_starts=5_000,
        policy_delay=2,
        exploration_noise=0.1,
        policy_noise=0.2,
        noise_clip=0.5,
        cost_limit=0.0,
        lambda_init=0.001,
        lambda_lr=_QUICK_LAMBDA_LR.get(_case_name(case), 2e-3),
        lambda_optimizer="adam",
        lambda_warmup_steps=0,
        cost_window=5,
        total_steps=total,
        steps_per_epoch=spe,
    )


PRESETS = {"paper": paper_config, "quick": quick_config}


def preset(name: str, case: Any = None) -> TD3Config:
    """The named preset ('paper' or 'quick') sized for the given case (name or Case)."""
    if name not in PRESETS:
        raise ConfigError(f"preset must be one of {sorted(PRESETS)}, got {name!r}")
    return PRESETS[name](case)
