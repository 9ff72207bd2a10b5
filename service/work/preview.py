"""The preview worker job: a finished plan's picture, drawn in a worker process.

The stored result holds the path and its report but not the baselines' paths, which the
elevation profile compares against, so the worker re-plans the same request on the
tile's prepared model (kept in the worker's memory or the stage cache) and draws the
stored path and report, not the re-planned ones.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from planner import LocalFrame, PlannerError, PlanningTimeout
from planner.pipeline import plan_path
from planner.pipeline_types import PathReport, PlannedPath
from service import schemas
from service.render.preview import flight_profile, render_preview
from service.storage.codec import mission_from_dict
from service.storage.store import PlanResult
from service.work.tiles import TileGoneError
from service.work.worker import RemotePlannerError, WorkerLimits, _model, _store, memory_limit


@dataclasses.dataclass(frozen=True, kw_only=True)
class PreviewSpec(WorkerLimits):
    """A preview request for :func:`render_plan_preview` (picklable, no connections)."""

    plan_id: str


def render_plan_preview(spec: PreviewSpec) -> bytes:
    """Render a finished plan's preview PNG (worker process; module-level so it pickles).

    Raises
    ------
    TimeoutError
        Over the time limit.
    RemotePlannerError
        With the planner's code for any planner failure.
    """
    try:
        return _render_plan_preview(spec)
    except PlanningTimeout as exc:
        raise TimeoutError(str(exc)) from None
    except PlannerError as exc:
        raise RemotePlannerError(exc.code, str(exc)) from None


def _no_progress(stage: str, state: str, fraction: float) -> None:
    """Ignore stage progress (a preview has no progress to report)."""


def _render_plan_preview(spec: PreviewSpec) -> bytes:
    # the worker's own store and model cache: the worker that planned may still hold the model
    store = _store(spec.database_path, spec.busy_timeout_s)
    plan = store.get_plan(spec.plan_id)
    result = store.get_result(spec.plan_id)
    tile = store.get_tile(plan.tile_id) if plan is not None else None
    if plan is None or result is None or tile is None:
        raise TileGoneError(f"plan {spec.plan_id} or its tile is gone")
    create = schemas.PlanCreate.model_validate(plan.request["create"])
    request = schemas.plan_request(plan.request, create)
    deadline = time.monotonic() + spec.timeout_s

    def should_stop() -> bool:
        return time.monotonic() > deadline

    with memory_limit(spec.memory_limit_bytes):
        model = _model(
            store,
            tile,
            create,
            max_cells=spec.max_dem_cells,
            keep=spec.worker_models,
            progress=_no_progress,
            should_stop=should_stop,
        )
        replanned = plan_path(model, request, should_stop=should_stop)
        frame = model.mesh.georef.frame if model.mesh.georef is not None else None
        path = _stored_path(replanned, result, frame)
        flight = None
        if result.missions:  # an aircraft's flown altitude, as the CLI draws it
            missions = tuple(mission_from_dict(m) for m in result.missions)
            clearance = schemas.mission_options(create, path.vertical_datum).clearance_m
            flight = flight_profile(path, model, missions, clearance)
        rally_xy = None
        if result.rally and frame is not None:  # marked where the CLI's picture marks them
            lon = np.array([item["lon_deg"] for item in result.rally])
            lat = np.array([item["lat_deg"] for item in result.rally])
            rally_xy = np.column_stack(frame.from_lonlat(lon, lat))
        return render_preview(
            model, path, request, title=f"{tile.name}  ·  plan {plan.id[:12]}", flight=flight,
            rally_xy_m=rally_xy,
        )  # fmt: skip


def _stored_path(
    replanned: PlannedPath, result: PlanResult, frame: LocalFrame | None
) -> PlannedPath:
    """Return the re-planned path with the stored path and report put back (the truth).

    Only the baselines of the re-plan are used, so a planner that changed since the plan
    ran cannot make the picture disagree with the mission.
    """
    feature = schemas.path_feature(result.path_geojson)
    coords = np.asarray((feature.get("geometry") or {}).get("coordinates") or [], dtype=np.float64)
    if frame is None or coords.ndim != 2 or len(coords) < 2:
        return replanned
    x, y = frame.from_lonlat(coords[:, 0], coords[:, 1])
    stored = result.summary.get("report") or {}
    values = {
        f.name: None if stored.get(f.name) is None else float(stored[f.name])
        for f in dataclasses.fields(PathReport)
    }
    return dataclasses.replace(
        replanned,
        xyz_m=np.column_stack([x, y, coords[:, 2]]),
        lon_deg=coords[:, 0],
        lat_deg=coords[:, 1],
        report=PathReport(**values),  # type: ignore[arg-type]  # stored floats, None where absent
    )
