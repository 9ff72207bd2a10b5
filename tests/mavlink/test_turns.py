"""mavlink.turns and the fixed-wing missions built with it: every turn flyable at its radius."""

from __future__ import annotations

import itertools
import math
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from mavlink.geometry import from_local_m, to_local_m
from mavlink.mission import PROFILES, Command, Mission, MissionOptions, build_mission
from mavlink.turns import (
    TurnRadiusError,
    deflections_rad,
    fillet_corners,
    largest_turn_radius_m,
    turn_radius_m,
)

ROOT = Path(__file__).resolve().parents[2]
BIG_TUJUNGA = "srtm_bigtujunga30m_utm11.tif"


def test_turn_radius_of_a_level_coordinated_turn() -> None:
    # v^2 / (g tan(bank)): 15 m/s at 45 degrees is 22.94 m; at 50 degrees 19.25 m
    assert turn_radius_m(15.0, 45.0) == pytest.approx(225 / 9.80665, rel=1e-12)
    assert PROFILES["ardupilot-plane"].turn_radius_m == pytest.approx(22.94, abs=0.01)
    assert PROFILES["px4-fixedwing"].turn_radius_m == pytest.approx(19.25, abs=0.01)
    assert PROFILES["ardupilot-copter"].turn_radius_m == 0.0


def test_deflections_are_signed_left_positive() -> None:
    xy = np.array([[0.0, 0.0], [100.0, 0.0], [100.0, 100.0], [200.0, 100.0]])
    assert np.degrees(deflections_rad(xy)) == pytest.approx([0.0, 90.0, -90.0, 0.0])


def test_largest_radius_of_a_zigzag_and_points_on_a_leg() -> None:
    # legs of 200 m deflected by 60 degrees at both ends: R = L / (2 tan 30)
    xy = np.array([[0.0, 0.0], [200.0, 0.0], [300.0, 173.205], [500.0, 173.205]])
    assert largest_turn_radius_m(xy) == pytest.approx(
        200 / (2 * math.tan(math.radians(30))), rel=1e-4
    )
    # a point on a leg (added for clearance) does not shorten the turn's room
    on_leg = np.insert(xy, 2, [[201.0, 1.732]], axis=0)
    assert largest_turn_radius_m(on_leg) == pytest.approx(largest_turn_radius_m(xy), rel=1e-4)
    assert largest_turn_radius_m(xy[[0, 1]]) == math.inf
    # a reversal is no point on a leg, and a finely sampled arc keeps its curve
    reversal = np.array([[0.0, 0], [100, 0], [50, 0], [50, 100]])
    assert largest_turn_radius_m(reversal) == pytest.approx(0.0, abs=1e-6)
    angles = np.linspace(0.0, math.pi / 2, 200)
    arc = 23.0 * np.column_stack([np.sin(angles), 1 - np.cos(angles)])
    route = np.vstack([[[-500.0, 0.0]], arc, [[23.0, 500.0]]])
    assert largest_turn_radius_m(route) == pytest.approx(23.0, rel=0.02)


@pytest.mark.parametrize("turn_deg", [30.0, 90.0, 135.0, 170.0])
@pytest.mark.parametrize("left", [True, False])
def test_a_fillet_is_flyable_at_its_radius_and_hugs_its_arc(turn_deg: float, left: bool) -> None:
    radius, tolerance = 40.0, 2.0
    a = math.radians(turn_deg) * (1 if left else -1)
    corner = np.array([600.0, 0.0])
    xy = np.array([[0.0, 0.0], corner, corner + 600.0 * np.array([math.cos(a), math.sin(a)])])
    new, source, kept = fillet_corners(xy, radius, tolerance)
    filleted = len(new) > 3  # else the corner cuts in by less than the tolerance
    assert kept.tolist() == [True] + [not filleted] * (len(new) - 2) + [True]
    assert largest_turn_radius_m(new) >= radius * (1 - 1e-9)
    assert np.all(np.diff(source) > 0) and source[0] == 0 and source[-1] == 2
    # the arc's centre: R from both legs, on the inside of the turn
    side = 1.0 if left else -1.0
    t = radius * math.tan(abs(a) / 2)
    centre = corner - np.array([t, 0.0]) + side * np.array([0.0, radius])
    fillet = new[1:-1]
    gap = np.hypot(*(fillet - centre).T) - radius
    assert np.all(gap >= -1e-9) and np.all(gap <= tolerance + 1e-9)  # outside the arc, close
    # every segment of the fillet is tangent to the arc (its line is R from the centre)
    for p, q in itertools.pairwise(fillet):
        d = q - p
        dist = abs(d[0] * (centre - p)[1] - d[1] * (centre - p)[0]) / math.hypot(*d)
        assert dist == pytest.approx(radius, rel=1e-9)
    # its ends lie on the two legs
    assert fillet[0][1] == pytest.approx(0.0, abs=1e-9)
    out = np.array([math.cos(a), math.sin(a)])
    end = fillet[-1] - corner
    assert end[0] * out[1] - end[1] * out[0] == pytest.approx(0.0, abs=1e-6)


