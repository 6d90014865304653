"""The experiments' report: numbers read back from run folders, report.md, results.json and the figures.

`experiments` decides which runs to fly; this module reads what they recorded (metrics.json, the trace,
events.jsonl), computes the few derived numbers (the highest safe speed of a sweep, the steady error after
turns), and renders them. The experiment modules (experiments/) render their sections with these
helpers; experiments/results.py puts report.md together from results.json's records alone, so `publish` can
re-render it, without the links into run folders, for the committed copy under docs/results/.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping, Sequence
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

import numpy as np

from planner_controller.control.interface import DEFAULT_ALPHA
from planner_controller.control.laws import THESIS_LAWS
from planner_controller.flight.runlog import read_trace

if TYPE_CHECKING:
    from planner_controller.studies.experiments.records import Figure, Row, Sweep

ASR, PD = THESIS_LAWS  # the laws the report compares
R = TypeVar("R", bound="Row")

SETTLE_S = 2.0  # s after a turn before the error counts as steady
TOLERANCE_M = 0.05  # m outside the assigned cells that the 5 cm safety criterion allows (E1, E7)
MOVING_FRACTION = 0.5  # of the field's speed along a leg (0.8 v_max): slower ticks are hovering, not a leg
REPORT = "report.md"
RESULTS = "results.json"
FIGURES = "figures"


def relative(path: Path, root: Path) -> str:
    """`path` relative to `root`, with forward slashes (a markdown link)."""
    return Path(path).resolve().relative_to(Path(root).resolve()).as_posix()


class RunFolder:
    """One run folder, read lazily; `link` is its metrics.json relative to the report's folder."""

    def __init__(self, folder: Path, root: Path):
        self.folder = Path(folder)
        self.link = relative(self.folder / "metrics.json", root)

    @cached_property
    def metrics(self) -> dict[str, Any]:
        return json.loads((self.folder / "metrics.json").read_text())

    def metric(self, key: str) -> Any:
        """A value of metrics.json; a dotted key reads into nested tables ("interface.k"); None if absent."""
        value: Any = self.metrics
        for part in key.split("."):
            if not isinstance(value, dict) or part not in value:
                return None
            value = value[part]
        return value

    def trace(self) -> dict[str, np.ndarray]:
        return read_trace(self.folder)

    def events(self) -> list[dict[str, Any]]:
        lines = (self.folder / "events.jsonl").read_text().splitlines()
        return [json.loads(line) for line in lines if line.strip()]


# ---- derived numbers --------------------------------------------------------------------------------------


def max_safe_speed(speeds: Sequence[float], safe: Sequence[bool]) -> float | None:
    """The highest speed of an ascending sweep at which the run, and the run at every lower speed, was safe.

    None when the lowest speed was already unsafe. The sweep's next speed, if any, is then unsafe.
    """
    best = None
    for speed, ok in zip(speeds, safe, strict=True):
        if not ok:
            break
        best = speed
    return best


def turn_times(t: np.ndarray, cells: np.ndarray, speed: np.ndarray, moving_speed: float) -> np.ndarray:
    """The times (s) at which the kinematic model z turns, ascending.

    A turn: z enters a cell that it leaves by another face than the one it came in by (the field changes
    direction there), or z's speed rises to `moving_speed` (m/s) after hovering (a new route from rest). The
    first tick counts as a turn. `cells` (N x 3) are z's cells, `speed` (N) is |v| of Sigma_k.
    """
    entered = np.flatnonzero(np.any(cells[1:] != cells[:-1], axis=1)) + 1
    ticks = np.concatenate([[0], entered])
    steps = np.diff(cells[ticks], axis=0)  # steps[j - 1]: from the (j-1)-th cell visited into the j-th
    turns = [0]
    for j in range(1, len(ticks)):
        into = steps[j - 1]
        out = steps[j] if j < len(steps) else None
        straight = out is not None and np.abs(into).sum() == 1 and np.array_equal(into, out)
        if not straight:
            turns.append(ticks[j])
    starts = np.flatnonzero((speed[1:] >= moving_speed) & (speed[:-1] < moving_speed)) + 1
    return np.unique(t[np.concatenate([np.array(turns, dtype=int), starts])])


