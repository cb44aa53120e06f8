"""Pond distress calls, sans I/O: which dissolved-oxygen readings are calls, which calls are
merged, and how long each answered call waited (docs/farmbus.md).

A reading below its pond's threshold (per pond, else the farm's) is a *call* unless one for
that pond is already waiting, or was answered less than `merge_s` ago (the AUP has just been
there: the next reading after its sample tells whether the pond recovers); a reading older
than `stale_s` counts for nothing. `answered(pond, now_s)` is the start of the pond's sample:
the call's response time is from its acceptance to then, on the station's link clock.
`first_there` picks the AUP that can be over the pond first.
Unit tests: tests/unit/test_distress.py.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

__all__ = ["Call", "DistressBook", "PondReading", "Responder", "Verdict", "first_there"]


@dataclass(frozen=True, slots=True)
class PondReading:
    """One pond sensor's reading: dissolved oxygen (mg/L), water temperature (deg C, or None)
    and when it was taken (Unix seconds)."""

    pond: str
    do_mg_l: float
    temp_c: float | None
    time_s: float


class Verdict(enum.Enum):
    """What a reading is to the station."""

    OK = "ok"  # at or above the pond's threshold
    CALL = "call"  # a new distress call, accepted
    MERGED = "merged"  # below it, but a call for the pond waits or was just answered
    STALE = "stale"  # older than stale_s (or from the future): ignored


@dataclass(slots=True)
class Call:
    """A distress call: the pond, the reading that made it, when it was accepted (link s)
    and, once answered, when the pond's sample started (link s)."""

    pond: str
    do_mg_l: float
    called_s: float
    answered_s: float | None = None

    @property
    def response_s(self) -> float | None:
        """From the call to the start of the sample (s); None while it waits."""
        return None if self.answered_s is None else self.answered_s - self.called_s


@dataclass(slots=True)
class DistressBook:
    """The farm's calls: `default_mg_l` and `per_pond` thresholds (mg/L), `merge_s` and
    `stale_s` (s)."""

    default_mg_l: float
    per_pond: Mapping[str, float] = field(default_factory=dict)
    merge_s: float = 600.0
    stale_s: float = 300.0
    waiting: dict[str, Call] = field(default_factory=dict)  # pond -> its call, oldest first
    answered: list[Call] = field(default_factory=list)

    def threshold_mg_l(self, pond: str) -> float:
        """The DO below which `pond` calls (mg/L)."""
        return self.per_pond.get(pond, self.default_mg_l)

    def reading(self, r: PondReading, now_wall_s: float, now_s: float) -> tuple[Verdict, Call]:
        """Judge one reading at wall time `now_wall_s` (Unix s) and link time `now_s`: the
        verdict and the call it made or was merged into (a bare one for OK and STALE)."""
        bare = Call(r.pond, r.do_mg_l, now_s)
        age_s = now_wall_s - r.time_s
        if not -self.stale_s < age_s <= self.stale_s:
            return Verdict.STALE, bare
        if r.do_mg_l >= self.threshold_mg_l(r.pond):
            return Verdict.OK, bare
        if r.pond in self.waiting:
            return Verdict.MERGED, self.waiting[r.pond]
        recent = [
            c
            for c in self.answered
            if c.pond == r.pond and c.answered_s is not None and now_s - c.answered_s < self.merge_s
        ]
        if recent:
            return Verdict.MERGED, recent[-1]
        self.waiting[r.pond] = bare
        return Verdict.CALL, bare

    def answer(self, pond: str, now_s: float) -> Call | None:
        """The sample of `pond` started at `now_s`: its waiting call, answered (None when no
        call waited for it)."""
        call = self.waiting.pop(pond, None)
        if call is None:
            return None
        call.answered_s = now_s
        self.answered.append(call)
        return call


@dataclass(frozen=True, slots=True)
class Responder:
    """An AUP that could answer a call: its sysid, where it is (the plan's frame, m), the
    seconds it needs before it can head for the pond (a sample to finish, a take-off), and its
    cruise speed (m/s)."""

    sysid: int
    pos_n_e_m: tuple[float, float]
    busy_s: float
    speed_m_s: float


def first_there(
    responders: Sequence[Responder], pond_n_e_m: tuple[float, float]
) -> tuple[int, float] | None:
    """The AUP that can be over the pond first and in how many seconds (its busy time, then the
    straight line at its cruise speed; the lowest sysid of a tie); None without any."""
    best: tuple[float, int] | None = None
    for r in responders:
        eta_s = r.busy_s + math.dist(r.pos_n_e_m, pond_n_e_m) / r.speed_m_s
        if best is None or (eta_s, r.sysid) < best:
            best = (eta_s, r.sysid)
    return None if best is None else (best[1], best[0])
