"""Where does the loop's first fit land, under each tie-break rule? (run by hand)

The loop's first formula comes from its initial data alone: 10 safe + 10 unsafe traces made by
``cospec.envs.initial_traces`` for the run's seed and labelled by the oracle. Those traces leave
a wide set of parameters that classify them equally well (the version space), and the tie-break
rule picks the point of it the first policy trains under. This script makes the initial data the
loop makes for each seed, fits it as the loop does (BO + polish + version space, the loop's fit
seed), and prints, per rule, the learned parameters and the largest error against the true ones.
All rules choose among the evaluations of one fit, so they differ only in that choice. The
peer is the paper's plain first-found argmin (rule "none").

    .venv/bin/python benchmarks/first_fit.py [--cases circle halfcheetah_velocity] [--seeds 0 1 2]
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

from cospec.envs import get_case, initial_traces
from cospec.fileio import write_json
from cospec.loop.algorithm import FIT_SEED
from cospec.mining import fit, parameter_error
from cospec.mining.problem import TIEBREAKS


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", nargs="+", default=["circle", "halfcheetah_velocity"])
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    ap.add_argument("--out", default=None, help="write all rows as JSON here")
    args = ap.parse_args(argv)
    rows = []
    t_all = time.perf_counter()
    for name in args.cases:
        case = get_case(name)
        true = dict(case.true_params)
        print(f"\n== {name}: true {true}", flush=True)
        for seed in args.seeds:
            data = initial_traces(case, n_safe=10, n_unsafe=10, seed=seed)
            res = fit(case.template, data, case.bounds, method=case.fit_method,
                      budget=case.fit_budget, n_init=case.fit_n_init, seed=seed * FIT_SEED + 1,
                      polish=True, tiebreak="centre")  # fmt: skip
            width = res.version_space["width"]
            print(f"   seed {seed}: version space " + ", ".join(
                f"{p} [{res.version_space['lo'][p]:.3f}, {res.version_space['hi'][p]:.3f}]"
                for p in width), flush=True)  # fmt: skip
            for rule in TIEBREAKS:
                params = res.choice(rule)
                err = parameter_error(None, params, true)["max_abs"]
                rows.append({"case": name, "seed": seed, "rule": rule, "params": params,
                             "max_error": err, "width": width})  # fmt: skip
                shown = ", ".join(f"{p}={v:.3f}" for p, v in params.items())
                print(f"      {rule:6s} {shown:34s} max error {err:.3f}", flush=True)
    print("\n== mean (worst) max error over seeds")
    for name in args.cases:
        line = [f"   {name:21s}"]
        for rule in TIEBREAKS:
            e = [r["max_error"] for r in rows if (r["case"], r["rule"]) == (name, rule)]
            line.append(f"{rule} {np.mean(e):.3f} ({np.max(e):.3f})")
        print("  ".join(line))
    print(f"\ntotal {time.perf_counter() - t_all:.0f} s on {os.cpu_count()} cores")
    if args.out:
        print(f"wrote {write_json(args.out, rows)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
