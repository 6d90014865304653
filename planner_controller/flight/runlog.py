"""A run's folder (DESIGN.md "A run's folder"): the scenario as run, the trace, events.jsonl, the message log,
metrics.json. What is written is flushed as it goes, so a run that dies leaves what it had.

The trace (`trace.parquet`) is one row per tick, recorded into a preallocated block of numpy arrays that
never grows (ROW_GROUP_TICKS rows; a tick keeps one flat tuple of its floats, no text, which the flush writes
into the block with the rest since the last, in one conversion). Every FLUSH_EVERY rows the rows
since the last flush go to the journal `trace.journal.arrows` (an Arrow IPC stream, which is readable up to
its last complete batch however the process ends), and every ROW_GROUP_TICKS rows the block becomes one
Parquet row group. A Parquet file is readable only once its footer is written, on close; then the journal
is removed. A run that died leaves the journal, and `read_trace` reads it instead (an empty journal, a run that
died before its first flush, as a trace of no rows). pyarrow is not imported at start-up: the Arrow writers are
opened at the first flush, and a background thread imports pyarrow meanwhile (`eager` opens them at once, for a
realtime run, whose loop must not wait on an import). The cells are int32
columns, every other column float64; each field carries its unit (field metadata "unit"), and the schema
the run's metadata (key "run", a JSON object).

The message log (`messages.msgpack.zst`) holds every COMMAND and STATE datagram body as sent or received,
msgpack, one zstd frame per flush (a run over the in-process link sends none: its steps' messages are kept
and encoded at the flush, in bulk, into the bytes they would have been). Each frame is preceded by a zstd
skippable frame that holds the block's sizes, so `zstd -d` reads the whole log as the plain msgpack stream,
and `read_messages` stops at the last complete block of a log cut short.

Run folders are made DIR_MODE (0700) and their files FILE_MODE (0600): the message log and the STATEs hold
the session id, the only secret of an unauthenticated link. The umask can narrow these modes, not widen them.
"""

from __future__ import annotations

import json
import math
import os
import re
import struct
import sys
import threading
from collections.abc import Mapping
from datetime import UTC, datetime
from pathlib import Path
from types import ModuleType
from typing import IO, TYPE_CHECKING, Any

import msgpack
import numpy as np

from protocol.codec import encode_exchanges

if TYPE_CHECKING:
    import pyarrow as pa

    from planner_controller.control.controller import Tick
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
TRACE_UNITS = {"t": "s", **dict.fromkeys(("z_x", "z_y", "z_z", "r_x", "r_y", "r_z", "error", "bound"), "m"),
               **dict.fromkeys(("rdot_x", "rdot_y", "rdot_z", "v_x", "v_y", "v_z"), "m/s"),
               **dict.fromkeys(("ua_x", "ua_y", "ua_z"), "m/s^2"), **dict.fromkeys(("phi", "theta", "psi"), "rad"),
               **dict.fromkeys(("cell_i", "cell_j", "cell_k"), "1")}
CELL_COLUMNS = ("cell_i", "cell_j", "cell_k")
TRACE_FILE = "trace.parquet"
TRACE_JOURNAL = "trace.journal.arrows"  # the trace's rows up to the last flush while a run flies
MESSAGE_LOG = "messages.msgpack.zst"
SESSION_FILE = "session.json"  # what the plant was asked for: FMU, dt, initial state, parameters, name map
FLUSH_EVERY = 200  # trace rows between flushes (1 s of a 200 Hz run)
ROW_GROUP_TICKS = 10 * FLUSH_EVERY  # trace rows per Parquet row group, the size of the recording block
MESSAGE_BLOCK_BYTES = 1 << 20  # bytes of message bodies that force a flush of the message log
EXCHANGES_PER_ENCODING = 2 * FLUSH_EVERY  # in-process steps kept unencoded at most: a lockstep run flushes (and
# encodes) every FLUSH_EVERY rows, one step a row, so its blocks hold the messages they held encoded one by one
MAX_MESSAGE_BLOCK_BYTES = 16 << 20  # bytes; a block said to be larger is refused on reading
ZSTD_LEVEL = 3
SKIPPABLE_MAGIC = 0x184D2A50  # a zstd skippable frame (RFC 8878 section 3.1.2), which zstd decoders skip
BLOCK_HEADER = struct.Struct("<IIII")  # magic, frame size (8), raw block size, compressed block size
DIR_MODE = 0o700  # a run folder: its owner only
FILE_MODE = 0o600  # a file of a run folder: its owner only
# The recording block's float columns: the error last, computed at the flush from z and r
_BLOCK_FLOATS = (*(name for name in TRACE_COLUMNS if name not in (*CELL_COLUMNS, "error")), "error")


