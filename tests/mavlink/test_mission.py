from __future__ import annotations

import itertools
import math
from dataclasses import replace
from typing import Any

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from mavlink import mission as mission_module
from mavlink.errors import (
    CapacityError,
    DatumError,
    InvalidWaypointError,
    UnknownProfileError,
)
from mavlink.geometry import douglas_peucker, from_local_m, to_local_m
from mavlink.mission import (
    PROFILES,
    Command,
    Frame,
    Mission,
    MissionOptions,
    ardupilot_alt_m,
    build_mission,
    build_missions,
    get_profile,
    lowest_profile_m,
    max_cross_track_m,
    quantise_deg,
)

MSL = MissionOptions(vertical_datum="EGM96 geoid")


def straight(n: int = 101, ground_m: float = 500.0) -> tuple[np.ndarray, ...]:
    t = np.linspace(0.0, 1.0, n)
    return 8.0 + 0.02 * t, np.full(n, 47.0) + 0.0 * t, np.full(n, ground_m)


@pytest.mark.parametrize("name", list(PROFILES))
def test_profile_conventions(name: str) -> None:
    profile = get_profile(name)
    mission = build_mission(*straight(), profile=name, options=MSL)
    commands = [item.command for item in mission.items]
    assert (commands[0] == Command.NAV_WAYPOINT and mission.items[0].frame == Frame.GLOBAL) == (
        profile.home_item
    )
    assert (Command.NAV_TAKEOFF in commands) == profile.is_aircraft
    if not profile.is_aircraft:
        assert Command.NAV_LAND not in commands
    assert commands[-1] == (
        Command.NAV_RETURN_TO_LAUNCH if profile.is_aircraft else Command.NAV_WAYPOINT
    )
    assert Command.DO_CHANGE_SPEED in commands
    for item in mission.items:
        assert item.frame == Frame.MISSION or Frame(item.frame).base in (
            *profile.frames,
            Frame.GLOBAL,
        )
    wps = [
        it for it in mission.items[int(profile.home_item) :] if it.command == Command.NAV_WAYPOINT
    ]
    assert len(wps) == mission.waypoint_count == 2  # a straight path needs its two ends only
    if profile.autopilot == "px4":
        assert all(math.isnan(w.param4) for w in wps)
        assert mission.items[0].command != Command.NAV_WAYPOINT or not profile.is_aircraft
    else:  # ArduPilot stores integers and drops what it does not use
        assert all(w.param4 == 0.0 and float(w.param1).is_integer() for w in wps)


def test_aircraft_altitudes_per_frame_and_datum() -> None:
    lon, lat, ground = straight(ground_m=500.0)
    rel = build_mission(
        lon,
        lat,
        ground,
        profile="px4-multicopter",
        options=MissionOptions(vertical_datum="EGM96 geoid", clearance_m=40.0),
    )
    amsl = build_mission(
        lon,
        lat,
        ground,
        profile="px4-multicopter",
        options=MissionOptions(
            vertical_datum="EGM96 geoid", clearance_m=40.0, frame=Frame.GLOBAL_INT
        ),
    )
    ell = build_mission(
        lon,
        lat,
        ground + 47.0,
        profile="px4-multicopter",
        options=MissionOptions(
            vertical_datum="WGS84 ellipsoid",
            clearance_m=40.0,
            frame=Frame.GLOBAL,
            geoid_offset_m=47.0,
        ),
    )
    ell_rel = build_mission(
        lon,
        lat,
        ground + 47.0,
        profile="px4-multicopter",
        options=MissionOptions(vertical_datum="WGS84 ellipsoid", clearance_m=40.0),
    )
    terrain = build_mission(lon, lat, ground, profile="ardupilot-copter",
                            options=MissionOptions(vertical_datum="EGM96 geoid", clearance_m=40.0,
                                                   frame=Frame.GLOBAL_TERRAIN_ALT))  # fmt: skip

    def wp_alts(m):
        return [it.alt_m for it in m.items if it.command == Command.NAV_WAYPOINT][-2:]

    assert wp_alts(rel) == [40.0, 40.0]
    assert wp_alts(amsl) == [540.0, 540.0]
    assert amsl.frame is Frame.GLOBAL
    assert wp_alts(ell) == [540.0, 540.0]  # h - N
    assert wp_alts(ell_rel) == [40.0, 40.0]  # relative to home: datum cancels
    assert wp_alts(terrain) == [40.0, 40.0]
    assert terrain.items[0].alt_m == 500.0  # ArduPilot home item: ground AMSL


