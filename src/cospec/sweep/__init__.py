"""Sweeps over cases and seeds as Ray tasks, on this machine or a cluster.

Each task is one ``cospec run`` on its own run directory under the sweep directory; Ray only
schedules, and the run directory is what makes a task resumable (see cospec.sweep.layout).
Nothing here imports Ray at module level.
"""

from cospec.sweep.driver import SweepFailed, SweepResult, connect, run_sweep
from cospec.sweep.layout import SweepDir, run_name
from cospec.sweep.plan import PlannedRun, parse_seeds, plan_sweep, run_resources, write_plan

__all__ = [
    "PlannedRun",
    "SweepDir",
    "SweepFailed",
    "SweepResult",
    "connect",
    "parse_seeds",
    "plan_sweep",
    "run_name",
    "run_resources",
    "run_sweep",
    "write_plan",
]
