"""Lean governor: the reference's pace gives way before the autopilot runs out of tilt, sans I/O.

Why (docs/tracking.md): with a position target and velocity feed-forward an autopilot's own
position controller holds the line to centimetres, until the tilt it needs reaches its limit
(ArduCopter ANGLE_MAX, PX4 MPC_TILTMAX_AIR). Into a strong wind that happens at cruise speed; a
saturated controller then loses the line to the cross wind (ArduCopter AUTO: 0.5-0.7 m standing
off the line on every into-wind line at 8 m/s). The governor caps the pace of the reference
so that the filtered tilt stays ``margin_deg`` below the limit: the along-track speed gives way,
as far as the tilt says, and the tilt left over is the controller's authority across the line.

How: the tilt ``acos(cos roll cos pitch)`` from ATTITUDE is low-passed (``filter_tau_s``). Each
step the cap falls at ``slow_gain_m_s_per_rad_s`` times the excess over ``limit - margin`` and
otherwise rises, at ``recover_per_rad_s2`` times the tilt left below it, within
``recover_m_s2`` .. ``recover_max_m_s2``. Accelerating itself costs tilt, about 6 deg per m/s^2,
so the rise spends at most half of the tilt left (it would cycle against the limit otherwise),
and in a lull between gusts, with the tilt well below the limit, the pace comes back at once
instead of over tens of seconds. A back-and-forth pattern flies its lines in two directions;
the cap each direction ended with is remembered and taken up again when the path turns back to
within ``same_heading_deg`` of it, so a line does not start by running into the limit again; a
direction not yet flown starts at cruise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from gcs.core.errors import InputError

__all__ = ["LeanGovernor", "LeanSettings", "tilt_rad"]

Vec2 = tuple[float, float]  # (north, east) components, the controller's order (gcs.flight.control)


@dataclass(frozen=True, slots=True)
class LeanSettings:
    """How the governor slows the reference (see the module docstring); measured choices in
    docs/tracking.md."""

    margin_deg: float = 2.0  # tilt left below the limit for holding the line
    filter_tau_s: float = 0.5  # low-pass of the measured tilt
    slow_gain_m_s_per_rad_s: float = 20.0  # 1 deg over: the cap falls at 0.35 m/s per s
    recover_m_s2: float = 0.1  # the cap's slowest rise while below the target (0.6 deg of tilt)
    recover_per_rad_s2: float = 5.0  # its rise per radian below: half the tilt left (6 deg/m/s^2)
    recover_max_m_s2: float = 0.5  # and its fastest (3 deg of tilt)
    floor_m_s: float = 0.5  # never slower than this
    same_heading_deg: float = 30.0  # a leg this close in direction takes up the cap of the last

    def __post_init__(self) -> None:
        for name in (
            "margin_deg",
            "filter_tau_s",
            "slow_gain_m_s_per_rad_s",
            "recover_m_s2",
            "recover_per_rad_s2",
            "recover_max_m_s2",
            "floor_m_s",
            "same_heading_deg",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise InputError(f"LeanSettings: {name}={value!r} must be a finite number > 0")


def tilt_rad(roll_rad: float, pitch_rad: float) -> float:
    """Angle between the body's up axis and the vertical, radians."""
    return math.acos(max(-1.0, min(1.0, math.cos(roll_rad) * math.cos(pitch_rad))))


class LeanGovernor:
    """One vehicle's pace cap from its tilt (mutable; time comes in with every call)."""

    __slots__ = (
        "_cap_m_s",
        "_heading",
        "_memory",
        "_target_rad",
        "_tilt_rad",
        "_tilt_t_s",
        "cruise_m_s",
        "settings",
        "tilt_limit_deg",
    )

    def __init__(
        self, tilt_limit_deg: float, cruise_m_s: float, settings: LeanSettings | None = None
    ) -> None:
        s = settings or LeanSettings()
        if not (math.isfinite(tilt_limit_deg) and s.margin_deg < tilt_limit_deg < 90.0):
            raise InputError(
                f"lean governor: tilt_limit_deg={tilt_limit_deg!r} must be within "
                f"({s.margin_deg:g}, 90) (the vehicle's ANGLE_MAX / "
                "MPC_TILTMAX_AIR)"
            )
        if not (math.isfinite(cruise_m_s) and cruise_m_s > 0):
            raise InputError(f"lean governor: cruise_m_s={cruise_m_s!r} must be > 0")
        self.settings = s
        self.tilt_limit_deg = tilt_limit_deg
        self.cruise_m_s = cruise_m_s
        self._target_rad = math.radians(tilt_limit_deg - s.margin_deg)
        self._tilt_rad: float | None = None
        self._tilt_t_s: float | None = None
        self._cap_m_s = cruise_m_s
        self._heading: Vec2 | None = None
        self._memory: list[tuple[Vec2, float]] = []  # (unit direction, the cap it ended with)

    @property
    def tilt_deg(self) -> float | None:
        """The filtered tilt, degrees (None before the first attitude)."""
        return None if self._tilt_rad is None else math.degrees(self._tilt_rad)

    def observe(self, t_s: float, roll_rad: float, pitch_rad: float) -> None:
        """One ATTITUDE sample at vehicle time ``t_s``; stale or repeated ones are ignored."""
        if not (math.isfinite(t_s) and math.isfinite(roll_rad) and math.isfinite(pitch_rad)):
            return
        tilt = tilt_rad(roll_rad, pitch_rad)
        if self._tilt_rad is None or self._tilt_t_s is None:
            self._tilt_rad = tilt
        elif t_s > self._tilt_t_s:
            k = 1.0 - math.exp(-(t_s - self._tilt_t_s) / self.settings.filter_tau_s)
            self._tilt_rad += k * (tilt - self._tilt_rad)
        else:
            return
        self._tilt_t_s = t_s

    def step(self, dt_s: float, tangent_n_e: Vec2) -> float:
        """Advance the cap by ``dt_s`` on a leg of unit direction ``tangent_n_e``; returns it
        (m/s). Without any attitude yet the cap stays at cruise."""
        s = self.settings
        self._turn_to(tangent_n_e)
        if self._tilt_rad is None or not dt_s > 0:
            return self._cap_m_s
        excess = self._tilt_rad - self._target_rad
        if excess > 0:
            self._cap_m_s -= s.slow_gain_m_s_per_rad_s * excess * dt_s
        else:
            rate = min(max(s.recover_per_rad_s2 * -excess, s.recover_m_s2), s.recover_max_m_s2)
            self._cap_m_s += rate * dt_s
        self._cap_m_s = min(max(self._cap_m_s, s.floor_m_s), self.cruise_m_s)
        return self._cap_m_s

    def _turn_to(self, tangent: Vec2) -> None:
        h = self._heading
        cos_same = math.cos(math.radians(self.settings.same_heading_deg))
        if h is not None and h[0] * tangent[0] + h[1] * tangent[1] >= cos_same:
            return  # the same leg, or one straight on (an observation way-point)
        if h is not None:
            self._memory = [
                m for m in self._memory if m[0][0] * h[0] + m[0][1] * h[1] < cos_same
            ] + [(h, self._cap_m_s)]
        self._heading = tangent
        self._cap_m_s = next(
            (c for d, c in self._memory if d[0] * tangent[0] + d[1] * tangent[1] >= cos_same),
            self.cruise_m_s,
        )
