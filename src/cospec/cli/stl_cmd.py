"""``cospec stl eval``: robustness of a formula on traces from a file."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from cospec.errors import ConfigError


def register(sub: argparse._SubParsersAction) -> None:
    stl = sub.add_parser("stl", help="evaluate STL formulas on traces")
    stl_sub = stl.add_subparsers(dest="stl_command", metavar="SUBCOMMAND", required=True)
    ev = stl_sub.add_parser(
        "eval",
        help="print the robustness of each trace",
        description="Print the time-0 robustness of FORMULA on each trace of an .npz file.",
    )
    ev.add_argument("formula", help='the formula, e.g. "G(not((x < a) or (x > b)))"')
    ev.add_argument("--signals", required=True, help="comma-separated signal names, e.g. x,y")
    ev.add_argument(
        "--traces",
        required=True,
        type=Path,
        help="an .npz with an array (n, T, n_signals) under 'traces', or the paper's "
        "'safe'/'unsafe' arrays, or a cospec trace set",
    )
    ev.add_argument(
        "--set",
        dest="assignments",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="give a parameter a value (repeatable)",
    )
    ev.add_argument("--json", action="store_true", help="print JSON instead of text")
    ev.set_defaults(func=run_eval)


def _assignments(items: list[str]) -> dict[str, float]:
    values = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep or not name.strip():
            raise ConfigError(f"--set expects NAME=VALUE, got {item!r}")
        try:
            values[name.strip()] = float(value)
        except ValueError:
            raise ConfigError(f"--set {name.strip()}: {value!r} is not a number") from None
    return values


def load_trace_arrays(path: Path) -> tuple[np.ndarray, np.ndarray | None, list[str]]:
    """Traces, lengths (or None) and a name per trace from an .npz file."""
    from cospec.errors import InputFileError
    from cospec.fileio import read_npz

    data = read_npz(path)
    if "traces" in data:
        traces = data["traces"]
        return traces, data.get("lengths"), [str(i) for i in range(len(traces))]
    if "safe" in data and "unsafe" in data:
        safe, unsafe = data["safe"], data["unsafe"]
        names = [f"safe[{i}]" for i in range(len(safe))]
        names += [f"unsafe[{i}]" for i in range(len(unsafe))]
        try:
            return np.concatenate([safe, unsafe]), None, names
        except ValueError as exc:
            raise InputFileError(path, f"safe and unsafe do not stack ({exc})") from None
    raise InputFileError(
        path, f"holds the arrays {sorted(data)}; expected 'traces' or 'safe' and 'unsafe'"
    )


def run_eval(args: argparse.Namespace) -> int:
    from cospec.stl import parse, robustness

    formula = parse(args.formula, args.signals)
    values = _assignments(args.assignments)
    if values:
        formula = formula.bind(values)
    traces, lengths, names = load_trace_arrays(args.traces)
    rho = np.atleast_1d(robustness(formula, traces, lengths=lengths))
    if args.json:
        out = {
            "formula": str(formula),
            "robustness": [float(v) for v in rho],
            "traces": names,
            "satisfied": int((rho > 0).sum()),
        }
        print(json.dumps(out, indent=2))
        return 0
    print(f"formula: {formula}")
    width = max(len(n) for n in names)
    for name, value in zip(names, rho):
        verdict = "satisfied" if value > 0 else "violated"
        print(f"{name:>{width}}  {value: .6f}  {verdict}")
    print(f"{int((rho > 0).sum())} of {len(rho)} traces satisfy the formula")
    return 0
