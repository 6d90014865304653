"""Where the realtime loop's lateness comes from: each tick's lateness beside what was going on at the time.

A realtime tick k is due at t0 + k dt (monotonic clock); it is late by the time between that deadline and the
moment the control step can start (the wait has returned, the GIL is held again, the STATEs waiting on the
socket are taken). Three things besides the operating system's own wake-up latency make it late, and each is
recorded per tick here:

- the garbage collector: a collection in either thread (the control loop's or the planner's) holds the GIL
  for its whole pause. `gc.callbacks` reports each one; a tick notes the oldest generation collected since the
  previous tick and the pause time;
- the GIL hand-over: while the 10 Hz planner thread replans, the control thread that wakes must wait for
  the planner to drop the GIL (up to the switch interval, or the length of a C call that holds it). The
  planner thread says when it is busy (`PlannerThread.busy`); a tick notes whether it was at the wake-up;
- allocations: they cost through the collector (a young collection every 700 net container allocations),
  which is what the first item counts.

The samples go into arrays sized for the run (grown if it runs longer), so recording a tick allocates
nothing. `summary()` is the `lateness` table of metrics.json: the percentiles, the ten worst ticks with what
was going on, and the same percentiles over the ticks with and without a collection or a busy planner. The
operating system's share is what is left when neither was going on; `python -m bench.realtime` measures the
host's own floor (a bare loop of the same period) beside it.
"""

from __future__ import annotations

import gc
import math
import time
from typing import Any

import numpy as np

WORST = 10  # ticks listed in the summary
PERCENTILES = ((50.0, "p50_ms"), (90.0, "p90_ms"), (99.0, "p99_ms"), (99.9, "p99_9_ms"))
NO_GC = -1  # gc generation of a tick during which no collection ran


def percentiles_ms(samples_s: np.ndarray) -> dict[str, float | None]:
    """p50, p90, p99, p99.9 and max of durations given in seconds, in milliseconds (None without samples)."""
    if len(samples_s) == 0:
        return {**{name: None for _, name in PERCENTILES}, "max_ms": None}
    found = np.percentile(samples_s, [q for q, _ in PERCENTILES]) * 1000.0
    return {**{name: float(v) for (_, name), v in zip(PERCENTILES, found, strict=True)},
            "max_ms": float(samples_s.max() * 1000.0)}


class LatenessLog:
    """Per-tick lateness of the realtime loop, the collector's activity and the planner's state (module
    docstring). `start()` hooks gc.callbacks, `stop()` unhooks; `tick()` once per tick from the control loop."""

    def __init__(self, expected_ticks: int) -> None:
        size = max(16, expected_ticks)
        self.lateness = np.zeros(size)  # s, past the tick's deadline
        self.t = np.zeros(size)  # s, the tick's simulated time
        self.gc_generation = np.full(size, NO_GC, dtype=np.int8)  # oldest generation collected since the last tick
        self.gc_pause = np.zeros(size)  # s, collector pauses since the last tick
        self.planner_busy = np.zeros(size, dtype=bool)  # the planner thread was replanning at the wake-up
        self.count = 0
        self.collections = [0, 0, 0]  # collections per generation during the loop
        self._generation = NO_GC
        self._pause = 0.0
        self._gc_started = 0.0

    @property
    def samples(self) -> np.ndarray:
        """s, the lateness of every tick recorded so far."""
        return self.lateness[:self.count]

    def start(self) -> None:
        gc.callbacks.append(self._on_gc)

    def stop(self) -> None:
        if self._on_gc in gc.callbacks:
            gc.callbacks.remove(self._on_gc)

    def _on_gc(self, phase: str, info: dict[str, int]) -> None:
        if phase == "start":
            self._gc_started = time.perf_counter()
            return
        generation = info["generation"]
        self._pause += time.perf_counter() - self._gc_started
        self._generation = max(self._generation, generation)
        self.collections[generation] += 1

    def tick(self, t: float, lateness: float, planner_busy: bool) -> None:
        """Record the tick at simulated time `t` (s), `lateness` (s) past its deadline."""
        n = self.count
        if n == len(self.lateness):
            self._grow()
        self.t[n] = t
        self.lateness[n] = lateness
        self.planner_busy[n] = planner_busy
        self.gc_generation[n], self._generation = self._generation, NO_GC
        self.gc_pause[n], self._pause = self._pause, 0.0
        self.count = n + 1

    def _grow(self) -> None:
        size = 2 * len(self.lateness)
        for name in ("lateness", "t", "gc_generation", "gc_pause", "planner_busy"):
            old = getattr(self, name)
            new = np.full(size, NO_GC, dtype=old.dtype) if name == "gc_generation" else np.zeros(size, old.dtype)
            new[:len(old)] = old
            setattr(self, name, new)

    def summary(self) -> dict[str, Any]:
        """metrics.json's `lateness`: percentiles (ms), the WORST ticks (latest first) with what was going
        on, the percentiles over ticks with a collection / a busy planner / neither, the collections."""
        n = self.count
        late = self.lateness[:n]
        gen = self.gc_generation[:n]
        busy = self.planner_busy[:n]
        collected = gen != NO_GC
        order = np.argsort(-late, kind="stable")[:WORST]
        worst = [{"tick": int(i), "t_s": float(self.t[i]), "lateness_ms": float(late[i] * 1000.0),
                  "gc_generation": None if gen[i] == NO_GC else int(gen[i]),
                  "gc_pause_ms": float(self.gc_pause[i] * 1000.0), "planner_busy": bool(busy[i])} for i in order]
        groups = {"gc": collected, "planner_busy": busy & ~collected, "neither": ~busy & ~collected}
        pauses = self.gc_pause[:n][collected]
        return {
            "ticks": n,
            **percentiles_ms(late),
            "worst": worst,
            "by_cause": {name: {"ticks": int(mask.sum()), **percentiles_ms(late[mask])}
                         for name, mask in groups.items()},
            "gc_collections": list(self.collections),
            "gc_pause_max_ms": float(pauses.max() * 1000.0) if len(pauses) else 0.0,
        }


def wait_until(deadline: float, spin: float) -> None:
    """Return at `deadline` (time.monotonic() s): sleep to `spin` s before it, then spin on the clock. A sleep
    wakes late by the kernel's timer slack (50 us by default) and the scheduler's wake-up latency; a spin
    holds the CPU and the GIL instead, so `spin` stays below the switch interval (the planner thread would take
    the GIL back in the middle of a longer spin)."""
    remaining = deadline - spin - time.monotonic()
    if remaining > 0.0:
        time.sleep(remaining)
    while time.monotonic() < deadline:
        pass


def expected_ticks(duration: float, dt: float) -> int:
    """Ticks of a realtime run of `duration` (s) at `dt` (s), with one to spare."""
    return math.ceil(duration / dt) + 1
