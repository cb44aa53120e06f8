"""The offboard setpoint stream of one vehicle, sans I/O: the messages, and their statistics.

`SetpointStream` builds each setpoint (velocity only, or a global position target with
velocity feed-forward), stamped with the vehicle time of the position it answers, and is told
of each one sent (`sent`): the gaps between them on our own clock (a gap longer than the
vehicle's failsafe, handed to `gcs.flight.modechange.GapWatch`), and how late each leaves after
the position it answers. It never sends or reads a clock. Unit tests:
tests/unit/test_setpoints.py.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

from gcs.flight.modechange import GapWatch

__all__ = ["POSITION_ONLY", "POSITION_VELOCITY", "VELOCITY_ONLY", "SetpointStream"]

Vec2 = tuple[float, float]  # (north, east) m/s
# type_mask bits (POSITION_TARGET_TYPEMASK): ignore position 0-2, velocity 3-5, acceleration
# 6-8, yaw 10, yaw rate 11.
VELOCITY_ONLY = 0x7 | 0x1C0 | 0x400 | 0x800
POSITION_VELOCITY = 0x1C0 | 0x400 | 0x800  # position with velocity feed-forward
POSITION_ONLY = POSITION_VELOCITY | 0x38


@dataclass(slots=True)
class SetpointStream:
    """Setpoints to (``sysid``, ``compid``) answering positions at ``rate_hz``."""

    sysid: int
    compid: int
    rate_hz: float
    gaps: GapWatch
    count: int = 0  # sent
    late: int = 0  # left more than one position period later than the quickest
    max_gap_s: float = 0.0  # between two, on our own clock
    last_own_s: float | None = None  # when the last one left, our own clock (None: paused)
    min_delay_s: float = math.inf  # from the vehicle's stamp to our send: transport latency

    def velocity(self, t_s: float, v_n_e_m_s: Vec2, vz_m_s: float) -> Any:
        """SET_POSITION_TARGET_LOCAL_NED, velocity only, answering the position stamped t_s."""
        return mavlink2.MAVLink_set_position_target_local_ned_message(
            _stamp_ms(t_s),
            self.sysid,
            self.compid,
            mavlink2.MAV_FRAME_LOCAL_NED,
            VELOCITY_ONLY,
            0.0,
            0.0,
            0.0,
            v_n_e_m_s[0],
            v_n_e_m_s[1],
            vz_m_s,
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
        )

    def global_target(
        self,
        t_s: float,
        mask: int,
        lat_e7: int,
        lon_e7: int,
        alt_m: float,
        v_n_e_m_s: Vec2,
        vz_m_s: float,
    ) -> Any:
        """SET_POSITION_TARGET_GLOBAL_INT (altitude above home), answering the position
        stamped t_s; `mask` says which of position and velocity the vehicle is to use."""
        return mavlink2.MAVLink_set_position_target_global_int_message(
            _stamp_ms(t_s),
            self.sysid,
            self.compid,
            mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
            mask,
            lat_e7,
            lon_e7,
            alt_m,
            v_n_e_m_s[0],
            v_n_e_m_s[1],
            vz_m_s,
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
        )

    def sent(self, t_s: float, clock_s: float, own_s: float, position_step_s: float) -> str | None:
        """One setpoint answering the position stamped ``t_s`` left at ``clock_s`` (the link's
        clock) and ``own_s`` (our own, which shows our pauses in full); the position came
        ``position_step_s`` after the one before. A note when the gap before it was long enough
        to trip the vehicle (`GapWatch.sent`), else None."""
        self.count += 1
        note = None
        if self.last_own_s is not None:
            gap_s = own_s - self.last_own_s
            self.max_gap_s = max(self.max_gap_s, gap_s)
            note = self.gaps.sent(gap_s, clock_s, position_step_s)
        self.last_own_s = own_s
        delay_s = clock_s - t_s
        self.min_delay_s = min(self.min_delay_s, delay_s)
        if delay_s - self.min_delay_s > 1.0 / self.rate_hz:
            self.late += 1
        return note

    def pause(self) -> None:
        """The stream stops on purpose (a landing to sample): the gap until the next one is no
        stall."""
        self.last_own_s = None


def _stamp_ms(t_s: float) -> int:
    """A vehicle time as MAVLink's uint32 time_boot_ms (it wraps after 49.7 days)."""
    return int(t_s * 1000) & 0xFFFFFFFF
