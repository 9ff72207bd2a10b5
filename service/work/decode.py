"""Decoding jobs for the decode worker: new uploads and tile hillshades, off the API process.

Decoding a terrain file can take seconds and gigabytes (a 58 MB OBJ peaks near 1 GB):
done in the API process, three parallel uploads made ``/v1/health`` take seconds. These
entry points run in the runner's decode worker (:meth:`JobRunner.decode`) under the
per-job memory limit and a time limit, one at a time, so the event loop only waits.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, TypeVar

from planner import Mesh, MissingCRSError, PlannerError, Terrain
from planner.visibility import Observer, SightOptions
from service.render.preview import TerrainImage, terrain_image, viewshed_image
from service.work.tiles import TileGoneError, decode_tile, describe_bytes
from service.work.worker import RemotePlannerError, WorkerLimits, _store, memory_limit

_T = TypeVar("_T")


@dataclass(frozen=True, kw_only=True)
class UploadSpec(WorkerLimits):
    """A new file to describe (picklable: the bytes travel to the decode worker)."""

    data: bytes
    options: dict[str, str | None]


def describe_upload(spec: UploadSpec) -> dict[str, Any]:
    """Decode an uploaded file and return its tile metadata (decode worker process).

    Raises
    ------
    RemotePlannerError
        With the reader's code (``corrupt_file``, ``missing_crs``, ...), or
        ``terrain_too_large`` if decoding needs more than the memory limit.
    """
    try:
        with memory_limit(spec.memory_limit_bytes):
            return describe_bytes(spec.data, spec.options, max_cells=spec.max_dem_cells)
    except MemoryError:
        limit_mb = spec.memory_limit_bytes // 2**20
        raise RemotePlannerError(
            "terrain_too_large", f"decoding the file needs more than {limit_mb} MiB"
        ) from None
    except PlannerError as exc:
        raise RemotePlannerError(exc.code, str(exc)) from None


@dataclass(frozen=True, kw_only=True)
class HillshadeSpec(WorkerLimits):
    """A stored tile whose hillshade the page wants."""

    tile_id: str


def render_hillshade(spec: HillshadeSpec) -> TerrainImage:
    """Decode a stored tile and render its hillshade (decode worker process).

    Raises
    ------
    RemotePlannerError
        ``tile_not_found`` if the tile is gone, ``missing_crs`` without a georeference,
        ``terrain_too_large`` over the memory limit, or the reader's own code.
    """
    return _on_tile(spec, terrain_image)


@dataclass(frozen=True, kw_only=True)
class ViewshedSpec(HillshadeSpec):
    """What one observer on a stored tile sees, for the page."""

    lon_deg: float
    lat_deg: float
    eye_m: float
    range_m: float | None
    target_m: float


def render_viewshed(spec: ViewshedSpec) -> bytes:
    """Decode a stored tile and draw one observer's viewshed on its pictures' pixels.

    Raises
    ------
    RemotePlannerError
        As :func:`render_hillshade`, and ``point_off_terrain`` for an observer off it.
    """

    def draw(terrain: Terrain | Mesh) -> bytes:
        if terrain.georef is None:
            raise MissingCRSError("the terrain has no georeference: nowhere to put it on a map")
        x, y = terrain.georef.frame.from_lonlat([spec.lon_deg], [spec.lat_deg])
        observer = Observer((float(x[0]), float(y[0])), eye_m=spec.eye_m, range_m=spec.range_m)
        return viewshed_image(terrain, observer, SightOptions(target_m=spec.target_m))

    return _on_tile(spec, draw)


def _on_tile(spec: HillshadeSpec, draw: Callable[[Terrain | Mesh], _T]) -> _T:
    """Decode the stored tile of `spec` under its memory limit and return `draw` of it."""
    try:
        store = _store(spec.database_path, spec.busy_timeout_s)
        tile = store.get_tile(spec.tile_id)
        if tile is None:
            raise TileGoneError(f"tile {spec.tile_id} was deleted")
        with memory_limit(spec.memory_limit_bytes):
            return draw(decode_tile(store, tile, max_cells=spec.max_dem_cells))
    except MemoryError:
        raise RemotePlannerError(
            "terrain_too_large", "decoding the tile needs more than the memory limit"
        ) from None
    except PlannerError as exc:
        raise RemotePlannerError(exc.code, str(exc)) from None
