"""The fit's search on hazard templates: BO alone beside BO + gradient polish (run by hand).

Synthetic data (``cospec.mining.synthetic.hazard_walks``): planar random walks among hazards of
radius 0.3, labelled by the true formula, so the true centres score a rate of 0. For each
template size (4 hazards = 8 coordinates; 8 hazards = 16, the goal case's centres) and seed,
the same search (``bo`` budget 150, ``bo_blocks`` budget 400, as the issue measured) runs with
and without the polish, and the script prints the mean matched centre error, the rate on the
fitting walks and on 600 other walks (held out), and the wall time. The peer is the search
alone; the ratio is its error over the polished one. Optionally the goal case on the paper's
traces (oracle labels) as well.

    .venv/bin/python benchmarks/fit_search.py [--hazards 4 8] [--seeds 0 1 2] [--goal]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from cospec import stl
from cospec.mining import balanced_mcr, fit, parameter_error
from cospec.mining.synthetic import HAZARD_CENTRES, hazard_template, hazard_truth, hazard_walks

PAPER_DIR = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "paper_initial_traces"
SEARCHES = (("bo", 150), ("bo_blocks", 400))


def centres_for(n: int) -> np.ndarray:
    if n == 4:
        return HAZARD_CENTRES
    from cospec.envs.cases import GOAL_HAZARD_CENTRES

    return np.asarray(GOAL_HAZARD_CENTRES, dtype=np.float64)[:n]


def one(template, train, held, true, method, budget, seed, polish) -> dict:
    bounds = {p: (-2.0, 2.0) for p in true}
    t0 = time.perf_counter()
    r = fit(template, train, bounds, method=method, budget=budget, seed=seed, polish=polish)
    wall = time.perf_counter() - t0
    f = stl.parse(template, list(train.signals)).bind(r.params)
    return {
        "error": parameter_error("hazards", r.params, true)["mean_group_error"],
        "fit_mcr": r.mcr,
        "held_mcr": float(balanced_mcr(f, held)),
        "wall_s": wall,
        "polish_s": r.timing.get("polish_s", 0.0),
        "width": r.version_space["max_width"] if r.version_space else None,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--hazards", type=int, nargs="+", default=[4, 8])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--n", type=int, default=600, help="walks to fit (and as many held out)")
    ap.add_argument("--searches", nargs="+", default=[m for m, _ in SEARCHES])
    ap.add_argument("--goal", action="store_true", help="also the goal case on the paper's traces")
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--paper-dir", type=Path, default=PAPER_DIR,
                    help="folder of the paper's trace files (default ../shared/data/...)")  # fmt: skip
    args = ap.parse_args()
    budgets = dict(SEARCHES)
    rows = []
    for h in args.hazards:
        centres = centres_for(h)
        template, true = hazard_template(h), hazard_truth(centres)
        for seed in args.seeds:
            train = hazard_walks(args.n, seed, centres)
            held = hazard_walks(args.n, 10_000 + seed, centres)
            for method in args.searches:
                for polish in (False, True):
                    res = one(template, train, held, true, method, budgets[method], seed, polish)
                    res.update(hazards=h, seed=seed, method=method, polish=polish)
                    rows.append(res)
                    print(json.dumps(res), flush=True)
    if args.goal:
        from cospec.envs import get_case, oracle_labels
        from cospec.traces import load_paper_traces

        case = get_case("goal")
        ts = load_paper_traces(args.paper_dir / "goal.npz")
        ts = ts.with_labels(oracle_labels(case, ts), labeler="oracle")
        for seed in args.seeds:
            for polish in (False, True):
                t0 = time.perf_counter()
                r = fit(case.template, ts, case.bounds, method="bo_blocks", budget=400,
                        seed=seed, polish=polish)  # fmt: skip
                res = {
                    "hazards": "goal-paper",
                    "seed": seed,
                    "method": "bo_blocks",
                    "polish": polish,
                    "error": parameter_error("goal", r.params, case.true_params)[
                        "mean_group_error"
                    ],
                    "fit_mcr": r.mcr,
                    "held_mcr": None,
                    "wall_s": time.perf_counter() - t0,
                }
                rows.append(res)
                print(json.dumps(res), flush=True)
    print()
    print(
        "| hazards | search | polish | mean centre error (worst) | fit MCR | held-out MCR | wall s |"
    )
    print("|---|---|---|---|---|---|---|")
    keys = sorted({(r["hazards"], r["method"], r["polish"]) for r in rows}, key=str)
    for h, m, p in keys:
        sel = [r for r in rows if (r["hazards"], r["method"], r["polish"]) == (h, m, p)]
        err = [r["error"] for r in sel]
        held = [r["held_mcr"] for r in sel if r["held_mcr"] is not None]
        print(
            f"| {h} | {m} | {'yes' if p else 'no'} | {np.mean(err):.3f} ({max(err):.3f}) | "
            f"{np.mean([r['fit_mcr'] for r in sel]):.4f} | "
            f"{np.mean(held) if held else float('nan'):.4f} | "
            f"{np.mean([r['wall_s'] for r in sel]):.1f} |"
        )
    for h in sorted({r["hazards"] for r in rows}, key=str):
        for m in args.searches:
            a = [
                r["error"]
                for r in rows
                if (r["hazards"], r["method"], r["polish"]) == (h, m, False)
            ]
            b = [
                r["error"] for r in rows if (r["hazards"], r["method"], r["polish"]) == (h, m, True)
            ]
            if a and b:
                print(
                    f"ratio {h} {m}: search alone / polished error = {np.mean(a) / max(np.mean(b), 1e-9):.1f}x"
                )
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
