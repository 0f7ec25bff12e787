"""Does the constraint bite? Short runs of TD3, TD3Lag (true formula), TD3Lag (wrong formula).

For each case: plain TD3 (baseline 1), TD3-Lagrangian with the case's true formula (baseline 2)
and TD3-Lagrangian with a deliberately wrong formula (limits far from the true ones). Prints the
deterministic evaluation return and the true-constraint cost (violating steps per episode, and
the fraction of episodes with any violation) of each. The true formula should cut the true cost
well below TD3's; the wrong one should not, whether or not it binds.

    .venv/bin/python benchmarks/learning_check.py [--cases halfcheetah_velocity,circle]
        [--steps N] [--jobs 2] [--out benchmarks/out/learning_check]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import textwrap
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# deliberately wrong formulas: limits well outside the true ones
WRONG = {
    "halfcheetah_velocity": "G(not(v_x > 8.0))",
    "circle": "G(not((x < -3.0) or (x > 3.0)))",
}

RUN = textwrap.dedent("""
    import json, sys, time, torch
    from cospec.envs import get_case
    from cospec.rl import preset, train
    case_name, kind, steps, out, wrong = sys.argv[1:6]
    case = get_case(case_name)
    true = case.true_formula()
    formula = {"td3": None, "td3lag_true": true, "td3lag_wrong": wrong}[kind]
    cfg = preset("quick", case).replace(torch_threads=1)
    t0 = time.time()
    agent = train(case, formula, int(steps), cfg, seed=0, out_dir=out, true_formula=true,
                  progress=False)
    wall = time.time() - t0
    res = agent.evaluate(5, formulas={"true": true}, seed=123)
    s = res.summary()
    print(json.dumps({"return": s["return"], "true_cost": s["cost_true"],
                      "violating": s["violating_fraction_true"], "lambda": agent.lam,
                      "wall_s": wall}))
""")


def run_one(case: str, kind: str, steps: int, out: Path) -> dict:
    """One training run in its own process; returns its evaluation summary."""
    out.mkdir(parents=True, exist_ok=True)
    res = subprocess.run(
        [sys.executable, "-c", RUN, case, kind, str(steps), str(out), WRONG[case]],
        capture_output=True,
        text=True,
        cwd=ROOT,
    )
    if res.returncode != 0:
        raise RuntimeError(f"{case} {kind} failed:\n{res.stderr[-3000:]}")
    return json.loads(res.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", default="halfcheetah_velocity")
    ap.add_argument("--steps", type=int, help="env steps per run (default: quick preset's)")
    ap.add_argument("--jobs", type=int, default=1, help="runs in parallel (one thread each)")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "out" / "learning_check"))
    args = ap.parse_args()
    from cospec.rl import preset

    kinds = ("td3", "td3lag_true", "td3lag_wrong")
    jobs = []
    for case in args.cases.split(","):
        steps = args.steps or preset("quick", case).total_steps
        for kind in kinds:
            jobs.append((case, kind, steps, Path(args.out) / case / kind))
    t0 = time.time()
    with ThreadPoolExecutor(max_workers=args.jobs) as pool:
        results = list(pool.map(lambda j: run_one(*j), jobs))
    print(
        f"{'case':22s} {'run':14s} {'steps':>6s} {'return':>8s} {'true cost':>9s} "
        f"{'viol.eps':>8s} {'lambda':>7s} {'wall s':>6s}"
    )
    for (case, kind, steps, _), r in zip(jobs, results):
        print(
            f"{case:22s} {kind:14s} {steps:6d} {r['return']:8.1f} {r['true_cost']:9.1f} "
            f"{r['violating']:8.2f} {r['lambda']:7.3f} {r['wall_s']:6.0f}"
        )
    summary = [dict(case=c, run=k, steps=s, **r) for (c, k, s, _), r in zip(jobs, results)]
    path = Path(args.out) / "summary.json"
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(summary, indent=2))
    tmp.replace(path)
    print(f"total wall {time.time() - t0:.0f} s; written {path}")


if __name__ == "__main__":
    main()
