"""The real DEMs the benchmarks measure on: the embedded demo and the shared ones."""

from __future__ import annotations

from pathlib import Path

from planner import read_terrain
from planner.types import Terrain


def shipped_terrains(shared_dem_dir: Path, *, with_srtm_tile: bool) -> dict[str, Terrain]:
    """The demo DEM, then those of the shared DEMs that are there (N00E010 on request)."""
    from matplotlib import cbook

    demo = Path(cbook.get_sample_data("jacksboro_fault_dem.npz", asfileobj=False))
    out = {"jacksboro (demo)": read_terrain(demo.read_bytes(), name=demo.name)}
    names: list[tuple[str, str | None]] = [
        ("srtm_bigtujunga30m_utm11.tif", None),
        ("boulder_srtmgl3_3arcsec.asc", "EPSG:4326"),
    ]
    if with_srtm_tile:
        names.append(("N00E010.hgt", None))
    for name, crs in names:
        path = shared_dem_dir / name
        if path.is_file():
            out[name] = read_terrain(path.read_bytes(), name=name, crs=crs)
    return {k: v for k, v in out.items() if isinstance(v, Terrain)}
