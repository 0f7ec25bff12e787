"""``cospec demo``: the main job on a small default, resumable (what ``make demo`` runs)."""

from __future__ import annotations

import argparse
from pathlib import Path

from cospec.cli.run_cmd import (
    add_baseline_workers_option,
    add_rollout_workers_option,
    baseline_workers,
    rollout_workers,
)

DEMO_CASE = "halfcheetah_velocity"


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "demo",
        help=f"run the whole method on {DEMO_CASE} (quick preset, oracle labeller)",
        description=f"Run Algorithm 1 and both baselines on {DEMO_CASE} with the quick preset "
        "and the oracle labeller (about 14 minutes on 2 cores). An interrupted demo resumes; a "
        "finished one prints its results again.",
    )
    p.add_argument("--out", type=Path, default=Path("runs/demo"))
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--quiet", action="store_true")
    add_baseline_workers_option(p)
    add_rollout_workers_option(p)
    p.set_defaults(func=demo_command)


def demo_command(args: argparse.Namespace) -> int:
    from cospec.cli.run_cmd import print_result
    from cospec.envs import get_case
    from cospec.fileio import read_json
    from cospec.loop import run, settings_for
    from cospec.loop.rundir import RunDir

    rd = RunDir(args.out)
    if rd.summary.exists():
        print(f"{args.out} holds a finished demo (delete it to run again):")
        print_result(read_json(rd.summary), args.out)
        return 0
    resume = rd.settings.exists()
    settings = None if resume else settings_for(get_case(DEMO_CASE), "quick", seed=args.seed)
    summary = run(settings, args.out, resume=resume, progress=not args.quiet,
                  baseline_workers=baseline_workers(args),
                  rollout_workers=rollout_workers(args))  # fmt: skip
    print_result(summary, args.out)
    return 0
