"""The ground-station process: plan the farm for the fleet, upload, fly, watch, react, resume.

Contract
--------
`Station(config).run()` does, on one `gcs.link.endpoint` endpoint:

1. plans the farm for the configured AUPs (each with its own home; `gcs.planning.planner.plan_farm`)
   into ``state_dir/plan`` and opens the journal ``state_dir/journal.jsonl``
   (`gcs.station.journal`). A journal from an earlier run of the same plan (same plan.json digest)
   is resumed: its resolved way-points are not flown again; a journal of another plan is refused.
2. waits for every AUP's heartbeat (``fleet.discovery_timeout_s``); an AUP that does not answer
   is lost from the start. Uploads each present AUP's mission with read-back verification
   (`gcs.flight.upload.upload_and_verify`), once per journal; one that does not verify is not flown.
3. flies every AUP's work with the offboard loop (`gcs.flight.fly.fly`, the configured controller):
   a sortie per `gcs.station.work.Segment`, from its home (or from where it is: on the water, or in
   the air after a station restart) to its home, what is left of each plan cut where the
   plan's battery-sized sorties begin and end (`gcs.planning.sorties`). Before each, an AUP whose
   charge does not last for it with ``fleet.battery_reserve_pct`` left waits at home (``charging``:
   its charge, the time until ready from the rise it sees or the plan's ``swap_s``, its next
   sortie); no rise within ``swap_s`` + ``fleet.charge_wait_s``: ``stranded``, its work to the
   others (docs/battery.md). Progress (resolved way-points) goes into the journal as it
   happens.
4. watches: per-AUP phase, position, battery (SYS_STATUS), progress; the *farm wind* is the
   mean of the adaptive wind estimates of the AUPs that have tracked for ``wind.converge_s``,
   fused with a fresh weather-station reading from the farm bus (`on_weather`,
   `gcs.station.windguard.fuse_wind`).
   Above ``wind.limit_m_s`` for ``wind.hold_s``, every flying AUP is diverted to its
   *protective way-point* (the nearest point of water ``PROTECT_MARGIN_M`` inside a pond) and
   lands there; the interrupted work goes back to the front of its queue. After ``wind.wait_s`` on
   the water one AUP (the probe) goes on alone; once its estimate is below ``wind.resume_m_s``
   the others follow; above the limit it lands again and the wait starts over.
5. an AUP whose flight ends any other way than landing (lost link for ``fleet.lost_after_s``,
   operator take-over, refused command) is out: what is left of its work is split at main
   way-points and shared among the others by the flight each has ahead
   (`gcs.station.work.share_out`). One lost with its link (its own failsafe brought it down) that is
   heard again, disarmed, is back: it takes back the pieces of its plan still queued at the others
   (those being flown stay), and the pieces the others inherited and have not started are shared out
   again.
6. with ``[mqtt]``, a pond's distress call (`on_reading`, `gcs.station.distress`) sends the AUP
   that can be over the pond first: one in the air after the sample or line it is on
   (`FlightControl.retask`), one on the ground next; between rounds it flies the pond at once,
   not at the next round. The status shows each pond's call (waiting, sent, answered;
   docs/farmbus.md).
7. ends when no work is left (``finished`` in the journal) or no AUP is left to do it (after
   waiting ``fleet.rejoin_wait_s`` for one lost with its link to come back). Status:
   ``state_dir/status.json`` (rewritten every ``fleet.status_interval_s``) and the `on_status`
   callback: the local ``time_of_day`` and ``updated_at``, ``started_at``, ``elapsed_s`` (wall
   seconds since this start), ``elapsed_sim_s`` (link seconds, only when ``time_scale`` is not
   1), ``t_s`` (the link's raw clock, as in the journal), progress, wind and each AUP's state,
   phase and sortie way-points. Every MAVLink frame of the station's own link goes to a
   ``.tlog`` (`open_tlog`).

Everything runs on the link's clock (sim time against a simulator with ``--speedup``, given as
``time_scale``). Cancelling `run` (Ctrl-C) makes every flying AUP hold, then land
(`gcs.flight.fly`).
"""

from __future__ import annotations

import asyncio
import contextlib
import datetime as dt
import enum
import hashlib
import itertools
import json
import logging
import math
import os
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import common as M
from shapely.geometry import Point
from shapely.ops import nearest_points, unary_union

from gcs.core.errors import InputError, OperationError, plural
from gcs.core.frames import EastNorth, NorthEast
from gcs.flight.fly import FlightControl, FlightResult, FlySettings, FlyStatus, Outcome, fly
from gcs.flight.upload import upload_and_verify
from gcs.link.endpoint import LinkSettings, MavlinkLink
from gcs.mavlink.tlog import TlogRecorder
from gcs.planfile.read import FlyPlan, VehicleJob, read_plan
from gcs.planning.coverage import turning_rad
from gcs.planning.planner import coverage_flight_s
from gcs.planning.sampling import sortie_s
from gcs.station.config import AupConfig, StationConfig
from gcs.station.dispatch import AupState, Rest, after_sortie
from gcs.station.distress import DistressBook, PondReading, Responder, Verdict, first_there
from gcs.station.journal import Journal, Replay, replay
from gcs.station.ponds import PondBook
from gcs.station.windguard import (
    WeatherReading,
    WindAction,
    WindGuard,
    WindReport,
    WindView,
    farm_wind,
    fuse_wind,
)
from gcs.station.work import Segment, cut_at, length_m, remaining, share_out, sortie_m, split

log = logging.getLogger(__name__)

__all__ = ["PROTECT_MARGIN_M", "Station", "StationSummary", "protective_point"]

Vec2 = tuple[float, float]  # (north, east) m/s: the farm wind
PROTECT_MARGIN_M = 5.0  # a protective way-point is this far inside the pond's edge (landing drift)
_WIND_LOG_S = 10.0  # journal the farm wind this often
_BATTERY_WAIT_S = 5.0  # before a launch, wait this long (link s) for a battery reading
# Flight outcomes after which a lost AUP may come back: its own failsafe acted (not a pilot).
_REJOIN_AFTER: tuple[Outcome, ...] = ("link-lost", "failsafe")
_SILENT_S = 3.0  # an AUP not heard for this long (link s) shows its link as "silent"


def protective_point(water_m: Any, position_n_e_m: NorthEast) -> NorthEast:
    """The nearest point of `water_m` (a shapely geometry in local east/north metres, already
    shrunk by the margin) to a (north, east) position; the position itself when over water."""
    p = Point(*position_n_e_m.en())
    if water_m.contains(p):
        return position_n_e_m
    q = nearest_points(water_m, p)[0]
    return EastNorth(float(q.x), float(q.y)).ne()


@dataclass(slots=True)
class _Aup:
    config: AupConfig
    plan: FlyPlan  # its own plan (home = its landing point)
    queue: list[Segment] = field(default_factory=list)
    state: AupState = AupState.WAITING
    why: str = ""
    status: FlyStatus | None = None
    status_clock_s: float = -math.inf
    tracking_since_s: float | None = None
    battery_pct: int | None = None
    control: FlightControl | None = None
    returning: bool = False  # sent home on a low battery
    held: bool = False  # by the operator (`Station.command`): launches nothing until resumed
    operator_divert: bool = False  # this sortie was diverted by the operator (return, land)
    sorties: int = 0
    segment: Segment | None = None
    lost_outcome: Outcome | None = None  # the outcome that lost it (None: discovery or upload)
    charge: _Charge | None = None  # while it waits at home for a charge or a swap
    fix: _Fix | None = None  # its latest GLOBAL_POSITION_INT, flying or not
    urgent: Segment | None = None  # a distress call's pond, to fly as soon as this sortie ends
    heard_s: float | None = None  # link time of its latest message
    air_max_m_s: float = math.inf  # the fastest through the air seen while tracking (m/s)


class Command(str, enum.Enum):
    """An operator's command (`Station.command`)."""

    HOLD = "hold"
    RESUME = "resume"
    RETURN = "return"
    LAND = "land"


