"""The paper's figures for one run: BO learning curves, policy learning curves, safe traces."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from cospec.report.data import METHOD_LABELS, fits, summary, training_curves  # noqa: E402

COLORS = {"ours": "#1f77b4", "baseline_unconstrained": "#d62728", "baseline_true_stl": "#2ca02c"}


def _save(fig, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _legend(ax, **kwargs) -> None:
    """A legend when the axes have labelled lines; a short run may have none to show."""
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8, **kwargs)


def bo_curves(run_dir: Path, out: Path) -> Path:
    """Best balanced misclassification rate so far against evaluations, one line per iteration."""
    fig, ax = plt.subplots(figsize=(6, 4))
    items = fits(run_dir)
    cmap = plt.get_cmap("viridis", max(len(items), 2))
    for i, fit in enumerate(items):
        curve = fit["best_so_far"]
        ax.plot(range(1, len(curve) + 1), curve, color=cmap(i), label=f"iteration {i + 1}")
        if fit.get("n_init"):
            ax.axvline(fit["n_init"], color="0.8", lw=0.8, ls=":")
    ax.set_xlabel("objective evaluations (dotted: end of the initial design)")
    ax.set_ylabel("best balanced MCR so far")
    ax.set_title("Upper level: BO learning curve per outer iteration")
    ax.set_ylim(bottom=0)
    _legend(ax, ncol=2)
    return _save(fig, out / "bo_learning_curves.png")


def policy_curves(run_dir: Path, out: Path) -> Path:
    """Episode return, true-constraint cost and lambda against env steps, ours and the baselines."""
    curves = training_curves(run_dir)
    fig, (ax_r, ax_c, ax_l) = plt.subplots(1, 3, figsize=(15, 4))
    for method, rows in curves.items():
        rows = [r for r in rows if r.get("return") is not None]
        if not rows:
            continue
        x = [r["x"] for r in rows]
        label = METHOD_LABELS.get(method, method)
        ax_r.plot(x, [r["return"] for r in rows], color=COLORS.get(method), label=label)
        cost = [r.get("true_cost") for r in rows]
        if any(c is not None for c in cost):
            ax_c.plot(x, cost, color=COLORS.get(method), label=label)
        if method != "baseline_unconstrained" and any(r.get("lambda") for r in rows):
            ax_l.plot(x, [r.get("lambda") for r in rows], color=COLORS.get(method), label=label)
    if curves["ours"]:
        starts = {}
        for r in curves["ours"]:
            starts.setdefault(r["iteration"], r["x"])
        for k, x0 in starts.items():
            if k > 1:
                for ax in (ax_r, ax_c, ax_l):
                    ax.axvline(x0, color="0.85", lw=0.8, ls="--")
    ax_r.set_title("Return per episode")
    ax_c.set_title("Cost per episode (steps violating the true STL)")
    ax_l.set_title("Lagrange multiplier lambda")
    for ax in (ax_r, ax_c, ax_l):
        ax.set_xlabel("env steps of that method (dashed: a new outer iteration of ours)")
        _legend(ax)
    return _save(fig, out / "policy_learning_curves.png")


def draw_safe_bars(names, values, errors, delta: float, title: str, out: Path) -> Path:
    """The safe-rollout bar chart: percentages per method, with error bars when ``errors``."""
    fig, ax = plt.subplots(figsize=(6, 4))
    bars = ax.bar([METHOD_LABELS[m] for m in names], values, yerr=errors,
                  capsize=0 if errors is None else 4, color=[COLORS[m] for m in names])  # fmt: skip
    for i, (bar, v) in enumerate(zip(bars, values)):
        if errors is None:
            y, text, size = v + 1, f"{v:.0f}%", 10
        else:
            y, text, size = min(v + errors[i], 100) + 2, f"{v:.0f}±{errors[i]:.0f}%", 8
        ax.text(bar.get_x() + bar.get_width() / 2, y, text, ha="center", fontsize=size)
    ax.axhline(100 * delta, color="0.4", ls="--", lw=1, label=f"delta = {delta:.0%}")
    ax.set_ylim(0, 110 if errors is None else 115)
    ax.set_ylabel("safe rollouts (%)")
    ax.set_title(title)
    ax.legend(fontsize=8)
    plt.setp(ax.get_xticklabels(), fontsize=8)
    return _save(fig, out / "safe_traces.png")


def safe_bars(run_dir: Path, out: Path) -> Path:
    """Percentage of safe traces among the final rollouts of each method."""
    s = summary(run_dir)
    names = [m for m in METHOD_LABELS if m in s["methods"]]
    values = [100 * (s["methods"][m]["safe_fraction"] or 0.0) for m in names]
    title = f"{s['case']}: safe traces of the final policies"
    return draw_safe_bars(names, values, None, s["delta"], title, out)


def alpha_curve(run_dir: Path, out: Path) -> Path:
    """alpha and mean return of the rollouts per outer iteration; with them the share of each
    iteration's own rollouts the final fit calls safe and the iteration whose policy is handed
    back."""
    s = summary(run_dir)
    k = list(range(1, len(s["alpha_per_iteration"]) + 1))
    fig, ax = plt.subplots(figsize=(6, 4))
    alpha = [float("nan") if a is None else a for a in s["alpha_per_iteration"]]  # None: not asked
    ax.plot(k, alpha, "o-", color=COLORS["ours"], label="alpha (safe fraction)")
    judged = s.get("policy_per_iteration") or []
    if judged:  # how safe the final fit judges each iteration's own rollouts, and the one chosen
        ax.plot([j["iteration"] for j in judged], [j["judged_safe"] for j in judged], "^--",
                color="#2ca02c", label="judged safe by the final fit")  # fmt: skip
        ax.axvline(s["policy_iteration"], color="#2ca02c", lw=6, alpha=0.2,
                   label=f"policy handed back (iteration {s['policy_iteration']})")  # fmt: skip
    ax.axhline(s["delta"], color="0.4", ls="--", lw=1, label="delta")
    ax.set_ylim(-0.05, 1.05)
    ax.set_xlabel("outer iteration")
    ax.set_ylabel("alpha")
    ax2 = ax.twinx()
    ax2.plot(k, s["return_per_iteration"], "s:", color="#ff7f0e", label="mean return")
    ax2.set_ylabel("mean return of the rollouts")
    lines = ax.get_legend_handles_labels()
    lines2 = ax2.get_legend_handles_labels()
    ax.legend(lines[0] + lines2[0], lines[1] + lines2[1], fontsize=8, loc="best")
    ax.set_title("Outer loop: safe fraction and return per iteration")
    return _save(fig, out / "alpha_per_iteration.png")


def width_curve(run_dir: Path, out: Path) -> Path | None:
    """Width of the version space per parameter against the outer iteration (log scale).

    Point k is the fit iteration k trained under; the last point, one further, is the final fit
    on every label (where the run kept one). None for runs without a version space.
    """
    s = summary(run_dir)
    widths = [w for w in s.get("width_per_iteration") or [] if w]
    if not widths:
        return None
    final = (s.get("version_space") or {}).get("width")
    series = widths + ([final] if final and s.get("stop_rule") == "spec" else [])
    fig, ax = plt.subplots(figsize=(6, 4))
    names = list(series[0])
    cmap = plt.get_cmap("tab10" if len(names) <= 10 else "tab20")
    for i, name in enumerate(names):
        ys = [max(w.get(name, float("nan")), 1e-6) for w in series]
        ax.plot(range(1, len(ys) + 1), ys, "o-", color=cmap(i % cmap.N), label=name, ms=4)
    ax.axhline(s.get("stop_width_tolerance") or 0.03, color="0.4", ls="--", lw=1,
               label="stop tolerance")  # fmt: skip
    ax.set_yscale("log")
    ax.set_xticks(range(1, len(series) + 1))
    ax.set_xlabel("fit of outer iteration (last: the final fit on every label)")
    ax.set_ylabel("version-space width (max - min)")
    ax.set_title("How far the labels leave each parameter open")
    ax.legend(fontsize=7, ncol=2 if len(names) > 4 else 1)
    return _save(fig, out / "version_space_width.png")


def write_figures(run_dir) -> list[Path]:
    run_dir = Path(run_dir)
    out = run_dir / "report"
    paths = [
        bo_curves(run_dir, out),
        policy_curves(run_dir, out),
        safe_bars(run_dir, out),
        alpha_curve(run_dir, out),
        width_curve(run_dir, out),
    ]
    return [p for p in paths if p is not None]
