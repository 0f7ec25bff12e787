"""Query selection on stored traces: version-space queries beside random labels (run by hand).

A set of oracle-labelled traces stands in for a pool of rollouts whose labels are hidden until
asked: the paper's traces of a case (``--pool paper``), or for hazard cases random walks among
the case's true hazards (``--pool walks``: a pool that passes every hazard, where the paper's
goal traces never come near three of them). Every strategy starts from the same initial labels
(the paper's 10 + 10, or 20 walks) and adds ``--per-round`` labels per round, fitting as the
loop does (the case's search and budget, the gradient polish, the version space, the loop's
tie-break) before each round:

- ``entropy``: the pool traces chosen by ``cospec.loop.queries.select_queries`` with the
  partition-entropy criterion (no alpha sample: there is no policy here);
- ``spread``: the same with the spread criterion (least spread of the members' parameters left
  within the parts, in the bounds' units);
- ``random``: the same number of pool traces drawn at random, the paper's way of spending
  labels (it labels whatever the policy produced);
- ``spread-prefix`` (and ``entropy-prefix``): the criterion's picks from the pool and from
  prefixes of the unsafe traces labelled so far (``unsafe_prefixes``), each prefix labelled by
  the truth and fitted as a trace of its own (the loop's ``query_prefixes``).

After each round the script prints labels used, the parameter error of the fit (max absolute
error; mean matched centre error for goal), its balanced MCR on the pool traces never
labelled (held out) and the version-space width. The peer is ``random``.

    .venv/bin/python benchmarks/query_selection.py --cases halfcheetah_velocity circle \\
        --seeds 0 1 2 --rounds 5 --per-round 6
    .venv/bin/python benchmarks/query_selection.py --cases goal --pool walks --radius 0.2 \\
        --seeds 0 1 2 --rounds 8 --per-round 12 --strategies entropy spread
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from cospec.envs import get_case, oracle_labels
from cospec.loop.queries import QUERY_CRITERIA, select_queries, split_queries, unsafe_prefixes
from cospec.loop.settings import LoopSettings
from cospec.mining import VersionSpaceSettings, balanced_mcr, fit, headline_error
from cospec.mining.synthetic import hazard_walks
from cospec.traces import TraceSet, load_paper_traces

PAPER_DIR = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "paper_initial_traces"


def run(case, pool: TraceSet, initial: np.ndarray, strategy: str, rounds: int, per_round: int,
        seed: int, tiebreak: str, members: int) -> list[dict]:  # fmt: skip
    known = initial.copy()
    rng = np.random.default_rng([seed, 9])
    template = case.template_formula()
    scale = [b - a for a, b in (case.bounds[n] for n in template.parameters)]
    out = []
    criterion = strategy.removesuffix("-prefix")
    prefixes = criterion != strategy
    asked = None  # prefixes asked so far ("-prefix" strategies), with their oracle labels
    for r in range(rounds + 1):
        data = pool.select(known)
        data = data if asked is None else TraceSet.concat([data, asked])
        res = fit(template, data, case.bounds, method=case.fit_method, budget=case.fit_budget,
                  n_init=case.fit_n_init, seed=1000 * seed + r, polish=True,
                  tiebreak=tiebreak, version_space=VersionSpaceSettings(keep=members))  # fmt: skip
        held = pool.select(~known)
        out.append({
            "strategy": strategy, "members": members, "seed": seed, "round": r,
            "labels": len(data), "prefixes": 0 if asked is None else len(asked),
            "error": headline_error(case.name, res.params, case.true_params),
            "fit_mcr": res.mcr,
            "held_out_mcr": float(balanced_mcr(res.formula, held)) if len(held) else None,
            "width": res.version_space["max_width"],
        })  # fmt: skip
        print(json.dumps(out[-1]), flush=True)
        if r == rounds:
            break
        rest = np.flatnonzero(~known)
        if strategy == "random":
            pick = rng.choice(rest, size=min(per_round, rest.size), replace=False)
        else:
            cand = pool.select(rest).with_labels(np.full(rest.size, -1))  # labels stay hidden
            if prefixes:
                extra = unsafe_prefixes(data)
                cand = TraceSet.concat([cand, extra])
            chosen = select_queries(
                cand, np.zeros(len(cand), bool), 0, per_round, res.space, template,
                res.formula, seed=seed * 100 + r, criterion=criterion, scale=scale,
            )  # fmt: skip
            from_pool, from_prefixes = split_queries(chosen["queries"], rest.size)
            pick = rest[from_pool]
            if from_prefixes.size:
                new = extra.select(from_prefixes)
                new = new.with_labels(oracle_labels(case, new), labeler="oracle")
                asked = new if asked is None else TraceSet.concat([asked, new])
        known[pick] = True
    return out


def walk_pool(case, n: int, steps: int, step_size: float, seed: int) -> tuple[TraceSet, np.ndarray]:
    """Random walks among the case's true hazards, and 20 of them as the initial labels."""
    centres = np.array([[case.true_params[f"cx{i}"], case.true_params[f"cy{i}"]]
                        for i in range(1, len(case.true_params) // 2 + 1)])  # fmt: skip
    radius = float(case.options["hazard_radius"])
    pool = hazard_walks(n, seed=seed, centres=centres, radius=radius, steps=steps,
                        step_size=step_size)  # fmt: skip
    rng = np.random.default_rng([seed, 3])
    initial = np.zeros(n, bool)
    for label in (0, 1):  # 10 of each class where there are
        idx = np.flatnonzero(pool.labels == label)
        initial[rng.choice(idx, size=min(10, idx.size), replace=False)] = True
    return pool, initial


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", nargs="+", default=["halfcheetah_velocity", "circle"])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--per-round", type=int, default=6)
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--paper-dir", type=Path, default=PAPER_DIR,
                    help="folder of the paper's trace files (default ../shared/data/...)")  # fmt: skip
    ap.add_argument("--strategies", nargs="+", default=["spread", "entropy", "random"],
                    choices=[*QUERY_CRITERIA, "random", *(f"{c}-prefix" for c in QUERY_CRITERIA)])  # fmt: skip
    ap.add_argument("--pool", choices=["paper", "walks"], default="paper")
    ap.add_argument("--walks", type=int, default=600, help="--pool walks: pool size")
    ap.add_argument("--walk-steps", type=int, default=100)
    ap.add_argument("--step-size", type=float, default=0.05)
    ap.add_argument("--radius", type=float, default=None, help="goal: the hazard radius")
    ap.add_argument("--tiebreak", default=LoopSettings.fit_tiebreak,
                    help="the fits' tie-break (default: the loop's)")  # fmt: skip
    ap.add_argument("--members", type=int, default=LoopSettings.version_members,
                    help="version-space members each fit keeps (default: the loop's)")  # fmt: skip
    args = ap.parse_args()
    rows = []
    for name in args.cases:
        case = get_case(name, hazard_radius=args.radius) if args.radius else get_case(name)
        if args.pool == "paper":
            pool = load_paper_traces(args.paper_dir / f"{name}.npz")
            pool = pool.with_labels(oracle_labels(case, pool), labeler="oracle")
            initial = np.array([p["paper_index"] < 10 for p in pool.provenance])
        for seed in args.seeds:
            if args.pool == "walks":
                pool, initial = walk_pool(case, args.walks, args.walk_steps, args.step_size, seed)
            for strategy in args.strategies:
                rows += [{"case": name, **row} for row in run(
                    case, pool, initial, strategy, args.rounds, args.per_round, seed,
                    args.tiebreak, args.members)]  # fmt: skip
    print()
    print(
        "| case | strategy | labels | error mean (worst) | held-out MCR mean (worst) | width mean |"
    )
    print("|---|---|---|---|---|---|")
    for name in args.cases:
        for strategy in args.strategies:
            for r in range(args.rounds + 1):
                sel = [
                    x for x in rows if (x["case"], x["strategy"], x["round"]) == (name, strategy, r)
                ]
                if not sel:
                    continue
                e = [x["error"] for x in sel]
                h = [x["held_out_mcr"] for x in sel if x["held_out_mcr"] is not None]
                print(f"| {name} | {strategy} | {sel[0]['labels']} | {np.mean(e):.4f} ({max(e):.4f}) | "
                      f"{np.mean(h):.4f} ({max(h):.4f}) | {np.mean([x['width'] for x in sel]):.4f} |")  # fmt: skip
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
