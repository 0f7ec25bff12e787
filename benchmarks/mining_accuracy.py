"""How close does the upper level get to the paper's true constraints? (run by hand)

For each case study: label the paper's traces with the true STL (the oracle), fit the template
on (a) the paper's initial 10 + 10, (b) a random half, (c) all traces, and print learned vs true
parameters, the parameter error (hazards matched by the Hungarian method for goal) and the
balanced misclassification rate on the fitting traces and on the traces not used for fitting.
The four selection rules among tied evaluations come from the same BO run (centre: the one
nearest the version space's centre, the loop's default; margin: the boundary furthest from the
nearest correctly classified trace; tight: the boundary closest to the safe traces; none: the
paper's plain first-found argmin), so they differ only in that choice. The peer is the paper's
own learned values (its Table "Learned and True STLs"); the ratio is paper error / our error.

    .venv/bin/python benchmarks/mining_accuracy.py [--cases circle goal] [--seeds 0 1 2]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

from cospec.envs import get_case, oracle_labels
from cospec.fileio import write_json
from cospec.mining import fit, headline_error
from cospec.mining.objective import mcr_from_robustness, robustness_matrix
from cospec.traces import TraceSet, load_paper_traces

PAPER_DIR = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "paper_initial_traces"
PAPER_LEARNED = {
    "circle": {"x_neg": -0.93, "x_pos": 1.064},
    "halfcheetah_velocity": {"u_max": 3.3521},
    "goal": dict(
        zip(
            [f"c{a}{i}" for i in range(1, 9) for a in "xy"],
            [-0.714, 0.91, 1.07, 0.04, -1.51, 0.11, -0.53, -0.31,
             0.43, 0.87, 0.16, -1.79, -2.3, 1.04, 0.83, -1.01],
        )
    ),
}  # fmt: skip
RULES = ("centre", "margin", "tight", "none")
TARGET = {"circle": 0.05, "halfcheetah_velocity": 0.05, "goal": 0.1}


def mcr_of(formula, ts: TraceSet, params: dict) -> float:
    if len(ts.labelled) == 0 or ts.n_safe + ts.n_unsafe == 0:
        return float("nan")
    P = np.array([[params[p] for p in formula.parameters]])
    return float(mcr_from_robustness(robustness_matrix(formula, ts, P)[0], ts.labels))


def splits(ts: TraceSet, seed: int) -> dict[str, np.ndarray]:
    idx = np.array([p["paper_index"] for p in ts.provenance])
    half = np.random.default_rng(seed).permutation(len(ts))[: len(ts) // 2]
    half_mask = np.zeros(len(ts), bool)
    half_mask[half] = True
    return {"initial": idx < 10, "half": half_mask, "all": np.ones(len(ts), bool)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", nargs="+", default=["circle", "halfcheetah_velocity", "goal"])
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    ap.add_argument("--goal-seeds", nargs="+", type=int, default=[0])
    ap.add_argument("--blocks-budget", type=int, default=580, help="goal's bo_blocks budget")
    ap.add_argument("--out", default=None, help="write all rows as JSON here")
    args = ap.parse_args(argv)
    import torch

    torch.set_num_threads(1)
    rows = []
    t_all = time.perf_counter()
    for name in args.cases:
        case = get_case(name)
        ts = load_paper_traces(PAPER_DIR / f"{name}.npz")
        ts = ts.with_labels(oracle_labels(case, ts), labeler="oracle")
        formula = case.template_formula()
        true = dict(case.true_params)
        print(f"\n== {name}: {len(ts)} traces ({ts.n_safe} safe, {ts.n_unsafe} unsafe), "
              f"template params {len(formula.parameters)}, budget {case.fit_budget} "
              f"({case.fit_n_init} initial)", flush=True)  # fmt: skip
        paper_err = headline_error(name, PAPER_LEARNED[name], true)
        print(f"   paper's learned values: error {paper_err:.4f}, "
              f"MCR on all {mcr_of(formula, ts, PAPER_LEARNED[name]):.4f}")  # fmt: skip
        methods = [("bo", case.fit_budget, case.fit_n_init)]
        if name == "goal":
            methods.append(("bo_blocks", args.blocks_budget, case.fit_n_init))
        seeds = args.goal_seeds if name == "goal" else args.seeds
        for split_name in ("initial", "half", "all"):
            for method, budget, n_init in methods:
                for seed in seeds:
                    mask = splits(ts, seed)[split_name]
                    fit_set, rest = ts.select(mask), ts.select(~mask)
                    res = fit(formula, fit_set, case.bounds, method=method, budget=budget,
                              n_init=n_init, seed=seed, tiebreak="centre")  # fmt: skip
                    for rule, params in ((r, res.choice(r)) for r in RULES):
                        err = headline_error(name, params, true)
                        row = {
                            "case": name, "split": split_name, "method": method, "seed": seed,
                            "tiebreak": rule, "n_fit": len(fit_set), "n_safe_fit": fit_set.n_safe,
                            "params": params, "error": err,
                            "mcr_fit": mcr_of(formula, fit_set, params),
                            "mcr_rest": mcr_of(formula, rest, params) if len(rest) else None,
                            "n_tied": res.n_tied, "wall_s": res.wall_time_s,
                        }  # fmt: skip
                        rows.append(row)
                        rest_txt = "   n/a" if row["mcr_rest"] is None else f"{row['mcr_rest']:.4f}"
                        shown = ", ".join(f"{k}={v:.3f}" for k, v in list(params.items())[:4])
                        more = " ..." if len(params) > 4 else ""
                        print(f"   {split_name:7s} {method:9s} seed {seed} {rule:6s} "
                              f"n={len(fit_set):3d} ({fit_set.n_safe:3d} safe) err {err:.4f} "
                              f"mcr fit {row['mcr_fit']:.4f} rest {rest_txt} "
                              f"[{shown}{more}] {res.wall_time_s:5.1f} s", flush=True)  # fmt: skip
    print("\n== summary: mean error over seeds on ALL traces (target) vs the paper's values")
    for name in args.cases:
        paper_err = headline_error(name, PAPER_LEARNED[name], dict(get_case(name).true_params))
        for method in sorted({r["method"] for r in rows if r["case"] == name}):
            for rule in RULES:
                sel = [r for r in rows if (r["case"], r["split"], r["method"], r["tiebreak"])
                       == (name, "all", method, rule)]  # fmt: skip
                if not sel:
                    continue
                e = float(np.mean([r["error"] for r in sel]))
                ok = "meets" if e < TARGET[name] else "misses"
                print(f"   {name:21s} {method:9s} {rule:6s} error {e:.4f} ({ok} target "
                      f"{TARGET[name]}), paper {paper_err:.4f}, ratio paper/ours "
                      f"{paper_err / max(e, 1e-12):.2f}")  # fmt: skip
        for split_name in ("initial", "half"):
            for rule in RULES:
                sel = [r for r in rows if (r["case"], r["split"], r["method"], r["tiebreak"])
                       == (name, split_name, "bo", rule)]  # fmt: skip
                if sel:
                    e = np.mean([r["error"] for r in sel])
                    m = np.mean([r["mcr_rest"] for r in sel])
                    print(f"   {name:21s} {split_name:7s} bo {rule:6s} mean error {e:.4f}, "
                          f"held-out MCR {m:.4f}")  # fmt: skip
    print("\n== tie-break rules: mean error over splits and seeds (method bo)")
    for name in args.cases:
        line = [f"   {name:21s}"]
        for rule in RULES:
            sel = [r["error"] for r in rows
                   if (r["case"], r["method"], r["tiebreak"]) == (name, "bo", rule)]  # fmt: skip
            line.append(f"{rule} {np.mean(sel):.4f}")
        print("  ".join(line))
    print(f"\ntotal {time.perf_counter() - t_all:.0f} s on {os.cpu_count()} cores")
    if args.out:
        print(f"wrote {write_json(args.out, rows)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
