"""Per-epoch metrics: a CSV file (rewritten atomically) and TensorBoard scalars."""

from __future__ import annotations

import csv
import io
from pathlib import Path
from typing import Any

from cospec.fileio import write_text

COLUMNS = (
    "epoch",
    "env_steps",
    "episodes",
    "return",
    "length",
    "cost",
    "true_cost",
    "env_cost",
    "lambda",
    "jc",
    "reward_scale",
    "critic_loss",
    "cost_critic_loss",
    "actor_loss",
    "actor_saturation",
    "cost_grad_ratio",
    "shield_rate",
    "signal_model_loss",
    "steps_per_s",
    "wall_s",
)


class MetricsWriter:
    """Appends one row per epoch to out_dir/metrics.csv and mirrors it to TensorBoard."""

    def __init__(self, out_dir: str | Path | None, tensorboard: bool = True) -> None:
        self.out_dir = Path(out_dir) if out_dir is not None else None
        self.rows: list[dict[str, Any]] = []
        self._tb = None
        if self.out_dir is None:
            return
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self.path = self.out_dir / "metrics.csv"
        if self.path.is_file():  # continuing a run: keep its earlier rows
            with open(self.path, newline="") as fh:
                self.rows = list(csv.DictReader(fh))
        if tensorboard:
            try:
                from torch.utils.tensorboard import SummaryWriter

                self._tb = SummaryWriter(str(self.out_dir / "tensorboard"))
            except ImportError:  # pragma: no cover - tensorboard is a declared dependency
                self._tb = None

    def write(self, row: dict[str, Any]) -> None:
        """Record one epoch row (missing columns stay empty)."""
        row = {k: row.get(k, "") for k in COLUMNS}
        self.rows.append(row)
        if self.out_dir is None:
            return
        buf = io.StringIO()
        writer = csv.DictWriter(buf, fieldnames=COLUMNS)
        writer.writeheader()
        writer.writerows(self.rows)
        write_text(self.path, buf.getvalue())
        if self._tb is not None:
            step = int(row["env_steps"])
            for key in COLUMNS[3:]:
                value = row[key]
                if value != "" and value is not None:
                    self._tb.add_scalar(f"train/{key}", float(value), step)
            self._tb.flush()

    def close(self) -> None:
        """Flush and close TensorBoard."""
        if self._tb is not None:
            self._tb.close()
            self._tb = None


def last_env_steps(out_dir: str | Path) -> int:
    """The env steps of the last epoch row in out_dir/metrics.csv (0 when there is none yet)."""
    try:
        with open(Path(out_dir) / "metrics.csv", newline="") as fh:
            rows = list(csv.DictReader(fh))
    except FileNotFoundError:
        return 0
    return int(float(rows[-1]["env_steps"] or 0)) if rows else 0
