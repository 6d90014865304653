"""Where a local cluster's worker processes come from: a fork server.

A fork server is one clean process, started once per process, that imports the workers' modules
(WORKER_MODULES) and then forks each worker from its single thread. Forking the command's own process instead
copies the locks its other threads hold at that moment (Dask's event loop and offload threads, a progress bar's
monitor, pyarrow's preload, a module being imported) into the child, where no thread will ever release them: a
tune worker in the test suite once waited on one for good (futex_wait). A spawned worker is safe too, but
imports everything again, for every worker.

`start()` is cheap and does not wait: the command line calls it before it imports the studies, so the server
imports the workers' modules on the other core while this process imports its own. At this process's exit
`stop()` ends the server and its resource tracker and reaps both (so the workers' CPU time, which the server
reaps, counts in this process's children, as a forked worker's did); they would end by themselves once this
process had gone. This module imports nothing but the standard library.
"""

from __future__ import annotations

import atexit
import multiprocessing
import multiprocessing.forkserver
import multiprocessing.resource_tracker

WORKER_MODULES = (  # what a worker's tasks import, loaded once by the server: the three studies bring the engine,
    # distributed, the flight and the plant with them; pyarrow is the run log's, imported at its first flush
    "planner_controller.studies.experiments", "planner_controller.studies.tune", "planner_controller.studies.sweep",
    "pyarrow.parquet",
)


def available() -> bool:
    """Whether this platform has fork servers (POSIX); elsewhere workers are spawned."""
    return "forkserver" in multiprocessing.get_all_start_methods()


def start() -> None:
    """Start this process's fork server now, loading WORKER_MODULES, unless it runs already; nothing where
    there is none. A later cluster's workers fork from it."""
    global _stop_at_exit
    if available():
        multiprocessing.get_context("forkserver").set_forkserver_preload(list(WORKER_MODULES))
        multiprocessing.forkserver.ensure_running()
        if not _stop_at_exit:
            atexit.register(stop)
            _stop_at_exit = True


def stop() -> None:
    """End this process's fork server and the resource tracker that it started beside it, if they run, and
    wait for both; a later start() starts them again. Through the standard library's own stops
    (ForkServer._stop and ResourceTracker._stop, what its tests use): it has no public ones. Unreaped, the
    tracker outlived this process for a moment, and stayed a zombie under an init that reaps nothing."""
    for owner, name in ((multiprocessing.forkserver, "_forkserver"),
                        (multiprocessing.resource_tracker, "_resource_tracker")):
        ending = getattr(getattr(owner, name, None), "_stop", None)
        if ending is not None:
            ending()


_stop_at_exit = False  # whether stop() is registered to run at exit
