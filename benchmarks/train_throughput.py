"""Training throughput: cospec TD3Lag vs OmniSafe 0.5.0 TD3Lag on SafetyPointCircle1-v0.

Both run in the same invocation (side by side by default, so they share the machine's load;
``--sequential`` for one after the other), with the same network sizes (256x256),
batch size (256), one gradient update per environment step, the same number of random start
steps and the same torch thread count. Reported: environment steps per second over the epochs
in which every step also does an update. OmniSafe lives in its own virtualenv
(.venv-omnisafe, created here on first use: ``pip install safety-gymnasium==1.0.0
omnisafe==0.5.0``; a plain ``pip install omnisafe==0.5.0`` backtracks to safety-gymnasium 0.4.1).

    .venv/bin/python benchmarks/train_throughput.py [--steps 4000] [--threads 1] [--sequential]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import textwrap
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
OMNI_VENV = ROOT / ".venv-omnisafe"
OMNI_PY = OMNI_VENV / "bin" / "python"
ENV_ID = "SafetyPointCircle1-v0"


def ensure_omnisafe() -> None:
    """Create .venv-omnisafe with OmniSafe 0.5.0 unless it is already there."""
    if OMNI_PY.exists():
        ok = subprocess.run(
            [str(OMNI_PY), "-c", "import omnisafe; print(omnisafe.__version__)"],
            capture_output=True,
            text=True,
        )
        if ok.returncode == 0 and ok.stdout.strip() == "0.5.0":
            return
    base = getattr(sys, "_base_executable", sys.executable)
    print(f"creating {OMNI_VENV} (OmniSafe 0.5.0) ...", flush=True)
    subprocess.run([base, "-m", "venv", str(OMNI_VENV)], check=True)
    subprocess.run(
        [str(OMNI_PY), "-m", "pip", "install", "-q", "safety-gymnasium==1.0.0", "omnisafe==0.5.0"],
        check=True,
    )


OMNI_SCRIPT = textwrap.dedent(
    """
    import csv, glob, json, sys, time
    import omnisafe
    steps, start, spe, threads, out = (int(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3]),
                                       int(sys.argv[4]), sys.argv[5])
    cfgs = {
        "seed": 0,
        "train_cfgs": {"total_steps": steps, "torch_threads": threads, "vector_env_nums": 1,
                       "parallel": 1, "eval_episodes": 0, "device": "cpu"},
        "algo_cfgs": {"steps_per_epoch": spe, "start_learning_steps": start, "update_cycle": 1,
                      "update_iters": 1, "batch_size": 256},
        "model_cfgs": {"actor": {"hidden_sizes": [256, 256]},
                       "critic": {"hidden_sizes": [256, 256]}},
        "logger_cfgs": {"use_tensorboard": False, "use_wandb": False, "log_dir": out,
                        "save_model_freq": 10**9},
    }
    agent = omnisafe.Agent("TD3Lag", sys.argv[6], custom_cfgs=cfgs)
    t0 = time.time()
    agent.learn()
    wall = time.time() - t0
    (path,) = glob.glob(out + "/**/progress.csv", recursive=True)
    rows = list(csv.DictReader(open(path)))
    print(json.dumps({"wall": wall, "rows": rows}))
"""
)


def run_omnisafe(steps: int, start: int, spe: int, threads: int) -> dict:
    """OmniSafe's TD3Lag; steps/s from its own per-epoch FPS over the learning epochs."""
    with tempfile.TemporaryDirectory() as tmp:
        script = Path(tmp) / "omni.py"
        script.write_text(OMNI_SCRIPT)
        res = subprocess.run(
            [
                str(OMNI_PY),
                str(script),
                str(steps),
                str(start),
                str(spe),
                str(threads),
                tmp,
                ENV_ID,
            ],
            capture_output=True,
            text=True,
        )
    if res.returncode != 0:
        raise RuntimeError(f"OmniSafe run failed:\n{res.stderr[-3000:]}")
    data = json.loads(res.stdout.strip().splitlines()[-1])
    learning = [r for r in data["rows"] if int(float(r["TotalEnvSteps"])) - spe >= start]
    seconds = sum(float(r["Time/Epoch"]) for r in learning)  # total steps / total time
    return {
        "steps_per_s": spe * len(learning) / seconds,
        "epochs": len(learning),
        "wall_s": data["wall"],
    }


