"""A run's figures: each format written, the dpi obeyed, a legend entry per colour, request labels, the status of a
failed run in its title, the animation; and the progress line on a terminal only."""

from __future__ import annotations

import io
import os
import struct
from pathlib import Path

import matplotlib
import pytest
from PIL import Image

import planner_controller as pc
from planner_controller.exits import ExitStatus
from planner_controller.flight import progress, runtime
from planner_controller.flight.figure_style import FigureStyle

MAGIC = {"png": b"\x89PNG\r\n\x1a\n", "pdf": b"%PDF-"}


def world(fmu: Path, duration: float = 40.0) -> dict:
    """A mission with requests of both kinds and a fine region: every colour of the figures appears."""
    return {
        "name": "figures",
        "environment": {"shape": [6, 4, 2], "obstacles": [[2, 2, 0]],
                        "fine_regions": [{"cell": [5, 3, 1], "refinement": 2, "obstacles": [[0, 0, 0]]}]},
        "mission": {"formula": "F photo & F upload", "cycles": 1},
        "requests": {"global": {"photo": [[0, 0, 0]], "upload": [[4, 0, 1]]},
                     "local": [{"name": "assist", "cell": [2, 0, 0]}]},
        "vehicle": {"start": [0, 1, 0], "v_max": 0.8},
        "plant": {"fmu": str(fmu)},
        "run": {"duration": duration},
    }


@pytest.fixture(scope="module")
def flown(double_integrator_fmu, di_plant, tmp_path_factory):
    run = pc.fly(world(double_integrator_fmu), out=tmp_path_factory.mktemp("runs"), plant=di_plant,
                 recording=False, figures=False)
    assert run.status is ExitStatus.GOAL
    return run


def png_size(path: Path) -> tuple[int, int]:
    return struct.unpack(">II", path.read_bytes()[16:24])


@pytest.mark.parametrize("fmt", ["png", "svg", "pdf"])
def test_each_figure_format_is_written(flown, tmp_path, fmt):
    folder = tmp_path / fmt
    folder.mkdir()
    for name in ("trace.parquet", "events.jsonl", "metrics.json"):
        (folder / name).write_bytes((flown.folder / name).read_bytes())
    runtime.write_plots(flown.scenario, folder, {(0, 1, 0)}, flown.status, FigureStyle(fmt, 50))
    written = sorted(p.name for p in folder.iterdir() if p.suffix == f".{fmt}")
    assert written == [f"tracking_error.{fmt}", f"trajectory_3d.{fmt}", f"trajectory_xy.{fmt}"]
    for path in folder.glob(f"*.{fmt}"):
        assert path.stat().st_mode & 0o777 == 0o600  # a run folder's files are private
        head = path.read_bytes()[:200]
        if fmt == "svg":
            assert b"<svg" in head
        else:
            assert head.startswith(MAGIC[fmt])
    if fmt == "png":  # 7 x 6 inches at 50 dpi
        assert png_size(folder / "trajectory_3d.png") == (350, 300)


def test_the_style_refuses_what_it_cannot_write():
    with pytest.raises(ValueError, match="figure format: expected one of png, svg, pdf, found 'bmp'"):
        FigureStyle("bmp")
    with pytest.raises(ValueError, match="dpi: expected an integer in"):
        FigureStyle("png", 0)


def test_every_colour_has_a_legend_entry_and_requests_are_named(flown):
    for kind in ("trajectory_xy", "trajectory_3d"):
        fig = flown.plot(kind)
        ax = fig.axes[0]
        entries = [t.get_text() for t in ax.get_legend().get_texts()]
        for label in ("assigned cells", "obstacle cells", "global request cells", "local request cells",
                      "fine obstacles", r"error $r - z$ at one instant"):
            assert label in entries, (kind, label)
        assert any(r"\Sigma_k" in e for e in entries)
        names = {t.get_text().strip() for t in ax.texts}
        assert {"photo", "upload", "assist"} <= names
        matplotlib.pyplot.close(fig)


