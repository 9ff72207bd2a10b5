from __future__ import annotations

import gc
import io
import json
import math
from dataclasses import replace

import numpy as np
import pytest

from mavlink.errors import FenceCapacityError, InvalidFenceError
from mavlink.fence import (
    Fence,
    FenceCircle,
    FencePolygon,
    build_fence,
    corridor_fence,
    fence_from_items,
    fence_ring,
    read_fence_wpl,
    route_conflicts,
    write_fence_wpl,
)
from mavlink.geometry import from_local_m, to_local_m
from mavlink.messages import diff_items, encode_xy
from mavlink.mission import PROFILES, Command, Frame
from mavlink.plan_file import read_plan, write_plan
from mavlink.transfer import MissionClient, MissionType, open_link
from tests.mavlink.sim_autopilot import SimAutopilot, SimConfig

LON0, LAT0 = 8.5455938, 47.3977419


def ring_at(xy_m: np.ndarray, *, closed: bool = True) -> np.ndarray:
    """[lon, lat] rows of a ring given in local metres about (LON0, LAT0), full precision."""
    lon, lat = from_local_m(np.asarray(xy_m, dtype=np.float64), LON0, LAT0)
    ring = np.column_stack([lon, lat])
    return np.vstack([ring, ring[:1]]) if closed else ring


# an irregular, non-convex, clockwise no-go area (metres east, north)
NO_GO_M = np.array([[0, 0], [-20, 90], [60, 140], [75, 60], [140, 55], [120, -10], [40, 25.5]])


def star_m(points: int, outer: float, inner: float) -> np.ndarray:
    angle = -np.linspace(0, 2 * np.pi, 2 * points, endpoint=False)  # clockwise
    radius = np.where(np.arange(2 * points) % 2 == 0, outer, inner)
    return np.column_stack([radius * np.cos(angle), radius * np.sin(angle)])


def e7(lat_deg: np.ndarray, lon_deg: np.ndarray) -> list[tuple[int, int]]:
    return [(round(a * 1e7), round(b * 1e7)) for a, b in zip(lat_deg, lon_deg, strict=True)]


def test_fence_polygon_equals_the_no_go_polygon_to_deg_e7() -> None:
    ring = ring_at(NO_GO_M)
    fence = build_fence([ring], profile="ardupilot-copter")
    (polygon,) = fence.polygons
    expected = e7(ring[:-1, 1], ring[:-1, 0])  # the closing vertex is dropped
    items = fence.items
    assert [encode_xy(it) for it in items] == expected  # what MISSION_ITEM_INT carries
    assert all(it.command == Command.NAV_FENCE_POLYGON_VERTEX_EXCLUSION for it in items)
    assert all(it.param1 == len(expected) and it.frame == Frame.GLOBAL for it in items)
    assert all(it.alt_m == 0 and not it.autocontinue for it in items)  # as QGC sends them
    # each vertex moved by at most half a degE7 step from the no-go file's own value
    assert np.max(np.abs(polygon.lat_deg - ring[:-1, 1])) <= 0.5e-7 + 1e-15
    assert np.max(np.abs(polygon.lon_deg - ring[:-1, 0])) <= 0.5e-7 + 1e-15
    # ... and stays so through both files written from it
    buffer = io.StringIO()
    write_fence_wpl(buffer, fence)
    again = fence_from_items(read_fence_wpl(io.StringIO(buffer.getvalue())))
    assert e7(again.polygons[0].lat_deg, again.polygons[0].lon_deg) == expected


def test_rings_come_out_open_clockwise_and_starting_where_they_started() -> None:
    counter = NO_GO_M[::-1]  # the same area, anticlockwise, starting at its last vertex
    lat, lon = fence_ring(ring_at(counter, closed=False))
    xy = to_local_m(lon, lat, LON0, LAT0)
    area = 0.5 * np.sum(xy[:, 0] * np.roll(xy[:, 1], -1) - np.roll(xy[:, 0], -1) * xy[:, 1])
    assert area < 0  # clockwise, as the .plan format documents polygons
    first = ring_at(counter, closed=False)[0]
    assert e7(lat[:1], lon[:1]) == e7(first[1:2], first[0:1])
    assert len(lat) == len(NO_GO_M)


