"""From a validated farm and the planning inputs to a flight plan for one AUP.

Every pond is an area. A convex pond is covered by its own minimum-width BFP (``gcs.coverage``);
a non-convex pond or one with holes by a cell decomposition that never leaves it
(``gcs.decompose``), unless sweeping its hull flies nothing outside and is quicker: the choice and
its reason go into the plan. The AUP visits the areas in a short order from take-off to landing
(``gcs.routing``): nearest neighbour and 2-opt over the area centres, then an exact dynamic
programme over every area's route options (tied directions x entries) that minimises the whole
flight (the paper's Algorithm 1 cost, lines first).
"""

from __future__ import annotations

import itertools
import logging
import math
from dataclasses import dataclass, field, replace

from shapely.geometry import Polygon

from gcs.coverage import (
    XY,
    AreaCoverage,
    AreaRoute,
    coverage_ratio,
    distance_m,
    observation_points,
    outside_length_m,
    plan_area,
    turning_rad,
)
from gcs.decompose import cell_routes
from gcs.errors import PlanError
from gcs.farm import Farm, Pond
from gcs.routing import best_routes, visit_order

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
    turn_s: float = 4.0  # time lost in a U-turn (stop, turn, speed up), less for gentler turns

    def __post_init__(self) -> None:
        checks: list[tuple[str, float, bool, str]] = [
            ("swath_m", self.swath_m, self.swath_m > 0, "must be > 0 (the sensor's strip width)"),
            ("margin_m", self.margin_m, self.margin_m >= 0, "must be >= 0"),
            ("alt_m", self.alt_m, 0 < self.alt_m <= 120, "must be in (0, 120] m"),
            ("speed_m_s", self.speed_m_s, 0 < self.speed_m_s <= 30, "must be in (0, 30] m/s"),
            ("climb_m_s", self.climb_m_s, 0 < self.climb_m_s <= 10, "must be in (0, 10] m/s"),
            ("acceptance_radius_m", self.acceptance_radius_m, self.acceptance_radius_m > 0, "> 0"),
            ("turn_s", self.turn_s, 0 <= self.turn_s <= 60, "must be in [0, 60] s"),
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
    method: str  # convex | hull | cells
    reason: str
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
            coverages.append(cover_pond(pond.polygon_m, params))
        except PlanError as exc:
            raise PlanError(f"pond {pond.name!r}: {exc}") from None
    order = visit_order([_centre(c) for c in coverages], home_m, land_m)
    options = [[r for group in coverages[i].candidates for r in group] for i in order]
    routes = best_routes(options, home_m, land_m)
    areas = []
    warnings: list[str] = []
    for k, (i, route) in enumerate(zip(order, routes, strict=True)):
        area = _area_plan(farm.ponds[i], coverages[i], route, params, f"A{k + 1}")
        areas.append(area)
        warnings.extend(area.warnings)
    path = [home_m] + [p for a in areas for p in a.route.waypoints] + [land_m]
    length = float(sum(distance_m(a, b) for a, b in itertools.pairwise(path)))
    u_turns = turning_rad(path) / math.pi
    duration = (
        length / params.speed_m_s + u_turns * params.turn_s + 2.0 * params.alt_m / params.climb_m_s
    )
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


def estimated_time_s(route: AreaRoute, params: PlanParams) -> float:
    """Flight time of a route: its length at cruise speed plus the time lost turning."""
    return route.length_m / params.speed_m_s + params.turn_s * route.turning_rad / math.pi


def cover_pond(pond_m: Polygon, params: PlanParams) -> AreaCoverage:
    """The candidate routes of one pond, by the method that suits it, with the reason."""
    hull = plan_area(pond_m, params.swath_m, params.margin_m)
    if _is_convex(pond_m) and not pond_m.interiors:
        return replace(hull, method="convex", reason="convex: one sweep at its minimum width")
    hull_best = min((r for g in hull.candidates for r in g), key=lambda r: r.length_m)
    hull_outside = outside_length_m(pond_m, hull_best.waypoints, params.swath_m)
    hull_s = estimated_time_s(hull_best, params)
    cells = cell_routes(pond_m, params.swath_m, params.margin_m, params.speed_m_s * params.turn_s)
    cells_best = min(cells, key=lambda r: r.length_m)
    cells_s = estimated_time_s(cells_best, params)
    if hull_outside <= 1e-3 and hull_s <= cells_s:
        reason = (
            f"hull sweep flies nothing outside the pond and takes {hull_s:.0f} s against "
            f"{cells_s:.0f} s in {cells_best.cells} cells"
        )
        return replace(hull, method="hull", reason=reason)
    reason = (
        f"{cells_best.cells} cells, {cells_s:.0f} s; sweeping the hull would take {hull_s:.0f} s"
        + (
            f" and fly {hull_outside:.0f} m outside the pond or over holes"
            if hull_outside > 1e-3
            else ""
        )
    )
    return replace(hull, candidates=(cells,), method="cells", reason=reason)


def _area_plan(
    pond: Pond, cov: AreaCoverage, route: AreaRoute, params: PlanParams, area_id: str
) -> AreaPlan:
    # The sensor works on every leg inside the pond, turns and detours around holes included.
    ratio = coverage_ratio(pond.polygon_m, route.legs, params.swath_m)
    outside = outside_length_m(pond.polygon_m, route.waypoints, params.swath_m)
    warnings: tuple[str, ...] = ()
    if ratio < 0.995 or outside > 1e-3:
        warnings = (
            f"pond {pond.name!r}: coverage_ratio {ratio:.4f}, {outside:.0f} m flown outside the "
            f"pond or over holes ({cov.method}: {cov.reason})",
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
        method=cov.method,
        reason=cov.reason,
        warnings=warnings,
    )


def _is_convex(poly: Polygon) -> bool:
    # Within 1e-6 of its hull: a parallel of latitude bulges by millimetres in the plane.
    return bool(poly.convex_hull.area - poly.area <= 1e-6 * poly.area)
