"""Does ``precision bf16`` learn what float32 learns? The same trainings in both, side by side.

For each case and seed, trains baseline 2 (TD3-Lagrangian on the case's true formula) twice with
``cospec train``, once with ``--set precision=fp32`` and once with ``--set precision=bf16``, at
the paper's 256x256 networks (``--width``), one torch thread each, the two precisions of a seed
side by side so that they share the machine alike. Each training ends with 10 deterministic
episodes (``cospec train --eval-episodes 10``) scored by the true formula. Reported per run:
return, true cost per episode, the fraction of episodes with a violating step, the last lambda,
wall time and env steps/s while learning; per case the means over seeds and bf16's speed-up.

A run whose directory already holds ``eval.json`` is not trained again, so an interrupted
check resumes where it stopped. Writes ``precision_check.json`` and ``precision_check.md``
under ``--out``.

    .venv/bin/python benchmarks/precision_check.py [--cases halfcheetah_velocity,circle]
        [--seeds 0,1] [--width 256] [--out runs/precision_check]
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PRECISIONS = ("fp32", "bf16")
# preset and env steps per case: long enough that baseline 2 does its task safely
BUDGETS = {"halfcheetah_velocity": ("quick", 80_000), "circle": ("standard", 100_000)}


def command(case: str, precision: str, seed: int, width: int, out: Path) -> list[str]:
    """The ``cospec train`` command of one run."""
    preset, steps = BUDGETS[case]
    return [
        sys.executable, "-m", "cospec", "train", case, "--algo", "td3lag", "--formula", "true",
        "--preset", preset, "--steps", str(steps), "--set", f"hidden_sizes=({width},{width})",
        "--set", f"precision={precision}", "--set", "torch_threads=1", "--seed", str(seed),
        "--eval-episodes", "10", "--no-progress", "--out", str(out),
    ]  # fmt: skip


def train(case: str, precision: str, seed: int, width: int, out: Path) -> dict:
    """One run (skipped where ``out/eval.json`` exists); its figures."""
    if not (out / "eval.json").exists():
        env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
        cmd = command(case, precision, seed, width, out)
        res = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, env=env)
        if res.returncode != 0:
            raise RuntimeError(f"{case} {precision} seed {seed} failed:\n{res.stderr[-3000:]}")
    return figures(out)


def figures(out: Path) -> dict:
    """Evaluation and speed of a finished run directory."""
    ev = json.loads((out / "eval.json").read_text())
    rows = list(csv.DictReader(open(out / "metrics.csv")))
    starts = json.loads((out / "train_config.json").read_text())["config"]["learning_starts"]
    # the epochs after the first one that reaches learning_starts: each of their steps learns
    learning = [r for p, r in zip(rows, rows[1:]) if int(p["env_steps"]) >= starts]
    rates = [float(r["steps_per_s"]) for r in learning if r["steps_per_s"]]
    return {
        "return": ev["eval"]["return"],
        "true_cost": ev["eval"]["cost_true"],
        "violating": ev["eval"]["violating_fraction_true"],
        "lambda": ev["lambda"],
        "wall_s": float(rows[-1]["wall_s"]),
        "steps_per_s": sum(rates) / len(rates) if rates else None,
    }


def table(results: dict, width: int) -> str:
    """The Markdown report."""
    lines = [
        f"# fp32 against bf16: baseline 2 at {width}x{width}, side by side",
        "",
        "Written by `benchmarks/precision_check.py`; each run is the command below with "
        "`--set precision=fp32` or `bf16`.",
        "",
    ]
    for case, seeds in results.items():
        preset, steps = BUDGETS[case]
        words = command(case, "P", 0, width, Path("DIR"))[3:]  # after "python -m cospec"
        words = [f'"{w}"' if "(" in w else w for w in words]  # as a shell takes it
        words[words.index("--seed") + 1] = "S"
        lines += [f"## {case} ({preset} preset, {steps} env steps)", ""]
        lines += [f"`cospec {' '.join(words)}`", ""]
        lines += [
            "| seed | precision | return | true cost / ep | violating episodes | lambda "
            "| wall | env steps/s |",
            "|---|---|---|---|---|---|---|---|",
        ]
        for seed, runs in seeds.items():
            for prec, r in runs.items():
                lines.append(
                    f"| {seed} | {prec} | {r['return']:.1f} | {r['true_cost']:.2f} "
                    f"| {r['violating']:.0%} | {r['lambda']:.3g} | {r['wall_s']:.0f} s "
                    f"| {r['steps_per_s']:.0f} |"
                )
        mean = {
            p: {k: sum(s[p][k] for s in seeds.values()) / len(seeds) for k in ("return",
                "true_cost", "wall_s")}
            for p in PRECISIONS
        }  # fmt: skip
        lines += [
            "",
            f"Means over {len(seeds)} seed(s): fp32 return {mean['fp32']['return']:.1f} at "
            f"{mean['fp32']['true_cost']:.2f}, bf16 {mean['bf16']['return']:.1f} at "
            f"{mean['bf16']['true_cost']:.2f}; bf16 took "
            f"{mean['bf16']['wall_s'] / mean['fp32']['wall_s']:.2f} of fp32's wall time.",
            "",
        ]
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", default="halfcheetah_velocity,circle")
    ap.add_argument("--seeds", default="0,1")
    ap.add_argument("--width", type=int, default=256, help="hidden width of every network")
    ap.add_argument("--out", type=Path, default=ROOT / "runs" / "precision_check")
    args = ap.parse_args()
    cases = [c.strip() for c in args.cases.split(",") if c.strip()]
    for case in cases:
        if case not in BUDGETS:
            raise SystemExit(f"--cases: {case!r} is not one of {sorted(BUDGETS)}")
    seeds = [int(s) for s in args.seeds.split(",") if s.strip()]
    results: dict = {}
    for case in cases:
        results[case] = {}
        for seed in seeds:
            print(f"{case} seed {seed}: fp32 and bf16 side by side ...", flush=True)
            with ThreadPoolExecutor(max_workers=len(PRECISIONS)) as pool:
                futures = {
                    p: pool.submit(
                        train, case, p, seed, args.width, args.out / f"{case}_{p}_s{seed}"
                    )
                    for p in PRECISIONS
                }
                results[case][seed] = {p: f.result() for p, f in futures.items()}
            for p, r in results[case][seed].items():
                print(f"  {p}: return {r['return']:.1f}, true cost {r['true_cost']:.2f}, "
                      f"wall {r['wall_s']:.0f} s", flush=True)  # fmt: skip
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "precision_check.json").write_text(json.dumps(results, indent=1))
    report = table(results, args.width)
    (args.out / "precision_check.md").write_text(report)
    print(report)


if __name__ == "__main__":
    main()
