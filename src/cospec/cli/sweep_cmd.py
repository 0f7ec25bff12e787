"""``cospec sweep``: cases x seeds as Ray tasks, each a resumable ``cospec run``."""

from __future__ import annotations

import argparse
from pathlib import Path

from cospec.cli.run_cmd import add_run_options
from cospec.errors import ConfigError

# Labellers that need this terminal or one page per run cannot serve runs spread over workers.
SWEEP_LABELERS = ("oracle", "noisy", "folder")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "sweep",
        help="run cases x seeds as Ray tasks (local, or on a cluster), resumably",
        description="Run each CASE with each seed as one Ray task: ours' loop, then baseline 1 "
        "and baseline 2, in its own run directory DIR/CASE-sSEED. Ray is local (sized from "
        "this machine's cores) unless --address joins a cluster. A task whose worker dies is "
        "retried and resumes from the run's last checkpoint; running the same sweep again "
        "finishes what is missing and redoes nothing finished. Every `cospec run` option "
        "applies to each run.",
    )
    p.add_argument("cases", nargs="+", metavar="CASE",
                   help="circle, goal, halfcheetah_velocity, or a case .yaml")  # fmt: skip
    p.add_argument("--seeds", default="0,1,2", help="seeds, e.g. 0,1,2 or 0-4 (default 0,1,2)")
    p.add_argument("--out", type=Path, default=None,
                   help="the sweep directory (default runs/sweep-PRESET); on a cluster, a "
                        "path that every node sees")  # fmt: skip
    p.add_argument("--address", default=None, metavar="auto|HOST:PORT",
                   help="join this Ray cluster (auto: the one `ray start` began on this "
                        "machine); default: a local Ray of this machine's cores")  # fmt: skip
    p.add_argument("--num-cpus", type=int, default=None, metavar="N",
                   help="CPUs of the local Ray (default: this machine's cores)")  # fmt: skip
    p.add_argument("--env-cpus", type=float, default=1.0, metavar="F",
                   help="CPUs each run declares for its environment, beside its torch threads "
                        "(default 1; cospec steps the env in the run's own process between "
                        "updates, so 0 packs one run per torch thread on a small machine)")  # fmt: skip
    p.add_argument("--gpus-per-run", type=float, default=None, metavar="F",
                   help="GPU share each run declares (a fraction lets runs share a GPU); "
                        "default: 1 for runs with --device cuda, else 0. A run trains on the GPU "
                        "Ray gives it when its device is cuda or auto")  # fmt: skip
    p.add_argument("--max-retries", type=int, default=3, metavar="N",
                   help="times Ray retries a run whose worker died (default 3)")  # fmt: skip
    add_run_options(p)
    p.set_defaults(func=sweep_command)


def sweep_command(args: argparse.Namespace) -> int:
    from cospec.cli.run_cmd import settings_from_args
    from cospec.sweep import parse_seeds, plan_sweep, run_resources, run_sweep, write_plan

    if args.labeler not in (None, *SWEEP_LABELERS):
        raise ConfigError(
            f"--labeler {args.labeler}: a sweep's runs are labelled by {' or '.join(SWEEP_LABELERS)} "
            "(the terminal and web labellers serve one run: use `cospec run` for those)"
        )
    if args.max_retries < 0:
        raise ConfigError(f"--max-retries must be >= 0, got {args.max_retries}")
    if args.num_cpus is not None and args.num_cpus < 1:
        raise ConfigError(f"--num-cpus must be >= 1, got {args.num_cpus}")
    seeds = parse_seeds(args.seeds)
    # a worker may start in another folder: files are named by absolute paths
    cases = [str(Path(c).resolve()) if Path(c).is_file() else c for c in args.cases]
    if args.initial_traces:
        args.initial_traces = str(Path(args.initial_traces).resolve())
    out = args.out or Path("runs") / f"sweep-{args.preset}"

    def resources(settings):
        return run_resources(settings.rl_config(), args.env_cpus, args.gpus_per_run)

    runs = plan_sweep(out, cases, seeds, lambda ref, seed: settings_from_args(args, ref, seed),
                      resources)  # fmt: skip
    options = {k: str(v) if isinstance(v, Path) else v
               for k, v in vars(args).items() if k != "func"}  # fmt: skip
    write_plan(out, runs, options)
    result = run_sweep(
        out,
        runs,
        address=args.address,
        num_cpus=args.num_cpus,
        max_retries=args.max_retries,
        progress=not args.quiet,
    )
    print(
        f"{len(result.finished)} run(s) finished now, {len(result.skipped)} before; "
        f"tables and figures over seeds: cospec report {out}"
    )
    return 0
