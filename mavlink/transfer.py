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

A bad radio link is the normal case for a vehicle behind a ridge, so the client goes past
the spec's fixed timers (see :class:`TransferSettings`):

- **Timers sized for the link.** Retry timers follow the measured round-trip time
  (``srtt + 4 rttvar`` as in RFC 6298, from a low quantile and the spread of recent samples; see
  :class:`LinkStats`), so a fast link retries in tens of milliseconds and a slow one is
  not flooded. The time given to each step before it counts as stalled
  never drops below the spec's (``timeout x (retries + 1)``) and grows with the measured
  first-try failure rate, so that a step gives up by chance with probability about
  ``failure_target``. Retries are counted per step, never per transfer.
- **Nudges.** The vehicle drives an upload and re-requests on its own timer (0.5 s in
  MAVSDK, 1 s in ArduPilot); when our answer is lost we send it once more after one
  round-trip timer instead of waiting for that. A duplicate item is harmless: MAVSDK and
  PX4 drop it, ArduPilot answers MAV_MISSION_INVALID_SEQUENCE (and keeps receiving), which
  never ends an upload here; its MAV_MISSION_ERROR to an item after the transfer ended is
  ignored whenever something was sent twice.
- **Lookahead.** When the vehicle's request for the next item is what was lost, only its
  own timer would ask again; so a nudge also offers the next item. MAVSDK, ArduPilot and
  PX4 all store an item that is next in line whether or not they asked for it (read from
  their sources), and drop or soft-reject one that is not. ``lookahead=False`` sends
  items only when asked, as the protocol's sequence diagrams show.
- **Restarts.** A vehicle that abandons an upload (it falls silent, or says
  MAV_MISSION_OPERATION_CANCELLED) gets the transfer again from MISSION_COUNT; a download
  whose items stop coming starts again from MISSION_REQUEST_LIST. At most
  ``restarts`` times each; the reports say how many transfers it took.
- **A lost final ACK.** When every item was asked for and the vehicle then falls silent
  for a short wait (``timeout_s``, or three retry timers if longer), or answers an item
  with MAV_MISSION_ERROR, the mission is read back: equal to what was sent
  is a success (:attr:`UploadReport.acknowledged` is False and says so), a difference
  restarts the upload or ends in :class:`~mavlink.errors.UnconfirmedUploadError`.

Every other MISSION_ACK error becomes a :class:`VehicleRejectedError` carrying the
MAV_MISSION_RESULT name. We talk only to the system/component that announced itself with
an autopilot HEARTBEAT, in MAVLink 2 unless that heartbeat came as MAVLink 1.

Wire encoding is pymavlink's generated dialect module ``pymavlink.dialects.v20.common``
(no ``mavutil`` globals, no environment variables); sockets are plain :mod:`socket`.
"""

from __future__ import annotations

import logging
import math
import select
import socket
import statistics
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from enum import IntEnum
from typing import Any, Protocol

from pymavlink.dialects.v20 import common as mavlink2

from mavlink.errors import (
    LinkError,
    MissionTimeoutError,
    ProtocolError,
    UnconfirmedUploadError,
    VehicleRejectedError,
    VerificationError,
)
from mavlink.messages import diff_items, from_message, to_message
from mavlink.mission import MissionItem

log = logging.getLogger(__name__)


class MissionType(IntEnum):
    """MAV_MISSION_TYPE: which of the vehicle's three lists an operation reads or writes."""

    MISSION = 0
    FENCE = 1  # geofence: inclusion / exclusion polygons and circles
    RALLY = 2  # rally points


@dataclass(frozen=True)
class TransferProgress:
    """How far an operation has come: `done` of `total` items in `stage`."""

    stage: str  # "upload", "download" or "clear", with " fence" / " rally" for those lists
    done: int
    total: int
    transfer: int  # 1 for the first transfer; 2 after one restart, ...
    resent: int  # messages sent again so far in this operation (timeouts and nudges)


ProgressFn = Callable[[TransferProgress], None]

Clock = Callable[[], float]


