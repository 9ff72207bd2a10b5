"""Array aliases and the frozen data types the planner passes between stages.

Shape letters, fixed project-wide:

- ``H, W``: raster rows and columns (row 0 at the north edge).
- ``V``: mesh vertices; ``F``: faces (triangles); ``E``: undirected edges.
- ``S``: source vertices of a distance query; ``P``: points of a path.

Frames: raster ``(row, col)``; local ENU ``(x, y, z)`` in metres (x east, y north, z up,
see :mod:`planner.geo` for where its origin lies); geodetic ``lon_deg, lat_deg`` on WGS84
plus ``alt_m`` whose vertical datum is always named.

Every array stored in one of these dataclasses is a private, read-only copy: callers may
keep and change their own arrays without affecting a terrain or mesh.
"""

from __future__ import annotations

from dataclasses import InitVar, dataclass, field
from functools import cached_property
from typing import TYPE_CHECKING, Any, TypeAlias

import numpy as np
from numpy.typing import DTypeLike, NDArray

from planner.errors import InvalidInputError

if TYPE_CHECKING:
    from scipy.sparse import csr_matrix

    from planner.geo import LocalFrame

FloatArray: TypeAlias = NDArray[np.float64]
IndexArray: TypeAlias = NDArray[np.int64]
BoolArray: TypeAlias = NDArray[np.bool_]


def frozen_copy(
    values: Any, dtype: DTypeLike, shape: tuple[int | None, ...], name: str
) -> NDArray[Any]:
    """Return a private read-only copy of `values` cast to `dtype` with a checked shape.

    Parameters
    ----------
    values : array_like
        Anything ``np.asarray`` accepts.
    dtype : dtype
        Target dtype; the cast must not need rounding for integer targets.
    shape : tuple of int or None
        Expected shape; ``None`` matches any length on that axis.
    name : str
        Used in the error message.

    Raises
    ------
    InvalidInputError
        If the number of dimensions or a fixed axis length differs.
    """
    array = np.array(values, dtype=dtype, copy=True)
    if array.ndim != len(shape) or any(
        want is not None and got != want for got, want in zip(array.shape, shape, strict=True)
    ):
        want_text = "(" + ", ".join("n" if s is None else str(s) for s in shape) + ")"
        raise InvalidInputError(f"{name} must have shape {want_text}, got {array.shape}")
    array.flags.writeable = False
    return array


def _readonly(array: NDArray[Any]) -> NDArray[Any]:
    array.flags.writeable = False
    return array


def _checked_edge_table(
    table: tuple[IndexArray, IndexArray], n_vertices: int, faces: IndexArray
) -> tuple[IndexArray, IndexArray]:
    """Return a builder's (edges, counts) as read-only int64 arrays, or raise if malformed."""
    edges, counts = (np.asarray(a, dtype=np.int64) for a in table)
    if edges.ndim != 2 or edges.shape[1] != 2 or counts.shape != (len(edges),):
        raise InvalidInputError(
            f"edge_table must be (E, 2) edges and (E,) counts, got {edges.shape} and {counts.shape}"
        )
    if len(edges) and not (edges.min() >= 0 and edges.max() < n_vertices):
        raise InvalidInputError("edge_table references vertices that do not exist")
    if int(counts.sum()) != 3 * len(faces):
        raise InvalidInputError("edge_table counts do not add up to three edges per face")
    return _readonly(edges), _readonly(counts)


@dataclass(frozen=True)
class GeoReference:
    """Where a terrain lies on the Earth and what its heights mean.

    Attributes
    ----------
    frame : LocalFrame
        The local ENU frame of the terrain's coordinates and its exact link to WGS84.
    source_crs : str
        The horizontal CRS of the source data as an authority code (``"EPSG:32611"``) or WKT.
    vertical_datum : str
        What the elevations are measured from, e.g. ``"EGM96 geoid"`` (SRTM) or the name
        the caller stated; ``"unknown"`` when neither the source nor the caller says.
    source_format : str
        ``"GTiff"``, ``"SRTMHGT"``, ``"AAIGrid"``, ``"npz"``, ``"ply"``, ...
    bounds_lonlat : (float, float, float, float) or None
        (west, south, east, north) of the data's footprint in WGS84 degrees: raster cell
        edges, or a mesh's vertices.
    notes : tuple of str
        What the reader changed or assumed, for humans (e.g. mesh cleaning counts).
    window : RasterWindow or None
        The part of a larger raster that was read (see :class:`planner.TerrainWindow`);
        None when the whole file was read.
    """

    frame: LocalFrame
    source_crs: str
    vertical_datum: str
    source_format: str
    bounds_lonlat: tuple[float, float, float, float] | None = None
    notes: tuple[str, ...] = ()
    window: RasterWindow | None = None


