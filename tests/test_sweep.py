"""The sweep command: its settings, the grid through the scenario reader, and sweeps on a real Dask cluster
(a scheduler and workers started here as processes on 127.0.0.1) checked against a plain serial loop of
runs; a worker killed mid-sweep; an interrupted sweep completed by a rerun."""

from __future__ import annotations

import itertools
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pyarrow.parquet as pq
import pytest
from distributed import Client
from hypothesis import given, settings
from hypothesis import strategies as st

from planner_controller import cli
from planner_controller.flight import runtime
from planner_controller.scenario import from_data, load
from planner_controller.studies import sweep
from tests.flights import trace_sha256

REPO = Path(__file__).resolve().parent.parent
BIN = Path(sys.executable).parent  # the venv's executables: dask, python
CLOCK = ("wall", "compute", "lateness", "latency", "link")  # the machine's numbers (timing, link counters)
SPEEDS = (0.6, 0.8, 1.0, 1.2)  # m/s
KINDS = ("asr", "pd")
READY_TIMEOUT_S = 60.0  # s for the cluster to come up (a loaded 2-core machine)
POLL_S = 0.05  # s between looks at a folder or a scheduler while waiting for it to change

HOP = """\
name = "hop"
[environment]
shape = [4, 3, 2]
[route]
cells = [[0, 0, 0], [1, 0, 0], [1, 1, 0]]
[vehicle]
v_max = {v_max}
[controller]
kind = "{kind}"
[plant]
fmu = "{fmu}"
[run]
duration = 15.0
hold = 0.5
"""


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def hop(folder: Path, fmu: Path, v_max: float = 0.6, kind: str = "asr") -> Path:
    path = folder / f"hop-{kind}-{v_max}.toml"
    path.write_text(HOP.format(v_max=v_max, kind=kind, fmu=fmu))
    return path


def fingerprint(metrics: dict, folder: Path) -> dict:
    """What a deterministic lockstep run must reproduce: its metrics but the wall clock's and its name, and
    the sha256 of its trace."""
    kept = {k: v for k, v in metrics.items() if k != "scenario" and not any(c in k for c in CLOCK)}
    return {**kept, "trace": trace_sha256(folder)}


@pytest.fixture(scope="module")
def serial(tmp_path_factory, double_integrator_fmu, di_plant):
    """The oracle: every (v_max, kind) of the grid written as its own scenario file and flown one after the
    other by `runtime.run_route`, without the sweep's grid, engine or records."""
    root = tmp_path_factory.mktemp("serial")
    found = {}
    for v, kind in itertools.product(SPEEDS, KINDS):
        result = runtime.run_route(load(hop(root, double_integrator_fmu, v, kind)), root / "runs",
                                   mode="lockstep", plant=di_plant, figures=False)
        found[(v, kind)] = fingerprint(result.metrics, result.folder)
    return found


def sweep_args(base: Path, out: Path, *extra: str) -> list[str]:
    return ["sweep", str(base), "--set", f"vehicle.v_max={SPEEDS[0]}:{SPEEDS[-1]}:0.2", "--set",
            "controller.kind=" + ",".join(KINDS), "--out", str(out), *extra]


def table(out: Path) -> list[dict]:
    rows = pq.read_table(out / "results.parquet").to_pylist()
    with_csv = (out / "results.csv").read_text().splitlines()
    assert len(with_csv) == len(rows) + 1
    return rows


def check_against_serial(rows: list[dict], serial: dict) -> None:
    """One row per grid point, none twice, each reproducing the serial run of its overrides."""
    assert sorted((r["vehicle.v_max"], r["controller.kind"]) for r in rows) == sorted(serial)
    for row in rows:
        folder = Path(row["run_folder"])
        metrics = json.loads((folder / "metrics.json").read_text())
        assert fingerprint(metrics, folder) == serial[(row["vehicle.v_max"], row["controller.kind"])]
        assert row["max_tracking_error_m"] == metrics["max_tracking_error_m"]
        assert row["fmu.model_name"] == "double_integrator"  # nested metrics flattened with dots


