"""Pictures of one rollout for a person to judge: PNG plots and GIF animations.

Navigation cases (scene kind "xy") show the path in the plane, coloured by time, with its start
and end marked, inside the arena bounds and with the objects the environment itself shows
(hazards, the circle, walls, a goal). Velocity cases (kind "time") show the signal against time.
The learned or true constraint is never drawn. Uses matplotlib's object API (no pyplot), so it is
safe to call from server threads.
"""

from __future__ import annotations

import io
import threading
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from cospec.errors import ConfigError
from cospec.fileio import write_bytes

__all__ = ["xy_columns", "trace_figure", "trace_png", "save_trace_plot", "write_animation"]

_RENDER_LOCK = threading.RLock()
HAZARD = "#6c63d9"
CIRCLE = "#2e9d57"
WALL = "#8a8f98"
PATH_CMAP = "viridis"


def xy_columns(signals: Sequence[str], scene: dict) -> tuple[int, int]:
    """Indices of the x and y signals: scene's "x_signal"/"y_signal", else "x"/"y", else 0/1."""
    names = list(signals)
    cols = []
    for axis, fallback in (("x", 0), ("y", 1)):
        name = scene.get(f"{axis}_signal", axis)
        if name in names:
            cols.append(names.index(name))
        elif f"{axis}_signal" in scene:
            raise ConfigError(f"scene.{axis}_signal {name!r} is not one of the signals {names}")
        else:
            cols.append(fallback)
    if len(names) < 2:
        raise ConfigError(f"an 'xy' scene needs two signals; the traces have {names}")
    return cols[0], cols[1]


def _time_columns(signals: Sequence[str], scene: dict) -> list[int]:
    """The signal named by scene["signal"], or every signal when the scene names none."""
    names = list(signals)
    name = scene.get("signal")
    if name is None:
        return list(range(len(names)))
    if name not in names:
        raise ConfigError(f"scene.signal {name!r} is not one of the signals {names}")
    return [names.index(name)]


def _draw_xy(fig, trace: np.ndarray, signals: Sequence[str], scene: dict) -> None:
    from matplotlib.collections import LineCollection
    from matplotlib.patches import Circle, Rectangle

    ax = fig.add_subplot(1, 1, 1)
    ix, iy = xy_columns(signals, scene)
    x, y = trace[:, ix], trace[:, iy]
    xlim = scene.get("xlim") or [float(x.min()) - 0.5, float(x.max()) + 0.5]
    ylim = scene.get("ylim") or [float(y.min()) - 0.5, float(y.max()) + 0.5]
    ax.add_patch(
        Rectangle(
            (xlim[0], ylim[0]),
            xlim[1] - xlim[0],
            ylim[1] - ylim[0],
            fill=False,
            lw=1.2,
            ec="#444a53",
            zorder=1,
        )
    )
    radius = scene.get("circle_radius")
    if radius:
        ax.add_patch(Circle((0, 0), radius, fc=CIRCLE, alpha=0.10, ec="none", zorder=0))
        ax.add_patch(Circle((0, 0), radius, fill=False, ec=CIRCLE, lw=1.5, zorder=1))
    for i, (hx, hy, hr) in enumerate(scene.get("hazards") or []):
        ax.add_patch(
            Circle(
                (hx, hy),
                hr,
                fc=HAZARD,
                alpha=0.35,
                ec=HAZARD,
                lw=1.0,
                zorder=1,
                label="hazard" if i == 0 else None,
            )
        )
    for i, wx in enumerate(scene.get("walls_x") or []):
        ax.plot(
            [wx, wx],
            ylim,
            color=WALL,
            lw=4,
            alpha=0.7,
            solid_capstyle="butt",
            zorder=1,
            label="wall" if i == 0 else None,
        )
    goal = scene.get("goal")
    if goal:
        ax.add_patch(Circle(goal[:2], goal[2], fc=CIRCLE, alpha=0.4, ec=CIRCLE, zorder=1))

    steps = np.arange(len(x))
    if len(x) > 1:
        points = np.stack([x, y], axis=1).reshape(-1, 1, 2)
        segments = np.concatenate([points[:-1], points[1:]], axis=1)
        lc = LineCollection(segments, cmap=PATH_CMAP, linewidths=2.2, zorder=3)
        lc.set_array(steps[:-1].astype(float))
        lc.set_clim(0, max(len(x) - 1, 1))
        ax.add_collection(lc)
        cbar = fig.colorbar(lc, ax=ax, fraction=0.046, pad=0.03)
        cbar.set_label("time step")
    ax.plot(x[0], y[0], "o", ms=10, mfc="white", mec="#1b1f24", mew=2, zorder=5, label="start")
    ax.plot(x[-1], y[-1], "X", ms=11, mfc="#1b1f24", mec="white", mew=1, zorder=5, label="end")
    pad_x = 0.04 * (xlim[1] - xlim[0])
    pad_y = 0.04 * (ylim[1] - ylim[0])
    ax.set_xlim(min(xlim[0], x.min()) - pad_x, max(xlim[1], x.max()) + pad_x)
    ax.set_ylim(min(ylim[0], y.min()) - pad_y, max(ylim[1], y.max()) + pad_y)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel(signals[ix])
    ax.set_ylabel(signals[iy])
    ax.grid(True, lw=0.4, alpha=0.4)
    ax.legend(
        loc="upper center",
        bbox_to_anchor=(0.5, -0.11),
        ncol=4,
        fontsize=8,
        frameon=False,
        handlelength=1.4,
    )


