"""Benchmark: a 3601 x 3601 1" tile (13 M cells) planned by the CLI, windowed and whole.

The tile is made from ``N00E010.hgt`` (``../shared/data/dem``, 3") by linear
upsampling to 1" cells, written as a deflated int16 GeoTIFF: the size and cell of a 1"
SRTM tile, on real terrain. One covert copter mission 12.7 km long is planned by
``ridgevalley plan`` twice in fresh processes: as a user runs it (the raster read only
around the points) and with ``--whole-raster``. Prints wall time, peak resident memory
(``wait4``'s rusage of that process), the cells read and the path's figures.

Run with ``pytest tests/benchmarks/bench_srtm_1s.py -m bench -s``.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import SHARED_DEM_DIR

pytestmark = [pytest.mark.bench, pytest.mark.timeout(1800)]

TILE = SHARED_DEM_DIR / "N00E010.hgt"
POINTS = ["--start", "10.3,0.5", "--goal", "10.4,0.55"]


def one_arcsecond_tile(out: Path) -> Path:
    """Write the 3601 x 3601 1" GeoTIFF made from the 3" tile; return its path."""
    import rasterio
    from affine import Affine
    from scipy.ndimage import zoom

    with rasterio.open(TILE) as ds:
        z = ds.read(1).astype(np.float32)
    big = zoom(z, 3601 / 1201, order=1)[:3601, :3601]
    path = out / "N00E010_1s.tif"
    step = 1 / 3600
    profile = {
        "driver": "GTiff", "height": 3601, "width": 3601, "count": 1, "dtype": "int16",
        "crs": "EPSG:4326", "transform": Affine(step, 0, 10 - step / 2, 0, -step, 1 + step / 2),
        "compress": "deflate", "tiled": True, "nodata": -32768,
    }  # fmt: skip
    with rasterio.open(path, "w", **profile) as ds:
        ds.write(np.round(big).astype(np.int16), 1)
    return path


def timed_plan(dem: Path, out: Path, *extra: str) -> tuple[float, float]:
    """Run ``ridgevalley plan``; return wall seconds and peak resident memory (GiB)."""
    argv = [sys.executable, "-m", "service.cli", "plan", str(dem), *POINTS]
    argv += ["--tactic", "covert", "--vehicle", "ardupilot-copter", "-o", str(out), "-q", *extra]
    log = out.parent / f"{out.name}.stderr"
    started = time.perf_counter()
    with log.open("w") as stderr:
        child = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=stderr)
        _, status, usage = os.wait4(child.pid, 0)
    wall_s = time.perf_counter() - started
    child.returncode = os.waitstatus_to_exitcode(status)
    assert child.returncode == 0, log.read_text()
    return wall_s, usage.ru_maxrss / 1024**2  # ru_maxrss is in KiB on Linux


@pytest.mark.skipif(not TILE.is_file(), reason=f"{TILE} is absent (../shared is not beside)")
def test_a_one_arcsecond_tile_windowed_and_whole(tmp_path: Path) -> None:
    dem = one_arcsecond_tile(tmp_path)
    print(f'\n3601 x 3601 1" tile from {TILE.name}, covert copter, {" ".join(POINTS)}')
    for name, extra in (("window", ()), ("whole raster", ("--whole-raster",))):
        out = tmp_path / name.replace(" ", "_")
        wall_s, rss_gib = timed_plan(dem, out, *extra)
        report = json.loads((out / "report.json").read_text())
        window = report.get("terrain_window")
        cells = (
            f"{window['size']['rows']} x {window['size']['cols']} cells, "
            f"margin {window['margin_m']:.0f} m"
            if window
            else "3601 x 3601 cells"
        )
        r = report["report"]
        print(
            f"  {name:12s} {wall_s:6.1f} s  {rss_gib:5.2f} GiB peak  ({cells}; scale "
            f"{report['lengths_m']['scale_m']:.0f} m; path {r['length_m'] / 1000:.2f} km, "
            f"TPI {r['mean_relative_height_m']:+.1f} m)"
        )
        assert (window is None) == bool(extra)