def arrow() -> tuple[ModuleType, ModuleType]:
    """pyarrow and pyarrow.parquet, imported on first use: a run's start-up does without them (they are most of
    this module's import time), and its log needs them first at its first flush (see RunLog)."""
    import pyarrow
    import pyarrow.parquet

    return pyarrow, pyarrow.parquet


def preload_arrow() -> None:
    """Import pyarrow in a background thread, so that the first flush finds it loaded (an import that another
    thread asks for meanwhile waits for this one: Python's per-module import lock); nothing if it is loaded."""
    if "pyarrow.parquet" not in sys.modules:
        threading.Thread(target=arrow, name="preload-pyarrow", daemon=True).start()


class RunLogError(ValueError):
    """A run folder's file that cannot be read (one-line message naming the file)."""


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


def table_schema(types: Mapping[str, pa.DataType], units: Mapping[str, str],
                 metadata: Mapping[str, Any] | None = None) -> pa.Schema:
    """An Arrow schema: each column's type, its unit as field metadata "unit", `metadata` as JSON under "run"."""
    pa, _ = arrow()
    fields = [pa.field(name, kind, nullable=False, metadata={"unit": units[name]}) for name, kind in types.items()]
    return pa.schema(fields, metadata={"run": json.dumps(_json_value(dict(metadata or {})), sort_keys=True)})


def trace_schema(metadata: Mapping[str, Any] | None = None) -> pa.Schema:
    """The schema of a run's trace: TRACE_COLUMNS, cells int32, the rest float64, with units and `metadata`."""
    pa, _ = arrow()
    types = {name: pa.int32() if name in CELL_COLUMNS else pa.float64() for name in TRACE_COLUMNS}
    return table_schema(types, TRACE_UNITS, metadata)


def parquet_options(schema: pa.Schema) -> dict[str, Any]:
    """How a table is written: zstd; float columns byte-stream split (the k-th bytes of all values side by
    side compress far better than whole doubles), integer columns dictionary and run-length encoded."""
    pa, _ = arrow()
    floats = [f.name for f in schema if pa.types.is_floating(f.type)]
    return {"compression": "zstd", "compression_level": ZSTD_LEVEL, "write_statistics": False,
            "use_byte_stream_split": floats, "use_dictionary": [n for n in schema.names if n not in floats]}


def write_table(path: Path, columns: Mapping[str, np.ndarray], schema: pa.Schema) -> None:
    """A whole table as a Parquet file at once (e.g. a replay's states), created FILE_MODE."""
    pa, pq = arrow()
    table = pa.table({name: columns[name] for name in schema.names}, schema=schema)
    with private_open(path, "wb") as f:
        pq.write_table(table, f, **parquet_options(schema))


