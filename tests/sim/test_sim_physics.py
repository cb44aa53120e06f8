"""Kinematics and wind of the simulator (paper eq. 1-2), on sim time only."""

from __future__ import annotations

import dataclasses
import math
import random

import pytest
from pymavlink.dialects.v20 import common as M

from sitl_harness.physics import (
    DriftEvent,
    GaussMarkov,
    Kinematics,
    LocalTangentPlane,
    VehicleLimits,
    WindSettings,
)
from tests.support.sim_fixtures import MemoryGcs, make_sim, waypoint


def airborne(
    wind: WindSettings, seed: int = 1, alt_m: float = 10.0, limits: VehicleLimits | None = None
) -> Kinematics:
    k = Kinematics(limits or VehicleLimits(), wind, random.Random(seed))
    k.on_ground = False
    k.down_m = -alt_m
    return k


def test_zero_command_drifts_at_w0() -> None:
    k = airborne(WindSettings(w0_n_m_s=3.0, w0_e_m_s=-2.0))
    for _ in range(500):  # 10 s at 50 Hz
        k.step(0.02, 0.0, 0.0, 0.0, motors_on=True)
    assert k.north_m == pytest.approx(30.0, abs=1e-9)
    assert k.east_m == pytest.approx(-20.0, abs=1e-9)
    assert k.alt_m == pytest.approx(10.0)
    assert k.ground_velocity()[:2] == pytest.approx((3.0, -2.0))


def test_command_adds_to_wind_and_is_saturated() -> None:
    lim = VehicleLimits(max_speed_m_s=8.0)
    k = airborne(WindSettings(w0_e_m_s=1.0), limits=lim)
    for _ in range(1000):
        k.step(0.02, 50.0, 0.0, 0.0, motors_on=True)  # far above the limit
    assert math.hypot(k.vn_m_s, k.ve_m_s) == pytest.approx(8.0, rel=1e-6)
    vn, ve, _ = k.ground_velocity()
    assert (vn, ve) == pytest.approx((8.0, 1.0), rel=1e-6)


def test_acceleration_limit_and_first_order_response() -> None:
    lim = VehicleLimits(max_accel_m_s2=2.0, velocity_tau_s=0.3)
    k = airborne(WindSettings(), limits=lim)
    speeds = []
    for _ in range(100):
        k.step(0.02, 10.0, 0.0, 0.0, motors_on=True)
        speeds.append(k.vn_m_s)
    steps = [b - a for a, b in zip([0.0, *speeds[:-1]], speeds, strict=True)]
    assert max(steps) <= 2.0 * 0.02 + 1e-12  # never above a_max * dt
    assert speeds[-1] == pytest.approx(4.0, abs=0.05)  # 2 s of 2 m/s^2 (limit binds)


def test_takeoff_and_landing_on_water_at_alt_zero() -> None:
    k = Kinematics(
        VehicleLimits(max_climb_m_s=2.0, max_descent_m_s=1.0),
        WindSettings(w0_n_m_s=5),
        random.Random(0),
    )
    for _ in range(50):  # on the ground, motors off: nothing moves, not even by wind
        k.step(0.02, 3.0, 0.0, -1.0, motors_on=False)
    assert (k.north_m, k.alt_m, k.on_ground) == (0.0, 0.0, True)
    for _ in range(250):
        k.step(0.02, 0.0, 0.0, -5.0, motors_on=True)
    assert not k.on_ground
    assert k.alt_m == pytest.approx(2.0 * 5.0, abs=0.7)  # climb limit 2 m/s
    for _ in range(1500):
        k.step(0.02, 0.0, 0.0, 5.0, motors_on=True)
    assert k.on_ground and k.alt_m == 0.0
    assert k.ground_velocity() == (0.0, 0.0, 0.0)


