"""service.storage.cache: keys, integrity checks; bad entries are recomputed, never served."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest

from planner import ALGORITHM_VERSION, read_terrain
from planner.exposure import VisibilityField
from planner.params import FeatureParams, MeshParams
from planner.pipeline import ObstacleFields, prepare_terrain
from planner.types import Mesh
from service.storage.cache import (
    StageCache,
    StageKeys,
    cache_key,
    load_viewsheds,
    prepare_model_cached,
)
from service.storage.codec import encode
from service.storage.store import Store
from tests.service.conftest import crest_and_valley_tif


@pytest.fixture
def store(tmp_path: Path):
    with Store.open(tmp_path / "t.sqlite3") as s:
        s.migrate()
        yield s


@pytest.fixture(scope="module")
def terrain():
    return read_terrain(crest_and_valley_tif(), name="crest.tif")


def test_every_key_part_changes_the_key() -> None:
    base = cache_key("mesh", "tile", "fp", "1")
    assert len(base) == 64 and int(base, 16) >= 0
    others = {
        cache_key("features", "tile", "fp", "1"),
        cache_key("mesh", "tile2", "fp", "1"),
        cache_key("mesh", "tile", "fp2", "1"),
        cache_key("mesh", "tile", "fp", "2"),
    }
    assert base not in others and len(others) == 4
    keys = StageKeys.of("tile", MeshParams(), FeatureParams())
    smoother = StageKeys.of("tile", MeshParams(smooth_m=50.0), FeatureParams())
    stricter = StageKeys.of("tile", MeshParams(), FeatureParams(min_height_m=9.0))
    assert smoother.mesh != keys.mesh and smoother.features != keys.features
    assert stricter.mesh == keys.mesh and stricter.features != keys.features
    assert stricter.fields != keys.fields
    assert cache_key("mesh", "t", "f") == cache_key("mesh", "t", "f", ALGORITHM_VERSION)


STAGES = ("mesh", "features", "fields", "sight", "visibility")


def run(store: Store, terrain, loads: list[int]):
    cache = StageCache(store)

    def load():
        loads.append(1)
        return terrain

    model = prepare_model_cached(
        cache, tile_id="tile", load_terrain=load, mesh_params=MeshParams(),
        feature_params=FeatureParams(min_height_m=2.0),
    )  # fmt: skip
    return model, cache.events


def test_second_run_computes_nothing(store: Store, terrain) -> None:
    loads: list[int] = []
    first, events = run(store, terrain, loads)
    assert events == [(stage, "miss") for stage in STAGES]
    second, events = run(store, terrain, loads)
    assert events == [(stage, "hit") for stage in STAGES]
    assert loads == [1]  # the terrain file was decoded once
    assert np.array_equal(first.fields.ridge_distance_m, second.fields.ridge_distance_m)
    reference = prepare_terrain(terrain, feature_params=FeatureParams(min_height_m=2.0))
    assert np.allclose(second.fields.valley_distance_m, reference.fields.valley_distance_m)
    # the sight grid is the raster itself, the visibility index the planner's own
    assert np.array_equal(second.sight_grid.z_m, terrain.elevation_m)
    assert np.array_equal(second.visibility, reference.visibility)


def _corrupt(store: Store, stage: str, how: str) -> None:
    conn = store.read()
    key, payload = conn.execute(
        "SELECT key, payload FROM stage_cache WHERE stage = ?", (stage,)
    ).fetchone()
    payload = bytearray(payload)
    if how == "flip":  # a bit rots: the checksum no longer matches
        payload[len(payload) // 2] ^= 0x01
        conn.execute("UPDATE stage_cache SET payload = ? WHERE key = ?", (bytes(payload), key))
    elif how == "truncate_consistently":  # checksum recomputed: only decoding can tell
        cut = bytes(payload[: len(payload) // 3])
        conn.execute(
            "UPDATE stage_cache SET payload = ?, checksum = ? WHERE key = ?",
            (cut, hashlib.sha256(cut).hexdigest(), key),
        )
    elif how == "stale":
        conn.execute("UPDATE stage_cache SET algorithm_version = 'old' WHERE key = ?", (key,))
    elif how == "wrong_shape":  # decodes fine, but does not fit the mesh
        wrong = encode(
            VisibilityField(np.zeros(5))
            if stage == "visibility"
            else ObstacleFields(
                ridge_distance_m=np.zeros(5),
                valley_distance_m=np.zeros(5),
                height_above_m=np.zeros(5),
                depth_below_m=np.zeros(5),
            )
        )
        conn.execute(
            "UPDATE stage_cache SET payload = ?, checksum = ? WHERE key = ?",
            (wrong, hashlib.sha256(wrong).hexdigest(), key),
        )


@pytest.mark.parametrize(
    ("stage", "how", "event"),
    [
        ("mesh", "flip", "corrupt"),
        ("features", "truncate_consistently", "corrupt"),
        ("fields", "stale", "stale"),
        ("fields", "wrong_shape", "corrupt"),
        ("sight", "flip", "corrupt"),
        ("visibility", "wrong_shape", "corrupt"),
    ],
)
def test_bad_entries_are_recomputed_not_served(store: Store, terrain, stage, how, event) -> None:
    loads: list[int] = []
    good, _ = run(store, terrain, loads)
    _corrupt(store, stage, how)
    again, events = run(store, terrain, loads)
    assert (stage, event) in events
    assert len(again.fields.ridge_distance_m) == again.mesh.n_vertices
    assert np.array_equal(again.fields.ridge_distance_m, good.fields.ridge_distance_m)
    assert np.array_equal(again.mesh.vertices, good.mesh.vertices)
    assert np.array_equal(again.visibility, good.visibility)
    assert np.array_equal(again.sight_grid.z_m, good.sight_grid.z_m)
    # ... and the recomputed entry replaced the bad one.
    _, events = run(store, terrain, loads)
    assert events == [(s, "hit") for s in STAGES]


def test_get_of_another_type_is_a_miss_not_a_crash(store: Store, terrain) -> None:
    run(store, terrain, [])
    key = StageKeys.of("tile", MeshParams(), FeatureParams(min_height_m=2.0)).fields
    cache = StageCache(store)
    value, dropped = cache.get("fields", key, Mesh)
    assert value is None and dropped


def test_viewsheds_are_cached_per_tile_and_observer(store: Store, terrain) -> None:
    from planner.visibility import Observer, SightOptions

    model, _ = run(store, terrain, [])
    grid = model.sight_grid
    observer = Observer(tuple(grid.local_of(np.array([[5.0, 5.0]]))[0]), eye_m=3.0)
    options = SightOptions()
    cache = StageCache(store)
    load_viewsheds(cache, model, "tile", (observer,), options)
    assert cache.events == [("viewshed", "miss")]
    fresh, _ = run(store, terrain, [])
    cache = StageCache(store)
    load_viewsheds(cache, fresh, "tile", (observer,), options)
    assert cache.events == [("viewshed", "hit")]
    assert np.array_equal(fresh.viewshed(observer, options), model.viewshed(observer, options))
    # another eye height is another viewshed
    load_viewsheds(cache, fresh, "tile", (Observer(observer.xy_m, eye_m=30.0),), options)
    assert cache.events[-1] == ("viewshed", "miss")
