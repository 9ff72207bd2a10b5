"""ridgevalley planner: terrain -> mesh -> curvature -> ridge/valley lines -> tactical path.

Pure algorithm core: arrays and frozen dataclasses in and out; no files, sockets,
databases, clocks or printing (see ``service`` for those).
"""

from planner.errors import (
    CorruptFileError,
    CRSMismatchError,
    InvalidInputError,
    InvalidTerrainError,
    MissingCRSError,
    NoDataError,
    NonFiniteError,
    NoPathError,
    PlannerError,
    PlanningTimeout,
    PointOffTerrainError,
    TerrainTooLargeError,
    UnknownFormatError,
)
from planner.geo import LocalFrame
from planner.mesh import build_mesh
from planner.params import MeshParams
from planner.terrain import describe, read_terrain
from planner.types import GeoReference, Mesh, Terrain

ALGORITHM_VERSION = "1"
"""Bump whenever meshing or feature extraction changes its output (cache keys use it)."""

__all__ = [
    "ALGORITHM_VERSION",
    "CRSMismatchError",
    "CorruptFileError",
    "GeoReference",
    "InvalidInputError",
    "InvalidTerrainError",
    "LocalFrame",
    "Mesh",
    "MeshParams",
    "MissingCRSError",
    "NoDataError",
    "NoPathError",
    "NonFiniteError",
    "PlannerError",
    "PlanningTimeout",
    "PointOffTerrainError",
    "Terrain",
    "TerrainTooLargeError",
    "UnknownFormatError",
    "build_mesh",
    "describe",
    "read_terrain",
]
