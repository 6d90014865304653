"""The plant process: `python -m plant_fmu --fmu PATH --port N [--mode lockstep|realtime] [--bind 127.0.0.1]
[--idle-timeout S] [--spin-s S] [--map CONTRACT=FMU_NAME ...] [--key FILE | --key-stdin] [--exit-with-parent]
[--single-session]`, `python -m plant_fmu --args-stdin`, and `python -m plant_fmu inspect FMU`.

With --port 0 the OS picks a free port. Once bound, the process prints one line
`plant_fmu: serving <model> (<mode>) on udp://HOST:PORT` to stdout, which is how a parent process learns the
port. Exit codes: 0 after SIGINT, SIGTERM, the idle timeout, its parent's exit or, with --single-session, the end
of its one session (the controller's BYE, or the FMU failing); 2 for a bad FMU (a version or
kind it does not read), a bad name map, a missing variable, a port in use or a bad key, each with one line on
stderr. On exit it prints one line with its sessions, failsafe entries, datagram counters (sent, received,
dropped by reason) and realtime lateness.

The link key (protocol.auth): --key FILE reads it from a 0600 file; --key-stdin from the first KEY_SIZE bytes
on stdin, which is how a controller hands the key it generated to the plant it starts: a pipe only the two
processes hold, never a command line or an environment variable that `ps` or /proc shows to other users.
Without a key the plant accepts unsigned datagrams from anyone and says so on stderr.

--args-stdin, alone on the command line: the command line comes from stdin instead, as a 4-byte big-endian
length and a JSON array of strings (before the key, for --key-stdin among them). A controller starts a plant
this way so that the plant imports fmpy while the controller loads its scenario, which says what to serve
(planner_controller/flight/plant_spawn.py). If stdin ends before a command line comes, the plant exits 0: its
controller needed no plant after all.

--exit-with-parent (for a plant started by a controller, stdin a pipe from it): the plant stops when its
parent dies, whichever way it dies. On Linux the kernel signals it (prctl PR_SET_PDEATHSIG; the handler
checks that the parent is really gone, since the signal also comes when only the thread that started the
plant ends); everywhere, the end of file on stdin, which the kernel gives once the parent's end of the pipe is
closed, does the same.

`inspect FMU` prints the FMU's version, kind and variables and proposes a [plant.variables] block
(plant_fmu/inspection.py).
"""

from __future__ import annotations

import argparse
import ctypes
import json
import logging
import os
import select
import signal
import sys
import threading
import time
from pathlib import Path

if __name__ == "__main__":
    # The plant does no linear algebra, so numpy's OpenBLAS needs no pool of worker threads, whose start is
    # 25-60 ms of the import of numpy (fmpy imports it) on the path to a run's first tick (bench/startup.py).
    # Read by OpenBLAS when numpy loads it, below; a value in the environment wins.
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from plant_fmu.contract import CONTRACT_NAMES, describe_names, parse_map  # noqa: E402
from plant_fmu.plant import READ_KINDS, Plant, PlantError, read_description  # noqa: E402
from plant_fmu.server import IDLE_TIMEOUT_S, PlantServer, StopReason  # noqa: E402
from protocol.auth import KEY_SIZE, KeyFileError, LinkAuth, load_key  # noqa: E402
from protocol.errors import TransportError  # noqa: E402
from protocol.messages import Mode  # noqa: E402
from protocol.transport import DEFAULT_SPIN_S, UdpEndpoint  # noqa: E402

DEFAULT_FMU = Path(__file__).resolve().parent.parent / "build" / "fmu" / "quadrotor.fmu"
KEY_STDIN_TIMEOUT_S = 10.0  # s to wait for the key on stdin, and for a command line once its length has come
ARGS_STDIN = "--args-stdin"  # planner_controller.flight.plant_spawn.ARGS_STDIN
MAX_ARGS_BYTES = 1 << 20  # bytes of a command line read from stdin
PR_SET_PDEATHSIG = 1  # prctl option, <linux/prctl.h>
PARENT_DEATH_SIGNAL = signal.SIGHUP  # what the kernel sends when the parent dies (SIGTERM is for stop())
_log = logging.getLogger("plant_fmu")


