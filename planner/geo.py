"""The local metric frame of a tile and its exact link to WGS84 and to source CRSs.

Every terrain is carried in local ENU metres: x east, y north, z up. The horizontal
frame is a transverse Mercator projection of the WGS84 ellipsoid with scale 1 on its
central meridian, tangent at the tile centre ``(lon0_deg, lat0_deg)``, which is the
origin ``(0, 0)``. Within a tile (tens of kilometres) its scale error is below
``1 + (r / R)^2 / 2`` (3e-5 at 50 km from the centre: 3 cm per km), and the conversions
to and from longitude/latitude are exact to well below a millimetre (PROJ's
Poder/Engsager algorithm). ``z`` keeps the source's heights and datum.

>>> frame = LocalFrame(lon0_deg=-84.25, lat0_deg=36.59)
>>> x, y = frame.from_lonlat([-84.25, -84.24], [36.59, 36.59])
>>> [round(float(v), 3) for v in x]
[0.0, 894.873]
>>> lon, lat = frame.to_lonlat(x, y)
>>> round(float(lon[1]), 9), round(float(lat[1]), 9)
(-84.24, 36.59)
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from functools import cached_property, lru_cache
from typing import Any

import numpy as np
from pyproj import CRS, Transformer
from pyproj.exceptions import CRSError

from planner.errors import CRSMismatchError, InvalidInputError
from planner.types import FloatArray

WGS84 = CRS.from_epsg(4326)


_FILE_WORDS = (
    "nadgrids", "geoidgrids", "init=", "gridshift", "xy_grids", "z_grids", "grids=",
    "parameterfile", "proj4_grids",
)  # fmt: skip
"""Words of PROJ parameters that name files (PROJ takes them with or without a ``+``),
refused in the text given and in what PROJ parsed it into."""
_ADDRESS_WORDS = ("http://", "https://", "ftp://", "file:")
"""Addresses, refused in the text given (a parsed CRS's JSON names its schema's URL)."""
_UNSAFE_CRS_WORDS = _FILE_WORDS + _ADDRESS_WORDS


def parse_crs(value: Any) -> CRS:
    """Return a pyproj CRS from an authority code, WKT, PROJ string or EPSG integer.

    Definitions that make PROJ open files or the network (grid shift files, ``+init``
    files, URLs) are refused: a CRS string from a client must not read the server's
    disk or fetch from an address it names.

    Raises
    ------
    InvalidInputError
        If PROJ does not understand `value`, or it names files or URLs.
    """
    if isinstance(value, str):
        lowered = value.lower()
        named = [word for word in _UNSAFE_CRS_WORDS if word in lowered]
        if named or len(value) > 20_000:
            what = f"names {', '.join(named)}" if named else "is over 20,000 characters"
            raise InvalidInputError(
                f"coordinate reference system refused: it {what} (grid files, init files "
                "and URLs are not read)"
            )
    try:
        crs = CRS.from_user_input(value)
    except CRSError as exc:
        raise InvalidInputError(f"unknown coordinate reference system {value!r}") from exc
    if isinstance(value, str):  # what PROJ made of it: no grid or file may hide in there
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # to_proj4 warns that PROJ strings lose detail
            parsed = " ".join((crs.to_wkt() or "", crs.to_proj4() or "")).lower()
        named = [word for word in _FILE_WORDS if word in parsed]
        if named:
            raise InvalidInputError(
                f"coordinate reference system refused: it names {', '.join(named)} (grid "
                "files, init files and URLs are not read)"
            )
    return crs


def crs_label(crs: CRS) -> str:
    """Return ``"EPSG:nnnn"`` when the CRS has an EPSG code, else its shortest full text.

    Either form goes back through :func:`parse_crs` unchanged.
    """
    code = crs.to_epsg(min_confidence=90)
    if code is not None:
        return f"EPSG:{code}"
    text = crs.to_string()
    return text if text.startswith("+proj") else crs.to_wkt()


@dataclass(frozen=True)
class LocalFrame:
    """Local ENU metres about a tangent point; see the module docstring.

    Attributes
    ----------
    lon0_deg, lat0_deg : float
        WGS84 longitude and latitude of the origin, degrees.
    """

    lon0_deg: float
    lat0_deg: float

    def __post_init__(self) -> None:
        if not (-180.0 <= self.lon0_deg <= 180.0 and -90.0 < self.lat0_deg < 90.0):
            raise InvalidInputError(
                f"frame origin ({self.lon0_deg}, {self.lat0_deg}) is not a longitude/latitude"
            )

    @property
    def proj4(self) -> str:
        """PROJ string of the local frame (usable in QGIS to display local meshes)."""
        return (
            f"+proj=tmerc +lat_0={self.lat0_deg!r} +lon_0={self.lon0_deg!r} +k=1 "
            "+x_0=0 +y_0=0 +ellps=WGS84 +units=m +no_defs"
        )

    @cached_property
    def crs(self) -> CRS:
        """The local frame as a pyproj CRS."""
        return _frame_projection(self.proj4)[0]

    @cached_property
    def _to_geo(self) -> Transformer:
        return _frame_projection(self.proj4)[1]

    @cached_property
    def _from_geo(self) -> Transformer:
        return _frame_projection(self.proj4)[2]

    def __getstate__(self) -> dict[str, Any]:
        # Transformers are rebuilt on demand; only the two numbers define the frame.
        return {"lon0_deg": self.lon0_deg, "lat0_deg": self.lat0_deg}

    def __setstate__(self, state: dict[str, Any]) -> None:
        object.__setattr__(self, "lon0_deg", state["lon0_deg"])
        object.__setattr__(self, "lat0_deg", state["lat0_deg"])

    def to_lonlat(self, x_m: Any, y_m: Any) -> tuple[FloatArray, FloatArray]:
        """Convert local (x, y) metres to WGS84 (lon_deg, lat_deg).

        Parameters
        ----------
        x_m, y_m : array_like of shape (N,) or scalars
            Local east and north coordinates, metres.

        Returns
        -------
        lon_deg, lat_deg : ndarray of shape (N,), float64
        """
        x, y = np.atleast_1d(np.asarray(x_m, float)), np.atleast_1d(np.asarray(y_m, float))
        lon, lat = self._to_geo.transform(x, y)
        return np.asarray(lon, float), np.asarray(lat, float)

    def from_lonlat(self, lon_deg: Any, lat_deg: Any) -> tuple[FloatArray, FloatArray]:
        """Convert WGS84 (lon_deg, lat_deg) to local (x_m, y_m), arrays of shape (N,)."""
        lon = np.atleast_1d(np.asarray(lon_deg, float))
        lat = np.atleast_1d(np.asarray(lat_deg, float))
        x, y = self._from_geo.transform(lon, lat)
        return np.asarray(x, float), np.asarray(y, float)

    def from_crs(self, crs: CRS, x: Any, y: Any) -> tuple[FloatArray, FloatArray]:
        """Convert coordinates in `crs` (its axis units, x = easting/longitude) to local metres."""
        transformer = Transformer.from_crs(crs, self.crs, always_xy=True)
        xs, ys = transformer.transform(np.asarray(x, float), np.asarray(y, float))
        return np.asarray(xs, float), np.asarray(ys, float)

    def to_crs(self, crs: CRS, x_m: Any, y_m: Any) -> tuple[FloatArray, FloatArray]:
        """Convert local metres to coordinates in `crs` (x = easting/longitude)."""
        transformer = Transformer.from_crs(self.crs, crs, always_xy=True)
        xs, ys = transformer.transform(np.asarray(x_m, float), np.asarray(y_m, float))
        return np.asarray(xs, float), np.asarray(ys, float)


@lru_cache(maxsize=64)
def _frame_projection(proj4: str) -> tuple[CRS, Transformer, Transformer]:
    """Return a local frame's CRS and its transformers to and from WGS84, made once.

    Every request on a tile rebuilds its frame from the tile's metadata, and a
    transformer made from two CRSs costs ~17 ms (PROJ searches its database for the
    operation), more than the rest of a request's conversions. pyproj's transformers
    are thread-safe by making one per thread on first use, so each new thread of the API
    would pay that again: these are rebuilt from the operation PROJ chose (its pipeline
    definition), which costs 0.2 ms per thread and gives bit-identical coordinates.
    """
    crs = CRS.from_proj4(proj4)
    to_geo = Transformer.from_crs(crs, WGS84, always_xy=True)
    from_geo = Transformer.from_crs(WGS84, crs, always_xy=True)
    return (
        crs,
        Transformer.from_pipeline(to_geo.definition),
        Transformer.from_pipeline(from_geo.definition),
    )


def lonlat_of(crs: CRS, x: Any, y: Any) -> tuple[FloatArray, FloatArray]:
    """Convert coordinates in `crs` to WGS84 (lon_deg, lat_deg); inf where PROJ fails."""
    transformer = Transformer.from_crs(crs, WGS84, always_xy=True)
    lon, lat = transformer.transform(np.asarray(x, float), np.asarray(y, float), errcheck=False)
    return np.asarray(lon, float), np.asarray(lat, float)


def check_coordinates_fit(crs: CRS, x: FloatArray, y: FloatArray, what: str) -> None:
    """Raise CRSMismatchError if coordinates cannot lie in `crs`.

    Geographic CRSs need longitudes in [-180, 360] and latitudes in [-90, 90]. For a
    projected CRS the points must project back to the Earth and lie within a few
    degrees of the CRS's area of use (UTM data often spills a little over its zone).

    Parameters
    ----------
    crs : CRS
    x, y : ndarray of shape (N,), float64
        Sample coordinates (e.g. the bounding box corners) in the CRS's own axis units.
    what : str
        What the coordinates belong to, for the message.
    """
    xmin, xmax, ymin, ymax = float(np.min(x)), float(np.max(x)), float(np.min(y)), float(np.max(y))
    extent = f"x {xmin:.6g}..{xmax:.6g}, y {ymin:.6g}..{ymax:.6g}"
    if crs.is_geographic:
        if not (xmin >= -180.0 and xmax <= 360.0 and ymin >= -90.0 and ymax <= 90.0):
            raise CRSMismatchError(
                f"{what} coordinates ({extent}) cannot be longitudes/latitudes in "
                f"{crs_label(crs)}; they look like metres: state the right CRS"
            )
        return
    lon, lat = lonlat_of(crs, x, y)
    if not (np.isfinite(lon).all() and np.isfinite(lat).all()):
        raise CRSMismatchError(f"{what} coordinates ({extent}) fall outside {crs_label(crs)}")
    area = crs.area_of_use
    margin_deg = 10.0
    if area is not None and not (
        area.west - margin_deg <= lon.min()
        and lon.max() <= area.east + margin_deg
        and area.south - margin_deg <= lat.min()
        and lat.max() <= area.north + margin_deg
    ):
        raise CRSMismatchError(
            f"{what} coordinates ({extent}) lie at lon {lon.min():.2f}..{lon.max():.2f}, "
            f"lat {lat.min():.2f}..{lat.max():.2f}, far outside where {crs_label(crs)} "
            f"is used ({area.name}): state the right CRS"
        )
