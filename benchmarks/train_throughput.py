"""Training throughput: cospec TD3Lag on CPU and GPU, and OmniSafe 0.5.0 TD3Lag beside it.

On SafetyPointCircle1-v0 with the same network sizes (256x256, reward critics and cost critic),
batch size 256, one gradient update per environment step, the same number of random start steps
and the same torch thread count. Reported: environment steps per second over the epochs in
which every step also does an update, each figure with the CPU or card that produced it.

1. Update cost on each device: ms per TD3Lag update with the critics as separate MLPs and as
   one batched ensemble (``fused_critics``), in each of ``--precisions`` (``fp32``; ``bf16``:
   the hidden layers' matmuls in bfloat16, see TD3Config.precision), on the same minibatches,
   interleaved, at 256x256 (``--widths 256,128,64`` adds the presets' smaller sizes).
2. cospec beside OmniSafe on the CPU, side by side (``--sequential``: one after the other), one
   env each (``--side-envs N``: cospec with N envs, still one update per env step; OmniSafe
   keeps its one env), once per precision of cospec (OmniSafe is always float32): the ratio is
   the target of issue 11 (>= 2x).
3. cospec alone on ``--device`` with ``num_envs`` N = each of ``--envs``, in each precision, one
   run after the other (with ``--device cuda`` the CPU figure is part 2's).

OmniSafe runs where its virtualenv is installed (``--omnisafe-python``, default
.venv-omnisafe/bin/python; ``--install-omnisafe`` creates it: ``pip install
safety-gymnasium==1.0.0 omnisafe==0.5.0``, as a plain ``pip install omnisafe==0.5.0`` backtracks
to safety-gymnasium 0.4.1). Sized to finish in under 5 minutes with the defaults.

    .venv/bin/python benchmarks/train_throughput.py [--device auto|cpu|cuda[:i]] [--envs 1,2,4]
        [--steps 2500] [--start 1000] [--threads 1] [--precisions fp32,bf16]
        [--widths 256] [--sequential]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
OMNI_VENV = ROOT / ".venv-omnisafe"
OMNI_PY = OMNI_VENV / "bin" / "python"
ENV_ID = "SafetyPointCircle1-v0"


def omnisafe_ok(py: Path) -> bool:
    """True when `py` is a Python with OmniSafe 0.5.0."""
    if not py.exists():
        return False
    ok = subprocess.run(
        [str(py), "-c", "import omnisafe; print(omnisafe.__version__)"],
        capture_output=True,
        text=True,
    )
    return ok.returncode == 0 and ok.stdout.strip() == "0.5.0"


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
                       "parallel": 1, "eval_episodes": 0, "device": sys.argv[7]},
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


def run_omnisafe(
    py: Path, steps: int, start: int, spe: int, threads: int, device: str = "cpu"
) -> dict:
    """OmniSafe's TD3Lag; steps/s from its own per-epoch times over the learning epochs."""
    with tempfile.TemporaryDirectory() as tmp:
        script = Path(tmp) / "omni.py"
        script.write_text(OMNI_SCRIPT)
        res = subprocess.run(
            [
                str(py),
                str(script),
                str(steps),
                str(start),
                str(spe),
                str(threads),
                tmp,
                ENV_ID,
                device,
            ],
            capture_output=True,
            text=True,
            # importing cospec.rl here (bf16_note) sets MUJOCO_GL=egl, with which OmniSafe's
            # torch._dynamo import dies without a word (as in learning_check.py)
            env={k: v for k, v in os.environ.items() if k != "MUJOCO_GL"},
        )
    if res.returncode != 0:
        raise RuntimeError(
            f"OmniSafe run failed (exit status {res.returncode}):\n{res.stderr[-3000:]}"
            f"{res.stdout[-1000:]}"
        )
    data = json.loads(res.stdout.strip().splitlines()[-1])
    learning = [r for r in data["rows"] if int(float(r["TotalEnvSteps"])) - spe >= start]
    seconds = sum(float(r["Time/Epoch"]) for r in learning)  # total steps / total time
    return {
        "steps_per_s": spe * len(learning) / seconds,
        "epochs": len(learning),
        "wall_s": data["wall"],
    }


