"""gcs.flight.vehicle: the vehicle's state from its messages, no link, no clock but the test's."""

from __future__ import annotations

import pytest
from pymavlink.dialects.v20 import common as M

from gcs.core.frames import NorthEast
from gcs.flight.vehicle import VehicleState

ARMED = M.MAV_MODE_FLAG_SAFETY_ARMED | M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
PX4_OFFBOARD = 6 << 16
PX4_HOLD = (4 << 16) | (3 << 24)


def heartbeat(custom_mode: int, base_mode: int = ARMED) -> M.MAVLink_heartbeat_message:
    return M.MAVLink_heartbeat_message(
        M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, base_mode, custom_mode, 4, 3
    )


def position(
    t_s: float, alt_m: float = 10.0, v_m_s: float = 5.0, lat_e7: int = 275350000
) -> M.MAVLink_global_position_int_message:
    cm_s = round(v_m_s * 100)
    return M.MAVLink_global_position_int_message(
        round(t_s * 1000),
        lat_e7,
        -803520000,
        round(alt_m * 1000),
        round(alt_m * 1000),
        cm_s,
        0,
        0,
        0,
    )


def to_local(lat_deg: float, lon_deg: float) -> NorthEast:
    return NorthEast((lat_deg - 27.535) * 111_000.0, (lon_deg + 80.352) * 98_000.0)


def test_heartbeats_give_mode_arming_and_their_gap_on_the_callers_clock() -> None:
    v = VehicleState()
    v.on_heartbeat(heartbeat(PX4_OFFBOARD), 100.0)
    assert v.in_offboard() and v.armed and v.heartbeats == 1 and v.heartbeat_gap_s == 0.0
    v.on_heartbeat(heartbeat(PX4_HOLD, base_mode=0), 103.5)
    assert not v.in_offboard() and not v.armed and v.heartbeat_gap_s == pytest.approx(3.5)
    assert v.mode_name() == f"PX4 mode 4.3 ({PX4_HOLD})"
    assert v.mode_is((4, 3), 5) and v.mode_is((4, 0), 5)  # sub 0: any sub mode of AUTO
    assert not v.in_mission()


def test_ardupilot_modes_are_mode_numbers() -> None:
    v = VehicleState(flavour="ardupilot")
    assert v.mode_name() == "unknown" and not v.in_offboard()
    v.on_heartbeat(heartbeat(4), 0.0)  # GUIDED
    assert v.in_offboard() and v.mode_name() == "ArduPilot mode 4"
    v.on_heartbeat(heartbeat(9), 1.0)
    assert v.in_land() and not v.in_offboard()


def test_positions_older_than_the_last_change_nothing() -> None:
    v = VehicleState()
    assert v.on_position(position(10.0), to_local, ground_alt_m=0.3)
    assert v.on_position(position(10.04, lat_e7=275350090), to_local, ground_alt_m=0.3)
    assert v.position_step_s == pytest.approx(0.04)
    before = (v.t_s, v.pos_n_e_m)
    assert not v.on_position(position(10.04, lat_e7=275360000), to_local, 0.3)  # duplicate
    assert not v.on_position(position(10.0, lat_e7=275360000), to_local, 0.3)  # reordered
    assert (v.t_s, v.pos_n_e_m) == before
    assert v.pos_n_e_m is not None and v.pos_n_e_m.north_m == pytest.approx(0.999, abs=1e-3)
    assert v.ground_speed_m_s == pytest.approx(5.0)


def test_on_the_ground_by_report_by_disarm_low_or_after_sitting_still() -> None:
    v = VehicleState()
    v.on_heartbeat(heartbeat(PX4_OFFBOARD), 0.0)
    v.on_position(position(20.0, alt_m=0.1, v_m_s=0.0), to_local, ground_alt_m=0.3)
    assert not v.on_ground(ground_still_s=3.0)  # low and still, but only just
    v.on_position(position(22.9, alt_m=0.1, v_m_s=0.1), to_local, 0.3)
    assert not v.on_ground(3.0)
    v.on_position(position(23.0, alt_m=0.1, v_m_s=0.1), to_local, 0.3)
    assert v.on_ground(3.0)  # 3 s low and still: ArduCopter in ground wind
    v.on_position(position(23.1, alt_m=0.1, v_m_s=1.0), to_local, 0.3)  # moving: starts over
    assert not v.on_ground(3.0) and v.still_since_t_s is None
    v.landed_state = M.MAV_LANDED_STATE_ON_GROUND
    assert v.on_ground(3.0) and v.landed() and not v.airborne(0.5)
    v.landed_state = M.MAV_LANDED_STATE_IN_AIR
    v.on_heartbeat(heartbeat(PX4_OFFBOARD, base_mode=0), 1.0)
    assert v.on_ground(3.0)  # disarmed at the water


def test_airborne_needs_armed_height_and_no_ground_report() -> None:
    v = VehicleState()
    v.on_position(position(1.0, alt_m=0.4), to_local, 0.3)
    v.on_heartbeat(heartbeat(PX4_OFFBOARD), 0.0)
    assert not v.airborne(alt_tolerance_m=0.5)
    v.on_position(position(2.0, alt_m=6.0), to_local, 0.3)
    assert v.airborne(0.5)
    v.on_heartbeat(heartbeat(PX4_OFFBOARD, base_mode=0), 1.0)
    assert not v.airborne(0.5)


def test_a_repeated_prearm_refusal_is_noted_once_other_texts_every_time() -> None:
    v = VehicleState()
    refusal = M.MAVLink_statustext_message(M.MAV_SEVERITY_CRITICAL, b"PreArm: EKF not ready")
    assert v.on_statustext(refusal) == "PreArm: EKF not ready"
    assert v.on_statustext(refusal) is None
    assert v.arm_refusals == ["PreArm: EKF not ready"]
    landed = M.MAVLink_statustext_message(M.MAV_SEVERITY_INFO, b"Landed")
    assert v.on_statustext(landed) == "Landed" and v.on_statustext(landed) == "Landed"
    utf8 = M.MAVLink_statustext_message(M.MAV_SEVERITY_INFO, "Tilt 30\u00b0".encode())
    assert v.on_statustext(utf8) == "Tilt 30\u00b0"  # UTF-8 kept (pymavlink's str has lost it)
    odd = M.MAVLink_statustext_message(M.MAV_SEVERITY_INFO, "caf\xe9".encode("latin-1"))
    assert v.on_statustext(odd) == "caf\ufffd"  # not UTF-8: replaced, never raised


def test_param_values_by_name_with_the_padding_stripped() -> None:
    v = VehicleState()
    v.on_param_value(M.MAVLink_param_value_message(b"ANGLE_MAX", 3000.0, 9, 1, 0))
    v.on_param_value(M.MAVLink_param_value_message(b"MPC_TILTMAX_AIR\0", 35.0, 9, 1, 0))
    assert v.param_values == {"ANGLE_MAX": 3000.0, "MPC_TILTMAX_AIR": 35.0}
