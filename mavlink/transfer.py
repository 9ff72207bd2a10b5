"""Mission upload / download / clear over a MAVLink link (the only module with sockets and clocks).

The protocol follows mavlink.io "Mission Protocol":

- upload: MISSION_COUNT -> the vehicle asks for each item with MISSION_REQUEST_INT (or the
  legacy MISSION_REQUEST, answered with MISSION_ITEM_INT as the spec says) -> MISSION_ACK.
  The vehicle drives; we answer whatever sequence number it asks for, so duplicated and
  out-of-order requests are served as they come.
- download: MISSION_REQUEST_LIST -> MISSION_COUNT -> MISSION_REQUEST_INT / MISSION_ITEM_INT per
  item, in order (out-of-sequence and duplicate items are dropped and the expected one is
  asked for again) -> our MISSION_ACK.
- clear: MISSION_CLEAR_ALL -> MISSION_ACK.

Timeouts and retries default to the spec's recommendation (1500 ms, 250 ms for mission
items, 5 retries) in :class:`TransferSettings`; a retry counter restarts whenever the peer
makes progress. Every MISSION_ACK error becomes a :class:`VehicleRejectedError` carrying the
MAV_MISSION_RESULT name. We talk only to the system/component that announced itself with
an autopilot HEARTBEAT, in MAVLink 2 unless that heartbeat came as MAVLink 1.

Wire encoding is pymavlink's generated dialect module ``pymavlink.dialects.v20.common``
(no ``mavutil`` globals, no environment variables); sockets are plain :mod:`socket`.
"""

from __future__ import annotations

import logging
import select
import socket
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

from pymavlink.dialects.v20 import common as mavlink2

from mavlink.errors import (
    LinkError,
    MissionTimeoutError,
    ProtocolError,
    VehicleRejectedError,
    VerificationError,
)
from mavlink.messages import diff_items, from_message, to_message
from mavlink.mission import MissionItem

log = logging.getLogger(__name__)

ProgressFn = Callable[[str, int, int], None]
"""``progress(stage, done, total)`` with stage "upload", "download" or "clear"."""

Clock = Callable[[], float]


@dataclass(frozen=True, kw_only=True)
class TransferSettings:
    """Timeouts, retries and our own ids. Defaults are the mission protocol's recommendation."""

    timeout_s: float = 1.5  # mavlink.io mission protocol: "Timeout (default): 1500 ms"
    item_timeout_s: float = 0.25  # "Timeout (mission items): 250 ms"
    retries: int = 5  # "Retries (max): 5"
    heartbeat_timeout_s: float = 5.0  # autopilots send HEARTBEAT at 1 Hz; allow 5 missed
    gcs_heartbeat_interval_s: float = 1.0  # ours, so udpout peers learn our address
    gcs_system_id: int = 255  # conventional GCS system id
    gcs_component_id: int = 190  # MAV_COMP_ID_MISSIONPLANNER


class Link(Protocol):
    """A byte pipe to the vehicle; tests inject their own."""

    def send_bytes(self, data: bytes) -> None:
        """Send one MAVLink frame."""

    def recv_bytes(self, timeout_s: float) -> bytes:
        """Return received bytes, or ``b""`` after `timeout_s` without any."""

    def close(self) -> None:
        """Release the connection."""


