"""Typed planner failures, each with a stable ``code`` shown to CLI and API clients.

The codes are part of the public interface: clients switch on them, so a code never
changes meaning once released. Messages are one line, for humans.
"""

from __future__ import annotations

from typing import ClassVar, Literal


class PlannerError(Exception):
    """Base of all planner failures; ``code`` is stable and shown to clients."""

    code: ClassVar[str] = "planner_error"

    @property
    def hint(self) -> dict[str, float] | None:
        """What a client may try next, as data beside the message (None: nothing)."""
        return None


class InvalidInputError(PlannerError, ValueError):
    """Bad request data (arrays of the wrong shape, parameters out of range, ...)."""

    code = "invalid_input"


class InvalidTerrainError(InvalidInputError):
    """Terrain data that cannot be used (base of the terrain-input errors below)."""

    code = "invalid_terrain"


class UnknownFormatError(InvalidTerrainError):
    """The bytes are not a raster or mesh format that ridgevalley reads."""

    code = "unknown_format"


class CorruptFileError(InvalidTerrainError):
    """The file claims a known format but its content is broken or cut short."""

    code = "corrupt_file"


class MissingCRSError(InvalidTerrainError):
    """The source has no coordinate reference system and the caller gave none."""

    code = "missing_crs"


class CRSMismatchError(InvalidTerrainError):
    """Coordinates that cannot be expressed in the stated CRS (e.g. metres read as degrees)."""

    code = "crs_mismatch"


class NoDataError(InvalidTerrainError):
    """Every cell (or all but a handful) is no-data: there is no terrain to plan on."""

    code = "all_nodata"


class NonFiniteError(InvalidTerrainError):
    """Elevations contain NaN or infinity that the source did not declare as no-data."""

    code = "non_finite"


class TerrainTooLargeError(InvalidTerrainError):
    """The raster has more cells than the configured limit (checked before reading pixels)."""

    code = "terrain_too_large"

    def __init__(self, cells: int, max_cells: int, *, advice: str = "", mesh: bool = False) -> None:
        what = "mesh has {:,} vertices" if mesh else "raster has {:,} cells"
        message = f"{what.format(cells)}, more than the limit of {max_cells:,}"
        super().__init__(f"{message}; {advice}" if advice else message)
        self.cells = cells
        self.max_cells = max_cells
        self.advice = advice
        self.mesh = mesh


class PointOffTerrainError(InvalidInputError):
    """Start, goal or an observer outside the tile or in a no-data hole."""

    code = "point_off_terrain"

    def __init__(
        self, which: str, x_m: float | None = None, y_m: float | None = None, *, where: str = ""
    ) -> None:
        where = where or "outside the terrain (or in a no-data hole)"
        at = "" if x_m is None or y_m is None else f" ({x_m:.1f} m, {y_m:.1f} m)"
        super().__init__(f"{which}{at} lies {where}")
        self.which = which


class PointInNoGoError(PointOffTerrainError):
    """Start or goal inside a no-go area."""

    code = "point_in_no_go"

    def __init__(self, which: Literal["start", "goal"], x_m: float, y_m: float) -> None:
        super().__init__(which, x_m, y_m, where="in a no-go area")


class NoPathError(PlannerError):
    """The goal cannot be reached, e.g. walled in by the slope limit or no-go areas.

    Attributes
    ----------
    connecting_slope_deg : float or None
        The slope limit at which the global planner would connect start and goal
        (degrees, rounded up to 0.1), when the slope limit is what walls them in; None
        when it is not known or no limit would.
    """

    code = "no_path"

    def __init__(self, message: str, *, connecting_slope_deg: float | None = None) -> None:
        super().__init__(message)
        self.connecting_slope_deg = connecting_slope_deg

    @property
    def hint(self) -> dict[str, float] | None:
        """``{"connecting_slope_deg": ...}`` when a slope limit would connect the points."""
        slope = self.connecting_slope_deg
        return None if slope is None else {"connecting_slope_deg": slope}

    def __reduce__(self) -> tuple[object, ...]:
        # keyword-only state survives pickling (worker processes send errors back)
        return (_no_path, (str(self), self.connecting_slope_deg))


def _no_path(message: str, connecting_slope_deg: float | None) -> NoPathError:
    return NoPathError(message, connecting_slope_deg=connecting_slope_deg)


class PlanningTimeout(PlannerError):
    """``should_stop()`` returned True; the message names the stage that was running."""

    code = "timeout"
