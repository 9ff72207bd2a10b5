"""GeoJSON view of a mission (RFC 7946): the flown route and one point per item.

Coordinates are ``[lon_deg, lat_deg, alt_m]`` with ``alt_m`` in the item's own frame, named
in each feature's ``altitude_frame`` property (RFC 7946 leaves the third value's datum to
the producer, so the document says it explicitly).
"""

from __future__ import annotations

import json
from typing import Any, TextIO

from mavlink.mission import Command, Frame, Mission


def _name(enum: type[Frame] | type[Command], value: int) -> str:
    try:
        return enum(value).name
    except ValueError:
        return str(value)


def mission_to_geojson(mission: Mission) -> dict[str, Any]:
    """Return a FeatureCollection: a LineString of the positional items, then a Point each.

    The home item (ArduPilot seq 0) is a Point with ``role`` "home" and is not part of the
    route line. Every Point has ``seq``, ``command``, ``altitude_frame`` and ``role``.
    """
    features: list[dict[str, Any]] = []
    route: list[list[float]] = []
    for seq, item in enumerate(mission.items):
        if not item.is_positional:
            continue
        home = seq == 0 and mission.profile.home_item
        position = [item.lon_deg, item.lat_deg, item.alt_m]
        if not home:
            route.append(position)
        features.append(
            {
                "type": "Feature",
                "geometry": {"type": "Point", "coordinates": position},
                "properties": {
                    "seq": seq,
                    "command": _name(Command, item.command),
                    "altitude_frame": _name(Frame, item.frame),
                    "role": "home" if home else "item",
                },
            }
        )
    line = {
        "type": "Feature",
        "geometry": {"type": "LineString", "coordinates": route},
        "properties": {
            "role": "route",
            "vehicle": mission.profile.name,
            "altitude_frame": mission.frame.name,
            "vertical_datum": mission.vertical_datum,
            "max_cross_track_m": mission.max_cross_track_m,
        },
    }
    return {"type": "FeatureCollection", "features": [line, *features]}


def write_geojson(fp: TextIO, mission: Mission) -> None:
    """Write :func:`mission_to_geojson` to the caller's text stream."""
    fp.write(json.dumps(mission_to_geojson(mission), indent=2, allow_nan=False) + "\n")
