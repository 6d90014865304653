"""The run folder's binary files: the trace (Parquet, and its journal while a run flies), the message log in
zstd blocks, what a run killed mid-flight leaves, hostile files, and `export --csv`.

The oracle is what was fed in: seeded random ticks and datagrams, kept aside as plain Python values.
"""

from __future__ import annotations

import csv
import dataclasses
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import msgpack
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from planner_controller import cli
from planner_controller.control.controller import Tick
from planner_controller.flight import runtime
from planner_controller.flight.runlog import (
    CELL_COLUMNS,
    FLUSH_EVERY,
    MESSAGE_LOG,
    ROW_GROUP_TICKS,
    TRACE_COLUMNS,
    TRACE_FILE,
    TRACE_JOURNAL,
    TRACE_UNITS,
    RunLog,
    RunLogError,
    journal_batches,
    read_messages,
    read_trace,
)
from planner_controller.scenario import load
from protocol.codec import decode, encode
from protocol.messages import Command, State

REPO = Path(__file__).resolve().parent.parent
WAIT_S = 60.0  # s, the longest a test waits for a child's run to reach its first flush (a loaded machine)


def random_ticks(seed: int, n: int) -> tuple[list[tuple], dict[str, list]]:
    """n ticks (Tick, attitude, bound) and the rows they must give, column by column."""
    rng = np.random.default_rng(seed)
    fed, expected = [], {name: [] for name in TRACE_COLUMNS}
    for k in range(n):
        z, v, r, r_dot, u = (rng.normal(size=3) * 10.0 ** rng.integers(-3, 3) for _ in range(5))
        cell = tuple(int(c) for c in rng.integers(-(2**31), 2**31, size=3))
        att = tuple(float(a) for a in rng.uniform(-np.pi, np.pi, size=3))
        bound = float("nan") if k % 7 == 0 else float(rng.uniform(0.1, 2.0))
        tick = Tick(k * 0.005, z, v, r, r_dot, u, cell, k)
        fed.append((tick, att, bound))
        row = (k * 0.005, *z, *r, *r_dot, *v, *u, *att, *cell, float(np.linalg.norm(r - z)), bound)
        for name, value in zip(TRACE_COLUMNS, row, strict=True):
            expected[name].append(value)
    return fed, expected


def random_datagrams(seed: int, n: int) -> list[bytes]:
    rng = np.random.default_rng(seed)
    out = []
    for k in range(n):
        a = tuple(float(x) for x in rng.normal(size=3))
        out.append(encode(Command(12345, k, k * 0.005, a, 0.0)))
        out.append(encode(State(12345, k, (k + 1) * 0.005, a, a, a, a, 9.81, 0)))
    return out


def flushed_once(journal: Path) -> bool:
    """Whether a journal holds a complete block of rows."""
    try:
        return bool(journal_batches(journal.read_bytes())[0])
    except RunLogError:  # not even its schema yet
        return False


def record(folder: Path, ticks: list[tuple], datagrams: list[bytes], close: bool = True) -> RunLog:
    log = RunLog(folder, "name = 'x'\n", {"scenario": "x", "dt_s": 0.005})
    for i, (tick, att, bound) in enumerate(ticks):
        log.datagram(datagrams[2 * i])
        log.datagram(memoryview(bytearray(datagrams[2 * i + 1])))  # a view, as a receive buffer is
        log.trace(tick, att, bound)
    if close:
        log.close()
    return log


def assert_rows(found: dict[str, np.ndarray], expected: dict[str, list], n: int) -> None:
    for name in TRACE_COLUMNS:
        np.testing.assert_array_equal(found[name], np.array(expected[name][:n]), err_msg=name)


