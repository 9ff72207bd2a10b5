"""``/v1/plans``: queue a plan (202 + Location), show its state and result, list plans."""

from __future__ import annotations

import asyncio
import contextlib
from typing import Annotated, Any, Literal

import numpy as np
from fastapi import APIRouter, Query, Response
from fastapi.concurrency import run_in_threadpool

from planner import LocalFrame
from planner.errors import InvalidInputError
from service.api.deps import JobsDep, OperatorDep, SettingsDep, StoreDep
from service.api.errors import ApiError, NotFoundError, problem_responses
from service.api.routes.missions import done_result
from service.config import Settings
from service.schemas import PlanCreate, PlanList, PlanPublic, normalise_plan, plan_public
from service.storage.store import Store, TileRecord
from service.work.runner import RETRYABLE_CODES

router = APIRouter(prefix="/plans", tags=["plans"])

GEOJSON = "application/geo+json"


def _check_inside(tile: TileRecord, local: dict[str, Any]) -> None:
    """Refuse endpoints and observers off the tile's footprint before queueing (422, naming them).

    The exact test (holes, no-data, TIN outline) is the planner's, in the worker; this
    one catches the common mistake (swapped lon/lat, wrong tile) at once.
    """
    bounds = tile.metadata.get("bounds_lonlat")
    if not bounds:
        return
    frame = LocalFrame(**tile.metadata["frame"])
    points = [("start", local["start_xy_m"]), ("goal", local["goal_xy_m"])]
    points += [(f"observers[{i}]", xy) for i, xy in enumerate(local.get("observers_xy_m", []))]
    for which, (x, y) in points:
        lon, lat = (float(v[0]) for v in frame.to_lonlat(np.array([x]), np.array([y])))
        margin = 1e-9
        if not (
            bounds["west"] - margin <= lon <= bounds["east"] + margin
            and bounds["south"] - margin <= lat <= bounds["north"] + margin
        ):
            raise ApiError(
                422,
                "point_off_terrain",
                f"{which} (lon {lon:.6f}, lat {lat:.6f}) lies outside tile {tile.id} "
                f"(lon {bounds['west']:.6f}..{bounds['east']:.6f}, "
                f"lat {bounds['south']:.6f}..{bounds['north']:.6f})",
            )


def _check_apart(tile: TileRecord, local: dict[str, Any]) -> None:
    """Refuse a start and goal closer than one cell (422 ``endpoints_too_close``)."""
    resolution = tile.metadata.get("resolution_m") or {}
    cell = max((float(v) for v in resolution.values() if v), default=0.0)
    gap = float(np.hypot(*np.subtract(local["goal_xy_m"], local["start_xy_m"])))
    if gap <= cell or gap == 0.0:
        raise ApiError(
            422,
            "endpoints_too_close",
            f"start and goal are {gap:.2f} m apart, not more than one cell ({cell:g} m): "
            "there is no route to plan",
        )


def _check_queue(store: Store, settings: Settings, operator: str | None) -> None:
    """Refuse a plan past the queue's bounds: 429 with Retry-After."""
    total = store.count_unfinished()
    mine = store.count_unfinished(operator) if operator is not None else total
    if total >= settings.max_queued_plans or mine >= settings.max_queued_per_operator:
        limit = (
            f"{settings.max_queued_plans} in all"
            if total >= settings.max_queued_plans
            else f"{settings.max_queued_per_operator} per operator"
        )
        raise ApiError(
            429,
            "queue_full",
            f"too many plans queued or running ({limit}); try again later or cancel some "
            "(DELETE /v1/plans/{id})",
            headers={"Retry-After": "30"},
        )


@router.post(
    "",
    status_code=202,
    responses={
        200: {"description": "The same request was made before: its plan", "model": PlanPublic},
        **problem_responses(),
    },
)
def create(
    body: PlanCreate,
    response: Response,
    store: StoreDep,
    jobs: JobsDep,
    settings: SettingsDep,
    operator: OperatorDep,
) -> PlanPublic:
    """Queue a plan; 202 with its URL in ``Location`` (200 if this request exists already)."""
    tile = store.get_tile(body.tile_id)
    if tile is None:
        raise ApiError(422, "unknown_tile", f"body.tile_id: no tile with id {body.tile_id!r}")
    try:
        key, stored = normalise_plan(body, tile)
    except InvalidInputError as exc:
        raise ApiError(422, "invalid_input", str(exc)) from None
    _check_inside(tile, stored["local"])
    _check_apart(tile, stored["local"])
    _check_queue(store, settings, operator)
    plan, created = store.create_plan(
        plan_id=key[:24],
        request_key=key,
        tile_id=tile.id,
        request=stored,
        created_by=operator,
        retry_codes=RETRYABLE_CODES,
    )
    if created:
        jobs.notify()
    response.status_code = 202 if created else 200
    response.headers["Location"] = f"/v1/plans/{plan.id}"
    return plan_public(plan, store.get_result(plan.id))


