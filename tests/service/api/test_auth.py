"""Bearer-token authentication and the open development mode."""

from __future__ import annotations

import pytest
from pydantic import ValidationError
from starlette.testclient import TestClient

from service.config import Settings
from tests.service.conftest import LOCAL, TOKEN, make_settings


def test_tokens_guard_everything_but_health(tmp_path, client_for) -> None:
    client: TestClient = client_for(make_settings(tmp_path, tokens={"ops": TOKEN}))
    health = client.get("/v1/health")
    assert health.status_code == 200 and health.json()["auth"] == "token"
    for method, url in (("GET", "/v1/tiles"), ("POST", "/v1/plans"), ("GET", "/v1/vehicles"),
                        ("GET", "/v1/plans/x/mission"), ("POST", "/v1/tiles")):  # fmt: skip
        missing = client.request(method, url)
        assert missing.status_code == 401, url
        assert missing.headers["www-authenticate"] == "Bearer"
        assert missing.headers["content-type"] == "application/problem+json"
        assert missing.json()["code"] == "unauthorized"
        wrong = client.request(
            method, url, headers={"Authorization": "Bearer not-the-token-at-all"}
        )
        assert wrong.status_code == 401
    ok = client.get("/v1/tiles", headers={"Authorization": f"Bearer {TOKEN}"})
    assert ok.status_code == 200


def test_the_operator_is_recorded(tmp_path, client_for, crest_tif) -> None:
    client = client_for(make_settings(tmp_path, tokens={"ops": TOKEN, "night": "n" * 20}))
    response = client.post(
        "/v1/tiles", content=crest_tif, params={"name": "c.tif"},
        headers={"Authorization": "Bearer " + "n" * 20},
    )  # fmt: skip
    assert response.status_code == 201
    from service.storage.store import Store

    store = Store(tmp_path / "ridgevalley.sqlite3")
    assert store.get_tile(response.json()["id"]).created_by == "night"
    store.close()


def test_open_mode_is_loopback_only() -> None:
    assert Settings(database_path="x.db").auth_mode == "open"
    with pytest.raises(ValidationError, match="open development mode"):
        Settings(database_path="x.db", host="0.0.0.0")
    Settings(database_path="x.db", host="0.0.0.0", tokens={"ops": TOKEN})  # fine with tokens
    with pytest.raises(ValidationError, match="shorter than 16"):
        Settings(database_path="x.db", tokens={"ops": "short"})


def test_open_mode_refuses_remote_clients(client: TestClient) -> None:
    assert client.get("/v1/health").json()["auth"] == "open"
    assert client.get("/v1/tiles").status_code == 200  # TestClient's "testclient" peer
    remote = TestClient(client.app, client=("192.0.2.7", 5000), base_url=LOCAL)
    refused = remote.get("/v1/tiles")
    assert refused.status_code == 401
    assert "this machine only" in refused.json()["detail"]
    local = TestClient(client.app, client=("127.0.0.1", 5000), base_url=LOCAL)
    assert local.get("/v1/tiles").status_code == 200


def test_unknown_routes_and_methods_are_problems(client: TestClient) -> None:
    missing = client.get("/v1/nothing-here")
    assert (
        missing.status_code == 404 and missing.json()["type"] == "urn:ridgevalley:problem:not_found"
    )
    wrong = client.put("/v1/health")
    assert wrong.status_code == 405 and wrong.json()["code"] == "method_not_allowed"
