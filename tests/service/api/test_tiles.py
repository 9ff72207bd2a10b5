"""``/v1/tiles`` through TestClient(create_app(settings)): upload, dedup, limits, features."""

from __future__ import annotations

import hashlib
import sqlite3

from starlette.testclient import TestClient

from tests.service.conftest import make_settings, tif_header_only, upload


def test_raw_upload_describes_the_tile(client: TestClient, crest_tif: bytes) -> None:
    response = client.post(
        "/v1/tiles", content=crest_tif, params={"name": "crest.tif", "vertical_datum": "EGM96"}
    )
    assert response.status_code == 201, response.text
    tile = response.json()
    assert response.headers["location"] == f"/v1/tiles/{tile['id']}"
    assert tile["content_sha256"] == hashlib.sha256(crest_tif).hexdigest()
    assert tile["crs"] == "EPSG:32611"
    assert tile["vertical_datum"] == "EGM96"
    assert tile["size"] == {"rows": 40, "cols": 60}
    assert abs(tile["resolution_m"]["x"] - 10.0) < 0.01
    assert tile["elevation_m"]["max"] > tile["elevation_m"]["min"]
    assert tile["bounds_lonlat"]["west"] < tile["bounds_lonlat"]["east"]
    assert client.get(f"/v1/tiles/{tile['id']}").json() == tile


def test_same_file_twice_is_one_tile(client: TestClient, crest_tif: bytes, settings) -> None:
    first = client.post("/v1/tiles", content=crest_tif, params={"name": "a.tif"})
    again = client.post("/v1/tiles", content=crest_tif, params={"name": "other-name.tif"})
    assert (first.status_code, again.status_code) == (201, 200)
    assert again.json()["id"] == first.json()["id"]
    # Another datum reads the same bytes differently: another tile, but the bytes once.
    third = client.post("/v1/tiles", content=crest_tif, params={"vertical_datum": "EGM2008"})
    assert third.status_code == 201 and third.json()["id"] != first.json()["id"]
    with sqlite3.connect(settings.database_path) as db:
        assert db.execute("SELECT COUNT(*) FROM blobs").fetchone()[0] == 1
        assert db.execute("SELECT COUNT(*) FROM tiles").fetchone()[0] == 2
    assert client.get("/v1/tiles").json()["total"] == 2


def test_multipart_upload_with_prj_sidecar(client: TestClient) -> None:
    grid = "ncols 4\nnrows 3\nxllcorner 380000\nyllcorner 3800000\ncellsize 30\n" + "".join(
        f"{100 + r} {101 + r} {102 + r} {103 + r}\n" for r in range(3)
    )
    from pyproj import CRS

    prj = CRS.from_epsg(32611).to_wkt(version="WKT1_ESRI")
    response = client.post(
        "/v1/tiles",
        files={"file": ("small.asc", grid.encode(), "text/plain"), "prj": ("small.prj", prj)},
    )
    assert response.status_code == 201, response.text
    tile = response.json()
    assert tile["name"] == "small.asc"
    assert tile["format"] == "AAIGrid"
    assert tile["crs"] == "EPSG:32611"
    # Without the .prj the grid has no CRS: the planner's code comes back as the problem.
    bare = client.post("/v1/tiles", files={"file": ("bare.asc", grid.encode())})
    assert bare.status_code == 422
    assert bare.headers["content-type"] == "application/problem+json"
    assert bare.json()["code"] == "missing_crs"


def test_delete_removes_tile_and_bytes(client: TestClient, crest_tif: bytes, settings) -> None:
    tile = upload(client, crest_tif, name="crest.tif")
    assert client.delete(f"/v1/tiles/{tile['id']}").status_code == 204
    assert client.get(f"/v1/tiles/{tile['id']}").status_code == 404
    assert client.delete(f"/v1/tiles/{tile['id']}").json()["code"] == "not_found"
    with sqlite3.connect(settings.database_path) as db:
        assert db.execute("SELECT COUNT(*) FROM blobs").fetchone()[0] == 0


