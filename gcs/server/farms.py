"""What the central server knows of each farm, sans I/O (docs/farmbus.md, "The central
server"): the latest status, the plan and the recent events each station published, and the
separation of AUPs of different farms.

`FarmBook` keeps the documents as they come (`status`, `plan`, `event`; wall seconds given by
the caller). `fixes` lists every AUP in the air with a position (state ``flying``, or higher
than `AIRBORNE_M` above its home), a lost one excluded (its position is old). `conflicts`
pairs AUPs of different farms closer than the separation distance; `SeparationWatch` says when
each pair starts and stops being one, once. Unit tests: tests/unit/test_server_farms.py.
"""

from __future__ import annotations

import itertools
import math
from collections import deque
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

__all__ = [
    "AIRBORNE_M",
    "AupFix",
    "Conflict",
    "Farm",
    "FarmBook",
    "SeparationWatch",
    "conflicts",
]

#: Above this height (m above its home) an AUP counts as in the air whatever its state says.
AIRBORNE_M = 1.0
#: Events kept per farm for the page's backlog and `events_since`.
EVENTS_KEPT = 2000
_M_PER_DEG = 111_320.0


@dataclass(slots=True)
class Farm:
    """One farm's station as the server last heard it (wall s)."""

    id: str
    status: dict[str, Any] | None = None
    status_wall_s: float | None = None
    plan: dict[str, Any] | None = None
    events: deque[dict[str, Any]] = field(default_factory=lambda: deque(maxlen=EVENTS_KEPT))
    heard_wall_s: float | None = None

    def events_since(self, after_id: int, limit: int) -> list[dict[str, Any]]:
        """Events numbered above `after_id` (the station's own numbers), oldest first."""
        return [e for e in self.events if e["id"] > after_id][:limit]


@dataclass(frozen=True, slots=True)
class AupFix:
    """An AUP in the air: its farm, sysid, name, latitude and longitude (deg), height (m)."""

    farm: str
    sysid: int
    name: str
    lat_deg: float
    lon_deg: float
    alt_m: float


@dataclass(frozen=True, slots=True)
class Conflict:
    """Two AUPs of different farms closer than the separation distance (m), `a` < `b`."""

    a: AupFix
    b: AupFix
    distance_m: float

    @property
    def key(self) -> tuple[str, int, str, int]:
        """The pair, for telling one conflict from the next."""
        return (self.a.farm, self.a.sysid, self.b.farm, self.b.sysid)

    def involves(self, farm: str) -> bool:
        """Whether an AUP of `farm` is in it."""
        return farm in (self.a.farm, self.b.farm)

    def to_json(self) -> dict[str, Any]:
        """JSON-ready, for the status and the log."""
        return {
            "farm_a": self.a.farm,
            "sysid_a": self.a.sysid,
            "farm_b": self.b.farm,
            "sysid_b": self.b.sysid,
            "distance_m": round(self.distance_m, 1),
        }


class FarmBook:
    """The farms heard of (module doc); `only`: the farms to keep (empty: every farm)."""

    def __init__(self, only: Sequence[str] = ()) -> None:
        self.only = frozenset(only)
        self.farms: dict[str, Farm] = {f: Farm(f) for f in only}

    def accepts(self, farm: str) -> bool:
        """Whether documents of `farm` are kept."""
        return not self.only or farm in self.only

    def _farm(self, farm: str, now_wall_s: float) -> Farm:
        f = self.farms.setdefault(farm, Farm(farm))
        f.heard_wall_s = now_wall_s
        return f

    def status(self, farm: str, doc: dict[str, Any], now_wall_s: float) -> None:
        """`farm`'s station published its status."""
        f = self._farm(farm, now_wall_s)
        f.status, f.status_wall_s = doc, now_wall_s

    def plan(self, farm: str, doc: dict[str, Any], now_wall_s: float) -> None:
        """`farm`'s station published its plan (GeoJSON)."""
        self._farm(farm, now_wall_s).plan = doc

    def event(self, farm: str, doc: dict[str, Any], now_wall_s: float) -> bool:
        """`farm`'s station published a journal record; False for one without an integer
        ``id`` above the last kept (a repeat after a reconnection, QoS 1: at least once)."""
        f = self._farm(farm, now_wall_s)
        rid = doc.get("id")
        if isinstance(rid, bool) or not isinstance(rid, int):
            return False
        if f.events and rid <= f.events[-1]["id"]:
            return False
        f.events.append(doc)
        return True

    def fixes(self) -> list[AupFix]:
        """Every AUP in the air of every farm, from the latest statuses (module doc)."""
        out = []
        for f in self.farms.values():
            for a in (f.status or {}).get("aups", []):
                lat, lon, alt = a.get("lat_deg"), a.get("lon_deg"), a.get("alt_m")
                if not all(isinstance(v, (int, float)) for v in (lat, lon)):
                    continue
                if a.get("link") == "lost":
                    continue
                height = float(alt) if isinstance(alt, (int, float)) else 0.0
                if a.get("state") != "flying" and height <= AIRBORNE_M:
                    continue
                out.append(AupFix(f.id, int(a["sysid"]), str(a.get("name", "")), lat, lon, height))
        return out

    def summary(self, now_wall_s: float, silent_after_s: float) -> list[dict[str, Any]]:
        """One line per farm for the page: progress, AUPs, calls, silence."""
        out = []
        for f in self.farms.values():
            st = f.status or {}
            aups = st.get("aups", [])
            age = None if f.status_wall_s is None else now_wall_s - f.status_wall_s
            out.append(
                {
                    "farm": f.id,
                    "round": st.get("round"),
                    "resolved": st.get("resolved"),
                    "total": st.get("total"),
                    "aups": len(aups),
                    "flying": sum(1 for a in aups if a.get("state") == "flying"),
                    "lost": sum(1 for a in aups if a.get("link") == "lost"),
                    "calls": sum(
                        1
                        for p in st.get("ponds", [])
                        if (p.get("call") or {}).get("state") in ("waiting", "sent")
                    ),
                    "protect": bool(st.get("protect")),
                    "status_age_s": None if age is None else round(age, 1),
                    "silent": age is None or age > silent_after_s,
                }
            )
        return out


def _distance_m(a: AupFix, b: AupFix) -> float:
    """Horizontal distance (m; equirectangular, right to centimetres at these ranges)."""
    dn = (a.lat_deg - b.lat_deg) * _M_PER_DEG
    de = (a.lon_deg - b.lon_deg) * _M_PER_DEG * math.cos(math.radians((a.lat_deg + b.lat_deg) / 2))
    return math.hypot(dn, de)


def conflicts(fixes: Iterable[AupFix], separation_m: float) -> list[Conflict]:
    """Pairs of AUPs of different farms closer than `separation_m` (m), closest first."""
    out = []
    for a, b in itertools.combinations(sorted(fixes, key=lambda f: (f.farm, f.sysid)), 2):
        if a.farm == b.farm:
            continue
        d = _distance_m(a, b)
        if d < separation_m:
            out.append(Conflict(a, b, d))
    return sorted(out, key=lambda c: c.distance_m)


class SeparationWatch:
    """The conflicts of the moment, and which started and ended since the last `step`."""

    def __init__(self) -> None:
        self.active: dict[tuple[str, int, str, int], Conflict] = {}

    def step(self, now: Sequence[Conflict]) -> tuple[list[Conflict], list[Conflict]]:
        """The conflicts now: (those that started, those that ended)."""
        keys = {c.key: c for c in now}
        started = [c for k, c in keys.items() if k not in self.active]
        ended = [c for k, c in self.active.items() if k not in keys]
        self.active = keys
        return started, ended
