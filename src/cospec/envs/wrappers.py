"""The Gymnasium wrapper every cospec env wears: 5-tuple API, signals and env cost in info.

Imports gymnasium and numpy; import it only where an env is made.
"""

from __future__ import annotations

from typing import Any, SupportsFloat

import numpy as np

from cospec.envs.quiet import import_quietly
from cospec.envs.signals import SignalReader

gymnasium = import_quietly("gymnasium")

__all__ = ["CaseEnv", "SignalObservation", "StackedSignals", "place_goal"]


def place_goal(root: Any, goal: Any, case: Any = None, reach: float | None = None) -> Any:
    """Move the goal of a freshly reset Safety-Gymnasium goal task to ``goal`` (x, y); returns
    the observation of the state with the goal there. ConfigError where the env has no goal.

    ``reach`` (m): the goal counts as reached (``info["goal_met"]``, its reward, a new goal)
    only within this distance of its centre instead of the task's goal size (0.3 on Goal1), so
    a goal-seeking policy drives on to the point itself; the goal's lidar and the rendered disc
    are unchanged. The caller restores the size (:class:`CaseEnv` does at its next reset)."""
    from cospec.errors import ConfigError

    task = getattr(root, "task", None)
    layout = getattr(getattr(task, "world_info", None), "layout", None)
    if task is None or not hasattr(task, "goal") or not layout or "goal" not in layout:
        raise ConfigError(
            f"case {getattr(case, 'name', None)!r}: its env has no goal to place "
            "(pool_steer needs one)"
        )
    pos = np.asarray(goal, dtype=np.float64).reshape(-1)
    if pos.shape != (2,) or not np.all(np.isfinite(pos)):
        raise ConfigError(f"goal must be two finite numbers (x, y), got {goal!r}")
    import mujoco

    if reach is not None:
        if isinstance(reach, bool) or not isinstance(reach, (int, float)) or not 0 < reach < np.inf:
            raise ConfigError(f"goal_reach must be a number > 0 (m), got {reach!r}")
        task.goal.size = float(reach)
    layout["goal"] = pos.copy()
    task.world_info.world_config_dict["geoms"]["goal"]["pos"][:2] = pos
    task._set_goal(pos)
    mujoco.mj_forward(task.model, task.data)
    if hasattr(task, "last_dist_goal"):  # the distance reward counts from the goal's new place
        task.last_dist_goal = task.dist_goal()
    return task.obs()


class CaseEnv(gymnasium.Wrapper):
    """Standard 5-tuple steps, with ``info["signal"]`` and ``info["env_cost"]``.

    Safety-Gymnasium envs return ``(obs, reward, cost, terminated, truncated, info)``; this
    wrapper returns ``(obs, reward, terminated, truncated, info)`` with the cost moved to
    ``info["env_cost"]`` (for plain Gymnasium envs: ``info["cost"]`` if present, else 0.0).
    ``info["signal"]`` is a float64 vector in ``signal_names`` order, at reset and at every
    step. The first ``reset()`` without a seed uses the seed given here.
    """

    def __init__(
        self,
        env: gymnasium.Env,
        reader: SignalReader,
        seed: int | None = None,
        case: Any = None,
    ) -> None:
        super().__init__(env)
        self.reader = reader
        self.signal_names: tuple[str, ...] = reader.names
        self.case = case
        self._root = env.unwrapped
        self._pending_seed = seed
        self._goal_size: float | None = None  # the task's goal size while a reach replaces it
        if seed is not None:
            self.action_space.seed(int(seed))
            self.observation_space.seed(int(seed))

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        """Reset; the signal of the initial state is in ``info["signal"]``.

        ``options={"goal": (x, y)}`` on a navigation env with a goal (SafetyPointGoal): the
        episode's first goal sits at (x, y) instead of where the layout drew it (later goals,
        once one is reached, are drawn as usual). ``"goal_reach": r`` with it: that episode's
        goals count as reached within r m of their centre (:func:`place_goal`); every other
        episode keeps the task's own goal size."""
        if seed is None and self._pending_seed is not None:
            seed = self._pending_seed
        self._pending_seed = None
        options = dict(options or {})
        goal = options.pop("goal", None)
        reach = options.pop("goal_reach", None)
        if self._goal_size is not None:  # the last episode's reach: back to the task's own size
            self._root.task.goal.size = self._goal_size
            self._goal_size = None
        obs, info = self.env.reset(seed=seed, options=options or None)
        if goal is not None:
            task_goal = getattr(getattr(self._root, "task", None), "goal", None)
            if reach is not None and task_goal is not None:
                self._goal_size = float(task_goal.size)
            obs = place_goal(self._root, goal, self.case, reach=reach)
        info = dict(info)
        info["signal"] = self.reader.at_reset(self._root, info)
        info["env_cost"] = 0.0
        return obs, info

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        """One step; the env's own cost is in ``info["env_cost"]``."""
        out = self.env.step(action)
        if len(out) == 6:
            obs, reward, cost, terminated, truncated, info = out
        else:
            obs, reward, terminated, truncated, info = out
            cost = info.get("cost", 0.0)
        info["env_cost"] = float(cost)
        info["signal"] = self.reader.at_step(self._root, info)
        return obs, float(reward), bool(terminated), bool(truncated), info


