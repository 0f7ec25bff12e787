"""The paper's tables for one run, as Markdown."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from cospec.fileio import atomic_write
from cospec.report.data import METHOD_LABELS, summary


def _num(value: Any, digits: int = 3) -> str:
    if value is None:
        return "n/a"
    if isinstance(value, float):
        return f"{value:.{digits}f}"
    return str(value)


def table(header: list[str], rows: list[list[Any]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


def tables_markdown(s: dict[str, Any]) -> str:
    """All tables of one run's summary."""
    parts = [f"# {s['case']}: {s['stop_reason']}", ""]
    parts += [
        f"preset `{s['preset']}`, seed {s['seed']}, warm start {s['warm_start']}, "
        f"labeller {s['labeler']}; {s['iterations']} iteration(s), {s['labels_used']} labelled "
        f"traces (initial ones included), {s['env_steps_total']:,} env steps of training, "
        f"{s['wall_time_s'] / 60:.1f} min.",
        "",
    ]
    if s.get("note"):
        parts += [f"**Note:** {s['note']}", ""]
    parts += ["## Learned and true STL", ""]
    parts.append(
        table(
            ["", "formula"],
            [["learned", f"`{s['learned_formula']}`"], ["true", f"`{s['true_formula']}`"]],
        )  # fmt: skip
    )
    if s.get("true_params"):
        rows = [[name, _num(s["learned_params"][name], 4), _num(true, 4)]
                for name, true in s["true_params"].items()]  # fmt: skip
        parts += ["", table(["parameter", "learned", "true"], rows)]
    if s.get("parameter_error"):
        err = s["parameter_error"]
        line = f"mean |error| {err['mean_abs']:.4f}, max {err['max_abs']:.4f}"
        if "mean_group_error" in err:
            line += f"; mean hazard-centre distance {err['mean_group_error']:.4f} (matched)"
        parts += ["", line]
    parts += ["", "## Return and cost of the final policies", ""]
    rows = []
    for m, label in METHOD_LABELS.items():
        if m in s["methods"]:
            v = s["methods"][m]
            rows.append([label, _num(v["episode_return"], 1), _num(v["episode_cost"], 2),
                         _num(None if v["safe_fraction"] is None else 100 * v["safe_fraction"], 0),
                         _num(v.get("train_steps")), _num(v.get("lambda_max"), 2)])  # fmt: skip
    header = ["method", "return J_R", "cost J_C (true STL)", "safe rollouts %", "env steps"]
    parts.append(table(header + ["max lambda"], rows))
    if s.get("policy_reason"):
        parts += ["", f"Ours hands back {s['policy_reason']} (rule `{s['policy_rule']}`)."]
        judged = s.get("policy_per_iteration") or []
        if len(judged) > 1:
            rows = [[j["iteration"], _num(j["agent_steps"]), _num(j["mean_return"], 2),
                     _num(100 * j["judged_safe"], 0)] for j in judged]  # fmt: skip
            header = ["iteration", "env steps", "return of its own rollouts",
                      "judged safe by the final fit %"]  # fmt: skip
            parts += ["", table(header, rows)]
    parts += ["", "## Misclassification rate on held-out rollouts", ""]
    held = s.get("held_out") or {}
    parts.append(
        table(
            ["formula", "balanced MCR"],
            [
                ["learned (ours)", _num(s["mcr_learned"], 4)],
                ["true (baseline 2)", _num(s["mcr_true"], 4)],
            ],
        )
    )
    if held:
        parts += ["", f"held-out set: {held['traces']} rollouts ({held['safe']} safe, "
                      f"{held['unsafe']} unsafe) of the final policies, labelled by the oracle."]  # fmt: skip
    vs = s.get("version_space")
    if vs:
        parts += ["", "## Version space of the learned parameters", ""]
        rows = [[n, _num(vs["lo"][n], 4), _num(vs["hi"][n], 4), _num(w, 4)]
                for n, w in vs["width"].items()]  # fmt: skip
        parts.append(table(["parameter", "lowest member", "highest member", "width"], rows))
        parts += ["", f"members: parameters whose rate on the fitting traces is within "
                      f"{vs['tolerance']:g} of the best ({vs['best_rate']:.4f}); "
                      f"{vs['n_members']} found."]  # fmt: skip
    parts += ["", "## Outer iterations", ""]
    labels = s.get("labels_per_iteration") or [None] * len(s["alpha_per_iteration"])
    widths = s.get("width_per_iteration") or [None] * len(s["alpha_per_iteration"])
    rows = [[k + 1, _num(a, 2), _num(r, 1), _num(n), _num(max(w.values()) if w else None, 4)]
            for k, (a, r, n, w) in enumerate(zip(s["alpha_per_iteration"],
                                                 s["return_per_iteration"], labels, widths))]  # fmt: skip
    parts.append(table(["iteration", "alpha", "mean return", "labels asked", "max width"], rows))
    if s.get("stopped_because"):
        parts += ["", f"stop rule `{s.get('stop_rule')}`: stopped because "
                      f"`{s['stopped_because']}`."]  # fmt: skip
    return "\n".join(parts) + "\n"


def write_tables(run_dir) -> list[Path]:
    run_dir = Path(run_dir)
    text = tables_markdown(summary(run_dir))
    path = run_dir / "report" / "tables.md"
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(path, lambda f: f.write(text.encode()))
    return [path]
