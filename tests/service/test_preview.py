"""Pictures: the preview PNG, its pieces, and the picture and page routes.

The routes live in ``service/api/routes/preview.py`` and ``ui.py``; their tests are here
too (one file for the pictures feature) rather than under ``tests/service/api/``.
"""

from __future__ import annotations

import dataclasses
import io
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fastapi import Depends, FastAPI
from PIL import Image
from starlette.testclient import TestClient

from planner import Mesh, Terrain, read_terrain
from planner.mesh import build_mesh
from planner.pipeline import TerrainModel, plan_path, prepare_terrain
from planner.pipeline_types import Method, PlannedPath, PlanRequest
from planner.tactics import Tactic, tactic_spec
from service.api.deps import current_operator
from service.api.routes import preview as preview_routes
from service.api.routes import ui as ui_routes
from service.cli.files import write_preview
from service.config import Settings
from service.main import create_app
from service.render.preview import (
    FLIGHT_COLOUR,
    FlightProfile,
    elevation_grid,
    preview_figure,
    render_preview,
    terrain_image,
)
from tests.service.conftest import LOCAL, crest_and_valley_tif, make_settings, upload, wait_for


def crest_terrain() -> Terrain:
    """1.2 km x 0.8 km, 10 m cells: crests along x = 150 and 750 m, valleys at 450 and 1050 m."""
    rows, cols = 80, 120
    x_m = np.arange(cols) * 10.0
    z = 100.0 + 40.0 * np.cos(2 * np.pi * (x_m - 150.0) / 600.0)
    return Terrain.from_grid(np.tile(z, (rows, 1)), 10.0)


@pytest.fixture(scope="module")
def planned() -> tuple[TerrainModel, PlannedPath, PlanRequest]:
    model = prepare_terrain(crest_terrain())
    # the paper's descent, which drifts to the valley: a picture test needs a known path (auto
    # takes the least-cost route here, which keeps to the tile's edge, least visible from it)
    request = PlanRequest(
        start_xy_m=(300.0, 60.0),
        goal_xy_m=(300.0, 730.0),
        tactic=Tactic.COVERT,
        method=Method.POTENTIAL,
    )
    return model, plan_path(model, request), request


def rgba_of(fig: Any) -> np.ndarray:
    fig.canvas.draw()
    return np.asarray(fig.canvas.buffer_rgba())[..., :3].astype(int)


def is_path_colour(rgb: np.ndarray) -> np.ndarray:
    colour = tactic_spec(Tactic.COVERT).path_colour
    want = np.array([int(colour[i : i + 2], 16) for i in (1, 3, 5)])
    return np.all(np.abs(rgb - want) <= 40, axis=-1)


def pixels_along(fig: Any, xyz_m: np.ndarray) -> np.ndarray:
    """Pixel (row, col) of the midpoints of the path's inner 80 % on the figure's map axes."""
    ax = fig.axes[0]
    p = xyz_m[:, :2] / 1000
    mid = 0.5 * (p[1:] + p[:-1])
    n = len(mid)
    mid = mid[int(0.1 * n) : int(0.9 * n)]  # away from the start and goal markers
    xy = ax.transData.transform(mid)
    height = fig.canvas.get_width_height()[1]
    return np.column_stack([height - 1 - np.round(xy[:, 1]), np.round(xy[:, 0])]).astype(int)


def test_png_decodes_at_the_figure_size(planned: Any) -> None:
    model, path, request = planned
    png = render_preview(model, path, request, title="crest and valley")
    image = Image.open(io.BytesIO(png))
    assert image.format == "PNG"
    fig = preview_figure(model, path, request)
    assert image.size == fig.canvas.get_width_height()
    assert image.size[0] == 1280  # 12.8 in at 100 dpi


def test_pixels_along_the_path_are_the_path_colour(planned: Any) -> None:
    model, path, request = planned
    fig = preview_figure(model, path, request)
    rgb = rgba_of(fig)
    rows, cols = pixels_along(fig, path.xyz_m).T
    assert is_path_colour(rgb[rows, cols]).mean() > 0.9


def test_without_the_path_those_pixels_are_not_path_coloured(planned: Any) -> None:
    model, path, request = planned
    elsewhere = path.xyz_m[:2] + np.array([0.0, 0.0, 0.0])  # a stub at the start only
    fig = preview_figure(model, dataclasses.replace(path, xyz_m=elsewhere), request)
    rgb = rgba_of(fig)
    rows, cols = pixels_along(fig, path.xyz_m).T
    assert is_path_colour(rgb[rows, cols]).mean() < 0.1


