"""The experiments command: the --quick pipeline once (module fixture), its report checked against its runs;
the stop rule of a sweep, the steady error after turns and the other derived numbers on their own."""

from __future__ import annotations

import io
import json
import math
import re
from pathlib import Path

import numpy as np
import pytest

from planner_controller import cli
from planner_controller.control.laws import AsrLaw
from planner_controller.scenario import ControllerSpec, ScenarioError, load, load_gains
from planner_controller.studies import experiments, report
from planner_controller.studies.experiments import e7 as conditions
from planner_controller.studies.experiments import records, results
from planner_controller.studies.experiments.e1 import E1, E1Sweep
from planner_controller.studies.experiments.e2 import E2
from planner_controller.studies.experiments.e3 import E3
from planner_controller.studies.experiments.e4 import E4
from planner_controller.studies.experiments.e5 import E5
from tests.flights import same_fingerprint, trace_fingerprint

REFERENCE = Path(__file__).parent / "data" / "experiments_quick_reference.json"
STAMP = re.compile(r"-\d{8}T\d{6}Z(-\d+)?$")  # a run folder's UTC stamp
FAULTS = ("plant_lost", "plant_error")
CLOCK = ("wall", "compute", "lateness", "latency", "workers", "link")  # the machine's numbers, not the runs'
SECTIONS = ("## Verdicts", "## Summary", "## E1.", "## E2.", "## E3.", "## E4.", "## E5.", "## E6.", "## E7.",
            "## Where our numbers differ from the thesis's, and why")
TUNED_ALPHA = 2.0  # the hand-written "tuned" gains of the fixture, to see them arrive in E6's runs
TUNED_KP = 2.5


@pytest.fixture(scope="module")
def quick(tmp_path_factory, fmu_paths):
    """One --quick pipeline, with given gains files in place of the tuning command (tested on its own)."""
    root = tmp_path_factory.mktemp("experiments")
    asr, pd = root / "asr_gains.toml", root / "pd_gains.toml"
    asr.write_text(f"[controller]\nalpha = {TUNED_ALPHA}\nk = 2.0\n")
    pd.write_text(f"[controller]\nkp_xy = {TUNED_KP}\nkd_xy = 2.0\nkp_z = {TUNED_KP}\nkd_z = 2.0\n")
    stream = io.StringIO()
    result = experiments.run_experiments(root / "out", experiments.QUICK, workers=2,
                                         gains={"asr": asr, "pd": pd}, stream=stream)
    return result, stream.getvalue()


def numbers(node, path: str = ""):
    """Every number (and boolean, and null) of results.json with its path, but those of the wall clock."""
    if isinstance(node, dict):
        for key, value in node.items():
            yield from numbers(value, f"{path}.{key}" if path else key)
    elif isinstance(node, list):
        for i, value in enumerate(node):
            yield from numbers(value, f"{path}[{i}]")
    elif (node is None or isinstance(node, int | float)) and not any(c in path for c in CLOCK):
        yield path, node


def digest(folder: Path) -> dict:
    """What must not change when the machinery around the runs does: per run (its folder without the stamp)
    the metrics that do not depend on the wall clock and the sha256 of its trace, and the numbers of
    results.json."""
    runs = {}
    for path in sorted(folder.rglob("metrics.json")):
        metrics = json.loads(path.read_text())
        if metrics["status"] in FAULTS:  # a plant starved on a loaded machine: E7 flies the run again
            continue
        entry = {k: v for k, v in metrics.items() if not any(c in k for c in CLOCK)}
        entry["trace"] = trace_fingerprint(path.parent)
        runs[f"{path.parent.parent.name}/{STAMP.sub('', path.parent.name)}"] = entry
    return {"runs": runs, "results": dict(numbers(json.loads((folder / "results.json").read_text())))}


def write_reference(folder: Path) -> None:
    """Record the reference from a `quick` fixture's folder (after a deliberate change of the numbers):
    `python -c "import sys; sys.path[:0] = ['tests']; import test_experiments as t; from pathlib import Path;
    t.write_reference(Path('<root>/out'))"`, the folder made by this module's fixture code."""
    REFERENCE.write_text(json.dumps(digest(folder), indent=1, sort_keys=True) + "\n")


def table_rows(node):
    """Every table row of results.json: a dict with a "run" link (and the values its table shows)."""
    if isinstance(node, dict):
        if node.get("run"):
            yield node
        for value in node.values():
            yield from table_rows(value)
    elif isinstance(node, list):
        for value in node:
            yield from table_rows(value)


def report_cells(text: str, link: str) -> list[list[str]]:
    """The cells of every table line of report.md that links to `link`."""
    return [[c.strip() for c in line.strip().strip("|").split("|")] for line in text.splitlines()
            if line.startswith("|") and f"]({link})" in line]


