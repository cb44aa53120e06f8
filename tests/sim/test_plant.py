"""The autopilots' velocity responses (sitl_harness.plant, docs/plant.md), on sim time only."""

from __future__ import annotations

import dataclasses
import json
import math
import random

import numpy as np
import pytest

from sitl_harness.cli import UsageError, parse_settings
from sitl_harness.physics import Kinematics, VehicleLimits, WindSettings
from sitl_harness.plant import FLAVOUR_PLANT, PLANTS, ResponseParams, ResponseState
from sitl_harness.sim import SimSettings
from tests.conftest import DATA
from tests.support.sim_fixtures import flying

DT_S = 0.02
MODEL = DATA / "ardupilot" / "velocity_response.json"
ARDUPILOT = PLANTS["ardupilot"]
assert ARDUPILOT is not None


def run(
    params: ResponseParams,
    seconds: float,
    cmd: tuple[float, float],
    wind: tuple[float, float] = (0.0, 0.0),
    wind0: tuple[float, float] = (0.0, 0.0),
) -> tuple[np.ndarray, np.ndarray]:
    """Ground velocity and shaped-target acceleration at every step, from a steady hover in
    wind0, the wind then ``wind``."""
    s = ResponseState(params, DT_S, wind_m_s=complex(*wind0))
    vel, acc = [], []
    for _ in range(round(seconds / DT_S)):
        v = s.step(DT_S, complex(*cmd), complex(*wind))
        vel.append((v.real, v.imag))
        acc.append((s.accel_t.real, s.accel_t.imag))
    return np.array(vel), np.array(acc)


def test_the_committed_model_is_the_fitted_one() -> None:
    """sitl_harness's ArduPilot plant is what tests/bench/ardupilot_sysid.py wrote."""
    fitted = json.loads(MODEL.read_text())["params"]
    assert dataclasses.asdict(ARDUPILOT) == pytest.approx(fitted)


def test_step_response_has_the_delay_acceleration_and_jerk_limits() -> None:
    vel, acc = run(ARDUPILOT, 15.0, (5.0, 0.0))
    before = round(ARDUPILOT.delay_s / DT_S) - 1
    assert np.abs(vel[:before]).max() < 1e-9  # nothing before the transport delay
    a = np.hypot(*acc.T)
    assert a.max() == pytest.approx(ARDUPILOT.accel_max_m_s2, rel=1e-3)
    assert np.abs(np.diff(a)).max() <= ARDUPILOT.jerk_max_m_s3 * DT_S + 1e-9
    # Accelerating at no more than the limit: 90 % takes at least 4.5 m/s / accel_max.
    t90 = np.argmax(vel[:, 0] >= 4.5) * DT_S
    assert t90 >= 4.5 / ARDUPILOT.accel_max_m_s2
    assert t90 <= 4.5 / ARDUPILOT.accel_max_m_s2 + ARDUPILOT.delay_s + 1.5
    assert vel[-1] == pytest.approx([5.0, 0.0], abs=0.02)


def test_wind_leakage_decays_as_fitted() -> None:
    """A step of 8 m/s wind while hovering: the ground-velocity error peaks and decays with the
    peak and 1/e time the identification reported for the model. A smaller step comes back to
    the point (a position target); 8 m/s blows it past the clamp of the position error, which
    drags the target along and leaves it off the point (docs/plant.md: ArduCopter came back to
    within 0.11 m)."""
    leak = json.loads(MODEL.read_text())["wind_step_leakage"]
    vel, _ = run(ARDUPILOT, 30.0, (0.0, 0.0), wind=(-8.0, 0.0))
    speed = np.hypot(*vel.T)
    k = int(np.argmax(speed))
    assert speed[k] / 8.0 == pytest.approx(leak["peak_m_s_per_m_s"], rel=0.1)
    decay_s = np.argmax(speed[k:] < speed[k] / math.e) * DT_S
    assert decay_s == pytest.approx(leak["decay_s"], abs=0.1)
    assert speed[-1] < 0.01
    offset_m = np.hypot(*(vel.sum(axis=0) * DT_S))
    assert ARDUPILOT.pos_error_max_m / 2 < offset_m < 1.0
    vel, _ = run(ARDUPILOT, 30.0, (0.0, 0.0), wind=(-4.0, 0.0))
    assert np.hypot(*(vel.sum(axis=0) * DT_S)) < 0.05  # back where it was: a position target


