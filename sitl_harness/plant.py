"""How an autopilot's own horizontal velocity control responds to a velocity setpoint.

The plant an outer loop (`gcs/fly.py`) sees in ArduCopter GUIDED or PX4 OFFBOARD is not the
paper's ``p_dot = v + w``: the setpoint is tracked over ground by the autopilot's position
controller. `ResponseParams` describes that controller and the airframe (docs/plant.md has the
identification on ArduCopter SITL and PX4's documented defaults):

1. the command arrives ``delay_s`` late;
2. it is shaped into a velocity target with acceleration and jerk limits (ArduPilot's
   ``shape_vel_accel``: a square-root controller of gain jerk/accel on the velocity error, its
   output limited to ``accel_max_m_s2`` and its rate to ``jerk_max_m_s3``);
3. the target is integrated into a position target (``pos_p_1_s`` > 0; the error is clamped to
   ``pos_error_max_m``, the target dragged along beyond) and tracked by a PI velocity loop
   whose output, with the target acceleration as feed-forward, is the commanded acceleration,
   limited by the tilt ``lean_max_deg``;
4. the achieved acceleration follows it with the attitude loop's lag ``att_tau_s``; drag on the
   airspeed ``v - w`` (``drag_1_s`` linear plus ``drag_quad_1_m`` quadratic) is what the wind
   does to the vehicle, and with the tilt limit it sets the most airspeed it can hold.

`ResponseState.step` works on numpy arrays of shape (..., 2) (north, east), so one vehicle (the
simulator) and many experiments at once (the identification's fit) run the same code.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = ["FLAVOUR_PLANT", "PLANTS", "ResponseParams", "ResponseState", "plant_params"]

G_M_S2 = 9.80665
Array = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class ResponseParams:
    """An autopilot's horizontal velocity control and airframe (see the module docstring)."""

    delay_s: float
    accel_max_m_s2: float
    jerk_max_m_s3: float
    pos_p_1_s: float  # 0: velocity only, no position target
    pos_error_max_m: float
    vel_p_1_s: float
    vel_i_1_s2: float
    att_tau_s: float
    drag_1_s: float
    drag_quad_1_m: float
    lean_max_deg: float

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{f.name}={value} must be a finite number >= 0")
        for name in ("accel_max_m_s2", "jerk_max_m_s3", "vel_p_1_s", "att_tau_s",
                     "pos_error_max_m"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name}={getattr(self, name)} must be > 0")
        if not 0 < self.lean_max_deg < 80:
            raise ValueError(f"lean_max_deg={self.lean_max_deg} must be within (0, 80)")

    @property
    def accel_lean_m_s2(self) -> float:
        """The most horizontal acceleration the tilt limit allows."""
        return G_M_S2 * math.tan(math.radians(self.lean_max_deg))

    def drag_m_s2(self, air_m_s: Array) -> Array:
        """The deceleration drag gives at airspeed ``air_m_s`` (vectors, m/s)."""
        speed = np.hypot(air_m_s[..., 0], air_m_s[..., 1])[..., None]
        return (self.drag_1_s + self.drag_quad_1_m * speed) * air_m_s


def _limit(v: Array, max_len: float | Array) -> Array:
    """v with each (north, east) vector shortened to at most max_len."""
    n = np.hypot(v[..., 0], v[..., 1])[..., None]
    return np.where(n > max_len, v * (max_len / np.maximum(n, 1e-12)), v)


def _sqrt_controller(error: Array, p: float, second_ord_lim: float) -> Array:
    """ArduPilot's sqrt_controller on vectors: p * error near zero, sqrt(2 D |e|) beyond."""
    n = np.hypot(error[..., 0], error[..., 1])[..., None]
    linear = second_ord_lim / (p * p)
    out_len = np.where(n <= linear, p * n,
                       np.sqrt(2.0 * second_ord_lim * np.maximum(n - linear / 2.0, 0.0)))
    return error * (out_len / np.maximum(n, 1e-12))