def test_report_exists_with_every_section_and_figure(quick):
    result, progress = quick
    text = result.report.read_text()
    positions = [text.find(heading) for heading in SECTIONS]
    assert all(p >= 0 for p in positions), [h for h, p in zip(SECTIONS, positions, strict=True) if p < 0]
    assert positions == sorted(positions)
    assert (result.folder / "results.json").is_file()
    assert result.errors == 0, result.results["errors"]
    figures = [item["file"] for items in result.results["figures"].values() for item in items]
    assert len(figures) >= 10
    for name in figures:
        assert (result.folder / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
        assert f"]({name})" in text, name
    bars = re.findall(r"experiments: +\d+%\|[^|\r\n]*\| *(\d+)/(\d+) \[", progress)  # one pool, one bar
    counts = [(int(n), int(total)) for n, total in bars]
    assert counts and len({total for _, total in counts}) == 1  # the total never moved
    assert counts[-1][0] == counts[-1][1]
    flown, skipped = (int(x) for x in re.findall(r"experiments:[^\r\n]*?(\d+) flown, (\d+) not needed", progress)[-1])
    assert flown + skipped == counts[-1][1]
    assert skipped > 0  # sweeps stopped early: higher speeds not needed
    e7 = result.results["E7"]
    assert e7["e4"]["folder"].startswith("e4/")  # E7's E4 at alpha 0.185 is E4's own run: flown once
    # E7 flies a run again when its plant faulted: once more, one run
    assert flown >= result.results["run_count"] + e7["run_count"] - 1 > 0


def test_the_runs_and_the_report_s_numbers_are_those_of_the_reference(quick):
    """Lockstep runs are deterministic: the engine that flies them must not change one number (the reference
    was recorded on origin/main fc9f805, with the hand-written scheduler the engine replaced). Runs and numbers
    added since are not checked."""
    result, _ = quick
    found, reference = digest(result.folder), fixed_route_reference()
    assert reference["runs"].keys() <= found["runs"].keys()
    assert_runs_match(found["runs"], reference["runs"])
    for path, expected in reference["results"].items():
        assert found["results"].get(path) == expected, path


MISSIONS = ("e3/", "e4/", "e5/", "e7/surveillance")  # the runs that fly the mission planner (E3-E5, E7's E4)


def fixed_route_reference() -> dict:
    """The reference without the missions, which fly the mission planner, which others change: fixed routes only."""
    reference = json.loads(REFERENCE.read_text())
    reference["runs"] = {k: v for k, v in reference["runs"].items() if not k.startswith(MISSIONS)}
    reference["results"] = {k: v for k, v in reference["results"].items()
                            if not k.startswith(("E3", "E4", "E5", "E7.e4", "E7.E4", "run_count"))}
    return reference


def assert_runs_match(found: dict, reference: dict) -> None:
    """Each reference run's metrics as recorded (metrics added to metrics.json since are not checked) and its
    trace's fingerprint, in the digest's runs `found`."""
    for name, expected in reference.items():
        expected = dict(expected)
        trace = expected.pop("trace")
        assert {key: found[name].get(key) for key in expected} == expected, name
        assert same_fingerprint(found[name]["trace"], trace), name


def test_every_table_row_matches_its_runs_metrics(quick):
    result, _ = quick
    text = result.report.read_text()
    rows = list(table_rows(result.results))
    assert len(rows) >= 20  # 24 since z waits for the vehicle (fewer sweep speeds flown past the first unsafe one)
    for row in rows:
        run = report.RunFolder((result.folder / row["run"]).parent, result.folder)
        assert (result.folder / row["run"]).is_file(), row["run"]
        for key, value in row["values"].items():
            assert run.metric(key) == value, (row["run"], key)
        lines = report_cells(text, row["run"])
        assert lines, f"no table line links to {row['run']}"
        assert any(all(report.fmt(v, k) in cells for k, v in row["values"].items()) for cells in lines), row


@pytest.mark.parametrize("kind", ["asr", "pd"])
def test_e1_answer_is_the_boundary(quick, kind):
    result, _ = quick
    sweep = result.results["E1"]["sweeps"][kind]
    grid = result.results["E1"]["grid"]
    metrics = [json.loads((result.folder / r["run"]).read_text()) for r in sweep["runs"]]
    assert [m["v_max"] for m in metrics] == grid
    safe = [m["completed"] and not m["left_assigned_cells"] for m in metrics]
    assert safe == [r["safe"] for r in sweep["runs"]]
    best = sweep["max_safe_v_max"]
    boundary = grid.index(best) if best is not None else -1
    assert all(safe[: boundary + 1])
    if boundary + 1 < len(grid):
        assert not safe[boundary + 1]
        assert sweep["next"]["values"]["v_max"] == grid[boundary + 1]
    else:
        assert sweep["end_of_grid"]
    assert sweep["thesis_max_safe_v_max"] == experiments.e1.THESIS_MAX_SAFE[kind]


def test_e6_sweeps_stop_at_their_first_unsafe_speed_and_use_the_given_gains(quick):
    result, _ = quick
    sweeps = result.results["E6"]["sweeps"]
    kinds = {(s["kind"], s["gains"]) for s in sweeps}
    assert kinds == {("asr", "defaults"), ("asr", "tuned"), ("pd", "tuned")}
    grid = result.results["E6"]["grid"]
    for s in sweeps:
        safe = [r["safe"] for r in s["runs"]]
        assert all(safe[:-1]), s["study"]
        if all(safe):
            assert len(safe) == len(grid) and s["end_of_grid"], s["study"]
        else:
            assert s["max_safe_v_max"] == (grid[len(safe) - 2] if len(safe) > 1 else None), s["study"]
    tuned = [s for s in sweeps if s["gains"] == "tuned" and s["kind"] == "asr" and s["boundary"]]
    assert tuned and all(s["boundary"]["values"]["interface.alpha"] == TUNED_ALPHA for s in tuned)
    pd = [s for s in sweeps if s["kind"] == "pd" and s["boundary"]]
    assert pd and all(s["boundary"]["values"]["interface.kp_xy"] == TUNED_KP for s in pd)
    k1 = next(s for s in sweeps if s["gains"] == "defaults" and s["k"] == 1.0)
    e1 = result.results["E1"]["sweeps"]["asr"]
    assert k1["max_safe_v_max"] == e1["max_safe_v_max"]
    flown = [r["run"] for r in e1["runs"]][: len(k1["runs"])]
    assert [r["folder"] for r in k1["runs"]] == flown  # the same runs, flown once


def test_double_integrator_keeps_the_bound_and_its_steady_error_is_the_interfaces_lag(quick):
    result, _ = quick
    di = result.results["E6"]["double_integrator"]
    assert di["rows"] and all(row["max_ratio"] < 1.0 for row in di["rows"])
    for row in di["rows"]:
        for run in row["runs"]:
            m = json.loads((result.folder / run["folder"]).read_text())
            assert m["fmu"]["model_name"] == "double_integrator"
            assert m["max_tracking_error_m"] / m["bound_m"] <= row["max_ratio"] + 1e-12
    # on a straight leg of r'' = u_a the error settles at the interface's lag 2 alpha |v| / (k (1 + alpha))
    straight = next(r for row in di["rows"] for r in row["runs"] if r["route"].startswith("01_"))
    run = report.RunFolder((result.folder / straight["folder"]).parent, result.folder)
    v_max, alpha, k = run.metric("v_max"), run.metric("interface.alpha"), run.metric("interface.k")
    found = report.steady_error(run.trace(), report.MOVING_FRACTION * 0.8 * v_max)
    assert found["ticks"] > 200
    lag = AsrLaw(alpha=alpha, k=k).steady_lag(found["median_speed"])
    assert found["median_m"] == pytest.approx(lag, rel=0.02)


def test_steady_errors_and_mode_switches_come_from_the_run_folders(quick):
    result, _ = quick
    for row in result.results["E2"]["rows"]:
        run = report.RunFolder((result.folder / row["run"]).parent, result.folder)
        found = report.steady_error(run.trace(), report.MOVING_FRACTION * 0.8 * run.metric("v_max"))
        assert row["steady"]["median_m"] == found["median_m"]
    e5 = result.results["E5"]
    if e5["skipped"]:
        pytest.skip(f"E5 did not run: {e5['skipped']}")
    events = [json.loads(line) for line in (result.folder / e5["events"]).read_text().splitlines()]
    assert e5["mode_switches"] == [e for e in events if e["event"] == "mode_switch"]
    assert [s["mode"] for s in e5["mode_switches"]][:1] == ["fine_resolution"]


def test_published_copy_drops_run_links_and_keeps_its_figures(quick, tmp_path):
    result, _ = quick
    path = results.publish(result.folder, tmp_path / "results")
    text = path.read_text()
    assert "metrics.json)" not in text and "events.jsonl)" not in text
    for section in SECTIONS:
        assert section in text
    figures = sorted(p.name for p in (tmp_path / "results" / "figures").iterdir())
    assert figures == sorted(Path(item["file"]).name for items in result.results["figures"].values()
                             for item in items)
    size = sum(p.stat().st_size for p in (tmp_path / "results").rglob("*") if p.is_file())
    assert size < 5_000_000


def test_results_json_reads_back_into_the_records_and_renders_the_same_report(quick):
    result, _ = quick
    data = json.loads((result.folder / "results.json").read_text())
    assert data["schema_version"] == records.SCHEMA_VERSION
    loaded = results.load(result.folder / "results.json")
    assert loaded == result.records
    assert loaded.to_json() == data
    assert isinstance(loaded.of(E1).sweeps["asr"].runs[0].safe, bool)
    assert results.render(loaded) == result.report.read_text()


@pytest.mark.parametrize(("change", "where"), [
    pytest.param(lambda d: d.pop("schema_version"), "results.schema_version", id="no version"),
    pytest.param(lambda d: d.update(schema_version=records.SCHEMA_VERSION + 1), "results.schema_version",
                 id="a later version"),
    pytest.param(lambda d: d["E1"]["sweeps"]["asr"].update(max_safe_v_max="fast"),
                 "results.E1.sweeps.asr.max_safe_v_max", id="a string for a speed"),
    pytest.param(lambda d: d["E1"]["sweeps"]["pd"]["runs"][0].update(safe=1), "results.E1.sweeps.pd.runs[0].safe",
                 id="a number for a boolean"),
    pytest.param(lambda d: d["E2"].pop("rows"), "results.E2", id="a missing field"),
    pytest.param(lambda d: d["E6"].update(sweeps={}), "results.E6.sweeps", id="a table for a list"),
    pytest.param(lambda d: d["config"].update(grid=[1.5, 0.9]), "results.config", id="a record's own check"),
])
def test_results_json_that_does_not_hold_the_records_is_one_line_naming_the_field(quick, change, where):
    result, _ = quick
    data = json.loads((result.folder / "results.json").read_text())
    change(data)
    with pytest.raises(records.ResultsError) as caught:
        results.Results.from_json(data)
    assert str(caught.value).startswith(f"{where}:") and "\n" not in str(caught.value)


def test_synthetic_results_round_trip():
    r = synthetic_results(1.1, 1.2, [(1.3, 1.1), (1.4, 0.9)])
    assert results.Results.from_json(json.loads(json.dumps(r.to_json()))) == r


def summary_cell(text: str, experiment: str) -> str:
    """The "ours" cell of the summary table's line that starts with `experiment`."""
    line = next(line for line in text.splitlines() if line.startswith(f"| {experiment}"))
    return line.strip().strip("|").split("|")[-1].strip()


def e2_speed_line(text: str, v: float) -> list[str]:
    """The cells of E2's per-speed table line at v_max `v` (m/s)."""
    section = text[text.index("## E2."):text.index("## E3.")]
    return next(cells for line in section.splitlines() if line.startswith(f"| {v:g} |")
                for cells in [[c.strip() for c in line.strip().strip("|").split("|")]])


def test_e2_states_the_runs_own_bound_and_gains(quick):
    result, _ = quick
    r = json.loads(json.dumps(result.results))
    for row in r["E2"]["rows"]:  # as if E2 had flown alpha = 3, k = 4: the bound is 2 v_max / 4
        row["interface"] = {"alpha": 3.0, "k": 4.0}
        row["values"]["bound_m"] = 0.5 * row["values"]["v_max"]
    text = results.render(r)
    assert "ASR (α = 3, k = 4) on" in text and "k = 1" not in text[text.index("## E2."):text.index("## E3.")]
    for v in r["E2"]["speeds"]:
        assert e2_speed_line(text, v)[3] == report.fmt(0.5 * v)
    flown = result.results["E2"]["rows"][0]  # the quick grid itself: its runs' own gains and bound
    m = json.loads((result.folder / flown["run"]).read_text())
    assert flown["interface"] == {"alpha": m["interface"]["alpha"], "k": m["interface"]["k"]}
    v = flown["values"]["v_max"]
    assert report.fmt(flown["values"]["bound_m"]) in e2_speed_line(result.report.read_text(), v)[3]


def test_failed_runs_are_not_counted_as_keeping_the_bound(quick):
    result, _ = quick
    r = json.loads(json.dumps(result.results))
    rows = r["E2"]["rows"]
    rows[0] = {"run": None, "name": rows[0]["name"], "error": "boom", "values": {}, "route": rows[0]["route"]}
    di_runs = [x for row in r["E6"]["double_integrator"]["rows"] for x in row["runs"]]
    di_runs[0].update(folder=None, values={})
    text = results.render(r)
    violated = sum(bool(x["values"].get("bound_violated")) for x in rows[1:])
    assert summary_cell(text, "E2:") == f"{violated} of {len(rows) - 1} runs, 1 failed run not counted"
    assert f"1 of the {len(rows)} runs failed and are not counted above" in text
    assert f"Largest ratio over all {len(di_runs) - 1} runs:" in text and "1 failed run not counted)." in text
    clean = result.report.read_text()
    assert summary_cell(clean, "E2:").endswith(f"of {len(rows)} runs")
    assert f"Largest ratio over all {len(di_runs)} runs:" in clean and "failed run" not in clean


def test_e1_states_the_shape_of_its_route(quick):
    result, _ = quick
    shape = result.results["E1"]["route_shape"]
    assert shape == report.route_shape(load(experiments.COMPARISON).route)
    assert "comparison.toml` (16 cells: 4 turns in the plane, 2 climbs), v_max" in result.report.read_text()
    r = json.loads(json.dumps(result.results))
    r["E1"]["route_shape"] = {"cells": 9, "turns_in_plane": 1, "climbs": 0, "descents": 3}
    assert "(9 cells: 1 turns in the plane, 0 climbs, 3 descents), v_max" in results.render(r)


@pytest.mark.parametrize(("route", "expected"), [
    pytest.param([(0, 0, 0)], (1, 0, 0, 0), id="one cell"),
    pytest.param([(0, 0, 0), (1, 0, 0), (2, 0, 0)], (3, 0, 0, 0), id="straight"),
    pytest.param([(0, 0, 0), (1, 0, 0), (1, 0, 1), (1, 0, 2), (1, 1, 2)], (5, 1, 1, 0),
                 id="a climb of two cells between two legs is one climb and the legs' turn"),
    pytest.param([(0, 0, 1), (1, 0, 1), (1, 0, 0), (2, 0, 0), (2, 0, 1)], (5, 0, 1, 1),
                 id="down and up without a horizontal turn"),
    pytest.param([(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0), (0, 2, 0)], (5, 3, 0, 0), id="zigzag"),
])
def test_route_shape_counts_turns_in_the_plane_and_vertical_legs(route, expected):
    shape = report.route_shape(route)
    assert (shape["cells"], shape["turns_in_plane"], shape["climbs"], shape["descents"]) == expected


def test_the_comparison_route_is_the_thesis_s_shape():
    shape = report.route_shape(load(experiments.COMPARISON).route)
    assert shape == {"cells": 16, "turns_in_plane": 4, "climbs": 2, "descents": 0}


@pytest.mark.parametrize(("safe", "expected"), [
    ([True, True, False, True], 0.3),  # safe again above the first failure: the answer stays below it
    ([True, True, True, True], 0.5),  # the end of the grid
    ([False, True, True, True], None),  # unsafe from the start
])
def test_max_safe_speed(safe, expected):
    assert report.max_safe_speed([0.2, 0.3, 0.4, 0.5], safe) == expected


def job(v_max: float) -> experiments.Job:
    return experiments.Job(Path("s.toml"), f"v{v_max}", Path("."), Path("f.fmu"), v_max,
                           ControllerSpec("asr", {"u_max": 4.0, "alpha": 1.0, "k": 1.0, "kp_xy": 1.0, "kd_xy": 1.0,
                                                 "kp_z": 1.0, "kd_z": 1.0}), 10.0, False, 1.0)


@pytest.mark.parametrize(("safe", "flown"), [([True, False, True], 2), ([True, True, True], 3), ([False], 1)])
def test_a_sweep_stops_at_its_first_unsafe_run(safe, flown):
    jobs = [job(v) for v in (0.2, 0.3, 0.4)]
    steps = experiments.until_unsafe(jobs)
    asked, batch = [], next(steps)
    try:
        while True:
            (current,) = batch
            asked.append(current)
            ok = safe[len(asked) - 1]
            batch = steps.send([experiments.Outcome(current, None, "goal", None, None, True, not ok)])
    except StopIteration as stop:
        outcomes = stop.value
    assert asked == jobs[:flown]
    assert [o.job for o in outcomes] == jobs[:flown]


def synthetic_trace(cells: list[tuple[int, int, int]], ticks_per_cell: int, dt: float = 0.1) -> dict:
    """z crossing `cells` at 0.5 m/s, ticks_per_cell ticks each, with an error of 0.2 m throughout."""
    n = len(cells) * ticks_per_cell
    cell = np.repeat(np.array(cells), ticks_per_cell, axis=0)
    t = np.arange(n) * dt
    return {"t": t, "cell_i": cell[:, 0], "cell_j": cell[:, 1], "cell_k": cell[:, 2],
            "v_x": np.full(n, 0.5), "v_y": np.zeros(n), "v_z": np.zeros(n), "error": np.full(n, 0.2)}


def test_turns_are_direction_changes_starts_and_the_last_cell():
    cells = [(0, 0, 0), (1, 0, 0), (2, 0, 0), (2, 1, 0), (2, 2, 0)]  # +x, +x, then +y, +y
    trace = synthetic_trace(cells, 30)
    speed = np.full(len(trace["t"]), 0.5)
    speed[100:110] = 0.0  # hovering for 1 s in the fourth cell, then moving again
    c = np.column_stack([trace["cell_i"], trace["cell_j"], trace["cell_k"]]).astype(int)
    turns = report.turn_times(trace["t"], c, speed, moving_speed=0.2)
    # the start, the entry into (2, 0, 0) (left by +y), the restart at tick 110, the last cell (hover)
    assert turns == pytest.approx([0.0, 6.0, 11.0, 12.0])


def test_steady_error_skips_the_settling_after_each_turn():
    cells = [(0, 0, 0), (1, 0, 0), (2, 0, 0), (2, 1, 0), (2, 2, 0), (2, 3, 0)]
    trace = synthetic_trace(cells, 40)
    t = trace["t"]
    trace["error"] = np.where((t < 2.0) | ((t >= 8.0) & (t < 10.0)), 1.0, 0.2)  # turns at 0 s and at 8 s
    trace["v_x"][200:] = 0.0  # hovering in the last cell
    found = report.steady_error(trace, moving_speed=0.2)
    assert found["median_m"] == pytest.approx(0.2)
    assert found["windows"] == 2
    assert found["ticks"] == (80 - 20) + (200 - 100)  # the two legs, each without its first 2 s


def test_asr_steady_lag_is_the_interfaces_equilibrium():
    alpha, k, v = 3.0, 2.0, 0.5
    lag = AsrLaw(alpha=alpha, k=k).steady_lag(v)
    gain = k**2 * (1 + alpha) / (4 * alpha)
    assert 0.5 * k * v - gain * (-lag) - k * v == pytest.approx(0.0)  # u_a = 0 with r' = v, e = r - z = -lag


def test_a_config_grid_must_ascend():
    with pytest.raises(ValueError, match="ascending"):
        experiments.ExperimentConfig(quick=True, grid=(0.5, 0.4), routes=("01_straight.toml",),
                                     e2_speeds=(0.3,), e6_k=(1.0,), di_speeds=(0.3,), di_k=(1.0,),
                                     mission_duration=None, tune=False)


@pytest.mark.parametrize("workers", ["0", "100000"])
def test_a_worker_count_out_of_range_is_one_line_and_exit_code_2(tmp_path, capsys, workers):
    assert cli.main(["experiments", "--quick", "--out", str(tmp_path / "e"), "--workers", workers]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("--workers: expected an integer in [1, 256]"), err


def test_a_non_empty_out_folder_is_refused_with_exit_code_2(tmp_path, capsys):
    (tmp_path / "something").write_text("x")
    assert cli.main(["experiments", "--quick", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--out" in err[0] and str(tmp_path) in err[0]


def test_an_unknown_schedule_is_refused_before_any_folder(tmp_path):
    with pytest.raises(ValueError, match="--schedule: expected one of pooled, phased, found 'serial'"):
        experiments.run_experiments(tmp_path / "e", experiments.QUICK, schedule="serial")
    assert not (tmp_path / "e").exists()


def test_a_gains_file_loads_through_the_scenario_loader_and_a_scenario_is_not_one(tmp_path):
    gains = tmp_path / "gains.toml"
    gains.write_text("[controller]\nalpha = 0.5\nk = 2.5\n")
    spec = load_gains(gains)
    assert (spec.params["alpha"], spec.params["k"], spec.gains_file) == (0.5, 2.5, gains.resolve())
    with pytest.raises(ScenarioError, match="controller"):  # the tuning folder also holds scenarios
        load_gains(experiments.COMPARISON)
    assert list(tmp_path.iterdir()) == [gains]  # read in place: no probe scenario written beside it


# ---- E7, the conditions map ----------------------------------------------------------------------------


def test_e7_runs_on_the_quick_grid_with_both_criteria(quick):
    result, _ = quick
    e7 = result.results["E7"]
    config = conditions.QUICK
    assert len(e7["sweeps"]) == len(config.plants) * len(config.u_maxes) * (len(config.alphas) + 1)
    assert e7["run_count"] > 0 and e7["wall_time_s"] > 0
    for sweep in e7["sweeps"]:
        speeds = [run["v_max"] for run in sweep["runs"]]
        assert speeds == list(config.grid[:len(speeds)])
        for run in sweep["runs"]:  # each run's numbers are its own metrics.json's
            metrics = json.loads((result.folder / run["folder"]).read_text())
            assert run["excursion_m"] == metrics["max_excursion_m"]
            assert run["safe"] == (metrics["completed"] and not metrics["left_assigned_cells"])
        # the sweep stops at its first run beyond the tolerance, and strict <= tolerant
        beyond = [not (r["status"] == "goal" and r["excursion_m"] <= conditions.TOLERANCE_M)
                  for r in sweep["runs"]]
        assert not any(beyond[:-1])
        strict = report.max_safe_speed(speeds, [r["safe"] for r in sweep["runs"]])
        assert sweep["strict"] == strict
        assert (sweep["tolerant"] or 0.0) >= (strict or 0.0)
    text = result.report.read_text()
    assert "thesis conditions reproduced (strict)" in text and "thesis conditions reproduced (5 cm)" in text
    assert (result.folder / "figures" / "e7_conditions.png").is_file()


def test_e7_plant_conditions_reach_the_plant(quick):
    """The 0.3 s delay is in the runs' scenario files, and it makes the vehicle leave its cells by more."""
    result, _ = quick
    sweeps = {(s["kind"], s["plant"]): s for s in result.results["E7"]["sweeps"]}
    for kind in ("asr", "pd"):
        ideal = sweeps[(kind, "ideal, no wind")]["runs"][0]
        delayed = sweeps[(kind, "delay 0.3 s, no wind")]["runs"][0]
        windy = sweeps[(kind, "ideal, moderate wind")]["runs"][0]
        assert ideal["v_max"] == delayed["v_max"] == windy["v_max"]
        scenario = (result.folder / delayed["folder"]).parent / "scenario.toml"
        assert "command_delay = 0.3" in scenario.read_text()
        error = {name: json.loads((result.folder / r["folder"]).read_text())["max_tracking_error_m"]
                 for name, r in (("ideal", ideal), ("delayed", delayed), ("windy", windy))}
        assert error["delayed"] > error["ideal"]  # 0.3 s late, the vehicle falls further behind z
        assert error["windy"] != error["ideal"]  # the wind moved the vehicle


def test_e7_measures_the_asr_in_wind_against_the_disturbed_bound(quick):
    result, _ = quick
    (sweep,) = [s for s in result.results["E7"]["sweeps"] if s["kind"] == "asr" and s["wind"]]
    for run in sweep["runs"]:
        metrics = json.loads((result.folder / run["folder"]).read_text())
        assert run["max_error_m"] == metrics["max_tracking_error_m"]
        assert run["bound_m"] == pytest.approx(2 * run["v_max"])  # k = 1
        alpha = metrics["interface"]["alpha"]
        assert run["disturbed_bound_m"] == pytest.approx(run["bound_m"] + 4 * alpha**0.5 * run["d_max"])
    assert "**The bound in wind.**" in result.report.read_text()


def test_the_wind_disturbance_estimate_is_the_drag_at_three_sigma():
    wind = {"drag_coefficient": 0.08, "wind_x": 3.0, "wind_y": 4.0, "wind_z": 0.0, "turb_sigma_x": 0.0,
            "turb_sigma_y": 0.6, "turb_sigma_z": 0.8}
    assert conditions.wind_d_max(1.0, wind) == pytest.approx(0.08 / 4.0 * (5.0 + 3.0 * 1.0 + 1.0) ** 2)


def test_e4_at_the_thesis_alpha_has_that_alpha_s_steady_lag(quick):
    result, _ = quick
    e4 = result.results["E7"]["e4"]
    assert e4["alpha"] == conditions.THESIS_ALPHA
    steady = e4["steady"]
    metrics = json.loads((result.folder / e4["folder"]).read_text())
    assert metrics["interface"]["alpha"] == conditions.THESIS_ALPHA
    assert steady["predicted_lag_m"] == pytest.approx(
        2 * conditions.THESIS_ALPHA * steady["median_speed"] / (1 + conditions.THESIS_ALPHA))


def outcome_at(tmp_path: Path, v_max: float, excursion: float, completed: bool = True) -> experiments.Outcome:
    folder = tmp_path / f"run-{v_max}"
    folder.mkdir()
    (folder / "metrics.json").write_text(json.dumps({"max_excursion_m": excursion}))
    return experiments.Outcome(job(v_max), folder, "goal" if completed else "time_limit", None, None, completed,
                               excursion > 0.0)


@pytest.mark.parametrize(("excursions", "flown", "strict", "tolerant"), [
    ([0.0, 0.01, 0.06], 3, 0.2, 0.3), ([0.0, 0.0, 0.0], 3, 0.4, 0.4), ([0.07], 1, None, None),
    ([0.0, 0.05, 0.0], 3, 0.2, 0.4)])
def test_a_tolerant_sweep_stops_beyond_5_cm_and_gives_both_answers(tmp_path, excursions, flown, strict, tolerant):
    jobs = [job(v) for v in (0.2, 0.3, 0.4)]
    steps = conditions.until_beyond_tolerance(jobs)
    batch, outcomes = next(steps), None
    try:
        while True:
            (current,) = batch
            batch = steps.send([outcome_at(tmp_path, current.v_max, excursions[jobs.index(current)])])
    except StopIteration as stop:
        outcomes = stop.value
    assert len(outcomes) == flown
    assert conditions.highest(outcomes, [o.safe for o in outcomes]) == strict
    assert conditions.highest(outcomes, [conditions.tolerably_safe(o) for o in outcomes]) == tolerant


def test_a_condition_s_scenario_file_carries_its_parameters(tmp_path):
    condition = conditions.PlantCondition("delay 0.2 s, moderate wind", "delay", 0.2, True)
    path = conditions.scenario_file(experiments.COMPARISON, condition, tmp_path)
    assert dict(load(path).plant.parameters) == condition.parameters()
    assert condition.parameters()["command_delay"] == 0.2 and condition.parameters()["wind_x"] == 3.0


def test_a_run_is_known_by_what_its_file_says_not_by_the_file_s_name(tmp_path):
    """E7's ideal, windless comparison file loads to the comparison route: its sweeps at E1's alpha and u_max
    ask for E1's runs (the runner flies them once), the other conditions' and alpha = 1's are runs of their own;
    a file rewritten with other content is another run."""
    fmus = {"quadrotor": Path("q.fmu"), "double_integrator": Path("d.fmu")}
    plan = experiments.Plan(tmp_path, experiments.FULL, fmus)
    e1 = {job.key for study in experiments.e1.studies(plan).values() for job in study.possible}
    first = {name: study.steps.send(None)[0] for name, study in conditions.studies(plan).items()}
    shared = {name for name, job in first.items() if job.key in e1}
    assert shared == {"E7 asr alpha=0.185 u_max=4 ideal, no wind", "E7 pd u_max=4 ideal, no wind"}
    copy = tmp_path / "copy.toml"
    copy.write_text(experiments.COMPARISON.read_text().replace('name = "comparison"', 'name = "another"'))
    job = plan.route_job(copy, 0.9, plan.asr(experiments.COMPARISON), "x")
    assert job.key == plan.route_job(experiments.COMPARISON, 0.9, plan.asr(experiments.COMPARISON), "x").key
    copy.write_text(copy.read_text().replace("v_max = 0.6", "v_max = 0.6\nv_slow = 0.2"))
    assert plan.route_job(copy, 0.9, plan.asr(experiments.COMPARISON), "x").key != job.key


def synthetic_results(asr: float, pd: float, pairs: list[tuple[float, float]]) -> results.Results:
    """The parts of the results the verdicts read: E1's answers and E7's pairs (ASR, PD) (strict); E2 and E3
    without runs, E4 and E5 not flown."""
    entries = tuple(conditions.Pair(0.185, 7.0, f"plant {i}", False, {"asr": False, "pd": False},
                                    conditions.Margin(a, p, a > p), conditions.Margin(a, p, a > p))
                    for i, (a, p) in enumerate(pairs))

    def sweep(v: float) -> E1Sweep:
        return E1Sweep(v, None, None, False, (), thesis_max_safe_v_max=0.0, tolerant_max_safe_v_max=None)

    found = {"E1": E1("route.toml", None, (0.2,), {"asr": sweep(asr), "pd": sweep(pd)}), "E2": E2((), (), ()),
             "E3": E3("e3.toml", False, None, 0.8, ()), "E4": E4("e4.toml", "synthetic"),
             "E5": E5("e5.toml", "synthetic"),
             "E7": conditions.E7(0.05, 0.185, 7.0, (0.185,), (7.0,), (0.2,), (), (), entries,
                         {c: conditions.closest_to_thesis(entries, c) for c in ("strict", "tolerant")}, None, 0.0, 0)}
    return results.Results(True, 1, "inproc", 0.0, experiments.QUICK, {}, 0, {}, (), 0.15, found, ())


@pytest.mark.parametrize(("asr", "pd", "pairs", "ordering", "speeds"), [
    (1.4, 0.9, [], conditions.REPRODUCED, conditions.REPRODUCED),
    (1.5, 0.9, [], conditions.REPRODUCED, conditions.NOT_REPRODUCED),
    (1.1, 1.2, [(1.3, 1.1), (1.0, 1.2)], conditions.UNDER_CONDITIONS, conditions.NOT_REPRODUCED),
    (1.1, 1.2, [(1.4, 0.9)], conditions.UNDER_CONDITIONS, conditions.UNDER_CONDITIONS),
    (1.1, 1.2, [(1.0, 1.2)], conditions.NOT_REPRODUCED, conditions.NOT_REPRODUCED)])
def test_verdicts_follow_the_results(asr, pd, pairs, ordering, speeds):
    found = {claim: verdict for claim, verdict, _ in conditions.verdicts(synthetic_results(asr, pd, pairs))}
    assert found["The ASR interface stays in its cells at higher speeds than PD (section 6.2)"] == ordering
    assert found["ASR safe up to 1.4 m/s, PD up to 0.9 m/s (section 6.2)"] == speeds


def test_a_faulted_run_is_flown_again_and_then_counts(tmp_path):
    """A plant that stopped answering says nothing about safety: the run is retried (time limit 1 ms longer,
    so the scheduler sees a new run), and the sweep goes on from its answer."""
    jobs = [job(v) for v in (0.2, 0.3)]
    steps = conditions.until_beyond_tolerance(jobs)
    (first,) = next(steps)
    lost = experiments.Outcome(first, None, "plant_lost", "no answer for 1 s", None, False, None)
    (again,) = steps.send([lost])
    assert again.v_max == 0.2 and again.duration == pytest.approx(first.duration + conditions.RETRY_STEP_S)
    (second,) = steps.send([outcome_at(tmp_path, 0.2, 0.0)])
    assert second.v_max == 0.3
    current, asked = second, 0
    try:
        while True:  # the 0.3 m/s run keeps failing: RETRIES more times, then the sweep ends there
            (current,) = steps.send([experiments.Outcome(current, None, "plant_lost", "lost", None, False, None)])
            asked += 1
    except StopIteration as stop:
        outcomes = stop.value
    assert asked == conditions.RETRIES
    assert [o.status for o in outcomes] == ["goal", "plant_lost"]


def test_the_progress_total_is_fixed_and_reached_when_sweeps_stop_early():
    """Runs shared by two studies count once; a sweep that stops at its first unsafe speed counts its higher
    speeds as not needed once no open study asks for them; a reserve for studies still to come is drawn
    from as they come, and what is left of it is settled."""
    stream = io.StringIO()
    low, high = [job(v) for v in (0.2, 0.3)], [job(v) for v in (0.7, 0.8, 0.9)]

    def outcome(j, safe):
        return experiments.Outcome(j, None, "goal", None, None, True, not safe)

    e1 = experiments.Study("E1", experiments.all_at_once(low), sequential=False, possible=tuple(low))
    e6 = experiments.Study("E6", experiments.until_unsafe([*low, *high]), sequential=True,
                           possible=(*low, *high))
    tally = experiments.Tally("test", stream)
    for study in (e1, e6):
        tally.expect(study)
        study.advance(None)
    tally.reserve(4)
    tally.start()
    assert (tally.total, tally.done) == (5 + 4, 0)  # E6's low speeds are E1's runs: counted once
    later = [job(v) for v in (1.1, 1.2)]
    tally.expect(experiments.Study("tuned", experiments.all_at_once(later), sequential=False,
                                   possible=tuple(later)))
    assert tally.total == 9  # drawn from the reserve
    for j in low:
        tally.flew(j.key, j.name)
    e1.advance([outcome(j, True) for j in low])
    e6.advance([outcome(low[0], True)])
    e6.advance([outcome(low[1], True)])
    tally.flew(high[0].key, high[0].name)
    assert tally.done == 3 and not e6.finished
    e6.advance([outcome(high[0], False)])  # unsafe at 0.7: 0.8 and 0.9 are not needed
    assert e6.finished and tally.done == 5
    for j in later:
        tally.flew(j.key, j.name)
    assert tally.done == 7
    tally.settle()  # no more studies: the two runs left in the reserve are not needed either
    assert tally.done == tally.total == 9
    tally.close()
    assert "9/9" in stream.getvalue() and "5 flown, 4 not needed" in stream.getvalue()


def test_the_committed_report_is_what_the_code_renders_from_the_committed_results():
    """docs/results/report.md is no hand edit: the records of docs/results/results.json render to it exactly,
    and every figure it shows is committed beside it."""
    docs = Path(__file__).resolve().parent.parent / "docs" / "results"
    loaded = results.load(docs / report.RESULTS)
    text = (docs / report.REPORT).read_text()
    assert results.render(loaded, links=False) == text
    shown = set(re.findall(r"\]\((figures/[^)]+)\)", text))
    assert shown and all((docs / f).is_file() for f in shown)


def test_a_trace_fingerprint_tells_a_change_of_behaviour_from_a_last_bit():
    base = {"t": [3.0, 0.015, 0.015, 0.0, 0.01], "r_x": [3.0, 1.25, 1.25, 0.5, 0.25]}
    last_bit = {**base, "r_x": [3.0, math.nextafter(1.25, 2.0), 1.25, 0.5, 0.25]}
    moved = {**base, "r_x": [3.0, 1.25 + 1e-6, 1.25, 0.5, 0.25]}
    shorter = {**base, "t": [2.0, 0.005, 0.005, 0.0, 0.005]}
    assert same_fingerprint(last_bit, base)
    assert same_fingerprint({**base, "bound": [2.0, math.nan]}, {**base, "bound": [2.0, math.nan]})  # PD's bound
    assert not same_fingerprint(moved, base) and not same_fingerprint(shorter, base)
    assert not same_fingerprint({"t": base["t"]}, base)
