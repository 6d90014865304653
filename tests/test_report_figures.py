"""The report's own drawing helpers: `report_figures.voxels` draws the faces matplotlib's `Axes3D.voxels` draws,
with its colours and its data limits, in one collection, with and without data on the axes before it."""

from __future__ import annotations

import functools

import numpy as np
import pytest

from planner_controller.flight.figure_style import file_figure
from planner_controller.studies import report_figures


def pixels(draw) -> tuple[np.ndarray, object]:
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    fig = file_figure(figsize=(4, 3.5))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(projection="3d")
    ax.set_autoscale_on(False)
    draw(ax)
    ax.set_xlim(0, 5)
    ax.set_ylim(0, 4)
    ax.set_zlim(0, 3)
    fig.canvas.draw()
    return np.asarray(fig.canvas.buffer_rgba()).copy(), ax


@pytest.mark.parametrize("seed", [0, 1])
def test_voxels_draws_what_axes3d_voxels_draws(seed):
    rng = np.random.default_rng(seed)
    filled = rng.random((5, 4, 3)) < 0.4
    colors = np.empty(filled.shape, dtype=object)
    colors[...] = "#80808030"
    colors[rng.random(filled.shape) < 0.3] = "#2ca02ca0"
    fine = rng.random((2, 2, 2)) < 0.5
    corners = np.indices(np.array(filled.shape) + 1) * 1.0
    fine_corners = np.array([1.0, 1.0, 1.0])[:, None, None, None] + np.indices((3, 3, 3)) * 0.5
    edges = ("#40404020", "#60400060")  # each group its own, as world_3d's coarse and fine voxels

    def ours(ax, had_data):
        if had_data:
            ax.plot([0, 5], [0, 4], [0, 3], color="red")
        report_figures.voxels(ax, [report_figures.Voxels(corners, filled, colors, edges[0]),
                                   report_figures.Voxels(fine_corners, fine,
                                                         np.full(fine.shape, "#d4a017c0", dtype=object), edges[1])],
                              linewidth=0.2)
        if not had_data:
            ax.plot([0, 5], [0, 4], [0, 3], color="red")

    def matplotlib_s(ax, had_data):
        if had_data:
            ax.plot([0, 5], [0, 4], [0, 3], color="red")
        ax.voxels(*corners, filled, facecolors=colors, edgecolor=edges[0], linewidth=0.2)
        ax.voxels(*fine_corners, fine, facecolors="#d4a017c0", edgecolor=edges[1], linewidth=0.2)
        if not had_data:
            ax.plot([0, 5], [0, 4], [0, 3], color="red")

    for had_data in (False, True):  # a line on the axes before the voxels, or after them
        check(functools.partial(ours, had_data=had_data), functools.partial(matplotlib_s, had_data=had_data),
              int(filled.sum() + fine.sum()))


def check(ours, matplotlib_s, voxel_count: int) -> None:
    """Our voxels and matplotlib's: the same faces, colours and edges, the same data limits, nearly the same
    picture."""
    (found, a), (expected, b) = pixels(ours), pixels(matplotlib_s)
    assert len(a.collections) == 1 and len(b.collections) == voxel_count  # one in all; one per voxel
    assert faces(a.collections) == faces(b.collections) != []
    assert np.array_equal(a.xy_dataLim.get_points(), b.xy_dataLim.get_points())
    assert np.array_equal(a.zz_dataLim.get_points(), b.zz_dataLim.get_points())
    # the same picture but for the order some translucent faces blend in: a few pixels
    differ = np.abs(found.astype(int) - expected.astype(int)).max(axis=-1)
    assert (differ > 0).mean() < 0.03 and differ.mean() < 1.0  # 1-1.5 % of the pixels, 0.2-0.4 levels on average


def faces(collections) -> list[tuple[tuple[float, ...], ...]]:
    """Every face of the collections, sorted: its 3D corners, its face colour (as shaded) and its edge colour,
    rounded to 1e-9."""
    found = []
    for col in collections:
        edges = np.broadcast_to(col._edgecolor3d, (len(col._faces), 4))  # one colour, or one per face
        for corners, color, edge in zip(col._faces, col._facecolor3d, edges, strict=True):  # matplotlib's arrays
            found.append((tuple(np.round(np.asarray(corners, float).ravel(), 9)), tuple(np.round(color, 9)),
                          tuple(np.round(edge, 9))))
    return sorted(found)


def test_no_filled_voxel_draws_nothing_and_sets_the_limits_voxels_sets():
    empty = np.zeros((3, 2, 2), dtype=bool)
    corners = np.indices((4, 3, 3)) * 1.0
    (_, a), (_, b) = (pixels(lambda ax: report_figures.voxels(
        ax, [report_figures.Voxels(corners, empty, np.full(empty.shape, "#808080", dtype=object), "k")], 0.2)),
        pixels(lambda ax: ax.voxels(*corners, empty, facecolors="#808080", edgecolor="k", linewidth=0.2)))
    assert not a.collections and not b.collections
    assert np.array_equal(a.xy_dataLim.get_points(), b.xy_dataLim.get_points())
