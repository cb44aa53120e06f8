"""Small farms made on the fly, planned with `haucs plan` near a given home."""

from __future__ import annotations

import json
import math
from pathlib import Path

from gcs.cli.main import main


def ring(lat0: float, lon0: float, width_e_m: float, height_n_m: float) -> list[list[float]]:
    """A rectangle from its south-west corner (degrees), as a GeoJSON ring."""
    dlat = height_n_m / 111_000
    dlon = width_e_m / (111_000 * math.cos(math.radians(lat0)))
    return [
        [lon0, lat0],
        [lon0 + dlon, lat0],
        [lon0 + dlon, lat0 + dlat],
        [lon0, lat0 + dlat],
        [lon0, lat0],
    ]


def plan_farm(
    tmp_path: Path,
    stem: str,
    rings: list[list[list[float]]],
    home: tuple[float, float],
    *plan_args: str,
) -> Path:
    """Write a farm of these ponds (P1, P2, ...) and plan it from `home` at 7 m and 5 m/s;
    returns plan.json."""
    tmp_path.mkdir(parents=True, exist_ok=True)
    farm = tmp_path / f"farm-{stem}.geojson"
    farm.write_text(
        json.dumps(
            {
                "type": "FeatureCollection",
                "features": [
                    {
                        "type": "Feature",
                        "properties": {"name": f"P{i + 1}"},
                        "geometry": {"type": "Polygon", "coordinates": [r]},
                    }
                    for i, r in enumerate(rings)
                ],
            }
        )
    )
    out = tmp_path / f"plan-{stem}"
    assert (
        main(
            [
                "plan",
                str(farm),
                "--speed-m-s",
                "5",
                "--alt-m",
                "7",
                "--home",
                f"{home[0]},{home[1]}",
                "--out",
                str(out),
                *plan_args,
            ]
        )
        == 0
    )
    return out / "plan.json"


def plan_pond(
    tmp_path: Path, home: tuple[float, float], width_e_m: float, height_n_m: float, *plan_args: str
) -> Path:
    """One pond 30 m north-east of `home`, 10 m swath; returns plan.json."""
    r = ring(home[0] + 0.0003, home[1] + 0.0003, width_e_m, height_n_m)
    return plan_farm(
        tmp_path, f"{width_e_m:g}x{height_n_m:g}", [r], home, "--swath-m", "10", *plan_args
    )


def rotated_ring(
    lat0: float, lon0: float, length_m: float, width_m: float, azimuth_deg: float
) -> list[list[float]]:
    """A rectangle centred on (lat0, lon0) degrees, its long side ``length_m`` towards
    ``azimuth_deg`` (clockwise from north), as a GeoJSON ring."""
    az = math.radians(azimuth_deg)
    along = (math.cos(az), math.sin(az))  # (north, east)
    across = (-along[1], along[0])
    m_lat = 111_000.0
    m_lon = 111_000.0 * math.cos(math.radians(lat0))
    ring_ = []
    for sa, sc in ((-1, -1), (1, -1), (1, 1), (-1, 1), (-1, -1)):
        n = sa * length_m / 2 * along[0] + sc * width_m / 2 * across[0]
        e = sa * length_m / 2 * along[1] + sc * width_m / 2 * across[1]
        ring_.append([lon0 + e / m_lon, lat0 + n / m_lat])
    return ring_
