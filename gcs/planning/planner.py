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
from dataclasses import dataclass, field, replace

import shapely
from shapely.geometry import Polygon

from gcs.core.errors import ParamError, PlanError, plural
from gcs.core.geo import WGS84_GEOD
from gcs.planning.coverage import (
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
from gcs.planning.decompose import cell_routes
from gcs.planning.farm import POLAR_LAT_DEG, Farm, Pond
from gcs.planning.fleet import (
    Base,
    imbalance,
    min_separation_m,
    split_directions,
    split_polygon,
    split_tour,
)
from gcs.planning.routing import best_routes, visit_order
from gcs.planning.sanity import DEFAULT_ENDURANCE_MIN, DEFAULT_RESERVE_PCT, DEFAULT_SWAP_MIN
from gcs.planning.sorties import Battery, Sortie, cut_sorties

log = logging.getLogger(__name__)

LatLon = tuple[float, float]
MODES = ("coverage", "sampling")
SAMPLE_KINDS = ("hover", "land")
#: Flight altitude ceiling above ground, m: the small-drone limit (EU open category 120 m,
#: FAA Part 107 400 ft).
MAX_ALT_M = 120.0


@dataclass(frozen=True, slots=True)
class PlanParams:
    """Planning inputs, with units. Defaults suit a HAUCS-class AUP (7 m, 5 m/s, 10 m swath).

    Take-off points ``homes_lat_lon_deg``: none (the first corner of the first pond), one (every
    AUP's) or one per AUP; landing points ``lands_lat_lon_deg`` likewise, none meaning each AUP
    lands where it took off. ``home_lat_lon_deg`` / ``land_lat_lon_deg`` are shorthands for one
    shared point. The sampling inputs (``dwell_s``, ``revisit_s``, ``sample``, ``sample_alt_m``)
    apply to ``mode="sampling"``.
    """

    swath_m: float = 10.0
    margin_m: float = 0.0
    alt_m: float = 7.0
    speed_m_s: float = 5.0
    climb_m_s: float = 1.5
    observation_points: int = 4
    aups: int = 1
    flavour: str = "px4"
    home_lat_lon_deg: LatLon | None = None
    land_lat_lon_deg: LatLon | None = None
    acceptance_radius_m: float = 1.0
    turn_s: float = 4.0  # time lost in a U-turn (stop, turn, speed up), less for gentler turns
    layer_m: float = 3.0  # altitude step between AUPs whose paths come close
    homes_lat_lon_deg: tuple[LatLon, ...] = ()
    lands_lat_lon_deg: tuple[LatLon, ...] = ()
    mode: str = "coverage"  # coverage | sampling
    dwell_s: float = 60.0  # sampling: time on the water or hovering at each pond (a winch cast)
    revisit_s: float = 3600.0  # sampling: every pond sampled at least this often
    sample: str = "hover"  # sampling: hover at sample_alt_m, or land on the water
    # sampling: hover altitude, relative to home like every altitude (a levee home stands a
    # little above the water, so the AUP hovers that much higher above the water)
    sample_alt_m: float = 1.0
    # The battery (both modes): a sortie may use (100 - reserve_pct) % of endurance_s of flight,
    # and swap_s on the ground (a battery swap or charge) comes between two sorties; defaults and
    # their source in gcs.planning.sanity (a HAUCS-class battery, docs/battery.md).
    endurance_s: float = DEFAULT_ENDURANCE_MIN * 60.0
    reserve_pct: float = DEFAULT_RESERVE_PCT
    swap_s: float = DEFAULT_SWAP_MIN * 60.0
    # sampling time model, measured in the simulator (docs/battery.md): per pond, slowing down
    # over the point and settling before the descent; per sortie, arming, the climb-out checks,
    # landing detection and disarming
    settle_s: float = 7.0
    sortie_overhead_s: float = 20.0

    def __post_init__(self) -> None:
        # (name, value, ok, why it is refused, the fix); "{name}" in a fix is the input's label
        checks: list[tuple[str, float, bool, str, str]] = [
            ("swath_m", self.swath_m, self.swath_m > 0,
             "the width of the strip one line covers must be > 0 m", "give {name} > 0"),
            ("margin_m", self.margin_m, self.margin_m >= 0,
             "a distance inside each pond's edge cannot be negative", "give {name} >= 0"),
            ("alt_m", self.alt_m, 0 < self.alt_m <= MAX_ALT_M,
             f"must be in (0, {MAX_ALT_M:g}] m: {MAX_ALT_M:g} m above ground is the ceiling for "
             "small drones (EU open category; FAA Part 107: 400 ft)",
             f"give {{name}} at most {MAX_ALT_M:g} (HAUCS drones cruise at 7 m)"),
            ("speed_m_s", self.speed_m_s, 0 < self.speed_m_s <= 30,
             "must be in (0, 30] m/s, faster than any multirotor AUP cruises",
             "give {name} at most 30 (HAUCS drones cruise at 5 m/s)"),
            ("climb_m_s", self.climb_m_s, 0 < self.climb_m_s <= 10,
             "must be in (0, 10] m/s", "give {name} within (0, 10]"),
            ("acceptance_radius_m", self.acceptance_radius_m, self.acceptance_radius_m > 0,
             "must be > 0 m", "give {name} > 0"),
            ("turn_s", self.turn_s, 0 <= self.turn_s <= 60,
             "must be in [0, 60] s", "give {name} within [0, 60]"),
            ("layer_m", self.layer_m, 0 <= self.layer_m <= 20,
             "must be in [0, 20] m", "give {name} within [0, 20]"),
            ("endurance_s", self.endurance_s, self.endurance_s > 0,
             "a battery's flight time must be > 0 s", "give {name} > 0 (HAUCS-class AUPs: 20-30 "
             "min)"),
            ("reserve_pct", self.reserve_pct, 0 <= self.reserve_pct < 100,
             "the charge left at every landing must be in [0, 100) %",
             "give {name} within [0, 100) (the station's default: 25)"),
            ("swap_s", self.swap_s, self.swap_s >= 0,
             "a battery swap cannot take negative time", "give {name} >= 0"),
            ("settle_s", self.settle_s, self.settle_s >= 0, "must be >= 0 s", "give {name} >= 0"),
            ("sortie_overhead_s", self.sortie_overhead_s, self.sortie_overhead_s >= 0,
             "must be >= 0 s", "give {name} >= 0"),
        ]
        for name, value, ok, reason, fix in checks:
            if not math.isfinite(value):
                raise ParamError(name, value, "is not a finite number", "give a number")
            if not ok:
                raise ParamError(name, value, reason, fix)
        if self.observation_points < 0:
            raise ParamError("observation_points", self.observation_points,
                             "a count of way-points cannot be negative", "give {name} >= 0")
        if not 1 <= self.aups <= 50:
            raise ParamError("aups", self.aups, "must be within 1..50 AUPs",
                             "give {name} within 1..50")
        if self.flavour not in ("px4", "ardupilot"):
            raise PlanError(f"flavour={self.flavour!r} must be 'px4' or 'ardupilot'")
        for name in ("home", "land"):
            self._merge_points(name)
        if self.mode not in MODES:
            raise PlanError(f"mode={self.mode!r} must be 'coverage' or 'sampling'")
        if self.mode == "sampling":
            self._check_sampling()

    @property
    def battery(self) -> Battery:
        """The battery every sortie is cut for."""
        return Battery(self.endurance_s, self.reserve_pct, self.swap_s)

    @property
    def sample_at_m(self) -> float:
        """The altitude a sample is taken at, relative to home: ``sample_alt_m`` hovering, 0 on
        the water."""
        return self.sample_alt_m if self.sample == "hover" else 0.0

    def _merge_points(self, name: str) -> None:
        """Fold the one-point shorthand into the list and check every point and the count."""
        one: LatLon | None = getattr(self, f"{name}_lat_lon_deg")
        many: tuple[LatLon, ...] = getattr(self, f"{name}s_lat_lon_deg")
        if one is not None and many and tuple(many) != (one,):  # equal: dataclasses.replace
            raise PlanError(
                f"{name}_lat_lon_deg and {name}s_lat_lon_deg are both given; fix: give one"
            )
        points = (one,) if one is not None else tuple(many)
        for ll in points:
            if not (abs(ll[0]) <= 90 and abs(ll[1]) <= 180):
                raise PlanError(
                    f"{name}={ll[0]:g},{ll[1]:g} is not LAT,LON in degrees; "
                    f"fix: give --{name} LAT,LON with latitude first"
                )
        if len(points) not in (0, 1, self.aups):
            raise PlanError(
                f"--{name} is given {plural(len(points), 'time')} for aups={self.aups}; fix: "
                f"give --{name} once (every AUP's) or {plural(self.aups, 'time')} (one per AUP, "
                "in AUP order)"
            )
        object.__setattr__(self, f"{name}s_lat_lon_deg", points)

    def _check_sampling(self) -> None:
        if self.sample not in SAMPLE_KINDS:
            raise PlanError(f"sample={self.sample!r} must be 'hover' or 'land'")
        checks: list[tuple[str, float, bool, str, str]] = [
            ("dwell_s", self.dwell_s, 0 <= self.dwell_s <= 3600,
             "must be in [0, 3600] s (an hour on one pond)", "give {name} within [0, 3600]"),
            ("revisit_s", self.revisit_s, self.revisit_s > 0, "must be > 0 s", "give {name} > 0"),
            ("sample_alt_m", self.sample_alt_m, self.sample_alt_m > 0,
             "must be > 0 m above home", "give {name} > 0"),
        ]
        for name, value, ok, reason, fix in checks:
            if not (math.isfinite(value) and ok):
                raise ParamError(name, value, reason, fix)
        if self.sample == "hover" and self.sample_alt_m >= self.alt_m:
            raise PlanError(
                f"sample_alt_m={self.sample_alt_m:g} must be below alt_m={self.alt_m:g} (the "
                "transit altitude); fix: lower --sample-alt-m or raise --alt-m"
            )
        if self.sample == "land" and self.flavour == "px4":
            # See gcs.mavlink.items.mission_items: PX4 has no take-off again within a mission.
            raise PlanError(
                "sample='land' with flavour='px4': PX4 disarms after a mission landing and does "
                "not take off again within the mission; fix: --sample hover, or --flavour "
                "ardupilot (ArduCopter with MIS_OPTIONS ContinueAfterLand)"
            )


@dataclass(frozen=True, slots=True)
class AreaPlan:
    """One pond's coverage as flown: the chosen route with its figures."""

    area_id: str
    pond: Pond
    polygon_m: Polygon  # the area covered: the pond, or its part when split among AUPs
    name: str
    coverage: AreaCoverage
    route: AreaRoute
    waypoints: tuple[tuple[XY, str], ...]  # main and observation points, in flight order
    coverage_ratio: float
    outside_length_m: float
    method: str  # convex | hull | cells
    reason: str
    warnings: tuple[str, ...]


@dataclass(frozen=True, slots=True)
class SampleVisit:
    """One pond's water sample: the point well inside it, and how far that is from its edge."""

    area_id: str
    pond: Pond
    point_m: XY
    clearance_m: float  # to the nearest edge, the outline's or a hole's


@dataclass(frozen=True, slots=True)
class AupPlan:
    """The plan of one AUP: take-off, areas (coverage) or visits (sampling) in order, landing."""

    name: str
    sysid: int
    home_m: XY
    land_m: XY
    areas: tuple[AreaPlan, ...]
    path_length_m: float
    duration_s: float
    alt_m: float
    visits: tuple[SampleVisit, ...] = ()
    sorties: tuple[Sortie, ...] = ()  # battery-sized flights over its way-points, in order

    @property
    def waypoints(self) -> tuple[tuple[XY, str], ...]:
        """Every way-point between take-off and landing, with its kind, in flight order."""
        if self.visits:
            return tuple((v.point_m, "sample") for v in self.visits)
        return tuple(w for a in self.areas for w in a.waypoints)

    @property
    def path_m(self) -> list[XY]:
        """The horizontal path: take-off, the main way-points (or sample points), landing."""
        inner = [v.point_m for v in self.visits]
        inner += [p for a in self.areas for p in a.route.waypoints]
        return [self.home_m, *inner, self.land_m]


@dataclass(frozen=True, slots=True)
class SamplingSummary:
    """How often the fleet samples every pond: one round's time and the fleet it takes."""

    round_s: float  # the longest AUP's round (take-off, every pond of its own, landing)
    met: bool  # round_s <= revisit_s
    aups_needed: int | None  # the fewest AUPs in 1..max_aups whose round meets revisit_s
    max_aups: int  # the largest fleet tried: 50, or one AUP per pond if there are fewer
    round_s_by_aups: tuple[float, ...]  # the round with 1, 2, ... AUPs, as far as was tried
    sorties: int  # sorties flown in one round, over every AUP
    swaps: int  # battery swaps in one round (a swap between two sorties of one AUP)


@dataclass(frozen=True, slots=True)
class FarmPlan:
    """The whole plan."""

    farm: Farm
    params: PlanParams
    aups: tuple[AupPlan, ...]
    warnings: tuple[str, ...] = field(default=())
    imbalance: float = 0.0  # (longest - shortest) / longest flight time
    min_separation_m: float = math.inf  # horizontal, between different AUPs' paths
    layered: bool = False  # True when AUPs fly at different altitudes
    sampling: SamplingSummary | None = None  # mode="sampling" only


def plan_farm(farm: Farm, params: PlanParams) -> FarmPlan:
    """Plan coverage of every pond, split among ``params.aups`` AUPs, take-off to landing (or,
    with ``params.mode == "sampling"``, one water sample per pond:
    `gcs.planning.sampling.plan_sampling`)."""
    if params.mode == "sampling":
        from gcs.planning.sampling import plan_sampling  # it builds on this module's types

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


def coverage_flight_s(
    length_m: float, turn_rad: float, params: PlanParams, alt_m: float
) -> float:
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


def aup_bases(farm: Farm, params: PlanParams, aups: int) -> list[Base]:
    """Each of ``aups`` AUPs' take-off and landing points in the farm's frame. AUP i takes the
    i-th given point (counting round again when there are more AUPs than points); without any,
    all take off from the first corner of the first pond; without landing points, each lands
    where it took off. Points more than 5 km from the farm are refused."""
    corner = farm.ponds[0].polygon_m.exterior.coords[0]
    homes = [_near_farm(farm, "home", ll) for ll in params.homes_lat_lon_deg]
    lands = [_near_farm(farm, "land", ll) for ll in params.lands_lat_lon_deg]
    if not homes:
        homes = [(float(corner[0]), float(corner[1]))]
    bases = []
    for i in range(aups):
        home_m = homes[i % len(homes)]
        bases.append((home_m, lands[i % len(lands)] if lands else home_m))
    return bases


def fleet_altitudes_m(
    params: PlanParams, paths: Sequence[Sequence[XY]]
) -> tuple[list[float], float]:
    """Each AUP's flight altitude, and the smallest horizontal distance between two AUPs' paths.
    AUPs whose paths come within two swaths of each other (always so when they share a take-off
    point) fly on altitude layers ``layer_m`` apart: AUP k at ``alt_m + k * layer_m``."""
    separation = min_separation_m(paths) if len(paths) > 1 else math.inf
    layered = len(paths) > 1 and separation < 2.0 * params.swath_m and params.layer_m > 0
    step_m = params.layer_m if layered else 0.0
    return [params.alt_m + k * step_m for k in range(len(paths))], separation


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
        raise ParamError(exc.name, exc.value, f"pond {piece.name!r}: {exc.reason}", exc.fix) \
            from None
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


#: A take-off or landing point farther than this from every pond is not at the farm, m.
NEAR_FARM_M = 5_000.0


def _gap_m(farm: Farm, lat_lon: LatLon) -> float:
    """Distance from a point to the farm's bounding box in its local frame, m."""
    x0, y0, x1, y1 = shapely.total_bounds([p.polygon_m for p in farm.ponds])
    x, y = farm.georef.point_to_local(lat_lon[1], lat_lon[0])
    return math.hypot(max(x0 - x, 0, x - x1), max(y0 - y, 0, y - y1))


def _swapped_farm_gap_m(farm: Farm, lat_lon: LatLon) -> float:
    """Distance from a point to the farm as it would be had its file's positions been written
    [lat, lon] (each read the other way round), m; infinite when that would put it beyond
    `POLAR_LAT_DEG` (no likelier than the farm as it is)."""
    lon_lat = [p for pond in farm.ponds for p in pond.exterior_lonlat]
    lons = [p[0] for p in lon_lat]
    lats = [p[1] for p in lon_lat]
    if max(abs(v) for v in lons) > POLAR_LAT_DEG:
        return math.inf
    # swapped: the longitudes become latitudes and the other way round
    lat = min(max(lat_lon[0], min(lons)), max(lons))
    lon = min(max(lat_lon[1], min(lats)), max(lats))
    _, _, dist_m = WGS84_GEOD.inv(lat_lon[1], lat_lon[0], lon, lat)
    return float(dist_m)


def _near_farm(farm: Farm, what: str, lat_lon: LatLon) -> XY:
    """The point in the farm's frame; `PlanError` when it is more than `NEAR_FARM_M` from the
    farm, naming a latitude/longitude swap (the point's, the farm file's, or either) when undoing
    it would put the point at the farm."""
    lat, lon = lat_lon
    gap = _gap_m(farm, lat_lon)
    if gap > NEAR_FARM_M:
        head = (
            f"{what}: {lat:g},{lon:g}; {gap / 1000:.1f} km from the farm, more than "
            f"{NEAR_FARM_M / 1000:g} km"
        )
        # Swapping the point's numbers or the farm's undoes the same mismatch; a swap that
        # would put the point or the farm beyond POLAR_LAT_DEG is not considered.
        point_swapped = abs(lon) <= POLAR_LAT_DEG and _gap_m(farm, (lon, lat)) <= NEAR_FARM_M
        farm_swapped = _swapped_farm_gap_m(farm, lat_lon) <= NEAR_FARM_M
        if farm_swapped and point_swapped:
            raise PlanError(
                f"{head}, but swapping either its numbers ({lon:g},{lat:g}) or those of every "
                "position of the farm file would put it at the farm; fix: give "
                f"--{what} {lon:g},{lat:g} if that is the point (LAT,LON, latitude first), else "
                f"write {farm.source}'s positions as [lon, lat] (RFC 7946)"
            )
        if farm_swapped:
            raise PlanError(
                f"{head}, but it is at the farm read with each position's numbers the other way "
                f"round: the farm file looks written [lat, lon]; fix: write {farm.source}'s "
                "positions as [lon, lat] (RFC 7946)"
            )
        if point_swapped:
            raise PlanError(
                f"{head}, but {lon:g},{lat:g} is at the farm: LON,LAT was given; fix: give "
                f"--{what} {lon:g},{lat:g} (LAT,LON, latitude first)"
            )
        raise PlanError(f"{head}; fix: give --{what} LAT,LON at the farm (latitude first)")
    return farm.georef.point_to_local(lon, lat)


def _centre(c: AreaCoverage) -> XY:
    p = c.flight_area_m.centroid
    return (float(p.x), float(p.y))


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