@router.get("")
def list_plans(
    store: StoreDep,
    status: Literal["queued", "running", "done", "failed"] | None = None,
    limit: Annotated[int, Query(ge=1, le=1000)] = 100,
    offset: Annotated[int, Query(ge=0)] = 0,
) -> PlanList:
    """List plans, newest first (without their results: GET a plan for those)."""
    plans, total = store.list_plans(status=status, limit=limit, offset=offset)
    return PlanList(items=[plan_public(p, None) for p in plans], total=total)


WAIT_RECHECK_S = 1.0
"""How often a waiting GET reads the plan again: a plan run by another process on the
same database (a second service) wakes no waiter here."""


@router.get("/{plan_id}", responses=problem_responses(404))
async def show(
    plan_id: str,
    store: StoreDep,
    jobs: JobsDep,
    wait_s: Annotated[
        float,
        Query(
            ge=0,
            le=60,
            description="wait up to this long for a queued or running plan to end (done or "
            "failed) before answering, instead of polling; 0: answer at once",
        ),
    ] = 0.0,
) -> PlanPublic:
    """Show a plan: status, progress by stage, and the path, report and mission when done.

    With ``wait_s`` the answer comes as soon as the plan is done or failed, or after
    ``wait_s`` with its status then (still ``queued`` or ``running``): one request instead
    of a poll every fraction of a second, answered the moment the worker finishes.
    """
    loop = asyncio.get_running_loop()
    deadline = loop.time() + wait_s
    while True:
        ended = jobs.end_of(plan_id)  # before the read: an end in between still wakes us
        plan = await run_in_threadpool(store.get_plan, plan_id)
        if plan is None:
            raise NotFoundError("plan", plan_id)
        left = deadline - loop.time()
        if plan.status in ("done", "failed") or left <= 0:
            break
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(ended.wait(), min(left, WAIT_RECHECK_S))
    if plan.status != "done":
        return plan_public(plan, None)
    return await run_in_threadpool(lambda: plan_public(plan, store.get_result(plan_id)))


@router.get(
    "/{plan_id}/path",
    response_class=Response,
    responses={
        200: {
            "description": "RFC 7946 FeatureCollection: the path (LineString of [lon, lat, "
            "elevation_m], role 'path', properties.vertical_datum), start, goal and the "
            "ridge/valley lines",
            "content": {GEOJSON: {"schema": {"type": "object"}}},
        },
        **problem_responses(404, 409),
    },
)
def path(plan_id: str, store: StoreDep) -> Response:
    """Return the planned path as GeoJSON."""
    result = done_result(store, plan_id)
    return Response(content=result.path_geojson, media_type=GEOJSON)


@router.get(
    "/{plan_id}/report",
    responses={
        200: {
            "description": "The plan's report, the document `ridgevalley plan` writes as "
            "report.json (less the names of the files it wrote): tactic and method, the "
            "path's figures against the straight line and the shortest path (which are "
            "independent of the objective is listed in `figures`), exposure, the terrain "
            "scale and lengths it used, and the mission (parts, items, flight) or the "
            "mission error",
            "content": {"application/json": {"schema": {"type": "object"}}},
        },
        **problem_responses(404, 409),
    },
)
def report(plan_id: str, store: StoreDep) -> dict[str, Any]:
    """Return the plan's report (the CLI's report.json)."""
    return done_result(store, plan_id).summary


@router.delete("/{plan_id}", responses=problem_responses(404, 409))
def cancel(plan_id: str, store: StoreDep, jobs: JobsDep) -> PlanPublic:
    """Cancel a queued or running plan; a running one's worker is killed and replaced.

    The plan ends ``failed`` with code ``cancelled``; posting the same request again plans
    it again.
    """
    plan = store.get_plan(plan_id)
    if plan is None:
        raise NotFoundError("plan", plan_id)
    if not store.cancel_plan(plan_id, "cancelled by its client"):
        raise ApiError(409, "plan_finished", f"plan {plan_id} is {plan.status}: nothing to cancel")
    jobs.cancel(plan_id)  # a running plan's worker is killed, so its slot is free at once
    jobs.notify()
    cancelled = store.get_plan(plan_id)
    assert cancelled is not None
    return plan_public(cancelled, None)
