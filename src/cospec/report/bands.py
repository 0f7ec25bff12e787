"""Figures over seeds: the mean of several runs of one case, with a band of one standard
deviation either side (or error bars)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from cospec.report.data import METHOD_LABELS, fits, summary, training_curves
from cospec.report.figures import COLORS, _save, draw_safe_bars, plt


def _band(curves: list[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, ...]:
    """Curves (x, y) of several seeds on the union of their x: mean, std and count per x;
    a seed counts only inside its own x range."""
    grid = np.unique(np.concatenate([x for x, _ in curves]))
    stack = np.full((len(curves), grid.size), np.nan)
    for i, (x, y) in enumerate(curves):
        inside = (grid >= x[0]) & (grid <= x[-1])
        stack[i, inside] = np.interp(grid[inside], x, y)
    n = np.sum(~np.isnan(stack), axis=0)
    with np.errstate(invalid="ignore"):
        mean = np.nanmean(stack, axis=0)
        std = np.nanstd(stack, axis=0)
    return grid, mean, std, n


def _draw(ax, curves, color, label) -> None:
    curves = [(np.asarray(x, float), np.asarray(y, float)) for x, y in curves if len(x)]
    if not curves:
        return
    x, mean, std, n = _band(curves)
    ax.plot(x, mean, color=color, label=f"{label} (n={len(curves)})")
    ax.fill_between(x, mean - std, mean + std, color=color, alpha=0.2, lw=0)


def policy_bands(run_dirs: list[Path], out: Path) -> Path:
    """Return, true cost and lambda against each method's env steps: mean ± std over seeds."""
    per_run = [training_curves(d) for d in run_dirs]
    fig, (ax_r, ax_c, ax_l) = plt.subplots(1, 3, figsize=(15, 4))
    for method, label in METHOD_LABELS.items():
        runs = [c[method] for c in per_run if c.get(method)]
        color = COLORS[method]
        for ax, key in ((ax_r, "return"), (ax_c, "true_cost"), (ax_l, "lambda")):
            if key == "lambda" and method == "baseline_unconstrained":
                continue
            curves = []
            for rows in runs:
                rows = [r for r in rows if r.get(key) is not None]
                curves.append(([r["x"] for r in rows], [r[key] for r in rows]))
            _draw(ax, curves, color, label)
    ax_r.set_title("Return per episode")
    ax_c.set_title("Cost per episode (steps violating the true STL)")
    ax_l.set_title("Lagrange multiplier lambda")
    for ax in (ax_r, ax_c, ax_l):
        ax.set_xlabel("env steps of that method (band: ± one std over seeds)")
        ax.legend(fontsize=8)
    return _save(fig, out / "policy_learning_curves.png")


def alpha_bands(run_dirs: list[Path], out: Path) -> Path:
    """alpha and mean return per outer iteration, mean ± std over the seeds that reached it."""
    sums = [summary(d) for d in run_dirs]
    fig, ax = plt.subplots(figsize=(6, 4))
    ax2 = ax.twinx()
    for key, axis, color, style, label in (
        ("alpha_per_iteration", ax, COLORS["ours"], "o-", "alpha (safe fraction)"),
        ("return_per_iteration", ax2, "#ff7f0e", "s:", "mean return"),
    ):
        longest = max(len(s[key]) for s in sums)
        k = np.arange(1, longest + 1)
        values = [[s[key][i] for s in sums if len(s[key]) > i and s[key][i] is not None]
                  for i in range(longest)]  # fmt: skip
        # iterations that asked queries measured no alpha (None): left out of mean and spread
        mean = np.array([np.mean(v) if v else np.nan for v in values])
        std = np.array([np.std(v) if v else np.nan for v in values])
        axis.plot(k, mean, style, color=color, label=label)
        axis.fill_between(k, mean - std, mean + std, color=color, alpha=0.2, lw=0)
    ax.axhline(sums[0]["delta"], color="0.4", ls="--", lw=1, label="delta")
    ax.set_ylim(-0.05, 1.05)
    ax.set_xlabel("outer iteration")
    ax.set_ylabel("alpha")
    ax2.set_ylabel("mean return of the rollouts")
    h1, l1 = ax.get_legend_handles_labels()
    h2, l2 = ax2.get_legend_handles_labels()
    ax.legend(h1 + h2, l1 + l2, fontsize=8, loc="lower right")
    ax.set_title(f"Outer loop over {len(sums)} seed(s): mean ± std")
    return _save(fig, out / "alpha_per_iteration.png")


def safe_bars(run_dirs: list[Path], out: Path) -> Path:
    """Safe final rollouts per method: mean over seeds, error bar one std."""
    sums = [summary(d) for d in run_dirs]
    names = [m for m in METHOD_LABELS if any(m in s["methods"] for s in sums)]
    values = [[100 * (s["methods"][m]["safe_fraction"] or 0.0) for s in sums if m in s["methods"]]
              for m in names]  # fmt: skip
    mean = [float(np.mean(v)) for v in values]
    std = [float(np.std(v)) for v in values]
    title = f"{sums[0]['case']}: safe traces of the final policies, {len(sums)} seed(s)"
    return draw_safe_bars(names, mean, std, sums[0]["delta"], title, out)


def bo_bands(run_dirs: list[Path], out: Path) -> Path:
    """Best balanced MCR so far against evaluations, per outer iteration: mean ± std over seeds."""
    per_run = [fits(d) for d in run_dirs]
    longest = max(len(f) for f in per_run)
    cmap = plt.get_cmap("viridis", max(longest, 2))
    fig, ax = plt.subplots(figsize=(6, 4))
    for k in range(longest):
        curves = [(np.arange(1, len(f[k]["best_so_far"]) + 1), f[k]["best_so_far"])
                  for f in per_run if len(f) > k]  # fmt: skip
        _draw(ax, curves, cmap(k), f"iteration {k + 1}")
    ax.set_xlabel("objective evaluations")
    ax.set_ylabel("best balanced MCR so far")
    ax.set_title("Upper level: BO learning curves, mean ± std over seeds")
    ax.set_ylim(bottom=0)
    ax.legend(fontsize=8, ncol=2)
    return _save(fig, out / "bo_learning_curves.png")


def write_band_figures(run_dirs: list[Path], out: Path) -> list[Path]:
    """Every figure over seeds of one case's runs, into ``out``."""
    run_dirs = [Path(d) for d in run_dirs]
    return [
        bo_bands(run_dirs, out),
        policy_bands(run_dirs, out),
        safe_bars(run_dirs, out),
        alpha_bands(run_dirs, out),
    ]
