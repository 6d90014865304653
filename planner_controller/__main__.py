import sys

# A run's plant interpreter is started first of all, before this one imports the command line and builds its
# parser (plant_spawn.py): its boot (numpy, fmpy) is the longer path to the first tick. Which runs start a
# plant is argparse's to say, later: this is a guess from the raw arguments, which cli.main corrects (it
# starts the spare a run needs and discards one it does not). "--p" and "--l" begin --plant and --link, which
# argparse accepts abbreviated; --help needs no plant.
if sys.argv[1:2] == ["run"] and not any(arg.startswith(("--p", "--l", "-h", "--h")) for arg in sys.argv[2:]):
    from planner_controller.flight import plant_spawn

    plant_spawn.spawn_spare()

import atexit  # noqa: E402
import os  # noqa: E402
import threading  # noqa: E402

from planner_controller.cli import main  # noqa: E402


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
