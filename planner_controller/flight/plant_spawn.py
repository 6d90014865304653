"""Starting a plant process's interpreter ahead of its settings, so that it boots while the controller does.

A plant's start-up is mostly the import of fmpy and numpy. `spawn()` starts `python -m plant_fmu --args-stdin`,
which imports them and then waits on its stdin for its command line; `hand_over()` sends that command line and
the link key down the pipe, and the plant goes on as if they had been its arguments (plant_fmu.__main__).
runtime.PlantProcess starts every plant this way. The command line goes one better: `spawn_spare()`, before it
imports anything heavy, starts a spare interpreter, which the run's PlantProcess then takes over (`take_spare()`)
once the scenario has said which FMU, mode and names to serve. The spare's stdin is its lifeline, as for any
plant started here: when this process closes its end (`discard_spare()`) or dies, the spare exits.

This module imports nothing but the standard library: the command line imports it before numpy.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

ARGS_STDIN = "--args-stdin"  # the plant's flag: read the command line from stdin (plant_fmu.__main__)
ARGS_LENGTH_BYTES = 4  # big-endian length of the JSON command line that comes first down the pipe
STOP_TIMEOUT_S = 5.0  # s for a discarded spare to exit once its stdin has ended

Spawned = tuple[subprocess.Popen, int]  # the plant's interpreter, and our end of its stdin pipe (its lifeline)

_spare: Spawned | None = None


def spawn() -> Spawned:
    """Start `python -m plant_fmu --args-stdin`, stdout and stderr piped (text), stdin a pipe only we hold."""
    their_end, lifeline = os.pipe()  # not inheritable: no other child holds the plant's lifeline
    try:
        proc = subprocess.Popen([sys.executable, "-m", "plant_fmu", ARGS_STDIN], stdin=their_end,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    except BaseException:
        os.close(lifeline)
        raise
    finally:
        os.close(their_end)
    return proc, lifeline


def encode_args(args: list[str]) -> bytes:
    """A command line as the plant reads it from stdin: its length, then a JSON array of strings."""
    body = json.dumps(args).encode("utf-8")
    return len(body).to_bytes(ARGS_LENGTH_BYTES, "big") + body


def hand_over(lifeline: int, args: list[str], key: bytes | None) -> None:
    """Send a spawned plant its command line and, after it, the link key (for `--key-stdin` in `args`).
    BrokenPipeError if the plant has exited already."""
    data = encode_args(args) + (key or b"")
    while data:  # a pipe takes 64 KiB at once; a longer command line waits for the plant to read
        data = data[os.write(lifeline, data):]


def spawn_spare() -> None:
    """Start the spare plant interpreter that the next PlantProcess of this process will take over."""
    global _spare
    if _spare is None:
        _spare = spawn()


def take_spare() -> Spawned | None:
    """The spare interpreter (it is the caller's from now on), or None if there is none."""
    global _spare
    spare, _spare = _spare, None
    return spare


def discard_spare() -> None:
    """Stop the spare if nothing took it: its stdin ends, on which it exits 0; then reap it."""
    spare = take_spare()
    if spare is None:
        return
    proc, lifeline = spare
    os.close(lifeline)
    try:
        proc.communicate(timeout=STOP_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.communicate()
