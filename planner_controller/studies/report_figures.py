"""The figures of the experiments' report, drawn from the run folders that results.json names (each
experiment module's `draw` says which).

In the style of the thesis's chapter 6 (plots.py): trajectories with the kinematic model z and the vehicle r
(figures 16-32, 35-38, 43), the tracking error against the bound (33-34, 39-42), and the sweeps' own plots
(the excursion against v_max, the highest safe v_max against the interface's time scale k, the bound ratio on
the double integrator).
"""

from __future__ import annotations

import itertools
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from planner_controller.flight import plots
from planner_controller.flight.figure_style import file_figure, tight
from planner_controller.grid import cell_of
from planner_controller.planning.environment import Environment
from planner_controller.scenario import load
from planner_controller.studies.experiments.records import Figure, Row, Steady
from planner_controller.studies.report import ASR, FIGURES, PD, RunFolder, steady_mask

if TYPE_CHECKING:
    from planner_controller.studies.experiments.e1 import E1Sweep
    from planner_controller.studies.experiments.e6 import E6, DoubleIntegrator


def _positions(trace: Mapping[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    z = np.column_stack([trace["z_x"], trace["z_y"], trace["z_z"]])
    r = np.column_stack([trace["r_x"], trace["r_y"], trace["r_z"]])
    return z, r


OBSTACLE = "#808080"
GLOBAL_REQUEST = "#2ca02c"
LOCAL_REQUESTS = ("#17becf", "#f5e050", "#e377c2", "#ff7f0e")  # by priority: figure 37's cyan, then yellow
FINE_OBSTACLE = "#d4a017"  # figure 43's yellow cells, darker than a local request's


def _local_colors(env: Environment) -> dict[Any, str]:
    ranked = sorted(env.local_requests, key=lambda req: (req.priority, req.name))
    return {req: LOCAL_REQUESTS[i % len(LOCAL_REQUESTS)] for i, req in enumerate(ranked)}


def _fine_cells(env: Environment) -> list[tuple[np.ndarray, float]]:
    """Every fine obstacle as (lower corner (m), edge (m))."""
    h = env.cell_size
    return [(np.array(c) * h / region.refinement, h / region.refinement)
            for region in env.fine_regions for c in region.obstacle_cells()]


def _voxel_faces(filled: np.ndarray) -> dict[tuple[int, int, int], list[np.ndarray]]:
    """The faces `Axes3D.voxels` draws (between a filled voxel and an empty one or the outside), per voxel as
    corner indices, in its order: the voxels in the order it meets them, each face wound as it winds it (the
    winding sets the shading)."""
    square = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], dtype=np.intp)
    faces: dict[tuple[int, int, int], list[np.ndarray]] = {}
    permute = np.eye(3, dtype=np.intp)
    for _ in range(3):  # the YZ, ZX and XY orientations, as voxels cycles them
        pc, qc, rc = (int(n) for n in permute.T.dot(filled.shape))
        pos = square.dot(permute.T)
        neg = pos[::-1]
        for p in range(pc):
            for q in range(qc):
                column = [tuple(int(i) for i in permute.dot([p, q, r])) for r in range(rc + 1)]
                if filled[column[0]]:
                    faces.setdefault(column[0], []).append(np.array(column[0]) + neg)
                for a, b in itertools.pairwise(column[:rc]):
                    if filled[a] and not filled[b]:
                        faces.setdefault(a, []).append(np.array(b) + pos)
                    elif not filled[a] and filled[b]:
                        faces.setdefault(b, []).append(np.array(b) + neg)
                if filled[column[rc - 1]]:
                    faces.setdefault(column[rc - 1], []).append(np.array(column[rc]) + pos)
        permute = np.roll(permute, 1, axis=0)
    return faces


@dataclass(frozen=True)
class Voxels:
    """One `Axes3D.voxels` call's arguments: the grid's corners (3 arrays), which voxels are filled, each
    voxel's face colour, the edge colour of its faces."""

    corners: np.ndarray
    filled: np.ndarray
    colors: np.ndarray
    edgecolor: str