def test_lean_limit_caps_the_airspeed() -> None:
    """Into a wind it cannot beat, the ground speed falls short by the airspeed the tilt
    limit allows against the drag."""
    vel, _ = run(ARDUPILOT, 20.0, (8.0, 0.0), wind=(-8.0, 0.0), wind0=(-8.0, 0.0))
    air_max = ARDUPILOT.drag_m_s2(complex(vel[-1, 0] + 8.0, 0.0)).real
    assert air_max == pytest.approx(ARDUPILOT.accel_lean_m_s2, rel=0.02)
    assert vel[-1, 0] < 8.0


def test_px4_plant_tracks_velocity_without_a_position_target() -> None:
    px4 = PLANTS["px4"]
    assert px4 is not None and px4.pos_p_1_s == 0.0
    vel, _ = run(px4, 40.0, (0.0, 0.0), wind=(-8.0, 0.0))
    assert vel[-1] == pytest.approx([0.0, 0.0], abs=0.01)
    assert np.hypot(*(vel.sum(axis=0) * DT_S)) > 0.1  # blown off and not brought back


def test_kinematic_plant_is_the_default_and_unchanged() -> None:
    assert FLAVOUR_PLANT["px4"] == "kinematic"
    for flavour in ("px4", "ardupilot"):
        assert SimSettings(flavour=flavour).plant_name == FLAVOUR_PLANT[flavour]
        assert SimSettings(flavour=flavour, plant="kinematic").plant_name == "kinematic"
    k = Kinematics(VehicleLimits(), WindSettings(w0_n_m_s=3.0), random.Random(1))
    assert k.response is None
    k.on_ground = False
    k.down_m = -10.0
    k.step(DT_S, 0.0, 0.0, 0.0, motors_on=True)
    assert k.ground_velocity()[:2] == (3.0, 0.0)  # p_dot = v + w at once


def test_simulator_flies_the_selected_plant_in_guided_and_hold() -> None:
    """Velocity setpoints go through the plant; the simulator's own position hold (the modes
    AUTO uses) leaves the wind to the plant, which holds the point in 8 m/s of wind."""
    g = flying("ardupilot", plant="ardupilot", wind=WindSettings(w0_e_m_s=8.0))
    k = g.vehicle.kin
    assert k.response == ARDUPILOT
    n0, e0 = k.north_m, k.east_m
    g.advance(5.0, each_step=lambda: g.velocity_sp(5.0, 0.0, 0.0))
    assert k.ground_velocity()[0] == pytest.approx(5.0, abs=0.3)
    assert abs(k.east_m - e0) < 0.5
    assert g.set_mode_ap(5) == 0  # LOITER
    g.advance(10.0)
    n1, e1 = k.north_m, k.east_m
    g.advance(5.0)
    assert math.hypot(k.north_m - n1, k.east_m - e1) < 0.3
    assert n1 > n0


def test_bad_plant_values_are_refused() -> None:
    with pytest.raises(ValueError, match="plant='fast' must be one of kinematic, ardupilot"):
        SimSettings(plant="fast")
    with pytest.raises(UsageError, match=r"^--plant='fast' must be kinematic, ardupilot or px4$"):
        parse_settings(["--home", "27.5,-80.3", "--plant", "fast"])
    settings, _ = parse_settings(["--home", "27.5,-80.3", "--plant", "PX4"])
    assert settings.plant == "px4"
    with pytest.raises(ValueError, match="delay_s=-1"):
        dataclasses.replace(ARDUPILOT, delay_s=-1.0)
    with pytest.raises(ValueError, match="lean_max_deg=90"):
        dataclasses.replace(ARDUPILOT, lean_max_deg=90.0)
