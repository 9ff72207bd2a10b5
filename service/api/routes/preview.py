"""Pictures: a finished plan's preview PNG and a tile's hillshade for the web page.

``GET /v1/plans/{id}/preview.png``
    The map, legend, key figures and elevation profile of :func:`service.preview.render_preview`.
    The stored result holds the path and its report but not the baselines' paths, which
    the profile compares against, so a worker process re-plans the same request on the
    tile's prepared model (kept in the worker's memory or the stage cache) and the path
    and report drawn are the stored ones. The first request of a plan can therefore take
    as long as its planning stage; the PNG is then kept in memory (plans never change once
    done).
``GET /v1/tiles/{id}/hillshade.png`` and ``.../hillshade.json``
    The tile's hillshade on a regular lon/lat grid (:func:`service.preview.terrain_image`),
    and where it lies; rendered in a thread of the API process (decoding and shading a
    tile takes well under a second) and kept in memory.
"""

from __future__ import annotations

import dataclasses
import threading
import time
from collections import OrderedDict
from typing import Annotated, Any

import anyio.to_thread
import numpy as np
from fastapi import APIRouter, Depends, Request, Response
from pydantic import BaseModel, Field

from planner import LocalFrame, PlannerError, PlanningTimeout, read_terrain
from planner.pipeline import plan_path
from planner.pipeline_types import PathReport, PlannedPath
from service import jobs, schemas
from service.api.deps import JobsDep, SettingsDep, StoreDep
from service.api.errors import ApiError, NotFoundError, problem_responses
from service.codec import mission_from_dict
from service.preview import TerrainImage, flight_profile, render_preview, terrain_image
from service.store import PlanResult, Store, TileRecord

router = APIRouter(tags=["pictures"])

PNG = "image/png"
_PNG_RESPONSE: dict[int | str, dict[str, Any]] = {
    200: {
        "description": "A PNG image",
        "content": {PNG: {"schema": {"type": "string", "format": "binary"}}},
    }
}


class PictureCache:
    """Rendered PNGs by key, least recently used dropped beyond `max_bytes` (thread-safe)."""

    def __init__(self, max_bytes: int = 64 * 2**20) -> None:
        self.max_bytes = max_bytes
        self._items: OrderedDict[str, Any] = OrderedDict()
        self._sizes: dict[str, int] = {}
        self._lock = threading.Lock()

    def get(self, key: str) -> Any:
        """Return the value stored under `key`, or None."""
        with self._lock:
            value = self._items.get(key)
            if value is not None:
                self._items.move_to_end(key)
            return value

    def put(self, key: str, value: Any, size_bytes: int) -> None:
        """Keep `value` (of about `size_bytes`) under `key`."""
        with self._lock:
            self._items[key] = value
            self._sizes[key] = size_bytes
            self._items.move_to_end(key)
            while sum(self._sizes.values()) > self.max_bytes and len(self._items) > 1:
                old, _ = self._items.popitem(last=False)
                self._sizes.pop(old, None)


_cache_guard = threading.Lock()


def get_picture_cache(request: Request) -> PictureCache:
    """Return the app's picture cache, made on first use (kept on ``app.state``)."""
    with _cache_guard:
        cache = getattr(request.app.state, "picture_cache", None)
        if cache is None:
            cache = request.app.state.picture_cache = PictureCache()
    assert isinstance(cache, PictureCache)
    return cache


PictureCacheDep = Annotated[PictureCache, Depends(get_picture_cache)]


# -- plan preview --------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True, kw_only=True)
class PreviewSpec(jobs.WorkerLimits):
    """A preview request for :func:`render_plan_preview` (picklable, no connections)."""

    plan_id: str


def render_plan_preview(spec: PreviewSpec) -> bytes:
    """Render a finished plan's preview PNG (worker process; module-level so it pickles).

    Raises
    ------
    TimeoutError
        Over the time limit.
    jobs.RemotePlannerError
        With the planner's code for any planner failure.
    """
    try:
        return _render_plan_preview(spec)
    except PlanningTimeout as exc:
        raise TimeoutError(str(exc)) from None
    except PlannerError as exc:
        raise jobs.RemotePlannerError(exc.code, str(exc)) from None


def _no_progress(stage: str, state: str, fraction: float) -> None:
    """Ignore stage progress (a preview has no progress to report)."""


