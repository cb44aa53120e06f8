"""Fly a plan: the offboard tracking loop over `gcs.link.endpoint` (a task per AUP), or AUTO to
compare.

Contract
--------
A plan is read by `gcs.planfile.read.load_fly_plans` into `FlyPlan`s (mission items, and the
way-points in the controller's (north, east) frame).

`fly(link, plan, settings)` flies one AUP and always returns a `FlightResult` (only cancellation
of the calling task propagates, after the vehicle was told to hold and land). In this order:

1. wait for the vehicle's HEARTBEAT; ask for GLOBAL_POSITION_INT at ``position_rate_hz``
   (MAV_CMD_SET_MESSAGE_INTERVAL); optionally (``upload``, always for ``auto``) upload the
   mission with `gcs.flight.upload.upload_and_verify` and refuse to go on unless it verified;
2. offboard controllers (smc, smc-fixed, p): (ArduPilot: GUIDED first) arm, MAV_CMD_NAV_TAKEOFF
   to the plan's altitude (PX4 takes param7 as AMSL), wait until within ``alt_tolerance_m``
   (a vehicle already armed in the air, e.g. holding after a ground station restart, is taken
   over where it is: no take-off);
   stream zero-velocity setpoints for ``prestream_s`` (> 1 s) of *vehicle* time, then switch to
   OFFBOARD (PX4 custom mode 393216; ArduPilot is in GUIDED already);
3. on every GLOBAL_POSITION_INT of that vehicle (vehicle time from ``time_boot_ms``, so the loop
   is the same at any simulator speed-up; of several in one read, the newest) run
   `PathController.step` on the path
   ``[start] + way-points + [landing point]`` and answer at once with one setpoint
   (``setpoints``, per flavour by default: `FLAVOUR_SETPOINTS`): "velocity", one
   SET_POSITION_TARGET_LOCAL_NED (MAV_FRAME_LOCAL_NED, velocity only, ``vz`` holding the plan's
   altitude); "position", one SET_POSITION_TARGET_GLOBAL_INT with the reference point at the
   plan's altitude and the law's command as velocity feed-forward, the law with
   ``position_gains`` and the reference's pace capped by `gcs.flight.lean` from the vehicle's
   ATTITUDE and tilt limit (docs/tracking.md). The setpoint rate is the position rate (20-50 Hz);
4. when the controller reaches a ``sample`` way-point (within its acceptance radius), tracking
   stops for the sample (phase ``sample``), then goes on along the path with the wind estimate
   it had. Hover: on every position, one SET_POSITION_TARGET_GLOBAL_INT
   (MAV_FRAME_GLOBAL_RELATIVE_ALT_INT) at the sample point, so the autopilot's own position
   controller holds it, with the tracking law's feedback on the error to the point as velocity
   feed-forward (see `_Flight._send_hold`) and the altitude setpoint moving at the plan's
   vertical speed: over the point (within ``sample_tolerance_m``), down to ``sample_alt_m``, then
   ``dwell_s`` of vehicle time counted while within ``sample_tolerance_m`` horizontally and
   ``sample_alt_tolerance_m`` vertically of it (cut short after ``sample_timeout_s`` more, and
   recorded so), then back up to the plan's altitude. Land (ArduPilot): over the point as
   above, MAV_CMD_NAV_LAND (LAND lands where it is), ``dwell_s`` on the water (landed state),
   then GUIDED, arm if it disarmed, MAV_CMD_NAV_TAKEOFF; tracking goes on in GUIDED. Each
   sample is recorded (`PondSample`); a sample way-point counts in `FlyStatus.waypoints_done`
   once its sample is finished. A sample way-point the controller misses is not sampled;
5. when the controller has resolved every way-point and reached the landing point:
   MAV_CMD_NAV_LAND there, wait until on the ground, disarm.

``auto`` instead uploads (verified), arms and sends MAV_CMD_MISSION_START: the vehicle flies its
own mission; positions are logged the same way (MISSION_ITEM_REACHED gives the way-points), and
a sampling plan's samples are watched (MISSION_CURRENT from the sample item to the end of its
dwell) and recorded like ours.

Failures, each ends commanding at once and is reported in `FlightResult.outcome`:

- ``operator``: the vehicle left OFFBOARD / GUIDED (or AUTO) while we were commanding, the
  loop was running and the link was up: a pilot took over; we send nothing more.
- a failsafe: the vehicle left OFFBOARD during a link outage (the link declared it lost, or its
  heartbeats paused for more than ``outage_s``) or after our setpoints paused longer than
  ``stall_s`` (the vehicle's COM_OF_LOSS_T, 1.0 s, e.g. this process was paused), told apart
  by `gcs.flight.modechange`. We stop
  commanding and let the vehicle's failsafe act (hold, RTL or land); it is reported with the
  gap and the mode the vehicle chose. With ``resume`` (the default), once the link is back and
  the vehicle is still armed in the air, the loop streams setpoints again for ``prestream_s``,
  switches back to OFFBOARD / GUIDED and goes on along the path from where the controller's
  reference stood (nothing is skipped); a sample interrupted so is taken again from the
  start. It ends the flight as ``link-lost`` (or ``failsafe`` after a stall) when the link
  stays away for ``resume_timeout_s``, the vehicle landed or disarmed meanwhile, or
  ``resume`` is off. During a sample the same rules hold (LAND, which we command to land on
  the water, is not a take-over), and no step of a sample times out while the link is lost.
- ``diverted``: the owner asked (`FlightControl.divert`) to leave the path for a point, e.g. a
  protective way-point on the water in high wind: the vehicle flew there, landed and disarmed.
- ``retasked``: the owner asked (`FlightControl.retask`) for the vehicle to leave its path, e.g.
  for a pond's distress call: at the first tracking step with no sample under way (a coverage
  line finished first) it is left holding a position target in the air, for the next `fly`
  to take over there.
- ``failed``: a command was refused or timed out, or a phase exceeded its deadline.
- ``cancelled``: the task was cancelled (Ctrl-C): setpoints stop, the vehicle is switched to
  hold (AUTO.LOITER / LOITER), then told to land where it is; the cancellation re-raises.

Phases (`FlyStatus.phase`)::

    idle --offboard--> prestream --OFFBOARD / GUIDED--> track <--> sample   (a sample way-point)
                                                        track --end of path--> land --> stopped
    track | sample --failsafe: link lost, stall--> suspended --link back, resume--> prestream
    idle --auto--> auto --end of mission--> land --> stopped
    any --operator, refused command, gone, cancelled--> stopped            (`Outcome` says why)

Every wait has a deadline on the link's clock (sim time against a simulator run with
``--speedup``); nothing sleeps. Setpoint lateness: a setpoint counts as late when it leaves more
than one position period after the message it answers (relative to the smallest such delay seen,
which is the fixed transport latency).
"""

from __future__ import annotations

import asyncio
import logging
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

from pymavlink.dialects.v20 import common as mavlink2

from gcs.core.errors import InputError
from gcs.core.frames import NorthEast
from gcs.flight.control import (
    POSITION_GAINS,
    ReferenceSettings,
    SmcGains,
    Variant,
    WaypointEvent,
    feedback_law,
)
from gcs.flight.lean import LeanGovernor, LeanSettings
from gcs.flight.modechange import Cause, GapWatch
from gcs.flight.sample import PondSample, SampleVisit
from gcs.flight.setpoints import POSITION_ONLY, POSITION_VELOCITY, SetpointStream
from gcs.flight.tracking import Tracker
from gcs.flight.upload import upload_and_verify
from gcs.flight.vehicle import (
    AP_GUIDED,
    AP_LOITER,
    PX4_HOLD,
    PX4_OFFBOARD,
    STILL_M_S,
    VehicleState,
)
from gcs.link.clockcheck import ClockCheck
from gcs.link.endpoint import LinkEvent, MavlinkLink
from gcs.mavlink.commands import CommandRetry, command_params
from gcs.planfile.read import FlyPlan, VehicleJob

log = logging.getLogger(__name__)

__all__ = [
    "CONTROLLERS",
    "FlightControl",
    "FlightResult",
    "FlightSample",
    "FlySettings",
    "FlyStatus",
    "Notice",
    "PondSample",
    "fly",
    "fly_fleet",
]

