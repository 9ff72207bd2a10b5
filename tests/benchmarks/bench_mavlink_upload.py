"""Benchmark: upload + read-back of 700 items over loopback UDP with no loss (prints seconds)."""

from __future__ import annotations

import math
import sys
import time

import pytest

from mavlink.mission import Command, Frame, MissionItem
from mavlink.transfer import MissionClient, open_link
from tests.mavlink.sim_autopilot import SimAutopilot, SimConfig


@pytest.mark.bench
def test_upload_700_items_loopback(capsys: pytest.CaptureFixture[str]) -> None:
    items = [
        MissionItem(command=Command.NAV_WAYPOINT, frame=Frame.GLOBAL_RELATIVE_ALT,
                    lat_deg=47.0 + 1e-5 * i, lon_deg=8.0 + 1e-5 * i, alt_m=50.0, param4=math.nan)
        for i in range(700)
    ]  # fmt: skip
    sim = SimAutopilot.udp_server(SimConfig(capacity=700, heartbeat_interval_s=0.05))
    with sim, MissionClient(open_link(f"udpout:127.0.0.1:{sim.port}")) as client:
        client.connect()
        start = time.perf_counter()
        client.upload(items)
        upload_s = time.perf_counter() - start
        client.download()
        total_s = time.perf_counter() - start
    with capsys.disabled():
        sys.stdout.write(
            f"\n700-item upload over loopback: {upload_s:.3f} s (+ read-back: {total_s:.3f} s)\n"
        )
    assert upload_s < 30