@pytest.mark.parametrize(
    ("xy_m", "why"),
    [
        ([[0, 0], [50, 0], [0, 0], [50, 0]], "distinct"),  # two distinct vertices
        ([[0, 0], [1e-3, 1e-3], [2e-3, 0]], "distinct"),  # all on one degE7 cell
        ([[0, 0], [50, 0], [100, 0]], "no area"),  # collinear
        ([[0, 0], [50, 50], [50, 0], [0, 50]], "crosses itself"),  # a bow tie
    ],
)
def test_degenerate_rings_are_refused_with_a_code(xy_m: list[list[float]], why: str) -> None:
    with pytest.raises(InvalidFenceError, match=why) as info:
        build_fence([ring_at(np.array(xy_m, dtype=float))], profile="px4-multicopter")
    assert info.value.code == "invalid_fence"


def test_ardupilot_storage_bytes_decide_before_the_item_count() -> None:
    # AC_PolyFence_loader: 4 header + (1 type + 1 count + 8/vertex) + 1 end marker <= 560
    copter = PROFILES["ardupilot-copter"]
    assert (copter.fence_max_items, copter.fence_storage_bytes) == (70, 560)
    circle = lambda n: ring_at(star_m(n // 2, 200.0, 200.0))  # noqa: E731 - convex n-gon
    fits = build_fence([circle(68)], profile=copter)
    assert fits.storage_bytes == 4 + 2 + 8 * 68 + 1 == 551
    with pytest.raises(FenceCapacityError, match="560") as info:
        build_fence([circle(70)], profile=copter)  # 70 items are allowed, 567 bytes are not
    assert info.value.code == "fence_too_large" and info.value.unit == "bytes of fence storage"
    # PX4 counts items only (dataman DM_KEY_FENCE_POINTS_MAX = 64)
    assert len(build_fence([circle(64)], profile="px4-multicopter").items) == 64
    with pytest.raises(FenceCapacityError, match="64"):
        build_fence([circle(66)], profile="px4-multicopter")


def test_an_exclusion_too_large_for_the_vehicle_only_grows_into_its_hull() -> None:
    star = ring_at(star_m(40, 300.0, 150.0))  # 80 vertices, 40 on the hull
    fence = build_fence([star], profile="ardupilot-copter")
    (hull,) = fence.polygons
    assert hull.vertex_count == 40 and "convex hull" in fence.notes[0]
    # every vertex of the no-go area lies inside (or on) what is sent
    original = to_local_m(star[:-1, 0], star[:-1, 1], LON0, LAT0)
    inner = original[1::2]
    assert route_conflicts(Fence(polygons=(hull,)), *from_local_m(inner, LON0, LAT0))


def test_a_hull_that_would_swallow_the_route_is_refused() -> None:
    # a C-shaped no-go area of 80 vertices; the route runs through its notch
    t = np.linspace(0.3, 2 * np.pi - 0.3, 40)
    outer = np.column_stack([300 * np.cos(t), 300 * np.sin(t)])
    inner = np.column_stack([200 * np.cos(t[::-1]), 200 * np.sin(t[::-1])])
    c_shape = ring_at(np.vstack([outer, inner])[::-1])
    route_lon, route_lat = from_local_m(np.array([[0.0, 0.0], [600.0, 0.0]]), LON0, LAT0)
    lat, lon = fence_ring(c_shape)
    as_drawn = Fence(polygons=(FencePolygon(lat_deg=lat, lon_deg=lon, inclusion=False),))
    assert route_conflicts(as_drawn, route_lon, route_lat) == []  # the route clears it
    with pytest.raises(FenceCapacityError, match="70"):
        build_fence([c_shape], profile="ardupilot-copter", route_lon_deg=route_lon,
                    route_lat_deg=route_lat)  # fmt: skip


def test_the_corridor_holds_every_point_within_its_width_of_the_route() -> None:
    rng = np.random.default_rng(4)
    route_m = np.cumsum(rng.normal([12.0, 3.0], 6.0, size=(300, 2)), axis=0)
    lon, lat = from_local_m(route_m, LON0, LAT0)
    corridor = corridor_fence(lon, lat, 50.0, profile="ardupilot-copter")
    assert corridor.inclusion and corridor.vertex_count <= 40  # leaves room for no-go areas
    fence = Fence(polygons=(corridor,))
    angle = rng.uniform(0, 2 * np.pi, len(route_m))
    edge_m = route_m + 49.9 * np.column_stack([np.cos(angle), np.sin(angle)])
    assert route_conflicts(fence, *from_local_m(edge_m, LON0, LAT0), spacing_m=1e9) == []
    # and overshoots little: no corner is further than 1.1 x the width from the route
    corners = to_local_m(corridor.lon_deg, corridor.lat_deg, LON0, LAT0)
    gap = np.min(np.linalg.norm(corners[:, None, :] - route_m[None, :, :], axis=2), axis=1)
    assert gap.max() <= 1.1 * 50.0
    # a vehicle that takes no polygons gets a circle around the same corridor
    circle_only = replace(PROFILES["px4-multicopter"], fence_polygons=False)
    circle = corridor_fence(lon, lat, 50.0, profile=circle_only)
    assert isinstance(circle, FenceCircle) and circle.inclusion
    assert route_conflicts(Fence(circles=(circle,)), lon, lat) == []


# pymavlink's loaders leave the file open when they raise (MAVFenceLoader.load)
@pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")
def test_pymavlink_fence_loader_reads_the_fence_file(tmp_path, monkeypatch) -> None:
    from pymavlink import mavutil, mavwp
    from pymavlink.dialects.v20 import ardupilotmega

    # MAVProxy's `fence load` runs MissionItemProtocol_Fence, which needs MAVLink 2
    monkeypatch.setenv("MAVLINK20", "1")
    monkeypatch.setattr(mavutil, "mavlink", ardupilotmega)
    ring = ring_at(NO_GO_M)
    corridor = corridor_fence(ring[:, 0] + 0.001, ring[:, 1], 80.0, profile="ardupilot-copter")
    fence = build_fence([ring], profile="ardupilot-copter", inclusion=corridor)
    target = tmp_path / "fence.waypoints"
    with target.open("w", encoding="utf-8") as fp:
        write_fence_wpl(fp, fence)
    loader = mavwp.MissionItemProtocol_Fence()
    loader.load(str(target))
    assert loader.count() == len(fence.items)
    for w, item in zip(loader.wpoints, fence.items, strict=True):
        assert w.mission_type == mavutil.mavlink.MAV_MISSION_TYPE_FENCE
        assert (w.command, w.frame, w.param1) == (item.command, item.frame, item.param1)
        assert (round(w.x * 1e7), round(w.y * 1e7)) == encode_xy(item)
    # the legacy MAVFenceLoader takes only the pre-2019 "lat lon" list of one inclusion
    # polygon (FENCE_POINT protocol): no exclusions, so it is not a format we write
    with pytest.raises(mavwp.MAVFenceError):
        mavwp.MAVFenceLoader().load(str(target))
    gc.collect()  # close the file it left open while this test's filter applies


# The documented shapes (QGC dev guide, "Plan File Format": GeoFence and Rally Points).
QGC_CIRCLE = {"circle": {"center": [47.39756763610029, 8.544649762407738], "radius": 319.85},
              "inclusion": True, "version": 1}  # fmt: skip
QGC_POLYGON = {"inclusion": True, "polygon": [[47.39807773798406, 8.543834631785785],
               [47.39983519888905, 8.550024648373267], [47.39641100087146, 8.54499282423751],
               [47.395590322265186, 8.539435808992085]], "version": 1}  # fmt: skip
QGC_GEOFENCE = {"circles": [QGC_CIRCLE], "polygons": [QGC_POLYGON], "version": 2}
QGC_RALLY = {"points": [[47.39760401, 8.5509154, 50], [47.39902017, 8.54263274, 50]], "version": 2}


def same_shape(ours: object, sample: object, where: str = "") -> None:
    """`ours` has the keys, value types and versions of the documented `sample`."""
    if isinstance(sample, dict):
        assert isinstance(ours, dict) and set(ours) == set(sample), where
        for key, value in sample.items():
            if key == "version":
                assert ours[key] == value, f"{where}.version"
            else:
                same_shape(ours[key], value, f"{where}.{key}")
    elif isinstance(sample, list):
        assert isinstance(ours, list), where
        for k, value in enumerate(ours):
            same_shape(value, sample[0], f"{where}[{k}]")
        if sample and not isinstance(sample[0], dict | list):  # a coordinate: its length too
            assert len(ours) == len(sample), where
    elif isinstance(sample, bool):
        assert isinstance(ours, bool), where
    else:  # a number: int or float both read as JSON numbers
        assert isinstance(ours, int | float) and not isinstance(ours, bool), where


def test_plan_geofence_and_rally_sections_follow_qgcs_documented_format() -> None:
    from mavlink.mission import MissionOptions, build_mission
    from mavlink.plan_file import rally_item

    t = np.linspace(0.0, 1.0, 50)
    mission = build_mission(LON0 + 0.01 * t, LAT0 + 0.002 * t, 480.0 + 0 * t,
                            profile="ardupilot-copter",
                            options=MissionOptions(vertical_datum="EGM96 geoid"))  # fmt: skip
    circle = FenceCircle(lat_deg=LAT0, lon_deg=LON0 + 0.005, radius_m=1200.5, inclusion=True)
    fence = build_fence([ring_at(NO_GO_M + np.array([300.0, 400.0]))], profile="ardupilot-copter",
                        inclusion=circle)  # fmt: skip
    rally = [rally_item(LAT0 + 0.001, LON0, 30.0)]
    out = io.StringIO()
    write_plan(out, mission, fence=fence, rally=rally)
    document = json.loads(out.getvalue())
    same_shape(document["geoFence"], QGC_GEOFENCE, "geoFence")
    same_shape(document["rallyPoints"], QGC_RALLY, "rallyPoints")
    assert document["geoFence"]["polygons"][0]["inclusion"] is False  # the no-go area
    # QGC's own sample sections read in, and ours read back to the same items
    plan = read_plan(io.StringIO(out.getvalue()))
    assert diff_items(list(plan.fence.items), list(fence.items), skip_seq0_position=False) == []
    assert diff_items(list(plan.rally), rally, skip_seq0_position=False) == []
    document["geoFence"], document["rallyPoints"] = QGC_GEOFENCE, QGC_RALLY
    sample = read_plan(io.StringIO(json.dumps(document)))
    assert sample.fence.polygons[0].vertex_count == 4 and sample.fence.circles[0].radius_m == 319.85
    assert [it.alt_m for it in sample.rally] == [50.0, 50.0]


@pytest.mark.parametrize("ardupilot", [False, True])
def test_the_simulated_autopilot_receives_identical_fence_items(ardupilot: bool) -> None:
    ring = ring_at(NO_GO_M)
    lon, lat = ring[:, 0], ring[:, 1]
    corridor = corridor_fence(lon + 0.0005, lat, 150.0, profile="ardupilot-copter")
    fence = build_fence([ring], profile="ardupilot-copter", inclusion=corridor)
    config = SimConfig(heartbeat_interval_s=0.05, ardupilot_storage=ardupilot, loss_in=0.05,
                       loss_out=0.05, seed=3)  # fmt: skip
    if ardupilot:
        config.autopilot = 3
    with (
        SimAutopilot.udp_server(config) as sim,
        MissionClient(open_link(f"udpout:127.0.0.1:{sim.port}")) as client,
    ):
        report = client.upload_verified(list(fence.items), mission_type=MissionType.FENCE)
        assert not report.skipped_home_position  # the fence has no home slot
        stored = sim.lists[1]
    assert diff_items(list(fence.items), stored, skip_seq0_position=False) == []
    assert sim.mission == []  # the mission list was not touched
    assert math.isclose(stored[0].param1, NO_GO_M.shape[0])
