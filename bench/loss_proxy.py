"""A UDP relay between one controller and one plant that loses datagrams at a seeded rate, and lets a caller
slip its own datagrams in: the loss proxy of bench/link.py, and the forger of tests/test_link_attacks.py.

The controller sends to `address` (the front socket); the plant sees the back socket as its peer. So a
datagram the caller injects towards the plant arrives from the controller's address as the plant knows it,
and one injected towards the controller from the plant's address as the controller knows it: to the
receiver, a forged source address, which a local attacker would need raw sockets (root) for.

`python -m bench.loss_proxy --plant HOST:PORT --loss P --seed N` runs one in its own process (so its work
does not take the controller's interpreter) and prints `loss_proxy: udp://HOST:PORT` once bound.
"""

from __future__ import annotations

import argparse
import random
import select
import signal
import socket
import threading
from collections.abc import Callable

Address = tuple[str, int]
TO_PLANT, TO_CONTROLLER = "to_plant", "to_controller"
# tamper(direction, n, data): datagrams to inject after the n-th (from 1) relayed in `direction`, as
# (direction, bytes) pairs; called in the relay thread
Tamper = Callable[[str, int, bytes], list[tuple[str, bytes]]]
POLL_MS = 20  # ms between checks of the stop flag


class LossProxy:
    """Relays datagrams both ways, dropping each with probability `loss` from a generator seeded with
    `seed`, one stream per direction (so the losses of one direction do not depend on the other's traffic)."""

    def __init__(self, plant: Address, loss: float = 0.0, seed: int = 0, tamper: Tamper | None = None) -> None:
        if not 0.0 <= loss < 1.0:
            raise ValueError(f"loss must be in [0, 1), got {loss}")
        self.plant = plant
        self.loss = loss
        self.tamper = tamper
        self._rng = {TO_PLANT: random.Random(f"{seed}:{TO_PLANT}"), TO_CONTROLLER: random.Random(f"{seed}:up")}
        self.front = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # the controller sends here
        self.back = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # the plant's peer
        self.front.bind(("127.0.0.1", 0))
        self.back.bind(("127.0.0.1", 0))
        self.address: Address = self.front.getsockname()
        self.controller: Address | None = None  # learned from the first datagram to the front
        self.relayed = {TO_PLANT: 0, TO_CONTROLLER: 0}
        self.dropped = {TO_PLANT: 0, TO_CONTROLLER: 0}
        self.injected = {TO_PLANT: 0, TO_CONTROLLER: 0}
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self) -> LossProxy:
        self._thread = threading.Thread(target=self.serve, name="loss-proxy", daemon=True)
        self._thread.start()
        return self

    def inject(self, direction: str, data: bytes) -> None:
        """Send `data` on as if relayed: to the plant from the back socket, to the controller from the front."""
        if direction == TO_PLANT:
            self.back.sendto(data, self.plant)
        elif self.controller is not None:
            self.front.sendto(data, self.controller)
        else:
            return
        self.injected[direction] += 1

    def _relay(self, direction: str, data: bytes) -> None:
        self.relayed[direction] += 1
        if self.loss and self._rng[direction].random() < self.loss:
            self.dropped[direction] += 1
        elif direction == TO_PLANT:
            self.back.sendto(data, self.plant)
        else:
            self.front.sendto(data, self.controller)
        if self.tamper is not None:
            for where, forged in self.tamper(direction, self.relayed[direction], data):
                self.inject(where, forged)

    def serve(self) -> None:
        """Relay until close() (or stop())."""
        poller = select.poll()
        poller.register(self.front, select.POLLIN)
        poller.register(self.back, select.POLLIN)
        front, back = self.front.fileno(), self.back.fileno()
        while not self._stop.is_set():
            for fd, _ in poller.poll(POLL_MS):
                if fd == front:
                    data, self.controller = self.front.recvfrom(65536)
                    self._relay(TO_PLANT, data)
                elif fd == back:
                    data, sender = self.back.recvfrom(65536)
                    if sender == self.plant and self.controller is not None:
                        self._relay(TO_CONTROLLER, data)

    def stop(self) -> None:
        self._stop.set()

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(10.0)
        self.front.close()
        self.back.close()

    def __enter__(self) -> LossProxy:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m bench.loss_proxy", description=__doc__.splitlines()[0])
    parser.add_argument("--plant", required=True, metavar="HOST:PORT")
    parser.add_argument("--loss", type=float, default=0.0, help="probability of dropping each datagram")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    host, _, port = args.plant.rpartition(":")
    proxy = LossProxy((host, int(port)), args.loss, args.seed)
    signal.signal(signal.SIGTERM, lambda *_: proxy.stop())
    print(f"loss_proxy: udp://{proxy.address[0]}:{proxy.address[1]}", flush=True)
    try:
        proxy.serve()
    finally:
        proxy.front.close()
        proxy.back.close()
    print(f"loss_proxy: relayed {proxy.relayed} dropped {proxy.dropped}", flush=True)


if __name__ == "__main__":
    main()
