"""The layout of a sweep directory: one run directory per case and seed, and the sweep's notes.

    SWEEP/
      sweep.json                   what the sweep runs: cases, seeds, the run options
      <case>-s<seed>/              one run directory each (docs/run-directory.md), resumable
      status/<case>-s<seed>.json   the worker that runs it: node, pid, attempt, start and end
      logs/<case>-s<seed>.log      the run's log lines
      report/                      ``cospec report SWEEP``: tables and figures over seeds

A run directory whose summary.json exists is finished; a sweep never submits it again.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from cospec.fileio import read_json, write_json


def run_name(case_name: str, seed: int) -> str:
    """The name of a run's directory inside the sweep."""
    return f"{case_name}-s{seed}"


class SweepDir:
    """Paths of one sweep directory."""

    def __init__(self, root: str | Path):
        self.root = Path(root)

    @property
    def plan(self) -> Path:
        return self.root / "sweep.json"

    @property
    def report(self) -> Path:
        return self.root / "report"

    def run(self, name: str) -> Path:
        return self.root / name

    def status(self, name: str) -> Path:
        return self.root / "status" / f"{name}.json"

    def log(self, name: str) -> Path:
        return self.root / "logs" / f"{name}.log"

    def read_status(self, name: str) -> dict[str, Any] | None:
        path = self.status(name)
        try:
            return read_json(path)
        except (FileNotFoundError, ValueError):
            return None

    def write_status(self, name: str, status: dict[str, Any]) -> None:
        write_json(self.status(name), status)