@dataclass(frozen=True, slots=True)
class _Fix:
    """Where an AUP last said it was: degrees, metres above home, heading (None: unknown)."""

    lat_deg: float
    lon_deg: float
    alt_m: float
    heading_deg: float | None
    vel_n_e_m_s: tuple[float, float] = (0.0, 0.0)  # over the ground


@dataclass(slots=True)
class _Charge:
    """A wait at home for a charge or a swap: since when (link s), the charge then (%), and the
    charge seen first after it rose and last (link s, %), for the rate."""

    since_s: float
    from_pct: int | None
    rise: tuple[float, int] | None = None
    last: tuple[float, int] | None = None


@dataclass(frozen=True, slots=True)
class StationSummary:
    """How a station run ended."""

    finished: bool  # every way-point of every plan resolved
    resolved: int
    total: int
    aups: tuple[dict[str, Any], ...]
    message: str
    rounds: int = 1  # rounds flown (the last one may be unfinished)

    def to_json(self) -> dict[str, Any]:
        """The summary as a JSON-ready dict."""
        return {
            "finished": self.finished,
            "rounds": self.rounds,
            "resolved": self.resolved,
            "total": self.total,
            "aups": list(self.aups),
            "message": self.message,
        }


class Station:
    """One ground-station run (see the module docstring)."""

    def __init__(
        self,
        config: StationConfig,
        *,
        link: MavlinkLink | None = None,
        on_status: Callable[[dict[str, Any]], None] | None = None,
        wall_clock: Callable[[], float] = time.time,
    ) -> None:
        """`wall_clock`: seconds since the Unix epoch (injected in tests), for the status's
        time of day and the wall time since the start."""
        self.config = config
        self._wall = wall_clock
        self._started: tuple[float, float] | None = None  # (wall s, link clock s) at the start
        self._link = link
        self._on_status = on_status
        self._aups: dict[int, _Aup] = {}
        self._plans: dict[str, FlyPlan] = {}
        self._resolved: dict[str, set[int]] = {}
        self._water: Any = None
        self._journal: Journal | None = None
        self._cond: asyncio.Condition | None = None
        self.wind = WindGuard(config.wind)
        self.farm_wind: Vec2 | None = None
        self._weather: WeatherReading | None = None  # the weather station's latest reading
        self._weather_said = ""  # what the journal last said of the feed ("", fresh, stale)
        self._last_wind_log_s = -math.inf
        self.round = 0
        self._round_s = 0.0  # the round's start, link s
        self.next_round_wall_s: float | None = None
        self._background: set[asyncio.Task[None]] = set()
        self._sampling = False
        self._sorties: dict[str, list[tuple[int, int]]] = {}  # the plan's, by plan name
        self.ponds: PondBook | None = None  # from `prepare`
        self.plan_dir: Path | None = None  # the plan files, from `prepare`
        self._geojson: dict[str, Any] | None = None
        self._event_listeners: list[Callable[[dict[str, Any]], None]] = []
        self._status_listeners: list[Callable[[dict[str, Any]], None]] = []
        self._sent: dict[str, int] = {}  # a distress call's pond -> the AUP sent to it
        self._calls_flown: set[Segment] = set()  # the calls' sorties, flown as they are
        self._called_plans: set[str] = set()  # plans a call's sortie took a pond of
        self._waiting_said: dict[str, str] = {}  # pond -> why its call waits, said once
        m = config.mqtt
        self._distress = (
            DistressBook(m.do_threshold_mg_l, dict(m.pond_threshold_mg_l)) if m else None
        )

    # ---- preparation (no network) ----------------------------------------------------------

    def prepare(self) -> Replay:
        """Plan the farm into state_dir/plan and read the journal; returns the replay."""
        from gcs.planfile.export import plan_document, render_files, write_files
        from gcs.planning.farm import load_farm
        from gcs.planning.planner import plan_farm

        cfg = self.config
        farm = load_farm(cfg.farm)
        farm_plan = plan_farm(farm, cfg.plan)
        doc = plan_document(farm_plan)
        files = render_files(farm_plan, doc)
        digest = hashlib.sha256(files["plan.json"]).hexdigest()
        journal_path = cfg.state_dir / "journal.jsonl"
        past = replay(journal_path)
        if past.plan_sha256 is not None and past.plan_sha256 != digest:
            raise InputError(
                f"station log {journal_path} belongs to another plan (farm, [plan] or AUPs "
                "changed); fix: move it away to start afresh, or restore the old configuration"
            )
        plan_dir = cfg.state_dir / "plan"
        write_files(plan_dir, files)
        # The planner numbers its AUPs 1..K in the order of the configured homes.
        jobs, plans = read_plan(plan_dir / "plan.json")
        self._jobs: dict[int, VehicleJob] = {}
        for a, plan, job in zip(cfg.aups, plans, jobs, strict=True):
            self._aups[a.sysid] = _Aup(a, replace(plan, sysid=a.sysid))
            self._plans[plan.name] = self._aups[a.sysid].plan
            self._jobs[a.sysid] = replace(job, sysid=a.sysid)
        self._resolved = {name: set(v) for name, v in past.resolved.items()}
        water = unary_union([p.polygon_m for p in farm.ponds]).buffer(-PROTECT_MARGIN_M)
        self._water = (
            water if not water.is_empty else unary_union([p.polygon_m for p in farm.ponds])
        )
        self._digest = digest
        self.ponds = PondBook.build(
            [(p.name, p.polygon_m) for p in farm.ponds],
            {name: plan.waypoints_n_e_m for name, plan in self._plans.items()},
        )
        self.plan_dir = plan_dir
        self._sampling = cfg.plan.mode == "sampling"
        self._sorties = {a.name: [(s.first, s.last) for s in a.sorties] for a in farm_plan.aups}
        return past

    # ---- helpers ---------------------------------------------------------------------------

    def _clock(self) -> float:
        assert self._link is not None
        return self._link.clock()

    def _log(self, event: str, **fields: Any) -> dict[str, Any]:
        """Journal `event` (and tell the listeners: the farm bus, the live map); the record."""
        assert self._journal is not None
        rec = self._journal.write(event, **fields)
        log.info("%s %s", event, fields)
        for listener in self._event_listeners:
            listener(rec)
        return rec

    def pond_names(self) -> frozenset[str]:
        """The farm's pond names (none before `prepare`)."""
        return frozenset(self.ponds.names) if self.ponds is not None else frozenset()

    def add_event_listener(self, listener: Callable[[dict[str, Any]], None]) -> None:
        """Call `listener` with every journal record as it is written (with its ``id``)."""
        self._event_listeners.append(listener)

    def add_status_listener(self, listener: Callable[[dict[str, Any]], None]) -> None:
        """Call `listener` with the status document every ``fleet.status_interval_s``."""
        self._status_listeners.append(listener)

    def on_reading(self, r: PondReading) -> None:
        """A pond's sensor reading from the farm bus: a distress call is journaled
        (``distress``; docs/farmbus.md); the rest is not the station's business."""
        if self._distress is None or self._journal is None:
            return
        verdict, _ = self._distress.reading(r, self._wall(), self._clock())
        if verdict is Verdict.CALL:
            self._log(
                "distress",
                pond=r.pond,
                do_mg_l=r.do_mg_l,
                temp_c=r.temp_c,
                threshold_mg_l=self._distress.threshold_mg_l(r.pond),
            )
            self._dispatch_calls()
        elif verdict is Verdict.MERGED:
            log.info("distress: %s at %.2f mg/L merged into its call", r.pond, r.do_mg_l)

    def on_weather(self, r: WeatherReading) -> None:
        """A weather station's reading from the farm bus: the newest fresh one takes part in
        the farm wind (`gcs.station.windguard.fuse_wind`) until ``wind.weather_max_age_s``
        after it was taken; an older one, or one from the future, is ignored (said once)."""
        if self._fresh(r):
            if self._weather is None or r.time_s >= self._weather.time_s:
                self._weather = r
            self._say_weather("fresh", gust_m_s=r.gust_m_s)
        else:
            self._say_weather("stale", age_s=round(self._wall() - r.time_s, 1))

    def _fresh(self, r: WeatherReading) -> bool:
        max_age_s = self.config.wind.weather_max_age_s
        return -max_age_s < self._wall() - r.time_s <= max_age_s

    def _say_weather(self, what: str, **fields: Any) -> None:
        if self._weather_said != what and self._journal is not None:
            self._weather_said = what
            self._log("weather_feed", state=what, **fields)

    async def _changed(self) -> None:
        assert self._cond is not None
        async with self._cond:
            self._cond.notify_all()

    async def _wait_for(self, pred: Callable[[], bool]) -> None:
        assert self._cond is not None
        async with self._cond:
            await self._cond.wait_for(pred)

    async def _wait_until(self, pred: Callable[[], bool], for_s: float) -> bool:
        """Wait until `pred` holds, up to `for_s` of the link's clock; whether it holds."""
        deadline_s = self._clock() + for_s
        while not pred() and (left_s := deadline_s - self._clock()) > 0:
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(
                    self._wait_for(pred), min(left_s, 1.0) / self.config.time_scale
                )
        return pred()

    def _left(self, plan: str) -> list[Segment]:
        """What is left of a plan in this round, a piece per planned sortie."""
        n = len(self._plans[plan].waypoints_n_e_m)
        left = remaining(plan, n, self._resolved.get(plan, set()), lead_in=not self._sampling)
        return cut_at(left, self._sorties.get(plan, []), places=self._sampling)

    def _left_m(self, aup: _Aup) -> float:
        return sum(length_m(s, self._plans[s.plan].waypoints_n_e_m) for s in aup.queue)

    def _load_m(self, aup: _Aup) -> float:
        """Flight still ahead of `aup`, metres: what is left of the sortie it flies (and the way
        home), and a sortie from its home for each queued piece."""
        home = aup.plan.land_n_e_m
        ahead = 0.0
        if aup.segment is not None:
            for s in self._rest_of(aup.segment):
                points = self._plans[s.plan].waypoints_n_e_m
                ahead += length_m(s, points) + math.dist(points[s.end], home)
        return ahead + sum(
            sortie_m(s, self._plans[s.plan].waypoints_n_e_m, home) for s in aup.queue
        )

    def _busy(self) -> bool:
        """Work is queued or flying somewhere (so an idle AUP may still be given some)."""
        return any(a.queue or a.state == AupState.FLYING for a in self._aups.values())

    def totals(self) -> tuple[int, int]:
        """(resolved, total) way-points over every plan."""
        total = sum(len(p.waypoints_n_e_m) for p in self._plans.values())
        done = sum(
            len(self._resolved.get(name, set()) & set(range(len(p.waypoints_n_e_m))))
            for name, p in self._plans.items()
        )
        return done, total

    # ---- the sortie ------------------------------------------------------------------------

    def _sortie_plan(self, aup: _Aup, seg: Segment) -> FlyPlan:
        src = self._plans[seg.plan]
        sl = slice(seg.start, seg.end + 1)
        return replace(
            aup.plan,
            name=f"{aup.config.name}:{seg.plan}[{seg.start}-{seg.end}]",
            items=(),
            waypoints_n_e_m=src.waypoints_n_e_m[sl],
            kinds=src.kinds[sl],
            seqs=src.seqs[sl],
        )

    def _on_fly_status(self, aup: _Aup, seg: Segment, st: FlyStatus) -> None:
        now = self._clock()
        before = aup.status
        aup.status, aup.status_clock_s = st, now
        if st.phase in ("track", "sample"):  # a sample holds the estimate it had
            if aup.tracking_since_s is None:
                aup.tracking_since_s = now
        else:
            aup.tracking_since_s = None
        if st.phase == "sample" and (before is None or before.phase != "sample"):
            self._sample_started(aup, seg.start + st.waypoints_done)
        self._record_progress(seg, st.waypoints_done)

    def _dispatch_calls(self) -> None:
        """Send to each waiting, unsent distress call the AUP that can be over its pond first
        (`first_there`): one in the air finishes the sample or line it is on
        (`FlightControl.retask`) and flies there from the air; one on the ground flies it
        next. In high wind (a protective landing) nobody is launched for it: the call waits,
        and says so once."""
        if self._distress is None or self.ponds is None or self._link is None:
            return
        for call in list(self._distress.waiting.values()):
            if call.pond in self._sent:
                continue
            pairs = self.ponds.waypoints_of(self.ponds.names.index(call.pond))
            if not pairs:
                self._call_waits(call.pond, "no way-point of the plan samples this pond")
                continue
            plan, k = pairs[0]
            seg, point = Segment(plan, k, k), self._plans[plan].waypoints_n_e_m[k]
            if self.wind.protect:
                self._call_waits(call.pond, "the fleet is down on the water in high wind")
                continue
            best = first_there(self._responders(seg), point, self.farm_wind or (0.0, 0.0))
            if best is None:
                self._call_waits(call.pond, "no AUP is free (lost, held, charging or busy)")
                continue
            sysid, eta_s = best
            a = self._aups[sysid]
            self._sent[call.pond] = sysid
            self._calls_flown.add(seg)
            self._log("distress_sent", pond=call.pond, sysid=sysid, eta_s=round(eta_s, 1))
            if a.state == AupState.FLYING and a.control is not None:
                a.urgent = seg
                a.control.retask()
            else:
                a.queue.insert(0, seg)
                self._notify()

    def _responders(self, seg: Segment) -> list[Responder]:
        """The AUPs that could fly `seg` now, and how long each needs before it can head there:
        the rest of a sample under way, or a take-off."""
        out = []
        for a in self._aups.values():
            bad = (AupState.LOST, AupState.STRANDED, AupState.CHARGING)
            if a.state in bad or a.held or a.urgent is not None or not self._can_fly(a, seg):
                continue
            p = a.plan
            pos = p.to_local(a.fix.lat_deg, a.fix.lon_deg) if a.fix else p.land_n_e_m
            climb_s = p.alt_m / max(p.climb_m_s, 0.5)
            phase = a.status.phase if a.status is not None else None
            if a.state != AupState.FLYING or phase in (None, "idle", "prestream"):
                busy_s = climb_s  # a take-off, or one under way
            else:
                busy_s = p.dwell_s if phase == "sample" else 0.0
            out.append(Responder(a.config.sysid, pos, busy_s, p.speed_m_s, a.air_max_m_s))
        return out

    def _call_waits(self, pond: str, why: str) -> None:
        if self._waiting_said.get(pond) != why:
            self._waiting_said[pond] = why
            self._log("distress_waiting", pond=pond, reason=why)

    def _sample_started(self, aup: _Aup, k: int) -> None:
        """The sample of way-point `k` of `aup`'s sortie plan began: it answers its pond's
        distress call, if one waits (``distress_sampled``, with the response time)."""
        seg = aup.segment
        if self._distress is None or self.ponds is None or seg is None:
            return
        ix = self.ponds.of_waypoint.get(seg.plan, ())
        pond = ix[k] if 0 <= k < len(ix) else None
        if pond is None:
            return
        call = self._distress.answer(self.ponds.names[pond], self._clock(), aup.config.sysid)
        self._sent.pop(self.ponds.names[pond], None)
        self._waiting_said.pop(self.ponds.names[pond], None)
        if call is not None and call.response_s is not None:
            self._log(
                "distress_sampled",
                pond=call.pond,
                sysid=aup.config.sysid,
                response_s=round(call.response_s, 1),
            )
            self._skip_elsewhere(aup, pond)

    def _skip_elsewhere(self, sampler: _Aup, pond: int) -> None:
        """A call's pond was just sampled by `sampler`: the flights under way of the others
        that hold it ahead pass it without a sample (`FlightControl.skip_sample`)."""
        assert self.ponds is not None
        for a in self._aups.values():
            seg = a.segment
            if a is sampler or seg is None or a.control is None:
                continue
            for plan, k in self.ponds.waypoints_of(pond):
                if plan == seg.plan and seg.start <= k <= seg.end:
                    a.control.skip_sample(k - seg.start)
                    self._log(
                        "distress_skip",
                        pond=self.ponds.names[pond],
                        sysid=a.config.sysid,
                        sampled_by=sampler.config.sysid,
                    )

    def _record_progress(self, seg: Segment, done: int) -> None:
        if done <= 0:
            return
        upto = seg.start + done - 1
        have = self._resolved.setdefault(seg.plan, set())
        if all(i in have for i in range(seg.start, upto + 1)):
            return
        new = [k for k in range(seg.start, upto + 1) if k not in have]
        have.update(new)
        self._log("progress", round=self.round, plan=seg.plan, **{"from": seg.start, "upto": upto})
        if self.ponds is not None:
            for pond in self.ponds.note_resolved(seg.plan, new, self._resolved, self._wall()):
                self._log("pond_done", round=self.round, pond=self.ponds.names[pond], index=pond)

    def _fly_settings(self) -> FlySettings:
        cfg = self.config
        return FlySettings(
            controller=cfg.controller,
            position_rate_hz=cfg.fleet.position_rate_hz,
            discovery_timeout_s=cfg.fleet.discovery_timeout_s,
            resume_timeout_s=cfg.fleet.lost_after_s,
        )

    async def _worker(self, aup: _Aup) -> None:
        assert self._link is not None
        sysid = aup.config.sysid
        while True:
            await self._wait_for(
                lambda: bool(aup.queue) or not self._busy() or aup.state == AupState.LOST
            )
            if aup.state == AupState.LOST and self._busy():  # it may yet come back (`_rejoin`)
                await self._wait_for(lambda: aup.state != AupState.LOST or not self._busy())
                continue
            if aup.state in (AupState.LOST, AupState.STRANDED) or not aup.queue:
                if aup.state not in (AupState.LOST, AupState.STRANDED):
                    aup.state = AupState.DONE
                await self._changed()
                return
            await self._wait_for(lambda: not self.wind.protect or self.wind.probe == sysid)
            if aup.held:
                self._log("held", sysid=sysid, queued=len(aup.queue))
                await self._wait_for(lambda: not aup.held or aup.state == AupState.LOST)
                continue
            in_air = aup.state == AupState.FLYING  # re-tasked: its next sortie starts up there
            low = (
                not in_air
                and aup.battery_pct is not None
                and aup.battery_pct < self.config.fleet.battery_reserve_pct
            )
            if aup.state == AupState.CHARGING or low:  # sent home on a low battery, or low now
                aup.state = AupState.CHARGING
                self._hand_over(aup, [])  # the others fly its work meanwhile, if there are any
                await self._changed()
                if not aup.queue:
                    continue
            if aup.battery_pct is None:
                await self._await_battery(aup)
            if not in_air and not self._can_fly(aup, aup.queue[0]):  # a fresh battery needed
                if not await self._charge(aup):
                    self._strand(aup)
                    await self._changed()
                    continue
                if not aup.queue:  # the work it waited for went to another AUP meanwhile
                    aup.state = AupState.HOME
                    continue
            seg = aup.queue.pop(0)
            if seg in self._calls_flown:  # a distress call's pond: sampled again if need be
                self._calls_flown.discard(seg)
                self._called_plans.add(seg.plan)
            elif seg.plan in self._called_plans:  # a call's pond sampled early: not again
                pieces = self._rest_of(seg)
                if not pieces:
                    continue
                seg, aup.queue[:0] = pieces[0], pieces[1:]
            aup.segment, aup.state, aup.sorties = seg, AupState.FLYING, aup.sorties + 1
            aup.control = FlightControl()
            if self.wind.protect and self.wind.probe == sysid:
                self._log("probe", sysid=sysid)
            self._log(
                "sortie",
                sysid=sysid,
                plan=seg.plan,
                start=seg.start,
                end=seg.end,
                battery_pct=aup.battery_pct,
            )
            await self._changed()

            def on_status(st: FlyStatus, a: _Aup = aup, s: Segment = seg) -> None:
                self._on_fly_status(a, s, st)

            result = await fly(
                self._link,
                self._sortie_plan(aup, seg),
                self._fly_settings(),
                on_status=on_status,
                control=aup.control,
            )
            self._record_progress(seg, len(result.events))
            aup.control, aup.segment, aup.tracking_since_s = None, None, None
            self._log(
                "sortie_end",
                sysid=sysid,
                outcome=result.outcome,
                message=result.message,
                resolved=len(result.events),
                notices=[n.text for n in result.notices[-6:]] if not result.ok else [],
                **self._where(aup, result),
            )
            rest = self._rest_of(seg)  # missed way-points (none when every one was reached)
            nxt = after_sortie(
                result.outcome, returning=aup.returning, operator=aup.operator_divert
            )
            aup.state, aup.returning, aup.operator_divert = nxt.state, False, False
            if nxt.rest is Rest.REQUEUE:
                aup.queue[:0] = rest
                if aup.urgent is not None:  # a distress call's pond goes first
                    aup.queue.insert(0, aup.urgent)
                    aup.urgent = None
            elif nxt.rest is Rest.HAND_OVER:
                self._hand_over(aup, rest)
            else:
                aup.why, aup.lost_outcome = result.message, result.outcome
                self._log("lost", sysid=sysid, reason=result.message)
                self._reassign(sysid, rest + aup.queue)
                aup.queue = []
            await self._changed()

    async def _await_battery(self, aup: _Aup) -> None:
        """Before a launch, up to `_BATTERY_WAIT_S` of link time for the AUP's first SYS_STATUS
        (the fly loop asks for it at 1 Hz; a vehicle that sends none flies on the plan's model
        alone, said in the journal)."""
        assert self._link is not None
        deadline_s = self._clock() + _BATTERY_WAIT_S
        while aup.battery_pct is None and self._clock() < deadline_s:
            await asyncio.sleep(0.1 / self._link.time_scale)
        if aup.battery_pct is None:
            self._log("battery_unknown", sysid=aup.config.sysid, waited_s=_BATTERY_WAIT_S)

    def _need_pct(self, aup: _Aup, seg: Segment) -> float:
        """The share of a full battery `aup` would use flying `seg` from and back to its home,
        %, by the plan's time model."""
        p = self.config.plan
        points = self._plans[seg.plan].waypoints_n_e_m[seg.start : seg.end + 1]
        home = aup.plan.land_n_e_m
        path = [home, *points, home]
        length = sum(math.dist(a, b) for a, b in itertools.pairwise(path))
        if self._sampling:
            flight = sortie_s(length, len(points), p, aup.plan.alt_m)
        else:
            flight = coverage_flight_s(length, turning_rad(path), p, aup.plan.alt_m)
        return 100.0 * flight / p.endurance_s

    def _can_fly(self, aup: _Aup, seg: Segment) -> bool:
        """`aup`'s charge lasts for `seg` with the reserve left, or it is charged (from
        ``fleet.battery_ready_pct`` on: a piece more than a battery is flown on a full one)."""
        pct, fleet = aup.battery_pct, self.config.fleet
        if pct is None or pct >= fleet.battery_ready_pct:
            return True
        return pct - self._need_pct(aup, seg) >= fleet.battery_reserve_pct

    def _ready_in_s(self, aup: _Aup, now_s: float) -> tuple[float | None, str]:
        """A charging AUP's time until it can fly its next sortie, link s, and what the estimate
        comes from: ``rate`` (the rise of its charge seen so far), ``swap`` (the plan's
        ``swap_s`` since it landed), or ``unknown`` (no swap planned and no rise yet)."""
        c, pct = aup.charge, aup.battery_pct
        if c is None or pct is None or not aup.queue:
            return None, "unknown"
        fleet = self.config.fleet
        target = min(
            fleet.battery_ready_pct, self._need_pct(aup, aup.queue[0]) + fleet.battery_reserve_pct
        )
        if c.rise is not None and c.last is not None and c.last[0] > c.rise[0]:
            rate = (c.last[1] - c.rise[1]) / (c.last[0] - c.rise[0])
            return max(0.0, (target - pct) / rate), "rate"
        swap_s = self.config.plan.swap_s
        if swap_s > 0:
            return max(0.0, c.since_s + swap_s - now_s), "swap"
        return None, "unknown"

    def _charge_view(self, aup: _Aup, now_s: float) -> dict[str, Any]:
        """What a charging AUP waits for: its charge, the time until it is ready and why, when
        the station gives up on a charge that does not rise, and its next sortie."""
        c = aup.charge
        if c is None:
            return {}
        ready_s, by = self._ready_in_s(aup, now_s)
        give_up_s = c.since_s + self.config.plan.swap_s + self.config.fleet.charge_wait_s - now_s
        nxt = aup.queue[0] if aup.queue else None
        return {
            "battery_pct": aup.battery_pct,
            "ready_in_s": None if ready_s is None else round(ready_s, 1),
            "ready_by": by,
            "gives_up_in_s": None if c.rise is not None else round(max(0.0, give_up_s), 1),
            "next": None if nxt is None else self._describe(nxt),
        }

    def _describe(self, seg: Segment) -> str:
        """A sortie's work in words: ``aup-1[10-19] (10 ponds)``."""
        n = seg.end - seg.start + 1
        what = plural(n, "pond") if self._sampling else plural(n, "way-point")
        return f"{seg.plan}[{seg.start}-{seg.end}] ({what})"

    async def _charge(self, aup: _Aup) -> bool:
        """Wait at home until `aup` can fly the next piece of its queue (`_can_fly`): a swap, or
        a charge that rises. False when its charge has not risen within the plan's ``swap_s``
        and ``fleet.charge_wait_s`` more: nothing charges it."""
        assert self._link is not None
        aup.state = AupState.CHARGING
        aup.charge = _Charge(self._clock(), aup.battery_pct)
        self._log("charging", sysid=aup.config.sysid, **self._charge_view(aup, self._clock()))
        await self._changed()
        give_up_s = self.config.plan.swap_s + self.config.fleet.charge_wait_s

        def ready() -> bool:
            return not aup.queue or self._can_fly(aup, aup.queue[0])

        while not ready():
            c = aup.charge
            left_s = c.since_s + give_up_s - self._clock()
            if c.rise is None and left_s <= 0:
                return False
            # Wake on every change of charge (`_on_message`), or in time to give up.
            wait_s = left_s if c.rise is None else give_up_s
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._wait_for(ready), wait_s / self._link.time_scale)
        aup.charge = None
        return True

    def _strand(self, aup: _Aup) -> None:
        """Nothing charges `aup`: it is out of this round, its work goes to the others."""
        c = aup.charge
        assert c is not None
        swap_s, wait_s = self.config.plan.swap_s, self.config.fleet.charge_wait_s
        expected = (
            f"a swap was due within {swap_s:g} s and" if swap_s > 0 else "no battery swap planned,"
        )
        aup.why = (
            f"nothing charges it: its charge stayed at {aup.battery_pct} % for "
            f"{self._clock() - c.since_s:.0f} s at home ({expected} no rise in charge "
            f"{wait_s:g} s after); fix: swap its battery or check its charger"
        )
        aup.state, aup.charge = AupState.STRANDED, None
        self._log("not_charging", sysid=aup.config.sysid, battery_pct=aup.battery_pct,
                  reason=aup.why)  # fmt: skip
        work, aup.queue = aup.queue, []
        self._reassign(aup.config.sysid, work)

    def _rest_of(self, seg: Segment) -> list[Segment]:
        """What is left of a sortie's segment after it."""
        out = []
        for s in self._left(seg.plan):
            lo, hi = max(s.start, seg.start), min(s.end, seg.end)
            if hi > lo or (self._sampling and hi == lo):
                out.append(Segment(s.plan, lo, hi))
        return out

    def _hand_over(self, aup: _Aup, rest: list[Segment]) -> None:
        """A charging AUP's work goes to the others; it keeps it when there are none."""
        out = (AupState.LOST, AupState.CHARGING, AupState.STRANDED)
        if any(a.state not in out for a in self._aups.values() if a is not aup):
            self._reassign(aup.config.sysid, rest + aup.queue)
            aup.queue = []
        else:
            aup.queue[:0] = rest

    @staticmethod
    def _where(aup: _Aup, result: FlightResult) -> dict[str, float]:
        """Where the sortie ended (last position seen), local and lat/lon."""
        if not result.samples:
            return {}
        last = result.samples[-1]
        lon, lat = aup.plan.georef.point_to_geo(last.east_m, last.north_m)
        return {
            "north_m": round(last.north_m, 2),
            "east_m": round(last.east_m, 2),
            "lat_deg": round(lat, 7),
            "lon_deg": round(lon, 7),
        }

    def _reassign(self, from_sysid: int, work: list[Segment]) -> None:
        """Cut `work` into a piece per AUP in service and share the pieces out by the flight
        each has ahead (`share_out`, sorties from and back to each one's home)."""
        if not work:
            return
        # In service: those that can fly now first, else those waiting for a battery.
        serving = {
            s: a for s, a in self._aups.items() if a.state not in (AupState.LOST, AupState.STRANDED)
        }
        alive = {s: a for s, a in serving.items() if a.state != AupState.CHARGING} or serving
        if not alive:
            self._log("unassigned", segments=[[s.plan, s.start, s.end] for s in work])
            return
        pieces: list[Segment] = []
        for seg in work:
            src = self._plans[seg.plan]
            pieces += split(seg, len(alive), src.waypoints_n_e_m, src.kinds)

        def cost_m(i: int, who: int) -> float:
            points = self._plans[pieces[i].plan].waypoints_n_e_m
            return sortie_m(pieces[i], points, alive[who].plan.land_n_e_m)

        loads = {s: self._load_m(a) for s, a in alive.items()}
        for piece, who in share_out(pieces, loads, cost_m):
            alive[who].queue.append(piece)
            self._log(
                "reassign",
                plan=piece.plan,
                start=piece.start,
                end=piece.end,
                to_sysid=who,
                from_sysid=from_sysid,
            )

    # ---- wind ------------------------------------------------------------------------------

    def _wind_reports(self) -> list[WindReport]:
        return [
            WindReport(
                a.config.sysid,
                a.state == AupState.FLYING,
                a.tracking_since_s,
                a.status_clock_s,
                a.status.w_hat_n_e_m_s,
            )
            for a in self._aups.values()
            if a.status is not None
        ]

    def _divert_all(self) -> None:
        for a in self._aups.values():
            if a.state == AupState.FLYING and a.control is not None:
                pos = a.status.position_n_e_m if a.status is not None else None
                if pos is None:
                    pos = a.plan.land_n_e_m
                a.control.divert(protective_point(self._water, pos))

    async def _wind_loop(self) -> None:
        """Once a second of the link's clock: the farm wind, and the guard's decision carried
        out (`gcs.station.windguard`)."""
        assert self._link is not None
        w = self.config.wind
        while True:
            await asyncio.sleep(1.0 / self._link.time_scale)
            now = self._clock()
            self._dispatch_calls()  # a call that waited (high wind, nobody free) may go now
            aups, sources = farm_wind(now, self._wind_reports(), w.converge_s)
            weather = self._weather if self._weather and self._fresh(self._weather) else None
            if self._weather is not None and weather is None:
                self._say_weather("stale", age_s=round(self._wall() - self._weather.time_s, 1))
            est = fuse_wind(aups, len(sources), weather)
            gust = weather.gust_m_s if weather is not None else None
            self.farm_wind = est
            if est is not None and now - self._last_wind_log_s >= _WIND_LOG_S:
                self._last_wind_log_s = now
                self._log(
                    "wind",
                    n_m_s=round(est[0], 2),
                    e_m_s=round(est[1], 2),
                    sources=sources,
                    weather=weather is not None,
                )
            probe = self._aups.get(self.wind.probe) if self.wind.probe is not None else None
            decision = self.wind.step(
                WindView(
                    now,
                    est,
                    sources,
                    flying=any(a.state == AupState.FLYING for a in self._aups.values()),
                    ready=[
                        a.config.sysid
                        for a in self._aups.values()
                        if a.queue and a.state != AupState.LOST
                    ],
                    probe_busy=probe is not None
                    and (probe.state == AupState.FLYING or bool(probe.queue)),
                    gust_m_s=gust,
                )
            )
            if decision is None:
                continue
            speed = None if decision.wind_m_s is None else round(decision.wind_m_s, 2)
            if decision.action is WindAction.PROTECT:
                self._log(
                    "protect",
                    wind_m_s=speed,
                    limit_m_s=w.limit_m_s,
                    gust_m_s=gust,
                    gust_limit_m_s=w.gust_limit_m_s,
                    sources=sources,
                    weather=weather is not None,
                )
                self._divert_all()
            elif decision.action is WindAction.RESUME:
                self._log("resume", wind_m_s=speed, resume_m_s=w.resume_m_s)
            await self._changed()

    # ---- status ----------------------------------------------------------------------------

    def status(self) -> dict[str, Any]:
        """The fleet's state now, JSON-ready."""
        done, total = self.totals()
        aups = []
        for a in self._aups.values():
            st = a.status
            flying = a.state == AupState.FLYING
            fix, wind_est = a.fix, st.w_hat_n_e_m_s if st and a.tracking_since_s else None
            aups.append(
                {
                    "sysid": a.config.sysid,
                    "name": a.config.name,
                    "state": a.state.value,
                    "phase": st.phase if st is not None and flying else None,
                    "link": self._link_state(a),
                    "held": a.held,
                    "lat_deg": round(fix.lat_deg, 7) if fix else None,
                    "lon_deg": round(fix.lon_deg, 7) if fix else None,
                    "heading_deg": _round(fix.heading_deg) if fix else None,
                    "wind_n_m_s": _round(wind_est[0]) if wind_est else None,
                    "wind_e_m_s": _round(wind_est[1]) if wind_est else None,
                    "eta_s": self._eta_s(a),
                    "sortie": (
                        [a.segment.plan, a.segment.start, a.segment.end] if a.segment else None
                    ),
                    "north_m": _round(st.position_n_e_m[0]) if st and st.position_n_e_m else None,
                    "east_m": _round(st.position_n_e_m[1]) if st and st.position_n_e_m else None,
                    "alt_m": _round(fix.alt_m) if fix else (_round(st.alt_m) if st else None),
                    "battery_pct": a.battery_pct,
                    "queued_m": round(self._left_m(a), 1),
                    "waypoints_done": st.waypoints_done if st and flying else None,
                    "waypoints_total": st.waypoints_total if st and flying else None,
                    "why": a.why or None,
                    "charging": self._charge_view(a, self._clock()) if a.charge else None,
                }
            )
        wind = self.farm_wind
        now = self._wall()
        start_wall, start_link = self._started or (now, None)
        sim = start_link is not None and self.config.time_scale != 1.0
        return {
            "t_s": round(self._clock(), 2) if self._link is not None else None,
            "time_of_day": time.strftime("%H:%M:%S", time.localtime(now)),
            "updated_at": _local_iso(now),
            "started_at": _local_iso(start_wall) if self._started else None,
            "elapsed_s": round(now - start_wall, 1) if self._started else None,  # wall
            "elapsed_sim_s": (
                round(self._clock() - start_link, 1) if sim and start_link is not None else None
            ),  # the link's clock, when time_scale makes it differ from wall time
            "resolved": done,
            "total": total,
            "protect": self.wind.protect,
            "probe": self.wind.probe,
            "farm_wind_n_m_s": _round(wind[0]) if wind else None,
            "farm_wind_e_m_s": _round(wind[1]) if wind else None,
            "weather": self._weather_view(),
            "round": self.round,
            "aups": aups,
            "ponds": self._pond_view(),
        }

    def _weather_view(self) -> dict[str, Any] | None:
        """The weather station's latest reading and its age (wall s), whether it counts."""
        r = self._weather
        if r is None:
            return None
        return {
            "wind_n_m_s": r.wind_n_m_s,
            "wind_e_m_s": r.wind_e_m_s,
            "gust_m_s": r.gust_m_s,
            "age_s": round(self._wall() - r.time_s, 1),
            "fresh": self._fresh(r),
        }

    def _link_state(self, a: _Aup) -> str:
        """ "lost" (out of service for it), "never" (not heard yet), "up", or "silent" (not
        heard for `_SILENT_S`)."""
        if a.state == AupState.LOST:
            return "lost"
        if a.heard_s is None or self._link is None:
            return "never"
        return "up" if self._clock() - a.heard_s < _SILENT_S else "silent"

    def _eta_s(self, a: _Aup) -> float | None:
        """Seconds of flight at cruise speed until `a` has flown its sortie and its queue
        (transits home and battery swaps not counted); None with nothing to fly."""
        left_m = self._left_m(a)
        seg, st = a.segment, a.status
        if seg is not None and a.state == AupState.FLYING:
            done = st.waypoints_done if st is not None else 0
            if seg.start + done <= seg.end:
                pts = self._plans[seg.plan].waypoints_n_e_m
                left_m += length_m(Segment(seg.plan, seg.start + done, seg.end), pts)
                if st is not None and st.position_n_e_m is not None:  # to the next way-point
                    left_m += math.dist(st.position_n_e_m, pts[seg.start + done])
        elif not a.queue:
            return None
        return round(left_m / a.plan.speed_m_s, 1)

    def _pond_view(self) -> list[dict[str, Any]]:
        if self.ponds is None:
            return []
        flying = [a.segment for a in self._aups.values() if a.segment is not None]
        rows = self.ponds.view(self._resolved, flying, _local_iso)
        if self._distress is not None:
            for row in rows:
                row["call"] = self._call_view(row["name"])
        return rows

    def _call_view(self, pond: str) -> dict[str, Any] | None:
        """`pond`'s distress call for the live map: waiting (and why), sent (to which AUP) or
        answered (by which, in how long; until `merge_s` after its sample); None without one."""
        assert self._distress is not None
        now = self._clock()
        call = self._distress.waiting.get(pond)
        if call is not None:
            sent = self._sent.get(pond)
            return {
                "state": "waiting" if sent is None else "sent",
                "do_mg_l": call.do_mg_l,
                "for_s": round(now - call.called_s, 1),
                "sysid": sent,
                "reason": self._waiting_said.get(pond) if sent is None else None,
            }
        done = self._distress.recent(pond, now)
        if done is None or done.response_s is None:
            return None
        return {
            "state": "answered",
            "do_mg_l": done.do_mg_l,
            "response_s": round(done.response_s, 1),
            "sysid": done.sysid,
        }

    def _write_status(self) -> None:
        doc = self.status()
        path = self.config.state_dir / "status.json"
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".status-")
        with os.fdopen(fd, "w") as f:
            json.dump(doc, f, indent=1, allow_nan=False)
        os.replace(tmp, path)
        if self._on_status is not None:
            self._on_status(doc)
        for listener in self._status_listeners:
            listener(doc)

    async def _status_loop(self) -> None:
        assert self._link is not None
        while True:
            self._write_status()
            await asyncio.sleep(self.config.fleet.status_interval_s / self._link.time_scale)

    def _on_message(self, msg: Any, _now_s: float) -> None:
        kind = msg.get_type()
        aup = self._aups.get(msg.get_srcSystem())
        if aup is None:
            return
        aup.heard_s = self._clock()
        if kind == "GLOBAL_POSITION_INT":
            aup.fix = _fix(msg)
            self._note_air_speed(aup)
            return
        if kind == "HEARTBEAT" and int(msg.autopilot) != M.MAV_AUTOPILOT_INVALID:
            armed = int(msg.base_mode) & M.MAV_MODE_FLAG_SAFETY_ARMED
            if aup.state == AupState.LOST and aup.lost_outcome in _REJOIN_AFTER and not armed:
                self._rejoin(aup)
            return
        if kind != "SYS_STATUS" or int(msg.battery_remaining) < 0:
            return
        before, aup.battery_pct = aup.battery_pct, int(msg.battery_remaining)
        fleet = self.config.fleet
        c = aup.charge
        if c is not None and aup.battery_pct != before:  # a charging AUP's charge changed
            now = self._clock()
            if c.rise is None and c.from_pct is not None and aup.battery_pct > c.from_pct:
                c.rise = (now, aup.battery_pct)
            c.last = (now, aup.battery_pct)
            self._notify()
        if (
            aup.state == AupState.FLYING
            and aup.battery_pct < fleet.battery_reserve_pct
            and aup.control is not None
            and not aup.returning
            and not aup.operator_divert
        ):
            aup.returning = True
            self._log("battery_low", sysid=aup.config.sysid, battery_pct=aup.battery_pct)
            aup.control.divert(aup.plan.land_n_e_m)  # home, to land and charge or swap
        ready = fleet.battery_ready_pct
        charging = aup.state == AupState.CHARGING
        if charging and before is not None and before < ready <= aup.battery_pct:
            self._log("battery_ready", sysid=aup.config.sysid, battery_pct=aup.battery_pct)
            self._notify()

    def _note_air_speed(self, aup: _Aup) -> None:
        """Its air speed (ground velocity less its own wind estimate) while it tracks at cruise
        with a settled estimate: the highest seen is what it can fly through the air (its tilt
        limit), which a head wind's distress call estimate needs (`first_there`)."""
        st, fix = aup.status, aup.fix
        if st is None or fix is None or st.phase != "track" or aup.tracking_since_s is None:
            return
        if self._clock() - aup.tracking_since_s < self.config.wind.converge_s:
            return
        gn, ge = fix.vel_n_e_m_s
        if math.hypot(gn, ge) < 0.8 * aup.plan.speed_m_s:  # slowing for a way-point
            return
        air = math.hypot(gn - st.w_hat_n_e_m_s[0], ge - st.w_hat_n_e_m_s[1])
        if math.isfinite(air):
            aup.air_max_m_s = air if math.isinf(aup.air_max_m_s) else max(aup.air_max_m_s, air)

    def command(self, command: Command, sysid: int | None, by: str) -> dict[int, str]:
        """An operator's command to AUP `sysid` (None: every AUP), from `by` (who or where
        from, for the journal): what it did to each AUP, by sysid. `InputError` for an AUP
        the station does not fly.

        hold: an AUP in the air stops where it is (`FlightControl.hold`), one on the ground
        launches nothing; resume: both go on; return: an AUP in the air flies home and lands,
        then is held; land: it lands where it is, then is held. An AUP on the ground is held by
        return and land (it is not launched to fly home)."""
        if self._journal is None:
            raise OperationError("the station is starting (no journal yet); try again in a moment")
        if sysid is not None and sysid not in self._aups:
            known = ", ".join(str(k) for k in self._aups)
            raise InputError(f"sysid={sysid} is not an AUP of this station; use one of {known}")
        targets = [self._aups[sysid]] if sysid is not None else list(self._aups.values())
        done = {a.config.sysid: self._command(a, command) for a in targets}
        self._log("command", command=command.value, sysid=sysid, by=by, result=done)
        self._notify()
        return done

    def events_since(self, after_id: int, limit: int) -> list[dict[str, Any]]:
        """Journal records of this run numbered above `after_id`, oldest first (the latest
        `gcs.station.journal.RECENT`)."""
        return self._journal.since(after_id, limit) if self._journal is not None else []

    def plan_geojson(self) -> dict[str, Any] | None:
        """The plan's GeoJSON (ponds, paths, way-points); None before `prepare`."""
        if self.plan_dir is None:
            return None
        if self._geojson is None:
            self._geojson = json.loads((self.plan_dir / "plan.geojson").read_text("utf-8"))
        return self._geojson

    def _command(self, a: _Aup, command: Command) -> str:
        control = a.control if a.state == AupState.FLYING else None
        if command is Command.RESUME:
            a.held = False
            if control is not None:
                control.resume()
            return "resumed"
        a.held = True
        if control is None:
            return "held on the ground" if a.state != AupState.LOST else "held (lost now)"
        if command is Command.HOLD:
            control.hold()
            return "holding in the air"
        a.operator_divert = True
        if command is Command.RETURN:
            control.divert(a.plan.land_n_e_m)
            return "returning home to land"
        here = a.plan.to_local(a.fix.lat_deg, a.fix.lon_deg) if a.fix else a.plan.land_n_e_m
        control.divert(here)
        return "landing where it is"

    def _notify(self) -> None:
        """`_changed` from a message listener (which cannot await)."""
        task = asyncio.get_running_loop().create_task(self._changed())
        self._background.add(task)  # keep a reference until it ran
        task.add_done_callback(self._background.discard)

    def _unowned(self) -> list[Segment]:
        """What is left of the round that no AUP has queued or is flying (work that found
        nobody in service: ``unassigned`` in the journal)."""
        taken = {name: set(done) for name, done in self._resolved.items()}
        for a in self._aups.values():
            for seg in [*a.queue, *([a.segment] if a.segment is not None else [])]:
                taken.setdefault(seg.plan, set()).update(seg.indices())
        out: list[Segment] = []
        for name, plan in self._plans.items():
            n = len(plan.waypoints_n_e_m)
            out += remaining(name, n, taken.get(name, set()), lead_in=not self._sampling)
        return out

    def _rejoin(self, aup: _Aup) -> None:
        """`aup`, lost with its link, is heard again and disarmed: back in service. It takes
        back the pieces of its own plan still queued at the others and any work nobody has;
        the others' queued pieces of plans not their own are shared out again, it included."""
        nobodys = self._unowned()  # before pieces are taken out of the queues below
        back: list[Segment] = []
        inherited: dict[int, list[Segment]] = {}
        for sysid, other in self._aups.items():
            if other is aup:
                continue
            back += [seg for seg in other.queue if seg.plan == aup.plan.name]
            inherited[sysid] = [
                seg for seg in other.queue if seg.plan not in (aup.plan.name, other.plan.name)
            ]
            other.queue = [seg for seg in other.queue if seg.plan == other.plan.name]
        aup.queue = sorted(back, key=lambda seg: seg.start) + nobodys
        aup.state, aup.why, aup.lost_outcome = AupState.HOME, "", None
        self._log(
            "rejoined",
            sysid=aup.config.sysid,
            segments=[[seg.plan, seg.start, seg.end] for seg in aup.queue],
        )
        for sysid, work in inherited.items():
            self._reassign(sysid, work)
        self._notify()

    # ---- the run ---------------------------------------------------------------------------

    def link_settings(self) -> LinkSettings:
        """The station's link: signed when the configuration has a key, with the signing
        timestamp kept in ``state_dir`` so it never goes back across restarts."""
        key = self.config.signing_key
        state = self.config.state_dir / "signing-state.json" if key is not None else None
        return LinkSettings(signing_key=key, signing_state=state)

    def open_tlog(self) -> TlogRecorder | None:
        """The session's telemetry log (`gcs.mavlink.tlog`, every MAVLink frame of the station's own
        link): the configuration's ``tlog`` file, appended to, or by default
        ``state_dir/session-<UTC time>.tlog``; None with ``tlog = false``. `InputError` when
        it cannot be written."""
        cfg = self.config
        if cfg.tlog is False:
            return None
        option = f"{cfg.source}: tlog"
        if cfg.tlog is True:
            stamp = dt.datetime.now(dt.timezone.utc).strftime("%Y%m%dT%H%M%SZ")
            return TlogRecorder.open(cfg.state_dir / f"session-{stamp}.tlog", option=option)
        return TlogRecorder.open(cfg.tlog, option=option, append=True)

    async def run(self) -> StationSummary:
        """Prepare, connect, upload, fly until done; see the module docstring."""
        past = self.prepare()
        if self._link is None:
            tlog = self.open_tlog()  # before the link: a bad path flies nothing
            try:
                async with MavlinkLink(
                    self.config.connect, self.link_settings(), time_scale=self.config.time_scale
                ) as link:
                    self._link = link
                    link.core.recorder = tlog
                    return await self._run(past)
            finally:
                if tlog is not None:
                    tlog.close()
        return await self._run(past)

    async def _run(self, past: Replay) -> StationSummary:
        assert self._link is not None
        link, cfg = self._link, self.config
        self._cond = asyncio.Condition()
        self._journal = Journal(cfg.state_dir / "journal.jsonl", link.clock, past.records + 1)
        self._started = (self._wall(), link.clock())
        done, total = self.totals()
        self._log(
            "start",
            plan_sha256=self._digest,
            resumed=past.starts > 0,
            round=past.round,
            resolved=done,
            total=total,
            aups=[a.config.sysid for a in self._aups.values()],
        )
        link.core.add_listener(self._on_message)
        tasks: list[asyncio.Task[None]] = []
        try:
            if past.finished:
                return self._summary(
                    True,
                    "the journal says every round is done already; move "
                    "it away (or give another state_dir) to fly the farm again",
                )
            await self._discover_and_upload(past)
            tasks = [
                asyncio.create_task(self._wind_loop(), name="wind"),
                asyncio.create_task(self._status_loop(), name="status"),
            ]
            self.round = past.round
            if past.round == 0 or past.round_done:
                if past.round_done and past.round_wall is not None:  # a round of an earlier run
                    wall_s = _wall_s(past.round_wall) + cfg.plan.revisit_s / cfg.time_scale
                    left_s = max(0.0, wall_s - time.time()) * cfg.time_scale
                    await self._wait_round(self._clock() + left_s)
                self._new_round()
            while True:
                summary = await self._fly_round()
                if not summary.finished:
                    return summary
                self._log("round_done", round=self.round, resolved=summary.resolved)
                if cfg.fleet.rounds and self.round >= cfg.fleet.rounds:
                    self._log("finished", rounds=self.round, resolved=summary.resolved)
                    return summary
                await self._wait_round(self._round_s + cfg.plan.revisit_s)
                self._new_round()
        except asyncio.CancelledError:
            self._log("cancelled", round=self.round)
            raise
        finally:
            for t in tasks:
                t.cancel()
            for t in tasks:
                with contextlib.suppress(asyncio.CancelledError):
                    await t
            link.core.remove_listener(self._on_message)
            self._write_status()
            self._journal.close()

    def _new_round(self) -> None:
        self.round += 1
        self._resolved = {}
        self._round_s = float(self._log("round", round=self.round)["t_s"])

    async def _wait_round(self, due_s: float) -> None:
        """Wait (on the ground) until `due_s` on the link's clock, the next round's start."""
        left_s = max(0.0, due_s - self._clock())
        self.next_round_wall_s = time.time() + left_s / self.config.time_scale
        self._log("waiting", round=self.round + 1, in_s=round(left_s, 1))
        while (left_s := due_s - self._clock()) > 0:
            if await self._wait_until(lambda: any(a.queue for a in self._aups.values()), left_s):
                await self._fly_calls()  # a distress call's pond, sent meanwhile (woken at once)
        self.next_round_wall_s = None

    async def _fly_calls(self) -> None:
        """Between rounds: the AUPs a distress call was sent to (`_dispatch_calls`) fly its
        pond now, not at the next round; the others stay on the ground."""
        for aup in self._aups.values():
            if aup.state == AupState.DONE:
                aup.state = AupState.WAITING
        await asyncio.gather(*(self._worker(a) for a in self._aups.values()))

    async def _fly_round(self) -> StationSummary:
        """Fly what is left of this round; the summary says whether all of it was flown."""
        for aup in self._aups.values():
            aup.queue = [] if aup.state == AupState.LOST else self._left(aup.plan.name)
            if aup.state not in (AupState.LOST, AupState.CHARGING):
                aup.state, aup.why = AupState.WAITING, ""  # a stranded one is tried again
        for aup in self._aups.values():
            if aup.state == AupState.LOST:
                self._reassign(aup.config.sysid, self._left(aup.plan.name))
        while True:
            await asyncio.gather(*(self._worker(a) for a in self._aups.values()))
            done, total = self.totals()
            if done == total or not await self._await_rejoin():
                return self._finish()

    async def _await_rejoin(self) -> bool:
        """Work is left and no AUP in service: wait up to ``fleet.rejoin_wait_s`` for one lost
        with its link to be back (`_rejoin`); False when none may come back or none did."""
        waiting = [
            a
            for a in self._aups.values()
            if a.state == AupState.LOST and a.lost_outcome in _REJOIN_AFTER
        ]
        if not waiting:
            return False
        wait_s = self.config.fleet.rejoin_wait_s
        self._log("awaiting_rejoin", sysids=[a.config.sysid for a in waiting], for_s=wait_s)
        return await self._wait_until(
            lambda: any(a.state != AupState.LOST for a in waiting), wait_s
        )

    async def _discover_and_upload(self, past: Replay) -> None:
        assert self._link is not None
        link, cfg = self._link, self.config

        async def one(aup: _Aup) -> None:
            sysid = aup.config.sysid
            info = await link.wait_vehicle(sysid, cfg.fleet.discovery_timeout_s)
            if info is not None:
                # Its battery, before the first launch (ArduPilot streams nothing unasked); each
                # flight asks again, with retries.
                link.send(
                    M.MAVLink_command_long_message(
                        sysid, info.compid, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                        float(M.MAVLINK_MSG_ID_SYS_STATUS), 1e6, 0, 0, 0, 0, 0,
                    ),
                    sysid,
                )  # fmt: skip
            if info is None:
                why = f"no heartbeat within {cfg.fleet.discovery_timeout_s:g} s"
            elif sysid in past.uploaded:
                return
            else:
                report = await upload_and_verify(link, self._jobs[sysid])
                if report.ok:
                    self._log("uploaded", sysid=sysid, items=report.items)
                    return
                why = f"mission upload: {report.error}"
            aup.state, aup.why = AupState.LOST, why
            self._log("lost", sysid=sysid, reason=why)

        await asyncio.gather(*(one(a) for a in self._aups.values()))
        for aup in self._aups.values():
            if aup.state == AupState.LOST:
                self._reassign(aup.config.sysid, aup.queue)
                aup.queue = []

    def _finish(self) -> StationSummary:
        done, total = self.totals()
        if done == total:
            return self._summary(
                True, f"round {self.round}: every way-point of the farm resolved ({total})"
            )
        left = [[s.plan, s.start, s.end] for name in self._plans for s in self._left(name)]
        self._log("stopped", round=self.round, resolved=done, total=total, left=left)
        out = "; ".join(f"{a.config.name}: {a.why}" for a in self._aups.values() if a.why)
        return self._summary(
            False,
            (
                f"round {self.round}: {total - done} of {total} way-points left and no AUP to fly "
                f"them{f' ({out})' if out else ''}; fix the AUPs and run the station again: it "
                "goes on from its journal"
            ),
        )

    def _summary(self, finished: bool, message: str) -> StationSummary:
        done, total = self.totals()
        return StationSummary(
            finished,
            done,
            total,
            tuple(
                {
                    "sysid": a.config.sysid,
                    "name": a.config.name,
                    "state": a.state.value,
                    "sorties": a.sorties,
                    "why": a.why or None,
                }
                for a in self._aups.values()
            ),
            message,
            self.round,
        )


