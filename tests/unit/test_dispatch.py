"""The station's table after a sortie (gcs.station.dispatch): every flight outcome has a next
state, and only a landing or a protective landing keeps the rest of the sortie."""

from __future__ import annotations

from typing import get_args

import pytest

from gcs.flight.fly import Outcome
from gcs.station.dispatch import AupState, Rest, after_sortie


def test_a_landing_at_home_keeps_the_rest_of_the_sortie_first_in_its_queue() -> None:
    nxt = after_sortie("landed", returning=False)
    assert (nxt.state, nxt.rest, nxt.lost) == (AupState.HOME, Rest.REQUEUE, False)


def test_a_protective_landing_waits_on_the_water_with_its_own_work() -> None:
    nxt = after_sortie("diverted", returning=False)
    assert (nxt.state, nxt.rest) == (AupState.ON_WATER, Rest.REQUEUE)


def test_sent_home_on_a_low_battery_it_charges_and_the_others_fly_the_rest() -> None:
    nxt = after_sortie("diverted", returning=True)
    assert (nxt.state, nxt.rest, nxt.lost) == (AupState.CHARGING, Rest.HAND_OVER, False)


@pytest.mark.parametrize("returning", [False, True])
def test_diverted_by_the_operator_it_is_held_with_its_own_work(returning: bool) -> None:
    nxt = after_sortie("diverted", returning=returning, operator=True)
    assert (nxt.state, nxt.rest, nxt.lost) == (AupState.HELD, Rest.REQUEUE, False)
    # The operator's divert does not change the other outcomes: a lost AUP is lost.
    assert after_sortie("link-lost", returning=returning, operator=True).lost


@pytest.mark.parametrize("outcome", ["operator", "failsafe", "link-lost", "failed", "cancelled"])
@pytest.mark.parametrize("returning", [False, True])
def test_any_other_end_is_lost_and_its_work_goes_to_the_others(
    outcome: Outcome, returning: bool
) -> None:
    nxt = after_sortie(outcome, returning=returning)
    assert (nxt.state, nxt.rest, nxt.lost) == (AupState.LOST, Rest.REASSIGN, True)


def test_every_outcome_the_flight_can_report_is_in_the_table() -> None:
    states = {after_sortie(o, returning=False).state for o in get_args(Outcome)}
    assert states == {AupState.HOME, AupState.ON_WATER, AupState.FLYING, AupState.LOST}


def test_retasked_for_a_call_it_stays_in_the_air_and_keeps_the_rest() -> None:
    nxt = after_sortie("retasked", returning=False)
    assert (nxt.state, nxt.rest, nxt.lost) == (AupState.FLYING, Rest.REQUEUE, False)
