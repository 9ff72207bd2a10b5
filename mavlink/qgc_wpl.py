"""QGC WPL 110 plain-text missions: write to / read from a caller-given text stream.

Format (mavlink.io, "File Formats > Mission Plain-Text File Format"): the header line
``QGC WPL 110``, then one tab-separated line per item in the column order

``INDEX  CURRENT_WP  COORD_FRAME  COMMAND  PARAM1  PARAM2  PARAM3  PARAM4
PARAM5/X/LATITUDE  PARAM6/Y/LONGITUDE  PARAM7/Z/ALTITUDE  AUTOCONTINUE``.

The lines are the items exactly as uploaded: for ArduPilot line 0 is the home item, as
Mission Planner and QGroundControl write it; PX4 missions have no home line. Numbers are
written as the shortest decimal that reads back to the same float64 (integral values
without a decimal point, NaN as ``nan``, as QGroundControl's own writer does), so a write
then read returns identical items.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TextIO

from mavlink.errors import InvalidWaypointError, MissionFileError
from mavlink.messages import known_enum
from mavlink.mission import Command, Frame, MissionItem

HEADER = "QGC WPL 110"
_COLUMNS = 12


def format_number(value: float) -> str:
    """Return the shortest text that reads back as `value` (``nan`` for NaN, ints bare)."""
    if math.isnan(value):
        return "nan"
    if value.is_integer() and abs(value) < 1e15:
        return str(int(value))
    return repr(value)


def write_qgc_wpl(fp: TextIO, items: Sequence[MissionItem]) -> None:
    """Write `items` as QGC WPL 110 to `fp` (item 0 is marked current, as QGC does).

    Parameters
    ----------
    fp : TextIO
        Open text stream; this function never opens or closes files.
    items : sequence of MissionItem
        In upload order.
    """
    fp.write(HEADER + "\n")
    for seq, item in enumerate(items):
        columns = [
            str(seq),
            "1" if seq == 0 else "0",
            str(int(item.frame)),
            str(int(item.command)),
            *(format_number(v) for v in item.wire_params),
            "1" if item.autocontinue else "0",
        ]
        fp.write("\t".join(columns) + "\n")


def read_qgc_wpl(fp: TextIO) -> list[MissionItem]:
    """Read a QGC WPL 110 mission from `fp`.

    Blank lines are skipped. Columns may be separated by tabs or other whitespace (some
    tools write spaces).

    Returns
    -------
    list of MissionItem
        In file order, which must be seq 0, 1, 2, ...

    Raises
    ------
    MissionFileError
        Wrong header, a line without 12 columns, a non-number, or out-of-order indices.
    """
    header = fp.readline().strip()
    if header != HEADER:
        raise MissionFileError(f"not a QGC WPL 110 file (first line {header[:40]!r})")
    items: list[MissionItem] = []
    for line_no, line in enumerate(fp, start=2):
        if not line.strip():
            continue
        columns = line.split()
        if len(columns) != _COLUMNS:
            raise MissionFileError(f"line {line_no}: {len(columns)} columns, expected {_COLUMNS}")
        try:
            seq, _current, frame, command = (int(c) for c in columns[:4])
            p1, p2, p3, p4, x, y, z = (float(c) for c in columns[4:11])
            autocontinue = int(columns[11])
        except ValueError as exc:
            raise MissionFileError(f"line {line_no}: {exc}") from None
        if seq != len(items):
            raise MissionFileError(f"line {line_no}: index {seq}, expected {len(items)}")
        try:
            items.append(
                MissionItem(
                    command=known_enum(Command, command),
                    frame=known_enum(Frame, frame),
                    lat_deg=x,
                    lon_deg=y,
                    alt_m=z,
                    param1=p1,
                    param2=p2,
                    param3=p3,
                    param4=p4,
                    autocontinue=bool(autocontinue),
                )
            )
        except InvalidWaypointError as exc:
            raise MissionFileError(f"line {line_no}: {exc}") from None
    return items
