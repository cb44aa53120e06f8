"""AUTO's way-point navigation on an autopilot plant: a target point moving along the leg.

ArduCopter's AUTO (AC_WPNav) and PX4's missions do not steer at the next way-point: a target
point moves along the leg from the previous way-point to the next and the position controller
follows it, so the vehicle holds the line. `LegFollower` does the same for the simulator's
autopilot plants (docs/plant.md, "AUTO"):

- the target's speed along the leg changes with acceleration and jerk limits (ArduCopter's
  WPNAV_ACCEL 2.5 m/s^2 and WPNAV_JERK 1 m/s^3 by default) up to ``speed_m_s``, and comes down
  in time to arrive at the corner speed: full speed where the next leg goes straight on, the
  speed whose change of direction is 1 m/s where it turns, 0 at a turn of 90 deg or more, at
  the last way-point, or before a hold;
- its progress is slowed to what the vehicle achieves (AC_WPNav's ``track_scaler_dt``:
  ``0.05 + (vehicle speed along the leg - gain * target lead) / target speed``, within 0..1), so
  in a head-wind, or while the vehicle is lean-limited, the target waits for the vehicle
  instead of running ahead;
- the command is the target's velocity plus ``gain_1_s`` times the position error;
- the leg is done when the target is at its end, and, unless it goes straight on (corner speed
  above 0), the vehicle within the acceptance radius.

Vectors are (north, east) metres and m/s in the simulator's local frame.
"""

from __future__ import annotations

import math

__all__ = ["LegFollower", "braking_distance_m", "corner_speed_m_s"]

Vec2 = tuple[float, float]
#: ArduCopter's defaults for AUTO's path: WPNAV_ACCEL (m/s^2) and WPNAV_JERK (m/s^3).
WPNAV_ACCEL_M_S2 = 2.5
WPNAV_JERK_M_S3 = 1.0
#: The most a corner may change the target's velocity (m/s).
CORNER_DV_M_S = 1.0


def braking_distance_m(
    v_m_s: float, v_end_m_s: float, accel_m_s2: float, jerk_m_s3: float
) -> float:
    """Distance (m) to slow from v_m_s to v_end_m_s with a jerk-limited, symmetric deceleration
    of at most accel_m_s2 (0 if v_m_s <= v_end_m_s)."""
    dv = v_m_s - v_end_m_s
    if dv <= 0.0:
        return 0.0
    if dv <= accel_m_s2 * accel_m_s2 / jerk_m_s3:
        t = 2.0 * math.sqrt(dv / jerk_m_s3)
    else:
        t = dv / accel_m_s2 + accel_m_s2 / jerk_m_s3
    return 0.5 * (v_m_s + v_end_m_s) * t


def corner_speed_m_s(origin: Vec2, corner: Vec2, after: Vec2 | None, speed_m_s: float) -> float:
    """Speed at ``corner`` (m/s) on the way from ``origin`` to ``after``: the speed at which
    turning the corner changes the velocity by at most ``CORNER_DV_M_S`` (our sharp corner's
    stand-in for AC_WPNav's corner rounding); 0 at a turn of 90 deg or more, or when nothing
    follows."""
    if after is None:
        return 0.0
    a = (corner[0] - origin[0], corner[1] - origin[1])
    b = (after[0] - corner[0], after[1] - corner[1])
    la, lb = math.hypot(*a), math.hypot(*b)
    if la < 1e-6 or lb < 1e-6:
        return 0.0
    cos_turn = (a[0] * b[0] + a[1] * b[1]) / (la * lb)
    if cos_turn <= 0.0:
        return 0.0
    half_sin = math.sqrt(max(0.0, (1.0 - cos_turn) / 2.0))  # sin(turn / 2)
    if half_sin < 1e-9:
        return speed_m_s
    return min(speed_m_s, CORNER_DV_M_S / (2.0 * half_sin))


