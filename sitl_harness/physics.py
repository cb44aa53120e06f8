"""Vehicle kinematics and wind for the simulator (paper eq. 1-2).

Contract: ``p_dot = v + W(t)`` with ``W = w0 + gusts`` (horizontal). ``v`` is the vehicle's own
velocity (relative to the air); it follows the commanded velocity through a first-order lag with
speed, climb/descent and acceleration limits. Gusts are a seeded first-order Gauss-Markov process
per axis, discretised exactly (so their statistics do not depend on ``dt``). A scripted drift
(``push``) displaces the vehicle by exactly D metres over a short time, on top of everything else.
The mean wind can change mid-flight (``set_mean_wind``, for scripted ``WindStep`` events); the
gusts carry on unchanged on top of it. ``turbulence_m_s`` is ArduPilot SITL's SIM_WIND_TURB as
SITL computes it (docs/plant.md, "Turbulence"): a fresh random direction every physics tick, so
over one of our steps it is the mean of many independent vectors, white and small.
With an autopilot's velocity response (``response``, `sitl_harness.plant`), the horizontal
command is instead a ground-velocity target that the autopilot's own position controller tracks,
rejecting the wind as that autopilot does (docs/plant.md); the vertical axis is unchanged.
Wind only acts while airborne; reaching altitude 0 while descending is a landing (on ground or on
water alike). Positions are metres in a local NED frame around home; ``LocalTangentPlane``
converts to latitude/longitude.
"""

from __future__ import annotations

import dataclasses
import math
import random
from dataclasses import dataclass

from sitl_harness.plant import ResponseParams, ResponseState

__all__ = [
    "DriftEvent",
    "GaussMarkov",
    "Kinematics",
    "LocalTangentPlane",
    "VehicleLimits",
    "WindSettings",
    "WindStep",
]

# WGS84 ellipsoid, for the radii of curvature of the tangent plane.
_WGS84_A_M = 6378137.0
_WGS84_E2 = 6.69437999014e-3


def _require_finite(obj: object, *names: str) -> None:
    """ValueError naming the first of ``obj``'s fields ``names`` that is NaN or infinite."""
    for name in names:
        if not math.isfinite(getattr(obj, name)):
            raise ValueError(f"{name}={getattr(obj, name)} must be a finite number")


#: ArduPilot SITL's multicopter physics rate (Hz): its turbulence changes direction this often.
SITL_PHYSICS_RATE_HZ = 1200.0
#: SITL's turbulence speed is an IIR filter (coefficient 0.98) of N(0, 10 * SIM_WIND_TURB)
#: samples weighted 0.02: stationary variance (0.2 T)^2 / (1 - 0.98^2) = this times T^2.
_SITL_TURB_VARIANCE_PER_T2 = 0.04 / (1.0 - 0.98**2)


@dataclass(frozen=True, slots=True)
class WindSettings:
    """Mean wind (towards north/east, m/s), Gauss-Markov gusts (std dev, correlation time) and
    ArduPilot SITL's turbulence (its SIM_WIND_TURB, m/s)."""

    w0_n_m_s: float = 0.0
    w0_e_m_s: float = 0.0
    gust_sigma_m_s: float = 0.0
    gust_tau_s: float = 5.0
    turbulence_m_s: float = 0.0

    def __post_init__(self) -> None:
        _require_finite(
            self, "w0_n_m_s", "w0_e_m_s", "gust_sigma_m_s", "gust_tau_s", "turbulence_m_s"
        )
        if self.gust_sigma_m_s < 0:
            raise ValueError(f"gust_sigma_m_s={self.gust_sigma_m_s} must be >= 0")
        if self.turbulence_m_s < 0:
            raise ValueError(f"turbulence_m_s={self.turbulence_m_s} must be >= 0")
        if self.gust_tau_s <= 0:
            raise ValueError(f"gust_tau_s={self.gust_tau_s} must be > 0")


@dataclass(frozen=True, slots=True)
class WindStep:
    """From sim time ``t_s`` (seconds since the simulator started) on, the mean wind is
    (``w0_n_m_s``, ``w0_e_m_s``) m/s towards north/east; gusts continue on top (like changing
    ArduPilot SITL's SIM_WIND_* parameters mid-flight)."""

    t_s: float
    w0_n_m_s: float
    w0_e_m_s: float

    def __post_init__(self) -> None:
        _require_finite(self, "t_s", "w0_n_m_s", "w0_e_m_s")
        if self.t_s < 0:
            raise ValueError(f"t_s={self.t_s} must be >= 0 (seconds since the simulator started)")


