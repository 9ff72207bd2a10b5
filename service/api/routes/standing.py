"""``/v1/standing-missions`` and ``/v1/replan``: standing missions, revisions, the re-plan job.

A standing mission is planned at once (revision 1) and again by the re-plan job
(``ridgevalley replan --once`` or ``serve``'s interval) whenever newer terrain covers it.
Reads settle finished revisions first, so a revision's state and change report are
current whether or not a re-plan run has looked at it since its plan finished.
"""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Annotated

import anyio.to_thread
from fastapi import APIRouter, Query, Response

from planner.errors import InvalidInputError
from service.api.deps import JobsDep, OperatorDep, SettingsDep, StoreDep
from service.api.errors import ApiError, NotFoundError, problem_responses
from service.api.routes import vehicles
from service.api.routes.missions import _MEDIA as MISSION_MEDIA
from service.api.routes.missions import (
    MissionFormat,
    done_result,
    fence_of,
    mission_of,
    rally_of,
    render,
)
from service.replan.standing import (
    EndpointOffTileError,
    NoTerrainError,
    Revision,
    RunRecord,
    StandingMission,
    StandingStore,
    check_on_tile,
    newest_terrain_for,
    plan_create,
    queue_revision,
    settle,
)
from service.schemas import (
    Bounds,
    ChangeReportPublic,
    ErrorPublic,
    QuarantinedPublic,
    QuarantineList,
    ReplanRunList,
    ReplanRunPublic,
    RevisionList,
    RevisionPublic,
    StandingCreate,
    StandingList,
    StandingPublic,
    StandingUpload,
    TerrainVersionList,
    TerrainVersionPublic,
    UploadCreate,
    UploadPublic,
    normalise_plan,
)
from service.storage.store import Store

router = APIRouter(tags=["standing"])

GEOJSON = "application/geo+json"


def _time(value: float | None) -> datetime | None:
    return None if value is None else datetime.fromtimestamp(value, tz=UTC)


def revision_public(revision: Revision) -> RevisionPublic:
    """Render a revision."""
    base = f"/v1/standing-missions/{revision.mission_id}/revisions/{revision.revision}"
    links = {"self": base, "plan": f"/v1/plans/{revision.plan_id}"}
    if revision.status == "done":
        links |= {"mission": f"{base}/mission", "path": f"{base}/path"}
    error = None
    if revision.status == "failed":
        error = ErrorPublic(
            code=revision.error_code or "internal", detail=revision.error_detail or ""
        )
    bounds = None
    if revision.bbox is not None:
        west, south, east, north = revision.bbox
        bounds = Bounds(west=west, south=south, east=east, north=north)
    return RevisionPublic(
        mission_id=revision.mission_id,
        revision=revision.revision,
        status=revision.status,
        reason=revision.reason,
        tile_id=revision.tile_id,
        plan_id=revision.plan_id,
        base_revision=revision.base_revision,
        created_at=datetime.fromtimestamp(revision.created_at, tz=UTC),
        settled_at=_time(revision.settled_at),
        change=None if revision.change is None else ChangeReportPublic(**revision.change),
        error=error,
        path_bounds_lonlat=bounds,
        run_id=revision.run_id,
        links=links,
    )


def standing_public(standing: StandingStore, mission: StandingMission) -> StandingPublic:
    """Render a mission with its latest done revision."""
    revisions = standing.revisions(mission.id)
    latest = standing.latest_done(mission.id)
    pending = [r.revision for r in revisions if r.status == "pending"]
    base = f"/v1/standing-missions/{mission.id}"
    return StandingPublic(
        id=mission.id,
        name=mission.name,
        vehicle=mission.vehicle,
        created_at=datetime.fromtimestamp(mission.created_at, tz=UTC),
        start=mission.start_lonlat,
        goal=mission.goal_lonlat,
        request=mission.template,
        revisions=len(revisions),
        latest_revision=None if latest is None else latest.revision,
        latest=None if latest is None else revision_public(latest),
        pending_revision=max(pending) if pending else None,
        links={
            "self": base,
            "revisions": f"{base}/revisions",
            "mission": f"{base}/mission",
            "path": f"{base}/path",
        },
    )


