"""Where a local cluster's worker processes come from: a fork server.

A fork server is one clean process, started once per process, that imports the workers' modules
(WORKER_MODULES) and then forks each worker from its single thread. Forking the command's own process instead
copies the locks its other threads hold at that moment (Dask's event loop and offload threads, a progress bar's
monitor, pyarrow's preload, a module being imported) into the child, where no thread will ever release them: a
tune worker in the test suite once waited on one for good (futex_wait). A spawned worker is safe too, but
imports everything again, for every worker.

`start()` is cheap and does not wait: the command line calls it before it imports the studies, so the server
imports the workers' modules on the other core while this process imports its own. The server ends when this
process does. This module imports nothing but the standard library.
"""

from __future__ import annotations

import multiprocessing
import multiprocessing.forkserver

WORKER_MODULES = (  # what a worker's tasks import: loaded once, by the server
    "distributed", "planner_controller.studies.engine", "planner_controller.studies.tune",
    "planner_controller.studies.sweep", "planner_controller.studies.experiments", "plant_fmu.plant",
    "pyarrow.parquet",
)


def available() -> bool:
    """Whether this platform has fork servers (POSIX); elsewhere workers are spawned."""
    return "forkserver" in multiprocessing.get_all_start_methods()


def start() -> None:
    """Start this process's fork server now, loading WORKER_MODULES, unless it runs already; nothing where
    there is none. A later cluster's workers fork from it."""
    if available():
        multiprocessing.get_context("forkserver").set_forkserver_preload(list(WORKER_MODULES))
        multiprocessing.forkserver.ensure_running()
