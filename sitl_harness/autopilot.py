"""One simulated vehicle's MAVLink behaviour (PX4 or ArduCopter flavour), sans-I/O.

Contract. The object is fed decoded pymavlink messages with ``handle(msg, now_s)`` and advanced
with ``step(now_s, dt_s)``; everything it says goes out through the ``send`` callable as pymavlink
message objects (the transport packs them with our sysid and compid 1). All timers run on the
``now_s`` it is given (sim time). It never raises out of ``handle``: a message it cannot make
sense of is counted in ``counters`` and dropped.

- Identity: HEARTBEAT every 1 s with MAV_MODE_FLAG_CUSTOM_MODE_ENABLED and the flavour's custom
  mode (PX4 ``(main << 16) | (sub << 24)``; ArduCopter mode numbers); AUTOPILOT_VERSION on
  REQUEST_MESSAGE or MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES.
- Telemetry streams at default rates, changed by MAV_CMD_SET_MESSAGE_INTERVAL (or the
  SET_MESSAGE_INTERVAL-style command in COMMAND_INT); any stream can be requested once with
  MAV_CMD_REQUEST_MESSAGE.
- Every COMMAND_LONG / COMMAND_INT addressed to us gets exactly one COMMAND_ACK; unknown
  commands get MAV_RESULT_UNSUPPORTED. Unused params arrive as NaN and are treated as "default".
- Missions: the mission protocol is the MissionStore's; this object flies ``store.items()`` in
  AUTO (MISSION_CURRENT, MISSION_ITEM_REACHED, acceptance radius, DO_CHANGE_SPEED, take-off,
  way-points, loiter, land / RTL). In the ArduPilot flavour seq 0 is home and is skipped.
- Offboard (PX4): SET_POSITION_TARGET_LOCAL_NED (frame 1) / _GLOBAL_INT setpoints are always
  received; switching to OFFBOARD is refused (TEMPORARILY_REJECTED) unless the stream has run for
  more than ``offboard_min_stream_s`` (1 s) with no gap over ``offboard_loss_timeout_s``; in
  OFFBOARD a gap over 1.0 s (PX4 COM_OF_LOSS_T) switches to AUTO.LOITER (hold).
  ArduCopter GUIDED takes setpoints only while in GUIDED; one older than 3 s stops the vehicle.
- Offboard velocities are the ``v`` of the paper's eq. 1 (``p_dot = v + W``): wind is not
  compensated. The autopilot's own modes (hold, take-off, mission, RTL, land) compensate a
  low-passed wind estimate, like a real position controller.
- GCS loss: once a GCS heartbeat (MAV_TYPE_GCS) has been seen, silence longer than
  ``gcs_loss_timeout_s`` triggers ``gcs_loss_action`` (rtl / hold / none) while flying.
- Scripted drift events push the vehicle when their mission item becomes current (in AUTO), or
  when the vehicle first passes within the acceptance radius of that item (other modes).
- Messages addressed to another system are ignored (counted).
"""

from __future__ import annotations

import enum
import logging
import math
import random
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar, Protocol

from pymavlink.dialects.v20 import common as mavlink2

from sitl_harness.physics import DriftEvent, Kinematics, LocalTangentPlane
from sitl_harness.wpnav import LegFollower, corner_speed_m_s

_G_M_S2 = 9.80665

__all__ = [
    "AP_MODES",
    "PX4_MODES",
    "Autopilot",
    "AutopilotSettings",
    "MissionStoreLike",
    "Mode",
    "px4_custom_mode",
]

_log = logging.getLogger(__name__)

M = mavlink2
_NAN = float("nan")
#: Lock-step: how far a vehicle may run past the newest of its TIMESYNC requests that the
#: ground station has answered (it has read everything sent before it), seconds.
_TIMESYNC_LEAD_S = 0.5
#: Lock-step: a vehicle that has heard no ground station yet waits here (after heartbeats at 0
#: and 1 s, for it to find the vehicle), seconds.
_FIRST_GCS_HOLD_S = 1.5


class Mode(enum.Enum):
    """Flight modes the simulator implements (mapped per flavour to custom modes)."""

    MANUAL = "manual"  # ArduCopter STABILIZE: no position hold, drifts with the wind
    POSCTL = "posctl"  # position hold with no input
    HOLD = "hold"  # PX4 AUTO.LOITER / ArduCopter LOITER
    TAKEOFF = "takeoff"
    MISSION = "mission"
    RTL = "rtl"
    LAND = "land"
    OFFBOARD = "offboard"  # PX4 OFFBOARD / ArduCopter GUIDED


def px4_custom_mode(main: int, sub: int = 0) -> int:
    """PX4 custom_mode field: (main << 16) | (sub << 24)."""
    return (main << 16) | (sub << 24)


# PX4 main/sub modes (px4_custom_mode.h): MANUAL 1, POSCTL 3, AUTO 4 (TAKEOFF 2, LOITER 3,
# MISSION 4, RTL 5, LAND 6), OFFBOARD 6.
PX4_MODES: dict[Mode, tuple[int, int]] = {
    Mode.MANUAL: (1, 0),
    Mode.POSCTL: (3, 0),
    Mode.TAKEOFF: (4, 2),
    Mode.HOLD: (4, 3),
    Mode.MISSION: (4, 4),
    Mode.RTL: (4, 5),
    Mode.LAND: (4, 6),
    Mode.OFFBOARD: (6, 0),
}
# ArduCopter mode numbers (docs/architecture.md: GUIDED 4, AUTO 3, LAND 9, RTL 6, LOITER 5).
AP_MODES: dict[Mode, int] = {
    Mode.MANUAL: 0,  # STABILIZE
    Mode.MISSION: 3,  # AUTO
    Mode.OFFBOARD: 4,  # GUIDED
    Mode.HOLD: 5,  # LOITER
    Mode.RTL: 6,
    Mode.LAND: 9,
    Mode.POSCTL: 16,  # POSHOLD
}
_AP_MODE_BY_NUMBER = {v: k for k, v in AP_MODES.items()}
_PX4_MODE_BY_PAIR = {v: k for k, v in PX4_MODES.items()}

# Default stream intervals (s); None = off until asked. Roughly PX4's rates on a GCS link.
_DEFAULT_STREAMS_S: dict[int, float | None] = {
    M.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    M.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 0.2,
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 0.2,
    M.MAVLINK_MSG_ID_ATTITUDE: 0.2,
    M.MAVLINK_MSG_ID_GPS_RAW_INT: 1.0,
    M.MAVLINK_MSG_ID_BATTERY_STATUS: 1.0,
    M.MAVLINK_MSG_ID_MISSION_CURRENT: 1.0,
    M.MAVLINK_MSG_ID_HOME_POSITION: 5.0,
    M.MAVLINK_MSG_ID_VFR_HUD: 0.5,
    M.MAVLINK_MSG_ID_AUTOPILOT_VERSION: None,
    M.MAVLINK_MSG_ID_SYSTEM_TIME: None,
}

_CAPABILITIES = (
    M.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
    | M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | M.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
    | M.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY
)

# SET_POSITION_TARGET_* type_mask bits (POSITION_TARGET_TYPEMASK).
_IGNORE_POS = 0x7
_IGNORE_VEL = 0x38
_GLOBAL_AMSL_FRAMES = (M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_INT)
_GLOBAL_FRAMES = (
    M.MAV_FRAME_GLOBAL,
    M.MAV_FRAME_GLOBAL_INT,
    M.MAV_FRAME_GLOBAL_RELATIVE_ALT,
    M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    M.MAV_FRAME_GLOBAL_TERRAIN_ALT,
    M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
)
_MAX_ALT_M = 5000.0  # sanity ceiling for targets from missions and commands
_FORCE_DISARM_MAGIC = 21196  # MAV_CMD_COMPONENT_ARM_DISARM param2: force


_CmdResult = tuple[int, "Callable[[], None] | None"]

#: What each flavour does unless told otherwise, measured on the real autopilot where it could be
#: (README, "What the simulator models"): ArduCopter 4.7 SITL stores at most 650 mission items
#: and becomes armable about 40 s after boot; its SITL's notes say an upload right after boot
#: can get NO_SPACE "for a few seconds" (not reproduced by us: 2 s is our guess).
FLAVOUR_DEFAULTS: dict[str, dict[str, float]] = {
    "px4": {"mission_capacity_items": 1000, "ekf_settle_s": 0.0, "mission_ready_s": 0.0},
    "ardupilot": {"mission_capacity_items": 650, "ekf_settle_s": 40.0, "mission_ready_s": 2.0},
}
# A NaN in these COMMAND_LONG params (0-based) aborted ArduCopter SITL with a floating-point
# exception in at least one of three runs (it converts them to integers; README, "What the
# simulator models"). Not in the list, such as NAV_LAND's, survived every run.
_AP_INTEGER_PARAMS: dict[int, tuple[int, ...]] = {
    M.MAV_CMD_SET_MESSAGE_INTERVAL: (0, 1, 2),
    M.MAV_CMD_GET_MESSAGE_INTERVAL: (0,),
    M.MAV_CMD_REQUEST_MESSAGE: (0,),
    M.MAV_CMD_COMPONENT_ARM_DISARM: (0,),
    M.MAV_CMD_DO_SET_MODE: (0, 1),
    M.MAV_CMD_NAV_TAKEOFF: (2,),
    M.MAV_CMD_MISSION_START: (0, 1),
}

