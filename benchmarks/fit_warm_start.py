"""Does a fit that starts from the loop's previous fit land closer? (run by hand)

Takes a finished run directory and one of its iterations K >= 2, rebuilds the labels fit K was
made from (the initial data and the labels of iterations 1 .. K-1), and fits them as the loop
does (the run's method, budget, polish, tie-break and version space) for several fit seeds,
once from scratch (the paper's way, and the loop's before ``fit_warm_start``) and once started
from fit K-1 and the first 15 members of its version space (the loop's way now). Prints the
rate and, where the case has true parameters, the error of each fit (mean matched centre error
for hazard templates, else the largest absolute error).

With ``--hop-candidates N [N ...]`` the variants are instead fits from scratch whose polish hops
try N random places per block (``PolishSettings.hop_candidates``), one per N.

    .venv/bin/python benchmarks/fit_warm_start.py RUN_DIR K [--seeds 7 1007 2007]
        [--hop-candidates 64 1024] [--out F.json]
"""

from __future__ import annotations

import argparse
import sys
import time

from cospec.envs import get_case
from cospec.fileio import write_json
from cospec.loop.algorithm import FIT_SEED, Run
from cospec.loop.rundir import RunDir, read_json
from cospec.loop.settings import LoopSettings
from cospec.mining import FitResult, PolishSettings, VersionSpaceSettings, fit, headline_error
from cospec.traces import TraceSet


def _error(case, params) -> float | None:
    return headline_error(case.name, params, case.true_params) if case.has_truth else None


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run_dir")
    ap.add_argument("k", type=int, help="the iteration whose fit is redone (>= 2)")
    ap.add_argument("--seeds", nargs="+", type=int, default=None,
                    help="fit seeds (default: the loop's, then two others)")  # fmt: skip
    ap.add_argument("--hop-candidates", nargs="+", type=int, default=None,
                    help="compare fits from scratch with these polish hop candidates instead")  # fmt: skip
    ap.add_argument("--out", default=None, help="write the rows as JSON here")
    args = ap.parse_args(argv)
    rd = RunDir(args.run_dir)
    s = LoopSettings.from_dict(read_json(rd.settings))
    case = get_case(s.case)
    if args.k < 2 or not (rd.iteration(args.k - 1) / "fit.json").exists():
        print(f"needs k >= 2 with iter_{args.k - 1:03d}/fit.json in {rd.root}", file=sys.stderr)
        return 2
    data = TraceSet.load(rd.initial)
    for j in range(1, args.k):
        data = data.append(TraceSet.load(rd.iteration(j) / "labelled.npz"))
    run = Run(LoopSettings(**{**s.to_dict(), "fit_warm_start": True}), rd.root, progress=False)
    starts = run.fit_starts(args.k)
    loop_seed = s.seed * FIT_SEED + args.k
    seeds = args.seeds or [loop_seed, loop_seed + 1000, loop_seed + 2000]
    previous = FitResult.load(rd.iteration(args.k - 1) / "fit.json")
    print(f"{rd.root} fit {args.k}: {data.n_labelled} labels; fit {args.k - 1} "
          f"{_error(case, previous.params):.3f} off", flush=True)  # fmt: skip
    if args.hop_candidates:
        variants = [(f"hops{n}", None, PolishSettings(hop_candidates=n))
                    for n in args.hop_candidates]  # fmt: skip
    else:
        variants = [("cold", None, s.fit_polish), ("warm", starts, s.fit_polish)]
    rows = []
    for seed in seeds:
        for way, st, polish in variants:
            t0 = time.perf_counter()
            res = fit(
                case.template_formula(), data, case.bounds, method=s.fit_method,
                budget=s.fit_budget, n_init=s.fit_n_init, seed=seed, polish=polish,
                tiebreak=s.fit_tiebreak,
                version_space=VersionSpaceSettings(tolerance=float(s.version_tolerance),
                                                   keep=s.version_members),
                starts=st,
            )  # fmt: skip
            row = {"seed": seed, "start": way, "mcr": res.mcr, "error": _error(case, res.params),
                   "wall_s": time.perf_counter() - t0}  # fmt: skip
            rows.append(row)
            print(f"seed {seed:5d} {way}: rate {res.mcr:.4f}  error {row['error']:.3f}  "
                  f"{row['wall_s']:.0f} s", flush=True)  # fmt: skip
    for way, _, _ in variants:
        errs = [r["error"] for r in rows if r["start"] == way and r["error"] is not None]
        zero = sum(r["mcr"] == 0.0 for r in rows if r["start"] == way)
        if errs:
            print(f"{way}: mean error {sum(errs) / len(errs):.3f}, worst {max(errs):.3f}, "
                  f"rate 0 in {zero} of {len(errs)}")  # fmt: skip
    if args.out:
        write_json(args.out, {"run": str(rd.root), "k": args.k, "rows": rows})
    return 0


if __name__ == "__main__":
    sys.exit(main())
