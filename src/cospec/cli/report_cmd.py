"""``cospec report``: figures and tables from run directories."""

from __future__ import annotations

import argparse
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "report",
        help="figures and tables from run directories",
        description="Write DIR/report/ (PNG figures, Markdown tables) for each run; with several "
        "runs, also their mean and spread (aggregate.md, aggregate.json) in --out.",
    )
    p.add_argument("runs", nargs="+", type=Path, metavar="DIR")
    p.add_argument("--out", type=Path, default=None,
                   help="where the aggregate of several runs goes (default: beside the first)")  # fmt: skip
    p.set_defaults(func=report_command)


def report_command(args: argparse.Namespace) -> int:
    from cospec.report import write_aggregate, write_report

    for run_dir in args.runs:
        for path in write_report(run_dir):
            print(path)
    if len(args.runs) > 1:
        out = args.out or args.runs[0].parent / "aggregate"
        for path in write_aggregate(args.runs, out):
            print(path)
    return 0