@dataclass(frozen=True, kw_only=True)
class TransferSettings:
    """Timeouts, retries and our own ids.

    ``timeout_s``, ``item_timeout_s`` and ``retries`` are the mission protocol's
    recommendation and set the floor of each step's time budget; with ``adaptive`` the
    retry timers follow the measured round-trip time (never below ``min_timer_s``) and the
    budget grows with the measured loss.
    """

    timeout_s: float = 1.5  # mavlink.io mission protocol: "Timeout (default): 1500 ms"
    item_timeout_s: float = 0.25  # "Timeout (mission items): 250 ms"
    retries: int = 5  # "Retries (max): 5"
    restarts: int = 5  # transfers begun again when the vehicle abandons one
    nudges: int = 3  # early resends of an upload answer, one round-trip timer apart
    lookahead: bool = True  # nudge k also offers the next k items (a request may be lost)
    adaptive: bool = True  # timers from the measured round trip, budgets from the loss
    min_timer_s: float = 0.02  # shortest retry timer (scheduling jitter on a loaded host)
    failure_target: float = 1e-3  # chance a healthy step gives up, given the measured loss
    heartbeat_timeout_s: float = 5.0  # autopilots send HEARTBEAT at 1 Hz; allow 5 missed
    gcs_heartbeat_interval_s: float = 1.0  # ours, so udpout peers learn our address
    gcs_system_id: int = 255  # conventional GCS system id
    gcs_component_id: int = 190  # MAV_COMP_ID_MISSIONPLANNER


