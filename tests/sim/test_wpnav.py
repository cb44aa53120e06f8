"""AUTO on an autopilot plant follows the line between way-points (sitl_harness.wpnav)."""

from __future__ import annotations

import itertools
import math

import pytest
from pymavlink.dialects.v20 import common as M

from sitl_harness.physics import DriftEvent, WindSettings
from sitl_harness.wpnav import (
    CORNER_DV_M_S,
    WPNAV_ACCEL_M_S2,
    WPNAV_JERK_M_S3,
    LegFollower,
    braking_distance_m,
    corner_speed_m_s,
)
from tests.support.sim_fixtures import MemoryGcs, make_sim, waypoint


def test_corner_speed_full_straight_on_zero_at_right_angles_and_at_the_end() -> None:
    assert corner_speed_m_s((0, 0), (10, 0), (20, 0), 5.0) == pytest.approx(5.0)
    assert corner_speed_m_s((0, 0), (10, 0), (10, 10), 5.0) == 0.0
    assert corner_speed_m_s((0, 0), (10, 0), (0, 0), 5.0) == 0.0  # turning back
    assert corner_speed_m_s((0, 0), (10, 0), None, 5.0) == 0.0
    # 30 deg: the velocity changes by CORNER_DV_M_S, 2 v sin(15 deg).
    after = (10 + math.cos(math.radians(30)), math.sin(math.radians(30)))
    v = corner_speed_m_s((0, 0), (10, 0), after, 5.0)
    assert 2 * v * math.sin(math.radians(15)) == pytest.approx(CORNER_DV_M_S)


def test_braking_distance_is_what_a_jerk_limited_stop_covers() -> None:
    for v in (0.5, 2.0, 5.0, 10.0):
        # Integrate the same symmetric profile numerically: jerk up to the peak, back down.
        dt, a, speed, dist, a_peak = (
            1e-4,
            0.0,
            v,
            0.0,
            min(WPNAV_ACCEL_M_S2, math.sqrt(v * WPNAV_JERK_M_S3)),
        )
        t_ramp = a_peak / WPNAV_JERK_M_S3
        t_flat = max(0.0, v / a_peak - t_ramp)
        t = 0.0
        while speed > 0:
            if t < t_ramp:
                a = WPNAV_JERK_M_S3 * t
            elif t < t_ramp + t_flat:
                a = a_peak
            else:
                a = max(a_peak - WPNAV_JERK_M_S3 * (t - t_ramp - t_flat), 1e-3)
            speed -= a * dt
            dist += max(speed, 0.0) * dt
            t += dt
        assert braking_distance_m(v, 0.0, WPNAV_ACCEL_M_S2, WPNAV_JERK_M_S3) == pytest.approx(
            dist, rel=0.02
        ), v
    assert braking_distance_m(3.0, 5.0, 2.5, 1.0) == 0.0


def _fly_leg(f: LegFollower, length_m: float, dt_s: float = 0.02) -> list[float]:
    """A vehicle that does exactly what it is told, along the leg; returns the target speeds."""
    f.start((0.0, 0.0), (length_m, 0.0), 0.0, from_rest=True)
    pos, speeds = (0.0, 0.0), []
    for _ in range(round(120 / dt_s)):
        vel = f.step(dt_s, pos, (0.0, 0.0) if not speeds else (speeds[-1], 0.0), 5.0)
        pos = (pos[0] + vel[0] * dt_s, pos[1] + vel[1] * dt_s)
        speeds.append(f.target_speed_m_s)
        if f.target_at_end and f.target_speed_m_s == 0.0:
            break
    return speeds


def test_target_speeds_up_and_stops_within_the_accel_and_jerk_limits() -> None:
    f = LegFollower(gain_1_s=1.0)
    speeds = _fly_leg(f, 100.0)
    assert f.target_at_end and f.target() == pytest.approx((100.0, 0.0), abs=0.05)
    assert max(speeds) == pytest.approx(5.0, abs=1e-6)
    acc = [(b - a) / 0.02 for a, b in itertools.pairwise(speeds)]
    assert max(abs(x) for x in acc) <= WPNAV_ACCEL_M_S2 + 1e-6
    jerk = [(b - a) / 0.02 for a, b in itertools.pairwise(acc)]
    # The crossing onto the cap lands on it: one step may cut the acceleration at once.
    assert sorted(abs(x) for x in jerk)[-3] <= WPNAV_JERK_M_S3 + 1e-6


