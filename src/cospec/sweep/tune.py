"""Tuning the lower level where the rules of cospec.rl.derive are not enough: Ray Tune with ASHA.

``cospec run CASE --tune N`` (and ``cospec tune CASE``) search, before the loop's first
training, over the few settings of the lower level that decide whether a policy both does its
task and keeps the constraint: the multiplier's cap, the robustness margin (as a multiple of the
derived one) and the unconstrained warm-up (as a share of the first training). Each trial trains
TD3-Lagrangian under the first fit's formula (the learned one: the search never sees the truth)
and reports, every ``steps / rungs`` env steps, its **safe return**: the mean over a few
deterministic episodes of the return of each episode that kept the learned formula (0 for one
that did not). ASHA stops the trials that trail at each rung. The best trial's settings are
written to ``tuned.json`` in the run directory; the run trains with them (over the derived
ones) and a resumed run reads them back instead of searching again.

Trials are Ray tasks on the local Ray or, with ``address``, a cluster, as ``cospec sweep``'s.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["SPACE", "tune_lower_level", "safe_return"]

# the search space: values of each setting a trial draws from
SPACE: dict[str, list[float]] = {
    "lambda_max": [1.0, 2.0, 5.0, 10.0],
    "margin_scale": [0.5, 1.0, 2.0],
    "warmup_fraction": [0.0, 0.2, 0.5],
}
CHECK_EPISODES = 5
CHECK_SEED = 424_242


def safe_return(returns: np.ndarray, learned_costs: np.ndarray) -> float:
    """Mean over episodes of the return of each episode that kept the formula (0 otherwise)."""
    returns, learned_costs = np.asarray(returns, float), np.asarray(learned_costs, float)
    return float(np.mean(np.where(learned_costs == 0, returns, 0.0)))


def trial_config(base: Any, choice: dict[str, float], first_steps: int) -> Any:
    """The TD3Config a trial trains with: ``base`` with the trial's choices applied."""
    return base.replace(
        lambda_max=float(choice["lambda_max"]),
        lambda_init=min(base.lambda_init, float(choice["lambda_max"])),
        cost_margin=float(base.cost_margin) * float(choice["margin_scale"]),
        lambda_warmup_steps=int(float(choice["warmup_fraction"]) * first_steps),
    )


def _trial(choice: dict[str, Any]) -> None:  # runs in a Ray Tune worker
    import torch
    from ray import tune

    from cospec.rl import Agent, TD3Config, train
    from cospec.stl import parse

    ctx = choice["context"]
    torch.set_num_threads(1)
    cfg = trial_config(TD3Config.from_dict(ctx["base"]), choice, ctx["first_steps"])
    formula = parse(ctx["formula"], signals=list(ctx["signals"]))
    agent: Agent | None = None
    chunk = ctx["steps"] // ctx["rungs"]
    for rung in range(1, ctx["rungs"] + 1):
        agent = train(ctx["case"], formula, chunk, None if agent else cfg, agent=agent,
                      seed=ctx["seed"], progress=False)  # fmt: skip
        res = agent.evaluate(CHECK_EPISODES, formulas={"learned": formula}, seed=CHECK_SEED)
        tune.report({
            "safe_return": safe_return(res.returns, res.costs["learned"]),
            "return": float(np.mean(res.returns)),
            "cost_learned": float(np.mean(res.costs["learned"])),
            "env_steps": rung * chunk,
            "rung": rung,
        })  # fmt: skip


def tune_lower_level(
    run: Any,
    formula: Any,
    trials: int,
    steps: int | None = None,
    rungs: int = 3,
    address: str | None = None,
    log: Any = print,
) -> dict[str, Any]:
    """Search the lower level's settings for ``run`` (a cospec.loop Run) under ``formula``;
    returns what ``tuned.json`` holds: the chosen settings (TD3Config fields), the best trial's
    figures and every trial's."""
    import ray
    from ray import tune
    from ray.tune.schedulers import ASHAScheduler

    from cospec.raycluster import connect

    s = run.settings
    steps = int(steps or s.first_steps)
    if steps < rungs:
        raise ValueError(f"tune: steps ({steps}) must be at least rungs ({rungs})")
    case_ref = s.case
    if Path(str(case_ref)).is_file():
        case_ref = str(Path(case_ref).resolve())
    context = {
        "base": run.rl_config.to_dict(),
        "case": case_ref,
        "formula": str(formula),
        "signals": list(run.case.signals),
        "steps": steps,
        "rungs": int(rungs),
        "first_steps": int(s.first_steps),
        "seed": int(s.seed),
    }
    space = {name: tune.choice(values) for name, values in SPACE.items()}
    space["context"] = context
    started = connect(address)
    t0 = time.perf_counter()
    try:
        tuner = tune.Tuner(
            tune.with_resources(_trial, {"cpu": run.rl_config.threads}),
            param_space=space,
            tune_config=tune.TuneConfig(
                metric="safe_return",
                mode="max",
                num_samples=int(trials),
                scheduler=ASHAScheduler(
                    time_attr="rung", max_t=int(rungs), grace_period=1, reduction_factor=2
                ),
            ),
            run_config=tune.RunConfig(
                storage_path=str((run.rd.root / "tune").resolve()),
                name="search",
                verbose=0,
            ),
        )
        results = tuner.fit()
    finally:
        if started:
            ray.shutdown()
    rows = []
    for r in results:
        if r.metrics is None or "safe_return" not in r.metrics:
            continue
        rows.append({
            **{k: r.config[k] for k in SPACE},
            **{k: r.metrics[k] for k in ("safe_return", "return", "cost_learned", "env_steps")},
        })  # fmt: skip
    if not rows:
        raise RuntimeError("tune: no trial reported a result")
    # the best safe return at the deepest rung reached (a stopped trial's early figure does not
    # count against a finished one's)
    deepest = max(r["env_steps"] for r in rows)
    best = max((r for r in rows if r["env_steps"] == deepest), key=lambda r: r["safe_return"])
    chosen = trial_config(run.rl_config, best, s.first_steps)
    settings = {k: getattr(chosen, k) for k in ("lambda_max", "cost_margin", "lambda_warmup_steps")}
    log(
        f"tune: {len(rows)} trials, {time.perf_counter() - t0:.0f} s; best safe return "
        f"{best['safe_return']:.4g} at {deepest:,} steps with "
        + ", ".join(f"{k} {v:g}" for k, v in settings.items())
    )
    return {
        "formula": str(formula),
        "metric": "safe_return (learned formula)",
        "steps": steps,
        "rungs": int(rungs),
        "space": SPACE,
        "settings": settings,
        "best": best,
        "trials": rows,
        "wall_time_s": time.perf_counter() - t0,
    }
