"""Realtime lateness of the surveillance mission, quiet and beside two CPU hogs, each beside its floor.

The flight: `scenarios/surveillance.toml` in `--mode realtime` against its own plant process, cut to
FLIGHT_S of wall time (the mission needs about 173 s: the cut run ends as a timeout, which is not what is
measured). Printed: the tick lateness p50, p99 and max of its metrics.json, and p99 over the ticks during
which the collector ran, the planner thread was replanning, or neither (realtime_timing.py).

The floor, measured in the same conditions just before: a bare loop of the same period on absolute
deadlines, with no planner or control step, waiting each tick on an idle socket's receive (the loop's wait
before this change), with time.sleep to the deadline
or with time.sleep to a moment before it and a spin on the clock to the deadline (the realtime loop's wait,
runtime.REALTIME_SPIN_S), and the latter again beside a Python thread that never lets go of the GIL of its
own accord (what the control loop meets while the planner replans: the GIL's hand-over at the loop's switch
interval). The loaded rounds start two child processes that spin on a core each (the hogs),
and stop them after. The machine's load average at the start is printed: on a shared machine "quiet" only
means no hogs of ours.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from planner_controller.flight import runtime
from planner_controller.flight.realtime_timing import percentiles_ms, wait_until
from planner_controller.scenario import REPO_ROOT, load
from protocol.transport import UdpEndpoint

SURVEILLANCE = REPO_ROOT / "scenarios" / "surveillance.toml"
FLIGHT_S = 30.0  # s of realtime flight per round
FLOOR_S = 8.0  # s of each bare loop
HOGS = 2
HOG = "while True: pass"


def sleep_loop(period: float, seconds: float, spin: float) -> np.ndarray:
    """Lateness (s) of a bare loop on deadlines t0 + k period: sleep to `spin` s before each, then spin."""
    ticks = int(seconds / period)
    late = np.empty(ticks)
    t0 = time.monotonic() + period
    for k in range(ticks):
        deadline = t0 + k * period
        wait_until(deadline, spin)
        late[k] = time.monotonic() - deadline
    return late


def poll_loop(period: float, seconds: float) -> np.ndarray:
    """Lateness (s) of a bare loop that waits for each deadline on an idle socket's receive (the realtime
    loop's wait before, which the socket's millisecond timeout rounds up)."""
    ticks = int(seconds / period)
    late = np.empty(ticks)
    with UdpEndpoint() as endpoint:
        t0 = time.monotonic() + period
        for k in range(ticks):
            deadline = t0 + k * period
            while endpoint.recv_until(deadline) is not None:
                pass
            late[k] = time.monotonic() - deadline
    return late


@contextmanager
def gil_holder() -> Iterator[None]:
    """A Python thread that computes without a pause beside the caller (a planner that never ends its
    replan), with the realtime loop's GIL switch interval."""
    stop = threading.Event()

    def work() -> None:
        while not stop.is_set():
            sum(range(1000))

    switch = sys.getswitchinterval()
    sys.setswitchinterval(runtime.REALTIME_SWITCH_INTERVAL_S)
    thread = threading.Thread(target=work, daemon=True)
    thread.start()
    try:
        yield
    finally:
        stop.set()
        thread.join()
        sys.setswitchinterval(switch)


@contextmanager
def hogs(count: int) -> Iterator[list[subprocess.Popen]]:
    """`count` child processes that each spin on a core; stopped (by their pid) on exit."""
    procs = [subprocess.Popen([sys.executable, "-c", HOG]) for _ in range(count)]
    try:
        yield procs
    finally:
        for proc in procs:
            proc.kill()
        for proc in procs:
            proc.wait()


def flight(out: Path, seconds: float) -> dict:
    """metrics.json of a realtime surveillance flight cut to `seconds` of flight."""
    s = load(SURVEILLANCE)
    s = dataclasses.replace(s, run=dataclasses.replace(s.run, mode="realtime", duration=seconds))
    result = runtime.run_route(s, out, mode="realtime", figures=False)
    if result.fault is not None:  # a plant starved of the CPU for a second: the ticks flown until then still count
        print(f"    the flight ended early: {result.fault}")
    return json.loads((result.folder / "metrics.json").read_text())


def fmt(ms: float | None) -> str:
    return "   n/a" if ms is None else f"{ms:6.2f}"


def round_of(label: str, out: Path, flight_s: float, floor_s: float, period: float) -> dict:
    floors = {"socket receive to the deadline (before)": percentiles_ms(poll_loop(period, floor_s)),
              "sleep": percentiles_ms(sleep_loop(period, floor_s, 0.0)),
              "sleep+spin": percentiles_ms(sleep_loop(period, floor_s, runtime.REALTIME_SPIN_S))}
    with gil_holder():
        floors["sleep+spin, a thread holding the GIL"] = percentiles_ms(
            sleep_loop(period, floor_s, runtime.REALTIME_SPIN_S))
    print(f"  {label}:")
    m = flight(out, flight_s)
    late = m["lateness"]
    if late is None or not late["ticks"]:
        print("    no tick flown")
        return {"floor": floors, "flight": late}
    for name, f in floors.items():
        print(f"    floor, bare loop, {name:<36} p50 {fmt(f['p50_ms'])}   p99 {fmt(f['p99_ms'])}   "
              f"max {fmt(f['max_ms'])} ms")
    print(f"    surveillance realtime ({late['ticks']} ticks){'':<26} p50 {fmt(late['p50_ms'])}   p99 "
          f"{fmt(late['p99_ms'])}   max {fmt(late['max_ms'])} ms   (p99.9 {fmt(late['p99_9_ms'])})")
    causes = late["by_cause"]
    print("      p99 by what was going on: " + "   ".join(
        f"{name} {fmt(c['p99_ms']).strip()} ms ({c['ticks']} ticks)" for name, c in causes.items()))
    worst = late["worst"][0]
    print(f"      worst tick {worst['tick']} at {worst['t_s']:.2f} s: {worst['lateness_ms']:.2f} ms, gc generation "
          f"{worst['gc_generation']}, planner busy {worst['planner_busy']}; collections {late['gc_collections']}")
    return {"floor": floors, "flight": late}


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(prog="python -m bench.realtime", description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=FLIGHT_S, help=f"realtime flight per round ({FLIGHT_S:g} s)")
    args = p.parse_args(argv)
    period = load(SURVEILLANCE).run.dt
    load1, load5, _ = os.getloadavg()
    print(f"realtime lateness, surveillance cut to {args.seconds:g} s, dt {period * 1000:g} ms (load average "
          f"{load1:.1f} / {load5:.1f} at the start; a shared machine):")
    found = {}
    with tempfile.TemporaryDirectory() as tmp:
        found["quiet"] = round_of("quiet (no hogs of ours)", Path(tmp), args.seconds, FLOOR_S, period)
        with hogs(HOGS):
            found["hogs"] = round_of(f"with {HOGS} CPU hogs", Path(tmp), args.seconds, FLOOR_S, period)
    return found


if __name__ == "__main__":
    main()