class RunLog:
    """Writes one run's files as the run goes: the trace block by block, events line by line, the message log
    block by block (see the module docstring). `metadata` goes into the trace's schema."""

    def __init__(self, folder: Path, scenario_text: str | None = None, metadata: Mapping[str, Any] | None = None,
                 *, eager: bool = False):
        self.folder = folder
        if scenario_text is not None:
            with private_open(folder / "scenario.toml") as f:
                f.write(scenario_text)
        self.metadata = dict(metadata or {})
        self.schema: pa.Schema | None = None  # the trace's, made with the Arrow writers (_open)
        # Row-major: a tick keeps its floats as one flat tuple, and the flush writes the tuples since the last
        # into their rows at once (one conversion of them all: a row's own slice assignment costs several times
        # as much). The cell comes as a tuple of ints, which is immutable: a tick keeps a reference, and a block
        # turns them into an int32 array at once.
        self._floats = np.zeros((ROW_GROUP_TICKS, len(_BLOCK_FLOATS)))
        self._rows: list[tuple[float, ...]] = []  # the floats of the rows since the last flush, for the block
        self._cells: list[tuple[int, int, int]] = [(0, 0, 0)] * ROW_GROUP_TICKS
        self._n = 0  # rows in the block
        self._journaled = 0  # rows of the block already in the journal
        self.rows = 0  # rows recorded in all
        self.flushes = 0  # flushes so far
        # The files exist from the start; the journal is empty until the first flush writes its schema and
        # first rows (read_trace reads an empty journal as a trace of no rows).
        self._journal_file: IO[bytes] = private_open(folder / TRACE_JOURNAL, "wb")
        self._trace_file: IO[bytes] = private_open(folder / TRACE_FILE, "wb")
        self._journal: Any = None  # pyarrow's IPC stream writer, once _open has run
        self._parquet: Any = None  # pyarrow's Parquet writer, likewise
        self._codec: Any = None  # the message log's zstd codec, likewise
        self._events: IO[str] = private_open(folder / "events.jsonl")
        self._messages: IO[bytes] = private_open(folder / MESSAGE_LOG, "wb")
        self._pending = bytearray()  # message bodies since the last flush
        self._exchanges: list[tuple[Command, State]] = []  # in-process steps since then, not yet encoded
        self._closed = False
        # pyarrow is imported by the first flush (FLUSH_EVERY rows in), in a background thread meanwhile;
        # `eager`: now, for a run that must not pause in its loop (realtime)
        if eager:
            self._open()
        else:
            preload_arrow()

    def _open(self) -> None:
        """The Arrow writers: the journal's stream (which writes its schema with its first batch) and the Parquet
        file's, and the message log's codec."""
        pa, pq = arrow()
        self.schema = trace_schema(self.metadata)
        self._journal = pa.ipc.new_stream(self._journal_file, self.schema)
        self._journal_file.flush()
        self._parquet = pq.ParquetWriter(self._trace_file, self.schema, **parquet_options(self.schema))
        self._codec = pa.Codec("zstd", ZSTD_LEVEL)

    def trace(self, tick: Tick, att: tuple[float, float, float], bound: float) -> None:
        """One tick's row: t, z, r, r', v, u_a (from `tick`), the attitude (rad), cell, the bound (m)."""
        i = self._n
        self._rows.append((tick.t, *tick.z, *tick.r, *tick.r_dot, *tick.v, *tick.u_a, *att, bound))
        self._cells[i] = tick.cell
        self._n = i + 1
        self.rows += 1
        if self.rows % FLUSH_EVERY == 0:
            self.flush()

    def datagram(self, body: bytes | memoryview) -> None:
        """A COMMAND's or a STATE's datagram body, as sent or received (a view is copied at once)."""
        if self._exchanges:
            self._encode_exchanges()
        pending = self._pending
        pending += body
        if len(pending) >= MESSAGE_BLOCK_BYTES:
            self._write_messages()

    def datagrams(self, command: bytes, state: bytes | memoryview) -> None:
        """A lockstep step's COMMAND and STATE datagram bodies, as sent and received."""
        self.datagram(command)
        self.datagram(state)

    def exchange(self, command: Command, state: State) -> None:
        """A lockstep step's COMMAND and STATE, exchanged in this process (the in-process link): logged as the
        datagrams that would have carried them, encoded at the next flush, all at once (codec.encode_exchanges:
        the same bytes as encoding each)."""
        exchanges = self._exchanges
        exchanges.append((command, state))
        if len(exchanges) >= EXCHANGES_PER_ENCODING:
            self._encode_exchanges()
            if len(self._pending) >= MESSAGE_BLOCK_BYTES:
                self._write_messages()

    def _encode_exchanges(self) -> None:
        self._pending += encode_exchanges(self._exchanges)
        self._exchanges.clear()

    def event(self, t: float, event: str, **fields: Any) -> None:
        self._events.write(json.dumps(_json_value({"t": t, "event": event, **fields})) + "\n")
        self._events.flush()

    def _complete(self, start: int, end: int) -> None:
        """Rows [start, end) of the block, those since the last flush, get their floats and their error |r - z|
        (m; as Tick.error computes it, a dot product per row, so the numbers are those of a tick, bit for bit)."""
        floats = self._floats[start:end]
        floats[:, :20] = self._rows
        self._rows.clear()
        floats[:, 20] = [math.sqrt(d.dot(d)) for d in floats[:, 4:7] - floats[:, 1:4]]

    def _batch(self, start: int, end: int) -> pa.RecordBatch:
        """Rows [start, end) of the block (completed) as a record batch of the trace schema."""
        columns = dict(zip(_BLOCK_FLOATS, self._floats[start:end].T, strict=True))
        cells = np.array(self._cells[start:end], dtype=np.int32).reshape(-1, 3)
        columns.update(zip(CELL_COLUMNS, cells.T, strict=True))
        pa, _ = arrow()
        return pa.record_batch([pa.array(np.ascontiguousarray(columns[name])) for name in TRACE_COLUMNS],
                               schema=self.schema)

    def _write_messages(self) -> None:
        if self._exchanges:
            self._encode_exchanges()
        if not self._pending:
            return
        if self._codec is None:
            self._open()
        raw = bytes(self._pending)
        packed = self._codec.compress(raw, asbytes=True)
        self._messages.write(BLOCK_HEADER.pack(SKIPPABLE_MAGIC, 8, len(raw), len(packed)) + packed)
        self._messages.flush()
        self._pending.clear()

    def flush(self) -> None:
        """The message bodies into the message log, then the rows since the last flush into the journal and the
        block into a row group once it is full; all flushed to the OS. The messages go first, so that a run
        killed between the two leaves a message log that covers its trace (a tick's COMMAND and STATE)."""
        self._write_messages()
        if self._journal is None:
            self._open()
        if self._n > self._journaled:
            self._complete(self._journaled, self._n)
            self._journal.write_batch(self._batch(self._journaled, self._n))
            self._journal_file.flush()
            self._journaled = self._n
        if self._n == ROW_GROUP_TICKS:
            self._write_row_group()
        self.flushes += 1

    def _write_row_group(self) -> None:
        if self._n:
            self._parquet.write_batch(self._batch(0, self._n))
            self._trace_file.flush()
        self._n = self._journaled = 0

    def close(self) -> None:
        """Flush everything, write the last row group and the Parquet footer, then drop the journal."""
        if self._closed:
            return
        self._closed = True
        self.flush()
        self._write_row_group()
        self._parquet.close()
        self._journal.close()
        for f in (self._trace_file, self._journal_file, self._events, self._messages):
            f.close()
        (self.folder / TRACE_JOURNAL).unlink()


