"""From a validated farm and the planning inputs to a flight plan for one AUP.

Every pond is an area. A convex pond is covered by its own minimum-width BFP
(``gcs.planning.coverage``); a non-convex pond or one with holes by a cell decomposition that never
leaves it (``gcs.planning.decompose``), unless sweeping its hull flies nothing outside and is
quicker: the choice and its reason go into the plan. The AUP visits the areas in a short order from
take-off to landing (``gcs.planning.routing``): nearest neighbour and 2-opt over the area centres,
then an exact dynamic programme over every area's route options (tied directions x entries) that
minimises the whole flight (the paper's Algorithm 1 cost, lines first). Several AUPs, each with its
own take-off and landing point, share the farm by `gcs.planning.fleet.split_tour`.
``mode="sampling"`` plans pond sampling instead of coverage (`gcs.planning.sampling`).
"""

from __future__ import annotations

import itertools
import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import shapely
from shapely.geometry import Polygon

from gcs.core.errors import ParamError, PlanError
from gcs.core.frames import EastNorth
from gcs.planning.coverage import (
    AreaCoverage,
    AreaRoute,
    coverage_ratio,
    distance_m,
    observation_points,
    outside_length_m,
    plan_area,
    turning_rad,
)
from gcs.planning.decompose import cell_routes
from gcs.planning.farm import Farm, Pond
from gcs.planning.fleet import (
    Base,
    imbalance,
    split_directions,
    split_polygon,
    split_tour,
)
from gcs.planning.plan import (
    AreaPlan,
    AupPlan,
    FarmPlan,
    PlanParams,
    aup_bases,
    fleet_altitudes_m,
)
from gcs.planning.routing import best_routes, visit_order
from gcs.planning.sampling import plan_sampling
from gcs.planning.sorties import Sortie, cut_sorties

log = logging.getLogger(__name__)


def plan_farm(farm: Farm, params: PlanParams) -> FarmPlan:
    """Plan coverage of every pond, split among ``params.aups`` AUPs, take-off to landing (or,
    with ``params.mode == "sampling"``, one water sample per pond:
    `gcs.planning.sampling.plan_sampling`)."""
    if params.mode == "sampling":
        return plan_sampling(farm, params)
    bases = aup_bases(farm, params, params.aups)
    pieces = [_Piece(p, p.polygon_m, p.name, 1.0) for p in farm.ponds]
    coverages = [_cover(piece, params) for piece in pieces]
    cut: tuple[int, _Piece, float] | None = None  # (index, the piece before the cut, direction)
    while len(pieces) < params.aups:
        big = max(range(len(pieces)), key=lambda i: _best_time_s(coverages[i], params))
        parts = params.aups - len(pieces) + 1
        whole = pieces[big]
        az, split = _split(whole, parts, params, bases)
        if cut is None and len(split) == parts:
            cut = (big, whole, az)
        pieces[big : big + 1] = [s for s, _ in split]
        coverages[big : big + 1] = [c for _, c in split]
    plan, members = _assemble(farm, params, bases, pieces, coverages)
    if cut is not None and len(pieces) == params.aups:
        plan = _rebalance(farm, params, bases, pieces, coverages, cut, plan, members)
    return plan


_REBALANCE_EVALUATIONS = 24  # whole plans tried when moving the cuts (3 if the area has holes)
_REBALANCE_GOAL = 0.02  # stop once the imbalance is below this