def test_oversized_body_is_refused_before_storing(tmp_path, client_for) -> None:
    client = client_for(make_settings(tmp_path, max_body_bytes=10_000))
    body = b"\0" * 10_001
    declared = client.post("/v1/tiles", content=body, params={"name": "big.tif"})
    assert declared.status_code == 413
    assert declared.json()["code"] == "body_too_large"

    def chunks():  # no Content-Length: counted as it streams
        for _ in range(11):
            yield b"\0" * 1000

    streamed = client.post("/v1/tiles", content=chunks(), params={"name": "big.tif"})
    assert streamed.status_code == 413
    multipart = client.post("/v1/tiles", files={"file": ("big.tif", body)})
    assert multipart.status_code == 413
    assert client.get("/v1/tiles").json()["total"] == 0


def test_raster_too_large_from_its_header(tmp_path, client_for) -> None:
    client = client_for(make_settings(tmp_path, max_dem_cells=1_000_000))
    data = tif_header_only(2000, 1000)  # 2,000,000 cells in a file of a few kB
    assert len(data) < 20_000
    response = client.post("/v1/tiles", content=data, params={"name": "huge.tif"})
    assert response.status_code == 422
    problem = response.json()
    assert problem["code"] == "terrain_too_large"
    assert "2,000,000" in problem["detail"]
    # A 1" SRTM tile at the default limit: refused at once, naming the limit and the ways
    # around it (a crop, the server's setting, the CLI's window), never planned for minutes.
    (tmp_path / "default").mkdir()
    client = client_for(make_settings(tmp_path / "default"))
    srtm_1s = tif_header_only(3601, 3601)
    response = client.post("/v1/tiles", content=srtm_1s, params={"name": "N36W085.tif"})
    assert response.status_code == 422
    problem = response.json()
    assert problem["code"] == "terrain_too_large"
    assert "12,967,201 cells, more than the limit of 4,000,000" in problem["detail"]
    assert "gdal_translate -projwin" in problem["detail"]
    assert "RIDGEVALLEY_MAX_DEM_CELLS" in problem["detail"]
    assert "`ridgevalley plan` reads only the part" in problem["detail"]
    # A mesh is counted in vertices, and no raster window helps it.
    ply = b"ply\nformat ascii 1.0\nelement vertex 5000000\nproperty float x\nproperty float y\n"
    ply += b"property float z\nelement face 0\nproperty list uchar int vertex_indices\nend_header\n"
    response = client.post("/v1/tiles", content=ply, params={"name": "big.ply"})
    assert response.status_code == 422, response.text
    problem = response.json()
    assert problem["code"] == "terrain_too_large"
    assert "mesh has 5,000,000 vertices" in problem["detail"]
    assert "decimate" in problem["detail"] and "ridgevalley plan" not in problem["detail"]


def test_garbage_is_a_problem_not_a_crash(client: TestClient) -> None:
    for name, data in (("x.tif", b"II*\0garbage"), (None, b"hello"), ("empty.tif", b"")):
        params = {"name": name} if name else {}
        response = client.post("/v1/tiles", content=data, params=params)
        assert response.status_code == 422, (name, response.text)
        assert response.json()["code"] in ("corrupt_file", "unknown_format")
    assert client.get("/v1/health").json()["status"] == "ok"


def test_feature_options_out_of_the_plan_requests_bounds_are_422(
    client: TestClient, crest_tif: bytes
) -> None:
    """The same bounds as a plan's mesh and features, refused before any worker runs."""
    tile = upload(client, crest_tif, name="crest.tif")
    for params in ({"simplify_m": 0.05}, {"feature_scale_m": 0.5}):
        response = client.get(f"/v1/tiles/{tile['id']}/features", params=params)
        assert response.status_code == 422, (params, response.text)
        body = response.json()
        assert body["code"] == "invalid_request"
        assert body["errors"][0]["field"].startswith("query."), body


