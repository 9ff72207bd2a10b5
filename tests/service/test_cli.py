"""The ``ridgevalley`` command as a user runs it: a real subprocess, real files."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from service.cli.main import join_negative_values


def run(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "service.cli", *args],
        capture_output=True,
        text=True,
        cwd=cwd,
        timeout=120,
        check=False,
    )


def test_negative_coordinates_work_as_typed():
    argv = ["plan", "dem.tif", "--start", "-84.3,36.6", "--goal", "-84.2,-36.5", "-o", "out"]
    assert join_negative_values(argv) == [
        "plan",
        "dem.tif",
        "--start=-84.3,36.6",
        "--goal=-84.2,-36.5",
        "-o",
        "out",
    ]
    assert join_negative_values(["--smooth-m", "-1"]) == ["--smooth-m=-1"]
    assert join_negative_values(["-o", "-x"]) == ["-o", "-x"]  # not a number: left alone


def test_info_prints_json(shared_dem):
    result = run("info", str(shared_dem("N00E010.hgt")))
    assert result.returncode == 0, result.stderr
    info = json.loads(result.stdout)
    assert info["size"] == {"rows": 1201, "cols": 1201}
    assert info["vertical_datum"] == "EGM96 geoid"
    assert set(info) >= {
        "format",
        "crs",
        "vertical_datum",
        "size",
        "resolution_m",
        "bounds_lonlat",
        "elevation_m",
        "nodata_fraction",
    }


def test_errors_are_one_line_with_a_code(shared_dem, tmp_path):
    result = run("info", str(shared_dem("mdal_terrain_tin.ply")))
    assert result.returncode == 2
    assert result.stderr.startswith("error [crs_mismatch]: ")
    assert "Traceback" not in result.stderr and len(result.stderr.strip().splitlines()) == 1
    missing = run("info", str(tmp_path / "nope.tif"))
    assert missing.returncode == 2 and missing.stderr.startswith("error [file_not_found]")
    garbage = tmp_path / "garbage.tif"
    garbage.write_bytes(b"II*\x00" + b"\x01" * 300)
    corrupt = run("info", str(garbage))
    assert corrupt.returncode == 2 and corrupt.stderr.startswith("error [corrupt_file]")


def test_mesh_writes_ply_in_the_local_frame_that_reads_back(shared_dem, tmp_path):
    out = tmp_path / "mesh.ply"
    result = run(
        "mesh",
        str(shared_dem("mdal_terrain_tin.ply")),
        "--crs",
        "EPSG:27700",
        "--smooth-m",
        "5",
        "-o",
        str(out),
        "-q",
    )
    assert result.returncode == 0, result.stderr
    assert "origin: lon -1.77" in result.stdout
    frame = json.loads((tmp_path / "mesh.frame.json").read_text())
    assert frame["source_crs"] == "EPSG:27700"
    assert frame["crs"].startswith("+proj=tmerc")
    # the PLY carries the frame in its header, so it reads back in the right place
    from planner import MeshParams, build_mesh, read_terrain

    again = read_terrain(out.read_bytes(), name="mesh.ply")
    assert again.georef is not None
    assert again.georef.frame.lon0_deg == frame["origin_lon_deg"]
    assert again.georef.notes == ()  # nothing to clean: the written mesh was clean
    source = shared_dem("mdal_terrain_tin.ply").read_bytes()
    written = build_mesh(
        read_terrain(source, name="t.ply", crs="EPSG:27700"), MeshParams(smooth_m=5)
    )
    np.testing.assert_array_equal(again.vertices, written.vertices)  # type: ignore[union-attr]
    np.testing.assert_array_equal(again.faces, written.faces)  # type: ignore[union-attr]


def test_demo_plans_on_the_embedded_dem(tmp_path):
    out = tmp_path / "demo"
    result = run("demo", "-o", str(out), "-q")
    assert result.returncode == 0, result.stderr
    assert str(out.resolve()) in result.stdout
    info = json.loads((out / "info.json").read_text())
    assert info["size"] == {"rows": 344, "cols": 403}
    report = json.loads((out / "report.json").read_text())
    assert report["tactic"] == "covert"
    assert report["method"] in {"potential", "global"}
    # the demo flies a copter: no slope limit, so the yardstick is the plain shortest path
    assert "shortest_within_limits" not in report["baselines"]
    shortest = report["baselines"]["shortest"]
    assert report["report"]["mean_relative_height_m"] < shortest["mean_relative_height_m"]
    assert report["mission"]["vehicle"] == "ardupilot-copter"
    document = json.loads((out / "path.geojson").read_text())
    roles = [f["properties"]["role"] for f in document["features"]]
    assert roles[:3] == ["path", "start", "goal"] and "feature_line" in roles
    start = document["features"][1]["geometry"]["coordinates"]
    assert start[:2] == pytest.approx([-84.36, 36.69], abs=1e-6)
    waypoints = (out / "mission.waypoints").read_text().splitlines()
    assert waypoints[0] == "QGC WPL 110" and len(waypoints) > 4
    assert (out / "mission.plan").is_file()
    _check_flown_profile_against_the_raw_dem(out, report)


def _check_flown_profile_against_the_raw_dem(out, report):
    """The copter's legs keep 40 m over the raw DEM and never climb or dive too steeply."""
    from scipy.interpolate import RegularGridInterpolator

    from mavlink.geometry import to_local_m
    from service.cli.files import DemoDEM

    with np.load(DemoDEM.path()) as dem:  # cell centres; row 0 is the north edge
        z, dx, dy = dem["elevation"], float(dem["dx"]), float(dem["dy"])
        west, north = min(dem["xmin"], dem["xmax"]), max(dem["ymin"], dem["ymax"])
    lons = west + (np.arange(z.shape[1]) + 0.5) * dx
    lats = north - (np.arange(z.shape[0]) + 0.5) * dy
    terrain = RegularGridInterpolator((lats[::-1], lons), z[::-1], method="linear")
    rows = [line.split("\t") for line in (out / "mission.waypoints").read_text().splitlines()[1:]]
    home_amsl = float(rows[0][10])
    legs = np.array([(float(r[8]), float(r[9]), float(r[10]) + home_amsl) for r in rows
                     if r[3] == "16" and r[2] == "3"])  # fmt: skip  # relative NAV_WAYPOINTs
    xy = to_local_m(legs[:, 1], legs[:, 0], legs[0, 1], legs[0, 0])
    run = np.hypot(*np.diff(xy, axis=0).T)
    slope = np.degrees(np.arctan2(np.diff(legs[:, 2]), run))
    assert slope.max() <= 26.6 + 0.1 and -slope.min() <= 16.7 + 0.1  # ArduCopter's limits
    f = np.linspace(0, 1, 60)[:, None]
    lat = (legs[:-1, 0] + f * (legs[1:, 0] - legs[:-1, 0])).ravel()
    lon = (legs[:-1, 1] + f * (legs[1:, 1] - legs[:-1, 1])).ravel()
    flown = (legs[:-1, 2] + f * (legs[1:, 2] - legs[:-1, 2])).ravel()
    agl = flown - terrain(np.column_stack([lat, lon]))
    assert agl.min() >= 40.0 - 1.5  # the builder samples legs every 10 m; ridges crest between
    flight = report["mission"]["flight"]
    assert flight["steepest_climb_deg"] == pytest.approx(slope.max(), abs=0.1)
    assert flight["steepest_descent_deg"] == pytest.approx(-slope.min(), abs=0.1)
    assert flight["min_height_above_terrain_m"] == pytest.approx(agl.min(), abs=1.5)


