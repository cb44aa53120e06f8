"""gcs.station.ponds: which pond each way-point works on, and each pond's state in a round."""

from __future__ import annotations

from shapely.geometry import box

from gcs.core.frames import NorthEast
from gcs.station.ponds import NEAR_M, PondBook, PondState
from gcs.station.work import Segment

# Two 40 x 20 m ponds side by side (east, north metres), 10 m of levee between them.
PONDS = [("west", box(0.0, 0.0, 40.0, 20.0)), ("east", box(50.0, 0.0, 90.0, 20.0))]


def ne(n: float, e: float) -> NorthEast:
    return NorthEast(n, e)


def book() -> PondBook:
    # aup-1 covers the west pond (line ends just past its edges), then transits far away;
    # aup-2 samples the east pond (a point inside it).
    return PondBook.build(
        PONDS,
        {
            "aup-1": [ne(5, -2), ne(5, 42), ne(15, 42), ne(15, -2), ne(200, 200)],
            "aup-2": [ne(10, 70)],
        },
    )


def test_each_way_point_belongs_to_its_nearest_pond_and_far_ones_to_none() -> None:
    b = book()
    assert b.of_waypoint == {"aup-1": (0, 0, 0, 0, None), "aup-2": (1,)}
    assert b.waypoints_of(0) == [("aup-1", 0), ("aup-1", 1), ("aup-1", 2), ("aup-1", 3)]
    assert b.names == ("west", "east")
    far = PondBook.build(PONDS, {"p": [ne(10, 90 + NEAR_M + 1)]})
    assert far.of_waypoint == {"p": (None,)}


def test_a_pond_is_active_while_a_sortie_over_it_flies_and_done_once_all_of_it_resolved() -> None:
    b = book()
    assert b.states({}, []) == [PondState.WAITING, PondState.WAITING]
    flying = [Segment("aup-1", 0, 4)]
    resolved = {"aup-1": {0, 1, 2}}
    assert b.states(resolved, flying) == [PondState.ACTIVE, PondState.WAITING]
    resolved["aup-1"].add(3)
    assert b.states(resolved, flying) == [PondState.DONE, PondState.WAITING]
    # A sortie over the transit only (way-point 4) makes no pond active.
    assert b.states({}, [Segment("aup-1", 4, 4)]) == [PondState.WAITING, PondState.WAITING]


def test_the_done_time_is_set_when_the_last_way_point_of_a_pond_resolves() -> None:
    b = book()
    resolved = {"aup-1": {0, 1}}
    assert b.note_resolved("aup-1", [0, 1], resolved, 100.0) == []
    resolved["aup-1"].update({2, 3})
    assert b.note_resolved("aup-1", [2, 3], resolved, 160.0) == [0]
    assert b.last_done_s == {0: 160.0}
    # The next round: done again later, the time moves on.
    assert b.note_resolved("aup-1", [0, 1, 2, 3], {"aup-1": {0, 1, 2, 3}}, 3700.0) == [0]
    assert b.last_done_s == {0: 3700.0}
