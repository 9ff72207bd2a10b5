"""``/v1/tiles``: upload (raw body or multipart), list, show, delete, ridge/valley GeoJSON."""

from __future__ import annotations

from typing import Annotated, Any

import anyio.to_thread
from fastapi import APIRouter, Query, Request, Response
from fastapi.exceptions import RequestValidationError
from pydantic import ValidationError
from starlette.datastructures import UploadFile

from service.api.deps import JobsDep, OperatorDep, SettingsDep, StoreDep
from service.api.errors import ApiError, NotFoundError, problem_responses
from service.schemas import (
    FeatureParamsIn,
    MeshParamsIn,
    TileList,
    TilePublic,
    TileUpdate,
    tile_public,
)
from service.work.decode import UploadSpec, describe_upload
from service.work.tiles import store_tile, tile_identity, upload_options
from service.work.worker import FeatureSpec, WorkerLimits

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
        **problem_responses(413, 503, 504),
    },
    openapi_extra=_UPLOAD_BODY,
)
async def upload(
    request: Request,
    response: Response,
    store: StoreDep,
    settings: SettingsDep,
    jobs: JobsDep,
    operator: OperatorDep,
    name: Annotated[
        str | None, Query(max_length=255, description="file name; its suffix picks the format")
    ] = None,
    filename: Annotated[
        str | None, Query(max_length=255, description="the same as `name` (either may be given)")
    ] = None,
    crs: Annotated[str | None, Query(max_length=8000, description="horizontal CRS")] = None,
    vertical_datum: Annotated[str | None, Query(max_length=200)] = None,
) -> TilePublic:
    """Upload a DEM or terrain mesh; 201 when new, 200 with the existing tile for a duplicate."""
    prj: str | None = None
    name = name or filename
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
    options = upload_options(name=name, crs=crs, prj=prj, vertical_datum=vertical_datum)
    identity = await anyio.to_thread.run_sync(tile_identity, data, options)  # hashing MBs
    existing = await anyio.to_thread.run_sync(store.get_tile, identity[0])
    if existing is not None:
        tile, created = existing, False
    else:
        # Decoding can take seconds and gigabytes: the decode worker does it under the
        # memory limit, so the API process keeps answering (``/v1/health`` included).
        spec = UploadSpec(data=data, options=options, **WorkerLimits.of(settings))
        metadata = await jobs.decode(describe_upload, spec, timeout_s=settings.decode_timeout_s)
        tile, created = await anyio.to_thread.run_sync(
            lambda: store_tile(store, data, options, metadata, operator=operator, identity=identity)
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


@router.patch("/{tile_id}", responses=problem_responses(404))
def rename(tile_id: str, update: TileUpdate, store: StoreDep) -> TilePublic:
    """Rename a tile (its display name; its id and how it is read stay as uploaded)."""
    tile = store.rename_tile(tile_id, update.name.strip())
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
        **problem_responses(404, 503, 504),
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
    try:  # the plan request's own models and bounds, checked here rather than in the worker
        mesh = MeshParamsIn(smooth_m=smooth_m, simplify_m=simplify_m)
        lines = FeatureParamsIn(
            min_height_m=min_height_m,
            feature_scale_m=feature_scale_m,
            min_length_scales=min_length_scales,
            rings=rings,
        )
    except ValidationError as exc:
        raise RequestValidationError(
            [{**e, "loc": ("query", *e["loc"])} for e in exc.errors()]
        ) from None
    spec = FeatureSpec(
        tile_id=tile_id,
        **WorkerLimits.of(settings),
        mesh=mesh.model_dump(),
        features=lines.model_dump(),
    )
    text = await jobs.features(spec, timeout_s=settings.plan_timeout_s)
    return Response(content=text, media_type=GEOJSON)
