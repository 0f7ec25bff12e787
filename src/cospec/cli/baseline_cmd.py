"""``cospec baseline``: one of the paper's two baselines on its own."""

from __future__ import annotations

import argparse
from pathlib import Path

from cospec.cli.train_cmd import add_device_option

KINDS = {"unconstrained": None, "true-stl": "true"}


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "baseline",
        help="train baseline 1 (TD3, no cost) or baseline 2 (TD3Lag with the true STL)",
        description="Train a baseline policy and evaluate it: return, cost under the true "
        "formula, and the fraction of safe rollouts, written to DIR/eval.json.",
    )
    p.add_argument("case", help="circle, goal, halfcheetah_velocity, or a case .yaml")
    p.add_argument("--kind", choices=tuple(KINDS), required=True)
    p.add_argument("--preset", choices=("quick", "standard", "paper"), default="quick")
    p.add_argument("--steps", type=int, default=None, help="training steps (default: the preset's)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--episodes", type=int, default=None, help="evaluation rollouts")
    p.add_argument("--out", type=Path, default=None)
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    add_device_option(p)
    p.set_defaults(func=baseline_command)


def baseline_command(args: argparse.Namespace) -> int:
    import numpy as np

    from cospec.envs import get_case, oracle_labels
    from cospec.errors import ConfigError
    from cospec.fileio import write_json
    from cospec.loop import settings_for
    from cospec.rl import preset, train

    case = get_case(args.case)
    true = case.true_formula() if case.has_truth else None
    if args.kind == "true-stl" and true is None:
        raise ConfigError(f"case {case.name!r} has no true formula, so baseline 2 cannot run")
    settings = settings_for(case, args.preset)
    steps = args.steps or settings.first_steps
    out = args.out or Path("runs") / f"baseline-{args.kind}-{case.name}-s{args.seed}"
    agent = train(
        case,
        true if args.kind == "true-stl" else None,
        steps,
        preset(args.preset, case).replace(
            **({} if args.device is None else {"device": args.device})
        ),
        seed=args.seed,
        out_dir=out / "train",
        true_formula=true,
        progress=not args.quiet,
    )
    agent.save(out / "agent.pt")
    res = agent.evaluate(args.episodes or settings.eval_episodes,
                         formulas={"true": true} if true is not None else None)  # fmt: skip
    info = {"kind": args.kind, "case": case.name, "steps": steps, "seed": args.seed,
            "episode_return": float(np.mean(res.returns))}  # fmt: skip
    if true is not None:
        info["episode_cost"] = float(np.mean(res.costs["true"]))
        info["safe_fraction"] = float(np.mean(oracle_labels(case, res.traces)))
    write_json(out / "eval.json", info)
    res.traces.save(out / "rollouts.npz")
    print(
        f"{args.kind}: return {info['episode_return']:.1f}"
        + (
            f", cost {info['episode_cost']:.2f}, safe {100 * info['safe_fraction']:.0f}%"
            if true is not None
            else ""
        )  # fmt: skip
        + f" -> {out / 'eval.json'}"
    )
    return 0
