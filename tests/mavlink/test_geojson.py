from __future__ import annotations

import io
import json

import numpy as np

from mavlink.geojson import mission_to_geojson, write_geojson
from mavlink.mission import MissionOptions, build_mission


def test_route_line_has_the_positional_items_without_home() -> None:
    t = np.linspace(0, 1, 50)
    mission = build_mission(8.0 + 0.01 * t, 46.0 + 0.01 * t**2, np.full(50, 300.0),
                            profile="ardupilot-copter",
                            options=MissionOptions(vertical_datum="EGM96 geoid"))  # fmt: skip
    doc = mission_to_geojson(mission)
    line, *points = doc["features"]
    positional = [it for it in mission.items if it.is_positional]
    assert line["geometry"]["type"] == "LineString"
    assert len(line["geometry"]["coordinates"]) == len(positional) - 1  # home is not flown
    assert points[0]["properties"]["role"] == "home"
    assert line["geometry"]["coordinates"][0] == [positional[1].lon_deg, positional[1].lat_deg,
                                                  positional[1].alt_m]  # fmt: skip
    out = io.StringIO()
    write_geojson(out, mission)
    assert json.loads(out.getvalue()) == doc
