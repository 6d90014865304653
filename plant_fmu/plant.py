"""One FMU behind the variable contract of DESIGN.md ("FMU contract"): FMI 2.0 co-simulation, FMI 2.0 Model
Exchange or FMI 3.0 co-simulation, all behind the same :class:`Plant`.

The contract names and the check of a name map are in :mod:`plant_fmu.contract`. An FMU exported from another
tool can use other names: a name map ``{contract name: FMU name}`` binds them, the initial-state parameters
``x0`` ... ``psi0`` included, and is checked before anything is instantiated. Every call into the FMU goes
through :meth:`Plant._call`, which raises :class:`FmuCallError` naming the call, its status and the FMU's last
log message.

Model Exchange: the plant integrates the FMU itself, with the classical fixed-step Runge-Kutta method of order 4
(RK4) over each tick, the input held. Why RK4 and not fmpy's CVode: the input changes at every tick (a zero-order
hold), so the right-hand side is discontinuous every dt and a variable-step method would restart from order 1
with a tiny first step every 5 ms, with a cost per tick that varies (a realtime plant has a 5 ms deadline);
RK4 costs four derivative evaluations per sub-step, every time, and is deterministic, so a lockstep run stays
bit-for-bit repeatable. Its local error is O(h^5) and it is exact (to rounding) for r'' = const, the double
integrator held over a tick. A tick is cut into sub-steps of at most the FMU's DefaultExperiment stepSize when it
declares a smaller one (the exporter's hint of its fastest time scale). Time events are stepped to exactly;
state events (event indicators changing sign) are handled at the end of the sub-step in which they occur, not
located inside it.
"""

from __future__ import annotations

import collections
import ctypes
import math
import shutil
import zipfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from xml.etree import ElementTree

from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import (
    FMU2Model,
    FMU2Slave,
    fmi2CallbackAllocateMemoryTYPE,
    fmi2CallbackFreeMemoryTYPE,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
    fmi2Real,
    fmi2ValueReference,
    fmi2Warning,
)
from fmpy.fmi3 import FMU3Slave, fmi3Boolean, fmi3Float64

from plant_fmu import native
from plant_fmu.contract import (
    INITIAL_STATE_PARAMETERS,
    OPTIONAL_INPUTS,
    OPTIONAL_OUTPUTS,
    POSITION_PARAMETERS,
    REAL_TYPES,
    REQUIRED_INPUTS,
    REQUIRED_OUTPUTS,
    Binding,
    MapError,
    Missing,
    check_map,
)

__all__ = ["INITIAL_STATE_PARAMETERS", "OPTIONAL_INPUTS", "OPTIONAL_OUTPUTS", "REQUIRED_INPUTS",
           "REQUIRED_OUTPUTS", "Binding"]
STATUS_LABELS = ("ok", "warning", "discard", "error", "fatal", "pending")
READ_KINDS = "FMI 2.0 co-simulation, FMI 2.0 Model Exchange and FMI 3.0 co-simulation"
FMI2_CS, FMI2_ME, FMI3_CS = "FMI 2.0 co-simulation", "FMI 2.0 Model Exchange", "FMI 3.0 co-simulation"


class PlantError(Exception):
    """Base of every error raised by the plant wrapper."""


class FmuLoadError(PlantError):
    """The file is not an FMU this wrapper can run (missing, unreadable, of a version or kind it does not read)."""


class MissingVariables(PlantError):
    """The FMU lacks required contract variables (after the name map)."""

    def __init__(self, path: Path, missing: Sequence[str]):
        self.path = path
        self.missing = tuple(missing)
        super().__init__(f"{path}: FMU lacks required variable(s): {', '.join(self.missing)}")


class NameMapError(PlantError):
    """The name map cannot bind this FMU: not one-to-one, wrong causality, unknown name, not Real."""

    def __init__(self, path: Path, problems: Sequence[str]):
        self.path = path
        self.problems = tuple(problems)
        super().__init__(f"{path}: name map: {'; '.join(self.problems)}")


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