def _fix(msg: Any) -> _Fix:
    """A GLOBAL_POSITION_INT as a `_Fix`: heading from ``hdg``, else from the ground velocity
    when it moves (> 0.5 m/s), else unknown."""
    heading: float | None = None
    if int(msg.hdg) != 65535:
        heading = int(msg.hdg) / 100.0
    elif math.hypot(msg.vx, msg.vy) > 50:  # cm/s
        heading = math.degrees(math.atan2(msg.vy, msg.vx)) % 360.0
    return _Fix(
        msg.lat / 1e7,
        msg.lon / 1e7,
        msg.relative_alt / 1000.0,
        heading,
        (msg.vx / 100, msg.vy / 100),
    )


def _local_iso(wall_s: float) -> str:
    """Seconds since the epoch as local ISO 8601 time with its UTC offset, to the second."""
    return dt.datetime.fromtimestamp(wall_s).astimezone().isoformat(timespec="seconds")


def _wall_s(iso: str) -> float:
    """Unix seconds of a journal's ``wall`` time."""
    return dt.datetime.fromisoformat(iso).timestamp()


def _round(x: float | None) -> float | None:
    return None if x is None or not math.isfinite(x) else round(x, 2)


def read_status(config: StationConfig) -> dict[str, Any]:
    """The last status a station wrote for this configuration (``haucs station --status``)."""
    path = config.state_dir / "status.json"
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise OperationError(
            f"no station status at {path}: the station has not run with this configuration; "
            "fix: start it with haucs station CONFIG"
        ) from None
    except (OSError, ValueError) as exc:
        raise OperationError(f"station status {path} cannot be read ({exc})") from None
    if not isinstance(doc, dict):
        raise OperationError(f"station status {path} is not a JSON object")
    return doc
