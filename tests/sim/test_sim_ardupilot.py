"""The simulator's ArduPilot flavour has what ArduCopter SITL showed us (README, "What the
simulator models"), so the fast tests catch what the real autopilot would."""

from __future__ import annotations

import json
import math

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from sitl_harness.physics import WindSettings
from sitl_harness.sim import SimSettings
from tests.conftest import DATA
from tests.support.sim_fixtures import MemoryGcs, flying, make_sim

M = mavlink2
NAN_RECORD = json.loads((DATA / "ardupilot" / "nan_params.json").read_text())
# Sensible params per command, as the recording used them.
BASE = {
    511: [33, 200_000, 0, 0, 0, 0, 0],
    510: [33, 0, 0, 0, 0, 0, 0],
    512: [33, 0, 0, 0, 0, 0, 0],
    400: [0, 0, 0, 0, 0, 0, 0],
    176: [1, 5, 0, 0, 0, 0, 0],
    22: [0, 0, 0, 0, 27.535, -80.352, 5],
    21: [0, 0, 0, 0, 27.535, -80.352, 0],
    300: [0, 0, 0, 0, 0, 0, 0],
    192: [-1, 1, 0, 0, 27.535, -80.352, 5],
}


def _with_nan(key: str) -> tuple[int, list[float]]:
    command, index = (int(v) for v in key.split(":"))
    params = [float(p) for p in BASE[command]]
    params[index - 1] = math.nan
    return command, params


@pytest.mark.parametrize("key", NAN_RECORD["crash"] + NAN_RECORD["alive"])
def test_nan_in_a_param_crashes_it_where_it_crashed_arducopter(key: str) -> None:
    g = MemoryGcs(make_sim(flavour="ardupilot"))
    g.step()
    command, params = _with_nan(key)
    result = g.command(command, *(float(p) for p in params))
    g.clear()
    g.advance(3.0)
    if key in NAN_RECORD["crash"]:
        # Dead as the real process: no ACK, nothing sent from then on, and it says why.
        assert result == -1 and g.vehicle.failed and g.inbox == []
        assert "Floating point exception" in (g.ap.crashed or "")
    else:
        assert result != -1 and not g.vehicle.failed and g.of_type("HEARTBEAT")


def test_px4_flavour_never_crashes_on_nan() -> None:
    g = MemoryGcs(make_sim(flavour="px4"))
    g.step()
    command, params = _with_nan("511:2")
    assert g.command(command, *params) != -1 and not g.vehicle.failed


def test_not_armable_until_the_estimator_has_settled() -> None:
    g = MemoryGcs(make_sim(flavour="ardupilot", ekf_settle_s=40.0))
    g.heartbeat_hz = 1.0
    g.step()
    assert g.set_mode_ap(4) == M.MAV_RESULT_ACCEPTED  # GUIDED, as ArduCopter SITL took it
    assert g.arm() == M.MAV_RESULT_FAILED
    texts = [
        bytes(m.text, "latin-1") if isinstance(m.text, str) else bytes(m.text)
        for m in g.of_type("STATUSTEXT")
    ]
    assert any(t.startswith(b"Arm: Need Position Estimate") for t in texts), texts
    assert not g.ap.armed
    g.advance(40.0)
    assert g.arm() == M.MAV_RESULT_ACCEPTED and g.ap.armed


def test_flavour_defaults_are_the_real_autopilots() -> None:
    ap = SimSettings(flavour="ardupilot").autopilot_settings(0)
    px4 = SimSettings(flavour="px4").autopilot_settings(0)
    assert (ap.mission_capacity_items, ap.ekf_settle_s, ap.mission_ready_s) == (650, 40.0, 2.0)
    assert (px4.mission_capacity_items, px4.ekf_settle_s, px4.mission_ready_s) == (1000, 0, 0)
    assert (
        SimSettings(flavour="ardupilot", mission_capacity_items=7)
        .autopilot_settings(0)
        .mission_capacity_items
        == 7
    )


def test_an_undetected_landing_needs_a_forced_disarm() -> None:
    g = flying("ardupilot", land_detect=False)
    assert g.set_mode_ap(9) == M.MAV_RESULT_ACCEPTED  # LAND
    assert g.advance_until(lambda: g.vehicle.kin.on_ground, 30)
    g.advance(5.0)
    assert g.ap.armed  # no auto-disarm: it does not know it landed
    assert g.last("EXTENDED_SYS_STATE").landed_state != M.MAV_LANDED_STATE_ON_GROUND
    assert g.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0) == M.MAV_RESULT_DENIED
    assert g.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196) == M.MAV_RESULT_ACCEPTED
    assert not g.ap.armed


def _param(g: MemoryGcs, name: str) -> list[float]:
    g.clear()
    g.send(M.MAVLink_param_request_read_message(g.target, 1, name.encode(), -1))
    g.advance(0.5)
    return [
        float(m.param_value) for m in g.of_type("PARAM_VALUE") if m.param_id.rstrip("\0") == name
    ]


def test_the_tilt_limit_is_answered_and_an_unknown_name_is_not() -> None:
    g = MemoryGcs(make_sim(flavour="ardupilot"))
    g.step()
    plant = g.vehicle.kin.response
    assert plant is not None  # the flavour flies the identified ArduCopter plant
    assert _param(g, "ANGLE_MAX") == [pytest.approx(100.0 * plant.lean_max_deg, abs=0.01)]
    assert _param(g, "NO_SUCH_PARAM") == []  # ArduCopter answers nothing


def test_attitude_shows_the_tilt_of_the_plant_into_the_wind() -> None:
    g = flying("ardupilot", wind=WindSettings(w0_e_m_s=8.0))
    g.request_streams()
    for _ in range(100):  # 2 s at 50 Hz of zero velocity: it leans into the wind
        g.velocity_sp(0.0, 0.0, 0.0)
        g.step()
    att = g.last("ATTITUDE")
    accel = g.vehicle.kin.thrust_accel_n_e()
    assert accel is not None and att is not None
    tilt = math.acos(math.cos(att.roll) * math.cos(att.pitch))
    assert tilt == pytest.approx(math.atan(math.hypot(*accel) / 9.80665), abs=0.01)
    assert math.degrees(tilt) > 3.0  # holding station against 8 m/s takes a lean
