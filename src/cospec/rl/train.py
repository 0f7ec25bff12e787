"""Training: make the env(s) and the agent, then let a Collector (cospec.rl.collector) run."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch

from cospec.errors import ConfigError
from cospec.fileio import write_json
from cospec.rl.collector import Collector
from cospec.rl.config import TD3Config
from cospec.rl.td3 import Agent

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


def new_agent(
    env: Any,
    case: Any,
    formula: Any,
    config: TD3Config,
    seed: int,
    algo: str | None = None,
) -> Agent:
    """A fresh agent sized for `env` (td3 when formula is None unless algo says otherwise);
    it names its case as cospec.envs.cases.case_reference says (a file's path, a name, or a
    name with options), so that it can rebuild the case's env."""
    from cospec.envs.cases import case_reference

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
        case=None if case is None else case_reference(case),
    )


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
    finish: bool = True,
) -> Agent:
    """Train for `steps` environment steps and return the agent.

    formula None trains plain TD3 (baseline 1), otherwise TD3-Lagrangian with the cost
    [pointwise robustness of formula < 0]. With `agent` given, training continues from it (warm
    start; a new formula relabels its buffer, and the episodes it had live are rebuilt by
    replay). `case_or_env`: a case name or Case (``config.num_envs`` envs are made), one env,
    or a list of ``num_envs`` envs. `true_formula` is only logged. With `out_dir`, writes
    metrics.csv, TensorBoard events and checkpoint.pt there. With N envs, training runs in
    whole steps of all N, so it may take up to N - 1 steps more than `steps`. ``finish`` False
    trains a first part of a longer training: a later call with the agent goes on as if unbroken
    (no closing check or selection of the best policy here; see Collector.run).
    """
    if not isinstance(steps, (int, np.integer)) or steps < 0:
        raise ConfigError(f"steps must be a non-negative integer, got {steps!r}")
    if checkpoint_every is not None and checkpoint_every <= 0:
        raise ConfigError(f"checkpoint_every must be > 0, got {checkpoint_every}")
    if agent is None and config is None:
        raise ConfigError("config is required when no agent is given")
    seed = int(seed)
    wanted = config or agent.config
    envs, case = make_envs(
        case_or_env, wanted.num_envs, seed if agent is None else agent.seed, wanted.observe_signals
    )
    if agent is None:
        agent = new_agent(envs[0], case, formula, config, seed)
    else:
        if config is not None and config is not agent.config:
            agent.apply_config(config)
        if formula is None and agent.lagrangian and agent.formula is not None:
            raise ConfigError(
                "formula is None (plain TD3) but the agent is td3lag; pass its formula"
            )
        if formula is not None and (
            agent.formula is None or str(agent.parse(formula)) != str(agent.formula)
        ):
            agent.set_formula(formula)
    true_formula = agent.parse(true_formula)
    cfg = agent.config
    torch.set_num_threads(cfg.threads)

    out = Path(out_dir) if out_dir is not None else None
    if out is not None:
        write_json(
            out / "train_config.json",
            {
                "algo": agent.algo,
                "config": cfg.to_dict(),
                "device": str(agent.device),
                "case": agent.case,
                "formula": None if agent.formula is None else str(agent.formula),
                "true_formula": None if true_formula is None else str(true_formula),
                "seed": agent.seed,
            },
        )
    collector = Collector(
        agent,
        envs,
        true_formula=true_formula,
        out_dir=out,
        checkpoint_path=None if out is None else out / CHECKPOINT_NAME,
        checkpoint_every=checkpoint_every,
    )
    return collector.run(int(steps), progress=progress, finish=finish)


def make_envs(
    case_or_env: Any, n: int, seed: int, observe_signals: bool = False
) -> tuple[list[Any], Any]:
    """``n`` training envs and the case (or None): from a case name or Case, or the given env
    (or list of ``n`` envs); ``observe_signals`` applies to the envs made here."""
    if isinstance(case_or_env, (list, tuple)):
        envs = list(case_or_env)
        if len(envs) != n or not all(_is_env(e) for e in envs):
            raise ConfigError(f"num_envs is {n} but {len(envs)} envs were given")
        return envs, None
    if _is_env(case_or_env):
        if n != 1:
            raise ConfigError(f"num_envs is {n}: pass a case (or a list of {n} envs), not one env")
        return [case_or_env], None
    env, case = make_env(case_or_env, seed=seed, observe_signals=observe_signals)
    rest = [make_env(case, seed=seed + i, observe_signals=observe_signals)[0] for i in range(1, n)]
    return [env] + rest, case
