"""Splitting a farm among AUPs: exact partitions, balanced times, separated altitudes."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st
from shapely import affinity
from shapely.geometry import Polygon, box

from gcs.coverage import convex_hull, min_width
from gcs.export import plan_document, render_files
from gcs.farm import load_farm
from gcs.fleet import imbalance, partition_run, split_polygon
from gcs.planner import PlanParams, plan_farm
from tests.conftest import MISSIONS


@st.composite
def polygons(draw: st.DrawFn) -> Polygon:
    w, h = draw(st.floats(20, 500)), draw(st.floats(20, 500))
    poly = box(0, 0, w, h)
    if draw(st.booleans()):  # an L
        poly = poly.difference(box(w * 0.5, h * 0.5, w + 1, h + 1))
    return affinity.rotate(poly, draw(st.floats(0, 180)), origin=(0, 0))


@settings(max_examples=60, deadline=None)
@given(polygons(), st.integers(2, 5), st.floats(0, 180))
def test_split_pieces_cover_the_polygon_exactly_without_overlap(
    poly: Polygon, parts: int, az: float
) -> None:
    pieces = split_polygon(poly, parts, az)
    assert len(pieces) >= parts
    union = shapely.union_all(pieces)
    assert union.symmetric_difference(poly).area <= 1e-6 * poly.area
    assert sum(p.area for p in pieces) == pytest.approx(poly.area, rel=1e-9)
    for a, b in itertools.combinations(pieces, 2):
        assert a.intersection(b).area <= 1e-6 * poly.area


def test_split_areas_are_equal_or_as_asked() -> None:
    poly = box(0, 0, 300, 100)
    assert [round(p.area) for p in split_polygon(poly, 3, 0.0)] == [10000, 10000, 10000]
    shares = split_polygon(poly, 3, 0.0, shares=[1, 2, 3])
    assert [round(p.area) for p in shares] == [5000, 10000, 15000]


def test_partition_run_is_optimal() -> None:
    rng = np.random.default_rng(5)
    w = rng.uniform(1, 10, 9)

    def cost(i: int, j: int) -> float:
        return float(w[i:j].sum()) + 3.0  # each run pays a transit

    for k in (1, 2, 3, 4):
        runs = partition_run(cost, len(w), k)
        assert runs[0][0] == 0 and runs[-1][1] == len(w) and len(runs) == k
        assert all(a[1] == b[0] for a, b in itertools.pairwise(runs))
        best = min(
            max(cost(i, j) for i, j in itertools.pairwise([0, *cuts, len(w)]))
            for cuts in itertools.combinations(range(1, len(w)), k - 1)
        )
        assert max(cost(i, j) for i, j in runs) == pytest.approx(best)


def test_the_papers_farm_is_split_in_three_each_at_its_own_minimum_width() -> None:
    farm = load_farm(MISSIONS / "paper_wind_case_farm.geojson")
    plan = plan_farm(farm, PlanParams(aups=3))
    assert len(plan.aups) == 3
    areas = [a for aup in plan.aups for a in aup.areas]
    union = shapely.union_all([a.polygon_m for a in areas])
    assert union.symmetric_difference(farm.ponds[0].polygon_m).area < 1.0
    for a in areas:
        own = min_width(convex_hull(shapely.get_coordinates(a.polygon_m)))
        assert a.coverage.min_width.width_m == pytest.approx(own.width_m, abs=1e-6)
        assert a.coverage_ratio >= 0.999 and a.outside_length_m < 1e-3
    assert plan.imbalance < 0.10
    assert imbalance([a.duration_s for a in plan.aups]) == pytest.approx(plan.imbalance)
    # A shared take-off point: the paths meet there, so the AUPs fly on separate layers.
    assert plan.layered and len({a.alt_m for a in plan.aups}) == 3
    doc = plan_document(plan)
    assert doc["fleet"]["aups"] == 3 and doc["fleet"]["altitude_layers"] is True
    files = render_files(plan, doc)
    assert {"aup-1.plan", "aup-2.plan", "aup-3.plan", "aup-3.waypoints"} <= set(files)
    for aup in doc["aups"]:
        alts = {i["z"] for i in aup["items"] if i["kind"] in ("main", "observation", "takeoff")}
        assert alts == {aup["alt_m"]}


@pytest.mark.parametrize(
    ("name", "k"),
    [("lh_farm_60_ponds.geojson", 3), ("al_west_alabama_catfish_grid_47_ponds.geojson", 4)],
)
def test_many_ponds_are_assigned_once_each_with_balanced_times(name: str, k: int) -> None:
    farm = load_farm(MISSIONS / name)
    plan = plan_farm(farm, PlanParams(aups=k))
    names = sorted(a.pond.name for aup in plan.aups for a in aup.areas)
    assert names == sorted(p.name for p in farm.ponds)
    assert plan.imbalance < 0.10
    assert all(len(aup.areas) > 0 for aup in plan.aups)


def test_one_aup_is_unchanged_and_has_no_layers() -> None:
    plan = plan_farm(load_farm(MISSIONS / "fl_fort_pierce_single_pond.geojson"), PlanParams())
    assert len(plan.aups) == 1 and not plan.layered and math.isinf(plan.min_separation_m)
    assert plan.aups[0].alt_m == 7.0