# Mission NAV commands the executor flies; anything else is skipped.
_FLOWN_NAV = (
    M.MAV_CMD_NAV_WAYPOINT,
    M.MAV_CMD_NAV_LOITER_UNLIM,
    M.MAV_CMD_NAV_LOITER_TIME,
    M.MAV_CMD_NAV_RETURN_TO_LAUNCH,
    M.MAV_CMD_NAV_LAND,
    M.MAV_CMD_NAV_TAKEOFF,
    M.MAV_CMD_NAV_SPLINE_WAYPOINT,
)


class MissionStoreLike(Protocol):
    """What the autopilot needs from sitl_harness.mission_store.MissionStore."""

    def handle(self, msg: Any, now_s: float) -> bool: ...
    def tick(self, now_s: float) -> None: ...
    def items(self, mission_type: int = 0) -> tuple[Any, ...]: ...
    def mission_id(self, mission_type: int = 0) -> int: ...
    @property
    def busy(self) -> bool: ...


StoreFactory = Callable[
    [
        Callable[[Any], None],
        Callable[[], tuple[int, int, float]],
        Callable[[int], bool],
        Callable[[int], None],
    ],
    MissionStoreLike,
]


@dataclass(frozen=True, slots=True)
class AutopilotSettings:
    """Behaviour knobs of one simulated autopilot (times in sim seconds)."""

    flavour: str = "px4"  # "px4" | "ardupilot"
    sysid: int = 1
    compid: int = 1
    gcs_loss_action: str = "rtl"  # "rtl" | "hold" | "none"
    gcs_loss_timeout_s: float = 5.0  # ArduPilot FS_GCS_TIMEOUT default
    offboard_loss_timeout_s: float = 1.0  # PX4 COM_OF_LOSS_T
    offboard_min_stream_s: float = 1.0  # stream must run longer than this before OFFBOARD
    guided_timeout_s: float = 3.0  # ArduPilot GUIDED velocity setpoint timeout
    acceptance_radius_m: float = 2.0  # when a way-point gives none (param2 <= 0)
    cruise_speed_m_s: float = 5.0
    takeoff_alt_m: float = 10.0  # PX4 MIS_TAKEOFF_ALT-like default
    rtl_alt_m: float = 15.0
    auto_disarm_after_land_s: float = 2.0  # PX4 COM_DISARM_LAND
    position_gain_1_s: float = 1.0  # P gain of the built-in position controller
    wind_estimate_tau_s: float = 2.0  # low-pass of the autopilot's wind estimate
    stream_overrides_s: tuple[tuple[int, float | None], ...] = ()
    drift_events: tuple[DriftEvent, ...] = ()
    mission_capacity_items: int = 1000  # per mission type; a larger MISSION_COUNT gets NO_SPACE
    mission_ready_s: float = 0.0  # a MISSION_COUNT before this sim time gets NO_SPACE
    # Lock-step (sitl_harness.sim): ask the ground station TIMESYNC this often (0: never).
    timesync_period_s: float = 0.0
    # Not armable (arming FAILED with a pre-arm STATUSTEXT; GUIDED is accepted) until the estimator
    # has a position this long after boot (ArduCopter 4.7 SITL: about 40 s).
    ekf_settle_s: float = 0.0
    # False: the landing is never detected (ArduCopter in ground wind): no auto-disarm, the
    # landed state stays "in air" and a plain disarm is refused; only a forced one works.
    land_detect: bool = True
    endurance_s: float = 3600.0  # armed time from a full battery to an empty one
    battery_swap_s: float = 0.0  # disarmed on the ground this long: a full battery (0: never)
    charge_s: float = 0.0  # a charging pad: disarmed on the ground, empty to full in this (0: none)

    def __post_init__(self) -> None:
        if self.flavour not in ("px4", "ardupilot"):
            raise ValueError(f"flavour={self.flavour!r} must be 'px4' or 'ardupilot'")
        if self.gcs_loss_action not in ("rtl", "hold", "none"):
            raise ValueError(
                f"gcs_loss_action={self.gcs_loss_action!r} must be 'rtl', 'hold' or 'none'"
            )
        if not 1 <= self.sysid <= 255:
            raise ValueError(f"sysid={self.sysid} must be within 1..255")
        if not (math.isfinite(self.ekf_settle_s) and self.ekf_settle_s >= 0):
            raise ValueError(f"ekf_settle_s={self.ekf_settle_s} must be a finite number >= 0")
        for name in (
            "gcs_loss_timeout_s",
            "offboard_loss_timeout_s",
            "guided_timeout_s",
            "acceptance_radius_m",
            "cruise_speed_m_s",
            "takeoff_alt_m",
            "rtl_alt_m",
            "position_gain_1_s",
            "wind_estimate_tau_s",
            "endurance_s",
        ):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name}={v} must be a finite number > 0")


@dataclass(slots=True)
class _Setpoint:
    """The latest offboard setpoint: a velocity (m/s NED) and/or a position (local NED m)."""

    vel: tuple[float, float, float] | None = None
    pos: tuple[float, float, float] | None = None  # north, east, down


@dataclass(slots=True)
class _Cmd:
    """A command normalised from COMMAND_LONG or COMMAND_INT (p5/p6 in degrees if global)."""

    command: int
    params: tuple[float, float, float, float, float, float, float]
    frame: int | None = None  # COMMAND_INT only


@dataclass(slots=True)
class _ItemRun:
    """Progress of the mission item being flown."""

    seq: int = 0
    phase: str = "start"
    target: tuple[float, float, float] | None = None  # north, east, alt (m)
    reached_at_s: float | None = None
    leg: bool = False  # flown with the LegFollower (an autopilot plant's line following)


@dataclass(slots=True)
class AutopilotCounters:
    """Things worth counting (dropped/unhandled input and notable events)."""

    messages: int = 0
    dropped_bad_values: int = 0
    dropped_other_target: int = 0
    handler_errors: int = 0
    commands: int = 0
    commands_unsupported: int = 0
    setpoints: int = 0
    setpoints_rejected: int = 0
    gcs_heartbeats: int = 0
    failsafes: int = 0
    by_type: dict[str, int] = field(default_factory=dict)


def _finite(*values: float) -> bool:
    return all(math.isfinite(v) for v in values)