class LinkStats:
    """Round-trip time and first-try failures measured on one link.

    The round trip is the lower quartile of the last 32 samples and its spread their
    median absolute deviation from it: an RFC 6298 style ``srtt + 4 rttvar`` made robust.
    In an upload the vehicle drives, and when its request is lost its own retry (0.5-1 s
    later) looks like a slow answer to us; such samples are only ever too long, so a low
    quantile ignores them, even the first ones. Samples are taken only from exchanges
    answered on the first try of ours (Karn's rule), so a late answer to a resend never
    shortens the timer.
    """

    WINDOW = 32

    def __init__(self) -> None:
        self._samples: deque[float] = deque(maxlen=self.WINDOW)
        self.first_tries = 0
        self.first_try_failures = 0

    def observe(self, *, failed: bool, rtt_s: float | None = None) -> None:
        """Record one exchange; `rtt_s` only counts for one answered on its first try."""
        self.first_tries += 1
        self.first_try_failures += int(failed)
        if rtt_s is not None and not failed:
            self._samples.append(rtt_s)

    @property
    def srtt_s(self) -> float | None:
        """Typical round trip (s): the lower quartile of recent samples, None before any."""
        if not self._samples:
            return None
        return sorted(self._samples)[len(self._samples) // 4]

    @property
    def rttvar_s(self) -> float:
        """Spread of the round trip (s): median absolute deviation from :attr:`srtt_s`.

        At least half the round trip: round trips quantised to scheduler ticks have no
        deviation, and a timer at the typical value would resend every slower answer,
        whose samples Karn's rule then drops, so the timer could never learn them.
        """
        centre = self.srtt_s
        if centre is None:
            return 0.0
        spread = statistics.median(abs(x - centre) for x in self._samples)
        return max(spread, 0.5 * centre)

    @property
    def loss(self) -> float:
        """Share of exchanges that failed on the first try (0 until 10 were seen)."""
        if self.first_tries < 10:
            return 0.0
        return self.first_try_failures / self.first_tries

    def timer(self, base_s: float, settings: TransferSettings) -> float:
        """Retry timer for a step whose spec timeout is `base_s` (seconds)."""
        srtt = self.srtt_s
        if not settings.adaptive or srtt is None:
            return base_s
        rto = srtt + 4.0 * self.rttvar_s
        return min(max(rto, settings.min_timer_s), 4.0 * base_s)

    def budget(self, base_s: float, settings: TransferSettings) -> float:
        """Seconds a step may go unanswered before it counts as stalled.

        Never less than the spec's ``base_s x (retries + 1)``; with a measured failure rate
        q, long enough for n attempts with ``q**n <= failure_target``.
        """
        floor = base_s * (settings.retries + 1)
        q = self.loss
        if not settings.adaptive or q <= 0.0:
            return floor
        q = min(q, 0.9)
        attempts = max(
            settings.retries + 1, math.ceil(math.log(settings.failure_target) / math.log(q))
        )
        return max(floor, attempts * self.timer(base_s, settings))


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
class UploadReport:
    """How an upload ended: :meth:`MissionClient.upload` returns it."""

    items: int
    transfers: int  # 1 unless the vehicle abandoned a transfer and it was begun again
    resent: int  # answers and requests sent more than once (timeouts and nudges)
    acknowledged: bool  # False: the final MISSION_ACK never came; the read-back decided
    read_back: tuple[MissionItem, ...] | None  # the read-back that decided, if one did
    elapsed_s: float


@dataclass(frozen=True)
class VerifyReport:
    """Result of :meth:`MissionClient.upload_verified`: what was sent and what came back."""

    sent: tuple[MissionItem, ...]
    received: tuple[MissionItem, ...]
    skipped_home_position: bool
    upload: UploadReport
    download_transfers: int  # read-back transfers (0 when the upload's own read-back served)
    elapsed_s: float  # upload and read-back

    def summary(self) -> str:
        """One line for an operator: time, transfers, resends, and whether the ACK came."""
        parts = [f"{self.elapsed_s:.1f} s"]
        if self.upload.transfers > 1:
            parts.append(f"{self.upload.transfers} upload transfers")
        if self.download_transfers > 1:
            parts.append(f"{self.download_transfers} read-back transfers")
        if self.upload.resent:
            parts.append(f"{self.upload.resent} messages resent")
        if not self.upload.acknowledged:
            parts.append("the final MISSION_ACK was lost: confirmed by reading the mission back")
        return "; ".join(parts)


def _is_item(seq: int) -> Callable[[Any], bool]:
    def wanted(msg: Any) -> bool:
        return msg.get_type() in ("MISSION_ITEM_INT", "MISSION_ITEM") and int(msg.seq) == seq

    return wanted


_RESULTS = mavlink2.enums["MAV_MISSION_RESULT"]

# ArduPilot's answers to an item it did not expect: never the answer to a request of ours
_ANSWERS_TO_DUPLICATES = (mavlink2.MAV_MISSION_INVALID_SEQUENCE, mavlink2.MAV_MISSION_ERROR)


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
        ``progress(TransferProgress)``, called as items move and messages are resent.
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
        self.stats = LinkStats()  # kept across operations: the link is the same
        self._transfer = 1  # of the operation under way, for progress reports
        self._resent = 0
        self.last_download_transfers = 0  # transfers the last download() took
        self._mission_type = MissionType.MISSION  # the list the operation under way is on
        self._refusal: Any = None  # the last MAV_MISSION_ERROR heard during an upload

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
            if getattr(msg, "mission_type", 0) != self._mission_type:
                continue
            return msg

    def _target(self) -> dict[str, int]:
        assert self.vehicle is not None
        return {
            "target_system": self.vehicle.system_id,
            "target_component": self.vehicle.component_id,
        }

    def _report(self, stage: str, done: int, total: int) -> None:
        if self._mission_type is not MissionType.MISSION:
            stage = f"{stage} {self._mission_type.name.lower()}"
        if self._progress is not None:
            self._progress(TransferProgress(stage, done, total, self._transfer, self._resent))

    def _timer(self, base_s: float) -> float:
        return self.stats.timer(base_s, self.settings)

    def _budget(self, base_s: float) -> float:
        return self.stats.budget(base_s, self.settings)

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

    def upload(
        self,
        items: Sequence[MissionItem],
        *,
        skip_seq0_position: bool | None = None,
        mission_type: MissionType = MissionType.MISSION,
    ) -> UploadReport:
        """Upload `items` (seq = index) until the vehicle acknowledges or the read-back agrees.

        `skip_seq0_position` is as for :meth:`upload_verified`, for that read-back;
        `mission_type` picks the vehicle's list (mission, geofence or rally points).

        Raises
        ------
        MissionTimeoutError
            The vehicle never answered MISSION_COUNT, or abandoned every transfer.
        VehicleRejectedError
            MISSION_ACK with an error, e.g. MAV_MISSION_NO_SPACE.
        UnconfirmedUploadError
            No final MISSION_ACK after any transfer, and the vehicle holds something else.
        ProtocolError
            A request for an item that does not exist.

        A read-back that settles a missing ACK raises as :meth:`download` does.
        """
        self._ensure_connected()
        self._mission_type = MissionType(mission_type)
        skip = self._skip_home(mission_type) if skip_seq0_position is None else skip_seq0_position
        messages = [
            to_message(item, seq, mission_type=self._mission_type, **self._target())
            for seq, item in enumerate(items)
        ]
        start = self._clock()
        self._resent = 0
        self._refusal = None
        stalled: MissionTimeoutError | None = None
        for transfer in range(1, self.settings.restarts + 2):
            self._transfer = transfer
            outcome = self._upload_once(messages)
            if isinstance(outcome, MissionTimeoutError):
                stalled = outcome
                log.info("upload transfer %d abandoned (%s); starting again", transfer, outcome)
                continue
            if outcome == "acknowledged":
                return UploadReport(
                    items=len(items), transfers=transfer, resent=self._resent,
                    acknowledged=True, read_back=None, elapsed_s=self._clock() - start,
                )  # fmt: skip
            # Every item was asked for, but no ACCEPTED came: what does the vehicle hold?
            resent = self._resent
            received = self.download(mission_type=self._mission_type)
            self._resent, self._transfer = resent, transfer
            differences = diff_items(items, received, skip_seq0_position=skip)
            if not differences:
                return UploadReport(
                    items=len(items), transfers=transfer, resent=self._resent,
                    acknowledged=False, read_back=tuple(received),
                    elapsed_s=self._clock() - start,
                )  # fmt: skip
            if transfer > self.settings.restarts:
                if self._refusal is not None:
                    raise _rejected(self._refusal, "upload")
                raise UnconfirmedUploadError(differences, transfer)
            log.info("upload transfer %d unacknowledged and read back different", transfer)
        assert stalled is not None
        if self._refusal is not None:  # the vehicle said why it stopped asking
            raise _rejected(self._refusal, "upload")
        raise MissionTimeoutError(
            stalled.stage, self._clock() - start, stalled.attempts, self.settings.restarts + 1
        )

    def _upload_once(self, messages: list[Any]) -> str | MissionTimeoutError:
        """One transfer from MISSION_COUNT.

        Returns "acknowledged", "unacknowledged" (every item sent, then silence or an
        error answer that may hide the ACK), or the stall as a MissionTimeoutError (the
        vehicle asked for some items, then went silent or cancelled) for the caller to
        restart.
        """
        settings = self.settings
        count = len(messages)
        current: Any = mavlink2.MAVLink_mission_count_message(
            count=count, mission_type=self._mission_type, **self._target()
        )
        stage, step = "MISSION_COUNT", -1  # step: the item the vehicle asked for last
        self._send(current)
        sent_at = heard_at = self._clock()
        sent: set[int] = set()  # items sent at least once in this transfer
        started = False  # the vehicle has asked for an item
        first_try = True  # the step under way has had no resend and no re-request
        duplicated = False  # this transfer has sent some message twice
        attempts = 1
        asks = 0  # the vehicle's requests for the item under way
        max_asks = 4 * (settings.retries + 1)  # then a vehicle that re-asks forever is stuck

        def nudge_timer() -> float:
            # An item's answer (the next request) is due within the spec's item timeout,
            # or what the link measured; MISSION_COUNT's within the spec's timeout.
            return self._timer(settings.timeout_s if step < 0 else settings.item_timeout_s)

        def first_resend(now: float) -> tuple[int, float]:
            nudges = settings.nudges if settings.adaptive else 0
            return nudges, now + (nudge_timer() if nudges else settings.timeout_s)

        def send_item(seq: int) -> None:
            nonlocal duplicated
            duplicated |= seq in sent
            self._send(messages[seq])
            if seq not in sent:
                sent.add(seq)
                self._report("upload", len(sent), count)

        nudges, resend_at = first_resend(sent_at)
        self._report("upload", 0, count)
        while True:
            all_sent = len(sent) == count
            if all_sent:  # the ACK is due within a round trip: do not wait a whole budget
                silence = max(settings.timeout_s, 3 * self._timer(settings.timeout_s))
            else:
                silence = self._budget(settings.timeout_s)
            give_up = heard_at + silence
            msg = self._recv_mission(min(resend_at, give_up))
            now = self._clock()
            if msg is None:
                if now >= give_up:
                    if all_sent:
                        return "unacknowledged"
                    error = MissionTimeoutError(stage, now - heard_at, attempts, self._transfer)
                    if not started:
                        raise error  # never started: nobody is there to restart with
                    return error
                if now >= resend_at:
                    if step < 0:
                        self._send(current)  # MISSION_COUNT again
                        duplicated = True
                    else:
                        send_item(step)
                        # Its request for the next item may be what was lost: offer the
                        # next ones too, one further with each nudge, which all three
                        # stacks take when next in line (and drop otherwise).
                        depth = settings.nudges - nudges + 1 if settings.lookahead else 0
                        for ahead in range(step + 1, min(step + 1 + depth * (nudges > 0), count)):
                            send_item(ahead)
                    self._resent += 1
                    attempts += 1
                    first_try = False
                    nudges = max(0, nudges - 1)
                    resend_at = now + (nudge_timer() if nudges else settings.timeout_s)
                continue
            kind = msg.get_type()
            if kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
                seq = int(msg.seq)
                if not 0 <= seq < count:
                    raise ProtocolError(f"vehicle asked for item {seq} of a {count}-item mission")
                started = True
                if seq != step:  # a new step: the last one was answered
                    self.stats.observe(failed=not first_try, rtt_s=now - sent_at)
                    first_try, asks = True, 1
                else:
                    first_try = False  # the vehicle's own retry: our answer or its ask was lost
                    asks += 1
                    if asks > max_asks:
                        return MissionTimeoutError(stage, now - heard_at, asks, self._transfer)
                heard_at = now
                stage, step = f"MISSION_ITEM_INT {seq}", seq
                send_item(seq)
                sent_at = now
                attempts = 1
                nudges, resend_at = first_resend(now)
            elif kind == "MISSION_ACK":
                result = int(msg.type)
                if result == mavlink2.MAV_MISSION_ACCEPTED:
                    # An ACCEPTED before every item was sent is a late duplicate of an
                    # earlier operation's ACK: ignore it.
                    if all_sent:
                        self.stats.observe(failed=not first_try, rtt_s=now - sent_at)
                        self._report("upload", count, count)
                        return "acknowledged"
                elif not started:
                    # The answer to MISSION_COUNT is a verdict, except, after a restart, an
                    # ERROR or INVALID_SEQUENCE left over from the transfer before.
                    if self._transfer == 1 or result not in _ANSWERS_TO_DUPLICATES:
                        raise _rejected(msg, "upload")
                elif result == mavlink2.MAV_MISSION_OPERATION_CANCELLED:
                    return MissionTimeoutError(stage, now - heard_at, attempts, self._transfer)
                elif result == mavlink2.MAV_MISSION_INVALID_SEQUENCE:
                    pass  # ArduPilot's answer to an item out of line: it keeps receiving
                elif result == mavlink2.MAV_MISSION_ERROR:
                    # ArduPilot's answer to an item after its transfer ended, PX4's to a
                    # MISSION_COUNT repeated by the link; or a real failure, after which the
                    # vehicle stops asking. At the end it may hide the real ACK, so the
                    # read-back decides; before, silence will tell, and this is the reason
                    # given if every transfer fails.
                    self._refusal = msg
                    if all_sent:
                        return "unacknowledged"
                else:
                    raise _rejected(msg, "upload")

    def download(self, *, mission_type: MissionType = MissionType.MISSION) -> list[MissionItem]:
        """Read the vehicle's mission (MISSION_REQUEST_LIST ... our MISSION_ACK).

        `mission_type` picks the list: the mission, the geofence or the rally points.

        A download whose items stop coming is begun again from MISSION_REQUEST_LIST, at
        most ``settings.restarts`` times.

        Raises
        ------
        MissionTimeoutError
            MISSION_COUNT never came, or items stopped coming in every transfer.
        VehicleRejectedError
            The vehicle answered with a MISSION_ACK error.
        """
        self._ensure_connected()
        self._mission_type = MissionType(mission_type)
        self._resent = 0
        for transfer in range(1, self.settings.restarts + 2):
            self._transfer = self.last_download_transfers = transfer
            try:
                return self._download_once()
            except _ItemsStopped as stop:
                if transfer > self.settings.restarts:
                    raise MissionTimeoutError(
                        stop.error.stage, stop.error.waited_s, stop.error.attempts, transfer
                    ) from None
                log.info("download transfer %d stalled (%s); starting again", transfer, stop.error)
        raise AssertionError("unreachable")  # pragma: no cover

    def _download_once(self) -> list[MissionItem]:
        request: Any = mavlink2.MAVLink_mission_request_list_message(
            mission_type=self._mission_type, **self._target()
        )
        count_msg = self._exchange(
            request, lambda m: m.get_type() == "MISSION_COUNT", "MISSION_REQUEST_LIST",
            self.settings.timeout_s, busy_retry=True,
        )  # fmt: skip
        count = int(count_msg.count)
        self._report("download", 0, count)
        items: list[MissionItem] = []
        for seq in range(count):
            request = mavlink2.MAVLink_mission_request_int_message(
                seq=seq, mission_type=self._mission_type, **self._target()
            )
            try:
                item_msg = self._exchange(
                    request, _is_item(seq), f"MISSION_REQUEST_INT {seq}",
                    self.settings.item_timeout_s, busy_retry=True,
                )  # fmt: skip
            except MissionTimeoutError as error:
                raise _ItemsStopped(error) from None
            items.append(from_message(item_msg))
            self._report("download", seq + 1, count)
        self._send(
            mavlink2.MAVLink_mission_ack_message(
                type=mavlink2.MAV_MISSION_ACCEPTED,
                mission_type=self._mission_type,
                **self._target(),
            )
        )
        return items

    def clear(self, *, mission_type: MissionType = MissionType.MISSION) -> None:
        """Delete one of the vehicle's lists (MISSION_CLEAR_ALL -> MISSION_ACK)."""
        self._ensure_connected()
        self._mission_type = MissionType(mission_type)
        self._resent, self._transfer = 0, 1
        request: Any = mavlink2.MAVLink_mission_clear_all_message(
            mission_type=self._mission_type, **self._target()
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
        base_s: float,
        *,
        accept_ack: bool = False,
        busy_retry: bool = False,
    ) -> Any:
        """Send `request` until a wanted answer comes; MISSION_ACK errors raise.

        `base_s` is the spec's timeout for this kind of step; the retry timer and the budget
        follow from it and the link's measurements. With `busy_retry`, MAV_MISSION_DENIED
        (ArduPilot while it still receives an upload) is asked again rather than raised.
        """
        self._send(request)
        start = sent_at = self._clock()
        timer, budget = self._timer(base_s), self._budget(base_s)
        attempts = 1
        while True:
            msg = self._recv_mission(min(sent_at + timer, start + budget))
            now = self._clock()
            if msg is None:
                if now >= start + budget:
                    raise MissionTimeoutError(stage, now - start, attempts, self._transfer)
                if now >= sent_at + timer:
                    self._send(request)
                    self._resent += 1
                    attempts += 1
                    sent_at = now
                continue
            if msg.get_type() == "MISSION_ACK" and msg.type != mavlink2.MAV_MISSION_ACCEPTED:
                if busy_retry and msg.type == mavlink2.MAV_MISSION_DENIED:
                    timer = max(timer, base_s)  # busy: ask again at the spec's pace
                    continue
                if busy_retry and msg.type in _ANSWERS_TO_DUPLICATES:
                    continue  # a late answer to an upload's duplicate item, not to us
                raise _rejected(msg, stage)
            if wanted(msg) and (accept_ack or msg.get_type() != "MISSION_ACK"):
                self.stats.observe(failed=attempts > 1, rtt_s=now - sent_at)
                return msg
            # anything else (duplicates, stale ACKs, out-of-sequence items) is dropped

    def _skip_home(self, mission_type: MissionType) -> bool:
        # ArduPilot's home sits at seq 0 of the mission only, never of the fence or rally list
        assert self.vehicle is not None
        return self.vehicle.is_ardupilot and mission_type == MissionType.MISSION

    def upload_verified(
        self,
        items: Sequence[MissionItem],
        *,
        skip_seq0_position: bool | None = None,
        mission_type: MissionType = MissionType.MISSION,
    ) -> VerifyReport:
        """Upload, read back, and compare item by item at wire precision.

        Parameters
        ----------
        items : sequence of MissionItem
        skip_seq0_position : bool, optional
            Ignore item 0's position (the vehicle's own home). Default: True for an
            ArduPilot mission (detected from the heartbeat), else False.
        mission_type : MissionType
            The vehicle's list to write: the mission, the geofence or the rally points.

        Raises
        ------
        VerificationError
            If the read-back differs; lists the differences.
        """
        self._ensure_connected()
        assert self.vehicle is not None
        start = self._clock()
        skip = self._skip_home(mission_type) if skip_seq0_position is None else skip_seq0_position
        report = self.upload(items, skip_seq0_position=skip, mission_type=mission_type)
        if report.read_back is not None:
            received, download_transfers = list(report.read_back), 0
        else:
            received = self.download(mission_type=mission_type)
            download_transfers = self.last_download_transfers
        differences = diff_items(items, received, skip_seq0_position=skip)
        if differences:
            raise VerificationError(differences)
        return VerifyReport(
            tuple(items), tuple(received), skip, report, download_transfers,
            self._clock() - start,
        )  # fmt: skip


class _ItemsStopped(Exception):
    """A download's items stopped coming: restart it (internal to MissionClient.download)."""

    def __init__(self, error: MissionTimeoutError) -> None:
        super().__init__(str(error))
        self.error = error
