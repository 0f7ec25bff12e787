"""Labelling speed: the oracle against rtamt, the cost of durable labels, the page's latency.

Run by hand (not by pytest):

    .venv/bin/python benchmarks/labeling_speed.py [--rollouts 50] [--steps 500] [--labels 200]

1. Oracle labelling of one iteration's rollouts (circle case, true formula): cospec's
   OracleLabeler against rtamt 0.4.10 with the spec parsed once and each trace evaluated in turn
   (what the paper's scripts do). The labels must agree.
2. Recording one label: cospec's log append (fcntl lock, one write, fsync) against a plain
   append without lock or fsync: what durability costs per label.
3. The page: a label POST round trip and a plot, first rendered and then served from disk,
   over real HTTP to the server in this process. No peer: absolute figures.
Synthetic paths shaped like Point-robot circling (seeded), so no simulator is needed.
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np


def circling(n: int, T: int, seed: int = 0):
    from cospec.traces import TraceSet

    rng = np.random.default_rng(seed)
    t = np.arange(T)
    out = []
    for _ in range(n):
        r, w, ph = rng.uniform(0.6, 1.7), rng.uniform(0.012, 0.03), rng.uniform(0, 2 * np.pi)
        ramp = np.minimum(1.0, t / 60)
        x = r * ramp * np.cos(w * t + ph) + rng.normal(0, 0.004, T).cumsum()
        out.append(np.stack([x, r * ramp * np.sin(w * t + ph)], -1))
    return TraceSet(["x", "y"], np.array(out))


def best_of(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def bench_oracle(ts, repeat: int) -> None:
    import rtamt

    from cospec.envs import get_case
    from cospec.labeling import OracleLabeler

    case = get_case("circle")
    oracle = OracleLabeler(case.true_formula())
    p = case.true_params

    def ours():
        return oracle.label(ts, None)

    def peer():
        spec = rtamt.StlDiscreteTimeSpecification()
        spec.declare_var("x", "float")
        spec.spec = f"always(not((x < ({p['x_neg']!r})) or (x > ({p['x_pos']!r}))))"
        spec.parse()
        labels = []
        for tr in ts.traces:
            rob = spec.evaluate({"time": list(range(tr.shape[0])), "x": tr[:, 0].tolist()})
            labels.append(rob[0][1] > 0)
        return np.array(labels)

    assert np.array_equal(ours(), peer()), "oracle and rtamt disagree"
    t_ours, t_peer = best_of(ours, repeat), best_of(peer, max(1, repeat // 3))
    n = len(ts)
    print(f"\n1. oracle labelling, {n} rollouts x {ts.traces.shape[1]} steps (labels agree)")
    print(f"   cospec OracleLabeler: {t_ours * 1e3:9.2f} ms per batch")
    print(f"   rtamt, parsed once:   {t_peer * 1e3:9.2f} ms per batch")
    print(f"   ratio rtamt / ours:   {t_peer / t_ours:9.1f}x")


def bench_append(n_labels: int, tmp: Path) -> None:
    from cospec.labeling.store import LabelLog

    log = LabelLog(tmp / "labels.jsonl", n=50)
    t0 = time.perf_counter()
    for k in range(n_labels):
        log.append(k % 50, "safe" if k % 3 else "unsafe", "bench")
    ours = (time.perf_counter() - t0) / n_labels
    plain = tmp / "plain.jsonl"
    t0 = time.perf_counter()
    for k in range(n_labels):
        with open(plain, "a") as fh:
            fh.write(f'{{"index": {k % 50}, "label": "safe", "labeller": "bench"}}\n')
    peer = (time.perf_counter() - t0) / n_labels
    print(f"\n2. recording one label ({n_labels} appends)")
    print(f"   cospec log (lock + fsync):   {ours * 1e6:9.1f} us per label")
    print(f"   plain append (no fsync):     {peer * 1e6:9.1f} us per label")
    print(f"   ratio ours / plain:          {ours / peer:9.1f}x (the price of surviving a crash)")


def bench_page(ts, n_labels: int, tmp: Path) -> None:
    import httpx

    from cospec.labeling import LabelContext
    from cospec.labeling.protocol import open_batch
    from cospec.labeling.web import LabelServer

    scene = {"kind": "xy", "xlim": [-2, 2], "ylim": [-2, 2], "circle_radius": 1.5,
             "walls_x": [-1.125, 1.125], "hazards": []}  # fmt: skip
    open_batch(ts, LabelContext(tmp / "run", 1, "circle", scene, labeller="bench"))
    with (
        LabelServer(tmp / "run", port=0) as srv,
        httpx.Client(base_url=f"http://127.0.0.1:{srv.port}") as c,
    ):
        c.get("/api/iter/1/state")
        lat = []
        for k in range(n_labels):
            t0 = time.perf_counter()
            r = c.post("/api/iter/1/label", json={"index": k % len(ts), "label": "safe"})
            lat.append(time.perf_counter() - t0)
            r.raise_for_status()
        first, cached = [], []
        for i in range(min(5, len(ts))):
            t0 = time.perf_counter()
            c.get(f"/api/iter/1/trace/{i}/plot.png").raise_for_status()
            first.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            c.get(f"/api/iter/1/trace/{i}/plot.png").raise_for_status()
            cached.append(time.perf_counter() - t0)
    lat_ms = sorted(x * 1e3 for x in lat)
    print(f"\n3. the page over HTTP ({n_labels} label POSTs, 5 plots)")
    print(f"   label round trip: median {statistics.median(lat_ms):.2f} ms, "
          f"p95 {lat_ms[int(0.95 * len(lat_ms)) - 1]:.2f} ms")  # fmt: skip
    print(f"   plot, first view: median {statistics.median(first) * 1e3:.0f} ms (rendered)")
    print(f"   plot, again:      median {statistics.median(cached) * 1e3:.2f} ms (from disk)")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rollouts", type=int, default=50, help="traces per batch (paper: 50)")
    ap.add_argument("--steps", type=int, default=500, help="steps per trace (circle: 500)")
    ap.add_argument("--labels", type=int, default=200, help="labels recorded in 2. and 3.")
    ap.add_argument("--repeat", type=int, default=9)
    args = ap.parse_args(argv)
    os.environ.setdefault("MPLBACKEND", "Agg")
    ts = circling(args.rollouts, args.steps)
    print(f"labelling benchmark · {os.cpu_count()} CPUs · load average {os.getloadavg()[0]:.2f}")
    bench_oracle(ts, args.repeat)
    with tempfile.TemporaryDirectory() as d:
        bench_append(args.labels, Path(d))
        bench_page(ts, args.labels, Path(d))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
