"""Rally points: the least-seen place of each stretch of a planned route."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import rasterio
from affine import Affine
from rasterio.io import MemoryFile

from planner import read_terrain
from planner.errors import InvalidInputError
from planner.exposure import sight_options
from planner.params import ExposureParams, SearchParams
from planner.pipeline import plan_path, prepare_terrain
from planner.pipeline_types import PlanRequest
from planner.rally import rally_points
from planner.visibility import Observer


def _tile() -> bytes:
    """A 1.2 x 0.8 km GeoTIFF (EPSG:32611, 20 m cells): two ridges across x, a valley between."""
    rows, cols, cell = 40, 60, 20.0
    x = (np.arange(cols) + 0.5) * cell
    y = (np.arange(rows) + 0.5) * cell
    xx, yy = np.meshgrid(x, y)
    z = 200.0 + 40.0 * np.cos(2 * np.pi * xx / 600.0) + 15.0 * np.sin(2 * np.pi * yy / 800.0)
    with MemoryFile() as memfile:
        with memfile.open(
            driver="GTiff", width=cols, height=rows, count=1, dtype="float32",
            crs=rasterio.crs.CRS.from_epsg(32611),
            transform=Affine(cell, 0.0, 380_000.0, 0.0, -cell, 3_800_000.0),
        ) as ds:  # fmt: skip
            ds.write(z.astype(np.float32), 1)
        return bytes(memfile.read())


@pytest.fixture(scope="module")
def planned():  # type: ignore[no-untyped-def]
    model = prepare_terrain(read_terrain(_tile(), name="tile.tif"))
    lo, hi = model.mesh.vertices[:, :2].min(axis=0), model.mesh.vertices[:, :2].max(axis=0)
    start = tuple(lo + (hi - lo) * [0.05, 0.5])
    goal = tuple(lo + (hi - lo) * [0.95, 0.5])
    request = PlanRequest(
        start_xy_m=start, goal_xy_m=goal, params=SearchParams(max_slope_deg=90.0),
        exposure=ExposureParams(random_count=0),
    )  # fmt: skip
    return model, plan_path(model, request), lo, hi


def _stretches(path, count):  # type: ignore[no-untyped-def]
    xy = path.xyz_m[:, :2]
    along = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(xy, axis=0).T))])
    edges = np.linspace(0.05 * along[-1], 0.95 * along[-1], count + 1)
    return along, [(along >= a) & (along <= b) for a, b in itertools.pairwise(edges)]


def test_each_rally_point_is_the_least_seen_of_its_stretch(planned) -> None:  # type: ignore[no-untyped-def]
    model, path, _, _ = planned
    points = rally_points(path, model, 3)
    seen = model.locator.interpolate(model.visibility, path.xyz_m[:, :2])
    along, stretches = _stretches(path, 3)
    assert [p.index for p in points] == sorted(p.index for p in points)
    for point, stretch in zip(points, stretches, strict=True):
        assert stretch[point.index]
        assert point.visibility == pytest.approx(seen[stretch].min(), abs=1e-4)
        assert point.along_m == pytest.approx(along[point.index], abs=0.1)
        assert (point.lon_deg, point.lat_deg) == (
            path.lon_deg[point.index],
            path.lat_deg[point.index],
        )
        assert point.observers_share is None


def test_given_observers_come_first(planned) -> None:  # type: ignore[no-untyped-def]
    model, path, lo, hi = planned
    watcher = Observer(tuple(lo + (hi - lo) * [0.5, 0.9]), eye_m=5.0, range_m=None, label="w")
    options = sight_options(ExposureParams())
    points = rally_points(path, model, 2, observers=(watcher,), options=options)
    grid = model.sight_grid
    rc = np.clip(np.rint(grid.index_of(path.xyz_m[:, :2])).astype(int), 0, np.array(grid.shape) - 1)
    seen_by_watcher = model.viewshed(watcher, options)[rc[:, 0], rc[:, 1]]
    _, stretches = _stretches(path, 2)
    assert 0 < seen_by_watcher.mean() < 1  # the watcher sees part of the route, not all
    for point, stretch in zip(points, stretches, strict=True):
        assert point.observers_share == float(seen_by_watcher[point.index])
        assert point.observers_share == seen_by_watcher[stretch].min()  # unseen when it can be
    with pytest.raises(InvalidInputError):
        rally_points(path, model, 0)