def test_a_closed_log_is_a_typed_parquet_trace_and_every_datagram(tmp_path):
    n = 2 * ROW_GROUP_TICKS + 337  # two full blocks and a partial one
    ticks, expected = random_ticks(1, n)
    datagrams = random_datagrams(2, n)
    record(tmp_path, ticks, datagrams)
    assert not (tmp_path / TRACE_JOURNAL).exists()
    found = read_trace(tmp_path)
    assert len(found["t"]) == n
    assert_rows(found, expected, n)
    schema = pq.read_schema(tmp_path / TRACE_FILE)
    for field in schema:
        assert field.type == (pa.int32() if field.name in CELL_COLUMNS else pa.float64()), field
        assert field.metadata[b"unit"].decode() == TRACE_UNITS[field.name]
    assert b'"scenario": "x"' in schema.metadata[b"run"]
    assert pq.ParquetFile(tmp_path / TRACE_FILE).metadata.num_row_groups == 3
    assert read_messages(tmp_path / MESSAGE_LOG) == datagrams
    for name in (TRACE_FILE, MESSAGE_LOG):
        assert (tmp_path / name).stat().st_mode & 0o777 == 0o600


def test_an_open_log_is_read_from_its_journal_up_to_the_last_flush(tmp_path):
    n = ROW_GROUP_TICKS + 3 * FLUSH_EVERY + 57  # a row group written, three flushes after, rows since
    ticks, expected = random_ticks(3, n)
    datagrams = random_datagrams(4, n)
    log = record(tmp_path, ticks, datagrams, close=False)
    with pytest.raises(pa.ArrowInvalid):  # a Parquet file is readable once its footer is written, not before
        pq.read_table(tmp_path / TRACE_FILE)
    flushed = n - n % FLUSH_EVERY
    found = read_trace(tmp_path)
    assert len(found["t"]) == flushed
    assert_rows(found, expected, flushed)
    assert read_messages(tmp_path / MESSAGE_LOG) == datagrams[:2 * flushed]
    log.close()


@pytest.mark.parametrize("eager", [False, True])
def test_a_log_that_never_flushed_reads_as_no_rows(tmp_path, eager):
    """A run killed before its first flush leaves an empty journal (pyarrow writes the stream's schema with its
    first batch); the trace reads back with its columns and no rows, whether the Arrow writers were open or not."""
    ticks, _ = random_ticks(8, FLUSH_EVERY - 1)
    log = RunLog(tmp_path, None, {"scenario": "x"}, eager=eager)
    for tick, att, bound in ticks:
        log.trace(tick, att, bound)
    assert (tmp_path / TRACE_JOURNAL).stat().st_size == 0
    found = read_trace(tmp_path)
    assert list(found) == list(TRACE_COLUMNS) and all(len(column) == 0 for column in found.values())
    assert found["cell_i"].dtype == np.int32
    log.close()
    assert len(read_trace(tmp_path)["t"]) == FLUSH_EVERY - 1


def test_a_log_cut_anywhere_reads_back_whole_blocks(tmp_path):
    """However a dying process cut the journal and the message log, what reads back is a prefix of what was
    written, in whole flushed blocks."""
    n = 5 * FLUSH_EVERY
    ticks, expected = random_ticks(5, n)
    datagrams = random_datagrams(6, n)
    log = record(tmp_path, ticks, datagrams, close=False)
    journal = (tmp_path / TRACE_JOURNAL).read_bytes()
    messages = (tmp_path / MESSAGE_LOG).read_bytes()
    log.close()
    reader = pa.BufferReader(journal)
    pa.ipc.read_message(reader)
    schema_end = reader.tell()
    rng = np.random.default_rng(7)
    cut_folder = tmp_path / "cut"
    cut_folder.mkdir()
    for cut in rng.integers(0, len(journal), size=40):
        (cut_folder / TRACE_JOURNAL).write_bytes(journal[:cut])
        (cut_folder / TRACE_FILE).write_bytes(b"PAR1")  # the footerless start a killed run leaves
        try:
            found = read_trace(cut_folder)
        except RunLogError:  # cut inside the schema: nothing to read
            assert cut < schema_end
            continue
        rows = len(found["t"])
        assert rows % FLUSH_EVERY == 0
        assert_rows(found, expected, rows)
    for cut in rng.integers(0, len(messages), size=40):
        (cut_folder / MESSAGE_LOG).write_bytes(messages[:cut])
        got = read_messages(cut_folder / MESSAGE_LOG)
        assert got == datagrams[:len(got)] and len(got) % (2 * FLUSH_EVERY) == 0


