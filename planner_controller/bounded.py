"""Caps on the work a mission specification can cost, and a forked child process that enforces them.

Two constructions grow without bound on a short hostile input: Spot's LTL-to-Büchi translation (a formula
over a dozen requests can run for minutes) and the determinisation of the local specification (the subset
construction is exponential: `(e|a)* e (e|a)` repeated 22 times fills gigabytes). Neither library can be
interrupted from Python, so `run_capped` runs such work in a forked child under a wall-time cap and a memory
cap (RLIMIT_AS), kills it when the time is up, and hands back its result (or its exception) through a pipe.
The caps on the size of the result (Büchi or DFA states) are checked by the callers on what comes back.

Every cap has a default and an environment variable that raises it (`CAPS`); an exceeded cap is a
`CapExceeded` whose one-line message names the cap, its value and the variable.
"""

from __future__ import annotations

import math
import os
import pickle
import resource
import select
import signal
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any


class CapExceeded(ValueError):
    """Work that went past one of its caps, or a cap variable that is not a number > 0 (one line).

    `subject` says whose construction it was: "formula" or "local" (the mission key to blame).
    """

    def __init__(self, message: str, subject: str):
        super().__init__(message)
        self.subject = subject


@dataclass(frozen=True)
class Cap:
    """A limit on one construction, with a default and the environment variable that overrides it."""

    variable: str  # environment variable that overrides the default
    default: float  # in `unit`
    unit: str  # "s", "states" or "MiB"
    what: str  # what is capped, for messages
    subject: str = ""  # "formula" or "local": the construction capped ("" for the memory cap, shared)

    def value(self) -> float:
        """The cap in force: the environment variable if set, else the default."""
        text = os.environ.get(self.variable)
        if text is None:
            return self.default
        try:
            value = float(text)
        except ValueError:
            value = math.nan
        if not (math.isfinite(value) and value > 0):
            raise CapExceeded(f"environment variable {self.variable}: expected a number > 0 ({self.unit}), "
                              f"found {text!r}", self.subject)
        return value

    def shown(self) -> str:
        """The cap in force, as a user would write it."""
        value = self.value()
        return f"{int(value)}" if value == int(value) else f"{value:g}"

    def exceeded(self, found: str, subject: str = "") -> CapExceeded:
        return CapExceeded(f"{self.what} went past its cap of {self.shown()} {self.unit} ({found}); "
                           f"set the environment variable {self.variable} to raise it", subject or self.subject)

    def check(self, count: int, how: str = "") -> None:
        """Raise CapExceeded if `count` (of `unit`) is above the cap; `how` says how it was counted."""
        if count > self.value():
            raise self.exceeded(f"{how}{count} {self.unit}")


SPOT_SECONDS = Cap("PLANNER_SPOT_TIMEOUT_S", 30.0, "s", "Spot's translation of the mission formula", "formula")
SPOT_STATES = Cap("PLANNER_SPOT_MAX_STATES", 5000, "states", "the Büchi automaton of the mission formula",
                  "formula")
LOCAL_SECONDS = Cap("PLANNER_LOCAL_TIMEOUT_S", 10.0, "s", "the construction of the local specification's DFA",
                    "local")
LOCAL_STATES = Cap("PLANNER_LOCAL_MAX_STATES", 5000, "states", "the DFA of the local specification", "local")
PRODUCT_EDGES = Cap("PLANNER_MAX_PRODUCT_EDGES", 5_000_000, "edges",
                    "the product automaton ((global request cells + 1)^2 x Büchi states)", "formula")
FIELD_CELLS = Cap("PLANNER_MAX_FIELD_CELLS", 64_000_000, "cells", "the transition system's distance fields "
                  "((global request cells + 1) x grid cells)", "formula")
MEMORY = Cap("PLANNER_SPEC_MEMORY_MB", 2048, "MiB", "the memory of a formula translation or DFA construction")
CAPS = (SPOT_SECONDS, SPOT_STATES, LOCAL_SECONDS, LOCAL_STATES, PRODUCT_EDGES, FIELD_CELLS, MEMORY)

