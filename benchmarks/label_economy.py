"""The paper's loop beside cospec's loop on the same seeds: labels, parameter error, held-out MCR.

Both loops run on the same case, preset and seeds with the oracle labeller:

- ``paper``: every rollout labelled (``queries="all"``), stop on alpha >= delta
  (``stop_rule="paper"``), BO alone (``fit_polish=False``), the last iteration's policy
  (``final_policy="last"``): Algorithm 1 as published;
- ``cospec``: the defaults: version-space queries from a pool plus a random alpha sample, stop
  on alpha >= delta and a narrow version space (or the label budget), BO + gradient polish.

Each run's directory is kept under ``--out`` and resumed if it is already there, so an
interrupted benchmark continues (and ``--only`` runs one side, e.g. on another machine). Per
run the script reports labels used (initial ones included), the final parameter error (max
absolute error; mean matched centre error for goal), the held-out balanced MCR of the learned
formula (the final rollouts of all three methods of that run, never fitted), the same on the
union of both loops' held-out rollouts of that seed (one common set), training env steps,
rollout env steps and iterations; then the mean and the worst over the seeds and the ratio of
the labels (paper / cospec). The issue's targets are printed beside them.

    .venv/bin/python benchmarks/label_economy.py halfcheetah_velocity --preset quick \\
        --seeds 0 1 2 --out runs/label_economy
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np

from cospec.cli.run_cmd import (
    add_baseline_workers_option,
    add_rollout_workers_option,
    baseline_workers,
    rollout_workers,
)

LOOPS = {
    "paper": {"queries": "all", "stop_rule": "paper", "fit_polish": False, "final_policy": "last"},
    "cospec": {},
}
TARGETS = {  # labels (initial 20 included), error, held-out MCR: the table
    "halfcheetah_velocity": (64, 0.03, 0.01),
    "circle": (94, 0.03, 0.01),
    "goal": (174, 0.1, 0.02),
}


def run_one(case_name: str, preset: str, seed: int, loop: str, out: Path, extra: dict,
            workers: dict[str, int]) -> dict:  # fmt: skip
    """One loop's summary: read if finished, else resumed or run (``workers``: run()'s
    baseline_workers and rollout_workers, which do not change the results)."""
    from cospec.envs import get_case
    from cospec.loop import run, settings_for

    if (out / "summary.json").exists():
        return json.loads((out / "summary.json").read_text())
    if (out / "settings.json").exists():
        return run(None, out, resume=True, progress=False, **workers)
    settings = settings_for(get_case(case_name), preset, seed=seed, **LOOPS[loop], **extra)
    return run(settings, out, progress=False, **workers)


def error_of(summary: dict) -> float | None:
    err = summary.get("parameter_error")
    if not err:
        return None
    return err["mean_group_error"] if "mean_group_error" in err else err["max_abs"]


def common_held_out_mcr(case_name: str, summary: dict, dirs: list[Path]) -> float | None:
    """Balanced MCR of ``summary``'s learned formula on the final rollouts of all ``dirs``."""
    from cospec import stl
    from cospec.loop.rundir import RunDir
    from cospec.mining import balanced_mcr
    from cospec.traces import TraceSet

    sets = [f for f in (RunDir(d).final_rollouts() for d in dirs) if f is not None]
    held = TraceSet.concat(sets).labelled if sets else None
    if held is None or len(held) == 0:
        return None
    f = stl.parse(summary["learned_formula"], summary["signals"])
    return float(balanced_mcr(f, held))


def row(loop: str, seed: int, s: dict, common: float | None) -> dict[str, Any]:
    return {
        "loop": loop,
        "seed": seed,
        "labels": s["labels_used"],
        "error": error_of(s),
        "held_out_mcr": s.get("mcr_learned"),
        "common_held_out_mcr": common,
        "train_env_steps": s["env_steps_total"],
        "rollout_env_steps": s.get("rollout_env_steps"),
        "iterations": s["iterations"],
        "stopped_because": s.get("stopped_because", "alpha" if s["converged"] else "max_iter"),
        "width": (s.get("version_space") or {}).get("max_width"),
    }


def _fmt(v: Any, digits: int = 4) -> str:
    if v is None:
        return "n/a"
    return f"{v:.{digits}f}" if isinstance(v, float) else f"{v:,}" if isinstance(v, int) else str(v)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("case", choices=sorted(TARGETS))
    ap.add_argument("--preset", default="quick", choices=("quick", "standard", "paper"))
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--out", type=Path, default=Path("runs/label_economy"))
    ap.add_argument("--only", choices=sorted(LOOPS), default=None, help="run one loop only")
    ap.add_argument("--label-budget", type=int, default=None, help="cospec's label budget")
    ap.add_argument("--no-baselines", action="store_true",
                    help="skip the baselines (faster; the held-out set is then ours alone)")  # fmt: skip
    ap.add_argument("--max-iterations", type=int, default=None)
    ap.add_argument("--json", type=Path, default=None, help="write the rows here")
    add_baseline_workers_option(ap)
    add_rollout_workers_option(ap)
    args = ap.parse_args()
    loops = [args.only] if args.only else list(LOOPS)
    workers = {"baseline_workers": baseline_workers(args), "rollout_workers": rollout_workers(args)}
    rows = []
    for seed in args.seeds:
        summaries, dirs = {}, []
        for loop in loops:
            extra: dict[str, Any] = {"max_iterations": args.max_iterations}
            if args.no_baselines:
                extra["baselines"] = False
            if loop == "cospec" and args.label_budget is not None:
                extra["label_budget"] = args.label_budget
            out = args.out / f"{args.case}-{args.preset}-s{seed}-{loop}"
            summaries[loop] = run_one(args.case, args.preset, seed, loop, out, extra, workers)
            dirs.append(out)
            print(f"{loop} seed {seed}: {summaries[loop]['stop_reason']}", flush=True)
        for loop, s in summaries.items():
            rows.append(row(loop, seed, s, common_held_out_mcr(args.case, s, dirs)))
    cols = ["labels", "error", "held_out_mcr", "common_held_out_mcr", "train_env_steps",
            "rollout_env_steps", "iterations", "stopped_because", "width"]  # fmt: skip
    print()
    print(f"{args.case}, preset {args.preset}, oracle labels, seeds {args.seeds}")
    print("| loop | seed | " + " | ".join(cols) + " |")
    print("|---" * (len(cols) + 2) + "|")
    for r in rows:
        print(f"| {r['loop']} | {r['seed']} | " + " | ".join(_fmt(r[c]) for c in cols) + " |")
    print()
    t_labels, t_err, t_mcr = TARGETS[args.case]
    for loop in loops:
        sel = [r for r in rows if r["loop"] == loop]
        for key, target in (("labels", t_labels), ("error", t_err), ("held_out_mcr", t_mcr)):
            vals = [r[key] for r in sel if r[key] is not None]
            if vals:
                print(f"{loop}: {key} mean {np.mean(vals):.4g}, worst {np.max(vals):.4g} "
                      f"(target <= {target})")  # fmt: skip
    if len(loops) == 2:
        lab = {lp: np.mean([r["labels"] for r in rows if r["loop"] == lp]) for lp in loops}
        print(f"labels paper / cospec: {lab['paper'] / lab['cospec']:.2f}x")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