def test_gust_process_statistics_match_configuration() -> None:
    """Mean, intensity and correlation time of the Gauss-Markov gusts, for two step sizes.

    Tolerances: over T seconds the sample mean of a first-order Gauss-Markov process has a
    standard deviation of about sigma * sqrt(2 tau / T), and the sample standard deviation and
    the lag-tau autocorrelation estimates a (relative) one of roughly sqrt(tau / T). We allow 5
    of those (3 for the autocorrelation, which still tells tau from 2 tau: exp(-1) vs exp(-0.5)).
    With a fixed seed the test is deterministic; the bounds say why it is not tuned to the seed.
    """
    sigma, tau = 2.0, 4.0
    for dt, duration_s in ((0.1, 20_000.0), (0.02, 4_000.0)):
        gm = GaussMarkov(sigma, tau, random.Random(42))
        n = round(duration_s / dt)
        xs = [gm.step(dt) for _ in range(n)]
        mean = sum(xs) / n
        var = sum((x - mean) ** 2 for x in xs) / n
        lag = round(tau / dt)
        cov = sum((xs[i] - mean) * (xs[i + lag] - mean) for i in range(n - lag)) / (n - lag)
        rel = math.sqrt(tau / duration_s)
        assert abs(mean) < 5 * sigma * math.sqrt(2 * tau / duration_s), (dt, mean)
        assert math.sqrt(var) == pytest.approx(sigma, rel=5 * rel), dt
        assert cov / var == pytest.approx(math.exp(-1.0), abs=3 * rel), dt


def test_wind_mean_is_w0_plus_zero_mean_gusts() -> None:
    k = airborne(
        WindSettings(w0_n_m_s=10.0, w0_e_m_s=0.0, gust_sigma_m_s=3.0, gust_tau_s=2.0), seed=7
    )
    n = 100_000  # 2000 s
    sn = se = 0.0
    for _ in range(n):
        k.step(0.02, 0.0, 0.0, 0.0, motors_on=True)
        wn, we = k.wind_n_e()
        sn += wn
        se += we
    tol = 5 * 3.0 * math.sqrt(2 * 2.0 / 2000.0)  # 5 sd of the sample mean (see above)
    assert sn / n == pytest.approx(10.0, abs=tol)
    assert se / n == pytest.approx(0.0, abs=tol)


def test_gusts_are_seeded() -> None:
    a = GaussMarkov(1.0, 3.0, random.Random(5))
    b = GaussMarkov(1.0, 3.0, random.Random(5))
    c = GaussMarkov(1.0, 3.0, random.Random(6))
    sa = [a.step(0.02) for _ in range(100)]
    assert sa == [b.step(0.02) for _ in range(100)]
    assert sa != [c.step(0.02) for _ in range(100)]


def test_push_moves_exactly_the_scripted_distance() -> None:
    k = airborne(WindSettings())
    k.push(20.0, 90.0, 2.0)  # 20 m towards east
    for _ in range(200):
        k.step(0.02, 0.0, 0.0, 0.0, motors_on=True)
    assert (k.north_m, k.east_m) == pytest.approx((0.0, 20.0), abs=1e-9)
    assert k.push_total_m == pytest.approx(20.0)


def test_tangent_plane_round_trip_and_scale() -> None:
    p = LocalTangentPlane(27.535, -80.352, 3.0)
    lat, lon = p.to_lat_lon(1000.0, -500.0)
    assert p.to_north_east(lat, lon) == pytest.approx((1000.0, -500.0), abs=1e-6)
    # 1 degree of latitude is ~110.8 km at 27.5 deg.
    assert p.to_north_east(28.535, -80.352)[0] == pytest.approx(110_800, rel=2e-3)


