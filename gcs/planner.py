"""From a validated farm and the planning inputs to a flight plan for one AUP.

Every pond is an area covered by its own minimum-width BFP (``gcs.coverage``). The AUP visits the
areas in a short order from take-off to landing: nearest neighbour over the area centres, improved
by 2-opt, and then, for that order, an exact dynamic programme over every area's candidate routes
(tied directions x four entries) that minimises the whole flight: transit from take-off, the lines,
transit between areas, and transit to landing (the paper's Algorithm 1 cost, lines first).
"""

from __future__ import annotations

import itertools
import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from gcs.coverage import (
    XY,
    AreaCoverage,
    AreaRoute,
    coverage_ratio,
    distance_m,
    observation_points,
    outside_length_m,
    plan_area,
)
from gcs.errors import PlanError
from gcs.farm import Farm, Pond

log = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class PlanParams:
    """Planning inputs, with units. Defaults suit a HAUCS-class AUP (7 m, 5 m/s, 10 m swath)."""

    swath_m: float = 10.0
    margin_m: float = 0.0
    alt_m: float = 7.0
    speed_m_s: float = 5.0
    climb_m_s: float = 1.5
    observation_points: int = 4
    aups: int = 1
    flavour: str = "px4"
    home_lat_lon_deg: tuple[float, float] | None = None
    land_lat_lon_deg: tuple[float, float] | None = None
    acceptance_radius_m: float = 1.0

    def __post_init__(self) -> None:
        checks: list[tuple[str, float, bool, str]] = [
            ("swath_m", self.swath_m, self.swath_m > 0, "must be > 0 (the sensor's strip width)"),
            ("margin_m", self.margin_m, self.margin_m >= 0, "must be >= 0"),
            ("alt_m", self.alt_m, 0 < self.alt_m <= 120, "must be in (0, 120] m"),
            ("speed_m_s", self.speed_m_s, 0 < self.speed_m_s <= 30, "must be in (0, 30] m/s"),
            ("climb_m_s", self.climb_m_s, 0 < self.climb_m_s <= 10, "must be in (0, 10] m/s"),
            ("acceptance_radius_m", self.acceptance_radius_m, self.acceptance_radius_m > 0, "> 0"),
        ]
        for name, value, ok, rule in checks:
            if not (math.isfinite(value) and ok):
                raise PlanError(f"{name}={value:g} {rule}")
        if self.observation_points < 0:
            raise PlanError(f"observation_points={self.observation_points} must be >= 0")
        if self.aups != 1:
            raise PlanError(
                f"aups={self.aups}: splitting a farm among several AUPs is not available yet; "
                "use --aups 1"
            )
        if self.flavour not in ("px4", "ardupilot"):
            raise PlanError(f"flavour={self.flavour!r} must be 'px4' or 'ardupilot'")
        for name, ll in (("home", self.home_lat_lon_deg), ("land", self.land_lat_lon_deg)):
            if ll is not None and not (abs(ll[0]) <= 90 and abs(ll[1]) <= 180):
                raise PlanError(
                    f"{name}={ll[0]:g},{ll[1]:g} is not LAT,LON in degrees; "
                    f"fix: give --{name} LAT,LON with latitude first"
                )


@dataclass(frozen=True, slots=True)
class AreaPlan:
    """One pond's coverage as flown: the chosen route with its figures."""

    area_id: str
    pond: Pond
    coverage: AreaCoverage
    route: AreaRoute
    waypoints: tuple[tuple[XY, str], ...]  # main and observation points, in flight order
    coverage_ratio: float
    outside_length_m: float
    method: str  # "convex" or "hull"
    warnings: tuple[str, ...]


@dataclass(frozen=True, slots=True)
class AupPlan:
    """The plan of one AUP: take-off, areas in order, landing."""

    name: str
    sysid: int
    home_m: XY
    land_m: XY
    areas: tuple[AreaPlan, ...]
    path_length_m: float
    duration_s: float


@dataclass(frozen=True, slots=True)
class FarmPlan:
    """The whole plan."""

    farm: Farm
    params: PlanParams
    aups: tuple[AupPlan, ...]
    warnings: tuple[str, ...] = field(default=())


def plan_farm(farm: Farm, params: PlanParams) -> FarmPlan:
    """Plan coverage of every pond for one AUP, from take-off to landing."""
    geo = farm.georef
    if params.home_lat_lon_deg is None:
        home = farm.ponds[0].polygon_m.exterior.coords[0]
        home_m: XY = (float(home[0]), float(home[1]))
    else:
        home_m = geo.point_to_local(params.home_lat_lon_deg[1], params.home_lat_lon_deg[0])
    land_m = (
        home_m
        if params.land_lat_lon_deg is None
        else geo.point_to_local(params.land_lat_lon_deg[1], params.land_lat_lon_deg[0])
    )
    _check_near_farm(farm, "home", home_m)
    _check_near_farm(farm, "land", land_m)
    coverages = []
    for pond in farm.ponds:
        try:
            coverages.append(plan_area(pond.polygon_m, params.swath_m, params.margin_m))
        except PlanError as exc:
            raise PlanError(f"pond {pond.name!r}: {exc}") from None
    order = visit_order([_centre(c) for c in coverages], home_m, land_m)
    routes = best_routes([coverages[i] for i in order], home_m, land_m)
    areas = []
    warnings: list[str] = []
    for k, (i, route) in enumerate(zip(order, routes, strict=True)):
        area = _area_plan(farm.ponds[i], coverages[i], route, params, f"A{k + 1}")
        areas.append(area)
        warnings.extend(area.warnings)
    path = [home_m] + [p for a in areas for p in a.route.waypoints] + [land_m]
    length = float(sum(distance_m(a, b) for a, b in itertools.pairwise(path)))
    duration = length / params.speed_m_s + 2.0 * params.alt_m / params.climb_m_s
    aup = AupPlan("aup-1", 1, home_m, land_m, tuple(areas), length, duration)
    return FarmPlan(farm, params, (aup,), tuple(warnings))


