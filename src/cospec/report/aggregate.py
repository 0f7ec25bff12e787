"""Several runs (seeds) of one case: mean and spread of their headline numbers."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from cospec.fileio import atomic_write, write_json
from cospec.report.data import METHOD_LABELS, summary
from cospec.report.tables import table

HEADLINE = (
    ("iterations", "iterations"),
    ("labels_used", "labels used"),
    ("env_steps_total", "env steps (ours, all iterations)"),
    ("wall_time_s", "wall time (s)"),
    ("mcr_learned", "MCR learned"),
    ("mcr_true", "MCR true"),
)


def _stats(values: list[float | None]) -> dict[str, Any]:
    vals = np.array([v for v in values if v is not None], dtype=float)
    if vals.size == 0:
        return {"mean": None, "std": None, "n": 0}
    return {"mean": float(vals.mean()), "std": float(vals.std()), "n": int(vals.size)}


def aggregate_runs(run_dirs: list[Path]) -> dict[str, Any]:
    """Mean and standard deviation over runs of the headline numbers, per method too."""
    sums = [summary(Path(d)) for d in run_dirs]
    cases = sorted({s["case"] for s in sums})
    out: dict[str, Any] = {
        "runs": [str(d) for d in run_dirs],
        "cases": cases,
        "seeds": [s["seed"] for s in sums],
        "converged": sum(bool(s["converged"]) for s in sums),
    }
    for key, _ in HEADLINE:
        out[key] = _stats([s.get(key) for s in sums])
    err = [s["parameter_error"]["mean_abs"] if s.get("parameter_error") else None for s in sums]
    out["parameter_error_mean_abs"] = _stats(err)
    names = sorted({name for s in sums for name in s.get("learned_params", {})})
    out["learned_params"] = {n: _stats([s["learned_params"].get(n) for s in sums]) for n in names}
    out["true_params"] = sums[0].get("true_params") if sums else None
    out["methods"] = {}
    for m in METHOD_LABELS:
        present = [s["methods"][m] for s in sums if m in s["methods"]]
        if present:
            out["methods"][m] = {
                k: _stats([p.get(k) for p in present])
                for k in ("episode_return", "episode_cost", "safe_fraction")
            }
    return out


def _fmt(stat: dict[str, Any], digits: int = 2) -> str:
    if stat["mean"] is None:
        return "n/a"
    return f"{stat['mean']:.{digits}f} ± {stat['std']:.{digits}f}"


def aggregate_markdown(agg: dict[str, Any]) -> str:
    lines = [
        f"# {', '.join(agg['cases'])}: {len(agg['runs'])} run(s), seeds {agg['seeds']}",
        "",
        f"converged: {agg['converged']} of {len(agg['runs'])}",
        "",
    ]
    rows = [[label, _fmt(agg[key])] for key, label in HEADLINE]
    rows.append(["parameter error (mean abs)", _fmt(agg["parameter_error_mean_abs"], 4)])
    lines += [table(["quantity", "mean ± std"], rows), ""]
    if agg.get("learned_params"):
        true = agg.get("true_params") or {}
        rows = [[name, _fmt(stat, 4), "n/a" if true.get(name) is None else f"{true[name]:.4f}"]
                for name, stat in agg["learned_params"].items()]  # fmt: skip
        lines += [table(["parameter", "learned (mean ± std)", "true"], rows), ""]
    rows = []
    for m, label in METHOD_LABELS.items():
        if m in agg["methods"]:
            v = agg["methods"][m]
            rows.append([label, _fmt(v["episode_return"], 1), _fmt(v["episode_cost"]),
                         _fmt(v["safe_fraction"])])  # fmt: skip
    lines += [table(["method", "return", "cost (true STL)", "safe fraction"], rows)]
    return "\n".join(lines) + "\n"


def write_aggregate(run_dirs: list[Path], out_dir: Path) -> list[Path]:
    agg = aggregate_runs(run_dirs)
    out_dir.mkdir(parents=True, exist_ok=True)
    md = out_dir / "aggregate.md"
    atomic_write(md, lambda f: f.write(aggregate_markdown(agg).encode()))
    return [write_json(out_dir / "aggregate.json", agg), md]
