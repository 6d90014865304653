import atexit
import os
import sys
import threading

from planner_controller.cli import main


def working_threads() -> list[threading.Thread]:
    """Threads besides this one that the interpreter's exit would wait for."""
    return [t for t in threading.enumerate() if t is not threading.current_thread() and t.is_alive() and not t.daemon]


code = main()
if sys.argv[1:2] == ["run"] and not working_threads():
    # A run has closed its files, stopped its plant and flushed its recording by now: run the exit handlers, then
    # leave without the interpreter's teardown of numpy, pyarrow and the rest, which comes after the last tick
    # (bench/startup.py), as the plant does (plant_fmu/__main__.py). A thread still working gets the ordinary exit.
    atexit._run_exitfuncs()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)
sys.exit(code)
