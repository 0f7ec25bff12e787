"""STL robustness throughput: cospec vs rtamt, side by side in one run.

For the paper's circle formula (2 parameters) and goal formula (8 circles of radius 0.4, 16
parameters) over 1000 traces x 500 steps, prints traces/s of rtamt (formula parsed once, one
trace at a time, as the paper's scripts do) and of cospec for one parameter vector, checks the
values are identical, and compares a batch of 100 parameter vectors with 100 single calls. The
``past`` case times a formula of past-time operators on the circle traces, at every step
(``robustness(..., at="all")`` against rtamt's whole output).

    .venv/bin/python benchmarks/stl_throughput.py [--traces 1000] [--steps 500] [--rtamt-traces 40]
        [--cases circle goal past] [--paper-traces DIR] [--cpu-time]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from cospec.stl import parse, robustness

PAPER = Path(__file__).resolve().parents[2] / "shared" / "data" / "paper_initial_traces"


PAST = (
    "historically[0:20](not((x < x_neg) or (x > x_pos))) and ((x > x_neg) since (y < x_pos))"
    " and once[0:50](rise(x > 0.0)) and (prev(y > x_neg) or s_prev(x < x_pos))"
)


def case_formula(name: str) -> tuple[str, dict[str, float]]:
    """The case's template and true parameter values (circle: 2, goal: 16 with radius 0.4;
    past: past-time operators with the circle's parameters)."""
    from cospec.envs import get_case

    if name == "past":
        return PAST, dict(get_case("circle").true_params)
    case = get_case(name)
    return case.template, dict(case.true_params)


def traces_for(
    name: str, n: int, T: int, rng: np.random.Generator, folder: Path = PAPER
) -> np.ndarray:
    """The paper's traces of that case, tiled to n and cut to T steps (random walks if absent)."""
    path = folder / f"{'circle' if name == 'past' else name}.npz"
    if not path.exists():
        print(f"  ({path} not found: random walks instead of the paper's traces)")
    if path.exists():
        with np.load(path) as d:
            pool = np.concatenate([d["safe"], d["unsafe"]])[:, :T]
        if pool.shape[1] == T:
            return pool[rng.integers(0, len(pool), size=n)]
    steps = rng.normal(scale=0.02, size=(n, T, 2))
    return np.cumsum(steps, axis=1)


def rtamt_values(
    text: str, values: dict, traces: np.ndarray, every_step: bool = False
) -> tuple[np.ndarray, float]:
    """rtamt's robustness at time 0 (or at every step) of each trace, and the seconds taken."""
    import rtamt

    bound = str(parse(text, ["x", "y"]).bind(values)).replace("G(", "always(")
    bound = _pow_for_rtamt(bound)
    spec = rtamt.StlDiscreteTimeSpecification()
    spec.declare_var("x", "float")
    spec.declare_var("y", "float")
    spec.spec = bound
    spec.parse()
    t0 = CLOCK()
    out = []
    for tr in traces:
        data = {"time": list(range(tr.shape[0])), "x": tr[:, 0].tolist(), "y": tr[:, 1].tolist()}
        result = spec.evaluate(data)
        out.append([v for _, v in result] if every_step else result[0][1])
    return np.array(out), CLOCK() - t0


def _pow_for_rtamt(text: str) -> str:
    """rtamt has pow(e, k) but no '**': rewrite '(e)**2' as 'pow((e), 2)'."""
    while "**2" in text:
        i = text.index("**2")
        depth, j = 0, i - 1
        while True:
            depth += text[j] == ")"
            depth -= text[j] == "("
            if depth == 0:
                break
            j -= 1
        text = text[:j] + "pow(" + text[j:i] + ", 2)" + text[i + 3 :]
    return text


CLOCK = time.perf_counter  # --cpu-time: time.process_time, steadier on a shared machine


def best_time(fn, repeat: int = 5) -> float:
    times = []
    for _ in range(repeat):
        t0 = CLOCK()
        fn()
        times.append(CLOCK() - t0)
    return min(times)


def bench_case(case: str, args: argparse.Namespace, rng: np.random.Generator) -> None:
    """Time one case, cospec beside rtamt, and print the figures."""
    text, truth = case_formula(case)
    X = traces_for(case, args.traces, args.steps, rng, args.paper_traces)
    f = parse(text, ["x", "y"])
    vec = np.array([truth[p] for p in f.parameters])
    every = {"at": "all"} if case == "past" else {}  # the circle and goal calls run on older cospec
    ours = robustness(f, X, params=vec, **every)
    ref, t_rtamt = rtamt_values(text, truth, X[: args.rtamt_traces], every_step=bool(every))
    identical = np.array_equal(ours[: args.rtamt_traces], ref)
    max_diff = float(np.max(np.abs(ours[: args.rtamt_traces] - ref)))
    rtamt_tps = args.rtamt_traces / t_rtamt
    t_single = best_time(lambda: robustness(f, X, params=vec, **every))
    ours_tps = args.traces / t_single
    P = vec + rng.uniform(-0.3, 0.3, size=(args.vectors, len(vec)))
    t_batch = best_time(lambda: robustness(f, X, params=P, **every), repeat=3)
    t_loop = best_time(lambda: [robustness(f, X, params=p, **every) for p in P], repeat=1)
    print(
        f"== {case}: {len(f.parameters)} parameters, {args.traces} traces x {args.steps} steps"
        + (", every step" if every else "")
    )
    print(f"  rtamt         {rtamt_tps:12.0f} traces/s  ({args.rtamt_traces} traces timed)")
    print(f"  cospec        {ours_tps:12.0f} traces/s  (one parameter vector)")
    print(f"  ratio         {ours_tps / rtamt_tps:12.0f} x rtamt")
    print(f"  identical to rtamt: {identical} (max |diff| {max_diff:.3g})")
    print(
        f"  {args.vectors} vectors: batch {t_batch * 1e3:.1f} ms, {args.vectors} single calls "
        f"{t_loop * 1e3:.1f} ms -> {t_loop / t_batch:.1f}x faster per vector batched"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--traces", type=int, default=1000)
    ap.add_argument("--steps", type=int, default=500)
    ap.add_argument("--rtamt-traces", type=int, default=40, help="traces timed with rtamt")
    ap.add_argument("--vectors", type=int, default=100)
    ap.add_argument("--cases", nargs="+", default=["circle", "goal", "past"])
    ap.add_argument("--paper-traces", type=Path, default=PAPER, help="folder of <case>.npz")
    ap.add_argument(
        "--cpu-time",
        action="store_true",
        help="time by process CPU time (both sides), not wall clock: steadier under contention",
    )
    args = ap.parse_args()
    if args.cpu_time:
        global CLOCK
        CLOCK = time.process_time
    rng = np.random.default_rng(0)
    for case in args.cases:
        bench_case(case, args, rng)


if __name__ == "__main__":
    main()
