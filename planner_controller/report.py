"""The experiments' report: numbers read back from run folders, report.md, results.json and the figures.

`experiments` decides which runs to fly; this module reads what they recorded (metrics.json, the trace,
events.jsonl), computes the few derived numbers (the highest safe speed of a sweep, the steady error after
turns), and renders them. The markdown is rendered from results.json alone, so `publish` can re-render it,
without the links into run folders, for the committed copy under docs/results/.
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Iterable, Mapping, Sequence
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

from planner_controller.interface import DEFAULT_ALPHA
from planner_controller.laws import THESIS_LAWS, kinds, law_class
from planner_controller.runlog import dump_json, read_trace

ASR, PD = THESIS_LAWS  # the laws the report compares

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


def flown(rows: Iterable[Mapping[str, Any]], link: str = "run") -> tuple[list[Mapping[str, Any]], int]:
    """The rows whose run was flown and has a max tracking error (under `link`, the key of the run's link),
    and how many of the rows failed (no run, or no error recorded)."""
    rows = list(rows)
    ok = [x for x in rows if x.get(link) and x["values"].get("max_tracking_error_m") is not None]
    return ok, len(rows) - len(ok)


def bound_ratio(row: Mapping[str, Any]) -> float | None:
    """max |r - z| / (2 v_max / k) of a row's run."""
    values = row.get("values", {})
    error, bound = values.get("max_tracking_error_m"), values.get("bound_m")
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
    if isinstance(value, list):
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

    def run(self, row: Mapping[str, Any] | None, text: str = "run") -> str:
        if row is None:
            return "n/a"
        if row.get("run") is None:
            return f"error: {row.get('error')}"
        return f"[{text}]({row['run']})" if self.links else f"`{row['name']}`"

    def table(self, headers: Sequence[str], rows: Iterable[Sequence[str]]) -> None:
        self.add("", "| " + " | ".join(headers) + " |", "|" + "---|" * len(headers))
        self.add(*("| " + " | ".join(str(c).replace("|", "\\|") for c in r) + " |" for r in rows))
        self.add("")

    def figures(self, items: Iterable[Mapping[str, str]]) -> None:
        for item in items:
            self.add("", f"![{item['caption']}]({item['file']})", "", f"*{item['caption']}*")
        self.add("")


def row_at(rows: Iterable[Mapping[str, Any]], v_max: float) -> Mapping[str, Any] | None:
    """The row of a sweep's run at v_max (m/s), if that run was flown."""
    return next((x for x in rows if x["run"] and x["values"].get("v_max") == v_max), None)


def cells(row: Mapping[str, Any] | None, keys: Sequence[str]) -> list[str]:
    """The table cells of a row's values, in `keys` order."""
    if row is None:
        return ["n/a"] * len(keys)
    return [fmt(row["values"].get(key), key) for key in keys]


# ---- the tables' columns ---------------------------------------------------------------------------------
# A table row of report.md shows one run's metrics.json values under these keys, in this order (a dotted key
# reads a nested table); experiments.py copies exactly these into the row's "values" in results.json.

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


def _join(values: Iterable[float]) -> str:
    return ", ".join(f"{v:g}" for v in values)


def _paragraph(md: Markdown, text: str) -> None:
    md.add(*text.rstrip("\n").split("\n"), "")


def _gallery(md: Markdown, items: Sequence[Mapping[str, str]], columns: int = 3) -> None:
    """Figures side by side, `columns` per row, caption above each."""
    for start in range(0, len(items), columns):
        chunk = items[start:start + columns]
        md.table([item["caption"] for item in chunk],
                 [[f"![{item['caption']}]({item['file']})" for item in chunk]])


def _link(md: Markdown, path: str, text: str) -> str:
    return f"[`{text}`]({path})" if md.links else f"`{text}`"


def _sweep_cells(md: Markdown, row: Mapping[str, Any] | None) -> list[str]:
    """One controller's cells of a row of E1's every-run table (the speed is the row's first cell)."""
    return [*cells(row, E1_RUN_KEYS[1:]), md.run(row)]


def _next(sweep: Mapping[str, Any]) -> list[str]:
    return cells(sweep["next"], NEXT_KEYS) if sweep["next"] else ["end of grid", "", ""]


def _runs(md: Markdown, sweep: Mapping[str, Any]) -> str:
    return f"{md.run(sweep['boundary'], 'at it')} · {md.run(sweep['next'], 'next step')}"


def _failed(count: int) -> str:
    return f", {count} failed run{'s' if count != 1 else ''} not counted" if count else ""


def _route_text(shape: Mapping[str, int] | None) -> str:
    if not shape:
        return ""
    parts = [f"{shape['turns_in_plane']} turns in the plane", f"{shape['climbs']} climbs"]
    parts += [f"{shape['descents']} descents"] if shape["descents"] else []
    return f" ({shape['cells']} cells: {', '.join(parts)})"


def _interface_text(rows: Iterable[Mapping[str, Any]]) -> str:
    """The ASR gains of rows with an "interface" entry: " (α = 1, k = 1)", or each pair if they differ."""
    pairs = sorted({(x["interface"]["alpha"], x["interface"]["k"]) for x in rows if x.get("interface")})
    return f" ({'; '.join(f'α = {a:g}, k = {k:g}' for a, k in pairs)})" if pairs else ""


def _header(md: Markdown, r: Mapping[str, Any]) -> None:
    command = "python -m planner_controller experiments" + (" --quick" if r["quick"] else "")
    md.add("# Chapter 6 experiments: the thesis's numbers and ours", "",
           f"Written by `{command}`: {r['run_count']} runs in lockstep over {r['workers']} worker processes, "
           f"{r['wall_time_s']:.0f} s of wall time for the runs (and the tuning they need).")
    if r["quick"]:
        md.add("This is the reduced `--quick` grid: its numbers are a smoke test, not the results.")
    md.add("")
    _paragraph(md, SOURCES if md.links else PUBLISHED)
    _paragraph(md, CONVENTIONS)


def _summary(md: Markdown, r: Mapping[str, Any]) -> None:
    e1, e2, e3, e4, e5 = (r[name] for name in ("E1", "E2", "E3", "E4", "E5"))
    rows = [[f"E1: highest safe v_max, {kind.upper()}", f"{s['thesis_max_safe_v_max']:g} m/s",
             f"{speed(s['max_safe_v_max'])} m/s"] for kind, s in e1["sweeps"].items()]
    counted, failed = flown(e2["rows"])
    violated = sum(bool(row["values"].get("bound_violated")) for row in counted)
    rows.append([f"E2: bound violated on the {len(e2['routes'])} routes at {_join(e2['speeds'])} m/s",
                 "never", f"{violated} of {len(counted)} runs{_failed(failed)}"])
    by_kind = {row["values"].get("controller"): row["values"] for row in e3["rows"] if row["run"]}
    asr, pd = by_kind.get(ASR, {}), by_kind.get(PD, {})
    rows.append([f"E3: at {e3['v_max']:g} m/s, ASR reaches the goal / PD collides", "yes / yes",
                 f"{fmt(asr.get('completed'))} / {fmt(pd.get('collided'))}"])
    if e4.get("row") and e4["row"]["run"]:
        v = e4["row"]["values"]
        rows.append(["E4: the trajectory satisfies the mission / bound violated", "yes / never",
                     f"consistent: {fmt(v.get('mission_consistent'))}, {fmt(v.get('cycles'))} cycles, "
                     f"satisfied: {fmt(v.get('mission_satisfied'), 'mission_satisfied')} / "
                     f"{fmt(v.get('bound_violated'))}"])
        rows.append(["E4: steady error after turns", f"about {r['thesis_steady_error']:g} m",
                     f"{fmt(e4['steady']['median_m'])} m"])
    if e5.get("row") and e5["row"]["run"]:
        modes = " -> ".join(["receding_horizon", *(s["mode"] for s in e5["mode_switches"])])
        rows.append(["E5: flies through the fine area, then back to the coarse grid", "yes",
                     f"{fmt(e5['row']['values'].get('completed'))}; modes: {modes}"])
    md.add("## Summary")
    md.table(["experiment", "thesis", "ours"], rows)


def _e1(md: Markdown, r: Mapping[str, Any], figures: Mapping[str, list]) -> None:
    e1 = r["E1"]
    grid, sweeps = e1["grid"], e1["sweeps"]
    md.add("## E1. Velocity sweep on the comparison route (figures 16-34)", "",
           f"Route `{e1['route']}`{_route_text(e1.get('route_shape'))}, v_max on the "
           f"grid {grid[0]:g} ... {grid[-1]:g} m/s ({len(grid)} speeds), ASR and PD, the same u_max.")
    md.table(["controller", "thesis (m/s)", "ours: v_max (m/s)", "max excursion (m)", "max error (m)",
              "next step (m/s)", "its status", "its max excursion (m)", "5 cm: v_max (m/s)", "runs"],
             [[kind.upper(), f"{s['thesis_max_safe_v_max']:g}", *cells(s["boundary"], E1_BOUNDARY_KEYS),
               *_next(s), speed(s.get("tolerant_max_safe_v_max")), _runs(md, s)] for kind, s in sweeps.items()])
    md.add("Strict (ours: v_max): never outside the assigned cells on any 5 ms tick; 5 cm: never more than "
           f"{TOLERANCE_M:g} m outside them (the thesis judged by eye from its plots).")
    md.figures(figures.get("E1", []))
    md.add("Every run of the sweep (excursion: the largest distance of r outside the assigned cells):")
    headers = ("status", "left cells", "excursion (m)", "max error (m)", "run")
    md.table(["v_max (m/s)", *[f"{kind.upper()} {h}" for kind in sweeps for h in headers]],
             [[f"{v:g}", *[c for kind in sweeps for c in _sweep_cells(md, row_at(sweeps[kind]["runs"], v))]]
              for v in grid])
    for kind in sweeps:
        if figures.get(f"E1 {kind}"):
            md.add(f"{kind.upper()} trajectories in the x-y plane (green z, red r, yellow the error at the "
                   "same instant) at the thesis's speeds that are on our grid, and at our boundary and its "
                   "next step (each run folder has the 3D view too):")
            _gallery(md, figures[f"E1 {kind}"])
    if figures.get("E1 error"):
        md.add("Tracking error of the ASR against its bound 2 v_max / k (figures 33 and 34):")
        _gallery(md, figures["E1 error"], columns=2)


def _e2(md: Markdown, r: Mapping[str, Any], figures: Mapping[str, list]) -> None:
    e2 = r["E2"]
    md.add("## E2. Tracking error against the bound on the Appendix-A routes (figures 40-42)", "",
           f"ASR{_interface_text(e2['rows'])} on {len(e2['routes'])} routes at {_join(e2['speeds'])} m/s. "
           "The steady error is the median error over the ticks at which z moves, 2 s or more after a turn "
           "(defined under E4).")
    counted, failed = flown(e2["rows"])
    summary = []
    for v in e2["speeds"]:
        rows = [x for x in counted if x["values"].get("v_max") == v]
        worst = max(rows, key=lambda x: x["values"]["max_tracking_error_m"], default=None)
        violated = sum(bool(x["values"].get("bound_violated")) for x in rows)
        bounds = sorted({x["values"]["bound_m"] for x in rows if x["values"].get("bound_m") is not None})
        summary.append([f"{v:g}", fmt(worst["values"]["max_tracking_error_m"]) if worst else "n/a",
                        worst["route"] if worst else "n/a", ", ".join(fmt(b) for b in bounds) or "n/a",
                        f"{violated} of {len(rows)}"])
    md.table(["v_max (m/s)", "largest max error (m)", "on route", "bound 2 v_max / k (m)",
              "runs violating it"], summary)
    if failed:
        md.add(f"{failed} of the {len(e2['rows'])} runs failed and are not counted above (see the runs that "
               "failed).", "")
    md.table(["route", "v_max (m/s)", "max error (m)", "bound (m)", "violated", "steady error (m)", "run"],
             [[x["route"], *cells(x, E2_KEYS), fmt((x.get("steady") or {}).get("median_m")), md.run(x)]
              for x in e2["rows"]])
    md.figures(figures.get("E2", []))


def _e3(md: Markdown, r: Mapping[str, Any], figures: Mapping[str, list]) -> None:
    e3 = r["E3"]
    source = ("the mission (three global requests visited in order)" if e3["mission"] else
              "the fixed route through the corridor: " + (e3["not_mission_because"] or ""))
    md.add("## E3. Narrow passage (figures 35 and 36)", "",
           f"Scenario `{e3['scenario']}`, {source}; both controllers at v_max {e3['v_max']:g} m/s. Walls of "
           "obstacle cells stand beside every cell of the corridor, so cutting a corner is a collision.")
    md.table(["controller", "status", "completed", "collided", "left cells", "max excursion (m)",
              "min obstacle distance (m)", "max error (m)", "run"],
             [[*cells(x, E3_KEYS), md.run(x)] for x in e3["rows"]])
    _gallery(md, figures.get("E3", []), columns=2)


def _skipped(md: Markdown, entry: Mapping[str, Any]) -> bool:
    if entry.get("skipped"):
        md.add(f"Not run: {entry['skipped']}.", "")
        return True
    if entry["row"]["run"] is None:
        md.add(f"The run failed: {entry['row']['error']}", "")
        return True
    return False


def _e4(md: Markdown, r: Mapping[str, Any], figures: Mapping[str, list]) -> None:
    e4 = r["E4"]
    md.add("## E4. Surveillance mission (figures 37-39)", "",
           f"Scenario `{e4['scenario']}`: formula 8 (photo and upload, in turn, forever) with the local "
           "requests assist and extinguish, served by priority within the sensor range.")
    if _skipped(md, e4):
        return
    row = e4["row"]
    md.table([*MISSION_HEADERS, "run"], [[*cells(row, MISSION_KEYS), md.run(row)]])
    visits = " -> ".join("+".join(v) or "-" for v in e4.get("visits") or [])
    md.add(f"Request visits, in order: {visits}. Local requests served, in order: "
           f"{fmt(e4['local_requests_served'])}. Events: {_link(md, e4['events'], 'events.jsonl')}.", "")
    _paragraph(md, MISSION_VERDICT)
    st = e4["steady"]
    _paragraph(md, STEADY_DEFINITION.format(fraction=MOVING_FRACTION, settle=st["settle_s"]))
    md.table(["quantity", "thesis", "ours"], [
        ["steady error after turns (m)", f"about {r['thesis_steady_error']:g}", fmt(st["median_m"])],
        ["ticks / windows it is taken over", "", f"{st['ticks']} / {st['windows']}"],
        ["median speed of z over them (m/s)", "", fmt(st["median_speed"])],
        ["the interface's steady lag at that speed, 2 α |v| / (k (1 + α)) (m)", "",
         fmt(st.get("predicted_lag_m"))],
    ])
    _paragraph(md, LAG_NOTE)
    md.figures(figures.get("E4", []))


def _e5(md: Markdown, r: Mapping[str, Any], figures: Mapping[str, list]) -> None:
    e5 = r["E5"]
    md.add("## E5. Fine-resolution area (figure 43)", "",
           f"Scenario `{e5['scenario']}`: a coarse cell blocked at the grid's resolution but passable at a "
           "finer one; the planner switches to the fine resolution (at v_slow), then back to the receding "
           "horizon.")
    if _skipped(md, e5):
        return
    row = e5["row"]
    md.table([*MISSION_HEADERS, "run"], [[*cells(row, MISSION_KEYS), md.run(row)]])
    switches = e5["mode_switches"]
    md.add(f"Mode switches ({len(switches)}, from {_link(md, e5['events'], 'events.jsonl')}):")
    md.table(["t (s)", "from", "to", "reason", "cell"],
             [[f"{s['t']:.3f}", s["previous"], s["mode"], s.get("reason", ""), str(s.get("cell"))]
              for s in switches])
    md.figures(figures.get("E5", []))


def _tuning(md: Markdown, tuning: Mapping[str, Any]) -> None:
    for kind in kinds():
        t = tuning.get(kind)
        if t is None:
            continue
        if t["error"]:
            md.add(f"- Tuning {kind.upper()} failed: {t['error']}")
            continue
        keys = law_class(kind).parameters()  # its parameters, in the law's order
        gains = ", ".join(f"{k} = {t['controller'][k]:.4g}" for k in keys if k in t["controller"])
        where = f" (`{t['gains_file']}`)" if t["gains_file"] else ""
        md.add(f"- Tuned {kind.upper()} ({t['wall_time_s']:.0f} s): {gains}{where}")
    if tuning.get("note"):
        md.add(f"- Tuned gains: {tuning['note']}.")
    md.add("")


def _e6(md: Markdown, r: Mapping[str, Any], figures: Mapping[str, list]) -> None:
    e6 = r["E6"]
    tuning = e6["tuning"]
    md.add("## E6. Beyond the thesis", "",
           "### The highest safe v_max against the time scale k (quadrotor)", "")
    _paragraph(md, E6_INTRO.format(ks=_join(e6["k"]), objective=tuning["objective"], alpha=f"{DEFAULT_ALPHA:g}"))
    _tuning(md, tuning)
    asr = sorted((s for s in e6["sweeps"] if s["kind"] == ASR), key=lambda s: (s["gains"], s["k"]))
    tuned_k = ((tuning.get(ASR) or {}).get("controller") or {}).get("k")
    md.table(["ASR gains", "α", "k (1/s)", "highest safe v_max (m/s)", "max excursion (m)", "max error (m)",
              "bound (m)", "violated", "next step (m/s)", "its status", "its max excursion (m)", "runs"],
             [[s["gains"] + (", the tuned k" if s["gains"] == "tuned" and s["k"] == tuned_k else ""),
               *(cells(s["boundary"], E6_ASR_KEYS) if s["boundary"]
                 else ["", f"{s['k']:.4g}", "none", *[""] * 4]),
               *_next(s), _runs(md, s)] for s in asr])
    pd = [s for s in e6["sweeps"] if s["kind"] == PD]
    if pd:
        md.table(["PD gains", "kp xy", "kd xy", "kp z", "kd z", "highest safe v_max (m/s)",
                  "max excursion (m)", "max error (m)", "next step (m/s)", "its status",
                  "its max excursion (m)", "runs"],
                 [[s["gains"], *(cells(s["boundary"], E6_PD_KEYS) if s["boundary"]
                                 else [*[""] * 4, "none", "", ""]), *_next(s), _runs(md, s)] for s in pd])
    md.add(f"PD with Table 1 (E1): {speed(e6['pd_table_1'])} m/s.", "")
    md.figures(figures.get("E6", []))
    di = e6["double_integrator"]
    md.add("### The bound as a theorem (double integrator)", "")
    _paragraph(md, DI_INTRO.format(routes=len(r["E2"]["routes"]), speeds=_join(di["speeds"]),
                                   ks=_join(di["k"])))
    md.table(["k (1/s)", "v_max (m/s)", "max error (m)", "bound (m)", "input bound within u_max",
              "max error / bound", "worst route", "run"],
             [[*cells(row["worst"], DI_KEYS), fmt(row["max_ratio"]),
               row["worst"]["route"] if row["worst"] else "n/a", md.run(row["worst"])] for row in di["rows"]])
    ratios = [row["max_ratio"] for row in di["rows"] if row["max_ratio"] is not None]
    if ratios:
        verdict = "below 1: the theorem holds in every run" if max(ratios) < 1 else "NOT below 1"
        runs, failed = flown((x for row in di["rows"] for x in row["runs"]), link="folder")
        md.add(f"Largest ratio over all {len(runs)} runs: {max(ratios):.3f} ({verdict}{_failed(failed)}).", "")
    md.figures(figures.get("E6 di", []))


def _findings(r: Mapping[str, Any]) -> list[str]:
    """The data-driven half of the differences: what our runs found where the thesis reports a number."""
    found = []
    sweeps = r["E1"]["sweeps"]
    asr, pd = sweeps[ASR]["max_safe_v_max"], sweeps[PD]["max_safe_v_max"]
    if asr is not None and pd is not None:
        relation = "as fast as" if asr == pd else "faster than"
        order = ("the thesis's order (ASR faster than PD)" if asr > pd else
                 f"the opposite of the thesis's order: our PD baseline is {relation} our ASR at k = 1")
        found.append(f"- **E1**: ASR {asr:g} m/s against the thesis's 1.4, PD {pd:g} m/s against 0.9: "
                     f"{order}.")
    rows = {row["values"].get("controller"): row["values"] for row in r["E3"]["rows"] if row["run"]}
    if ASR in rows and PD in rows:
        outcome = ("collides, as in the thesis" if rows[PD].get("collided")
                   else "does not collide, unlike the thesis's")
        closest = {kind: fmt(rows[kind].get("min_obstacle_distance_m")) for kind in (ASR, PD)}
        found.append(f"- **E3**: in our corridor at {r['E3']['v_max']:g} m/s the PD baseline {outcome}; its "
                     f"closest approach to a wall is {closest[PD]} m against the ASR's {closest[ASR]} m.")
    steady = r["E4"].get("steady") or {}
    if steady.get("median_m") is not None:
        found.append(f"- **E4**: our steady error after turns is {steady['median_m']:.3f} m at |v| = "
                     f"{steady['median_speed']:.3f} m/s; the interface's own lag at that speed is "
                     f"{fmt(steady['predicted_lag_m'])} m. The thesis does not say at which v_max it flew "
                     "the mission; its 0.15 m is the lag of its |v| = 0.48 m/s at α = 0.185.")
    defaults = sorted((x for x in r["E6"]["sweeps"] if x["kind"] == ASR and x["gains"] == "defaults"),
                      key=lambda x: x["k"])
    if len(defaults) > 1:
        at_k = [f"{'at least ' if x['end_of_grid'] else ''}{speed(x['max_safe_v_max'])} m/s at k = {x['k']:g}"
                for x in defaults]
        found.append(f"- **E6**: the time scale is the knob the thesis left at 1: with α = {DEFAULT_ALPHA:g} the ASR's "
                     f"highest safe v_max is {', '.join(at_k)} (PD with Table 1: {speed(pd)} m/s).")
    return found


def _differences(md: Markdown, r: Mapping[str, Any]) -> None:
    md.add("## Where our numbers differ from the thesis's, and why", "", *_findings(r))
    _paragraph(md, DIFFERENCES)


def _failures(md: Markdown, r: Mapping[str, Any]) -> None:
    if r["errors"]:
        md.add("## Runs that failed", "")
        md.table(["run", "status", "what happened", "folder"],
                 [[e["name"], fmt(e["values"].get("status")), e["error"], md.run(e) if e["run"] else "none"]
                  for e in r["errors"]])


def render(results: Mapping[str, Any], links: bool = True) -> str:
    """report.md from results.json (with `links`, each row links to its run's metrics.json)."""
    from planner_controller import conditions  # E7 and the verdicts; it builds on this module

    md = Markdown(links)
    figures = results.get("figures", {})
    _header(md, results)
    conditions.render_verdicts(md, results)
    _summary(md, results)
    for section in (_e1, _e2, _e3, _e4, _e5, _e6, conditions.render):
        section(md, results, figures)
    _differences(md, results)
    _failures(md, results)
    _paragraph(md, REPRODUCE)
    return "\n".join(md.lines)


def write(folder: Path, results: Mapping[str, Any]) -> Path:
    """results.json and report.md into the experiments folder (figures drawn already); returns report.md."""
    dump_json(folder / RESULTS, dict(results))
    path = folder / REPORT
    path.write_text(render(results, links=True))
    return path


def publish(folder: Path, dest: Path) -> Path:
    """The committed copy: report.md without run links, its figures and results.json, into `dest`."""
    results = json.loads((Path(folder) / RESULTS).read_text())
    dest = Path(dest)
    dest.mkdir(parents=True, exist_ok=True)
    if (dest / FIGURES).exists():
        shutil.rmtree(dest / FIGURES)
    (dest / FIGURES).mkdir()
    for items in results["figures"].values():
        for item in items:
            shutil.copy2(Path(folder) / item["file"], dest / item["file"])
    shutil.copy2(Path(folder) / RESULTS, dest / RESULTS)
    path = dest / REPORT
    path.write_text(render(results, links=False))
    return path