def test_covert_path_is_drawn_in_the_valley_half(planned: Any) -> None:
    """The oracle tile's covert path drifts to the valley (x = 450 m): so must its picture."""
    model, path, request = planned
    fig = preview_figure(model, path, request)
    rgb = rgba_of(fig)
    ax = fig.axes[0]
    height = fig.canvas.get_width_height()[1]
    (x_crest, _), (x_mid, _), (x_valley, _) = ax.transData.transform(
        [(0.15, 0.4), (0.3, 0.4), (0.45, 0.4)]
    )
    (_, y_row), (_, y_top) = ax.transData.transform([(0.3, 0.3), (0.3, 0.5)])
    band = rgb[int(height - y_top) : int(height - y_row), :]
    cols = np.flatnonzero(is_path_colour(band).any(axis=0))
    inside = cols[(cols > x_crest) & (cols < x_valley + 20)]
    assert inside.size and np.median(inside) > x_mid


def test_an_aircraft_flight_is_drawn_on_the_profile(planned: Any) -> None:
    model, path, request = planned
    altitude = path.xyz_m[:, 2] + 40.0 + np.linspace(0.0, 25.0, len(path.xyz_m))
    fig = preview_figure(model, path, request, flight=FlightProfile(altitude, 40.0))
    profile = next(ax for ax in fig.axes if ax.get_title(loc="left") == "Elevation profile")
    lines = {line.get_label(): line for line in profile.get_lines()}
    np.testing.assert_allclose(lines["flown"].get_ydata(), altitude)
    np.testing.assert_allclose(lines["terrain + 40 m"].get_ydata(), path.xyz_m[:, 2] + 40.0)
    plain = preview_figure(model, path, request)
    assert all(line.get_label() != "flown" for ax in plain.axes for line in ax.get_lines())


def test_write_preview_writes_the_file(planned: Any, tmp_path: Path) -> None:
    model, path, request = planned
    out = write_preview(tmp_path / "sub" / "preview.png", model, path, request)
    with Image.open(out) as image:
        assert image.format == "PNG"


def test_elevation_grid_resamples_a_raster_exactly_and_downsamples() -> None:
    """Bilinear samples of a plane are the plane; a big tile is cut to max_px cells."""
    rows, cols = 300, 400
    x_m = np.arange(cols) * 30.0
    y_m = (rows - 1 - np.arange(rows))[:, None] * 30.0  # Terrain.from_grid: row 0 is north
    mesh = build_mesh(Terrain.from_grid(500.0 + 0.1 * x_m + 0.05 * y_m, 30.0))
    full = elevation_grid(mesh)
    assert full.cell_m == pytest.approx(30.0, rel=1e-6)
    gx, gy = np.meshgrid(full.x_m, full.y_m)
    ok = np.isfinite(full.z_m)
    assert ok.mean() > 0.95
    want = 500.0 + 0.1 * gx + 0.05 * gy
    np.testing.assert_allclose(full.z_m[ok], want[ok], atol=1e-6)
    small = elevation_grid(mesh, max_px=100)
    assert max(small.z_m.shape) <= 101
    assert small.cell_m == pytest.approx(400 * 30.0 / 100, rel=0.02)


def test_elevation_grid_of_a_tin_interpolates_its_faces() -> None:
    xs, ys = np.meshgrid(np.arange(0.0, 200.0, 20.0), np.arange(0.0, 100.0, 20.0))
    xy = np.column_stack([xs.ravel(), ys.ravel()])
    from scipy.spatial import Delaunay

    faces = Delaunay(xy).simplices
    z = 10.0 + 0.5 * xy[:, 0] + 0.25 * xy[:, 1]
    mesh = Mesh(vertices=np.column_stack([xy, z]), faces=faces)
    grid = elevation_grid(mesh)
    gx, gy = np.meshgrid(grid.x_m, grid.y_m)
    ok = np.isfinite(grid.z_m)
    assert ok.mean() > 0.7
    np.testing.assert_allclose(grid.z_m[ok], (10.0 + 0.5 * gx + 0.25 * gy)[ok], atol=1e-6)