def steady_mask(trace: Mapping[str, np.ndarray], moving_speed: float, settle: float = SETTLE_S) -> np.ndarray:
    """The ticks that count as steady: z moves (|v| >= moving_speed, m/s), `settle` s or more after a turn."""
    t = trace["t"]
    cells = np.column_stack([trace["cell_i"], trace["cell_j"], trace["cell_k"]]).astype(int)
    speed = np.linalg.norm(np.column_stack([trace["v_x"], trace["v_y"], trace["v_z"]]), axis=1)
    turns = turn_times(t, cells, speed, moving_speed)
    last = turns[np.searchsorted(turns, t, side="right") - 1]
    return (t - last >= settle - 1e-9) & (speed >= moving_speed)


def steady_error(trace: Mapping[str, np.ndarray], moving_speed: float,
                 settle: float = SETTLE_S) -> dict[str, Any]:
    """The steady tracking error after turns: the median of |r - z| (m) over the `steady_mask` ticks.

    Also the number of such ticks and of windows (stretches between turns that have any), and the median
    |v| (m/s) over them, the speed the steady error belongs to.
    """
    if len(trace["t"]) < 2:
        return {"median_m": None, "ticks": 0, "windows": 0, "median_speed": None, "settle_s": settle,
                "moving_speed": moving_speed}
    mask = steady_mask(trace, moving_speed, settle)
    speed = np.linalg.norm(np.column_stack([trace["v_x"], trace["v_y"], trace["v_z"]]), axis=1)
    windows = int(np.count_nonzero(np.diff(np.concatenate([[0], mask.astype(int)])) == 1))
    found = bool(mask.any())
    return {"median_m": float(np.median(trace["error"][mask])) if found else None, "ticks": int(mask.sum()),
            "windows": windows, "median_speed": float(np.median(speed[mask])) if found else None,
            "settle_s": settle, "moving_speed": moving_speed}


def route_shape(route: Sequence[Sequence[int]]) -> dict[str, int]:
    """A fixed route's cells, its turns in the plane and its climbs and descents.

    A turn in the plane: the horizontal direction of a step differs from that of the previous horizontal
    step (vertical steps between them do not count). A climb (descent): a maximal run of steps up (down).
    """
    steps = np.diff(np.asarray(route, dtype=int).reshape(-1, 3), axis=0)
    flat = [tuple(d[:2]) for d in steps if d[2] == 0]
    vertical = [int(d[2]) for d in steps]
    legs = [dz for i, dz in enumerate(vertical) if dz != 0 and (i == 0 or vertical[i - 1] != dz)]
    turns = sum(a != b for a, b in zip(flat[:-1], flat[1:], strict=True))
    return {"cells": len(route), "turns_in_plane": turns, "climbs": legs.count(1), "descents": legs.count(-1)}


def flown(rows: Iterable[R], link: str = "run") -> tuple[list[R], int]:
    """The rows whose run was flown and has a max tracking error (`link`: "run" for table rows, "folder" for
    listed ones), and how many of the rows failed (no run, or no error recorded)."""
    rows = list(rows)
    ok = [x for x in rows if getattr(x, link) and x.values.get("max_tracking_error_m") is not None]
    return ok, len(rows) - len(ok)


def bound_ratio(row: Row) -> float | None:
    """max |r - z| / (2 v_max / k) of a row's run."""
    error, bound = row.values.get("max_tracking_error_m"), row.values.get("bound_m")
    return error / bound if error is not None and bound else None


# ---- formatting -------------------------------------------------------------------------------------------

SHORT_KEYS = ("v_max", "interface.k", "interface.alpha", "k")  # to 4 significant digits, not 3 decimals


def fmt(value: Any, key: str = "") -> str:
    """How a value appears in a table cell."""
    if value is None:
        return "undecided" if key == "mission_satisfied" else "n/a"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        return f"{value:.4g}" if key in SHORT_KEYS else f"{value:.3f}"
    if isinstance(value, list | tuple):
        parts = [f"{x['name']} at {x['t']:.1f} s" if isinstance(x, dict) else fmt(x) for x in value]
        return ", ".join(parts) or "none"
    return str(value)


