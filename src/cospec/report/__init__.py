"""Figures (PNG) and tables (Markdown) of the paper, made from run directories."""

from cospec.report.aggregate import aggregate_runs, write_aggregate
from cospec.report.figures import write_figures
from cospec.report.sweep import expand_runs, is_sweep, write_sweep_report
from cospec.report.tables import write_tables


def write_report(run_dir) -> list:
    """Write ``run_dir/report/``: every figure and table of one run; returns the paths."""
    return write_figures(run_dir) + write_tables(run_dir)


__all__ = [
    "aggregate_runs",
    "expand_runs",
    "is_sweep",
    "write_aggregate",
    "write_figures",
    "write_report",
    "write_sweep_report",
    "write_tables",
]
