"""The training loop: collect steps, compute STL costs, update the agent, log, checkpoint."""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from cospec.errors import ConfigError
from cospec.fileio import write_json
from cospec.rl.config import TD3Config
from cospec.rl.costs import formula_costs
from cospec.rl.metrics import MetricsWriter
from cospec.rl.td3 import Agent, TrainingDivergedError

CHECKPOINT_NAME = "checkpoint.pt"


def _is_env(obj: Any) -> bool:
    return hasattr(obj, "step") and hasattr(obj, "reset") and hasattr(obj, "action_space")


def env_signals(env: Any) -> tuple[str, ...] | None:
    """Signal names an environment advertises (`signal_names`, `signals` or its case's), if any."""
    layer = env
    while layer is not None:
        attrs = vars(layer) if hasattr(layer, "__dict__") else {}
        for name in ("signal_names", "signals"):
            names = attrs.get(name, getattr(type(layer), name, None))
            if isinstance(names, (tuple, list)) and names:
                return tuple(names)
        case = attrs.get("case")
        if case is not None and getattr(case, "signals", None):
            return tuple(case.signals)
        layer = attrs.get("env")
    return None


def make_env(case_or_env: Any, seed: int = 0, **overrides: Any) -> tuple[Any, Any]:
    """(env, case or None) for a case name, a Case, or a ready gymnasium env."""
    if _is_env(case_or_env):
        return case_or_env, None
    from cospec.envs import get_case, make

    case = get_case(case_or_env)
    return make(case, seed=seed, **overrides), case


def case_ref(case_or_env: Any, case: Any) -> str | None:
    """How an agent names its case so it can rebuild the env: the name, or a YAML file's path."""
    if case is None:
        return None
    if isinstance(case_or_env, (str, os.PathLike)) and str(case_or_env).endswith((".yaml", ".yml")):
        return os.path.abspath(os.fspath(case_or_env))
    return case.name


def new_agent(
    env: Any,
    case: Any,
    formula: Any,
    config: TD3Config,
    seed: int,
    algo: str | None = None,
    ref: str | None = None,
) -> Agent:
    """A fresh agent sized for `env` (td3 when formula is None unless algo says otherwise).

    ``ref``: how the agent names its case (default the case's name; a YAML path for custom cases).
    """
    algo = algo or ("td3" if formula is None else "td3lag")
    if case is not None:
        signals = tuple(case.signals)
    else:
        signals = env_signals(env)
        if signals is None:
            _, info = env.reset(seed=seed)
            signals = tuple(f"s{i}" for i in range(len(info["signal"])))
    obs_space, act_space = env.observation_space, env.action_space
    return Agent(
        int(np.prod(obs_space.shape)),
        int(np.prod(act_space.shape)),
        act_space.low,
        act_space.high,
        signals,
        config,
        algo=algo,
        formula=formula,
        seed=seed,
        case=ref or (None if case is None else case.name),
    )


def _signal(info: dict[str, Any]) -> np.ndarray:
    if "signal" not in info:
        raise ValueError("the environment's info has no 'signal'; make it with cospec.envs.make")
    return np.asarray(info["signal"], dtype=np.float64)


def _begin_episode(agent: Agent, env: Any) -> None:
    ep_seed = int(agent.rng.integers(0, 2**31 - 1))
    obs, _ = env.reset(seed=ep_seed)
    agent.episode = {
        "seed": ep_seed,
        "start": agent.buffer.added,
        "length": 0,
        "return": 0.0,
        "cost": 0.0,
        "env_cost": 0.0,
        "actions": [],
    }
    agent._obs = np.asarray(obs, dtype=np.float32)


def _attach(agent: Agent, env: Any) -> None:
    """Make `env` the agent's training env, rebuilding the episode in progress by replay."""
    if agent._env is env and agent._obs is not None:
        return
    agent._env = env
    ep = agent.episode
    if ep is None:
        _begin_episode(agent, env)
        return
    obs, _ = env.reset(seed=ep["seed"])  # every episode starts from its own seed: replayable
    for action in ep["actions"]:
        obs, *_ = env.step(np.asarray(action, dtype=np.float32))
    agent._obs = np.asarray(obs, dtype=np.float32)


