"""Benchmark: mission upload + read-back against real and simulated vehicle-side peers.

1. 700 items over loopback UDP with no loss to the simulated autopilot (seconds).
2. A 124-item copter mission to MAVSDK's C++ MissionRawServer behind a seeded lossy UDP
   relay (the same loss each way, the final ACK included), at 0, 5, 10 and 20 % loss:
   verified runs, and upload + read-back time (median, 90th percentile, worst).
   ``RIDGEVALLEY_BENCH_SEEDS`` sets the runs per loss (default 100).

Run: ``.venv/bin/python -m pytest tests/benchmarks/bench_mavlink_upload.py -m bench -s``.
"""

from __future__ import annotations

import math
import os
import sys
import time

import numpy as np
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


@pytest.mark.bench
@pytest.mark.timeout(3600)  # 400 uploads, up to a few minutes at 20 % loss
def test_upload_to_mavsdk_against_loss(capsys: pytest.CaptureFixture[str]) -> None:
    from tests.mavlink.test_transfer_mavsdk import _many

    seeds = int(os.environ.get("RIDGEVALLEY_BENCH_SEEDS", "100"))
    lines = [f"\n124-item upload + read-back to MAVSDK MissionRawServer, {seeds} seeds per row"]
    lines.append("loss each way  verified  median s  p90 s  worst s  ACK lost  restarted")
    for loss in (0.0, 0.05, 0.10, 0.20):
        runs = _many(loss, range(1000, 1000 + seeds))
        times = np.array([t for ok, t, _ in runs if ok])
        lost = sum("MISSION_ACK was lost" in why for _, _, why in runs)
        restarted = sum("transfers" in why for _, _, why in runs)
        p50, p90, worst = np.percentile(times, (50, 90, 100)) if times.size else (math.nan,) * 3
        lines.append(
            f"{loss:12.0%}  {sum(ok for ok, _, _ in runs):4d}/{seeds:<4d}"
            f"  {p50:8.1f}  {p90:5.1f}  {worst:7.1f}  {lost:8d}  {restarted:9d}"
        )
        for ok, _, why in runs:
            if not ok:
                lines.append(f"    failed: {why}")
    with capsys.disabled():
        sys.stdout.write("\n".join(lines) + "\n")
