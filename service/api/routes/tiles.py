"""``/v1/tiles``: upload (raw body or multipart), list, show, delete, ridge/valley GeoJSON."""

from __future__ import annotations

import hashlib
import json
import time
from pathlib import PurePath
from typing import Annotated, Any

import anyio.to_thread
from fastapi import APIRouter, Query, Request, Response
from starlette.datastructures import UploadFile

from planner import read_terrain
from planner.terrain import describe
from service.api.deps import JobsDep, OperatorDep, SettingsDep, StoreDep
from service.api.errors import ApiError, NotFoundError, problem_responses
from service.jobs import FeatureSpec, WorkerLimits, run_features
from service.schemas import TileList, TilePublic, tile_public
from service.store import Store, TileRecord

router = APIRouter(prefix="/tiles", tags=["tiles"])

GEOJSON = "application/geo+json"
_UPLOAD_BODY: dict[str, Any] = {
    "requestBody": {
        "required": True,
        "description": "The terrain file: the raw bytes, or multipart/form-data with a `file` "
        "part (and optional `prj` part and `name`, `crs`, `vertical_datum` fields).",
        "content": {
            "application/octet-stream": {"schema": {"type": "string", "format": "binary"}},
            "multipart/form-data": {
                "schema": {
                    "type": "object",
                    "required": ["file"],
                    "properties": {
                        "file": {"type": "string", "format": "binary"},
                        "prj": {"type": "string", "format": "binary"},
                        "name": {"type": "string"},
                        "crs": {"type": "string"},
                        "vertical_datum": {"type": "string"},
                    },
                }
            },
        },
    }
}


def ingest_tile(
    store: Store,
    data: bytes,
    *,
    name: str | None,
    crs: str | None,
    prj: str | None,
    vertical_datum: str | None,
    max_cells: int,
    operator: str | None,
) -> tuple[TileRecord, bool]:
    """Decode and describe a terrain file, then store it unless the same tile exists.

    The id hashes the bytes and every option that changes how they are read (the CRS,
    the ``.prj``, the datum, the file suffix; an SRTM tile's whole name, which places
    it), so the same file uploaded twice is one tile.
    """
    content_sha256 = hashlib.sha256(data).hexdigest()
    suffix = PurePath(name).suffix.lower() if name else ""
    read_key = {
        "name": name if suffix == ".hgt" else suffix,
        "crs": crs,
        "prj": prj,
        "vertical_datum": vertical_datum,
    }
    tile_id = hashlib.sha256(
        json.dumps([content_sha256, read_key], sort_keys=True).encode()
    ).hexdigest()[:32]
    existing = store.get_tile(tile_id)
    if existing is not None:
        return existing, False
    terrain = read_terrain(
        data, name=name, crs=crs, prj=prj, vertical_datum=vertical_datum, max_cells=max_cells
    )
    if terrain.georef is None:
        raise ApiError(422, "missing_crs", "the terrain has no georeference; give crs")
    metadata = describe(terrain)
    metadata["frame"] = {
        "lon0_deg": terrain.georef.frame.lon0_deg,
        "lat0_deg": terrain.georef.frame.lat0_deg,
    }
    record = TileRecord(
        id=tile_id,
        content_sha256=content_sha256,
        name=name or f"tile-{tile_id[:8]}",
        read_options={"name": name, "crs": crs, "prj": prj, "vertical_datum": vertical_datum},
        metadata=metadata,
        size_bytes=len(data),
        created_at=time.time(),
        created_by=operator,
    )
    return store.put_tile(record, data)


async def _form_value(value: Any) -> str | None:
    if value is None:
        return None
    if isinstance(value, UploadFile):
        return (await value.read()).decode("utf-8", errors="replace")
    return str(value)