def _episode_true_cost(agent: Agent, ep: dict[str, Any], true_formula: Any) -> float:
    if true_formula is None:
        return float("nan")
    slots = agent.buffer.slots(ep["start"], ep["length"])
    if slots is None or ep.get("no_buffer"):
        return float("nan")
    return float(formula_costs(true_formula, agent.buffer.signal[slots]).sum())


def _stats(agent: Agent) -> dict[str, Any]:
    if not agent.epoch_stats:
        agent.epoch_stats = {
            "episodes": {k: [] for k in ("return", "length", "cost", "true_cost", "env_cost")},
            "loss_sum": {},
            "loss_n": {},
            "steps": 0,
        }
    return agent.epoch_stats


def _epoch_row(agent: Agent, wall: float, rate: float) -> dict[str, Any]:
    st = _stats(agent)
    eps = st["episodes"]

    def mean(xs: list[float]) -> Any:
        xs = [x for x in xs if x == x]
        return round(float(np.mean(xs)), 6) if xs else ""

    row = {
        "epoch": agent.total_steps // agent.config.steps_per_epoch,
        "env_steps": agent.total_steps,
        "episodes": agent.n_episodes,
        "return": mean(eps["return"]),
        "length": mean(eps["length"]),
        "cost": mean(eps["cost"]),
        "true_cost": mean(eps["true_cost"]),
        "env_cost": mean(eps["env_cost"]),
        "lambda": round(agent.lam, 8),
        "jc": "" if agent.mean_recent_cost() is None else round(agent.mean_recent_cost(), 6),
        "steps_per_s": round(rate, 2),
        "wall_s": round(wall, 2),
    }
    for key, total in st["loss_sum"].items():
        row[key] = round(total / max(st["loss_n"][key], 1), 6)
    agent.epoch_stats = {}
    return row


