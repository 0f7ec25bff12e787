"""The live table of a sweep: run, state, iteration, alpha, env steps, elapsed.

Everything is read from the run directories (and the sweep's status files), so the table is
the same whether the runs are on this machine or on others that share the sweep directory.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import IO, Any

from cospec.fileio import read_json
from cospec.loop.queries import format_alpha
from cospec.loop.rundir import BASELINE_KINDS, RunDir
from cospec.sweep.layout import SweepDir

HEADER = ("run", "state", "iteration", "alpha", "env steps", "elapsed")
BASELINE_NAMES = {"unconstrained": "baseline 1", "true_stl": "baseline 2"}


def _last_env_steps(metrics_csv: Path) -> int:
    """The env_steps of the last row of a training's metrics.csv (0 when there is none)."""
    try:
        lines = metrics_csv.read_text().splitlines()
    except FileNotFoundError:
        return 0
    if len(lines) < 2:
        return 0
    header = lines[0].split(",")
    if "env_steps" not in header:
        return 0
    for line in reversed(lines[1:]):
        cells = line.split(",")
        try:
            return int(float(cells[header.index("env_steps")]))
        except (ValueError, IndexError):
            continue
    return 0


def _fmt_elapsed(seconds: float | None) -> str:
    if seconds is None:
        return "-"
    m, s = divmod(int(seconds), 60)
    h, m = divmod(m, 60)
    return f"{h}h{m:02d}m{s:02d}s" if h else f"{m}m{s:02d}s"


def run_row(sd: SweepDir, name: str, state: str | None = None) -> dict[str, Any]:
    """One row of the table, read from the run's directory; ``state`` as the driver knows it."""
    rd = RunDir(sd.run(name))
    status = sd.read_status(name) or {}
    row: dict[str, Any] = {"run": name, "iteration": None, "alpha": None, "env_steps": 0}
    if rd.summary.exists():
        s = read_json(rd.summary)
        row.update(state="done", iteration=s["iterations"], alpha=s["alpha_per_iteration"][-1])
        row["env_steps"] = s["env_steps_total"] + sum(
            m.get("train_steps") or 0 for k, m in s["methods"].items() if k != "ours"
        )
        row["elapsed"] = s["wall_time_s"]
        return row
    records = rd.records()
    steps = sum(r["train_steps"] for r in records)
    if records:
        row["alpha"] = records[-1]["alpha"]
    phase = None
    if rd.settings.exists():
        k = len(records) + 1
        current = rd.iteration(k) / "train" / "metrics.csv"
        if current.exists():
            warm = bool(records) and read_json(rd.settings).get("warm_start", True)
            base = records[-1]["agent_steps"] if warm else 0  # a warm start continues the agent
            steps += max(0, _last_env_steps(current) - base)
        row["iteration"] = k if not rd.baseline(BASELINE_KINDS[0]).exists() else len(records)
        phase = "loop"
        for kind in BASELINE_KINDS:
            done = _last_env_steps(rd.baseline(kind) / "train" / "metrics.csv")
            steps += done
            if done:
                phase = BASELINE_NAMES[kind]
    row["env_steps"] = steps
    live = state or status.get("state") or "queued"
    if live == "running":
        live = f"running: {phase}" if phase else "running"
        if status.get("attempt", 1) > 1:
            live += f" (attempt {status['attempt']})"
    row["state"] = live
    start = status.get("first_started")
    end = status.get("finished") if status.get("state") != "running" else None
    row["elapsed"] = None if start is None or state == "queued" else (end or time.time()) - start
    return row


def format_table(rows: list[dict[str, Any]]) -> str:
    """The rows as an aligned text table."""
    cells = [HEADER]
    for r in rows:
        cells.append(
            (
                r["run"],
                r["state"],
                "-" if r["iteration"] is None else str(r["iteration"]),
                format_alpha(r["alpha"]),
                f"{r['env_steps']:,}",
                _fmt_elapsed(r.get("elapsed")),
            )
        )
    widths = [max(len(c[i]) for c in cells) for i in range(len(HEADER))]
    lines = ["  ".join(c[i].ljust(widths[i]) for i in range(len(HEADER))).rstrip() for c in cells]
    return "\n".join(lines)


class LiveTable:
    """Redraws the table in place on a terminal; elsewhere prints it when a run's state,
    iteration or alpha changes."""

    def __init__(self, stream: IO[str] | None = None, enabled: bool = True):
        self.stream = stream or sys.stdout
        self.enabled = enabled
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self._lines = 0
        self._last_key: Any = None

    def show(self, rows: list[dict[str, Any]]) -> None:
        if not self.enabled:
            return
        text = format_table(rows)
        if self.tty:
            if self._lines:
                self.stream.write(f"\x1b[{self._lines}F\x1b[J")  # back to the table's top, clear
            self.stream.write(text + "\n")
            self._lines = text.count("\n") + 1
        else:
            key = [(r["run"], r["state"], r["iteration"], r["alpha"]) for r in rows]
            if key == self._last_key:
                return
            self._last_key = key
            self.stream.write(f"[{time.strftime('%H:%M:%S')}]\n{text}\n")
        self.stream.flush()