@router.post(
    "",
    status_code=201,
    responses={
        200: {"description": "The same tile was uploaded before", "model": TilePublic},
        **problem_responses(413),
    },
    openapi_extra=_UPLOAD_BODY,
)
async def upload(
    request: Request,
    response: Response,
    store: StoreDep,
    settings: SettingsDep,
    operator: OperatorDep,
    name: Annotated[
        str | None, Query(max_length=255, description="file name; its suffix picks the format")
    ] = None,
    crs: Annotated[str | None, Query(max_length=8000, description="horizontal CRS")] = None,
    vertical_datum: Annotated[str | None, Query(max_length=200)] = None,
) -> TilePublic:
    """Upload a DEM or terrain mesh; 201 when new, 200 with the existing tile for a duplicate."""
    prj: str | None = None
    content_type = request.headers.get("content-type", "")
    if content_type.startswith("multipart/form-data"):
        form = await request.form(max_files=2, max_fields=10, max_part_size=1024 * 1024)
        upload_file = form.get("file")
        if not isinstance(upload_file, UploadFile):
            raise ApiError(422, "invalid_request", "multipart upload needs a `file` part")
        data = await upload_file.read()
        name = name or await _form_value(form.get("name")) or upload_file.filename
        crs = crs or await _form_value(form.get("crs"))
        vertical_datum = vertical_datum or await _form_value(form.get("vertical_datum"))
        prj = await _form_value(form.get("prj"))
        await form.close()
    else:
        data = await request.body()
    if not data:
        raise ApiError(422, "corrupt_file", "the request body is empty: send the terrain file")
    tile, created = await anyio.to_thread.run_sync(
        lambda: ingest_tile(
            store,
            data,
            name=name,
            crs=crs,
            prj=prj,
            vertical_datum=vertical_datum,
            max_cells=settings.max_dem_cells,
            operator=operator,
        )
    )
    response.status_code = 201 if created else 200
    response.headers["Location"] = f"/v1/tiles/{tile.id}"
    return tile_public(tile)


@router.get("")
def list_tiles(
    store: StoreDep,
    limit: Annotated[int, Query(ge=1, le=1000)] = 100,
    offset: Annotated[int, Query(ge=0)] = 0,
) -> TileList:
    """List tiles, newest first."""
    tiles, total = store.list_tiles(limit=limit, offset=offset)
    return TileList(items=[tile_public(t) for t in tiles], total=total)


@router.get("/{tile_id}", responses=problem_responses(404))
def show(tile_id: str, store: StoreDep) -> TilePublic:
    """Show a tile's metadata: CRS, bounds, resolution, vertical datum, elevation range."""
    tile = store.get_tile(tile_id)
    if tile is None:
        raise NotFoundError("tile", tile_id)
    return tile_public(tile)


@router.delete("/{tile_id}", status_code=204, responses=problem_responses(404, 409))
def delete(tile_id: str, store: StoreDep) -> Response:
    """Delete a tile and its cached stages (finished plans on it keep their results)."""
    if not store.delete_tile(tile_id):
        raise NotFoundError("tile", tile_id)
    return Response(status_code=204)


@router.get(
    "/{tile_id}/features",
    response_class=Response,
    responses={
        200: {
            "description": "RFC 7946 FeatureCollection of LineStrings with properties kind "
            "(ridge or valley), strength and length_m",
            "content": {GEOJSON: {"schema": {"type": "object"}}},
        },
        **problem_responses(404, 504),
    },
)
async def features(
    tile_id: str,
    store: StoreDep,
    jobs: JobsDep,
    settings: SettingsDep,
    smooth_m: Annotated[float | None, Query(ge=0, le=10_000)] = None,
    simplify_m: Annotated[float | None, Query(gt=0, le=1_000)] = None,
    min_height_m: Annotated[float, Query(ge=0, le=10_000)] = 5.0,
    feature_scale_m: Annotated[
        float | None,
        Query(gt=0, le=100_000, description="metres; null: chosen from the terrain"),
    ] = None,
    min_length_scales: Annotated[float, Query(ge=0, le=1_000)] = 2.0,
    rings: Annotated[int, Query(ge=1, le=3)] = 1,
) -> Response:
    """Return the tile's ridge and valley lines (computed in a worker, cached)."""
    if store.get_tile(tile_id) is None:
        raise NotFoundError("tile", tile_id)
    spec = FeatureSpec(
        tile_id=tile_id,
        **WorkerLimits.of(settings),
        mesh={"smooth_m": smooth_m, "simplify_m": simplify_m},
        features={
            "min_height_m": min_height_m,
            "feature_scale_m": feature_scale_m,
            "min_length_scales": min_length_scales,
            "rings": rings,
        },
    )
    text = await jobs.call(run_features, spec, timeout_s=settings.plan_timeout_s)
    return Response(content=text, media_type=GEOJSON)