def _rebalance(
    farm: Farm,
    params: PlanParams,
    bases: Sequence[Base],
    pieces: list[_Piece],
    coverages: list[AreaCoverage],
    cut: tuple[int, _Piece, float],
    plan: FarmPlan,
    members: list[list[int]],
) -> FarmPlan:
    """Move the cuts of the one split area so the AUPs' whole flights as planned even out.

    The estimate in `_split` misses what only the finished plan has (entries, turns, transit
    between the actual ends of the lines) and, above all, line counts jump with a part's width,
    so a flight time is a step function of the cut positions. A small deterministic search over
    whole plans: each part's area scaled by the mean flight time over its AUP's (damped), then
    the other cut direction, then each cut moved either way by shrinking steps; the most even
    plan wins. Only when every AUP flies exactly one part (else a time is not one part's)."""
    first, whole, az0 = cut
    parts = params.aups
    if any(len(ms) != 1 for ms in members):
        return plan
    budget = _REBALANCE_EVALUATIONS if not whole.polygon_m.interiors else 3
    best_plan = plan
    best_key: tuple[float, list[float]] = (
        plan.imbalance,
        [pieces[first + n].polygon_m.area for n in range(parts)],
    )
    best_az = az0
    tried = 0

    def evaluate(az: float, areas: list[float]) -> tuple[FarmPlan, list[float]] | None:
        nonlocal tried
        tried += 1
        split = _cut(whole, parts, az, areas, params)
        if len(split) != parts:
            return None  # a cut through a notch: not this one
        trial_pieces = list(pieces)
        trial_cov = list(coverages)
        trial_pieces[first : first + parts] = [p for p, _ in split]
        trial_cov[first : first + parts] = [c for _, c in split]
        trial, ms = _assemble(farm, params, bases, trial_pieces, trial_cov)
        if any(len(m) != 1 for m in ms):
            return None
        owner = {m[0]: k for k, m in enumerate(ms)}
        return trial, [trial.aups[owner[first + n]].duration_s for n in range(parts)]

    def consider(az: float, areas: list[float]) -> list[float] | None:
        nonlocal best_plan, best_key, best_az
        out = evaluate(az, areas)
        if out is None:
            return None
        trial, durations = out
        if trial.imbalance < best_key[0]:
            best_plan, best_key, best_az = trial, (trial.imbalance, areas), az
        return durations

    def rescale(areas: list[float], durations: list[float]) -> list[float]:
        mean = sum(durations) / len(durations)
        return [a * math.sqrt(mean / d) for a, d in zip(areas, durations, strict=True)]

    def done() -> bool:
        return tried >= budget or best_key[0] < _REBALANCE_GOAL

    owner0 = {m[0]: k for k, m in enumerate(members)}
    durations = [plan.aups[owner0[first + n]].duration_s for n in range(parts)]
    for az in (az0, *[a for a in split_directions(whole.polygon_m) if a != az0]):
        areas = list(best_key[1])
        for _ in range(3):
            if done():
                break
            areas = rescale(areas, durations)
            got = consider(az, areas)
            if got is None:
                break
            durations = got
        if done():
            break
        durations = [1.0] * parts  # the other direction starts from the best areas as they are
    step = 0.15
    while not done() and step > 0.02:
        improved = False
        for i in range(parts - 1):
            for sign in (1.0, -1.0):
                if done():
                    break
                areas = list(best_key[1])
                moved = step * min(areas[i], areas[i + 1]) * sign
                areas[i] += moved
                areas[i + 1] -= moved
                before = best_key[0]
                consider(best_az, areas)
                improved = improved or best_key[0] < before
        if not improved:
            step /= 2
    return best_plan


