"""The exit code of a flown run, from its status (exits.py): the table the command line documents."""

from __future__ import annotations

import pytest

from planner_controller import cli, exits
from planner_controller.exits import ExitStatus, exit_code

FAULTS = (ExitStatus.NAN_VALUE, ExitStatus.PLANT_LOST, ExitStatus.PLANT_ERROR, ExitStatus.PLANNER_ERROR,
          ExitStatus.INTERNAL_ERROR)


@pytest.mark.parametrize("status", list(ExitStatus))
def test_each_status_has_the_documented_code(status):
    fault = "it failed" if status in FAULTS else None
    expected = {ExitStatus.GOAL: 0, ExitStatus.HELD_SAFE: 0, ExitStatus.BAD_INPUT: 2,
                ExitStatus.INTERRUPTED: 130}.get(status, 3 if status in FAULTS else 1)
    assert exit_code(status, fault) == expected


def test_a_fault_message_makes_an_unfinished_run_a_fault_and_bad_input_stays_bad_input():
    assert exit_code(ExitStatus.TIMEOUT, "plant lost") == exits.EXIT_FAULT
    assert exit_code(ExitStatus.BAD_INPUT, "FMU refused") == exits.EXIT_BAD_INPUT
    assert exit_code(ExitStatus.INTERRUPTED, "interrupted by the user") == exits.EXIT_INTERRUPTED


def test_the_command_line_returns_the_codes_of_exits():
    assert (cli.EXIT_OK, cli.EXIT_BAD_INPUT, cli.EXIT_INTERRUPTED) == (0, 2, 130) == (
        exits.EXIT_OK, exits.EXIT_BAD_INPUT, exits.EXIT_INTERRUPTED)
