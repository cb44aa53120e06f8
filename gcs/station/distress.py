"""Pond distress calls, sans I/O: which dissolved-oxygen readings are calls, which calls are
merged, and how long each answered call waited (docs/farmbus.md).

A reading below its pond's threshold (per pond, else the farm's) is a *call* unless one for
that pond is already waiting, or was answered less than `merge_s` ago (the AUP has just been
there: the next reading after its sample tells whether the pond recovers); a reading older
than `stale_s` counts for nothing. `answered(pond, now_s)` is the start of the pond's sample:
the call's response time is from its acceptance to then, on the station's link clock.
`first_there` picks the AUP that can be over the pond first, in the farm's wind: an AUP flies
its cruise speed over the ground unless a head wind asks more air speed than it has been seen
to reach (its tilt limit), `ground_speed_m_s`.
Unit tests: tests/unit/test_distress.py.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

__all__ = [
    "Call",
    "DistressBook",
    "PondReading",
    "Responder",
    "Verdict",
    "first_there",
    "ground_speed_m_s",
]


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
    sysid: int | None = None  # the AUP whose sample answered it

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
        recent = self.recent(r.pond, now_s)
        if recent is not None:
            return Verdict.MERGED, recent
        self.waiting[r.pond] = bare
        return Verdict.CALL, bare

    def recent(self, pond: str, now_s: float) -> Call | None:
        """`pond`'s latest call answered less than `merge_s` before `now_s` (link s), if any."""
        for c in reversed(self.answered):
            if c.pond == pond and c.answered_s is not None and now_s - c.answered_s < self.merge_s:
                return c
        return None

    def answer(self, pond: str, now_s: float, sysid: int) -> Call | None:
        """The sample of `pond` by AUP `sysid` started at `now_s`: its waiting call, answered
        (None when no call waited for it)."""
        call = self.waiting.pop(pond, None)
        if call is None:
            return None
        call.answered_s, call.sysid = now_s, sysid
        self.answered.append(call)
        return call


@dataclass(frozen=True, slots=True)
class Responder:
    """An AUP that could answer a call: its sysid, where it is (the plan's frame, m), the
    seconds it needs before it can head for the pond (a sample to finish, a take-off), its
    cruise speed (m/s) and the fastest it has been seen to fly through the air (m/s; inf when
    unknown: then only the cruise speed limits it)."""

    sysid: int
    pos_n_e_m: tuple[float, float]
    busy_s: float
    speed_m_s: float
    air_max_m_s: float = math.inf


def ground_speed_m_s(
    cruise_m_s: float,
    air_max_m_s: float,
    wind_n_e_m_s: tuple[float, float],
    bearing: tuple[float, float],
) -> float:
    """How fast an AUP makes good along the unit vector `bearing` (north, east) in the wind
    `wind_n_e_m_s` (the air's motion, m/s): its cruise speed over the ground, unless that needs
    more than `air_max_m_s` through the air (its tilt limit, in a head wind); then what that
    air speed makes good. 0 when it cannot make headway."""
    wn, we = wind_n_e_m_s
    along = bearing[0] * wn + bearing[1] * we  # the wind's help along the bearing
    cross2 = wn * wn + we * we - along * along  # the cross wind, squared, to be held off
    if air_max_m_s * air_max_m_s <= cross2:
        return 0.0
    return max(0.0, min(cruise_m_s, along + math.sqrt(air_max_m_s * air_max_m_s - cross2)))


def first_there(
    responders: Sequence[Responder],
    pond_n_e_m: tuple[float, float],
    wind_n_e_m_s: tuple[float, float] = (0.0, 0.0),
) -> tuple[int, float] | None:
    """The AUP that can be over the pond first and in how many seconds (its busy time, then the
    straight line at the speed it makes good in the wind, `ground_speed_m_s`; the lowest sysid
    of a tie); None without any that can get there."""
    best: tuple[float, int] | None = None
    for r in responders:
        dn, de = pond_n_e_m[0] - r.pos_n_e_m[0], pond_n_e_m[1] - r.pos_n_e_m[1]
        dist_m = math.hypot(dn, de)
        if dist_m > 0.0:
            bearing = (dn / dist_m, de / dist_m)
            speed = ground_speed_m_s(r.speed_m_s, r.air_max_m_s, wind_n_e_m_s, bearing)
            if speed <= 0.0:
                continue
            eta_s = r.busy_s + dist_m / speed
        else:
            eta_s = r.busy_s
        if best is None or (eta_s, r.sysid) < best:
            best = (eta_s, r.sysid)
    return None if best is None else (best[1], best[0])