Vec2 = tuple[float, float]  # (north, east): velocities, wind, the law's vectors
#: Where a flight is: idle -> prestream -> track <-> sample -> land -> stopped (offboard), or
#: idle -> auto -> land -> stopped; suspended while the vehicle's failsafe has it.
Phase = Literal["idle", "prestream", "track", "sample", "suspended", "auto", "land", "stopped"]
#: The phase a recorded position was flown in.
SamplePhase = Literal["track", "sample", "auto", "land"]
#: How a flight ended.
Outcome = Literal[
    "landed", "diverted", "retasked", "operator", "failsafe", "link-lost", "failed", "cancelled"
]
CONTROLLERS: tuple[str, ...] = ("smc", "smc-fixed", "p", "auto")
#: What the offboard loop sends: "velocity" (velocity only, the paper's plant) or "position"
#: (the reference point as a position target with the law's velocity as feed-forward).
SETPOINTS: tuple[str, ...] = ("velocity", "position")
#: Per flavour when not told: ArduCopter tracks a position target itself (verified on its
#: SITL, docs/tracking.md); PX4 keeps velocity setpoints (verified in our simulator only).
FLAVOUR_SETPOINTS = {"ardupilot": "position", "px4": "velocity"}
#: The vehicle's tilt limit: parameter name and its unit in degrees.
_TILT_LIMIT_PARAM = {"ardupilot": ("ANGLE_MAX", 0.01), "px4": ("MPC_TILTMAX_AIR", 1.0)}

M = mavlink2
_CUSTOM = float(M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)
# Landing to sample, LAND takes over this high above the water (below, our position hold):
# LAND holds position less tightly in gusts, for a shorter time from here.
_LAND_FROM_M = 1.0
_ACCEPTED = int(M.MAV_RESULT_ACCEPTED)
_UNSUPPORTED = int(M.MAV_RESULT_UNSUPPORTED)
_FORCE = 21196.0  # COMPONENT_ARM_DISARM param2: force (common.xml)
_REFUSED = (
    int(M.MAV_RESULT_DENIED),
    int(M.MAV_RESULT_FAILED),
    int(M.MAV_RESULT_TEMPORARILY_REJECTED),
)


# ---- settings and results --------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class FlySettings:
    """How to fly (times in vehicle seconds, i.e. the link's clock)."""

    controller: str = "smc"  # smc | smc-fixed | p | auto
    position_rate_hz: float = 25.0  # GLOBAL_POSITION_INT rate = setpoint rate (20-50 Hz)
    upload: bool = False  # offboard: also upload (and verify) the mission first
    discovery_timeout_s: float = 10.0
    command_timeout_s: float = 1.0  # per COMMAND_LONG attempt
    command_attempts: int = 4
    takeoff_timeout_s: float = 60.0
    # A vehicle just booted refuses to arm until its estimator has settled (ArduCopter SITL:
    # about 40 s at speed-up 1): the loop retries until this much vehicle time has passed.
    arm_timeout_s: float = 120.0
    arm_retry_s: float = 2.0
    # More than the vehicle's 1 s (PX4 requires a stream > 1 s before OFFBOARD).
    prestream_s: float = 1.5
    alt_tolerance_m: float = 0.5
    alt_gain_1_s: float = 1.0  # vz = -gain (alt_target - alt), clipped to max_vz_m_s
    max_vz_m_s: float = 1.0
    stall_s: float = 1.0  # a setpoint gap longer than this trips the vehicle (COM_OF_LOSS_T)
    outage_s: float = 2.0  # a heartbeat gap longer than this (1 Hz beats) was a link outage
    resume: bool = True  # after a failsafe, take the vehicle back and go on along the path
    resume_timeout_s: float = 60.0  # how long to wait for the link to come back
    flight_timeout_s: float = 1800.0
    land_timeout_s: float = 120.0
    # Landed: EXTENDED_SYS_STATE says on the ground, or the vehicle sits below ground_alt_m
    # and still for ground_still_s (ArduCopter in ground wind may never report a landing).
    ground_alt_m: float = 0.3
    ground_still_s: float = 3.0
    # A hover sample's dwell counts only while this close to the sample point (horizontally)
    # and to the sample altitude; landing to sample, the approach settles this close first.
    sample_tolerance_m: float = 0.5
    sample_alt_tolerance_m: float = 0.3
    # Slack on each step of a sample beyond its expected time (approach at cruise speed,
    # descent and climb at the plan's vertical speed, the dwell), vehicle seconds.
    sample_timeout_s: float = 60.0
    gains: SmcGains = field(default_factory=SmcGains)  # with velocity setpoints
    position_gains: SmcGains = POSITION_GAINS  # with position setpoints
    reference: ReferenceSettings = field(default_factory=ReferenceSettings)
    setpoints: str | None = None  # velocity | position; None: FLAVOUR_SETPOINTS
    # With position setpoints: slow the reference before the tilt limit (None: never).
    lean: LeanSettings | None = field(default_factory=LeanSettings)
    tilt_limit_deg: float | None = None  # None: read from the vehicle (ANGLE_MAX ...)

    def __post_init__(self) -> None:
        if self.controller not in CONTROLLERS:
            raise InputError(
                f"controller={self.controller!r} must be one of {', '.join(CONTROLLERS)}"
            )
        if self.setpoints is not None and self.setpoints not in SETPOINTS:
            raise InputError(f"setpoints={self.setpoints!r} must be one of {', '.join(SETPOINTS)}")
        if self.tilt_limit_deg is not None and not (
            math.isfinite(self.tilt_limit_deg) and 5.0 <= self.tilt_limit_deg < 90.0
        ):
            raise InputError(
                f"tilt_limit_deg={self.tilt_limit_deg} must be within 5..90 degrees (the "
                "vehicle's ANGLE_MAX / MPC_TILTMAX_AIR)"
            )
        if not (math.isfinite(self.position_rate_hz) and 2.0 <= self.position_rate_hz <= 50.0):
            raise InputError(
                f"position_rate_hz={self.position_rate_hz} must be within 2..50 "
                "(offboard setpoints at >= 2 Hz, the target is 20-50 Hz)"
            )
        if not self.prestream_s > 1.0:
            raise InputError(
                f"prestream_s={self.prestream_s} must be > 1 s (PX4 refuses "
                "OFFBOARD without a longer setpoint stream)"
            )
        if self.command_attempts < 1:
            raise InputError(f"command_attempts={self.command_attempts} must be >= 1")
        for name in (
            "discovery_timeout_s",
            "command_timeout_s",
            "takeoff_timeout_s",
            "arm_timeout_s",
            "arm_retry_s",
            "alt_tolerance_m",
            "alt_gain_1_s",
            "max_vz_m_s",
            "stall_s",
            "outage_s",
            "resume_timeout_s",
            "flight_timeout_s",
            "land_timeout_s",
            "ground_alt_m",
            "ground_still_s",
            "sample_tolerance_m",
            "sample_alt_tolerance_m",
            "sample_timeout_s",
        ):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise InputError(f"{name}={v} must be a number > 0")


@dataclass(frozen=True, slots=True)
class FlightSample:
    """One position the loop saw (vehicle time) and what it did."""

    t_s: float
    north_m: float
    east_m: float
    alt_m: float
    phase: SamplePhase
    cross_track_m: float  # the controller's (NaN in auto and while sampling)
    w_hat_n_m_s: float
    w_hat_e_m_s: float
    cmd_n_m_s: float  # velocity sent (while sampling: the feed-forward of the hold)
    cmd_e_m_s: float


@dataclass(frozen=True, slots=True)
class Notice:
    """Something the vehicle said (STATUSTEXT) or the loop noticed, at vehicle time t_s."""

    t_s: float
    text: str


@dataclass(frozen=True, slots=True)
class FlyStatus:
    """A live status for one AUP (for a status line)."""

    sysid: int
    name: str
    phase: Phase
    t_s: float
    waypoints_done: int  # resolved; a sample way-point once its sample is finished
    waypoints_total: int
    cross_track_m: float
    w_hat_n_e_m_s: Vec2
    position_n_e_m: NorthEast | None = None  # last position in the plan's frame
    alt_m: float = math.nan  # above home
    note: str = ""  # the last notice (what the vehicle said or the loop noticed)


