"""service.storage.codec: planner dataclasses through bytes and back, without pickle."""

from __future__ import annotations

import io
import zipfile

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from planner import build_mesh, read_terrain
from planner.pipeline import ObstacleFields
from planner.types import FeatureLines, Mesh
from service.storage.codec import CodecError, decode, encode
from tests.service.conftest import crest_and_valley_tif


@pytest.fixture(scope="module")
def mesh() -> Mesh:
    return build_mesh(read_terrain(crest_and_valley_tif(rows=12, cols=15), name="c.tif"))


def test_mesh_round_trip_keeps_every_constructor_field(mesh: Mesh) -> None:
    assert mesh.edges.size  # a cached property: derived, not stored
    again = decode(encode(mesh), Mesh)
    for name in ("vertices", "faces", "raw_z_m", "normals", "vertex_cell"):
        a, b = getattr(mesh, name), getattr(again, name)
        assert a.dtype == b.dtype and a.shape == b.shape and np.array_equal(a, b), name
        assert not b.flags.writeable
    assert again.grid_shape == mesh.grid_shape
    assert again.georef == mesh.georef  # GeoReference and its LocalFrame, tuples included
    assert "edges" not in again.__dict__


def zero_fields(n: int) -> ObstacleFields:
    """ObstacleFields of n vertices, all zero."""
    zeros = np.zeros(n)
    return ObstacleFields(
        ridge_distance_m=zeros, valley_distance_m=zeros, height_above_m=zeros, depth_below_m=zeros
    )


def test_feature_lines_round_trip() -> None:
    lines = FeatureLines(
        points_m=np.arange(12, dtype=float).reshape(4, 3), offsets=np.array([0, 2, 4]),
        kind=np.array(["ridge", "valley"]), strength=np.array([1.5, 2.5]),
        length_m=np.array([3.0, 4.0]), ridge_vertices=np.array([1, 2]),
        valley_vertices=np.array([], dtype=np.int64), scale_m=373.5, scale_selected=True,
        threshold=0.25,
    )  # fmt: skip
    again = decode(encode(lines), FeatureLines)
    assert (again.scale_m, again.scale_selected, again.threshold) == (373.5, True, 0.25)
    assert list(again.kind) == ["ridge", "valley"] and again.kind.dtype == np.dtype("<U6")
    assert np.array_equal(again.points_m, lines.points_m)
    assert again.valley_vertices.dtype == np.int64 and again.valley_vertices.size == 0


@settings(max_examples=40, deadline=None)
@given(hnp.arrays(np.float64, st.integers(0, 50), elements=st.floats(0, 1e6) | st.just(np.inf)))
def test_fields_round_trip_exactly(values: np.ndarray) -> None:
    fields = ObstacleFields(
        ridge_distance_m=values,
        valley_distance_m=values[::-1],
        height_above_m=values * 2,
        depth_below_m=values * 3,
    )
    again = decode(encode(fields), ObstacleFields)
    assert np.array_equal(again.ridge_distance_m, values)
    assert np.array_equal(again.valley_distance_m, values[::-1])


def test_wrong_type_and_garbage_are_refused(mesh: Mesh) -> None:
    payload = encode(mesh)
    with pytest.raises(CodecError, match="expected FeatureLines"):
        decode(payload, FeatureLines)
    for bad in (b"", b"not a zip", payload[: len(payload) // 2], payload[:-30]):
        with pytest.raises(CodecError):
            decode(bad, Mesh)


def test_pickled_members_are_never_loaded() -> None:
    buffer = io.BytesIO()
    np.savez(buffer, __doc__=np.array("{}"), a0=np.array([object()], dtype=object))
    with pytest.raises(CodecError):
        decode(buffer.getvalue(), ObstacleFields)
    fields = zero_fields(1)
    object.__setattr__(fields, "ridge_distance_m", np.array([object()], dtype=object))
    with pytest.raises(CodecError, match="object arrays"):
        encode(fields)


class FeatureLinesWithObjects:
    """Not a dataclass the codec knows."""


def test_unknown_types_are_refused() -> None:
    with pytest.raises(CodecError):
        encode(FeatureLinesWithObjects())


def test_a_payload_naming_a_foreign_type_is_refused(mesh: Mesh) -> None:
    payload = encode(zero_fields(2))
    with zipfile.ZipFile(io.BytesIO(payload)) as archive:
        members = {name: archive.read(name) for name in archive.namelist()}
    doc = np.load(io.BytesIO(members["__doc__.npy"]))
    forged = str(doc).replace("ObstacleFields", "subprocess.Popen")
    buffer = io.BytesIO()
    np.savez(
        buffer, __doc__=np.array(forged),
        **{n[:-4]: np.load(io.BytesIO(v)) for n, v in members.items() if n != "__doc__.npy"},
    )  # fmt: skip
    with pytest.raises(CodecError, match="unknown type"):
        decode(buffer.getvalue(), ObstacleFields)


def test_validation_runs_on_decode() -> None:
    # Equal-length arrays are required by ObstacleFields: a forged payload with unequal
    # lengths must fail in the constructor, not come out of the cache.
    good = encode(zero_fields(3))
    with zipfile.ZipFile(io.BytesIO(good)) as archive:
        members = {n[:-4]: np.load(io.BytesIO(archive.read(n))) for n in archive.namelist()}
    members["a1"] = np.zeros(2)
    buffer = io.BytesIO()
    np.savez(buffer, **members)
    with pytest.raises(CodecError, match="validation"):
        decode(buffer.getvalue(), ObstacleFields)