def speed(value: float | None) -> str:
    return "none" if value is None else f"{value:g}"


class Markdown:
    """Lines of report.md; `links` False renders run links as plain names (the docs copy)."""

    def __init__(self, links: bool):
        self.links = links
        self.lines: list[str] = []

    def add(self, *lines: str) -> None:
        self.lines.extend(lines)

    def run(self, row: Row | None, text: str = "run") -> str:
        if row is None:
            return "n/a"
        if row.run is None:
            return f"error: {row.error}"
        return f"[{text}]({row.run})" if self.links else f"`{row.name}`"

    def table(self, headers: Sequence[str], rows: Iterable[Sequence[str]]) -> None:
        self.add("", "| " + " | ".join(headers) + " |", "|" + "---|" * len(headers))
        self.add(*("| " + " | ".join(str(c).replace("|", "\\|") for c in r) + " |" for r in rows))
        self.add("")

    def figures(self, items: Iterable[Figure]) -> None:
        for item in items:
            self.add("", f"![{item.caption}]({item.file})", "", f"*{item.caption}*")
        self.add("")


def row_at(rows: Iterable[R], v_max: float) -> R | None:
    """The row of a sweep's run at v_max (m/s), if that run was flown."""
    return next((x for x in rows if x.run and x.values.get("v_max") == v_max), None)


def cells(row: Row | None, keys: Sequence[str]) -> list[str]:
    """The table cells of a row's values, in `keys` order."""
    if row is None:
        return ["n/a"] * len(keys)
    return [fmt(row.values.get(key), key) for key in keys]


# ---- the tables' columns ---------------------------------------------------------------------------------
# A table row of report.md shows one run's metrics.json values under these keys, in this order (a dotted key
# reads a nested table); the experiment modules copy exactly these into the row's "values" in results.json.

E1_RUN_KEYS = ("v_max", "status", "left_assigned_cells", "max_excursion_m", "max_tracking_error_m")
E1_BOUNDARY_KEYS = ("v_max", "max_excursion_m", "max_tracking_error_m")
NEXT_KEYS = ("v_max", "status", "max_excursion_m")
E2_KEYS = ("v_max", "max_tracking_error_m", "bound_m", "bound_violated")
E3_KEYS = ("controller", "status", "completed", "collided", "left_assigned_cells", "max_excursion_m",
           "min_obstacle_distance_m", "max_tracking_error_m")
MISSION_KEYS = ("status", "completed", "mission_consistent", "mission_satisfied", "cycles",
                "local_requests_in_priority_order", "max_tracking_error_m", "bound_m", "bound_violated",
                "replan_latency_p99_ms")
MISSION_HEADERS = ("status", "completed", "consistent", "satisfied", "cycles", "in priority order",
                   "max error (m)", "bound (m)", "violated", "replan p99 (ms)")
E6_ASR_KEYS = ("interface.alpha", "interface.k", "v_max", "max_excursion_m", "max_tracking_error_m",
               "bound_m", "bound_violated")
E6_PD_KEYS = ("interface.kp_xy", "interface.kd_xy", "interface.kp_z", "interface.kd_z", "v_max",
              "max_excursion_m", "max_tracking_error_m")
DI_KEYS = ("interface.k", "v_max", "max_tracking_error_m", "bound_m", "interface.tight_holds")
FAILURE_KEYS = ("status",)
E6_KEYS = {ASR: E6_ASR_KEYS, PD: E6_PD_KEYS}  # the E6 table's columns for each law's sweeps


# ---- report.md --------------------------------------------------------------------------------------------
# Prose is written as wrapped lines: markdown joins the lines of a paragraph.

SOURCES = """\
Every number in a table is read from a run folder beside this report; each table row links to its run's
`metrics.json` (the folder also holds `trace.parquet`, `events.jsonl`, the message log, and `scenario.toml` with
the overrides of the run). `results.json` holds the same tables in machine-readable form.
"""

