"""Pictures of a forecast: the person's last second, each candidate's forecast, the robot.

Two orthographic views side by side, top (x-y) and side (x-z), because a single 3-D view hides
exactly the depth that decides whether a hand and a gripper meet. Each candidate is drawn in a
colour that says its clearance: red under 0.2 m, through yellow, to green at 0.5 m and more.
Needs matplotlib (the `[plot]` extra); the Agg backend, so no display is required.
"""

from __future__ import annotations

from pathlib import Path
from typing import Iterable, Mapping

import numpy as np

# Skeleton edges between the 9 contract joints (BackTop, L/R shoulder, elbow, wrist, hand).
BONES = ((0, 1), (0, 2), (1, 3), (3, 5), (5, 7), (2, 4), (4, 6), (6, 8))
HAND_JOINTS = (5, 6, 7, 8)
VIEWS = (("top (x-y)", 0, 1), ("side (x-z)", 0, 2))
CLEARANCE_RED_M = 0.2
CLEARANCE_GREEN_M = 0.5
RED, YELLOW, GREEN = (0.86, 0.15, 0.12), (0.95, 0.75, 0.1), (0.15, 0.68, 0.25)


def _matplotlib():
    try:
        import matplotlib
    except ImportError as error:  # pragma: no cover - depends on the install
        raise RuntimeError("plotting needs matplotlib: pip install 'interact-client[plot]'") from error
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def clearance_colour(clearance_m: float) -> tuple[float, float, float]:
    """Red below 0.2 m, yellow halfway, green from 0.5 m on (the UI uses the same scale)."""
    f = float(np.clip((clearance_m - CLEARANCE_RED_M) / (CLEARANCE_GREEN_M - CLEARANCE_RED_M), 0.0, 1.0))
    red, yellow, green = np.array(RED), np.array(YELLOW), np.array(GREEN)
    colour = red + (yellow - red) * (2 * f) if f < 0.5 else yellow + (green - yellow) * (2 * f - 1)
    return tuple(float(c) for c in colour)


def _skeleton(ax, pose: np.ndarray, a: int, b: int, **style) -> None:
    for i, j in BONES:
        ax.plot([pose[i, a], pose[j, a]], [pose[i, b], pose[j, b]], **style)


def _limits(points: np.ndarray, pad: float = 0.15) -> tuple[np.ndarray, np.ndarray]:
    points = points.reshape(-1, 3)
    points = points[np.all(np.isfinite(points), axis=1) & np.any(points != 0.0, axis=1)]
    lo, hi = points.min(axis=0) - pad, points.max(axis=0) + pad
    return lo, hi


