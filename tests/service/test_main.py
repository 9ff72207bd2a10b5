"""The app factory and the committed OpenAPI document."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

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