def voxels(ax, groups: Sequence[Voxels], linewidth: float) -> None:
    """`ax.voxels(*g.corners, g.filled, facecolors=g.colors, edgecolor=g.edgecolor, linewidth=linewidth)` for
    each group in turn: their faces, shaded as it shades them, and its data limits, in a fraction of its time.
    Every face of every group goes into one collection, shaded in one call and added without rescaling the axes
    (world_3d sets the limits itself). `Axes3D.voxels` makes a collection per voxel, and drawing a figure costs
    about a millisecond per collection (a world of 1,500 voxels: half of its figure's time); in one collection
    the faces are depth-sorted face by face, rather than voxel by voxel, so translucent faces blend in another
    order where they overlap."""
    from mpl_toolkits.mplot3d import art3d

    every: list[np.ndarray] = []
    colored, edges = [], []
    for g in groups:
        x, y, z = (np.broadcast_to(c, tuple(np.array(g.filled.shape) + 1)) for c in g.corners)
        had_data = ax.has_data() or bool(every)  # the earlier groups' faces are on the axes for voxels
        ax.auto_scale_xyz(x, y, z)  # the data limits voxels sets first
        polygons = {coord: [np.stack([x[tuple(f.T)], y[tuple(f.T)], z[tuple(f.T)]], axis=-1) for f in faces]
                    for coord, faces in _voxel_faces(g.filled).items()}
        faces = [face for found in polygons.values() for face in found]
        if faces and not had_data:  # voxels' first collection on empty axes sets the data limits to its own
            ax.auto_scale_xyz(*np.concatenate(faces).T, had_data=False)
        every += faces
        colored += [np.repeat(mcolors_rgba(g.colors[coord]), len(found), axis=0) for coord, found in polygons.items()]
        edges.append(np.repeat(mcolors_rgba(g.edgecolor), len(faces), axis=0))
    if not every:
        return
    shaded = art3d._shade_colors(np.concatenate(colored), art3d._generate_normals(every))  # as shade=True does
    ax.add_collection3d(art3d.Poly3DCollection(every, facecolors=shaded, edgecolors=np.concatenate(edges),
                                               linewidth=linewidth), autolim=False)


def mcolors_rgba(color: Any) -> np.ndarray:
    from matplotlib import colors

    return colors.to_rgba_array(color)


def error_axes(ax) -> None:
    """The axes of a tracking error over time: labels, a floor at 0, a light grid."""
    ax.set_xlabel("t (s)")
    ax.set_ylabel("tracking error (m)")
    ax.set_ylim(bottom=0.0)
    ax.grid(True, linewidth=0.3)


def world_3d(ax, env: Environment, z: np.ndarray, r: np.ndarray) -> None:
    """Obstacles grey, global requests green, local requests by priority, fine obstacles dark yellow; z blue,
    the vehicle r red."""
    h, shape = env.cell_size, env.shape
    filled = np.zeros(shape, dtype=bool)
    colors = np.empty(shape, dtype=object)
    for c in env.obstacle_cells():
        filled[c], colors[c] = True, OBSTACLE + "30"
    for cells_ in env.global_requests.values():
        for c in cells_:
            filled[c], colors[c] = True, GLOBAL_REQUEST + "a0"
    for req, color in _local_colors(env).items():
        filled[req.cell], colors[req.cell] = True, color + "a0"
    ax.set_autoscale_on(False)  # the limits are set below: voxels would rescale the axes once per voxel
    groups = [Voxels(np.indices(np.array(shape) + 1) * h, filled, colors, "#40404020")]
    for region in env.fine_regions:  # in the same collection: the fine faces depth-sorted among the coarse ones
        n = region.refinement
        fine = np.zeros((n, n, n), dtype=bool)
        for c in region.obstacles:
            fine[c] = True
        corner = np.array(region.cell) * h
        groups.append(Voxels(corner[:, None, None, None] + np.indices((n + 1,) * 3) * h / n, fine,
                             np.full(fine.shape, FINE_OBSTACLE + "c0", dtype=object), "#60400060"))
    voxels(ax, groups, linewidth=0.2)
    ax.plot(z[:, 0], z[:, 1], z[:, 2], color="tab:blue", linewidth=1.4, label="abstract model z")
    ax.plot(r[:, 0], r[:, 1], r[:, 2], color="red", linewidth=1.0, label="vehicle r")
    ax.set_xlim(0, shape[0] * h)
    ax.set_ylim(0, shape[1] * h)
    ax.set_zlim(0, shape[2] * h)
    ax.set_box_aspect(shape)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.legend(loc="upper left", fontsize=8)


