"""What a plan is: the planning inputs (`PlanParams`) and the plan of a farm (`FarmPlan`: per AUP
an `AupPlan` of areas or sample visits), with the take-off and landing points of each AUP and
the altitude layers that keep AUPs apart. Coverage (`gcs.planning.planner`) and sampling
(`gcs.planning.sampling`) both build these."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import shapely
from shapely.geometry import Polygon

from gcs.core.errors import ParamError, PlanError, plural
from gcs.core.frames import EastNorth, LatLon
from gcs.core.geo import WGS84_GEOD
from gcs.planning.coverage import (
    AreaCoverage,
    AreaRoute,
)
from gcs.planning.farm import POLAR_LAT_DEG, Farm, Pond
from gcs.planning.fleet import (
    Base,
    min_separation_m,
)
from gcs.planning.sorties import (
    DEFAULT_ENDURANCE_MIN,
    DEFAULT_RESERVE_PCT,
    DEFAULT_SWAP_MIN,
    Battery,
    Sortie,
)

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
    # their source in gcs.planning.sorties (a HAUCS-class battery, docs/battery.md).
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
            (
                "swath_m",
                self.swath_m,
                self.swath_m > 0,
                "the width of the strip one line covers must be > 0 m",
                "give {name} > 0",
            ),
            (
                "margin_m",
                self.margin_m,
                self.margin_m >= 0,
                "a distance inside each pond's edge cannot be negative",
                "give {name} >= 0",
            ),
            (
                "alt_m",
                self.alt_m,
                0 < self.alt_m <= MAX_ALT_M,
                f"must be in (0, {MAX_ALT_M:g}] m: {MAX_ALT_M:g} m above ground is the ceiling for "
                "small drones (EU open category; FAA Part 107: 400 ft)",
                f"give {{name}} at most {MAX_ALT_M:g} (HAUCS drones cruise at 7 m)",
            ),
            (
                "speed_m_s",
                self.speed_m_s,
                0 < self.speed_m_s <= 30,
                "must be in (0, 30] m/s, faster than any multirotor AUP cruises",
                "give {name} at most 30 (HAUCS drones cruise at 5 m/s)",
            ),
            (
                "climb_m_s",
                self.climb_m_s,
                0 < self.climb_m_s <= 10,
                "must be in (0, 10] m/s",
                "give {name} within (0, 10]",
            ),
            (
                "acceptance_radius_m",
                self.acceptance_radius_m,
                self.acceptance_radius_m > 0,
                "must be > 0 m",
                "give {name} > 0",
            ),
            (
                "turn_s",
                self.turn_s,
                0 <= self.turn_s <= 60,
                "must be in [0, 60] s",
                "give {name} within [0, 60]",
            ),
            (
                "layer_m",
                self.layer_m,
                0 <= self.layer_m <= 20,
                "must be in [0, 20] m",
                "give {name} within [0, 20]",
            ),
            (
                "endurance_s",
                self.endurance_s,
                self.endurance_s > 0,
                "a battery's flight time must be > 0 s",
                "give {name} > 0 (HAUCS-class AUPs: 20-30 min)",
            ),
            (
                "reserve_pct",
                self.reserve_pct,
                0 <= self.reserve_pct < 100,
                "the charge left at every landing must be in [0, 100) %",
                "give {name} within [0, 100) (the station's default: 25)",
            ),
            (
                "swap_s",
                self.swap_s,
                self.swap_s >= 0,
                "a battery swap cannot take negative time",
                "give {name} >= 0",
            ),
            ("settle_s", self.settle_s, self.settle_s >= 0, "must be >= 0 s", "give {name} >= 0"),
            (
                "sortie_overhead_s",
                self.sortie_overhead_s,
                self.sortie_overhead_s >= 0,
                "must be >= 0 s",
                "give {name} >= 0",
            ),
        ]
        for name, value, ok, reason, fix in checks:
            if not math.isfinite(value):
                raise ParamError(name, value, "is not a finite number", "give a number")
            if not ok:
                raise ParamError(name, value, reason, fix)
        if self.observation_points < 0:
            raise ParamError(
                "observation_points",
                self.observation_points,
                "a count of way-points cannot be negative",
                "give {name} >= 0",
            )
        if not 1 <= self.aups <= 50:
            raise ParamError(
                "aups", self.aups, "must be within 1..50 AUPs", "give {name} within 1..50"
            )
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
        # A plain pair (from a caller, a test) is read as LAT,LON, as the field's name says.
        points = tuple(LatLon(*ll) for ll in ((one,) if one is not None else many))
        for ll in points:
            if not (abs(ll.lat_deg) <= 90 and abs(ll.lon_deg) <= 180):
                raise PlanError(
                    f"{name}={ll.lat_deg:g},{ll.lon_deg:g} is not LAT,LON in degrees; "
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
            (
                "dwell_s",
                self.dwell_s,
                0 <= self.dwell_s <= 3600,
                "must be in [0, 3600] s (an hour on one pond)",
                "give {name} within [0, 3600]",
            ),
            ("revisit_s", self.revisit_s, self.revisit_s > 0, "must be > 0 s", "give {name} > 0"),
            (
                "sample_alt_m",
                self.sample_alt_m,
                self.sample_alt_m > 0,
                "must be > 0 m above home",
                "give {name} > 0",
            ),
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
            # See gcs.planfile.missions.mission_items: PX4 has no take-off again within a mission.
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
    waypoints: tuple[tuple[EastNorth, str], ...]  # main and observation points, in flight order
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
    point_m: EastNorth
    clearance_m: float  # to the nearest edge, the outline's or a hole's


@dataclass(frozen=True, slots=True)
class AupPlan:
    """The plan of one AUP: take-off, areas (coverage) or visits (sampling) in order, landing."""

    name: str
    sysid: int
    home_m: EastNorth
    land_m: EastNorth
    areas: tuple[AreaPlan, ...]
    path_length_m: float
    duration_s: float
    alt_m: float
    visits: tuple[SampleVisit, ...] = ()
    sorties: tuple[Sortie, ...] = ()  # battery-sized flights over its way-points, in order

    @property
    def waypoints(self) -> tuple[tuple[EastNorth, str], ...]:
        """Every way-point between take-off and landing, with its kind, in flight order."""
        if self.visits:
            return tuple((v.point_m, "sample") for v in self.visits)
        return tuple(w for a in self.areas for w in a.waypoints)

    @property
    def path_m(self) -> list[EastNorth]:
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


def aup_bases(farm: Farm, params: PlanParams, aups: int) -> list[Base]:
    """Each of ``aups`` AUPs' take-off and landing points in the farm's frame. AUP i takes the
    i-th given point (counting round again when there are more AUPs than points); without any,
    all take off from the first corner of the first pond; without landing points, each lands
    where it took off. Points more than 5 km from the farm are refused."""
    corner = farm.ponds[0].polygon_m.exterior.coords[0]
    homes = [_near_farm(farm, "home", ll) for ll in params.homes_lat_lon_deg]
    lands = [_near_farm(farm, "land", ll) for ll in params.lands_lat_lon_deg]
    if not homes:
        homes = [EastNorth(float(corner[0]), float(corner[1]))]
    bases = []
    for i in range(aups):
        home_m = homes[i % len(homes)]
        bases.append((home_m, lands[i % len(lands)] if lands else home_m))
    return bases


def fleet_altitudes_m(
    params: PlanParams, paths: Sequence[Sequence[EastNorth]]
) -> tuple[list[float], float]:
    """Each AUP's flight altitude, and the smallest horizontal distance between two AUPs' paths.
    AUPs whose paths come within two swaths of each other (always so when they share a take-off
    point) fly on altitude layers ``layer_m`` apart: AUP k at ``alt_m + k * layer_m``."""
    separation = min_separation_m(paths) if len(paths) > 1 else math.inf
    layered = len(paths) > 1 and separation < 2.0 * params.swath_m and params.layer_m > 0
    step_m = params.layer_m if layered else 0.0
    return [params.alt_m + k * step_m for k in range(len(paths))], separation


#: A take-off or landing point farther than this from every pond is not at the farm, m.
NEAR_FARM_M = 5_000.0


def _gap_m(farm: Farm, lat_lon: LatLon) -> float:
    """Distance from a point to the farm's bounding box in its local frame, m."""
    x0, y0, x1, y1 = shapely.total_bounds([p.polygon_m for p in farm.ponds])
    x, y = farm.georef.point_to_local(lat_lon.lon_deg, lat_lon.lat_deg)
    return math.hypot(max(x0 - x, 0, x - x1), max(y0 - y, 0, y - y1))