class UdpLink:
    """UDP in either direction.

    ``listen=True`` (``udpin``) binds ``host:port`` and answers whoever last sent to it;
    ``listen=False`` (``udpout``) sends to ``host:port`` from an ephemeral port and accepts
    the replies, so the GCS can speak first.
    """

    def __init__(self, host: str, port: int, *, listen: bool) -> None:
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._peer: tuple[str, int] | None = None
        try:
            if listen:
                self._sock.bind((host, port))
            else:
                self._peer = (socket.gethostbyname(host), port)
                self._sock.bind(("0.0.0.0", 0))
        except OSError as exc:
            self._sock.close()
            raise LinkError(f"cannot open UDP {host}:{port}: {exc}") from None
        self._sock.setblocking(False)

    @property
    def local_port(self) -> int:
        """The UDP port this end is bound to."""
        return int(self._sock.getsockname()[1])

    def send_bytes(self, data: bytes) -> None:
        """Send to the peer (nothing is sent before a listening link has heard one)."""
        if self._peer is None:
            return
        try:
            self._sock.sendto(data, self._peer)
        except OSError as exc:
            log.debug("udp send failed: %s", exc)  # e.g. ICMP port unreachable: keep trying

    def recv_bytes(self, timeout_s: float) -> bytes:
        """Wait up to `timeout_s` for one datagram."""
        ready, _, _ = select.select([self._sock], [], [], max(0.0, timeout_s))
        if not ready:
            return b""
        try:
            data, address = self._sock.recvfrom(65535)
        except OSError as exc:
            log.debug("udp recv failed: %s", exc)
            return b""
        if self._peer is None or address != self._peer:
            self._peer = (str(address[0]), int(address[1]))
        return data

    def close(self) -> None:
        """Close the socket."""
        self._sock.close()


class TcpLink:
    """TCP client (autopilots and SITL listen, e.g. on port 5760)."""

    def __init__(self, host: str, port: int, *, connect_timeout_s: float = 5.0) -> None:
        try:
            self._sock = socket.create_connection((host, port), timeout=connect_timeout_s)
        except OSError as exc:
            raise LinkError(f"cannot connect to TCP {host}:{port}: {exc}") from None
        self._sock.setblocking(False)

    def send_bytes(self, data: bytes) -> None:
        """Send all of `data`."""
        try:
            self._sock.setblocking(True)
            self._sock.sendall(data)
        except OSError as exc:
            raise LinkError(f"TCP send failed: {exc}") from None
        finally:
            self._sock.setblocking(False)

    def recv_bytes(self, timeout_s: float) -> bytes:
        """Wait up to `timeout_s` for bytes."""
        ready, _, _ = select.select([self._sock], [], [], max(0.0, timeout_s))
        if not ready:
            return b""
        try:
            data = self._sock.recv(65535)
        except OSError as exc:
            raise LinkError(f"TCP receive failed: {exc}") from None
        if not data:
            raise LinkError("the TCP peer closed the connection")
        return data

    def close(self) -> None:
        """Close the socket."""
        self._sock.close()


def open_link(address: str) -> Link:
    """Open ``udpin:HOST:PORT``, ``udpout:HOST:PORT`` or ``tcp:HOST:PORT``.

    Raises
    ------
    LinkError
        For another scheme, a bad port, or a connection that cannot be made.
    """
    scheme, _, rest = address.partition(":")
    host, _, port_text = rest.rpartition(":")
    if scheme not in ("udpin", "udpout", "tcp") or not host or not port_text.isdigit():
        raise LinkError(
            f"bad connection {address!r}; use udpin:HOST:PORT, udpout:HOST:PORT or tcp:HOST:PORT"
        )
    port = int(port_text)
    if not 0 < port < 65536:
        raise LinkError(f"bad port {port} in {address!r}")
    if scheme == "tcp":
        return TcpLink(host, port)
    return UdpLink(host, port, listen=scheme == "udpin")


@dataclass(frozen=True)
class VehicleInfo:
    """Who answered: ids and kind from the autopilot's HEARTBEAT."""

    system_id: int
    component_id: int
    autopilot: int  # MAV_AUTOPILOT
    mav_type: int  # MAV_TYPE
    mavlink1: bool  # the heartbeat came as MAVLink 1, so we speak MAVLink 1 too

    @property
    def is_ardupilot(self) -> bool:
        """ArduPilot reports its own home position at seq 0."""
        return bool(self.autopilot == mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA)


@dataclass(frozen=True)
class VerifyReport:
    """Result of :meth:`MissionClient.upload_verified`: what was sent and what came back."""

    sent: tuple[MissionItem, ...]
    received: tuple[MissionItem, ...]
    skipped_home_position: bool


