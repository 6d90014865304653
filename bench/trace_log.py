"""What recording a run costs per tick and on disk: the binary run folder beside the text one it replaced.

1. Per tick, on the same seeded stream of ticks and datagrams: the old way (the baseline, rebuilt here as it
   was: a tuple per row, `repr()` per float through csv.writer, both messages encoded again for the message
   log, files flushed every FLUSH_EVERY rows) against RunLog (a row into the preallocated block, the
   datagram bytes in hand appended, blocks written at the flush points: journal, row groups, zstd blocks),
   and RunLog fed messages encoded for it, as over the in-process link. REPEATS interleaved rounds of TICKS
   ticks, medians.
2. On disk: the surveillance mission flown in lockstep over UDP, no figures, no recording: trace.parquet and
   the run folder beside their targets (5 MB and 10 MB), and beside the CSV the old format wrote (the
   trace's CSV export, and the message log's bytes uncompressed); the log's blocks through zstd (RunLog's
   codec) and gzip, size and time.
"""

from __future__ import annotations

import csv
import gzip
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import pyarrow as pa

from planner_controller.control.controller import Tick
from planner_controller.flight import runtime
from planner_controller.flight.export import export_csv
from planner_controller.flight.runlog import FLUSH_EVERY, MESSAGE_LOG, TRACE_FILE, ZSTD_LEVEL, RunLog, read_messages
from planner_controller.scenario import load
from protocol.codec import encode
from protocol.messages import Command, State

REPO = Path(__file__).resolve().parent.parent
SCENARIO = REPO / "scenarios" / "surveillance.toml"
TICKS = 20_000  # per round (100 s of a 200 Hz run)
REPEATS = 5
TRACE_TARGET_MB = 5.0
FOLDER_TARGET_MB = 10.0
FIGURES = (".png", ".svg", ".pdf", ".gif", ".rrd")  # drawn from the folder after the run, not the record


