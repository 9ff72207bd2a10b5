"""Planner dataclasses <-> bytes for the SQLite cache, without pickle.

A payload is an uncompressed ``.npz`` archive (``np.savez``): every ndarray of the object
is one ``.npy`` member (dtype and shape travel with it), and member ``__doc__`` holds a
JSON description of the object tree: dataclass type names, scalar fields, tuples, and
references to the array members. Decoding reads with ``np.load(allow_pickle=False)``, so
object arrays and pickled members are refused, and it rebuilds only the dataclasses in
:data:`CODEC_TYPES`, through their constructors, so every ``__post_init__`` check
(shapes, dtypes, index ranges) runs again on what comes out of the database.

Only constructor fields are stored: ``cached_property`` values (edges, adjacency, ...)
are derived and recomputed on demand.
"""

from __future__ import annotations

import dataclasses
import io
import json
import zipfile
from typing import Any, TypeVar

import numpy as np

from mavlink import Frame, Mission, MissionItem, get_profile
from planner import GeoReference, LocalFrame, Mesh
from planner.exposure import VisibilityField
from planner.pipeline_types import ObstacleFields
from planner.types import FeatureLines
from planner.visibility import Observer, SightGrid, SightOptions, Viewshed

CODEC_VERSION = 1
"""Bump when the payload layout changes (cache keys include it, so old rows miss)."""

CODEC_TYPES: dict[str, type[Any]] = {
    cls.__name__: cls
    for cls in (
        Mesh,
        FeatureLines,
        ObstacleFields,
        GeoReference,
        LocalFrame,
        SightGrid,
        VisibilityField,
        Viewshed,
        Observer,
        SightOptions,
    )
}
"""The dataclasses a payload may contain; anything else is refused both ways."""

_DOC = "__doc__"
T = TypeVar("T")


class CodecError(ValueError):
    """A payload that cannot be decoded (corrupt, truncated, foreign or of the wrong type)."""

    code = "cache_corrupt"


def encode(obj: Any) -> bytes:
    """Return `obj` (a dataclass of :data:`CODEC_TYPES`) as payload bytes.

    Raises
    ------
    CodecError
        If the object holds a type the codec does not know (e.g. an object array).
    """
    arrays: dict[str, np.ndarray] = {}
    tree = _to_tree(obj, arrays)
    doc = json.dumps({"codec": CODEC_VERSION, "root": tree}, allow_nan=True)
    buffer = io.BytesIO()
    members = {_DOC: np.array(doc), **arrays}
    np.savez(buffer, **members)  # type: ignore[arg-type]  # numpy stubs: kwargs vs allow_pickle
    return buffer.getvalue()


def decode(payload: bytes, expected: type[T]) -> T:
    """Rebuild an object of type `expected` from :func:`encode` output.

    Raises
    ------
    CodecError
        If the bytes are not a valid payload, hold another type, or fail the type's own
        validation.
    """
    try:
        with np.load(io.BytesIO(payload), allow_pickle=False) as archive:
            members = {name: archive[name] for name in archive.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, KeyError) as exc:
        raise CodecError(f"unreadable payload: {exc}") from None
    doc_array = members.pop(_DOC, None)
    if doc_array is None or doc_array.dtype.kind != "U" or doc_array.ndim != 0:
        raise CodecError("payload has no description member")
    try:
        doc = json.loads(str(doc_array))
    except json.JSONDecodeError as exc:
        raise CodecError(f"payload description is not JSON: {exc}") from None
    if not isinstance(doc, dict) or doc.get("codec") != CODEC_VERSION:
        raise CodecError("payload was written by another codec version")
    try:
        obj = _from_tree(doc.get("root"), members)
    except CodecError:
        raise
    except (TypeError, ValueError, KeyError, IndexError) as exc:
        # Constructors validate shapes and values (InvalidInputError is a ValueError).
        raise CodecError(f"payload fails validation: {exc}") from None
    if type(obj) is not expected:
        raise CodecError(f"payload holds a {type(obj).__name__}, expected {expected.__name__}")
    return obj


