"""The plant process: `python -m plant_fmu --fmu PATH --port N [--mode lockstep|realtime] [--bind 127.0.0.1]
[--idle-timeout S] [--spin-s S] [--map CONTRACT=FMU_NAME]`.

With --port 0 the OS picks a free port. Once bound, the process prints one line
`plant_fmu: serving <model> (<mode>) on udp://HOST:PORT` to stdout, which is how a parent process learns the
port. Exit codes: 0 after SIGINT, SIGTERM or the idle timeout; 2 for a bad FMU, a missing variable or a port
in use. On exit it prints one line with its sessions, failsafe entries, datagram counters (sent, received,
dropped by reason) and realtime lateness.
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
from pathlib import Path

from plant_fmu.plant import Plant, PlantError
from plant_fmu.server import IDLE_TIMEOUT_S, PlantServer
from protocol.errors import TransportError
from protocol.messages import Mode
from protocol.transport import DEFAULT_SPIN_S, UdpEndpoint

DEFAULT_FMU = Path(__file__).resolve().parent.parent / "build" / "fmu" / "quadrotor.fmu"


def parse_map(items: list[str]) -> dict[str, str]:
    names = {}
    for item in items:
        contract, sep, fmu_name = item.partition("=")
        if not sep or not contract or not fmu_name:
            raise SystemExit(f"plant_fmu: --map expects CONTRACT=FMU_NAME, found {item!r}")
        names[contract] = fmu_name
    return names


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m plant_fmu", description="Serve an FMU over UDP.")
    parser.add_argument("--fmu", type=Path, default=DEFAULT_FMU, help="FMI 2.0 co-simulation FMU")
    parser.add_argument("--port", type=int, default=0, help="UDP port (0: any free port)")
    parser.add_argument("--bind", default="127.0.0.1", help="address to bind (default 127.0.0.1)")
    parser.add_argument("--mode", choices=[m.value for m in Mode], default=Mode.LOCKSTEP.value)
    parser.add_argument("--idle-timeout", type=float, default=IDLE_TIMEOUT_S,
                        help=f"exit after this many seconds without a valid datagram (default {IDLE_TIMEOUT_S:g})")
    parser.add_argument("--spin-s", type=float, default=DEFAULT_SPIN_S,
                        help="seconds each receive busy-polls before it sleeps in poll() (default %(default)g: "
                             "never; see protocol.transport.UdpEndpoint)")
    parser.add_argument("--map", action="append", default=[], metavar="CONTRACT=FMU_NAME",
                        help="bind a contract variable to another FMU variable name (repeatable)")
    args = parser.parse_args(argv)
    if not args.spin_s >= 0.0:
        parser.error(f"--spin-s must be >= 0, found {args.spin_s}")
    # the endpoint warns about a non-loopback bind through logging: one line on stderr, named for this process
    logging.basicConfig(format="plant_fmu: %(levelname)s: %(message)s", level=logging.WARNING)

    try:
        plant = Plant(args.fmu, variables=parse_map(args.map))
    except PlantError as exc:
        print(f"plant_fmu: {exc}", file=sys.stderr)
        return 2
    try:
        transport = UdpEndpoint(args.bind, args.port, spin_s=args.spin_s)
    except TransportError as exc:
        plant.close()
        print(f"plant_fmu: cannot bind udp://{args.bind}:{args.port}: {exc.detail}", file=sys.stderr)
        return 2
    server = PlantServer(plant, transport, Mode(args.mode), idle_timeout=args.idle_timeout)
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: server.stop())
    host, port = transport.address
    print(f"plant_fmu: serving {plant.model_name} ({args.mode}) on udp://{host}:{port}", flush=True)
    try:
        reason = server.serve()
    finally:
        transport.close()
        plant.close()
    print(f"plant_fmu: stopped ({reason.value}); sessions={server.sessions_served} "
          f"failsafe_entries={server.failsafe_entries}; {transport.counters.summary()}; {server.lateness.summary()}",
          flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