@dataclass(frozen=True)
class RasterWindow:
    """Which cells of a larger raster a terrain holds.

    Attributes
    ----------
    source_rows, source_cols : int
        Size of the whole raster in the file (cells).
    row_off, col_off : int
        Offset of the window's first row and column in that raster (cells, from the top left).
    rows, cols : int
        Size of the window (cells).
    margin_m : float
        Distance kept around the mission's points, metres.
    """

    source_rows: int
    source_cols: int
    row_off: int
    col_off: int
    rows: int
    cols: int
    margin_m: float

    def as_json(self) -> dict[str, Any]:
        """Return the window as reports give it: ``source_size``, ``size``, offsets, margin."""
        return {
            "source_size": {"rows": self.source_rows, "cols": self.source_cols},
            "size": {"rows": self.rows, "cols": self.cols},
            "row_off": self.row_off,
            "col_off": self.col_off,
            "margin_m": round(self.margin_m, 1),
        }

    @property
    def summary(self) -> str:
        """Which cells were read and why, for humans."""
        return (
            f"read {self.rows:,} x {self.cols:,} cells (rows {self.row_off:,}+, columns "
            f"{self.col_off:,}+) of the {self.source_rows:,} x {self.source_cols:,} raster: "
            f"the mission's points and {self.margin_m:,.0f} m around them"
        )


@dataclass(frozen=True, eq=False)  # eq=False: array equality is element-wise
class Terrain:
    """A raster DEM tile carried in the local ENU frame.

    Attributes
    ----------
    elevation_m : ndarray of shape (H, W), float64
        Heights in metres above ``georef.vertical_datum``. Finite everywhere: no-data cells
        hold a neutral fill (nearest valid height) that only smoothing kernels ever read;
        ``valid`` says which cells are real.
    valid : ndarray of shape (H, W), bool
        True where the source has data.
    x_m, y_m : ndarray of shape (H, W), float64
        Local ENU position of each cell centre, metres. A projected source on a regular
        grid gives a regular grid here; a geographic (lon/lat) source gives a slightly
        curvilinear one.
    georef : GeoReference or None
        None for synthetic terrain that lives only in the local frame.
    """

    elevation_m: FloatArray
    valid: BoolArray
    x_m: FloatArray
    y_m: FloatArray
    georef: GeoReference | None = None

    def __post_init__(self) -> None:
        elevation = frozen_copy(self.elevation_m, np.float64, (None, None), "elevation_m")
        shape = elevation.shape
        if min(shape) < 2:
            raise InvalidInputError(f"a terrain needs at least 2 x 2 cells, got {shape}")
        object.__setattr__(self, "elevation_m", elevation)
        object.__setattr__(self, "valid", frozen_copy(self.valid, np.bool_, shape, "valid"))
        object.__setattr__(self, "x_m", frozen_copy(self.x_m, np.float64, shape, "x_m"))
        object.__setattr__(self, "y_m", frozen_copy(self.y_m, np.float64, shape, "y_m"))
        if not np.isfinite(elevation).all():
            raise InvalidInputError("elevation_m must be finite; mark no-data with `valid`")

    @classmethod
    def from_grid(
        cls,
        elevation_m: Any,
        spacing_m: float | tuple[float, float],
        *,
        valid: Any = None,
    ) -> Terrain:
        """Build a synthetic terrain on a regular grid in the local frame.

        Parameters
        ----------
        elevation_m : array_like of shape (H, W)
            Heights in metres, row 0 at the north edge. NaN marks no-data.
        spacing_m : float or (float, float)
            Cell size in metres; a pair is ``(dy_m, dx_m)`` (row step, column step).
        valid : array_like of shape (H, W), bool, optional
            Extra no-data mask (False = no data).

        Returns
        -------
        Terrain
            The origin is the centre of the south-west cell, so ``x_m = col * dx_m`` and
            ``y_m = (H - 1 - row) * dy_m`` are both non-negative.
        """
        z = np.array(elevation_m, dtype=np.float64)
        if z.ndim != 2:
            raise InvalidInputError(f"elevation_m must be 2-D, got shape {z.shape}")
        if isinstance(spacing_m, tuple):
            dy_m, dx_m = float(spacing_m[0]), float(spacing_m[1])
        else:
            dy_m = dx_m = float(spacing_m)
        if not (dx_m > 0 and dy_m > 0):
            raise InvalidInputError(f"spacing_m must be positive, got {spacing_m}")
        ok = np.isfinite(z) if valid is None else np.isfinite(z) & np.asarray(valid, bool)
        grid = np.indices(z.shape, dtype=np.float64)  # (2, H, W): row, col
        return cls(
            elevation_m=fill_nodata(z, ok),
            valid=ok,
            x_m=grid[1] * dx_m,
            y_m=(z.shape[0] - 1 - grid[0]) * dy_m,
        )

    @property
    def shape(self) -> tuple[int, int]:
        """(H, W): rows and columns."""
        h, w = self.elevation_m.shape
        return h, w

    @cached_property
    def spacing_m(self) -> tuple[float, float]:
        """(dy_m, dx_m): median distance between neighbouring cell centres down and across."""
        down = np.hypot(np.diff(self.x_m, axis=0), np.diff(self.y_m, axis=0))
        across = np.hypot(np.diff(self.x_m, axis=1), np.diff(self.y_m, axis=1))
        return float(np.median(down)), float(np.median(across))

    @property
    def nodata_fraction(self) -> float:
        """Share of cells without data, in [0, 1]."""
        return 1.0 - float(self.valid.mean())