def test_a_middle_fillet_vertex_is_never_taken_for_the_corner() -> None:
    """90 degrees between equal legs at 2 m tolerance: three vertices, the middle one at
    a whole-number source index; the mission must not write the sharp corner there."""
    xy = np.array([[0.0, 0.0], [600.0, 0.0], [600.0, 600.0]])
    new, source, kept = fillet_corners(xy, 40.0, 2.0)
    assert len(new) % 2 == 1 and 1.0 in source.tolist()
    assert not kept[1:-1].any()
    dense = np.vstack([np.linspace(xy[0], xy[1], 200)[:-1], np.linspace(xy[1], xy[2], 200)])
    lon, lat = from_local_m(dense, 8.0, 47.0)
    options = MissionOptions(vertical_datum="EGM96 geoid", tolerance_m=2.0, turn_radius_m=40.0)
    mission = build_mission(lon, lat, np.full(len(lon), 600.0), profile="ardupilot-plane",
                            options=options)  # fmt: skip
    written = [(i.lon_deg, i.lat_deg) for i in mission.items if i.command == Command.NAV_WAYPOINT]
    w = to_local_m(np.array(written)[:, 0], np.array(written)[:, 1], 8.0, 47.0)
    assert np.min(np.hypot(*(w - xy[1]).T)) > 10.0  # nowhere near the sharp corner
    assert largest_turn_radius_m(w[1:]) >= 40.0 - 0.05


def test_plane_missions_without_terrain_heights_keep_their_turns() -> None:
    """Clearance points taken from the dense path go on the leg for a fixed wing."""
    rng = np.random.default_rng(7)
    t = np.linspace(0.0, 1.0, 600)
    x, y = 3000.0 * t, 400.0 * np.sin(3 * t) + rng.normal(0.0, 1.0, t.size)
    lon, lat = from_local_m(np.column_stack([x, y]), 8.0, 47.0)
    ground = 500.0 + 150.0 * np.sin(9 * t) ** 2  # hills the legs must clear
    mission = build_mission(lon, lat, ground, profile="ardupilot-plane",
                            options=MissionOptions(vertical_datum="EGM96 geoid"))  # fmt: skip
    assert mission.clearance_waypoints_added > 0
    assert mission.tightest_turn_radius_m is not None
    assert mission.tightest_turn_radius_m >= PROFILES["ardupilot-plane"].turn_radius_m


def test_gentle_corners_stay_and_too_short_legs_are_refused() -> None:
    xy = np.array([[0.0, 0.0], [500.0, 0.0], [1000.0, 20.0]])  # 2.3 degrees: cuts 0.8 cm
    new, source, kept = fillet_corners(xy, 23.0, 5.0)
    assert np.array_equal(new, xy) and np.array_equal(source, [0.0, 1.0, 2.0]) and kept.all()
    zigzag = np.array([[0.0, 0.0], [100.0, 0.0], [100.0, 30.0], [200.0, 30.0]])
    with pytest.raises(TurnRadiusError, match="30 m long") as info:
        fillet_corners(zigzag, 23.0, 5.0)
    assert info.value.code == "turn_too_sharp"


