"""The batch link (engine.fly on a Dask worker): in process and over UDP fly the same runs, bit for bit, and a
batch flown in process starts no plant process."""

from __future__ import annotations

import dataclasses
import os
import resource
import subprocess
import sys
from pathlib import Path

import pytest

from planner_controller import cli
from planner_controller.flight.runlog import read_trace
from planner_controller.scenario import load
from planner_controller.studies import engine
from tests.test_inproc import L_TURN, mission

DURATION_S = 20.0  # s of simulated time per run


def plant_children(dask_worker) -> list[str]:
    """The command lines of this worker's child processes that serve an FMU (read from /proc, not from the
    engine's own bookkeeping)."""
    found = []
    for task in Path(f"/proc/{os.getpid()}/task").iterdir():
        for pid in (task / "children").read_text().split():
            try:
                command = (Path("/proc") / pid / "cmdline").read_bytes().split(b"\0")
            except OSError:
                continue  # it has just exited
            if b"plant_fmu" in command:
                found.append(b" ".join(command).decode())
    return found


def flown(result) -> dict:
    """What a run must reproduce whatever the link: how it ended, and its trace."""
    return {"status": result.status.value, "fault": result.fault, "trace": read_trace(result.folder)}


@pytest.fixture(scope="module")
def one_worker():
    """One local cluster for the module."""
    with engine.Engine(1) as e:
        yield e


def test_workers_are_not_forked_from_the_command_s_process(one_worker):
    """They fork from the fork server (studies/forkserver.py): a fork of this process, which runs Dask's threads,
    could inherit a lock that one of them holds and wait on it for good."""
    parents = one_worker.client.run(os.getppid)
    assert parents and os.getpid() not in parents.values()
    (server,) = set(parents.values())
    assert b"multiprocessing.forkserver" in Path(f"/proc/{server}/cmdline").read_bytes()


@pytest.mark.parametrize(("argv", "clustered"), [
    (["experiments", "--quick"], True),
    (["sweep", "s.toml", "--set", "run.duration=1,2"], True),
    (["sweep", "s.toml", "--set", "run.duration=1,2", "--scheduler", "tcp://127.0.0.1:1"], False),
    (["tune", "--controller", "pd", "--workers", "2"], True),
    (["tune", "--controller", "pd", "--workers", "1"], False),
    (["run", "s.toml"], False),
    (["limits"], False),
])
def test_the_commands_that_fly_on_a_local_cluster_are_known(argv, clustered):
    assert cli.local_cluster(cli.parser().parse_args(argv)) is clustered


class ServerStarted(Exception):
    pass


@pytest.mark.parametrize("clustered", [True, False])
def test_a_command_starts_the_fork_server_before_its_work_exactly_when_it_flies_on_a_local_cluster(
        clustered, monkeypatch, capsys):
    """cli.command starts the server first for a clustered command, and never for another (a cheap command,
    `limits`, stands for both: which commands are clustered is the test above)."""
    from planner_controller.studies import forkserver

    def start() -> None:
        raise ServerStarted

    monkeypatch.setattr(forkserver, "start", start)
    monkeypatch.setattr(cli, "local_cluster", lambda args: clustered)
    args = cli.parser().parse_args(["limits"])
    if clustered:
        with pytest.raises(ServerStarted):
            cli.command(args)
        assert capsys.readouterr().out == ""  # nothing of the command's own work before it
    else:
        assert cli.command(args) == cli.EXIT_OK


WORKER_CPU = """
import time

from planner_controller.studies import engine, forkserver

def burn(seconds):
    start = time.process_time()
    while time.process_time() - start < seconds:
        pass
    return time.process_time() - start

if __name__ == "__main__":
    forkserver.start()
    with engine.Engine(1) as e:
        burnt = e.submit(burn, 0.8, key="burn").result()
    print(burnt, time.process_time())  # the worker's CPU, then this process's own, its cluster closed
"""


def test_a_command_s_children_include_its_workers_cpu(tmp_path):
    """The fork server is stopped and reaped at exit, so the workers' CPU time (the server reaps them) counts
    in the command's own children, as bench.experiments reads it."""
    script = tmp_path / "burn.py"
    script.write_text(WORKER_CPU)
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    done = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=120)
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    assert done.returncode == 0, done.stderr
    burnt, own = map(float, done.stdout.split()[-2:])
    assert burnt >= 0.8
    # without the stop, only the command's own time (and its interpreter's teardown) is there
    assert (after.ru_utime + after.ru_stime) - (before.ru_utime + before.ru_stime) >= own + burnt


TRACKER = """
import multiprocessing.resource_tracker as rt
from planner_controller.studies import forkserver
forkserver.start()
print(rt._resource_tracker._pid)
"""


def test_the_command_reaps_the_resource_tracker_its_fork_server_started(tmp_path):
    """At exit the tracker is stopped and waited for, so nothing of the command's outlives it: before, the
    tracker was left to its own exit, a zombie here (this machine's init reaps nothing)."""
    script = tmp_path / "tracker.py"
    script.write_text(TRACKER)
    done = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    pid = int(done.stdout.split()[-1])
    status = Path(f"/proc/{pid}/status")  # gone once reaped; still there while it runs on or as a zombie
    assert not status.exists(), status.read_text()