def _standing(store: Store, tolerance_m: float) -> StandingStore:
    standing = StandingStore(store)
    settle(standing, tolerance_m=tolerance_m)
    return standing


def _mission_or_404(standing: StandingStore, mission_id: str) -> StandingMission:
    mission = standing.get_mission(mission_id)
    if mission is None:
        raise NotFoundError("standing mission", mission_id)
    return mission


def _revision_or_error(standing: StandingStore, mission_id: str, revision: int | None) -> Revision:
    """Return the asked revision (default: the latest done), or raise 404/409."""
    _mission_or_404(standing, mission_id)
    if revision is None:
        found = standing.latest_done(mission_id)
        if found is None:
            raise ApiError(
                409, "plan_not_done", f"standing mission {mission_id} has no done revision yet"
            )
        return found
    found = standing.get_revision(mission_id, revision)
    if found is None:
        raise NotFoundError("revision", f"{mission_id}/{revision}")
    return found


# -- standing missions --------------------------------------------------------------------


@router.post("/standing-missions", status_code=201, responses=problem_responses())
def create(
    body: StandingCreate,
    response: Response,
    store: StoreDep,
    jobs: JobsDep,
    settings: SettingsDep,
    operator: OperatorDep,
) -> StandingPublic:
    """Save a standing mission and queue its first revision (201, URL in ``Location``)."""
    standing = StandingStore(store)
    if body.vehicle is not None:
        vehicle = settings.vehicles.get(body.vehicle)
        if vehicle is None:
            raise ApiError(422, "unknown_vehicle", f"body.vehicle: no vehicle {body.vehicle!r}")
        if vehicle.profile != body.profile:
            raise ApiError(
                422,
                "profile_mismatch",
                f"vehicle {body.vehicle!r} is {vehicle.profile}, the request's profile "
                f"is {body.profile}",
            )
    for tile in standing.unregistered_tiles():  # API uploads are terrain versions too
        standing.register_terrain(tile, source="api")
    draft = StandingMission(
        id="",
        name=body.name,
        vehicle=body.vehicle,
        template=body.template(),
        start_lonlat=body.start,
        goal_lonlat=body.goal,
        created_at=0.0,
        created_by=operator,
    )
    try:
        if body.tile_id is None:
            tile = newest_terrain_for(standing, body.start, body.goal)
        else:
            found = store.get_tile(body.tile_id)
            if found is None:
                raise ApiError(422, "unknown_tile", f"body.tile_id: no tile {body.tile_id!r}")
            tile = found
        check_on_tile(draft, tile)
        normalise_plan(plan_create(draft, tile.id), tile)  # refuse bad input before saving
    except (NoTerrainError, EndpointOffTileError) as exc:
        raise ApiError(422, exc.code, str(exc)) from None
    except InvalidInputError as exc:
        raise ApiError(422, "invalid_input", str(exc)) from None
    mission = standing.create_mission(
        name=body.name,
        vehicle=body.vehicle,
        template=draft.template,
        start_lonlat=body.start,
        goal_lonlat=body.goal,
        created_by=operator,
    )
    queue_revision(standing, mission, tile, reason="created", run_id=None)
    jobs.notify()
    response.headers["Location"] = f"/v1/standing-missions/{mission.id}"
    return standing_public(standing, mission)


@router.get("/standing-missions")
def list_missions(
    store: StoreDep,
    settings: SettingsDep,
    limit: Annotated[int, Query(ge=1, le=1000)] = 100,
    offset: Annotated[int, Query(ge=0)] = 0,
) -> StandingList:
    """List standing missions, oldest first, each with its latest done revision."""
    standing = _standing(store, settings.replan_change_tolerance_m)
    missions, total = standing.list_missions(limit=limit, offset=offset)
    return StandingList(items=[standing_public(standing, m) for m in missions], total=total)


@router.get("/standing-missions/{mission_id}", responses=problem_responses(404))
def show(mission_id: str, store: StoreDep, settings: SettingsDep) -> StandingPublic:
    """Show a standing mission and its latest done revision (with its change report)."""
    standing = _standing(store, settings.replan_change_tolerance_m)
    return standing_public(standing, _mission_or_404(standing, mission_id))


