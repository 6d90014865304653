"""Replay a run: re-send its recorded COMMANDs, open loop, to a plant (the same FMU or another).

`python -m planner_controller replay RUN_DIR [--fmu PATH] [--map CONTRACT=NAME ...]` writes
RUN_DIR/replay-<model>-<UTC stamp>/ with the replayed states (trace.parquet, world coordinates), comparison.json
(max and RMS position difference against the recorded states, in world coordinates; `identical` is true when
every recorded STATE is reproduced bit for bit) and plots of both.

Which names bind the target FMU: the run's own map (its scenario's [plant.variables]) for every entry whose
FMU name the target has, then --map on top. The run's parameter overrides go along where the target has a
parameter of that name. An FMU that cannot be placed is compared in the frame shifted onto the run's start,
as the run itself would have flown it (plant_fmu.contract.frame_offset).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa

from planner_controller.exits import EXIT_BAD_INPUT, EXIT_OK
from planner_controller.flight import plots
from planner_controller.flight.runlog import (
    MESSAGE_LOG,
    SESSION_FILE,
    TRACE_FILE,
    RunLogError,
    dump_json,
    new_run_dir,
    read_messages,
    table_schema,
    write_table,
)
from planner_controller.flight.runtime import PlantProcess, RunError
from plant_fmu.contract import frame_offset, parse_map
from plant_fmu.plant import PlantError, read_description
from protocol.auth import LinkAuth, new_key
from protocol.client import PlantClient
from protocol.codec import decode
from protocol.errors import DecodeError, PlantClosed, PlantLost
from protocol.messages import Command, Hello, State, new_session_id
from protocol.transport import UdpEndpoint

STATE_COLUMNS = ("t", "r_x", "r_y", "r_z", "rdot_x", "rdot_y", "rdot_z", "phi", "theta", "psi", "thrust")
STATE_UNITS = {"t": "s", "r_x": "m", "r_y": "m", "r_z": "m", "rdot_x": "m/s", "rdot_y": "m/s", "rdot_z": "m/s",
               "phi": "rad", "theta": "rad", "psi": "rad", "thrust": "N"}


class ReplayError(RuntimeError):
    """A run folder that cannot be replayed (one-line message)."""


def recorded(run_dir: Path) -> tuple[dict[str, Any], list[Command], dict[int, State]]:
    """The session description, the COMMANDs in order, and the STATEs by seq of a run folder."""
    session_file = run_dir / SESSION_FILE
    log_file = run_dir / MESSAGE_LOG
    for f in (session_file, log_file):
        if not f.is_file():
            raise ReplayError(f"{run_dir}: not a run folder: {f.name} is missing")
    session = json.loads(session_file.read_text())
    commands: list[Command] = []
    states: dict[int, State] = {}
    try:
        datagrams = read_messages(log_file)
    except RunLogError as exc:
        raise ReplayError(str(exc)) from None
    for i, datagram in enumerate(datagrams):
        try:
            msg = decode(datagram)
        except DecodeError as exc:
            raise ReplayError(f"{log_file}: message {i}: {exc}") from None
        if isinstance(msg, Command):
            commands.append(msg)
        elif isinstance(msg, State):
            states[msg.seq] = msg
    if not commands:
        raise ReplayError(f"{log_file}: no COMMAND recorded")
    return session, commands, states


def _physics(s: State) -> tuple:
    """What a STATE says of the vehicle (not which session carried it)."""
    return (s.seq, s.t, s.pos, s.vel, s.att, s.rates, s.thrust, s.flags)


def target_names(session: dict[str, Any], fmu: Path,
                 names: dict[str, str] | None = None) -> tuple[dict[str, str], dict[str, float]]:
    """The name map and parameter overrides to replay a run's session onto `fmu` (module docstring)."""
    try:
        md, _ = read_description(fmu)
    except PlantError as exc:
        raise ReplayError(str(exc)) from None
    own = {v.name for v in md.modelVariables}
    parameters = {v.name for v in md.modelVariables if v.causality == "parameter"}
    variables = {c: n for c, n in session.get("variables", {}).items() if n in own}
    variables.update(names or {})
    params = {n: v for n, v in session.get("params", {}).items() if n in parameters}
    return variables, params


