"""Does the constraint bite, and does the policy still do its task? Multipliers side by side.

For one case, trains in separate processes (``--jobs`` at a time, one torch thread each), all
with the same env steps and seeds:

- ``td3``: plain TD3 (baseline 1);
- ``paper``: TD3-Lagrangian with the true formula as the paper trains it: the indicator cost,
  cost limit 0, the gradient multiplier (Adam);
- ``pid_d0``: the PID multiplier at cost limit 0 with the indicator cost;
- ``lagrange_margin``: the gradient multiplier on the preset's tightened cost and limit;
- ``pid_margin``: the preset's default (PID on the tightened cost with a small limit);
- ``pid_hinge``: the same with the dense hinge cost;
- ``wrong``: the preset's default with a deliberately wrong formula;
- ``omnisafe_td3lag`` / ``omnisafe_td3pid`` (``--omnisafe``): OmniSafe 0.5.0's TD3Lag and
  TD3PID on the environment's own cost with OmniSafe's defaults (cost limit 25), in
  ``.venv-omnisafe`` (created on first use, as in train_throughput.py).

Every cospec row is scored on 10 deterministic episodes by the true formula: return, violating
steps per episode and the fraction of episodes with any violation (a labeller calls those
unsafe), plus the largest and the last lambda. OmniSafe rows give its own deterministic test
episode of the last epoch, and its last logged epoch of the exploring policy. Writes ``summary.json``, ``learning_check.md`` and ``curves.png`` (return,
true cost and lambda over training) under ``--out``.

    .venv/bin/python benchmarks/learning_check.py --case halfcheetah_velocity [--steps N]
        [--seed 0] [--jobs 2] [--variants td3,paper,...] [--omnisafe] [--preset quick]
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import subprocess
import sys
import tempfile
import textwrap
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

# deliberately wrong formulas: limits well outside the true ones
WRONG = {
    "halfcheetah_velocity": "G(not(v_x > 8.0))",
    "circle": "G(not((x < -3.0) or (x > 3.0)))",
    "goal": None,
}
# TD3Config changes on top of the preset, per variant (None: the variant is plain TD3)
PAPER = {"multiplier": "lagrange", "cost_limit": 0.0, "cost_margin": 0.0}
VARIANTS = {
    "td3": None,
    "paper": PAPER,
    "pid_d0": {"multiplier": "pid", "cost_limit": 0.0, "cost_margin": 0.0},
    "lagrange_margin": {"multiplier": "lagrange"},
    "pid_margin": {},
    "pid_hinge": {"cost_shape": "hinge"},
    "wrong": {},
}
OMNISAFE = {"omnisafe_td3lag": "TD3Lag", "omnisafe_td3pid": "TD3PID"}
# OmniSafe's published off-policy benchmark (d = 25, 5 seeds; 3e6 steps for the navigation
# tasks, 1e6 for HalfCheetahVelocity): return / cost, a fixed reference
PUBLISHED = {
    "circle": {"TD3Lag": (83.07, 7.83), "TD3PID": (70.95, 0.00), "TD3": (115.15, 391.0)},
    "goal": {"TD3Lag": (25.27, 28.00), "TD3PID": (18.76, 12.17), "TD3": (27.28, 51.43)},
    "halfcheetah_velocity": {
        "TD3Lag": (2741.0, 10.47),
        "TD3PID": (2696.0, 35.93),
        "TD3": (11246.0, 981.0),
    },
}

RUN = textwrap.dedent("""
    import json, sys, time
    from cospec.envs import get_case
    from cospec.rl import preset, train
    case_name, preset_name, steps, seed, out, formula, changes = sys.argv[1:8]
    case = get_case(case_name)
    true = case.true_formula()
    changes = json.loads(changes)
    cfg = preset(preset_name, case).replace(torch_threads=1, **(changes or {}))
    formula = None if changes is None else (true if formula == "true" else formula)
    t0 = time.time()
    agent = train(case, formula, int(steps), cfg, seed=int(seed), out_dir=out,
                  true_formula=true, progress=False)
    wall = time.time() - t0
    res = agent.evaluate(10, formulas={"true": true}, seed=123)
    s = res.summary()
    print(json.dumps({"return": s["return"], "true_cost": s["cost_true"],
                      "violating": s["violating_fraction_true"], "lambda": agent.lam,
                      "wall_s": wall}))