def _corner_path(n: int = 401) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A dense 1.2 km path east then north (a right angle), 600 m ground, near 47 N 8 E."""
    t = np.linspace(0.0, 1.2, n)
    x = np.where(t < 0.6, t, 0.6) * 1000.0
    y = np.where(t < 0.6, 0.0, t - 0.6) * 1000.0
    lon, lat = from_local_m(np.column_stack([x, y]), 8.0, 47.0)
    return lon, lat, np.full(n, 600.0)


@pytest.mark.parametrize("profile", ["ardupilot-plane", "px4-fixedwing"])
def test_a_planes_mission_turns_within_its_radius(profile: str) -> None:
    lon, lat, ground = _corner_path()
    mission = build_mission(
        lon, lat, ground, profile=profile, options=MissionOptions(vertical_datum="EGM96 geoid")
    )
    radius = PROFILES[profile].turn_radius_m
    waypoints = [i for i in mission.items if i.command == Command.NAV_WAYPOINT][
        1 if PROFILES[profile].home_item else 0 :
    ]
    xy = to_local_m(
        np.array([w.lon_deg for w in waypoints]), np.array([w.lat_deg for w in waypoints]),
        8.0, 47.0,
    )  # fmt: skip
    assert mission.turns_filleted == 1 and mission.turn_radius_m == pytest.approx(radius)
    # what was written (degE7 positions) is flyable at the radius, to the centimetre
    assert largest_turn_radius_m(xy) >= radius - 0.05
    assert mission.tightest_turn_radius_m is not None
    assert mission.tightest_turn_radius_m >= radius * (1 - 1e-9)
    # the autopilot's acceptance radius is no wider than the turn
    assert all(0 < w.param2 <= radius for w in waypoints)


def test_copters_keep_their_corners_and_planes_simplify_more_for_wide_turns() -> None:
    lon, lat, ground = _corner_path()
    copter = build_mission(
        lon, lat, ground, profile="ardupilot-copter",
        options=MissionOptions(vertical_datum="EGM96 geoid"),
    )  # fmt: skip
    assert copter.turns_filleted == 0 and copter.turn_radius_m is None
    # a staircase of 80 m steps: too tight for 60 m turns at 5 m tolerance
    steps = np.repeat(np.arange(12) * 80.0, 2)
    xy = np.column_stack([steps[1:], steps[:-1]])
    legs = [np.linspace(a, b, 20, endpoint=False) for a, b in itertools.pairwise(xy)]
    dense = np.concatenate([*legs, xy[-1:]])
    s_lon, s_lat = from_local_m(dense, 8.0, 47.0)
    flat = np.full(len(dense), 600.0)
    tight = MissionOptions(vertical_datum="EGM96 geoid", turn_radius_m=60.0, max_tolerance_m=10.0)
    with pytest.raises(TurnRadiusError, match="max_tolerance_m"):
        build_mission(s_lon, s_lat, flat, profile="ardupilot-plane", options=tight)
    wider = build_mission(
        s_lon, s_lat, flat, profile="ardupilot-plane",
        options=MissionOptions(
            vertical_datum="EGM96 geoid", turn_radius_m=60.0, max_tolerance_m=80.0
        ),
    )  # fmt: skip
    assert any("every turn fits" in note for note in wider.notes)
    assert wider.tightest_turn_radius_m is not None and wider.tightest_turn_radius_m >= 60.0


def test_a_plane_route_on_real_terrain_is_flyable_as_written(
    shared_dem: Callable[[str], Path], tmp_path: Path
) -> None:
    """Big Tujunga (SRTM 30 m): a 300 m turn radius; pymavlink reads back flyable turns."""
    from pymavlink import mavwp

    out = tmp_path / "out"
    subprocess.run(
        [sys.executable, "-m", "service.cli", "plan", str(shared_dem(BIG_TUJUNGA)),
         "--start", "-118.2,34.3", "--goal", "-118.15,34.32", "--vertical-datum", "EGM96 geoid",
         "--vehicle", "ardupilot-plane", "--turn-radius-m", "300", "-o", str(out), "-q"],
        cwd=ROOT, check=True, capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    loader = mavwp.MAVWPLoader()
    loader.load(str(out / "mission.waypoints"))
    points = [loader.wp(i) for i in range(1, loader.count()) if loader.wp(i).command == 16]
    lon = np.array([p.y for p in points], dtype=np.float64)
    lat = np.array([p.x for p in points], dtype=np.float64)
    xy = to_local_m(lon, lat, float(lon[0]), float(lat[0]))
    assert len(points) > 10
    assert largest_turn_radius_m(xy) >= 300.0 - 0.5


def test_the_turn_where_two_parts_of_a_split_route_meet_is_checked() -> None:
    from mavlink.mission import _check_junction_turns

    options = MissionOptions(vertical_datum="EGM96 geoid")

    def part(xy: list[tuple[float, float]]) -> Mission:
        corners = np.array(xy, dtype=np.float64)
        steps = [np.linspace(a, b, 20, endpoint=False) for a, b in itertools.pairwise(corners)]
        lon, lat = from_local_m(np.vstack([*steps, corners[-1:]]), 8.0, 47.0)
        return build_mission(lon, lat, np.full(len(lon), 300.0), profile="ardupilot-plane",
                             options=options)  # fmt: skip

    home = (8.0, 47.0, 300.0)
    east = part([(0.0, 0.0), (500.0, 0.0)])  # arrives at (500, 0) heading east
    # leaves north for 30 m, then east: two right angles 30 m apart need a radius of at
    # most 15 m, and the plane turns at 22.9 m; each part alone is flyable
    short = part([(500.0, 0.0), (500.0, 30.0), (1000.0, 30.0)])
    with pytest.raises(TurnRadiusError, match="one mission part onto the next"):
        _check_junction_turns([east, short], home)
    # 300 m north first: the same corners fit
    _check_junction_turns([east, part([(500.0, 0.0), (500.0, 300.0), (1000.0, 300.0)])], home)