class LegFollower:
    """The moving target of one vehicle's AUTO legs (see the module docstring)."""

    __slots__ = (
        "_dir",
        "_length_m",
        "_origin",
        "_progress_m",
        "_v_end_m_s",
        "accel_m_s2",
        "gain_1_s",
        "jerk_m_s3",
        "target_accel_m_s2",
        "target_speed_m_s",
    )

    def __init__(
        self,
        gain_1_s: float,
        accel_m_s2: float = WPNAV_ACCEL_M_S2,
        jerk_m_s3: float = WPNAV_JERK_M_S3,
    ) -> None:
        self.accel_m_s2 = accel_m_s2
        self.jerk_m_s3 = jerk_m_s3
        self.gain_1_s = gain_1_s
        self.target_speed_m_s = 0.0  # carried from leg to leg, as its rate of change
        self.target_accel_m_s2 = 0.0
        self._origin: Vec2 = (0.0, 0.0)
        self._dir: Vec2 = (0.0, 0.0)
        self._length_m = 0.0
        self._progress_m = 0.0
        self._v_end_m_s = 0.0

    def start(self, origin: Vec2, dest: Vec2, v_end_m_s: float, *, from_rest: bool) -> None:
        """A new leg from ``origin`` to ``dest``, to be left at ``v_end_m_s``; ``from_rest``:
        the target starts at 0 m/s (not going straight on from the previous leg)."""
        dn, de = dest[0] - origin[0], dest[1] - origin[1]
        length = math.hypot(dn, de)
        self._origin = origin
        self._dir = (dn / length, de / length) if length > 1e-6 else (0.0, 0.0)
        self._length_m = length
        self._progress_m = 0.0
        self._v_end_m_s = v_end_m_s
        if from_rest:
            self.target_speed_m_s = self.target_accel_m_s2 = 0.0

    @property
    def target_at_end(self) -> bool:
        """Whether the target has reached the leg's end."""
        return self._progress_m >= self._length_m - 1e-6

    @property
    def goes_straight_on(self) -> bool:
        """Whether the leg is left at a speed above 0 (no stop at its end)."""
        return self._v_end_m_s > 0.0

    def target(self) -> Vec2:
        """The target point (m)."""
        return (
            self._origin[0] + self._dir[0] * self._progress_m,
            self._origin[1] + self._dir[1] * self._progress_m,
        )

    def _speed_cap_m_s(self, speed_m_s: float) -> float:
        """The highest speed (m/s) from which the leg's end can still be met at its corner
        speed (bisection on `braking_distance_m`)."""
        left = max(self._length_m - self._progress_m, 0.0)
        v_end = min(self._v_end_m_s, speed_m_s)
        if braking_distance_m(speed_m_s, v_end, self.accel_m_s2, self.jerk_m_s3) <= left:
            return speed_m_s
        lo, hi = v_end, speed_m_s
        for _ in range(20):
            mid = 0.5 * (lo + hi)
            if braking_distance_m(mid, v_end, self.accel_m_s2, self.jerk_m_s3) <= left:
                lo = mid
            else:
                hi = mid
        return lo

    def _shape_speed(self, dt_s: float, v_cap_m_s: float) -> float:
        """Move the target speed towards v_cap_m_s within the acceleration and jerk limits (the
        acceleration wanted is the square-root law that stops exactly at v_cap_m_s)."""
        a_max, j = self.accel_m_s2, self.jerk_m_s3
        err = v_cap_m_s - self.target_speed_m_s
        a_want = math.copysign(min(a_max, math.sqrt(2.0 * j * abs(err))), err)
        a = self.target_accel_m_s2
        a += min(max(a_want - a, -j * dt_s), j * dt_s)
        v = self.target_speed_m_s + a * dt_s
        if (v - v_cap_m_s) * (self.target_speed_m_s - v_cap_m_s) < 0.0:  # crossed: land on it
            v, a = v_cap_m_s, 0.0
        self.target_speed_m_s = max(v, 0.0)
        self.target_accel_m_s2 = a
        return self.target_speed_m_s

    def step(self, dt_s: float, pos: Vec2, ground_vel: Vec2, speed_m_s: float) -> Vec2:
        """Move the target on by dt_s and return the velocity command (m/s, north/east) for a
        vehicle at ``pos`` (m) moving at ``ground_vel`` (m/s)."""
        v = self._shape_speed(dt_s, self._speed_cap_m_s(speed_m_s))
        tn, te = self.target()
        if v > 1e-6:
            lead_m = (tn - pos[0]) * self._dir[0] + (te - pos[1]) * self._dir[1]
            along_m_s = ground_vel[0] * self._dir[0] + ground_vel[1] * self._dir[1]
            scaler = min(max(0.05 + (along_m_s - self.gain_1_s * lead_m) / v, 0.0), 1.0)
        else:
            scaler = 0.0
        self._progress_m = min(self._progress_m + v * scaler * dt_s, self._length_m)
        tn, te = self.target()
        g = self.gain_1_s
        return (
            self._dir[0] * v * scaler + g * (tn - pos[0]),
            self._dir[1] * v * scaler + g * (te - pos[1]),
        )
