"""A run's folder (DESIGN.md "A run's folder"): the scenario as run, trace.csv, events.jsonl, the message log,
metrics.json. Every file is flushed as it is written, so a run that dies leaves what it had.

Run folders are made DIR_MODE (0700) and their files FILE_MODE (0600): the message log and the STATEs hold
the session id, the only secret of an unauthenticated link. The umask can narrow these modes, not widen them.
"""

from __future__ import annotations

import csv
import json
import math
import os
import re
from datetime import UTC, datetime
from pathlib import Path
from typing import IO, Any

import msgpack
import numpy as np

from protocol.codec import encode
from protocol.messages import Command, State

TRACE_COLUMNS = (
    "t",
    "z_x", "z_y", "z_z",
    "r_x", "r_y", "r_z",
    "rdot_x", "rdot_y", "rdot_z",
    "v_x", "v_y", "v_z",
    "ua_x", "ua_y", "ua_z",
    "phi", "theta", "psi",
    "cell_i", "cell_j", "cell_k",
    "error", "bound",
)
MESSAGE_LOG = "messages.msgpack"
SESSION_FILE = "session.json"  # what the plant was asked for: FMU, dt, initial state, parameters, name map
FLUSH_EVERY = 200  # trace rows between flushes (1 s of a 200 Hz run)
DIR_MODE = 0o700  # a run folder: its owner only
FILE_MODE = 0o600  # a file of a run folder: its owner only


def _private(path: str, flags: int) -> int:
    return os.open(path, flags, FILE_MODE)


def private_open(path: Path, mode: str = "w", **kwargs: Any) -> IO[Any]:
    """open() for a file of a run folder: a new file is created FILE_MODE."""
    return open(path, mode, opener=_private, **kwargs)


def _json_value(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return [_json_value(v) for v in value.tolist()]
    if isinstance(value, tuple | list):
        return [_json_value(v) for v in value]
    if isinstance(value, dict):
        return {str(k): _json_value(v) for k, v in value.items()}
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, Path):
        return str(value)
    return value


def dump_json(path: Path, data: dict[str, Any]) -> None:
    """Write a JSON file atomically (a reader never sees half of it)."""
    partial = path.with_suffix(path.suffix + ".part")
    with private_open(partial) as f:
        f.write(json.dumps(_json_value(data), indent=2, sort_keys=True) + "\n")
    partial.replace(path)


def new_run_dir(out: Path, name: str) -> Path:
    """runs/<scenario>-<UTC timestamp>/, made unique if two runs start in the same second."""
    stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%SZ")
    safe = re.sub(r"[^A-Za-z0-9_.-]+", "_", name)
    base = out / f"{safe}-{stamp}"
    folder, n = base, 1
    while True:
        try:
            folder.mkdir(mode=DIR_MODE, parents=True)
            return folder
        except FileExistsError:
            n += 1
            folder = base.with_name(f"{base.name}-{n}")


class RunLog:
    """Writes one run's files as the run goes."""

    def __init__(self, folder: Path, scenario_text: str | None = None):
        self.folder = folder
        if scenario_text is not None:
            with private_open(folder / "scenario.toml") as f:
                f.write(scenario_text)
        self._trace_file: IO[str] = private_open(folder / "trace.csv", newline="")
        self._trace = csv.writer(self._trace_file)
        self._trace.writerow(TRACE_COLUMNS)
        self._rows = 0
        self._events: IO[str] = private_open(folder / "events.jsonl")
        self._messages: IO[bytes] = private_open(folder / MESSAGE_LOG, "wb")
        self._closed = False

    def trace(self, row: tuple[float, ...]) -> None:
        self._trace.writerow([repr(float(x)) for x in row])
        self._rows += 1
        if self._rows % FLUSH_EVERY == 0:
            self._trace_file.flush()
            self._messages.flush()

    def event(self, t: float, event: str, **fields: Any) -> None:
        self._events.write(json.dumps(_json_value({"t": t, "event": event, **fields})) + "\n")
        self._events.flush()

    def message(self, message: Command | State) -> None:
        self._messages.write(encode(message))

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        for f in (self._trace_file, self._events, self._messages):
            f.close()


def read_messages(path: Path) -> list[bytes]:
    """The datagrams of a message log, in order."""
    with open(path, "rb") as f:
        unpacker = msgpack.Unpacker(f, raw=False, strict_map_key=True)
        return [msgpack.packb(obj, use_bin_type=True) for obj in unpacker]


def read_trace(path: Path) -> dict[str, np.ndarray]:
    """trace.csv as one float array per column (empty arrays for a run that recorded no tick)."""
    with open(path) as f:
        header = f.readline().strip().split(",")
        if not f.readline():
            return {name: np.empty(0) for name in header}
    data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    return {name: data[:, i] for i, name in enumerate(header)}
