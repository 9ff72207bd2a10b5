"""Hostile and careless clients against the real server (uvicorn on loopback, SQLite file).

Each test does what an attacker or a careless client would, over real HTTP, and checks
that the server refuses it early, clearly (problem+json with a stable code) and without
spending memory on it.
"""

from __future__ import annotations

import contextlib
import io
import json
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest

from tests.service.conftest import TOKEN, local_lonlat, make_settings, upload, wait_for
from tests.service.test_cli_serve import AUTH, Server

pytestmark = pytest.mark.timeout(180)


@pytest.fixture
def servers() -> Iterator[list[Server]]:
    """Servers a test starts; each is killed with its session at the end."""
    started: list[Server] = []
    yield started
    for server in started:
        server.stop()


def _alive(pid: int) -> bool:
    """True while process `pid` runs (a zombie counts as gone)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().split()[2]
    except (FileNotFoundError, IndexError):
        return False
    return state != "Z"


def rss_mib(pid: int, field: str = "VmRSS") -> float:
    """Resident memory of process `pid` (VmHWM: its peak so far), MiB (Linux /proc)."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith(f"{field}:"):
            return int(line.split()[1]) / 1024
    raise AssertionError(f"no {field}")


def _junk(megabytes: int) -> Iterator[bytes]:
    """A JSON array of empty objects, streamed in 1 MiB chunks (no Content-Length)."""
    chunk = b"{}," * (2**20 // 3)
    yield b"["
    for _ in range(megabytes):
        yield chunk
    yield b"{}]"


def test_unauthenticated_bodies_are_refused_before_they_are_read(
    tmp_path: Path, servers: list[Server]
) -> None:
    env = {"RIDGEVALLEY_TOKENS": json.dumps({"ops": TOKEN})}
    server = Server(tmp_path / "db.sqlite3", env=env, workers=1).start()
    servers.append(server)
    assert server.process is not None
    before = rss_mib(server.process.pid)
    with httpx.Client(base_url=server.url, timeout=30) as anonymous:
        # 60 MB of JSON, declared: refused on its headers
        body = b"[" + b"{}," * (20 * 2**20) + b"{}]"
        started = time.monotonic()
        declared = anonymous.post(
            "/v1/plans", content=body, headers={"content-type": "application/json"}
        )
        assert declared.status_code == 401, declared.text
        assert declared.json()["code"] == "unauthorized"
        assert declared.headers["content-type"].startswith("application/problem+json")
        # the same streamed without a length: refused before the first chunk is parsed
        try:
            streamed = anonymous.post(
                "/v1/plans", content=_junk(60), headers={"content-type": "application/json"}
            )
            assert streamed.status_code == 401
        except httpx.WriteError:
            pass  # the server answered and closed while the client was still sending
        wrong = anonymous.post(
            "/v1/tiles", content=b"x" * 2**20, headers={"Authorization": "Bearer nope"}
        )
        assert wrong.status_code == 401 and wrong.json()["detail"] == "unknown bearer token"
        assert time.monotonic() - started < 20
    grown = rss_mib(server.process.pid, "VmHWM") - before
    assert grown < 40, f"the API process peaked {grown:.0f} MiB higher on refused requests"

    with httpx.Client(base_url=server.url, headers=AUTH, timeout=30) as operator:
        # an operator's JSON is capped at max_json_bytes (1 MiB); uploads keep their limit
        big = operator.post(
            "/v1/plans", content=b"[" + b"{}," * 2**20 + b"{}]",
            headers={"content-type": "application/json"},
        )  # fmt: skip
        assert big.status_code == 413 and big.json()["code"] == "body_too_large"
        assert "max_json_bytes" in big.json()["detail"]
        health = operator.get("/v1/health")
        assert health.status_code == 200  # public, and still answering


def test_open_mode_serves_this_machine_only(tmp_path: Path, servers: list[Server]) -> None:
    server = Server(tmp_path / "db.sqlite3", workers=1).start()
    servers.append(server)
    with httpx.Client(base_url=server.url, timeout=30) as client:
        assert client.get("/v1/tiles").status_code == 200
        assert client.get("/v1/tiles", headers={"Host": f"localhost:{server.port}"}).is_success
        assert client.get("/v1/tiles", headers={"Host": f"[::1]:{server.port}"}).is_success
        # DNS rebinding: a page on evil.example resolving to 127.0.0.1
        rebound = client.get("/v1/tiles", headers={"Host": f"evil.example:{server.port}"})
        assert rebound.status_code == 421 and rebound.json()["code"] == "host_not_allowed"
        # cross-site browser writes: a form or fetch from another origin
        for headers in (
            {"Origin": "https://evil.example"},
            {"Sec-Fetch-Site": "cross-site"},
            {"Origin": "null"},
        ):
            refused = client.post(
                "/v1/tiles", content=b"not a dem",
                headers={**headers, "content-type": "application/octet-stream"},
            )  # fmt: skip
            assert refused.status_code == 403, (headers, refused.text)
            assert refused.json()["code"] == "cross_origin"
        # the operator page on this machine may write
        same = client.post(
            "/v1/tiles", content=b"not a dem",
            headers={"Origin": server.url, "Sec-Fetch-Site": "same-origin",
                     "content-type": "application/octet-stream"},
        )  # fmt: skip
        assert same.status_code == 422  # past the gate: the tile itself is refused


def test_the_queue_is_bounded_and_plans_can_be_cancelled(
    tmp_path: Path, client_for: Any, demo_bytes: bytes, crest_tif: bytes
) -> None:
    settings = make_settings(tmp_path, workers=1, max_queued_plans=3)
    client = client_for(settings)
    demo = upload(client, demo_bytes, name="jacksboro.npz")
    crest = upload(client, crest_tif)

    def post(tile: dict[str, Any], fx: float) -> Any:
        return client.post("/v1/plans", json={
            "tile_id": tile["id"], "start": local_lonlat(tile, 0.1, 0.5),
            "goal": local_lonlat(tile, fx, 0.5),
        })  # fmt: skip

    accepted = [post(demo, fx) for fx in (0.9, 0.8, 0.7)]
    assert [r.status_code for r in accepted] == [202, 202, 202]
    refused = post(demo, 0.6)
    assert refused.status_code == 429 and refused.json()["code"] == "queue_full"
    assert refused.headers["Retry-After"] == "30"
    # the first is running in a worker process: cancelling it kills that worker
    import sqlite3

    pid = None
    deadline = time.monotonic() + 60
    while pid is None and time.monotonic() < deadline:
        with sqlite3.connect(settings.database_path) as conn:
            row = conn.execute(
                "SELECT worker_pid FROM plans WHERE status = 'running' AND worker_pid IS NOT NULL"
            ).fetchone()
        pid = None if row is None else int(row[0])
        time.sleep(0.05)
    assert pid is not None, "no plan started"
    # cancel them all: the running one and the queued ones
    for response in accepted:
        cancelled = client.delete(response.headers["location"])
        assert cancelled.status_code == 200, cancelled.text
        body = cancelled.json()
        assert body["status"] == "failed" and body["error"]["code"] == "cancelled"
    deadline = time.monotonic() + 10
    while _alive(pid) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not _alive(pid), "the cancelled plan's worker still runs"
    again = client.delete(accepted[0].headers["location"])
    assert again.status_code == 409 and again.json()["code"] == "plan_finished"
    assert client.delete("/v1/plans/nope").status_code == 404
    # the worker is free again at once: a small plan finishes long before the demo would
    started = time.monotonic()
    small = post(crest, 0.9)
    assert small.status_code == 202
    assert wait_for(client, small.headers["location"], timeout_s=60)["status"] == "done"
    assert time.monotonic() - started < 30
    # a cancelled request posted again plans again
    assert post(demo, 0.9).status_code == 202


@pytest.mark.parametrize(
    ("change", "code"),
    [
        ({"goal": "start"}, "endpoints_too_close"),
        ({"search": {"step_m": 1e-300}}, "invalid_request"),
        ({"search": {"transition_m": 1e-300}}, "invalid_request"),
        ({"search": {"clamp": 1e-300}}, "invalid_request"),
        ({"mesh": {"simplify_m": 1e-300}}, "invalid_request"),
        ({"features": {"feature_scale_m": 1e-300}}, "invalid_request"),
    ],
)
def test_requests_that_cannot_plan_are_refused_before_queueing(
    client: Any, crest_tif: bytes, change: dict[str, Any], code: str
) -> None:
    tile = upload(client, crest_tif)
    body: dict[str, Any] = {
        "tile_id": tile["id"], "start": local_lonlat(tile, 0.1, 0.5),
        "goal": local_lonlat(tile, 0.9, 0.5),
    }  # fmt: skip
    if change.get("goal") == "start":
        body["goal"] = body["start"]
    else:
        body.update(change)
    response = client.post("/v1/plans", json=body)
    assert response.status_code == 422, response.text
    assert response.json()["code"] == code
    assert client.get("/v1/plans").json()["total"] == 0  # nothing was queued


def test_a_second_content_type_does_not_lift_the_json_cap(
    tmp_path: Path, servers: list[Server]
) -> None:
    """uvicorn passes repeated headers through; the gate reads the first, as FastAPI does."""
    import socket

    server = Server(tmp_path / "db.sqlite3", workers=1).start()
    servers.append(server)
    body = b"[" + b"{}," * 2**20 + b"{}]"  # 3 MiB of JSON
    request = (
        f"POST /v1/plans HTTP/1.1\r\nHost: 127.0.0.1:{server.port}\r\n"
        "Content-Type: application/json\r\nContent-Type: text/plain\r\n"
        f"Content-Length: {len(body)}\r\nConnection: close\r\n\r\n"
    ).encode()
    with socket.create_connection(("127.0.0.1", server.port), timeout=30) as sock:
        # headers only: the declared length alone must draw the 413 (sending the body as
        # well would race the server's close and lose its answer to a reset)
        sock.sendall(request)
        answer = b""
        with contextlib.suppress(ConnectionResetError):
            while chunk := sock.recv(65536):
                answer += chunk
    assert answer.startswith(b"HTTP/1.1 413"), answer[:200]
    assert b"body_too_large" in answer


def test_only_the_tile_upload_takes_a_large_body_whatever_its_content_type(
    tmp_path: Path, servers: list[Server]
) -> None:
    """The cap follows the route, not the Content-Type a client chooses to send."""
    server = Server(tmp_path / "db.sqlite3", workers=1).start()
    servers.append(server)
    big = b"x" * (2 * 2**20)  # 2 MiB: over max_json_bytes, under max_body_bytes
    with httpx.Client(base_url=server.url, timeout=30) as client:
        for path in ("/v1/plans", "/v1/standing-missions", "/v1/vehicles/uav/mission"):
            for content_type in ("text/plain", "application/octet-stream", None):
                headers = {} if content_type is None else {"content-type": content_type}
                refused = client.post(path, content=big, headers=headers)
                assert refused.status_code == 413, (path, content_type, refused.text[:200])
                assert refused.json()["code"] == "body_too_large"
                assert "max_json_bytes" in refused.json()["detail"]
        # the upload route keeps max_body_bytes: the same bytes reach the decoder
        upload = client.post("/v1/tiles", content=big, params={"name": "junk.tif"})
        assert upload.status_code == 422, upload.text[:200]


def test_open_mode_serves_on_ipv6_loopback(tmp_path: Path) -> None:
    import os
    import signal
    import socket
    import subprocess
    import sys

    try:
        with socket.socket(socket.AF_INET6) as probe:
            probe.bind(("::1", 0))
            port = probe.getsockname()[1]
    except OSError:
        pytest.skip("this machine has no IPv6 loopback")
    log = (tmp_path / "serve.log").open("w")
    process = subprocess.Popen(
        [sys.executable, "-m", "service.cli.serve", "--host", "[::1]", "--port", str(port),
         "--db", str(tmp_path / "db.sqlite3"), "--workers", "1", "--log-level", "warning"],
        stdout=log, stderr=subprocess.STDOUT, text=True, start_new_session=True,
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 60
        health = None
        while health is None and time.monotonic() < deadline:
            assert process.poll() is None, (tmp_path / "serve.log").read_text()
            with contextlib.suppress(httpx.HTTPError):
                health = httpx.get(f"http://[::1]:{port}/v1/health", timeout=1)
            time.sleep(0.1)
        assert health is not None and health.status_code == 200
        tiles = httpx.get(f"http://[::1]:{port}/v1/tiles", timeout=5)
        assert tiles.status_code == 200  # a loopback Host ([::1]) passes the gate
    finally:
        os.killpg(process.pid, signal.SIGKILL)
        process.wait(10)
        log.close()


def grid_obj(n: int, seed: int) -> bytes:
    """An OBJ of an n x n vertex grid (10 m spacing, 2 (n-1)^2 faces), rough heights."""
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:n, 0:n] * 10.0
    z = 200.0 + 50.0 * np.sin(x / 700.0) + rng.normal(0.0, 1.0, x.shape)
    vertices = np.column_stack([x.ravel() + 380_000.0, y.ravel() + 3_800_000.0, z.ravel()])
    i = (np.arange(n - 1)[:, None] * n + np.arange(n - 1)[None, :]).ravel() + 1  # 1-based
    faces = np.concatenate(
        [np.column_stack([i, i + 1, i + n]), np.column_stack([i + 1, i + n + 1, i + n])]
    )
    out = io.BytesIO()
    np.savetxt(out, vertices, fmt="v %.2f %.2f %.2f")
    np.savetxt(out, faces, fmt="f %d %d %d")
    return out.getvalue()


def test_parallel_large_uploads_decode_off_the_api_process(
    tmp_path: Path, servers: list[Server]
) -> None:
    """Three parallel ~40 MB OBJ uploads: the API keeps answering and stays small."""
    env = {"RIDGEVALLEY_TOKENS": json.dumps({"ops": TOKEN})}
    server = Server(tmp_path / "db.sqlite3", env=env, workers=1).start()
    servers.append(server)
    assert server.process is not None
    body = grid_obj(700, 0)  # savetxt takes seconds: one mesh, three distinct files
    bodies = [f"# copy {i}\n".encode() + body for i in range(3)]
    size_mib = sum(len(b) for b in bodies) / 2**20
    before = rss_mib(server.process.pid)
    results: list[httpx.Response] = []

    def send(body: bytes) -> None:
        with httpx.Client(base_url=server.url, headers=AUTH, timeout=170) as client:
            results.append(
                client.post("/v1/tiles", params={"name": "grid.obj", "crs": "EPSG:32611"},
                            content=body)
            )  # fmt: skip

    threads = [threading.Thread(target=send, args=(body,)) for body in bodies]
    for thread in threads:
        thread.start()
    latencies: list[float] = []
    with httpx.Client(base_url=server.url, timeout=30) as probe:
        while any(thread.is_alive() for thread in threads):
            started = time.monotonic()
            assert probe.get("/v1/health").status_code == 200
            latencies.append(time.monotonic() - started)
            time.sleep(0.05)
    for thread in threads:
        thread.join()
    assert [r.status_code for r in results] == [201, 201, 201], [r.text for r in results]
    assert all(r.json()["size"]["vertices"] == 700 * 700 for r in results)
    grown = rss_mib(server.process.pid, "VmHWM") - before
    latencies.sort()
    p95 = latencies[int(0.95 * (len(latencies) - 1))]
    print(  # noqa: T201  (the figures, for the issue's closing note: pytest -s)
        f"\n{size_mib:.0f} MiB of OBJ in 3 parallel uploads: API peak +{grown:.0f} MiB, "
        f"/v1/health median {1000 * latencies[len(latencies) // 2]:.0f} ms, "
        f"p95 {1000 * p95:.0f} ms, max {1000 * latencies[-1]:.0f} ms ({len(latencies)} probes)"
    )
    assert len(latencies) >= 10  # the uploads took long enough to measure anything
    assert p95 < 0.1, f"/v1/health p95 {1000 * p95:.0f} ms while decoding"
    assert latencies[-1] < 1.0, f"/v1/health took {latencies[-1]:.1f} s once: the loop blocked"
    # the bodies themselves pass through the API process; their decoding does not
    assert grown < 4 * size_mib + 150, f"the API process peaked {grown:.0f} MiB higher"