def train(
    case_or_env: Any,
    formula: Any,
    steps: int,
    config: TD3Config | None = None,
    *,
    agent: Agent | None = None,
    seed: int = 0,
    out_dir: str | Path | None = None,
    true_formula: Any = None,
    progress: bool = True,
    checkpoint_every: int | None = None,
) -> Agent:
    """Train for `steps` environment steps and return the agent.

    formula None trains plain TD3 (baseline 1), otherwise TD3-Lagrangian with the cost
    [pointwise robustness of formula < 0]. With `agent` given, training continues from it (warm
    start; a new formula relabels its buffer). `true_formula` is only logged. With `out_dir`,
    writes metrics.csv, TensorBoard events and checkpoint.pt there.
    """
    if not isinstance(steps, (int, np.integer)) or steps < 0:
        raise ConfigError(f"steps must be a non-negative integer, got {steps!r}")
    if checkpoint_every is not None and checkpoint_every <= 0:
        raise ConfigError(f"checkpoint_every must be > 0, got {checkpoint_every}")
    if agent is None and config is None:
        raise ConfigError("config is required when no agent is given")
    seed = int(seed)
    if (
        agent is not None
        and agent._env is not None
        and agent._env_source == _source_key(case_or_env)
    ):
        env, case = agent._env, None
    else:
        env, case = make_env(case_or_env, seed=seed if agent is None else agent.seed)
    if agent is None:
        agent = new_agent(env, case, formula, config, seed, ref=case_ref(case_or_env, case))
    else:
        if config is not None and config is not agent.config:
            agent.apply_config(config)
        if formula is None and agent.lagrangian and agent.formula is not None:
            raise ConfigError(
                "formula is None (plain TD3) but the agent is td3lag; pass its formula"
            )
        if formula is not None and (
            agent.formula is None or str(agent._parse(formula)) != str(agent.formula)
        ):
            agent.set_formula(formula)
    agent._env_source = _source_key(case_or_env)
    true_formula = agent._parse(true_formula)
    cfg = agent.config
    torch.set_num_threads(cfg.threads)

    out = Path(out_dir) if out_dir is not None else None
    ckpt = out / CHECKPOINT_NAME if out is not None else None
    writer = MetricsWriter(out)
    if out is not None:
        write_json(
            out / "train_config.json",
            {
                "algo": agent.algo,
                "config": cfg.to_dict(),
                "case": agent.case,
                "formula": None if agent.formula is None else str(agent.formula),
                "true_formula": None if true_formula is None else str(true_formula),
                "seed": agent.seed,
            },
        )
    saved_any = False
    _attach(agent, env)

    from tqdm.auto import tqdm

    bar = tqdm(
        total=int(steps),
        disable=not progress,
        unit="step",
        dynamic_ncols=True,
        desc=f"{agent.algo} {agent.case or ''}".strip(),
    )
    t0 = time.perf_counter()
    t_epoch, steps_epoch = t0, 0
    try:
        for i in range(int(steps)):
            _one_step(agent, env, true_formula)
            steps_epoch += 1
            if agent.total_steps % cfg.steps_per_epoch == 0 or i == steps - 1:
                now = time.perf_counter()
                row = _epoch_row(agent, now - t0, steps_epoch / max(now - t_epoch, 1e-9))
                writer.write(row)
                t_epoch, steps_epoch = now, 0
                bar.set_postfix(
                    ret=row["return"], cost=row["cost"], lam=f"{agent.lam:.3g}", refresh=False
                )
            if ckpt is not None and checkpoint_every and (i + 1) % checkpoint_every == 0:
                agent.save(ckpt)
                saved_any = True
            if (i + 1) % 100 == 0 or i == steps - 1:
                bar.update((i + 1) - bar.n)
    except TrainingDivergedError as exc:
        where = (
            f"last good checkpoint kept at {ckpt}"
            if saved_any or (ckpt and ckpt.is_file())
            else "no checkpoint was written"
        )
        raise TrainingDivergedError(f"training diverged: {exc}; {where}") from exc
    finally:
        bar.close()
        writer.close()
    if ckpt is not None:
        agent.save(ckpt)
    return agent


def _source_key(case_or_env: Any) -> Any:
    if _is_env(case_or_env):
        return id(case_or_env)
    return case_or_env if isinstance(case_or_env, str) else getattr(case_or_env, "name", None)


def _one_step(agent: Agent, env: Any, true_formula: Any) -> None:
    cfg = agent.config
    ep = agent.episode
    obs = agent._obs
    action = agent.explore(obs)
    next_obs, reward, terminated, truncated, info = env.step(action)
    signal = _signal(info)
    c = agent.step_cost(signal)
    next_obs = np.asarray(next_obs, dtype=np.float32)
    agent.buffer.add(obs, action, float(reward), next_obs, bool(terminated), signal, c)
    ep["actions"].append(action)
    ep["length"] += 1
    ep["return"] += float(reward)
    ep["cost"] += c
    ep["env_cost"] += float(info.get("env_cost", info.get("cost", 0.0)))
    agent.total_steps += 1
    if terminated or truncated:
        st = _stats(agent)["episodes"]
        st["return"].append(ep["return"])
        st["length"].append(ep["length"])
        st["cost"].append(ep["cost"])
        st["env_cost"].append(ep["env_cost"])
        st["true_cost"].append(_episode_true_cost(agent, ep, true_formula))
        agent.n_episodes += 1
        agent.recent_episodes.append((ep["start"], ep["length"]))
        agent.recent_costs.append(ep["cost"])
        _begin_episode(agent, env)
    else:
        agent._obs = next_obs
    if agent.total_steps >= cfg.learning_starts and agent.total_steps % cfg.update_every == 0:
        st = _stats(agent)
        for _ in range(cfg.update_every):
            losses = agent.update()
            agent.update_multiplier()
            for key, value in losses.items():
                st["loss_sum"][key] = st["loss_sum"].get(key, 0.0) + value
                st["loss_n"][key] = st["loss_n"].get(key, 0) + 1
