"""The step library: one FMI 2.0 co-simulation step (fmi2SetReal, fmi2DoStep, fmi2GetReal) in one call from
Python, through the FMU's own functions (fmi2_step.c). plant_fmu/build.py compiles it into LIBRARY beside the
FMUs (`make fmu`); `step_function()` loads it, or says it is not there (the plant then makes the three calls
through fmpy, as before: the same calls, in the same order, with the same statuses)."""

from __future__ import annotations

import ctypes
from collections.abc import Callable
from functools import cache
from pathlib import Path

SOURCE = Path(__file__).resolve().with_name("fmi2_step.c")
# one name on every platform (ctypes loads a shared library by any name), the one the Makefile knows
LIBRARY = Path(__file__).resolve().parents[2] / "build" / "native" / "libfmi2_step.so"
ABI = 1  # FMI2_STEP_ABI of fmi2_step.c: a library of another layout is not used
CALLS = ("fmi2SetReal", "fmi2DoStep", "fmi2GetReal")  # StepArgs.call - 1 -> the call it made last


class StepArgs(ctypes.Structure):
    """fmi2_step.c's step_args: the FMU's three functions, its instance, and the arrays a step reads and fills."""

    _fields_ = [("set_real", ctypes.c_void_p), ("do_step", ctypes.c_void_p), ("get_real", ctypes.c_void_p),
                ("component", ctypes.c_void_p), ("in_vr", ctypes.c_void_p), ("n_in", ctypes.c_size_t),
                ("in_values", ctypes.c_void_p), ("out_vr", ctypes.c_void_p), ("n_out", ctypes.c_size_t),
                ("out_values", ctypes.c_void_p), ("call", ctypes.c_int)]


@cache
def step_function() -> Callable[[int, float, float], int] | None:
    """fmi2_step(address of a StepArgs, t, dt) -> the status of the last call made; None when LIBRARY is not
    built, cannot be loaded, or is of another ABI."""
    try:
        library = ctypes.CDLL(str(LIBRARY))
        abi, step = library.fmi2_step_abi, library.fmi2_step
    except (OSError, AttributeError):
        return None
    abi.argtypes, abi.restype = [], ctypes.c_int
    if abi() != ABI:
        return None
    step.argtypes, step.restype = [ctypes.c_void_p, ctypes.c_double, ctypes.c_double], ctypes.c_int
    return step