def _is_item(seq: int) -> Callable[[Any], bool]:
    def wanted(msg: Any) -> bool:
        return msg.get_type() in ("MISSION_ITEM_INT", "MISSION_ITEM") and int(msg.seq) == seq

    return wanted


_RESULTS = mavlink2.enums["MAV_MISSION_RESULT"]


def _rejected(msg: Any, stage: str) -> VehicleRejectedError:
    entry = _RESULTS.get(int(msg.type))
    name = entry.name if entry is not None else f"MAV_MISSION_RESULT({int(msg.type)})"
    description = entry.description if entry is not None else ""
    return VehicleRejectedError(name, int(msg.type), description, stage)


class MissionClient:
    """Ground-station side of the mission protocol on one link.

    Parameters
    ----------
    link : Link
        Open connection (see :func:`open_link`); closed by :meth:`close`.
    settings : TransferSettings
    clock : callable
        Monotonic seconds; injectable for tests.
    progress : callable, optional
        ``progress(stage, done, total)``, called as items move.
    """

    def __init__(
        self,
        link: Link,
        *,
        settings: TransferSettings | None = None,
        clock: Clock = time.monotonic,
        progress: ProgressFn | None = None,
    ) -> None:
        self._link = link
        self.settings = settings or TransferSettings()
        self._clock = clock
        self._progress = progress
        self._mav = mavlink2.MAVLink(
            None, srcSystem=self.settings.gcs_system_id, srcComponent=self.settings.gcs_component_id
        )
        self._mav.robust_parsing = True
        self._queue: deque[Any] = deque()
        self._last_heartbeat_s = -float("inf")
        self.vehicle: VehicleInfo | None = None

    def __enter__(self) -> MissionClient:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    def close(self) -> None:
        """Close the link."""
        self._link.close()

    # --- plumbing -----------------------------------------------------------------------

    def _send(self, msg: Any) -> None:
        mavlink1 = self.vehicle.mavlink1 if self.vehicle is not None else False
        data = msg.pack(self._mav, force_mavlink1=mavlink1)
        self._mav.seq = (self._mav.seq + 1) % 256
        self._link.send_bytes(bytes(data))

    def _send_heartbeat_if_due(self) -> None:
        now = self._clock()
        if now - self._last_heartbeat_s >= self.settings.gcs_heartbeat_interval_s:
            self._last_heartbeat_s = now
            self._send(
                mavlink2.MAVLink_heartbeat_message(
                    type=mavlink2.MAV_TYPE_GCS,
                    autopilot=mavlink2.MAV_AUTOPILOT_INVALID,
                    base_mode=0,
                    custom_mode=0,
                    system_status=mavlink2.MAV_STATE_ACTIVE,
                    mavlink_version=3,
                )
            )

    def _recv(self, deadline_s: float) -> Any | None:
        """Next message before `deadline_s` (clock time), or None."""
        while True:
            if self._queue:
                return self._queue.popleft()
            self._send_heartbeat_if_due()
            remaining = deadline_s - self._clock()
            if remaining <= 0:
                return None
            data = self._link.recv_bytes(min(remaining, self.settings.gcs_heartbeat_interval_s))
            if data:
                self._queue.extend(self._mav.parse_buffer(data) or [])

    def _recv_mission(self, deadline_s: float) -> Any | None:
        """Next mission-protocol message from our vehicle to us, or None at the deadline."""
        vehicle = self.vehicle
        assert vehicle is not None
        while True:
            msg = self._recv(deadline_s)
            if msg is None:
                return None
            if msg.get_type() == "BAD_DATA":
                continue
            if (msg.get_srcSystem(), msg.get_srcComponent()) != (
                vehicle.system_id,
                vehicle.component_id,
            ):
                continue
            target = getattr(msg, "target_system", None)
            if target is None or target not in (0, self.settings.gcs_system_id):
                continue
            if getattr(msg, "mission_type", 0) != mavlink2.MAV_MISSION_TYPE_MISSION:
                continue
            return msg

    def _target(self) -> dict[str, int]:
        assert self.vehicle is not None
        return {
            "target_system": self.vehicle.system_id,
            "target_component": self.vehicle.component_id,
        }

    def _report(self, stage: str, done: int, total: int) -> None:
        if self._progress is not None:
            self._progress(stage, done, total)

    # --- operations ---------------------------------------------------------------------

    def connect(self) -> VehicleInfo:
        """Wait for an autopilot HEARTBEAT and lock onto its system/component ids.

        Our own heartbeat goes out meanwhile, so a vehicle reached by ``udpout`` learns
        where to answer. Heartbeats of other ground stations are ignored.

        Raises
        ------
        MissionTimeoutError
            If none arrives within ``settings.heartbeat_timeout_s``.
        """
        start = self._clock()
        deadline = start + self.settings.heartbeat_timeout_s
        while True:
            msg = self._recv(deadline)
            if msg is None:
                raise MissionTimeoutError("HEARTBEAT (connect)", self._clock() - start, 1)
            if msg.get_type() != "HEARTBEAT" or msg.type == mavlink2.MAV_TYPE_GCS:
                continue
            if msg.autopilot == mavlink2.MAV_AUTOPILOT_INVALID:
                continue
            self.vehicle = VehicleInfo(
                system_id=msg.get_srcSystem(),
                component_id=msg.get_srcComponent(),
                autopilot=int(msg.autopilot),
                mav_type=int(msg.type),
                mavlink1=msg.get_msgbuf()[0] == mavlink2.PROTOCOL_MARKER_V1,
            )
            log.debug("connected to %s", self.vehicle)
            return self.vehicle

    def _ensure_connected(self) -> None:
        if self.vehicle is None:
            self.connect()

    def upload(self, items: Sequence[MissionItem]) -> None:
        """Upload `items` (seq = index) and wait for the vehicle's MISSION_ACK.

        Raises
        ------
        MissionTimeoutError
            The vehicle stopped asking for items (every retry timed out).
        VehicleRejectedError
            MISSION_ACK with an error, e.g. MAV_MISSION_NO_SPACE.
        ProtocolError
            A request for an item that does not exist.
        """
        self._ensure_connected()
        count = len(items)
        messages = [to_message(item, seq, **self._target()) for seq, item in enumerate(items)]
        last_sent: Any = mavlink2.MAVLink_mission_count_message(
            count=count, mission_type=mavlink2.MAV_MISSION_TYPE_MISSION, **self._target()
        )
        stage = "MISSION_COUNT"
        self._send(last_sent)
        start = self._clock()
        attempts = 1
        deadline = start + self.settings.timeout_s
        requested: set[int] = set()
        self._report("upload", 0, count)
        while True:
            msg = self._recv_mission(deadline)
            if msg is None:
                if attempts > self.settings.retries:
                    raise MissionTimeoutError(stage, self._clock() - start, attempts)
                self._send(last_sent)
                attempts += 1
                deadline = self._clock() + self.settings.timeout_s
                continue
            kind = msg.get_type()
            if kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
                seq = int(msg.seq)
                if not 0 <= seq < count:
                    raise ProtocolError(f"vehicle asked for item {seq} of a {count}-item mission")
                last_sent = messages[seq]
                self._send(last_sent)
                stage = f"MISSION_ITEM_INT {seq}"
                if seq not in requested:
                    requested.add(seq)
                    self._report("upload", len(requested), count)
                attempts = 1
                start = self._clock()
                deadline = start + self.settings.timeout_s
            elif kind == "MISSION_ACK":
                if msg.type != mavlink2.MAV_MISSION_ACCEPTED:
                    raise _rejected(msg, "upload")
                # An ACCEPTED before every item was asked for is a late duplicate of an
                # earlier operation's ACK: ignore it.
                if len(requested) == count:
                    self._report("upload", count, count)
                    return

    def download(self) -> list[MissionItem]:
        """Read the vehicle's mission (MISSION_REQUEST_LIST ... our MISSION_ACK).

        Raises
        ------
        MissionTimeoutError
            MISSION_COUNT or an item did not come after every retry.
        VehicleRejectedError
            The vehicle answered with a MISSION_ACK error.
        """
        self._ensure_connected()
        request: Any = mavlink2.MAVLink_mission_request_list_message(
            mission_type=mavlink2.MAV_MISSION_TYPE_MISSION, **self._target()
        )
        count_msg = self._exchange(
            request, lambda m: m.get_type() == "MISSION_COUNT", "MISSION_REQUEST_LIST",
            self.settings.timeout_s,
        )  # fmt: skip
        count = int(count_msg.count)
        self._report("download", 0, count)
        items: list[MissionItem] = []
        for seq in range(count):
            request = mavlink2.MAVLink_mission_request_int_message(
                seq=seq, mission_type=mavlink2.MAV_MISSION_TYPE_MISSION, **self._target()
            )
            item_msg = self._exchange(
                request, _is_item(seq), f"MISSION_REQUEST_INT {seq}", self.settings.item_timeout_s
            )
            items.append(from_message(item_msg))
            self._report("download", seq + 1, count)
        self._send(
            mavlink2.MAVLink_mission_ack_message(
                type=mavlink2.MAV_MISSION_ACCEPTED,
                mission_type=mavlink2.MAV_MISSION_TYPE_MISSION,
                **self._target(),
            )
        )
        return items

    def clear(self) -> None:
        """Delete the vehicle's mission (MISSION_CLEAR_ALL -> MISSION_ACK)."""
        self._ensure_connected()
        request: Any = mavlink2.MAVLink_mission_clear_all_message(
            mission_type=mavlink2.MAV_MISSION_TYPE_MISSION, **self._target()
        )
        self._exchange(
            request, lambda m: m.get_type() == "MISSION_ACK", "MISSION_CLEAR_ALL",
            self.settings.timeout_s, accept_ack=True,
        )  # fmt: skip
        self._report("clear", 1, 1)

    def _exchange(
        self,
        request: Any,
        wanted: Callable[[Any], bool],
        stage: str,
        timeout_s: float,
        *,
        accept_ack: bool = False,
    ) -> Any:
        """Send `request` until a wanted answer comes; MISSION_ACK errors raise."""
        self._send(request)
        start = self._clock()
        attempts = 1
        deadline = start + timeout_s
        while True:
            msg = self._recv_mission(deadline)
            if msg is None:
                if attempts > self.settings.retries:
                    raise MissionTimeoutError(stage, self._clock() - start, attempts)
                self._send(request)
                attempts += 1
                deadline = self._clock() + timeout_s
                continue
            if msg.get_type() == "MISSION_ACK" and msg.type != mavlink2.MAV_MISSION_ACCEPTED:
                raise _rejected(msg, stage)
            if wanted(msg) and (accept_ack or msg.get_type() != "MISSION_ACK"):
                return msg
            # anything else (duplicates, stale ACKs, out-of-sequence items) is dropped

    def upload_verified(
        self, items: Sequence[MissionItem], *, skip_seq0_position: bool | None = None
    ) -> VerifyReport:
        """Upload, read back, and compare item by item at wire precision.

        Parameters
        ----------
        items : sequence of MissionItem
        skip_seq0_position : bool, optional
            Ignore item 0's position (the vehicle's own home). Default: True for ArduPilot
            (detected from the heartbeat), else False.

        Raises
        ------
        VerificationError
            If the read-back differs; lists the differences.
        """
        self._ensure_connected()
        assert self.vehicle is not None
        skip = self.vehicle.is_ardupilot if skip_seq0_position is None else skip_seq0_position
        self.upload(items)
        received = self.download()
        differences = diff_items(items, received, skip_seq0_position=skip)
        if differences:
            raise VerificationError(differences)
        return VerifyReport(tuple(items), tuple(received), skip)