def fill_nodata(elevation_m: FloatArray, valid: BoolArray) -> FloatArray:
    """Return `elevation_m` with every invalid cell set to its nearest valid cell's value.

    Parameters
    ----------
    elevation_m : ndarray of shape (H, W), float64
        May hold NaN or anything in invalid cells.
    valid : ndarray of shape (H, W), bool

    Returns
    -------
    ndarray of shape (H, W), float64
        Finite wherever at least one cell is valid; the fill only feeds smoothing kernels
        near holes, never the mesh (faces touching invalid cells are dropped).
    """
    if valid.all():
        return elevation_m.copy()
    if not valid.any():
        return np.zeros_like(elevation_m)
    from scipy.ndimage import distance_transform_edt

    nearest = distance_transform_edt(~valid, return_distances=False, return_indices=True)
    return np.asarray(elevation_m[tuple(nearest)], dtype=np.float64)


@dataclass(frozen=True, eq=False)
class Mesh:
    """Triangle mesh of one terrain tile in local ENU metres.

    Attributes
    ----------
    vertices : ndarray of shape (V, 3), float64
        Positions (x east, y north, z up), metres. ``z`` is the analysis surface (after
        the smoothing in :class:`planner.params.MeshParams`); ``raw_z_m`` keeps the source.
    faces : ndarray of shape (F, 3), int64
        Vertex indices, counter-clockwise seen from +z. Every vertex is used by a face.
    raw_z_m : ndarray of shape (V,), float64
        Unsmoothed source elevation at each vertex, metres above ``georef.vertical_datum``.
        Reports and mission altitudes use these heights. Defaults to ``vertices[:, 2]``.
    normals : ndarray of shape (V, 3), float64, optional
        Unit vertex normals pointing up (+z side). When the mesh comes from a raster these
        come from the raster's central differences, which are nearly exact; otherwise
        the area-weighted face normals are used.
    vertex_cell : ndarray of shape (V,), int64, optional
        For a mesh made from a raster: the flat index ``row * W + col`` of each vertex's
        cell in ``grid_shape``; None for a TIN.
    grid_shape : (int, int), optional
        (H, W) of the source raster when ``vertex_cell`` is set.
    georef : GeoReference or None

    Other Parameters
    ----------------
    edge_table : (ndarray of shape (E, 2), int64, ndarray of shape (E,), int64), optional
        :attr:`edges` and :attr:`edge_face_counts` when the builder already knows them
        (a raster grid's follow from its cells in O(F), without the generic pass). Taken
        without a copy and made read-only; checked for shape, index range and
        ``sum(counts) == 3 F``. Not stored by the cache codec: a decoded mesh finds
        them again.
    """

    vertices: FloatArray
    faces: IndexArray
    raw_z_m: FloatArray = field(default_factory=lambda: np.empty(0))
    normals: FloatArray | None = None
    vertex_cell: IndexArray | None = None
    grid_shape: tuple[int, int] | None = None
    georef: GeoReference | None = field(default=None)
    edge_table: InitVar[tuple[IndexArray, IndexArray] | None] = None
    _given_edge_table: tuple[IndexArray, IndexArray] | None = field(
        default=None, init=False, repr=False
    )

    def __post_init__(self, edge_table: tuple[IndexArray, IndexArray] | None) -> None:
        vertices = frozen_copy(self.vertices, np.float64, (None, 3), "vertices")
        faces = frozen_copy(self.faces, np.int64, (None, 3), "faces")
        n = len(vertices)
        if len(faces) == 0:
            raise InvalidInputError("a mesh needs at least one face")
        if not (faces.min() >= 0 and faces.max() < n):
            raise InvalidInputError("faces reference vertices that do not exist")
        if not np.isfinite(vertices).all():
            raise InvalidInputError("vertices must be finite")
        object.__setattr__(self, "vertices", vertices)
        object.__setattr__(self, "faces", faces)
        raw = vertices[:, 2] if np.size(self.raw_z_m) == 0 else self.raw_z_m
        object.__setattr__(self, "raw_z_m", frozen_copy(raw, np.float64, (n,), "raw_z_m"))
        if self.normals is not None:
            normals = frozen_copy(self.normals, np.float64, (n, 3), "normals")
            object.__setattr__(self, "normals", normals)
        if self.vertex_cell is not None:
            cells = frozen_copy(self.vertex_cell, np.int64, (n,), "vertex_cell")
            object.__setattr__(self, "vertex_cell", cells)
            if self.grid_shape is None:
                raise InvalidInputError("vertex_cell needs grid_shape")
        if edge_table is not None:
            object.__setattr__(self, "_given_edge_table", _checked_edge_table(edge_table, n, faces))

    # -- sizes -------------------------------------------------------------------------

    @property
    def n_vertices(self) -> int:
        """V."""
        return len(self.vertices)

    # -- faces -------------------------------------------------------------------------

    @cached_property
    def face_normals(self) -> FloatArray:
        """Ndarray of shape (F, 3), float64: unit face normals (+z side for CCW faces)."""
        cross = self._face_cross
        length = np.linalg.norm(cross, axis=1, keepdims=True)
        return _readonly(cross / np.where(length > 0, length, 1.0))

    @cached_property
    def face_areas_m2(self) -> FloatArray:
        """Ndarray of shape (F,), float64: triangle areas in 3-D, square metres."""
        return _readonly(0.5 * np.linalg.norm(self._face_cross, axis=1))

    @cached_property
    def _face_cross(self) -> FloatArray:
        p = self.vertices[self.faces]  # (F, 3, 3)
        return np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])

    # -- edges -------------------------------------------------------------------------

    @property
    def edges(self) -> IndexArray:
        """Ndarray of shape (E, 2), int64: unique undirected edges, rows sorted, in row order."""
        return self._edge_table[0]

    @property
    def edge_face_counts(self) -> IndexArray:
        """Ndarray of shape (E,), int64: faces using each edge (1: boundary or hole, 2: inside)."""
        return self._edge_table[1]

    @cached_property
    def _edge_table(self) -> tuple[IndexArray, IndexArray]:
        """(E, 2) edges and (E,) faces per edge: one pass finds both (or the builder did)."""
        if self._given_edge_table is not None:
            return self._given_edge_table
        from scipy.sparse import coo_matrix

        # A sparse matrix merges duplicates by a counting sort: O(E) where np.unique sorts.
        half = self._half_edges
        lo, hi = np.minimum(half[:, 0], half[:, 1]), np.maximum(half[:, 0], half[:, 1])
        n = self.n_vertices
        count = coo_matrix((np.ones(len(lo), np.int32), (lo, hi)), shape=(n, n)).tocsr()
        count.sum_duplicates()
        rows = np.repeat(np.arange(n, dtype=np.int64), np.diff(count.indptr))
        edges = _readonly(np.column_stack([rows, count.indices.astype(np.int64)]))
        return edges, _readonly(count.data.astype(np.int64))

    @cached_property
    def face_edges(self) -> IndexArray:
        """Ndarray of shape (F, 3), int64: column k is the edge from corner k to corner k+1.

        Rows of :attr:`edges` are sorted, so each face edge is found by a binary search
        of its key ``lo * V + hi`` (no second sort of the 3F half-edges).
        """
        n = np.int64(self.n_vertices)
        keys = self.edges[:, 0] * n + self.edges[:, 1]
        a = self.faces.ravel()
        b = self.faces[:, [1, 2, 0]].ravel()
        wanted = np.minimum(a, b) * n + np.maximum(a, b)
        return _readonly(np.searchsorted(keys, wanted).reshape(-1, 3).astype(np.int64))

    @cached_property
    def _half_edges(self) -> IndexArray:
        """(3F, 2) int64: directed edges of every face, face-major (f*3 + k: k-th edge)."""
        a, b, c = self.faces.T
        return np.stack([a, b, b, c, c, a], axis=1).reshape(-1, 2)

    @cached_property
    def edge_lengths_m(self) -> FloatArray:
        """Ndarray of shape (E,), float64: 3-D edge lengths, metres."""
        a, b = self.edges.T
        v = self.vertices
        # per axis: no (E, 3) temporaries on million-vertex meshes
        return _readonly(np.sqrt(sum((v[b, k] - v[a, k]) ** 2 for k in range(3))))

    @cached_property
    def mean_edge_length_m(self) -> float:
        """``rho_e``: the mean 3-D edge length, metres (the paper's length unit)."""
        return float(self.edge_lengths_m.mean())

    @cached_property
    def median_plan_edge_m(self) -> float:
        """Median plan-view (x, y) edge length, metres: a TIN's typical resolution."""
        a, b = self.edges.T
        v = self.vertices
        return float(np.median(np.hypot(v[b, 0] - v[a, 0], v[b, 1] - v[a, 1])))

    @cached_property
    def boundary_edges(self) -> IndexArray:
        """Ndarray of shape (B, 2), int64: edges used by exactly one face, rows sorted."""
        return _readonly(self.edges[self.edge_face_counts == 1])

    @cached_property
    def boundary_vertices(self) -> BoolArray:
        """Ndarray of shape (V,), bool: vertices on the outer boundary or a hole."""
        mask = np.zeros(self.n_vertices, dtype=bool)
        mask[self.boundary_edges.ravel()] = True
        return _readonly(mask)

    @cached_property
    def is_full_grid(self) -> bool:
        """True for a raster grid mesh: every face joins raster-adjacent cells (not a TIN)."""
        if self.vertex_cell is None or self.grid_shape is None:
            return False
        w = self.grid_shape[1]
        cells = self.vertex_cell[self.faces]
        rows, cols = cells // w, cells % w
        return bool((np.ptp(rows, axis=1) <= 1).all() and (np.ptp(cols, axis=1) <= 1).all())

    # -- adjacency ---------------------------------------------------------------------

    @cached_property
    def adjacency(self) -> csr_matrix:
        """(V, V) sparse CSR matrix with 1 where two vertices share an edge.

        ``adjacency.indptr`` and ``adjacency.indices`` list each vertex's one-ring.
        """
        from scipy.sparse import coo_matrix

        a, b = self.edges.T
        n = self.n_vertices
        ones = np.ones(2 * len(a), dtype=np.int8)
        matrix = coo_matrix((ones, (np.r_[a, b], np.r_[b, a])), shape=(n, n)).tocsr()
        matrix.sort_indices()
        return matrix

    @cached_property
    def vertex_faces(self) -> csr_matrix:
        """(V, F) sparse CSR incidence matrix: 1 where the vertex is a corner of the face."""
        from scipy.sparse import coo_matrix

        n_faces = len(self.faces)
        rows = self.faces.ravel()
        cols = np.repeat(np.arange(n_faces), 3)
        ones = np.ones(len(rows), dtype=np.int8)
        return coo_matrix((ones, (rows, cols)), shape=(self.n_vertices, n_faces)).tocsr()

    # -- normals -----------------------------------------------------------------------

    @cached_property
    def vertex_normals(self) -> FloatArray:
        """Ndarray of shape (V, 3), float64: unit normals (given ones, else area-weighted)."""
        if self.normals is not None:
            return self.normals
        summed = np.zeros((self.n_vertices, 3))
        for k in range(3):  # three corners, not a loop over vertices
            np.add.at(summed, self.faces[:, k], self._face_cross)
        length = np.linalg.norm(summed, axis=1, keepdims=True)
        return _readonly(summed / np.where(length > 0, length, 1.0))


