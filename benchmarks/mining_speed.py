"""How long does one upper-level fit take? The 16-parameter goal fit (run by hand).

500 traces of 1000 steps (the paper's 200 goal traces plus 300 jittered copies), labelled by
the true STL; budget 100 evaluations (20 initial Sobol points, 80 sequential GP + EI steps).
Prints the time spent in objective evaluations and in the BO machinery (GP fits and
acquisition optimisation) separately, for:

- cospec: batched numpy robustness; each GP warm-started from the previous step's
  hyper-parameters, which are re-optimised every 5 steps;
- the plain loop (peer for the BO machinery): BoTorch's defaults, hyper-parameters fitted from
  scratch every step and L-BFGS iterations uncapped, as in MEASUREMENTS.md;
- rtamt (peer for the objective, as the paper's scripts evaluate it): one trace at a time;
  timed on a sample of traces and candidates and scaled to the fit's 100 x 500 evaluations.

    .venv/bin/python benchmarks/mining_speed.py [--threads 1] [--skip-plain] [--rtamt-traces 20]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

from cospec.envs import get_case, oracle_labels
from cospec.mining import fit
from cospec.mining.bo import BOSettings
from cospec.traces import TraceSet, load_paper_traces

PAPER_DIR = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "paper_initial_traces"


def goal_traces(n: int, seed: int = 0) -> TraceSet:
    """The paper's goal traces, topped up to ``n`` with jittered copies, oracle-labelled."""
    base = load_paper_traces(PAPER_DIR / "goal.npz")
    rng = np.random.default_rng(seed)
    pick = rng.integers(len(base), size=max(0, n - len(base)))
    jitter = rng.normal(scale=0.05, size=(len(pick), 1, 2)) + rng.normal(
        scale=0.01, size=(len(pick), base.T, 2)
    )
    extra = TraceSet(base.signals, base.traces[pick] + jitter, provenance={"source": "jitter"})
    ts = TraceSet.concat([base, extra]).select(np.arange(n))
    return ts.with_labels(oracle_labels("goal", ts), labeler="oracle")


def rtamt_seconds_per_trace(case, ts: TraceSet, n_traces: int, n_cand: int, seed: int) -> float:
    """Seconds rtamt takes per (candidate, trace), spec parsed once per candidate."""
    import rtamt

    rng = np.random.default_rng(seed)
    lo = np.array([case.bounds[p][0] for p in case.parameters])
    hi = np.array([case.bounds[p][1] for p in case.parameters])
    t = 0.0
    for _ in range(n_cand):
        p = lo + rng.random(lo.size) * (hi - lo)
        discs = [
            f"(sqrt(pow(x - ({p[2 * i]!r}), 2) + pow(y - ({p[2 * i + 1]!r}), 2)) < 0.4)"
            for i in range(8)
        ]
        spec = rtamt.StlDiscreteTimeSpecification()
        spec.declare_var("x", "float")
        spec.declare_var("y", "float")
        spec.spec = "always(not(" + " or ".join(discs) + "))"
        spec.parse()
        t0 = time.perf_counter()
        for tr in ts.traces[:n_traces]:
            steps = list(range(tr.shape[0]))
            spec.evaluate({"time": steps, "x": tr[:, 0].tolist(), "y": tr[:, 1].tolist()})
        t += time.perf_counter() - t0
    return t / (n_cand * n_traces)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--traces", type=int, default=500)
    ap.add_argument("--budget", type=int, default=100)
    ap.add_argument("--n-init", type=int, default=20)
    ap.add_argument("--threads", type=int, default=1, help="torch threads (this machine: 2 cores)")
    ap.add_argument("--skip-plain", action="store_true", help="skip the plain-loop peer")
    ap.add_argument("--rtamt-traces", type=int, default=20)
    ap.add_argument("--rtamt-candidates", type=int, default=2)
    args = ap.parse_args(argv)
    import torch

    torch.set_num_threads(args.threads)
    case = get_case("goal")
    ts = goal_traces(args.traces)
    print(f"goal fit: {len(ts)} traces x {ts.T} steps ({ts.n_safe} safe), 16 parameters, "
          f"budget {args.budget} ({args.n_init} initial), torch threads {args.threads}, "
          f"{os.cpu_count()} cores", flush=True)  # fmt: skip
    runs = {"cospec": BOSettings(torch_threads=args.threads)}
    if not args.skip_plain:
        runs["plain loop"] = BOSettings(
            torch_threads=args.threads,
            warm_start=False,
            refit_every=1,
            gp_maxiter=15000,  # scipy's L-BFGS default, as fit_gpytorch_mll runs it
            acq_maxiter=200,  # optimize_acqf's default
            local_frac=0.0,
        )
    timings = {}
    for label, settings in runs.items():
        res = fit(case.template_formula(), ts, case.bounds, budget=args.budget,
                  n_init=args.n_init, seed=0, settings=settings)  # fmt: skip
        t = res.timing
        timings[label] = (t["objective_s"], t["model_s"], res.wall_time_s)
        print(f"  {label:10s} objective {t['objective_s']:6.2f} s   BO machinery "
              f"{t['model_s']:6.2f} s ({int(t['gp_fits'])} GP fits)   total {res.wall_time_s:6.2f} s"
              f"   best MCR {res.mcr:.4f}", flush=True)  # fmt: skip
    per = rtamt_seconds_per_trace(case, ts, args.rtamt_traces, args.rtamt_candidates, 0)
    rt_obj = per * args.budget * len(ts)
    print(f"  rtamt      {per * 1e3:.2f} ms per trace and candidate "
          f"({args.rtamt_traces} traces x {args.rtamt_candidates} candidates timed) -> objective "
          f"{rt_obj:.0f} s for {args.budget} x {len(ts)}")  # fmt: skip
    ours_obj, ours_model, ours_total = timings["cospec"]
    print(f"ratio objective:    rtamt / cospec = {rt_obj / ours_obj:.0f}x")
    if "plain loop" in timings:
        print(
            f"ratio BO machinery: plain loop / cospec = {timings['plain loop'][1] / ours_model:.1f}x"
        )
    print(f"ratio whole fit:    (rtamt objective + cospec BO) / cospec = "
          f"{(rt_obj + ours_model) / ours_total:.1f}x")  # fmt: skip
    verdict = "meets" if ours_total < 60 else "misses"
    print(f"cospec whole fit {ours_total:.1f} s: {verdict} the target of well under a minute")
    return 0


if __name__ == "__main__":
    sys.exit(main())
