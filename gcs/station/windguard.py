"""The fleet's protection from high wind, without I/O: the farm wind from the AUPs' estimates
and a weather station's readings, and when to go down onto the water, probe and go on
(docs/architecture.md, "the station"; the weather feed: docs/farmbus.md).

The farm wind (`fuse_wind`) is the inverse-variance weighted mean of the AUPs' converged
estimates (`farm_wind`: each counted as one measurement of `AUP_SIGMA_M_S`) and the weather
station's latest mean wind (`WEATHER_SIGMA_M_S`: a mast anemometer away from the ponds and at
another height), while that reading is younger than ``wind.weather_max_age_s``. So the station
alone decides before any AUP has converged (or while all are down on the water), and a fleet
in the air outweighs it (two AUPs: 8 to 1). The weather station's gust counts on its own,
against ``wind.gust_limit_m_s``.

`WindGuard.step` is called once per second of the link's clock with what the station sees; it
returns what to do, and the station does it (journal, divert, wake its workers). Nothing here
sleeps, reads a clock or touches a vehicle, so its rules are tested on virtual time.

::

    CLEAR --wind > limit for hold_s--> PROTECT      every flying AUP lands on the water
                (or gust > gust_limit)
    PROTECT --wait_s, nobody flying--> PROBING      one AUP (the lowest sysid with work) goes on,
                                                    unless the wind known is above the limit
    PROBING --its estimate < resume--> CLEAR        the others follow
    PROBING --wind > limit for hold_s--> PROTECT    it lands again, the wait starts over
    PROBING --probe done or lost-----> PROTECT      (waited already) another one is picked
"""

from __future__ import annotations

import enum
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

from gcs.station.config import WindLimits

__all__ = [
    "Guard",
    "WeatherReading",
    "WindAction",
    "WindDecision",
    "WindGuard",
    "WindReport",
    "WindView",
    "farm_wind",
    "fuse_wind",
]

Vec2 = tuple[float, float]  # (north, east) m/s
#: An AUP's estimate older than this (link s) is not used.
REPORT_MAX_AGE_S = 3.0
#: The spread of one AUP's converged adaptive estimate, and of a weather station's mean wind
#: as a measure of the wind over the ponds at flight height (m/s): the weights of `fuse_wind`.
AUP_SIGMA_M_S = 0.5
WEATHER_SIGMA_M_S = 1.5


@dataclass(frozen=True, slots=True)
class WeatherReading:
    """A weather station's wind (the air's motion towards north and east, m/s), its gusts (m/s,
    or None) and when it was measured (Unix s)."""

    wind_n_m_s: float
    wind_e_m_s: float
    gust_m_s: float | None
    time_s: float


@dataclass(frozen=True, slots=True)
class WindReport:
    """One AUP's latest adaptive wind estimate, as the station last heard it (link seconds)."""

    sysid: int
    flying: bool
    tracking_since_s: float | None  # tracking (or sampling) since, None when not
    heard_s: float  # when this estimate arrived
    w_hat_n_e_m_s: Vec2


def farm_wind(
    now_s: float, reports: Iterable[WindReport], converge_s: float
) -> tuple[Vec2 | None, list[int]]:
    """The farm wind: the mean of the estimates of the AUPs flying that have tracked for
    ``converge_s`` and were heard within `REPORT_MAX_AGE_S`; None when there are none. Also
    the sysids it comes from."""
    used = [
        r
        for r in reports
        if r.flying
        and r.tracking_since_s is not None
        and now_s - r.tracking_since_s >= converge_s
        and now_s - r.heard_s < REPORT_MAX_AGE_S
        and all(math.isfinite(v) for v in r.w_hat_n_e_m_s)
    ]
    if not used:
        return None, []
    n = sum(r.w_hat_n_e_m_s[0] for r in used) / len(used)
    e = sum(r.w_hat_n_e_m_s[1] for r in used) / len(used)
    return (n, e), [r.sysid for r in used]


