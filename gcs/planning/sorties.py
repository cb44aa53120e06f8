"""Battery-sized sorties: an AUP's way-points cut into flights that each end with the reserve left.

An AUP's work (its way-points in flight order) is flown in sorties: take-off, a run of
consecutive way-points, back to its landing point, landing; the battery is swapped (or charged)
on the ground between two sorties, which takes ``swap_s``. Battery use is counted in flight
time, as a HAUCS-class battery's endurance is stated: a sortie of ``t`` seconds uses
``t / endurance_s`` of a full charge, and may use at most ``1 - reserve_pct / 100`` of it, so
every sortie lands with the reserve left (`Battery.budget_s`). The first sortie takes off from
the AUP's home, every later one from its landing point, where it was swapped.

The cut is greedy in flight order: each sortie takes as many way-points as its battery allows.
Sampling way-points are places (a pond is sampled in one sortie: the next sortie starts at the
next pond); coverage way-points are ends of legs, so the next sortie resumes at the way-point
where the last one stopped and flies the leg from there on. A piece that
no full battery can fly (one pond too far away, or one leg too long) is a `PlanError`.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from gcs.core.errors import PlanError
from gcs.core.frames import EastNorth
from gcs.planning.coverage import turning_rad

__all__ = ["Battery", "Sortie", "cut_sorties", "turn_rad"]


@dataclass(frozen=True, slots=True)
class Sortie:
    """One flight of an AUP: way-points ``first..last`` (inclusive, indices into its way-points
    in flight order), its take-off and landing times since the AUP's first take-off (swaps
    before it included), and the share of a full battery it uses."""

    first: int
    last: int
    start_s: float
    end_s: float
    energy_pct: float

    @property
    def flight_s(self) -> float:
        """Take-off to landing, s."""
        return self.end_s - self.start_s


#: A HAUCS-class AUP's battery: 25 min of flight (20-30 min, docs/battery.md); 25 % left at
#: every landing (the station's ``fleet.battery_reserve_pct``); 5 min on the ground between two
#: sorties for a swap by the crew.
DEFAULT_ENDURANCE_MIN = 25.0
DEFAULT_RESERVE_PCT = 25.0
DEFAULT_SWAP_MIN = 5.0


@dataclass(frozen=True, slots=True)
class Battery:
    """A full battery's flight time, the share of it every landing keeps, and the time on the
    ground between two sorties (a swap or a charge)."""

    endurance_s: float
    reserve_pct: float
    swap_s: float

    @property
    def budget_s(self) -> float:
        """The longest sortie that lands with the reserve left, s."""
        return self.endurance_s * (1.0 - self.reserve_pct / 100.0)


def turn_rad(a: EastNorth, b: EastNorth, c: EastNorth) -> float:
    """The heading change at ``b`` on the way a -> b -> c, radians."""
    return turning_rad((a, b, c))


class _Path:
    """Prefix sums over the way-points: length and heading changes between any two of them."""

    def __init__(self, points: Sequence[EastNorth], turns: bool) -> None:
        hops = [math.dist(a, b) for a, b in itertools.pairwise(points)]
        self.length = list(itertools.accumulate(hops, initial=0.0))
        triples = zip(points, points[1:], points[2:], strict=False)
        at = [turn_rad(a, b, c) for a, b, c in triples] if turns else [0.0] * (len(points) - 2)
        self.turning = list(itertools.accumulate(at, initial=0.0))  # at points 1..n-2

    def along_m(self, first: int, last: int) -> float:
        return self.length[last] - self.length[first]

    def inner_turn_rad(self, first: int, last: int) -> float:
        """Heading changes at the way-points strictly between ``first`` and ``last``."""
        return self.turning[last - 1] - self.turning[first] if last - first >= 2 else 0.0


def cut_sorties(
    points: Sequence[EastNorth],
    home: EastNorth,
    land: EastNorth,
    flight_s: Callable[[float, float, int], float],
    battery: Battery,
    *,
    places: bool,
    what: Callable[[int], str],
) -> tuple[Sortie, ...]:
    """The sorties that fly ``points`` in order (see the module doc): sampling ``places``, or
    coverage way-points, ends of legs. ``flight_s(length_m, turning_rad, visits)`` is the flight
    time of a sortie with that horizontal path (take-off point, its way-points, landing point),
    heading change (0 for places: the AUP stops at each anyway) and number of way-points;
    ``what(i)`` names way-point i in the error when no full battery can fly it."""
    n = len(points)
    if n == 0:
        return ()
    turns, budget = not places, battery.budget_s
    path = _Path(points, turns)

    def sortie_s(first: int, last: int) -> float:
        launch = home if first == 0 else land
        p = points
        length = math.dist(launch, p[first]) + path.along_m(first, last) + math.dist(p[last], land)
        turning = path.inner_turn_rad(first, last)
        if turns and last > first:
            turning += turn_rad(launch, p[first], p[first + 1])
            turning += turn_rad(p[last - 1], p[last], land)
        elif turns:
            turning += turn_rad(launch, p[first], land)
        return flight_s(length, turning, last - first + 1)

    out: list[Sortie] = []
    first, clock = 0, 0.0
    while True:
        least = first + 1 if not places and first + 1 < n else first
        if sortie_s(first, least) > budget:
            raise PlanError(
                f"{what(least)}: a sortie to it takes ~{sortie_s(first, least) / 60:.1f} min, more "
                f"than the {budget / 60:.1f} min a full battery allows with the reserve left; fix: "
                "give a longer --endurance-min or a smaller --reserve-pct, or a home nearer to it"
            )
        last = least
        while last + 1 < n and sortie_s(first, last + 1) <= budget:
            last += 1
        t = sortie_s(first, last)
        out.append(Sortie(first, last, clock, clock + t, 100.0 * t / battery.endurance_s))
        if last == n - 1:
            return tuple(out)
        clock += t + battery.swap_s
        first = last + 1 if places else last
