"""PNG figures of a run, in the style of the thesis's figures 16-23 (trajectories) and 33-34 (tracking error).

Green: the kinematic model's path z; red: the vehicle's path r; yellow: the error segments between the two at
the same instant; grey: obstacle cells; light blue: the assigned route cells.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from mpl_toolkits.mplot3d.art3d import Poly3DCollection  # noqa: E402

from planner_controller.runlog import private_open  # noqa: E402
from planner_controller.vector_field import Cell  # noqa: E402

ERROR_LINES = 60  # yellow error segments drawn along a run


def _cube_faces(cell: Sequence[int], h: float) -> list[list[tuple[float, float, float]]]:
    x0, y0, z0 = (c * h for c in cell)
    x1, y1, z1 = x0 + h, y0 + h, z0 + h
    v = [(x0, y0, z0), (x1, y0, z0), (x1, y1, z0), (x0, y1, z0), (x0, y0, z1), (x1, y0, z1), (x1, y1, z1), (x0, y1, z1)]
    faces = ((0, 1, 2, 3), (4, 5, 6, 7), (0, 1, 5, 4), (2, 3, 7, 6), (1, 2, 6, 5), (0, 3, 7, 4))
    return [[v[i] for i in f] for f in faces]


def _cells_3d(ax, cells: Iterable[Cell], h: float, color: str, alpha: float) -> None:
    faces = [face for cell in cells for face in _cube_faces(cell, h)]
    if faces:
        ax.add_collection3d(Poly3DCollection(faces, facecolor=color, edgecolor="0.5", linewidth=0.2, alpha=alpha))


def _error_indices(n: int) -> np.ndarray:
    return np.unique(np.linspace(0, n - 1, min(n, ERROR_LINES)).astype(int)) if n else np.empty(0, dtype=int)


CellGroup = tuple[Iterable[Cell], float, str]  # cells, their size (m), a colour


def trajectory_3d(path: Path, z: np.ndarray, r: np.ndarray, h: float, route: Iterable[Cell] = (),
                  obstacles: Iterable[Cell] = (), title: str = "", extra: dict[str, np.ndarray] | None = None,
                  labels: tuple[str, str] = ("abstract model z", "vehicle r"),
                  marked: Sequence[CellGroup] = ()) -> None:
    """The 3D trajectory (thesis figures 20-23, 37): abstract path green, actual red, error lines yellow.

    marked: more cells to draw, each group in its colour (requests, fine-resolution obstacles).
    """
    fig = plt.figure(figsize=(7, 6))
    ax = fig.add_subplot(projection="3d", computed_zorder=False)  # the paths drawn last stay in front
    route, obstacles = list(route), list(obstacles)
    _cells_3d(ax, route, h, "tab:blue", 0.06)
    _cells_3d(ax, obstacles, h, "0.4", 0.18)
    for cells, size, color in marked:
        _cells_3d(ax, cells, size, color, 0.45)
    for i in _error_indices(len(z)):
        ax.plot(*zip(z[i], r[i], strict=True), color="gold", linewidth=0.8)
    ax.plot(z[:, 0], z[:, 1], z[:, 2], color="green", linewidth=1.5, label=labels[0])
    ax.plot(r[:, 0], r[:, 1], r[:, 2], color="red", linewidth=1.2, label=labels[1])
    for label, other in (extra or {}).items():
        ax.plot(other[:, 0], other[:, 1], other[:, 2], linewidth=1.0, linestyle="--", label=label)
    corners = [c for cell in (*route, *obstacles) for c in (np.array(cell) * h, (np.array(cell) + 1) * h)]
    points = np.vstack([z, r, *corners])
    lo, hi = points.min(axis=0), points.max(axis=0)
    span = max(hi - lo) / 2 or 1.0
    mid = (lo + hi) / 2
    ax.set_xlim(mid[0] - span, mid[0] + span)
    ax.set_ylim(mid[1] - span, mid[1] + span)
    ax.set_zlim(max(0.0, mid[2] - span), mid[2] + span)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.set_title(title)
    ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    with private_open(path, "wb") as f:
        fig.savefig(f, format="png", dpi=110)
    plt.close(fig)


def trajectory_xy(path: Path, z: np.ndarray, r: np.ndarray, h: float, route: Iterable[Cell] = (),
                  obstacles: Iterable[Cell] = (), title: str = "", extra: dict[str, np.ndarray] | None = None,
                  labels: tuple[str, str] = ("abstract model z", "vehicle r"),
                  marked: Sequence[CellGroup] = ()) -> None:
    """The X-Y projection (thesis figures 16-19); obstacle columns are drawn once, darker when taller."""
    fig, ax = plt.subplots(figsize=(6, 6))
    groups = [(route, h, "tab:blue", 0.12), (obstacles, h, "0.4", 0.3), *((c, sz, col, 0.6) for c, sz, col in marked)]
    for cells, size, color, alpha in groups:
        for i, j in {(c[0], c[1]) for c in cells}:
            ax.add_patch(plt.Rectangle((i * size, j * size), size, size, facecolor=color, edgecolor="0.6",
                                       alpha=alpha))
    for i in _error_indices(len(z)):
        ax.plot([z[i, 0], r[i, 0]], [z[i, 1], r[i, 1]], color="gold", linewidth=0.8)
    ax.plot(z[:, 0], z[:, 1], color="green", linewidth=1.5, label=labels[0])
    ax.plot(r[:, 0], r[:, 1], color="red", linewidth=1.2, label=labels[1])
    for label, other in (extra or {}).items():
        ax.plot(other[:, 0], other[:, 1], linewidth=1.0, linestyle="--", label=label)
    ax.set_aspect("equal")
    ax.autoscale_view()
    _save(fig, ax, path, title, "x (m)", "y (m)")


def tracking_error(path: Path, series: dict[str, tuple[np.ndarray, np.ndarray]], bound: float | None,
                   title: str = "") -> None:
    """Tracking error |r - z| over time against the bound 2 v_max / k (thesis figures 33-34, 39-42)."""
    fig, ax = plt.subplots(figsize=(7, 3.8))
    for label, (t, error) in series.items():
        ax.plot(t, error, linewidth=1.0, label=label)
    if bound is not None:
        ax.axhline(bound, color="red", linewidth=1.2, label=f"bound 2 v_max / k = {bound:.2f} m")
    ax.set_ylim(bottom=0.0)
    _save(fig, ax, path, title, "t (s)", "tracking error (m)")


def _save(fig, ax, path: Path, title: str, xlabel: str, ylabel: str) -> None:
    """Labels, grid and legend of a 2D figure, then write it and free it."""
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(True, linewidth=0.3)
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    with private_open(path, "wb") as f:
        fig.savefig(f, format="png", dpi=110)
    plt.close(fig)
