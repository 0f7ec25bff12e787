"""What a sweep runs: one run per case and seed, its settings, and the resources it declares."""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from cospec.errors import ConfigError
from cospec.fileio import read_json, write_json
from cospec.loop.rundir import RunDir
from cospec.loop.settings import LoopSettings
from cospec.sweep.layout import SweepDir, run_name

# Settings a later session may change without making it another run (as `cospec run --resume`).
MAY_CHANGE = ("labeler",)


@dataclass
class PlannedRun:
    """One run of the sweep: its directory name, settings and Ray resources."""

    name: str
    settings: LoopSettings
    num_cpus: float
    num_gpus: float = 0.0

    def finished(self, root: Path) -> bool:
        return RunDir(Path(root) / self.name).summary.exists()


def parse_seeds(text: str) -> list[int]:
    """``0,1,2`` or ``0-4`` (or a mix, ``0,3-5``) -> sorted distinct seeds."""
    seeds: set[int] = set()
    for part in str(text).split(","):
        part = part.strip()
        if not part:
            continue
        try:
            lo, _, hi = part.partition("-")
            seeds.update(range(int(lo), int(hi or lo) + 1))
        except ValueError:
            raise ConfigError(f"--seeds {text!r}: expected seeds like 0,1,2 or 0-4") from None
    if not seeds:
        raise ConfigError(f"--seeds {text!r}: no seed given")
    return sorted(seeds)


def run_resources(rl_config: Any, env_cpus: float = 1.0, gpus: float | None = None) -> dict:
    """Ray resources of one run: its torch threads plus ``env_cpus`` for its environment, and a
    GPU share.

    ``gpus`` None: one GPU when the run's config trains on CUDA (a ``device`` field starting
    with ``cuda``), none otherwise; a fraction lets several small runs share one GPU. Ray shows a
    task only the GPUs it declared, so a run on ``device="auto"`` trains on its share, or on the
    CPU when it declared none.
    """
    if env_cpus < 0:
        raise ConfigError(f"--env-cpus must be >= 0, got {env_cpus}")
    device = str(getattr(rl_config, "device", "cpu") or "cpu")
    if gpus is None:
        gpus = 1.0 if device.startswith("cuda") else 0.0
    if gpus < 0 or (gpus > 1 and gpus != int(gpus)):
        raise ConfigError(
            f"--gpus-per-run must be a fraction in [0, 1] or a whole number, got {gpus}"
        )
    return {"num_cpus": float(rl_config.threads) + float(env_cpus), "num_gpus": float(gpus)}


def _normal(d: dict[str, Any]) -> dict[str, Any]:
    return json.loads(json.dumps(d))  # tuples -> lists, as settings.json holds them


def check_stored(run_dir: Path, settings: LoopSettings) -> None:
    """Raise ConfigError when ``run_dir`` already holds a run made with other settings."""
    path = RunDir(run_dir).settings
    if not path.exists():
        return
    stored = _normal(LoopSettings.from_dict(read_json(path)).to_dict())
    wanted = _normal(settings.to_dict())
    diff = [k for k in wanted if k not in MAY_CHANGE and stored.get(k) != wanted[k]]
    if diff:
        shown = "; ".join(f"{k}={stored.get(k)!r} (this sweep: {wanted[k]!r})" for k in diff)
        raise ConfigError(
            f"{run_dir} was made with other settings: {shown}. Re-run the sweep with the "
            "options it was made with, or choose another --out"
        )


def plan_sweep(
    root: Path,
    cases: list[str],
    seeds: list[int],
    make_settings: Callable[[str, int], LoopSettings],
    resources: Callable[[LoopSettings], dict],
) -> list[PlannedRun]:
    """The runs of cases x seeds, checked against what ``root`` already holds."""
    from cospec.envs import get_case

    if not cases:
        raise ConfigError("give at least one CASE")
    runs, seen = [], set()
    for ref in cases:
        case = get_case(ref)
        for seed in seeds:
            name = run_name(case.name, seed)
            if name in seen:
                raise ConfigError(f"case {ref!r} is given twice (run {name})")
            seen.add(name)
            settings = make_settings(ref, seed)
            check_stored(Path(root) / name, settings)
            runs.append(PlannedRun(name, settings, **resources(settings)))
    return runs


def write_plan(root: Path, runs: list[PlannedRun], options: dict[str, Any]) -> Path:
    """Record the sweep in ``root/sweep.json``; runs of an earlier call on ``root`` are kept."""
    sd = SweepDir(root)
    plan: dict[str, Any] = read_json(sd.plan) if sd.plan.exists() else {"runs": {}}
    for r in runs:
        plan["runs"][r.name] = {
            "case": r.settings.case,
            "seed": r.settings.seed,
            "num_cpus": r.num_cpus,
            "num_gpus": r.num_gpus,
        }
    plan["options"] = options
    return write_json(sd.plan, plan)