def test_target_waits_for_a_vehicle_that_is_blown_back() -> None:
    f = LegFollower(gain_1_s=1.0)
    f.start((0.0, 0.0), (100.0, 0.0), 0.0, from_rest=True)
    for _ in range(500):  # 10 s: the target runs up to speed with the vehicle on it
        tn, te = f.target()
        f.step(0.02, (tn, te), (f.target_speed_m_s, 0.0), 5.0)
    held = f.target()
    vehicle = (held[0] - 0.3, 0.0)
    for _ in range(250):  # 5 s of being blown back at 1 m/s
        cmd = f.step(0.02, vehicle, (-1.0, 0.0), 5.0)
        vehicle = (vehicle[0] - 0.02, 0.0)
    assert f.target()[0] == pytest.approx(held[0], abs=0.1)  # it waited
    assert cmd[0] > 0.0  # and the command is back towards it


def _mission(g: MemoryGcs, legs: list[tuple[float, float]], alt_m: float = 10.0) -> list:
    plane = g.vehicle.plane
    items = [waypoint(0, plane, 0, 0, 0), waypoint(1, plane, 0, 0, alt_m, M.MAV_CMD_NAV_TAKEOFF)]
    for n, e in legs:
        items.append(waypoint(len(items), plane, n, e, alt_m, p2=2.0))
    items.append(waypoint(len(items), plane, *legs[-1], 0, M.MAV_CMD_NAV_LAND))
    return items


def test_auto_holds_the_line_in_a_cross_wind_and_flies_through_observation_points() -> None:
    # ArduPilot flavour: the identified ArduCopter plant. A 120 m line north with an
    # observation point half-way, 6 m/s of wind across it (towards east), then a corner.
    g = MemoryGcs(make_sim(flavour="ardupilot", wind=WindSettings(w0_e_m_s=6.0)))
    g.heartbeat_hz = 1.0
    items = _mission(g, [(0.0, 0.0), (60.0, 0.0), (120.0, 0.0), (120.0, 30.0)])
    assert g.upload(items) == M.MAV_MISSION_ACCEPTED
    assert g.command(M.MAV_CMD_MISSION_START, 0, 0) == 0
    assert g.arm() == 0
    k = g.vehicle.kin
    off: list[float] = []
    speed_at_mid: list[float] = []

    def watch() -> None:
        cur = g.last("MISSION_CURRENT")
        if cur is None or cur.seq not in (3, 4):
            return
        if 10.0 < k.north_m < 110.0:
            off.append(abs(k.east_m))
        if abs(k.north_m - 60.0) < 2.0:
            gn, _, _ = k.ground_velocity()
            speed_at_mid.append(gn)

    assert g.advance_until(lambda: not g.ap.armed, 240, each_step=watch)
    reached = [m.seq for m in g.of_type("MISSION_ITEM_REACHED")]
    assert reached == sorted(set(reached)) and {2, 3, 4, 5, 6} <= set(reached)
    assert off and max(off) < 0.3
    assert min(speed_at_mid) > 4.5  # straight on through the observation point


def test_auto_comes_back_to_the_line_after_a_drift_not_straight_to_the_way_point() -> None:
    # 10 m east at the start of a 120 m line north: steering at the way-point would close the
    # 10 m over the whole leg (still 5 m off half-way); following the line, it is back in ~10 s.
    g = MemoryGcs(make_sim(flavour="ardupilot", drift_events=(DriftEvent(3, 10.0, 90.0, 1.0),)))
    g.heartbeat_hz = 1.0
    assert g.upload(_mission(g, [(0.0, 0.0), (120.0, 0.0)])) == M.MAV_MISSION_ACCEPTED
    assert g.command(M.MAV_CMD_MISSION_START, 0, 0) == 0
    assert g.arm() == 0
    k = g.vehicle.kin
    off_after_50_m: list[float] = []

    def watch() -> None:
        if 50.0 < k.north_m < 110.0:
            off_after_50_m.append(abs(k.east_m))

    assert g.advance_until(lambda: not g.ap.armed, 240, each_step=watch)
    assert k.push_total_m == pytest.approx(10.0)
    assert off_after_50_m and max(off_after_50_m) < 0.5