def stream(seed: int, n: int) -> list[tuple[Tick, tuple, float, Command, State, bytes, bytes]]:
    """n ticks with their attitude and bound, the COMMAND and STATE of each, and their datagram bodies."""
    rng = np.random.default_rng(seed)
    out = []
    for k in range(n):
        z, v, r, r_dot, u = (rng.normal(size=3) for _ in range(5))
        att = tuple(float(a) for a in rng.normal(size=3) * 0.1)
        tick = Tick(k * 0.005, z, v, r, r_dot, u, (int(k // 400), 3, 1), k // 400)
        command = Command(0x1234, k, tick.t, tuple(float(a) for a in u), 0.0)
        state = State(0x1234, k, tick.t + 0.005, tuple(float(a) for a in r), tuple(float(a) for a in r_dot), att,
                      (0.01, 0.02, 0.03), 9.81, 0)
        out.append((tick, att, 1.2, command, state, encode(command), encode(state)))
    return out


def old_way(folder: Path, ticks: list) -> float:
    """The recording as it was (trace.csv + messages.msgpack); seconds for all ticks."""
    started = time.perf_counter()
    with open(folder / "trace.csv", "w", newline="") as trace_file, open(folder / "messages.msgpack", "wb") as log:
        writer = csv.writer(trace_file)
        for rows, (tick, att, bound, command, state, _, _) in enumerate(ticks, 1):
            log.write(encode(command))
            row = (tick.t, *tick.z, *tick.r, *tick.r_dot, *tick.v, *tick.u_a, *att, *tick.cell, tick.error, bound)
            writer.writerow([repr(float(x)) for x in row])
            log.write(encode(state))
            if rows % FLUSH_EVERY == 0:
                trace_file.flush()
                log.flush()
    return time.perf_counter() - started


def new_way(folder: Path, ticks: list, in_hand: bool = True) -> float:
    """RunLog, fed the bytes in hand (a UDP link) or messages encoded for it (the in-process link); seconds
    for all ticks, closing included."""
    started = time.perf_counter()
    log = RunLog(folder)
    for tick, att, bound, command, state, sent, received in ticks:
        log.trace(tick, att, bound)
        log.datagram(sent if in_hand else encode(command))
        log.datagram(received if in_hand else encode(state))
    log.close()
    return time.perf_counter() - started


def new_way_encoding(folder: Path, ticks: list) -> float:
    return new_way(folder, ticks, in_hand=False)


def compare_codecs(bodies: list[bytes]) -> dict[str, tuple[float, float]]:
    """The message log's blocks (2 * FLUSH_EVERY datagrams each) compressed by RunLog's zstd and by gzip (the
    standard library's choice): MB and seconds each."""
    blocks = [b"".join(bodies[i:i + 2 * FLUSH_EVERY]) for i in range(0, len(bodies), 2 * FLUSH_EVERY)]
    zstd = pa.Codec("zstd", ZSTD_LEVEL)
    found = {}
    for name, compress in ((f"zstd level {ZSTD_LEVEL} (RunLog)", lambda b: zstd.compress(b, asbytes=True)),
                           ("gzip level 6", lambda b: gzip.compress(b, 6))):
        started = time.perf_counter()
        size = sum(len(compress(block)) for block in blocks)
        found[name] = (size / 1e6, time.perf_counter() - started)
    return found


def folder_bytes(folder: Path) -> int:
    return sum(p.stat().st_size for p in folder.iterdir() if p.is_file() and p.suffix not in FIGURES)


def main() -> dict[str, float]:
    ticks = stream(1, TICKS)
    ways = (old_way, new_way, new_way_encoding)
    times: dict[str, list[float]] = {way.__name__: [] for way in ways}
    with tempfile.TemporaryDirectory() as out:
        for i in range(REPEATS):
            for way in ways:
                folder = Path(out) / f"{way.__name__}-{i}"
                folder.mkdir()
                times[way.__name__].append(way(folder, ticks))
    old_us, new_us, inproc_us = (statistics.median(times[way.__name__]) / TICKS * 1e6 for way in ways)
    print(f"recording per tick ({TICKS} ticks, medians of {REPEATS} interleaved rounds):")
    print(f"  old way: csv.writer + repr, messages encoded again (baseline)   {old_us:6.2f} us")
    print(f"  RunLog: preallocated block, bytes in hand, Parquet/zstd blocks   {new_us:6.2f} us   "
          f"({old_us / new_us:.1f}x less)")
    print(f"  RunLog, messages encoded for it (the in-process link)            {inproc_us:6.2f} us   "
          f"({old_us / inproc_us:.1f}x less)")

    scenario = load(SCENARIO)
    with tempfile.TemporaryDirectory() as out:
        result = runtime.run_route(scenario, Path(out), figures=False)
        folder = result.folder
        trace_mb = (folder / TRACE_FILE).stat().st_size / 1e6
        folder_mb = folder_bytes(folder) / 1e6
        messages_mb = (folder / MESSAGE_LOG).stat().st_size / 1e6
        bodies = read_messages(folder / MESSAGE_LOG)
        raw_messages_mb = sum(len(m) for m in bodies) / 1e6
        codecs = compare_codecs(bodies)
        export_csv(folder)
        csv_mb = (folder / "trace.csv").stat().st_size / 1e6
    old_folder_mb = folder_mb - trace_mb - messages_mb + csv_mb + raw_messages_mb
    print(f"run folder of {SCENARIO.name} ({result.metrics['sim_time_s']:.1f} s simulated, {result.metrics['ticks']} "
          f"ticks, lockstep over UDP, no figures, no recording.rrd):")
    print(f"  trace.parquet          {trace_mb:6.2f} MB   target <= {TRACE_TARGET_MB:.0f} MB   "
          f"(its CSV export: {csv_mb:.2f} MB, {csv_mb / trace_mb:.1f}x)")
    print(f"  messages.msgpack.zst   {messages_mb:6.2f} MB   (uncompressed: {raw_messages_mb:.2f} MB, "
          f"{raw_messages_mb / messages_mb:.1f}x)")
    print(f"  run folder             {folder_mb:6.2f} MB   target <= {FOLDER_TARGET_MB:.0f} MB   "
          f"(with the CSV trace and the plain log: {old_folder_mb:.2f} MB)")
    print("  the message log's blocks (1 s of messages each) through two codecs:")
    for name, (mb, seconds) in codecs.items():
        print(f"    {name:<28} {mb:6.2f} MB   {seconds * 1e3:6.0f} ms for the whole log")
    return {"old_us": old_us, "new_us": new_us, "inproc_us": inproc_us, "trace_mb": trace_mb,
            "folder_mb": folder_mb, "csv_mb": csv_mb}


if __name__ == "__main__":
    main()
