"""A 2-seed sweep on Ray vs the same two runs made one after the other (issue target: <= 0.6x).

Both sides run the same half-cheetah runs (quick preset, one torch thread per run, ours' loop
then both baselines) with `cospec` in a subprocess each; the sweep's local Ray has this
machine's cores and every run declares one CPU (`--env-cpus 0`: cospec steps the env in the
run's own process, between updates). Prints the wall times, their ratio, the load average
before and after (other jobs on the machine bias the ratio), and whether the sweep's summaries
equal the single runs' (wall time aside).

    .venv/bin/python benchmarks/sweep_speed.py [--first-steps 20000] [--episodes 10] [--out DIR]

Ray adds a fixed 10-20 s here (its own start, then starting its workers), so runs of a few
minutes each are needed for the ratio to say what a sweep of real runs gains.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

SEEDS = (0, 1)


def timed(argv: list[str]) -> float:
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "cospec", *argv], check=True, stdout=subprocess.DEVNULL)
    return time.perf_counter() - t0


def comparable(path: Path) -> dict:
    s = json.loads(path.read_text())
    s.pop("wall_time_s")
    return s


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--case", default="halfcheetah_velocity")
    ap.add_argument("--first-steps", type=int, default=20_000, help="ours' (single) iteration")
    ap.add_argument("--episodes", type=int, default=10, help="rollouts and final evaluations")
    ap.add_argument(
        "--out", type=Path, default=None, help="where the runs go (default: a temp dir)"
    )
    args = ap.parse_args()
    out = args.out or Path(tempfile.mkdtemp(prefix="sweep_speed_"))
    opts = ["--preset", "quick", "--max-iterations", "1", "--first-steps", str(args.first_steps),
            "--rollouts", str(args.episodes), "--eval-episodes", str(args.episodes),
            "--set", "torch_threads=1", "--quiet"]  # fmt: skip
    load0 = os.getloadavg()
    t_seq = 0.0
    for seed in SEEDS:
        t_seq += timed(["run", args.case, "--seed", str(seed), "--out", str(out / f"single-s{seed}"),
                        *opts])  # fmt: skip
    t_sweep = timed(["sweep", args.case, "--seeds", ",".join(map(str, SEEDS)), "--out",
                     str(out / "sweep"), "--env-cpus", "0", *opts])  # fmt: skip
    load1 = os.getloadavg()
    same = all(
        comparable(out / f"single-s{s}" / "summary.json")
        == comparable(next((out / "sweep").glob(f"*-s{s}")) / "summary.json")
        for s in SEEDS
    )
    print(f"cores: {os.cpu_count()}; load average before {load0[0]:.2f}, after {load1[0]:.2f} "
          f"(1 min), {load1[1]:.2f} (5 min)")  # fmt: skip
    print(f"two runs one after the other: {t_seq:7.1f} s")
    print(f"2-seed sweep on Ray:          {t_sweep:7.1f} s")
    print(f"ratio sweep / sequential:     {t_sweep / t_seq:7.2f}  (target <= 0.60)")
    print(f"summaries identical (wall time aside): {same}")
    print(f"runs in {out}")


if __name__ == "__main__":
    main()
