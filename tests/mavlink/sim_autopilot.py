"""A simulated autopilot: the vehicle side of the MAVLink mission protocol on 127.0.0.1.

Speaks pymavlink on real UDP (or TCP) sockets, in a background thread, and behaves like the
strict real autopilots: it answers only messages addressed to its own system/component
ids, asks for items with MISSION_REQUEST_INT (or the legacy MISSION_REQUEST), re-requests
on its own timeouts, and rejects a MISSION_COUNT above its capacity with
MAV_MISSION_NO_SPACE. Packet loss, duplication and reordering can be injected in both
directions from a seeded random source. ``ardupilot_storage`` emulates what ArduPilot's
AP_Mission keeps of each item (home at seq 0, integer params, centimetre altitudes,
non-INT frame spellings), so tests can check that ArduPilot missions survive it.

Importable by service tests: ``from tests.mavlink.sim_autopilot import SimAutopilot, SimConfig``.
"""

from __future__ import annotations

import random
import select
import socket
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mav

from mavlink.messages import from_message, to_message
from mavlink.mission import POSITIONAL_COMMANDS, Command, Frame, MissionItem, base_frame


@dataclass
class SimConfig:
    """Behaviour of the simulated vehicle (times in seconds, probabilities in [0, 1])."""

    system_id: int = 1
    component_id: int = 1
    autopilot: int = mav.MAV_AUTOPILOT_PX4
    mav_type: int = mav.MAV_TYPE_QUADROTOR
    capacity: int = 500
    loss_in: float = 0.0  # drop a packet coming from the GCS
    loss_out: float = 0.0  # drop a packet going to the GCS
    duplicate: float = 0.0  # send / process a packet twice (each direction)
    reorder: float = 0.0  # hold a packet back until after the next one (each direction)
    seed: int = 0
    legacy_requests: bool = False  # ask with MISSION_REQUEST instead of MISSION_REQUEST_INT
    mavlink1: bool = False
    timeout_s: float = 1.5
    retries: int = 5
    heartbeat_interval_s: float = 1.0
    lose_heartbeats: bool = True  # False: loss applies to mission messages only
    ardupilot_storage: bool = False
    home: tuple[float, float, float] = (47.3977419, 8.5455938, 488.0)  # lat, lon, alt AMSL
    reject_count_with: int | None = None  # answer MISSION_COUNT with this MAV_MISSION_RESULT
    # ArduPilot's answers to items it did not ask for (GCS_Common / MissionItemProtocol):
    # MAV_MISSION_INVALID_SEQUENCE mid-upload, MAV_MISSION_ERROR when not receiving at all
    ardupilot_acks: bool = False
    initial_mission: list[MissionItem] = field(default_factory=list)
    fence_capacity: int = 64  # items of the fence list (mission_type FENCE); PX4's default
    rally_capacity: int = 8  # items of the rally list (PX4's DM_KEY_SAFE_POINTS_MAX)


def _ardupilot_store(seq: int, item: MissionItem, home: tuple[float, float, float]) -> MissionItem:
    """What AP_Mission (Copter/Rover build) reports back for an uploaded item."""
    f32 = np.float32
    if seq == 0:  # slot 0 is always the vehicle's own home
        return MissionItem(
            command=Command.NAV_WAYPOINT, frame=Frame.GLOBAL, lat_deg=home[0], lon_deg=home[1],
            alt_m=float(f32(f32(int(f32(home[2]) * f32(100.0))) * f32(0.01))),
        )  # fmt: skip
    params = [0.0, 0.0, 0.0, 0.0]
    if item.command in (Command.NAV_WAYPOINT, Command.NAV_TAKEOFF):
        params[0] = float(int(f32(item.param1)) & 0xFFFF)
    elif item.command == Command.NAV_LAND:
        params[0] = float(int(f32(item.param1)) & 0xFFFF)
        params[3] = -1.0 if item.param4 < 0 else 1.0
    elif item.command == Command.DO_CHANGE_SPEED:
        params[0] = float(int(item.param1) & 0xFF)
        params[1] = float(f32(item.param2))
        params[2] = float(int(item.param3))
    if item.command in POSITIONAL_COMMANDS:
        alt_cm = int(f32(f32(item.alt_m) * f32(100.0)))
        return MissionItem(
            command=item.command, frame=base_frame(item.frame), lat_deg=item.lat_deg,
            lon_deg=item.lon_deg, alt_m=float(f32(f32(alt_cm) * f32(0.01))),
            param1=params[0], param2=params[1], param3=params[2], param4=params[3],
        )  # fmt: skip
    return MissionItem(
        command=item.command, frame=Frame.GLOBAL, param1=params[0], param2=params[1],
        param3=params[2], param4=params[3],
    )  # fmt: skip


