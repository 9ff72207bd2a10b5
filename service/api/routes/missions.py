"""``/v1/plans/{id}/mission``: the plan's mission as a QGC ``.waypoints``, ``.plan`` or GeoJSON."""

from __future__ import annotations

import io
import json
from collections.abc import Sequence
from typing import Annotated, Literal

from fastapi import APIRouter, Query, Response

from mavlink import Mission, MissionItem
from mavlink.fence import Fence, fence_from_items, write_fence_wpl
from mavlink.geojson import write_geojson
from mavlink.plan_file import write_plan
from mavlink.qgc_wpl import write_qgc_wpl
from service.api.deps import StoreDep
from service.api.errors import ApiError, NotFoundError, problem_responses
from service.storage.codec import item_from_dict, mission_from_dict
from service.storage.store import PlanResult, Store

router = APIRouter(prefix="/plans", tags=["missions"])

MissionFormat = Literal["waypoints", "plan", "geojson"]

_MEDIA = {
    "waypoints": ("text/plain; charset=utf-8", "waypoints"),
    "plan": ("application/json", "plan"),
    "geojson": ("application/geo+json", "geojson"),
}


def done_result(store: Store, plan_id: str) -> PlanResult:
    """Return a finished plan's result.

    Raises
    ------
    NotFoundError
        No such plan.
    ApiError
        409 ``plan_not_done`` while it is not done.
    """
    plan = store.get_plan(plan_id)
    if plan is None:
        raise NotFoundError("plan", plan_id)
    result = store.get_result(plan_id)
    if plan.status != "done" or result is None:
        raise ApiError(409, "plan_not_done", f"plan {plan_id} is {plan.status}, not done")
    return result


def mission_of(result: PlanResult, part: int = 1) -> Mission:
    """Return part `part` (1-based) of a result's missions.

    A route too long for one mission is stored as consecutive parts; a route that fits
    has one part.

    Raises
    ------
    NotFoundError
        No such part.
    ApiError
        422 with the mission's own error code when the path could not become a mission
        for the plan's vehicle profile.
    """
    if not result.missions:
        error = result.mission_error or {"code": "mission_error", "detail": "no mission"}
        raise ApiError(422, error["code"], f"no mission for this plan: {error['detail']}")
    if not 1 <= part <= len(result.missions):
        raise ApiError(
            404,
            "mission_part_not_found",
            f"plan {result.plan_id}'s route has {len(result.missions)} mission part(s), not {part}",
        )
    return mission_from_dict(result.missions[part - 1])


def fence_of(result: PlanResult) -> Fence | None:
    """Return the geofence sent with a result's missions, None when it has none."""
    return fence_from_items([item_from_dict(i) for i in result.fence]) if result.fence else None


def rally_of(result: PlanResult) -> list[MissionItem]:
    """Return the rally points sent with a result's missions (empty: none)."""
    return [item_from_dict(item) for item in result.rally or ()]


def render(
    mission: Mission,
    fmt: MissionFormat,
    fence: Fence | None = None,
    rally: Sequence[MissionItem] = (),
) -> str:
    """Render the mission file in `fmt` as text (a .plan carries `fence` and `rally`)."""
    buffer = io.StringIO()
    if fmt == "waypoints":
        write_qgc_wpl(buffer, mission.items)
    elif fmt == "plan":
        write_plan(buffer, mission, fence=fence, rally=rally)
    else:
        write_geojson(buffer, mission)
    return buffer.getvalue()


@router.get(
    "/{plan_id}/mission",
    response_class=Response,
    responses={
        200: {
            "description": "The mission file (QGC WPL 110 text, QGroundControl .plan JSON, or "
            "GeoJSON of the flown route)",
            "content": {
                "text/plain": {"schema": {"type": "string"}},
                "application/json": {"schema": {"type": "object"}},
                "application/geo+json": {"schema": {"type": "object"}},
            },
        },
        **problem_responses(404, 409),
    },
)
def download(
    plan_id: str,
    store: StoreDep,
    format: Annotated[MissionFormat, Query(description="file format")] = "waypoints",
    part: Annotated[
        int,
        Query(ge=1, description="which part of a route split into several missions (1-based)"),
    ] = 1,
) -> Response:
    """Download the plan's mission for its vehicle profile (one part of a split route)."""
    result = done_result(store, plan_id)
    text = render(mission_of(result, part), format, fence_of(result), rally_of(result))
    if format != "waypoints":
        json.loads(text)  # the writers emit strict JSON; fail here rather than at the client
    media_type, suffix = _MEDIA[format]
    name = f"plan-{plan_id}" if part == 1 else f"plan-{plan_id}-part{part:02d}"
    return Response(
        content=text,
        media_type=media_type,
        headers={"Content-Disposition": f'attachment; filename="{name}.{suffix}"'},
    )


@router.get(
    "/{plan_id}/fence",
    response_class=Response,
    responses={
        200: {
            "description": "The geofence sent with the mission (every no_go polygon as an "
            "exclusion, the corridor as an inclusion): QGC WPL 110 fence items, what "
            "MAVProxy's `fence load` reads; the .plan download carries it as geoFence",
            "content": {"text/plain": {"schema": {"type": "string"}}},
        },
        **problem_responses(404, 409),
    },
)
def download_fence(plan_id: str, store: StoreDep) -> Response:
    """Download the plan's geofence (fence.waypoints)."""
    result = done_result(store, plan_id)
    mission_of(result)  # a plan without a mission has no fence either: say why
    fence = fence_of(result)
    if fence is None:
        raise ApiError(404, "no_fence", f"plan {plan_id} has no geofence (no no_go areas)")
    buffer = io.StringIO()
    write_fence_wpl(buffer, fence)
    return _waypoints_file(buffer.getvalue(), f"plan-{plan_id}-fence.waypoints")


@router.get(
    "/{plan_id}/rally",
    response_class=Response,
    responses={
        200: {
            "description": "The rally points sent with the mission (the least-seen places "
            "along the route): QGC WPL 110 NAV_RALLY_POINT items, what MAVProxy's "
            "`rally load` reads; the .plan download carries them as rallyPoints",
            "content": {"text/plain": {"schema": {"type": "string"}}},
        },
        **problem_responses(404, 409),
    },
)
def download_rally(plan_id: str, store: StoreDep) -> Response:
    """Download the plan's rally points (rally.waypoints)."""
    result = done_result(store, plan_id)
    mission_of(result)  # a plan without a mission has no rally points either: say why
    rally = rally_of(result)
    if not rally:
        raise ApiError(404, "no_rally", f"plan {plan_id} has no rally points (ask for rally: N)")
    buffer = io.StringIO()
    write_qgc_wpl(buffer, rally)
    return _waypoints_file(buffer.getvalue(), f"plan-{plan_id}-rally.waypoints")


def _waypoints_file(text: str, filename: str) -> Response:
    """Return a QGC WPL 110 download named `filename`."""
    return Response(
        content=text,
        media_type="text/plain; charset=utf-8",
        headers={"Content-Disposition": f'attachment; filename="{filename}"'},
    )
