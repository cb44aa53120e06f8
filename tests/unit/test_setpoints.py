"""gcs.flight.setpoints: the setpoint messages and their gap and lateness statistics."""

from __future__ import annotations

import pytest
from pymavlink.dialects.v20 import common as M

from gcs.flight.modechange import GapWatch
from gcs.flight.setpoints import POSITION_ONLY, POSITION_VELOCITY, VELOCITY_ONLY, SetpointStream


def stream(rate_hz: float = 25.0) -> SetpointStream:
    return SetpointStream(7, 1, rate_hz, GapWatch(stall_s=1.0, outage_s=2.0))


def roundtrip(msg: object) -> object:
    mav = M.MAVLink(None, 255, 190)
    return M.MAVLink(None).decode(bytearray(msg.pack(mav)))


def test_a_velocity_setpoint_is_velocity_only_in_the_local_frame_stamped_by_its_position() -> None:
    m = roundtrip(stream().velocity(12.345, (3.0, -4.0), 0.5))
    assert (m.target_system, m.target_component, m.coordinate_frame) == (
        7,
        1,
        M.MAV_FRAME_LOCAL_NED,
    )
    assert m.type_mask == VELOCITY_ONLY and m.time_boot_ms == 12345
    assert (m.vx, m.vy, m.vz) == pytest.approx((3.0, -4.0, 0.5))
    # Ignored: position (bits 0-2), acceleration (6-8), yaw and yaw rate; used: velocity.
    assert m.type_mask & 0b111 == 0b111 and m.type_mask & 0b111000 == 0


def test_a_global_target_carries_the_mask_it_is_given_and_wraps_its_stamp() -> None:
    s = stream()
    m = roundtrip(s.global_target(2**32 / 1000 + 1.5, POSITION_ONLY, 275350000, -803520000, 1.5,
                                  (0.0, 0.0), 0.0))  # fmt: skip
    assert m.coordinate_frame == M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    assert (m.lat_int, m.lon_int, m.alt) == (275350000, -803520000, pytest.approx(1.5))
    assert m.type_mask == POSITION_ONLY and m.type_mask & 0b111000 == 0b111000
    assert m.time_boot_ms == 1500  # 49.7 days of uptime wrap
    assert POSITION_VELOCITY & 0b111111 == 0  # position and velocity both used


def test_gaps_are_on_our_own_clock_and_a_long_one_is_noted() -> None:
    s = stream()
    assert s.sent(10.0, clock_s=10.01, own_s=100.0, position_step_s=0.04) is None
    assert s.sent(10.04, 10.05, own_s=100.04, position_step_s=0.04) is None
    note = s.sent(10.08, 10.09, own_s=101.6, position_step_s=0.04)  # we stalled 1.56 s
    assert note == "setpoints paused for 1.56 s (vehicle failsafe after 1 s)"
    assert s.gaps.stalled(10.09) and s.max_gap_s == pytest.approx(1.56) and s.count == 3


def test_a_pause_on_purpose_is_no_gap() -> None:
    s = stream()
    s.sent(10.0, 10.01, 100.0, 0.04)
    s.pause()
    assert s.sent(30.0, 30.01, 120.0, 0.04) is None and s.max_gap_s == 0.0


def test_late_means_more_than_one_period_after_the_quickest_answer() -> None:
    s = stream(rate_hz=25.0)  # period 0.04 s
    s.sent(10.0, 10.005, 1.0, 0.04)  # 5 ms: the transport latency
    s.sent(10.04, 10.084, 1.04, 0.04)  # 44 ms: 39 ms over, within a period
    s.sent(10.08, 10.13, 1.08, 0.04)  # 50 ms: 45 ms over: late
    assert (s.count, s.late) == (3, 1) and s.min_delay_s == pytest.approx(0.005)