def _ardupilot_fence_store(item: MissionItem) -> MissionItem:
    """What ArduPilot reports back for a fence item (``get_item_as_mission_item``).

    Only the command, param1 (vertex count or radius, float) and x/y survive; frame, z and
    autocontinue come back as 0.
    """
    return MissionItem(
        command=item.command, frame=Frame.GLOBAL, lat_deg=item.lat_deg, lon_deg=item.lon_deg,
        param1=float(np.float32(item.param1)), autocontinue=False,
    )  # fmt: skip


class SimAutopilot:
    """Run with ``with SimAutopilot.udp_server(config) as sim:`` and connect to ``sim.address``.

    ``udp_server``: the sim binds a port and waits for the GCS (GCS uses ``udpout``).
    ``udp_client``: the sim sends to a GCS port (GCS uses ``udpin``).
    ``tcp_server``: the sim listens on TCP (GCS uses ``tcp``).
    """

    def __init__(self, config: SimConfig, sock: socket.socket, peer: Any, *, tcp: bool) -> None:
        self.config = config
        self._sock = sock
        self._peer = peer
        self._follow_sender = peer is None  # server mode: answer whoever spoke last
        self._tcp = tcp
        self._conn: socket.socket | None = None
        self._rng = random.Random(config.seed)
        self._mav = mav.MAVLink(None, srcSystem=config.system_id, srcComponent=config.component_id)
        self._mav.robust_parsing = True
        # one list per MAV_MISSION_TYPE (mission, fence, rally), kept apart as autopilots do
        self.lists: dict[int, list[MissionItem]] = {
            mav.MAV_MISSION_TYPE_MISSION: list(config.initial_mission),
            mav.MAV_MISSION_TYPE_FENCE: [],
            mav.MAV_MISSION_TYPE_RALLY: [],
        }
        self._type = mav.MAV_MISSION_TYPE_MISSION  # the list the operation under way is on
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._held_out: bytes | None = None
        self._held_in: bytes | None = None
        # upload state
        self._receiving = False
        self._count = 0
        self._next = 0
        self._items: list[MissionItem] = []
        self._deadline = 0.0
        self._attempts = 0
        self._last_upload_count = -1
        self.requests_sent = 0  # for tests
        self.ignored_foreign = 0

    @property
    def mission(self) -> list[MissionItem]:
        return self.lists[mav.MAV_MISSION_TYPE_MISSION]

    @mission.setter
    def mission(self, items: list[MissionItem]) -> None:
        self.lists[mav.MAV_MISSION_TYPE_MISSION] = items

    # --- constructors -------------------------------------------------------------------

    @classmethod
    def udp_server(cls, config: SimConfig) -> SimAutopilot:
        """Bind 127.0.0.1:<free port>; the GCS connects with ``udpout:127.0.0.1:PORT``."""
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind(("127.0.0.1", 0))
        return cls(config, sock, None, tcp=False)

    @classmethod
    def udp_client(cls, config: SimConfig, gcs_port: int) -> SimAutopilot:
        """Send to the GCS listening on 127.0.0.1:`gcs_port` (``udpin``)."""
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind(("127.0.0.1", 0))
        return cls(config, sock, ("127.0.0.1", gcs_port), tcp=False)

    @classmethod
    def tcp_server(cls, config: SimConfig) -> SimAutopilot:
        """Listen on 127.0.0.1:<free port> for one TCP client."""
        sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.bind(("127.0.0.1", 0))
        sock.listen(1)
        return cls(config, sock, None, tcp=True)

    @property
    def port(self) -> int:
        return int(self._sock.getsockname()[1])

    def __enter__(self) -> SimAutopilot:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        if self._conn is not None:
            self._conn.close()
        self._sock.close()

    # --- wire ---------------------------------------------------------------------------

    def _raw_send(self, data: bytes) -> None:
        try:
            if self._tcp:
                if self._conn is not None:
                    self._conn.sendall(data)
            elif self._peer is not None:
                self._sock.sendto(data, self._peer)
        except OSError:
            pass

    def _send(self, msg: Any, *, lossy: bool = True) -> None:
        data = bytes(msg.pack(self._mav, force_mavlink1=self.config.mavlink1))
        self._mav.seq = (self._mav.seq + 1) % 256
        if self._tcp or not lossy:  # TCP is reliable: no injected faults
            self._raw_send(data)
            return
        rng, cfg = self._rng, self.config
        if rng.random() < cfg.loss_out:
            return
        copies = 2 if rng.random() < cfg.duplicate else 1
        for _ in range(copies):
            if self._held_out is None and rng.random() < cfg.reorder:
                self._held_out = data
                continue
            self._raw_send(data)
            if self._held_out is not None and self._held_out is not data:
                self._raw_send(self._held_out)
                self._held_out = None

    def _incoming(self, data: bytes) -> list[bytes]:
        """Apply inbound faults to one datagram; returns the datagrams to process now."""
        rng, cfg = self._rng, self.config
        if rng.random() < cfg.loss_in:
            return []
        out: list[bytes] = []
        for _ in range(2 if rng.random() < cfg.duplicate else 1):
            if self._held_in is None and rng.random() < cfg.reorder:
                self._held_in = data
                continue
            out.append(data)
            if self._held_in is not None:
                out.append(self._held_in)
                self._held_in = None
        return out

    # --- main loop ----------------------------------------------------------------------

    def _run(self) -> None:
        next_heartbeat = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            if now >= next_heartbeat:
                next_heartbeat = now + self.config.heartbeat_interval_s
                if self._held_out is not None:  # never hold a packet back for long
                    self._raw_send(self._held_out)
                    self._held_out = None
                self._send(
                    mav.MAVLink_heartbeat_message(
                        type=self.config.mav_type, autopilot=self.config.autopilot,
                        base_mode=0, custom_mode=0, system_status=mav.MAV_STATE_STANDBY,
                        mavlink_version=3,
                    ),
                    lossy=self.config.lose_heartbeats,
                )  # fmt: skip
            if self._receiving and now >= self._deadline:
                self._on_upload_timeout()
            wait = min(next_heartbeat, self._deadline if self._receiving else next_heartbeat)
            for data in self._read(max(0.0, min(wait - time.monotonic(), 0.05))):
                for msg in self._mav.parse_buffer(data) or []:
                    self._handle(msg)

    def _read(self, timeout_s: float) -> list[bytes]:
        if self._tcp:
            if self._conn is None:
                ready, _, _ = select.select([self._sock], [], [], timeout_s)
                if ready:
                    self._conn, _ = self._sock.accept()
                return []
            ready, _, _ = select.select([self._conn], [], [], timeout_s)
            if not ready:
                return []
            data = self._conn.recv(65535)
            return [data] if data else []
        ready, _, _ = select.select([self._sock], [], [], timeout_s)
        if not ready:
            return []
        try:
            data, address = self._sock.recvfrom(65535)
        except OSError:
            return []
        if self._follow_sender:
            self._peer = address
        return self._incoming(data)

    # --- protocol -----------------------------------------------------------------------

    def _ours(self, msg: Any) -> bool:
        target = (getattr(msg, "target_system", None), getattr(msg, "target_component", None))
        if target != (self.config.system_id, self.config.component_id):
            self.ignored_foreign += 1
            return False
        return getattr(msg, "mission_type", 0) in self.lists

    def _to_gcs(self, msg: Any) -> dict[str, int]:
        return {"target_system": msg.get_srcSystem(), "target_component": msg.get_srcComponent()}

    def _ack(self, msg: Any, result: int) -> None:
        self._send(
            mav.MAVLink_mission_ack_message(
                type=result, mission_type=getattr(msg, "mission_type", 0), **self._to_gcs(msg)
            )
        )

    def _request(self, seq: int) -> None:
        self.requests_sent += 1
        cls = (
            mav.MAVLink_mission_request_message
            if self.config.legacy_requests
            else mav.MAVLink_mission_request_int_message
        )
        self._send(
            cls(
                target_system=self._gcs[0], target_component=self._gcs[1], seq=seq,
                mission_type=self._type,
            )
        )  # fmt: skip
        self._deadline = time.monotonic() + self.config.timeout_s

    def _on_upload_timeout(self) -> None:
        if self._attempts >= self.config.retries:
            self._receiving = False  # give up; the stored mission is unchanged
            if self.config.ardupilot_acks:  # ArduPilot says so (MissionItemProtocol::update)
                self._send(
                    mav.MAVLink_mission_ack_message(
                        target_system=self._gcs[0], target_component=self._gcs[1],
                        type=mav.MAV_MISSION_OPERATION_CANCELLED,
                        mission_type=self._type,
                    )
                )  # fmt: skip
            return
        self._attempts += 1
        self._request(self._next)

    def _handle(self, msg: Any) -> None:
        kind = msg.get_type()
        if kind in ("BAD_DATA", "HEARTBEAT") or not kind.startswith("MISSION_"):
            return
        if not self._ours(msg):
            return
        kind_type = int(getattr(msg, "mission_type", 0))
        if self._receiving and kind_type != self._type and kind != "MISSION_COUNT":
            return  # about another list while one is being received: not this upload's
        if kind == "MISSION_COUNT":
            count = int(msg.count)
            if self._receiving and count == self._count and self._next > 0:
                return  # a late duplicate of the COUNT that started this upload
            capacity = {
                mav.MAV_MISSION_TYPE_FENCE: self.config.fence_capacity,
                mav.MAV_MISSION_TYPE_RALLY: self.config.rally_capacity,
            }.get(kind_type, self.config.capacity)
            if count > capacity:
                self._ack(msg, mav.MAV_MISSION_NO_SPACE)
                return
            if self.config.reject_count_with is not None:
                self._ack(msg, self.config.reject_count_with)
                return
            if count == 0:
                self.lists[kind_type] = []
                self._ack(msg, mav.MAV_MISSION_ACCEPTED)
                return
            self._gcs = (msg.get_srcSystem(), msg.get_srcComponent())
            self._type = kind_type
            self._receiving, self._count, self._next, self._items = True, count, 0, []
            self._attempts = 0
            self._request(0)
        elif kind in ("MISSION_ITEM_INT", "MISSION_ITEM"):
            seq = int(msg.seq)
            if self.config.ardupilot_acks and (not self._receiving or seq != self._next):
                self._ack(msg, mav.MAV_MISSION_INVALID_SEQUENCE if self._receiving
                          else mav.MAV_MISSION_ERROR)  # fmt: skip
                return
            if not self._receiving:
                if seq == self._last_upload_count - 1:
                    self._ack(msg, mav.MAV_MISSION_ACCEPTED)  # our final ACK was lost
                return
            if seq < self._next:
                return  # duplicate of an item we already have
            if seq > self._next:
                self._request(self._next)  # out of sequence: ask again for the expected one
                return
            self._items.append(from_message(msg))
            self._next += 1
            self._attempts = 0
            if self._next < self._count:
                self._request(self._next)
                return
            self._receiving = False
            self._last_upload_count = self._count
            items = self._items
            if self.config.ardupilot_storage and self._type == mav.MAV_MISSION_TYPE_MISSION:
                items = [_ardupilot_store(s, it, self.config.home) for s, it in enumerate(items)]
            elif self.config.ardupilot_storage and self._type == mav.MAV_MISSION_TYPE_FENCE:
                items = [_ardupilot_fence_store(it) for it in items]
            self.lists[self._type] = items
            self._ack(msg, mav.MAV_MISSION_ACCEPTED)
        elif kind == "MISSION_REQUEST_LIST":
            self._send(
                mav.MAVLink_mission_count_message(
                    count=len(self.lists[kind_type]), mission_type=kind_type,
                    **self._to_gcs(msg),
                )
            )  # fmt: skip
        elif kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            seq = int(msg.seq)
            stored = self.lists[kind_type]
            if not 0 <= seq < len(stored):
                self._ack(msg, mav.MAV_MISSION_INVALID_SEQUENCE)
                return
            self._send(to_message(stored[seq], seq, mission_type=kind_type, **self._to_gcs(msg)))
        elif kind == "MISSION_CLEAR_ALL":
            self.lists[kind_type] = []
            self._ack(msg, mav.MAV_MISSION_ACCEPTED)