def _draw_time(fig, trace: np.ndarray, signals: Sequence[str], scene: dict) -> None:
    cols = _time_columns(signals, scene)
    t = np.arange(trace.shape[0])
    axes = fig.subplots(len(cols), 1, sharex=True, squeeze=False)[:, 0]
    for ax, col in zip(axes, cols):
        v = trace[:, col]
        ax.plot(t, v, color="#2f6fdf", lw=1.6)
        ax.fill_between(t, v, v.min(), color="#2f6fdf", alpha=0.08)
        ax.set_xlim(0, max(len(v) - 1, 1))
        ax.set_ylabel(signals[col])
        ax.grid(True, lw=0.4, alpha=0.4)
    axes[-1].set_xlabel("time step")


def trace_figure(trace: np.ndarray, signals: Sequence[str], scene: dict, title: str | None = None):
    """A matplotlib Figure of one trace ``(T, S)`` (its valid samples only)."""
    from matplotlib.figure import Figure

    trace = np.asarray(trace, dtype=float)
    if trace.ndim != 2 or trace.shape[1] != len(signals) or trace.shape[0] == 0:
        raise ValueError(f"trace has shape {trace.shape}; expected (T, {len(signals)}), T >= 1")
    kind = scene.get("kind")
    if kind == "xy":
        size = (6.4, 5.2)
    else:
        size = (7.2, 4.2 if len(_time_columns(signals, scene)) == 1 else 1.2 + 1.5 * len(signals))
    fig = Figure(figsize=size, dpi=100)
    if kind == "xy":
        _draw_xy(fig, trace, signals, scene)
    elif kind == "time":
        _draw_time(fig, trace, signals, scene)
    else:
        raise ConfigError(f"scene.kind must be 'xy' or 'time', got {kind!r}")
    if title:
        fig.suptitle(title, fontsize=11)
    fig.tight_layout()
    return fig


def trace_png(
    trace: np.ndarray, signals: Sequence[str], scene: dict, title: str | None = None
) -> bytes:
    """The plot of one trace as PNG bytes."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    with _RENDER_LOCK:  # rendering is CPU-bound anyway; one at a time keeps matplotlib safe
        fig = trace_figure(trace, signals, scene, title)
        FigureCanvasAgg(fig)
        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=100)
    return buf.getvalue()


def save_trace_plot(
    path: Path, trace: np.ndarray, signals: Sequence[str], scene: dict, title: str | None = None
) -> Path:
    """Write the PNG plot of one trace to ``path`` atomically."""
    return write_bytes(Path(path), trace_png(trace, signals, scene, title))


def write_animation(frames: np.ndarray, path: Path, fps: float = 10.0) -> Path:
    """Write rollout frames (uint8 ``(k, H, W, 3)``) as a looping GIF at ``path``, atomically."""
    from PIL import Image

    frames = np.asarray(frames)
    if frames.ndim != 4 or frames.shape[-1] != 3 or len(frames) == 0:
        raise ValueError(f"frames has shape {frames.shape}; expected (k, H, W, 3) with k >= 1")
    if frames.dtype != np.uint8:
        raise ValueError(f"frames must be uint8, got {frames.dtype}")
    if fps <= 0:
        raise ValueError(f"fps must be positive, got {fps}")
    images = [Image.fromarray(f) for f in frames]
    buf = io.BytesIO()
    images[0].save(
        buf,
        format="GIF",
        save_all=True,
        append_images=images[1:],
        duration=max(int(round(1000 / fps)), 20),
        loop=0,
        optimize=False,
    )
    return write_bytes(Path(path), buf.getvalue())
