"""`python -m planner_controller export RUN --csv`: a run folder's binary files as CSV, beside them.

- `trace.csv` from the trace (trace.parquet, or the journal of a run that died): a header of the column
  names, then one row per tick; floats in their shortest exact form, cells as integers;
- `commands.csv` and `states.csv` from the message log, one row per COMMAND and per STATE in the order of the
  log, every field of the message (vectors split into _x _y _z, or p q r for the body rates).

A replay folder has only its trace. The files are created FILE_MODE, as the run folder's others.
"""

from __future__ import annotations

import csv
import sys
from collections.abc import Iterable, Sequence
from pathlib import Path

from planner_controller.exits import EXIT_BAD_INPUT, EXIT_OK
from planner_controller.flight.runlog import MESSAGE_LOG, RunLogError, private_open, read_messages, trace_table
from protocol.codec import decode
from protocol.errors import DecodeError
from protocol.messages import Command, State

COMMAND_COLUMNS = ("session", "seq", "t", "a_x", "a_y", "a_z", "yaw")
STATE_COLUMNS = ("session", "seq", "t", "x", "y", "z", "vx", "vy", "vz", "phi", "theta", "psi", "p", "q", "r",
                 "thrust", "flags")


def _cell(value: object) -> str:
    return repr(value) if isinstance(value, float) else str(value)


def write_csv(path: Path, header: Sequence[str], rows: Iterable[Sequence[object]]) -> None:
    """A CSV file: the header, then the rows (floats as repr, the shortest text that reads back exactly)."""
    with private_open(path, newline="") as f:
        writer = csv.writer(f)
        writer.writerow(header)
        writer.writerows([_cell(x) for x in row] for row in rows)


def message_rows(log: Path) -> tuple[list[tuple], list[tuple]]:
    """The COMMANDs and the STATEs of a message log, as rows of COMMAND_COLUMNS and STATE_COLUMNS."""
    commands, states = [], []
    for i, body in enumerate(read_messages(log)):
        try:
            msg = decode(body)
        except DecodeError as exc:
            raise RunLogError(f"{log}: message {i}: {exc}") from None
        if isinstance(msg, Command):
            commands.append((msg.session, msg.seq, msg.t, *msg.a, msg.yaw))
        elif isinstance(msg, State):
            states.append((msg.session, msg.seq, msg.t, *msg.pos, *msg.vel, *msg.att, *msg.rates, msg.thrust,
                           msg.flags))
    return commands, states


def export_csv(folder: Path) -> list[Path]:
    """Write the CSV files of a run folder (module docstring); returns their paths. RunLogError, one line, if
    the folder holds no readable trace or its message log is damaged."""
    folder = Path(folder)
    if not folder.is_dir():
        raise RunLogError(f"{folder}: expected a run folder, found no such directory")
    table = trace_table(folder)
    columns = [table.column(name).to_pylist() for name in table.column_names]
    written = [folder / "trace.csv"]
    write_csv(written[0], table.column_names, zip(*columns, strict=True))
    log = folder / MESSAGE_LOG
    if log.is_file():
        commands, states = message_rows(log)
        written += [folder / "commands.csv", folder / "states.csv"]
        write_csv(written[1], COMMAND_COLUMNS, commands)
        write_csv(written[2], STATE_COLUMNS, states)
    return written


def main(folder: Path, csv_format: bool) -> int:
    if not csv_format:
        print("planner_controller export: expected a format (--csv), found none", file=sys.stderr)
        return EXIT_BAD_INPUT
    try:
        written = export_csv(folder)
    except (RunLogError, OSError) as exc:
        print(f"planner_controller export: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    for path in written:
        print(path)
    return EXIT_OK
