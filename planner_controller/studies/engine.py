"""The engine that flies many runs: Dask distributed, on this machine or on a cluster of machines.

An `Engine` is a Dask client. By default it starts a `LocalCluster` of worker processes on 127.0.0.1 (one
thread each, no dashboard), so it needs no set-up; given a scheduler address (`tcp://HOST:PORT`, see the
README's "Sweeps on several machines") it uses the workers of that cluster instead. Tasks go to the workers
with a priority (Dask starts the highest first: the callers give long runs and the runs a sequential sweep
waits on a higher one), and a task that was running on a worker that died is run again on another.

Each worker owns its plant processes (`WorkerPlants`: one per FMU, reused across the worker's lockstep runs,
as a plant process is stateless between sessions). The `Plants` worker plugin makes them when the worker
starts and stops them when it stops; a task borrows a set with `borrowed_plants()` (a worker running
several tasks at once, `dask worker --nthreads N`, lends each its own set). `fly` is one lockstep run, shared
by the `experiments` jobs (batch.py) and the `sweep` points, over one of two links (`LINKS`): "udp", against
the borrowed plant process of its FMU, or "inproc" (`BATCH_LINK`, the batch default), the FMU stepped in the
worker's own process (planner_controller/flight/inproc.py), where no plant process is started at all: the worker
loads each FMU once and its later runs reuse it, reset by each session's HELLO as a plant process resets its
FMU between sessions. Both links fly the same run and write the same trace (tests/test_batch_links.py); in
process a tick skips the socket round trip and the codec (`python -m bench.experiments`). A worker's plants are
started on a run's first request, so a batch flown in process never starts one.
"""

from __future__ import annotations

import logging
import signal
import threading
import time
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Any

import dask
from distributed import Client, Future, LocalCluster, WorkerPlugin, get_worker

from planner_controller.exits import ExitStatus
from planner_controller.flight import runtime
from planner_controller.scenario import Scenario
from planner_controller.studies import forkserver
from protocol.auth import new_key

if TYPE_CHECKING:
    from planner_controller.flight.inproc import InprocClient

LOCKSTEP = "lockstep"
PLUGIN_NAME = "planner_controller-plants"
MAX_LOCAL_WORKERS = 256  # processes of a local cluster, each with its plants: more would exhaust the machine
CONNECT_TIMEOUT_S = 10.0  # s to reach a scheduler given with --scheduler
FAULTS = (ExitStatus.PLANT_LOST, ExitStatus.PLANT_ERROR)  # the plant of such a run is replaced
# A local cluster's housekeeping, which costs CPU for every second it runs, idle or not: each worker's
# statistical profiler (a stack sample every 10 ms, for a dashboard we do not start), the event loops' 20 ms
# tick watch and the 0.5 s resource monitor. Off or slowed: an idle 2-worker cluster's processes went from
# about 0.11 to 0.03 CPU seconds per second on this 2-core machine, on a run's whole wall time. Work stealing
# is off too: a worker has one thread and takes a task when it is free (the scheduler queues the rest), so
# there is nothing to steal, only the scheduler's balancing pass to pay. A local cluster's workers have no
# memory limit (LOCAL_MEMORY_LIMIT), which stops each nanny's and worker's memory monitor (psutil every 0.1 s):
# with both, `experiments --quick`'s main process took 1.9-2.0 s of CPU instead of 2.3-2.4 s (load 4-6).
QUIET = {"distributed.worker.profile.enabled": False, "distributed.admin.tick.interval": "1s",
         "distributed.admin.system-monitor.interval": "5s", "distributed.scheduler.work-stealing": False}
LOCAL_MEMORY_LIMIT = 0  # no limit: a run takes about 260 MB, far below what a worker could be given
LINKS = runtime.LINKS  # how a batch run reaches its plant: a worker's plant process, or in the worker's process
BATCH_LINK = "inproc"  # the link of `experiments` and `sweep` unless told otherwise (`run` keeps UDP)


class EngineError(RuntimeError):
    """The engine could not start or lost its workers; the message is one line."""


class EngineInputError(EngineError, ValueError):
    """A bad engine argument: a worker count below 1, a scheduler that cannot be reached."""


