"""Which pond each way-point of the fleet's plans works on, and each pond's state, sans I/O.

A way-point belongs to the pond nearest to it (coverage lines end at or just past a pond's edge;
a sample point lies inside its pond), if that pond is within `NEAR_M`; transit way-points far
from any pond belong to none. A pond is *done* in a round once every way-point of it is
resolved, *active* while an AUP flies a sortie that holds one of its unresolved way-points, and
*waiting* otherwise. Unit tests: tests/unit/test_ponds.py.
"""

from __future__ import annotations

import enum
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import shapely
from shapely.geometry import Point, Polygon

from gcs.core.frames import NorthEast
from gcs.station.work import Segment

__all__ = ["NEAR_M", "PondBook", "PondState"]

#: A way-point farther than this from every pond works on none (m).
NEAR_M = 30.0


class PondState(str, enum.Enum):
    """A pond in the current round (its value is what the status says)."""

    WAITING = "waiting"
    ACTIVE = "active"  # an AUP in the air has a sortie over it: being covered or sampled
    DONE = "done"


@dataclass(slots=True)
class PondBook:
    """The ponds (farm order), the pond index of each way-point of each plan (None: none), and
    the link time each pond was last done."""

    names: tuple[str, ...]
    of_waypoint: dict[str, tuple[int | None, ...]]
    last_done_s: dict[int, float] = field(default_factory=dict)
    _pairs: list[list[tuple[str, int]]] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self._pairs = [[] for _ in self.names]
        for plan, ix in self.of_waypoint.items():
            for k, i in enumerate(ix):
                if i is not None:
                    self._pairs[i].append((plan, k))

    @classmethod
    def build(
        cls,
        ponds: Sequence[tuple[str, Polygon]],
        plans: Mapping[str, Sequence[NorthEast]],
    ) -> PondBook:
        """From each pond's name and polygon (local east, north metres) and each plan's
        way-points (north, east)."""
        polys = [poly for _, poly in ponds]
        tree = shapely.STRtree(polys)
        of: dict[str, tuple[int | None, ...]] = {}
        for plan, pts in plans.items():
            found: list[int | None] = []
            for p in pts:
                here = Point(p.east_m, p.north_m)
                i = tree.nearest(here)
                near = i is not None and polys[int(i)].distance(here) <= NEAR_M
                found.append(int(i) if near and i is not None else None)
            of[plan] = tuple(found)
        return cls(tuple(name for name, _ in ponds), of)

    def waypoints_of(self, pond: int) -> list[tuple[str, int]]:
        """The (plan, way-point index) pairs that work on pond `pond`."""
        return self._pairs[pond]

    def _done(self, pond: int, resolved: Mapping[str, set[int]]) -> bool:
        pairs = self._pairs[pond]
        return bool(pairs) and all(k in resolved.get(plan, ()) for plan, k in pairs)

    def note_resolved(
        self, plan: str, indices: Sequence[int], resolved: Mapping[str, set[int]], now_s: float
    ) -> list[int]:
        """Way-points `indices` of `plan` were just resolved (`resolved` already holds them):
        the ponds this finished, their done time set to `now_s`."""
        ix = self.of_waypoint.get(plan, ())
        touched = {ix[k] for k in indices if 0 <= k < len(ix) and ix[k] is not None}
        finished = []
        for pond in sorted(p for p in touched if p is not None):
            if self._done(pond, resolved):
                self.last_done_s[pond] = now_s
                finished.append(pond)
        return finished

    def view(
        self,
        resolved: Mapping[str, set[int]],
        flying: Sequence[Segment],
        local_iso: Callable[[float], str],
    ) -> list[dict[str, Any]]:
        """Every pond JSON-ready: its index (farm order), name, state, and when it was last done
        (`local_iso` of the time noted)."""
        return [
            {
                "index": i,
                "name": name,
                "state": state.value,
                "last_done_at": (local_iso(self.last_done_s[i]) if i in self.last_done_s else None),
            }
            for i, (name, state) in enumerate(
                zip(self.names, self.states(resolved, flying), strict=True)
            )
        ]

    def states(
        self, resolved: Mapping[str, set[int]], flying: Sequence[Segment]
    ) -> list[PondState]:
        """Every pond's state, in farm order, from the round's resolved way-points and the
        sorties being flown."""
        active: set[int] = set()
        for seg in flying:
            ix = self.of_waypoint.get(seg.plan, ())
            done = resolved.get(seg.plan, set())
            for k in range(seg.start, min(seg.end + 1, len(ix))):
                i = ix[k]
                if i is not None and k not in done:
                    active.add(i)
        return [
            PondState.DONE
            if self._done(pond, resolved)
            else (PondState.ACTIVE if pond in active else PondState.WAITING)
            for pond in range(len(self.names))
        ]