def test_features_geojson_of_the_oracle_tile(client: TestClient, crest_tif: bytes) -> None:
    tile = upload(client, crest_tif, name="crest.tif")
    response = client.get(f"/v1/tiles/{tile['id']}/features", params={"min_height_m": 2})
    assert response.status_code == 200, response.text
    assert response.headers["content-type"] == "application/geo+json"
    doc = response.json()
    assert doc["type"] == "FeatureCollection"
    kinds = {f["properties"]["kind"] for f in doc["features"]}
    assert kinds == {"ridge", "valley"}
    west, east = tile["bounds_lonlat"]["west"], tile["bounds_lonlat"]["east"]

    def offset(feature, fraction):  # largest distance of the line from lon at `fraction`
        expected = west + fraction * (east - west)
        return max(abs(c[0] - expected) for c in feature["geometry"]["coordinates"])

    # The crest runs along x = 150 m of 600 m, the valley floor along x = 450 m.
    # (The planner also reports lines along the east and west edges of this tile.)
    lines = doc["features"]
    tolerance = 0.03 * (east - west)
    assert any(f["properties"]["kind"] == "ridge" and offset(f, 0.25) < tolerance for f in lines)
    assert any(f["properties"]["kind"] == "valley" and offset(f, 0.75) < tolerance for f in lines)
    again = client.get(f"/v1/tiles/{tile['id']}/features", params={"min_height_m": 2})
    assert again.json() == doc  # second time from the cache
    assert client.get("/v1/tiles/nope/features").status_code == 404


def test_query_limits_name_the_field(client: TestClient, crest_tif: bytes) -> None:
    tile = upload(client, crest_tif, name="crest.tif")
    response = client.get(f"/v1/tiles/{tile['id']}/features", params={"rings": 7})
    assert response.status_code == 422
    assert response.json()["errors"][0]["field"] == "query.rings"
    assert (
        client.get("/v1/tiles", params={"limit": 0}).json()["errors"][0]["field"] == "query.limit"
    )


def test_a_tile_is_named_by_its_file_and_renamed(client: TestClient, crest_tif: bytes) -> None:
    """`?filename=` names a raw upload as `?name=` does; PATCH renames it and nothing else."""
    response = client.post(
        "/v1/tiles", content=crest_tif, params={"filename": "srtm_bigtujunga30m_utm11.tif"}
    )
    assert response.status_code == 201, response.text
    tile = response.json()
    assert tile["name"] == "srtm_bigtujunga30m_utm11.tif"
    renamed = client.patch(f"/v1/tiles/{tile['id']}", json={"name": "  Big Tujunga, 30 m "})
    assert renamed.status_code == 200, renamed.text
    assert renamed.json() == {**tile, "name": "Big Tujunga, 30 m"}
    assert client.get(f"/v1/tiles/{tile['id']}").json()["name"] == "Big Tujunga, 30 m"
    listed = client.get("/v1/tiles").json()["items"]
    assert [t["name"] for t in listed] == ["Big Tujunga, 30 m"]
    # the same bytes uploaded again under another name are the same tile, name kept
    again = client.post("/v1/tiles", content=crest_tif, params={"name": "x.tif"})
    assert again.status_code == 200 and again.json()["name"] == "Big Tujunga, 30 m"
    for body in (
        {"name": ""}, {"name": "   "}, {"name": "x" * 256}, {"name": "a\u0000b"},
        {"name": "a", "id": "other"}, {},
    ):  # fmt: skip
        refused = client.patch(f"/v1/tiles/{tile['id']}", json=body)
        assert refused.status_code == 422, (body, refused.text)
        assert refused.headers["content-type"].startswith("application/problem+json")
    missing = client.patch("/v1/tiles/tile-00000000", json={"name": "a"})
    assert missing.status_code == 404 and missing.json()["code"] == "not_found"