def world_xy(ax, env: Environment, z: np.ndarray, r: np.ndarray) -> None:
    """The same seen from above: an obstacle column is darker the more of its cells are obstacles."""
    from matplotlib.patches import Rectangle

    h, shape = env.cell_size, env.shape
    columns: dict[tuple[int, int], int] = {}
    for c in env.obstacle_cells():
        columns[c[:2]] = columns.get(c[:2], 0) + 1
    for (i, j), count in columns.items():
        ax.add_patch(Rectangle((i * h, j * h), h, h, color=OBSTACLE, alpha=0.1 + 0.6 * count / shape[2],
                               linewidth=0))
    for label, cells_ in env.global_requests.items():
        for c in cells_:
            ax.add_patch(Rectangle((c[0] * h, c[1] * h), h, h, color=GLOBAL_REQUEST, alpha=0.7))
            ax.annotate(f"{label} {list(c)}", ((c[0] + 0.5) * h, (c[1] + 1.05) * h), fontsize=7, ha="center")
    for req, color in _local_colors(env).items():
        ax.add_patch(Rectangle((req.cell[0] * h, req.cell[1] * h), h, h, color=color, alpha=0.8))
        ax.annotate(f"{req.name} {list(req.cell)}", ((req.cell[0] + 0.5) * h, (req.cell[1] + 1.05) * h),
                    fontsize=7, ha="center")
    for corner, edge in _fine_cells(env):
        ax.add_patch(Rectangle(corner[:2], edge, edge, color=FINE_OBSTACLE, alpha=0.5, linewidth=0))
    ax.plot(z[:, 0], z[:, 1], color="tab:blue", linewidth=1.4, label="abstract model z")
    ax.plot(r[:, 0], r[:, 1], color="red", linewidth=1.0, label="vehicle r")
    ax.set_xlim(0, shape[0] * h)
    ax.set_ylim(0, shape[1] * h)
    ax.set_aspect("equal")
    ax.set_xticks(np.arange(shape[0] + 1) * h, minor=True)
    ax.set_yticks(np.arange(shape[1] + 1) * h, minor=True)
    ax.grid(True, which="minor", linewidth=0.2)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.legend(loc="best", fontsize=8)


def world_slice(ax, env: Environment, z: np.ndarray, r: np.ndarray) -> None:
    """A vertical x-z slice through the fine regions at the vehicle's median y inside them (figure 43's slot):
    the coarse and fine obstacles that the plane cuts, and the paths."""
    from matplotlib.patches import Rectangle

    h = env.cell_size
    inside = np.array([env.fine_region(cell_of(p, h)) is not None for p in r])
    y = float(np.median(r[inside, 1])) if inside.any() else float(np.median(r[:, 1]))
    for c in env.obstacle_cells():
        if c[1] * h <= y < (c[1] + 1) * h:
            ax.add_patch(Rectangle((c[0] * h, c[2] * h), h, h, color=OBSTACLE, alpha=0.5, linewidth=0))
    for corner, edge in _fine_cells(env):
        if corner[1] <= y < corner[1] + edge:
            ax.add_patch(Rectangle((corner[0], corner[2]), edge, edge, facecolor=FINE_OBSTACLE, alpha=0.8,
                                   linewidth=0.3, edgecolor="0.3"))
    ax.plot(z[:, 0], z[:, 2], color="tab:blue", linewidth=1.4, label="abstract model z")
    ax.plot(r[:, 0], r[:, 2], color="red", linewidth=1.0, label="vehicle r")
    cells_ = np.array([region.cell for region in env.fine_regions])
    ax.set_xlim((cells_[:, 0].min() - 1.5) * h, (cells_[:, 0].max() + 2.5) * h)
    ax.set_ylim((cells_[:, 2].min() - 1.0) * h, (cells_[:, 2].max() + 2.0) * h)
    ax.set_aspect("equal")
    ax.grid(True, linewidth=0.2)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("z (m)")
    ax.set_title(f"slice at y = {y:.2f} m through the fine regions", fontsize=9)
    ax.legend(loc="best", fontsize=8)


