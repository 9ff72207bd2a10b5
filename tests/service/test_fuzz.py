"""Fuzz the upload and plan endpoints from the OpenAPI document against the real server.

schemathesis (https://schemathesis.readthedocs.io) generates requests from
``openapi/openapi.json`` (bounded: a fixed number of derandomised examples per
operation, so the run is repeatable and short) and sends them over loopback to
``ridgevalley serve`` on a real SQLite file. Whatever the body, the answer is never a
5xx, and every refusal is problem+json with a stable code.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path

import pytest
import schemathesis
from hypothesis import HealthCheck, settings

from service.main import openapi_document
from tests.service.conftest import TOKEN
from tests.service.test_cli_serve import AUTH, Server

SCHEMA = schemathesis.openapi.from_dict(openapi_document()).include(
    path_regex="^/v1/(plans|tiles)$", method="POST"
)

pytestmark = [pytest.mark.slow, pytest.mark.timeout(600)]


@pytest.fixture(scope="module")
def live(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    env = {"RIDGEVALLEY_TOKENS": json.dumps({"ops": TOKEN})}
    server = Server(Path(tmp_path_factory.mktemp("fuzz")) / "db.sqlite3", env=env, workers=1)
    server.start()
    try:
        yield server.url
    finally:
        server.stop()


statuses: dict[int, int] = {}  # what the run saw, for a look with -s
codes: dict[tuple[str, int, str], int] = {}


@SCHEMA.parametrize()
@settings(
    max_examples=80,
    deadline=None,
    derandomize=True,
    suppress_health_check=list(HealthCheck),
)
def test_fuzzed_uploads_and_plans_get_no_5xx_and_problem_json(case, live: str) -> None:  # type: ignore[no-untyped-def]
    response = case.call(base_url=live, headers=AUTH, timeout=60)
    assert response.status_code < 500, (case.as_curl_command(), response.text[:500])
    statuses[response.status_code] = statuses.get(response.status_code, 0) + 1
    if response.status_code >= 400:
        kind = response.headers.get("content-type") or [""]  # schemathesis: header -> values
        kind = kind[0] if isinstance(kind, list) else kind
        assert kind.startswith("application/problem+json"), (response.status_code, kind)
        body = response.json()
        assert body["status"] == response.status_code
        assert isinstance(body["code"], str) and body["code"]
        key = (case.operation.path, response.status_code, body["code"])
        codes[key] = codes.get(key, 0) + 1


def test_the_fuzz_got_past_validation() -> None:
    """Not only 422s: some requests were valid enough to reach the handlers' own checks."""
    if not statuses:
        pytest.skip("the fuzz test did not run in this session")
    print(f"\nfuzzed answers by status: {dict(sorted(statuses.items()))}")  # noqa: T201
    print(f"refusals: {dict(sorted(codes.items()))}")  # noqa: T201
    assert sum(statuses.values()) >= 100
    reached = {code for _, _, code in codes}
    assert "unknown_tile" in reached, codes  # a plan request valid up to its tile lookup
    assert reached & {"corrupt_file", "unknown_format"}, codes  # bytes the decoder read
