"""One pond sample at a sample way-point, sans I/O: the altitude setpoint's ramp, the dwell
counted in place, and what is recorded of it.

`SampleVisit` is fed the vehicle's positions (`observe`, vehicle seconds) and asked for the next
altitude setpoint (`step_altitude`); the flight (`gcs.flight.fly`) sends the setpoints and
decides when each step of the sample is done. Unit tests: tests/unit/test_sample.py.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

from gcs.core.frames import NorthEast

__all__ = ["PondSample", "SampleVisit"]


@dataclass(frozen=True, slots=True)
class PondSample:
    """One sample taken at a sample way-point (vehicle seconds; errors to the point, metres)."""

    index: int  # into FlyPlan.waypoints_n_e_m
    start_t_s: float  # the controller reached the point: tracking stopped
    dwell_start_t_s: float  # hover: within tolerance of the sample altitude; land: on the water
    end_t_s: float  # back at the plan's altitude
    held_s: float  # dwell counted: within the sample tolerance (hover) / on the water (land)
    complete: bool  # held_s reached the plan's dwell_s
    alt_m: float  # mean altitude during the dwell (above home)
    max_alt_error_m: float  # largest |altitude - sample altitude| during the dwell
    rms_error_m: float  # horizontal distance to the point during the dwell
    max_error_m: float


@dataclass(slots=True)
class SampleVisit:
    """The sample being taken at way-point ``index`` (its point, also as MAVLink's 1e-7 deg)."""

    index: int
    point_n_e_m: NorthEast
    lat_e7: int
    lon_e7: int
    start_t_s: float
    alt_sp_m: float  # altitude setpoint, moved towards goal_alt_m at the plan's climb rate
    goal_alt_m: float
    streaming: bool = True  # position setpoints at the point (not while landing or on water)
    observed: bool = False  # AUTO: the vehicle's own sample, watched (its dwell: once in place)
    landing: bool = False  # LAND is our command (landing to sample), not an operator's
    dwell_start_t_s: float | None = None
    dwelling: bool = False
    held_s: float = 0.0
    errors_m: list[float] = field(default_factory=list)  # during the dwell
    alts_m: list[float] = field(default_factory=list)

    def error_m(self, position_n_e_m: NorthEast) -> float:
        """Horizontal distance from the point, metres."""
        return math.dist(position_n_e_m, self.point_n_e_m)

    def observe(
        self,
        t_s: float,
        position_n_e_m: NorthEast,
        alt_m: float,
        in_place: Callable[[float], bool],
        step_s: float,
        stall_s: float,
    ) -> None:
        """A position at vehicle time ``t_s``, ``step_s`` after the one before; `in_place`
        (error to the point, m) says whether the sample is being taken there. While dwelling,
        the error and altitude are kept and time in place counted, a step longer than
        ``stall_s`` as ``stall_s`` (a gap in the positions, not time seen there). An observed
        visit (AUTO) starts its dwell once in place."""
        err = self.error_m(position_n_e_m)
        inside = in_place(err)
        if self.observed and not self.dwelling and inside:
            self.dwelling, self.dwell_start_t_s = True, t_s
        if self.dwelling:
            self.errors_m.append(err)
            self.alts_m.append(alt_m)
            if inside:
                self.held_s += min(step_s, stall_s)

    def step_altitude(self, climb_m_s: float, dt_s: float) -> float:
        """Move the altitude setpoint one step of ``dt_s`` at ``climb_m_s`` nearer the goal;
        the vertical speed to feed forward, m/s down (NED), 0 once there."""
        room_m = climb_m_s * dt_s
        to_go_m = self.goal_alt_m - self.alt_sp_m
        self.alt_sp_m += min(max(to_go_m, -room_m), room_m)
        return 0.0 if abs(to_go_m) <= room_m else -math.copysign(climb_m_s, to_go_m)

    def record(self, end_t_s: float, dwell_s: float, sample_alt_m: float) -> PondSample:
        """The sample as taken, ending at ``end_t_s`` (complete when ``dwell_s`` was held; the
        altitude error against ``sample_alt_m``). Never in place (watched in AUTO): the dwell
        starts and ends at the end, with NaN errors."""
        if self.dwell_start_t_s is None:
            self.dwell_start_t_s = end_t_s
        errs, alts = self.errors_m or [math.nan], self.alts_m or [math.nan]
        return PondSample(
            self.index,
            self.start_t_s,
            self.dwell_start_t_s,
            end_t_s,
            self.held_s,
            self.held_s >= dwell_s,
            sum(alts) / len(alts),
            max(abs(a - sample_alt_m) for a in alts),
            math.sqrt(sum(e * e for e in errs) / len(errs)),
            max(errs),
        )
