"""Whole-farm planning: entry and exit, visiting order, the 60-pond farm's golden summary."""

from __future__ import annotations

import itertools
import json
import math
import os
from pathlib import Path

import pytest
from shapely.geometry import Polygon

from gcs.core.errors import PlanError
from gcs.planning.coverage import distance_m, outside_length_m, plan_area
from gcs.planning.farm import load_farm
from gcs.planning.plan import PlanParams
from gcs.planning.planner import plan_farm
from gcs.planning.routing import best_routes, visit_order
from tests.conftest import DATA, MISSIONS, feature

GOLDEN = DATA / "golden" / "lh_farm_60_summary.json"


def summary(plan) -> dict:  # type: ignore[no-untyped-def,type-arg]
    aup = plan.aups[0]
    return {
        "areas": [
            {
                "name": a.pond.name,
                "lines": len(a.route.lines),
                "min_width_m": round(a.coverage.pond_min_width_m, 3),
                "sweep_azimuth_deg": round(a.route.azimuth_deg, 2),
                "method": a.method,
            }
            for a in aup.areas
        ],
        "lines": sum(len(a.route.lines) for a in aup.areas),
        "path_length_m": round(aup.path_length_m),
    }


def test_the_real_60_pond_farm_plans_cleanly_and_matches_its_golden_summary() -> None:
    farm = load_farm(MISSIONS / "lh_farm_60_ponds.geojson")
    plan = plan_farm(farm, PlanParams(swath_m=10.0))
    got = summary(plan)
    assert sorted(a["name"] for a in got["areas"]) == sorted(p.name for p in farm.ponds)
    assert all(a.coverage_ratio >= 0.999 for a in plan.aups[0].areas)
    if os.environ.get("HAUCS_UPDATE_GOLDEN"):
        GOLDEN.parent.mkdir(parents=True, exist_ok=True)
        GOLDEN.write_text(json.dumps(got, indent=1) + "\n")
    want = json.loads(GOLDEN.read_text())
    assert got["areas"] == want["areas"]
    assert got["lines"] == want["lines"]
    assert got["path_length_m"] == pytest.approx(want["path_length_m"], abs=1.0)


def test_single_pond_entry_and_exit_minimise_algorithm_1_cost() -> None:
    farm = load_farm(MISSIONS / "fl_fort_pierce_single_pond.geojson")
    pond = farm.ponds[0]
    x0, y0, x1, y1 = pond.polygon_m.bounds
    for home, land in [((x0 - 50, y0 - 50), (x1 + 80, y1 + 10)), ((x1 + 5, y0), (x1 + 5, y0))]:
        home_ll = farm.georef.point_to_geo(*home)
        land_ll = farm.georef.point_to_geo(*land)
        params = PlanParams(
            home_lat_lon_deg=(home_ll[1], home_ll[0]), land_lat_lon_deg=(land_ll[1], land_ll[0])
        )
        plan = plan_farm(farm, params)
        aup = plan.aups[0]
        cov = plan_area(pond.polygon_m, params.swath_m, 0.0)
        brute = min(
            distance_m(aup.home_m, r.entry) + r.length_m + distance_m(r.exit, aup.land_m)
            for group in cov.candidates
            for r in group
        )
        assert aup.path_length_m == pytest.approx(brute, rel=1e-9)
        assert distance_m(aup.home_m, home) < 1e-6 and distance_m(aup.land_m, land) < 1e-6


def _squares(n: int) -> list:  # type: ignore[type-arg]
    return [
        Polygon([(x, y), (x + 60, y), (x + 60, y + 45), (x, y + 45)])
        for x, y in [(0, 0), (200, 30), (90, 170), (260, 220), (-120, 140)][:n]
    ]


@pytest.mark.parametrize("n", [2, 3, 4])
def test_route_choice_is_exact_for_the_order(n: int) -> None:
    covs = [plan_area(p, 10.0, 0.0) for p in _squares(n)]
    start, end = (-50.0, -50.0), (300.0, 0.0)
    options = [[r for g in c.candidates for r in g] for c in covs]
    chosen = best_routes(options, start, end)

    def cost(routes) -> float:  # type: ignore[no-untyped-def]
        pts = [start]
        total = 0.0
        for r in routes:
            total += distance_m(pts[-1], r.entry) + r.length_m
            pts.append(r.exit)
        return total + distance_m(pts[-1], end)

    assert cost(chosen) == pytest.approx(
        min(cost(c) for c in itertools.product(*options)), rel=1e-12
    )


def test_visit_order_is_a_permutation_no_longer_than_any_2opt_move() -> None:
    pts = [(math.cos(k * 2.4) * 500 + k * 7, math.sin(k * 1.7) * 400) for k in range(25)]
    start, end = (0.0, -600.0), (0.0, -600.0)
    order = visit_order(pts, start, end)
    assert sorted(order) == list(range(25))
    tour = [start, *[pts[i] for i in order], end]

    def length(t) -> float:  # type: ignore[no-untyped-def]
        return sum(distance_m(a, b) for a, b in itertools.pairwise(t))

    base = length(tour)
    for i in range(1, 25):
        for j in range(i + 1, 26):
            assert length(tour[:i] + tour[i : j + 1][::-1] + tour[j + 1 :]) >= base - 1e-6