def _assemble(
    farm: Farm,
    params: PlanParams,
    bases: Sequence[Base],
    pieces: Sequence[_Piece],
    coverages: Sequence[AreaCoverage],
) -> tuple[FarmPlan, list[list[int]]]:
    """The areas shared among the AUPs, ordered and routed; also which areas each AUP flies."""
    times_s = [_best_time_s(c, params) for c in coverages]
    shares = split_tour(
        [_centre(c) for c in coverages], [times_s] * len(bases), bases, params.speed_m_s
    )
    aups = []
    warnings: list[str] = []
    n_area = 0
    for k, (members, (home_m, land_m)) in enumerate(zip(shares, bases, strict=True)):
        sub_order = visit_order([_centre(coverages[m]) for m in members], home_m, land_m)
        chosen = [members[m] for m in sub_order]
        options = [[r for group in coverages[m].candidates for r in group] for m in chosen]
        routes = best_routes(options, home_m, land_m)
        areas = []
        for m, route in zip(chosen, routes, strict=True):
            n_area += 1
            area = _area_plan(pieces[m], coverages[m], route, params, f"A{n_area}")
            areas.append(area)
            warnings.extend(area.warnings)
        path = [home_m] + [p for a in areas for p in a.route.waypoints] + [land_m]
        length = float(sum(distance_m(a, b) for a, b in itertools.pairwise(path)))
        duration = coverage_flight_s(length, turning_rad(path), params, params.alt_m)
        aups.append(
            AupPlan(
                f"aup-{k + 1}", k + 1, home_m, land_m, tuple(areas), length, duration, params.alt_m
            )
        )
    alts, separation = fleet_altitudes_m(params, [a.path_m for a in aups])
    plan = FarmPlan(
        farm,
        params,
        tuple(
            replace(a, alt_m=alt, sorties=_coverage_sorties(a, params, alt))
            for a, alt in zip(aups, alts, strict=True)
        ),
        tuple(warnings),
        imbalance=imbalance([a.duration_s for a in aups]),
        min_separation_m=separation,
        layered=len(set(alts)) > 1,
    )
    return plan, [list(m) for m in shares]


def coverage_flight_s(length_m: float, turn_rad: float, params: PlanParams, alt_m: float) -> float:
    """Estimated coverage flight: ``length_m`` at cruise speed, the time lost turning by
    ``turn_rad`` in all, the take-off to ``alt_m`` and the landing."""
    return (
        length_m / params.speed_m_s
        + turn_rad / math.pi * params.turn_s
        + 2.0 * alt_m / params.climb_m_s
    )


def _coverage_sorties(aup: AupPlan, params: PlanParams, alt_m: float) -> tuple[Sortie, ...]:
    """`aup`'s coverage cut into battery-sized sorties (`gcs.planning.sorties`), each resuming at
    the way-point where the last one stopped; a sortie's time as `AupPlan.duration_s` counts it."""
    return cut_sorties(
        [p for p, _ in aup.waypoints],
        aup.home_m,
        aup.land_m,
        lambda length_m, turn_rad, _visits: coverage_flight_s(length_m, turn_rad, params, alt_m),
        params.battery,
        places=False,
        what=lambda i: f"{aup.name}: way-point {i}",
    )


@dataclass(frozen=True, slots=True)
class _Piece:
    pond: Pond
    polygon_m: Polygon
    name: str
    share: float  # of the pond's area


def _cover(piece: _Piece, params: PlanParams) -> AreaCoverage:
    try:
        return cover_pond(piece.polygon_m, params, piece.pond.polygon_m)
    except ParamError as exc:
        raise ParamError(
            exc.name, exc.value, f"pond {piece.name!r}: {exc.reason}", exc.fix
        ) from None
    except PlanError as exc:
        raise PlanError(f"pond {piece.name!r}: {exc}") from None


def _best_time_s(cov: AreaCoverage, params: PlanParams) -> float:
    return min(estimated_time_s(r, params) for g in cov.candidates for r in g)


def _cut(
    piece: _Piece, parts: int, az: float, shares: Sequence[float] | None, params: PlanParams
) -> list[tuple[_Piece, AreaCoverage]]:
    """The piece cut along ``az`` into ``parts`` of the given area shares, each planned."""
    polys = split_polygon(piece.polygon_m, parts, az, shares)
    out = []
    for n, poly in enumerate(polys):
        share = piece.share * poly.area / piece.polygon_m.area
        sub = _Piece(piece.pond, poly, f"{piece.name} part {n + 1}/{len(polys)}", share)
        out.append((sub, _cover(sub, params)))
    return out