def test_ground_vehicle_carries_terrain_elevation() -> None:
    t = np.linspace(0, 1, 201)
    ground = 300.0 + 20.0 * t
    m = build_mission(8.0 + 0.02 * t, 47.0 + 0.01 * np.sin(3 * t), ground, profile="px4-rover",
                      options=MSL)  # fmt: skip
    lon = np.array([it.lon_deg for it in m.items if it.command == Command.NAV_WAYPOINT])
    alts = np.array([it.alt_m for it in m.items if it.command == Command.NAV_WAYPOINT])
    np.testing.assert_allclose(alts, np.interp(lon, 8.0 + 0.02 * t, ground), atol=1e-6)


@pytest.mark.parametrize(
    ("kwargs", "error", "match"),
    [
        ({"vertical_datum": "WGS84 ellipsoid"}, DatumError, "geoid_offset_m"),  # rover AMSL
        ({"vertical_datum": "Martian areoid"}, DatumError, "unknown vertical datum"),
        ({"vertical_datum": "MSL", "geoid_offset_m": 3.0}, DatumError, "ellipsoidal"),
        (
            {"vertical_datum": "MSL", "frame": Frame.GLOBAL_TERRAIN_ALT},
            InvalidWaypointError,
            "frame",
        ),
        ({"vertical_datum": "MSL", "finish": "land"}, InvalidWaypointError, "finish"),
        ({"vertical_datum": "MSL", "tolerance_m": 0.0}, InvalidWaypointError, "tolerance"),
    ],
)
def test_option_errors(kwargs: dict, error: type[Exception], match: str) -> None:
    with pytest.raises(error, match=match):
        build_mission(*straight(), profile="px4-rover", options=MissionOptions(**kwargs))


def test_unknown_profile_lists_the_valid_ones() -> None:
    with pytest.raises(UnknownProfileError, match="ardupilot-rover, ardupilot-copter"):
        build_mission(*straight(), profile="dji", options=MSL)
    assert UnknownProfileError.code == "unknown_vehicle_profile"


@pytest.mark.parametrize(
    ("index", "value", "match"),
    [(0, math.nan, "lon_deg\\[0\\] is not finite"), (1, 95.0, "lat_deg\\[3\\]"),
     (2, math.inf, "alt_m\\[3\\] is not finite")],
)  # fmt: skip
def test_bad_path_values_are_typed_errors(index: int, value: float, match: str) -> None:
    arrays = [a.copy() for a in straight()]
    arrays[index][0 if index == 0 else 3] = value
    with pytest.raises(InvalidWaypointError, match=match):
        build_mission(*arrays, profile="px4-rover", options=MSL)


def test_cross_track_bound_and_capacity() -> None:
    t = np.linspace(0.0, 1.0, 2001)
    lon, lat = 8.0 + 0.05 * t, 47.0 + 0.002 * np.sin(40 * np.pi * t)  # 20 wiggles of ~220 m
    ground = np.full_like(t, 100.0)
    for tol in (2.0, 10.0, 50.0):
        m = build_mission(
            lon,
            lat,
            ground,
            profile="px4-rover",
            options=MissionOptions(vertical_datum="MSL", tolerance_m=tol),
        )
        # independent check: distance of every path point to the polyline of the waypoints
        wps = [(it.lon_deg, it.lat_deg) for it in m.items if it.command == Command.NAV_WAYPOINT]
        path = to_local_m(lon, lat, lon[0], lat[0])
        legs = to_local_m(*np.array(wps).T, lon[0], lat[0])
        a, b = legs[:-1, None, :], legs[1:, None, :]
        ab = b - a
        tt = np.clip(((path[None] - a) * ab).sum(-1) / (ab**2).sum(-1), 0, 1)[..., None]
        dist = np.linalg.norm(path[None] - (a + tt * ab), axis=-1).min(axis=0)
        assert dist.max() <= tol + 0.05  # + degE7 rounding (1 cm)
        assert m.max_cross_track_m <= tol
    fixed = MissionOptions(vertical_datum="MSL", tolerance_m=1.0, capacity_items=40,
                           max_tolerance_m=1.0)  # fmt: skip
    with pytest.raises(CapacityError, match="raise tolerance_m") as info:
        build_mission(lon, lat, ground, profile="px4-rover", options=fixed)
    assert info.value.capacity == 40


