"""``cospec train``: train TD3 or TD3-Lagrangian with an STL cost on a case study."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from cospec.errors import ConfigError


def register(subparsers: Any) -> None:
    """Add the ``train`` sub-command."""
    p = subparsers.add_parser(
        "train",
        help="train TD3 / TD3-Lagrangian with the cost [robustness of an STL formula < 0]",
        description=(
            "Train a policy on a case study. td3 is plain TD3 (no cost, baseline 1); td3lag is "
            "TD3-Lagrangian whose per-step cost is 1 where the formula's pointwise robustness "
            "is negative. --formula true uses the case's true constraint (baseline 2). Writes "
            "metrics.csv, TensorBoard events, checkpoint.pt and eval.json to --out."
        ),
    )
    p.add_argument("case", help="case study name (e.g. circle, goal, halfcheetah_velocity)")
    p.add_argument("--algo", choices=("td3", "td3lag"), default="td3lag")
    p.add_argument("--formula", help="bound STL formula over the case's signals, or 'true'")
    p.add_argument("--steps", type=int, help="env steps to train (default: the preset's)")
    p.add_argument("--out", required=True, metavar="DIR", help="run directory")
    p.add_argument("--preset", choices=("quick", "standard", "paper"), default="quick")
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="override one TD3Config field (repeat), e.g. --set cost_limit=5",
    )
    p.add_argument("--seed", type=int, default=0)
    add_device_option(p)
    p.add_argument("--checkpoint-every", type=int, default=10_000, metavar="N")
    p.add_argument(
        "--resume",
        action="store_true",
        help="continue DIR/checkpoint.pt until the agent has trained --steps steps in all",
    )
    p.add_argument("--eval-episodes", type=int, default=5, help="rollouts after training (0: none)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def add_device_option(p: Any) -> None:
    """The ``--device`` option of the commands that train (TD3Config.device)."""
    p.add_argument(
        "--device",
        default=None,
        metavar="DEVICE",
        help="torch device for the networks: auto (the GPU when one is visible), cpu, cuda or "
        "cuda:i (default: the preset's, auto)",
    )


def parse_set(items: list[str], fields: dict[str, Any]) -> dict[str, Any]:
    """``FIELD=VALUE`` strings -> typed overrides; ConfigError naming a bad field or value."""
    import ast

    out: dict[str, Any] = {}
    for item in items:
        name, sep, text = item.partition("=")
        name = name.strip()
        if not sep or not name:
            raise ConfigError(f"--set {item!r}: expected FIELD=VALUE")
        if name not in fields:
            raise ConfigError(f"--set {item!r}: unknown field {name!r}")
        try:
            value = ast.literal_eval(text)
        except (ValueError, SyntaxError):
            # true / false as YAML and JSON spell them; anything else stays text
            value = {"true": True, "false": False}.get(text.strip().lower(), text)
        out[name] = value
    return out


def run(args: argparse.Namespace) -> int:
    """Handle ``cospec train``."""
    import dataclasses

    from cospec.envs import get_case
    from cospec.rl import Agent, preset, train
    from cospec.rl.train import CHECKPOINT_NAME

    case = get_case(args.case)
    cfg = preset(args.preset, case)
    fields = {f.name: f for f in dataclasses.fields(cfg)}
    cfg = cfg.replace(**parse_set(args.set, fields))
    if args.device is not None:
        cfg = cfg.replace(device=args.device)
    true = case.true_formula()
    formula = None
    if args.algo == "td3lag":
        if not args.formula:
            raise ConfigError("--formula is required with --algo td3lag (or --formula true)")
        formula = true if args.formula.strip() == "true" else _parse(args.formula, case)
    elif args.formula:
        raise ConfigError("--formula is only used with --algo td3lag")
    steps = cfg.total_steps if args.steps is None else args.steps
    if steps <= 0:
        raise ConfigError(f"--steps must be > 0, got {steps}")
    out = Path(args.out)
    agent = None
    remaining = steps
    if args.resume:
        agent = Agent.load(out / CHECKPOINT_NAME, device=args.device)
        if agent.algo != args.algo:
            raise ConfigError(f"--algo {args.algo} but the checkpoint is {agent.algo}")
        remaining = steps - agent.total_steps
        if remaining <= 0:
            print(f"already trained {agent.total_steps} steps (>= --steps {steps})")
    if remaining > 0:
        agent = train(
            case,
            formula,
            remaining,
            None if agent is not None else cfg,
            agent=agent,
            seed=args.seed,
            out_dir=out,
            true_formula=true,
            progress=not args.no_progress,
            checkpoint_every=args.checkpoint_every,
        )
    summary: dict[str, Any] = {
        "case": case.name,
        "algo": agent.algo,
        "steps": agent.total_steps,
        "formula": None if formula is None else str(formula),
        "lambda": agent.lam,
    }
    if args.eval_episodes > 0:
        formulas = {"true": true}
        if formula is not None:
            formulas["learned"] = formula
        res = agent.evaluate(args.eval_episodes, formulas=formulas, seed=args.seed + 10_000)
        summary["eval"] = res.summary()
    text = json.dumps(summary, indent=2)
    tmp = out / "eval.json.tmp"
    tmp.write_text(text)
    tmp.replace(out / "eval.json")
    print(text)
    return 0


def _parse(text: str, case: Any) -> Any:
    from cospec.stl import parse

    f = parse(text, signals=list(case.signals))
    if f.parameters:
        raise ConfigError(
            f"--formula has unbound parameters {', '.join(f.parameters)}; give "
            f"numbers, e.g. {case.name}'s true formula: {case.true_formula()}"
        )
    return f
