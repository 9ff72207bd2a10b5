"""Shared fixtures: the real DEMs beside the repository and small synthetic terrains."""

from __future__ import annotations

from pathlib import Path

import pytest

SHARED_DEM_DIR = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "dem"


@pytest.fixture(scope="session")
def shared_dem_dir() -> Path:
    """Folder of the real test DEMs (``../shared/data/dem``); skips when it is absent."""
    if not SHARED_DEM_DIR.is_dir():
        pytest.skip(
            f"real test DEMs not found at {SHARED_DEM_DIR}: they live in ../shared beside "
            "the repository (always present in CI), not in a user's clone"
        )
    return SHARED_DEM_DIR


@pytest.fixture(scope="session")
def shared_dem(shared_dem_dir: Path):  # type: ignore[no-untyped-def]
    """Return a function ``name -> Path`` of one real DEM file; skips when absent."""

    def resolve(name: str) -> Path:
        path = shared_dem_dir / name
        if not path.is_file():
            pytest.skip(f"real test DEM {name} not found in {shared_dem_dir}")
        return path

    return resolve