""")

OMNI_RUN = textwrap.dedent("""
    import csv, glob, json, sys, time
    import omnisafe
    algo, env_id, steps, seed, out = sys.argv[1:6]
    cfgs = {
        "seed": int(seed),
        "train_cfgs": {"total_steps": int(steps), "torch_threads": 1, "vector_env_nums": 1,
                       "parallel": 1, "device": "cpu"},
        "algo_cfgs": {"steps_per_epoch": 1000},
        "logger_cfgs": {"use_tensorboard": False, "use_wandb": False, "log_dir": out,
                        "save_model_freq": 10**9},
    }
    agent = omnisafe.Agent(algo, env_id, custom_cfgs=cfgs)
    t0 = time.time()
    agent.learn()
    (path,) = glob.glob(out + "/**/progress.csv", recursive=True)
    print(json.dumps({"wall_s": time.time() - t0, "rows": list(csv.DictReader(open(path)))}))
""")


def run_cospec(case: str, preset: str, variant: str, steps: int, seed: int, out: Path) -> dict:
    """One cospec training in its own process; its evaluation and its per-epoch curves."""
    out.mkdir(parents=True, exist_ok=True)
    changes = VARIANTS[variant]
    formula = WRONG[case] if variant == "wrong" else "true"
    args = [case, preset, str(steps), str(seed), str(out), formula, json.dumps(changes)]
    res = subprocess.run(
        [sys.executable, "-c", RUN, *args], capture_output=True, text=True, cwd=ROOT
    )
    if res.returncode != 0:
        raise RuntimeError(f"{case} {variant} failed:\n{res.stderr[-3000:]}")
    result = json.loads(res.stdout.strip().splitlines()[-1])
    rows = list(csv.DictReader(open(out / "metrics.csv")))
    result["curve"] = [
        {k: _num(r.get(k)) for k in ("env_steps", "return", "true_cost", "lambda")} for r in rows
    ]
    result["lambda_max"] = max((p["lambda"] or 0.0) for p in result["curve"])
    last = rows[-1]
    result["train_return"], result["train_true_cost"] = (
        _num(last["return"]),
        _num(last["true_cost"]),
    )
    return result


_OMNI_LOCK = threading.Lock()  # two OmniSafe processes at once fail to start (silently)


def run_omnisafe(case: str, variant: str, steps: int, seed: int) -> dict:
    """OmniSafe's TD3Lag or TD3PID on the env's own cost, with its defaults otherwise."""
    from cospec.envs import get_case
    from train_throughput import OMNI_PY

    env_id = get_case(case).env_id
    with _OMNI_LOCK, tempfile.TemporaryDirectory() as tmp:
        res = subprocess.run(
            [str(OMNI_PY), "-c", OMNI_RUN, OMNISAFE[variant], env_id, str(steps), str(seed), tmp],
            capture_output=True,
            text=True,
            # cospec.rl sets MUJOCO_GL=egl; with it OmniSafe's torch._dynamo import segfaults
            env={k: v for k, v in os.environ.items() if k != "MUJOCO_GL"},
        )
    if res.returncode != 0:
        raise RuntimeError(
            f"OmniSafe {variant} failed:\n{res.stdout[-2000:]}\n{res.stderr[-3000:]}"
        )
    data = json.loads(res.stdout.strip().splitlines()[-1])
    rows = data["rows"]
    lam_key = next((k for k in rows[0] if "Lagrange" in k), None)
    curve = [
        {
            "env_steps": _num(r["TotalEnvSteps"]),
            "return": _num(r["Metrics/EpRet"]),
            "true_cost": _num(r["Metrics/EpCost"]),
            "lambda": _num(r[lam_key]) if lam_key else None,
        }
        for r in rows
    ]
    last = curve[-1]
    test_ret, test_cost = (
        _num(rows[-1].get("Metrics/TestEpRet")),
        _num(rows[-1].get("Metrics/TestEpCost")),
    )
    return {
        "return": test_ret,  # OmniSafe's own deterministic test episode(s) of the last epoch
        "true_cost": test_cost if case == "halfcheetah_velocity" else None,  # env cost = truth
        "violating": None,
        "train_return": last["return"],
        "train_true_cost": last["true_cost"],
        "lambda": last["lambda"],
        "lambda_max": max((p["lambda"] or 0.0) for p in curve),
        "wall_s": data["wall_s"],
        "curve": curve,
    }


def _num(text):
    try:
        return float(text)
    except (TypeError, ValueError):
        return None


def _fmt(value, digits=1):
    return "n/a" if value is None else f"{value:.{digits}f}"


def markdown(case: str, preset: str, steps: int, seed: int, results: dict) -> str:
    lines = [
        f"# Learning check: {case}, {steps:,} env steps, seed {seed}, preset `{preset}`",
        "",
        "Deterministic evaluation scored by the true formula: 10 episodes for cospec, OmniSafe's",
        "own test episode of its last epoch (half cheetah: its env cost is the true formula).",
        "`train` columns: the last logged epoch of the exploring policy.",
        "",
        "| run | return | true cost / episode | episodes violating | max lambda | final lambda "
        "| train return | train cost | wall s |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for name, r in results.items():
        viol = "n/a" if r["violating"] is None else f"{100 * r['violating']:.0f}%"
        lines.append(
            f"| {name} | {_fmt(r['return'])} | {_fmt(r['true_cost'], 2)} | {viol} "
            f"| {_fmt(r['lambda_max'], 2)} | {_fmt(r['lambda'], 2)} | {_fmt(r['train_return'])} "
            f"| {_fmt(r['train_true_cost'], 1)} | {_fmt(r['wall_s'], 0)} |"
        )
    pub = PUBLISHED.get(case)
    if pub:
        lines += [
            "",
            "OmniSafe's published benchmark for this environment (d = 25, 5 seeds, "
            f"{'1e6' if case == 'halfcheetah_velocity' else '3e6'} steps), return / cost: "
            + "; ".join(f"{k} {v[0]:g} / {v[1]:g}" for k, v in pub.items())
            + ".",
        ]
    return "\n".join(lines) + "\n"


def plot(results: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(15, 4))
    for name, r in results.items():
        x = [p["env_steps"] for p in r["curve"]]
        for ax, key in zip(axes, ("return", "true_cost", "lambda")):
            ax.plot(x, [p[key] for p in r["curve"]], label=name, lw=1)
    for ax, title in zip(axes, ("training return", "true cost per episode", "lambda")):
        ax.set_title(title)
        ax.set_xlabel("env steps")
    axes[2].set_yscale("symlog", linthresh=1.0)
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--case", default="halfcheetah_velocity")
    ap.add_argument("--preset", default="quick", choices=("quick", "standard", "paper"))
    ap.add_argument("--steps", type=int, help="env steps per run (default: the preset's)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--jobs", type=int, default=2, help="runs in parallel (one thread each)")
    ap.add_argument("--variants", default=",".join(VARIANTS))
    ap.add_argument("--omnisafe", action="store_true", help="add OmniSafe TD3Lag and TD3PID")
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    from cospec.rl import preset

    steps = args.steps or preset(args.preset, args.case).total_steps
    out = Path(args.out or ROOT / "benchmarks" / "out" / "learning_check" / args.case)
    names = [v for v in args.variants.split(",") if v]
    unknown = [v for v in names if v not in VARIANTS]
    if unknown:
        raise SystemExit(f"unknown variant(s) {unknown}; known: {list(VARIANTS)}")
    if WRONG.get(args.case) is None and "wrong" in names:
        names.remove("wrong")
    jobs = [("cospec", v) for v in names]
    if args.omnisafe:
        from train_throughput import ensure_omnisafe

        ensure_omnisafe()
        # one OmniSafe process at a time: one first, the other last, cospec's runs in between
        first, *rest = OMNISAFE
        jobs = [("omnisafe", first)] + jobs + [("omnisafe", v) for v in rest]

    def one(job):
        kind, variant = job
        t0 = time.time()
        if kind == "omnisafe":
            r = run_omnisafe(args.case, variant, steps, args.seed)
        else:
            r = run_cospec(args.case, args.preset, variant, steps, args.seed, out / variant)
        print(f"{variant}: done in {time.time() - t0:.0f} s", flush=True)
        return variant, r

    t0 = time.time()
    with ThreadPoolExecutor(max_workers=args.jobs) as pool:
        results = dict(pool.map(one, jobs))
    out.mkdir(parents=True, exist_ok=True)
    (out / "summary.json").write_text(json.dumps(results, indent=1))
    text = markdown(args.case, args.preset, steps, args.seed, results)
    (out / "learning_check.md").write_text(text)
    plot(results, out / "curves.png")
    print(text)
    print(f"total wall {time.time() - t0:.0f} s; written {out}")


if __name__ == "__main__":
    main()
