"""gcs.station.distress: which readings are distress calls, merging, staleness, response time;
on virtual time (wall and link seconds given by the test)."""

from __future__ import annotations

import pytest

from gcs.station.distress import DistressBook, PondReading, Verdict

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
    answered = b.answer("P1", 250.0)
    assert answered is first and first.response_s == pytest.approx(150.0)
    assert b.waiting == {} and b.answered == [first]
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
    assert b.answer("P3", 10.0) is None and b.answered == []


def test_the_aup_that_can_be_there_first_answers() -> None:
    from gcs.station.distress import Responder, first_there

    pond = (0.0, 1000.0)
    near_busy = Responder(1, (0.0, 900.0), 60.0, 5.0)  # 60 s of sample left, 100 m: 80 s
    far_free = Responder(2, (0.0, 0.0), 0.0, 10.0)  # 1000 m at 10 m/s: 100 s
    assert first_there([near_busy, far_free], pond) == (1, 80.0)
    slower = Responder(1, (0.0, 900.0), 85.0, 5.0)  # 105 s
    assert first_there([slower, far_free], pond) == (2, 100.0)
    tie = Responder(3, (0.0, 0.0), 0.0, 10.0)
    assert first_there([tie, far_free], pond) == (2, 100.0)  # the lowest sysid of a tie
    assert first_there([], pond) is None
