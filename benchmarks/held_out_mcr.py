"""Held-out balanced MCR of several runs' fits, on traces none of them was fitted to (run by hand).

For runs of one case made on different seeds (with or without baselines), each run's latest
fit (or fit ``--iteration K``) is scored on two held-out sets, both labelled by the case's true
formula (the oracle):

- ``paper``: the paper's own trace set of the case (``../shared/data/paper_initial_traces``,
  200-400 traces by other policies than ours; never fitted by cospec's runs, which make their
  own initial data);
- ``others``: every rollout of every iteration's pool of the *other* runs (their policies'
  rollouts, the noisy and steered ones included), which this run never saw;
- ``finals``: the final evaluation rollouts of every method (ours and the baselines trained
  beside it) of every run given, its own included: no run fits its final rollouts, so this is
  issue 12's held-out set, pooled over the seeds.

A run without baselines has only ours' final rollouts (``summary.json``'s held-out MCR): one
policy's, mostly safe; ``paper`` and ``others`` hold both classes in numbers. Prints per run
the labels its fit used, the mean matched centre error (hazard templates) or largest absolute
error, and the balanced MCR of the learned and of the true formula on each set (the true one is
0 by construction: a check), then the mean and worst over the runs.

    .venv/bin/python benchmarks/held_out_mcr.py RUN_DIR RUN_DIR ... [--iteration K] [--out F.json]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from cospec.envs import get_case, oracle_labels
from cospec.fileio import write_json
from cospec.loop.rundir import RunDir, read_json
from cospec.loop.settings import LoopSettings
from cospec.mining import FitResult, balanced_mcr, headline_error
from cospec.traces import TraceSet, load_paper_traces

PAPER_DIR = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "paper_initial_traces"


def _latest_fit(rd: RunDir, k: int | None) -> tuple[int, FitResult]:
    fits = sorted(rd.root.glob("iter_*/fit.json"))
    if k is not None:
        fits = [f for f in fits if f.parent.name == f"iter_{k:03d}"]
    if not fits:
        raise SystemExit(f"{rd.root} has no fit{'' if k is None else f' for iteration {k}'}")
    return int(fits[-1].parent.name.split("_")[1]), FitResult.load(fits[-1])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", help="run directories of one case")
    ap.add_argument("--iteration", type=int, default=None, help="score fit K, not the latest")
    ap.add_argument("--out", default=None, help="write the rows as JSON here")
    args = ap.parse_args(argv)
    rds = [RunDir(r) for r in args.runs]
    settings = [LoopSettings.from_dict(read_json(rd.settings)) for rd in rds]
    case = get_case(settings[0].case)
    if not case.has_truth:
        print(f"case {case.name} has no true formula to label held-out traces", file=sys.stderr)
        return 2
    truth = case.true_formula()

    def labelled(ts: TraceSet) -> TraceSet:
        return ts.with_labels(oracle_labels(case, ts), labeler="oracle")

    paper_file = PAPER_DIR / f"{case.name}.npz"
    paper = labelled(load_paper_traces(paper_file)) if paper_file.exists() else None
    pools = []  # each run's pool rollouts of every iteration, labelled once
    for rd in rds:
        files = sorted(rd.root.glob("iter_*/rollouts.npz"))
        pools.append(
            labelled(TraceSet.concat([TraceSet.load(f) for f in files])) if files else None
        )
    finals = [f for f in (rd.final_rollouts() for rd in rds) if f is not None]
    finals = labelled(TraceSet.concat(finals)) if finals else None
    rows = []
    for i, rd in enumerate(rds):
        k, result = _latest_fit(rd, args.iteration)
        others = [p for j, p in enumerate(pools) if j != i and p is not None]
        sets = {
            "paper": paper,
            "others": TraceSet.concat(others) if others else None,
            "finals": finals,
        }
        row = {"run": str(rd.root), "iteration": k, "labels": result.n_safe + result.n_unsafe,
               "fit_mcr": result.mcr,
               "error": headline_error(case.name, result.params, case.true_params)}  # fmt: skip
        learned = result.formula
        for name, ts in sets.items():
            if ts is None or len(ts) == 0:
                continue
            row[name] = {"traces": len(ts), "safe": ts.n_safe, "unsafe": ts.n_unsafe,
                         "mcr_learned": float(balanced_mcr(learned, ts)),
                         "mcr_true": float(balanced_mcr(truth, ts))}  # fmt: skip
        rows.append(row)
        held = "  ".join(
            f"{n} ({row[n]['safe']}/{row[n]['unsafe']}): {row[n]['mcr_learned']:.4f} "
            f"(true {row[n]['mcr_true']:.4f})"
            for n in sets if n in row
        )  # fmt: skip
        print(f"{rd.root.name}: fit {k}, {row['labels']} labels, rate {row['fit_mcr']:.4f}, "
              f"error {row['error']:.3f}; held-out MCR {held}", flush=True)  # fmt: skip
    for name in ("paper", "others", "finals"):
        vals = [r[name]["mcr_learned"] for r in rows if name in r]
        if vals:
            print(f"{name}: mean {sum(vals) / len(vals):.4f}, worst {max(vals):.4f}")
    errs = [r["error"] for r in rows]
    print(f"error: mean {sum(errs) / len(errs):.3f}, worst {max(errs):.3f}")
    if args.out:
        write_json(args.out, {"case": case.name, "rows": rows})
    return 0


if __name__ == "__main__":
    sys.exit(main())
