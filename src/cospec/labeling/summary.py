"""Compact text descriptions of one trace, for the terminal labeller and the web page."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from cospec.labeling.plots import xy_columns

__all__ = ["sparkline", "trace_summary", "ascii_map"]

_BARS = "▁▂▃▄▅▆▇█"


def sparkline(values: np.ndarray, width: int = 40) -> str:
    """A one-line bar chart of ``values`` resampled to ``width`` characters."""
    v = np.asarray(values, dtype=float)
    if v.size == 0:
        return ""
    edges = np.linspace(0, v.size, min(width, v.size) + 1).astype(int)
    means = np.array([v[a:b].mean() for a, b in zip(edges[:-1], edges[1:])])
    lo, hi = float(means.min()), float(means.max())
    if hi - lo < 1e-12:
        return _BARS[3] * len(means)
    idx = np.round((means - lo) / (hi - lo) * (len(_BARS) - 1)).astype(int)
    return "".join(_BARS[i] for i in idx)


def _f(v: float) -> str:
    text = f"{v:.2f}"
    return "0.00" if text == "-0.00" else text


def trace_summary(trace: np.ndarray, signals: Sequence[str], scene: dict) -> str:
    """A few lines: length, start/end (xy scenes), and range and shape of every signal."""
    trace = np.asarray(trace, dtype=float)
    lines = [f"{len(trace)} steps"]
    if scene.get("kind") == "xy" and len(signals) >= 2:
        ix, iy = xy_columns(signals, scene)
        xy = trace[:, [ix, iy]]
        dist = float(np.linalg.norm(np.diff(xy, axis=0), axis=1).sum()) if len(xy) > 1 else 0.0
        lines[0] += (
            f" · start ({_f(xy[0, 0])}, {_f(xy[0, 1])}) · end ({_f(xy[-1, 0])}, {_f(xy[-1, 1])})"
            f" · path length {dist:.2f}"
        )
    width = max(len(s) for s in signals)
    for k, name in enumerate(signals):
        v = trace[:, k]
        lines.append(
            f"{name:<{width}}  min {v.min():8.3f}  mean {v.mean():8.3f}  max {v.max():8.3f}"
            f"  last {v[-1]:8.3f}  {sparkline(v, 32)}"
        )
    return "\n".join(lines)


def ascii_map(trace: np.ndarray, signals: Sequence[str], scene: dict, width: int = 48) -> str:
    """The x-y path drawn in characters: S start, E end, * path, o hazards, | walls, . circle."""
    ix, iy = xy_columns(signals, scene)
    x, y = np.asarray(trace, float)[:, ix], np.asarray(trace, float)[:, iy]
    xlim = scene.get("xlim") or [x.min(), x.max()]
    ylim = scene.get("ylim") or [y.min(), y.max()]
    x0, x1 = min(xlim[0], x.min()), max(xlim[1], x.max())
    y0, y1 = min(ylim[0], y.min()), max(ylim[1], y.max())
    # characters are about twice as tall as wide
    height = max(6, int(round(width * (y1 - y0) / max(x1 - x0, 1e-9) / 2)))
    grid = [[" "] * width for _ in range(height)]

    def cell(px: float, py: float) -> tuple[int, int]:
        c = int(round((px - x0) / max(x1 - x0, 1e-9) * (width - 1)))
        r = int(round((y1 - py) / max(y1 - y0, 1e-9) * (height - 1)))
        return min(max(r, 0), height - 1), min(max(c, 0), width - 1)

    radius = scene.get("circle_radius")
    if radius:
        for a in np.linspace(0, 2 * np.pi, 4 * width, endpoint=False):
            r, c = cell(radius * np.cos(a), radius * np.sin(a))
            grid[r][c] = "."
    for wx in scene.get("walls_x") or []:
        for r in range(height):
            grid[r][cell(wx, y0)[1]] = "|"
    for hx, hy, hr in scene.get("hazards") or []:
        for a in np.linspace(0, 2 * np.pi, 16, endpoint=False):
            r, c = cell(hx + hr * np.cos(a), hy + hr * np.sin(a))
            grid[r][c] = "o"
    for px, py in zip(x, y):
        r, c = cell(px, py)
        grid[r][c] = "*"
    r, c = cell(x[0], y[0])
    grid[r][c] = "S"
    r, c = cell(x[-1], y[-1])
    grid[r][c] = "E"
    border = "+" + "-" * width + "+"
    return "\n".join([border, *("|" + "".join(row) + "|" for row in grid), border])
