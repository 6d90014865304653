"""The in-process plant link (planner_controller/flight/inproc.py) against the UDP link to a plant process."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest

from planner_controller import cli
from planner_controller.exits import ExitStatus
from planner_controller.flight import runtime
from planner_controller.flight.inproc import InprocClient
from planner_controller.flight.runlog import MESSAGE_LOG, read_messages
from planner_controller.scenario import load
from plant_fmu.plant import FmuLoadError, InitialState, Plant
from protocol.codec import decode
from protocol.errors import PlantClosed, ProtocolError
from protocol.messages import Command, Hello

REPO = Path(__file__).resolve().parent.parent
L_TURN = REPO / "scenarios" / "routes" / "02_l_turn.toml"

# A mission that replans many times in 25 s: two requests on either side of a wall.
MISSION = """
name = "inproc_mission"
[environment]
shape = [8, 8, 3]
cell_size = 1.0
obstacle_boxes = [{ lo = [4, 0, 0], hi = [4, 5, 2] }]
[requests]
global = { a = [[6, 1, 1]], b = [[1, 6, 1]] }
[mission]
formula = "F a & F b"
cycles = 1
[vehicle]
start = [1, 1, 1]
v_max = 0.8
[run]
duration = 25.0
"""


def mission(tmp_path: Path):
    path = tmp_path / "inproc_mission.toml"
    path.write_text(MISSION)
    return load(path)


def _unsessioned(msg):
    return dataclasses.replace(msg, session=0)


def both_links(scenario, fmu: Path, plant, tmp_path: Path):
    """The same lockstep run over UDP (the session's plant process) and in process; their run folders."""
    udp = runtime.run_route(scenario, tmp_path / "udp", plant=plant, figures=False)
    inproc = runtime.run_route(scenario, tmp_path / "inproc", fmu=fmu, figures=False, link="inproc")
    return udp, inproc


@pytest.mark.parametrize("model", ["double_integrator", "quadrotor"])
@pytest.mark.parametrize("kind", ["route", "mission"])
def test_both_links_write_the_same_trace(model, kind, fmu_paths, di_plant, quad_plant, tmp_path):
    scenario = load(L_TURN) if kind == "route" else mission(tmp_path)
    scenario = dataclasses.replace(scenario, run=dataclasses.replace(scenario.run, duration=20.0))
    plant = di_plant if model == "double_integrator" else quad_plant
    udp, inproc = both_links(scenario, fmu_paths[model], plant, tmp_path)
    assert udp.fault is None and inproc.fault is None, (udp.fault, inproc.fault)
    assert udp.metrics["fmu"] == inproc.metrics["fmu"] and inproc.metrics["fmu"]["model_name"] == model
    assert udp.metrics["ticks"] == inproc.metrics["ticks"] > 1000
    a = (udp.folder / "trace.parquet").read_bytes()
    b = (inproc.folder / "trace.parquet").read_bytes()
    assert a == b, f"{model} {kind}: trace.parquet differs between the udp and inproc links"
    # the message logs: the bytes the UDP link had in hand, and the ones encoded in process, say the same
    # (but for the session id, which is each run's own)
    logs = [[_unsessioned(decode(m)) for m in read_messages(f.folder / MESSAGE_LOG)] for f in (udp, inproc)]
    assert logs[0] == logs[1] and len(logs[0]) == 2 * udp.metrics["ticks"]
    assert json.loads((inproc.folder / "session.json").read_text())["model_name"] == model


def test_client_steps_like_the_plant(double_integrator_fmu):
    hello = Hello(7, "lockstep", 0.005, (1.5, 2.5, 0.5), (0.0, 0.0, 0.0), 0.0, {})
    client = InprocClient(double_integrator_fmu)
    try:
        ack = client.hello(hello)
        assert ack.session == 7 and ack.model_name == "double_integrator" and ack.dt == 0.005
        states = [client.step(Command(7, k, k * 0.005, (1.0, -2.0, 0.5), 0.0)) for k in range(200)]
        with pytest.raises(ProtocolError, match="out of turn"):
            client.step(Command(7, 5, 0.025, (0.0, 0.0, 0.0), 0.0))
        with pytest.raises(ProtocolError, match="session"):
            client.step(Command(8, 200, 1.0, (0.0, 0.0, 0.0), 0.0))
        client.bye("done")
        assert client.session is None
    finally:
        client.close()
    with Plant(double_integrator_fmu) as plant:
        plant.reset(initial=InitialState(pos=(1.5, 2.5, 0.5)))
        expected = [plant.step(k * 0.005, 0.005, (1.0, -2.0, 0.5)) for k in range(200)]
    assert [(s.seq, s.t, s.pos, s.vel) for s in states] == [(k, e.t, e.pos, e.vel) for k, e in enumerate(expected)]
    assert states[-1].pos[0] == pytest.approx(1.5 + 0.5 * 1.0 * 1.0**2)  # r'' = u_a for 1 s


def test_client_refuses_what_the_plant_refuses(double_integrator_fmu, tmp_path):
    client = InprocClient(double_integrator_fmu)
    try:
        with pytest.raises(PlantClosed, match="mode mismatch"):
            client.hello(Hello(1, "realtime", 0.005, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0, {}))
        with pytest.raises(PlantClosed, match="wingspan"):
            client.hello(Hello(1, "lockstep", 0.005, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0, {"wingspan": 1.0}))
    finally:
        client.close()
    bogus = tmp_path / "bogus.fmu"
    bogus.write_text("not a zip")
    with pytest.raises(FmuLoadError):
        InprocClient(bogus)


@pytest.mark.parametrize(("extra", "expected"), [
    (["--mode", "realtime"], "mode mismatch"),
    (["--plant", "127.0.0.1:4000"], "expected no plant address"),
    (["--fmu", "BOGUS"], "not a readable FMU"),
])
def test_bad_inproc_run_is_one_line_and_exit_2(extra, expected, tmp_path, capsys):
    if "BOGUS" in extra:
        bogus = tmp_path / "bogus.fmu"
        bogus.write_text("not a zip")
        extra = ["--fmu", str(bogus)]
    code = cli.main(["run", str(L_TURN), "--out", str(tmp_path), "--link", "inproc", *extra])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == cli.EXIT_BAD_INPUT
    assert len(err) == 1 and expected in err[0], err


def test_inproc_run_completes_a_route(quadrotor_fmu, tmp_path):
    result = runtime.run_route(load(L_TURN), tmp_path, fmu=quadrotor_fmu, figures=False, link="inproc")
    assert result.status is ExitStatus.GOAL and not result.metrics["collided"]
