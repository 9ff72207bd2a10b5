"""One planning contract: the same request through the CLI and the API gives the same plan.

The CLI runs as a user runs it (a subprocess writing files); the API is the real app
with its worker pool and SQLite store. Both must produce the same path, the same report
and the same mission files, byte for byte where the formats are the same.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from starlette.testclient import TestClient

from tests.service.conftest import local_lonlat, upload, wait_for

pytestmark = pytest.mark.timeout(300)


def folded_tif(path: Path) -> bytes:
    """A GeoTIFF (EPSG:32611, 20 m cells, 2.0 x 1.6 km, no vertical datum) of folded terrain.

    Ridges and valleys running both ways, so the path bends, the mission simplification
    has choices to make and a millimetre of difference in the request would show.
    """
    import rasterio
    from rasterio import Affine

    rows, cols, cell = 80, 100, 20.0
    x = (np.arange(cols) + 0.5) * cell
    y = (np.arange(rows) + 0.5) * cell
    xx, yy = np.meshgrid(x, y)
    z = (
        300.0
        + 45.0 * np.cos(2 * np.pi * xx / 700.0)
        + 30.0 * np.sin(2 * np.pi * yy / 900.0 + xx / 500.0)
        + 8.0 * np.cos(2 * np.pi * (xx + yy) / 260.0)
    )
    with rasterio.open(
        path, "w", driver="GTiff", width=cols, height=rows, count=1, dtype="float32",
        crs="EPSG:32611", transform=Affine(cell, 0.0, 380_000.0, 0.0, -cell, 3_800_000.0),
    ) as ds:  # fmt: skip
        ds.write(z.astype(np.float32), 1)
    return path.read_bytes()


def _points(document: dict[str, Any]) -> list[Any]:
    return [f for f in document["features"] if f["properties"]["role"] != "feature_line"]


SPLIT = {"tolerance_m": 0.05, "max_tolerance_m": 0.05, "capacity_items": 12}


@pytest.mark.parametrize("mission", [{}, SPLIT], ids=["one-mission", "split-route"])
def test_cli_and_api_plan_the_same_request_identically(
    tmp_path: Path, client: TestClient, mission: dict[str, Any]
) -> None:
    tif = tmp_path / "folded.tif"
    tile = upload(client, folded_tif(tif), name=tif.name)
    start, goal = local_lonlat(tile, 0.08, 0.15), local_lonlat(tile, 0.92, 0.85)
    observer = local_lonlat(tile, 0.55, 0.3)
    ring = [
        local_lonlat(tile, fx, fy) for fx, fy in [(0.4, 0.5), (0.6, 0.5), (0.6, 0.7), (0.4, 0.5)]
    ]
    body = {
        "tile_id": tile["id"],
        "start": start,
        "goal": goal,
        "tactic": "covert",
        "profile": "ardupilot-copter",
        "no_go": [ring],
        "observers": [{"lon": observer[0], "lat": observer[1], "eye_m": 3.0, "range_m": 1500.0}],
        "exposure": {"random_observers": 8},
        "mission": mission,
        "rally": 2,
    }
    response = client.post("/v1/plans", json=body)
    assert response.status_code == 202, response.text
    plan = wait_for(client, response.headers["location"])
    assert plan["status"] == "done", plan
    plan_id = plan["id"]

    no_go = tmp_path / "no_go.geojson"
    no_go.write_text(json.dumps({"type": "Polygon", "coordinates": [ring]}))
    out = tmp_path / "cli"
    flags = {"tolerance_m": "--tolerance-m", "max_tolerance_m": "--max-tolerance-m",
             "capacity_items": "--capacity"}  # fmt: skip
    mission_args = [a for k, v in mission.items() for a in (flags[k], str(v))]
    cli = subprocess.run(
        [
            sys.executable, "-m", "service.cli", "plan", str(tif),
            "--start", f"{start[0]!r},{start[1]!r}", "--goal", f"{goal[0]!r},{goal[1]!r}",
            "--tactic", "covert", "--vehicle", "ardupilot-copter", "--no-go", str(no_go),
            "--observer", f"{observer[0]!r},{observer[1]!r},3,1500", "--random-observers", "8",
            "--rally", "2", "-q", "-o", str(out), *mission_args,
        ],
        capture_output=True, text=True, timeout=240, check=False,
    )  # fmt: skip
    assert cli.returncode == 0, cli.stderr

    # The path: the same document (the API's is compact JSON, the CLI's is not).
    api_path = client.get(f"/v1/plans/{plan_id}/path").json()
    cli_path = json.loads((out / "path.geojson").read_text())
    assert _points(api_path) == _points(cli_path)
    assert api_path == cli_path

    # The report: report.json is the API's report plus the names of the files written.
    api_report = client.get(f"/v1/plans/{plan_id}/report").json()
    cli_report = json.loads((out / "report.json").read_text())
    parts = cli_report["mission"]["parts"]
    stems = ["mission"] if parts == 1 else [f"mission_{k:02d}" for k in range(1, parts + 1)]
    files = cli_report["mission"].pop("files")
    assert files == [f"{stem}.{ext}" for stem in stems for ext in ("waypoints", "plan", "geojson")]
    assert cli_report["fence"].pop("files") == ["fence.waypoints"]
    assert api_report["fence"]["exclusion_polygons"] == 1  # the no-go area fences the vehicle
    assert api_report == cli_report
    assert api_report["exposure"]["given_observers"][0]["eye_m"] == 3.0  # the observer was used
    assert api_report["exposure"]["random_observers"]["count"] == 8

    # The mission files, byte for byte, part by part.
    assert (parts > 1) == (mission == SPLIT)
    assert [m["part"] for m in plan["result"]["missions"]] == list(range(1, parts + 1))
    assert plan["result"]["mission"] == plan["result"]["missions"][0]
    for k, stem in enumerate(stems, start=1):
        for fmt in ("waypoints", "plan"):
            download = client.get(f"/v1/plans/{plan_id}/mission", params={"format": fmt, "part": k})
            assert download.status_code == 200, download.text
            assert download.content == (out / f"{stem}.{fmt}").read_bytes(), (stem, fmt)
            if parts > 1:
                assert plan["result"]["missions"][k - 1]["downloads"][fmt].endswith(f"&part={k}")
    rally = client.get(f"/v1/plans/{plan_id}/rally")
    assert rally.status_code == 200 and rally.content == (out / "rally.waypoints").read_bytes()
    assert len(api_report["rally"]) == 2
    fence = client.get(f"/v1/plans/{plan_id}/fence")
    assert fence.status_code == 200, fence.text
    assert fence.content == (out / "fence.waypoints").read_bytes()
    assert json.loads((out / f"{stems[0]}.plan").read_text())["geoFence"]["polygons"]
    beyond = client.get(f"/v1/plans/{plan_id}/mission", params={"part": parts + 1})
    assert beyond.status_code == 404
    assert beyond.json()["code"] == "mission_part_not_found"
