"""``GET /v1/tactics``, the page's tactic controls and the OpenAPI enum: one source."""

from __future__ import annotations

import subprocess
import sys

from starlette.testclient import TestClient

from planner.tactics import DEFAULT_TACTIC, TACTICS
from service.main import openapi_document


def test_tactics_are_served_from_the_planner_declaration(client: TestClient) -> None:
    body = client.get("/v1/tactics")
    assert body.status_code == 200
    items = body.json()["items"]
    assert [item["name"] for item in items] == [t.value for t in TACTICS]
    for item, spec in zip(items, TACTICS.values(), strict=True):
        assert item["avoids"] == spec.avoids and item["seeks"] == spec.seeks
        assert item["hides"] is spec.hides and item["path_colour"] == spec.path_colour
        assert item["label"] == spec.label and item["summary"] == spec.summary
        assert item["default"] is (spec.tactic is DEFAULT_TACTIC)
    # the web page builds its radio buttons from the same list
    assert client.get("/ui/config.json").json()["tactics"] == items


def test_openapi_enumerates_the_declared_tactics() -> None:
    schemas = openapi_document()["components"]["schemas"]
    assert schemas["Tactic"]["enum"] == [t.value for t in TACTICS]
    tactic = schemas["PlanCreate"]["properties"]["tactic"]
    assert tactic["default"] == DEFAULT_TACTIC.value
    assert all(spec.summary in tactic["description"] for spec in TACTICS.values())


def test_a_request_with_an_unknown_tactic_is_refused_with_the_list(client: TestClient) -> None:
    body = client.post(
        "/v1/plans", json={"tile_id": "x" * 32, "start": [0, 0], "goal": [1, 1], "tactic": "loiter"}
    )
    assert body.status_code == 422
    assert all(t.value in body.json()["detail"] for t in TACTICS)


def test_plan_help_lists_every_tactic() -> None:
    out = subprocess.run(
        [sys.executable, "-m", "service.cli", "plan", "--help"],
        capture_output=True, text=True, check=True,
    ).stdout  # fmt: skip
    flat = " ".join(out.split())
    assert all(f"{spec.tactic.value}: {spec.summary}" in flat for spec in TACTICS.values())