@dataclass(frozen=True, slots=True)
class VehicleLimits:
    """Dynamics limits of the simulated multicopter."""

    max_speed_m_s: float = 12.0  # horizontal airspeed; must beat the paper's 10 m/s wind
    max_accel_m_s2: float = 5.0  # horizontal
    velocity_tau_s: float = 0.3  # first-order response of v to the command
    max_climb_m_s: float = 3.0
    max_descent_m_s: float = 1.5
    gps_noise_m: float = 0.0  # std dev of white position noise on reported positions

    def __post_init__(self) -> None:
        for name in (
            "max_speed_m_s",
            "max_accel_m_s2",
            "velocity_tau_s",
            "max_climb_m_s",
            "max_descent_m_s",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name}={value} must be a finite number > 0")
        if not (math.isfinite(self.gps_noise_m) and self.gps_noise_m >= 0):
            raise ValueError(f"gps_noise_m={self.gps_noise_m} must be >= 0")


@dataclass(frozen=True, slots=True)
class DriftEvent:
    """Push the vehicle ``distance_m`` towards ``azimuth_deg`` (clockwise from north) over
    ``duration_s``, when mission item ``at_item_seq`` becomes current (paper Fig. 7-8)."""

    at_item_seq: int
    distance_m: float
    azimuth_deg: float
    duration_s: float = 2.0

    def __post_init__(self) -> None:
        if self.at_item_seq < 0:
            raise ValueError(f"at_item_seq={self.at_item_seq} must be >= 0")
        if not (math.isfinite(self.distance_m) and self.distance_m >= 0):
            raise ValueError(f"distance_m={self.distance_m} must be >= 0")
        if not math.isfinite(self.azimuth_deg):
            raise ValueError(f"azimuth_deg={self.azimuth_deg} must be finite")
        if not (math.isfinite(self.duration_s) and self.duration_s > 0):
            raise ValueError(f"duration_s={self.duration_s} must be > 0")


class LocalTangentPlane:
    """North/east metres around an origin <-> WGS84 degrees (local tangent plane; the sim only
    needs it to be self-consistent and accurate to well under a metre over a few km)."""

    __slots__ = ("_m_per_deg_lat", "_m_per_deg_lon", "alt_m", "lat_deg", "lon_deg")

    def __init__(self, lat_deg: float, lon_deg: float, alt_m: float = 0.0) -> None:
        if not (-89.0 <= lat_deg <= 89.0):
            raise ValueError(f"lat_deg={lat_deg} must be within [-89, 89]")
        if not (-180.0 <= lon_deg <= 180.0):
            raise ValueError(f"lon_deg={lon_deg} must be within [-180, 180]")
        self.lat_deg = lat_deg
        self.lon_deg = lon_deg
        self.alt_m = alt_m
        s = math.sin(math.radians(lat_deg))
        w = 1.0 - _WGS84_E2 * s * s
        meridian_m = _WGS84_A_M * (1.0 - _WGS84_E2) / (w**1.5)
        normal_m = _WGS84_A_M / math.sqrt(w)
        self._m_per_deg_lat = math.radians(1.0) * meridian_m
        self._m_per_deg_lon = math.radians(1.0) * normal_m * math.cos(math.radians(lat_deg))

    def to_lat_lon(self, north_m: float, east_m: float) -> tuple[float, float]:
        """Local metres -> (lat_deg, lon_deg)."""
        return (
            self.lat_deg + north_m / self._m_per_deg_lat,
            self.lon_deg + east_m / self._m_per_deg_lon,
        )

    def to_north_east(self, lat_deg: float, lon_deg: float) -> tuple[float, float]:
        """(lat_deg, lon_deg) -> local (north_m, east_m)."""
        return (
            (lat_deg - self.lat_deg) * self._m_per_deg_lat,
            (lon_deg - self.lon_deg) * self._m_per_deg_lon,
        )


class GaussMarkov:
    """First-order Gauss-Markov process: stationary N(0, sigma^2), autocorrelation
    exp(-|t|/tau). Exact discretisation x' = a x + sigma sqrt(1 - a^2) n, a = exp(-dt/tau)."""

    __slots__ = ("_rng", "sigma", "tau_s", "value")

    def __init__(self, sigma: float, tau_s: float, rng: random.Random) -> None:
        self.sigma = sigma
        self.tau_s = tau_s
        self._rng = rng
        # Start in the stationary distribution so there is no warm-up transient.
        self.value = rng.gauss(0.0, sigma) if sigma > 0 else 0.0

    def step(self, dt_s: float) -> float:
        """Advance by dt_s seconds; returns the new value."""
        if self.sigma <= 0:
            return 0.0
        a = math.exp(-dt_s / self.tau_s)
        self.value = a * self.value + self.sigma * math.sqrt(1.0 - a * a) * self._rng.gauss(0, 1)
        return self.value


