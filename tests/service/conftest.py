"""Fixtures of the service tests: settings on a temp database, apps, synthetic GeoTIFFs."""

from __future__ import annotations

import io
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from starlette.testclient import TestClient

from service.config import Settings
from service.main import create_app

TOKEN = "test-operator-token-0123456789"
# Open development mode answers loopback Host names only (TestClient sends "testserver").
LOCAL = "http://127.0.0.1"


def crest_and_valley_tif(*, rows: int = 40, cols: int = 60, cell_m: float = 10.0) -> bytes:
    """A GeoTIFF (EPSG:32611, 10 m cells) with a crest along x = 150 m and a valley at x = 450 m.

    The style guide's oracle tile: 600 m x 400 m, heights 100 +- 40 m, a cosine across x.
    """
    import rasterio
    from rasterio import Affine
    from rasterio.io import MemoryFile

    x_m = (np.arange(cols) + 0.5) * cell_m
    z = np.tile(100.0 + 40.0 * np.cos(2 * np.pi * (x_m - 150.0) / 600.0), (rows, 1))
    transform = Affine(cell_m, 0.0, 380_000.0, 0.0, -cell_m, 3_800_000.0)
    with MemoryFile() as memfile:
        with memfile.open(
            driver="GTiff", width=cols, height=rows, count=1, dtype="float32",
            crs=rasterio.crs.CRS.from_epsg(32611), transform=transform,
        ) as ds:  # fmt: skip
            ds.write(z.astype(np.float32), 1)
        return bytes(memfile.read())


def tif_header_only(width: int, height: int) -> bytes:
    """A GeoTIFF whose header claims `width` x `height` cells (small on disk: deflated zeros)."""
    import rasterio
    from rasterio import Affine
    from rasterio.io import MemoryFile

    with MemoryFile() as memfile:
        with memfile.open(
            driver="GTiff", width=width, height=height, count=1, dtype="uint8",
            crs=rasterio.crs.CRS.from_epsg(32611), compress="deflate", tiled=True,
            transform=Affine(10.0, 0.0, 380_000.0, 0.0, -10.0, 3_800_000.0), sparse_ok=True,
        ) as ds:  # fmt: skip
            ds.write(np.zeros((1, 16, 16), np.uint8), window=((0, 16), (0, 16)))
        return bytes(memfile.read())


@pytest.fixture(scope="session")
def crest_tif() -> bytes:
    return crest_and_valley_tif()


@pytest.fixture(scope="session")
def demo_bytes() -> bytes:
    from service.cli.files import DemoDEM

    return DemoDEM.path().read_bytes()


def make_settings(tmp_path: Path, **overrides: Any) -> Settings:
    values: dict[str, Any] = {
        "database_path": tmp_path / "ridgevalley.sqlite3",
        "workers": 1,
        "poll_interval_s": 0.05,
        "plan_timeout_s": 60.0,
    }
    values.update(overrides)
    return Settings(**values)


@pytest.fixture
def settings(tmp_path: Path) -> Settings:
    return make_settings(tmp_path)


@pytest.fixture
def client_for() -> Iterator[Callable[[Settings], TestClient]]:
    """Return ``settings -> started TestClient``; every client is closed after the test."""
    clients: list[TestClient] = []

    def make(settings: Settings) -> TestClient:
        client = TestClient(create_app(settings), base_url=LOCAL)
        client.__enter__()
        clients.append(client)
        return client

    yield make
    for client in clients:
        client.__exit__(None, None, None)


@pytest.fixture
def client(settings: Settings, client_for: Callable[[Settings], TestClient]) -> TestClient:
    return client_for(settings)


@pytest.fixture(scope="module")
def shared_client(tmp_path_factory: pytest.TempPathFactory) -> Iterator[TestClient]:
    """One app per test module (2 workers), so plans on one tile share its cache."""
    settings = make_settings(tmp_path_factory.mktemp("api"), workers=2)
    with TestClient(create_app(settings), base_url=LOCAL) as client:
        yield client


def upload(client: TestClient, data: bytes, **params: str) -> dict[str, Any]:
    response = client.post(
        "/v1/tiles", content=data, params=params,
        headers={"content-type": "application/octet-stream"},
    )  # fmt: skip
    assert response.status_code in (200, 201), response.text
    return dict(response.json())


def wait_for(client: TestClient, location: str, *, timeout_s: float = 120.0) -> dict[str, Any]:
    """Poll a plan until it is done or failed."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        plan = client.get(location).json()
        if plan["status"] in ("done", "failed"):
            return dict(plan)
        time.sleep(0.05)
    raise AssertionError(f"plan {location} did not finish in {timeout_s} s: {plan}")


def local_lonlat(tile: dict[str, Any], fx: float, fy: float) -> list[float]:
    """(lon, lat) at fractions (fx, fy) of the tile's bounds."""
    b = tile["bounds_lonlat"]
    return [
        b["west"] + fx * (b["east"] - b["west"]),
        b["south"] + fy * (b["north"] - b["south"]),
    ]


def read_json(data: bytes) -> Any:
    import json

    return json.load(io.BytesIO(data))
