"""gcs.flight.modechange: who took the vehicle out of its commanded mode, on virtual time."""

from __future__ import annotations

import pytest

from gcs.flight.modechange import Cause, GapWatch

STEP_S = 0.04  # the vehicle-time step between positions at 25 Hz


def watch() -> GapWatch:
    return GapWatch(stall_s=1.0, outage_s=2.0)


def test_no_gap_and_no_outage_is_the_operator() -> None:
    w = watch()
    assert w.sent(0.04, 10.0, STEP_S) is None
    assert w.why_left(10.5, heartbeat_gap_s=1.0, lost=False) == (Cause.OPERATOR, "")


def test_our_own_stall_is_the_vehicles_failsafe_for_recent_s() -> None:
    w = watch()
    # Positions kept coming (small step) while we sent nothing for 1.6 s: we stalled.
    note = w.sent(1.6, 20.0, STEP_S)
    assert note == "setpoints paused for 1.60 s (vehicle failsafe after 1 s)"
    assert w.stalled(20.0)
    cause, how = w.why_left(21.0, heartbeat_gap_s=1.0, lost=False)
    assert cause is Cause.FAILSAFE
    assert how == "a 1.60 s setpoint gap (> 1 s)"
    # Five seconds later the stall no longer explains a mode change.
    assert not w.stalled(25.0)
    assert w.why_left(25.0, heartbeat_gap_s=1.0, lost=False)[0] is Cause.OPERATOR


def test_a_gap_at_the_failsafe_limit_is_not_a_stall() -> None:
    w = watch()
    assert w.sent(1.0, 20.0, STEP_S) is None
    assert w.why_left(20.1, heartbeat_gap_s=1.0, lost=False)[0] is Cause.OPERATOR


def test_positions_that_did_not_arrive_are_the_links_outage() -> None:
    w = watch()
    # The position that ends the gap is 1.6 s after the one before: the link was silent.
    assert w.sent(1.6, 30.0, 1.6) is not None
    assert not w.stalled(30.0)
    assert w.why_left(30.5, heartbeat_gap_s=1.0, lost=False) == (
        Cause.LINK_LOST,
        "a 1.6 s link outage",
    )
    assert w.why_left(35.5, heartbeat_gap_s=1.0, lost=False)[0] is Cause.OPERATOR


@pytest.mark.parametrize(
    ("heartbeat_gap_s", "lost", "how"),
    [
        (2.5, False, "a 2.5 s link outage"),
        (1.0, True, "link loss"),
    ],
)
def test_heartbeats_that_paused_or_a_lost_link_are_a_link_loss(
    heartbeat_gap_s: float, lost: bool, how: str
) -> None:
    assert watch().why_left(40.0, heartbeat_gap_s=heartbeat_gap_s, lost=lost) == (
        Cause.LINK_LOST,
        how,
    )


def test_a_stall_explains_the_change_before_an_outage_does() -> None:
    w = watch()
    w.sent(1.4, 50.0, STEP_S)
    assert w.why_left(50.2, heartbeat_gap_s=3.0, lost=True)[0] is Cause.FAILSAFE


def test_a_stall_still_going_on_is_ours_though_no_setpoint_has_ended_it_yet() -> None:
    """After a stall of ours, one read can bring the positions and the heartbeat of the mode
    the failsafe chose; the heartbeat is judged before any setpoint closed the gap."""
    w = watch()
    assert w.why_left(30.0, 1.0, False, open_gap_s=1.0) == (Cause.OPERATOR, "")
    cause, how = w.why_left(30.0, heartbeat_gap_s=1.0, lost=False, open_gap_s=2.4)
    assert cause is Cause.FAILSAFE and how == "a 2.40 s setpoint gap (> 1 s)"