class Figures:
    """Draws the report's figures into <folder>/figures and lists them (file, caption) per section."""

    def __init__(self, folder: Path):
        self.folder = Path(folder)
        (self.folder / FIGURES).mkdir(exist_ok=True)
        self.made: dict[str, list[Figure]] = {}

    def path(self, section: str, name: str, caption: str) -> Path:
        """Where a figure of `section` goes; it is listed in `made`."""
        self.made.setdefault(section, []).append(Figure(f"{FIGURES}/{name}", caption))
        return self.folder / FIGURES / name

    def save(self, fig: Any, section: str, name: str, caption: str) -> None:
        """The figure laid out tight and written where `path` says, at the report's resolution."""
        tight(fig)
        fig.savefig(self.path(section, name, caption), dpi=100)

    def run(self, row: Row | None) -> RunFolder | None:
        """The run folder of a row, if it recorded a trajectory to draw."""
        if row is None or row.run is None:
            return None
        run = RunFolder((self.folder / row.run).parent, self.folder)
        return run if (run.metric("ticks") or 0) >= 2 else None

    def trajectory_xy(self, section: str, name: str, caption: str, row: Row | None,
                      scenario: Path, obstacles: bool = True) -> None:
        """z, r and the error between them from above (thesis figures 16-19, 25-28, 38); `obstacles` False
        leaves out the obstacle cells, which in a 3D world would cover the whole plane."""
        run = self.run(row)
        if run is None:
            return
        s = load(scenario)
        z, r = _positions(run.trace())
        plots.trajectory_xy(self.path(section, name, caption), z, r, s.environment.cell_size, s.route or (),
                            s.environment.obstacle_cells() if obstacles else (), caption)

    def sweep(self, section: str, name: str, caption: str, sweeps: Mapping[str, E1Sweep]) -> None:
        """Max excursion and max tracking error against v_max per controller; ours and the thesis's marked."""
        fig = file_figure(figsize=(11, 4))
        axes = fig.subplots(1, 2)
        for (kind, sweep), color in zip(sweeps.items(), ("tab:blue", "tab:orange"), strict=False):
            runs = [x for x in sweep.runs if x.run and x.values["max_excursion_m"] is not None
                    and x.values["max_tracking_error_m"] is not None]
            v = [x.values["v_max"] for x in runs]
            axes[0].plot(v, [x.values["max_excursion_m"] for x in runs], "o-", ms=3, color=color,
                         label=kind.upper())
            axes[1].plot(v, [x.values["max_tracking_error_m"] for x in runs], "o-", ms=3, color=color,
                         label=kind.upper())
            for ax in axes:
                if sweep.max_safe_v_max is not None:
                    ax.axvline(sweep.max_safe_v_max, color=color, linewidth=1.0,
                               label=f"{kind.upper()} highest safe v_max (ours)")
                ax.axvline(sweep.thesis_max_safe_v_max, color=color, linewidth=1.0, linestyle=":",
                           label=f"{kind.upper()} thesis")
        axes[0].set_ylabel("max distance of r outside the assigned cells (m)")
        axes[1].set_ylabel("max tracking error |r - z| (m)")
        for ax in axes:
            ax.set_xlabel(r"$v_{max}$ of $\Sigma_k$ (m/s)")
            ax.grid(True, linewidth=0.3)
        axes[0].legend(fontsize=7, loc="upper left")
        fig.suptitle(caption, fontsize=10)
        self.save(fig, section, name, caption)

    def errors(self, section: str, name: str, caption: str, rows: Iterable[Row],
               label_key: str = "route") -> None:
        """Tracking error over time of several runs (thesis figures 33-34, 40-42) against their bounds."""
        series, bounds = {}, set()
        for row in rows:
            run = self.run(row)
            if run is None:
                continue
            trace = run.trace()
            series[getattr(row, label_key, row.name)] = (trace["t"], trace["error"])
            if run.metric("bound_m") is not None:
                bounds.add(run.metric("bound_m"))
        if not series:
            return
        if len(series) == 1:
            plots.tracking_error(self.path(section, name, caption), series, max(bounds, default=None),
                                 caption)
            return
        fig = file_figure(figsize=(9, 4))
        ax = fig.subplots()  # many runs: the legend goes beside the axes
        for label, (t, error) in series.items():
            ax.plot(t, error, linewidth=1.0, label=label)
        for bound in sorted(bounds):
            ax.axhline(bound, color="red", linewidth=1.2, label=f"bound 2 v_max / k = {bound:.2f} m")
        error_axes(ax)
        ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0))
        ax.set_title(caption, fontsize=10)
        self.save(fig, section, name, caption)

    def steady(self, section: str, name: str, caption: str, row: Row, steady: Steady) -> None:
        """The tracking error with the ticks that count as steady highlighted (thesis figure 39)."""
        run = self.run(row)
        if run is None:
            return
        trace = run.trace()
        mask = steady_mask(trace, steady.moving_speed, steady.settle_s)
        highlighted = np.where(mask, trace["error"], np.nan)
        bound = row.values.get("bound_m")
        series = {"|r - z|": (trace["t"], trace["error"]),
                  f"steady: moving, >= {steady.settle_s:g} s after a turn": (trace["t"], highlighted)}
        plots.tracking_error(self.path(section, name, caption), series, bound, caption)

    def world(self, section: str, name: str, caption: str, row: Row, scenario: Path) -> None:
        """The trajectory in its world, in 3D and seen from above (thesis figures 37, 38 and 43)."""
        run = self.run(row)
        if run is None:
            return
        env = load(scenario).environment
        z, r = _positions(run.trace())
        panels = 3 if env.fine_regions else 2
        fig = file_figure(figsize=(6.5 * panels, 6))
        grid = fig.add_gridspec(1, panels, wspace=0.3)
        world_3d(fig.add_subplot(grid[0], projection="3d"), env, z, r)
        world_xy(fig.add_subplot(grid[1]), env, z, r)
        if env.fine_regions:
            world_slice(fig.add_subplot(grid[2]), env, z, r)
        fig.suptitle(caption, fontsize=10)
        fig.savefig(self.path(section, name, caption), dpi=100, bbox_inches="tight")

    def modes(self, section: str, name: str, caption: str, row: Row,
              switches: Sequence[Mapping[str, Any]]) -> None:
        """Tracking error and bound over time, the planner's modes as shaded spans (figure 43's switches)."""
        run = self.run(row)
        if run is None:
            return
        trace = run.trace()
        fig = file_figure(figsize=(8, 3.8))
        ax = fig.subplots()
        ax.plot(trace["t"], trace["error"], linewidth=1.0, label="|r - z|")
        if not np.all(np.isnan(trace["bound"])):
            ax.plot(trace["t"], trace["bound"], color="red", linewidth=1.0,
                    label="bound 2 v_max / k of the route")
        edges = [(s["t"], s["mode"]) for s in switches]
        for (start, mode), end in zip(edges, [*[e[0] for e in edges[1:]], trace["t"][-1]], strict=True):
            if mode != "receding_horizon":
                ax.axvspan(start, end, alpha=0.2, color="gold" if mode == "fine_resolution" else "tab:purple",
                           label=mode.replace("_", " "))
        for start, mode in edges:
            ax.axvline(start, color="0.3", linewidth=0.6, linestyle="--")
            ax.text(start, ax.get_ylim()[1] * 0.95, f" {mode}", fontsize=7, rotation=90, va="top")
        error_axes(ax)
        ax.legend(fontsize=7, loc="center", bbox_to_anchor=(0.5, 0.7))
        ax.set_title(caption, fontsize=9)
        self.save(fig, section, name, caption)

    def safe_vs_k(self, section: str, name: str, caption: str, e6: E6, u_max: float) -> None:
        """E6: the highest safe v_max against k, defaults and tuned; PD's as horizontal lines; the speed up to
        which the interface's input bound k v_max (1 + 1/(2 alpha)) stays within u_max."""
        fig = file_figure(figsize=(10, 4.5))
        ax = fig.subplots()
        ks = np.linspace(min(e6.k) * 0.9, max(e6.k) * 1.05, 100)
        for (gains, marker), color in zip((("defaults", "o"), ("tuned", "s")), ("tab:blue", "tab:orange"),
                                          strict=True):
            sweeps = sorted((s for s in e6.sweeps if s.kind == ASR and s.gains == gains), key=lambda s: s.k)
            if not sweeps:
                continue
            ax.plot([s.k for s in sweeps], [s.max_safe_v_max or 0.0 for s in sweeps], marker=marker,
                    color=color, label=f"ASR, {gains}")
            for s in sweeps:
                if s.end_of_grid:
                    ax.annotate(f">= {s.max_safe_v_max:g} (the end of the grid)",
                                (s.k, s.max_safe_v_max), textcoords="offset points", xytext=(-118, 2),
                                fontsize=7, color=color)
            alpha = next((s.boundary.values["interface.alpha"] for s in sweeps if s.boundary), None)
            if alpha is not None:
                ax.plot(ks, u_max / (ks * (1 + 1 / (2 * alpha))), color=color, linestyle=":", linewidth=1.0,
                        label=rf"input bound $k\,v_{{max}}(1 + 1/(2\alpha)) = u_{{max}}$ at $\alpha$ = {alpha:.3g}")
        pd_lines = [("PD, Table 1 (E1)", e6.pd_table_1, "0.3")]
        pd_lines += [("PD, tuned", s.max_safe_v_max, "tab:green") for s in e6.sweeps if s.kind == PD]
        for label, value, color in pd_lines:
            if value is not None:
                ax.axhline(value, color=color, linestyle="--", linewidth=1.0, label=label)
        ax.set_ylim(0, max(e6.grid) * 1.05)
        ax.set_xlabel("interface time scale k (1/s)")
        ax.set_ylabel(r"highest safe $v_{max}$ (m/s)")
        ax.grid(True, linewidth=0.3)
        ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))  # beside the axes: no curve hidden
        ax.set_title(caption, fontsize=9)
        self.save(fig, section, name, caption)

    def bound_ratios(self, section: str, name: str, caption: str, di: DoubleIntegrator) -> None:
        """E6 double integrator: max over the routes of error / bound, against v_max, one line per k."""
        fig = file_figure(figsize=(7, 4))
        ax = fig.subplots()
        for k in di.k:
            found = [(row.v_max, row.max_ratio) for row in di.rows if row.k == k and row.max_ratio]
            if found:
                ax.plot(*zip(*found, strict=True), "o-", label=f"k = {k:g}")
        ax.axhline(1.0, color="red", linewidth=1.2, label="the bound 2 v_max / k")
        ax.set_ylim(0, 1.1)
        ax.set_xlabel(r"$v_{max}$ of $\Sigma_k$ (m/s)")
        ax.set_ylabel("max over routes of |r - z| / bound")
        ax.grid(True, linewidth=0.3)
        ax.legend(fontsize=8)
        ax.set_title(caption, fontsize=9)
        self.save(fig, section, name, caption)

    def trajectory_3d(self, section: str, name: str, caption: str, row: Row | None,
                      scenario: Path) -> None:
        run = self.run(row)
        if run is None:
            return
        s = load(scenario)
        z, r = _positions(run.trace())
        plots.trajectory_3d(self.path(section, name, caption), z, r, s.environment.cell_size, s.route or (),
                            s.environment.obstacle_cells(), caption)
