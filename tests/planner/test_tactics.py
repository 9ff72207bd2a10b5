"""planner.tactics: every tactic is declared once, and everything reads it from there."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import numpy as np
import pytest

from planner.pipeline_types import ObstacleFields
from planner.tactics import DEFAULT_TACTIC, TACTICS, Tactic, tactic_help, tactic_spec

ROOT = Path(__file__).resolve().parents[2]


def test_every_tactic_has_one_consistent_spec():
    assert list(TACTICS) == list(Tactic)
    for tactic, spec in TACTICS.items():
        assert spec.tactic is tactic
        assert {spec.avoids, spec.seeks} == {"ridges", "valleys"}
        assert spec.label and spec.summary
        assert re.fullmatch(r"#[0-9a-f]{6}", spec.path_colour)
        assert spec.summary in tactic_help()
    assert DEFAULT_TACTIC in TACTICS


def test_tactic_spec_takes_a_name_and_refuses_an_unknown_one():
    assert tactic_spec("surveil") is TACTICS[Tactic.SURVEIL]
    with pytest.raises(ValueError, match="loiter"):
        tactic_spec("loiter")


def test_a_spec_that_avoids_what_it_seeks_is_refused():
    spec = TACTICS[Tactic.COVERT]
    with pytest.raises(ValueError, match="same lines"):
        type(spec)(**{**spec.__dict__, "seeks": spec.avoids})


def test_fields_follow_the_spec_of_each_tactic():
    fields = ObstacleFields(
        ridge_distance_m=np.array([1.0, 2.0]),
        valley_distance_m=np.array([10.0, 20.0]),
        height_above_m=np.array([5.0, 6.0]),
        depth_below_m=np.array([7.0, 8.0]),
    )
    by_kind = {"ridges": fields.ridge_distance_m, "valleys": fields.valley_distance_m}
    for tactic, spec in TACTICS.items():
        assert fields.obstacle_m(tactic) is by_kind[spec.avoids]
        assert fields.preferred_m(tactic) is by_kind[spec.seeks]
        relief = fields.height_above_m if spec.avoids == "ridges" else fields.depth_below_m
        assert fields.relief_m(tactic) is relief
    # the paper's two tactics, as the paper defines them
    assert TACTICS[Tactic.COVERT].avoids == "ridges" and TACTICS[Tactic.COVERT].hides
    assert TACTICS[Tactic.SURVEIL].avoids == "valleys" and not TACTICS[Tactic.SURVEIL].hides


def _code_strings(path: Path) -> list[tuple[int, str]]:
    """String constants and ``Tactic.X`` attributes in `path`, docstrings excluded."""
    tree = ast.parse(path.read_text())
    docstrings = {
        id(node.body[0].value)
        for node in ast.walk(tree)
        if isinstance(node, ast.Module | ast.ClassDef | ast.FunctionDef | ast.AsyncFunctionDef)
        and node.body
        and isinstance(node.body[0], ast.Expr)
        and isinstance(node.body[0].value, ast.Constant)
    }
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Constant) and isinstance(node.value, str):
            if id(node) not in docstrings:
                found.append((node.lineno, node.value))
        elif (
            isinstance(node, ast.Attribute)
            and isinstance(node.value, ast.Name)
            and node.value.id == "Tactic"
        ):
            found.append((node.lineno, f"Tactic.{node.attr}"))
    return found


def test_no_code_outside_planner_tactics_names_a_tactic():
    """Adding a tactic is planner/tactics.py and tests: no other code branches on a name."""
    names = {t.value for t in Tactic} | {f"Tactic.{t.name}" for t in Tactic}
    offenders = []
    for package in ("planner", "service", "mavlink"):
        for path in sorted((ROOT / package).rglob("*.py")):
            if path == ROOT / "planner" / "tactics.py":
                continue
            offenders += [
                f"{path.relative_to(ROOT)}:{line}: {text}"
                for line, text in _code_strings(path)
                if text in names
            ]
    for path in sorted((ROOT / "service" / "web").iterdir()):
        for line, text in enumerate(path.read_text().splitlines(), 1):
            offenders += [
                f"{path.relative_to(ROOT)}:{line}: {name}"
                for name in {t.value for t in Tactic}
                if re.search(rf"[\"']{name}[\"']", text)
            ]
    assert not offenders, "\n".join(offenders)
