"""The independently computed reference facts of the sample farms (data/farms/expected.json)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from gcs.planning.coverage import convex_hull, line_count, min_width, plan_area
from gcs.planning.farm import load_farm
from tests.conftest import FARMS, MISSIONS

EXPECTED = json.loads((FARMS / "expected.json").read_text())["files"]
CASES = [
    (name, k, poly)
    for name, facts in sorted(EXPECTED.items())
    for k, poly in enumerate(facts["polygons"])
]


@pytest.fixture(scope="module")
def farms() -> dict[str, object]:
    return {name: load_farm(MISSIONS / name) for name in EXPECTED}


@pytest.mark.parametrize(("name", "k", "facts"), CASES, ids=[f"{c[0]}:{c[1]}" for c in CASES])
def test_width_azimuth_lines_and_area(name: str, k: int, facts: dict, farms: dict) -> None:  # type: ignore[type-arg]
    pond = farms[name].ponds[k]  # type: ignore[attr-defined]
    assert pond.name == (facts["name"] or "#0")
    cov = plan_area(pond.polygon_m, 10.0, 0.0)
    assert cov.pond_min_width_m == pytest.approx(facts["min_width_m"], abs=1e-3)
    if facts["azimuth_unique"]:
        diff = (cov.min_width.azimuth_deg - facts["min_width_edge_azimuth_deg"] + 90) % 180 - 90
        assert abs(diff) <= 0.05
    assert len(cov.candidates[0][0].lines) == facts["lines_swath_10m"]
    assert (
        len(plan_area(pond.polygon_m, 20.0, 0.0).candidates[0][0].lines) == facts["lines_swath_20m"]
    )
    assert pond.area_m2 == pytest.approx(facts["area_m2"], rel=1e-4, abs=0.05)
    assert (
        len(convex_hull(np.asarray(pond.polygon_m.exterior.coords))) == facts["hull_vertex_count"]
    )


def test_whole_grid_farm_as_one_area() -> None:
    facts = EXPECTED["al_west_alabama_catfish_grid_47_ponds.geojson"]["farm_all_polygons"]
    farm = load_farm(MISSIONS / "al_west_alabama_catfish_grid_47_ponds.geojson")
    pts = np.vstack([np.asarray(p.polygon_m.exterior.coords) for p in farm.ponds])
    hull = convex_hull(pts)
    best = min_width(hull)
    assert len(hull) == facts["hull_vertex_count"]
    assert best.width_m == pytest.approx(facts["min_width_m"], abs=1e-3)
    assert abs((best.azimuth_deg - facts["min_width_edge_azimuth_deg"] + 90) % 180 - 90) <= 0.05
    assert line_count(best.width_m, 10.0) == facts["lines_swath_10m"]
    assert line_count(best.width_m, 20.0) == facts["lines_swath_20m"]
