"""One FMI 2.0 co-simulation FMU behind the variable contract of shared/DESIGN.md ("FMU contract").

The contract names are ``ax_cmd``, ``ay_cmd``, ``az_cmd`` (required inputs, m/s^2), ``yaw_cmd`` (optional input,
rad), ``x``, ``y``, ``z``, ``vx``, ``vy``, ``vz`` (required outputs) and ``phi``, ``theta``, ``psi``, ``p``, ``q``,
``r``, ``thrust`` (optional outputs). An FMU exported from another tool can use other names: a name map
``{contract name: FMU name}`` binds them. Every call into the FMU goes through :meth:`Plant._call`, which raises
:class:`FmuCallError` naming the call, its status and the FMU's last log message.
"""

from __future__ import annotations

import collections
import ctypes
import shutil
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import (
    FMU2Slave,
    fmi2CallbackAllocateMemoryTYPE,
    fmi2CallbackFreeMemoryTYPE,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
    fmi2FMUstate,
    fmi2Real,
    fmi2ValueReference,
)

REQUIRED_INPUTS = ("ax_cmd", "ay_cmd", "az_cmd")
OPTIONAL_INPUTS = ("yaw_cmd",)
REQUIRED_OUTPUTS = ("x", "y", "z", "vx", "vy", "vz")
OPTIONAL_OUTPUTS = ("phi", "theta", "psi", "p", "q", "r", "thrust")
#: Parameters that carry the initial state, in the order of InitialState's fields.
INITIAL_STATE_PARAMETERS = ("x0", "y0", "z0", "vx0", "vy0", "vz0", "psi0")
STATUS_LABELS = ("ok", "warning", "discard", "error", "fatal", "pending")


class PlantError(Exception):
    """Base of every error raised by the plant wrapper."""


class FmuLoadError(PlantError):
    """The file is not an FMU this wrapper can run (missing, unreadable, not FMI 2.0 co-simulation)."""


class MissingVariables(PlantError):
    """The FMU lacks required contract variables (after the name map)."""

    def __init__(self, path: Path, missing: Sequence[str]):
        self.path = path
        self.missing = tuple(missing)
        super().__init__(f"{path}: FMU lacks required variable(s): {', '.join(self.missing)}")


class UnknownParameter(PlantError):
    """A parameter override names no parameter of the FMU."""


class FmuCallError(PlantError):
    """An FMI call returned an error status."""

    def __init__(self, call: str, status: int, message: str = ""):
        self.call = call
        self.status = status
        label = STATUS_LABELS[status] if 0 <= status < len(STATUS_LABELS) else "illegal status"
        detail = f": {message}" if message else ""
        super().__init__(f"{call} returned {label} ({status}){detail}")


@dataclass(frozen=True)
class InitialState:
    """Where a run starts."""

    pos: tuple[float, float, float] = (0.0, 0.0, 0.0)  # m, world frame
    vel: tuple[float, float, float] = (0.0, 0.0, 0.0)  # m/s
    yaw: float = 0.0  # rad

    def parameters(self) -> dict[str, float]:
        """The values of INITIAL_STATE_PARAMETERS."""
        return dict(zip(INITIAL_STATE_PARAMETERS, (*self.pos, *self.vel, self.yaw), strict=True))


@dataclass(frozen=True)
class PlantState:
    """The plant's outputs at time t; optional outputs an FMU lacks read 0."""

    t: float  # s
    pos: tuple[float, float, float]  # m
    vel: tuple[float, float, float]  # m/s
    att: tuple[float, float, float]  # rad: phi, theta, psi
    rates: tuple[float, float, float]  # rad/s: p, q, r
    thrust: float  # N


@dataclass(frozen=True)
class Binding:
    """Which FMU variable serves each contract name, with its value reference."""

    inputs: dict[str, int] = field(default_factory=dict)
    outputs: dict[str, int] = field(default_factory=dict)
    names: dict[str, str] = field(default_factory=dict)  # contract name -> FMU variable name

    @property
    def variables(self) -> tuple[str, ...]:
        """The contract names that are bound."""
        return tuple(self.names)


