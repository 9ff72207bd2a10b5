"""``/v1/tactics``: the tactics the planner offers, from their one declaration."""

from __future__ import annotations

from fastapi import APIRouter

from service.schemas import TacticList, tactics_public

router = APIRouter(prefix="/tactics", tags=["tactics"])


@router.get("")
def list_tactics() -> TacticList:
    """List every tactic: what it seeks and avoids, whether it hides, its label and colour."""
    return tactics_public()