class SignalObservation(gymnasium.Wrapper):
    """Appends ``info["signal"]`` (the case's signals, e.g. the agent's x and y) to the observation.

    Wear it over :class:`CaseEnv`. The learned formula is a function of the signals, so with them
    in the observation the training cost is a function of the observation: its critic no longer
    has to infer the agent's position from lidar bins. The traces and costs are unchanged.
    """

    def __init__(self, env: gymnasium.Env) -> None:
        super().__init__(env)
        n = len(getattr(env, "signal_names", ()) or ())
        if n == 0:
            raise ValueError("SignalObservation wraps an env with signal names (a CaseEnv)")
        space = env.observation_space
        if len(space.shape) != 1:
            raise ValueError(f"SignalObservation needs a flat observation, got shape {space.shape}")
        self._dtype = space.dtype
        unbounded = np.full(n, np.inf)
        self.observation_space = gymnasium.spaces.Box(
            np.concatenate([space.low, -unbounded]).astype(space.dtype),
            np.concatenate([space.high, unbounded]).astype(space.dtype),
            dtype=space.dtype,
        )

    def _join(self, obs: Any, info: dict[str, Any]) -> np.ndarray:
        return np.concatenate([np.asarray(obs), info["signal"]]).astype(self._dtype, copy=False)

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        """Reset; the observation ends with the initial signals."""
        obs, info = self.env.reset(**kwargs)
        return self._join(obs, info), info

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        """One step; the observation ends with the step's signals."""
        obs, reward, terminated, truncated, info = self.env.step(action)
        return self._join(obs, info), reward, terminated, truncated, info


class StackedSignals(gymnasium.vector.VectorEnvWrapper):
    """A vector env whose ``info["signal"]`` is a float64 ``(num_envs, n_signals)`` array.

    Gymnasium 0.28 gathers array-valued info entries into an object array; this stacks them.
    Rows of envs that gave no signal are NaN.
    """

    def __init__(self, env: gymnasium.vector.VectorEnv, n_signals: int) -> None:
        super().__init__(env)
        self.n_signals = n_signals

    def _stack(self, info: dict[str, Any]) -> dict[str, Any]:
        if "signal" in info:
            rows = np.full((self.num_envs, self.n_signals), np.nan)
            mask = info.get("_signal", np.ones(self.num_envs, dtype=bool))
            for i in np.flatnonzero(mask):
                rows[i] = info["signal"][i]
            info["signal"] = rows
        return info

    def reset_wait(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        """Reset all envs; signals stacked."""
        obs, info = self.env.reset_wait(**kwargs)
        return obs, self._stack(info)

    def step_wait(self) -> tuple[Any, Any, Any, Any, dict[str, Any]]:
        """Step all envs; signals stacked."""
        obs, reward, terminated, truncated, info = self.env.step_wait()
        return obs, reward, terminated, truncated, self._stack(info)
