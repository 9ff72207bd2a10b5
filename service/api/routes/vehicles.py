"""``/v1/vehicles``: the operator's vehicles, and mission upload to one of them by name.

A client names a configured vehicle; the connection comes from the operator's settings
only, so no request can make the server open an address of the client's choosing.
"""

from __future__ import annotations

import threading
from enum import IntEnum

import anyio.to_thread
from fastapi import APIRouter

from mavlink import Command, Frame
from mavlink.transfer import MissionClient, MissionType, open_link
from service.api.deps import SettingsDep, StoreDep
from service.api.errors import ApiError, NotFoundError, problem_responses
from service.api.routes.missions import done_result, fence_of, mission_of, rally_of
from service.config import VehicleConfig
from service.schemas import (
    ReadBackItemPublic,
    UploadCreate,
    UploadPublic,
    VehicleList,
    VehiclePublic,
)

router = APIRouter(prefix="/vehicles", tags=["vehicles"])

_busy: dict[str, threading.Lock] = {}
_busy_guard = threading.Lock()


def _vehicle_lock(name: str) -> threading.Lock:
    with _busy_guard:
        return _busy.setdefault(name, threading.Lock())


@router.get("")
def list_vehicles(settings: SettingsDep) -> VehicleList:
    """List the vehicles the operator configured (names and profiles, never addresses)."""
    return VehicleList(
        items=[
            VehiclePublic(name=name, profile=v.profile, description=v.description)
            for name, v in sorted(settings.vehicles.items())
        ]
    )


def _upload(name: str, vehicle: VehicleConfig, body: UploadCreate, store: StoreDep) -> UploadPublic:
    result = done_result(store, body.plan_id)
    mission = mission_of(result, body.part)
    if mission.profile.name != vehicle.profile:
        raise ApiError(
            409,
            "profile_mismatch",
            f"plan {body.plan_id} was built for {mission.profile.name}, but vehicle {name!r} "
            f"is {vehicle.profile}; plan again with profile={vehicle.profile!r}",
        )
    fence = fence_of(result) if body.fence else None
    if body.fence and fence is None:
        raise ApiError(409, "no_fence", f"plan {body.plan_id} has no geofence to upload")
    rally = rally_of(result) if body.rally else []
    if body.rally and not rally:
        raise ApiError(409, "no_rally", f"plan {body.plan_id} has no rally points to upload")
    lock = _vehicle_lock(name)
    if not lock.acquire(blocking=False):
        raise ApiError(409, "vehicle_busy", f"an upload to {name!r} is in progress")
    try:
        with MissionClient(
            open_link(vehicle.connection), settings=vehicle.transfer_settings()
        ) as client:
            info = client.connect()
            report = client.upload_verified(mission.items)
            fenced = rallied = None
            if fence is not None:
                fenced = client.upload_verified(
                    fence.items, skip_seq0_position=False, mission_type=MissionType.FENCE
                )
            if rally:
                rallied = client.upload_verified(
                    rally, skip_seq0_position=False, mission_type=MissionType.RALLY
                )
    finally:
        lock.release()
    return UploadPublic(
        vehicle=name,
        plan_id=body.plan_id,
        part=body.part,
        profile=mission.profile.name,
        items=len(report.received),
        fence_items=None if fenced is None else len(fenced.received),
        rally_items=None if rallied is None else len(rallied.received),
        verified=True,
        system_id=info.system_id,
        component_id=info.component_id,
        home_position_from_vehicle=report.skipped_home_position,
        acknowledged=report.upload.acknowledged,
        transfers=report.upload.transfers,
        read_back_transfers=report.download_transfers,
        resent=report.upload.resent,
        elapsed_s=round(report.elapsed_s, 3),
        summary=report.summary(),
        read_back=[
            ReadBackItemPublic(
                seq=seq,
                command=_name(Command, item.command),
                frame=_name(Frame, item.frame),
                lat_deg=item.lat_deg,
                lon_deg=item.lon_deg,
                alt_m=item.alt_m,
                as_sent=not (seq == 0 and report.skipped_home_position),
            )
            for seq, item in enumerate(report.received)
        ],
    )


def _name(kind: type[IntEnum], value: int) -> str:
    """Return the enum member's name for `value`, else the number as text."""
    try:
        return kind(value).name
    except ValueError:
        return str(value)


@router.post("/{name}/mission", responses=problem_responses(404, 409, 502, 504))
async def upload_mission(
    name: str, body: UploadCreate, settings: SettingsDep, store: StoreDep
) -> UploadPublic:
    """Upload a finished plan's mission to a configured vehicle and verify the read-back."""
    vehicle = settings.vehicles.get(name)
    if vehicle is None:
        raise NotFoundError("vehicle", name)
    return await anyio.to_thread.run_sync(lambda: _upload(name, vehicle, body, store))