def _wiggle(n: int = 2001, relief_m: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    t = np.linspace(0.0, 1.0, n)
    lon, lat = 8.0 + 0.05 * t, 47.0 + 0.002 * np.sin(40 * np.pi * t)  # 20 wiggles of ~220 m
    ridges = relief_m * np.sin(7 * np.pi * t) ** 8  # steep ridges across the track
    return lon, lat, 100.0 + ridges


def test_a_mission_over_capacity_raises_its_tolerance_as_little_as_needed() -> None:
    lon, lat, ground = _wiggle()
    options = MissionOptions(vertical_datum="MSL", tolerance_m=1.0, capacity_items=60,
                             max_tolerance_m=200.0)  # fmt: skip
    m = build_mission(lon, lat, ground, profile="px4-rover", options=options)
    assert len(m.items) <= 60
    assert any("tolerance raised from 1 m" in note for note in m.notes)
    raised = m.max_cross_track_m
    # the smallest that fits, to the search's 5 %: a bit less does not fit
    tighter = replace(options, tolerance_m=raised * 0.9, max_tolerance_m=raised * 0.9)
    with pytest.raises(CapacityError):
        build_mission(lon, lat, ground, profile="px4-rover", options=tighter)
    # beyond max_tolerance_m it refuses, naming the way out
    capped = replace(options, max_tolerance_m=2.0)
    with pytest.raises(CapacityError, match="splits it into consecutive missions"):
        build_mission(lon, lat, ground, profile="px4-rover", options=capped)


@pytest.mark.parametrize(
    ("profile", "frame"),
    [("px4-rover", None), ("ardupilot-copter", None), ("ardupilot-copter", Frame.GLOBAL),
     ("ardupilot-plane", None)],
)  # fmt: skip
def test_a_route_too_long_for_one_mission_is_split_into_consecutive_ones(
    profile: str, frame: Frame | None
) -> None:
    lon, lat, ground = _wiggle(relief_m=250.0)
    # turn_radius_m=0: the wiggle's 4 m legs at 1 m tolerance are no plane's turns
    # (tests/mavlink/test_turns.py checks those); this checks the split
    options = MissionOptions(vertical_datum="EGM96 geoid", tolerance_m=1.0, capacity_items=40,
                             max_tolerance_m=1.0, frame=frame, turn_radius_m=0.0)  # fmt: skip
    parts = build_missions(lon, lat, ground, profile=profile, options=options)
    assert len(parts) >= 3
    whole = build_mission(lon, lat, ground, profile=profile,
                          options=replace(options, capacity_items=10_000))  # fmt: skip
    positions = []
    for k, part in enumerate(parts):
        assert len(part.items) <= 40
        assert (part.home_lat_deg, part.home_lon_deg) == (whole.home_lat_deg, whole.home_lon_deg)
        commands = [it.command for it in part.items]
        assert (Command.NAV_TAKEOFF in commands) == (k == 0 and part.profile.is_aircraft)
        finishes = Command.NAV_RETURN_TO_LAUNCH in commands or Command.NAV_LAND in commands
        assert finishes == (k == len(parts) - 1 and whole.items[-1].command in (
            Command.NAV_RETURN_TO_LAUNCH, Command.NAV_LAND))  # fmt: skip
        skip = 1 if part.profile.home_item else 0  # ArduPilot's home item at seq 0
        wps = [(it.lat_deg, it.lon_deg, it.alt_m) for it in part.items
               if it.command == Command.NAV_WAYPOINT][skip:]  # fmt: skip
        positions.append(wps)
        assert f"part {k + 1} of {len(parts)}" in part.notes[-1]
    for before, after in itertools.pairwise(positions):
        # each part starts where the last one ended, at the same altitude (home is shared)
        assert before[-1] == after[0]
    if get_profile(profile).is_aircraft:  # one altitude rule across the parts: the limits
        vehicle = get_profile(profile)
        flat = [p for wps in positions for p in wps]
        xy = to_local_m(np.array([p[1] for p in flat]), np.array([p[0] for p in flat]),
                        lon[0], lat[0])  # fmt: skip
        run, rise = np.hypot(*np.diff(xy, axis=0).T), np.diff([p[2] for p in flat])
        cm = 0.03  # centimetre-truncated altitudes and degE7 positions at both ends of a leg
        assert np.all(rise <= math.tan(math.radians(vehicle.max_climb_deg)) * run + cm)
        assert np.all(-rise <= math.tan(math.radians(vehicle.max_descent_deg)) * run + cm)
    # same tolerance as one mission would have: every path point near a leg of some part
    legs = np.array([(lo, la) for wps in positions for la, lo, _ in wps])
    path = to_local_m(lon, lat, lon[0], lat[0])
    flown = to_local_m(legs[:, 0], legs[:, 1], lon[0], lat[0])
    assert max_cross_track_m(path, flown) <= 1.0 + 0.05


def hill(lon: np.ndarray, lat: np.ndarray) -> np.ndarray:
    """A 150 m Gaussian hill centred 1 km along the path."""
    x = (np.asarray(lon) - 8.0) * 111_195.0 * math.cos(math.radians(47.0))
    return 100.0 + 150.0 * np.exp(-(((x - 1000.0) / 150.0) ** 2))


@pytest.mark.parametrize("frame", [Frame.GLOBAL_RELATIVE_ALT, Frame.GLOBAL])
def test_every_leg_clears_the_terrain(frame: Frame) -> None:
    # The dense path's own elevations say "flat": only the callback knows the hill.
    lon, lat, ground = straight(n=201, ground_m=100.0)
    lon = 8.0 + 0.03 * np.linspace(0, 1, 201)
    m = build_mission(lon, lat, ground, profile="ardupilot-plane", terrain_height_m=hill,
                      options=MissionOptions(vertical_datum="MSL", clearance_m=60.0, frame=frame,
                                             leg_sample_spacing_m=5.0))  # fmt: skip
    assert m.clearance_waypoints_added > 0
    wps = [it for it in m.items[1:] if it.command == Command.NAV_WAYPOINT]
    offset = m.home_ground_m if frame is Frame.GLOBAL_RELATIVE_ALT else 0.0
    for a, b in itertools.pairwise(wps):
        f = np.linspace(0, 1, 400)
        s_lon = a.lon_deg + f * (b.lon_deg - a.lon_deg)
        flown = offset + a.alt_m + f * (b.alt_m - a.alt_m)
        assert np.all(flown >= hill(s_lon, lat[:1]) + 60.0 - 0.5)  # sampling at 5 m of a 150 m hill


def wiggly_route() -> tuple[np.ndarray, np.ndarray]:
    """A route of 1,500 points over the hill, wiggling so the leg checks have work."""
    t = np.linspace(0.0, 1.0, 1500)
    return 8.0 + 0.2 * t + 0.002 * np.sin(40 * t), 47.0 + 0.01 * np.sin(7 * t)


def test_legs_remembered_give_the_missions_of_asking_again(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # The climb limit re-checks every leg after each insertion: the remembered legs
    # must give exactly the missions a callback asked afresh for every leg gives, while
    # the callback is asked for far fewer points.
    lon, lat = wiggly_route()
    asked: list[int] = []

    def terrain(q_lon: np.ndarray, q_lat: np.ndarray) -> np.ndarray:
        asked.append(len(q_lon))
        return hill(q_lon, q_lat) + 3.0 * np.cos(np.asarray(q_lat) * 900.0)

    options = MissionOptions(vertical_datum="MSL", clearance_m=40.0, max_climb_deg=8.0,
                             leg_sample_spacing_m=10.0)  # fmt: skip

    def build() -> tuple[Mission, ...]:
        asked.clear()
        return build_missions(lon, lat, hill(lon, lat), profile="ardupilot-copter",
                              options=options, terrain_height_m=terrain)  # fmt: skip

    remembered, points_remembered = build(), sum(asked)
    legs = mission_module._RememberedTerrain.legs

    def forgetful(self: Any, *args: Any) -> Any:
        self._legs.clear()
        self._known.clear()
        return legs(self, *args)

    monkeypatch.setattr(mission_module._RememberedTerrain, "legs", forgetful)
    afresh, points_afresh = build(), sum(asked)
    assert [m.items for m in remembered] == [m.items for m in afresh]
    assert remembered[0].clearance_waypoints_added > 0  # the legs were re-checked
    assert points_remembered < 0.5 * points_afresh, (points_remembered, points_afresh)


@pytest.mark.timeout(120)  # a foresight that fed the loop stale deficits raised legs forever
@pytest.mark.parametrize("spacing_m", [10.0, 60.0])
def test_foreseen_insertions_give_the_same_missions_in_far_fewer_calls(
    monkeypatch: pytest.MonkeyPatch, spacing_m: float
) -> None:
    # The clearance loop inserts waypoints one at a time; asking the terrain for a level
    # of the insertions to come per call (and taking the deficits it found there) must
    # change no mission, only the call count. At 60 m samples, legs under 120 m are raised
    # instead of split: the raised targets must not meet deficits foreseen for the old.
    lon, lat = wiggly_route()
    calls: list[int] = []

    def terrain(q_lon: np.ndarray, q_lat: np.ndarray) -> np.ndarray:
        calls.append(len(q_lon))
        return hill(q_lon, q_lat) + 25.0 * np.cos(np.asarray(q_lon) * 3000.0)

    options = MissionOptions(vertical_datum="MSL", clearance_m=40.0, leg_sample_spacing_m=spacing_m)

    def build() -> tuple[tuple[Mission, ...], int]:
        calls.clear()
        missions = build_missions(lon, lat, hill(lon, lat), profile="ardupilot-copter",
                                  options=options, terrain_height_m=terrain)  # fmt: skip
        return missions, len(calls)

    foreseen, foreseen_calls = build()

    def first_level_only(waypoints: Any, *args: Any, **kwargs: Any) -> None:
        remembered, spacing_m, lon0, lat0 = args[3], args[2], args[4], args[5]
        ends = [(a.xy_m, b.xy_m) for a, b in itertools.pairwise(waypoints)]
        remembered.legs(ends, spacing_m, lon0, lat0)

    monkeypatch.setattr(mission_module, "_foresee_insertions", first_level_only)
    one_by_one, one_by_one_calls = build()
    assert [m.items for m in foreseen] == [m.items for m in one_by_one]
    assert [m.legs_raised for m in foreseen] == [m.legs_raised for m in one_by_one]
    assert foreseen[0].clearance_waypoints_added > 20  # the terrain made the loop insert many
    assert foreseen_calls < 0.3 * one_by_one_calls, (foreseen_calls, one_by_one_calls)
    if spacing_m > 50:
        assert sum(m.legs_raised for m in foreseen) > 0


def test_the_terrain_callback_answers_each_query_once_and_the_mission_is_unchanged() -> None:
    # A route that must be split and searched over tolerances builds many missions: the
    # callback sees each distinct query once, and the missions are those of a callback
    # that recomputes every time (the same answers, so the same missions).
    lon, lat = wiggly_route()
    ground = hill(lon, lat)
    queries: list[bytes] = []

    def counted(q_lon: np.ndarray, q_lat: np.ndarray) -> np.ndarray:
        queries.append(np.asarray(q_lon).tobytes() + np.asarray(q_lat).tobytes())
        return hill(q_lon, q_lat) + 3.0 * np.cos(np.asarray(q_lat) * 900.0)

    options = MissionOptions(vertical_datum="MSL", clearance_m=40.0, capacity_items=60,
                             leg_sample_spacing_m=10.0)  # fmt: skip
    missions = build_missions(lon, lat, ground, profile="ardupilot-copter", options=options,
                              terrain_height_m=counted)  # fmt: skip
    assert len(missions) > 1 and len(queries) > 50
    assert len(queries) == len(set(queries))  # nothing asked twice
    calls: list[int] = []

    def fresh(q_lon: np.ndarray, q_lat: np.ndarray) -> np.ndarray:
        calls.append(1)
        return hill(q_lon, q_lat) + 3.0 * np.cos(np.asarray(q_lat) * 900.0)

    remembered = mission_module._remembered(fresh)
    assert remembered is not None
    a = remembered(lon[:5], lat[:5])
    b = remembered(lon[:5].copy(), lat[:5].copy())
    assert len(calls) == 1 and np.array_equal(a, b) and not a.flags.writeable
    assert np.array_equal(a, fresh(lon[:5], lat[:5]))
    assert mission_module._remembered(None) is None


def test_without_callback_the_path_heights_are_used() -> None:
    t = np.linspace(0, 1, 301)
    lon = 8.0 + 0.03 * t
    lat = np.full_like(t, 47.0)
    ground = hill(lon, lat)
    m = build_mission(lon, lat, ground, profile="px4-multicopter",
                      options=MissionOptions(vertical_datum="MSL", clearance_m=30.0))  # fmt: skip
    wps = [it for it in m.items if it.command == Command.NAV_WAYPOINT]
    path_x = lon
    for a, b in itertools.pairwise(wps):
        inside = (path_x > a.lon_deg) & (path_x < b.lon_deg)
        f = (path_x[inside] - a.lon_deg) / (b.lon_deg - a.lon_deg)
        flown = m.home_ground_m + a.alt_m + f * (b.alt_m - a.alt_m)
        assert np.all(flown >= ground[inside] + 30.0 - 0.02)


def test_never_zero_nan_or_out_of_range() -> None:
    t = np.linspace(-1, 1, 101)
    m = build_mission(0.001 * t, 0.001 * t, np.full(101, 5.0), profile="px4-rover",
                      options=MissionOptions(vertical_datum="MSL", tolerance_m=0.01))  # fmt: skip
    positional = [it for it in m.items if it.is_positional]
    assert len(positional) == 2  # the straight line through (0, 0)
    for it in positional:
        assert round(it.lat_deg * 1e7) != 0
        assert round(it.lon_deg * 1e7) != 0
        assert math.isfinite(it.alt_m)
    assert quantise_deg(0.0, limit_deg=90) == 1e-7
    assert quantise_deg(-4e-8, limit_deg=90) == 1e-7
    assert quantise_deg(200.0, limit_deg=180) == 180.0


@given(st.floats(-1000.0, 9000.0))
def test_ardupilot_altitude_survives_the_centimetre_store(alt_m: float) -> None:
    f32 = np.float32
    z = ardupilot_alt_m(alt_m)
    stored = float(f32(f32(int(f32(f32(z) * f32(100.0)))) * f32(0.01)))
    assert stored == z
    assert abs(z - alt_m) <= 0.1  # float32 spacing at 9 km is 1 mm; fixed points are sparse


def _brute_force_lowest(s: np.ndarray, f: np.ndarray, climb_deg: float, descent_deg: float):
    """p_i = max_j (f_j - w_ij): the closure of the difference constraints, pair by pair."""
    c, d = math.tan(math.radians(climb_deg)), math.tan(math.radians(descent_deg))
    gap = s[None, :] - s[:, None]  # s_j - s_i
    weight = np.where(gap >= 0, c * gap, -d * gap)
    return (f[None, :] - weight).max(axis=1)


def test_lowest_profile_matches_the_pairwise_closure() -> None:
    rng = np.random.default_rng(7)
    for _ in range(20):
        s = np.sort(rng.uniform(0, 2000, 300))
        f = np.cumsum(rng.normal(0, 8, 300)) + 100
        climb, descent = rng.uniform(3, 40), rng.uniform(3, 40)
        p = lowest_profile_m(s, f, climb, descent)
        np.testing.assert_allclose(p, _brute_force_lowest(s, f, climb, descent), atol=1e-9)
        rise, run = np.diff(p), np.diff(s)
        assert np.all(p >= f - 1e-9)
        assert np.all(rise <= math.tan(math.radians(climb)) * run + 1e-9)
        assert np.all(-rise <= math.tan(math.radians(descent)) * run + 1e-9)


@pytest.mark.parametrize("profile", ["ardupilot-copter", "px4-fixedwing"])
def test_aircraft_fly_the_lowest_profile_their_climb_limits_allow(profile: str) -> None:
    # A straight 3 km track over a 300 m ridge whose flanks (about 30 deg) are steeper
    # than either aircraft may climb or descend.
    lon, lat, _ = straight(301)
    xy = to_local_m(lon, lat, lon[0], lat[0])

    def terrain(lo: np.ndarray, la: np.ndarray) -> np.ndarray:
        x = to_local_m(lo, la, lon[0], lat[0])[:, 0]
        return 500.0 + 300.0 * np.exp(-(((x - 800.0) / 250.0) ** 2))

    ground = terrain(lon, lat)
    options = MissionOptions(vertical_datum="EGM96 geoid", clearance_m=40.0)
    m = build_mission(lon, lat, ground, profile=profile, options=options,
                      terrain_height_m=terrain)  # fmt: skip
    vehicle = get_profile(profile)
    wps = [it for it in m.items if it.command == Command.NAV_WAYPOINT and it.frame != Frame.GLOBAL]
    home_ground = ground[0]
    x = to_local_m(np.array([w.lon_deg for w in wps]), np.array([w.lat_deg for w in wps]),
                   lon[0], lat[0])[:, 0]  # fmt: skip
    alt = np.array([w.alt_m for w in wps]) + home_ground  # relative frame -> datum
    slope = np.degrees(np.arctan2(np.diff(alt), np.diff(x)))
    assert slope.max() <= vehicle.max_climb_deg + 0.05  # + centimetre storage
    assert -slope.min() <= vehicle.max_descent_deg + 0.05
    # clearance along the legs, checked on the raw terrain every metre
    xs = np.linspace(x[0], x[-1], 3001)
    flown = np.interp(xs, x, alt)
    below = terrain(*from_local_m(np.column_stack([xs, np.zeros_like(xs)]), lon[0], lat[0]))
    assert np.min(flown - below) >= 40.0 - 0.05
    # lowest: no waypoint more than a metre above the exact lowest profile on a 0.25 m
    # grid (the builder samples legs every 10 m and joins its waypoints by straight legs)
    fine = np.linspace(0, xy[-1, 0], 6001)
    floor = terrain(*from_local_m(np.column_stack([fine, np.zeros_like(fine)]), lon[0],
                                  lat[0])) + 40.0  # fmt: skip
    best = _brute_force_lowest(fine, floor, vehicle.max_climb_deg, vehicle.max_descent_deg)
    assert np.all(alt <= np.interp(x, fine, best) + 1.0)
    # and the legs between them follow it within the tolerance (5 m): no early climbs
    assert np.max(np.interp(fine, x, alt) - best) <= 5.0 + 1.0
    assert m.steepest_climb_deg is not None and m.steepest_climb_deg <= vehicle.max_climb_deg + 0.01
    assert m.min_agl_m is not None and m.min_agl_m >= 40.0 - 0.01
    # the ridge forces a climb that starts well before the crest: not at the foot
    assert m.steepest_climb_deg > 0.9 * vehicle.max_climb_deg


def test_without_a_callback_every_path_point_is_cleared_on_an_uneven_path() -> None:
    # Unevenly spaced points over rough ground: the climb profile's inserted waypoints must
    # keep track of which path points each leg spans.
    rng = np.random.default_rng(3)
    t = np.sort(np.concatenate([[0.0, 1.0], rng.uniform(0, 1, 400)]))
    lon, lat = 8.0 + 0.03 * t, np.full_like(t, 47.0)
    ground = 500.0 + np.cumsum(rng.normal(0, 6, t.size))
    options = MissionOptions(vertical_datum="EGM96 geoid", clearance_m=40.0)
    m = build_mission(lon, lat, ground, profile="ardupilot-copter", options=options)
    wps = [it for it in m.items if it.command == Command.NAV_WAYPOINT and it.frame != Frame.GLOBAL]
    x = np.array([w.lon_deg for w in wps])
    flown = np.interp(lon, x, [w.alt_m + m.home_ground_m for w in wps])
    agl = flown - ground
    assert agl.min() >= 40.0 - 0.02
    assert m.min_agl_m is not None and abs(m.min_agl_m - agl.min()) < 0.05
    # without a callback, waypoints (kept or inserted) are path points, at their own place
    assert {round(v, 7) for v in x} <= {round(v, 7) for v in lon}
    assert m.clearance_waypoints_added > 0  # rough ground needs some


def _speed_items(mission) -> list[tuple[int, float]]:
    """(index among the NAV_WAYPOINTs passed, speed) of each DO_CHANGE_SPEED."""
    out, passed = [], 0
    for it in mission.items:
        if it.command == Command.NAV_WAYPOINT:
            passed += 1
        elif it.command == Command.DO_CHANGE_SPEED:
            out.append((passed, it.speed_m_s))
    return out


@pytest.mark.parametrize("profile", ["ardupilot-rover", "px4-rover"])
def test_a_rover_changes_speed_where_its_model_does(profile: str) -> None:
    # an L-shaped route: 300 m east at 2 m/s, then 300 m north at 0.8 m/s (a climb)
    east = np.column_stack([np.linspace(0, 300, 31), np.zeros(31)])
    north = np.column_stack([np.full(30, 300.0), np.linspace(10, 300, 30)])
    xy = np.vstack([east, north])
    lon, lat = from_local_m(xy, 8.0, 47.0)
    ground = np.full(len(xy), 400.0)
    speeds = np.where(np.arange(len(xy) - 1) < 30, 2.0, 0.8)
    m = build_mission(lon, lat, ground, profile=profile, options=MSL, segment_speed_m_s=speeds)
    home = 1 if get_profile(profile).home_item else 0
    # three waypoints (start, corner, end): 2 m/s from the start, 0.8 m/s from the corner
    assert m.waypoint_count == 3
    assert _speed_items(m) == [(home, 2.0), (home + 2, pytest.approx(0.8))]
    assert m.speed_changes == 1
    # a fixed speed in the options wins; a change under SPEED_STEP is not written
    fixed = build_mission(lon, lat, ground, profile=profile, options=replace(MSL, speed_m_s=1.5),
                          segment_speed_m_s=speeds)  # fmt: skip
    assert _speed_items(fixed) == [(home, 1.5)]
    small = np.where(np.arange(len(xy) - 1) < 30, 2.0, 1.7)
    steady = build_mission(lon, lat, ground, profile=profile, options=MSL,
                           segment_speed_m_s=small)  # fmt: skip
    assert _speed_items(steady) == [(home, 2.0)]
    # the leg speed is the length over the time: 1 m/s then 3 m/s on one leg is 1.5 m/s
    mixed = np.where(np.arange(len(xy) - 1) < 15, 1.0, 3.0)[:30]
    straight_line = build_mission(lon[:31], lat[:31], ground[:31], profile=profile, options=MSL,
                                  segment_speed_m_s=mixed)  # fmt: skip
    assert _speed_items(straight_line) == [(home, pytest.approx(1.5))]
    with pytest.raises(InvalidWaypointError, match="segment_speed_m_s"):
        build_mission(lon, lat, ground, profile=profile, options=MSL, segment_speed_m_s=speeds[1:])


def test_aircraft_ignore_a_ground_speed_model() -> None:
    lon, lat, ground = straight()
    speeds = np.full(len(lon) - 1, 0.5)
    m = build_mission(lon, lat, ground, profile="ardupilot-copter", options=MSL,
                      segment_speed_m_s=speeds)  # fmt: skip
    assert [s for _, s in _speed_items(m)] == [get_profile("ardupilot-copter").cruise_speed_m_s]


def test_a_split_rover_route_keeps_its_speed_changes_within_each_part() -> None:
    lon, lat, ground = _wiggle(relief_m=0.0)
    # alternate 2 m/s and 1 m/s every 200 segments: a change every ~800 m
    speeds = np.where((np.arange(len(lon) - 1) // 200) % 2 == 0, 2.0, 1.0)
    options = MissionOptions(vertical_datum="EGM96 geoid", tolerance_m=1.0, capacity_items=40,
                             max_tolerance_m=1.0)  # fmt: skip
    parts = build_missions(lon, lat, ground, profile="ardupilot-rover", options=options,
                           segment_speed_m_s=speeds)  # fmt: skip
    assert len(parts) >= 2
    assert all(len(p.items) <= 40 for p in parts)
    assert sum(p.speed_changes for p in parts) >= 3
    for part in parts:  # each part commands its own first leg's speed before it drives
        assert _speed_items(part)[0][1] in (1.0, 2.0)


def test_the_cross_track_bound_by_position_finds_the_true_nearest_leg() -> None:
    """With the waypoints' path positions only a few points are measured against every leg.

    The answer must still be the brute-force one, each point against its nearest leg of
    all, also where a route doubles back and a point lies nearer another leg than its
    own (then its own leg's distance, the pruning's bound, is too large).
    """
    rng = np.random.default_rng(8)
    doubled_back = 0
    for trial in range(300):
        path = np.cumsum(rng.normal(0.0, 10.0, (int(rng.integers(3, 800)), 2)), axis=0)
        if trial % 2:
            half = len(path) // 2
            path[half:] = path[half:][::-1] + rng.normal(0.0, 3.0, (len(path) - half, 2))
        kept = douglas_peucker(path, float(rng.choice([1.0, 5.0, 20.0])))
        legs = path[kept]
        brute = max_cross_track_m(path, legs)
        pruned = max_cross_track_m(path, legs, kept.astype(np.float64))
        assert pruned == pytest.approx(brute, rel=1e-12, abs=1e-9), trial
        own = np.searchsorted(kept, np.arange(len(path)), side="right") - 1
        own = np.clip(own, 0, len(kept) - 2)
        a, ab = legs[own], legs[own + 1] - legs[own]
        length2 = np.maximum(np.sum(ab * ab, axis=1), 1e-300)
        t = np.clip(np.sum((path - a) * ab, axis=1) / length2, 0, 1)
        by_own = float(np.max(np.hypot(*(path - a - t[:, None] * ab).T)))
        doubled_back += by_own > brute + 1e-6
    assert doubled_back > 10  # the bound alone would have been wrong on these
    # The farthest point far down the bound order: with the first two waypoints both at
    # index 0, the 150 points on the first leg are bound by the second (up to 150 m off)
    # though they lie on theirs; the 50 beside the second leg are 5 m off it, behind
    # them in the order, so the answer needs more than the first chunks of points.
    legs = np.array([[0.0, 0.0], [150.0, 0.0], [150.0, 1000.0]])
    path = np.vstack(
        [np.column_stack([np.arange(150.0), np.zeros(150)]),
         np.column_stack([np.full(50, 155.0), np.linspace(10.0, 900.0, 50)])]
    )  # fmt: skip
    for leg_index in ([0.0, 0.0, 199.0], [0.0, 149.5, 199.0]):
        assert max_cross_track_m(path, legs, np.array(leg_index)) == pytest.approx(5.0)
    assert max_cross_track_m(path, legs, np.array([0.0, 199.0, 100.0])) == pytest.approx(5.0)
    assert max_cross_track_m(path, legs[:2], np.array([0.0, 199.0])) == pytest.approx(
        max_cross_track_m(path, legs[:2])
    )
