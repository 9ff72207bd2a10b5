"""The wire schemas are derived from the planner's and mavlink's parameter dataclasses.

Every parameter a request can carry has one home (the dataclass: its name, its default
and its validation); the pydantic models of the API mirror it. These tests fail when a
field is added to one and not the other, when a default is written twice and drifts,
or when the API accepts a value the planner then refuses (a 500 instead of a 422).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import pytest
from pydantic import BaseModel

from mavlink import MissionOptions
from planner.params import ExposureParams, FeatureParams, MeshParams, SearchParams
from service import schemas

# (wire model, dataclass, wire name -> dataclass name, dataclass fields not on the wire
# with the reason, wire fields the dataclass does not hold with the reason)
PAIRS: list[tuple[type[BaseModel], type[Any], dict[str, str], dict[str, str], dict[str, str]]] = [
    (
        schemas.MeshParamsIn,
        MeshParams,
        {},
        {},
        {"simplify_m": "0 asks for the full grid (None inside); null: auto-TIN (mesh_params)"},
    ),
    (
        schemas.FeatureParamsIn,
        FeatureParams,
        {},
        {"presmoothed": "for library callers whose mesh is already the analysis surface"},
        {},
    ),
    (
        schemas.SearchParamsIn,
        SearchParams,
        {},
        {},
        {"max_slope_deg": "null: decided by the vehicle class (search_params)"},
    ),
    (
        schemas.ExposureIn,
        ExposureParams,
        {
            "vehicle_height_m": "target_m",
            "random_observers": "random_count",
        },
        {"random_spread": "placement rule of the grade, not a request option"},
        {},
    ),
    (
        schemas.MissionOptionsIn,
        MissionOptions,
        {},
        {
            "vertical_datum": "the tile's, never the client's",
            "leg_sample_spacing_m": "an implementation detail of the leg checks",
        },
        {"frame": "a name on the wire ('relative', 'amsl', 'terrain'), a Frame inside"},
    ),
]


def _default(field: dataclasses.Field[Any]) -> Any:
    if field.default is not dataclasses.MISSING:
        return field.default
    if field.default_factory is not dataclasses.MISSING:
        return field.default_factory()
    return dataclasses.MISSING


@pytest.mark.parametrize(("wire", "domain", "names", "domain_only", "wire_only"), PAIRS,
                         ids=[p[0].__name__ for p in PAIRS])  # fmt: skip
def test_wire_fields_and_defaults_are_the_dataclasses(
    wire: type[BaseModel],
    domain: type[Any],
    names: dict[str, str],
    domain_only: dict[str, str],
    wire_only: dict[str, str],
) -> None:
    domain_fields = {f.name: f for f in dataclasses.fields(domain)}
    mapped = {names.get(name, name): name for name in wire.model_fields}
    missing = set(domain_fields) - set(mapped) - set(domain_only)
    assert not missing, f"{domain.__name__} fields the API cannot set: {sorted(missing)}"
    extra = set(mapped) - set(domain_fields)
    assert not extra, f"{wire.__name__} fields with no {domain.__name__} field: {sorted(extra)}"
    for domain_name, wire_name in mapped.items():
        expected = _default(domain_fields[domain_name])
        got = wire.model_fields[wire_name].default
        if wire_name in wire_only:
            continue
        assert got == expected, (
            f"{wire.__name__}.{wire_name} defaults to {got!r}, {expected!r} inside"
        )


def _extremes(wire: type[BaseModel], name: str) -> list[float]:
    """The most extreme values the wire model accepts for a numeric field."""
    field = wire.model_fields[name]
    integer = "int" in str(field.annotation)
    step = 1 if integer else 1e-9
    values: list[float] = []
    for meta in field.metadata:
        for attr, nudge in (("ge", 0), ("gt", step), ("le", 0), ("lt", -step)):
            bound = getattr(meta, attr, None)
            if bound is not None:
                values.append(bound + nudge)
    return values


@pytest.mark.parametrize(("wire", "domain", "names", "domain_only", "wire_only"), PAIRS,
                         ids=[p[0].__name__ for p in PAIRS])  # fmt: skip
def test_every_value_the_api_accepts_the_planner_accepts(
    wire: type[BaseModel],
    domain: type[Any],
    names: dict[str, str],
    domain_only: dict[str, str],
    wire_only: dict[str, str],
) -> None:
    required = {"vertical_datum": "unknown"} if domain is MissionOptions else {}
    checked = 0
    for wire_name in wire.model_fields:
        if wire_name in wire_only:
            continue
        for value in _extremes(wire, wire_name):
            parsed = wire.model_validate({wire_name: value})
            domain(**required, **{names.get(wire_name, wire_name): getattr(parsed, wire_name)})
            checked += 1
    assert checked > 0


def test_the_slope_limit_defaults_by_vehicle_class_in_one_place() -> None:
    from planner.params import AIRCRAFT_MAX_SLOPE_DEG, vehicle_max_slope_deg

    base = {"tile_id": "t", "start": [0, 0], "goal": [1, 1]}
    copter = schemas.PlanCreate.model_validate({**base, "profile": "ardupilot-copter"})
    rover = schemas.PlanCreate.model_validate({**base, "profile": "px4-rover"})
    assert schemas.search_params(copter).max_slope_deg == AIRCRAFT_MAX_SLOPE_DEG == 90.0
    assert schemas.search_params(rover).max_slope_deg == SearchParams().max_slope_deg
    given = schemas.PlanCreate.model_validate(
        {**base, "profile": "ardupilot-copter", "search": {"max_slope_deg": 30}}
    )
    assert schemas.search_params(given).max_slope_deg == 30.0
    assert vehicle_max_slope_deg(None, aircraft=False) == SearchParams().max_slope_deg
