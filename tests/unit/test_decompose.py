"""Non-convex ponds and holes: covered exactly, never leaving the pond or crossing a hole."""

from __future__ import annotations

import math

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from shapely import affinity
from shapely.geometry import LineString, Point, Polygon, box

from gcs.planning.coverage import allowed_area, coverage_ratio, outside_length_m
from gcs.planning.decompose import cell_routes, sweep_cells
from gcs.planning.farm import load_farm
from gcs.planning.plan import PlanParams
from gcs.planning.planner import plan_farm
from gcs.planning.visibility import SafePaths
from tests.conftest import MISSIONS


@st.composite
def ponds_with_holes(draw: st.DrawFn) -> Polygon:
    """Rotated rectangles, optionally notched (L) or bitten (U), with up to four holes."""
    w, h = draw(st.floats(60, 260)), draw(st.floats(40, 200))
    pond = box(0, 0, w, h)
    shape = draw(st.sampled_from(["plain", "L", "U"]))
    if shape == "L":
        pond = pond.difference(
            box(w * draw(st.floats(0.3, 0.7)), h * draw(st.floats(0.3, 0.7)), w + 1, h + 1)
        )
    elif shape == "U":
        a = draw(st.floats(0.2, 0.5))
        pond = pond.difference(box(w * a, h * draw(st.floats(0.3, 0.7)), w * (a + 0.3), h + 1))
    holes: list[Polygon] = []
    for _ in range(draw(st.integers(0, 4))):
        r = draw(st.floats(2, 15))
        c = Point(draw(st.floats(0, w)), draw(st.floats(0, h)))
        hole = (
            c.buffer(r, quad_segs=3)
            if draw(st.booleans())
            else box(c.x - r, c.y - r, c.x + r, c.y + r)
        )
        # Keep holes apart from each other and from the shore (else they split the pond).
        if pond.buffer(-4).contains(hole.buffer(4)) and all(hole.distance(o) > 8 for o in holes):
            holes.append(hole)
    if holes:
        pond = Polygon(pond.exterior, [h.exterior.coords for h in holes])
    pond = affinity.rotate(pond, draw(st.floats(0, 180)), origin=(0, 0))
    return affinity.translate(pond, draw(st.floats(-500, 500)), draw(st.floats(-500, 500)))


@settings(
    max_examples=40, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow]
)
@given(ponds_with_holes(), st.floats(5.0, 20.0))
def test_every_leg_stays_inside_and_coverage_is_at_least_99_5(
    pond: Polygon, swath_m: float
) -> None:
    assert pond.is_valid
    routes = cell_routes(pond, swath_m, 0.0, 20.0)
    assert routes
    for route in routes:
        assert outside_length_m(pond, route.waypoints, swath_m) < 1e-3
        assert coverage_ratio(pond, route.legs, swath_m) >= 0.995
        assert route.length_m > 0 and len(route.waypoints) >= 2


def test_coverage_of_strips_that_abut_exactly_is_not_lost() -> None:
    # GEOS once lost 16 % of this union: 12 strips 5 m apart, 5 m wide, at 1 degree.
    pond = affinity.rotate(box(0, 0, 60, 128), 1.0, origin=(0, 0))
    for route in cell_routes(pond, 5.0, 0.0, 20.0):
        assert coverage_ratio(pond, route.legs, 5.0) >= 0.9999


def test_cells_that_end_on_a_square_holes_edge_do_not_leave_it_uncovered() -> None:
    # The four-cell decomposition around this hole covered only 98.4 %; the planner now puts
    # coverage before length when it chooses.
    pond = Polygon(box(0, 0, 60, 40).exterior, [box(18, 12, 30, 24).exterior.coords])
    for route in cell_routes(pond, 5.0, 0.0, 20.0):
        assert coverage_ratio(pond, route.legs, 5.0) >= 0.995


def test_lines_are_cut_at_a_hole_and_grouped_into_cells() -> None:
    pond = Polygon(box(0, 0, 100, 60).exterior, [box(40, 20, 60, 40).exterior.coords])
    allowed = allowed_area(pond, 10.0)
    spacing, cells, rows = sweep_cells(pond, allowed, 90.0, 10.0)  # lines run east-west
    assert spacing == pytest.approx(10.0)
    assert len(rows) == 6
    assert [len(r) for r in rows] == [1, 1, 2, 2, 1, 1]
    assert len(cells) == 4  # below, left of, right of, and above the hole
    for row in rows:
        for (x0, y0), (x1, y1) in row:
            assert y0 == pytest.approx(y1) and x1 > x0
            assert allowed.buffer(1e-6).covers(
                Polygon([(x0, y0), (x1, y1), (x1, y1 + 1e-9)]).exterior
            )


def test_shortest_path_goes_around_a_hole_by_its_corners() -> None:
    area = Polygon(box(-20, -20, 20, 20).exterior, [box(-1, -1, 1, 1).exterior.coords])
    safe = SafePaths(area)
    assert safe.via((-10, -5), (-10, 5)) == ()
    via = safe.via((-10, 0), (10, 0))
    assert len(via) == 2 and {abs(v[1]) for v in via} == {1.0}
    assert safe.length_m((-10, 0), (10, 0)) == pytest.approx(2 * math.hypot(9, 1) + 2)


@pytest.mark.parametrize(
    "name", ["al_auburn_l_shaped_pond.geojson", "tx_pond_with_island_and_aerator_holes.geojson"]
)
def test_sample_ponds_are_covered_without_leaving_them(name: str) -> None:
    plan = plan_farm(load_farm(MISSIONS / name), PlanParams())
    area = plan.aups[0].areas[0]
    assert area.method == "cells"
    assert "sweeping the hull would take" in area.reason and "outside the pond" in area.reason
    assert area.coverage_ratio >= 0.995
    assert area.outside_length_m < 1e-3
    assert not plan.warnings


@pytest.mark.parametrize(
    "name",
    sorted(p.name for p in MISSIONS.glob("*.geojson")),
)
def test_every_pond_of_every_sample_farm_is_covered_inside(name: str) -> None:
    plan = plan_farm(load_farm(MISSIONS / name), PlanParams())
    for area in plan.aups[0].areas:
        assert area.coverage_ratio >= 0.995, area.pond.name
        assert area.outside_length_m < 1e-3, area.pond.name


def test_a_margin_keeps_the_path_away_from_holes_too() -> None:
    pond = Polygon(box(0, 0, 120, 80).exterior, [box(50, 30, 70, 50).exterior.coords])
    grown_hole = box(47, 27, 73, 53).buffer(-1e-6)
    for route in cell_routes(pond, 10.0, 3.0, 20.0):
        assert LineString(route.waypoints).intersection(grown_hole).length == 0.0
        # The margin is left uncovered on purpose; the inset pond is covered.
        inset = pond.buffer(-3.0, join_style="mitre")
        assert coverage_ratio(inset, route.legs, 10.0) >= 0.995
