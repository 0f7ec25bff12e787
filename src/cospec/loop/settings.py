"""Settings of one concurrent-learning run (the outer loop), and the named presets."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

from cospec.envs.case import FIT_METHODS, PRESET_NAMES
from cospec.errors import ConfigError

PRESETS = PRESET_NAMES
# Env steps of iteration 1 and of each later (warm-started) iteration, where the case says
# nothing (Case.presets[preset]["loop"]); paper: the case's total_steps for both.
DEFAULT_STEPS = {"quick": (50_000, 20_000), "standard": (150_000, 50_000)}


@dataclass
class LoopSettings:
    """Everything that shapes one run of Algorithm 1; one line of documentation per field."""

    case: str  # case name (circle, goal, halfcheetah_velocity) or a path to a case YAML file
    preset: str = "quick"  # rl and loop preset: quick (CPU minutes) | standard (CPU budgets
    # sized to learn each task, <= ~45 min per training; the circle does not yet) | paper (the paper's table)
    seed: int = 0  # seed of initial data, fits, training and rollouts
    labeler: str = "oracle"  # who labels rollouts: oracle | terminal | folder | web
    max_iterations: int = 8  # stop after this many outer iterations even if alpha < delta
    warm_start: bool = True  # keep networks and relabelled replay buffer across iterations
    baselines: bool = True  # also train baseline 1 (TD3) and baseline 2 (TD3Lag, true STL)
    first_steps: int = 50_000  # env steps of iteration 1 (of every iteration without warm start)
    later_steps: int = 20_000  # env steps of iterations 2, 3, ... with warm start
    baseline_steps: int | None = (
        None  # env steps of each baseline; None: as many as ours' final policy
    )
    checkpoint_every: int = 10_000  # env steps between training checkpoints (what a crash can cost)
    rollouts: int = 50  # n_R: rollouts labelled per iteration
    delta: float = 0.9  # stop once the safe fraction alpha of the rollouts reaches this
    n_initial_safe: int = 10  # safe traces in the initial data set
    n_initial_unsafe: int = 10  # unsafe traces in the initial data set
    initial_traces: str | None = None  # a labelled TraceSet (.npz) to start from instead
    fit_budget: int = 100  # objective evaluations of each upper-level fit
    fit_n_init: int = 50  # of which initial Sobol points
    fit_method: str = "bo"  # upper-level optimiser: bo (the paper's GP + EI) | bo_blocks | random
    eval_episodes: int = 50  # final rollouts per method for return, cost and safe fraction
    animate_every: int = 0  # >0: render every n-th step of each rollout into a GIF for labellers
    rl_overrides: dict[str, Any] = field(default_factory=dict)  # TD3Config fields to change

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        """Raise ConfigError naming the first bad field."""
        if self.preset not in PRESETS:
            raise ConfigError(f"preset must be one of {', '.join(PRESETS)}, got {self.preset!r}")
        for name in ("max_iterations", "first_steps", "rollouts", "fit_budget", "fit_n_init",
                     "eval_episodes"):  # fmt: skip
            value = getattr(self, name)
            if not isinstance(value, int) or value < 1:
                raise ConfigError(f"{name} must be a positive integer, got {value!r}")
        if not isinstance(self.animate_every, int) or self.animate_every < 0:
            raise ConfigError(
                f"animate_every must be a non-negative integer, got {self.animate_every!r}"
            )
        if not isinstance(self.later_steps, int) or self.later_steps < 0:
            raise ConfigError(
                f"later_steps must be a non-negative integer, got {self.later_steps!r}"
            )
        if self.baseline_steps is not None and (
            not isinstance(self.baseline_steps, int) or self.baseline_steps < 1
        ):
            raise ConfigError(
                f"baseline_steps must be a positive integer or None, got {self.baseline_steps!r}"
            )
        if not isinstance(self.checkpoint_every, int) or self.checkpoint_every < 1:
            raise ConfigError(
                f"checkpoint_every must be a positive integer, got {self.checkpoint_every!r}"
            )
        if not 0.0 < self.delta <= 1.0:
            raise ConfigError(f"delta must be in (0, 1], got {self.delta!r}")
        if self.fit_method not in FIT_METHODS:
            raise ConfigError(
                f"fit_method must be one of {', '.join(FIT_METHODS)}, got {self.fit_method!r}"
            )
        if self.fit_n_init > self.fit_budget:
            raise ConfigError(
                f"fit_n_init ({self.fit_n_init}) must not exceed fit_budget ({self.fit_budget})"
            )
        for name in ("n_initial_safe", "n_initial_unsafe"):
            if not isinstance(getattr(self, name), int) or getattr(self, name) < 0:
                raise ConfigError(f"{name} must be a non-negative integer")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def rl_config(self) -> Any:
        """The TD3Config this run trains with: the case's preset with ``rl_overrides``."""
        from cospec.rl import preset

        cfg = preset(self.preset, self.case)
        if self.rl_overrides:
            try:
                cfg = dataclasses.replace(cfg, **self.rl_overrides)
            except TypeError as exc:
                raise ConfigError(f"rl_overrides: {exc}") from None
        return cfg

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> LoopSettings:
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ConfigError(f"unknown run setting(s): {', '.join(unknown)}")
        return cls(**data)


def settings_for(case: Any, preset: str = "quick", **overrides: Any) -> LoopSettings:
    """Settings of ``case`` under a preset; ``overrides`` (None values ignored) win.

    The case's own values for the preset (``Case.presets[preset]["loop"]``) come between the
    preset's generic values and ``overrides``.
    """
    if preset not in PRESETS:
        raise ConfigError(f"preset must be one of {', '.join(PRESETS)}, got {preset!r}")
    if preset == "paper":
        first = later = int(case.total_steps)
    else:
        first, later = DEFAULT_STEPS[preset]
    base: dict[str, Any] = {
        "case": overrides.pop("case_ref", None) or case.name,
        "preset": preset,
        "first_steps": first,
        "later_steps": later,
        "rollouts": int(case.rollouts_per_iteration),
        "delta": float(case.delta),
        "fit_budget": int(case.fit_budget),
        "fit_n_init": int(case.fit_n_init),
        "fit_method": case.fit_method,
        "max_iterations": 20 if preset == "paper" else 8,
        "eval_episodes": int(case.rollouts_per_iteration),
    }
    own = case.preset_settings(preset, "loop")
    known = {f.name for f in dataclasses.fields(LoopSettings)}
    unknown = sorted(set(own) - known)
    if unknown:
        raise ConfigError(
            f"case {case.name!r}: presets.{preset}.loop: unknown run setting(s) {unknown}"
        )
    base.update(own)
    base.update({k: v for k, v in overrides.items() if v is not None})
    return LoopSettings(**base)