class FlightControl:
    """Requests from the owner of a running `fly` (e.g. the ground station) to the flight."""

    def __init__(self) -> None:
        self.divert_n_e_m: NorthEast | None = None
        self.held = False
        self.retask_requested = False
        self.skipped: set[int] = set()  # sample way-points not to sample (`skip_sample`)
        self._wake: Callable[[], None] | None = None

    def retask(self) -> None:
        """End this flight in the air, at the first tracking step with no sample under way (a
        coverage line is finished first: at its next main way-point); the vehicle is left
        holding a position target there and the flight ends as ``retasked``, for the owner to
        fly another plan from the air (`fly` takes over a vehicle in the air)."""
        self.retask_requested = True
        if self._wake is not None:
            self._wake()

    def skip_sample(self, index: int) -> None:
        """Do not sample at way-point `index` of this flight's plan (another AUP sampled the
        pond meanwhile): the vehicle passes it like a main way-point. A sample under way is
        finished. The offboard loop only; AUTO flies its mission as uploaded."""
        self.skipped.add(index)

    def hold(self) -> None:
        """Stop on the path where the vehicle is, in the air, until `resume` (from the next
        tracking step: a sample under way is finished first); a divert still goes."""
        self.held = True

    def resume(self) -> None:
        """Go on along the path from where the hold stopped it."""
        self.held = False

    def divert(self, point_n_e_m: NorthEast) -> None:
        """Leave the path for ``point_n_e_m`` (plan frame) as soon as the loop is tracking (a
        sample under way is finished first), then land there and disarm; the flight ends as
        ``diverted``."""
        self.divert_n_e_m = point_n_e_m
        if self._wake is not None:
            self._wake()


@dataclass(frozen=True, slots=True)
class FlightResult:
    """How one AUP's flight ended and everything logged on the way (see the module doc)."""

    sysid: int
    name: str
    controller: str
    flavour: str | None
    outcome: Outcome
    message: str
    waypoints_n_e_m: tuple[NorthEast, ...]
    kinds: tuple[str, ...]
    samples: tuple[FlightSample, ...]
    events: tuple[WaypointEvent, ...]  # the plan's way-points (index into waypoints_n_e_m)
    notices: tuple[Notice, ...]
    takeoff_t_s: float | None
    tracking_t_s: float | None
    landed_t_s: float | None
    setpoints_sent: int
    setpoints_late: int
    max_setpoint_gap_s: float
    pond_samples: tuple[PondSample, ...] = ()  # a sampling plan's samples, in flight order

    @property
    def ok(self) -> bool:
        """True when the flight was completed and the vehicle landed."""
        return self.outcome == "landed"


class _Abort(Exception):
    def __init__(self, outcome: Outcome, message: str) -> None:
        super().__init__(message)
        self.outcome = outcome
        self.message = message


class _Suspended(Exception):
    """A failsafe interrupted tracking or a sample (`_Flight.suspended` says which)."""


# ---- one flight ------------------------------------------------------------------------------


