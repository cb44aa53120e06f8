"""gcs.mavlink.commands.CommandRetry: a command's attempts, timed on the vehicle's clock."""

from __future__ import annotations

from gcs.mavlink.commands import MAV_RESULT_TEMPORARILY_REJECTED, CommandRetry

ACCEPTED, DENIED = 0, 2


def retry(attempts: int = 3) -> CommandRetry:
    return CommandRetry(timeout_s=1.0, attempts=attempts, accept=(ACCEPTED,))


def test_accepted_on_the_first_attempt() -> None:
    r = retry()
    assert r.send(10.0, 100.0) == 0
    assert r.poll(10.5, 100.5) == "wait"
    r.on_ack(ACCEPTED, 100.6)
    assert r.poll(10.6, 100.6) == "done"
    assert r.accepted() and r.sent == 1


def test_a_vehicle_behind_our_clock_gets_its_whole_timeout() -> None:
    # Our clock ran 1.5 s, the vehicle's only 0.5 s (a simulator falling behind under load):
    # not a timeout; the ACK that comes later is taken.
    r = retry()
    r.send(10.0, 100.0)
    assert r.poll(10.5, 101.5) == "wait"
    r.on_ack(ACCEPTED, 101.7)
    assert r.accepted() and r.sent == 1


def test_an_attempt_times_out_after_the_timeout_of_vehicle_time() -> None:
    r = retry(attempts=2)
    assert r.send(10.0, 100.0) == 0
    assert r.poll(10.99, 101.0) == "wait"
    assert r.poll(11.0, 101.0) == "send"
    assert r.send(11.0, 101.0) == 1
    assert r.poll(12.0, 102.0) == "done"
    assert r.finished and not r.accepted() and r.result is None


def test_a_silent_vehicle_times_out_on_our_clock() -> None:
    r = retry(attempts=1)
    r.send(10.0, 100.0)
    assert r.poll(10.0, 101.9) == "wait"  # no newer stamp: it may be lagging
    assert r.poll(10.0, 102.0) == "done"  # twice the timeout with nothing: give up


def test_before_any_stamp_our_clock_times_it() -> None:
    r = retry(attempts=2)
    r.send(None, 5.0)
    assert r.poll(None, 5.9) == "wait"
    assert r.poll(None, 6.0) == "send"


def test_not_now_is_asked_again_a_quarter_timeout_later_and_a_refusal_ends_it() -> None:
    r = retry(attempts=3)
    r.send(10.0, 100.0)
    r.on_ack(MAV_RESULT_TEMPORARILY_REJECTED, 100.1)
    assert r.poll(10.2, 100.2) == "wait"
    assert r.poll(10.35, 100.35) == "send"
    assert r.send(10.35, 100.35) == 1
    r.on_ack(DENIED, 100.4)
    assert r.poll(10.4, 100.4) == "done"
    assert r.result == DENIED and not r.accepted()


def test_not_now_on_the_last_attempt_is_the_answer() -> None:
    r = retry(attempts=1)
    r.send(10.0, 100.0)
    r.on_ack(MAV_RESULT_TEMPORARILY_REJECTED, 100.1)
    assert r.poll(10.5, 100.5) == "done"
    assert r.result == MAV_RESULT_TEMPORARILY_REJECTED
