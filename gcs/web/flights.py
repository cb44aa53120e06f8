"""The live map's source for flights flown without a station (`haucs demo --http`): each AUP's
`FlyStatus` as it comes, commands through each flight's `FlightControl`, and an in-memory event
list in the journal's shape (docs/livemap.md). The station is its own source
(`gcs.station.station.Station`).
"""

from __future__ import annotations

import datetime as dt
import itertools
import math
import time
from collections import deque
from collections.abc import Callable, Sequence
from typing import Any

from gcs.core.errors import InputError
from gcs.core.frames import NorthEast
from gcs.flight.fly import FlightControl, FlightResult, FlyStatus
from gcs.planfile.read import FlyPlan
from gcs.station.ponds import PondBook
from gcs.station.station import Command
from gcs.station.work import Segment, length_m

__all__ = ["FlightsView"]

_EVENTS_KEPT = 2000


def _local_iso(wall_s: float) -> str:
    return dt.datetime.fromtimestamp(wall_s).astimezone().isoformat(timespec="seconds")


def _r(x: float | None, digits: int = 2) -> float | None:
    return None if x is None or not math.isfinite(x) else round(x, digits)


class FlightsView:
    """`FleetSource` for `plans` flown with `controls` (one each, in order); `clock`: the
    link's clock (s); `geojson`: the plan's GeoJSON."""

    def __init__(
        self,
        plans: Sequence[FlyPlan],
        controls: Sequence[FlightControl],
        ponds: PondBook,
        geojson: dict[str, Any],
        clock: Callable[[], float],
        wall: Callable[[], float] = time.time,
    ) -> None:
        self._plans = {p.sysid: p for p in plans}
        self._controls = {p.sysid: c for p, c in zip(plans, controls, strict=True)}
        self._ponds, self._geojson = ponds, geojson
        self._clock, self._wall = clock, wall
        self._status: dict[int, FlyStatus] = {}
        self._heading: dict[int, float] = {}
        self._held: set[int] = set()
        self._results: dict[int, FlightResult] = {}
        self._resolved: dict[str, set[int]] = {p.name: set() for p in plans}
        self._events: deque[dict[str, Any]] = deque(maxlen=_EVENTS_KEPT)
        self._ids = itertools.count(1)
        self._log("start", aups=[p.sysid for p in plans])

    def _log(self, event: str, **fields: Any) -> None:
        rec = {"id": next(self._ids), "event": event, "t_s": round(self._clock(), 3)}
        rec["wall"] = dt.datetime.fromtimestamp(self._wall(), dt.UTC).isoformat(
            timespec="milliseconds"
        )
        self._events.append({**rec, **fields})

    def on_status(self, st: FlyStatus) -> None:
        """A flight's status (`fly`'s ``on_status``)."""
        before = self._status.get(st.sysid)
        self._status[st.sysid] = st
        if before is None or before.phase != st.phase:
            self._log("phase", sysid=st.sysid, phase=st.phase)
        if st.note and (before is None or before.note != st.note):
            self._log("notice", sysid=st.sysid, text=st.note)
        if before is not None and before.position_n_e_m and st.position_n_e_m:
            dn = st.position_n_e_m[0] - before.position_n_e_m[0]
            de = st.position_n_e_m[1] - before.position_n_e_m[1]
            if math.hypot(dn, de) > 0.5:
                self._heading[st.sysid] = math.degrees(math.atan2(de, dn)) % 360.0
        plan = self._plans[st.sysid]
        have = self._resolved[plan.name]
        new = [k for k in range(st.waypoints_done) if k not in have]
        have.update(new)
        for pond in self._ponds.note_resolved(plan.name, new, self._resolved, self._wall()):
            self._log("pond_done", round=1, pond=self._ponds.names[pond], index=pond)

    def finished(self, results: Sequence[FlightResult]) -> None:
        """The flights' results, as they end."""
        for r in results:
            self._results[r.sysid] = r
            self._log("sortie_end", sysid=r.sysid, outcome=r.outcome, message=r.message)

    def status(self) -> dict[str, Any]:
        """The fleet now, in the station's status shape (no battery: the flights read none)."""
        aups: list[dict[str, Any]] = []
        for sysid, plan in self._plans.items():
            st, result = self._status.get(sysid), self._results.get(sysid)
            pos = st.position_n_e_m if st is not None else None
            lat, lon = plan.to_geo_deg(NorthEast(*pos)) if pos is not None else (None, None)
            done = st.waypoints_done if st is not None else 0
            last = len(plan.waypoints_n_e_m) - 1
            left_m = length_m(Segment(plan.name, min(done, last), last), plan.waypoints_n_e_m)
            if pos is not None and done <= last:  # and on to the next way-point
                left_m += math.dist(pos, plan.waypoints_n_e_m[done])
            tracking = st is not None and st.phase in ("track", "sample")
            aups.append(
                {
                    "sysid": sysid,
                    "name": plan.name,
                    "state": result.outcome if result is not None else "flying",
                    "phase": st.phase if st is not None and result is None else None,
                    "link": "up" if st is not None else "never",
                    "held": sysid in self._held,
                    "lat_deg": _r(lat, 7),
                    "lon_deg": _r(lon, 7),
                    "heading_deg": _r(self._heading.get(sysid)),
                    "alt_m": _r(st.alt_m) if st is not None else None,
                    "battery_pct": None,
                    "waypoints_done": done if st is not None else None,
                    "waypoints_total": len(plan.waypoints_n_e_m),
                    "eta_s": round(left_m / plan.speed_m_s, 1) if result is None else None,
                    "wind_n_m_s": _r(st.w_hat_n_e_m_s[0]) if st is not None and tracking else None,
                    "wind_e_m_s": _r(st.w_hat_n_e_m_s[1]) if st is not None and tracking else None,
                }
            )
        winds = [(a["wind_n_m_s"], a["wind_e_m_s"]) for a in aups if a["wind_n_m_s"] is not None]
        now = self._wall()
        return {
            "t_s": round(self._clock(), 2),
            "time_of_day": time.strftime("%H:%M:%S", time.localtime(now)),
            "updated_at": _local_iso(now),
            "round": 1,
            "resolved": sum(len(v) for v in self._resolved.values()),
            "total": sum(len(p.waypoints_n_e_m) for p in self._plans.values()),
            "protect": False,
            "farm_wind_n_m_s": _r(sum(w[0] for w in winds) / len(winds)) if winds else None,
            "farm_wind_e_m_s": _r(sum(w[1] for w in winds) / len(winds)) if winds else None,
            "aups": aups,
            "ponds": self._ponds.view(self._resolved, self._flying(), _local_iso),
        }

    def _flying(self) -> list[Segment]:
        return [
            Segment(p.name, 0, len(p.waypoints_n_e_m) - 1)
            for sysid, p in self._plans.items()
            if sysid in self._status and sysid not in self._results
        ]

    def plan_geojson(self) -> dict[str, Any] | None:
        """The plan's GeoJSON."""
        return self._geojson

    def events_since(self, after_id: int, limit: int) -> list[dict[str, Any]]:
        """Events numbered above `after_id`, oldest first."""
        return [e for e in self._events if e["id"] > after_id][:limit]

    def command(self, command: Command, sysid: int | None, by: str) -> dict[int, str]:
        """Hold, resume, return (to the plan's landing point) or land (where it is) the flights
        still under way; `InputError` for a sysid not flown here."""
        if sysid is not None and sysid not in self._plans:
            known = ", ".join(str(k) for k in self._plans)
            raise InputError(f"sysid={sysid} is not an AUP of this flight; use one of {known}")
        done = {}
        for k in [sysid] if sysid is not None else list(self._plans):
            done[k] = self._command(k, command)
        self._log("command", command=command.value, sysid=sysid, by=by, result=done)
        return done

    def _command(self, sysid: int, command: Command) -> str:
        if sysid in self._results:
            return "its flight is over"
        control, plan, st = self._controls[sysid], self._plans[sysid], self._status.get(sysid)
        if command is Command.RESUME:
            self._held.discard(sysid)
            control.resume()
            return "resumed"
        if command is Command.HOLD:
            self._held.add(sysid)
            control.hold()
            return "holding in the air"
        if command is Command.RETURN:
            control.divert(plan.land_n_e_m)
            return "returning to its landing point"
        here = st.position_n_e_m if st is not None and st.position_n_e_m else plan.land_n_e_m
        control.divert(here)
        return "landing where it is"