def test_the_error_segments_join_z_and_r_at_the_same_instants(flown):
    """One collection of segments in each trajectory figure: ERROR_LINES of them (fewer only for a shorter run),
    each from z to r at one tick, the ticks increasing from the first to the last, evenly spread (no gap above
    the even spacing rounded up)."""
    import math

    import numpy as np

    from planner_controller.flight import plots

    trace = flown.trace
    z = np.column_stack([trace["z_x"], trace["z_y"], trace["z_z"]])
    r = np.column_stack([trace["r_x"], trace["r_y"], trace["r_z"]])
    n = len(z)
    for kind, dims in (("trajectory_xy", 2), ("trajectory_3d", 3)):
        fig = flown.plot(kind)
        found = [c for c in fig.axes[0].collections if c.get_gid() == plots.ERROR_GID]
        assert len(found) == 1, kind
        segments = np.asarray(found[0].get_segments() if dims == 2 else found[0]._segments3d, dtype=float)
        assert segments.shape == (min(n, plots.ERROR_LINES), 2, dims), kind
        ticks, after = [], -1
        for start, end in segments:  # each segment's tick: the first after the last one's with z and r there
            at = next(k for k in range(after + 1, n)
                      if np.array_equal(z[k, :dims], start) and np.array_equal(r[k, :dims], end))
            ticks.append(at)
            after = at
        assert ticks[0] == 0 and ticks[-1] == n - 1, kind
        assert max(np.diff(ticks)) <= math.ceil((n - 1) / (plots.ERROR_LINES - 1)), kind
        matplotlib.pyplot.close(fig)


def test_a_failed_run_says_so_in_its_titles(double_integrator_fmu, di_plant, tmp_path):
    run = pc.fly(world(double_integrator_fmu, duration=1.0), out=tmp_path, plant=di_plant, recording=False)
    assert run.status is ExitStatus.TIMEOUT
    for kind in ("trajectory_xy", "tracking_error"):
        fig = run.plot(kind)
        assert fig.axes[0].get_title().endswith("[timeout]")
        matplotlib.pyplot.close(fig)
    assert (run.folder / "trajectory_xy.png").is_file()


def test_the_animation_is_a_gif_of_the_flight(flown, tmp_path):
    folder = tmp_path / "gif"
    folder.mkdir()
    (folder / "trace.parquet").write_bytes((flown.folder / "trace.parquet").read_bytes())
    runtime.write_plots(flown.scenario, folder, set(), flown.status, FigureStyle("png", 40, gif=True))
    assert (folder / "trajectory.gif").stat().st_mode & 0o777 == 0o600
    with Image.open(folder / "trajectory.gif") as gif:
        assert gif.format == "GIF"
        frames = gif.n_frames
        gif.seek(0)
        first = gif.convert("RGB").tobytes()
        gif.seek(frames - 1)
        last = gif.convert("RGB").tobytes()
    assert min(flown.metrics["ticks"], 120) == frames and first != last


class Terminal(io.StringIO):
    """A text stream that says it is a terminal."""

    def isatty(self) -> bool:
        return True


def test_the_tty_check_tells_a_terminal_from_a_file(tmp_path):
    master, slave = os.openpty()
    try:
        with open(slave, "w", closefd=False) as tty, open(tmp_path / "out.txt", "w") as file:
            assert progress.is_terminal(tty)
            assert not progress.is_terminal(file)
    finally:
        os.close(master)
        os.close(slave)
    assert not progress.is_terminal(io.StringIO())


def test_the_progress_line_shows_the_run_on_a_terminal_only(double_integrator_fmu, di_plant, tmp_path):
    scenario = pc.load_scenario(world(double_integrator_fmu))
    screen, pipe = Terminal(), io.StringIO()
    line, quiet = progress.ProgressLine(screen), progress.ProgressLine(pipe)

    class Both:
        def started(self, run):
            line.started(run)
            quiet.started(run)

        def stopped(self):
            line.stopped()
            quiet.stopped()

    result = runtime.run_route(scenario, tmp_path, plant=di_plant, figures=False, observer=Both())
    assert pipe.getvalue() == ""
    drawn = screen.getvalue()
    assert drawn.endswith("\n") and drawn.startswith("\r")
    last = drawn.rstrip("\n").split("\r")[-1].rstrip()
    entered = [e for e in pc.Run.open(result.folder).events if e["event"] == "enter_cell"][-1]["cell"]
    assert last.startswith(f"t {result.metrics['sim_time_s']:7.2f} / 40 s")
    assert last.endswith(f"real time   receding_horizon   cell ({', '.join(map(str, entered))})")


def test_a_bad_dpi_is_one_line_and_exit_2(tmp_path, capsys):
    from planner_controller import cli

    scenario = Path(__file__).resolve().parent.parent / "scenarios" / "routes" / "comparison.toml"
    assert cli.main(["run", str(scenario), "--out", str(tmp_path), "--dpi", "0"]) == cli.EXIT_BAD_INPUT
    assert capsys.readouterr().err.splitlines() == [
        "planner_controller: dpi: expected an integer in [10, 1200], found 0"]
    assert not any(tmp_path.iterdir())  # refused before any run folder