def draw_scene(axes, human_history: np.ndarray, robot_history: np.ndarray, forecasts=None,
               candidates: Mapping[str, np.ndarray] | None = None, recorded_future: np.ndarray | None = None,
               title: str | None = None, limits: tuple[np.ndarray, np.ndarray] | None = None) -> int:
    """Draw one scene on two axes (top, side); return how many forecasts were drawn.

    forecasts: a ForecastResult (or None); candidates: id -> goal keypoints [2, 3], where known;
    recorded_future: what the person really did [15, 9, 3], dashed, for comparison;
    limits: (lo, hi) xyz corners of the view, fixed for every frame of an animation (default: this
    scene's extent).
    """
    human_history = np.asarray(human_history, dtype=float)
    robot_history = np.asarray(robot_history, dtype=float)
    everything = [human_history.reshape(-1, 3), robot_history.reshape(-1, 3)]
    drawn = 0
    for ax, (name, a, b) in zip(axes, VIEWS):
        ax.clear()
        for k, alpha in ((0, 0.15), (7, 0.3)):
            _skeleton(ax, human_history[k], a, b, color="0.3", alpha=alpha, lw=1)
        _skeleton(ax, human_history[-1], a, b, color="black", lw=2)
        ax.scatter(human_history[-1, :, a], human_history[-1, :, b], s=10, color="black", zorder=3)
        for j in HAND_JOINTS:
            ax.plot(human_history[:, j, a], human_history[:, j, b], color="0.4", lw=0.8, alpha=0.6)
        if recorded_future is not None:
            _skeleton(ax, np.asarray(recorded_future)[-1], a, b, color="0.45", lw=1.2, ls="--")
        ax.plot(robot_history[:, 1, a], robot_history[:, 1, b], color="tab:blue", lw=1.2)
        ax.plot(robot_history[-1, :, a], robot_history[-1, :, b], color="tab:blue", lw=3, solid_capstyle="round")
        if forecasts is not None:
            for forecast in forecasts.forecasts:
                colour = clearance_colour(forecast.min_clearance_m)
                future = forecast.human_future
                _skeleton(ax, future[-1], a, b, color=colour, lw=1.8, alpha=0.9)
                for j in HAND_JOINTS:
                    path = np.concatenate([human_history[-1:, j], future[:, j]])
                    ax.plot(path[:, a], path[:, b], color=colour, lw=1.2)
                goal = (candidates or {}).get(forecast.id)
                if goal is not None:
                    goal = np.asarray(goal, dtype=float)
                    ax.plot([robot_history[-1, 1, a], goal[1, a]], [robot_history[-1, 1, b], goal[1, b]],
                            color=colour, lw=1, ls=":")
                    ax.plot(goal[:, a], goal[:, b], color=colour, lw=3, solid_capstyle="round")
                    ax.annotate(forecast.id, (goal[1, a], goal[1, b]), fontsize=7, color="0.2",
                                xytext=(3, 3), textcoords="offset points")
                if ax is axes[0]:
                    drawn += 1
        ax.set_title(name, fontsize=9)
        ax.set_xlabel("xyz"[a] + " (m)")
        ax.set_ylabel("xyz"[b] + " (m)")
        ax.set_aspect("equal", adjustable="box")
        ax.grid(True, lw=0.3)
    # The view is framed on what was observed (a wild forecast is clipped, not zoomed out to).
    if recorded_future is not None:
        everything += [np.asarray(recorded_future, dtype=float).reshape(-1, 3)]
    if candidates:
        everything += [np.asarray(v, dtype=float).reshape(-1, 3) for v in candidates.values()]
    lo, hi = limits if limits is not None else _limits(np.concatenate(everything), pad=0.4)
    for ax, (_, a, b) in zip(axes, VIEWS):
        ax.set_xlim(lo[a], hi[a])
        ax.set_ylim(lo[b], hi[b])
    if title:
        axes[0].figure.suptitle(title, fontsize=10)
    return drawn


def scene_limits(*arrays: np.ndarray, pad: float = 0.4) -> tuple[np.ndarray, np.ndarray]:
    """The (lo, hi) corners that frame all these points (untracked zeros ignored)."""
    return _limits(np.concatenate([np.asarray(a, dtype=float).reshape(-1, 3) for a in arrays]), pad=pad)


def _legend(fig) -> None:
    from matplotlib.lines import Line2D

    handles = [
        Line2D([], [], color="black", lw=2, label="person now (grey: last second)"),
        Line2D([], [], color="tab:blue", lw=3, label="robot keypoints"),
        Line2D([], [], color=clearance_colour(0.0), lw=2, label=f"forecast, clearance < {CLEARANCE_RED_M} m"),
        Line2D([], [], color=clearance_colour(0.35), lw=2, label="forecast, clearance 0.35 m"),
        Line2D([], [], color=clearance_colour(1.0), lw=2, label=f"forecast, clearance >= {CLEARANCE_GREEN_M} m"),
        Line2D([], [], color="0.45", lw=1.2, ls="--", label="recorded future"),
    ]
    fig.legend(handles=handles, loc="lower center", ncol=3, fontsize=7, frameon=False)


def figure():
    plt = _matplotlib()
    fig, axes = plt.subplots(1, 2, figsize=(11, 5.2))
    fig.subplots_adjust(bottom=0.2, top=0.88, wspace=0.25)
    _legend(fig)
    return fig, axes


def save_png(path: str | Path, human_history, robot_history, forecasts=None, candidates=None,
             recorded_future=None, title: str | None = None, limits=None, dpi: int = 110) -> Path:
    """Write one scene as a PNG; return its path."""
    plt = _matplotlib()
    fig, axes = figure()
    draw_scene(axes, human_history, robot_history, forecasts, candidates, recorded_future, title, limits)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path


def save_gif(path: str | Path, scenes: Iterable[dict], fps: float = 15.0, dpi: int = 80) -> int:
    """Write an animated GIF, one frame per scene (the keyword arguments of `draw_scene`);
    return the number of frames."""
    plt = _matplotlib()
    from matplotlib.animation import PillowWriter

    fig, axes = figure()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    writer = PillowWriter(fps=fps)
    frames = 0
    with writer.saving(fig, str(path), dpi):
        for scene in scenes:
            draw_scene(axes, **scene)
            writer.grab_frame()
            frames += 1
    plt.close(fig)
    return frames