def fuse_wind(
    aups_n_e_m_s: Vec2 | None, n_aups: int, weather: WeatherReading | None
) -> Vec2 | None:
    """The farm wind (module doc) from `farm_wind`'s mean of `n_aups` estimates and a fresh
    weather reading (None: none, or stale); None when neither is there."""
    parts: list[tuple[Vec2, float]] = []
    if aups_n_e_m_s is not None and n_aups > 0:
        parts.append((aups_n_e_m_s, n_aups / AUP_SIGMA_M_S**2))
    if weather is not None:
        parts.append(((weather.wind_n_m_s, weather.wind_e_m_s), 1.0 / WEATHER_SIGMA_M_S**2))
    if not parts:
        return None
    total = sum(w for _, w in parts)
    return (
        sum(v[0] * w for v, w in parts) / total,
        sum(v[1] * w for v, w in parts) / total,
    )


class Guard(enum.Enum):
    """Where the fleet stands against the wind."""

    CLEAR = "clear"  # flying as planned
    PROTECT = "protect"  # down on the water, waiting out the wind
    PROBING = "probing"  # one AUP flies to tell whether the wind has dropped


class WindAction(enum.Enum):
    """What the station does on a `WindDecision`."""

    PROTECT = "protect"  # journal "protect", divert every flying AUP to the water
    PROBE = "probe"  # let the probe fly
    RESUME = "resume"  # journal "resume", everyone flies again
    REPICK = "repick"  # the probe finished or was lost before it could tell: pick another


@dataclass(frozen=True, slots=True)
class WindDecision:
    action: WindAction
    wind_m_s: float | None  # the farm wind's speed behind it
    probe: int | None  # the probe, for PROBE


@dataclass(frozen=True, slots=True)
class WindView:
    """What the station sees, once per second of its clock."""

    now_s: float
    wind_n_e_m_s: Vec2 | None  # `farm_wind`
    sources: Sequence[int]  # the AUPs it comes from
    flying: bool  # any AUP in the air
    ready: Sequence[int]  # AUPs in service with work queued (probe candidates)
    probe_busy: bool  # the probe is flying or has work queued
    gust_m_s: float | None = None  # the weather station's, while fresh


class WindGuard:
    """The protection rules (module doc), on the thresholds of `WindLimits`."""

    def __init__(self, limits: WindLimits) -> None:
        self.limits = limits
        self.state = Guard.CLEAR
        self.since_s: float | None = None  # PROTECT / PROBING since (the wait's start)
        self.probe: int | None = None
        self._above_since_s: float | None = None

    @property
    def protect(self) -> bool:
        """The fleet is held on the water (but the probe)."""
        return self.state is not Guard.CLEAR

    def step(self, view: WindView) -> WindDecision | None:
        """One second's decision on `view` (module doc), or None when nothing changes."""
        w, now = self.limits, view.now_s
        est = view.wind_n_e_m_s
        speed = math.hypot(*est) if est is not None else None
        gusty = view.gust_m_s is not None and view.gust_m_s > w.gust_limit_m_s
        if (speed is not None and speed > w.limit_m_s) or gusty:
            if self._above_since_s is None:
                self._above_since_s = now
        else:
            self._above_since_s = None
        high = self._above_since_s is not None and now - self._above_since_s >= w.hold_s
        if self.state is Guard.CLEAR:
            if not high:
                return None
            return self._protect(now, speed)
        if self.state is Guard.PROTECT:
            assert self.since_s is not None
            if view.flying or now - self.since_s < w.wait_s or not view.ready:
                return None
            if self._above_since_s is not None:  # the weather station still says too much
                return None
            self.state, self.probe = Guard.PROBING, min(view.ready)
            return WindDecision(WindAction.PROBE, speed, self.probe)
        if high:
            return self._protect(now, speed)
        if speed is not None and speed < w.resume_m_s and self.probe in view.sources:
            self.state, self.since_s, self.probe = Guard.CLEAR, None, None
            return WindDecision(WindAction.RESUME, speed, None)
        if not view.probe_busy:
            self.state, self.probe = Guard.PROTECT, None
            self.since_s = now - w.wait_s  # it waited already: the next one goes at once
            return WindDecision(WindAction.REPICK, speed, None)
        return None

    def _protect(self, now_s: float, speed: float | None) -> WindDecision:
        self.state, self.since_s, self.probe = Guard.PROTECT, now_s, None
        return WindDecision(WindAction.PROTECT, speed, None)
