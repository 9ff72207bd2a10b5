"""A real vehicle-side mission stack: MAVSDK's C++ ``MissionRawServer`` from the ``mavsdk`` wheel.

This is the mission server MAVSDK-based vehicles run, not a simulator of ours. Its
behaviour under loss is MAVSDK's own (read from ``mavlink_mission_transfer_server.cpp``):
it re-requests an item every 0.5 s and gives up silently after 5 requests; a MISSION_COUNT
arriving while it still receives is ignored (busy); after the last item it sends
MISSION_ACK once and does not wait for anything; when sending, it serves each item at most
5 times and only in order. Those limits bound what any ground station can achieve.

``with MavsdkVehicle() as vehicle:`` then connect to ``udpout:127.0.0.1:{vehicle.port}``
(directly or through :class:`tests.mavlink.relay.LossyRelay`). Tests skip when the wheel is
not installed (it is a dev dependency, so CI always has it).
"""

from __future__ import annotations

import logging
import socket
import threading
from typing import Any

import pytest

mavsdk = pytest.importorskip("mavsdk", reason="the mavsdk wheel (a dev dependency) is missing")
from mavsdk.plugins.mission_raw_server import MissionRawServer  # noqa: E402

from mavlink.mission import MissionItem  # noqa: E402

log = logging.getLogger(__name__)


def _to_logging(level: Any, message: str, _file: str | None, _line: int) -> bool:
    log.debug("MAVSDK %s: %s", getattr(level, "name", level), message)
    return True  # handled: MAVSDK prints nothing itself


mavsdk.log_subscribe(_to_logging)


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


class MavsdkVehicle:
    """MAVSDK as an autopilot (system 1, component 1) listening on a UDP port of 127.0.0.1."""

    def __init__(self) -> None:
        self.port = _free_udp_port()
        self._mavsdk: Any = None
        self._server: Any = None
        self._lock = threading.Lock()
        self.incoming: list[tuple[str, int]] = []  # (result name, item count) per upload

    def __enter__(self) -> MavsdkVehicle:
        config = mavsdk.Configuration.create_with_component_type(mavsdk.ComponentType.AUTOPILOT)
        self._mavsdk = mavsdk.Mavsdk(config)
        result = self._mavsdk.add_any_connection(f"udpin://127.0.0.1:{self.port}")
        if int(result) != 0:  # ConnectionResult.SUCCESS
            self._mavsdk.destroy()
            raise RuntimeError(f"MAVSDK could not listen on UDP {self.port}: {result!r}")
        self._server = MissionRawServer(self._mavsdk.server_component())
        self._server.subscribe_incoming_mission(self._on_incoming)
        return self

    def __exit__(self, *exc: object) -> None:
        self._mavsdk.destroy()

    def _on_incoming(self, result: Any, plan: Any, _user_data: Any) -> None:
        with self._lock:
            self.incoming.append((str(getattr(result, "name", result)), len(plan.mission_items)))

    def results(self) -> list[tuple[str, int]]:
        """What the server reported for each upload so far."""
        with self._lock:
            return list(self.incoming)


def wire_equal(sent: list[MissionItem], received: list[MissionItem]) -> bool:
    """True if `received` is `sent` at MISSION_ITEM_INT precision (what the server stores)."""
    from mavlink.messages import diff_items

    return diff_items(sent, received, skip_seq0_position=False) == []