def read_stdin(size: int, timeout: float | None) -> tuple[bytes, str]:
    """`size` bytes from stdin (read exactly: what follows stays for the next read), or the fewer that came
    before stdin ended or `timeout` s passed (None: no limit), with why they are fewer ("" if they are not)."""
    fd = sys.stdin.fileno()
    data = b""
    deadline = None if timeout is None else time.monotonic() + timeout
    while len(data) < size:
        wait = None if deadline is None else max(deadline - time.monotonic(), 0.0)
        ready, _, _ = select.select([fd], [], [], wait)
        chunk = os.read(fd, size - len(data)) if ready else None
        if not chunk:
            return data, "before the end of stdin" if ready else f"within {timeout:g} s"
        data += chunk
    return data, ""


def read_key_from_stdin() -> bytes:
    """KEY_SIZE bytes from stdin; KeyFileError if they do not come within KEY_STDIN_TIMEOUT_S or end early."""
    key, short = read_stdin(KEY_SIZE, KEY_STDIN_TIMEOUT_S)
    if short:
        raise KeyFileError(f"stdin: --key-stdin: expected {KEY_SIZE} key bytes, found {len(key)} {short}")
    return key


def read_args_from_stdin() -> list[str] | None:
    """The command line of --args-stdin (see the module docstring), or None if stdin ends before it starts.
    ValueError, naming what was expected and found, for anything else than a length and an array of strings."""
    head, short = read_stdin(4, None)  # the controller may take long to load its scenario: no time limit
    if not head:
        return None
    size = int.from_bytes(head, "big")
    if short or size > MAX_ARGS_BYTES:
        raise ValueError(f"stdin: {ARGS_STDIN}: expected a 4-byte length of at most {MAX_ARGS_BYTES}, found "
                         f"{f'{len(head)} bytes {short}' if short else size}")
    body, short = read_stdin(size, KEY_STDIN_TIMEOUT_S)
    if short:
        raise ValueError(f"stdin: {ARGS_STDIN}: expected {size} bytes of arguments, found {len(body)} {short}")
    try:
        args = json.loads(body)
    except ValueError:  # not UTF-8, or not JSON
        args = None
    if not isinstance(args, list) or not all(isinstance(a, str) for a in args) or ARGS_STDIN in args:
        raise ValueError(f"stdin: {ARGS_STDIN}: expected a JSON array of strings (without {ARGS_STDIN}), found "
                         f"{body[:60]!r}")
    return args


def exit_with_parent(server: PlantServer) -> None:
    """Stop `server` when the process that started this one dies (see the module docstring)."""
    parent = os.getppid()

    def parent_gone(*_: object) -> None:
        if os.getppid() != parent:
            server.stop(StopReason.PARENT)

    if sys.platform.startswith("linux"):
        signal.signal(PARENT_DEATH_SIGNAL, parent_gone)
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, int(PARENT_DEATH_SIGNAL), 0, 0, 0)

    def watch_stdin() -> None:
        fd = sys.stdin.fileno()
        while True:
            try:
                if not os.read(fd, 4096):
                    break
            except OSError:
                break
        server.stop(StopReason.PARENT)

    threading.Thread(target=watch_stdin, name="parent-pipe", daemon=True).start()


MAP_HELP = (f"bind a contract name to an FMU variable of another name (repeatable). Contract names: "
            f"{describe_names()}. Any of these {len(CONTRACT_NAMES)} can be mapped; every other FMU parameter is "
            "set by its own name. The map must be one-to-one, inputs onto FMU inputs, outputs onto outputs, "
            "initial state onto parameters, all Real. `python -m plant_fmu inspect FMU` proposes one")


