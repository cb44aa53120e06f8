"""What the vehicle says it is, sans I/O: its mode, arming, landed state, position and clock, as
its messages report them, and the questions the flight asks of them.

`VehicleState` is fed the vehicle's messages (`on_heartbeat`, `on_position`, ...) with the
link's clock where one is needed; it never sends, sleeps or reads a clock. The flight
(`gcs.flight.fly`) decides what to do; this says what is. Unit tests: tests/unit/test_vehicle.py.

Modes: PX4 puts (main, sub) in the custom mode's bytes 2 and 3; ArduCopter a mode number
(docs/architecture.md, "The simulator's contract").
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

from gcs.core.frames import NorthEast

__all__ = [
    "AP_AUTO",
    "AP_GUIDED",
    "AP_LAND",
    "AP_LOITER",
    "PX4_HOLD",
    "PX4_LAND",
    "PX4_MISSION",
    "PX4_OFFBOARD",
    "STILL_M_S",
    "VehicleState",
]

# PX4 (main, sub) custom modes; ArduCopter mode numbers.
PX4_OFFBOARD = (6, 0)
PX4_HOLD = (4, 3)
PX4_MISSION = (4, 4)
PX4_LAND = (4, 6)
AP_GUIDED = 4
AP_LOITER = 5
AP_AUTO = 3
AP_LAND = 9
#: Ground speed under this (and altitude under ground_alt_m) counts as sitting still, m/s.
STILL_M_S = 0.3
_ARMED = int(mavlink2.MAV_MODE_FLAG_SAFETY_ARMED)
_ON_GROUND = int(mavlink2.MAV_LANDED_STATE_ON_GROUND)
# STATUSTEXT of a vehicle that will not arm yet (ArduPilot "PreArm: ..." / "Arm: ...", PX4
# "Preflight Fail: ...").
_PREARM_PREFIXES = ("PreArm:", "Arm:", "Preflight Fail", "Preflight fail")


@dataclass(slots=True)
class VehicleState:
    """The vehicle as its messages say it is (times: ``t_s`` and its kin on the vehicle's
    clock, ``*_clock_s`` on the link's)."""

    flavour: str = "px4"  # "px4" | "ardupilot"
    compid: int = 1
    custom_mode: int | None = None
    armed: bool = False
    landed_state: int | None = None  # EXTENDED_SYS_STATE, once it sends one
    t_s: float | None = None  # vehicle time of the last position
    pos_n_e_m: NorthEast | None = None
    alt_m: float = 0.0  # above home
    amsl_m: float = 0.0
    ground_speed_m_s: float = 0.0  # horizontal
    position_step_s: float = 0.0  # vehicle time between the last two positions
    still_since_t_s: float | None = None  # vehicle time since it sits low and still
    heartbeats: int = 0
    last_heartbeat_clock_s: float | None = None
    heartbeat_gap_s: float = 0.0  # between the last two heartbeats, link clock
    mission_seq: int | None = None  # MISSION_CURRENT.seq, once it sends one
    param_values: dict[str, float] = field(default_factory=dict)  # PARAM_VALUEs heard
    arm_refusals: list[str] = field(default_factory=list)  # its pre-arm reasons, each once

    # ---- messages ----

    def on_heartbeat(self, msg: Any, clock_s: float) -> None:
        """A HEARTBEAT of the vehicle's autopilot component, received at ``clock_s``."""
        if self.last_heartbeat_clock_s is not None:
            self.heartbeat_gap_s = clock_s - self.last_heartbeat_clock_s
        self.last_heartbeat_clock_s = clock_s
        self.heartbeats += 1
        self.custom_mode = int(msg.custom_mode)
        self.armed = bool(int(msg.base_mode) & _ARMED)

    def on_position(
        self, msg: Any, to_local: Callable[[float, float], NorthEast], ground_alt_m: float
    ) -> bool:
        """A GLOBAL_POSITION_INT; `to_local` (lat, lon degrees -> the plan's frame). False, and
        nothing changed, for a duplicate or reordered one (not newer than the last)."""
        t = int(msg.time_boot_ms) / 1000.0
        if self.t_s is not None and t <= self.t_s:
            return False
        self.position_step_s = t - self.t_s if self.t_s is not None else 0.0
        self.t_s = t
        self.pos_n_e_m = to_local(msg.lat / 1e7, msg.lon / 1e7)
        self.alt_m = msg.relative_alt / 1000.0
        self.amsl_m = msg.alt / 1000.0
        self.ground_speed_m_s = math.hypot(msg.vx, msg.vy) / 100.0
        speed_m_s = math.hypot(self.ground_speed_m_s, msg.vz / 100.0)
        if not (self.alt_m < ground_alt_m and speed_m_s < STILL_M_S):
            self.still_since_t_s = None
        elif self.still_since_t_s is None:
            self.still_since_t_s = t
        return True

    def on_param_value(self, msg: Any) -> None:
        """A PARAM_VALUE (its name as text or bytes, NUL-padded)."""
        name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode()
        self.param_values[name.rstrip("\0")] = float(msg.param_value)

    def on_statustext(self, msg: Any) -> str | None:
        """A STATUSTEXT: its text, to be noted; None for a pre-arm refusal heard before (a
        vehicle repeats those every few seconds)."""
        # pymavlink decodes the text as ASCII; its raw bytes keep a UTF-8 one (ArduPilot's
        # degree sign), which would not survive a round trip through that str.
        raw = getattr(msg, "_text_raw", None)
        if isinstance(raw, (bytes, bytearray)):
            text = bytes(raw).split(b"\0", 1)[0].decode("utf-8", "replace")
        else:
            text = str(msg.text).split("\0", 1)[0]
        if text.startswith(_PREARM_PREFIXES):
            if text in self.arm_refusals:
                return None
            self.arm_refusals.append(text)
        return text

    # ---- questions ----

    def mode_is(self, px4: tuple[int, int], ap: int) -> bool:
        """In PX4 mode (main, sub) (sub 0: any sub mode) or ArduCopter mode ``ap``."""
        m = self.custom_mode
        if m is None:
            return False
        if self.flavour == "ardupilot":
            return m == ap
        return ((m >> 16) & 0xFF, (m >> 24) & 0xFF) == px4 or (
            px4[1] == 0 and (m >> 16) & 0xFF == px4[0]
        )

    def in_offboard(self) -> bool:
        """OFFBOARD (PX4) / GUIDED (ArduCopter)."""
        return self.mode_is(PX4_OFFBOARD, AP_GUIDED)

    def in_mission(self) -> bool:
        """AUTO.MISSION (PX4) / AUTO (ArduCopter)."""
        return self.mode_is(PX4_MISSION, AP_AUTO)

    def in_land(self) -> bool:
        """AUTO.LAND (PX4) / LAND (ArduCopter)."""
        return self.mode_is(PX4_LAND, AP_LAND)

    def mode_name(self) -> str:
        """The mode for a message to the operator."""
        m = self.custom_mode
        if m is None:
            return "unknown"
        if self.flavour == "ardupilot":
            return f"ArduPilot mode {m}"
        return f"PX4 mode {(m >> 16) & 0xFF}.{(m >> 24) & 0xFF} ({m})"

    def airborne(self, alt_tolerance_m: float) -> bool:
        """Armed, above ``alt_tolerance_m`` and not reported on the ground."""
        return self.armed and self.alt_m > alt_tolerance_m and self.landed_state != _ON_GROUND

    def on_ground(self, ground_still_s: float) -> bool:
        """Landed: the vehicle says so, or it is disarmed at the water, or it has sat low and
        still for ``ground_still_s`` (ArduCopter in ground wind may never report a landing)."""
        if self.landed_state == _ON_GROUND or (self.alt_m < 0.2 and not self.armed):
            return True
        still = self.still_since_t_s
        return still is not None and (self.t_s or still) - still >= ground_still_s

    def landed(self) -> bool:
        """EXTENDED_SYS_STATE says on the ground (on the water, for a sample)."""
        return self.landed_state == _ON_GROUND
