"""Shared paths and helpers for the test suite."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
from hypothesis import settings

# Deterministic by default, so CI and every developer see the same examples; explore new ones
# with `pytest --hypothesis-profile=explore`.
settings.register_profile("default", derandomize=True, database=None, print_blob=True)
settings.register_profile("explore", derandomize=False, max_examples=1000)
settings.load_profile("default")

ROOT = Path(__file__).resolve().parent.parent
MISSIONS = ROOT / "missions"
DATA = Path(__file__).resolve().parent / "data"
FARMS = DATA / "farms"
BAD = FARMS / "bad"


def feature(coords: Any, geom_type: str = "Polygon", **props: Any) -> dict[str, Any]:
    """A GeoJSON Feature with the given geometry coordinates."""
    return {
        "type": "Feature",
        "properties": props,
        "geometry": {"type": geom_type, "coordinates": coords},
    }


def collection(*features: dict[str, Any]) -> dict[str, Any]:
    """A GeoJSON FeatureCollection."""
    return {"type": "FeatureCollection", "features": list(features)}


def rect(lon: float, lat: float, dlon: float, dlat: float) -> list[list[list[float]]]:
    """Polygon coordinates of a lon/lat rectangle (counter-clockwise, closed)."""
    ring = [[lon, lat], [lon + dlon, lat], [lon + dlon, lat + dlat], [lon, lat + dlat], [lon, lat]]
    return [ring]


@pytest.fixture
def write_geojson(tmp_path: Path):  # type: ignore[no-untyped-def]
    """Write a GeoJSON object (or raw text) to a file and return its path."""

    def write(doc: Any, name: str = "farm.geojson") -> Path:
        path = tmp_path / name
        path.write_text(doc if isinstance(doc, str) else json.dumps(doc))
        return path

    return write


def read_tlog(path: Path) -> list[Any]:
    """The messages of a .tlog as pymavlink's own reader gives them (MAVLink 2, common dialect),
    each with its raw frame (`get_msgbuf()`) and its timestamp (`_timestamp`, Unix seconds)."""
    import os

    from pymavlink import mavutil

    before, env = mavutil.current_dialect, os.environ.get("MAVLINK20")
    os.environ["MAVLINK20"] = "1"
    mavutil.set_dialect("common")
    try:
        log = mavutil.mavlink_connection(str(path))
        try:
            return list(iter(log.recv_msg, None))
        finally:
            log.close()
    finally:
        if env is None:
            del os.environ["MAVLINK20"]
        else:
            os.environ["MAVLINK20"] = env
        mavutil.set_dialect(before)
