"""gcs.flight.sample: one pond sample's dwell and altitude ramp, on virtual time."""

from __future__ import annotations

import math

import pytest

from gcs.core.frames import NorthEast
from gcs.flight.sample import SampleVisit

POINT = NorthEast(10.0, 20.0)


def visit(*, observed: bool = False, alt_m: float = 7.0, goal_m: float = 1.5) -> SampleVisit:
    return SampleVisit(3, POINT, 0, 0, 100.0, alt_m, goal_m, observed=observed)


def within_half_a_metre(err_m: float) -> bool:
    return err_m <= 0.5


def test_the_altitude_setpoint_ramps_at_the_climb_rate_and_stops_at_the_goal() -> None:
    v = visit(alt_m=7.0, goal_m=1.5)
    vz = [v.step_altitude(climb_m_s=1.0, dt_s=0.04) for _ in range(200)]
    assert vz[0] == pytest.approx(1.0)  # down, NED
    steps = sum(1 for x in vz if x != 0.0)
    assert steps == pytest.approx(5.5 / 0.04, abs=1)  # 5.5 m at 1 m/s in 0.04 s steps
    assert v.alt_sp_m == pytest.approx(1.5)  # there, not past it
    v.goal_alt_m = 7.0  # the climb back
    assert v.step_altitude(1.0, 0.04) == pytest.approx(-1.0)
    assert v.alt_sp_m == pytest.approx(1.54)


def test_the_dwell_counts_time_in_place_only_and_a_gap_as_at_most_stall_s() -> None:
    v = visit()
    v.dwelling, v.dwell_start_t_s = True, 110.0
    t = 110.0
    for k in range(50):  # 2 s in place at 25 Hz
        t += 0.04
        v.observe(t, NorthEast(10.0 + 0.3 * (-1) ** k, 20.0), 1.5, within_half_a_metre, 0.04, 1.0)
    assert v.held_s == pytest.approx(2.0)
    v.observe(t + 0.04, NorthEast(12.0, 20.0), 1.5, within_half_a_metre, 0.04, 1.0)  # blown off
    assert v.held_s == pytest.approx(2.0)
    v.observe(t + 3.04, NorthEast(10.0, 20.0), 1.5, within_half_a_metre, 3.0, 1.0)  # a 3 s gap
    assert v.held_s == pytest.approx(3.0)
    done = v.record(115.0, dwell_s=3.0, sample_alt_m=1.5)
    assert done.complete and done.held_s == pytest.approx(3.0)
    assert done.max_error_m == pytest.approx(2.0) and done.max_alt_error_m == 0.0
    assert done.rms_error_m == pytest.approx(math.sqrt((50 * 0.09 + 4.0) / 52))
    assert (done.index, done.start_t_s, done.dwell_start_t_s, done.end_t_s) == (
        3,
        100.0,
        110.0,
        115.0,
    )


def test_positions_before_the_dwell_are_not_counted() -> None:
    v = visit()
    for k in range(10):
        v.observe(100.0 + k * 0.04, POINT, 7.0, within_half_a_metre, 0.04, 1.0)
    assert v.held_s == 0.0 and not v.errors_m
    assert not v.record(101.0, 10.0, 1.5).complete


def test_a_watched_sample_in_auto_starts_its_dwell_once_in_place() -> None:
    v = visit(observed=True)
    v.observe(200.0, NorthEast(15.0, 20.0), 3.0, within_half_a_metre, 0.04, 1.0)
    assert not v.dwelling
    v.observe(200.04, NorthEast(10.1, 20.0), 1.5, within_half_a_metre, 0.04, 1.0)
    assert v.dwelling and v.dwell_start_t_s == 200.04 and v.held_s == pytest.approx(0.04)


def test_a_watched_sample_never_in_place_is_recorded_with_no_errors() -> None:
    v = visit(observed=True)
    done = v.record(250.0, dwell_s=10.0, sample_alt_m=1.5)
    assert done.dwell_start_t_s == 250.0 and not done.complete
    assert math.isnan(done.rms_error_m) and math.isnan(done.alt_m)