@pytest.mark.parametrize(("content", "fragment"), [
    (b"\x00" * 64, "expected a message block header"),
    (bytes.fromhex("502a4d18") + (8).to_bytes(4, "little") + (2**31).to_bytes(4, "little") + b"\0\0\0\0",
     "expected a message block header"),  # a block said to be 2 GiB: refused before any allocation
    (bytes.fromhex("502a4d18") + (8).to_bytes(4, "little") + (100).to_bytes(4, "little")
     + (4).to_bytes(4, "little") + b"junk", "expected a zstd block"),
])
def test_a_damaged_message_log_is_one_line_naming_it(tmp_path, content, fragment):
    path = tmp_path / MESSAGE_LOG
    path.write_bytes(content)
    with pytest.raises(RunLogError, match=fragment) as info:
        read_messages(path)
    assert str(path) in str(info.value) and "\n" not in str(info.value)


def test_a_block_of_bad_msgpack_is_refused(tmp_path):
    raw = msgpack.packb({"v": 1}) + b"\xc1"  # 0xc1: never used in msgpack
    packed = pa.Codec("zstd").compress(raw, asbytes=True)
    path = tmp_path / MESSAGE_LOG
    path.write_bytes(bytes.fromhex("502a4d18") + (8).to_bytes(4, "little") + len(raw).to_bytes(4, "little")
                     + len(packed).to_bytes(4, "little") + packed)
    with pytest.raises(RunLogError, match="msgpack"):
        read_messages(path)


def test_export_writes_csv_that_reads_back_exactly(tmp_path, capsys):
    n = FLUSH_EVERY + 13
    ticks, expected = random_ticks(8, n)
    datagrams = random_datagrams(9, n)
    record(tmp_path, ticks, datagrams)
    assert cli.main(["export", str(tmp_path), "--csv"]) == 0
    with open(tmp_path / "trace.csv", newline="") as f:
        rows = list(csv.reader(f))
    assert tuple(rows[0]) == TRACE_COLUMNS and len(rows) == n + 1
    found = {name: np.array([(int if name in CELL_COLUMNS else float)(row[i]) for row in rows[1:]])
             for i, name in enumerate(TRACE_COLUMNS)}
    assert_rows(found, expected, n)
    with open(tmp_path / "commands.csv", newline="") as f:
        commands = list(csv.DictReader(f))
    with open(tmp_path / "states.csv", newline="") as f:
        states = list(csv.DictReader(f))
    assert len(commands) == len(states) == n
    sent = [decode(d) for d in datagrams[::2]]
    assert [(int(c["seq"]), float(c["t"]), float(c["a_y"])) for c in commands] == [(c.seq, c.t, c.a[1]) for c in sent]
    assert [float(s["thrust"]) for s in states] == [9.81] * n
    assert capsys.readouterr().out.splitlines() == [str(tmp_path / name)
                                                    for name in ("trace.csv", "commands.csv", "states.csv")]