COSPEC_SCRIPT = textwrap.dedent(
    """
    import csv, json, sys, tempfile, time
    from cospec.envs import get_case, make
    from cospec.rl import preset, train
    steps, start, spe, threads, device, n = (int(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3]),
                                             int(sys.argv[4]), sys.argv[5], int(sys.argv[6]))
    precision = sys.argv[7]
    cfg = preset("paper", "circle").replace(
        hidden_sizes=(256, 256), batch_size=256, update_every=1, start_steps=start,
        learning_starts=start, steps_per_epoch=spe, torch_threads=threads,
        actor_uses_min_q=False, max_grad_norm=40.0, lambda_warmup_steps=0, device=device,
        num_envs=n, precision=precision)
    case = get_case("circle")
    envs = [make(case, seed=i) for i in range(n)]
    with tempfile.TemporaryDirectory() as out:
        t0 = time.time()
        agent = train(envs, case.true_formula(), steps, cfg, out_dir=out, progress=False)
        wall = time.time() - t0
        rows = list(csv.DictReader(open(out + "/metrics.csv")))
    print(json.dumps({"wall": wall, "rows": rows, "device": str(agent.device),
                      "fused": agent.fused}))
"""
)


def run_cospec(
    steps: int, start: int, spe: int, threads: int, device: str, n_envs: int, precision: str
) -> dict:
    """cospec's TD3Lag on the circle case with `n_envs` envs, configured like the OmniSafe run."""
    cmd = [sys.executable, "-c", COSPEC_SCRIPT]
    cmd += [str(steps), str(start), str(spe), str(threads), device, str(n_envs), precision]
    res = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
    if res.returncode != 0:
        raise RuntimeError(f"cospec run failed:\n{res.stderr[-3000:]}")
    data = json.loads(res.stdout.strip().splitlines()[-1])
    rows = data["rows"]
    # rows after the first one that reaches the start: every step of theirs does updates
    learning = [(prev, r) for prev, r in zip(rows, rows[1:]) if int(prev["env_steps"]) >= start]
    seconds = sum(
        (int(r["env_steps"]) - int(p["env_steps"])) / float(r["steps_per_s"]) for p, r in learning
    )
    n = sum(int(r["env_steps"]) - int(p["env_steps"]) for p, r in learning)
    return {
        "steps_per_s": n / seconds,
        "epochs": len(learning),
        "wall_s": data["wall"],
        "device": data["device"],
        "fused": data["fused"],
    }


UPDATE_SCRIPT = textwrap.dedent(
    """
    import json, sys, time
    import numpy as np, torch
    from cospec.rl import Agent, TD3Config
    device, threads, n = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
    precisions, width = sys.argv[4].split(","), int(sys.argv[5])
    torch.set_num_threads(threads)
    obs_dim, act_dim = 28, 2  # SafetyPointCircle1
    agents = {}
    for precision in precisions:
        for fused in ("off", "on"):
            cfg = TD3Config(hidden_sizes=(width, width), batch_size=256, buffer_size=5000,
                            device=device, fused_critics=fused, max_grad_norm=40.0,
                            actor_uses_min_q=False, precision=precision)
            agents[f"{precision} {fused}"] = Agent(obs_dim, act_dim, -np.ones(act_dim),
                                                   np.ones(act_dim), ("x",), cfg, algo="td3lag")
    rng = np.random.default_rng(0)
    for _ in range(5000):
        row = (rng.normal(size=obs_dim), rng.uniform(-1, 1, act_dim), rng.normal(),
               rng.normal(size=obs_dim), False, rng.normal(size=1), float(rng.random() < 0.2))
        for a in agents.values():
            a.buffer.add(*row)
    first = next(iter(agents.values()))
    sync = torch.cuda.synchronize if first.device.type == "cuda" else (lambda: None)
    times = {k: [] for k in agents}
    for a in agents.values():
        for _ in range(20):  # warm-up
            a.update()
    for _ in range(5):  # interleaved rounds, so that both see the same load
        for k, a in agents.items():
            sync(); t0 = time.perf_counter()
            for _ in range(n):
                a.update()
            sync(); times[k].append((time.perf_counter() - t0) / n * 1e3)
    print(json.dumps({k: float(np.median(v)) for k, v in times.items()}))
"""
)