@dataclass(frozen=True, eq=False)
class Curvature:
    """Principal curvatures, directions and curvature derivatives at every mesh vertex.

    Sign convention (``docs/algorithm.md`` section 2): with the normal pointing up,
    curvature is minus the second derivative of height, so a crest (ridge line) has
    positive curvature across it and a valley floor negative.

    Attributes
    ----------
    k_max_per_m, k_min_per_m : ndarray of shape (V,), float64
        Principal curvatures, 1/m, ``k_max_per_m >= k_min_per_m``.
    t_max, t_min : ndarray of shape (V, 3), float64
        Unit principal directions in local ENU, tangent to the surface; their sign is
        arbitrary (a direction, not an orientation).
    e_max_per_m2, e_min_per_m2 : ndarray of shape (V,), float64
        Derivatives ``dk_max/dT_max`` and ``dk_min/dT_min`` along the stored directions,
        1/m^2 (the paper's c_max, c_min; odd in the direction).
    normals : ndarray of shape (V, 3), float64
        The unit up normals the fit used.
    """

    k_max_per_m: FloatArray
    k_min_per_m: FloatArray
    t_max: FloatArray
    t_min: FloatArray
    e_max_per_m2: FloatArray
    e_min_per_m2: FloatArray
    normals: FloatArray

    def __post_init__(self) -> None:
        n = len(self.k_max_per_m)
        for name, shape in (
            ("k_max_per_m", (n,)),
            ("k_min_per_m", (n,)),
            ("t_max", (n, 3)),
            ("t_min", (n, 3)),
            ("e_max_per_m2", (n,)),
            ("e_min_per_m2", (n,)),
            ("normals", (n, 3)),
        ):
            object.__setattr__(
                self, name, frozen_copy(getattr(self, name), np.float64, shape, name)
            )

    def inverted(self) -> Curvature:
        """Return the curvature of the mirrored terrain z -> -z at the same vertices.

        Mirroring swaps and negates the principal curvatures (``k'_max = -k_min``),
        reflects the directions (``T'_max = R T_min`` with ``R = diag(1, 1, -1)``) and
        negates the derivatives (``e'_max = -e_min``): valleys are ridges of this.
        """
        mirror = np.array([1.0, 1.0, -1.0])
        return Curvature(
            k_max_per_m=-self.k_min_per_m,
            k_min_per_m=-self.k_max_per_m,
            t_max=self.t_min * mirror,
            t_min=self.t_max * mirror,
            e_max_per_m2=-self.e_min_per_m2,
            e_min_per_m2=-self.e_max_per_m2,
            normals=self.normals * -mirror,
        )


