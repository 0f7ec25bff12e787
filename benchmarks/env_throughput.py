"""Environment throughput: stock Safety-Gymnasium vs cospec's envs, side by side, per case.

Random actions, whole episodes, resets included (the construction and first reset of each
env are excluded for both); stock and cospec episodes alternate, so that load from other jobs
on a shared machine hits both alike. The stock peer is ``safety_gymnasium.make(env_id)`` as shipped;
cospec's is ``cospec.envs.make(case)`` (fast reset on, signals in info). A second table
compares vectorised collection on this machine: one env vs Gymnasium's Sync/Async vector envs
of two cospec envs.

    .venv/bin/python benchmarks/env_throughput.py                 # all cases + vector table
    .venv/bin/python benchmarks/env_throughput.py --cases circle --stock-episodes 2

Writes benchmarks/out/env_throughput.json.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

from cospec.envs import CASES, get_case, make, make_vector

OUT = Path(__file__).resolve().parent / "out" / "env_throughput.json"


def _stock(env_id: str):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        import safety_gymnasium
    return safety_gymnasium.make(env_id)


class _Timer:
    """Steps/s of one env over whole episodes (resets included), one episode at a time."""

    def __init__(self, env, seed: int, n_actions: int) -> None:
        self.env, self.n_actions = env, n_actions
        self.rng = np.random.default_rng(seed)
        self.steps, self.wall, self.reset_time, self.episodes = 0, 0.0, 0.0, 0
        env.reset(seed=seed)  # warm-up: the first build is not what we measure

    def episode(self) -> None:
        t0 = time.perf_counter()
        self.env.reset()
        t1 = time.perf_counter()
        while True:
            out = self.env.step(self.rng.uniform(-1.0, 1.0, self.n_actions))
            self.steps += 1
            if out[-3] or out[-2]:  # terminated, truncated (5- and 6-tuples alike)
                break
        self.wall += time.perf_counter() - t0
        self.reset_time += t1 - t0
        self.episodes += 1

    def result(self) -> dict:
        return {
            "episodes": self.episodes,
            "steps": self.steps,
            "wall_s": self.wall,
            "steps_per_s": self.steps / self.wall,
            "reset_ms": 1000.0 * self.reset_time / self.episodes,
        }


def _side_by_side(stock_env, ours_env, stock_episodes: int, episodes: int, seed: int) -> tuple:
    """Alternate stock and cospec episodes, so that load from other jobs hits both alike."""
    n_act = stock_env.action_space.shape[0]
    stock, ours = _Timer(stock_env, seed, n_act), _Timer(ours_env, seed, n_act)
    for i in range(max(stock_episodes, episodes)):
        if i < stock_episodes:
            stock.episode()
        if i < episodes:
            ours.episode()
    return stock.result(), ours.result()


def _vector(case_name: str, mode: str | None, vector_steps: int, seed: int) -> dict:
    """Total steps/s of one env (mode None) or a vector env of two."""
    case = get_case(case_name)
    n_act = None
    if mode is None:
        env = make(case, seed=seed)
        n_act = env.action_space.shape[0]
        rng = np.random.default_rng(seed)
        env.reset()
        start = time.perf_counter()
        for _ in range(vector_steps * 2):
            out = env.step(rng.uniform(-1.0, 1.0, n_act))
            if out[2] or out[3]:
                env.reset()
        wall = time.perf_counter() - start
        env.close()
        return {"mode": "single", "envs": 1, "steps": vector_steps * 2, "wall_s": wall,
                "steps_per_s": vector_steps * 2 / wall}  # fmt: skip
    venv = make_vector(case, num_envs=2, seed=seed, mode=mode)
    n_act = venv.single_action_space.shape[0]
    rng = np.random.default_rng(seed)
    venv.reset()
    start = time.perf_counter()
    for _ in range(vector_steps):
        venv.step(rng.uniform(-1.0, 1.0, (2, n_act)))  # vector envs reset themselves
    wall = time.perf_counter() - start
    venv.close()
    return {"mode": mode, "envs": 2, "steps": vector_steps * 2, "wall_s": wall,
            "steps_per_s": vector_steps * 2 / wall}  # fmt: skip


def _write(path: Path, data: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
    with os.fdopen(fd, "w") as f:
        json.dump(data, f, indent=2)
    os.replace(tmp, path)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", nargs="+", default=list(CASES), choices=list(CASES))
    parser.add_argument("--stock-episodes", type=int, default=4, help="episodes timed, stock")
    parser.add_argument("--episodes", type=int, default=16, help="episodes timed, cospec")
    parser.add_argument("--vector-steps", type=int, default=2000, help="vector steps (x2 envs)")
    parser.add_argument("--no-vector", action="store_true", help="skip the vector-env table")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    results: dict = {"cases": {}, "vector": {}}
    print(f"{'case':<22}{'stock steps/s':>14}{'cospec steps/s':>16}{'ratio':>8}"
          f"{'stock reset ms':>16}{'cospec reset ms':>17}")  # fmt: skip
    for name in args.cases:
        case = get_case(name)
        stock_env, ours_env = _stock(case.env_id), make(case, seed=args.seed)
        stock_episodes = args.stock_episodes if "Point" in case.env_id else args.episodes
        stock, ours = _side_by_side(stock_env, ours_env, stock_episodes, args.episodes, args.seed)
        stock_env.close()
        ours_env.close()
        ratio = ours["steps_per_s"] / stock["steps_per_s"]
        results["cases"][name] = {"env_id": case.env_id, "stock": stock, "cospec": ours,
                                  "ratio": ratio}  # fmt: skip
        print(f"{name:<22}{stock['steps_per_s']:>14.0f}{ours['steps_per_s']:>16.0f}"
              f"{ratio:>7.2f}x{stock['reset_ms']:>16.1f}{ours['reset_ms']:>17.1f}")  # fmt: skip

    if not args.no_vector:
        print(f"\n{'vector (cospec envs)':<22}{'mode':>8}{'envs':>6}{'steps/s':>10}"
              f"{'vs single':>11}")  # fmt: skip
        for name in [c for c in ("circle", "halfcheetah_velocity") if c in args.cases]:
            rows = [_vector(name, mode, args.vector_steps, args.seed)
                    for mode in (None, "sync", "async")]  # fmt: skip
            base = rows[0]["steps_per_s"]
            for row in rows:
                row["vs_single"] = row["steps_per_s"] / base
                print(f"{name:<22}{row['mode']:>8}{row['envs']:>6}{row['steps_per_s']:>10.0f}"
                      f"{row['vs_single']:>10.2f}x")  # fmt: skip
            results["vector"][name] = rows

    results["machine"] = {"cpus": os.cpu_count(), "note": "shared machine; other jobs running"}
    _write(OUT, results)
    print(f"\nwrote {OUT}")


if __name__ == "__main__":
    main()
