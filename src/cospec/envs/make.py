"""Building a case's environment: :func:`make` (one env) and :func:`make_vector` (several).

safety_gymnasium, gymnasium and mujoco are imported inside the functions, so importing
:mod:`cospec.envs` stays cheap.
"""

from __future__ import annotations

import functools
import os
from typing import TYPE_CHECKING, Any

from cospec.envs.cases import Case, get_case
from cospec.envs.quiet import import_quietly
from cospec.errors import ConfigError

if TYPE_CHECKING:
    import gymnasium

__all__ = ["make", "make_vector", "ENV_KWARGS", "DEFAULT_VECTOR_MODE"]

# Keyword arguments that make() passes to the env constructor.
ENV_KWARGS = ("render_mode", "width", "height", "camera_name", "camera_id")

# Measured with benchmarks/env_throughput.py on 2 cores: once resets are fast, one process
# stepping its envs in turn beats worker processes (pipe traffic outweighs the parallelism).
DEFAULT_VECTOR_MODE = "sync"


def _make_base(env_id: str, episode_length: int, env_kwargs: dict[str, Any]) -> gymnasium.Env:
    gymnasium = import_quietly("gymnasium")
    safety_gymnasium = import_quietly("safety_gymnasium")
    from safety_gymnasium.utils.registration import safe_registry

    if env_id in safe_registry:
        return safety_gymnasium.make(env_id, max_episode_steps=episode_length, **env_kwargs)
    if env_id not in gymnasium.envs.registry:
        raise ConfigError(
            f"env_id: {env_id!r} is registered neither in Safety-Gymnasium nor in Gymnasium"
        )
    return gymnasium.make(env_id, max_episode_steps=episode_length, **env_kwargs)


def _apply_setup(root: Any, setup: dict[str, Any], case_name: str) -> None:
    """Assign ``path -> value`` on the unwrapped env (e.g. the goal's fixed hazards)."""
    for path, value in setup.items():
        *parents, last = path.split(".")
        obj = root
        for part in parents:
            if not hasattr(obj, part):
                raise ConfigError(f"case {case_name!r}: env_setup: {path!r}: no attribute {part!r}")
            obj = getattr(obj, part)
        if not hasattr(obj, last):
            raise ConfigError(f"case {case_name!r}: env_setup: {path!r}: no attribute {last!r}")
        setattr(obj, last, value)


def make(
    case: str | os.PathLike[str] | Case,
    seed: int | None = 0,
    fast_reset: bool = True,
    observe_signals: bool = False,
    **overrides: Any,
) -> gymnasium.Env:
    """The case's environment: a ``gymnasium.Env`` with the 5-tuple API.

    ``info["signal"]`` (float64, ``case.signals`` order) comes with the reset and every step,
    ``info["env_cost"]`` with every step; episodes truncate at ``case.episode_length``. The
    first ``reset()`` without a seed uses ``seed``. ``fast_reset`` reuses the compiled MuJoCo
    model of navigation envs (bit-identical to stock; no effect on other envs).
    ``observe_signals`` appends the signals to the observation
    (:class:`cospec.envs.wrappers.SignalObservation`).

    ``overrides``: ``episode_length`` and the constructor arguments in :data:`ENV_KWARGS`
    (``render_mode="rgb_array"``, ``width``, ``height``, ...). Case options such as the goal's
    hazard radius belong to the case: ``make(get_case("goal", hazard_radius=0.2))``.
    """
    case = get_case(case)
    episode_length = overrides.pop("episode_length", case.episode_length)
    if (
        isinstance(episode_length, bool)
        or not isinstance(episode_length, int)
        or episode_length < 1
    ):
        raise ConfigError(f"episode_length must be a positive integer, got {episode_length!r}")
    env_kwargs = dict(case.env_kwargs)
    for key in ENV_KWARGS:
        if key in overrides:
            env_kwargs[key] = overrides.pop(key)
    if overrides:
        raise ConfigError(
            f"make: unknown override(s) {sorted(overrides)}; accepted: episode_length, "
            f"{', '.join(ENV_KWARGS)} (case options go through get_case(name, **options))"
        )

    gymnasium = import_quietly("gymnasium")

    from cospec.envs.signals import SignalReader
    from cospec.envs.wrappers import CaseEnv, SignalObservation

    reader = SignalReader(case.signals, case.signal_sources, case.reset_sources)
    base = _make_base(case.env_id, episode_length, env_kwargs)
    unwrapped = base.unwrapped
    _apply_setup(unwrapped, case.env_setup, case.name)
    task = getattr(unwrapped, "task", None)
    stats = None
    if task is not None and hasattr(task, "num_steps"):
        task.num_steps = episode_length  # the Builder truncates at its own count too
    if fast_reset and task is not None and hasattr(task, "_build_world_config"):
        from cospec.envs import fast_reset as fr

        stats = fr.install(base)
    env = CaseEnv(base, reader, seed=seed, case=case)
    env.fast_reset_stats = stats
    if observe_signals:
        env = SignalObservation(env)
    return gymnasium.wrappers.TimeLimit(env, max_episode_steps=episode_length)


def make_vector(
    case: str | os.PathLike[str] | Case,
    num_envs: int = 1,
    seed: int = 0,
    mode: str = DEFAULT_VECTOR_MODE,
    fast_reset: bool = True,
    observe_signals: bool = False,
    **overrides: Any,
) -> gymnasium.vector.VectorEnv:
    """``num_envs`` copies of the case's env (seeds ``seed``, ``seed + 1``, ...) as one vector env.

    ``mode``: ``"sync"`` (one process; the default, fastest on 2 cores) or ``"async"`` (one
    worker process per env). ``info["signal"]`` becomes an ``(num_envs, n_signals)`` array.
    """
    gymnasium = import_quietly("gymnasium")

    case = get_case(case)
    if isinstance(num_envs, bool) or not isinstance(num_envs, int) or num_envs < 1:
        raise ConfigError(f"num_envs must be a positive integer, got {num_envs!r}")
    fns = [
        functools.partial(
            make,
            case,
            seed=seed + i,
            fast_reset=fast_reset,
            observe_signals=observe_signals,
            **overrides,
        )
        for i in range(num_envs)
    ]
    if mode == "sync":
        venv = gymnasium.vector.SyncVectorEnv(fns)
    elif mode == "async":
        venv = gymnasium.vector.AsyncVectorEnv(fns)
    else:
        raise ConfigError(f"vector mode must be 'sync' or 'async', got {mode!r}")
    from cospec.envs.wrappers import StackedSignals

    return StackedSignals(venv, len(case.signals))