def test_terrain_image_of_a_real_dem(shared_dem: Callable[[str], Path]) -> None:
    path = shared_dem("srtm_bigtujunga30m_utm11.tif")
    terrain = read_terrain(path.read_bytes(), name=path.name)
    assert isinstance(terrain, Terrain)
    started = time.perf_counter()
    image = terrain_image(terrain)
    elapsed = time.perf_counter() - started
    assert terrain.georef is not None
    assert image.bounds_lonlat == terrain.georef.bounds_lonlat
    picture = Image.open(io.BytesIO(image.png))
    assert picture.size == (image.width_px, image.height_px)
    assert max(picture.size) == 1024
    alpha = np.asarray(picture)[..., 3]
    assert alpha[image.height_px // 2, image.width_px // 2] == 255  # data in the middle
    assert alpha[0, 0] == 0  # the UTM grid's corner is rotated off the lon/lat box
    lo, hi = image.elevation_range_m
    assert 300 < lo < hi < 2300
    assert elapsed < 5.0


# -- routes -------------------------------------------------------------------------------


def app_with_pictures(settings: Settings) -> FastAPI:
    """The service app with the picture and page routers (mounted here until main.py does)."""
    app = create_app(settings)
    paths = {getattr(route, "path", None) for route in app.routes}
    if "/v1/plans/{plan_id}/preview.png" not in paths:
        app.include_router(
            preview_routes.router, prefix="/v1", dependencies=[Depends(current_operator)]
        )
    if "/" not in paths:
        app.include_router(ui_routes.router)
    return app


@pytest.fixture(scope="module")
def client(tmp_path_factory: pytest.TempPathFactory) -> Iterator[TestClient]:
    settings = make_settings(tmp_path_factory.mktemp("pictures"), workers=1)
    with TestClient(app_with_pictures(settings), base_url=LOCAL) as client:
        yield client


@pytest.fixture(scope="module")
def tile(client: TestClient) -> dict[str, Any]:
    # 1.2 km x 0.8 km: big enough for the crest and the valley to be feature lines
    return upload(client, crest_and_valley_tif(rows=80, cols=120), name="crest.tif")


def test_plan_preview_route(client: TestClient, tile: dict[str, Any]) -> None:
    b = tile["bounds_lonlat"]
    lon = b["west"] + 0.5 * (b["east"] - b["west"])
    body = {
        "tile_id": tile["id"],
        "start": [
            lon - 0.25 * (b["east"] - b["west"]),
            b["south"] + 0.1 * (b["north"] - b["south"]),
        ],
        "goal": [
            lon - 0.25 * (b["east"] - b["west"]),
            b["south"] + 0.9 * (b["north"] - b["south"]),
        ],
        "tactic": "covert",
    }
    created = client.post("/v1/plans", json=body)
    assert created.status_code in (200, 202), created.text
    plan = wait_for(client, created.headers["Location"])
    assert plan["status"] == "done", plan
    response = client.get(f"/v1/plans/{plan['id']}/preview.png")
    assert response.status_code == 200, response.text
    assert response.headers["content-type"] == "image/png"
    assert Image.open(io.BytesIO(response.content)).size[0] == 1280
    again = client.get(f"/v1/plans/{plan['id']}/preview.png")  # from the picture cache
    assert again.content == response.content
    # a copter's plan: the profile also shows the flown altitude, a rover's does not
    copter = wait_for(client, client.post(
        "/v1/plans", json={**body, "profile": "px4-multicopter"}).headers["Location"])  # fmt: skip
    assert copter["status"] == "done", copter
    flown = client.get(f"/v1/plans/{copter['id']}/preview.png")
    assert _flight_pixels(flown.content) > 200 and _flight_pixels(response.content) == 0


def _flight_pixels(png: bytes) -> int:
    rgb = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=np.int64)
    target = np.array([int(FLIGHT_COLOUR[i : i + 2], 16) for i in (1, 3, 5)])
    return int((np.abs(rgb - target).sum(axis=-1) < 40).sum())


def test_plan_preview_of_an_unknown_plan_is_404(client: TestClient) -> None:
    response = client.get("/v1/plans/nope/preview.png")
    assert response.status_code == 404
    assert response.headers["content-type"] == "application/problem+json"


def test_tile_hillshade_and_its_sidecar(client: TestClient, tile: dict[str, Any]) -> None:
    info = client.get(f"/v1/tiles/{tile['id']}/hillshade.json")
    assert info.status_code == 200, info.text
    doc = info.json()
    assert doc["bounds_lonlat"] == pytest.approx(tile["bounds_lonlat"], abs=1e-6)
    png = client.get(doc["image"])
    assert png.status_code == 200
    picture = Image.open(io.BytesIO(png.content))
    assert picture.size == (doc["width_px"], doc["height_px"])
    west, south, east, north = (float(v) for v in png.headers["X-Bounds-Lonlat"].split(","))
    assert (west, south, east, north) == pytest.approx(
        [tile["bounds_lonlat"][k] for k in ("west", "south", "east", "north")], abs=1e-6
    )
    assert client.get("/v1/tiles/nope/hillshade.png").status_code == 404


