"""The realtime loop's lateness record (realtime_timing.py) and its metrics.json table: shapes, orderings and
attributions checked against an independent computation on seeded samples; no timing assertions."""

from __future__ import annotations

import dataclasses
import gc
import json
import threading
import time

import numpy as np
import pytest

from planner_controller.flight import runtime
from planner_controller.flight.planner_thread import PlannerThread
from planner_controller.flight.realtime_timing import NO_GC, WORST, LatenessLog, expected_ticks, wait_until
from planner_controller.plan import PlanUpdate
from planner_controller.scenario import load
from tests.test_inproc import L_TURN

PERCENTILE_KEYS = ("p50_ms", "p90_ms", "p99_ms", "p99_9_ms", "max_ms")
WORST_KEYS = {"tick", "t_s", "lateness_ms", "gc_generation", "gc_pause_ms", "planner_busy"}


def check_table(late: dict, ticks: int) -> None:
    """The shape and orderings every `lateness` table has."""
    assert late["ticks"] == ticks
    values = [late[k] for k in PERCENTILE_KEYS]
    assert all(isinstance(v, float) for v in values)
    assert values == sorted(values)  # p50 <= p90 <= p99 <= p99.9 <= max
    worst = late["worst"]
    assert len(worst) == min(WORST, ticks)
    assert all(set(w) == WORST_KEYS for w in worst)
    assert [w["lateness_ms"] for w in worst] == sorted((w["lateness_ms"] for w in worst), reverse=True)
    assert worst[0]["lateness_ms"] == late["max_ms"]
    assert len({w["tick"] for w in worst}) == len(worst)
    assert sum(c["ticks"] for c in late["by_cause"].values()) == ticks
    assert len(late["gc_collections"]) == 3


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_the_table_is_the_samples_percentiles_and_their_worst_ticks(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(50, 3000))
    late = rng.exponential(0.0002, n)
    busy = rng.random(n) < 0.1
    log = LatenessLog(expected_ticks(n * 0.005 / 4, 0.005))  # too small on purpose: it grows
    for k in range(n):
        log.tick(k * 0.005, float(late[k]), bool(busy[k]))
    table = log.summary()
    check_table(table, n)
    for q, key in ((50, "p50_ms"), (90, "p90_ms"), (99, "p99_ms"), (99.9, "p99_9_ms")):
        assert table[key] == pytest.approx(np.percentile(late, q) * 1000.0)
    expected = sorted(range(n), key=lambda i: -late[i])[:WORST]  # the oracle: a plain sort of the ticks
    assert [w["tick"] for w in table["worst"]] == expected
    assert [w["planner_busy"] for w in table["worst"]] == [bool(busy[i]) for i in expected]
    assert [w["t_s"] for w in table["worst"]] == pytest.approx([i * 0.005 for i in expected])
    assert table["by_cause"]["planner_busy"]["ticks"] == busy.sum()  # no collection was reported
    assert table["by_cause"]["gc"]["ticks"] == 0 and table["by_cause"]["gc"]["p99_ms"] is None


def test_a_collection_between_two_ticks_is_the_second_tick_s_with_its_generation():
    log = LatenessLog(8)
    was_frozen = gc.get_freeze_count()
    gc.disable()  # only the collections this test makes
    log.start()
    try:
        log.tick(0.0, 0.001, False)
        gc.collect(1)
        log.tick(0.005, 0.003, True)
        log.tick(0.010, 0.002, False)
        gc.collect(0)
        gc.collect(2)
        log.tick(0.015, 0.004, False)
    finally:
        log.stop()
        gc.enable()
    gc.collect(0)  # after stop: not counted
    assert list(log.gc_generation[:log.count]) == [NO_GC, 1, NO_GC, 2]
    assert log.collections[1] >= 1 and log.collections[2] >= 1
    table = log.summary()
    check_table(table, 4)
    assert [w["tick"] for w in table["worst"]] == [3, 1, 2, 0]
    assert [w["gc_generation"] for w in table["worst"]] == [2, 1, None, None]
    assert table["worst"][0]["gc_pause_ms"] > 0.0 and table["worst"][2]["gc_pause_ms"] == 0.0
    assert table["by_cause"]["gc"]["ticks"] == 2 and table["by_cause"]["neither"]["ticks"] == 2
    assert log._on_gc not in gc.callbacks and gc.get_freeze_count() == was_frozen


def test_wait_until_never_returns_before_its_deadline():
    for spin in (0.0, 0.0003):
        for ahead in (-0.001, 0.0, 0.0001, 0.002):
            deadline = time.monotonic() + ahead
            wait_until(deadline, spin)
            assert time.monotonic() >= deadline


class BusyProbe:
    """A planner whose update looks at the thread's `busy` flag while it runs."""

    finished = False
    holding = False

    def __init__(self) -> None:
        self.thread: PlannerThread | None = None
        self.seen: list[bool] = []
        self.done = threading.Event()

    def update(self, t, z, r):
        self.seen.append(self.thread.busy)
        self.done.set()
        return PlanUpdate(((0, 0, 0),), 1.0, 0.6, "receding_horizon")

    def events(self):
        return []


def test_the_planner_thread_is_busy_during_an_update_only():
    probe = BusyProbe()
    thread = PlannerThread(probe, period=0.001)
    probe.thread = thread
    thread.set_state(0.0, [0.5, 0.5, 0.5], [0.5, 0.5, 0.5])
    assert thread.busy is False
    thread.start()
    assert probe.done.wait(10.0)
    thread.wait_for(0, timeout=10.0)
    thread.stop()
    assert probe.seen and all(probe.seen)
    assert thread.busy is False and thread.error is None


def test_a_realtime_run_writes_the_lateness_table_and_undoes_its_freeze(tmp_path):
    scenario = load(L_TURN)
    scenario = dataclasses.replace(scenario, run=dataclasses.replace(scenario.run, duration=2.0, mode="realtime"))
    frozen = gc.get_freeze_count()
    result = runtime.run_route(scenario, tmp_path, figures=False)
    assert result.fault is None, result.fault
    assert gc.get_freeze_count() == frozen  # gc.freeze() of the loop was undone
    m = json.loads((result.folder / "metrics.json").read_text())
    late = m["lateness"]
    check_table(late, m["ticks"])
    assert late["p50_ms"] == pytest.approx(m["lateness_p50_ms"])
    assert late["p99_ms"] == pytest.approx(m["lateness_p99_ms"])
    assert all(0 <= w["tick"] < m["ticks"] for w in late["worst"])
    assert all(w["t_s"] == pytest.approx(w["tick"] * scenario.run.dt) for w in late["worst"])


def test_a_lockstep_run_has_no_lateness_table(tmp_path, quadrotor_fmu):
    result = runtime.run_route(load(L_TURN), tmp_path, fmu=quadrotor_fmu, figures=False, link="inproc")
    m = json.loads((result.folder / "metrics.json").read_text())
    assert m["lateness"] is None and m["lateness_p99_ms"] is None