def journal_batches(data: bytes, schema: pa.Schema | None = None) -> tuple[list[pa.RecordBatch], int, pa.Schema]:
    """The complete record batches of (part of) an Arrow IPC stream; the byte offset after the last complete
    message, and the stream's schema (read from `data` unless given: a tail that starts past it)."""
    pa, _ = arrow()
    reader = pa.BufferReader(data)
    batches: list[pa.RecordBatch] = []
    end = 0
    while True:
        try:
            message = pa.ipc.read_message(reader)
        except (EOFError, OSError, pa.ArrowInvalid):  # the end, or a message cut short
            break
        if schema is None:
            schema = pa.ipc.read_schema(message)
        else:
            batches.append(pa.ipc.read_record_batch(message, schema))
        end = reader.tell()
    if schema is None:
        raise RunLogError("no Arrow stream schema")
    return batches, end, schema


def trace_table(folder: Path) -> pa.Table:
    """A run folder's trace: trace.parquet, or for a run that died, the journal's rows up to its last flush."""
    pa, pq = arrow()
    path = Path(folder) / TRACE_FILE
    journal = path.with_name(TRACE_JOURNAL)
    try:
        with pq.ParquetFile(path) as parquet:  # not pq.read_table, which imports pyarrow.dataset (most of a run's exit)
            return parquet.read()
    except (OSError, pa.ArrowInvalid) as exc:
        if not journal.is_file():
            found = str(exc).splitlines()[0] if path.exists() else "no such file"
            if path.with_suffix(".csv").is_file():
                found += " (trace.csv: a run folder of an older version; its trace reads with numpy.loadtxt)"
            raise RunLogError(f"{path}: expected a Parquet trace, found {found}") from None
    data = journal.read_bytes()
    if not data:  # a run that died before its first flush: no rows
        return trace_schema().empty_table()
    try:
        batches, _, schema = journal_batches(data)
    except RunLogError:
        raise RunLogError(f"{journal}: expected an Arrow stream, found none") from None
    return pa.Table.from_batches(batches, schema=schema)


def read_trace(folder: Path) -> dict[str, np.ndarray]:
    """A run folder's trace (trace_table) as one array per column: cells int32, the rest float64 (empty arrays
    for a run that recorded no tick)."""
    table = trace_table(folder)
    return {name: table.column(name).to_numpy() for name in table.column_names}


def read_messages(path: Path) -> list[bytes]:
    """The datagram bodies of a message log, in order; a last block cut short (a run that died) is left out."""
    pa, _ = arrow()
    data = Path(path).read_bytes()
    codec = pa.Codec("zstd")
    bodies: list[bytes] = []
    offset = 0
    while offset + BLOCK_HEADER.size <= len(data):
        magic, size, raw, packed = BLOCK_HEADER.unpack_from(data, offset)
        if magic != SKIPPABLE_MAGIC or size != 8 or raw > MAX_MESSAGE_BLOCK_BYTES:
            found = data[offset:offset + BLOCK_HEADER.size].hex()
            raise RunLogError(f"{path}: byte {offset}: expected a message block header, found {found}")
        start = offset + BLOCK_HEADER.size
        if start + packed > len(data):
            break
        try:
            block = codec.decompress(data[start:start + packed], decompressed_size=raw, asbytes=True)
        except (OSError, pa.ArrowInvalid) as exc:
            raise RunLogError(f"{path}: byte {offset}: expected a zstd block of {raw} bytes ({exc})") from None
        unpacker = msgpack.Unpacker(raw=False, strict_map_key=True, max_buffer_size=len(block) + 1)
        unpacker.feed(block)
        at = 0
        try:
            for _ in unpacker:
                end = unpacker.tell()
                bodies.append(block[at:end])
                at = end
        except (ValueError, msgpack.UnpackException) as exc:
            raise RunLogError(f"{path}: byte {offset}: expected msgpack datagrams ({exc})") from None
        if at != len(block):
            raise RunLogError(f"{path}: byte {offset}: a block ends inside a datagram")
        offset = start + packed
    return bodies
