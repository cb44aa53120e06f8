"""The exact planner against brute force, on random convex polygons and awkward families."""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from shapely.geometry import Polygon

from gcs.core.errors import PlanError
from gcs.planning.coverage import (
    antipodal_pairs,
    convex_hull,
    coverage_ratio,
    edge_widths,
    line_count,
    min_width,
    observation_points,
    plan_area,
    route_options,
    sweep_lines,
)

SETTINGS = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def brute_widths(hull: np.ndarray) -> list[tuple[float, float]]:
    """(width, azimuth) across every edge: max distance of any vertex from the edge's line."""
    out = []
    n = len(hull)
    for i in range(n):
        a, b = hull[i], hull[(i + 1) % n]
        e = b - a
        d = max(abs(e[0] * (v[1] - a[1]) - e[1] * (v[0] - a[0])) for v in hull) / math.hypot(*e)
        out.append((d, math.degrees(math.atan2(e[0], e[1])) % 180.0))
    return out


def brute_antipodal(hull: np.ndarray, tol: float) -> set[tuple[int, int]]:
    """Pairs whose normal cones overlap when one is turned by pi (parallel supporting lines)."""
    n = len(hull)
    edges = np.roll(hull, -1, axis=0) - hull
    normal = np.arctan2(edges[:, 1], edges[:, 0]) - math.pi / 2  # outward normal of edge k
    start = np.roll(normal, 1)  # vertex i's cone runs from edge i-1's normal to edge i's
    width = (normal - start) % (2 * math.pi)
    pairs = set()
    for i in range(n):
        for j in range(i + 1, n):
            d = (start[j] + math.pi - start[i]) % (2 * math.pi)
            if d <= width[i] + tol or d >= 2 * math.pi - width[j] - tol:
                pairs.add((i, j))
    return pairs


def rotate(points: np.ndarray, angle_rad: float, shift: tuple[float, float]) -> np.ndarray:
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return points @ np.array([[c, s], [-s, c]]) + np.asarray(shift)


@st.composite
def convex_polygons(draw: st.DrawFn) -> np.ndarray:
    """Hulls of random points, rectangles, regular polygons (parallel edges) and slivers."""
    kind = draw(st.sampled_from(["random", "rectangle", "regular", "sliver", "trapezoid"]))
    scale = draw(st.floats(1.0, 3000.0))
    if kind == "random":
        n = draw(st.integers(3, 40))
        pts = np.array(
            draw(st.lists(st.tuples(st.floats(-1, 1), st.floats(-1, 1)), min_size=n, max_size=n))
        )
        assume(Polygon(pts).convex_hull.area > 1e-3)
    elif kind == "rectangle":
        w = draw(st.floats(0.02, 1.0))
        pts = np.array([[0, 0], [1, 0], [1, w], [0, w]], dtype=float)
    elif kind == "regular":
        n = draw(st.integers(3, 24))
        t = np.arange(n) * 2 * math.pi / n
        pts = np.column_stack([np.cos(t), np.sin(t)])
    elif kind == "sliver":
        w = draw(st.floats(1e-3, 2e-2))
        pts = np.array([[0, 0], [1, 0.3 * w], [0.6, w], [0.1, 0.8 * w]], dtype=float)
    else:
        top = draw(st.floats(0.05, 0.95))
        pts = np.array([[0, 0], [1, 0], [0.5 + top / 2, 0.6], [0.5 - top / 2, 0.6]], dtype=float)
    angle = draw(st.floats(0, 2 * math.pi))
    shift = (draw(st.floats(-5000, 5000)), draw(st.floats(-5000, 5000)))
    return rotate(pts * scale, angle, shift)


@SETTINGS
@given(convex_polygons())
def test_min_width_and_direction_equal_brute_force(points: np.ndarray) -> None:
    hull = convex_hull(points)
    best = min_width(hull)
    brute = brute_widths(hull)
    w_min = min(w for w, _ in brute)
    scale = float(np.ptp(hull, axis=0).max())
    assert best.width_m == pytest.approx(w_min, rel=1e-9, abs=1e-9 * scale)
    tied = [az for w, az in brute if w <= w_min + 1e-7 * scale]
    assert min(abs((best.azimuth_deg - az + 90) % 180 - 90) for az in tied) < 1e-6
    ours = sorted(w.width_m for w in edge_widths(hull))
    assert ours == pytest.approx(sorted(w for w, _ in brute), rel=1e-9, abs=1e-9 * scale)


@SETTINGS
@given(convex_polygons())
def test_antipodal_pairs_are_the_shamos_set(points: np.ndarray) -> None:
    hull = convex_hull(points)
    ours = antipodal_pairs(hull)
    assert brute_antipodal(hull, 1e-12) <= ours <= brute_antipodal(hull, 1e-6)
    # Shamos: a convex n-gon has at most 3n/2 antipodal pairs.
    assert len(ours) <= 3 * len(hull) // 2


@SETTINGS
@given(convex_polygons(), st.floats(0, 2 * math.pi), st.floats(-1e4, 1e4), st.floats(-1e4, 1e4))
def test_width_is_invariant_under_rotation_and_translation(
    points: np.ndarray, angle: float, dx: float, dy: float
) -> None:
    hull = convex_hull(points)
    moved = convex_hull(rotate(points, angle, (dx, dy)))
    scale = float(np.ptp(hull, axis=0).max())
    assert min_width(moved).width_m == pytest.approx(min_width(hull).width_m, abs=1e-8 * scale)