def _render_plan_preview(spec: PreviewSpec) -> bytes:
    # the worker's own store and model cache: the worker that planned may still hold the model
    store = jobs._store(spec.database_path, spec.busy_timeout_s)
    plan = store.get_plan(spec.plan_id)
    result = store.get_result(spec.plan_id)
    tile = store.get_tile(plan.tile_id) if plan is not None else None
    if plan is None or result is None or tile is None:
        raise jobs.TileGoneError(f"plan {spec.plan_id} or its tile is gone")
    create = schemas.PlanCreate.model_validate(plan.request["create"])
    request = schemas.plan_request(plan.request, create)
    deadline = time.monotonic() + spec.timeout_s

    def should_stop() -> bool:
        return time.monotonic() > deadline

    with jobs.memory_limit(spec.memory_limit_bytes):
        model = jobs._model(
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


@router.get(
    "/plans/{plan_id}/preview.png",
    response_class=Response,
    responses={**_PNG_RESPONSE, **problem_responses(404, 409, 504)},
)
async def plan_preview(
    plan_id: str,
    store: StoreDep,
    jobs_runner: JobsDep,
    settings: SettingsDep,
    cache: PictureCacheDep,
) -> Response:
    """Draw the plan: hillshade, ridges and valleys, path, legend, figures and profile."""
    plan = store.get_plan(plan_id)
    if plan is None:
        raise NotFoundError("plan", plan_id)
    if plan.status != "done":
        raise ApiError(409, "plan_not_done", f"plan {plan_id} is {plan.status}, not done")
    key = f"preview:{plan_id}:{plan.finished_at}"
    png = cache.get(key)
    if png is None:
        spec = PreviewSpec(
            plan_id=plan_id,
            **jobs.WorkerLimits.of(settings),
        )
        png = await jobs_runner.call(render_plan_preview, spec, timeout_s=settings.plan_timeout_s)
        cache.put(key, png, len(png))
    return Response(
        content=png,
        media_type=PNG,
        headers={
            "Content-Disposition": f'inline; filename="plan-{plan_id}-preview.png"',
            "Cache-Control": "private, max-age=3600",
        },
    )


# -- tile hillshade ------------------------------------------------------------------------


class HillshadePublic(BaseModel):
    """Where a tile's hillshade image lies: a regular lon/lat grid, north up."""

    image: str = Field(description="URL of the PNG")
    bounds_lonlat: schemas.Bounds = Field(
        description="pixel edges: pixel (i, j) of an (h, w) image covers lon "
        "west + (j .. j+1) (east - west) / w and lat north - (i .. i+1) (north - south) / h"
    )
    width_px: int
    height_px: int
    elevation_range_m: tuple[float, float] = Field(description="ends of the colour ramp")


def _tile_image(
    store: Store, tile: TileRecord, max_cells: int, cache: PictureCache
) -> TerrainImage:
    key = f"hillshade:{tile.id}"
    image = cache.get(key)
    if isinstance(image, TerrainImage):
        return image
    data = store.tile_data(tile.id)
    if data is None:
        raise NotFoundError("tile", tile.id)
    options = tile.read_options
    terrain = read_terrain(
        data,
        name=options.get("name"),
        crs=options.get("crs"),
        prj=options.get("prj"),
        vertical_datum=options.get("vertical_datum"),
        max_cells=max_cells,
    )
    try:
        image = terrain_image(terrain)
    except ValueError as exc:
        raise ApiError(422, "missing_crs", str(exc)) from None
    cache.put(key, image, len(image.png))
    return image


async def _image_of(tile_id: str, store: Store, settings: Any, cache: PictureCache) -> TerrainImage:
    tile = store.get_tile(tile_id)
    if tile is None:
        raise NotFoundError("tile", tile_id)
    return await anyio.to_thread.run_sync(
        lambda: _tile_image(store, tile, settings.max_dem_cells, cache)
    )


@router.get(
    "/tiles/{tile_id}/hillshade.png",
    response_class=Response,
    responses={**_PNG_RESPONSE, **problem_responses(404)},
)
async def tile_hillshade(
    tile_id: str, store: StoreDep, settings: SettingsDep, cache: PictureCacheDep
) -> Response:
    """Return the tile's hillshade with its elevation colour ramp on a lon/lat grid (north up).

    ``X-Bounds-Lonlat: west,south,east,north`` gives the pixel edges (as ``hillshade.json``).
    """
    image = await _image_of(tile_id, store, settings, cache)
    return Response(
        content=image.png,
        media_type=PNG,
        headers={
            "X-Bounds-Lonlat": ",".join(f"{v:.9f}" for v in image.bounds_lonlat),
            "Cache-Control": "private, max-age=3600",
        },
    )


@router.get("/tiles/{tile_id}/hillshade.json", responses=problem_responses(404))
async def tile_hillshade_info(
    tile_id: str, store: StoreDep, settings: SettingsDep, cache: PictureCacheDep
) -> HillshadePublic:
    """Say where the tile's hillshade image lies (for drawing GeoJSON over it)."""
    image = await _image_of(tile_id, store, settings, cache)
    west, south, east, north = image.bounds_lonlat
    return HillshadePublic(
        image=f"/v1/tiles/{tile_id}/hillshade.png",
        bounds_lonlat=schemas.Bounds(west=west, south=south, east=east, north=north),
        width_px=image.width_px,
        height_px=image.height_px,
        elevation_range_m=image.elevation_range_m,
    )
