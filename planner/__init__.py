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
from planner.export import plan_geojson
from planner.features import extract_features, features_geojson
from planner.geo import LocalFrame
from planner.geodesic import GeodesicSolver, geodesic_distance_m
from planner.mesh import build_mesh
from planner.motion import GroundMotion
from planner.params import FeatureParams, MeshParams, SearchParams
from planner.pipeline import TerrainModel, obstacle_fields, plan_path, prepare_terrain
from planner.pipeline_types import (
    Method,
    Objective,
    ObstacleFields,
    PathReport,
    PlannedPath,
    PlanRequest,
)
from planner.tactics import TACTICS, Tactic, TacticSpec, tactic_spec
from planner.terrain import DEFAULT_WINDOW_CELLS, TerrainWindow, describe, read_terrain
from planner.types import Curvature, FeatureLines, GeoReference, Mesh, RasterWindow, Terrain

ALGORITHM_VERSION = "5"
"""Bump whenever meshing or feature extraction changes its output (cache keys use it)."""

__all__ = [
    "ALGORITHM_VERSION",
    "DEFAULT_WINDOW_CELLS",
    "TACTICS",
    "CRSMismatchError",
    "CorruptFileError",
    "Curvature",
    "FeatureLines",
    "FeatureParams",
    "GeoReference",
    "GeodesicSolver",
    "GroundMotion",
    "InvalidInputError",
    "InvalidTerrainError",
    "LocalFrame",
    "Mesh",
    "MeshParams",
    "Method",
    "MissingCRSError",
    "NoDataError",
    "NoPathError",
    "NonFiniteError",
    "Objective",
    "ObstacleFields",
    "PathReport",
    "PlanRequest",
    "PlannedPath",
    "PlannerError",
    "PlanningTimeout",
    "PointOffTerrainError",
    "RasterWindow",
    "SearchParams",
    "Tactic",
    "TacticSpec",
    "Terrain",
    "TerrainModel",
    "TerrainTooLargeError",
    "TerrainWindow",
    "UnknownFormatError",
    "build_mesh",
    "describe",
    "extract_features",
    "features_geojson",
    "geodesic_distance_m",
    "obstacle_fields",
    "plan_geojson",
    "plan_path",
    "prepare_terrain",
    "read_terrain",
    "tactic_spec",
]