def _split(
    piece: _Piece, parts: int, params: PlanParams, bases: Sequence[Base]
) -> tuple[float, list[tuple[_Piece, AreaCoverage]]]:
    """The piece cut into ``parts``, along whichever direction plans quicker, with the cuts then
    moved (up to three times) so the AUPs' jobs, transit included, even out: equal areas are not
    equal times where a part holds a notch or a hole, or lies farther from take-off. A part's
    transit is counted from and to the base it is nearest (the AUP likely to fly it). Returns
    the cut direction too."""

    def cut(az: float, shares: Sequence[float] | None) -> list[tuple[_Piece, AreaCoverage]]:
        return _cut(piece, parts, az, shares, params)

    def transit_s(c: AreaCoverage) -> float:
        centre = _centre(c)
        transit_m = min(distance_m(h, centre) + distance_m(centre, d) for h, d in bases)
        return transit_m / params.speed_m_s

    def worst(out: list[tuple[_Piece, AreaCoverage]]) -> float:
        return max(_best_time_s(c, params) + transit_s(c) for _, c in out)

    az, best = min(
        ((az, cut(az, None)) for az in split_directions(piece.polygon_m)),
        key=lambda pair: worst(pair[1]),
    )
    for _ in range(3):
        if len(best) != parts:  # a cut through a notch made extra polygons: keep equal areas
            break
        # Each part's time per unit area and its transit; the areas that make every job
        # (transit + part) equally long: area_k = (T - transit_k) / rate_k, summing to the whole.
        rates = [_best_time_s(c, params) / p.polygon_m.area for p, c in best]
        transits = [transit_s(c) for _, c in best]
        total = sum(p.polygon_m.area for p, _ in best)
        inv = sum(1.0 / r for r in rates)
        t_job = (total + sum(t / r for t, r in zip(transits, rates, strict=True))) / inv
        floor = 0.05 * total / parts
        shares = [max((t_job - t) / r, floor) for t, r in zip(transits, rates, strict=True)]
        trial = cut(az, shares)
        if worst(trial) >= worst(best):
            break
        best = trial
    return az, best


def _centre(c: AreaCoverage) -> EastNorth:
    p = c.flight_area_m.centroid
    return EastNorth(float(p.x), float(p.y))


def estimated_time_s(route: AreaRoute, params: PlanParams) -> float:
    """Flight time of a route: its length at cruise speed plus the time lost turning."""
    return route.length_m / params.speed_m_s + params.turn_s * route.turning_rad / math.pi


def cover_pond(pond_m: Polygon, params: PlanParams, whole_m: Polygon | None = None) -> AreaCoverage:
    """The candidate routes of one pond (or of ``pond_m``, a part of the pond ``whole_m``), by
    the method that suits it, with the reason. Nothing may fly over the whole pond's holes."""
    whole = pond_m if whole_m is None else whole_m
    hull = plan_area(pond_m, params.swath_m, params.margin_m)
    hull_best = min((r for g in hull.candidates for r in g), key=lambda r: r.length_m)
    hull_outside = outside_length_m(whole, hull_best.waypoints, params.swath_m)
    if _is_convex(pond_m) and not pond_m.interiors and hull_outside <= 1e-3:
        return replace(hull, method="convex", reason="one sweep at its minimum width")
    hull_s = estimated_time_s(hull_best, params)
    holes = [Polygon(r) for r in whole.interiors]
    cells = cell_routes(
        pond_m,
        params.swath_m,
        params.margin_m,
        params.speed_m_s * params.turn_s,
        no_fly_m=shapely.union_all(holes) if holes else None,
    )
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
    piece: _Piece, cov: AreaCoverage, route: AreaRoute, params: PlanParams, area_id: str
) -> AreaPlan:
    pond = piece.pond
    # The sensor works on every leg inside the pond, turns and detours around holes included.
    ratio = coverage_ratio(piece.polygon_m, route.legs, params.swath_m)
    # What may be flown is judged against the whole pond: a part's strip may reach its neighbour.
    outside = outside_length_m(pond.polygon_m, route.waypoints, params.swath_m)
    warnings: tuple[str, ...] = ()
    if ratio < 0.995 or outside > 1e-3:
        warnings = (
            f"pond {piece.name!r}: coverage_ratio {ratio:.4f}, {outside:.0f} m flown outside the "
            f"pond or over holes ({cov.method}: {cov.reason})",
        )
        log.info("%s", warnings[0])
    return AreaPlan(
        area_id=area_id,
        pond=pond,
        polygon_m=piece.polygon_m,
        name=piece.name,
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