@router.delete("/standing-missions/{mission_id}", status_code=204, responses=problem_responses(404))
def delete(mission_id: str, store: StoreDep) -> Response:
    """Delete a standing mission and its revisions (their plans stay readable)."""
    if not StandingStore(store).delete_mission(mission_id):
        raise NotFoundError("standing mission", mission_id)
    return Response(status_code=204)


@router.get("/standing-missions/{mission_id}/revisions", responses=problem_responses(404))
def revisions(mission_id: str, store: StoreDep, settings: SettingsDep) -> RevisionList:
    """List every revision of a standing mission, oldest first."""
    standing = _standing(store, settings.replan_change_tolerance_m)
    _mission_or_404(standing, mission_id)
    return RevisionList(items=[revision_public(r) for r in standing.revisions(mission_id)])


@router.get(
    "/standing-missions/{mission_id}/revisions/{revision}", responses=problem_responses(404)
)
def show_revision(
    mission_id: str, revision: int, store: StoreDep, settings: SettingsDep
) -> RevisionPublic:
    """Show one revision: its plan, terrain, state and change report."""
    standing = _standing(store, settings.replan_change_tolerance_m)
    return revision_public(_revision_or_error(standing, mission_id, revision))


_MISSION_RESPONSES = {
    200: {
        "description": "The mission file of the revision (QGC WPL 110, .plan JSON or GeoJSON)",
        "content": {
            "text/plain": {"schema": {"type": "string"}},
            "application/json": {"schema": {"type": "object"}},
            "application/geo+json": {"schema": {"type": "object"}},
        },
    },
    **problem_responses(404, 409),
}


def _download(
    store: Store, tolerance_m: float, mission_id: str, revision: int | None, fmt: MissionFormat
) -> Response:
    standing = _standing(store, tolerance_m)
    found = _revision_or_error(standing, mission_id, revision)
    result = done_result(store, found.plan_id)
    text = render(mission_of(result), fmt, fence_of(result), rally_of(result))
    media_type, suffix = MISSION_MEDIA[fmt]
    name = f"standing-{mission_id}-r{found.revision}.{suffix}"
    return Response(
        content=text,
        media_type=media_type,
        headers={
            "Content-Disposition": f'attachment; filename="{name}"',
            "X-Revision": str(found.revision),
        },
    )


@router.get(
    "/standing-missions/{mission_id}/mission",
    response_class=Response,
    responses=_MISSION_RESPONSES,
)
def download(
    mission_id: str,
    store: StoreDep,
    settings: SettingsDep,
    format: Annotated[MissionFormat, Query(description="file format")] = "waypoints",
    revision: Annotated[int | None, Query(ge=1, description="null: the latest done")] = None,
) -> Response:
    """Download the mission of the latest done revision (or of `revision`)."""
    return _download(store, settings.replan_change_tolerance_m, mission_id, revision, format)


@router.get(
    "/standing-missions/{mission_id}/revisions/{revision}/mission",
    response_class=Response,
    responses=_MISSION_RESPONSES,
)
def download_revision(
    mission_id: str,
    revision: int,
    store: StoreDep,
    settings: SettingsDep,
    format: Annotated[MissionFormat, Query(description="file format")] = "waypoints",
) -> Response:
    """Download the mission of one revision."""
    return _download(store, settings.replan_change_tolerance_m, mission_id, revision, format)


_PATH_RESPONSES = {
    200: {
        "description": "RFC 7946 FeatureCollection of the revision's plan (see plans-path)",
        "content": {GEOJSON: {"schema": {"type": "object"}}},
    },
    **problem_responses(404, 409),
}


@router.get(
    "/standing-missions/{mission_id}/path",
    response_class=Response,
    responses=_PATH_RESPONSES,
)
def path(
    mission_id: str,
    store: StoreDep,
    settings: SettingsDep,
    revision: Annotated[int | None, Query(ge=1, description="null: the latest done")] = None,
) -> Response:
    """Return the path of the latest done revision (or of `revision`) as GeoJSON."""
    return _path(store, settings.replan_change_tolerance_m, mission_id, revision)


