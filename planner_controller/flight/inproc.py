"""The in-process plant link: a lockstep session with an FMU stepped in this process, no plant process, no socket.

`InprocClient` answers the three calls the lockstep loop makes of `protocol.client.PlantClient` (`hello`, `step`,
`bye`) with the answers the plant process would send (plant_fmu/server.py, DESIGN.md "Wire protocol"):

- HELLO resets the FMU at t = 0 with the HELLO's parameter overrides and initial state, and is answered by a
  HELLO_ACK naming the model, its guid and the bound contract variables;
- COMMAND k holds u_a over [k dt, (k + 1) dt] (the communication points are k dt, never accumulated) and is
  answered by STATE k, the state at (k + 1) dt;
- an FMU call that fails, or a state beyond the protocol's caps, ends the session: PlantClosed, as the server's
  BYE makes the UDP client raise it.

The numbers a STATE carries are the FMU's outputs as float64, which is also what a msgpack datagram carries
without loss, so a run over this link writes the same trace as the same run over UDP. It exists for what
runs many short lockstep flights (the random-world property test, benchmarks, sweeps): the plant process's
start-up and a socket round trip per tick are gone. There is no wall clock here, so no realtime session.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from pathlib import Path

from plant_fmu.plant import InitialState, Plant, PlantError
from protocol.errors import InvalidMessage, PlantClosed, ProtocolError
from protocol.messages import Command, Hello, HelloAck, Mode, State


class InprocClient:
    """One FMU instance (loaded here) behind the lockstep interface of PlantClient; close() frees it. It serves
    one session at a time, and any number one after another (each HELLO resets the FMU: fmi2Reset, then the
    session's parameters and initial state), as a plant process does.

    Raises PlantError (a plant_fmu error: no such file, not an FMU, missing variables) when the FMU cannot be
    loaded.
    """

    def __init__(self, fmu: str | Path, variables: Mapping[str, str] | None = None) -> None:
        self.plant = Plant(fmu, variables)
        self.session: int | None = None  # set by hello(), None again after bye() or a failure
        self._dt = 0.0  # s, the session's step
        self._steps = 0  # steps taken in this session
        self._last: tuple[Command, State] | None = None  # the last step's COMMAND and STATE

    def hello(self, hello: Hello, timeout: float | None = None) -> HelloAck:
        """Open `hello.session`: reset the FMU and return the HELLO_ACK. PlantClosed if the FMU refuses the
        parameters or the initial state, or the session is not lockstep (timeout: unused, nothing is sent)."""
        if hello.mode is not Mode.LOCKSTEP:
            raise PlantClosed(f"mode mismatch: the in-process link serves {Mode.LOCKSTEP.value}")
        try:
            start = self.plant.reset(start_time=0.0, parameters=dict(hello.params),
                                     initial=InitialState(pos=hello.pos0, vel=hello.vel0, yaw=hello.yaw0))
        except PlantError as exc:
            raise PlantClosed(str(exc)) from None
        plant = self.plant
        try:
            ack = HelloAck(session=hello.session, model_name=plant.model_name, guid=plant.guid,
                           fmi_version=plant.fmi_version, variables=plant.binding.variables, mode=Mode.LOCKSTEP,
                           dt=hello.dt, pos0=start.pos)
        except InvalidMessage as exc:  # e.g. an FMU that starts at a non-finite position
            raise PlantClosed(f"the FMU's initial state cannot be sent: {exc}") from None
        self.session, self._dt, self._steps, self._last = hello.session, hello.dt, 0, None
        return ack

    def step(self, command: Command, meanwhile: Callable[[], None] | None = None) -> State:
        """Step the FMU once with `command` and return STATE `command.seq`. ProtocolError for a command of
        another session or out of turn; PlantClosed (the session is over) if the FMU fails or diverges.
        meanwhile: called before the step, as PlantClient.step calls it once the COMMAND is sent."""
        if command.session != self.session:
            raise ProtocolError(f"command for session {command.session:#x}, client session is {self.session}")
        if command.seq != self._steps:
            raise ProtocolError(f"command seq {command.seq} out of turn, expected {self._steps}")
        if meanwhile is not None:
            meanwhile()
        t, dt = self._steps * self._dt, self._dt
        try:
            v = self.plant.step_outputs(t, dt, command.a, command.yaw)  # the 13 outputs, PlantState's order
            state = State(command.session, command.seq, t + dt, (v[0], v[1], v[2]), (v[3], v[4], v[5]),
                          (v[6], v[7], v[8]), (v[9], v[10], v[11]), v[12], 0)
        except PlantError as exc:
            self.session = None
            raise PlantClosed(f"plant failed: {exc}") from None
        except InvalidMessage as exc:
            self.session = None
            raise PlantClosed(f"plant failed: state out of range at t = {t + dt:.3f} s ({exc})") from None
        self._steps += 1
        self._last = (command, state)
        return state

    @property
    def last(self) -> tuple[Command, State]:
        """The last step's COMMAND and STATE: nothing went over a wire, so no datagram bodies are in hand (the
        counterpart of PlantClient.exchanged: the message log encodes these, RunLog.exchange)."""
        if self._last is None:
            raise ProtocolError("no step yet")
        return self._last

    def bye(self, reason: str = "") -> None:
        """End the session."""
        if self.session is None:
            raise ProtocolError("bye() before hello()")
        self.session = None

    def close(self) -> None:
        """Free the FMU instance."""
        self.plant.close()
