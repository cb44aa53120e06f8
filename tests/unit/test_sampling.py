"""Pond sampling: a point well inside every pond, each pond once, honest times, the fleet needed."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink2
from pyproj import Geod
from shapely import affinity
from shapely.geometry import Polygon, box

from gcs.mavlink.items import (
    MAV_CMD_NAV_DELAY,
    MAV_CMD_NAV_LAND,
    MAV_CMD_NAV_TAKEOFF,
    MAV_CMD_NAV_WAYPOINT,
    MissionItem,
)
from gcs.planfile.missions import mission_items
from gcs.planning.farm import Farm, load_farm
from gcs.planning.plan import FarmPlan, PlanParams
from gcs.planning.planner import plan_farm
from gcs.planning.sampling import MAX_AUPS, SAMPLE_TOLERANCE_M, sample_point
from sitl_harness.physics import VehicleLimits
from tests.conftest import MISSIONS, collection, feature, rect
from tests.support.sim_fixtures import MemoryGcs, make_sim

GEOD = Geod(ellps="WGS84")
FARM_60 = MISSIONS / "lh_farm_60_ponds.geojson"


def _brute_force_clearance_m(poly: Polygon, n: int = 120) -> float:
    """The largest distance to the boundary over an n x n grid of points inside the polygon."""
    x0, y0, x1, y1 = poly.bounds
    gx, gy = np.meshgrid(np.linspace(x0, x1, n), np.linspace(y0, y1, n))
    xs, ys = gx.ravel(), gy.ravel()
    inside = shapely.contains_xy(poly, xs, ys)
    pts = shapely.points(xs[inside], ys[inside])
    return float(shapely.distance(poly.boundary, pts).max())


@st.composite
def ponds(draw: st.DrawFn) -> Polygon:
    w, h = draw(st.floats(10, 400)), draw(st.floats(10, 400))
    poly = box(0, 0, w, h)
    shape = draw(st.sampled_from(["rect", "L", "holes"]))
    if shape == "L":
        poly = poly.difference(box(w * 0.4, h * 0.4, w + 1, h + 1))
    elif shape == "holes":  # an island in the middle and an aerator off to one side
        island = box(w * 0.35, h * 0.35, w * 0.65, h * 0.65)
        aerator = shapely.Point(w * 0.8, h * 0.2).buffer(min(w, h) * 0.05)
        poly = Polygon(poly.exterior, [island.exterior, aerator.exterior])
    return affinity.rotate(poly, draw(st.floats(0, 180)), origin=(0, 0))


@settings(max_examples=60, deadline=None)
@given(ponds())
def test_the_sample_point_is_inside_with_the_clearance_it_reports_and_near_the_best(
    poly: Polygon,
) -> None:
    (x, y), clearance_m = sample_point(poly)
    point = shapely.Point(x, y)
    assert poly.contains(point)  # never on an island or an aerator
    assert clearance_m == pytest.approx(poly.boundary.distance(point), abs=1e-9)
    assert clearance_m >= _brute_force_clearance_m(poly) - SAMPLE_TOLERANCE_M - 1e-9


@pytest.mark.parametrize(("w", "h"), [(100.0, 60.0), (37.0, 220.0), (50.0, 50.0)])
def test_a_rectangles_sample_point_is_half_its_short_side_from_the_edge(w: float, h: float) -> None:
    _, clearance_m = sample_point(box(0, 0, w, h))
    assert min(w, h) / 2 - SAMPLE_TOLERANCE_M <= clearance_m <= min(w, h) / 2 + 1e-9


def _geodesic_m(a: MissionItem, b: MissionItem) -> float:
    return float(GEOD.inv(a.lon_deg, a.lat_deg, b.lon_deg, b.lat_deg)[2])


def _flight_time_s(items: tuple[MissionItem, ...], params: PlanParams) -> float:
    """The mission's own time, from its items alone: horizontal legs between positions (on the
    ellipsoid, not in the planner's plane) at speed_m_s, altitude changes at climb_m_s, from the
    ground at take-off to the ground at the end, plus every hold (way-point param1, NAV_DELAY)."""
    horizontal_m = vertical_m = hold_s = 0.0
    last: MissionItem | None = None
    alt_m = 0.0
    for it in items:
        if it.kind == "home":
            continue
        if it.command == MAV_CMD_NAV_DELAY:
            hold_s += it.param1
        if it.command not in (MAV_CMD_NAV_WAYPOINT, MAV_CMD_NAV_LAND, MAV_CMD_NAV_TAKEOFF):
            continue
        if last is not None:
            horizontal_m += _geodesic_m(last, it)
        vertical_m += abs(it.z - alt_m)
        alt_m = it.z
        if it.command == MAV_CMD_NAV_WAYPOINT and not math.isnan(it.param1):
            hold_s += it.param1
        last = it
    return horizontal_m / params.speed_m_s + vertical_m / params.climb_m_s + hold_s


def _check_plan(farm: Farm, plan: FarmPlan) -> None:
    params = plan.params
    visits = [v for aup in plan.aups for v in aup.visits]
    assert sorted(v.pond.name for v in visits) == sorted(p.name for p in farm.ponds)
    assert len({(v.pond.feature_index, v.pond.part_index) for v in visits}) == len(farm.ponds)
    for v in visits:
        point = shapely.Point(v.point_m)
        assert v.pond.polygon_m.contains(point)
        assert v.pond.polygon_m.boundary.distance(point) >= v.clearance_m - 1e-9
    for aup in plan.aups:
        items = mission_items(aup, params, farm.georef)
        samples = [i for i in items if i.kind == "sample"]
        assert len(samples) == len(aup.visits) > 0  # each of its ponds once
        assert _flight_time_s(items, params) == pytest.approx(aup.duration_s, rel=1e-5)
    assert plan.sampling is not None
    assert plan.sampling.round_s == max(a.duration_s for a in plan.aups)
    assert plan.sampling.met == (plan.sampling.round_s <= params.revisit_s)


@pytest.mark.parametrize(
    ("name", "kwargs"),
    [
        ("lh_farm_60_ponds.geojson", {"aups": 2}),
        ("lh_farm_60_ponds.geojson", {"aups": 3, "dwell_s": 5.0, "sample_alt_m": 2.5}),
        (
            "al_west_alabama_catfish_grid_47_ponds.geojson",
            {"aups": 4, "sample": "land", "flavour": "ardupilot", "dwell_s": 30.0},
        ),
        ("tx_pond_with_island_and_aerator_holes.geojson", {}),
    ],
)
def test_every_pond_is_sampled_once_inside_it_and_the_times_are_the_missions_own(
    name: str,
    kwargs: dict,  # type: ignore[type-arg]
) -> None:
    farm = load_farm(MISSIONS / name)
    # One battery for the whole round and no measured overheads: the plan's time is the
    # mission's own (the sorties are checked against the time model below).
    one_battery = {"endurance_s": 1e6, "settle_s": 0.0, "sortie_overhead_s": 0.0}
    _check_plan(farm, plan_farm(farm, PlanParams(mode="sampling", **kwargs, **one_battery)))


def test_an_islands_pond_is_sampled_off_the_island_as_far_from_every_edge_as_can_be() -> None:
    farm = load_farm(MISSIONS / "tx_pond_with_island_and_aerator_holes.geojson")
    pond = farm.ponds[0]
    assert pond.polygon_m.interiors
    (visit,) = plan_farm(farm, PlanParams(mode="sampling")).aups[0].visits
    point = shapely.Point(visit.point_m)
    assert not any(Polygon(hole).contains(point) for hole in pond.polygon_m.interiors)
    best = _brute_force_clearance_m(pond.polygon_m, 200)
    assert visit.clearance_m >= best - SAMPLE_TOLERANCE_M


# A 40 min battery: a few AUPs, each round in several sorties (the default 25 min battery from the
# farm's corner needs 9 AUPs, whose search takes long; the README's figures).
@pytest.mark.parametrize("revisit_s", [3600.0, 2500.0])
def test_the_fleet_needed_is_the_smallest_that_meets_the_revisit_period(revisit_s: float) -> None:
    farm = load_farm(FARM_60)
    battery = {"endurance_s": 2400.0}
    one = plan_farm(farm, PlanParams(mode="sampling", revisit_s=revisit_s, **battery))
    assert one.sampling is not None and not one.sampling.met
    k = one.sampling.aups_needed
    assert k is not None and k > 1
    # Each fleet planned on its own: K - 1 AUPs take longer than the period, K do not.
    fewer, enough = (
        plan_farm(farm, PlanParams(mode="sampling", revisit_s=revisit_s, aups=n, **battery))
        for n in (k - 1, k)
    )
    assert fewer.sampling is not None and enough.sampling is not None
    assert fewer.sampling.round_s > revisit_s >= enough.sampling.round_s
    assert not fewer.sampling.met and enough.sampling.met
    assert enough.sampling.aups_needed == k
    assert one.sampling.round_s_by_aups == pytest.approx(
        [
            plan_farm(farm, PlanParams(mode="sampling", aups=n, **battery)).sampling.round_s  # type: ignore[union-attr]
            for n in range(1, k + 1)
        ]
    )


def test_when_even_fifty_aups_cannot_meet_the_period_it_says_so() -> None:
    farm = load_farm(FARM_60)
    plan = plan_farm(farm, PlanParams(mode="sampling", revisit_s=600.0))
    s = plan.sampling
    assert s is not None and s.aups_needed is None and not s.met
    assert s.max_aups == MAX_AUPS == 50 and len(s.round_s_by_aups) == 50
    assert min(s.round_s_by_aups) > 600.0


def test_a_farm_of_few_ponds_tries_no_more_aups_than_ponds() -> None:
    farm = load_farm(MISSIONS / "fl_fort_pierce_single_pond.geojson")
    plan = plan_farm(farm, PlanParams(mode="sampling", dwell_s=60.0, revisit_s=30.0))
    assert plan.sampling is not None
    assert plan.sampling.aups_needed is None and plan.sampling.max_aups == 1
    assert plan.sampling.round_s_by_aups == (plan.sampling.round_s,)


def test_layered_aups_are_split_knowing_their_longer_climbs() -> None:
    # A shared take-off point puts the AUPs on layers 3 m apart; the higher an AUP flies, the
    # longer each pond takes it (6 m more climbing per layer): the split must know, or the rounds
    # come out uneven (19 % apart for these three when split as if all flew at 7 m).
    # (One battery for the whole round: sorties and swaps come in steps of minutes.)
    farm = load_farm(FARM_60)
    plan = plan_farm(farm, PlanParams(mode="sampling", aups=3, endurance_s=1e6))
    assert plan.layered and [a.alt_m for a in plan.aups] == [7.0, 10.0, 13.0]
    assert plan.imbalance < 0.05


@pytest.mark.parametrize(
    ("kwargs", "words"),
    [
        ({"dwell_s": -1.0}, "dwell_s: -1; must be in [0, 3600] s"),
        ({"revisit_s": 0.0}, "revisit_s: 0; must be > 0 s"),
        ({"sample": "winch"}, "sample='winch' must be 'hover' or 'land'"),
        ({"sample_alt_m": 7.0}, "sample_alt_m=7 must be below alt_m=7"),
        ({"sample": "land"}, "sample='land' with flavour='px4': PX4 disarms"),
        ({"mode": "survey"}, "mode='survey' must be 'coverage' or 'sampling'"),
    ],
)
def test_bad_sampling_parameters_are_refused_clearly(kwargs: dict, words: str) -> None:  # type: ignore[type-arg]
    with pytest.raises(ValueError, match=words.replace("[", r"\[").replace("]", r"\]")):
        PlanParams(**{"mode": "sampling", **kwargs})


def test_more_aups_than_ponds_is_refused() -> None:
    farm = load_farm(MISSIONS / "fl_fort_pierce_single_pond.geojson")
    with pytest.raises(ValueError, match=r"aups=2 is more than the 1 pond\(s\) to sample"):
        plan_farm(farm, PlanParams(mode="sampling", aups=2))


@pytest.mark.parametrize("flavour", ["px4", "ardupilot"])
def test_the_simulated_autopilot_flies_a_hover_sampling_mission_as_planned(
    flavour: str,
    write_geojson,  # type: ignore[no-untyped-def]
) -> None:
    """The mission items, uploaded to the simulator's autopilot and flown in its own mission
    mode: every sample point is held at sample_alt_m for the dwell, and the flight takes about
    the estimated round time (the simulator accelerates, brakes and accepts a way-point within
    its radius; the estimate does none of that). ArduCopter's AUTO (the simulator's follows
    AC_WPNav, docs/plant.md) stops at every sample point within WPNAV_JERK 1 m/s^3, which the
    estimate does not count: 17 % longer here; ArduCopter SITL itself flew this mission in 264 s
    of flight time against the estimate's 181 s (docs/battery.md)."""
    home = (27.535, -80.352)  # the simulator's home
    d_lon, d_lat = 1 / 98_700.0, 1 / 110_850.0  # degrees per metre, about
    ponds = [
        feature(
            rect(
                home[1] + (40 + 90 * i) * d_lon,
                home[0] + (30 + 70 * j) * d_lat,
                60 * d_lon,
                45 * d_lat,
            ),
            name=f"P{i}{j}",
        )
        for i, j in itertools.product(range(2), range(2))
    ]
    farm = load_farm(write_geojson(collection(*ponds)))
    # The autopilot's own mission mode has none of our offboard loop's measured overheads.
    params = PlanParams(mode="sampling", flavour=flavour, homes_lat_lon_deg=(home,), dwell_s=10.0,
                        settle_s=0.0, sortie_overhead_s=0.0)  # fmt: skip
    (aup,) = plan_farm(farm, params).aups
    items = mission_items(aup, params, farm.georef)
    limits = VehicleLimits(max_climb_m_s=params.climb_m_s, max_descent_m_s=params.climb_m_s)
    g = MemoryGcs(make_sim(flavour=flavour, limits=limits))
    g.heartbeat_hz = 1.0
    wire = [
        mavlink2.MAVLink_mission_item_int_message(
            g.target,
            1,
            i.seq,
            i.frame,
            i.command,
            i.current,
            i.autocontinue,
            i.param1,
            i.param2,
            i.param3,
            i.param4,
            i.x,
            i.y,
            i.z,
            0,
        )
        for i in items
    ]
    assert g.upload(wire) == mavlink2.MAV_MISSION_ACCEPTED
    if flavour == "px4":
        assert g.set_mode_px4(4, 4) == 0  # AUTO.MISSION
    else:
        assert g.command(mavlink2.MAV_CMD_MISSION_START, 0, 0) == 0
    assert g.arm() == 0
    k = g.vehicle.kin
    points = [farm.georef.point_to_local(i.lon_deg, i.lat_deg) for i in items if i.kind == "sample"]
    held_s = [0.0] * len(points)
    times: dict[str, float] = {}

    def watch() -> None:
        east, north = k.east_m, k.north_m  # the simulator's home is the plan's
        plan_xy = (aup.home_m[0] + east, aup.home_m[1] + north)
        if k.alt_m > 0.5:
            times.setdefault("up", g.sim.now_s)
        elif "up" in times and k.on_ground:
            times.setdefault("down", g.sim.now_s)
        for n, p in enumerate(points):
            if math.dist(plan_xy, p) < 1.0 and abs(k.alt_m - params.sample_alt_m) < 0.5:
                held_s[n] += g.sim.dt_s

    assert g.advance_until(lambda: "down" in times, 3 * aup.duration_s, each_step=watch)
    reached = {m.seq for m in g.of_type("MISSION_ITEM_REACHED")}
    assert {i.seq for i in items if i.kind == "sample"} <= reached
    assert all(t >= params.dwell_s for t in held_s), held_s
    flown_s = times["down"] - times["up"]
    if flavour == "px4":
        assert flown_s == pytest.approx(aup.duration_s, rel=0.10)
    else:
        assert aup.duration_s < flown_s < 1.3 * aup.duration_s