def test_a_hull_sweep_that_leaves_a_non_convex_pond_is_not_chosen() -> None:
    plan = plan_farm(load_farm(MISSIONS / "al_auburn_l_shaped_pond.geojson"), PlanParams())
    area = plan.aups[0].areas[0]
    hull = plan_area(area.pond.polygon_m, 10.0, 0.0)
    hull_route = min((r for g in hull.candidates for r in g), key=lambda r: r.length_m)
    assert outside_length_m(area.pond.polygon_m, hull_route.waypoints, 10.0) > 100.0
    assert area.method == "cells" and area.outside_length_m < 1e-3


@pytest.mark.parametrize(
    ("kwargs", "words"),
    [
        ({"aups": 0}, "aups: 0; must be within 1..50 AUPs; fix: give aups within 1..50"),
        ({"swath_m": -1.0}, "swath_m: -1; the width of the strip one line covers must be > 0"),
        ({"alt_m": 500.0}, "alt_m: 500; must be in (0, 120] m: 120 m above ground is the ceiling"),
        ({"speed_m_s": float("nan")}, "speed_m_s: nan; is not a finite number"),
        ({"flavour": "inav"}, "flavour='inav'"),
        ({"home_lat_lon_deg": (127.5, -80.35)}, "home=127.5,-80.35 is not LAT,LON"),
        ({"observation_points": -1}, "observation_points: -1; a count of way-points"),
    ],
)
def test_bad_parameters_are_refused_clearly(kwargs: dict, words: str) -> None:  # type: ignore[type-arg]
    with pytest.raises(PlanError, match=words.replace("(", r"\(")):
        PlanParams(**kwargs)


def test_home_far_from_the_farm_is_refused() -> None:
    farm = load_farm(MISSIONS / "fl_fort_pierce_single_pond.geojson")
    with pytest.raises(PlanError) as info:
        plan_farm(farm, PlanParams(home_lat_lon_deg=(27.0, -80.0)))
    assert str(info.value) == (
        "home: 27,-80; 68.1 km from the farm, more than 5 km; fix: give --home LAT,LON at the "
        "farm (latitude first)"
    )


def test_a_home_given_lon_lat_is_refused_naming_the_swap() -> None:
    farm = load_farm(MISSIONS / "fl_fort_pierce_single_pond.geojson")
    with pytest.raises(PlanError) as info:
        plan_farm(farm, PlanParams(land_lat_lon_deg=(-80.3588, 27.5253)))
    assert str(info.value).endswith(
        "from the farm, more than 5 km, but 27.5253,-80.3588 is at the farm: LON,LAT was given; "
        "fix: give --land 27.5253,-80.3588 (LAT,LON, latitude first)"
    )


def test_a_farm_written_lat_lon_is_named_when_the_home_is_right(tmp_path: Path) -> None:
    # A pond in Nigeria (lon 8.52, lat 9.07) written [lat, lon]: both numbers are plausible, so
    # the file loads, 150 km off; the real home gives the swap away.
    lat, lon = 9.07, 8.52
    ring = [[lat, lon], [lat + 0.002, lon], [lat + 0.002, lon + 0.002], [lat, lon + 0.002]]
    path = tmp_path / "ng.geojson"
    path.write_text(json.dumps(feature([[*ring, ring[0]]])))
    farm = load_farm(path)
    with pytest.raises(PlanError) as info:
        plan_farm(farm, PlanParams(home_lat_lon_deg=(lat, lon)))
    assert str(info.value).endswith(
        "km from the farm, more than 5 km, but swapping either its numbers (8.52,9.07) or those "
        "of every position of the farm file would put it at the farm; fix: give --home 8.52,9.07 "
        f"if that is the point (LAT,LON, latitude first), else write {path}'s positions as "
        "[lon, lat] (RFC 7946)"
    )
    # The Florida farm written [lat, lon] loads only as polar: then the farm is named alone.
    lat, lon = 27.5253, -80.3588
    ring = [[lat, lon], [lat, lon + 0.002], [lat + 0.0018, lon + 0.002], [lat, lon]]
    path.write_text(json.dumps(feature([ring])))
    with pytest.raises(PlanError) as info:
        plan_farm(load_farm(path, allow_polar=True), PlanParams(home_lat_lon_deg=(lat, lon)))
    assert str(info.value).endswith(
        "but it is at the farm read with each position's numbers the other way round: the farm "
        f"file looks written [lat, lon]; fix: write {path}'s positions as [lon, lat] (RFC 7946)"
    )