def test_tile_slope_picture_of_a_plane_gives_its_slope(client: TestClient) -> None:
    """A plane rising 20.5 degrees to the east: every pixel reads 21 (whole degrees, up)."""
    from affine import Affine

    from tests.planner.test_terrain import geotiff
    from tests.service.conftest import upload

    rows, cols = np.indices((120, 160))
    z = 500.0 + np.tan(np.radians(20.5)) * 30.0 * cols + 0.0 * rows
    data = geotiff(
        z.astype(np.float32), crs="EPSG:32611", transform=Affine(30, 0, 390_000, 0, -30, 3_800_000)
    )
    tile = upload(client, data, name="plane.tif")
    doc = client.get(f"/v1/tiles/{tile['id']}/hillshade.json").json()
    response = client.get(doc["slope_image"])
    assert response.status_code == 200 and response.headers["content-type"] == "image/png"
    slope = np.asarray(Image.open(io.BytesIO(response.content)))
    assert slope.shape == (doc["height_px"], doc["width_px"]) and slope.dtype == np.uint8
    inside = slope[slope != 255]  # the lon/lat image's corners lie off the UTM tile
    assert inside.size > 0.8 * slope.size
    assert np.mean(inside == 21) > 0.97, np.unique(inside, return_counts=True)
    assert client.get("/v1/tiles/nope/slope.png").status_code == 404


def test_an_observers_viewshed_stops_at_a_wall(client: TestClient) -> None:
    """Flat ground with a 200 m wall north-south: an observer west of it sees the west."""
    from affine import Affine

    from tests.planner.test_terrain import geotiff
    from tests.service.conftest import local_lonlat, upload

    _, cols = np.indices((120, 160))
    z = np.where(np.abs(cols - 80) <= 2, 300.0, 100.0).astype(np.float32)
    data = geotiff(z, crs="EPSG:32611", transform=Affine(30, 0, 390_000, 0, -30, 3_800_000))
    tile = upload(client, data, name="wall.tif")
    doc = client.get(f"/v1/tiles/{tile['id']}/hillshade.json").json()
    lon, lat = local_lonlat(tile, 0.25, 0.5)
    url = f"/v1/tiles/{tile['id']}/viewshed.png"
    response = client.get(url, params={"lon": lon, "lat": lat, "eye_m": 2})
    assert response.status_code == 200, response.text
    seen = np.asarray(Image.open(io.BytesIO(response.content))) == 255
    assert seen.shape == (doc["height_px"], doc["width_px"])
    h, w = seen.shape
    middle = slice(int(0.3 * h), int(0.7 * h))
    west = seen[middle, int(0.05 * w) : int(0.4 * w)]
    east = seen[middle, int(0.6 * w) : int(0.95 * w)]
    assert west.mean() > 0.99 and east.mean() < 0.01, (west.mean(), east.mean())
    # a short range sees only round the observer
    near = client.get(url, params={"lon": lon, "lat": lat, "range_m": 300})
    near_seen = np.asarray(Image.open(io.BytesIO(near.content))) == 255
    assert 0 < near_seen.sum() < 0.2 * seen.sum()
    # an observer off the tile, or out of bounds, is a problem document
    off = client.get(url, params={"lon": lon + 1.0, "lat": lat})
    assert off.status_code == 422 and off.json()["code"] == "point_off_terrain"
    bad = client.get(url, params={"lon": lon, "lat": lat, "eye_m": -1})
    assert bad.status_code == 422 and "eye_m" in bad.text
    assert client.get("/v1/tiles/nope/viewshed.png", params={"lon": 0, "lat": 0}).status_code == 404


def test_page_and_its_files_are_served(client: TestClient) -> None:
    page = client.get("/")
    assert page.status_code == 200
    assert page.headers["content-type"].startswith("text/html")
    assert '<canvas id="map"' in page.text
    for name, media in (("app.js", "text/javascript"), ("style.css", "text/css")):
        response = client.get(f"/static/{name}")
        assert response.status_code == 200
        assert response.headers["content-type"].startswith(media)
    assert "http://" not in page.text and "https://" not in page.text  # nothing from outside
    assert client.get("/static/index.html").status_code == 404  # only the listed files
    assert client.get("/static/..%2Fpreview.py").status_code == 404
    config = client.get("/ui/config.json").json()
    assert config["auth"] == "open"
    assert "ardupilot-rover" in {p["name"] for p in config["profiles"]}