def _to_tree(value: Any, arrays: dict[str, np.ndarray]) -> Any:
    if isinstance(value, np.ndarray):
        if value.dtype.hasobject:
            raise CodecError("object arrays cannot be stored without pickle")
        name = f"a{len(arrays)}"
        arrays[name] = value
        return {"$array": name}
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        kind = type(value).__name__
        if CODEC_TYPES.get(kind) is not type(value):
            raise CodecError(f"{kind} is not a type the cache codec stores")
        fields = {
            f.name: _to_tree(getattr(value, f.name), arrays)
            for f in dataclasses.fields(value)
            if f.init
        }
        return {"$type": kind, "fields": fields}
    if isinstance(value, tuple):
        return {"$tuple": [_to_tree(v, arrays) for v in value]}
    if isinstance(value, np.generic):
        return value.item()
    if value is None or isinstance(value, bool | int | float | str):
        return value
    raise CodecError(f"cannot store a {type(value).__name__} in the cache")


def _from_tree(node: Any, members: dict[str, np.ndarray]) -> Any:
    if isinstance(node, dict):
        if "$array" in node:
            array = members[node["$array"]]
            if array.dtype.hasobject:
                raise CodecError("object array in payload")
            return array
        if "$tuple" in node:
            return tuple(_from_tree(v, members) for v in node["$tuple"])
        if "$type" in node:
            cls = CODEC_TYPES.get(node["$type"])
            if cls is None:
                raise CodecError(f"payload names an unknown type {node['$type']!r}")
            fields = node.get("fields")
            if not isinstance(fields, dict):
                raise CodecError("payload dataclass has no fields")
            return cls(**{k: _from_tree(v, members) for k, v in fields.items()})
        raise CodecError("payload has an unknown node")
    if isinstance(node, list):
        raise CodecError("payload has a bare list")
    return node


# -- missions (JSON: a handful of scalars per item) ---------------------------------------

_MISSION_SCALARS = (
    "home_lat_deg",
    "home_lon_deg",
    "home_alt_amsl_m",
    "home_ground_m",
    "vertical_datum",
    "waypoint_count",
    "max_cross_track_m",
    "clearance_waypoints_added",
    "legs_raised",
)
# the flown profile of aircraft (None for ground vehicles; absent in results stored before)
_MISSION_FLIGHT = ("min_agl_m", "mean_agl_m", "steepest_climb_deg", "steepest_descent_deg")


def item_to_dict(item: MissionItem) -> dict[str, Any]:
    """Return one mission item as JSON-ready data (its dataclass fields)."""
    return {f.name: getattr(item, f.name) for f in dataclasses.fields(item)}


def item_from_dict(data: dict[str, Any]) -> MissionItem:
    """Rebuild a :class:`mavlink.MissionItem` from :func:`item_to_dict` output."""
    return MissionItem(**data)


def mission_to_dict(mission: Mission) -> dict[str, Any]:
    """Return `mission` as JSON-ready data (NaN params stay NaN: dump with allow_nan)."""
    out: dict[str, Any] = {
        name: getattr(mission, name) for name in (*_MISSION_SCALARS, *_MISSION_FLIGHT)
    }
    out["profile"] = mission.profile.name
    out["frame"] = int(mission.frame)
    out["notes"] = list(mission.notes)
    out["speed_changes"] = mission.speed_changes
    out["items"] = [item_to_dict(item) for item in mission.items]
    return out


def mission_from_dict(data: dict[str, Any]) -> Mission:
    """Rebuild a :class:`mavlink.Mission` from :func:`mission_to_dict` output."""
    return Mission(
        items=tuple(MissionItem(**item) for item in data["items"]),
        profile=get_profile(data["profile"]),
        frame=Frame(data["frame"]),
        notes=tuple(data.get("notes", ())),
        **{name: data[name] for name in _MISSION_SCALARS},
        min_agl_m=data.get("min_agl_m"),
        mean_agl_m=data.get("mean_agl_m"),
        steepest_climb_deg=data.get("steepest_climb_deg"),
        steepest_descent_deg=data.get("steepest_descent_deg"),
        speed_changes=int(data.get("speed_changes", 0)),
    )