@router.get(
    "/standing-missions/{mission_id}/revisions/{revision}/path",
    response_class=Response,
    responses=_PATH_RESPONSES,
)
def path_of_revision(
    mission_id: str, revision: int, store: StoreDep, settings: SettingsDep
) -> Response:
    """Return one revision's path as GeoJSON (its ``links.path``)."""
    return _path(store, settings.replan_change_tolerance_m, mission_id, revision)


def _path(store: Store, tolerance_m: float, mission_id: str, revision: int | None) -> Response:
    standing = _standing(store, tolerance_m)
    found = _revision_or_error(standing, mission_id, revision)
    result = store.get_result(found.plan_id)
    if found.status != "done" or result is None:
        raise ApiError(409, "plan_not_done", f"revision {found.revision} is {found.status}")
    return Response(
        content=result.path_geojson,
        media_type=GEOJSON,
        headers={"X-Revision": str(found.revision)},
    )


@router.post(
    "/standing-missions/{mission_id}/upload", responses=problem_responses(404, 409, 502, 504)
)
async def upload(
    mission_id: str, body: StandingUpload, store: StoreDep, settings: SettingsDep
) -> UploadPublic:
    """Upload the latest done revision's mission (or `revision`'s) to a configured vehicle."""
    standing = _standing(store, settings.replan_change_tolerance_m)
    mission = _mission_or_404(standing, mission_id)
    name = body.vehicle or mission.vehicle
    if name is None:
        raise ApiError(422, "no_vehicle", "the mission has no vehicle: give body.vehicle")
    vehicle = settings.vehicles.get(name)
    if vehicle is None:
        raise NotFoundError("vehicle", name)
    found = _revision_or_error(standing, mission_id, body.revision)
    request = UploadCreate(plan_id=found.plan_id)
    return await anyio.to_thread.run_sync(
        lambda: vehicles._upload(name, vehicle, request, store)  # the vehicles route's own
    )


# -- the re-plan job ----------------------------------------------------------------------


@router.get("/replan/runs")
def list_runs(store: StoreDep, limit: Annotated[int, Query(ge=1, le=1000)] = 20) -> ReplanRunList:
    """List re-plan runs, newest first, with their reports (the job's output)."""
    runs = StandingStore(store).list_runs(limit=limit)
    return ReplanRunList(items=[_run_public(r) for r in runs])


@router.get("/replan/runs/{run_id}", responses=problem_responses(404))
def show_run(run_id: str, store: StoreDep) -> ReplanRunPublic:
    """Show one re-plan run and its report."""
    run = StandingStore(store).get_run(run_id)
    if run is None:
        raise NotFoundError("re-plan run", run_id)
    return _run_public(run)


def _run_public(run: RunRecord) -> ReplanRunPublic:
    return ReplanRunPublic(
        id=run.id,
        status=run.status,
        started_at=datetime.fromtimestamp(run.started_at, tz=UTC),
        finished_at=_time(run.finished_at),
        report=run.report,
    )


@router.get("/replan/terrain")
def terrain_versions(store: StoreDep) -> TerrainVersionList:
    """List terrain versions, newest first: where footprints overlap, the newest wins."""
    items = []
    for version in StandingStore(store).terrain_versions():
        west, south, east, north = version.bbox
        items.append(
            TerrainVersionPublic(
                tile_id=version.tile_id,
                bounds_lonlat=Bounds(west=west, south=south, east=east, north=north),
                uploaded_at=datetime.fromtimestamp(version.tile_created_at, tz=UTC),
                source=version.source,
                source_path=version.source_path,
            )
        )
    return TerrainVersionList(items=items)


@router.get("/replan/quarantine")
def quarantine(store: StoreDep) -> QuarantineList:
    """List inbox files that failed to load, with their errors."""
    return QuarantineList(
        items=[
            QuarantinedPublic(
                sha256=f.sha256,
                name=f.name,
                size_bytes=f.size_bytes,
                code=f.error_code or "internal",
                detail=f.error_detail or "",
                seen_at=datetime.fromtimestamp(f.seen_at, tz=UTC),
            )
            for f in StandingStore(store).quarantined()
        ]
    )
