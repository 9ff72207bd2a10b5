from __future__ import annotations

import io
import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from mavlink.errors import MissionFileError
from mavlink.mission import Command, Frame, MissionItem
from mavlink.qgc_wpl import format_number, read_qgc_wpl, write_qgc_wpl
from tests.mavlink.conftest import DATA, same_items


@pytest.mark.parametrize(
    ("name", "fixture"), [("px4_multicopter", "px4_items"), ("ardupilot_copter", "ardupilot_items")]
)
def test_writer_reproduces_golden_file(
    name: str, fixture: str, request: pytest.FixtureRequest
) -> None:
    items = request.getfixturevalue(fixture)
    out = io.StringIO()
    write_qgc_wpl(out, items)
    assert out.getvalue() == (DATA / f"{name}.waypoints").read_text(encoding="utf-8")


@pytest.mark.parametrize(
    ("name", "fixture"), [("px4_multicopter", "px4_items"), ("ardupilot_copter", "ardupilot_items")]
)
def test_reader_parses_golden_file(name: str, fixture: str, request: pytest.FixtureRequest) -> None:
    with (DATA / f"{name}.waypoints").open(encoding="utf-8") as fp:
        items = read_qgc_wpl(fp)
    assert same_items(items, request.getfixturevalue(fixture))


def test_reader_accepts_space_separated_columns() -> None:
    text = "QGC WPL 110\n0 1 3 16 0 0 0 0 47.5 8.25 30 1\n\n"
    (item,) = read_qgc_wpl(io.StringIO(text))
    assert (item.lat_deg, item.lon_deg, item.alt_m, item.frame) == (47.5, 8.25, 30.0, 3)


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("QGC WPL 100\n", "not a QGC WPL 110"),
        ("QGC WPL 110\n0\t1\t3\t16\t0\n", "5 columns"),
        ("QGC WPL 110\n1\t0\t3\t16\t0\t0\t0\t0\t47\t8\t30\t1\n", "index 1, expected 0"),
        ("QGC WPL 110\n0\t0\t3\t16\tx\t0\t0\t0\t47\t8\t30\t1\n", "line 2"),
        ("QGC WPL 110\n0\t0\t3\t16\t0\t0\t0\t0\t95\t8\t30\t1\n", "outside the valid range"),
    ],
)
def test_reader_rejects_broken_files(text: str, match: str) -> None:
    with pytest.raises(MissionFileError, match=match):
        read_qgc_wpl(io.StringIO(text))


def test_format_number_is_shortest_round_trip() -> None:
    assert format_number(0.0) == "0"
    assert format_number(-1.0) == "-1"
    assert format_number(40.5) == "40.5"
    assert format_number(math.nan) == "nan"
    assert float(format_number(0.1 + 0.2)) == 0.1 + 0.2


finite = st.floats(allow_nan=False, allow_infinity=False, width=64)


@given(
    lat=st.floats(-90, 90), lon=st.floats(-180, 180), alt=finite,
    params=st.lists(st.one_of(finite, st.just(math.nan)), min_size=4, max_size=4),
    frame=st.sampled_from(list(Frame)), command=st.sampled_from(list(Command)),
    autocontinue=st.booleans(),
)  # fmt: skip
def test_round_trip_is_exact(
    lat: float, lon: float, alt: float, params: list[float], frame: Frame, command: Command,
    autocontinue: bool,
) -> None:  # fmt: skip
    item = MissionItem(command=command, frame=frame, lat_deg=lat, lon_deg=lon, alt_m=alt,
                       param1=params[0], param2=params[1], param3=params[2], param4=params[3],
                       autocontinue=autocontinue)  # fmt: skip
    out = io.StringIO()
    write_qgc_wpl(out, [item, item])
    assert same_items(read_qgc_wpl(io.StringIO(out.getvalue())), [item, item])