@dataclass(slots=True)
class _Flight:
    link: MavlinkLink
    plan: FlyPlan
    settings: FlySettings
    on_status: Callable[[FlyStatus], None] | None
    control: FlightControl | None = None
    vs: VehicleState = field(default_factory=VehicleState)  # what the vehicle says it is
    setpoints: str = "velocity"  # what the loop sends (FlySettings.setpoints, resolved)
    lean: LeanGovernor | None = None  # position setpoints with a known tilt limit
    phase: Phase = "idle"
    lost: bool = False
    lost_clock_s: float = math.inf  # link time the link declared the vehicle lost
    stop: _Abort | None = None
    suspended: _Abort | None = None  # the failsafe that interrupted tracking (to resume)
    visit: SampleVisit | None = None  # the sample under way, or interrupted and to be done again
    pond_samples: list[PondSample] = field(default_factory=list)
    heartbeats_at_suspend: int = 0
    pending_track: tuple[float, Vec2, float] | None = None  # the freshest, not yet answered
    stream: SetpointStream = field(init=False)  # the setpoints, their gaps and lateness
    resumes: int = 0
    tracker: Tracker | None = None  # the path under the controller, from the take-off
    hold_n_e_m: Vec2 | None = None  # where the owner's hold stopped it (`FlightControl.hold`)
    retasked: bool = False  # ended in the air for another plan (`FlightControl.retask`)
    done: bool = False
    prestream_start_s: float | None = None
    samples: list[FlightSample] = field(default_factory=list)
    notices: list[Notice] = field(default_factory=list)
    arm_refusals_noted: bool = False
    auto_events: list[WaypointEvent] = field(default_factory=list)
    acks: dict[int, asyncio.Future[int]] = field(default_factory=dict)
    waiter: asyncio.Future[None] | None = None
    takeoff_t_s: float | None = None
    tracking_t_s: float | None = None
    landed_t_s: float | None = None
    last_status_s: float = -math.inf
    clock_check: ClockCheck = field(default_factory=ClockCheck)  # is --speedup right?

    def __post_init__(self) -> None:
        s = self.settings
        gaps = GapWatch(s.stall_s, s.outage_s)
        self.stream = SetpointStream(self.plan.sysid, 1, s.position_rate_hz, gaps)

    def _wake(self) -> None:
        if self.waiter is not None and not self.waiter.done():
            self.waiter.set_result(None)

    # ---- mode helpers ----

    def in_commanded_mode(self) -> bool:
        """OFFBOARD / GUIDED, or LAND while we land it on the water for a sample."""
        landing = self.visit is not None and self.visit.landing
        return self.vs.in_offboard() or (landing and self.vs.in_land())

    def note(self, text: str) -> None:
        t = self.vs.t_s if self.vs.t_s is not None else math.nan
        self.notices.append(Notice(t, text))
        log.info("%s (sysid %d) t=%.2f s: %s", self.plan.name, self.plan.sysid, t, text)

    # ---- receiving ----

    def on_message(self, msg: Any, now_s: float) -> None:
        kind = msg.get_type()
        if kind == "GLOBAL_POSITION_INT":
            self._on_position(msg, now_s)
        elif kind == "HEARTBEAT":
            if msg.get_srcComponent() != self.vs.compid:
                return
            self.vs.on_heartbeat(msg, self.link.clock())
            self._check_mode()
            self._wake()
        elif kind == "COMMAND_ACK":
            fut = self.acks.get(int(msg.command))
            if fut is not None and not fut.done():
                fut.set_result(int(msg.result))
        elif kind == "EXTENDED_SYS_STATE":
            self.vs.landed_state = int(msg.landed_state)
            self._wake()
        elif kind == "ATTITUDE":
            if self.lean is not None:
                self.lean.observe(int(msg.time_boot_ms) / 1000.0, msg.roll, msg.pitch)
        elif kind == "PARAM_VALUE":
            self.vs.on_param_value(msg)
            self._wake()
        elif kind == "STATUSTEXT":
            text = self.vs.on_statustext(msg)
            if text is not None:
                self.note("vehicle: " + text)
        elif kind == "MISSION_CURRENT":
            self.vs.mission_seq = int(msg.seq)
            if self.phase == "auto":
                self._observe_samples(self.vs.mission_seq)
        elif kind == "MISSION_ITEM_REACHED" and self.phase == "auto":
            seq = int(msg.seq)
            if seq in self.plan.seqs:
                idx = self.plan.seqs.index(seq)
                if not any(e.index == idx for e in self.auto_events):
                    self.auto_events.append(
                        WaypointEvent(idx, self.plan.kinds[idx], self.vs.t_s or 0.0, True)
                    )
                    self._wake()

    def on_link_event(self, event: LinkEvent) -> None:
        if event.sysid != self.plan.sysid:
            return
        if event.kind == "lost":
            self.lost = True
            self.lost_clock_s = self.link.clock()
            if self.phase in ("track", "prestream", "sample"):
                self.note("link lost: setpoints stopped, the vehicle's failsafe acts")
        elif event.kind == "recovered":
            self.lost = False
            self.note("link recovered")
        elif event.kind == "closed":
            self.lost = True
            self.lost_clock_s = self.link.clock()
            if self.stop is None:
                self.stop = _Abort(
                    "link-lost",
                    f"vehicle {self.plan.sysid} closed the link (crashed or rebooted?) during "
                    f"{self.phase}; its failsafe acts if it is still flying",
                )
        self._wake()

    def _check_mode(self) -> None:
        if self.stop is not None:
            return
        if self.phase in ("track", "sample") and not self.in_commanded_mode():
            s = self.settings
            # Positions waiting for an answer (read after a stall of ours, before the law ran).
            last = self.stream.last_own_s
            waiting = self.pending_track is not None and last is not None
            open_gap_s = self.link.raw_clock() - last if waiting and last is not None else 0.0
            cause, how = self.stream.gaps.why_left(
                self.link.clock(), self.vs.heartbeat_gap_s, self.lost, open_gap_s
            )
            if cause is Cause.OPERATOR:
                self._halt(
                    "operator",
                    f"the vehicle switched to {self.vs.mode_name()}: the operator has taken over; "
                    "no longer commanding",
                )
                return
            outcome: Outcome = "failsafe" if cause is Cause.FAILSAFE else "link-lost"
            mode = self.vs.mode_name()
            what = f"the vehicle left offboard for {mode} after {how}: its failsafe acted"
            if not s.resume:
                self._halt(outcome, f"{what}; no longer commanding")
                return
            self.suspended = _Abort(outcome, what)
            self.heartbeats_at_suspend = self.vs.heartbeats
            self.phase = "suspended"
            self.note(f"{what}; not commanding until the link is back, then resuming")
        elif (
            self.phase == "auto"
            and not self.vs.in_mission()
            and not self.done
            and self.vs.alt_m > 1
        ):
            mode = self.vs.mode_name()
            self._halt(
                "operator", f"the vehicle left its mission for {mode}: the operator has taken over"
            )

    def _halt(self, outcome: Outcome, message: str) -> None:
        """Stop commanding for good: the flight ends with `outcome` at its next wait."""
        self.stop = _Abort(outcome, message)
        self.phase = "stopped"
        self.note(message)

    def _on_position(self, msg: Any, now_s: float) -> None:
        if not self.vs.on_position(msg, self.plan.to_local, self.settings.ground_alt_m):
            return  # duplicate or reordered
        t, pos = self.vs.t_s, self.vs.pos_n_e_m
        assert t is not None and pos is not None
        problem = self.clock_check.add(t, self.link.clock(), self.link.time_scale)
        if problem is not None and self.stop is None:  # --speedup is wrong (gcs.link.clockcheck)
            self._halt("failed", problem)
        if self.phase == "prestream" and not self.lost:
            self._send_velocity(t, (0.0, 0.0), now_s)
        elif self.phase == "track" and not self.lost:
            # One step on the freshest position: the positions of one read (a backlog after
            # the ground station was starved of CPU) update the state above, and the law
            # answers the last of them, so a late setpoint is not made later still.
            if self.pending_track is None:
                asyncio.get_running_loop().call_soon(self._track_pending)
            self.pending_track = (t, pos, now_s)
            return
        elif self.phase == "sample" or (self.phase == "auto" and self.visit is not None):
            self._on_sample_position(t, pos)
        elif self.phase in ("auto", "land"):
            self.samples.append(
                FlightSample(
                    t,
                    pos[0],
                    pos[1],
                    self.vs.alt_m,
                    self.phase,
                    math.nan,
                    math.nan,
                    math.nan,
                    math.nan,
                    math.nan,
                )
            )
        self._status()
        self._wake()

    def _track_pending(self) -> None:
        pending, self.pending_track = self.pending_track, None
        if pending is not None and self.phase == "track" and not self.lost:
            self._track(*pending)
        self._status()
        self._wake()

    def _track(self, t: float, pos: Vec2, now_s: float) -> None:
        tr = self.tracker
        assert tr is not None
        if self.control is not None and self.control.divert_n_e_m is not None and not tr.diverted:
            point = self.control.divert_n_e_m
            tr.divert(pos, point)
            self.done = False
            self.note(f"diverted to ({point[0]:.1f}, {point[1]:.1f}) m north/east: landing there")
        if self.control is not None and self.control.held and not tr.diverted:
            self._hold(t, pos)
            return
        if self.hold_n_e_m is not None:
            self.hold_n_e_m = None
            self.note("hold released: on along the path")
        step = tr.step(t, pos)
        cmd, d = step.command_n_e_m_s, step.diagnostics
        if self.setpoints == "position":
            self._send_position(t, d.ref_n_e_m, cmd)
        else:
            self._send_velocity(t, cmd, now_s)
        self.samples.append(
            FlightSample(
                t,
                pos[0],
                pos[1],
                self.vs.alt_m,
                "track",
                d.cross_track_m,
                d.w_hat_n_e_m_s[0],
                d.w_hat_n_e_m_s[1],
                cmd[0],
                cmd[1],
            )
        )
        for e in step.samples:
            if e.reached and self.control is not None and e.index in self.control.skipped:
                self.note(f"sample way-point {e.index + 1} skipped: its pond was sampled meanwhile")
            elif e.reached:
                self._begin_sample(e.index)
            else:
                self.note(f"sample way-point {e.index + 1} missed by the controller: not sampled")
        if (
            self.control is not None
            and self.control.retask_requested
            and self.visit is None
            and not tr.diverted
            and not self.done
            and ("sample" in self.plan.kinds or any(e.kind == "main" for e in d.resolved))
        ):
            self.retasked = self.done = True
            self.note("re-tasked: leaving the path here, in the air, for another plan")
            self._wake()
        if d.done and not self.done:
            self.done = True
            self._wake()

    def _hold(self, t: float, pos: Vec2) -> None:
        """The owner's hold: a position target where the hold began, at the plan's altitude;
        the controller's reference waits where it was."""
        if self.hold_n_e_m is None:
            self.hold_n_e_m = pos
            self.note(f"holding at ({pos[0]:.1f}, {pos[1]:.1f}) m north/east until resumed")
        self._send_stay(t, self.hold_n_e_m)
        w = self.tracker.w_hat_n_e_m_s if self.tracker is not None else (math.nan, math.nan)
        self.samples.append(
            FlightSample(t, pos[0], pos[1], self.vs.alt_m, "track", math.nan, *w, 0.0, 0.0)
        )

    def _send_stay(self, t: float, point: Vec2) -> None:
        """A position target at `point` and the plan's altitude, nothing else: stay there."""
        lat, lon = self.plan.to_geo_deg(NorthEast(*point))
        msg = self.stream.global_target(
            t, POSITION_ONLY, round(lat * 1e7), round(lon * 1e7), self.plan.alt_m, (0.0, 0.0), 0.0
        )
        self._send_setpoint(t, msg)

    def _begin_sample(self, index: int) -> None:
        """Stop tracking for the sample at way-point ``index``, from where the vehicle is."""
        n, e = self.plan.waypoints_n_e_m[index]
        pos = self.vs.pos_n_e_m
        assert pos is not None
        # Over the point (as the controller left it, or resumed mid-sample): keep this height;
        # from farther (resumed elsewhere), approach no lower than the plan's altitude.
        near = math.hypot(pos[0] - n, pos[1] - e) <= self.settings.reference.acceptance_m
        goal_m = self.vs.alt_m if near else max(self.vs.alt_m, self.plan.alt_m)
        self.visit = self._new_visit(index, goal_m)
        self.phase = "sample"

    def _new_visit(self, index: int, goal_alt_m: float, *, observed: bool = False) -> SampleVisit:
        """A visit of sample way-point ``index`` starting now, from the current altitude."""
        point = self.plan.waypoints_n_e_m[index]
        lat, lon = self.plan.to_geo_deg(point)
        t = self.vs.t_s if self.vs.t_s is not None else math.nan
        return SampleVisit(
            index,
            point,
            round(lat * 1e7),
            round(lon * 1e7),
            t,
            self.vs.alt_m,
            goal_alt_m,
            streaming=not observed,
            observed=observed,
        )

    def _observe_samples(self, current_seq: int) -> None:
        """AUTO: the vehicle samples by its mission items (`gcs.planfile.missions`). A sample is
        watched from its item becoming current until the mission is past its dwell (the
        NAV_DELAY after a landing), and recorded like ours: dwell counted in place, errors while
        there."""
        plan, v = self.plan, self.visit
        dwell_items = 1 if plan.sample == "land" else 0
        if v is not None and current_seq > plan.seqs[v.index] + dwell_items:
            self._record(v)
            self.visit = None
        index = plan.seqs.index(current_seq) if current_seq in plan.seqs else None
        if (
            self.visit is None
            and index is not None
            and plan.kinds[index] == "sample"
            and not any(p.index == index for p in self.pond_samples)
        ):
            self.visit = self._new_visit(index, plan.sample_alt_m, observed=True)

    def _on_sample_position(self, t: float, pos: NorthEast) -> None:
        v = self.visit
        assert v is not None
        v.observe(
            t, pos, self.vs.alt_m, self._in_place, self.vs.position_step_s, self.settings.stall_s
        )
        cmd = self._send_hold(t, pos) if v.streaming and not self.lost else (0.0, 0.0)
        w = self.tracker.w_hat_n_e_m_s if self.tracker is not None else (math.nan, math.nan)
        self.samples.append(
            FlightSample(t, pos[0], pos[1], self.vs.alt_m, "sample", math.nan, w[0], w[1], *cmd)
        )

    def _in_place(self, error_m: float) -> bool:
        """Where the sample is taken: on the water (land), or within the sample tolerance of the
        point and its altitude (hover)."""
        if self.plan.sample == "land":
            return self.vs.landed()
        s = self.settings
        return error_m <= s.sample_tolerance_m and (
            abs(self.vs.alt_m - self.plan.sample_alt_m) <= s.sample_alt_tolerance_m
        )

    def _send_velocity(self, t: float, v_n_e: Vec2, now_s: float) -> None:
        s = self.settings
        vz = -s.alt_gain_1_s * (self.plan.alt_m - self.vs.alt_m)
        vz = min(max(vz, -s.max_vz_m_s), s.max_vz_m_s)
        self._send_setpoint(t, self.stream.velocity(t, v_n_e, vz))

    def _send_position(self, t: float, ref_n_e: Vec2, v_n_e: Vec2) -> None:
        """The reference point at the plan's altitude as a position target, the law's command
        as velocity feed-forward (position setpoints, see `FLAVOUR_SETPOINTS`)."""
        lat, lon = self.plan.to_geo_deg(NorthEast(*ref_n_e))
        msg = self.stream.global_target(
            t, POSITION_VELOCITY, round(lat * 1e7), round(lon * 1e7), self.plan.alt_m, v_n_e, 0.0
        )
        self._send_setpoint(t, msg)

    def _send_hold(self, t: float, pos: Vec2) -> Vec2:
        """A position setpoint at the sample point, its altitude one step (at the plan's
        climb_m_s) nearer the goal, with velocity feed-forward; returns the horizontal part.

        Feed-forward: the tracking law's feedback on the error to the point, capped at K2. The
        autopilot's position controller alone (the simulator's: gain 1/s and a low-passed wind
        estimate, like a real one's outer loop) holds only ~0.6 m RMS, 1.5 m at worst, in 5 m/s
        wind with 0.8 m/s gusts; with it 0.27 m RMS, 0.63 m at worst. Its own wind compensation
        stays, so the wind estimate is not added (it would count twice)."""
        v = self.visit
        assert v is not None and self.tracker is not None
        s, plan = self.settings, self.plan
        vz = v.step_altitude(plan.climb_m_s, min(self.vs.position_step_s, s.gains.max_dt_s))
        fb = feedback_law(
            (pos[0] - v.point_n_e_m[0], pos[1] - v.point_n_e_m[1]),
            s.gains,
            self.tracker.controller.variant,
        )
        k = min(1.0, max(s.gains.k2_m_s) / max(math.hypot(*fb), 1e-9))
        ff = (fb[0] * k, fb[1] * k)
        mask = POSITION_VELOCITY
        if self.vs.flavour == "ardupilot":
            # ArduCopter's own position controller holds the point (AUTO: 0.02 m); with this
            # feed-forward on top the hold went into a +-5 m, 8.5 s limit cycle on its SITL.
            ff, vz, mask = (0.0, 0.0), 0.0, POSITION_ONLY
        msg = self.stream.global_target(t, mask, v.lat_e7, v.lon_e7, v.alt_sp_m, ff, vz)
        self._send_setpoint(t, msg)
        return ff

    def _send_setpoint(self, t: float, msg: Any) -> None:
        """Send one setpoint answering the position stamped ``t``, and account it."""
        clock = self.link.clock()
        self.link.send(msg, self.plan.sysid)
        # Gaps on our own clock: our pauses in full (gcs.link.simclock holds the link's back).
        note = self.stream.sent(t, clock, self.link.raw_clock(), self.vs.position_step_s)
        if note is not None:
            self.note(note)

    def _status(self) -> None:
        if self.on_status is None or self.vs.t_s is None or self.vs.t_s - self.last_status_s < 0.2:
            return
        self.last_status_s = self.vs.t_s
        last = self.samples[-1] if self.samples else None
        self.on_status(
            FlyStatus(
                self.plan.sysid,
                self.plan.name,
                self.phase,
                self.vs.t_s,
                len(self.events()) - (1 if self.visit is not None else 0),
                len(self.plan.waypoints_n_e_m),
                last.cross_track_m if last is not None else math.nan,
                (last.w_hat_n_m_s, last.w_hat_e_m_s) if last is not None else (math.nan, math.nan),
                self.vs.pos_n_e_m,
                self.vs.alt_m,
                self.notices[-1].text if self.notices else "",
            )
        )

    def events(self) -> tuple[WaypointEvent, ...]:
        return self.tracker.events() if self.tracker is not None else tuple(self.auto_events)

    # ---- waiting and commands ----

    async def wait(
        self,
        pred: Callable[[], bool],
        timeout_s: float,
        what: str,
        *,
        abortable: bool = True,
        suspendable: bool = False,
    ) -> None:
        """Until ``pred()``, at most ``timeout_s`` of link time. ``suspendable`` (tracking and
        sampling): raise `_Suspended` after a failsafe, give up as ``link-lost`` when the vehicle
        is gone, and do not time out while the link is lost (`_gone` bounds the outage)."""
        deadline = self.link.clock() + timeout_s
        while True:
            if abortable and self.stop is not None:
                raise self.stop
            if suspendable and self.phase == "suspended":
                raise _Suspended
            if suspendable and self._gone():
                raise _Abort(
                    "link-lost",
                    (
                        f"no heartbeat from vehicle {self.plan.sysid} for "
                        f"{self.settings.resume_timeout_s:g} s during {what}: given up (its "
                        "failsafe acts)"
                    ),
                )
            if pred():
                return
            if suspendable and self.lost:
                deadline = max(deadline, self.link.clock() + 1.0)
            remaining = deadline - self.link.clock()
            if remaining <= 0:
                raise _Abort("failed", f"{what}: not within {timeout_s:g} s (vehicle time)")
            # asyncio.wait, not wait_for: Python 3.10/3.11's wait_for can swallow a cancellation
            # that arrives as the awaited future completes (here: hundreds of times a second).
            fut: asyncio.Future[None] = asyncio.get_running_loop().create_future()
            self.waiter = fut
            try:
                await asyncio.wait((fut,), timeout=min(remaining, 1.0) / self.link.time_scale)
            finally:
                self.waiter = None

    async def pause(
        self, duration_s: float, what: str, *, until: Callable[[], bool] | None = None
    ) -> None:
        """Wait `duration_s` of vehicle time (the link's clock), or less once `until` holds."""
        end_s = self.link.clock() + duration_s
        await self.wait(
            lambda: self.link.clock() >= end_s or (until is not None and until()),
            duration_s + 5.0,
            what,
        )

    async def command(
        self,
        command: int,
        params: Sequence[float],
        what: str,
        *,
        accept: tuple[int, ...] = (int(M.MAV_RESULT_ACCEPTED),),
        attempts: int | None = None,
    ) -> int:
        p = command_params(command, params)
        loop = asyncio.get_running_loop()
        s = self.settings
        # Timed on the vehicle's clock (its positions' stamps), so a simulator that falls behind
        # our clock under load still gets its time to answer (gcs.mavlink.commands).
        retry = CommandRetry(s.command_timeout_s, attempts or s.command_attempts, accept)
        tick_s = s.command_timeout_s / 8 / self.link.time_scale
        while retry.poll(self.vs.t_s, self.link.clock()) != "done" and not self.lost:
            fut: asyncio.Future[int] = loop.create_future()
            self.acks[command] = fut
            confirmation = retry.send(self.vs.t_s, self.link.clock())
            self.link.send(
                M.MAVLink_command_long_message(
                    self.plan.sysid, self.vs.compid, command, confirmation, *p
                ),
                self.plan.sysid,
            )
            try:
                while not fut.done() and not self.lost:
                    if retry.poll(self.vs.t_s, self.link.clock()) != "wait":
                        break
                    await asyncio.wait((fut,), timeout=tick_s)
            finally:
                self.acks.pop(command, None)
            if not fut.done():
                fut.cancel()
                continue
            retry.on_ack(fut.result(), self.link.clock())
            # "Not now" (e.g. OFFBOARD before the vehicle saw a fresh setpoint stream): wait a
            # quarter of a command timeout before asking again.
            while retry.poll(self.vs.t_s, self.link.clock()) == "wait":
                await asyncio.sleep(tick_s)
        if retry.accepted():
            assert retry.result is not None
            return retry.result
        result = -1 if retry.result is None else retry.result
        if self.stop is not None:  # e.g. the vehicle closed the link meanwhile
            raise self.stop
        if result == -1:
            silent_s = (
                self.link.clock() - self.vs.last_heartbeat_clock_s
                if self.vs.last_heartbeat_clock_s is not None
                else math.inf
            )
            if self.lost or silent_s > 2 * s.command_timeout_s:
                raise _Abort(
                    "link-lost",
                    f"vehicle {self.plan.sysid} stopped answering during {what} (no "
                    f"COMMAND_ACK, no heartbeat for {silent_s:.1f} s): crashed, rebooted or "
                    "out of radio range?",
                )
        name = (
            M.enums["MAV_RESULT"][result].name
            if result in M.enums["MAV_RESULT"]
            else ("no COMMAND_ACK")
        )
        raise _Abort("failed", f"{what} refused by vehicle {self.plan.sysid}: {name}")

    async def set_mode(
        self, px4: tuple[int, int], ap: int, what: str, *, accept_refusal: bool = False
    ) -> int:
        """DO_SET_MODE; returns the MAV_RESULT (a refusal raises unless `accept_refusal`)."""
        accept = (_ACCEPTED, *_REFUSED) if accept_refusal else (_ACCEPTED,)
        if self.vs.flavour == "ardupilot":
            return await self.command(
                M.MAV_CMD_DO_SET_MODE, (_CUSTOM, float(ap)), what, accept=accept
            )
        return await self.command(
            M.MAV_CMD_DO_SET_MODE, (_CUSTOM, float(px4[0]), float(px4[1])), what, accept=accept
        )

    # ---- the phases ----

    async def run(self) -> None:
        s = self.settings
        info = await self.link.wait_vehicle(self.plan.sysid, s.discovery_timeout_s)
        if info is None:
            raise _Abort(
                "failed",
                (
                    f"no HEARTBEAT from vehicle {self.plan.sysid} on {self.link.url} within "
                    f"{s.discovery_timeout_s:g} s; check --connect, that the vehicle is on, "
                    "and its sysid (--sysid)"
                ),
            )
        self.vs.compid = self.stream.compid = info.compid
        self.vs.flavour = info.flavour or self.plan.flavour or "px4"
        if self.plan.flavour is not None and info.flavour not in (None, self.plan.flavour):
            raise _Abort(
                "failed",
                (
                    f"{self.plan.name} was planned for {self.plan.flavour} but vehicle "
                    f"{self.plan.sysid} is {info.flavour}; re-plan with --flavour {info.flavour}"
                ),
            )
        # An autopilot streams only what is asked for (ArduPilot: nothing but HEARTBEAT on a
        # fresh link). Position and landed state are needed; the others are asked for too.
        streams = (
            (M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 1e6 / s.position_rate_hz, "position", True),
            (M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 2e5, "landed-state", True),
            (M.MAVLINK_MSG_ID_MISSION_CURRENT, 5e5, "mission-progress", False),
            (M.MAVLINK_MSG_ID_SYS_STATUS, 1e6, "battery", False),
            (M.MAVLINK_MSG_ID_ATTITUDE, 1e5, "attitude", False),  # for the lean governor
        )
        for msgid, interval_us, what, needed in streams:
            result = await self.command(
                M.MAV_CMD_SET_MESSAGE_INTERVAL,
                (float(msgid), interval_us),
                f"{what} stream rate",
                accept=(_ACCEPTED,) if needed else (_ACCEPTED, _UNSUPPORTED, *_REFUSED),
            )
            if result != _ACCEPTED:
                self.note(f"{what} stream refused ({result}): going on without it")
        await self.wait(
            lambda: self.vs.pos_n_e_m is not None and self.vs.custom_mode is not None,
            5.0,
            "first position and heartbeat",
        )
        if not self.vs.airborne(
            self.settings.alt_tolerance_m
        ):  # before arming: is --speedup right? (gcs.link.clockcheck)
            await self.wait(
                lambda: self.clock_check.settled or self.lost,
                self.clock_check.wait_s(self.link.time_scale),
                "vehicle clock check",
            )
            if self.lost:  # it went silent on the ground: nothing was armed
                raise _Abort(
                    "link-lost",
                    f"vehicle {self.plan.sysid} went silent before take-off (no heartbeat); "
                    "nothing was armed",
                )
        if s.controller == "auto" or s.upload:
            job = VehicleJob(self.plan.sysid, self.plan.name, self.plan.flavour, self.plan.items)
            report = await upload_and_verify(self.link, job)
            if not report.ok:
                raise _Abort("failed", f"mission upload: {report.error}")
            self.note(f"mission uploaded and verified ({report.items} items)")
        if s.controller == "auto":
            await self._fly_auto()
        else:
            await self._fly_offboard()

    async def _read_tilt_limit_deg(self) -> float | None:
        """The vehicle's tilt limit (ANGLE_MAX / MPC_TILTMAX_AIR), degrees; None, with a note,
        when it does not answer (an unknown name gets no answer at all)."""
        name, unit_deg = _TILT_LIMIT_PARAM.get(self.vs.flavour, _TILT_LIMIT_PARAM["px4"])
        s = self.settings
        for _ in range(s.command_attempts):
            self.link.send(
                M.MAVLink_param_request_read_message(
                    self.plan.sysid, self.vs.compid, name.encode(), -1
                ),
                self.plan.sysid,
            )
            try:
                await self.wait(
                    lambda: name in self.vs.param_values, s.command_timeout_s, f"parameter {name}"
                )
            except _Abort:
                if self.stop is not None:
                    raise
                continue
            value = self.vs.param_values[name] * unit_deg
            if 5.0 <= value < 90.0:
                return value
            self.note(
                f"{name}={self.vs.param_values[name]:g} is no tilt limit: the pace is not "
                "governed by the tilt (set --tilt-limit-deg)"
            )
            return None
        self.note(
            f"{name} not answered: the pace is not governed by the tilt (set --tilt-limit-deg)"
        )
        return None

    def here_deg(self) -> tuple[float, float]:
        """(latitude, longitude) of the last position, degrees (the frame origin before one)."""
        return self.plan.to_geo_deg(self.vs.pos_n_e_m or NorthEast(0.0, 0.0))

    async def _takeoff(self) -> None:
        if self.vs.airborne(self.settings.alt_tolerance_m):
            self.takeoff_t_s = self.vs.t_s
            self.note(
                f"already in the air at {self.vs.alt_m:.1f} m ({self.vs.mode_name()}): taking over"
            )
            return
        if not self.vs.armed:
            await self.arm()
        # Flight time starts here, not while a vehicle that booted a moment ago was not armable.
        self.takeoff_t_s = self.vs.t_s
        await self._climb_out(suspendable=False)

    async def arm(self) -> None:
        """(ArduPilot: GUIDED first) arm, retrying while the vehicle is not armable yet (its
        pre-arm reasons noted as they arrive) for up to ``arm_timeout_s`` of vehicle time."""
        s = self.settings
        start_s = self.link.clock()
        while True:
            try:
                if self.vs.flavour == "ardupilot" and not self.vs.in_offboard():
                    mode = await self.set_mode(
                        (0, 0), AP_GUIDED, "GUIDED mode", accept_refusal=True
                    )
                    if mode == _ACCEPTED:
                        await self.wait(self.vs.in_offboard, 5.0, "vehicle reports GUIDED")
                if self.vs.flavour != "ardupilot" or self.vs.in_offboard():
                    result = await self.command(
                        M.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,), "arm", accept=(_ACCEPTED, *_REFUSED)
                    )
                    if result == _ACCEPTED:
                        await self.wait(lambda: self.vs.armed, 5.0, "armed")
                        return
            except _Abort:
                if self.lost or self.vs.heartbeats == 0:
                    raise
            waited_s = self.link.clock() - start_s
            if waited_s + s.arm_retry_s > s.arm_timeout_s:
                reasons = "; ".join(self.vs.arm_refusals[-4:]) or "no reason given"
                raise _Abort(
                    "failed",
                    f"vehicle {self.plan.sysid} not armable within --arm-timeout-s "
                    f"{s.arm_timeout_s:g} s of vehicle time ({reasons}); fix what it reports "
                    "(GPS, EKF, calibration), or wait longer",
                )
            if not self.arm_refusals_noted:
                self.note(f"not armable yet: waiting up to {s.arm_timeout_s:g} s")
                self.arm_refusals_noted = True
            await self.pause(s.arm_retry_s, "arm retry")

    async def _climb_out(self, *, suspendable: bool) -> None:
        """Arm if disarmed, MAV_CMD_NAV_TAKEOFF to the plan's altitude (ArduPilot: already in
        GUIDED) and wait until there."""
        s = self.settings
        if not self.vs.armed:
            await self.arm()
        # PX4 takes param7 as AMSL: home AMSL + the plan's height above home.
        alt = (
            self.plan.alt_m
            if self.vs.flavour == "ardupilot"
            else self.vs.amsl_m - self.vs.alt_m + self.plan.alt_m
        )
        lat, lon = self.here_deg()
        await self.command(
            M.MAV_CMD_NAV_TAKEOFF, (0.0, 0.0, 0.0, math.nan, lat, lon, alt), "take-off"
        )
        self.note(f"taking off to {self.plan.alt_m:g} m")
        await self.wait(
            lambda: self.vs.alt_m >= self.plan.alt_m - s.alt_tolerance_m,
            s.takeoff_timeout_s,
            "take-off altitude",
            suspendable=suspendable,
        )

    def _build_tracker(self, start: Vec2) -> None:
        s = self.settings
        variant: Variant = (
            "smc"
            if s.controller == "smc"
            else ("smc-fixed" if s.controller == "smc-fixed" else "p")
        )
        gains = s.position_gains if self.setpoints == "position" else s.gains
        self.tracker = Tracker(self.plan, start, gains, s.reference, variant, self.lean)

    async def _engage(self) -> None:
        """Stream zero velocity for > 1 s of vehicle time, then switch to OFFBOARD / GUIDED."""
        s = self.settings
        self.phase = "prestream"
        start = self.vs.t_s
        assert start is not None
        await self.wait(
            lambda: self.vs.t_s is not None and self.vs.t_s - start >= s.prestream_s,
            s.prestream_s + 5.0,
            "setpoint pre-stream",
        )
        if not self.vs.in_offboard():  # ArduPilot is in GUIDED from the take-off
            await self.set_mode(PX4_OFFBOARD, AP_GUIDED, "OFFBOARD mode")
        await self.wait(self.vs.in_offboard, 5.0, "vehicle reports OFFBOARD")
        if self.tracking_t_s is None:
            self.tracking_t_s = self.vs.t_s
        self.phase = "track"

    def _diverted(self) -> bool:
        return self.tracker is not None and self.tracker.diverted

    def _gone(self) -> bool:
        """Lost for longer than ``resume_timeout_s`` without a heartbeat showing why."""
        return self.lost and self.link.clock() - self.lost_clock_s > self.settings.resume_timeout_s

    async def _await_resume(self) -> None:
        """After a failsafe: wait for the link and a fresh heartbeat; the vehicle must still be
        armed in the air. Raises the failsafe's `_Abort` when it cannot go on."""
        s = self.settings
        why = self.suspended
        assert why is not None
        try:
            await self.wait(
                lambda: not self.lost and self.vs.heartbeats > self.heartbeats_at_suspend,
                s.resume_timeout_s,
                "link back",
            )
        except _Abort as exc:
            if exc.outcome != "failed":
                raise
            raise _Abort(
                why.outcome, f"{why.message}; the link stayed away for {s.resume_timeout_s:g} s"
            ) from None
        if not self.vs.airborne(self.settings.alt_tolerance_m):
            raise _Abort(
                why.outcome,
                f"{why.message}; it is on the ground ({self.vs.mode_name()}): not resuming",
            )
        self.suspended = None
        self.resumes += 1
        self.note(f"link back, vehicle in {self.vs.mode_name()} at {self.vs.alt_m:.1f} m: resuming")

    async def _fly_offboard(self) -> None:
        s = self.settings
        self.setpoints = s.setpoints or FLAVOUR_SETPOINTS.get(self.vs.flavour, "velocity")
        how = f"{self.setpoints} setpoints"
        if self.setpoints == "position" and s.lean is not None:
            limit = s.tilt_limit_deg
            if limit is None:
                limit = await self._read_tilt_limit_deg()
            if limit is not None:
                self.lean = LeanGovernor(limit, self.plan.speed_m_s, s.lean)
                how += f", pace kept {s.lean.margin_deg:g} deg below the {limit:.3g} deg tilt limit"
        await self._takeoff()
        assert self.vs.pos_n_e_m is not None
        self._build_tracker(self.vs.pos_n_e_m)
        if self.control is not None and self.control.retask_requested:  # before any tracking
            self.retasked = True
            self.note("re-tasked on the climb-out: leaving for another plan")
        self.note(f"tracking with {s.controller} ({how})")
        while not self.retasked:
            await self._engage()
            try:
                await self._follow()
                break
            except _Suspended:
                await self._await_resume()
        assert self.vs.pos_n_e_m is not None
        if self.retasked:  # left holding where it is, for the next plan to take over
            self.phase = "stopped"
            self._send_stay(self.vs.t_s or 0.0, self.vs.pos_n_e_m)
            return
        self.phase = "land"
        self.note("diverted point reached: landing" if self._diverted() else "path done: landing")
        await self.command(
            M.MAV_CMD_NAV_LAND, (0.0, 0.0, 0.0, math.nan, *self.here_deg(), 0.0), "land"
        )
        await self._wait_landed()

    async def _follow(self) -> None:
        """Track the path up to the landing point, stopping at every sample way-point reached
        for its sample; `_Suspended` after a failsafe."""
        while True:
            await self.wait(
                lambda: self.done or self.visit is not None,
                self.settings.flight_timeout_s,
                "path tracking",
                suspendable=True,
            )
            if self.visit is None:
                return
            await self._sample()

    async def _sample(self) -> None:
        """Take the sample of ``visit``, record it, and go back to tracking. After a failsafe
        (`_Suspended`) the visit stays, to be taken again from the start on resuming."""
        s, plan = self.settings, self.plan
        if self.phase != "sample":  # resumed after a failsafe: this sample starts over
            assert self.visit is not None
            self._begin_sample(self.visit.index)
        v = self.visit
        assert v is not None
        self.note(f"sampling at way-point {v.index + 1} ({plan.sample})")
        # Settled, not just passing: ArduCopter overshot a 5 m/s approach by 3 m, and a descent
        # (or LAND, which lands at its stopping point) begun at speed ended 4.5 m off the point.
        await self.wait(
            lambda: self._settled(v),
            self._off_point_m(v) / plan.speed_m_s + s.sample_timeout_s,
            "approach of the sample point",
            suspendable=True,
        )
        if plan.sample == "land":
            await self._land_sample(v)
        else:
            await self._hover_sample(v)
        self._record(v)
        self.visit = None
        self.phase = "track"

    def _settled(self, v: SampleVisit) -> bool:
        """Within the sample tolerance of the point and (nearly) at rest over it."""
        return self._off_point_m(v) <= self.settings.sample_tolerance_m and (
            self.vs.ground_speed_m_s <= STILL_M_S
        )

    def _off_point_m(self, v: SampleVisit) -> float:
        p = self.vs.pos_n_e_m
        assert p is not None
        return math.hypot(p[0] - v.point_n_e_m[0], p[1] - v.point_n_e_m[1])

    async def _to_altitude(self, v: SampleVisit, alt_m: float, what: str) -> None:
        """Move the sample's altitude setpoint to ``alt_m`` and wait until within
        ``sample_alt_tolerance_m`` of it."""
        s = self.settings
        v.goal_alt_m = alt_m
        await self.wait(
            lambda: abs(self.vs.alt_m - alt_m) <= s.sample_alt_tolerance_m,
            abs(self.vs.alt_m - alt_m) / self.plan.climb_m_s + s.sample_timeout_s,
            what,
            suspendable=True,
        )

    async def _hover_sample(self, v: SampleVisit) -> None:
        await self._to_altitude(v, self.plan.sample_alt_m, "descent to the sample altitude")
        await self._dwell(v)
        await self._to_altitude(v, self.plan.alt_m, "climb after the sample")

    async def _land_sample(self, v: SampleVisit) -> None:
        """ArduPilot: down to _LAND_FROM_M under our hold, LAND, the dwell on the water, GUIDED
        and take-off."""
        s = self.settings
        await self._to_altitude(v, _LAND_FROM_M, "descent before landing")
        await self.wait(
            lambda: self._settled(v),
            s.sample_timeout_s,
            "settling before landing",
            suspendable=True,
        )
        v.landing = True
        v.streaming = False
        self.stream.pause()  # on purpose: not a stall
        await self.command(
            M.MAV_CMD_NAV_LAND,
            (0.0, 0.0, 0.0, math.nan, v.lat_e7 / 1e7, v.lon_e7 / 1e7, 0.0),
            "land to sample",
        )
        await self.wait(
            lambda: self.vs.landed(),
            s.land_timeout_s,
            "landing on the water",
            suspendable=True,
        )
        await self._dwell(v)
        await self.set_mode(PX4_OFFBOARD, AP_GUIDED, "GUIDED mode")
        v.landing = False  # acknowledged: from here on LAND would be someone else's
        await self._climb_out(suspendable=True)

    async def _dwell(self, v: SampleVisit) -> None:
        """Until ``dwell_s`` was counted in place (`_in_place`), or ``sample_timeout_s`` more
        passed; it ends only with the link up (the next step needs it)."""
        s, dwell_s = self.settings, self.plan.dwell_s
        start = self.vs.t_s
        assert start is not None
        v.dwell_start_t_s, v.dwelling = start, True
        limit_s = dwell_s + s.sample_timeout_s
        await self.wait(
            lambda: (
                (v.held_s >= dwell_s or (self.vs.t_s or start) - start >= limit_s) and not self.lost
            ),
            limit_s + s.sample_timeout_s,
            "sample dwell",
            suspendable=True,
        )
        v.dwelling = False
        if v.held_s < dwell_s:
            self.note(
                f"sample at way-point {v.index + 1}: only {v.held_s:.1f} s of {dwell_s:g} s in "
                f"place within {limit_s:g} s; going on"
            )

    def _record(self, v: SampleVisit) -> None:
        assert self.vs.t_s is not None
        done = v.record(self.vs.t_s, self.plan.dwell_s, self.plan.sample_alt_m)
        self.pond_samples.append(done)
        self.note(
            f"sample at way-point {v.index + 1} done: {done.held_s:.1f} s at {done.alt_m:.2f} m, "
            f"{done.rms_error_m:.2f} m RMS ({done.max_error_m:.2f} m max) from the point"
        )

    async def _wait_landed(self) -> None:
        """Until on the ground, then disarmed: by itself, or by us when it does not."""
        s = self.settings
        await self.wait(lambda: self.vs.on_ground(s.ground_still_s), s.land_timeout_s, "landing")
        self.landed_t_s = self.vs.t_s
        # The vehicle's own auto-disarm gets a moment (ArduCopter: about 1-2 s after touch-down).
        await self.pause(s.ground_still_s, "auto-disarm", until=lambda: not self.vs.armed)
        if self.vs.armed:
            # ArduCopter refuses a plain disarm while it believes it flies; it sits on the
            # ground by the rule above, so the spec's force value (21196) is safe here.
            result = await self.command(
                M.MAV_CMD_COMPONENT_ARM_DISARM, (0.0,), "disarm", accept=(_ACCEPTED, *_REFUSED)
            )
            how = "disarmed by us"
            if result != _ACCEPTED:
                await self.command(M.MAV_CMD_COMPONENT_ARM_DISARM, (0.0, _FORCE), "force disarm")
                how = "it refused a disarm (not sure it had landed): force-disarmed by us"
            await self.wait(lambda: not self.vs.armed, 10.0, "disarmed")
            self.note(f"landed; the vehicle did not disarm by itself: {how}")
        else:
            self.note("landed and disarmed (by the vehicle itself)")

    async def _fly_auto(self) -> None:
        s = self.settings
        self.phase = "auto"
        await self.arm()
        self.takeoff_t_s = self.vs.t_s
        await self.command(M.MAV_CMD_MISSION_START, (0.0, 0.0), "mission start")
        self.tracking_t_s = self.vs.t_s
        self.note("flying the mission in AUTO")
        n = len(self.plan.waypoints_n_e_m)
        final_s = self.plan.items[-1].seq if self.plan.items else 0

        def on_final_leg() -> bool:
            # Way-points reached is not enough: a vehicle standing on the water for a sample
            # has reached them too. The mission must be at its last item (the landing).
            return self.vs.mission_seq is None or self.vs.mission_seq >= final_s

        await self.wait(
            lambda: (
                (len(self.auto_events) >= n and self.visit is None and on_final_leg())
                or (self.vs.alt_m < 0.2 and not self.vs.armed)
            ),
            s.flight_timeout_s,
            "AUTO mission",
        )
        if (
            not self.vs.armed
            and self.vs.mission_seq is not None
            and self.vs.mission_seq < final_s
            and (len(self.auto_events) < n or self.visit is not None)
        ):
            raise _Abort(
                "failed",
                f"vehicle {self.plan.sysid} disarmed on the ground at mission item "
                f"{self.vs.mission_seq} of {final_s} (a mission landing disarms ArduCopter unless "
                "MIS_OPTIONS has ContinueAfterLand and a NAV_TAKEOFF follows)",
            )
        if self.visit is not None:  # it landed for good during a sample
            self._record(self.visit)
            self.visit = None
        self.done = True
        self.phase = "land"
        await self._wait_landed()

    async def hold_and_land(self) -> None:
        """Ctrl-C: stop setpoints, hold, then land where it is (bounded, best effort)."""
        self.phase = "stopped"
        if not self.vs.armed or self.vs.alt_m < 0.2:
            return
        self.note("cancelled: holding, then landing")
        for cmd in (
            (
                M.MAV_CMD_DO_SET_MODE,
                (_CUSTOM, float(AP_LOITER))
                if self.vs.flavour == "ardupilot"
                else (_CUSTOM, float(PX4_HOLD[0]), float(PX4_HOLD[1])),
            ),
            (M.MAV_CMD_NAV_LAND, (0.0, 0.0, 0.0, math.nan, *self.here_deg(), 0.0)),
        ):
            try:
                await self.command(cmd[0], cmd[1], "hold/land", attempts=2)
            except _Abort as exc:
                log.warning("%s: %s", self.plan.name, exc.message)

    def result(self, outcome: Outcome, message: str) -> FlightResult:
        return FlightResult(
            self.plan.sysid,
            self.plan.name,
            self.settings.controller,
            self.vs.flavour,
            outcome,
            message,
            self.plan.waypoints_n_e_m,
            self.plan.kinds,
            tuple(self.samples),
            self.events(),
            tuple(self.notices),
            self.takeoff_t_s,
            self.tracking_t_s,
            self.landed_t_s,
            self.stream.count,
            self.stream.late,
            self.stream.max_gap_s,
            tuple(self.pond_samples),
        )


