"""Terrain tiles in the store: one decoder for stored bytes, one ingest for new files.

Every path that reads a stored tile (plans, feature lines, previews, the hillshade) goes
through :func:`decode_tile`, so a tile means the same terrain everywhere. New files go
through :func:`tile_identity`, :func:`describe_bytes` (the decoding, which the service runs
in a decode worker) and :func:`store_tile`; :func:`ingest_tile` chains the three for the
re-plan inbox. Errors are domain errors with their own codes; ``service.api.errors``
alone maps them to HTTP.
"""

from __future__ import annotations

import hashlib
import json
import time
from collections.abc import Callable
from pathlib import PurePath
from typing import Any

from planner import (
    Mesh,
    MissingCRSError,
    PlannerError,
    Terrain,
    TerrainTooLargeError,
    read_terrain,
)
from planner.terrain import describe
from service.storage.store import PlanStore, Store, TileRecord

Describe = Callable[[bytes, dict[str, str | None]], dict[str, Any]]
"""Decode a file read with the given options and return its tile metadata."""


class TileGoneError(PlannerError):
    """The tile (or the plan that names it) no longer exists."""

    code = "tile_not_found"


def decode_tile(store: PlanStore, tile: TileRecord, *, max_cells: int) -> Terrain | Mesh:
    """Read the stored bytes of `tile` with the options it was uploaded with.

    Parameters
    ----------
    store
        The store holding the tile's bytes.
    tile
        The tile's record; its ``read_options`` (file name, CRS, ``.prj``, vertical
        datum) are the ones given at upload.
    max_cells
        Largest raster read at full resolution (larger ones are refused by the reader).

    Raises
    ------
    TileGoneError
        The tile was deleted meanwhile.
    """
    data = store.tile_data(tile.id)
    if data is None:
        raise TileGoneError(f"tile {tile.id} was deleted")
    return read_with(data, tile.read_options, max_cells=max_cells)


def read_with(data: bytes, options: dict[str, str | None], *, max_cells: int) -> Terrain | Mesh:
    """Read terrain bytes with a tile's read options (file name, CRS, ``.prj``, datum)."""
    return read_terrain(
        data,
        name=options.get("name"),
        crs=options.get("crs"),
        prj=options.get("prj"),
        vertical_datum=options.get("vertical_datum"),
        max_cells=max_cells,
    )


def upload_options(
    *, name: str | None, crs: str | None, prj: str | None, vertical_datum: str | None
) -> dict[str, str | None]:
    """Return the options a new file is read with (the tile's ``read_options``)."""
    return {"name": name, "crs": crs, "prj": prj, "vertical_datum": vertical_datum}


def tile_identity(data: bytes, options: dict[str, str | None]) -> tuple[str, str]:
    """Return ``(tile_id, content_sha256)`` of a file read with `options`.

    The id hashes the bytes and every option that changes how they are read (the CRS,
    the ``.prj``, the datum, the file suffix; an SRTM tile's whole name, which places
    it), so the same file uploaded twice is one tile.
    """
    content_sha256 = hashlib.sha256(data).hexdigest()
    name = options.get("name")
    suffix = PurePath(name).suffix.lower() if name else ""
    read_key = {
        "name": name if suffix == ".hgt" else suffix,
        "crs": options.get("crs"),
        "prj": options.get("prj"),
        "vertical_datum": options.get("vertical_datum"),
    }
    tile_id = hashlib.sha256(
        json.dumps([content_sha256, read_key], sort_keys=True).encode()
    ).hexdigest()[:32]
    return tile_id, content_sha256


def describe_bytes(
    data: bytes, options: dict[str, str | None], *, max_cells: int
) -> dict[str, Any]:
    """Decode a new file and return the tile's metadata (what ``GET /v1/tiles/{id}`` shows).

    The expensive half of an ingest: the API runs it in a decode worker process
    (:func:`service.work.decode.describe_upload`); so does the inbox inside ``serve``.

    Raises
    ------
    MissingCRSError
        The terrain has no georeference and the options give none.
    PlannerError
        Any reader error (its own code: ``corrupt_file``, ``unsupported_crs``, ...);
        ``terrain_too_large`` names this server's setting and the CLI's windowing.
    """
    try:
        terrain = read_with(data, options, max_cells=max_cells)
    except TerrainTooLargeError as exc:
        # The service plans whole tiles (their stages are cached for every plan on them);
        # the operator's ways around are a crop, the server's limit, or the CLI's window.
        advice = f"{exc.advice} (RIDGEVALLEY_MAX_DEM_CELLS on this server)"
        if not exc.mesh:
            advice += (
                "; `ridgevalley plan` reads only the part of a large raster around the "
                "mission's points"
            )
        raise TerrainTooLargeError(exc.cells, exc.max_cells, advice=advice, mesh=exc.mesh) from None
    if terrain.georef is None:
        raise MissingCRSError("the terrain has no georeference; give crs")
    metadata = describe(terrain)
    metadata["frame"] = {
        "lon0_deg": terrain.georef.frame.lon0_deg,
        "lat0_deg": terrain.georef.frame.lat0_deg,
    }
    return metadata


def store_tile(
    store: Store,
    data: bytes,
    options: dict[str, str | None],
    metadata: dict[str, Any],
    *,
    operator: str | None,
    identity: tuple[str, str] | None = None,
) -> tuple[TileRecord, bool]:
    """Store a described file as a tile unless the same tile exists (True: stored now).

    `identity` is :func:`tile_identity` of the same bytes and options when the caller has
    it already (hashing a 64 MiB upload twice costs a tenth of a second).
    """
    tile_id, content_sha256 = identity or tile_identity(data, options)
    record = TileRecord(
        id=tile_id,
        content_sha256=content_sha256,
        name=options.get("name") or f"tile-{tile_id[:8]}",
        read_options=dict(options),
        metadata=metadata,
        size_bytes=len(data),
        created_at=time.time(),
        created_by=operator,
    )
    return store.put_tile(record, data)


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
    describe: Describe | None = None,
) -> tuple[TileRecord, bool]:
    """Decode, describe and store a terrain file, unless the same tile exists.

    `describe` decodes the bytes and returns the metadata (:func:`describe_bytes`, in
    this process, by default; the service passes one that runs in its decode worker).

    Returns
    -------
    tuple
        The tile's record and True if it was stored now (False: it existed).
    """
    options = upload_options(name=name, crs=crs, prj=prj, vertical_datum=vertical_datum)
    identity = tile_identity(data, options)
    existing = store.get_tile(identity[0])
    if existing is not None:
        return existing, False
    if describe is None:
        metadata = describe_bytes(data, options, max_cells=max_cells)
    else:
        metadata = describe(data, options)
    return store_tile(store, data, options, metadata, operator=operator, identity=identity)
