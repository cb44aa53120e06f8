"""Splitting a farm among AUPs: exact partitions, balanced times, separated altitudes."""

from __future__ import annotations

import itertools
import math
from dataclasses import replace

import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st
from shapely import affinity
from shapely.geometry import Polygon, box

from gcs.core.errors import PlanError
from gcs.planfile.export import plan_document, render_files
from gcs.planfile.missions import mission_items
from gcs.planning.coverage import convex_hull, distance_m, min_width
from gcs.planning.farm import Farm, load_farm
from gcs.planning.fleet import base_order, imbalance, partition_run, split_polygon
from gcs.planning.plan import PlanParams
from gcs.planning.planner import plan_farm
from tests.conftest import MISSIONS, collection, feature, rect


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
    transit = rng.uniform(0, 20, 4)  # each run pays its own AUP's transit

    def cost(r: int, i: int, j: int) -> float:
        return float(w[i:j].sum()) + float(transit[r])

    for k in (1, 2, 3, 4):
        runs = partition_run(cost, len(w), k)
        assert runs[0][0] == 0 and runs[-1][1] == len(w) and len(runs) == k
        assert all(a[1] == b[0] for a, b in itertools.pairwise(runs))
        best = min(
            max(cost(r, i, j) for r, (i, j) in enumerate(itertools.pairwise([0, *cuts, len(w)])))
            for cuts in itertools.combinations(range(1, len(w)), k - 1)
        )
        assert max(cost(r, i, j) for r, (i, j) in enumerate(runs)) == pytest.approx(best)


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(st.floats(-1e3, 1e3), st.floats(-1e3, 1e3)), min_size=1, max_size=8))
def test_base_order_is_a_permutation_and_keeps_a_shared_base_in_order(
    homes: list[tuple[float, float]],
) -> None:
    bases = [(h, h) for h in homes]
    assert sorted(base_order(bases)) == list(range(len(homes)))
    shared = [(homes[0], homes[0])] * len(homes)
    assert base_order(shared) == list(range(len(homes)))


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


_SAMPLE_FARMS = sorted(f.name for f in MISSIONS.glob("*.geojson"))


@pytest.mark.slow
@pytest.mark.parametrize("k", [2, 3, 4])
@pytest.mark.parametrize("name", _SAMPLE_FARMS)
def test_every_sample_farm_splits_with_under_10_percent_imbalance(name: str, k: int) -> None:
    """The planned flight times (take-off to landing, turns included) of K AUPs differ by less
    than 10 % of the longest, single ponds (cut into parts) and many-pond farms alike."""
    plan = plan_farm(load_farm(MISSIONS / name), PlanParams(aups=k))
    durations = [a.duration_s for a in plan.aups]
    assert (max(durations) - min(durations)) / max(durations) < 0.10, durations
    assert plan.imbalance == pytest.approx(imbalance(durations))


def test_one_aup_is_unchanged_and_has_no_layers() -> None:
    plan = plan_farm(load_farm(MISSIONS / "fl_fort_pierce_single_pond.geojson"), PlanParams())
    assert len(plan.aups) == 1 and not plan.layered and math.isinf(plan.min_separation_m)
    assert plan.aups[0].alt_m == 7.0


def _two_cluster_farm(write_geojson) -> tuple:  # type: ignore[no-untyped-def,type-arg]
    """Two groups of four 60 x 45 m ponds, 1.1 km apart (south-west and north-east), and a
    take-off point just outside each group's outer corner (the farm is symmetric under a half
    turn, so the two AUPs' jobs are equal)."""
    dlon, dlat = 60.0 / 98_750.0, 45.0 / 110_850.0
    ponds = []
    for group, cx, cy in (("SW", 0.0, 0.0), ("NE", 1000.0, 500.0)):
        for i, j in itertools.product(range(2), range(2)):
            lon = -80.35 + (cx + 80.0 * i) / 98_750.0
            lat = 27.5 + (cy + 65.0 * j) / 110_850.0
            ponds.append(feature(rect(lon, lat, dlon, dlat), name=f"{group}{i}{j}"))
    farm = load_farm(write_geojson(collection(*ponds)))
    sw = (27.5 - 20.0 / 110_850.0, -80.35 - 20.0 / 98_750.0)
    ne = (27.5 + (500.0 + 110.0 + 20.0) / 110_850.0, -80.35 + (1000.0 + 140.0 + 20.0) / 98_750.0)
    return farm, sw, ne


def _local(farm: Farm, lat_lon: tuple[float, float]) -> tuple[float, float]:
    return farm.georef.point_to_local(lat_lon[1], lat_lon[0])