def _check_near_farm(farm: Farm, what: str, point_m: XY) -> None:
    x0, y0, x1, y1 = farm.ponds[0].polygon_m.bounds
    for p in farm.ponds[1:]:
        b = p.polygon_m.bounds
        x0, y0, x1, y1 = min(x0, b[0]), min(y0, b[1]), max(x1, b[2]), max(y1, b[3])
    gap = math.hypot(
        max(x0 - point_m[0], 0, point_m[0] - x1), max(y0 - point_m[1], 0, point_m[1] - y1)
    )
    if gap > 5_000.0:
        raise PlanError(
            f"{what} is {gap / 1000:.1f} km from the farm; fix: give --{what} LAT,LON at the farm "
            "(latitude first)"
        )


def _centre(c: AreaCoverage) -> XY:
    p = c.flight_area_m.centroid
    return (float(p.x), float(p.y))


def _area_plan(
    pond: Pond, cov: AreaCoverage, route: AreaRoute, params: PlanParams, area_id: str
) -> AreaPlan:
    method = "convex" if _is_convex(pond) and not pond.has_holes else "hull"
    ratio = coverage_ratio(pond.polygon_m, route.sweep.lines, params.swath_m)
    outside = outside_length_m(pond.polygon_m, route.waypoints, params.swath_m)
    warnings: tuple[str, ...] = ()
    if method == "hull":
        why = "has no-fly holes" if pond.has_holes else "is not convex"
        warnings = (
            f"pond {pond.name!r} {why}: planned over its convex hull for now "
            f"(coverage_ratio {ratio:.4f}, {outside:.0f} m flown outside the pond)",
        )
        log.info("%s", warnings[0])
    return AreaPlan(
        area_id=area_id,
        pond=pond,
        coverage=cov,
        route=route,
        waypoints=observation_points(route.waypoints, params.observation_points),
        coverage_ratio=ratio,
        outside_length_m=outside,
        method=method,
        warnings=warnings,
    )


def _is_convex(pond: Pond) -> bool:
    poly = pond.polygon_m
    # Within 1e-6 of its hull: a parallel of latitude bulges by millimetres in the plane.
    return bool(poly.convex_hull.area - poly.area <= 1e-6 * poly.area)


def visit_order(centres: Sequence[XY], start: XY, end: XY) -> list[int]:
    """A short order of visiting points from ``start`` to ``end``: nearest neighbour, then 2-opt."""
    n = len(centres)
    if n <= 1:
        return list(range(n))
    pts = np.asarray([start, *centres, end], dtype=float)
    dist = np.hypot(*(pts[:, None, :] - pts[None, :, :]).transpose(2, 0, 1))
    tour = [0]
    left = set(range(1, n + 1))
    while left:
        nxt = min(left, key=lambda j: (dist[tour[-1], j], j))
        tour.append(nxt)
        left.remove(nxt)
    tour.append(n + 1)
    improved = True
    while improved:
        improved = False
        for i in range(1, n):
            for j in range(i + 1, n + 1):
                a, b, c, d = tour[i - 1], tour[i], tour[j], tour[j + 1]
                if dist[a, c] + dist[b, d] < dist[a, b] + dist[c, d] - 1e-9:
                    tour[i : j + 1] = tour[i : j + 1][::-1]
                    improved = True
    return [k - 1 for k in tour[1:-1]]


def best_routes(coverages: Sequence[AreaCoverage], start: XY, end: XY) -> list[AreaRoute]:
    """For areas visited in this order, the route of each that minimises the total flight length.

    Exact over the candidates (dynamic programming over areas; each area's state is its route).
    """
    options = [[r for group in c.candidates for r in group] for c in coverages]
    cost = [distance_m(start, r.entry) + r.length_m for r in options[0]]
    back: list[list[int]] = []
    for k in range(1, len(options)):
        prev = options[k - 1]
        new_cost, new_back = [], []
        for r in options[k]:
            arrive = [cost[p] + distance_m(prev[p].exit, r.entry) for p in range(len(prev))]
            p_best = int(np.argmin(arrive))
            new_cost.append(arrive[p_best] + r.length_m)
            new_back.append(p_best)
        cost, back = new_cost, [*back, new_back]
    total = [cost[i] + distance_m(options[-1][i].exit, end) for i in range(len(options[-1]))]
    i = int(np.argmin(total))
    chosen = [i]
    for b in reversed(back):
        i = b[i]
        chosen.append(i)
    chosen.reverse()
    return [options[k][chosen[k]] for k in range(len(options))]