CONVENTIONS = """\
- **Velocity** is v_max of the kinematic model Σk (MATH.md): the thesis's "velocity 0.4 ... 1.4" is read as
  v_max. Along a leg our exit field moves z at v_e = 0.8 v_max, with an inward component of up to 0.42 v_max
  near the side facets.
- **Safe** means the run reached its goal and the vehicle r never left the assigned cells: any distance
  outside their union, on any 5 ms tick, counts. The highest safe v_max of a sweep is the highest grid speed
  at which the run, and the run at every lower grid speed, was safe; the next grid step is then unsafe (or
  the grid ends).
- **Plants**: the quadrotor FMU (Corke's parameters, m = 4 kg, feedback-linearized attitude loop, |u_a| <= 4
  m/s², tilt <= 35°, thrust <= 2 m g) for E1-E6, and the double-integrator FMU (r'' = u_a) for the second
  half of E6.
- **Gains**: the ASR interface with α = {alpha} (the value the thesis's 0.15 m steady error implies; it does
  not state α) and k = 1 (the thesis's form), PD with the thesis's Table 1, unless a table says otherwise.
""".format(alpha=f"{DEFAULT_ALPHA:g}")

PUBLISHED = """\
> This is the committed copy of a full run's report. The run folders it was computed from are not committed;
> `results.json` beside it names each row's run folder (relative to the experiments folder) and the values
> read from its `metrics.json`. `make experiments` makes a new one.
"""

STEADY_DEFINITION = """\
**Steady error after turns**, defined: a *turn* is a tick at which z enters a cell that it leaves by another
face than the one it entered by, or at which z starts moving again after hovering (|v| rises to {fraction:g}
of the leg speed 0.8 v_max); the steady error is the median of |r - z| over the ticks at which z moves and
the last turn is {settle:g} s or more in the past.
"""

MISSION_VERDICT = """\
*Consistent*: every visit so far is allowed by formula 8 and its automaton can still accept a continuation.
*Satisfied* is undecided on every finite run of formula 8, a liveness property (GF photo); the thesis's "the
trajectory satisfies the specification" is checked here as: consistent, with the planned photo-upload cycles
flown.
"""

LAG_NOTE = """\
The ASR interface lags z on a straight leg by 2 α |v| / (k (1 + α)) even on the double integrator, so the
steady error grows with the speed: the thesis's 0.15 m at its mission's |v| = 0.48 m/s is that lag at
α = 0.185 and k = 1 (at α = k = 1 it would be |v| = 0.15 m/s).
"""

E6_INTRO = """\
The comparison route again, with the interface's time scale k in {ks} 1/s: the bound 2 v_max / k tightens as
k grows, and the input bound k v_max (1 + 1/(2 α)) grows. Each sweep climbs the E1 grid and stops at its
first unsafe speed. *Defaults*: α = {alpha} (k = 1 is E1's ASR sweep, reused). *Tuned*: the gains of `python -m
planner_controller tune --controller asr|pd --objective {objective}`, run by this command: the tuned α at
every k and at the tuned k, and PD with its tuned gains.
"""

DI_INTRO = """\
On r'' = u_a the bound |r - z| <= 2 v_max / k is a theorem while the input bound stays within u_max
(MATH.md). The ASR on the {routes} Appendix-A routes at v_max {speeds} m/s and k {ks} 1/s: the largest error
over the routes divided by the bound must stay below 1.
"""

