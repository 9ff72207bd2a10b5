"""``ridgevalley features`` on a real DEM, through a parser that only has this command."""

from __future__ import annotations

import argparse
import json
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from service.cli.features import FeaturesCliError, register


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="ridgevalley")
    register(parser.add_subparsers(dest="command", required=True))
    return parser


def test_features_writes_rfc7946_geojson(
    shared_dem: Callable[[str], Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    dem = shared_dem("boulder_srtmgl3_3arcsec.asc")
    out = tmp_path / "features.geojson"
    args = _parser().parse_args(
        ["features", str(dem), "-o", str(out), "--crs", "EPSG:4326", "--strength", "20"]
    )
    assert args.handler(args) == 0
    doc = json.loads(out.read_text())
    assert doc["type"] == "FeatureCollection"
    kinds = {f["properties"]["kind"] for f in doc["features"]}
    assert kinds == {"ridge", "valley"}
    coords = np.concatenate([np.array(f["geometry"]["coordinates"]) for f in doc["features"]])
    # [lon, lat]: the tile spans lon -105.82..-105.18, lat 39.83..40.47 (README).
    assert coords[:, 0].min() > -105.82 and coords[:, 0].max() < -105.18
    assert coords[:, 1].min() > 39.83 and coords[:, 1].max() < 40.47
    for f in doc["features"]:
        assert f["properties"]["length_m"] > 0 and f["properties"]["strength"] > 0
    assert "reading terrain" in capsys.readouterr().err  # progress on stderr


@pytest.mark.slow
def test_a_stricter_strength_keeps_fewer_lines(
    shared_dem: Callable[[str], Path], tmp_path: Path
) -> None:
    dem = shared_dem("boulder_srtmgl3_3arcsec.asc")
    counts = []
    for strength in ("10", "40"):
        out = tmp_path / f"f{strength}.geojson"
        args = _parser().parse_args(
            [
                "features",
                str(dem),
                "-o",
                str(out),
                "--crs",
                "EPSG:4326",
                "--strength",
                strength,
                "-q",
            ]
        )
        args.handler(args)
        counts.append(len(json.loads(out.read_text())["features"]))
    assert counts[0] > counts[1] > 0


def test_missing_file_raises_an_error_with_a_code(tmp_path: Path) -> None:
    args = _parser().parse_args(["features", str(tmp_path / "nope.tif"), "-o", "x.geojson"])
    from service.cli.files import FileInputError

    with pytest.raises(FileInputError, match="no such file") as info:
        args.handler(args)
    assert info.value.code == "file_not_found"


def test_error_class_has_a_stable_code() -> None:
    assert FeaturesCliError.code == "no_georeference"