# ---- a cluster of processes ---------------------------------------------------------------------------------


class Cluster:
    """`dask scheduler` and `dask worker`s as processes on 127.0.0.1, each in its own process group (so a
    worker and the plant processes it started are killed together), stopped by `close`."""

    def __init__(self, folder: Path):
        self.folder = folder
        self.address = f"tcp://127.0.0.1:{free_port()}"
        self.procs: dict[str, subprocess.Popen] = {}
        port = self.address.rsplit(":", 1)[1]
        self._start("scheduler", ["scheduler", "--host", "127.0.0.1", "--port", port, "--no-dashboard",
                                    "--dashboard-address", "127.0.0.1:0"])

    def _start(self, name: str, args: list[str]) -> None:
        log = open(self.folder / f"{name}.log", "w")  # noqa: SIM115 (closed with the process)
        self.procs[name] = subprocess.Popen([str(BIN / "dask"), *args], stdout=log, stderr=subprocess.STDOUT,
                                            cwd=REPO, start_new_session=True)
        log.close()

    def add_worker(self, name: str) -> None:
        self._start(name, ["worker", self.address, "--name", name, "--nthreads", "1", "--no-nanny",
                           "--host", "127.0.0.1", "--no-dashboard", "--dashboard-address", "127.0.0.1:0"])

    def wait_for(self, workers: int) -> None:
        """Poll the scheduler's client until it has `workers` workers."""
        deadline = time.monotonic() + READY_TIMEOUT_S
        while True:
            try:
                with Client(self.address, timeout=5) as client:
                    client.wait_for_workers(workers, timeout=max(1.0, deadline - time.monotonic()))
                    return
            except OSError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(POLL_S)

    def kill(self, name: str) -> None:
        proc = self.procs.pop(name)
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()

    def close(self) -> None:
        for name in reversed(list(self.procs)):
            proc = self.procs.pop(name)
            with_group = proc.pid
            try:
                os.killpg(with_group, signal.SIGTERM)
                proc.wait(10)
            except subprocess.TimeoutExpired:
                os.killpg(with_group, signal.SIGKILL)
                proc.wait()
            except ProcessLookupError:
                proc.wait()


@pytest.fixture
def cluster(tmp_path):
    c = Cluster(tmp_path)
    try:
        c.add_worker("a")
        c.add_worker("b")
        c.wait_for(2)
        yield c
    finally:
        c.close()