def _swapped_farm_gap_m(farm: Farm, lat_lon: LatLon) -> float:
    """Distance from a point to the farm as it would be had its file's positions been written
    [lat, lon] (each read the other way round), m; infinite when that would put it beyond
    `POLAR_LAT_DEG` (no likelier than the farm as it is)."""
    lon_lat = [p for pond in farm.ponds for p in pond.exterior_lonlat]
    lons = [p.lon_deg for p in lon_lat]
    lats = [p.lat_deg for p in lon_lat]
    if max(abs(v) for v in lons) > POLAR_LAT_DEG:
        return math.inf
    # swapped: the longitudes become latitudes and the other way round
    lat = min(max(lat_lon.lat_deg, min(lons)), max(lons))
    lon = min(max(lat_lon.lon_deg, min(lats)), max(lats))
    _, _, dist_m = WGS84_GEOD.inv(lat_lon.lon_deg, lat_lon.lat_deg, lon, lat)
    return float(dist_m)


def _near_farm(farm: Farm, what: str, lat_lon: LatLon) -> EastNorth:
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
        as_lon_lat = LatLon(lat_deg=lon, lon_deg=lat)  # the numbers given, read as LON,LAT
        point_swapped = abs(lon) <= POLAR_LAT_DEG and _gap_m(farm, as_lon_lat) <= NEAR_FARM_M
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