DIFFERENCES = """\
- **The gains.** The thesis's interface has k = 1 and gives no α; we use the α = 0.185 its steady error
  implies (E7 flies α = 1 beside it). At α = 1 the interface is a slow loop (natural frequency k/√2 = 0.71
  rad/s, damping 0.71) that lags z on every leg by 2 α |v| / (k (1 + α)) = |v| = 0.8 v_max even on a double
  integrator, and the lag has to turn with z at every corner; at α = 0.185 the lag is 0.31 |v| and the
  damping 0.40, at the price of the input bound 3.7 k v_max, above u_max = 4 m/s² beyond 1.08 m/s. The
  PD baseline of Table 1 feeds the kinematic model's velocity forward (kd (v - r')), so on a straight leg it
  has no steady error; it overshoots at the turns instead. A larger k shrinks both the lag and the bound 2
  v_max / k; above the dotted curves of E6 the input bound k v_max (1 + 1/(2 α)) exceeds u_max, the clamp
  acts, and the bound is no longer guaranteed even on a double integrator.
- **The model.** Ours is the FMU built from this repository's C sources: Corke's quadrotor parameters (m = 4
  kg), the transformation T with the current roll and pitch, the feedback-linearized attitude loop with the
  thesis's gains (section 2.2, ωn ≈ 40 rad/s), RK4 with 1 ms steps. The thesis's Simulink model is described
  but not published: its integrator, its limits and whether it modelled the rotors are not given. The
  attitude loop's lag is why the bound is not a theorem on the quadrotor (thesis section 5.2).
- **The limits.** We clamp |u_a| to 4 m/s² (keeping its direction), the tilt to 35° and the thrust to 2 m g;
  the thesis says only that both controllers had "the same acceleration limit".
- **The definition of velocity.** We read the thesis's "velocity" as v_max of Σk. If it meant the speed
  along a leg, our v_max values correspond to 0.8 of theirs (v_e = 0.8 v_max).
- **The definition of safe.** We check the vehicle's position against the union of the assigned cells on
  every 5 ms tick with no tolerance: a 1 cm excursion at one corner makes a speed unsafe. The thesis does
  not say how it decided; its figures 16-32 are plots of the trajectories.
- **The worlds of E3-E5** are ours: the thesis's figures 9, 35 and 43 are pictures whose cell coordinates
  are not in its text.
"""

REPRODUCE = """\
## Reproduce

```sh
make experiments                                   # the full report
python -m planner_controller experiments --quick   # the reduced grid, under a minute
```
"""


def join(values: Iterable[float]) -> str:
    return ", ".join(f"{v:g}" for v in values)


def paragraph(md: Markdown, text: str) -> None:
    md.add(*text.rstrip("\n").split("\n"), "")


def gallery(md: Markdown, items: Sequence[Figure], columns: int = 3) -> None:
    """Figures side by side, `columns` per row, caption above each."""
    for start in range(0, len(items), columns):
        chunk = items[start:start + columns]
        md.table([item.caption for item in chunk], [[f"![{item.caption}]({item.file})" for item in chunk]])


def link(md: Markdown, path: str | None, text: str) -> str:
    return f"[`{text}`]({path})" if md.links else f"`{text}`"


def next_cells(sweep: Sweep) -> list[str]:
    """The cells of a sweep's next grid step: its speed, status and max excursion."""
    return cells(sweep.next, NEXT_KEYS) if sweep.next else ["end of grid", "", ""]


def sweep_runs(md: Markdown, sweep: Sweep) -> str:
    return f"{md.run(sweep.boundary, 'at it')} · {md.run(sweep.next, 'next step')}"


def failed_text(count: int) -> str:
    return f", {count} failed run{'s' if count != 1 else ''} not counted" if count else ""


def header(md: Markdown, quick: bool, run_count: int, workers: int, wall_time_s: float,
           only: Sequence[str] | None = None, tuned: bool = True) -> None:
    """The report's title, how it was made, where its numbers come from and its conventions; `only`: the
    experiments run, when not all were (`experiments --only`); `tuned`: the tuning command ran (its time is in
    the wall time)."""
    command = ("python -m planner_controller experiments" + (" --quick" if quick else "")
               + (f" --only {','.join(only)}" if only else ""))
    md.add("# Chapter 6 experiments: the thesis's numbers and ours", "",
           f"Written by `{command}`: {run_count} runs in lockstep over {workers} worker processes, "
           f"{wall_time_s:.0f} s of wall time for the runs{' (and the tuning they need)' if tuned else ''}.")
    if quick:
        md.add("This is the reduced `--quick` grid: its numbers are a smoke test, not the results.")
    if only:
        md.add(f"Only {', '.join(only)} {'was' if len(only) == 1 else 'were'} run: the other experiments' "
               "sections are left out, and so are the verdicts that need them.")
    md.add("")
    paragraph(md, SOURCES if md.links else PUBLISHED)
    paragraph(md, CONVENTIONS)