def run_updates(device: str, threads: int, n: int, precisions: list[str], width: int) -> dict:
    """Median ms per TD3Lag update of `width` x `width` networks on `device`, keyed
    "PRECISION off" (plain critics) and "PRECISION on" (the ensemble)."""
    cmd = [sys.executable, "-c", UPDATE_SCRIPT, device, str(threads), str(n)]
    cmd += [",".join(precisions), str(width)]
    res = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
    if res.returncode != 0:
        raise RuntimeError(f"update benchmark failed:\n{res.stderr[-3000:]}")
    return json.loads(res.stdout.strip().splitlines()[-1])


def cpu_name() -> str:
    """The CPU model and core count (and the load, since this machine may be shared)."""
    model = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    return f"CPU {model}, {os.cpu_count()} cores, load {load:.1f}"


def device_name(device: str) -> str:
    """What a torch device string names on this machine ('' when it is not there)."""
    import torch

    if device == "auto":
        device = "cuda" if torch.cuda.is_available() else "cpu"
    if device == "cpu":
        return cpu_name()
    if not torch.cuda.is_available():
        return ""
    index = torch.device(device).index or 0
    if index >= torch.cuda.device_count():
        return ""
    return f"GPU {torch.cuda.get_device_name(index)} ({device}); {cpu_name()}"


