"""How a run ends: why it stopped (`ExitStatus`) and the process exit code a command returns.

The command line and the studies (tune, sweep, experiments, replay, export) return the same codes:

| code | name | when |
|---|---|---|
| 0 | `EXIT_OK` | the run completed (the command did what it was asked) |
| 1 | `EXIT_INCOMPLETE` | the run ended without completing (time limit, collision); some run of a study failed |
| 2 | `EXIT_BAD_INPUT` | bad input: a scenario, an FMU, an argument (one line on stderr) |
| 3 | `EXIT_FAULT` | a fault: the plant was lost or failed, the planner raised, a worker died |
| 130 | `EXIT_INTERRUPTED` | interrupted (Ctrl-C, SIGINT: 128 + 2, as a shell reports it); the run folder is kept |

This module imports nothing of the package, so every layer may import it.
"""

from __future__ import annotations

from enum import Enum

EXIT_OK, EXIT_INCOMPLETE, EXIT_BAD_INPUT, EXIT_FAULT = 0, 1, 2, 3
EXIT_INTERRUPTED = 130  # 128 + SIGINT, as a shell reports a command Ctrl-C stopped


class ExitStatus(Enum):
    """Why a run stopped; checked first in every iteration of the loop."""

    RUNNING = "running"
    GOAL = "goal"  # the route's last cell reached and held
    HELD_SAFE = "held_safe"  # a mission with only a safety obligation left held until the duration ended
    TIMEOUT = "timeout"  # the scenario's duration elapsed first
    COLLISION = "collision"  # the vehicle entered an obstacle cell or left the grid
    NAN_VALUE = "nan_value"  # the plant returned a non-finite state
    PLANT_LOST = "plant_lost"  # the plant stopped answering
    PLANT_ERROR = "plant_error"  # the plant ended the session or failed
    PLANNER_ERROR = "planner_error"  # the planner raised: the run stopped on the next tick
    INTERRUPTED = "interrupted"  # the user stopped the run
    BAD_INPUT = "bad_input"  # the plant, its FMU or the run's parameters were refused at start
    INTERNAL_ERROR = "internal_error"  # an exception of ours (a bug) ended the run

    @property
    def completed(self) -> bool:
        return self in (ExitStatus.GOAL, ExitStatus.HELD_SAFE)


def exit_code(status: ExitStatus, fault: str | None) -> int:
    """The exit code of a flown run that stopped with `status` (`fault`: the run's fault message, if any)."""
    if status is ExitStatus.BAD_INPUT:
        return EXIT_BAD_INPUT
    if status is ExitStatus.INTERRUPTED:
        return EXIT_INTERRUPTED
    if fault:
        return EXIT_FAULT
    return EXIT_OK if status.completed else EXIT_INCOMPLETE
