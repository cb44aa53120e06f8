"""Pond sampling: one water sample per pond, every pond once per round, by a fleet of AUPs.

Each pond's sample point is its pole of inaccessibility in the farm's metric frame: the centre of
the largest circle inside the pond, holes (islands, aerators) respected (shapely's polylabel, i.e.
GEOS's maximum inscribed circle), found to within ``SAMPLE_TOLERANCE_M`` of the largest possible
clearance from every edge. An AUP takes off, and for each of its ponds flies at its altitude to
above the point, descends (to ``sample_alt_m`` to hover, or onto the water to land), stays
``dwell_s``, climbs back and flies on; after its last pond it lands at its landing point. The
ponds are split among the AUPs balancing estimated time (`gcs.planning.fleet.split_tour`, each AUP
from its own take-off point) and each AUP's ponds are ordered by `gcs.planning.routing.visit_order`.

Time model (an estimate, in still air): horizontal legs at ``speed_m_s``; every climb and descent
(take-off, each pond's descent and climb, every landing) at ``climb_m_s``; ``dwell_s`` at each
pond; ``settle_s`` per pond (slowing down over the point and settling there before the descent)
and ``sortie_overhead_s`` per sortie (arming, landing detection, disarming), both measured in the
simulator (docs/battery.md). Each AUP's ponds are flown in battery-sized sorties
(`gcs.planning.sorties`): a sortie ends at its landing point with ``reserve_pct`` of the battery
left, and ``swap_s`` on the ground comes between two sorties. One round is the longest AUP's time
from its first take-off to its last landing, sorties and swaps included; the revisit period is
met when a round takes no longer than ``revisit_s``: an AUP that flies its round again and
again then samples each of its ponds at least that often. The fleet needed is the smallest K in
1..50 (no more than one AUP per pond: more cannot help, a pond is sampled by one AUP) whose
split meets it; each fleet tried is planned in full, layers and sorties included, with AUP i
taking off from the i-th given home (the first K of them, or round again when K is more).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import replace

import shapely
from shapely.geometry import Polygon

from gcs.core.errors import PlanError
from gcs.core.frames import EastNorth
from gcs.planning.coverage import distance_m
from gcs.planning.farm import Farm
from gcs.planning.fleet import Base, imbalance, split_tour
from gcs.planning.plan import (
    AupPlan,
    FarmPlan,
    PlanParams,
    SampleVisit,
    SamplingSummary,
    aup_bases,
    fleet_altitudes_m,
)
from gcs.planning.routing import visit_order
from gcs.planning.sorties import Sortie, cut_sorties

#: How close to the best possible clearance each sample point is found, metres.
SAMPLE_TOLERANCE_M = 0.05
#: The largest fleet tried when looking for the AUPs needed (as many as `PlanParams` allows).
MAX_AUPS = 50


def sample_point(pond_m: Polygon) -> tuple[EastNorth, float]:
    """The pond's pole of inaccessibility and its clearance (distance to the nearest edge of the
    outline or of a hole), metres; the clearance is within ``SAMPLE_TOLERANCE_M`` of the best."""
    radius = shapely.maximum_inscribed_circle(pond_m, SAMPLE_TOLERANCE_M)
    x, y = shapely.get_coordinates(radius)[0]
    point = EastNorth(float(x), float(y))
    return point, float(pond_m.boundary.distance(shapely.Point(point)))


def visit_s(params: PlanParams, alt_m: float) -> float:
    """Time at one pond: settling over the point, the descent from ``alt_m``, the dwell, and
    the climb back."""
    return params.settle_s + 2.0 * (alt_m - params.sample_at_m) / params.climb_m_s + params.dwell_s


def sortie_s(length_m: float, ponds: int, params: PlanParams, alt_m: float) -> float:
    """Flight time of one sortie: its overhead, take-off to ``alt_m``, ``length_m`` of
    horizontal legs, ``ponds`` visits, and the landing."""
    return (
        params.sortie_overhead_s
        + 2.0 * alt_m / params.climb_m_s
        + length_m / params.speed_m_s
        + ponds * visit_s(params, alt_m)
    )


def sampling_sorties(
    names: list[str],
    points: list[EastNorth],
    home: EastNorth,
    land: EastNorth,
    params: PlanParams,
    alt_m: float,
) -> tuple[Sortie, ...]:
    """An AUP's sample points (in visiting order; ``names`` of their ponds) cut into
    battery-sized sorties."""
    return cut_sorties(
        points,
        home,
        land,
        lambda length_m, _turn, ponds: sortie_s(length_m, ponds, params, alt_m),
        params.battery,
        places=True,
        what=lambda i: f"pond {names[i]!r}",
    )


def plan_sampling(farm: Farm, params: PlanParams) -> FarmPlan:
    """Sample every pond once per round with ``params.aups`` AUPs, and find the fleet it takes
    to meet ``params.revisit_s`` (see the module doc)."""
    ponds = len(farm.ponds)
    if params.aups > ponds:
        raise PlanError(
            f"aups={params.aups} is more than the {ponds} pond(s) to sample (one AUP per pond at "
            f"most); fix: --aups {ponds} or fewer"
        )
    points = [sample_point(p.polygon_m) for p in farm.ponds]
    plan = _fleet_plan(farm, params, points, params.aups)
    round_now_s = max(a.duration_s for a in plan.aups)
    max_aups = min(MAX_AUPS, ponds)
    rounds: list[float] = []
    needed = None
    for k in range(1, max_aups + 1):
        if k == params.aups:
            rounds.append(round_now_s)
        else:
            try:
                rounds.append(max(a.duration_s for a in _fleet_plan(farm, params, points, k).aups))
            except PlanError:  # a pond beyond a full battery from the home it would fly from
                rounds.append(math.inf)
        if rounds[-1] <= params.revisit_s:
            needed = k
            break
    sorties = sum(len(a.sorties) for a in plan.aups)
    summary = SamplingSummary(
        round_s=round_now_s,
        met=round_now_s <= params.revisit_s,
        aups_needed=needed,
        max_aups=max_aups,
        round_s_by_aups=tuple(rounds),
        sorties=sorties,
        swaps=sorties - len(plan.aups),
    )
    return replace(plan, sampling=summary)


def _fleet_plan(
    farm: Farm, params: PlanParams, points: list[tuple[EastNorth, float]], aups: int
) -> FarmPlan:
    """The sampling plan with ``aups`` AUPs (AUP i from the i-th given base, in turn)."""
    bases = aup_bases(farm, params, aups)
    routes, paths = _routes(params, points, bases, [params.alt_m] * aups)
    alts, separation = fleet_altitudes_m(params, paths)
    if len(set(alts)) > 1:
        # An AUP on a higher layer climbs and descends farther at every pond: split again, with
        # each AUP's own altitude (the times below are those of the altitudes finally flown).
        routes, paths = _routes(params, points, bases, alts)
        alts, separation = fleet_altitudes_m(params, paths)
    aups_out = []
    n_area = 0
    for k, (route, path, alt_m) in enumerate(zip(routes, paths, alts, strict=True)):
        visits = []
        for m in route:
            n_area += 1
            visits.append(SampleVisit(f"A{n_area}", farm.ponds[m], *points[m]))
        length_m = sum(distance_m(a, b) for a, b in itertools.pairwise(path))
        names = [v.pond.name for v in visits]
        sorties = sampling_sorties(names, path[1:-1], path[0], path[-1], params, alt_m)
        aups_out.append(
            AupPlan(
                f"aup-{k + 1}",
                k + 1,
                path[0],
                path[-1],
                (),
                length_m,
                sorties[-1].end_s,
                alt_m,
                tuple(visits),
                sorties,
            )
        )
    return FarmPlan(
        farm,
        params,
        tuple(aups_out),
        imbalance=imbalance([a.duration_s for a in aups_out]),
        min_separation_m=separation,
        layered=len(set(alts)) > 1,
    )


def _round_in_sorties_s(
    points: list[EastNorth], home: EastNorth, land: EastNorth, params: PlanParams, alt_m: float
) -> float:
    """The round of an AUP visiting ``points`` in this order, sorties and swaps included, s;
    infinite when a point is beyond a full battery."""
    try:
        return sampling_sorties([""] * len(points), points, home, land, params, alt_m)[-1].end_s
    except PlanError:
        return math.inf


def _routes(
    params: PlanParams,
    points: list[tuple[EastNorth, float]],
    bases: list[Base],
    alts_m: list[float],
) -> tuple[list[list[int]], list[list[EastNorth]]]:
    """Each AUP's ponds in visiting order, and its path (take-off, sample points, landing), for
    AUPs flying at ``alts_m``."""
    shares = split_tour(
        [p for p, _ in points],
        [[visit_s(params, alt_m)] * len(points) for alt_m in alts_m],
        bases,
        params.speed_m_s,
        [params.sortie_overhead_s + 2.0 * alt_m / params.climb_m_s for alt_m in alts_m],
        battery=params.battery,
    )
    routes = []
    for members, (home_m, land_m), alt_m in zip(shares, bases, alts_m, strict=True):
        order = visit_order([points[m][0] for m in members], home_m, land_m)
        # The shortest path is not always the quickest in sorties: the split's own order may be.
        routes.append(
            min(
                [members[i] for i in order],
                members,
                key=lambda r: _round_in_sorties_s(
                    [points[m][0] for m in r], home_m, land_m, params, alt_m
                ),
            )
        )
    paths = [[h, *(points[m][0] for m in r), d] for r, (h, d) in zip(routes, bases, strict=True)]
    return routes, paths