@SETTINGS
@given(convex_polygons(), st.floats(0.3, 80.0))
def test_lines_count_spacing_coverage_and_containment(points: np.ndarray, lines: float) -> None:
    hull = convex_hull(points)
    pond = Polygon(hull)
    w = min(b for b, _ in brute_widths(hull))
    swath_m = w / lines
    assume(abs(w / swath_m - round(w / swath_m)) > 1e-6)
    cov = plan_area(pond, swath_m, 0.0)
    sweep = cov.candidates[0][0]
    assert len(sweep.lines) == max(1, math.ceil(w / swath_m))
    assert sweep.spacing_m <= swath_m * (1 + 1e-12)
    # Every line runs parallel to the sweep direction, stacked evenly across the width.
    u = np.array(
        [math.sin(math.radians(sweep.azimuth_deg)), math.cos(math.radians(sweep.azimuth_deg))]
    )
    nrm = np.array([-u[1], u[0]])
    offsets = []
    for p0, p1 in sweep.lines:
        d = np.subtract(p1, p0)
        length = float(np.hypot(*d))
        if length > 1e-6 * w:
            assert abs(float(u[0] * d[1] - u[1] * d[0])) <= 1e-7 * length
        offsets.append(float(np.dot(p0, nrm)))
    offsets = sorted(offsets)
    gaps = np.diff(offsets)
    if len(gaps):
        assert np.allclose(gaps, sweep.spacing_m, rtol=1e-6, atol=1e-9 * w)
    lo = min(float(np.dot(v, nrm)) for v in hull)
    hi = max(float(np.dot(v, nrm)) for v in hull)
    assert offsets[0] - lo == pytest.approx(sweep.spacing_m / 2, rel=1e-6, abs=1e-9 * w)
    assert hi - offsets[-1] == pytest.approx(sweep.spacing_m / 2, rel=1e-6, abs=1e-9 * w)
    # Independent coverage: union of strips intersected with the pond.
    assert coverage_ratio(pond, sweep.lines, swath_m) >= 0.999
    # Way-points stay within half a strip of the area (the end of a strip must reach corners).
    allowed = pond.buffer(sweep.spacing_m / 2 + 1e-6 * (1 + w))
    for route in cov.candidates[0]:
        assert shapely.covers(allowed, shapely.points(np.asarray(route.waypoints))).all()


def test_line_count_rule() -> None:
    assert line_count(198.0, 10.0) == 20
    assert line_count(198.0, 20.0) == 10
    assert line_count(200.0, 10.0) == 20  # an exact multiple needs no extra line
    assert line_count(3.0, 10.0) == 1
    with pytest.raises(PlanError, match="swath_m=0 must be"):
        line_count(10.0, 0.0)


def test_corners_between_lines_are_covered() -> None:
    # A triangle: the tip pokes out beyond any line's centre; lines must still reach it.
    tri = Polygon([(0, 0), (100, 0), (50, 37)])
    cov = plan_area(tri, 10.0, 0.0)
    assert coverage_ratio(tri, cov.candidates[0][0].lines, 10.0) == pytest.approx(1.0, abs=1e-9)


def test_route_options_fly_every_line_once_alternating() -> None:
    rect = Polygon([(0, 0), (100, 0), (100, 40), (0, 40)])
    hull = convex_hull(np.asarray(rect.exterior.coords))
    sweep = sweep_lines(rect, hull, min_width(hull), 10.0)
    options = route_options(sweep)
    assert len(options) == 4
    entries = {tuple(np.round(o.entry, 6)) for o in options}
    assert len(entries) == 4  # both ends of the first and of the last line
    for o in options:
        assert len(o.waypoints) == 2 * len(sweep.lines)
        assert o.length_m == pytest.approx(4 * 100 + 3 * 10)


def test_margin_shrinks_the_width_and_too_much_margin_is_refused() -> None:
    rect = Polygon([(0, 0), (100, 0), (100, 40), (0, 40)])
    cov = plan_area(rect, 10.0, 5.0)
    assert cov.min_width.width_m == pytest.approx(30.0)
    assert cov.pond_min_width_m == pytest.approx(40.0)
    assert len(cov.candidates[0][0].lines) == 3
    with pytest.raises(PlanError, match="margin_m: 20; leaves nothing to cover"):
        plan_area(rect, 10.0, 20.0)


def test_observation_points_are_evenly_spaced_between_main_points() -> None:
    pts = observation_points([(0.0, 0.0), (50.0, 0.0), (50.0, 10.0)], 4)
    kinds = [k for _, k in pts]
    assert kinds == ["main"] + ["observation"] * 4 + ["main"] + ["observation"] * 4 + ["main"]
    assert [p for p, _ in pts[:6]] == [(0, 0), (10, 0), (20, 0), (30, 0), (40, 0), (50, 0)]
    assert observation_points([(0.0, 0.0), (1.0, 0.0)], 0) == (
        ((0.0, 0.0), "main"),
        ((1.0, 0.0), "main"),
    )


def test_ties_in_line_count_are_broken_by_flight_length() -> None:
    # A 100 x 98 rectangle: both directions need 10 lines of 10 m; the long-line direction
    # (fewer, longer legs between lines is not better here) is decided by total length.
    rect = Polygon([(0, 0), (100, 0), (100, 98), (0, 98)])
    cov = plan_area(rect, 10.0, 0.0)
    assert len(cov.candidates) == 2
    lengths = sorted(min(r.length_m for r in group) for group in cov.candidates)
    assert lengths[0] <= lengths[1]