def bind(path: Path, model_description: Any, variables: Mapping[str, str] | None = None) -> Binding:
    """Bind the contract's names to the FMU's variables, through the name map where given."""
    names = dict(variables or {})
    unknown = sorted(set(names) - set(REQUIRED_INPUTS + OPTIONAL_INPUTS + REQUIRED_OUTPUTS + OPTIONAL_OUTPUTS))
    if unknown:
        raise PlantError(f"{path}: name map has key(s) that are not contract variables: {', '.join(unknown)}")
    by_name = {v.name: v for v in model_description.modelVariables}
    binding = Binding()
    missing = []
    for group, causality, required, optional in (
        (binding.inputs, "input", REQUIRED_INPUTS, OPTIONAL_INPUTS),
        (binding.outputs, "output", REQUIRED_OUTPUTS, OPTIONAL_OUTPUTS),
    ):
        for name in required + optional:
            fmu_name = names.get(name, name)
            var = by_name.get(fmu_name)
            usable = var is not None and var.type == "Real" and var.causality == causality
            if usable:
                group[name] = var.valueReference
                binding.names[name] = fmu_name
            elif name in required:
                missing.append(name if fmu_name == name else f"{name} (mapped to {fmu_name})")
    if missing:
        raise MissingVariables(path, missing)
    return binding