def fly_both(e: engine.Engine, scenario, fmu: Path, out: Path) -> tuple[dict, dict, list[str]]:
    """The run in process, the worker's plant processes then, and the run over UDP."""
    inproc = e.submit(engine.fly, scenario, out / "inproc", fmu, False, "inproc", key=f"inproc-{out.name}").result()
    children = e.client.run(plant_children)
    udp = e.submit(engine.fly, scenario, out / "udp", fmu, False, "udp", key=f"udp-{out.name}").result()
    return flown(inproc), flown(udp), [c for found in children.values() for c in found]


def test_a_batch_in_process_starts_no_plant_process(one_worker, fmu_paths, tmp_path):
    """First in the module: its worker has flown nothing yet, so no earlier udp run left a plant on it."""
    scenario = dataclasses.replace(load(L_TURN), run=dataclasses.replace(load(L_TURN).run, duration=2.0))
    before = one_worker.client.run(plant_children)
    _, _, during = fly_both(one_worker, scenario, fmu_paths["double_integrator"], tmp_path / "fresh")
    after = one_worker.client.run(plant_children)
    assert all(not found for found in before.values())
    assert during == []  # in process: nothing was started
    assert any(found for found in after.values())  # udp: the oracle sees the plant process it started


@pytest.mark.parametrize("model", ["double_integrator", "quadrotor"])
@pytest.mark.parametrize("kind", ["route", "mission"])
def test_both_batch_links_fly_the_same_trace_bit_for_bit(one_worker, fmu_paths, tmp_path, model, kind):
    scenario = load(L_TURN) if kind == "route" else mission(tmp_path)
    scenario = dataclasses.replace(scenario, run=dataclasses.replace(scenario.run, duration=DURATION_S))
    inproc, udp, _ = fly_both(one_worker, scenario, fmu_paths[model], tmp_path / f"{model}-{kind}")
    assert inproc["fault"] is None and udp["fault"] is None, (inproc["fault"], udp["fault"])
    assert inproc["status"] == udp["status"]
    assert list(inproc["trace"]) == list(udp["trace"])
    assert len(udp["trace"]["t"]) > 1000
    for column, values in udp["trace"].items():
        assert values.dtype == inproc["trace"][column].dtype
        assert values.tobytes() == inproc["trace"][column].tobytes(), f"{model} {kind}: column {column} differs"


@pytest.mark.parametrize("command", [["experiments", "--quick"], ["sweep", str(L_TURN), "--set", "vehicle.v_max=1"]])
def test_a_link_that_is_neither_is_refused_with_exit_code_2(command, tmp_path, capsys):
    with pytest.raises(SystemExit) as stop:
        cli.main([*command, "--out", str(tmp_path / "out"), "--link", "tcp"])
    assert stop.value.code == cli.EXIT_BAD_INPUT
    assert "--link: invalid choice: 'tcp'" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_the_batch_functions_refuse_an_unknown_link(tmp_path):
    from planner_controller.studies import experiments, sweep

    with pytest.raises(ValueError, match="--link: expected one of udp, inproc, found 'tcp'"):
        experiments.run_experiments(tmp_path / "e", experiments.QUICK, link="tcp")
    with pytest.raises(ValueError, match="--link: expected one of udp, inproc, found 'tcp'"):
        sweep.run_sweep(L_TURN, [sweep.parse_setting("vehicle.v_max=1")], tmp_path / "s", link="tcp")
    assert not (tmp_path / "e").exists() and not (tmp_path / "s").exists()


def test_a_worker_s_reused_fmu_flies_each_run_as_a_fresh_one(one_worker, fmu_paths, tmp_path):
    """In process a worker loads an FMU once and its later runs reuse it (each HELLO resets it): a run after one
    in wind with a command delay flies the trace of the same run on an FMU loaded for it alone."""
    from planner_controller.flight import runtime
    from plant_fmu.configurations import MODERATE_WIND

    fmu = fmu_paths["quadrotor"]
    plain = load(L_TURN)
    plain = dataclasses.replace(plain, run=dataclasses.replace(plain.run, duration=DURATION_S))
    windy = dataclasses.replace(plain, plant=dataclasses.replace(
        plain.plant, parameters={**MODERATE_WIND, "command_delay": 0.2}))
    before = one_worker.submit(engine.fly, windy, tmp_path / "windy", fmu, False, "inproc", key="reuse-windy").result()
    after = one_worker.submit(engine.fly, plain, tmp_path / "after", fmu, False, "inproc", key="reuse-plain").result()
    fresh = runtime.run_route(plain, tmp_path / "fresh", mode="lockstep", fmu=fmu, figures=False, link="inproc")
    assert before.fault is None and after.fault is None and fresh.fault is None
    assert read_trace(before.folder)["r_x"].tobytes() != read_trace(fresh.folder)["r_x"].tobytes()  # the wind shows
    for column, values in read_trace(fresh.folder).items():
        assert values.tobytes() == read_trace(after.folder)[column].tobytes(), column
