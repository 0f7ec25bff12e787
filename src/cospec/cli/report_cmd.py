"""``cospec report``: figures and tables from run directories."""

from __future__ import annotations

import argparse
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "report",
        help="figures and tables from run directories",
        description="Write DIR/report/ (PNG figures, Markdown tables) for each run; with several "
        "runs, also their mean and spread (aggregate.md, aggregate.json) in --out. A sweep "
        "directory (from `cospec sweep`) gets SWEEP/report/: the paper's tables with mean ± std "
        "over seeds (tables.md) and, per case, the figures with bands over seeds.",
    )
    p.add_argument("runs", nargs="+", type=Path, metavar="DIR", help="run or sweep directories")
    p.add_argument("--out", type=Path, default=None,
                   help="where the aggregate of several runs goes (default: beside the first)")  # fmt: skip
    p.set_defaults(func=report_command)


def report_command(args: argparse.Namespace) -> int:
    from cospec.report import is_sweep, write_aggregate, write_report, write_sweep_report

    runs = []
    for path in args.runs:
        if is_sweep(path):
            for written in write_sweep_report(path):
                print(written)
        else:
            runs.append(path)
    for run_dir in runs:
        for path in write_report(run_dir):
            print(path)
    if len(runs) > 1:
        out = args.out or runs[0].parent / "aggregate"
        for path in write_aggregate(runs, out):
            print(path)
    return 0