class Plant:
    """One instance of an FMU, stepped with held inputs; reusable across runs through :meth:`reset`."""

    def __init__(self, path: str | Path, variables: Mapping[str, str] | None = None, instance_name: str = "plant"):
        self.path = Path(path)
        if not self.path.is_file():
            raise FmuLoadError(f"{self.path}: FMU file not found")
        try:
            md = read_model_description(str(self.path), validate=False)
        except Exception as exc:  # fmpy raises plain Exceptions for every kind of bad archive
            raise FmuLoadError(f"{self.path}: not a readable FMU ({exc})") from exc
        if md.fmiVersion != "2.0" or md.coSimulation is None:
            raise FmuLoadError(f"{self.path}: expected an FMI 2.0 co-simulation FMU, found FMI {md.fmiVersion}"
                               f"{' without co-simulation' if md.coSimulation is None else ''}")
        self.model_name: str = md.modelName
        self.guid: str = md.guid
        self.fmi_version: str = md.fmiVersion
        self.binding = bind(self.path, md, variables)
        self._parameters = {v.name: v.valueReference for v in md.modelVariables
                            if v.causality == "parameter" and v.type == "Real"}
        self._log: collections.deque[str] = collections.deque(maxlen=8)
        self._unzip_dir = extract(str(self.path))
        try:
            self._fmu = FMU2Slave(guid=md.guid, unzipDirectory=self._unzip_dir,
                                  modelIdentifier=md.coSimulation.modelIdentifier, instanceName=instance_name)
        except Exception as exc:  # fmpy raises plain Exceptions, e.g. no binary for this platform
            shutil.rmtree(self._unzip_dir, ignore_errors=True)
            raise FmuLoadError(f"{self.path}: cannot load the FMU's binary ({exc})") from None
        self._initialized = False  # the FMU went through initialization: terminate it at close
        self._touched = False  # reset() has begun setting the FMU up since instantiation
        self._closed = False
        self._callbacks = self._make_callbacks()
        try:
            self._call("instantiate", callbacks=self._callbacks)
        except FmuCallError:
            raise
        except Exception as exc:  # fmpy raises a plain Exception when fmi2Instantiate returns NULL
            shutil.rmtree(self._unzip_dir, ignore_errors=True)
            raise FmuLoadError(f"{self.path}: fmi2Instantiate failed ({exc}; {'; '.join(self._log) or 'no log'})") \
                from None

        inputs = self.binding.inputs
        self._in_names = tuple(inputs)
        self._in_vr = (fmi2ValueReference * len(inputs))(*inputs.values())
        self._in_val = (fmi2Real * len(inputs))()
        outputs = self.binding.outputs
        self._out_index = {name: i for i, name in enumerate(outputs)}
        self._out_vr = (fmi2ValueReference * len(outputs))(*outputs.values())
        self._out_val = (fmi2Real * len(outputs))()
        self._has_yaw = "yaw_cmd" in inputs
        self._out_layout = tuple(self._out_index.get(name, -1) for name in REQUIRED_OUTPUTS + OPTIONAL_OUTPUTS)

    # ---- the one choke point for calls into the FMU ----

    def _call(self, name: str, *args: Any, **kwargs: Any) -> Any:
        try:
            return getattr(self._fmu, name)(*args, **kwargs)
        except FMICallException as exc:
            message = self._log[-1] if self._log else ""
            raise FmuCallError(exc.function, exc.status, message) from None
        except OSError as exc:  # the shared library could not be loaded or crashed on entry
            raise FmuCallError(name, 4, str(exc)) from None

    def _make_callbacks(self) -> fmi2CallbackFunctions:
        from fmpy.fmi2 import calloc, free
        from fmpy.logging import addLoggerProxy

        def logger(env: Any, instance: bytes, status: int, category: bytes, message: bytes) -> None:
            self._log.append(message.decode("utf-8", "replace"))

        callbacks = fmi2CallbackFunctions()
        callbacks.logger = fmi2CallbackLoggerTYPE(logger)
        callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        addLoggerProxy(ctypes.byref(callbacks))
        return callbacks

    @property
    def log_messages(self) -> tuple[str, ...]:
        """The FMU's most recent log messages."""
        return tuple(self._log)

    # ---- life cycle ----

    def reset(self, start_time: float = 0.0, parameters: Mapping[str, float] | None = None,
              initial: InitialState | None = None) -> PlantState:
        """Start a run: reset the instance, set parameters and the initial state, initialize.

        ``initial`` needs the FMU parameters x0, y0, z0, vx0, vy0, vz0 (psi0 where yaw is nonzero).
        """
        values = dict(parameters or {})
        if initial is not None:
            for name, value in initial.parameters().items():
                if name in self._parameters:
                    values[name] = value
                elif value != 0.0:
                    raise UnknownParameter(f"{self.path}: FMU has no parameter {name} to set the initial state")
        unknown = sorted(set(values) - set(self._parameters))
        if unknown:
            raise UnknownParameter(f"{self.path}: FMU has no parameter(s) {', '.join(unknown)}")
        if self._touched:  # a run, or a start-up that failed half-way (fmi2Reset brings both back)
            self._call("reset")
        self._touched = True
        self._call("setupExperiment", startTime=start_time)
        if values:
            self._call("setReal", [self._parameters[n] for n in values], list(values.values()))
        self._initialized = False
        self._call("enterInitializationMode")
        self._call("exitInitializationMode")
        self._initialized = True
        return self.read(start_time)

    def step(self, t: float, dt: float, accel: Sequence[float], yaw: float = 0.0) -> PlantState:
        """Hold the command over [t, t + dt] and return the state at t + dt.

        accel: world-frame acceleration command u_a (m/s^2); yaw: yaw command (rad), ignored by an FMU
        without ``yaw_cmd``.
        """
        values = self._in_val
        values[0], values[1], values[2] = accel[0], accel[1], accel[2]
        if self._has_yaw:
            values[3] = yaw
        component = self._fmu.component
        self._call("fmi2SetReal", component, self._in_vr, len(values), values)
        self._call("fmi2DoStep", component, t, dt, 1)
        return self.read(t + dt)

    def read(self, t: float) -> PlantState:
        """The outputs now, labelled with time t (s)."""
        self._call("fmi2GetReal", self._fmu.component, self._out_vr, len(self._out_val), self._out_val)
        out = self._out_val[:]
        v = [out[i] if i >= 0 else 0.0 for i in self._out_layout]
        return PlantState(t, (v[0], v[1], v[2]), (v[3], v[4], v[5]), (v[6], v[7], v[8]),
                          (v[9], v[10], v[11]), v[12])

    def save(self) -> fmi2FMUstate:
        """A snapshot of the FMU's whole state (fmi2GetFMUstate); free it with :meth:`free_snapshot`."""
        return self._call("getFMUstate")

    def restore(self, snapshot: fmi2FMUstate) -> None:
        """Rewind to a snapshot taken by :meth:`save`."""
        self._call("setFMUstate", snapshot)

    def free_snapshot(self, snapshot: fmi2FMUstate) -> None:
        self._call("freeFMUstate", snapshot)

    def close(self) -> None:
        """Terminate and free the instance, and delete the extracted FMU."""
        if self._closed:
            return
        self._closed = True
        try:
            if self._initialized:
                self._call("terminate")
        finally:
            self._call("freeInstance")
            shutil.rmtree(self._unzip_dir, ignore_errors=True)

    def __enter__(self) -> Plant:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
