"""A lossy UDP relay: a bad radio link between a ground station and a real vehicle-side stack.

The ground station sends to ``relay.port`` (``udpout:127.0.0.1:PORT``); the relay forwards
each datagram to the vehicle's UDP port and the vehicle's answers back to whoever last
spoke to the front. Each direction drops, duplicates and reorders datagrams from its own
seeded :class:`random.Random`, so a run is reproducible from its seed (up to the timing of
the peers). The relay does not parse MAVLink: it is a pipe, like a radio, and loses
heartbeats as readily as mission messages.
"""

from __future__ import annotations

import contextlib
import random
import select
import socket
import threading
from collections.abc import Callable
from dataclasses import dataclass

DropFn = Callable[[bytes], bool]
"""``drop(datagram) -> bool``: a targeted fault on top of the random ones."""


def mavlink_frame(data: bytes) -> tuple[int, bytes]:
    """``(message id, payload)`` of the first MAVLink 1 or 2 frame in `data`, or ``(-1, b"")``."""
    if len(data) >= 10 and data[0] == 0xFD:
        length = data[1]
        return int.from_bytes(data[7:10], "little"), data[10 : 10 + length]
    if len(data) >= 6 and data[0] == 0xFE:
        length = data[1]
        return data[5], data[6 : 6 + length]
    return -1, b""


@dataclass(frozen=True)
class LinkFaults:
    """Fault rates of one direction, each a probability in [0, 1] per datagram."""

    loss: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0  # hold a datagram back until after the next one


class _Direction:
    def __init__(self, faults: LinkFaults, seed: int, drop: DropFn | None) -> None:
        self.faults = faults
        self.drop = drop
        self.rng = random.Random(seed)
        self.held: bytes | None = None
        self.passed = 0
        self.dropped = 0

    def admit(self, data: bytes) -> list[bytes]:
        """The datagrams to deliver now for one that arrived."""
        rng, faults = self.rng, self.faults
        if (self.drop is not None and self.drop(data)) or rng.random() < faults.loss:
            self.dropped += 1
            return []
        out: list[bytes] = []
        for _ in range(2 if rng.random() < faults.duplicate else 1):
            if self.held is None and rng.random() < faults.reorder:
                self.held = data
                continue
            out.append(data)
            if self.held is not None:
                out.append(self.held)
                self.held = None
        self.passed += len(out)
        return out


class LossyRelay:
    """``with LossyRelay(vehicle_port, up=..., down=..., seed=s) as relay:`` then connect to
    ``udpout:127.0.0.1:{relay.port}``.

    `up` is ground station -> vehicle, `down` vehicle -> ground station; `drop_up` and
    `drop_down` drop chosen datagrams besides (e.g. every MISSION_ACK).
    """

    def __init__(
        self,
        vehicle_port: int,
        *,
        up: LinkFaults = LinkFaults(),  # frozen, so one shared default is safe
        down: LinkFaults = LinkFaults(),
        seed: int = 0,
        drop_up: DropFn | None = None,
        drop_down: DropFn | None = None,
    ) -> None:
        self._vehicle = ("127.0.0.1", vehicle_port)
        self._front = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._front.bind(("127.0.0.1", 0))
        self._back = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._back.bind(("127.0.0.1", 0))
        self._gcs: tuple[str, int] | None = None
        self.up = _Direction(up, seed * 2 + 1, drop_up)
        self.down = _Direction(down, seed * 2 + 2, drop_down)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    @property
    def port(self) -> int:
        """The port the ground station sends to."""
        return int(self._front.getsockname()[1])

    def __enter__(self) -> LossyRelay:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        self._front.close()
        self._back.close()

    def _run(self) -> None:
        while not self._stop.is_set():
            ready, _, _ = select.select([self._front, self._back], [], [], 0.05)
            for sock in ready:
                try:
                    data, address = sock.recvfrom(65535)
                except OSError:
                    continue
                if sock is self._front:
                    self._gcs = (str(address[0]), int(address[1]))
                    for out in self.up.admit(data):
                        self._sendto(self._back, out, self._vehicle)
                elif self._gcs is not None:
                    for out in self.down.admit(data):
                        self._sendto(self._front, out, self._gcs)
            if not ready:  # a quiet link releases what it held back
                for direction, sock, peer in (
                    (self.up, self._back, self._vehicle),
                    (self.down, self._front, self._gcs),
                ):
                    if direction.held is not None and peer is not None:
                        self._sendto(sock, direction.held, peer)
                        direction.held = None

    @staticmethod
    def _sendto(sock: socket.socket, data: bytes, peer: tuple[str, int]) -> None:
        with contextlib.suppress(OSError):  # the peer is gone (ICMP unreachable): keep going
            sock.sendto(data, peer)
