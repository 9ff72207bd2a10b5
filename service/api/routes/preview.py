"""Pictures: a finished plan's preview PNG and a tile's hillshade for the web page.

``GET /v1/plans/{id}/preview.png``
    The map, legend, key figures and elevation profile, drawn in a worker process by
    :func:`service.work.preview.render_plan_preview` (which re-plans for the baselines;
    the path and report drawn are the stored ones). The first request of a plan can therefore take
    as long as its planning stage; the PNG is then kept in memory (plans never change once
    done).
``GET /v1/tiles/{id}/hillshade.png`` and ``.../hillshade.json``
    The tile's hillshade on a regular lon/lat grid (:func:`service.render.preview.terrain_image`),
    and where it lies; drawn by a decode worker process (off the API process, under the
    decode time and the plan memory limits) and kept in memory.
"""

from __future__ import annotations

import asyncio
import threading
from collections import OrderedDict
from typing import Annotated, Any

from fastapi import APIRouter, Depends, Query, Request, Response
from pydantic import BaseModel, Field

from service import schemas
from service.api.deps import JobsDep, SettingsDep, StoreDep
from service.api.errors import ApiError, NotFoundError, problem_responses
from service.render.preview import TerrainImage
from service.storage.store import Store
from service.work.decode import HillshadeSpec, ViewshedSpec, render_hillshade, render_viewshed
from service.work.preview import PreviewSpec, render_plan_preview
from service.work.runner import JobRunner
from service.work.worker import RemotePlannerError, WorkerLimits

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