@pytest.mark.parametrize("make", ["missing", "empty", "garbage"])
def test_export_of_a_bad_run_is_one_line_and_exit_2(tmp_path, capsys, make):
    folder = tmp_path / "run"
    if make != "missing":
        folder.mkdir()
    if make == "garbage":
        (folder / TRACE_FILE).write_bytes(b"not parquet at all")
    assert cli.main(["export", str(folder), "--csv"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(folder) in err[0], err


def test_a_run_killed_mid_flight_keeps_its_trace_and_messages_up_to_the_last_flush(tmp_path, double_integrator_fmu):
    """SIGKILL to a flying run (no chance to close anything) once its first flush is on disk: the trace
    reads back from the journal in whole flushed blocks, consistent with the message log."""
    scenario = tmp_path / "long.toml"
    text = (REPO / "scenarios/routes/comparison.toml").read_text()
    scenario.write_text(text.replace("duration = 80.0", "duration = 3000.0\nhold = 3000.0")
                        + f'\n[plant]\nfmu = "{double_integrator_fmu}"\n')
    out = tmp_path / "runs"
    child = subprocess.Popen([sys.executable, "-m", "planner_controller", "run", str(scenario), "--link", "inproc",
                              "--no-recording", "--out", str(out)], stdout=subprocess.DEVNULL,
                             stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + WAIT_S
        while time.monotonic() < deadline:  # the event: the journal holds a first complete block
            journals = list(out.glob(f"*/{TRACE_JOURNAL}"))
            if journals and flushed_once(journals[0]):
                break
            assert child.poll() is None, child.communicate()
            threading.Event().wait(0.01)  # polling a condition (the file), not a stand-in for synchronisation
        else:
            pytest.fail("the run never flushed")
        child.send_signal(signal.SIGKILL)
        child.communicate(timeout=WAIT_S)
    finally:
        if child.poll() is None:
            child.kill()
            child.communicate()
    assert child.returncode == -signal.SIGKILL
    folder = journals[0].parent
    trace = read_trace(folder)
    rows = len(trace["t"])
    assert rows >= FLUSH_EVERY and rows % FLUSH_EVERY == 0
    np.testing.assert_array_equal(trace["t"], np.arange(rows) * 0.005)
    messages = [decode(m) for m in read_messages(folder / MESSAGE_LOG)]
    # the log is flushed before the journal: it holds every flushed row's COMMAND and STATE (lockstep logs a
    # COMMAND once its STATE is in, so the last row's pair may still be pending)
    assert len(messages) % 2 == 0 and len(messages) >= 2 * (rows - 1)
    commands, states = messages[0::2], messages[1::2]
    assert all(isinstance(c, Command) and c.seq == k for k, c in enumerate(commands))
    assert all(isinstance(s, State) and s.seq == k for k, s in enumerate(states))
    shared = min(rows, len(commands))
    np.testing.assert_array_equal(np.array([c.a for c in commands[:shared]]),
                                  np.column_stack([trace[f"ua_{a}"][:shared] for a in "xyz"]))
    assert not (folder / "metrics.json").exists()  # killed: nothing ran after the kill


@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
def test_the_message_log_holds_each_tick_s_command_as_sent(tmp_path, double_integrator_fmu, mode):
    """Over UDP the log keeps the bytes the transport had in hand: in both clock modes, COMMAND k carries the
    trace's u_a of tick k, and the STATEs follow in order."""
    scenario = load(REPO / "scenarios/routes/01_straight.toml")
    plant = dataclasses.replace(scenario.plant, fmu=double_integrator_fmu)
    scenario = dataclasses.replace(scenario, plant=plant,
                                   run=dataclasses.replace(scenario.run, duration=2.0, mode=mode))
    result = runtime.run_route(scenario, tmp_path, figures=False)
    assert result.fault is None, result.fault
    trace = read_trace(result.folder)
    messages = [decode(m) for m in read_messages(result.folder / MESSAGE_LOG)]
    commands = [m for m in messages if isinstance(m, Command)]
    states = [m for m in messages if isinstance(m, State)]
    assert [c.seq for c in commands] == list(range(len(trace["t"])))
    np.testing.assert_array_equal(np.array([c.a for c in commands]),
                                  np.column_stack([trace[f"ua_{a}"] for a in "xyz"]))
    seqs = [s.seq for s in states]
    if mode == "lockstep":
        assert seqs == list(range(len(commands))) and messages[0::2] == commands  # each COMMAND, then its STATE
    else:  # the plant streams; the loop keeps those newer than the last it took
        assert len(seqs) > 1 and all(a < b for a, b in zip(seqs, seqs[1:], strict=False))