@pytest.mark.parametrize("mode", ["coverage", "sampling"])
def test_each_aup_takes_the_ponds_next_to_its_own_home(mode: str, write_geojson) -> None:  # type: ignore[no-untyped-def]
    farm, sw, ne = _two_cluster_farm(write_geojson)
    # Given in the other order: AUP 1 starts north-east. Its ponds must follow its home.
    plan = plan_farm(farm, PlanParams(aups=2, homes_lat_lon_deg=(ne, sw), mode=mode))
    names = [sorted(a.pond.name for a in (aup.areas or aup.visits)) for aup in plan.aups]
    assert names == [
        [f"NE{i}{j}" for i in range(2) for j in range(2)],
        [f"SW{i}{j}" for i in range(2) for j in range(2)],
    ]
    for aup, home in zip(plan.aups, (ne, sw), strict=True):
        home_m = _local(farm, home)
        assert distance_m(aup.home_m, home_m) < 1e-6 and distance_m(aup.land_m, home_m) < 1e-6
        # The transit is flown from and to the AUP's own home: recompute the path length.
        inner = [v.point_m for v in aup.visits] or [p for a in aup.areas for p in a.route.waypoints]
        path = [home_m, *inner, home_m]
        assert aup.path_length_m == pytest.approx(
            sum(distance_m(a, b) for a, b in itertools.pairwise(path)), rel=1e-12
        )
    durations = [a.duration_s for a in plan.aups]
    assert plan.imbalance == pytest.approx((max(durations) - min(durations)) / max(durations))
    assert plan.imbalance < 0.02  # the farm is symmetric
    doc = plan_document(plan)
    assert doc["fleet"]["imbalance"] == round(plan.imbalance, 4)
    for aup, home in zip(doc["aups"], (ne, sw), strict=True):
        assert (aup["home"]["lat_deg"], aup["home"]["lon_deg"]) == pytest.approx(home, abs=1e-9)
    assert doc["params"]["homes_lat_lon_deg"] == [list(ne), list(sw)]
    assert doc["params"]["home_lat_lon_deg"] is None  # no single shared home


def test_per_aup_landing_points_are_where_each_aup_lands(write_geojson) -> None:  # type: ignore[no-untyped-def]
    farm, sw, ne = _two_cluster_farm(write_geojson)
    params = PlanParams(aups=2, homes_lat_lon_deg=(sw,), lands_lat_lon_deg=(sw, ne))
    plan = plan_farm(farm, params)
    for aup, land in zip(plan.aups, (sw, ne), strict=True):
        assert distance_m(aup.home_m, _local(farm, sw)) < 1e-6
        assert distance_m(aup.land_m, _local(farm, land)) < 1e-6
        last = mission_items(aup, params, farm.georef)[-1]
        assert last.kind == "land"
        assert abs(last.lat_deg - land[0]) <= 1e-7 and abs(last.lon_deg - land[1]) <= 1e-7


def test_an_aup_from_a_far_home_is_given_less_work_so_times_balance() -> None:
    farm = load_farm(MISSIONS / "lh_farm_60_ponds.geojson")
    union = shapely.union_all([p.polygon_m for p in farm.ponds])
    x0, y0, x1, _ = union.bounds
    near = farm.georef.point_to_geo(x0 - 20.0, y0 - 20.0)
    far = farm.georef.point_to_geo((x0 + x1) / 2, y0 - 2000.0)
    # (A battery for any leg: from 2 km away a 25 min one could not reach every line.)
    params = PlanParams(aups=2, homes_lat_lon_deg=((near[1], near[0]), (far[1], far[0])),
                        endurance_s=1e5)  # fmt: skip
    plan = plan_farm(farm, params)
    # Work = the coverage routes themselves, without the transit from and to home.
    work = [sum(a.route.length_m for a in aup.areas) for aup in plan.aups]
    transit = [aup.path_length_m - w for aup, w in zip(plan.aups, work, strict=True)]
    assert transit[1] > transit[0] + 2 * 1500.0  # ~2 km each way farther
    assert work[1] < work[0]
    assert plan.imbalance < 0.10


def test_a_wrong_count_of_homes_or_landings_is_refused() -> None:
    home = (37.7, -89.46)
    with pytest.raises(PlanError, match="--home is given 2 times for aups=3; fix: give --home"):
        PlanParams(aups=3, homes_lat_lon_deg=(home, home))
    with pytest.raises(PlanError, match=r"--land is given 3 times for aups=2"):
        PlanParams(aups=2, lands_lat_lon_deg=(home, home, home))
    with pytest.raises(PlanError, match="home_lat_lon_deg and homes_lat_lon_deg are both given"):
        PlanParams(home_lat_lon_deg=home, homes_lat_lon_deg=((37.71, -89.45),))
    shorthand = PlanParams(home_lat_lon_deg=home)
    assert shorthand.homes_lat_lon_deg == (home,)
    assert replace(shorthand, aups=2).homes_lat_lon_deg == (home,)