def inspect_main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="python -m plant_fmu inspect",
                                     description="Print an FMU's version, kind and variables, and propose a "
                                                 f"[plant.variables] name map onto the contract ({describe_names()}).")
    parser.add_argument("fmu", type=Path, help=f"the FMU ({READ_KINDS})")
    args = parser.parse_args(argv)
    from plant_fmu.inspection import report

    try:
        md, kind = read_description(args.fmu)
    except PlantError as exc:
        print(f"plant_fmu inspect: {exc}", file=sys.stderr)
        return 2
    print(report(args.fmu, md, kind))
    return 0


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv == [ARGS_STDIN]:
        try:
            argv = read_args_from_stdin()
        except ValueError as exc:
            print(f"plant_fmu: {exc}", file=sys.stderr)
            return 2
        if argv is None:
            return 0
    if argv[:1] == ["inspect"]:
        return inspect_main(argv[1:])
    parser = argparse.ArgumentParser(prog="python -m plant_fmu", description="Serve an FMU over UDP. "
                                     "(`python -m plant_fmu inspect FMU`: look at an FMU and propose a name map.)")
    parser.add_argument("--fmu", type=Path, default=DEFAULT_FMU, help=f"the FMU ({READ_KINDS})")
    parser.add_argument("--port", type=int, default=0, help="UDP port (0: any free port)")
    parser.add_argument("--bind", default="127.0.0.1", help="address to bind (default 127.0.0.1)")
    parser.add_argument("--mode", choices=[m.value for m in Mode], default=Mode.LOCKSTEP.value)
    parser.add_argument("--idle-timeout", type=float, default=IDLE_TIMEOUT_S,
                        help=f"exit after this many seconds without a valid datagram (default {IDLE_TIMEOUT_S:g})")
    parser.add_argument("--spin-s", type=float, default=DEFAULT_SPIN_S,
                        help="seconds each receive busy-polls before it sleeps in poll() (default %(default)g: "
                             "never; see protocol.transport.UdpEndpoint)")
    parser.add_argument("--map", action="append", default=[], metavar="CONTRACT=FMU_NAME", help=MAP_HELP)
    keys = parser.add_mutually_exclusive_group()
    keys.add_argument("--key", type=Path, metavar="FILE",
                      help=f"link key: a {KEY_SIZE}-byte file of mode 0600; datagrams must be signed with it")
    keys.add_argument("--key-stdin", action="store_true",
                      help=f"read the link key as the first {KEY_SIZE} bytes of stdin (from a parent process)")
    parser.add_argument("--exit-with-parent", action="store_true",
                        help="stop when the parent process dies (stdin must be a pipe from it)")
    parser.add_argument("--single-session", action="store_true",
                        help="serve one session, and exit when it ends (the controller's BYE, or the FMU failing)")
    args = parser.parse_args(argv)
    if not args.spin_s >= 0.0:
        parser.error(f"--spin-s must be >= 0, found {args.spin_s}")
    # the endpoint warns about a non-loopback bind through logging: one line on stderr, named for this process
    logging.basicConfig(format="plant_fmu: %(levelname)s: %(message)s", level=logging.WARNING)
    try:
        key = load_key(args.key) if args.key else read_key_from_stdin() if args.key_stdin else None
    except KeyFileError as exc:
        print(f"plant_fmu: {exc}", file=sys.stderr)
        return 2

    try:
        names = parse_map(args.map)
    except ValueError as exc:
        print(f"plant_fmu: --map: {exc}", file=sys.stderr)
        return 2
    try:
        plant = Plant(args.fmu, variables=names)
    except PlantError as exc:
        print(f"plant_fmu: {exc}", file=sys.stderr)
        return 2
    try:
        transport = UdpEndpoint(args.bind, args.port, spin_s=args.spin_s, auth=key and LinkAuth(key))
    except TransportError as exc:
        plant.close()
        print(f"plant_fmu: cannot bind udp://{args.bind}:{args.port}: {exc.detail}", file=sys.stderr)
        return 2
    server = PlantServer(plant, transport, Mode(args.mode), idle_timeout=args.idle_timeout,
                         single_session=args.single_session)
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: server.stop())
    if args.exit_with_parent:
        exit_with_parent(server)
    if key is None:
        _log.warning("unauthenticated link (no --key): any local process can open, take over or steer a session")
    host, port = transport.address
    print(f"plant_fmu: serving {plant.model_name} ({args.mode}) on udp://{host}:{port}", flush=True)
    try:
        with transport.waking_on_signals():  # a SIGTERM that lands on numpy's BLAS thread still ends the poll
            reason = server.serve()
    finally:
        transport.close()
        plant.close()
    print(f"plant_fmu: stopped ({reason.value}); sessions={server.sessions_served} "
          f"failsafe_entries={server.failsafe_entries}; {transport.counters.summary()}; {server.lateness.summary()}",
          flush=True)
    return 0


if __name__ == "__main__":
    code = main()
    # main has released all the plant holds (the socket, the FMU instance and its extracted folder): skip the
    # interpreter's teardown of numpy, fmpy and the FMU's library, 60-90 ms that a controller waiting for
    # its plant to exit would pay after every run.
    logging.shutdown()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)