class ResponseState:
    """The plant's state for a batch of vehicles (shape (..., 2) arrays, north/east)."""

    __slots__ = ("accel", "accel_t", "i_term", "params", "pos_err", "queue", "vel", "vel_t")

    def __init__(self, params: ResponseParams, dt_s: float, shape: tuple[int, ...] = (),
                 vel_m_s: Array | None = None, wind_m_s: Array | None = None) -> None:
        """At rest relative to the given velocity and steady in the given wind."""
        self.params = params
        z = np.zeros((*shape, 2))
        self.vel = z.copy() if vel_m_s is None else np.array(vel_m_s, dtype=float)
        w = z if wind_m_s is None else np.asarray(wind_m_s, dtype=float)
        # Steady: the integrator holds the drag of the airspeed (the tilt into the wind).
        self.accel = params.drag_m_s2(self.vel - w)
        self.i_term = self.accel.copy()
        self.vel_t = self.vel.copy()
        self.accel_t = z.copy()
        self.pos_err = z.copy()
        n = max(0, round(params.delay_s / dt_s))
        self.queue = [self.vel.copy() for _ in range(n)]

    def displace(self, d_m: Array) -> None:
        """The vehicle was moved by d_m (a scripted drift): its position error grows by it."""
        self.pos_err = self.pos_err - d_m

    def step(self, dt_s: float, cmd_m_s: Array, wind_m_s: Array) -> Array:
        """Advance dt_s with a commanded ground velocity and the wind; returns the ground
        velocity (m/s)."""
        p = self.params
        self.queue.append(np.asarray(cmd_m_s, dtype=float))
        cmd = self.queue.pop(0)
        # Shaping of the velocity target (jerk- and acceleration-limited).
        a_des = _limit(_sqrt_controller(cmd - self.vel_t, p.jerk_max_m_s3 / p.accel_max_m_s2,
                                        p.jerk_max_m_s3), p.accel_max_m_s2)
        self.accel_t = self.accel_t + _limit(a_des - self.accel_t, p.jerk_max_m_s3 * dt_s)
        self.vel_t = self.vel_t + self.accel_t * dt_s
        # Position target: integrated velocity target, the error clamped.
        if p.pos_p_1_s > 0:
            self.pos_err = _limit(self.pos_err + (self.vel_t - self.vel) * dt_s,
                                  p.pos_error_max_m)
        vel_err = self.vel_t + p.pos_p_1_s * self.pos_err - self.vel
        lean = p.accel_lean_m_s2
        self.i_term = _limit(self.i_term + p.vel_i_1_s2 * vel_err * dt_s, lean)
        a_cmd = _limit(self.accel_t + p.vel_p_1_s * vel_err + self.i_term, lean)
        self.accel = self.accel + (a_cmd - self.accel) * (1.0 - math.exp(-dt_s / p.att_tau_s))
        self.vel = self.vel + (self.accel - p.drag_m_s2(self.vel - wind_m_s)) * dt_s
        return self.vel


#: Identified on ArduCopter 4.7 SITL by tests/bench/ardupilot_sysid.py (docs/plant.md).
ARDUPILOT = ResponseParams(delay_s=0.12, accel_max_m_s2=2.5102, jerk_max_m_s3=5.6428,
                           pos_p_1_s=0.4436, pos_error_max_m=0.7336, vel_p_1_s=4.4693,
                           vel_i_1_s2=3.113, att_tau_s=0.049, drag_1_s=0.2666,
                           drag_quad_1_m=0.0201, lean_max_deg=40.0584)
#: PX4's documented multicopter defaults (docs/plant.md): MPC_ACC_HOR 3 m/s^2 and MPC_JERK_AUTO
#: 4 m/s^3 shape the target, MPC_XY_VEL_P_ACC 1.8 and MPC_XY_VEL_I_ACC 0.4 the velocity loop,
#: MPC_TILTMAX_AIR 45 deg; no position target (OFFBOARD velocity-only leaves the position
#: setpoint unset, so MPC_XY_P is unused); attitude lag 1 / MC_ROLL_P (6.5); the delay a guess,
#: the drag the identified airframe's.
PX4 = ResponseParams(delay_s=0.05, accel_max_m_s2=3.0, jerk_max_m_s3=4.0, pos_p_1_s=0.0,
                     pos_error_max_m=2.0, vel_p_1_s=1.8, vel_i_1_s2=0.4, att_tau_s=0.15,
                     drag_1_s=ARDUPILOT.drag_1_s, drag_quad_1_m=ARDUPILOT.drag_quad_1_m,
                     lean_max_deg=45.0)
#: The plants the simulator offers: the paper's kinematic model or an autopilot's response.
PLANTS: dict[str, ResponseParams | None] = {"kinematic": None, "ardupilot": ARDUPILOT,
                                             "px4": PX4}
#: Each flavour's plant unless told otherwise.
FLAVOUR_PLANT = {"px4": "kinematic", "ardupilot": "kinematic"}


def plant_params(name: str) -> ResponseParams | None:
    """The named plant's response (None: kinematic); ValueError for an unknown name."""
    if name not in PLANTS:
        raise ValueError(f"plant={name!r} must be one of {', '.join(PLANTS)}")
    return PLANTS[name]
