"""A progress line for a single run on a terminal: simulated time, real-time factor, planner mode and cell.

A run observer (runtime.RunObserver): a thread of its own reads the FlightRun's attributes a few times a
second and rewrites one line, so the 200 Hz loop pays nothing; the last state stays on the screen. Quiet when
the stream is not a terminal (a pipe, a file, CI), so logs stay clean.
"""

from __future__ import annotations

import sys
import threading
import time
from typing import TextIO

REFRESH_S = 0.25  # s between two redraws: at most four a second


def is_terminal(stream: TextIO) -> bool:
    """Whether a stream is an interactive terminal (the progress line is drawn only there)."""
    isatty = getattr(stream, "isatty", None)
    try:
        return bool(isatty and isatty())
    except (OSError, ValueError):  # a closed or detached stream
        return False


def line(sim_time: float, wall_time: float, duration: float, mode: str, cell) -> str:
    """The progress text: simulated time over the limit, real-time factor, planner mode and cell."""
    factor = f"{sim_time / wall_time:.1f}x" if wall_time > 0 else "-"
    where = "-" if cell is None else "(" + ", ".join(str(int(c)) for c in cell) + ")"
    return f"t {sim_time:7.2f} / {duration:g} s   {factor} real time   {mode}   cell {where}"


class ProgressLine:
    """Draws `line()` on `stream` (default stdout) while a run flies, if the stream is a terminal."""

    def __init__(self, stream: TextIO | None = None):
        self.stream = stream if stream is not None else sys.stdout
        self.enabled = is_terminal(self.stream)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._width = 0
        self.drawn = 0  # redraws so far

    def started(self, run) -> None:
        if not self.enabled:
            return
        began = time.monotonic()
        duration = run.scenario.run.duration

        def draw() -> None:
            while True:
                stopping = self._stop.wait(REFRESH_S)
                self._write(line(run.sim_time, time.monotonic() - began, duration, run.plan_mode, run.last_cell))
                if stopping:
                    return

        self._thread = threading.Thread(target=draw, name="progress-line", daemon=True)
        self._thread.start()

    def _write(self, text: str) -> None:
        self.stream.write("\r" + text.ljust(self._width))
        self.stream.flush()
        self._width = len(text)
        self.drawn += 1

    def stopped(self) -> None:
        if self._thread is None:
            return
        self._stop.set()
        self._thread.join()  # the thread draws the final state once more, then returns
        self.stream.write("\n")
        self.stream.flush()