def run_cospec(steps: int, start: int, spe: int, threads: int, fast_reset: bool) -> dict:
    """cospec's TD3Lag on the circle case, configured like the OmniSafe run."""
    code = textwrap.dedent(f"""
        import csv, json, sys, tempfile, time
        from cospec.envs import make
        from cospec.rl import preset, train
        cfg = preset("paper", "circle").replace(
            hidden_sizes=(256, 256), batch_size=256, update_every=1, start_steps={start},
            learning_starts={start}, steps_per_epoch={spe}, torch_threads={threads},
            actor_uses_min_q=False, max_grad_norm=40.0, lambda_warmup_steps=0)
        true = __import__("cospec.envs", fromlist=["get_case"]).get_case("circle").true_formula()
        env = make("circle", seed=0, fast_reset={fast_reset})
        with tempfile.TemporaryDirectory() as out:
            t0 = time.time()
            train(env, true, {steps}, cfg, out_dir=out, progress=False)
            wall = time.time() - t0
            rows = list(csv.DictReader(open(out + "/metrics.csv")))
        print(json.dumps({{"wall": wall, "rows": rows}}))
    """)
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    if res.returncode != 0:
        raise RuntimeError(f"cospec run failed:\n{res.stderr[-3000:]}")
    data = json.loads(res.stdout.strip().splitlines()[-1])
    learning = [r for r in data["rows"] if int(r["env_steps"]) - spe >= start]
    seconds = sum(spe / float(r["steps_per_s"]) for r in learning)  # total steps / total time
    return {
        "steps_per_s": spe * len(learning) / seconds,
        "epochs": len(learning),
        "wall_s": data["wall"],
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=4000, help="env steps per run")
    ap.add_argument("--start", type=int, default=1000, help="random steps before learning")
    ap.add_argument("--epoch", type=int, default=1000, help="steps per epoch (FPS window)")
    ap.add_argument("--threads", type=int, default=1, help="torch threads for each run")
    ap.add_argument(
        "--sequential",
        action="store_true",
        help="one run after the other (default: side by side, so that both see the "
        "same load on a shared machine)",
    )
    ap.add_argument("--stock", action="store_true", help="also cospec with stock env resets")
    args = ap.parse_args()
    os.environ.setdefault("PYTHONWARNINGS", "ignore")
    ensure_omnisafe()
    mode = "one after the other" if args.sequential else "side by side"
    print(
        f"{ENV_ID}: {args.steps} steps ({args.start} random), 256x256, batch 256, "
        f"1 update/step, {args.threads} torch thread(s) each, {mode}",
        flush=True,
    )
    jobs = {
        "OmniSafe 0.5.0 TD3Lag": lambda: run_omnisafe(
            args.steps, args.start, args.epoch, args.threads
        ),
        "cospec TD3Lag": lambda: run_cospec(
            args.steps, args.start, args.epoch, args.threads, fast_reset=True
        ),
    }
    if args.stock:
        jobs["cospec TD3Lag, stock resets"] = lambda: run_cospec(
            args.steps, args.start, args.epoch, args.threads, fast_reset=False
        )
    if args.sequential:
        results = {name: fn() for name, fn in jobs.items()}
    else:
        from concurrent.futures import ThreadPoolExecutor

        with ThreadPoolExecutor(max_workers=len(jobs)) as pool:
            futures = {name: pool.submit(fn) for name, fn in jobs.items()}
            results = {name: f.result() for name, f in futures.items()}
    omni = results["OmniSafe 0.5.0 TD3Lag"]["steps_per_s"]
    for name, r in results.items():
        ratio = "" if name.startswith("OmniSafe") else f"   ratio {r['steps_per_s'] / omni:.2f}x"
        print(
            f"  {name:30s} {r['steps_per_s']:7.1f} steps/s while learning "
            f"(wall {r['wall_s']:.0f} s){ratio}",
            flush=True,
        )


if __name__ == "__main__":
    main()
