"""``cospec fit``: fit the parameters of a pSTL template to a labelled trace set."""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from cospec.errors import ConfigError
from cospec.mining.problem import TIEBREAKS


def register(subparsers: Any) -> None:
    """Add the ``fit`` sub-command."""
    p = subparsers.add_parser(
        "fit",
        help="fit pSTL parameters to labelled traces (the paper's upper level)",
        description=(
            "Find the parameters of a pSTL template that best separate the safe from the unsafe "
            "traces of a trace set (balanced misclassification rate, Bayesian optimisation). "
            "Give a case study (--case), which supplies template, bounds and budget, or the "
            "template and bounds yourself (--template, --bound)."
        ),
    )
    p.add_argument("--traces", required=True, metavar="FILE", help="trace set (.npz)")
    p.add_argument("--case", help="case study whose template, bounds and fit budget to use")
    p.add_argument("--template", help="pSTL template, e.g. 'G(not((x < a) or (x > b)))'")
    p.add_argument(
        "--bound",
        action="append",
        default=[],
        metavar="NAME=LO:HI",
        help="search interval of one parameter (repeat; overrides the case's)",
    )
    p.add_argument("--budget", type=int, help="objective evaluations in all")
    p.add_argument("--n-init", type=int, help="points of the initial Sobol design")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--method", choices=("bo", "bo_blocks", "random"), default="bo")
    p.add_argument(
        "--polish",
        action="store_true",
        help="after the search, a gradient polish of a smoothed rate (docs/mining.md)",
    )
    p.add_argument(
        "--tiebreak",
        choices=TIEBREAKS,
        help="rule among equally good evaluations (default: fit's, see docs/mining.md)",
    )
    p.add_argument(
        "--paper",
        action="store_true",
        help="FILE is one of the paper's trace files (keys safe/unsafe); needs --oracle",
    )
    p.add_argument(
        "--oracle",
        action="store_true",
        help="(re)label every trace with the case's true constraint before fitting",
    )
    p.add_argument("--out", metavar="FILE", help="write the full result as JSON here")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def parse_bound(text: str) -> tuple[str, tuple[float, float]]:
    """``name=lo:hi`` -> (name, (lo, hi)); ConfigError naming the problem."""
    name, sep, rng = text.partition("=")
    lo, sep2, hi = rng.partition(":")
    if not (sep and sep2 and name.strip()):
        raise ConfigError(f"--bound {text!r}: expected NAME=LO:HI, e.g. x_neg=-2:0")
    try:
        return name.strip(), (float(lo), float(hi))
    except ValueError:
        raise ConfigError(f"--bound {text!r}: LO and HI must be numbers") from None


def run(args: argparse.Namespace) -> int:
    """Handle ``cospec fit``."""
    from cospec.mining import fit
    from cospec.traces import TraceSet, load_paper_traces

    case = None
    if args.case:
        from cospec.envs import get_case

        case = get_case(args.case)
    if case is None and not args.template:
        raise ConfigError("give --case or --template")
    if args.oracle and case is None:
        raise ConfigError("--oracle needs --case (the true constraint comes from the case)")
    if args.paper and not args.oracle:
        raise ConfigError("--paper needs --oracle: the paper's safe/unsafe split is not a label")

    traces = load_paper_traces(args.traces) if args.paper else TraceSet.load(args.traces)
    if args.oracle:
        from cospec import stl

        labels = stl.satisfied(case.true_formula(), traces.traces, lengths=traces.lengths)
        traces = traces.with_labels(labels, labeler="oracle")

    template = args.template or case.template
    bounds = dict(case.bounds) if (case is not None and not args.template) else {}
    for text in args.bound:
        name, b = parse_bound(text)
        bounds[name] = b
    budget = args.budget if args.budget is not None else getattr(case, "fit_budget", None)
    n_init = args.n_init if args.n_init is not None else getattr(case, "fit_n_init", None)
    if budget is not None and n_init is not None and n_init > budget:
        n_init = budget
    result = fit(
        template,
        traces,
        bounds,
        method=args.method,
        budget=budget,
        n_init=n_init,
        seed=args.seed,
        polish=args.polish,
        **({"tiebreak": args.tiebreak} if args.tiebreak else {}),
        progress=not args.no_progress and sys.stderr.isatty(),
    )
    if args.out:
        result.save(args.out)
    if args.json:
        print(json.dumps(result.to_dict(), indent=1))
        return 0
    print(f"traces   {len(traces)} ({result.n_safe} safe, {result.n_unsafe} unsafe used)")
    print(f"formula  {result.formula}")
    print(f"mcr      {result.mcr:.4f}   (balanced misclassification on the fitting traces)")
    print(f"margin   {result.margin:.4g}   ({result.n_tied} evaluations tied at the best rate)")
    for name, v in result.params.items():
        line = f"  {name:>10} = {v: .4f}"
        if case is not None and not args.template and name in (case.true_params or {}):
            line += f"   (true {case.true_params[name]: .4f})"
        if result.version_space:
            vs = result.version_space
            line += f"   version space [{vs['lo'][name]:.4f}, {vs['hi'][name]:.4f}]"
        print(line)
    t = result.timing
    print(
        f"time     {result.wall_time_s:.1f} s: objective {t.get('objective_s', 0):.1f} s, "
        f"BO machinery {t.get('model_s', 0):.1f} s, polish {t.get('polish_s', 0):.1f} s, "
        f"version space {t.get('version_space_s', 0):.1f} s; {result.budget} search evaluations "
        f"({result.n_init} initial)"
    )
    if args.out:
        print(f"wrote    {args.out}")
    return 0