_READ = 1 << 16  # bytes per read from the child's pipe


def _address_space() -> int | None:
    """This process's virtual memory size (bytes), or None where /proc is not there."""
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[0]) * resource.getpagesize()
    except (OSError, ValueError, IndexError):
        return None


def _child(work: Callable[[], Any], seconds: float, memory: Cap, out: int, mask: set) -> None:
    """In the forked child: cap the address space, do the work, send back ('ok', result) or ('error', exc)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)  # Ctrl-C ends the child with the parent, silently
    signal.signal(signal.SIGALRM, signal.SIG_DFL)  # and so does its own alarm, should the parent be killed
    signal.pthread_sigmask(signal.SIG_SETMASK, mask)  # the parent's mask, as it was before the fork
    signal.alarm(math.ceil(seconds) + 1)
    used = _address_space()
    if used is not None:
        soft, hard = resource.getrlimit(resource.RLIMIT_AS)
        limit = used + int(memory.value() * 2**20)
        if soft != resource.RLIM_INFINITY:
            limit = min(limit, soft)
        resource.setrlimit(resource.RLIMIT_AS, (limit, hard))
    try:
        reply = ("ok", work())
    except MemoryError:
        reply = ("memory", None)
    except Exception as exc:  # handed to the parent, which raises it
        reply = ("error", exc)
    try:
        data = pickle.dumps(reply)
    except Exception as exc:  # an exception that does not pickle: its type and message do
        data = pickle.dumps(("error", RuntimeError(f"{type(reply[1]).__name__}: {reply[1]} ({exc})")))
    with os.fdopen(out, "wb") as f:
        f.write(data)


def run_capped(work: Callable[[], Any], seconds: Cap, memory: Cap = MEMORY) -> Any:
    """work() run in a forked child within `seconds` of wall time and `memory` of address space.

    Returns what it returns, raises what it raises (both must pickle), or raises CapExceeded when a cap is
    hit. The child shares nothing with the caller afterwards: its result comes back pickled through a pipe.
    """
    limit = seconds.value()
    memory.value()  # a bad variable fails here, in the caller, not in the child
    read_end, write_end = os.pipe()
    # A Ctrl-C that lands while os.fork() runs its after-fork hooks is swallowed there ("Exception ignored"):
    # hold SIGINT back over the fork, and let it through once the child is known and can be ended.
    mask = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        pid = os.fork()
    except BaseException:
        signal.pthread_sigmask(signal.SIG_SETMASK, mask)
        os.close(read_end)
        os.close(write_end)
        raise
    if pid == 0:  # the child never returns into the caller's stack
        code = 0
        try:
            os.close(read_end)
            _child(work, limit, memory, write_end, mask)
        except BaseException:  # whatever happens, the child must end here
            code = 1
        finally:
            os._exit(code)
    os.close(write_end)
    chunks: list[bytes] = []
    deadline = time.monotonic() + limit
    finished = False
    try:
        signal.pthread_sigmask(signal.SIG_SETMASK, mask)  # a Ctrl-C held back during the fork is raised here
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                break
            ready, _, _ = select.select([read_end], [], [], left)
            if not ready:
                continue
            chunk = os.read(read_end, _READ)
            if not chunk:
                finished = True
                break
            chunks.append(chunk)
    finally:
        os.close(read_end)
        if not finished:
            os.kill(pid, signal.SIGKILL)
        _, status = os.waitpid(pid, 0)
    if not finished:
        raise seconds.exceeded(f"still running after {limit:g} s")
    if not chunks:
        code = os.waitstatus_to_exitcode(status)
        how = f"signal {-code}" if code < 0 else f"exit code {code}"
        raise memory.exceeded(f"{seconds.what} ended with {how} and no result, most likely out of memory",
                              seconds.subject)
    kind, value = pickle.loads(b"".join(chunks))
    if kind == "memory":
        raise memory.exceeded(f"{seconds.what} ran out of memory", seconds.subject)
    if kind == "error":
        raise value
    return value