def declared_version(path: Path) -> str:
    """The fmiVersion attribute of an FMU's modelDescription.xml, read before fmpy parses the rest."""
    try:
        with zipfile.ZipFile(path) as archive, archive.open("modelDescription.xml") as xml:
            root = ElementTree.parse(xml).getroot()
    except (OSError, KeyError, zipfile.BadZipFile, ElementTree.ParseError) as exc:
        raise FmuLoadError(f"{path}: not a readable FMU ({exc})") from None
    return root.get("fmiVersion") or "(no fmiVersion)"


def read_description(path: Path) -> tuple[Any, str]:
    """The model description of an FMU this wrapper reads, and which of the kinds it is run as.

    An FMU that is both co-simulation and Model Exchange is run as co-simulation (its own solver)."""
    path = Path(path)
    if not path.is_file():
        raise FmuLoadError(f"{path}: FMU file not found")
    version = declared_version(path)
    if version != "2.0" and not version.startswith("3."):
        raise FmuLoadError(f"{path}: FMI version {version} is not read by this plant (it reads {READ_KINDS})")
    try:
        md = read_model_description(str(path), validate=False)
    except Exception as exc:  # fmpy raises plain Exceptions for every kind of bad archive
        raise FmuLoadError(f"{path}: not a readable FMI {version} model description ({type(exc).__name__}: "
                           f"{exc})") from None
    if md.coSimulation is not None:
        return md, FMI2_CS if version == "2.0" else FMI3_CS
    if version == "2.0" and md.modelExchange is not None:
        return md, FMI2_ME
    found = "Model Exchange" if md.modelExchange is not None else "neither co-simulation nor Model Exchange"
    raise FmuLoadError(f"{path}: FMI {version} {found} is not read by this plant (it reads {READ_KINDS})")


def bind(path: Path, model_description: Any, variables: Mapping[str, str] | None = None) -> Binding:
    """Bind the contract's names to the FMU's variables, through the name map where given (checked first)."""
    try:
        return check_map(model_description.modelVariables, variables)
    except MapError as exc:
        raise NameMapError(path, exc.problems) from None
    except Missing as exc:
        raise MissingVariables(path, exc.missing) from None


def rk4_step(f: Any, t: float, x: list[float], h: float) -> list[float]:
    """One classical Runge-Kutta step of order 4 for x' = f(t, x) (Hairer, Norsett & Wanner, Solving ODEs I,
    section II.1): the state at t + h."""
    k1 = f(t, x)
    k2 = f(t + h / 2, [xi + h / 2 * ki for xi, ki in zip(x, k1, strict=True)])
    k3 = f(t + h / 2, [xi + h / 2 * ki for xi, ki in zip(x, k2, strict=True)])
    k4 = f(t + h, [xi + h * ki for xi, ki in zip(x, k3, strict=True)])
    return [xi + h / 6 * (a + 2 * b + 2 * c + d) for xi, a, b, c, d in zip(x, k1, k2, k3, k4, strict=True)]