def bf16_note(device: str, precision: str) -> str:
    """', no native bfloat16' where `precision` is bf16 and `device` multiplies it emulated."""
    from cospec.rl.device import native_bf16, resolve_device

    if precision != "bf16":
        return ""
    return "" if native_bf16(resolve_device(device)) else ", no native bfloat16"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="auto", help="auto | cpu | cuda | cuda:i (default auto)")
    ap.add_argument("--envs", default="1,2,4", help="num_envs values to run on --device")
    ap.add_argument("--steps", type=int, default=2500, help="env steps per run")
    ap.add_argument("--start", type=int, default=1000, help="random steps before learning")
    ap.add_argument("--epoch", type=int, default=500, help="steps per epoch (timing window)")
    ap.add_argument("--threads", type=int, default=1, help="torch threads for each run")
    ap.add_argument("--updates", type=int, default=50, help="updates per timing round (part 1)")
    ap.add_argument("--widths", default="256", help="hidden widths of part 1 (parts 2, 3: 256x256)")
    ap.add_argument(
        "--precisions", default="fp32,bf16", help="cospec's TD3Config.precision values to run"
    )
    ap.add_argument(
        "--side-envs", type=int, default=1, help="cospec's num_envs beside OmniSafe (part 2)"
    )
    ap.add_argument("--omnisafe-python", type=Path, default=OMNI_PY, metavar="PY")
    ap.add_argument("--install-omnisafe", action="store_true", help="create .venv-omnisafe")
    ap.add_argument(
        "--sequential",
        action="store_true",
        help="one run after the other (default: cospec and OmniSafe side by side, so that both "
        "see the same load on a shared machine)",
    )
    args = ap.parse_args()
    os.environ.setdefault("PYTHONWARNINGS", "ignore")
    t_start = time.perf_counter()
    device = args.device
    where = device_name(device)
    if not where:
        print(f"device {device}: torch sees no such CUDA device here; using the CPU only")
        device = "cpu"
        where = device_name("cpu")
    devices = ["cpu"] if device_name(device) == device_name("cpu") else ["cpu", device]
    precisions = [p.strip() for p in args.precisions.split(",") if p.strip()]
    widths = [int(w) for w in args.widths.split(",") if w.strip()]
    print(
        f"{ENV_ID}: TD3Lag 256x256 with cost critic, batch 256, 1 update/step, "
        f"{args.threads} torch thread(s), {args.steps} steps per run ({args.start} random)",
        flush=True,
    )

    print("1. ms per update, critics as separate MLPs vs one batched ensemble", flush=True)
    for dev, width in ((d, w) for d in devices for w in widths):
        ms = run_updates(dev, args.threads, args.updates, precisions, width)
        for prec in precisions:
            off, on = ms[f"{prec} off"], ms[f"{prec} on"]
            vs = "" if prec == "fp32" or "fp32 off" not in ms else (
                f"   vs fp32 {ms['fp32 off'] / min(off, on):.2f}x"
            )  # fmt: skip
            print(
                f"  {dev:7s} {width}x{width} {prec}  separate {off:6.2f} ms   ensemble {on:6.2f} ms   "
                f"ratio {off / on:.2f}x{vs}   [{device_name(dev)}{bf16_note(dev, prec)}]",
                flush=True,
            )

    omni_py = args.omnisafe_python
    if args.install_omnisafe:
        ensure_omnisafe()
        omni_py = OMNI_PY
    have_omni = omnisafe_ok(omni_py)
    mode = "one after the other" if args.sequential else "side by side"
    envs = "one env each" if args.side_envs == 1 else f"cospec {args.side_envs} envs, OmniSafe 1"
    print(f"2. cospec and OmniSafe 0.5.0 (float32) on the CPU, {envs}, {mode}", flush=True)
    if not have_omni:
        print(f"  OmniSafe: not installed at {omni_py} (--install-omnisafe creates it)")
    for prec in precisions:
        jobs = {
            f"cospec TD3Lag {prec}": lambda prec=prec: run_cospec(
                args.steps, args.start, args.epoch, args.threads, "cpu", args.side_envs, prec
            ),
        }
        if have_omni:
            jobs["OmniSafe 0.5.0 TD3Lag"] = lambda: run_omnisafe(
                omni_py, args.steps, args.start, args.epoch, args.threads, "cpu"
            )
        if args.sequential or len(jobs) == 1:
            results = {name: fn() for name, fn in jobs.items()}
        else:
            from concurrent.futures import ThreadPoolExecutor

            with ThreadPoolExecutor(max_workers=len(jobs)) as pool:
                futures = {name: pool.submit(fn) for name, fn in jobs.items()}
                results = {name: f.result() for name, f in futures.items()}
        omni = results.get("OmniSafe 0.5.0 TD3Lag", {}).get("steps_per_s")
        cpu = cpu_name()
        for name, r in results.items():
            ratio = (
                ""
                if name.startswith("OmniSafe") or omni is None
                else (f"   ratio {r['steps_per_s'] / omni:.2f}x")
            )
            print(
                f"  {name:24s} {r['steps_per_s']:7.1f} steps/s while learning "
                f"(wall {r['wall_s']:.0f} s){ratio}   [{cpu}]",
                flush=True,
            )

    print(f"3. cospec alone on {device} with num_envs N", flush=True)
    for dev in [device]:
        for n in (int(x) for x in args.envs.split(",") if x.strip()):
            for prec in precisions:
                r = run_cospec(args.steps, args.start, args.epoch, args.threads, dev, n, prec)
                print(
                    f"  {dev:7s} N={n} {prec}  {r['steps_per_s']:7.1f} steps/s while learning "
                    f"(wall {r['wall_s']:.0f} s, ensemble critics {'on' if r['fused'] else 'off'})"
                    f"   [{device_name(dev)}]",
                    flush=True,
                )
    print(f"total {time.perf_counter() - t_start:.0f} s")


if __name__ == "__main__":
    main()