def test_a_sweep_on_a_cluster_of_two_workers_gives_the_serial_runs(tmp_path, cluster, serial,
                                                                   double_integrator_fmu, capsys):
    base = hop(tmp_path, double_integrator_fmu)
    out = tmp_path / "sweep"
    assert cli.main(sweep_args(base, out, "--scheduler", cluster.address)) == 0
    rows = table(out)
    assert len(rows) == 8
    check_against_serial(rows, serial)
    assert [r["run"] for r in rows] == list(range(8))  # grid order: the first setting varies slowest
    assert len(list((out / "parts").glob("*.json"))) == 8
    assert (out / "summary.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "8 flown now, 0 done before" in capsys.readouterr().out
    assert cli.main(sweep_args(base, out, "--scheduler", cluster.address)) == 0  # done: nothing flies again
    assert "0 flown now, 8 done before" in capsys.readouterr().out
    assert table(out) == rows


def test_a_worker_killed_mid_sweep_loses_no_run_and_flies_none_twice(tmp_path, cluster, serial,
                                                                     double_integrator_fmu):
    base = hop(tmp_path, double_integrator_fmu)
    out = tmp_path / "sweep"
    command = [str(BIN / "python"), "-m", "planner_controller", *sweep_args(base, out, "--scheduler",
                                                                           cluster.address)]
    with open(tmp_path / "sweep.log", "w") as log:
        proc = subprocess.Popen(command, cwd=REPO, stdout=log, stderr=subprocess.STDOUT)
    try:
        with Client(cluster.address, timeout=10) as client:
            victim = next(a for a, w in client.scheduler_info(n_workers=-1)["workers"].items() if w["name"] == "a")
            while not client.processing(workers=[victim])[victim]:  # a run of the sweep is on worker a
                assert proc.poll() is None, (tmp_path / "sweep.log").read_text()
                time.sleep(POLL_S)
            cluster.kill("a")
        assert proc.wait(READY_TIMEOUT_S * 2) == 0, (tmp_path / "sweep.log").read_text()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    rows = table(out)
    assert len(rows) == 8 and len({r["key"] for r in rows}) == 8
    check_against_serial(rows, serial)


def test_an_interrupted_sweep_rerun_flies_only_the_missing_runs(tmp_path, serial, double_integrator_fmu, capsys):
    base = hop(tmp_path, double_integrator_fmu)
    out = tmp_path / "sweep"
    command = [str(BIN / "python"), "-m", "planner_controller", *sweep_args(base, out, "--workers", "2")]
    # its own process group, as a terminal's foreground job: Ctrl-C reaches the sweep and its workers
    with open(tmp_path / "sweep.log", "w") as log:
        proc = subprocess.Popen(command, cwd=REPO, stdout=log, stderr=subprocess.PIPE, text=True,
                                start_new_session=True)
    try:
        while len(list((out / "parts").glob("*.json"))) < 2:
            assert proc.poll() is None, "the sweep ended before it was interrupted"
            time.sleep(POLL_S)
        os.killpg(proc.pid, signal.SIGINT)
        _, err = proc.communicate(timeout=READY_TIMEOUT_S)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    if proc.returncode == 0:
        pytest.skip("the sweep finished before the interrupt reached it")
    assert proc.returncode == sweep.EXIT_INTERRUPTED
    assert err.strip().splitlines()[-1].startswith("sweep: interrupted")
    before = {p.stem: record for p in (out / "parts").glob("*.json")
              if (record := json.loads(p.read_text()))["status"] not in sweep.RETRY}
    assert 2 <= len(before) < 8
    assert cli.main(sweep_args(base, out, "--workers", "2")) == 0
    assert f"{8 - len(before)} flown now, {len(before)} done before" in capsys.readouterr().out
    rows = table(out)
    check_against_serial(rows, serial)
    for key, record in before.items():  # the runs flown before the interrupt were kept, not flown again
        assert next(r for r in rows if r["key"] == key)["run_folder"] == record["folder"]


# ---- the settings and the grid ----------------------------------------------------------------------------


@pytest.mark.parametrize(("text", "key", "values"), [
    ("vehicle.v_max=0.2:3.0:0.1", "vehicle.v_max", tuple(round(0.1 * n, 1) for n in range(2, 31))),
    ("vehicle.v_max=0.4:1.6:0.2", "vehicle.v_max", (0.4, 0.6, 0.8, 1.0, 1.2, 1.4, 1.6)),
    ("run.duration=10:30:10", "run.duration", (10, 20, 30)),
    ("vehicle.v_max=0.5:0.5:0.1", "vehicle.v_max", (0.5,)),
    ("controller.kind=asr,pd", "controller.kind", ("asr", "pd")),
    ("controller.k=1,2.5", "controller.k", (1, 2.5)),
    ("vehicle.start=[1, 2, 0],[0,0,0]", "vehicle.start", ([1, 2, 0], [0, 0, 0])),
    ('name="a,b",c', "name", ("a,b", "c")),
    ("planner.fine_resolution=true,false", "planner.fine_resolution", (True, False)),
    ("requests.local[0].priority=1,2", "requests.local[0].priority", (1, 2)),
])
def test_settings_are_ranges_lists_and_toml_values(text, key, values):
    setting = sweep.parse_setting(text)
    assert (setting.key, setting.values) == (key, values)


def test_a_path_setting_is_taken_from_the_working_directory(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    setting = sweep.parse_setting("plant.fmu=a.fmu,sub/b.fmu")
    assert setting.values == (str(tmp_path / "a.fmu"), str(tmp_path / "sub" / "b.fmu"))


@settings(max_examples=200, deadline=None)
@given(start=st.integers(-3000, 3000), step=st.integers(1, 500), count=st.integers(1, 60),
       extra=st.integers(0, 99), digits=st.integers(0, 3))
def test_a_range_is_each_value_computed_from_its_index(start, step, count, extra, digits):
    """a + n step for every n whose value does not pass b, rounded to the decimals written: the oracle is
    exact decimal arithmetic on the scaled integers, and b anywhere below the next step."""
    scale = 10**digits
    a, dv = start / scale, step / scale
    b = (start + (count - 1) * step + extra * step // 100) / scale
    text = f"{a:.{digits}f}:{b:.{digits}f}:{dv:.{digits}f}"
    values = sweep.parse_setting(f"run.duration={text}").values
    assert list(values) == [(start + n * step) / scale for n in range(count)]


def test_a_grid_is_the_product_of_its_settings_each_read_as_a_file(tmp_path, double_integrator_fmu):
    base = hop(tmp_path, double_integrator_fmu)
    settings_ = [sweep.parse_setting("vehicle.v_max=0.6,0.8,1.0"), sweep.parse_setting("controller.kind=asr,pd")]
    points = sweep.grid(base, settings_)
    assert [dict(p.overrides) for p in points] == [
        {"vehicle.v_max": v, "controller.kind": k} for v in (0.6, 0.8, 1.0) for k in ("asr", "pd")]
    assert len({p.key for p in points}) == 6
    for p in points:  # each point is the file with its overrides: the same as a file that says so
        (tmp_path / "same.toml").write_text(HOP.format(v_max=dict(p.overrides)["vehicle.v_max"],
                                                       kind=dict(p.overrides)["controller.kind"],
                                                       fmu=double_integrator_fmu))
        s = load(tmp_path / "same.toml")
        mine = from_data(base, p.text, p.data)
        assert (mine.vehicle, mine.controller, mine.route, mine.run) == (s.vehicle, s.controller, s.route, s.run)
        assert "# sweep: this run overrides the file above with" in p.text
    again = sweep.grid(base, settings_)
    assert [p.key for p in again] == [p.key for p in points]  # the key is what the run is, not when it was made


def test_the_run_key_follows_the_content_of_the_fmu(tmp_path, double_integrator_fmu):
    copy = tmp_path / "copy.fmu"
    copy.write_bytes(double_integrator_fmu.read_bytes())
    setting = [sweep.parse_setting(f"plant.fmu={copy}")]
    first = sweep.grid(hop(tmp_path, double_integrator_fmu), setting)[0].key
    copy.write_bytes(double_integrator_fmu.read_bytes() + b"\0")
    assert sweep.grid(hop(tmp_path, double_integrator_fmu), setting)[0].key != first


@pytest.mark.parametrize(("setting", "expected"), [
    pytest.param("vehicle.v_max=0.5,-1", "vehicle.v_max: expected a speed in ", id="a bad value"),
    pytest.param("vehicle.top_speed=1", "vehicle.top_speed: expected one of the keys", id="an unknown key"),
    pytest.param("controller.kind=asr,lqr", "controller.kind: expected", id="an unknown controller"),
    pytest.param("vehicle.v_max", "expected KEY=VALUES", id="no values"),
    pytest.param("vehicle..v_max=1", "expected a dotted scenario key", id="a bad key"),
    pytest.param("vehicle.v_max=1,,2", "found an empty one", id="an empty value"),
    pytest.param("vehicle.v_max=1:0.5:0.1", "expected a range a:b:step", id="a range going down"),
    pytest.param("vehicle.v_max=0.1:1:0", "expected a range a:b:step", id="a step of zero"),
    pytest.param("vehicle.v_max=0:1:1e-9", "expected at most", id="a range too long"),
    pytest.param("vehicle.v_max=0:1e300:1e-300", "expected at most", id="a range beyond floats"),
    pytest.param("run.mode=realtime", "expected lockstep", id="realtime"),
    pytest.param("vehicle.start=" + "[" * 5000, "nested deeper", id="nested too deep"),
    pytest.param("route.cells[5]=[0, 0, 0]", "expected an array with an item 5", id="past an array's end"),
    pytest.param("vehicle.v_max.x=1", "expected a table above 'x'", id="below a number"),
    pytest.param("plant.fmu=missing.fmu", "plant.fmu: expected", id="a missing FMU"),
])
def test_a_bad_override_is_one_line_and_exit_code_2_before_anything_flies(tmp_path, double_integrator_fmu,
                                                                          capsys, setting, expected):
    base = hop(tmp_path, double_integrator_fmu)
    out = tmp_path / "sweep"
    assert cli.main(["sweep", str(base), "--set", "controller.k=1,2", "--set", setting,
                     "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and expected in err[0], err
    assert not out.exists()


@pytest.mark.parametrize(("args", "expected"), [
    pytest.param([], "--set: expected at least one", id="no settings"),
    pytest.param(["--set", "vehicle.v_max=1", "--set", "vehicle.v_max=2"], "expected each key once", id="twice"),
    pytest.param(["--set", "vehicle.v_max=1", "--until-unsafe", "controller.k"], "--until-unsafe: expected one of",
                 id="until an unswept key"),
    pytest.param(["--set", "run.duration=1:9000:1", "--set", "controller.k=1,2"], "expected a grid of at most",
                 id="a grid too large"),
    pytest.param(["--set", "vehicle.v_max=1", "--workers", "0"], "--workers: expected an integer in [1, 256]",
                 id="no workers"),
    pytest.param(["--set", "vehicle.v_max=1", "--workers", "100000"], "--workers: expected an integer in [1, 256]",
                 id="too many workers"),
    pytest.param(["--set", "vehicle.v_max=1", "--scheduler", f"tcp://127.0.0.1:{free_port()}"],
                 "--scheduler: expected a reachable Dask scheduler", id="no scheduler there"),
])
def test_bad_options_are_one_line_and_exit_code_2(tmp_path, double_integrator_fmu, capsys, args, expected):
    assert cli.main(["sweep", str(hop(tmp_path, double_integrator_fmu)), "--out", str(tmp_path / "s"), *args]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and expected in err[0], err


def test_until_unsafe_keeps_each_series_up_to_its_first_unsafe_run(tmp_path, quadrotor_fmu):
    """The section 6.2 route on the quadrotor: since z waits in its cell for the vehicle (controller.py), the
    ASR with k = 1 and with k = 3 first leaves its cells at 2.1 m/s. Each series of speeds ends at its first
    unsafe run (2.7 m/s is not flown), every run below it was safe, and a series without one is complete."""
    out = tmp_path / "sweep"
    speeds = (0.9, 1.5, 2.1, 2.7)
    assert cli.main(["sweep", str(REPO / "scenarios" / "routes" / "comparison.toml"), "--set",
                     "vehicle.v_max=" + ",".join(map(str, speeds)), "--set", "controller.k=1,3",
                     "--until-unsafe", "vehicle.v_max", "--workers", "1", "--out", str(out)]) == 0
    rows = table(out)
    for k in (1, 3):
        series = [r for r in rows if r["controller.k"] == k]
        safe = [sweep.safe({"metrics": r}) for r in series]
        assert [r["vehicle.v_max"] for r in series] == list(speeds[:len(series)])
        assert all(safe[:-1]) and (not safe[-1] or len(series) == len(speeds)), (k, safe)
    for k in (1, 3):
        assert [r["vehicle.v_max"] for r in rows if r["controller.k"] == k] == [0.9, 1.5, 2.1]


def test_the_api_sweep_is_the_command_s_grid(tmp_path, serial, double_integrator_fmu):
    """planner_controller.run_sweep: the same grid as `sweep --set ...`, given as a mapping of values."""
    import planner_controller as pc

    base = hop(tmp_path, double_integrator_fmu)
    result = pc.run_sweep(base, {"vehicle.v_max": [round(v, 1) for v in SPEEDS], "controller.kind": list(KINDS)},
                          out=tmp_path / "api-sweep", workers=1)
    assert (result.points, result.flown, result.reused) == (len(serial), len(serial), 0)
    check_against_serial(table(result.folder), serial)
