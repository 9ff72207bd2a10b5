"""Tactics: which lines a route seeks and avoids, its cost terms, its labels and colour.

A tactic is declared once, here: a member of :class:`Tactic` and its :class:`TacticSpec`
in :data:`TACTICS`. Everything else reads it from there: the cost the planner minimises
(``planner.pipeline._tactical_cost``), the picture's legend, the CLI's ``--tactic``
choices, the API's enum and ``GET /v1/tactics``, and the web page's controls. Adding a
tactic is a member, its spec, and tests.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum
from typing import Literal

LineKind = Literal["ridges", "valleys"]
"""A kind of terrain line (:class:`planner.types.FeatureLines`)."""


class Tactic(StrEnum):
    """A tactic: which terrain lines a route follows (``TACTICS`` describes each)."""

    COVERT = "covert"  # keep to the valleys: ridges repel
    SURVEIL = "surveil"  # keep to the ridges: valleys repel


@dataclass(frozen=True, kw_only=True)
class TacticSpec:
    """Everything that makes a tactic what it is.

    Attributes
    ----------
    tactic : Tactic
        Its name on the wire and the command line.
    label : str
        Its name for people (legends, controls).
    summary : str
        One line: what a route of this tactic does.
    avoids, seeks : {"ridges", "valleys"}
        The lines whose geodesic distance field repels the route (``rho_o``, the
        obstacle potential) and the lines it is pulled to (the preference term). The
        relief a crossing shows follows from `avoids`: the height above the
        surroundings where ridges are avoided, the depth below them where valleys are.
    hides : bool
        Whether the route's cost adds exposure: the given observers' sight and the
        tile's visibility index (:class:`planner.params.ExposureParams`). Only a route
        that means to stay unseen pays for being seen.
    path_colour : str
        The route's colour in pictures and on the web page (``#rrggbb``).
    """

    tactic: Tactic
    label: str
    summary: str
    avoids: LineKind
    seeks: LineKind
    hides: bool
    path_colour: str

    def __post_init__(self) -> None:
        if self.avoids == self.seeks:
            raise ValueError(f"tactic {self.tactic} avoids and seeks the same lines")


TACTICS: dict[Tactic, TacticSpec] = {
    Tactic.COVERT: TacticSpec(
        tactic=Tactic.COVERT,
        label="Covert",
        summary="keep to the valleys, off the ridges and out of sight",
        avoids="ridges",
        seeks="valleys",
        hides=True,
        path_colour="#ffd60a",  # yellow with a black casing reads on the whole ramp
    ),
    Tactic.SURVEIL: TacticSpec(
        tactic=Tactic.SURVEIL,
        label="Surveil",
        summary="keep to the ridges, where the view is",
        avoids="valleys",
        seeks="ridges",
        hides=False,
        path_colour="#ffd60a",
    ),
}
"""The spec of every tactic, in the order they are offered."""


DEFAULT_TACTIC = Tactic.COVERT
"""The tactic of a request that names none."""


def tactic_help() -> str:
    """One line per tactic for a command's help: ``name: summary``."""
    return "; ".join(f"{spec.tactic.value}: {spec.summary}" for spec in TACTICS.values())


def tactic_spec(tactic: Tactic | str) -> TacticSpec:
    """Return the spec of `tactic` (a member or its name).

    Raises
    ------
    ValueError
        `tactic` names no tactic.
    """
    return TACTICS[Tactic(tactic)]
