"""What the station does with an AUP after a sortie, without I/O (docs/architecture.md, "the
station"): a table from the flight's outcome to the AUP's next state and where the rest of its
sortie goes. The station applies it (journal, queues, hand-over); its rules are unit-tested
here with no vehicle and no clock.

::

    landed                      -> HOME       the rest of the sortie first in its own queue
    diverted, sent home on a
      low battery               -> CHARGING   the rest of the sortie to the others
    diverted (high wind)        -> ON_WATER   the rest of the sortie first in its own queue
    diverted by the operator
      (return home, land now)   -> HELD       the rest of the sortie first in its own queue
    retasked (a distress call)  -> FLYING     in the air; the rest first in its own queue,
                                              behind the call's pond
    operator, failsafe,
      link-lost, failed,
      cancelled                 -> LOST       the rest and its whole queue to the others
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

from gcs.flight.fly import Outcome

__all__ = ["AfterSortie", "AupState", "Rest", "after_sortie"]


class AupState(str, enum.Enum):
    """What an AUP is doing (its value is what status.json and the summary say).

    ::

        WAITING -> FLYING -> HOME -> FLYING ...       a sortie, then the next
                   FLYING -> ON_WATER -> FLYING       a protective landing, then on
                   FLYING -> CHARGING -> FLYING       home on a low battery, charged
                   CHARGING -> STRANDED               nothing charges it (out of the round)
                   FLYING -> LOST -> HOME             its link back, disarmed (it rejoins)
                   FLYING -> HELD -> FLYING           the operator's return or land, resumed
        HOME | WAITING -> DONE                        no work left
        a new round: every AUP but a LOST one is WAITING again
    """

    WAITING = "waiting"  # for its first sortie of the round
    FLYING = "flying"
    ON_WATER = "on-water"  # landed on a pond, waiting out high wind
    HOME = "home"  # landed at home between sorties
    CHARGING = "charging"  # at home, waiting for a charge or a swap
    HELD = "held"  # landed where the operator sent it (home, or where it was), until resumed
    STRANDED = "stranded"  # at home and nothing charges it: out of this round
    LOST = "lost"
    DONE = "done"


class Rest(enum.Enum):
    """Where the way-points a sortie left unresolved go."""

    REQUEUE = "requeue"  # to the front of the AUP's own queue
    HAND_OVER = "hand-over"  # to the other AUPs; the AUP keeps its queue
    REASSIGN = "reassign"  # to the other AUPs, with the AUP's whole queue


@dataclass(frozen=True, slots=True)
class AfterSortie:
    """The AUP's next state and where the rest of its sortie goes."""

    state: AupState
    rest: Rest

    @property
    def lost(self) -> bool:
        """The AUP is out of the round (until it is heard again, `gcs.station.station`)."""
        return self.rest is Rest.REASSIGN


def after_sortie(outcome: Outcome, *, returning: bool, operator: bool = False) -> AfterSortie:
    """The table of the module doc; `returning`: the station had sent the AUP home on a low
    battery (`divert` to its home); `operator`: the operator had diverted it (return, land)."""
    if outcome == "landed":
        return AfterSortie(AupState.HOME, Rest.REQUEUE)
    if outcome == "diverted" and operator:
        return AfterSortie(AupState.HELD, Rest.REQUEUE)
    if outcome == "retasked":
        return AfterSortie(AupState.FLYING, Rest.REQUEUE)
    if outcome == "diverted" and returning:
        return AfterSortie(AupState.CHARGING, Rest.HAND_OVER)
    if outcome == "diverted":
        return AfterSortie(AupState.ON_WATER, Rest.REQUEUE)
    return AfterSortie(AupState.LOST, Rest.REASSIGN)
