"""The app factory and the committed OpenAPI document."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

from starlette.testclient import TestClient

from service.main import openapi_document

ROOT = Path(__file__).resolve().parents[2]
COMMITTED = ROOT / "openapi" / "openapi.json"


def test_committed_openapi_matches_the_code() -> None:
    committed = json.loads(COMMITTED.read_text())
    assert committed == openapi_document(), (
        "openapi/openapi.json is out of date: run "
        "`python -m service.main --dump-openapi -o openapi/openapi.json` and commit it"
    )


def test_openapi_names_operations_and_problems() -> None:
    doc = openapi_document()
    ids = [op["operationId"] for path in doc["paths"].values() for op in path.values()]
    assert len(ids) == len(set(ids))
    assert "plans-create" in ids and "missions-download" in ids
    assert "Problem" in doc["components"]["schemas"]
    create = doc["paths"]["/v1/plans"]["post"]
    assert "202" in create["responses"]
    assert create["responses"]["422"]["content"]["application/problem+json"]
    upload = doc["paths"]["/v1/tiles"]["post"]["requestBody"]["content"]
    assert {"application/octet-stream", "multipart/form-data"} <= set(upload)


def test_dump_openapi_command(tmp_path: Path) -> None:
    out = tmp_path / "openapi.json"
    subprocess.run(
        [sys.executable, "-m", "service.main", "--dump-openapi", "-o", str(out)],
        check=True, timeout=120, cwd=ROOT,
    )  # fmt: skip
    assert json.loads(out.read_text()) == json.loads(COMMITTED.read_text())


def test_api_docs_load_nothing_from_another_origin(client: TestClient) -> None:
    """/docs and /redoc reference only this server's own assets, and those are served."""
    for page in ("/docs", "/redoc"):
        html = client.get(page)
        assert html.status_code == 200 and "text/html" in html.headers["content-type"]
        assert not re.search(r"(?:https?:)?//[a-z0-9.-]+\.[a-z]{2,}", html.text), page
        assets = re.findall(r'(?:src|href)="([^"]+)"', html.text)
        assert any(a.endswith(".js") for a in assets), page
        for asset in assets:
            assert asset.startswith("/"), asset
            served = client.get(asset)
            assert served.status_code == 200 and len(served.content) > 1000, asset