class WorkerPlants:
    """A worker's plant processes, one per FMU, each reused across the worker's runs; and for the in-process
    link, its loaded FMUs, one per FMU and name map, reused in the same way (`inproc`).

    A plant exits by itself after `IDLE_TIMEOUT_S` without a message (so none outlives a worker that died);
    one that has been idle for half of that, or has exited, is replaced before its next run, so a run never
    meets a plant on its way out. A worker flies several FMUs, so one of its plants can idle for minutes.
    """

    IDLE_TIMEOUT_S = 60.0  # s

    def __init__(self) -> None:
        self._plants: dict[Path, tuple[runtime.PlantProcess, tuple[str, int]]] = {}
        self._used: dict[Path, float] = {}  # s, monotonic time each plant last finished a run
        self._inproc: dict[tuple, InprocClient] = {}  # (FMU, name map) -> the FMU loaded in this process

    def address(self, fmu: Path) -> tuple[str, int]:
        """The address of a live plant for `fmu`, started (or replaced) if needed."""
        entry = self._plants.get(fmu)
        stale = time.monotonic() - self._used.get(fmu, 0.0) > self.IDLE_TIMEOUT_S / 2
        if entry is not None and (stale or entry[0].proc is None or entry[0].proc.poll() is not None):
            self.discard(fmu)
            entry = None
        if entry is None:
            process = runtime.PlantProcess(fmu, LOCKSTEP, idle_timeout=self.IDLE_TIMEOUT_S, key=new_key())
            entry = self._plants[fmu] = (process, process.start())
        return entry[1]

    def key(self, fmu: Path) -> bytes | None:
        """The link key of the plant for `fmu` (after `address`)."""
        return self._plants[fmu][0].key

    def used(self, fmu: Path) -> None:
        """Note that the plant of `fmu` just finished a run."""
        self._used[fmu] = time.monotonic()

    def discard(self, fmu: Path) -> None:
        """Stop the plant of `fmu` (after a fault, or before replacing it)."""
        entry = self._plants.pop(fmu, None)
        if entry is not None:
            entry[0].stop()

    def inproc(self, fmu: Path, variables: Mapping[str, str]) -> InprocClient | None:
        """The FMU `fmu` with name map `variables` loaded in this process, loaded on its first run and reused
        by the next ones (a session's HELLO resets it: the runs fly as on a fresh instance, bit for bit);
        None when it cannot be loaded (the run loads it itself, and its folder says why)."""
        key = (fmu, tuple(sorted(variables.items())))
        if key not in self._inproc:
            from planner_controller.flight.inproc import InprocClient
            from plant_fmu.plant import PlantError

            try:
                self._inproc[key] = InprocClient(fmu, variables)
            except PlantError:
                return None
        return self._inproc[key]

    def discard_inproc(self, fmu: Path, variables: Mapping[str, str]) -> None:
        """Free the loaded FMU of `fmu` (after a fault: the next run loads a fresh one)."""
        client = self._inproc.pop((fmu, tuple(sorted(variables.items()))), None)
        if client is not None:
            client.close()

    def close(self) -> None:
        for fmu in list(self._plants):
            self.discard(fmu)
        for client in self._inproc.values():
            client.close()
        self._inproc.clear()


def fly(scenario: Scenario, out: Path, fmu: Path, figures: bool, link: str = BATCH_LINK) -> runtime.RunResult:
    """One lockstep run of `scenario` into `out` on `fmu`, in a task on a worker: in this process (link
    "inproc", on this worker's loaded `fmu`), or against this worker's plant process of `fmu` (link "udp");
    either is replaced after a fault."""
    if link not in LINKS:
        raise EngineInputError(f"--link: expected one of {', '.join(LINKS)}, found {link!r}")
    with borrowed_plants() as plants:
        if link == "inproc":
            variables = scenario.plant.variables
            client = plants.inproc(fmu, variables) if fmu.is_file() else None
            result = runtime.run_route(scenario, out, mode=LOCKSTEP, fmu=fmu, figures=figures, link=link,
                                       inproc=client)
            if result.status in FAULTS:
                plants.discard_inproc(fmu, variables)
            return result
        address = plants.address(fmu)
        result = runtime.run_route(scenario, out, mode=LOCKSTEP, plant=address, figures=figures,
                                   key=plants.key(fmu))
        if result.status in FAULTS:
            plants.discard(fmu)
        else:
            plants.used(fmu)
    return result


