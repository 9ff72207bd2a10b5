"""The plan's GeoJSON as the service stores it: compact strict JSON, lines kept as text."""

from __future__ import annotations

import json

import numpy as np

from planner import read_terrain
from planner.export import plan_geojson, plan_geojson_text
from planner.params import SearchParams
from planner.pipeline import plan_path, prepare_terrain
from planner.pipeline_types import PlanRequest
from tests.planner.test_rally import _tile


def test_the_text_is_the_document_dumped_whole_for_every_plan() -> None:
    # The lines are serialised once per tile and joined after each plan's path; every
    # plan's text must be byte for byte the whole document dumped at once.
    model = prepare_terrain(read_terrain(_tile(), name="tile.tif"))
    assert model.features.n_lines > 0
    lo, hi = model.mesh.vertices[:, :2].min(axis=0), model.mesh.vertices[:, :2].max(axis=0)
    for fx0, fy0, fx1, fy1 in [(0.05, 0.5, 0.95, 0.5), (0.1, 0.1, 0.9, 0.8)]:
        request = PlanRequest(
            start_xy_m=tuple(lo + (hi - lo) * [fx0, fy0]),
            goal_xy_m=tuple(lo + (hi - lo) * [fx1, fy1]),
            params=SearchParams(max_slope_deg=90.0),
        )
        path = plan_path(model, request)
        whole = json.dumps(
            plan_geojson(path, model, request), allow_nan=False, separators=(",", ":")
        )
        for decimals in (7, 7, 5):  # the second 7 reads the kept text
            text = plan_geojson_text(path, model, request, decimals=decimals)
            if decimals == 7:
                assert text == whole
        document = json.loads(text)
        roles = [f["properties"]["role"] for f in document["features"]]
        assert roles[:3] == ["path", "start", "goal"]
        assert roles.count("feature_line") == model.features.n_lines
        lon = np.array(document["features"][3]["geometry"]["coordinates"])[:, 0]
        assert np.all(lon == np.round(lon, 5))  # the text of its own decimals
    assert sorted(model._lines_json) == [5, 7]