class Autopilot:
    """The vehicle side of MAVLink for one simulated vehicle."""

    def __init__(
        self,
        settings: AutopilotSettings,
        kinematics: Kinematics,
        plane: LocalTangentPlane,
        send: Callable[[Any], None],
        *,
        store_factory: StoreFactory | None = None,
        boot_unix_s: float = 0.0,
        seed: int = 0,
    ) -> None:
        self.settings = settings
        self.kin = kinematics
        self.plane = plane  # home of this vehicle (local frame origin)
        self._send = send
        self._boot_unix_s = boot_unix_s
        self._px4 = settings.flavour == "px4"
        self._rng = random.Random(seed)
        self.now_s = 0.0
        self.crashed: str | None = None  # why the (ArduPilot) process would have died
        self.counters = AutopilotCounters()
        self.armed = False
        self.mode = Mode.HOLD if self._px4 else Mode.MANUAL
        self.cruise_speed_m_s = settings.cruise_speed_m_s
        self._hold: tuple[float, float, float] = (kinematics.north_m, kinematics.east_m, 0.0)
        self._takeoff_alt_m = settings.takeoff_alt_m
        self._land_since_s: float | None = None
        self._rtl_phase = "climb"
        self._wind_est = (0.0, 0.0)
        self._yaw_rad = 0.0
        self._battery = 1.0
        self._ground_since_s: float | None = None  # disarmed on the ground since
        self._last_landed_state = int(M.MAV_LANDED_STATE_ON_GROUND)
        # Offboard stream bookkeeping.
        self._sp = _Setpoint()
        self._sp_last_s: float | None = None
        self._sp_stream_start_s: float | None = None
        self._gcs_sp_s: float | None = None  # the last setpoint a ground station sent
        self._gcs_echo_s: float | None = None  # newest TIMESYNC request it answered (lock-step)
        self._timesync_due_s = 0.0
        # GCS link.
        self._gcs_last_s: float | None = None
        self._gcs_lost = False
        # Mission execution.
        self.mission_current = 0 if self._px4 else 1
        self._run = _ItemRun(seq=self.mission_current)
        self._mission_complete = False
        self._mission_started = False
        self._drift_fired: set[int] = set()
        # With an autopilot's plant, AUTO follows the line between way-points (sitl_harness.wpnav).
        self._legs = (
            LegFollower(settings.position_gain_1_s) if kinematics.response is not None else None
        )
        self._leg_end: tuple[float, float] | None = None  # where the last leg ended (m)
        self._dt_s = 0.0
        # Streams.
        # ArduCopter streams nothing but HEARTBEAT to a new GCS until asked (its SITL, measured:
        # SET_MESSAGE_INTERVAL or REQUEST_DATA_STREAM); PX4 starts its link's default streams.
        self._intervals: dict[int, float | None] = (
            dict(_DEFAULT_STREAMS_S)
            if self._px4
            else {
                mid: (s if mid == M.MAVLINK_MSG_ID_HEARTBEAT else None)
                for mid, s in _DEFAULT_STREAMS_S.items()
            }
        )
        for msgid, interval in settings.stream_overrides_s:
            self._intervals[msgid] = interval
        self._next_due: dict[int, float] = {}
        if store_factory is None:
            store_factory = _default_store_factory(settings)
        self.store: MissionStoreLike = store_factory(
            self._send, self._home_for_store, self._on_set_current, self._on_mission_changed
        )

    # ------------------------------------------------------------------ identity and modes
    @property
    def custom_mode(self) -> int:
        """The HEARTBEAT custom_mode for the current mode."""
        if self._px4:
            main, sub = PX4_MODES[self.mode]
            return px4_custom_mode(main, sub)
        return AP_MODES[self.mode if self.mode != Mode.TAKEOFF else Mode.OFFBOARD]

    @property
    def in_air(self) -> bool:
        """True while airborne."""
        return not self.kin.on_ground

    def _statustext(self, severity: int, text: str) -> None:
        _log.info("sysid %d: %s", self.settings.sysid, text)
        self._send(M.MAVLink_statustext_message(severity, text.encode()[:50]))

    def _set_mode(self, mode: Mode, why: str = "") -> None:
        if mode == self.mode:
            return
        _log.info(
            "sysid %d: mode %s -> %s %s", self.settings.sysid, self.mode.value, mode.value, why
        )
        self.mode = mode
        k = self.kin
        if mode in (Mode.HOLD, Mode.POSCTL):
            self._hold = (k.north_m, k.east_m, k.alt_m)
        elif mode == Mode.LAND:
            self._hold = (k.north_m, k.east_m, 0.0)
            self._land_since_s = None
        elif mode == Mode.TAKEOFF:
            self._hold = (k.north_m, k.east_m, self._takeoff_alt_m)
        elif mode == Mode.RTL:
            self._rtl_phase = "climb"
        elif mode == Mode.MISSION:
            self._start_item(self.mission_current)
        elif mode == Mode.OFFBOARD and not self._px4:
            # ArduCopter GUIDED starts by holding where it is.
            self._sp = _Setpoint(pos=(k.north_m, k.east_m, k.down_m))
            self._sp_last_s = self.now_s
        self._send_heartbeat()

    def _estimator_ready(self) -> bool:
        return self.now_s >= self.settings.ekf_settle_s

    def _request_mode(self, mode: Mode) -> int:
        """Mode change asked by a GCS; returns a MAV_RESULT."""
        if mode == Mode.OFFBOARD and self._px4 and not self._offboard_stream_ok():
            self._statustext(M.MAV_SEVERITY_WARNING, "Offboard denied: no setpoint stream")
            return int(M.MAV_RESULT_TEMPORARILY_REJECTED)
        if mode == Mode.MISSION and not self._nav_items():
            self._statustext(M.MAV_SEVERITY_WARNING, "Auto denied: no mission")
            return int(M.MAV_RESULT_DENIED)
        if mode == Mode.TAKEOFF and not self.armed and not self._px4:
            return int(M.MAV_RESULT_DENIED)
        if mode == Mode.TAKEOFF:
            self._takeoff_alt_m = self.settings.takeoff_alt_m
        self._set_mode(mode, "(requested)")
        return int(M.MAV_RESULT_ACCEPTED)

    def _offboard_stream_ok(self) -> bool:
        s = self.settings
        if self._sp_last_s is None or self._sp_stream_start_s is None:
            return False
        fresh = self.now_s - self._sp_last_s <= s.offboard_loss_timeout_s
        long_enough = self._sp_last_s - self._sp_stream_start_s > s.offboard_min_stream_s
        return fresh and long_enough

    # ------------------------------------------------------------------ input
    def handle(self, msg: Any, now_s: float) -> None:
        """Process one decoded message received at sim time now_s. Never raises."""
        self.now_s = now_s
        self.counters.messages += 1
        name = msg.get_type()
        self.counters.by_type[name] = self.counters.by_type.get(name, 0) + 1
        try:
            if self.store.handle(msg, now_s):
                return
            handler = self._handlers.get(name)
            if handler is not None:
                handler(self, msg)
        except Exception as exc:
            # A hostile or corrupted (valid-CRC) message must never take the vehicle down.
            self.counters.handler_errors += 1
            _log.warning(
                "sysid %d: dropped %s after %s: %s",
                self.settings.sysid,
                name,
                type(exc).__name__,
                exc,
            )

    def _for_us(self, target_system: int, target_component: int | None = None) -> bool:
        ok = target_system in (0, self.settings.sysid) and (
            target_component is None or target_component in (0, self.settings.compid)
        )
        if not ok:
            self.counters.dropped_other_target += 1
        return ok

    def _on_heartbeat(self, msg: Any) -> None:
        if msg.type != M.MAV_TYPE_GCS or msg.get_srcSystem() == self.settings.sysid:
            return
        self.counters.gcs_heartbeats += 1
        self._gcs_last_s = self.now_s
        if self._gcs_lost:
            self._gcs_lost = False
            self._statustext(M.MAV_SEVERITY_INFO, "GCS connection regained")

    def _on_command_long(self, msg: Any) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        p = (
            float(msg.param1),
            float(msg.param2),
            float(msg.param3),
            float(msg.param4),
            float(msg.param5),
            float(msg.param6),
            float(msg.param7),
        )
        self._dispatch(_Cmd(int(msg.command), p), msg)

    def _on_command_int(self, msg: Any) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        frame = int(msg.frame)
        if frame in _GLOBAL_FRAMES:
            x, y = msg.x / 1e7, msg.y / 1e7
        else:
            x, y = float(msg.x), float(msg.y)
        p = (
            float(msg.param1),
            float(msg.param2),
            float(msg.param3),
            float(msg.param4),
            x,
            y,
            float(msg.z),
        )
        self._dispatch(_Cmd(int(msg.command), p, frame), msg)

    def _dispatch(self, cmd: _Cmd, msg: Any) -> None:
        self.counters.commands += 1
        if not self._px4 and any(
            math.isnan(cmd.params[i]) for i in _AP_INTEGER_PARAMS.get(cmd.command, ())
        ):
            self.crashed = (
                f"Floating point exception - aborting (NaN in an integer param of "
                f"command {cmd.command})"
            )
            _log.error("sysid %d: %s", self.settings.sysid, self.crashed)
            return
        handler = self._commands.get(cmd.command)
        after: Callable[[], None] | None = None
        if handler is None:
            self.counters.commands_unsupported += 1
            result = int(M.MAV_RESULT_UNSUPPORTED)
        else:
            result, after = handler(self, cmd)
        self._send(
            M.MAVLink_command_ack_message(
                cmd.command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
            )
        )
        if after is not None:
            after()

    # ------------------------------------------------------------------ commands
    def _cmd_arm(self, cmd: _Cmd) -> _CmdResult:
        p1, p2 = cmd.params[0], cmd.params[1]
        if p1 == 1.0 and not self.armed and not self._estimator_ready():
            self._statustext(M.MAV_SEVERITY_CRITICAL, "Arm: Need Position Estimate")
            return int(M.MAV_RESULT_FAILED), None
        if p1 == 1.0:
            if not self.armed:
                self.armed = True
                self._battery = max(self._battery, 0.2)
                self._land_since_s = None
                if self.mode in (Mode.LAND, Mode.RTL):
                    self._set_mode(Mode.HOLD if self._px4 else Mode.MANUAL, "(armed)")
                self._statustext(M.MAV_SEVERITY_INFO, "Armed")
                self._send_heartbeat()
            return int(M.MAV_RESULT_ACCEPTED), None
        if p1 == 0.0:
            undetected = not self.settings.land_detect and self.armed
            if (self.in_air or undetected) and p2 != _FORCE_DISARM_MAGIC:
                self._statustext(M.MAV_SEVERITY_WARNING, "Disarm denied: in air")
                return int(M.MAV_RESULT_DENIED), None
            self._disarm("Disarmed")
            return int(M.MAV_RESULT_ACCEPTED), None
        return int(M.MAV_RESULT_DENIED), None

    def _disarm(self, why: str) -> None:
        if self.armed:
            self.armed = False
            self._statustext(M.MAV_SEVERITY_INFO, why)
            self._send_heartbeat()

    def _cmd_takeoff(self, cmd: _Cmd) -> _CmdResult:
        if not self.armed:
            self._statustext(M.MAV_SEVERITY_WARNING, "Takeoff denied: not armed")
            return int(M.MAV_RESULT_DENIED), None
        alt = cmd.params[6]
        if self._px4:
            # PX4 takes param7 as AMSL; NaN means MIS_TAKEOFF_ALT.
            rel = alt - self.plane.alt_m if math.isfinite(alt) else self.settings.takeoff_alt_m
        else:
            if self.mode != Mode.OFFBOARD:
                return int(M.MAV_RESULT_FAILED), None  # ArduCopter: take-off needs GUIDED
            rel = alt if math.isfinite(alt) else self.settings.takeoff_alt_m
        if not (0.5 <= rel <= 1000.0):
            return int(M.MAV_RESULT_DENIED), None
        self._takeoff_alt_m = rel
        k = self.kin
        if self._px4:
            self._set_mode(Mode.TAKEOFF, "(takeoff)")
            self._hold = (k.north_m, k.east_m, rel)
        else:
            self._sp = _Setpoint(pos=(k.north_m, k.east_m, -rel))
            self._sp_last_s = self.now_s
            self.mode = Mode.OFFBOARD
        return int(M.MAV_RESULT_ACCEPTED), None

    def _cmd_land(self, cmd: _Cmd) -> _CmdResult:
        self._set_mode(Mode.LAND, "(land)")
        return int(M.MAV_RESULT_ACCEPTED), None

    def _cmd_rtl(self, cmd: _Cmd) -> _CmdResult:
        self._set_mode(Mode.RTL, "(rtl)")
        return int(M.MAV_RESULT_ACCEPTED), None

    def _cmd_set_mode(self, cmd: _Cmd) -> _CmdResult:
        base, p2, p3 = cmd.params[0], cmd.params[1], cmd.params[2]
        if not _finite(base, p2) or not int(base) & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return int(M.MAV_RESULT_DENIED), None
        mode: Mode | None
        if self._px4:
            sub = int(p3) if math.isfinite(p3) else 0
            main = int(p2)
            mode = _PX4_MODE_BY_PAIR.get((main, sub))
            if mode is None and main in (3, 6, 1):
                mode = _PX4_MODE_BY_PAIR.get((main, 0))
        else:
            mode = _AP_MODE_BY_NUMBER.get(int(p2))
        if mode is None:
            return int(M.MAV_RESULT_DENIED), None
        return self._request_mode(mode), None

    def _cmd_mission_start(self, cmd: _Cmd) -> _CmdResult:
        items = self.store.items(0)
        if not self._nav_items():
            return int(M.MAV_RESULT_DENIED), None
        first = cmd.params[0]
        if math.isfinite(first) and first > 0:
            if int(first) >= len(items):
                return int(M.MAV_RESULT_DENIED), None
            self.mission_current = int(first)
        if self._mission_complete:
            self.mission_current = self._first_seq()
            self._mission_complete = False
        if self.mode == Mode.MISSION:
            self._start_item(self.mission_current)
        else:
            self._set_mode(Mode.MISSION, "(mission start)")
        return int(M.MAV_RESULT_ACCEPTED), None

    def _cmd_change_speed(self, cmd: _Cmd) -> _CmdResult:
        speed = cmd.params[1]
        if speed == -1.0 or speed == -2.0:
            return int(M.MAV_RESULT_ACCEPTED), None  # "no change" / "default"
        if not (math.isfinite(speed) and speed > 0):
            return int(M.MAV_RESULT_DENIED), None
        self.cruise_speed_m_s = min(speed, self.kin.limits.max_speed_m_s)
        return int(M.MAV_RESULT_ACCEPTED), None

    def _cmd_reposition(self, cmd: _Cmd) -> _CmdResult:
        lat, lon, alt = cmd.params[4], cmd.params[5], cmd.params[6]
        if not self.armed or not self.in_air:
            return int(M.MAV_RESULT_DENIED), None
        k = self.kin
        n, e = self.plane.to_north_east(lat, lon) if _finite(lat, lon) else (k.north_m, k.east_m)
        if not math.isfinite(alt):
            rel = k.alt_m
        elif cmd.frame in (M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
            rel = alt
        else:
            rel = alt - self.plane.alt_m
        if abs(n) > 1e6 or abs(e) > 1e6 or not -10 < rel < 10000:
            return int(M.MAV_RESULT_DENIED), None
        if self._px4:
            self.mode = Mode.POSCTL  # force re-entry so the new hold point sticks
            self._set_mode(Mode.HOLD, "(reposition)")
            self._hold = (n, e, rel)
        else:
            self._set_mode(Mode.OFFBOARD, "(reposition)")
            self._sp = _Setpoint(pos=(n, e, -rel))
            self._sp_last_s = self.now_s
        return int(M.MAV_RESULT_ACCEPTED), None

    def _cmd_set_message_interval(self, cmd: _Cmd) -> _CmdResult:
        msgid, interval_us = cmd.params[0], cmd.params[1]
        if not _finite(msgid, interval_us) or int(msgid) not in self._intervals:
            return int(M.MAV_RESULT_DENIED), None
        if int(msgid) == M.MAVLINK_MSG_ID_HEARTBEAT:
            # The 1 Hz heartbeat is mandatory (MAVLink heartbeat protocol): not adjustable.
            return int(M.MAV_RESULT_DENIED), None
        mid = int(msgid)
        if interval_us == 0:
            self._intervals[mid] = _DEFAULT_STREAMS_S.get(mid)
        elif interval_us < 0:
            self._intervals[mid] = None
        else:
            # Faster than the physics step cannot be honoured; clamp to it (PX4 clamps too).
            self._intervals[mid] = max(interval_us / 1e6, 0.02)
        self._next_due.pop(mid, None)
        return int(M.MAV_RESULT_ACCEPTED), None

    def _cmd_get_message_interval(self, cmd: _Cmd) -> _CmdResult:
        msgid = cmd.params[0]
        if not math.isfinite(msgid) or not 0 <= msgid < 2**24:
            return int(M.MAV_RESULT_DENIED), None
        mid = int(msgid)
        iv = self._intervals.get(mid, 0)
        interval_us = -1 if iv is None else int(iv * 1e6)

        def reply() -> None:
            self._send(M.MAVLink_message_interval_message(mid, interval_us))

        return int(M.MAV_RESULT_ACCEPTED), reply

    def _cmd_request_message(self, cmd: _Cmd) -> _CmdResult:
        msgid = cmd.params[0]
        if not math.isfinite(msgid) or int(msgid) not in self._builders:
            return int(M.MAV_RESULT_DENIED), None
        mid = int(msgid)
        return int(M.MAV_RESULT_ACCEPTED), lambda: self._emit(mid)

    def _cmd_request_capabilities(self, cmd: _Cmd) -> _CmdResult:
        if cmd.params[0] != 1.0:
            return int(M.MAV_RESULT_ACCEPTED), None
        return int(M.MAV_RESULT_ACCEPTED), lambda: self._emit(M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)

    _commands: ClassVar[dict[int, Callable[[Autopilot, _Cmd], _CmdResult]]] = {
        M.MAV_CMD_COMPONENT_ARM_DISARM: _cmd_arm,
        M.MAV_CMD_NAV_TAKEOFF: _cmd_takeoff,
        M.MAV_CMD_NAV_LAND: _cmd_land,
        M.MAV_CMD_NAV_RETURN_TO_LAUNCH: _cmd_rtl,
        M.MAV_CMD_DO_SET_MODE: _cmd_set_mode,
        M.MAV_CMD_MISSION_START: _cmd_mission_start,
        M.MAV_CMD_DO_CHANGE_SPEED: _cmd_change_speed,
        M.MAV_CMD_DO_REPOSITION: _cmd_reposition,
        M.MAV_CMD_SET_MESSAGE_INTERVAL: _cmd_set_message_interval,
        M.MAV_CMD_GET_MESSAGE_INTERVAL: _cmd_get_message_interval,
        M.MAV_CMD_REQUEST_MESSAGE: _cmd_request_message,
        M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: _cmd_request_capabilities,
    }

    def beacon(self) -> None:
        """Lock-step, waiting for a silent ground station, no time passing: a HEARTBEAT and,
        once a ground station was heard, the TIMESYNC request of now again (a ground station
        restarted meanwhile answers it, and the wait ends; its clock stays on ours)."""
        self._send_heartbeat()
        if self.settings.timesync_period_s > 0 and self._gcs_last_s is not None:
            self._send(M.MAVLink_timesync_message(0, int(self.now_s * 1e9)))

    @property
    def heard_gcs(self) -> bool:
        """A ground station's heartbeat has been heard."""
        return self._gcs_last_s is not None

    def gcs_hold_s(self) -> float | None:
        """Lock-step (`sitl_harness.sim.serve`): the sim time this vehicle may run to before it
        must hear from a ground station again. With ``timesync_period_s`` the vehicle asks
        TIMESYNC; once the ground station answers, `_TIMESYNC_LEAD_S` past the newest request
        it answered (so it is never further behind in reading what the vehicle sent). Also:
        flying on setpoints, half its setpoint timeout past the last one; half its GCS-loss
        timeout past the last GCS heartbeat. Before any ground station was heard, with
        ``timesync_period_s``, `_FIRST_GCS_HOLD_S` (its time starts when one connects); else
        None."""
        s = self.settings
        if self._gcs_last_s is None:
            return _FIRST_GCS_HOLD_S if s.timesync_period_s > 0 else None
        hold = self._gcs_last_s + s.gcs_loss_timeout_s / 2
        if self._gcs_echo_s is not None:
            hold = min(hold, self._gcs_echo_s + _TIMESYNC_LEAD_S)
        if self.mode == Mode.OFFBOARD and self.armed and self._gcs_sp_s is not None:
            timeout_s = s.offboard_loss_timeout_s if self._px4 else s.guided_timeout_s
            hold = min(hold, self._gcs_sp_s + timeout_s / 2)
        return hold

    # ------------------------------------------------------------------ offboard setpoints
    def _accept_setpoint(self, sp: _Setpoint) -> None:
        if not self._px4 and self.mode != Mode.OFFBOARD:
            self.counters.setpoints_rejected += 1  # ArduCopter listens only in GUIDED
            return
        self.counters.setpoints += 1
        if (
            self._sp_last_s is None
            or self.now_s - self._sp_last_s > self.settings.offboard_loss_timeout_s
        ):
            self._sp_stream_start_s = self.now_s
        self._sp_last_s = self._gcs_sp_s = self.now_s
        self._sp = sp

    def _on_sp_local(self, msg: Any) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        if msg.coordinate_frame not in (M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_LOCAL_OFFSET_NED):
            self.counters.setpoints_rejected += 1
            return
        mask = int(msg.type_mask)
        vel, ok = _setpoint_velocity(msg, mask)
        pos = None
        if not ok:
            self.counters.setpoints_rejected += 1
            return
        if not mask & _IGNORE_POS:
            if not _finite(msg.x, msg.y, msg.z) or max(abs(msg.x), abs(msg.y), abs(msg.z)) > 1e6:
                self.counters.setpoints_rejected += 1
                return
            pos = (float(msg.x), float(msg.y), float(msg.z))
            if msg.coordinate_frame == M.MAV_FRAME_LOCAL_OFFSET_NED:
                k = self.kin
                pos = (k.north_m + pos[0], k.east_m + pos[1], k.down_m + pos[2])
        if vel is None and pos is None:
            self.counters.setpoints_rejected += 1
            return
        self._accept_setpoint(_Setpoint(vel=vel, pos=pos))

    def _on_sp_global(self, msg: Any) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        if msg.coordinate_frame not in _GLOBAL_FRAMES:
            self.counters.setpoints_rejected += 1
            return
        mask = int(msg.type_mask)
        vel, ok = _setpoint_velocity(msg, mask)
        pos = None
        if not ok:
            self.counters.setpoints_rejected += 1
            return
        if not mask & _IGNORE_POS:
            lat, lon = msg.lat_int / 1e7, msg.lon_int / 1e7
            alt = float(msg.alt)
            if not (abs(lat) <= 90 and abs(lon) <= 180 and math.isfinite(alt)):
                self.counters.setpoints_rejected += 1
                return
            n, e = self.plane.to_north_east(lat, lon)
            rel = alt - self.plane.alt_m if msg.coordinate_frame in _GLOBAL_AMSL_FRAMES else alt
            pos = (n, e, -rel)
        if vel is None and pos is None:
            self.counters.setpoints_rejected += 1
            return
        self._accept_setpoint(_Setpoint(vel=vel, pos=pos))

    def tilt_limit_param(self) -> tuple[str, float]:
        """The flavour's tilt-limit parameter and its value (ANGLE_MAX in centidegrees,
        MPC_TILTMAX_AIR in degrees): the plant's lean limit, or the autopilot's default."""
        plant = self.kin.response
        if self._px4:
            return "MPC_TILTMAX_AIR", plant.lean_max_deg if plant is not None else 45.0
        return "ANGLE_MAX", 100.0 * (plant.lean_max_deg if plant is not None else 30.0)

    def _on_param_request_read(self, msg: Any) -> None:
        """Only the tilt limit is known; like ArduPilot, an unknown name gets no answer."""
        if not self._for_us(msg.target_system, msg.target_component):
            return
        pid = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode()
        name, value = self.tilt_limit_param()
        if pid.rstrip("\0") == name or msg.param_index == 0:
            self._send(
                M.MAVLink_param_value_message(name.encode(), value, M.MAV_PARAM_TYPE_REAL32, 1, 0)
            )

    def _on_timesync(self, msg: Any) -> None:
        if msg.tc1 == 0:
            now_ns = int((self._boot_unix_s + self.now_s) * 1e9)
            self._send(M.MAVLink_timesync_message(now_ns, msg.ts1))
        elif self.settings.timesync_period_s > 0 and 0 <= msg.ts1 <= self.now_s * 1e9 + 1:
            # The answer to one of our requests (ts1: our sim time then, ns).
            echo_s = msg.ts1 / 1e9
            self._gcs_echo_s = echo_s if self._gcs_echo_s is None else max(self._gcs_echo_s, echo_s)

    _handlers: ClassVar[dict[str, Callable[[Autopilot, Any], None]]] = {
        "HEARTBEAT": _on_heartbeat,
        "COMMAND_LONG": _on_command_long,
        "COMMAND_INT": _on_command_int,
        "SET_POSITION_TARGET_LOCAL_NED": _on_sp_local,
        "SET_POSITION_TARGET_GLOBAL_INT": _on_sp_global,
        "TIMESYNC": _on_timesync,
        "PARAM_REQUEST_READ": _on_param_request_read,
    }

    # ------------------------------------------------------------------ mission execution
    def _first_seq(self) -> int:
        return 0 if self._px4 else 1

    def _nav_items(self) -> tuple[Any, ...]:
        items = self.store.items(0)
        return items if self._px4 else items[1:]

    def _home_for_store(self) -> tuple[int, int, float]:
        return (round(self.plane.lat_deg * 1e7), round(self.plane.lon_deg * 1e7), self.plane.alt_m)

    def _on_set_current(self, seq: int) -> bool:
        items = self.store.items(0)
        if not 0 <= seq < len(items):
            return False
        if not self._px4 and seq == 0:
            seq = 1  # ArduPilot never flies the home item
            if seq >= len(items):
                return False
        self.mission_current = seq
        self._mission_complete = False
        if self.mode == Mode.MISSION:
            self._start_item(seq)
        else:
            self._emit(M.MAVLINK_MSG_ID_MISSION_CURRENT)
        return True

    def _on_mission_changed(self, mission_type: int) -> None:
        if mission_type != 0:
            return
        self.mission_current = self._first_seq()
        self._mission_complete = False
        self._mission_started = False
        self._drift_fired.clear()
        if self.mode == Mode.MISSION:
            if self._nav_items():
                self._start_item(self.mission_current)
            else:
                self._set_mode(Mode.HOLD, "(mission cleared)")
        self._emit(M.MAVLINK_MSG_ID_MISSION_CURRENT)

    def _item_target(self, item: Any) -> tuple[float, float, float]:
        k = self.kin
        if item.x == 0 and item.y == 0:
            n, e = k.north_m, k.east_m  # no position given: here (PX4 convention)
        else:
            n, e = self.plane.to_north_east(item.x / 1e7, item.y / 1e7)
        z = float(item.z)
        rel = z - self.plane.alt_m if item.frame in _GLOBAL_AMSL_FRAMES else z
        if not math.isfinite(rel):
            rel = k.alt_m
        # Keep absurd (but CRC-valid) altitudes from flying the vehicle out of int32 telemetry.
        return (n, e, min(max(rel, 0.0), _MAX_ALT_M))

    def _start_item(self, seq: int, *, continuing: bool = False) -> None:
        items = self.store.items(0)
        if not continuing:  # a new start: the next leg begins where the vehicle is
            self._leg_end = None
        if not self._px4 and seq == 0:
            seq = 1
        self.mission_current = seq
        self._run = _ItemRun(seq=seq)
        if seq >= len(items):
            self._finish_mission()
            return
        self._mission_started = True
        self._emit(M.MAVLINK_MSG_ID_MISSION_CURRENT)
        self._fire_drift(seq)

    def _fire_drift(self, seq: int) -> None:
        for i, ev in enumerate(self.settings.drift_events):
            if ev.at_item_seq == seq and i not in self._drift_fired:
                self._drift_fired.add(i)
                self.kin.push(ev.distance_m, ev.azimuth_deg, ev.duration_s)
                self._statustext(
                    M.MAV_SEVERITY_NOTICE, f"Drift {ev.distance_m:.0f} m at item {seq}"
                )

    def _finish_mission(self) -> None:
        if not self._mission_complete:
            self._mission_complete = True
            self._statustext(M.MAV_SEVERITY_INFO, "Mission finished")
            self._emit(M.MAVLINK_MSG_ID_MISSION_CURRENT)
        if self._px4 and self.mode == Mode.MISSION and self.in_air:
            self._set_mode(Mode.HOLD, "(mission finished)")
        k = self.kin
        self._hold = (k.north_m, k.east_m, k.alt_m)

    def _item_reached(self, seq: int) -> None:
        self._send(M.MAVLink_mission_item_reached_message(seq))

    def _advance(self) -> None:
        self._start_item(self._run.seq + 1, continuing=True)

    def _mission_step(self) -> tuple[float, float, float] | None:
        """Progress the current item; returns the target (north, east, alt) to fly to."""
        if self._mission_complete or not self.armed:
            return None
        items = self.store.items(0)
        run = self._run
        for _ in range(16):  # a bounded number of instantaneous (DO_*) items per step
            if run.seq >= len(items):
                self._finish_mission()
                return None
            item = items[run.seq]
            cmd = int(item.command)
            if cmd == M.MAV_CMD_DO_CHANGE_SPEED:
                if math.isfinite(item.param2) and item.param2 > 0:
                    self.cruise_speed_m_s = min(float(item.param2), self.kin.limits.max_speed_m_s)
                self._item_reached(run.seq)
                self._advance()
                run = self._run
                continue
            if cmd not in _FLOWN_NAV:
                # DO_* / condition / other NAV commands we do not model: skip them, as
                # PX4 skips unsupported ones.
                self._advance()
                run = self._run
                continue
            return self._fly_nav_item(item, run)
        return None

    def _fly_nav_item(self, item: Any, run: _ItemRun) -> tuple[float, float, float] | None:
        k = self.kin
        cmd = int(item.command)
        if run.target is None:
            run.target = self._item_target(item)
            if cmd == M.MAV_CMD_NAV_TAKEOFF:
                run.target = (k.north_m, k.east_m, run.target[2])
            elif cmd == M.MAV_CMD_NAV_LAND:
                run.target = (run.target[0], run.target[1], k.alt_m)
            elif cmd == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
                run.target = (0.0, 0.0, max(k.alt_m, self.settings.rtl_alt_m))
        tn, te, talt = run.target
        dist = math.hypot(tn - k.north_m, te - k.east_m)
        if cmd == M.MAV_CMD_NAV_TAKEOFF:
            if k.alt_m >= talt - 0.5:
                self._item_reached(run.seq)
                self._advance()
            return (tn, te, talt)
        if cmd in (M.MAV_CMD_NAV_LAND, M.MAV_CMD_NAV_RETURN_TO_LAUNCH):
            if run.phase == "start" and dist < self.settings.acceptance_radius_m:
                run.phase = "descend"
            if run.phase == "descend":
                if k.on_ground:
                    self._item_reached(run.seq)
                    self._advance()
                    self._land_since_s = self.now_s
                    return None
                return (tn, te, -1.0)
            return (tn, te, talt)
        radius = (
            float(item.param2)
            if cmd == M.MAV_CMD_NAV_WAYPOINT and math.isfinite(item.param2) and item.param2 > 0
            else self.settings.acceptance_radius_m
        )
        hold_s = (
            float(item.param1)
            if cmd in (M.MAV_CMD_NAV_WAYPOINT, M.MAV_CMD_NAV_LOITER_TIME)
            else 0.0
        )
        if not math.isfinite(hold_s) or hold_s < 0:
            hold_s = 0.0
        if self._legs is not None and not run.leg and run.reached_at_s is None:
            self._start_leg(run, (tn, te), stops=hold_s > 0 or cmd == M.MAV_CMD_NAV_LOITER_UNLIM)
        if run.leg:
            legs = self._legs
            assert legs is not None
            at = legs.target_at_end and (legs.goes_straight_on or dist <= radius)
        else:
            at = dist <= radius
        if run.reached_at_s is None and at and abs(k.alt_m - talt) < 1.0:
            run.reached_at_s = self.now_s
            self._leg_end = (tn, te)
            self._item_reached(run.seq)
        if run.reached_at_s is not None:
            if cmd == M.MAV_CMD_NAV_LOITER_UNLIM:
                return (tn, te, talt)
            if self.now_s - run.reached_at_s >= hold_s:
                self._advance()
        return (tn, te, talt)

    def _start_leg(self, run: _ItemRun, dest: tuple[float, float], *, stops: bool) -> None:
        """Start the line from the last leg's end (or from here) to ``dest``."""
        legs = self._legs
        assert legs is not None
        k = self.kin
        origin = self._leg_end if self._leg_end is not None else (k.north_m, k.east_m)
        after = None if stops else self._next_leg_end(run.seq)
        legs.start(
            origin,
            dest,
            corner_speed_m_s(origin, dest, after, self.cruise_speed_m_s),
            from_rest=self._leg_end is None or not legs.goes_straight_on,
        )
        run.leg = True

    def _next_leg_end(self, seq: int) -> tuple[float, float] | None:
        """Where the way-point after item ``seq`` is (m), if a line to it follows."""
        for item in self.store.items(0)[seq + 1 :]:
            cmd = int(item.command)
            if cmd in (
                M.MAV_CMD_NAV_WAYPOINT,
                M.MAV_CMD_NAV_SPLINE_WAYPOINT,
                M.MAV_CMD_NAV_LOITER_TIME,
                M.MAV_CMD_NAV_LOITER_UNLIM,
            ):
                n, e, _ = self._item_target(item)
                return (n, e)
            if cmd in _FLOWN_NAV:
                return None  # a landing, take-off or return: the line stops here
        return None

    def _passive_drift_check(self) -> None:
        """Fire drift events by proximity when the mission is flown from outside (offboard)."""
        if not self.settings.drift_events or not self.in_air:
            return
        items = self.store.items(0)
        k = self.kin
        for i, ev in enumerate(self.settings.drift_events):
            if i in self._drift_fired or ev.at_item_seq >= len(items):
                continue
            item = items[ev.at_item_seq]
            if item.x == 0 and item.y == 0:
                continue
            n, e = self.plane.to_north_east(item.x / 1e7, item.y / 1e7)
            if math.hypot(n - k.north_m, e - k.east_m) <= self.settings.acceptance_radius_m:
                self._fire_drift(ev.at_item_seq)

    # ------------------------------------------------------------------ failsafes
    def _failsafes(self) -> None:
        s = self.settings
        now = self.now_s
        if self.mode == Mode.OFFBOARD and self._sp_last_s is not None:
            gap = now - self._sp_last_s
            if self._px4 and gap > s.offboard_loss_timeout_s:
                self.counters.failsafes += 1
                self._statustext(M.MAV_SEVERITY_WARNING, "Offboard lost: holding")
                self._set_mode(Mode.HOLD, "(offboard loss failsafe)")
            elif not self._px4 and gap > s.guided_timeout_s and self._sp.pos is None:
                # ArduCopter: a stale velocity setpoint stops the vehicle (stays in GUIDED).
                k = self.kin
                self._sp = _Setpoint(pos=(k.north_m, k.east_m, k.down_m))
                self._statustext(M.MAV_SEVERITY_WARNING, "Guided setpoint timeout: stop")
        if (
            self._gcs_last_s is not None
            and not self._gcs_lost
            and now - self._gcs_last_s > s.gcs_loss_timeout_s
        ):
            self._gcs_lost = True
            self._statustext(M.MAV_SEVERITY_CRITICAL, "GCS connection lost")
            if (
                s.gcs_loss_action != "none"
                and self.armed
                and self.in_air
                and self.mode not in (Mode.LAND, Mode.RTL)
            ):
                self.counters.failsafes += 1
                target = Mode.RTL if s.gcs_loss_action == "rtl" else Mode.HOLD
                self._statustext(M.MAV_SEVERITY_CRITICAL, f"GCS loss failsafe: {target.value}")
                self._set_mode(target, "(GCS loss failsafe)")

    # ------------------------------------------------------------------ guidance
    def _goto(self, n: float, e: float, alt: float, speed: float) -> tuple[float, float, float]:
        """Own-velocity command towards a point (compensating the estimated wind)."""
        k = self.kin
        g = self.settings.position_gain_1_s
        dn, de = n - k.north_m, e - k.east_m
        dist = math.hypot(dn, de)
        v = min(speed, g * dist)
        if dist > 1e-6:
            vn, ve = dn / dist * v, de / dist * v
        else:
            vn = ve = 0.0
        if k.response is None:  # an autopilot's response rejects the wind itself
            vn -= self._wind_est[0]
            ve -= self._wind_est[1]
        vd = -g * (alt - k.alt_m)
        return (vn, ve, vd)

    def _guidance(self) -> tuple[float, float, float]:
        k = self.kin
        lim = k.limits
        mode = self.mode
        if not self.armed:
            return (0.0, 0.0, 0.0)
        if mode == Mode.MANUAL:
            return (0.0, 0.0, 0.0)
        if mode in (Mode.HOLD, Mode.POSCTL):
            return self._goto(*self._hold, speed=self.cruise_speed_m_s)
        if mode == Mode.TAKEOFF:
            n, e, alt = self._hold
            cmd = self._goto(n, e, alt, speed=self.cruise_speed_m_s)
            if k.alt_m >= alt - 0.3:
                self._set_mode(Mode.HOLD, "(takeoff done)")
                self._hold = (n, e, alt)  # hold at the take-off altitude, not 0.3 m below
            return (cmd[0], cmd[1], min(cmd[2], -0.5) if k.on_ground else cmd[2])
        if mode == Mode.LAND:
            if k.on_ground:
                return (0.0, 0.0, 0.0)
            n, e, _ = self._hold
            cmd = self._goto(n, e, k.alt_m, speed=self.cruise_speed_m_s)
            return (cmd[0], cmd[1], lim.max_descent_m_s)
        if mode == Mode.RTL:
            rtl_alt = self.settings.rtl_alt_m
            if self._rtl_phase == "climb":
                if k.alt_m >= rtl_alt - 0.5 or k.on_ground:
                    self._rtl_phase = "return"
                return self._goto(k.north_m, k.east_m, rtl_alt, speed=self.cruise_speed_m_s)
            if self._rtl_phase == "return":
                if math.hypot(k.north_m, k.east_m) < self.settings.acceptance_radius_m:
                    self._rtl_phase = "land"
                return self._goto(
                    0.0, 0.0, max(k.alt_m, rtl_alt - 1.0), speed=self.cruise_speed_m_s
                )
            if k.on_ground:
                return (0.0, 0.0, 0.0)
            cmd = self._goto(0.0, 0.0, k.alt_m, speed=self.cruise_speed_m_s)
            return (cmd[0], cmd[1], lim.max_descent_m_s)
        if mode == Mode.MISSION:
            target = self._mission_step()
            if target is None:
                if k.on_ground:
                    return (0.0, 0.0, 0.0)
                return self._goto(*self._hold, speed=self.cruise_speed_m_s)
            n, e, alt = target
            if alt < 0:  # landing phase of NAV_LAND / RTL item
                cmd = self._goto(n, e, k.alt_m, speed=self.cruise_speed_m_s)
                return (cmd[0], cmd[1], lim.max_descent_m_s)
            if k.alt_m < 2.0 and alt > k.alt_m + 1.0:
                # Climb out vertically before heading off (PX4 takes off to a safe height).
                return self._goto(k.north_m, k.east_m, alt, speed=self.cruise_speed_m_s)
            if self._run.leg and self._run.reached_at_s is None and self._legs is not None:
                gn, ge, _ = k.ground_velocity()
                vn, ve = self._legs.step(
                    self._dt_s, (k.north_m, k.east_m), (gn, ge), self.cruise_speed_m_s
                )
                return (vn, ve, -self.settings.position_gain_1_s * (alt - k.alt_m))
            return self._goto(n, e, alt, speed=self.cruise_speed_m_s)
        if mode == Mode.OFFBOARD:
            self._passive_drift_check()
            sp = self._sp
            if sp.pos is not None:
                n, e, d = sp.pos
                cmd = self._goto(n, e, -d, speed=self.cruise_speed_m_s)
                if sp.vel is not None:
                    cmd = (cmd[0] + sp.vel[0], cmd[1] + sp.vel[1], cmd[2] + sp.vel[2])
                return cmd
            if sp.vel is not None:
                # eq. 1: p_dot = v + W, no wind compensation (or the plant's own, see _goto)
                return sp.vel
            return (0.0, 0.0, 0.0)
        return (0.0, 0.0, 0.0)

    def _battery_step(self, now_s: float, dt_s: float) -> None:
        """Drain while armed; disarmed on the ground, a charging pad fills it steadily (empty to
        full in charge_s) and a crew swaps it for a full one after battery_swap_s."""
        s = self.settings
        if self.armed:
            self._battery = max(0.0, self._battery - dt_s / s.endurance_s)
            self._ground_since_s = None
        elif self.kin.on_ground:
            if s.charge_s > 0:
                self._battery = min(1.0, self._battery + dt_s / s.charge_s)
            if self._ground_since_s is None:
                self._ground_since_s = now_s
            elif (
                s.battery_swap_s > 0
                and self._battery < 1.0
                and now_s - self._ground_since_s >= s.battery_swap_s
            ):
                self._battery = 1.0
                self._statustext(M.MAV_SEVERITY_INFO, "Battery swapped")

    # ------------------------------------------------------------------ the step
    def step(self, now_s: float, dt_s: float) -> None:
        """Advance the vehicle to now_s (one physics step of dt_s) and emit due telemetry."""
        self.now_s = now_s
        self._dt_s = dt_s
        self.store.tick(now_s)
        self._failsafes()
        cmd = self._guidance()
        k = self.kin
        was_in_air = self.in_air
        k.step(dt_s, *cmd, motors_on=self.armed)
        if was_in_air and k.on_ground:
            self._statustext(M.MAV_SEVERITY_INFO, "Landed")
            self._land_since_s = now_s
        self._auto_disarm()
        # Autopilot's wind estimate: low-passed true wind (what an EKF would converge to).
        a = 1.0 - math.exp(-dt_s / self.settings.wind_estimate_tau_s)
        wn, we = k.wind_n_e()
        self._wind_est = (
            self._wind_est[0] + (wn - self._wind_est[0]) * a,
            self._wind_est[1] + (we - self._wind_est[1]) * a,
        )
        self._battery_step(now_s, dt_s)
        gn, ge, _ = k.ground_velocity()
        if math.hypot(gn, ge) > 0.5:
            self._yaw_rad = math.atan2(ge, gn)
        landed = self._landed_state()
        if landed != self._last_landed_state:
            # Report take-off/landing transitions at once, not at the next 1 Hz message.
            self._last_landed_state = landed
            self._emit(M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE)
        self._emit_due(now_s)
        period_s = self.settings.timesync_period_s
        if period_s > 0 and self._gcs_last_s is not None and now_s >= self._timesync_due_s:
            self._timesync_due_s = now_s + period_s
            self._send(M.MAVLink_timesync_message(0, int(now_s * 1e9)))

    def _auto_disarm(self) -> None:
        if not (self.armed and self.kin.on_ground and self._land_since_s is not None):
            return
        if not self.settings.land_detect:
            return
        landing = (
            self.mode in (Mode.LAND, Mode.RTL)
            or (self.mode == Mode.MISSION and self._run.phase == "descend")
            or self._mission_complete
        )
        if landing and self.now_s - self._land_since_s >= self.settings.auto_disarm_after_land_s:
            self._land_since_s = None
            self._disarm("Disarmed (landed)")

    # ------------------------------------------------------------------ telemetry
    def _emit_due(self, now_s: float) -> None:
        for mid, interval in self._intervals.items():
            if interval is None:
                continue
            due = self._next_due.get(mid)
            if due is None or now_s + 1e-9 >= due:
                self._emit(mid)
                nxt = (due if due is not None else now_s) + interval
                self._next_due[mid] = nxt if nxt > now_s else now_s + interval

    def _emit(self, msgid: int) -> None:
        builder = self._builders.get(msgid)
        if builder is None:
            return
        try:
            msg = builder(self)
        except (ValueError, OverflowError, ArithmeticError) as exc:
            self.counters.handler_errors += 1
            _log.warning("sysid %d: cannot build message %d: %s", self.settings.sysid, msgid, exc)
            return
        self._send(msg)

    def _send_heartbeat(self) -> None:
        self._emit(M.MAVLINK_MSG_ID_HEARTBEAT)

    def _boot_ms(self) -> int:
        return int(self.now_s * 1000) & 0xFFFFFFFF

    def _b_heartbeat(self) -> Any:
        base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if self.armed:
            base |= M.MAV_MODE_FLAG_SAFETY_ARMED
        if self.mode != Mode.MANUAL:
            base |= M.MAV_MODE_FLAG_STABILIZE_ENABLED | M.MAV_MODE_FLAG_GUIDED_ENABLED
        if self.mode in (Mode.MISSION, Mode.HOLD, Mode.RTL, Mode.LAND, Mode.TAKEOFF):
            base |= M.MAV_MODE_FLAG_AUTO_ENABLED
        if self.mode in (Mode.MANUAL, Mode.POSCTL):
            base |= M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
        status = M.MAV_STATE_ACTIVE if self.armed else M.MAV_STATE_STANDBY
        autopilot = M.MAV_AUTOPILOT_PX4 if self._px4 else M.MAV_AUTOPILOT_ARDUPILOTMEGA
        return M.MAVLink_heartbeat_message(
            M.MAV_TYPE_QUADROTOR, autopilot, base, self.custom_mode, status, 3
        )

    def _b_sys_status(self) -> Any:
        sensors = (
            M.MAV_SYS_STATUS_SENSOR_3D_GYRO
            | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL
            | M.MAV_SYS_STATUS_SENSOR_3D_MAG
            | M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
            | M.MAV_SYS_STATUS_SENSOR_GPS
            | M.MAV_SYS_STATUS_AHRS
            | M.MAV_SYS_STATUS_SENSOR_BATTERY
        )
        mv = int(14000 + 2800 * self._battery)
        return M.MAVLink_sys_status_message(
            sensors, sensors, sensors, 200, mv, 500, int(self._battery * 100), 0, 0, 0, 0, 0, 0
        )

    def _b_extended_sys_state(self) -> Any:
        return M.MAVLink_extended_sys_state_message(
            M.MAV_VTOL_STATE_UNDEFINED, self._landed_state()
        )

    def _landed_state(self) -> int:
        if self.kin.on_ground and (self.settings.land_detect or not self.armed):
            landed = M.MAV_LANDED_STATE_ON_GROUND
        elif self.mode == Mode.TAKEOFF:
            landed = M.MAV_LANDED_STATE_TAKEOFF
        elif self.mode == Mode.LAND or (self.mode == Mode.RTL and self._rtl_phase == "land"):
            landed = M.MAV_LANDED_STATE_LANDING
        else:
            landed = M.MAV_LANDED_STATE_IN_AIR
        return int(landed)

    def _lat_lon_e7(self, n: float, e: float) -> tuple[int, int]:
        lat, lon = self.plane.to_lat_lon(n, e)
        return round(lat * 1e7), round(lon * 1e7)

    def _b_global_position_int(self) -> Any:
        n, e, d = self.kin.measured_position()
        lat, lon = self._lat_lon_e7(n, e)
        vn, ve, vd = self.kin.ground_velocity()
        hdg = int(math.degrees(self._yaw_rad) % 360 * 100) % 36000
        return M.MAVLink_global_position_int_message(
            self._boot_ms(),
            lat,
            lon,
            round((self.plane.alt_m - d) * 1000),
            round(-d * 1000),
            round(vn * 100),
            round(ve * 100),
            round(vd * 100),
            hdg,
        )

    def _b_local_position_ned(self) -> Any:
        n, e, d = self.kin.measured_position()
        vn, ve, vd = self.kin.ground_velocity()
        return M.MAVLink_local_position_ned_message(self._boot_ms(), n, e, d, vn, ve, vd)

    def _b_attitude(self) -> Any:
        k = self.kin
        c, s = math.cos(self._yaw_rad), math.sin(self._yaw_rad)
        yaw = math.atan2(s, c)
        accel = k.thrust_accel_n_e()
        if accel is None:
            # Tilt roughly proportional to airspeed (a multicopter leans into its motion).
            fwd = k.vn_m_s * c + k.ve_m_s * s
            right = -k.vn_m_s * s + k.ve_m_s * c
            return M.MAVLink_attitude_message(
                self._boot_ms(), 0.03 * right, -0.03 * fwd, yaw, 0.0, 0.0, 0.0
            )
        # The autopilot's response: the tilt whose thrust gives that horizontal acceleration
        # (acos(cos roll cos pitch) = atan(|a| / g) exactly).
        a_fwd = accel[0] * c + accel[1] * s
        a_right = -accel[0] * s + accel[1] * c
        pitch = -math.atan2(a_fwd, _G_M_S2)
        roll = math.atan2(a_right, math.hypot(_G_M_S2, a_fwd))
        return M.MAVLink_attitude_message(self._boot_ms(), roll, pitch, yaw, 0.0, 0.0, 0.0)

    def _b_gps_raw_int(self) -> Any:
        n, e, d = self.kin.measured_position()
        lat, lon = self._lat_lon_e7(n, e)
        vn, ve, _ = self.kin.ground_velocity()
        cog = int(math.degrees(math.atan2(ve, vn)) % 360 * 100) % 36000
        return M.MAVLink_gps_raw_int_message(
            int(self.now_s * 1e6),
            M.GPS_FIX_TYPE_3D_FIX,
            lat,
            lon,
            round((self.plane.alt_m - d) * 1000),
            80,
            120,
            round(math.hypot(vn, ve) * 100),
            cog,
            14,
        )

    def _b_battery_status(self) -> Any:
        mv = int(14000 + 2800 * self._battery)
        cells = [mv // 4] * 4 + [65535] * 6
        return M.MAVLink_battery_status_message(
            0,
            M.MAV_BATTERY_FUNCTION_ALL,
            M.MAV_BATTERY_TYPE_LIPO,
            2500,
            cells,
            1500 if self.armed else 0,
            -1,
            -1,
            int(self._battery * 100),
            int(self._battery * self.settings.endurance_s),
        )

    def _b_mission_current(self) -> Any:
        items = self.store.items(0)
        total = len(items)
        if not self._nav_items():
            state = M.MISSION_STATE_NO_MISSION
        elif self._mission_complete:
            state = M.MISSION_STATE_COMPLETE
        elif self.mode == Mode.MISSION and self._mission_started:
            state = M.MISSION_STATE_ACTIVE
        elif self._mission_started:
            state = M.MISSION_STATE_PAUSED
        else:
            state = M.MISSION_STATE_NOT_STARTED
        in_mission = 1 if self.mode == Mode.MISSION else 0
        seq = min(self.mission_current, max(total - 1, 0)) if total else 0
        if self._mission_complete:
            seq = total  # PX4 reports seq == total once the mission is done
        return M.MAVLink_mission_current_message(seq & 0xFFFF, total & 0xFFFF, state, in_mission)

    def _b_home_position(self) -> Any:
        p = self.plane
        return M.MAVLink_home_position_message(
            round(p.lat_deg * 1e7),
            round(p.lon_deg * 1e7),
            round(p.alt_m * 1000),
            0.0,
            0.0,
            0.0,
            [1.0, 0.0, 0.0, 0.0],
            0.0,
            0.0,
            0.0,
            int(self.now_s * 1e6),
        )

    def _b_vfr_hud(self) -> Any:
        k = self.kin
        vn, ve, vd = k.ground_velocity()
        hdg = int(math.degrees(self._yaw_rad) % 360)
        return M.MAVLink_vfr_hud_message(
            math.hypot(k.vn_m_s, k.ve_m_s),
            math.hypot(vn, ve),
            hdg,
            50 if self.armed else 0,
            self.plane.alt_m + k.alt_m,
            -vd,
        )

    def _b_autopilot_version(self) -> Any:
        # Version 1.15.0 release (PX4) / 4.5.0 (ArduCopter), FIRMWARE_VERSION_TYPE_OFFICIAL.
        major, minor = (1, 15) if self._px4 else (4, 5)
        sw = (major << 24) | (minor << 16) | 255
        return M.MAVLink_autopilot_version_message(
            _CAPABILITIES,
            sw,
            0,
            0,
            0,
            [0] * 8,
            [0] * 8,
            [0] * 8,
            0x1209,
            0x5741,
            0x5348_0000_0000 + self.settings.sysid,
            [0] * 18,
        )

    def _b_system_time(self) -> Any:
        return M.MAVLink_system_time_message(
            int((self._boot_unix_s + self.now_s) * 1e6), self._boot_ms()
        )

    _builders: ClassVar[dict[int, Callable[[Autopilot], Any]]] = {
        M.MAVLINK_MSG_ID_HEARTBEAT: _b_heartbeat,
        M.MAVLINK_MSG_ID_SYS_STATUS: _b_sys_status,
        M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: _b_extended_sys_state,
        M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: _b_global_position_int,
        M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: _b_local_position_ned,
        M.MAVLINK_MSG_ID_ATTITUDE: _b_attitude,
        M.MAVLINK_MSG_ID_GPS_RAW_INT: _b_gps_raw_int,
        M.MAVLINK_MSG_ID_BATTERY_STATUS: _b_battery_status,
        M.MAVLINK_MSG_ID_MISSION_CURRENT: _b_mission_current,
        M.MAVLINK_MSG_ID_HOME_POSITION: _b_home_position,
        M.MAVLINK_MSG_ID_VFR_HUD: _b_vfr_hud,
        M.MAVLINK_MSG_ID_AUTOPILOT_VERSION: _b_autopilot_version,
        M.MAVLINK_MSG_ID_SYSTEM_TIME: _b_system_time,
    }


def _default_store_factory(settings: AutopilotSettings) -> StoreFactory:
    """Factory building sitl_harness.mission_store.MissionStore for these settings."""

    def make(
        send: Callable[[Any], None],
        home: Callable[[], tuple[int, int, float]],
        on_set_current: Callable[[int], bool],
        on_mission_changed: Callable[[int], None],
    ) -> MissionStoreLike:
        from sitl_harness import mission_store

        config = mission_store.MissionStoreConfig.for_flavour(
            settings.flavour,
            capacity_items=settings.mission_capacity_items,
            ready_after_s=settings.mission_ready_s,
        )
        store: MissionStoreLike = mission_store.MissionStore(
            config,
            sysid=settings.sysid,
            compid=settings.compid,
            send=send,
            home=home,
            on_set_current=on_set_current,
            on_mission_changed=on_mission_changed,
        )
        return store

    return make


def _setpoint_velocity(msg: Any, mask: int) -> tuple[tuple[float, float, float] | None, bool]:
    """The velocity of a SET_POSITION_TARGET_* message (None when masked out), and whether the
    message is acceptable so far (a used velocity must be finite)."""
    if mask & _IGNORE_VEL:
        return None, True
    if not _finite(msg.vx, msg.vy, msg.vz):
        return None, False
    return (float(msg.vx), float(msg.vy), float(msg.vz)), True


def describe_modes(flavour: str) -> Sequence[tuple[str, int]]:
    """(mode name, custom_mode) pairs of a flavour, for docs and tests."""
    if flavour == "px4":
        return [(m.value, px4_custom_mode(*PX4_MODES[m])) for m in Mode]
    return [(m.value, AP_MODES[m]) for m in Mode if m in AP_MODES]