class Plants(WorkerPlugin):
    """Worker plugin: the worker's sets of plant processes, stopped with the worker.

    `ignore_sigint` (the local cluster's workers): Ctrl-C in the terminal reaches every process of its group;
    the workers and the plants they start ignore it, and the client stops them in order.
    """

    name = PLUGIN_NAME

    def __init__(self, ignore_sigint: bool = False):
        self.ignore_sigint = ignore_sigint
        self._free: list[WorkerPlants] = []
        self._all: list[WorkerPlants] = []
        self._lock = threading.Lock()

    def setup(self, worker: Any) -> None:
        if self.ignore_sigint and threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGINT, signal.SIG_IGN)  # inherited by the plant processes

    def teardown(self, worker: Any) -> None:
        with self._lock:
            sets, self._all, self._free = self._all, [], []
        for plants in sets:
            plants.close()

    @contextmanager
    def borrow(self) -> Iterator[WorkerPlants]:
        with self._lock:
            if self._free:
                plants = self._free.pop()
            else:
                plants = WorkerPlants()
                self._all.append(plants)
        try:
            yield plants
        finally:
            with self._lock:
                self._free.append(plants)

    def __getstate__(self) -> dict[str, Any]:  # sent to every worker: only the setting travels
        return {"ignore_sigint": self.ignore_sigint}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__init__(**state)


@contextmanager
def borrowed_plants() -> Iterator[WorkerPlants]:
    """In a task on a worker: a set of plant processes of this worker's, for this task alone."""
    plugin: Plants = get_worker().plugins[PLUGIN_NAME]
    with plugin.borrow() as plants:
        yield plants


class Engine:
    """A Dask client with the `Plants` plugin on every worker; a context manager that closes what it opened.

    `scheduler`: the address of a running scheduler (its workers are used, and left running); otherwise a
    local cluster of `workers` processes is started, and stopped on exit.
    """

    def __init__(self, workers: int | None = None, scheduler: str | None = None):
        self.cluster: LocalCluster | None = None
        if scheduler is not None:
            try:
                self.client = Client(scheduler, timeout=CONNECT_TIMEOUT_S)
            except (OSError, TimeoutError, ValueError) as exc:
                reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
                raise EngineInputError(f"--scheduler: expected a reachable Dask scheduler, found {scheduler!r} "
                                       f"({reason})") from None
        else:
            if isinstance(workers, bool) or not isinstance(workers, int) or not 1 <= workers <= MAX_LOCAL_WORKERS:
                raise EngineInputError(f"--workers: expected an integer in [1, {MAX_LOCAL_WORKERS}], found {workers!r}")
            # Workers fork from a fork server (forkserver.py), or are spawned where there is none. No dashboard;
            # the scheduler's other HTTP routes (health, metrics) on a free port of 127.0.0.1.
            method = "forkserver" if forkserver.available() else "spawn"
            with dask.config.set({"distributed.worker.multiprocessing-method": method, **QUIET}):
                forkserver.start()  # started already by the command line, or now
                self.cluster = LocalCluster(
                    n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1",
                    memory_limit=LOCAL_MEMORY_LIMIT, dashboard_address=None, silence_logs=logging.ERROR,
                    scheduler_kwargs={"dashboard": False, "dashboard_address": "127.0.0.1:0"})
                self.client = Client(self.cluster)
        self.client.register_plugin(Plants(ignore_sigint=self.cluster is not None), name=PLUGIN_NAME)

    @property
    def workers(self) -> int:
        """Worker threads the cluster has now (at least 1, for the callers' arithmetic)."""
        info = self.client.scheduler_info(n_workers=-1)["workers"].values()
        return max(1, sum(w.get("nthreads", 1) for w in info))

    def submit(self, function: Callable, *args: Any, key: str, priority: float = 0.0) -> Future:
        """Run function(*args) on a worker; `key` names the task (one key, one result), higher priority first."""
        return self.client.submit(function, *args, key=key, priority=priority, pure=False)

    def map(self, function: Callable, items: Sequence[Any]) -> list[Any]:
        """[function(item) for item in items], on the workers, in input order."""
        futures = self.client.map(function, items, pure=False)
        try:
            return self.client.gather(futures)
        finally:
            self.client.cancel(futures)

    def cancel(self, futures: Iterable[Future]) -> None:
        self.client.cancel(list(futures))

    def close(self) -> None:
        self.client.close()
        if self.cluster is not None:
            self.cluster.close()

    def __enter__(self) -> Engine:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
