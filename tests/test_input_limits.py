"""No input file can hang the program, exhaust its memory or end in a traceback (issue 14): every bad input of
the issue's table gets exit 2 and one line on stderr, from a live `python -m planner_controller run` held to a
memory and CPU limit of its own (RLIMIT_AS, RLIMIT_CPU), with a generous timeout only as a safety net. Also:
Ctrl-C exits 130 and leaves the run folder marked "interrupted", run folders are private, and a property test
over scenario loading.
"""

from __future__ import annotations

import json
import os
import resource
import signal
import stat
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, seed, settings
from hypothesis import strategies as st

from planner_controller import cli
from planner_controller.bounded import (
    CAPS,
    FIELD_CELLS,
    LOCAL_SECONDS,
    MEMORY,
    PRODUCT_EDGES,
    SPOT_SECONDS,
    CapExceeded,
    run_capped,
)
from planner_controller.exits import ExitStatus
from planner_controller.flight import runtime
from planner_controller.flight.runlog import DIR_MODE, FILE_MODE
from planner_controller.planning.local_spec import LocalSpec
from planner_controller.scenario import MAX_FILE_BYTES, RANGES, Scenario, ScenarioError, load

REPO = Path(__file__).resolve().parent.parent
CHILD_MEMORY = 2 << 30  # bytes of address space for the controller under test (it peaks near 0.4 GB)
CHILD_CPU_S = 120  # s of CPU for it (and for each process it forks, which inherits the limit)
SAFETY_TIMEOUT_S = 300  # s: only for a test that would otherwise hang; never an assertion on speed

ROUTE = """name = "limits"
[environment]
shape = [6, 4, 4]
[route]
cells = [[1, 1, 1], [2, 1, 1], [3, 1, 1]]
"""
EXPONENTIAL_LOCAL = "(e|a)* e " + " ".join(["(e|a)"] * 22)  # "the 23rd last is e": a DFA of 2^23 states


def _limits() -> None:
    resource.setrlimit(resource.RLIMIT_AS, (CHILD_MEMORY, CHILD_MEMORY))
    resource.setrlimit(resource.RLIMIT_CPU, (CHILD_CPU_S, CHILD_CPU_S))


def run_cli(scenario: Path, out: Path, env: dict[str, str] | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "planner_controller", "run", str(scenario), "--out", str(out)],
                          capture_output=True, text=True, preexec_fn=_limits, timeout=SAFETY_TIMEOUT_S,
                          env={**os.environ, **(env or {})}, cwd=REPO)


def requests_mission(n: int) -> str:
    """A mission over n global requests: visit them all infinitely often, each followed by the next."""
    names = [f"r{i}" for i in range(n)]
    cells = ", ".join(f"{name} = [[{1 + i % 6}, {1 + i // 6}, 1]]" for i, name in enumerate(names))
    formula = " & ".join([f"GF {p}" for p in names] + [f"G({p} -> X {q})" for p, q in
                                                       zip(names, names[1:] + names[:1], strict=True)])
    return (f'name = "many"\n[environment]\nshape = [8, 6, 3]\n[requests]\nglobal = {{ {cells} }}\n'
            f'[mission]\nformula = "{formula}"\n[vehicle]\nstart = [0, 0, 0]\n')


def local_mission(expression: str) -> str:
    return ('name = "local"\n[environment]\nshape = [6, 6, 3]\n[requests]\nglobal = { p = [[1, 1, 1]] }\n'
            '[[requests.local]]\nname = "e"\ncell = [3, 3, 1]\n[[requests.local]]\nname = "a"\ncell = [4, 4, 1]\n'
            f'[mission]\nformula = "GF p"\nlocal = "{expression}"\n[vehicle]\nstart = [0, 0, 0]\n')


def _nested(depth: int) -> str:
    return ROUTE + "[vehicle]\nstart = " + "[" * depth + "]" * depth + "\n"


def _file(tmp: Path, text: str) -> Path:
    path = tmp / "scenario.toml"
    path.write_text(text)
    return path


def _fifo(tmp: Path, _: str) -> Path:
    path = tmp / "scenario.toml"
    os.mkfifo(path)
    return path


def _dev_zero(tmp: Path, _: str) -> Path:
    path = tmp / "scenario.toml"
    path.symlink_to("/dev/zero")
    return path