async def fly(
    link: MavlinkLink,
    plan: FlyPlan,
    settings: FlySettings | None = None,
    *,
    on_status: Callable[[FlyStatus], None] | None = None,
    control: FlightControl | None = None,
) -> FlightResult:
    """Fly one AUP's plan on `link` (see the module docstring); always returns a result.
    `control` lets the caller divert the flight while it runs."""
    s = settings if settings is not None else FlySettings()
    flight = _Flight(link, plan, s, on_status, control)
    if control is not None:
        control._wake = flight._wake
    link.core.add_listener(flight.on_message, plan.sysid)
    link.core.add_event_listener(flight.on_link_event)
    try:
        await flight.run()
        if flight._diverted():
            return flight.result("diverted", f"{plan.name}: diverted, landed and disarmed there")
        if flight.retasked:
            done = len(flight.events())
            return flight.result(
                "retasked", f"{plan.name}: re-tasked in the air after {done} way-points"
            )
        return flight.result("landed", f"{plan.name}: flight done, landed and disarmed")
    except _Abort as exc:
        flight.phase = "stopped"
        log.warning("%s (sysid %d): %s", plan.name, plan.sysid, exc.message)
        return flight.result(exc.outcome, exc.message)
    except asyncio.CancelledError:
        await asyncio.shield(flight.hold_and_land())
        raise
    finally:
        link.core.remove_event_listener(flight.on_link_event)
        link.core.remove_listener(flight.on_message, plan.sysid)


async def fly_fleet(
    link: MavlinkLink,
    plans: Sequence[FlyPlan],
    settings: FlySettings | Sequence[FlySettings] | None = None,
    *,
    on_status: Callable[[FlyStatus], None] | None = None,
    controls: Sequence[FlightControl] | None = None,
) -> tuple[FlightResult, ...]:
    """Fly every plan at once on one link (one task each); results in the plans' order.
    `controls`: one `FlightControl` per plan, for the caller to hold or divert each."""
    if settings is None or isinstance(settings, FlySettings):
        per: Sequence[FlySettings] = [settings or FlySettings()] * len(plans)
    else:
        per = settings
        if len(per) != len(plans):
            raise InputError(f"{len(per)} settings for {len(plans)} plans; give one each")
    ctl: Sequence[FlightControl | None] = controls if controls is not None else [None] * len(plans)
    if len(ctl) != len(plans):
        raise InputError(f"{len(ctl)} flight controls for {len(plans)} plans; give one each")
    return tuple(
        await asyncio.gather(
            *(
                fly(link, p, s, on_status=on_status, control=c)
                for p, s, c in zip(plans, per, ctl, strict=True)
            )
        )
    )
