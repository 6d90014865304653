"""Figures of a run, in the style of the thesis's figures 16-23 (trajectories) and 33-34 (tracking error).

Green: the kinematic model's path z; red: the vehicle's path r; yellow: the error segments between the two at
the same instant; grey: obstacle cells; light blue: the assigned route cells; more cell groups (requests, fine
obstacles) in the colours their caller gives, each with its legend entry. PNG, SVG or PDF at a chosen dpi
(FigureStyle), and an optional animation of the flight seen from above (trajectory.gif, written by pillow).

matplotlib is imported by the functions that draw, not with this module, and a figure written to a file is a
Figure outside pyplot (figure_style.file_figure): drawing one chooses no backend and changes no global state.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from planner_controller.flight.figure_style import DEFAULT_DPI, file_figure, tight
from planner_controller.flight.runlog import private_open
from planner_controller.grid import Cell

if TYPE_CHECKING:
    from matplotlib.figure import Figure
    from matplotlib.patches import Patch

Z_LABEL = r"abstract model $z$ ($\Sigma_k$)"
R_LABEL = r"vehicle $r$"
ERROR_LABEL = r"error $r - z$ at one instant"
BOUND_LABEL = r"bound $2\,v_{max}/k$"
ERROR_LINES = 60  # yellow error segments drawn along a run


def _cube_faces(cell: Sequence[int], h: float) -> list[list[tuple[float, float, float]]]:
    x0, y0, z0 = (c * h for c in cell)
    x1, y1, z1 = x0 + h, y0 + h, z0 + h
    v = [(x0, y0, z0), (x1, y0, z0), (x1, y1, z0), (x0, y1, z0), (x0, y0, z1), (x1, y0, z1), (x1, y1, z1), (x0, y1, z1)]
    faces = ((0, 1, 2, 3), (4, 5, 6, 7), (0, 1, 5, 4), (2, 3, 7, 6), (1, 2, 6, 5), (0, 3, 7, 4))
    return [[v[i] for i in f] for f in faces]


def _cells_3d(ax, cells: Iterable[Cell], h: float, color: str, alpha: float) -> None:
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    faces = [face for cell in cells for face in _cube_faces(cell, h)]
    if faces:
        ax.add_collection3d(Poly3DCollection(faces, facecolor=color, edgecolor="0.5", linewidth=0.2, alpha=alpha))


def _error_segments(z: np.ndarray, r: np.ndarray) -> np.ndarray:
    """At most ERROR_LINES segments from z to r at the same instant, evenly spread along the run: (n, 2, dims)."""
    n = len(z)
    i = np.unique(np.linspace(0, n - 1, min(n, ERROR_LINES)).astype(int)) if n else np.empty(0, dtype=int)
    return np.stack([z[i], r[i]], axis=1)


ERROR_GID = "error segments"  # the collection of the error segments, which the animation leaves out


def _error_collection(segments: np.ndarray, three_d: bool = False):
    """The error segments as one collection: one artist to draw instead of one line per segment (they took a
    third of a run's figure time)."""
    if three_d:
        from mpl_toolkits.mplot3d.art3d import Line3DCollection as Lines
    else:
        from matplotlib.collections import LineCollection as Lines
    return Lines(segments, colors="gold", linewidths=0.8, capstyle="projecting", gid=ERROR_GID)


CellGroup = tuple[Iterable[Cell], float, str, str]  # cells, their size (m), a colour, its legend label
Label = tuple[str, Sequence[float]]  # a text and the point (m) it names, e.g. a request at its cell's centre


def _cell_legend(groups: Sequence[tuple[list[Cell], str, float, str]]) -> list[Patch]:
    """One legend entry per non-empty cell group: (cells, colour, alpha, label)."""
    from matplotlib.patches import Patch

    return [Patch(facecolor=color, edgecolor="0.5", alpha=max(alpha, 0.3), label=label)
            for cells, color, alpha, label in groups if cells]


def _figure(path: Path | None, figsize: tuple[float, float]) -> Figure:
    """A new figure: for a file, one outside pyplot; for path None, a pyplot figure on the user's own backend,
    handed back open to be shown (Run.plot in a notebook)."""
    if path is None:
        import matplotlib.pyplot as plt

        return plt.figure(figsize=figsize)
    return file_figure(figsize=figsize)


def _finish(fig: Figure, path: Path | None, dpi: int) -> Figure | None:
    """Write the figure, or hand it back open (path None: the caller shows or saves it)."""
    tight(fig)
    if path is None:
        return fig
    with private_open(path, "wb") as f:  # a run folder's file: its owner's only
        fig.savefig(f, format=path.suffix[1:], dpi=dpi)
    return None


def trajectory_3d(path: Path | None, z: np.ndarray, r: np.ndarray, h: float, route: Iterable[Cell] = (),
                  obstacles: Iterable[Cell] = (), title: str = "", extra: dict[str, np.ndarray] | None = None,
                  labels: tuple[str, str] = (Z_LABEL, R_LABEL), marked: Sequence[CellGroup] = (),
                  names: Sequence[Label] = (), dpi: int = DEFAULT_DPI):
    """The 3D trajectory (thesis figures 20-23, 37): abstract path green, actual red, error lines yellow.

    marked: more cells to draw, each group in its colour with its legend label (requests, fine-resolution
    obstacles); names: texts drawn at points (the request names). Returns the open figure when path is None.
    """
    fig = _figure(path, (7, 6))
    ax = fig.add_subplot(projection="3d", computed_zorder=False)  # the paths drawn last stay in front
    route, obstacles = list(route), list(obstacles)
    groups = [(route, "tab:blue", 0.06, "assigned cells"), (obstacles, "0.4", 0.18, "obstacle cells")]
    groups += [(list(cells), color, 0.45, label) for cells, _, color, label in marked]
    _cells_3d(ax, route, h, "tab:blue", 0.06)
    _cells_3d(ax, obstacles, h, "0.4", 0.18)
    for cells, size, color, _ in marked:
        _cells_3d(ax, cells, size, color, 0.45)
    segments = _error_segments(z, r)
    if len(segments):
        ax.add_collection3d(_error_collection(segments, three_d=True))
    ax.plot(z[:, 0], z[:, 1], z[:, 2], color="green", linewidth=1.5, label=labels[0])
    ax.plot(r[:, 0], r[:, 1], r[:, 2], color="red", linewidth=1.2, label=labels[1])
    for label, other in (extra or {}).items():
        ax.plot(other[:, 0], other[:, 1], other[:, 2], linewidth=1.0, linestyle="--", label=label)
    for text, (x, y, zc) in names:
        ax.text(x, y, zc, f" {text}", fontsize=8, zorder=10)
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
    _legend(ax, groups, "upper left")
    return _finish(fig, path, dpi)


def _legend(ax, groups, loc: str) -> None:
    """The paths' entries, the error segments' and one per cell group: a legend entry for every colour."""
    from matplotlib.lines import Line2D

    handles, _ = ax.get_legend_handles_labels()
    handles.append(Line2D([], [], color="gold", linewidth=0.8, label=ERROR_LABEL))
    ax.legend(handles=handles + _cell_legend(groups), loc=loc, fontsize=7)


def trajectory_xy(path: Path | None, z: np.ndarray, r: np.ndarray, h: float, route: Iterable[Cell] = (),
                  obstacles: Iterable[Cell] = (), title: str = "", extra: dict[str, np.ndarray] | None = None,
                  labels: tuple[str, str] = (Z_LABEL, R_LABEL), marked: Sequence[CellGroup] = (),
                  names: Sequence[Label] = (), dpi: int = DEFAULT_DPI):
    """The X-Y projection (thesis figures 16-19); obstacle columns are drawn once, darker when taller."""
    fig = _xy(_figure(path, (6, 6)), z, r, h, route, obstacles, title, extra, labels, marked, names)
    return _finish(fig, path, dpi)


def _xy(fig: Figure, z: np.ndarray, r: np.ndarray, h: float, route: Iterable[Cell], obstacles: Iterable[Cell],
        title: str, extra: dict[str, np.ndarray] | None, labels: tuple[str, str], marked: Sequence[CellGroup],
        names: Sequence[Label]) -> Figure:
    """Draw trajectory_xy's figure on `fig`."""
    from matplotlib.patches import Rectangle

    ax = fig.subplots()
    groups = [(list(route), h, "tab:blue", 0.12, "assigned cells"), (list(obstacles), h, "0.4", 0.3, "obstacle cells"),
              *((list(c), sz, col, 0.6, label) for c, sz, col, label in marked)]
    for cells, size, color, alpha, _ in groups:
        for i, j in {(c[0], c[1]) for c in cells}:
            ax.add_patch(Rectangle((i * size, j * size), size, size, facecolor=color, edgecolor="0.6",
                                   alpha=alpha))
    segments = _error_segments(z[:, :2], r[:, :2])
    if len(segments):
        ax.add_collection(_error_collection(segments))
    ax.plot(z[:, 0], z[:, 1], color="green", linewidth=1.5, label=labels[0])
    ax.plot(r[:, 0], r[:, 1], color="red", linewidth=1.2, label=labels[1])
    for label, other in (extra or {}).items():
        ax.plot(other[:, 0], other[:, 1], linewidth=1.0, linestyle="--", label=label)
    for text, point in names:
        ax.annotate(text, (point[0], point[1]), fontsize=8, ha="center", va="center")
    ax.set_aspect("equal")
    ax.autoscale_view()
    _axes(ax, title, "x (m)", "y (m)")
    _legend(ax, [(cells, color, alpha, label) for cells, _, color, alpha, label in groups], "best")
    return fig


def tracking_error(path: Path | None, series: dict[str, tuple[np.ndarray, np.ndarray]], bound: float | None,
                   title: str = "", ylabel: str = "tracking error (m)", dpi: int = DEFAULT_DPI):
    """A distance over time, by default the tracking error |r - z| against the bound 2 v_max / k (thesis
    figures 33-34, 39-42)."""
    fig = _figure(path, (7, 3.8))
    ax = fig.subplots()
    for label, (t, error) in series.items():
        ax.plot(t, error, linewidth=1.0, label=label)
    if bound is not None:
        ax.axhline(bound, color="red", linewidth=1.2, label=f"{BOUND_LABEL} = {bound:.2f} m")
    ax.set_ylim(bottom=0.0)
    _axes(ax, title, "t (s)", ylabel)
    ax.legend(loc="best", fontsize=8)
    return _finish(fig, path, dpi)


def _axes(ax, title: str, xlabel: str, ylabel: str) -> None:
    """Labels, title and grid of a 2D figure."""
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(True, linewidth=0.3)


GIF_FRAMES = 120  # frames of trajectory.gif at most, whatever the run's length
GIF_FRAME_MS = 80  # ms each frame shows
GIF_COLORS = 64  # colours of the one palette all frames share


def animation(path: Path, t: np.ndarray, z: np.ndarray, r: np.ndarray, h: float, route: Iterable[Cell] = (),
              obstacles: Iterable[Cell] = (), title: str = "", marked: Sequence[CellGroup] = (),
              names: Sequence[Label] = (), dpi: int = 80) -> None:
    """The flight seen from above as a GIF written by pillow (no ffmpeg): z and r grow frame by frame, the
    vehicle a red dot, the simulated time in a corner. At most GIF_FRAMES frames.

    The still parts (cells, names, legend) are drawn once; each frame restores them and draws only the
    moving artists (matplotlib's blitting), so a frame costs a few milliseconds.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from PIL import Image

    fig = _xy(file_figure(figsize=(6, 6)), z, r, h, route, obstacles, title, None, (Z_LABEL, R_LABEL), marked, names)
    tight(fig)
    fig.set_dpi(dpi)
    ax = fig.axes[0]
    for collection in [c for c in ax.collections if c.get_gid() == ERROR_GID]:
        collection.remove()  # the error segments of the whole run would show the path ahead of the vehicle
    z_line, r_line = ax.lines[0], ax.lines[1]
    dot, = ax.plot([], [], "o", color="red", markersize=6)
    clock = ax.text(0.02, 0.02, "", transform=ax.transAxes, fontsize=9)
    moving = (z_line, r_line, dot, clock)
    for artist in moving:
        artist.set_animated(True)
    canvas = FigureCanvasAgg(fig)  # blitting needs a raster canvas of its own
    canvas.draw()
    background = canvas.copy_from_bbox(fig.bbox)
    frames = []
    for n in np.unique(np.linspace(1, len(t), min(len(t), GIF_FRAMES)).astype(int)):
        z_line.set_data(z[:n, 0], z[:n, 1])
        r_line.set_data(r[:n, 0], r[:n, 1])
        dot.set_data([r[n - 1, 0]], [r[n - 1, 1]])
        clock.set_text(f"t = {t[n - 1]:.1f} s")
        canvas.restore_region(background)
        for artist in moving:
            ax.draw_artist(artist)
        frames.append(Image.fromarray(np.asarray(canvas.buffer_rgba())[..., :3].copy()))
    palette = frames[-1].quantize(colors=GIF_COLORS)  # the last frame holds every colour of the others
    frames = [frame.quantize(palette=palette, dither=Image.Dither.NONE) for frame in frames]
    with private_open(path, "wb") as f:
        frames[0].save(f, format="GIF", save_all=True, append_images=frames[1:], duration=GIF_FRAME_MS, loop=0)