# (case, how to make the file, its text, the field the line names, a fragment of what it says, extra env):
# the table and two more that hang or crash without a cap, each run as a live command
BAD_INPUTS = [
    ("PD gains 1e308", _file, ROUTE + '[controller]\nkind = "pd"\nkp_xy = 1e308\nkd_xy = 1e308\n',
     "controller.kp_xy", "expected a gain in [0.001, 10000] 1/s^2, found number 1e+308", {}),
    ("an array nested 100,000 deep", _file, _nested(100_000), "(syntax)", "nested", {}),
    ("a formula over 12 requests", _file, requests_mission(13), "mission.formula", "PLANNER_SPOT_TIMEOUT_S",
     {SPOT_SECONDS.variable: "2"}),
    ("the local expression x22", _file, local_mission(EXPONENTIAL_LOCAL), "mission.local",
     "PLANNER_LOCAL_TIMEOUT_S", {LOCAL_SECONDS.variable: "2"}),
    ("a formula 50,000 X deep (Spot's printer crashes on it)", _file,
     requests_mission(2).replace('formula = "', 'formula = "' + "X " * 50_000), "mission.formula",
     "characters, expected at most 4096", {}),
    ("a local expression of 4,000 stars", _file, local_mission("e" + "*" * 4000), "mission.local",
     "PLANNER_LOCAL_TIMEOUT_S", {LOCAL_SECONDS.variable: "2"}),
    ("a FIFO as the scenario", _fifo, "", "(file)", "a FIFO", {}),
    ("a symlink to /dev/zero", _dev_zero, "", "(file)", "a character device (/dev/zero)", {}),
    ("alpha 1e308", _file, ROUTE + "[controller]\nalpha = 1e308\n", "controller.alpha",
     "expected a number in [0.001, 1000]", {}),
    ("v_max 10000", _file, ROUTE + "[vehicle]\nv_max = 10000.0\n", "vehicle.v_max",
     "expected a speed in [0.001, 50] m/s, found number 10000.0", {}),
    ("k 1e-300", _file, ROUTE + "[controller]\nk = 1e-300\n", "controller.k",
     "expected a time scale in [0.01, 100] 1/s, found number 1e-300", {}),
]


@pytest.mark.parametrize(("make", "text", "field", "fragment", "env"), [p[1:] for p in BAD_INPUTS],
                         ids=[p[0] for p in BAD_INPUTS])
def test_a_bad_input_is_exit_2_and_one_line_within_the_childs_own_limits(tmp_path, make, text, field, fragment,
                                                                           env):
    (tmp_path / "in").mkdir()
    path = make(tmp_path / "in", text)
    proc = run_cli(path, tmp_path / "runs", env)
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1, proc.stderr[-2000:]
    assert lines[0].startswith(f"{path}: {field}: "), lines[0]
    assert fragment in lines[0], lines[0]
    assert not (tmp_path / "runs").exists()  # refused before any run folder was made


# more of the same kind, checked in this process (they cannot hang it)
MORE_BAD_INPUTS = [
    ("a gain that is NaN", _file, ROUTE + '[controller]\nkind = "pd"\nkd_z = nan\n', "controller.kd_z",
     "found number nan", {}),
    ("a duration that overflows to inf", _file, ROUTE + "[run]\nduration = 1e999\n", "run.duration",
     "found number inf", {}),
    ("a file over the size cap", _file, ROUTE + "#" * MAX_FILE_BYTES + "\n", "(file)",
     f"more than {MAX_FILE_BYTES} bytes", {}),
    ("a local expression over the length cap", _file, local_mission("(" * 2500 + "e" + ")" * 2500),
     "mission.local", "5001 characters, expected at most 4096", {}),
    ("a product over its edge cap", _file, requests_mission(2), "mission.formula",
     "the product automaton ((global request cells + 1)^2 x Büchi states) went past its cap of 10 edges (3^2 x ",
     {PRODUCT_EDGES.variable: "10"}),
    ("a grid too large for its distance fields", _file,
     requests_mission(2).replace("shape = [8, 6, 3]", "shape = [50, 50, 40]"), "mission.formula",
     "distance fields ((global request cells + 1) x grid cells) went past its cap of 100000 cells "
     "(3 x 100000 = 300000 cells)", {FIELD_CELLS.variable: "1e5"}),
    ("a directory as the scenario", lambda tmp, _: tmp, "", "(file)", "a directory", {}),
    ("a cap variable that is no number", _file, requests_mission(2), "mission.formula",
     "PLANNER_SPOT_TIMEOUT_S: expected a number > 0 (s), found 'soon'", {SPOT_SECONDS.variable: "soon"}),
]