@pytest.mark.parametrize("flavour", ["px4", "ardupilot"])
def test_scripted_drift_happens_at_its_mission_item(flavour: str) -> None:
    """Fig. 7-8 of the paper: a push of D metres when item 3 becomes current."""
    sim = make_sim(flavour=flavour, drift_events=(DriftEvent(3, 20.0, 90.0, 2.0),))
    g = MemoryGcs(sim)
    plane = g.vehicle.plane
    base = 0 if flavour == "px4" else 1
    items = []
    if flavour == "ardupilot":
        items.append(waypoint(0, plane, 0, 0, 0))  # home placeholder
    items.append(waypoint(base, plane, 0, 0, 10, M.MAV_CMD_NAV_TAKEOFF))
    for i in range(1, 6):
        items.append(waypoint(base + i, plane, 40.0 * i, 0, 10))
    assert g.upload(items) == M.MAV_MISSION_ACCEPTED
    mode = (4, 4) if flavour == "px4" else (3,)
    if flavour == "px4":
        assert g.set_mode_px4(*mode) == 0
    else:
        assert g.set_mode_ap(*mode) == 0
    assert g.arm() == 0
    k = g.vehicle.kin
    max_east_before = 0.0
    while not any(m.seq == 3 for m in g.of_type("MISSION_CURRENT")):
        max_east_before = max(max_east_before, abs(k.east_m))
        g.step()
        assert sim.now_s < 120
    assert max_east_before < 0.5
    max_east_after = 0.0
    for _ in range(300):  # 6 s
        max_east_after = max(max_east_after, k.east_m)
        g.step()
    assert k.push_total_m == pytest.approx(20.0)
    assert max_east_after > 8.0  # the autopilot fights back at <= cruise speed meanwhile
    assert any("Drift 20 m at item 3" in m.text for m in g.of_type("STATUSTEXT"))
    # Pushed east (not north/west), then the autopilot flies back to the line.
    assert g.advance_until(
        lambda: any(m.seq == base + 5 for m in g.of_type("MISSION_ITEM_REACHED")), 120
    )
    assert abs(k.east_m) < 2.0


def test_turbulence_is_sitls_averaged_over_the_step_and_leaves_the_gusts_alone() -> None:
    # SIM_WIND_TURB 2: 1.005 * 2 m/s of speed towards a fresh direction at 1200 Hz; over a
    # 0.02 s step the mean of 24 such vectors, per axis 2 * sqrt(1.0101 / 48) = 0.29 m/s.
    # The same seed with and without it: the difference is the turbulence alone (the gusts,
    # 1.5 m/s, would dwarf it if their history changed).
    gusty = WindSettings(w0_n_m_s=5.0, gust_sigma_m_s=1.5, gust_tau_s=3.0)
    a = airborne(gusty, seed=3)
    b = airborne(dataclasses.replace(gusty, turbulence_m_s=2.0), seed=3)
    diffs = []
    for _ in range(20_000):
        a.step(0.02, 0.0, 0.0, 0.0, motors_on=True)
        b.step(0.02, 0.0, 0.0, 0.0, motors_on=True)
        (an, ae), (bn, be) = a.wind_n_e(), b.wind_n_e()
        diffs += [bn - an, be - ae]
    sd = 2.0 * math.sqrt(0.04 / (1 - 0.98**2) / (2 * 1200 * 0.02))
    mean = sum(diffs) / len(diffs)
    assert abs(mean) < 5 * sd / math.sqrt(len(diffs))
    assert math.sqrt(sum(d * d for d in diffs) / len(diffs)) == pytest.approx(sd, rel=0.03)
    # White: one step says nothing about the next.
    lag1 = sum(x * y for x, y in zip(diffs[0::2], diffs[2::2], strict=False)) / (len(diffs) / 2)
    assert abs(lag1) < 0.05 * sd * sd


def test_no_turbulence_on_the_ground() -> None:
    k = Kinematics(VehicleLimits(), WindSettings(turbulence_m_s=3.0), random.Random(1))
    for _ in range(100):
        k.step(0.02, 0.0, 0.0, 0.0, motors_on=False)
        assert k.wind_n_e() == (0.0, 0.0)