@router.get(
    "/plans/{plan_id}/preview.png",
    response_class=Response,
    responses={**_PNG_RESPONSE, **problem_responses(404, 409, 503, 504)},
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
            **WorkerLimits.of(settings),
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
    slope_image: str = Field(
        description="URL of the slope PNG on the same pixels (whole degrees; 255: no terrain)"
    )
    bounds_lonlat: schemas.Bounds = Field(
        description="pixel edges: pixel (i, j) of an (h, w) image covers lon "
        "west + (j .. j+1) (east - west) / w and lat north - (i .. i+1) (north - south) / h"
    )
    width_px: int
    height_px: int
    elevation_range_m: tuple[float, float] = Field(description="ends of the colour ramp")


async def _image_of(
    tile_id: str, store: Store, settings: Any, jobs: JobRunner, cache: PictureCache
) -> TerrainImage:
    """Return the tile's hillshade: from the picture cache, else drawn by the decode worker."""
    tile = store.get_tile(tile_id)
    if tile is None:
        raise NotFoundError("tile", tile_id)
    key = f"hillshade:{tile.id}"
    image = cache.get(key)
    if isinstance(image, TerrainImage):
        return image
    spec = HillshadeSpec(tile_id=tile.id, **WorkerLimits.of(settings))
    image = await _decode(render_hillshade, spec, settings, jobs)
    assert isinstance(image, TerrainImage)
    cache.put(key, image, len(image.png) + len(image.slope_png))
    return image


@router.get(
    "/tiles/{tile_id}/hillshade.png",
    response_class=Response,
    responses={**_PNG_RESPONSE, **problem_responses(404, 503, 504)},
)
async def tile_hillshade(
    tile_id: str,
    store: StoreDep,
    settings: SettingsDep,
    jobs: JobsDep,
    cache: PictureCacheDep,
) -> Response:
    """Return the tile's hillshade with its elevation colour ramp on a lon/lat grid (north up).

    ``X-Bounds-Lonlat: west,south,east,north`` gives the pixel edges (as ``hillshade.json``).
    """
    image = await _image_of(tile_id, store, settings, jobs, cache)
    return _tile_png(image.png, image.bounds_lonlat)


@router.get(
    "/tiles/{tile_id}/slope.png",
    response_class=Response,
    responses={**_PNG_RESPONSE, **problem_responses(404, 503, 504)},
)
async def tile_slope(
    tile_id: str,
    store: StoreDep,
    settings: SettingsDep,
    jobs: JobsDep,
    cache: PictureCacheDep,
) -> Response:
    """Return the ground's slope on the hillshade's pixels: an 8-bit grey PNG.

    Each pixel is its steepest slope in whole degrees, rounded up (0-90; 255: no
    terrain), from the heights the hillshade shows, so ``value > limit`` marks the
    ground steeper than a slope limit. Same bounds as ``hillshade.json``. (The planner's
    own limit applies to its mesh's triangles, at the tile's resolution.)
    """
    image = await _image_of(tile_id, store, settings, jobs, cache)
    return _tile_png(image.slope_png, image.bounds_lonlat)


def _tile_png(png: bytes, bounds: tuple[float, float, float, float] | None) -> Response:
    """Return a tile picture with its pixel edges (``X-Bounds-Lonlat: w,s,e,n``)."""
    headers = {"Cache-Control": "private, max-age=3600"}
    if bounds is not None:
        headers["X-Bounds-Lonlat"] = ",".join(f"{v:.9f}" for v in bounds)
    return Response(content=png, media_type=PNG, headers=headers)


@router.get(
    "/tiles/{tile_id}/viewshed.png",
    response_class=Response,
    responses={**_PNG_RESPONSE, **problem_responses(404, 422, 503, 504)},
)
async def tile_viewshed(
    tile_id: str,
    query: Annotated[schemas.ViewshedQuery, Query()],
    store: StoreDep,
    settings: SettingsDep,
    jobs: JobsDep,
    cache: PictureCacheDep,
) -> Response:
    """Return what one observer sees, on the hillshade's pixels: an 8-bit grey PNG.

    255 where a vehicle of ``vehicle_height_m`` would be in sight, 0 where it is hidden
    or there is no terrain: the viewshed a plan's exposure uses, over the raw heights.
    Same bounds as ``hillshade.json``. An observer off the tile: 422 ``point_off_terrain``.
    """
    tile = store.get_tile(tile_id)
    if tile is None:
        raise NotFoundError("tile", tile_id)
    # Each distinct view costs a decode of the tile: a position is kept to 0.1 m and
    # heights to 1 cm (no cache entry per float jitter), a point off the tile's bounds is
    # refused before any decode, one request per view runs at a time (the others wait for
    # it), and the planner's answer, a view or a refusal, is kept.
    lon, lat = round(query.lon, 6), round(query.lat, 6)
    bounds = tile.metadata.get("bounds_lonlat") or {}
    if bounds and not (
        bounds["west"] <= lon <= bounds["east"] and bounds["south"] <= lat <= bounds["north"]
    ):
        raise ApiError(
            422, "point_off_terrain", f"the observer ({lon}, {lat}) lies outside tile {tile.id}"
        )
    spec = ViewshedSpec(
        tile_id=tile.id, lon_deg=lon, lat_deg=lat, eye_m=round(query.eye_m, 2),
        range_m=None if query.range_m is None else round(query.range_m, 2),
        target_m=round(query.vehicle_height_m, 2), **WorkerLimits.of(settings),
    )  # fmt: skip
    key = f"viewshed:{tile.id}:{lon}:{lat}:{spec.eye_m}:{spec.range_m}:{spec.target_m}"
    kept = cache.get(key)
    if isinstance(kept, RemotePlannerError):
        raise RemotePlannerError(kept.code, str(kept))
    png = kept
    if not isinstance(png, bytes):
        running = _VIEWSHEDS_RUNNING.get(key)
        if running is None:
            running = asyncio.ensure_future(_draw_viewshed(spec, key, settings, jobs, cache))
            _VIEWSHEDS_RUNNING[key] = running
            running.add_done_callback(lambda _done: _VIEWSHEDS_RUNNING.pop(key, None))
        png = await asyncio.shield(running)
    return _tile_png(png, None)  # the hillshade's bounds, which the page already has


_VIEWSHEDS_RUNNING: dict[str, asyncio.Future[bytes]] = {}


async def _draw_viewshed(
    spec: ViewshedSpec, key: str, settings: Any, jobs: JobRunner, cache: PictureCache
) -> bytes:
    """Draw one view in the decode worker and keep the planner's answer in the cache."""
    try:
        png = await _decode(render_viewshed, spec, settings, jobs)
    except RemotePlannerError as exc:
        cache.put(key, exc, 1024)  # e.g. point_off_terrain: the same answer next time
        raise
    assert isinstance(png, bytes)
    cache.put(key, png, len(png))
    return png


async def _decode(fn: Any, spec: Any, settings: Any, jobs: JobRunner) -> Any:
    """``fn(spec)`` in the decode worker; a tile deleted meanwhile is a 404."""
    try:
        return await jobs.decode(fn, spec, timeout_s=settings.decode_timeout_s)
    except RemotePlannerError as exc:
        if exc.code == "tile_not_found":
            raise NotFoundError("tile", spec.tile_id) from None
        raise


@router.get("/tiles/{tile_id}/hillshade.json", responses=problem_responses(404, 503, 504))
async def tile_hillshade_info(
    tile_id: str,
    store: StoreDep,
    settings: SettingsDep,
    jobs: JobsDep,
    cache: PictureCacheDep,
) -> HillshadePublic:
    """Say where the tile's hillshade image lies (for drawing GeoJSON over it)."""
    image = await _image_of(tile_id, store, settings, jobs, cache)
    west, south, east, north = image.bounds_lonlat
    return HillshadePublic(
        image=f"/v1/tiles/{tile_id}/hillshade.png",
        slope_image=f"/v1/tiles/{tile_id}/slope.png",
        bounds_lonlat=schemas.Bounds(west=west, south=south, east=east, north=north),
        width_px=image.width_px,
        height_px=image.height_px,
        elevation_range_m=image.elevation_range_m,
    )