@pytest.mark.parametrize(("make", "text", "field", "fragment", "env"), [p[1:] for p in MORE_BAD_INPUTS],
                         ids=[p[0] for p in MORE_BAD_INPUTS])
def test_more_bad_inputs_are_one_line_scenario_errors(tmp_path, monkeypatch, make, text, field, fragment, env):
    for name, value in env.items():
        monkeypatch.setenv(name, value)
    path = make(tmp_path, text)
    with pytest.raises(ScenarioError) as caught:
        load(path).compile_mission()  # a mission's meaning is checked there, once, before a run flies
    message = str(caught.value)
    assert message.startswith(f"{path}: {field}: ") and fragment in message and "\n" not in message, message


def test_the_memory_cap_stops_the_exponential_local_automaton(tmp_path):
    """With time to spare, the memory cap of the construction's child is what stops it."""
    path = _file(tmp_path, local_mission(EXPONENTIAL_LOCAL))
    proc = run_cli(path, tmp_path / "runs", {MEMORY.variable: "200", LOCAL_SECONDS.variable: "100"})
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1, proc.stderr[-2000:]
    assert f"{path}: mission.local: " in lines[0] and MEMORY.variable in lines[0], lines[0]


def test_every_cap_has_a_default_and_is_raised_by_its_variable(monkeypatch):
    for cap in CAPS:
        assert cap.value() == cap.default > 0
        monkeypatch.setenv(cap.variable, str(cap.default * 2))
        assert cap.value() == cap.default * 2
    monkeypatch.setenv(LOCAL_SECONDS.variable, "60")
    spec = LocalSpec.compile("(e|a)* e (e|a) (e|a)", ["e", "a"])  # a DFA of 8 states: within every cap
    assert spec.enabled() == {"e", "a"}


def test_the_limits_command_prints_every_range_and_every_cap_in_force(monkeypatch, capsys):
    monkeypatch.setenv(SPOT_SECONDS.variable, "45")
    assert cli.main(["limits"]) == 0
    out = capsys.readouterr().out
    for key, limits in RANGES.items():
        assert f"{key} " in out and limits.expected() in out, key
    for cap in CAPS:
        assert f"{cap.variable}={45 if cap is SPOT_SECONDS else int(cap.default)} " in out, cap.variable
    monkeypatch.setenv(SPOT_SECONDS.variable, "-1")
    assert cli.main(["limits"]) == 2
    assert capsys.readouterr().err.strip() == ("environment variable PLANNER_SPOT_TIMEOUT_S: expected a number > 0 "
                                               "(s), found '-1'")


def test_run_capped_hands_back_the_result_or_the_exception_of_the_child():
    assert run_capped(lambda: {"answer": [42]}, SPOT_SECONDS) == {"answer": [42]}
    with pytest.raises(ZeroDivisionError):
        run_capped(lambda: 1 / 0, SPOT_SECONDS)
    with pytest.raises(CapExceeded, match="PLANNER_SPEC_MEMORY_MB") as caught:
        run_capped(lambda: bytearray(1 << 40), LOCAL_SECONDS)  # 1 TiB: past any memory cap
    assert caught.value.subject == "local"