class Plant:
    """One instance of an FMU, stepped with held inputs; reusable across runs through :meth:`reset`.

    `native_step`: step an FMI 2.0 co-simulation FMU in one call of the step library (plant_fmu/native) when it
    is built; False, or without it, through fmpy's three calls (the same calls and results: for comparison)."""

    def __init__(self, path: str | Path, variables: Mapping[str, str] | None = None, instance_name: str = "plant",
                 native_step: bool = True):
        self.path = Path(path)
        md, self.kind = read_description(self.path)
        self.model_name: str = md.modelName
        self.guid: str = md.guid
        self.fmi_version: str = md.fmiVersion
        self.binding = bind(self.path, md, variables)
        self._fmi3 = self.kind == FMI3_CS
        self._me = self.kind == FMI2_ME
        self._parameters = {v.name: v.valueReference for v in md.modelVariables
                            if v.causality == "parameter" and v.type in REAL_TYPES and not getattr(v, "shape", ())}
        self._log: collections.deque[str] = collections.deque(maxlen=8)
        self._unzip_dir = extract(str(self.path))
        interface = md.coSimulation or md.modelExchange
        fmu_class = FMU3Slave if self._fmi3 else FMU2Model if self._me else FMU2Slave
        try:
            self._fmu = fmu_class(guid=md.guid, unzipDirectory=self._unzip_dir,
                                  modelIdentifier=interface.modelIdentifier, instanceName=instance_name)
        except Exception as exc:  # fmpy raises plain Exceptions, e.g. no binary for this platform
            shutil.rmtree(self._unzip_dir, ignore_errors=True)
            raise FmuLoadError(f"{self.path}: cannot load the FMU's binary ({exc})") from None
        self._initialized = False  # the FMU went through initialization: terminate it at close
        self._touched = False  # reset() has begun setting the FMU up since instantiation
        self._closed = False
        try:
            if self._fmi3:
                self._call("instantiate", logMessage=self._log_fmi3)
            else:
                self._callbacks = self._make_callbacks()
                self._call("instantiate", callbacks=self._callbacks)
        except FmuCallError:
            raise
        except Exception as exc:  # fmpy raises a plain Exception when instantiation returns NULL
            shutil.rmtree(self._unzip_dir, ignore_errors=True)
            raise FmuLoadError(f"{self.path}: instantiation failed ({exc}; {'; '.join(self._log) or 'no log'})") \
                from None

        inputs = self.binding.inputs
        self._in_vr = (fmi2ValueReference * len(inputs))(*inputs.values())
        self._in_val = (fmi2Real * len(inputs))()
        outputs = self.binding.outputs
        self._out_index = {name: i for i, name in enumerate(outputs)}
        self._out_vr = (fmi2ValueReference * len(outputs))(*outputs.values())
        self._out_val = (fmi2Real * len(outputs))()
        self._has_yaw = "yaw_cmd" in inputs
        self._out_layout = tuple(self._out_index.get(name, -1) for name in REQUIRED_OUTPUTS + OPTIONAL_OUTPUTS)
        self._out_all = self._out_layout == tuple(range(len(REQUIRED_OUTPUTS + OPTIONAL_OUTPUTS)))
        # An FMI 2.0 co-simulation step as one call of the step library (plant_fmu/native), when it is built:
        # its arguments bound here, once, to this instance and its arrays
        self._step_args: native.StepArgs | None = None
        self._native_step = native.step_function() if native_step and not (self._fmi3 or self._me) else None
        if self._native_step is not None:
            try:  # fmpy's table of the library's functions, as _fmi2 reads it: ctypes functions of the library
                functions = self._fmu._functions
                address = [ctypes.cast(functions[name], ctypes.c_void_p).value for name in native.CALLS]
            except (AttributeError, KeyError, TypeError, ctypes.ArgumentError):  # another fmpy's: its three calls
                self._native_step = None
            else:
                self._step_args = native.StepArgs(*address, self._fmu.component, ctypes.addressof(self._in_vr),
                                                  len(self._in_val), ctypes.addressof(self._in_val),
                                                  ctypes.addressof(self._out_vr), len(self._out_val),
                                                  ctypes.addressof(self._out_val), 0)
                self._step_address = ctypes.addressof(self._step_args)
        if self._fmi3:  # the flags fmi3DoStep writes back
            self._step_flags = [fmi3Boolean() for _ in range(3)]
            self._last_time = fmi3Float64()
        if self._me:
            self._nx = md.numberOfContinuousStates
            self._nz = md.numberOfEventIndicators
            self._x = (fmi2Real * self._nx)()
            self._dx = (fmi2Real * self._nx)()
            self._z = (fmi2Real * self._nz)()
            hint = md.defaultExperiment.stepSize if md.defaultExperiment is not None else None
            self._max_substep = float(hint) if hint else math.inf  # s
            self._time = self._time_now = 0.0  # s: the tick's start, and where the integrator is within it
            self._next_event: float | None = None  # s, the next time event the FMU announced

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

    def _log_fmi3(self, env: Any, status: int, category: bytes, message: bytes) -> None:
        self._log.append(message.decode("utf-8", "replace") if message else "")

    @property
    def log_messages(self) -> tuple[str, ...]:
        """The FMU's most recent log messages."""
        return tuple(self._log)

    # ---- life cycle ----

    def _overrides(self, parameters: Mapping[str, float] | None,
                   initial: InitialState | None) -> dict[int, float]:
        """Value reference -> value of the parameter overrides and the initial state.

        A contract initial-state name goes where the map binds it; any other name is the FMU's own parameter.
        An FMU without position parameters is not placed here: its user flies it in a frame shifted onto its
        initial position (contract.frame_offset). A nonzero initial velocity or yaw it cannot take is an error."""
        bound = self.binding.initial
        values: dict[int, float] = {}
        unknown = []
        for name, value in (parameters or {}).items():
            vr = bound.get(name, self._parameters.get(name))
            if vr is None:
                unknown.append(name)
            else:
                values[vr] = value
        if unknown:
            raise UnknownParameter(f"{self.path}: FMU has no parameter(s) {', '.join(sorted(unknown))}")
        if initial is not None:
            for name, value in initial.parameters().items():
                if name in bound:
                    values[bound[name]] = value
                elif value != 0.0 and name not in POSITION_PARAMETERS:
                    raise UnknownParameter(f"{self.path}: FMU has no parameter {name} (nor a name map onto one) "
                                           f"to set the initial state to {value:g}")
        return values

    def reset(self, start_time: float = 0.0, parameters: Mapping[str, float] | None = None,
              initial: InitialState | None = None) -> PlantState:
        """Start a run: reset the instance, set parameters and the initial state, initialize.

        ``initial`` sets the FMU parameters bound to x0, y0, z0, vx0, vy0, vz0 and psi0 (psi0 is needed only
        for a nonzero yaw); an FMU without position parameters starts where it starts, and the state returned
        says where that is.
        """
        values = self._overrides(parameters, initial)
        if self._touched:  # a run, or a start-up that failed half-way (reset brings both back)
            self._call("reset")
        self._touched = True
        if not self._fmi3:
            self._call("setupExperiment", startTime=start_time)
        if values:
            self._call("setFloat64" if self._fmi3 else "setReal", list(values), list(values.values()))
        self._initialized = False
        if self._fmi3:
            self._call("enterInitializationMode", startTime=start_time)
        else:
            self._call("enterInitializationMode")
        self._call("exitInitializationMode")
        self._initialized = True
        if self._me:
            self._time = self._time_now = start_time  # s
            self._event_iteration(enter=False)  # fmi2ExitInitializationMode leaves the FMU in event mode
        return self.read(start_time)

    def step(self, t: float, dt: float, accel: Sequence[float], yaw: float = 0.0) -> PlantState:
        """Hold the command over [t, t + dt] and return the state at t + dt.

        accel: world-frame acceleration command u_a (m/s^2); yaw: yaw command (rad), ignored by an FMU
        without ``yaw_cmd``.
        """
        return self._state(t + dt, self.step_outputs(t, dt, accel, yaw))

    def step_outputs(self, t: float, dt: float, accel: Sequence[float], yaw: float = 0.0) -> list[float]:
        """`step`, its state as the 13 floats of OUTPUTS (PlantState's order: pos, vel, att, rates, thrust;
        0.0 for an output the FMU lacks) and no PlantState: the plant server encodes them straight into its
        STATE."""
        values = self._in_val
        values[0], values[1], values[2] = accel[0], accel[1], accel[2]
        if self._has_yaw:
            values[3] = yaw
        args = self._step_args  # None once closed, and for another kind of FMU
        if args is not None and self._fmu.fmiCallLogger is None:  # one call of the step library
            try:
                status = self._native_step(self._step_address, t, dt)
            except OSError as exc:  # the shared library crashed on entry
                raise FmuCallError(native.CALLS[args.call - 1], 4, str(exc)) from None
            if status > fmi2Warning:
                raise FmuCallError(native.CALLS[args.call - 1], status, self._log[-1] if self._log else "")
            return self._output_list()
        if self._closed:  # its instance is freed: a call into it would crash the process
            raise PlantError(f"{self.path}: the plant is closed")
        component = self._fmu.component
        n = len(values)
        if self._fmi3:
            flags = self._step_flags
            self._call("fmi3SetFloat64", component, self._in_vr, n, values, n)
            self._call("fmi3DoStep", component, t, dt, True, *map(ctypes.byref, flags),
                       ctypes.byref(self._last_time))
            if flags[1].value:
                raise FmuCallError("fmi3DoStep", 0, f"the FMU asked to terminate at t = {self._last_time.value}")
        elif self._me:
            self._call("fmi2SetReal", component, self._in_vr, n, values)
            self._integrate(t, dt)
        elif self._fmu.fmiCallLogger is None:
            return self._fmi2_step(component, t, dt, n)
        else:  # an FMI call logger is set: through fmpy's wrapper, which logs
            self._call("fmi2SetReal", component, self._in_vr, n, values)
            self._call("fmi2DoStep", component, t, dt, 1)
        return self._outputs()

    def _fmi2_step(self, component: Any, t: float, dt: float, n: int) -> list[float]:
        """An FMI 2.0 co-simulation step's three calls (fmi2SetReal, fmi2DoStep, fmi2GetReal) as `_fmi2` makes
        each, in one frame: fmpy's ctypes functions, its table read at every step, the same errors. Where the step
        library is built, step_outputs makes them in one call of it instead."""
        functions = self._fmu._functions
        out = self._out_val
        name = "fmi2SetReal"
        try:
            status = functions[name](component, self._in_vr, n, self._in_val)
            if status <= fmi2Warning:
                name = "fmi2DoStep"
                status = functions[name](component, t, dt, 1)
                if status <= fmi2Warning:
                    name = "fmi2GetReal"
                    status = functions[name](component, self._out_vr, len(out), out)
        except OSError as exc:  # the shared library crashed on entry
            raise FmuCallError(name, 4, str(exc)) from None
        if status > fmi2Warning:
            raise FmuCallError(name, status, self._log[-1] if self._log else "")
        return self._output_list()

    def _fmi2(self, name: str, *args: Any) -> None:
        """The FMI 2.0 call `name` (fmi2GetReal of a read, a reset, a Model Exchange step) through fmpy's ctypes
        function itself, its argument types set by fmpy: fmpy's Python wrapper of it (a method, its logging hook,
        its status check) costs about as much as the call. Raises what `_call` raises: a status above
        fmi2Warning, with the FMU's last log message, or the library failing. With an FMI call logger set on
        the fmpy instance, through `_call`, which logs."""
        fmu = self._fmu
        if fmu.fmiCallLogger is not None:
            self._call(name, *args)
            return
        function = fmu._functions[name]  # fmpy's own table of the library's functions, as its _call reads it
        try:
            status = function(*args)
        except OSError as exc:  # the shared library crashed on entry
            raise FmuCallError(name, 4, str(exc)) from None
        if status > fmi2Warning:
            raise FmuCallError(name, status, self._log[-1] if self._log else "")

    def read(self, t: float) -> PlantState:
        """The outputs now, labelled with time t (s)."""
        return self._state(t, self._outputs())

    def _outputs(self) -> list[float]:
        """The outputs now, as the 13 floats of OUTPUTS (0.0 for one the FMU lacks)."""
        n = len(self._out_val)
        if self._fmi3:
            self._call("fmi3GetFloat64", self._fmu.component, self._out_vr, n, self._out_val, n)
        else:
            self._fmi2("fmi2GetReal", self._fmu.component, self._out_vr, n, self._out_val)
        return self._output_list()

    def _output_list(self) -> list[float]:
        """The output array as the 13 floats of OUTPUTS."""
        if self._out_all:  # every output bound, in OUTPUTS' order: the FMU's array is the list
            return self._out_val[:]
        out = self._out_val[:]
        return [out[i] if i >= 0 else 0.0 for i in self._out_layout]

    @staticmethod
    def _state(t: float, v: list[float]) -> PlantState:
        return PlantState(t, (v[0], v[1], v[2]), (v[3], v[4], v[5]), (v[6], v[7], v[8]), (v[9], v[10], v[11]), v[12])

    # ---- Model Exchange: the plant's own integrator ----

    def _derivatives(self, t: float, x: list[float]) -> list[float]:
        """x' at (t, x), from the FMU."""
        component = self._fmu.component
        self._x[:] = x
        self._call("fmi2SetTime", component, t)
        self._call("fmi2SetContinuousStates", component, self._x, self._nx)
        self._call("fmi2GetDerivatives", component, self._dx, self._nx)
        return self._dx[:]

    def _integrate(self, t: float, dt: float) -> None:
        """Advance the Model Exchange FMU from t to t + dt with RK4 (module docstring): sub-steps of at most
        the FMU's stepSize hint, cut at every time event, with the event iteration after each event."""
        if not math.isclose(t, self._time, rel_tol=1e-9, abs_tol=1e-12):
            raise FmuCallError("fmi2DoStep", 3, f"communication point {t!r} is not the expected {self._time!r}")
        end = t + dt
        n = max(1, math.ceil(dt / self._max_substep - 1e-9))
        stops = [t + dt * (i + 1) / n for i in range(n - 1)] + [end]
        component = self._fmu.component
        self._call("fmi2GetContinuousStates", component, self._x, self._nx)
        x = self._x[:]
        z_before = self._indicators()
        now = t
        while stops:
            target = stops[0]
            time_event = self._next_event is not None and self._next_event <= target
            if time_event:
                target = max(self._next_event, now)
            else:
                stops.pop(0)
            if target > now:
                x = rk4_step(self._derivatives, now, x, target - now)
            now = self._time_now = target
            self._x[:] = x
            self._call("fmi2SetTime", component, now)
            self._call("fmi2SetContinuousStates", component, self._x, self._nx)
            step_event, terminate = self._call("completedIntegratorStep")
            if terminate:
                raise FmuCallError("fmi2CompletedIntegratorStep", 0, f"the FMU asked to terminate at t = {now}")
            z_after = self._indicators()
            state_event = any((a > 0) != (b > 0) for a, b in zip(z_before, z_after, strict=True))
            if time_event or step_event or state_event:
                self._event_iteration(enter=True)
                x = self._x[:]
                z_after = self._indicators()
            z_before = z_after
        self._time = end

    def _indicators(self) -> list[float]:
        if self._nz:
            self._call("fmi2GetEventIndicators", self._fmu.component, self._z, self._nz)
        return self._z[:]

    def _event_iteration(self, enter: bool) -> None:
        """Event mode until the discrete states settle, then continuous-time mode; reads the states back."""
        if enter:
            self._call("enterEventMode")
        while True:
            update, terminate, _, _, next_defined, next_time = self._call("newDiscreteStates")
            if terminate:
                raise FmuCallError("fmi2NewDiscreteStates", 0, "the FMU asked to terminate")
            if not update:
                break
        self._next_event = next_time if next_defined else None
        if self._next_event is not None and self._next_event <= self._time_now:
            raise FmuCallError("fmi2NewDiscreteStates", 3, f"the next time event {self._next_event!r} s is not "
                                                           f"after the current time {self._time_now!r} s")
        self._call("enterContinuousTimeMode")
        self._call("fmi2GetContinuousStates", self._fmu.component, self._x, self._nx)

    # ---- FMU state ----

    def save(self) -> Any:
        """A snapshot of the FMU's whole state (fmi2GetFMUstate / fmi3GetFMUState, and for Model Exchange
        the integrator's time and next time event); free it with :meth:`free_snapshot`."""
        state = self._call("getFMUState")
        return (state, self._time, self._next_event) if self._me else state

    def restore(self, snapshot: Any) -> None:
        """Rewind to a snapshot taken by :meth:`save`."""
        if self._me:
            snapshot, self._time, self._next_event = snapshot
        self._call("setFMUState", snapshot)

    def free_snapshot(self, snapshot: Any) -> None:
        self._call("freeFMUState", snapshot[0] if self._me else snapshot)

    def close(self) -> None:
        """Terminate and free the instance, and delete the extracted FMU."""
        if self._closed:
            return
        self._closed = True
        self._step_args = None  # its addresses are the instance's, which is freed below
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