def replay(run_dir: Path, fmu: Path | None = None,
           names: dict[str, str] | None = None) -> tuple[Path, dict[str, Any]]:
    """Replay a run against `fmu` (default: the FMU the run used) with the name map `names` on top of the
    run's own. Returns the folder and the comparison."""
    session, commands, states = recorded(run_dir)
    fmu = fmu or Path(session["fmu"])
    if not fmu.is_file():
        raise ReplayError(f"{fmu}: FMU file not found")
    variables, params = target_names(session, fmu, names)
    recorded_offset = np.array(session.get("frame_offset_m", (0.0, 0.0, 0.0)))
    process = PlantProcess(fmu, "lockstep", variables, key=new_key())
    address = process.start()
    replayed: list[State] = []
    try:
        with UdpEndpoint(auth=LinkAuth(process.key)) as transport:
            client = PlantClient(transport, address)
            sid = new_session_id()
            hello = Hello(sid, "lockstep", session["dt"], session["pos0"], session["vel0"], session["yaw0"], params)
            ack = client.hello(hello)
            for cmd in commands:
                replayed.append(client.step(Command(sid, cmd.seq, cmd.t, cmd.a, cmd.yaw)))
            client.bye("replay finished")
    except (PlantLost, PlantClosed) as exc:
        raise ReplayError(f"replay against {fmu}: {exc}") from None
    finally:
        process.stop()
    offset = np.array(frame_offset(ack.variables, hello.pos0, ack.pos0))

    folder = new_run_dir(run_dir, f"replay-{ack.model_name}")
    rows = np.array([(s.t, *(offset + s.pos), *s.vel, *s.att, s.thrust) for s in replayed]).reshape(-1, 11)
    schema = table_schema(dict.fromkeys(STATE_COLUMNS, pa.float64()), STATE_UNITS,
                          {"replayed_run": str(run_dir), "fmu": str(fmu), "model_name": ack.model_name})
    write_table(folder / TRACE_FILE, dict(zip(STATE_COLUMNS, rows.T, strict=True)), schema)
    both = [(states[s.seq], s) for s in replayed if s.seq in states]
    original = np.array([o.pos for o, _ in both]).reshape(-1, 3) + recorded_offset
    again = np.array([s.pos for _, s in both]).reshape(-1, 3) + offset
    difference = np.linalg.norm(original - again, axis=1)
    comparison = {
        "run": str(run_dir),
        "fmu": str(fmu),
        "model_name": ack.model_name,
        "guid": ack.guid,
        "variables": variables,
        "parameters": params,
        "frame_offset_m": [float(v) for v in offset],
        "commands": len(commands),
        "compared_states": len(both),
        "identical": len(both) == len(commands) and all(_physics(o) == _physics(s) for o, s in both),
        "max_position_difference_m": float(difference.max()) if len(difference) else None,
        "rms_position_difference_m": float(np.sqrt(np.mean(difference**2))) if len(difference) else None,
    }
    dump_json(folder / "comparison.json", comparison)
    if len(both) >= 2:
        t = np.array([o.t for o, _ in both])
        label = f"replay on {ack.model_name}"
        plots.trajectory_xy(folder / "trajectory_xy.png", original, again, 1.0, title=f"recorded vs {label}",
                            labels=("recorded r", f"replayed r ({ack.model_name})"))
        plots.tracking_error(folder / "position_difference.png",
                             {r"$|r_{recorded} - r_{replayed}|$": (t, difference)}, None,
                             title=f"position difference, {label}", ylabel="position difference (m)")
    return folder, comparison


def main(run_dir: Path, fmu: Path | None, maps: list[str] | None = None) -> int:
    try:
        names = parse_map(maps or [])
    except ValueError as exc:
        print(f"planner_controller replay: --map: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    try:
        folder, comparison = replay(run_dir, fmu, names)
    except (ReplayError, RunError) as exc:
        print(f"planner_controller replay: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    print(f"replay folder: {folder}")
    print(f"  plant {comparison['model_name']}   commands {comparison['commands']}   "
          f"identical {comparison['identical']}")
    if any(comparison["frame_offset_m"]):
        dx, dy, dz = comparison["frame_offset_m"]
        print(f"  frame       the FMU cannot be placed at the run's start: compared in a frame shifted by "
              f"({dx:.3f}, {dy:.3f}, {dz:.3f}) m")
    if comparison["compared_states"]:
        print(f"  position difference: max {comparison['max_position_difference_m']:.6g} m   "
              f"rms {comparison['rms_position_difference_m']:.6g} m")
    else:
        print("  position difference: n/a (the run recorded no STATE to compare with)")
    return EXIT_OK
