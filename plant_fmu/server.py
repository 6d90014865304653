"""The plant process's UDP loop: one FMU served to one controller session at a time (DESIGN.md "Wire protocol").

Sessions. A HELLO opens a session: the FMU is reset, the parameter overrides and the initial state are
applied, and HELLO_ACK answers. From then on only datagrams from that peer with that session id count; the
rest are dropped and counted (WRONG_PEER, WRONG_SESSION). A resent HELLO of the current session is answered
with the same HELLO_ACK and no reset. BYE ends the session. A session that has been silent for LEASE_S
seconds (the client gives up after 1 s) may be taken over by a new HELLO, so a controller that died without
BYE does not lock the plant; a HELLO that comes sooner is answered BUSY with the owner's age and silence.
With a key on the transport, only signed datagrams get this far: a take-over needs the key.

Lockstep: exactly one doStep per new COMMAND k, answered by STATE k; a duplicate COMMAND k is answered by
resending the same STATE; an older k is dropped (STALE), and one beyond k + 1 too (SEQ_JUMP, see
protocol.messages.seq_window), so one forged COMMAND cannot push the session past every genuine one.

Realtime: the plant steps on absolute deadlines t0 + n*dt of its wall clock, holding the last command, and
sends STATE n after every step; a COMMAND more than seq_window ahead of the last is dropped (SEQ_JUMP). With
no COMMAND for FAILSAFE_S it hovers and sets the FAILSAFE flag, until commands resume. Hover brakes the
vehicle to rest where it is, altitude first (see hover_command): u_a =
-v / FAILSAFE_TAU_S, its norm capped at FAILSAFE_ACCEL_MAX (u_a = 0 alone would keep the velocity it had, so a
climbing or cruising vehicle would fly on). Only a COMMAND keeps failsafe away; a resent HELLO does not. Each
step's lateness behind its deadline is recorded.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import Enum

import numpy as np

from plant_fmu.plant import InitialState, Plant, PlantError
from protocol.codec import encode_state
from protocol.errors import DropReason, InvalidMessage
from protocol.messages import (
    LEASE_S,
    Busy,
    Bye,
    Command,
    Hello,
    HelloAck,
    Message,
    Mode,
    StateFlags,
    seq_window,
)
from protocol.transport import Address, Transport

FAILSAFE_S = 0.25  # s without a COMMAND before a realtime plant hovers
FAILSAFE_TAU_S = 0.25  # s, time constant of the hover's velocity decay
FAILSAFE_ACCEL_MAX = 3.0  # m/s^2, largest hover braking command (a tilt of about 17 degrees)
IDLE_TIMEOUT_S = 30.0  # s without any valid datagram before the process exits
_FAILSAFE = int(StateFlags.FAILSAFE)  # as a plain int: building an IntFlag for every STATE costs 0.4 us


def hover_command(vel: tuple[float, float, float]) -> tuple[float, float, float]:
    """Failsafe u_a (m/s^2, world frame) for a vehicle at velocity `vel` (m/s): brake to rest, altitude first.

    Each axis decays as v' = -v / FAILSAFE_TAU_S. The vertical command takes what it needs up to
    FAILSAFE_ACCEL_MAX; the horizontal one, straight against the horizontal velocity, gets what is left of that
    norm. So a fast cruise does not starve the altitude hold: on r'' = u_a a climb or sink of |vz| <=
    FAILSAFE_ACCEL_MAX * tau (0.75 m/s) stops within |vz| * tau of where failsafe began."""
    gain = 1.0 / FAILSAFE_TAU_S
    uz = max(-FAILSAFE_ACCEL_MAX, min(FAILSAFE_ACCEL_MAX, -gain * vel[2]))
    room = math.sqrt(max(FAILSAFE_ACCEL_MAX**2 - uz * uz, 0.0))
    horizontal = math.hypot(vel[0], vel[1]) * gain
    scale = gain if horizontal <= room else gain * room / horizontal
    return (-scale * vel[0], -scale * vel[1], uz)


class StopReason(Enum):
    SIGNAL = "signal"
    IDLE = "idle timeout"
    PARENT = "parent exited"  # the process that started the plant is gone (plant_fmu.__main__ --exit-with-parent)
    SESSION_ENDED = "session ended"  # a single-session plant's session ended (plant_fmu.__main__ --single-session)


@dataclass
class Lateness:
    """How late each realtime step ran behind its deadline (s)."""

    samples: list[float] = field(default_factory=list)

    def summary(self) -> str:
        if not self.samples:
            return "lateness: no realtime steps"
        ms = np.array(self.samples) * 1000.0
        return (f"lateness ms: p50={np.percentile(ms, 50):.3f} p99={np.percentile(ms, 99):.3f} "
                f"max={ms.max():.3f} over {len(ms)} steps")


@dataclass
class Session:
    id: int
    peer: Address
    hello: Hello
    ack: HelloAck
    dt: float  # s
    window: int  # seq_window of the session's mode and dt
    steps: int = 0  # doSteps taken
    last_seq: int = -1  # lockstep: seq of the last COMMAND stepped
    last_reply: bytes | None = None  # lockstep: its answer, the STATE's datagram body, resent for a duplicate
    command: tuple[tuple[float, float, float], float] = ((0.0, 0.0, 0.0), 0.0)  # held (a m/s^2, yaw rad)
    vel: tuple[float, float, float] = (0.0, 0.0, 0.0)  # m/s, realtime: velocity after the last step
    last_heard: float = 0.0  # monotonic s of the last datagram of this session
    last_command: float = 0.0  # monotonic s of the last COMMAND (realtime: FAILSAFE_S counts from here)
    t0: float = 0.0  # monotonic s at which the session opened; realtime deadlines are t0 + n*dt
    failsafe: bool = False


class PlantServer:
    """Serves one Plant over one Transport in one clock mode."""

    def __init__(self, plant: Plant, transport: Transport, mode: Mode = Mode.LOCKSTEP,
                 idle_timeout: float = IDLE_TIMEOUT_S, log: Callable[[str], None] = print,
                 single_session: bool = False):
        self.plant = plant
        self.transport = transport
        self.mode = Mode(mode)
        self.idle_timeout = idle_timeout
        self.log = log
        self.single_session = single_session  # end the loop once the first session has ended (BYE, a failure)
        self.session: Session | None = None
        self.lateness = Lateness()
        self.sessions_served = 0
        self.failsafe_entries = 0
        self._stop = False
        self._stop_reason = StopReason.SIGNAL
        self._last_valid = time.monotonic()

    def stop(self, reason: StopReason = StopReason.SIGNAL) -> None:
        """Ask the loop to end (safe from a signal handler or another thread); a receive it is waiting in
        returns at once (Transport.wake), so the loop ends within one datagram's handling."""
        self._stop_reason = reason
        self._stop = True
        self.transport.wake()

    # ---- the loop ----

    def serve(self) -> StopReason:
        """Run until stopped or idle; ends any session with BYE."""
        self._last_valid = time.monotonic()
        try:
            while not self._stop:
                now = time.monotonic()
                if now - self._last_valid >= self.idle_timeout:
                    return StopReason.IDLE
                session = self.session
                if session is None and self.single_session and self.sessions_served:
                    return StopReason.SESSION_ENDED
                if self.mode is Mode.REALTIME and session is not None:
                    self._realtime_tick(session)
                else:
                    got = self.transport.recv_until(self._last_valid + self.idle_timeout)  # stop() wakes it
                    if got is not None:
                        self._handle(*got)
            return self._stop_reason
        finally:
            if self.session is not None:
                self._send(Bye(self.session.id, "plant shutting down"), self.session.peer)
                self.session = None

    def _realtime_tick(self, session: Session) -> None:
        """Wait for the next deadline while taking datagrams, then step with the held command."""
        deadline = session.t0 + (session.steps + 1) * session.dt
        while not self._stop and self.session is session:
            got = self.transport.recv_until(deadline)  # None once the deadline has passed, or on a wake
            if got is None:
                if time.monotonic() < deadline:  # a wake: stop() (the loop's test), or a signal that did not stop
                    continue
                break
            self._handle(*got)
            if time.monotonic() >= deadline:  # datagrams still waiting are taken at the next tick
                break
        if self._stop or self.session is not session:
            return
        now = time.monotonic()
        self.lateness.samples.append(now - deadline)
        silent = now - session.last_command >= FAILSAFE_S
        if silent and not session.failsafe:
            self.failsafe_entries += 1
        session.failsafe = silent
        accel, yaw = (hover_command(session.vel), session.command[1]) if silent else session.command
        try:
            t, outputs = self._step(session, accel, yaw)
        except PlantError as exc:
            self._fail(session, exc)
            return
        session.vel = (outputs[3], outputs[4], outputs[5])
        self._reply(session, session.steps - 1, t, outputs, _FAILSAFE if silent else 0)

    # ---- datagrams ----

    def _handle(self, msg: Message, sender: Address) -> None:
        now = time.monotonic()
        session = self.session
        if isinstance(msg, Hello):
            self._hello(msg, sender, now)
            return
        dropped = self.transport.counters.dropped
        if session is None:
            dropped[DropReason.UNEXPECTED] += 1
            return
        if sender != session.peer:
            dropped[DropReason.WRONG_PEER] += 1
            return
        if msg.session != session.id:
            dropped[DropReason.WRONG_SESSION] += 1
            return
        session.last_heard = now
        self._last_valid = now
        if isinstance(msg, Command):
            try:
                self._command(session, msg, now)
            except PlantError as exc:
                self._fail(session, exc)
        elif isinstance(msg, Bye):
            self.log(f"plant_fmu: session {session.id:#018x} ended by the controller: {msg.reason or 'bye'}")
            self.session = None
        else:
            dropped[DropReason.UNEXPECTED] += 1

    def _hello(self, hello: Hello, sender: Address, now: float) -> None:
        session = self.session
        dropped = self.transport.counters.dropped
        if session is not None:
            if hello.session == session.id and sender == session.peer:
                session.last_heard = now
                self._last_valid = now
                self._send(session.ack, sender)  # a resent HELLO: same answer, no reset
                return
            if now - session.last_heard < LEASE_S:
                dropped[DropReason.WRONG_PEER if sender != session.peer else DropReason.WRONG_SESSION] += 1
                self._send(Busy(hello.session, now - session.t0, now - session.last_heard), sender)
                return
            self.log(f"plant_fmu: session {session.id:#018x} silent for {now - session.last_heard:.1f} s, replaced")
            self.session = None
        self._last_valid = now
        if hello.mode is not self.mode:
            self._send(Bye(hello.session, f"mode mismatch: this plant serves {self.mode.value}"), sender)
            return
        try:
            start = self.plant.reset(start_time=0.0, parameters=dict(hello.params),
                                     initial=InitialState(pos=hello.pos0, vel=hello.vel0, yaw=hello.yaw0))
        except PlantError as exc:
            self._send(Bye(hello.session, str(exc)[:200]), sender)
            return
        try:
            ack = HelloAck(session=hello.session, model_name=self.plant.model_name, guid=self.plant.guid,
                           fmi_version=self.plant.fmi_version, variables=self.plant.binding.variables,
                           mode=self.mode, dt=hello.dt, pos0=start.pos)
        except InvalidMessage as exc:  # e.g. an FMU that starts at a non-finite position
            self._send(Bye(hello.session, f"the FMU's initial state cannot be sent: {exc}"[:200]), sender)
            return
        session = Session(id=hello.session, peer=sender, hello=hello, ack=ack, dt=hello.dt,
                          window=seq_window(self.mode, hello.dt), vel=hello.vel0, last_heard=now, last_command=now,
                          t0=now)
        self.session = session
        self.sessions_served += 1
        self._send(ack, sender)

    def _command(self, session: Session, cmd: Command, now: float) -> None:
        if cmd.seq > session.last_seq + session.window:
            self.transport.counters.dropped[DropReason.SEQ_JUMP] += 1
            return
        if self.mode is Mode.REALTIME:
            if cmd.seq > session.last_seq:
                session.last_command = now
                session.last_seq = cmd.seq
                session.command = (cmd.a, cmd.yaw)
            else:
                self.transport.counters.dropped[DropReason.STALE] += 1
            return
        if cmd.seq == session.last_seq and session.last_reply is not None:
            self.transport.counters.dropped[DropReason.DUPLICATE] += 1
            self.transport.send_encoded(session.last_reply, session.peer)  # signed afresh: a stamp of its own
            return
        if cmd.seq < session.last_seq:
            self.transport.counters.dropped[DropReason.STALE] += 1
            return
        t, outputs = self._step(session, cmd.a, cmd.yaw)
        session.last_seq = cmd.seq
        session.last_reply = self._reply(session, cmd.seq, t, outputs, 0)

    # ---- helpers ----

    def _step(self, session: Session, accel, yaw: float) -> tuple[float, list[float]]:
        """One doStep of the session: the time after it (s) and the FMU's outputs then (Plant.step_outputs)."""
        t = session.steps * session.dt  # communication points t0 + n*dt, never accumulated
        outputs = self.plant.step_outputs(t, session.dt, accel, yaw)
        session.steps += 1
        return t + session.dt, outputs

    def _fail(self, session: Session, exc: Exception) -> None:
        """The FMU failed: tell the controller and end the session; the process keeps serving."""
        self.log(f"plant_fmu: session {session.id:#018x} ended: {exc}")
        self._send(Bye(session.id, f"plant failed: {exc}"[:200]), session.peer)
        self.session = None

    def _reply(self, session: Session, seq: int, t: float, outputs: list[float], flags: int) -> bytes | None:
        """Send STATE seq, the state at time t (s), encoded straight from the FMU's outputs (no PlantState, no
        State: the datagram is what both would have made); returns its body. A diverged plant (non-finite or
        beyond the protocol's caps) ends the session."""
        try:
            body = encode_state(session.id, seq, t, outputs, flags)
        except InvalidMessage as exc:
            self._fail(session, PlantError(f"state out of range at t = {t:.3f} s ({exc})"))
            return None
        self.transport.send_encoded(body, session.peer)
        return body

    def _send(self, msg: Message, addr: Address) -> None:
        self.transport.send(msg, addr)