class Kinematics:
    """State and integration of one vehicle. Position (north, east, down) in metres from home."""

    __slots__ = (
        "_gust_e",
        "_gust_n",
        "_noise_rng",
        "_push_dir",
        "_push_left_m",
        "_push_speed_m_s",
        "_response_state",
        "_turb_n_e",
        "_turb_rng",
        "down_m",
        "east_m",
        "limits",
        "north_m",
        "on_ground",
        "push_total_m",
        "response",
        "vd_m_s",
        "ve_m_s",
        "vn_m_s",
        "wind",
    )

    def __init__(
        self,
        limits: VehicleLimits,
        wind: WindSettings,
        rng: random.Random,
        north_m: float = 0.0,
        east_m: float = 0.0,
        response: ResponseParams | None = None,
    ) -> None:
        self.limits = limits
        self.response = response  # None: the paper's kinematic model
        self._response_state: ResponseState | None = None  # while airborne
        self.wind = wind
        self._gust_n = GaussMarkov(wind.gust_sigma_m_s, wind.gust_tau_s, rng)
        self._gust_e = GaussMarkov(wind.gust_sigma_m_s, wind.gust_tau_s, rng)
        self._noise_rng = random.Random(rng.random())
        # Seeded from the noise generator, not the gusts' one, so a seed gives the same gusts
        # with or without turbulence.
        self._turb_rng = (
            random.Random(self._noise_rng.random()) if wind.turbulence_m_s > 0 else None
        )
        self._turb_n_e = (0.0, 0.0)
        self.north_m = north_m
        self.east_m = east_m
        self.down_m = 0.0
        self.vn_m_s = 0.0
        self.ve_m_s = 0.0
        self.vd_m_s = 0.0
        self.on_ground = True
        self._push_left_m = 0.0
        self._push_speed_m_s = 0.0
        self._push_dir = (0.0, 0.0)
        self.push_total_m = 0.0  # distance pushed so far by scripted drifts (for tests/logs)

    @property
    def alt_m(self) -> float:
        """Height above home (m)."""
        return -self.down_m

    def wind_n_e(self) -> tuple[float, float]:
        """Current total wind W = w0 + gust + turbulence (m/s, towards north/east)."""
        return (
            self.wind.w0_n_m_s + self._gust_n.value + self._turb_n_e[0],
            self.wind.w0_e_m_s + self._gust_e.value + self._turb_n_e[1],
        )

    def set_mean_wind(self, w0_n_m_s: float, w0_e_m_s: float) -> None:
        """From now on the mean wind is (w0_n_m_s, w0_e_m_s) m/s; the gusts are unchanged."""
        self.wind = dataclasses.replace(self.wind, w0_n_m_s=w0_n_m_s, w0_e_m_s=w0_e_m_s)

    def thrust_accel_n_e(self) -> tuple[float, float] | None:
        """With an autopilot's response: the horizontal acceleration its thrust gives (what
        sets the tilt), m/s^2 north/east; None with the kinematic model or on the ground."""
        st = self._response_state
        if st is None:
            return None
        return (float(st.accel.real), float(st.accel.imag))

    def ground_velocity(self) -> tuple[float, float, float]:
        """Velocity over ground (m/s, NED), excluding scripted pushes."""
        if self.on_ground:
            return (0.0, 0.0, 0.0)
        wn, we = self.wind_n_e()
        return (self.vn_m_s + wn, self.ve_m_s + we, self.vd_m_s)

    def push(self, distance_m: float, azimuth_deg: float, duration_s: float) -> None:
        """Start a scripted drift: exactly distance_m towards azimuth_deg within duration_s."""
        az = math.radians(azimuth_deg)
        self._push_dir = (math.cos(az), math.sin(az))
        self._push_left_m = distance_m
        self._push_speed_m_s = distance_m / duration_s

    def measured_position(self) -> tuple[float, float, float]:
        """Position as the GPS reports it (true position plus white noise), NED metres."""
        sd = self.limits.gps_noise_m
        if sd <= 0:
            return (self.north_m, self.east_m, self.down_m)
        g = self._noise_rng.gauss
        return (self.north_m + g(0, sd), self.east_m + g(0, sd), self.down_m + g(0, sd))

    def step(
        self,
        dt_s: float,
        cmd_vn_m_s: float,
        cmd_ve_m_s: float,
        cmd_vd_m_s: float,
        *,
        motors_on: bool,
    ) -> None:
        """Advance dt_s seconds with a commanded own velocity (m/s, NED)."""
        lim = self.limits
        # Gusts evolve always so one seed gives one wind history whatever the vehicle does.
        self._gust_n.step(dt_s)
        self._gust_e.step(dt_s)
        self._step_turbulence(dt_s)
        if self.on_ground and (not motors_on or cmd_vd_m_s >= -0.05):
            self.vn_m_s = self.ve_m_s = self.vd_m_s = 0.0
            return
        if not motors_on:
            # Airborne with motors off (disarmed in flight): fall at the descent limit.
            cmd_vn_m_s = cmd_ve_m_s = 0.0
            cmd_vd_m_s = lim.max_descent_m_s
        self.on_ground = False
        # Saturate the command (speed and climb limits).
        h = math.hypot(cmd_vn_m_s, cmd_ve_m_s)
        if h > lim.max_speed_m_s:
            k = lim.max_speed_m_s / h
            cmd_vn_m_s *= k
            cmd_ve_m_s *= k
        cmd_vd_m_s = min(max(cmd_vd_m_s, -lim.max_climb_m_s), lim.max_descent_m_s)
        alpha = 1.0 - math.exp(-dt_s / lim.velocity_tau_s)
        wn, we = self.wind_n_e()
        if self.response is None:
            self._kinematic_step(dt_s, alpha, cmd_vn_m_s, cmd_ve_m_s)
        else:
            if self._response_state is None:
                self._response_state = ResponseState(self.response, dt_s, wind_m_s=complex(wn, we))
            vg = self._response_state.step(dt_s, complex(cmd_vn_m_s, cmd_ve_m_s), complex(wn, we))
            self.vn_m_s = float(vg.real) - wn
            self.ve_m_s = float(vg.imag) - we
        self.vd_m_s += (cmd_vd_m_s - self.vd_m_s) * alpha
        self.north_m += (self.vn_m_s + wn) * dt_s
        self.east_m += (self.ve_m_s + we) * dt_s
        self.down_m += self.vd_m_s * dt_s
        if self._push_left_m > 0:
            d = min(self._push_speed_m_s * dt_s, self._push_left_m)
            self.north_m += self._push_dir[0] * d
            self.east_m += self._push_dir[1] * d
            self._push_left_m -= d
            self.push_total_m += d
            if self._response_state is not None:
                self._response_state.displace(complex(*self._push_dir) * d)
        if self.down_m >= 0.0:
            # Touch down: ground or water surface at home altitude counts as landed.
            self.down_m = 0.0
            self.on_ground = True
            self._response_state = None
            self.vn_m_s = self.ve_m_s = self.vd_m_s = 0.0

    def _step_turbulence(self, dt_s: float) -> None:
        """SITL's turbulence averaged over this step: the mean of ``SITL_PHYSICS_RATE_HZ * dt_s``
        vectors of independent random directions, per axis N(0, var T^2 / (2 n)); none on the
        ground (as in SITL)."""
        if self._turb_rng is None or self.on_ground:
            self._turb_n_e = (0.0, 0.0)
            return
        n = max(1.0, SITL_PHYSICS_RATE_HZ * dt_s)
        sd = self.wind.turbulence_m_s * math.sqrt(_SITL_TURB_VARIANCE_PER_T2 / (2.0 * n))
        self._turb_n_e = (self._turb_rng.gauss(0.0, sd), self._turb_rng.gauss(0.0, sd))

    def _kinematic_step(
        self, dt_s: float, alpha: float, cmd_vn_m_s: float, cmd_ve_m_s: float
    ) -> None:
        """The paper's own velocity: first-order response, then the acceleration limit."""
        dvn = (cmd_vn_m_s - self.vn_m_s) * alpha
        dve = (cmd_ve_m_s - self.ve_m_s) * alpha
        dv = math.hypot(dvn, dve)
        dv_max = self.limits.max_accel_m_s2 * dt_s
        if dv > dv_max:
            dvn *= dv_max / dv
            dve *= dv_max / dv
        self.vn_m_s += dvn
        self.ve_m_s += dve