def _ended(pid: int) -> bool:
    """Whether a process is gone or a zombie (an orphan's new parent may not reap it at once)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] == "Z"
    except OSError:
        return True


def test_a_capped_child_ends_by_its_own_alarm_when_its_parent_is_killed(tmp_path):
    code = ("import time; from planner_controller.bounded import SPOT_SECONDS, run_capped; "
            "run_capped(lambda: time.sleep(3600), SPOT_SECONDS)")
    parent = subprocess.Popen([sys.executable, "-c", code], preexec_fn=_limits, cwd=REPO,
                              env={**os.environ, SPOT_SECONDS.variable: "2"})
    children = Path(f"/proc/{parent.pid}/task/{parent.pid}/children")
    try:
        deadline = time.monotonic() + SAFETY_TIMEOUT_S
        while time.monotonic() < deadline and not children.read_text().split():  # wait for the fork
            time.sleep(0.01)  # polling a condition (the child process), not a stand-in for synchronisation
        child = int(children.read_text().split()[0])
    finally:
        parent.kill()  # SIGKILL: the parent cannot end its child now
        parent.wait()
    while time.monotonic() < deadline and not _ended(child):  # the child's alarm (cap + 1 s) ends it
        time.sleep(0.01)  # polling a condition (the orphan's state), not a stand-in for synchronisation
    assert _ended(child)


def test_every_range_admits_the_thesis_values_and_refuses_its_own_edges(tmp_path):
    thesis = {"vehicle.v_max": 1.4, "controller.alpha": 1.0, "controller.k": 1.0, "controller.kp_xy": 1.061,
              "controller.kd_z": 1.061, "controller.u_max": 4.0, "run.dt": 0.005, "environment.cell_size": 1.0}
    for key, value in thesis.items():
        limits = RANGES[key]
        assert limits.lo <= value <= limits.hi, key
        section, name = key.split(".")
        for bad in (limits.lo / 2 if limits.lo > 0 else -1.0, limits.hi * 2):
            line = f"{name} = {bad!r}\n"
            path = _file(tmp_path, ROUTE.replace("shape = [6, 4, 4]\n", f"shape = [6, 4, 4]\n{line}")
                         if section == "environment" else f"{ROUTE}[{section}]\n{line}")
            with pytest.raises(ScenarioError, match=rf"{key}: expected .* in \[") as caught:
                load(path)
            assert limits.expected() in str(caught.value)


# ---- Ctrl-C and run-folder modes ---------------------------------------------------------------------


def test_ctrl_c_exits_130_and_keeps_the_run_folder_marked_interrupted(tmp_path):
    """SIGINT to the whole process group, as a terminal's Ctrl-C sends it, once the run is really flying."""
    out = tmp_path / "runs"
    controller = subprocess.Popen(
        [sys.executable, "-m", "planner_controller", "run", str(REPO / "scenarios/routes/05_rising_spiral.toml"),
         "--mode", "realtime", "--out", str(out)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True, preexec_fn=_limits)
    try:
        deadline = time.monotonic() + SAFETY_TIMEOUT_S
        while time.monotonic() < deadline:  # wait for the event: the first flushed block of trace rows
            traces = list(out.glob("*/trace.journal.arrows"))
            if traces and traces[0].stat().st_size > 4096:
                break
            assert controller.poll() is None, controller.communicate()
            time.sleep(0.01)  # polling a condition (the file), not a stand-in for synchronisation
        os.killpg(controller.pid, signal.SIGINT)
        _, stderr = controller.communicate(timeout=SAFETY_TIMEOUT_S)
    finally:
        if controller.poll() is None:
            os.killpg(controller.pid, signal.SIGKILL)
            controller.communicate()
    assert controller.returncode == 130, stderr
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and "interrupted" in lines[0], stderr
    folder = traces[0].parent
    metrics = json.loads((folder / "metrics.json").read_text())
    assert metrics["status"] == "interrupted" and metrics["completed"] is False
    assert metrics["ticks"] > 0
    events = [json.loads(line) for line in (folder / "events.jsonl").read_text().splitlines()]
    assert events[-1] == {"t": events[-1]["t"], "event": "stop", "status": "interrupted"}


def test_ctrl_c_during_a_translation_exits_130_and_ends_the_translating_child(tmp_path):
    """SIGINT to the controller alone, while its forked child is in Spot's translation: it must end the child."""
    path = _file(tmp_path, requests_mission(13))
    controller = subprocess.Popen(
        [sys.executable, "-m", "planner_controller", "run", str(path), "--out", str(tmp_path / "runs")],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, preexec_fn=_limits,
        env={**os.environ, SPOT_SECONDS.variable: str(SAFETY_TIMEOUT_S)})
    children = Path(f"/proc/{controller.pid}/task/{controller.pid}/children")

    def forked() -> list[int]:  # the translating child: the controller's other child is its spare plant
        pids = [int(pid) for pid in children.read_text().split()]
        return [pid for pid in pids if b"plant_fmu" not in Path(f"/proc/{pid}/cmdline").read_bytes()]

    try:
        deadline = time.monotonic() + SAFETY_TIMEOUT_S
        while time.monotonic() < deadline and not forked():  # wait for the fork
            assert controller.poll() is None, controller.communicate()
            time.sleep(0.01)  # polling a condition (the child process), not a stand-in for synchronisation
        (child,) = forked()
        spares = [int(pid) for pid in children.read_text().split() if int(pid) != child]
        os.kill(controller.pid, signal.SIGINT)
        _, stderr = controller.communicate(timeout=SAFETY_TIMEOUT_S)
    finally:
        if controller.poll() is None:
            controller.kill()
            controller.communicate()
    assert controller.returncode == 130, stderr
    assert stderr.strip().splitlines() == ["planner_controller: interrupted by the user"]
    assert not Path(f"/proc/{child}").exists()  # killed and reaped by the controller before it exited
    assert not any(Path(f"/proc/{pid}").exists() for pid in spares)  # its spare plant too
    assert not (tmp_path / "runs").exists()


def test_a_run_folder_is_0700_and_its_files_0600(di_plant, tmp_path):
    scenario = load(REPO / "scenarios" / "routes" / "01_straight.toml")
    old = os.umask(0o022)  # the usual umask, which would leave new files world-readable
    try:
        result = runtime.run_route(scenario, tmp_path, plant=di_plant)
    finally:
        os.umask(old)
    assert result.status is ExitStatus.GOAL
    assert stat.S_IMODE(result.folder.stat().st_mode) == DIR_MODE == 0o700
    files = sorted(result.folder.iterdir())
    names = {f.name for f in files}
    assert {"scenario.toml", "trace.parquet", "events.jsonl", "messages.msgpack.zst", "session.json", "metrics.json",
            "trajectory_3d.png", "tracking_error.png"} <= names
    for f in files:
        assert stat.S_IMODE(f.stat().st_mode) == FILE_MODE == 0o600, f.name


# ---- property test: any input is a Scenario or a one-line ScenarioError ------------------------------------

SHIPPED = sorted(REPO.glob("scenarios/**/*.toml"))
SCALARS = st.one_of(
    st.integers(min_value=-(2**70), max_value=2**70).map(str),
    st.floats(allow_nan=True, allow_infinity=True).map(lambda x: {"nan": "nan", "inf": "inf", "-inf": "-inf"}
                                                       .get(repr(x), repr(x))),
    st.booleans().map(lambda b: str(b).lower()),
    st.text(max_size=12).map(json.dumps),
    st.sampled_from(["1e308", "-1e308", "1e-300", "1979-05-27", "12:00:00", "[3, 1, 2]", "[]", "{}"]),
)
VALUES = st.recursive(SCALARS, lambda inner: st.one_of(
    st.lists(inner, max_size=4).map(lambda xs: "[" + ", ".join(xs) + "]"),
    st.dictionaries(st.sampled_from(["lo", "hi", "a", "name", "cell", "x"]), inner, max_size=3)
    .map(lambda d: "{" + ", ".join(f"{k} = {v}" for k, v in d.items()) + "}")), max_leaves=8)


@st.composite
def scenario_texts(draw) -> str:
    """A shipped scenario with some value lines replaced, lines dropped or bytes spliced in."""
    lines = draw(st.sampled_from(SHIPPED)).read_text().splitlines()
    for _ in range(draw(st.integers(1, 4))):
        i = draw(st.integers(0, len(lines) - 1))
        action = draw(st.sampled_from(["value", "drop", "junk"]))
        if action == "value" and " = " in lines[i]:
            lines[i] = f"{lines[i].split(' = ')[0]} = {draw(VALUES)}"
        elif action == "drop":
            del lines[i]
        else:
            lines.insert(i, draw(st.text(max_size=30)))
        if not lines:
            break
    return "\n".join(lines) + "\n"


@seed(14)
@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(text=st.one_of(scenario_texts(), st.text(max_size=200)))
def test_any_input_loads_or_is_a_one_line_scenario_error(text):
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "fuzz.toml"
        path.write_text(text, errors="surrogatepass")  # a lone surrogate: bytes that are no UTF-8
        try:
            assert isinstance(load(path), Scenario)
        except ScenarioError as exc:
            message = str(exc)
            assert message.startswith(f"{path}: ") and "\n" not in message and "\r" not in message, message
