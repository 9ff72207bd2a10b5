"""Local frame <-> WGS84: exact round trips, distances that match the ellipsoid."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pyproj import Geod

from planner.errors import CRSMismatchError, InvalidInputError
from planner.geo import LocalFrame, check_coordinates_fit, parse_crs

GEOD = Geod(ellps="WGS84")


@settings(max_examples=60, deadline=None)
@given(
    lon0=st.floats(-179.0, 179.0),
    lat0=st.floats(-84.0, 84.0),
    dx=st.floats(-60_000.0, 60_000.0),
    dy=st.floats(-60_000.0, 60_000.0),
)
def test_round_trip_is_below_a_centimetre_anywhere_on_a_tile(lon0, lat0, dx, dy):
    frame = LocalFrame(lon0_deg=lon0, lat0_deg=lat0)
    lon, lat = frame.to_lonlat([dx], [dy])
    x, y = frame.from_lonlat(lon, lat)
    assert abs(x[0] - dx) < 0.01
    assert abs(y[0] - dy) < 0.01


def test_lonlat_round_trip_in_degrees():
    frame = LocalFrame(lon0_deg=-84.25, lat0_deg=36.59)
    lon = np.array([-84.41, -84.25, -84.07, -84.3])
    lat = np.array([36.44, 36.59, 36.74, 36.6])
    back_lon, back_lat = frame.to_lonlat(*frame.from_lonlat(lon, lat))
    # 1e-9 degrees is 0.1 mm
    np.testing.assert_allclose(back_lon, lon, atol=1e-9, rtol=0)
    np.testing.assert_allclose(back_lat, lat, atol=1e-9, rtol=0)


def test_local_distances_match_the_ellipsoid():
    """Scale 1 at the centre: 20 km away the error stays below 1e-5 (0.2 m)."""
    frame = LocalFrame(lon0_deg=10.5, lat0_deg=0.5)
    lon, lat = frame.to_lonlat([0.0, 20_000.0, 0.0], [0.0, 0.0, -20_000.0])
    _, _, east_m = GEOD.inv(lon[0], lat[0], lon[1], lat[1])
    _, _, south_m = GEOD.inv(lon[0], lat[0], lon[2], lat[2])
    assert east_m == pytest.approx(20_000.0, rel=1e-5)
    assert south_m == pytest.approx(20_000.0, rel=1e-5)


def test_axes_point_east_and_north():
    frame = LocalFrame(lon0_deg=-105.5, lat0_deg=40.15)
    x, y = frame.from_lonlat([-105.49, -105.5], [40.15, 40.16])
    assert x[0] > 800 and abs(y[0]) < 1
    assert y[1] > 1000 and abs(x[1]) < 1e-6


def test_frame_survives_pickling():
    import pickle

    frame = LocalFrame(lon0_deg=1.0, lat0_deg=2.0)
    frame.to_lonlat([0.0], [0.0])  # build the cached transformers
    copy = pickle.loads(pickle.dumps(frame))
    assert copy == frame
    np.testing.assert_allclose(copy.from_lonlat([1.1], [2.1]), frame.from_lonlat([1.1], [2.1]))


def test_frames_convert_exactly_as_transformers_made_from_the_two_crss() -> None:
    # The frame's transformers are rebuilt from PROJ's own pipeline (cheap in every new
    # thread); they must give the very coordinates of pyproj's CRS-to-CRS transformers,
    # in this thread and in another, and one frame's pair is shared by equal frames.
    import threading

    from pyproj import Transformer

    from planner.geo import WGS84

    frame = LocalFrame(lon0_deg=-84.21, lat0_deg=36.37)
    rng = np.random.default_rng(3)
    lon, lat = rng.uniform(-84.6, -83.8, 5000), rng.uniform(36.0, 36.7, 5000)
    x, y = Transformer.from_crs(WGS84, frame.crs, always_xy=True).transform(lon, lat)
    back = Transformer.from_crs(frame.crs, WGS84, always_xy=True).transform(x, y)
    got: dict[str, tuple[np.ndarray, ...]] = {}

    def convert(key: str) -> None:
        fresh = LocalFrame(lon0_deg=-84.21, lat0_deg=36.37)  # equal frame, shared pair
        got[key] = (*fresh.from_lonlat(lon, lat), *fresh.to_lonlat(x, y))

    convert("here")
    other = threading.Thread(target=convert, args=("other thread",))
    other.start()
    other.join()
    for key, (gx, gy, glon, glat) in got.items():
        for mine, theirs in ((gx, x), (gy, y), (glon, back[0]), (glat, back[1])):
            np.testing.assert_array_equal(mine, theirs, err_msg=key)
    assert LocalFrame(lon0_deg=-84.21, lat0_deg=36.37)._from_geo is frame._from_geo


def test_frame_rejects_non_coordinates():
    with pytest.raises(InvalidInputError):
        LocalFrame(lon0_deg=413630.0, lat0_deg=379766.0)


def test_metres_are_not_degrees():
    wgs84 = parse_crs("EPSG:4326")
    with pytest.raises(CRSMismatchError, match="cannot be longitudes"):
        check_coordinates_fit(wgs84, np.array([413630.0]), np.array([379766.0]), "mesh")
    check_coordinates_fit(wgs84, np.array([-84.3]), np.array([36.6]), "mesh")


def test_projected_coordinates_far_from_their_zone_are_refused():
    bng = parse_crs("EPSG:27700")  # British National Grid
    check_coordinates_fit(bng, np.array([413630.0]), np.array([379766.0]), "mesh")
    with pytest.raises(CRSMismatchError):
        # Degrees read as BNG metres would sit a few metres from the grid origin, but
        # far south-west of the UK: outside the CRS's area of use.
        check_coordinates_fit(bng, np.array([-84.3e5]), np.array([36.6e5]), "mesh")


def test_unknown_crs_is_a_clear_error():
    with pytest.raises(InvalidInputError, match="unknown coordinate reference system"):
        parse_crs("EPSG:99999999")


@pytest.mark.parametrize(
    "text",
    [
        "+proj=longlat +datum=WGS84 +nadgrids=/etc/passwd",
        "+proj=longlat +geoidgrids=egm96_15.gtx",
        "+init=epsg:4326",
        "https://example.com/crs.wkt",
        'BOUNDCRS[SOURCECRS[GEOGCRS["x",DATUM["d",ELLIPSOID["e",6378137,298.25]]]],'
        'ABRIDGEDTRANSFORMATION["t",PARAMETERFILE["Latitude and longitude difference file",'
        '"conus"]]]',
    ],
)
def test_crs_strings_that_read_files_or_urls_are_refused(text: str) -> None:
    with pytest.raises(InvalidInputError, match="refused"):
        parse_crs(text)
    assert parse_crs("EPSG:32611").to_epsg() == 32611  # ordinary ones still work


def test_proj_parameters_without_a_plus_are_refused_too() -> None:
    for text in (
        "proj=longlat ellps=clrk66 nadgrids=/tmp/secret.gsb type=crs",
        "+proj=longlat\t+ nadgrids=/tmp/secret.gsb",
    ):
        with pytest.raises(InvalidInputError, match="refused"):
            parse_crs(text)
    assert parse_crs("+proj=utm +zone=11 +datum=WGS84").to_epsg() == 32611