@dataclass(frozen=True, eq=False)
class FeatureLines:
    """Salient ridge and valley lines of one mesh, as polylines on its surface.

    The L polylines are stored flat (one points array and offsets), so the whole set is a
    handful of plain arrays that ``np.save`` can cache; :attr:`polylines` gives views.

    Attributes
    ----------
    points_m : ndarray of shape (P, 3), float64
        Polyline points in local ENU metres (on mesh edges, or triangle centroids where a
        line branches). A closed line repeats its first point at its end.
    offsets : ndarray of shape (L + 1,), int64
        Line ``i`` is ``points_m[offsets[i]:offsets[i + 1]]`` (at least 2 points).
    kind : ndarray of shape (L,), <U6
        ``"ridge"`` or ``"valley"``.
    strength : ndarray of shape (L,), float64
        Integral of the line's curvature magnitude along it (``|k_max|`` of the terrain for a
        ridge, of the inverted terrain for a valley), dimensionless (1/m times m).
    length_m : ndarray of shape (L,), float64
        3-D length of each line, metres.
    ridge_vertices, valley_vertices : ndarray of shape (S,), int64
        Sorted unique indices of the vertices of the analysis mesh (the terrain smoothed
        at ``scale_m``, :func:`planner.features.analysis_mesh`) nearest to the kept lines.
    scale_m : float
        The feature scale ``sigma`` the lines were found at, metres: the unit of every
        planner length on this tile (:meth:`planner.params.SearchParams.lengths`).
    scale_selected : bool
        True when ``scale_m`` was chosen from the terrain (automatic scale selection),
        False when the caller set it.
    threshold : float
        The strength a line needed to be kept (dimensionless).
    """

    points_m: FloatArray
    offsets: IndexArray
    kind: NDArray[np.str_]
    strength: FloatArray
    length_m: FloatArray
    ridge_vertices: IndexArray
    valley_vertices: IndexArray
    scale_m: float
    scale_selected: bool = False
    threshold: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(
            self, "points_m", frozen_copy(self.points_m, np.float64, (None, 3), "points_m")
        )
        offsets = frozen_copy(self.offsets, np.int64, (None,), "offsets")
        n_lines = len(offsets) - 1
        if n_lines < 0 or offsets[0] != 0 or offsets[-1] != len(self.points_m):
            raise InvalidInputError("offsets must run from 0 to the number of points")
        object.__setattr__(self, "offsets", offsets)
        object.__setattr__(self, "kind", frozen_copy(self.kind, "<U6", (n_lines,), "kind"))
        if not np.isin(self.kind, ["ridge", "valley"]).all():
            raise InvalidInputError("kind must be 'ridge' or 'valley'")
        for name in ("strength", "length_m"):
            object.__setattr__(
                self, name, frozen_copy(getattr(self, name), np.float64, (n_lines,), name)
            )
        for name in ("ridge_vertices", "valley_vertices"):
            object.__setattr__(
                self, name, frozen_copy(getattr(self, name), np.int64, (None,), name)
            )
        if not (np.isfinite(self.scale_m) and self.scale_m > 0):
            raise InvalidInputError(f"scale_m must be > 0 metres, got {self.scale_m}")
        object.__setattr__(self, "scale_m", float(self.scale_m))
        object.__setattr__(self, "scale_selected", bool(self.scale_selected))
        object.__setattr__(self, "threshold", float(self.threshold))

    @property
    def n_lines(self) -> int:
        """L: number of polylines."""
        return len(self.offsets) - 1

    @property
    def polylines(self) -> tuple[FloatArray, ...]:
        """One read-only (P_i, 3) float64 view of ``points_m`` per line, local ENU metres."""
        if self.n_lines == 0:  # np.split would give one empty piece
            return ()
        return tuple(np.split(self.points_m, self.offsets[1:-1]))

    def of_kind(self, kind: str) -> FeatureLines:
        """Return only the lines of `kind` (``"ridge"`` or ``"valley"``)."""
        keep = self.kind == kind
        sizes = np.diff(self.offsets)[keep]
        point_keep = np.repeat(keep, np.diff(self.offsets))
        return FeatureLines(
            points_m=self.points_m[point_keep],
            offsets=np.r_[0, np.cumsum(sizes)],
            kind=self.kind[keep],
            strength=self.strength[keep],
            length_m=self.length_m[keep],
            ridge_vertices=self.ridge_vertices if kind == "ridge" else np.zeros(0, np.int64),
            valley_vertices=self.valley_vertices if kind == "valley" else np.zeros(0, np.int64),
            scale_m=self.scale_m,
            scale_selected=self.scale_selected,
            threshold=self.threshold,
        )
