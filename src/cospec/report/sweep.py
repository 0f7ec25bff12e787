"""The report of a sweep directory (``cospec sweep``): the paper's tables with mean ± std over
seeds, and its figures with bands over seeds, one set per case.

A sweep directory is any directory whose sub-directories are run directories; the report
reads only what the runs wrote, so it works as well on a copy of a cluster's sweep.
"""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path

from cospec.fileio import atomic_write, write_json
from cospec.loop.rundir import RunDir
from cospec.report.aggregate import aggregate_markdown, aggregate_runs
from cospec.report.bands import write_band_figures
from cospec.report.data import summary


def is_sweep(path: str | Path) -> bool:
    """True for a directory that holds run directories rather than being one."""
    path = Path(path)
    return (
        path.is_dir()
        and not RunDir(path).settings.exists()
        and any(RunDir(d).settings.exists() for d in path.iterdir() if d.is_dir())
    )


def sweep_runs(path: str | Path) -> tuple[list[Path], list[Path]]:
    """The run directories of a sweep: (finished, unfinished), each sorted by name."""
    dirs = sorted(d for d in Path(path).iterdir() if d.is_dir() and RunDir(d).settings.exists())
    done = [d for d in dirs if RunDir(d).summary.exists()]
    return done, [d for d in dirs if d not in done]


def expand_runs(paths: list[Path]) -> list[Path]:
    """Run directories from a mix of run and sweep directories (a sweep: its finished runs)."""
    out: list[Path] = []
    for p in paths:
        out += sweep_runs(p)[0] if is_sweep(p) else [Path(p)]
    return out


def group_runs(run_dirs: list[Path]) -> dict[str, list[Path]]:
    """Runs that average together: one case, preset and warm-start setting."""
    groups: dict[str, list[Path]] = defaultdict(list)
    for d in run_dirs:
        s = summary(d)
        key = s["case"] + ("" if s["preset"] == "quick" else f"-{s['preset']}")
        key += "" if s["warm_start"] else "-no-warm-start"
        groups[key].append(d)
    return dict(sorted(groups.items()))


def write_sweep_report(path: str | Path) -> list[Path]:
    """Write SWEEP/report/: tables.md (every case), and per case GROUP/aggregate.{md,json} and
    the figures over seeds; returns the paths written."""
    path = Path(path)
    done, unfinished = sweep_runs(path)
    if not done:
        raise FileNotFoundError(f"{path}: no finished run yet (no */summary.json)")
    out = path / "report"
    written: list[Path] = []
    parts = [f"# Sweep {path.name}: {len(done)} finished run(s)", ""]
    if unfinished:
        parts += [f"Not finished (left out): {', '.join(d.name for d in unfinished)}.", ""]
    for key, runs in group_runs(done).items():
        agg = aggregate_runs(runs)
        md = aggregate_markdown(agg)
        folder = out / key
        written.append(write_json(folder / "aggregate.json", agg))
        atomic_write(folder / "aggregate.md", lambda f, md=md: f.write(md.encode()))
        written.append(folder / "aggregate.md")
        written += write_band_figures(runs, folder)
        parts += ["#" + md.replace("\n# ", "\n## ").rstrip(), "",
                  f"Figures: `report/{key}/` (mean ± one std over seeds).", ""]  # fmt: skip
    text = "\n".join(parts)
    atomic_write(out / "tables.md", lambda f: f.write(text.encode()))
    written.append(out / "tables.md")
    return written
