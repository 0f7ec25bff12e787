"""The layout of a run directory; every file in it is written atomically.

    RUN/
      settings.json                 the LoopSettings of the run
      derived.json                  the training settings derived from the case, with their
                                    rules and inputs (cospec.rl.derive)
      tuned.json                    with --tune: the lower level's settings Ray Tune chose,
                                    and every trial (cospec.sweep.tune)
      tune/                         Ray Tune's own records of that search
      data/initial.npz (+.json)     the initial labelled traces
      iter_001/
        fit.json                    the upper-level fit (cospec.mining.FitResult)
        train/                      metrics.csv, TensorBoard events, checkpoint.pt (cospec.rl)
        agent.pt                    the agent after this iteration's training
        rollouts.npz (+.json)       the policy's rollouts, unlabelled
        rollouts_eval.json          their returns and costs
        labelled.npz (+.json)       the same rollouts with the labeller's labels
        record.json                 what the iteration achieved (alpha, return, ...)
      to_label/iter_001/            the labellers' working folder (cospec.labeling.store)
      baselines/<kind>/             train/, agent.pt, eval.json of baseline 1 and 2
      final/                        evaluation rollouts of each method (+ their oracle labels)
      iterations.csv                one row per iteration
      summary.json                  the run's results (schema: docs/run-directory.md)
      report/                       figures (PNG) and tables (Markdown)

A file's presence marks its step done, so a resumed run skips straight past it.
"""

from __future__ import annotations

import csv
import io
from pathlib import Path
from typing import Any

from cospec.fileio import atomic_write, read_json, write_json
from cospec.traces import TraceSet

BASELINE_KINDS = ("unconstrained", "true_stl")


class RunDir:
    """Paths and small readers/writers of one run directory."""

    def __init__(self, root: str | Path):
        self.root = Path(root)

    # -- top level
    @property
    def settings(self) -> Path:
        return self.root / "settings.json"

    @property
    def derived(self) -> Path:
        return self.root / "derived.json"

    @property
    def tuned(self) -> Path:
        return self.root / "tuned.json"

    @property
    def initial(self) -> Path:
        return self.root / "data" / "initial.npz"

    @property
    def summary(self) -> Path:
        return self.root / "summary.json"

    @property
    def iterations_csv(self) -> Path:
        return self.root / "iterations.csv"

    @property
    def report(self) -> Path:
        return self.root / "report"

    @property
    def final(self) -> Path:
        return self.root / "final"

    def iteration(self, k: int) -> Path:
        return self.root / f"iter_{k:03d}"

    def baseline(self, kind: str) -> Path:
        return self.root / "baselines" / kind

    def completed_iterations(self) -> list[int]:
        """Iterations whose record.json exists, in order, stopping at the first gap."""
        done = []
        k = 1
        while (self.iteration(k) / "record.json").exists():
            done.append(k)
            k += 1
        return done

    def records(self) -> list[dict[str, Any]]:
        return [read_json(self.iteration(k) / "record.json") for k in self.completed_iterations()]

    def final_rollouts(self) -> TraceSet | None:
        """The final evaluation rollouts of every method, as one TraceSet (None before any)."""
        sets = [TraceSet.load(p) for p in sorted(self.final.glob("*.npz"))]
        return TraceSet.concat(sets) if sets else None

    def write_iterations_csv(self, records: list[dict[str, Any]]) -> None:
        """The per-iteration table, rewritten whole (atomically) after each iteration."""
        if not records:
            return
        fields = [k for k in records[0] if not isinstance(records[0][k], (dict, list))]
        buf = io.StringIO()
        writer = csv.DictWriter(buf, fieldnames=fields, extrasaction="ignore")
        writer.writeheader()
        for rec in records:
            writer.writerow({k: rec.get(k) for k in fields})
        atomic_write(self.iterations_csv, lambda f: f.write(buf.getvalue().encode()))


__all__ = ["RunDir", "BASELINE_KINDS", "read_json", "write_json"]