def test_plan_takes_western_coordinates_as_typed(tmp_path):
    out = tmp_path / "plan"
    result = run(
        "plan", "demo", "--start", "-84.30,36.60", "--goal", "-84.20,36.55",
        "--tactic", "surveil", "--vehicle", "px4-rover", "-o", str(out), "-q",
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    report = json.loads((out / "report.json").read_text())
    assert report["tactic"] == "surveil"
    assert report["mission"]["vehicle"] == "px4-rover"
    bad = run("plan", "demo", "--start", "-184.3,36.6", "--goal", "-84.2,36.5", "-o", str(out))
    assert bad.returncode == 2
    assert bad.stderr.splitlines()[-1].startswith("error [invalid_input]")  # after progress lines
    off = run("plan", "demo", "--start", "-80.0,36.6", "--goal", "-84.2,36.5", "-o", str(out))
    assert off.returncode == 2
    assert off.stderr.splitlines()[-1].startswith("error [point_off_terrain]: start")
    assert "Traceback" not in bad.stderr + off.stderr


def test_a_mission_error_keeps_the_path_and_the_report(tmp_path):
    out = tmp_path / "plan"
    result = run(
        "plan", "demo", "--start", "-84.30,36.60", "--goal", "-84.20,36.55", "--tactic",
        "covert", "--vehicle", "ardupilot-copter", "--clearance-m", "-5", "-o", str(out), "-q",
    )  # fmt: skip
    assert result.returncode != 0
    assert "clearance_m must be > 0" in result.stderr.splitlines()[-1]
    assert "Traceback" not in result.stderr
    report = json.loads((out / "report.json").read_text())
    assert report["mission_error"]["code"] == "invalid_waypoint"
    assert report["report"]["length_m"] > 0 and (out / "path.geojson").is_file()
    assert (out / "preview.png").is_file() and not (out / "mission.waypoints").exists()


def test_plan_for_an_aircraft_on_a_geotiff_without_a_datum(tmp_path):
    """A user's GeoTIFF rarely names its vertical datum: the mission still comes out.

    Aircraft have no slope limit, and the heights are taken as mean sea level, which the
    report says.
    """
    import rasterio
    from affine import Affine

    _, cols = np.indices((120, 160))
    # a steep 300 m ridge across the tile: impassable at 25 degrees, nothing to a copter
    z = 200 + 300 * np.exp(-0.5 * ((cols - 80) / 6.0) ** 2)
    dem = tmp_path / "ridge.tif"
    transform = Affine(30, 0, 390_000, 0, -30, 3_800_000)
    profile = {"driver": "GTiff", "height": 120, "width": 160, "count": 1, "dtype": "float32"}
    profile |= {"crs": "EPSG:32611", "transform": transform}
    with rasterio.open(dem, "w", **profile) as ds:
        ds.write(z.astype("float32"), 1)
    out = tmp_path / "out"
    common = ["--points-crs", "terrain", "--start", "390600,3798200", "--goal", "394200,3797000"]
    rover = run("plan", str(dem), *common, "--vehicle", "ardupilot-rover", "-o", str(out), "-q")
    assert rover.returncode == 2
    assert rover.stderr.splitlines()[-1].startswith("error [no_path]")
    copter = run("plan", str(dem), *common, "--vehicle", "ardupilot-copter", "-o", str(out), "-q")
    assert copter.returncode == 0, copter.stderr
    report = json.loads((out / "report.json").read_text())
    assert report["mission"]["vertical_datum"].startswith("mean sea level (assumed")
    assert report["report"]["max_slope_deg"] > 25.0
    assert (out / "mission.plan").is_file()
    assert (out / "preview.png").stat().st_size > 50_000
    # `mission` accepts what `plan` wrote, with the same datum rule
    again = tmp_path / "again"
    mission = run(
        "mission", str(out / "path.geojson"), "--vehicle", "ardupilot-copter", "-o", str(again)
    )
    assert mission.returncode == 0, mission.stderr
    assert (again / "mission.waypoints").read_text().splitlines()[0] == "QGC WPL 110"
    stated = run(
        "mission", str(out / "path.geojson"), "--vehicle", "ardupilot-copter",
        "--vertical-datum", "WGS84 ellipsoid", "-o", str(tmp_path / "ellipsoid"),
    )  # fmt: skip
    assert stated.returncode == 2 and "unsupported_datum" in stated.stderr


def test_demo_reports_exposure_to_seeded_observers_and_avoids_given_ones(tmp_path):
    out = tmp_path / "demo"
    plain = run("demo", "-o", str(out), "-q")
    assert plain.returncode == 0, plain.stderr
    assert "32 random observers (seed 2006, eye 2 m, range 5 km) see" in plain.stdout
    first = json.loads((out / "report.json").read_text())
    exposure = first["exposure"]
    assert exposure["random_observers"]["count"] == 32
    assert len(exposure["random_observers"]["observers"]) == 32
    assert {"lon", "lat", "eye_m", "range_m"} <= set(exposure["random_observers"]["observers"][0])
    seen = first["report"]["exposure_seen_share"]
    straight = first["baselines"]["straight"]["exposure_seen_share"]
    assert 0 <= seen < straight  # the demo's covert route hides (measured 4.5 % vs 6.9 %)
    # reproducible: the same request meets the same observers and gets the same figures
    again = run("demo", "-o", str(tmp_path / "again"), "-q")
    assert again.returncode == 0, again.stderr
    second = json.loads((tmp_path / "again" / "report.json").read_text())
    assert second["exposure"] == exposure and second["report"] == first["report"]
    # observers given as typed (western longitudes) and from a GeoJSON file
    points = tmp_path / "watchers.geojson"
    points.write_text(
        json.dumps(
            {
                "type": "FeatureCollection",
                "features": [
                    {
                        "type": "Feature",
                        "geometry": {"type": "Point", "coordinates": [-84.25, 36.55]},
                        "properties": {"name": "hill post", "eye_m": 5, "range_m": 8000},
                    }
                ],
            }
        )
    )
    aware = run(
        "demo", "-o", str(tmp_path / "aware"), "-q",
        "--observer", "-84.30,36.62", "--observers", str(points),
    )  # fmt: skip
    assert aware.returncode == 0, aware.stderr
    assert "the 2 given observers see" in aware.stdout
    report = json.loads((tmp_path / "aware" / "report.json").read_text())
    given = report["exposure"]["given_observers"]
    assert [o["label"] for o in given] == ["observer 1", "hill post"]
    assert given[0]["lon"] == pytest.approx(-84.30, abs=1e-6) and given[1]["eye_m"] == 5
    mine = report["report"]["observers_seen_share"]
    theirs = report["baselines"]["straight"]["observers_seen_share"]
    assert mine <= 0.3 * theirs  # measured 0 % against 26 %
    assert "observers given" in report["fallback_reason"]
    assert len(report["exposure"]["given"]["path"]["per_observer_share"]) == 2
    off = run("demo", "-o", str(tmp_path / "off"), "-q", "--observer", "-90.0,36.6")
    assert off.returncode == 2 and off.stderr.startswith("error [point_off_terrain]")
    assert "observer 1" in off.stderr
    bad = run("demo", "-o", str(tmp_path / "bad"), "-q", "--observer", "-84.3,36.6,abc")
    assert bad.returncode == 2 and bad.stderr.startswith("error [invalid_input]")


def test_plan_reads_only_the_missions_part_of_a_large_raster(tmp_path):
    """A 2100 x 2100 1" tile (4.4 M cells, over the window threshold) plans on a window.

    The whole tile read at a 4 M-cell limit is refused up front with the ways around it.
    """
    import rasterio
    from affine import Affine

    rows, cols = np.indices((2100, 2100))
    # parallel ridges 1.5 km apart, gently tilted: ridge-and-valley terrain
    z = 300 + 60 * np.sin(2 * np.pi * cols / 50.0 + rows / 400.0) + 0.05 * rows
    dem = tmp_path / "big.tif"
    transform = Affine(1 / 3600, 0, -84.5, 0, -1 / 3600, 36.8)
    profile = {"driver": "GTiff", "height": 2100, "width": 2100, "count": 1, "dtype": "int16"}
    profile |= {"crs": "EPSG:4326", "transform": transform, "compress": "deflate"}
    with rasterio.open(dem, "w", **profile) as ds:
        ds.write(z.astype("int16"), 1)
    out = tmp_path / "out"
    points = ["--start", "-84.30,36.60", "--goal", "-84.27,36.62"]
    plan = run("plan", str(dem), *points, "--vehicle", "ardupilot-copter", "-o", str(out), "-q")
    assert plan.returncode == 0, plan.stderr
    report = json.loads((out / "report.json").read_text())
    assert "terrain: read " in plan.stdout and "of the 2,100 x 2,100 raster" in plan.stdout
    window = report["terrain_window"]
    assert window["source_size"] == {"rows": 2100, "cols": 2100}
    assert window["margin_m"] == 3000.0  # the least margin: the points are 3.5 km apart
    size = window["size"]
    assert size["rows"] * size["cols"] < 2100 * 2100 / 10
    # the path lies inside the window's cells
    path = json.loads((out / "path.geojson").read_text())
    line = next(f for f in path["features"] if f["geometry"]["type"] == "LineString")
    lon, lat = np.asarray(line["geometry"]["coordinates"])[:, :2].T
    west = -84.5 + window["col_off"] / 3600
    north = 36.8 - window["row_off"] / 3600
    assert west <= lon.min() and lon.max() <= west + size["cols"] / 3600
    assert north - size["rows"] / 3600 <= lat.min() and lat.max() <= north
    # the whole raster at the service's limit: refused before any pixel is read
    whole = run(
        "plan", str(dem), *points, "--vehicle", "ardupilot-copter", "-o", str(tmp_path / "w"),
        "--whole-raster", "--max-cells", "4000000", "-q",
    )  # fmt: skip
    assert whole.returncode == 2
    assert whole.stderr.startswith("error [terrain_too_large]")
    assert "gdal_translate -projwin" in whole.stderr
    bad = run("plan", str(dem), *points, "--window-margin-m", "-5", "-o", str(tmp_path / "b"), "-q")
    assert bad.returncode == 2 and bad.stderr.startswith("error [invalid_input]")


def test_the_window_covers_observers_from_the_command_line_and_from_geojson(tmp_path):
    import argparse

    from service.cli.plan import PlanInputError, plan_window

    observers = tmp_path / "observers.geojson"
    features = [
        {"type": "Feature", "geometry": {"type": "Point", "coordinates": [-84.1, 36.7, 2.0]}},
        {"type": "Feature", "geometry": {"type": "MultiPoint", "coordinates": [[-84.0, 36.5]]}},
        {"type": "Feature", "geometry": {"type": "Polygon", "coordinates": [[[0, 0], [1, 0]]]}},
        {"type": "Feature", "geometry": {"type": "Point", "coordinates": "junk"}},
        {"type": "Feature", "geometry": None},
    ]
    observers.write_text(json.dumps({"type": "FeatureCollection", "features": features}))
    args = argparse.Namespace(
        whole_raster=False,
        window_margin_m=500.0,
        start="-84.3,36.6",
        goal="-84.2,36.62",
        observer=["-84.25,36.65,10,5000"],
        observers=str(observers),
        points_crs="lonlat",
        max_cells=25_000_000,
    )
    window = plan_window(args)
    assert window is not None
    assert window.points == ((-84.3, 36.6), (-84.2, 36.62))
    assert window.observers == ((-84.25, 36.65),)
    assert window.lonlat_observers == ((-84.1, 36.7), (-84.0, 36.5))
    assert window.crs == "EPSG:4326" and window.margin_m == 500.0
    assert window.above_cells == 0  # a margin given: any raster is windowed
    default = plan_window(argparse.Namespace(**{**vars(args), "window_margin_m": None}))
    assert default is not None and default.above_cells == 4_000_000
    low = plan_window(
        argparse.Namespace(**{**vars(args), "window_margin_m": None, "max_cells": 10**6})
    )
    assert low is not None and low.above_cells == 10**6  # a window rather than a refusal
    # malformed points are refused before any terrain is read, whatever its size
    for bad in ({"observer": ["not a point"]}, {"start": "84.3"}):
        with pytest.raises(PlanInputError):
            plan_window(argparse.Namespace(**{**vars(args), **bad}))
    junk = tmp_path / "junk.geojson"
    for text in ('{"features": null}', '{"features": 3}', "[1, 2]", "{"):
        junk.write_text(text)
        assert plan_window(argparse.Namespace(**{**vars(args), "observers": str(junk)})) is not None
    assert plan_window(argparse.Namespace(**{**vars(args), "points_crs": "terrain"})).crs is None
    assert plan_window(argparse.Namespace(**{**vars(args), "whole_raster": True})) is None
