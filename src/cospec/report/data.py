"""Reading what a run directory holds, for the report."""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Any

from cospec.errors import InputFileError
from cospec.fileio import read_json, read_json_object
from cospec.loop.rundir import BASELINE_KINDS, RunDir

METHOD_LABELS = {
    "ours": "ours (learned STL)",
    "baseline_unconstrained": "baseline 1 (TD3, no cost)",
    "baseline_true_stl": "baseline 2 (TD3Lag, true STL)",
}


def read_csv(path: Path) -> list[dict[str, float]]:
    """Rows of a CSV with numbers parsed (empty cells become None), duplicate steps dropped."""
    if not path.exists():
        return []
    rows = []
    with open(path, newline="") as fh:
        for raw in csv.DictReader(fh):
            row: dict[str, Any] = {}
            for key, value in raw.items():
                try:
                    row[key] = float(value) if value not in ("", None) else None
                except ValueError:
                    row[key] = value
            rows.append(row)
    if rows and "env_steps" in rows[0]:  # a resumed training may repeat its last epochs
        by_step = {r["env_steps"]: r for r in rows}
        rows = [by_step[k] for k in sorted(by_step)]
    return rows


def summary(run_dir: Path) -> dict[str, Any]:
    path = RunDir(run_dir).summary
    if not path.exists():
        raise InputFileError(run_dir, "holds no summary.json: is the run finished?")
    return read_json_object(path)


def fits(run_dir: Path) -> list[dict[str, Any]]:
    rd = RunDir(run_dir)
    return [read_json(rd.iteration(k) / "fit.json") for k in rd.completed_iterations()]


def training_curves(run_dir: Path) -> dict[str, list[dict[str, float]]]:
    """Per method, the per-epoch rows with ``x`` = env steps spent by that method so far."""
    rd = RunDir(run_dir)
    ours: list[dict[str, float]] = []
    spent = 0
    for rec in rd.records():
        rows = read_csv(rd.iteration(rec["iteration"]) / "train" / "metrics.csv")
        base = rec["agent_steps"] - rec["train_steps"]  # agent's steps when this one started
        for row in rows:
            if row.get("env_steps") is not None:
                ours.append(
                    {**row, "x": spent + row["env_steps"] - base, "iteration": rec["iteration"]}
                )
        spent += rec["train_steps"]
    curves = {"ours": ours}
    for kind in BASELINE_KINDS:
        rows = read_csv(rd.baseline(kind) / "train" / "metrics.csv")
        if rows:
            curves[f"baseline_{kind}"] = [{**r, "x": r["env_steps"]} for r in rows]
    return curves
