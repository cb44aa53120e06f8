"""gcs.station.distress: which readings are distress calls, merging, staleness, response time;
on virtual time (wall and link seconds given by the test)."""

from __future__ import annotations

import math

import pytest

from gcs.station.distress import (
    DistressBook,
    PondReading,
    Responder,
    Verdict,
    first_there,
    ground_speed_m_s,
)

WALL0 = 1_800_000_000.0  # a Unix time


def reading(pond: str, do: float, age_s: float = 5.0, now: float = WALL0) -> PondReading:
    return PondReading(pond, do, 29.5, now - age_s)


def book() -> DistressBook:
    return DistressBook(3.0, {"P7": 4.0}, merge_s=600.0, stale_s=300.0)


def test_below_the_threshold_is_a_call_at_or_above_it_is_not() -> None:
    b = book()
    assert b.reading(reading("P1", 3.0), WALL0, 100.0)[0] is Verdict.OK
    verdict, call = b.reading(reading("P1", 2.1), WALL0, 100.0)
    assert verdict is Verdict.CALL and (call.pond, call.do_mg_l, call.called_s) == (
        "P1",
        2.1,
        100.0,
    )
    assert list(b.waiting) == ["P1"] and call.response_s is None


def test_a_pond_s_own_threshold_overrides_the_farm_s() -> None:
    b = book()
    assert b.threshold_mg_l("P7") == 4.0 and b.threshold_mg_l("P1") == 3.0
    assert b.reading(reading("P7", 3.5), WALL0, 0.0)[0] is Verdict.CALL
    assert b.reading(reading("P1", 3.5), WALL0, 0.0)[0] is Verdict.OK


def test_repeated_calls_merge_while_waiting_and_just_after_the_sample() -> None:
    b = book()
    _, first = b.reading(reading("P1", 2.1), WALL0, 100.0)
    verdict, into = b.reading(reading("P1", 1.9, now=WALL0 + 30), WALL0 + 30, 130.0)
    assert verdict is Verdict.MERGED and into is first and len(b.waiting) == 1
    answered = b.answer("P1", 250.0, 2)
    assert answered is first and first.response_s == pytest.approx(150.0)
    assert b.waiting == {} and b.answered == [first] and first.sysid == 2
    assert b.recent("P1", 849.0) is first and b.recent("P1", 850.0) is None
    # Just sampled: a low reading merges into the answered call ...
    assert b.reading(reading("P1", 2.0, now=WALL0 + 200), WALL0 + 200, 400.0) == (
        Verdict.MERGED,
        first,
    )
    # ... until merge_s after the sample: then it is a new call.
    verdict, again = b.reading(reading("P1", 2.0, now=WALL0 + 700), WALL0 + 700, 850.0)
    assert verdict is Verdict.CALL and again is not first


@pytest.mark.parametrize("age_s", [300.1, 10_000.0, -300.0, -5_000.0])
def test_stale_or_future_readings_count_for_nothing(age_s: float) -> None:
    b = book()
    assert b.reading(reading("P1", 0.5, age_s), WALL0, 0.0)[0] is Verdict.STALE
    assert b.waiting == {}


def test_a_sample_no_call_waited_for_answers_nothing() -> None:
    b = book()
    assert b.answer("P3", 10.0, 1) is None and b.answered == []


def test_the_aup_that_can_be_there_first_answers() -> None:
    pond = (0.0, 1000.0)
    near_busy = Responder(1, (0.0, 900.0), 60.0, 5.0)  # 60 s of sample left, 100 m: 80 s
    far_free = Responder(2, (0.0, 0.0), 0.0, 10.0)  # 1000 m at 10 m/s: 100 s
    assert first_there([near_busy, far_free], pond) == (1, 80.0)
    slower = Responder(1, (0.0, 900.0), 85.0, 5.0)  # 105 s
    assert first_there([slower, far_free], pond) == (2, 100.0)
    tie = Responder(3, (0.0, 0.0), 0.0, 10.0)
    assert first_there([tie, far_free], pond) == (2, 100.0)  # the lowest sysid of a tie
    assert first_there([], pond) is None


def test_a_head_wind_slows_an_aup_at_its_air_speed_limit_and_a_tail_wind_does_not_speed_it() -> (
    None
):
    east, west = (0.0, 1.0), (0.0, -1.0)
    wind = (0.0, 2.0)  # the air moves east at 2 m/s
    # Measured in the simulator at 10 m/s cruise in this wind: 10 m/s east, 7 m/s west (9 m/s of
    # air speed at its tilt limit).
    assert ground_speed_m_s(10.0, 9.0, wind, east) == 10.0
    assert ground_speed_m_s(10.0, 9.0, wind, west) == pytest.approx(7.0)
    # Across the wind it holds 2 m/s off: sqrt(9^2 - 2^2) over the ground.
    assert ground_speed_m_s(10.0, 9.0, wind, (1.0, 0.0)) == pytest.approx(math.sqrt(77.0))
    assert ground_speed_m_s(10.0, math.inf, wind, west) == 10.0  # never seen at its limit
    assert ground_speed_m_s(10.0, 1.5, wind, west) == 0.0  # no headway


def test_the_first_there_in_a_head_wind_may_be_the_farther_one() -> None:
    pond = (0.0, 0.0)
    upwind = Responder(1, (0.0, 800.0), 0.0, 10.0, 9.0)  # flies west into it: 7 m/s, 114 s
    downwind = Responder(2, (0.0, -1000.0), 0.0, 10.0, 9.0)  # east with it: 10 m/s, 100 s
    # In still air both fly their air speed limit, 9 m/s: the nearer is first.
    assert first_there([upwind, downwind], pond) == (1, pytest.approx(800.0 / 9.0))
    sysid, eta_s = first_there([upwind, downwind], pond, (0.0, 2.0)) or (0, 0.0)
    assert (sysid, eta_s) == (2, 100.0)
    stuck = Responder(3, (0.0, 100.0), 0.0, 10.0, 1.0)
    assert first_there([stuck], pond, (0.0, 2.0)) is None
