"""How an autopilot's own horizontal velocity control responds to a velocity setpoint.

The plant an outer loop (`gcs/flight/fly.py`) sees in ArduCopter GUIDED or PX4 OFFBOARD is not the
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
   limited by the tilt ``lean_max_deg`` with its part across the velocity target kept first
   (ArduPilot's ``limit_accel_xy``);
4. the achieved acceleration follows it with the attitude loop's lag ``att_tau_s``; drag on the
   airspeed ``v - w`` (``drag_1_s`` linear plus ``drag_quad_1_m`` quadratic) is what the wind
   does to the vehicle, and with the tilt limit it sets the most airspeed it can hold.

`ResponseState.step` works on vectors north + 1j * east: a complex number for one vehicle (the
simulator, with Python's arithmetic) or a numpy array of them (the identification's fit, every
experiment at once), with the same code.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["FLAVOUR_PLANT", "PLANTS", "ResponseParams", "ResponseState", "plant_params"]

G_M_S2 = 9.80665
#: A horizontal vector north + 1j * east (m, m/s, m/s^2): a complex number for one vehicle, a
#: numpy array of them for a batch; numpy's functions take both.
Vec = Any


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
        for name in (
            "accel_max_m_s2",
            "jerk_max_m_s3",
            "vel_p_1_s",
            "att_tau_s",
            "pos_error_max_m",
        ):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name}={getattr(self, name)} must be > 0")
        if not 0 < self.lean_max_deg < 80:
            raise ValueError(f"lean_max_deg={self.lean_max_deg} must be within (0, 80)")

    @property
    def accel_lean_m_s2(self) -> float:
        """The most horizontal acceleration the tilt limit allows."""
        return G_M_S2 * math.tan(math.radians(self.lean_max_deg))

    def drag_m_s2(self, air_m_s: Vec) -> Vec:
        """The deceleration drag gives at airspeed ``air_m_s``."""
        return (self.drag_1_s + self.drag_quad_1_m * abs(air_m_s)) * air_m_s


@dataclass(frozen=True, slots=True)
class _Ops:
    """The element-wise functions the plant needs: Python's for one vehicle (fast on
    scalars), numpy's for a batch."""

    minimum: Callable[[Any, Any], Any]
    maximum: Callable[[Any, Any], Any]
    sqrt: Callable[[Any], Any]
    where: Callable[[Any, Any, Any], Any]


_SCALAR = _Ops(min, max, math.sqrt, lambda c, a, b: a if c else b)
_NUMPY = _Ops(np.minimum, np.maximum, np.sqrt, np.where)


def _limit(ops: _Ops, v: Vec, max_len: float) -> Vec:
    """v with each vector shortened to at most max_len."""
    return v * ops.minimum(1.0, max_len / ops.maximum(abs(v), 1e-12))


def _limit_cross_first(ops: _Ops, a: Vec, direction: Vec, max_len: float) -> Vec:
    """a limited to max_len keeping its part across ``direction`` first (ArduPilot's
    ``limit_accel_xy``: the cross-track acceleration is honoured, the along-track one gives
    way); a plain length limit where there is no direction."""
    n = abs(direction)
    u = direction / ops.maximum(n, 1e-12)
    rel = a * u.conjugate()  # (along, cross) as a complex number
    cross = ops.minimum(ops.maximum(rel.imag, -max_len), max_len)
    room = ops.sqrt(ops.maximum(max_len * max_len - cross * cross, 0.0))
    along = ops.minimum(ops.maximum(rel.real, -room), room)
    return ops.where(n > 1e-6, (along + 1j * cross) * u, _limit(ops, a, max_len))


def _sqrt_controller(ops: _Ops, error: Vec, p: float, second_ord_lim: float) -> Vec:
    """ArduPilot's sqrt_controller on vectors: p * error near zero, sqrt(2 D |e|) beyond."""
    n = abs(error)
    linear = second_ord_lim / (p * p)
    out_len = ops.where(
        n <= linear, p * n, ops.sqrt(2.0 * second_ord_lim * ops.maximum(n - linear / 2.0, 0.0))
    )
    return error * (out_len / ops.maximum(n, 1e-12))


class ResponseState:
    """The plant's state: one vehicle's (complex numbers) or a batch's (numpy arrays of them),
    as the velocity and wind it starts with are."""

    __slots__ = ("_ops", "accel", "accel_t", "i_term", "params", "pos_err", "queue", "vel", "vel_t")

    def __init__(
        self, params: ResponseParams, dt_s: float, vel_m_s: Vec = 0j, wind_m_s: Vec = 0j
    ) -> None:
        """At rest relative to the given ground velocity and steady in the given wind."""
        self.params = params
        self.vel: Vec = vel_m_s + 0 * wind_m_s
        self._ops = _SCALAR if isinstance(self.vel, complex) else _NUMPY
        # Steady: the integrator holds the drag of the airspeed (the tilt into the wind).
        self.accel: Vec = params.drag_m_s2(self.vel - wind_m_s)
        self.i_term: Vec = self.accel
        self.vel_t: Vec = self.vel
        self.accel_t: Vec = 0 * self.vel
        self.pos_err: Vec = 0 * self.vel
        self.queue = [self.vel] * max(0, round(params.delay_s / dt_s))

    def displace(self, d_m: Vec) -> None:
        """The vehicle was moved by d_m (a scripted drift): its position error grows by it."""
        self.pos_err = self.pos_err - d_m

    def step(self, dt_s: float, cmd_m_s: Vec, wind_m_s: Vec) -> Vec:
        """Advance dt_s with a commanded ground velocity and the wind; returns the ground
        velocity (m/s)."""
        p = self.params
        ops = self._ops
        self.queue.append(cmd_m_s)
        cmd = self.queue.pop(0)
        # Shaping of the velocity target (jerk- and acceleration-limited).
        a_des = _limit(
            ops,
            _sqrt_controller(
                ops, cmd - self.vel_t, p.jerk_max_m_s3 / p.accel_max_m_s2, p.jerk_max_m_s3
            ),
            p.accel_max_m_s2,
        )
        self.accel_t = self.accel_t + _limit(ops, a_des - self.accel_t, p.jerk_max_m_s3 * dt_s)
        self.vel_t = self.vel_t + self.accel_t * dt_s
        # Position target: integrated velocity target, the error clamped.
        if p.pos_p_1_s > 0:
            self.pos_err = _limit(
                ops, self.pos_err + (self.vel_t - self.vel) * dt_s, p.pos_error_max_m
            )
        vel_err = self.vel_t + p.pos_p_1_s * self.pos_err - self.vel
        lean = p.accel_lean_m_s2
        self.i_term = _limit(ops, self.i_term + p.vel_i_1_s2 * vel_err * dt_s, lean)
        a_cmd = _limit_cross_first(
            ops, self.accel_t + p.vel_p_1_s * vel_err + self.i_term, self.vel_t, lean
        )
        self.accel = self.accel + (a_cmd - self.accel) * (1.0 - math.exp(-dt_s / p.att_tau_s))
        self.vel = self.vel + (self.accel - p.drag_m_s2(self.vel - wind_m_s)) * dt_s
        return self.vel


#: Identified on ArduCopter 4.7 SITL by tests/bench/ardupilot_sysid.py (docs/plant.md), in the
#: full wind at 10 m (SIM_WIND_T 1); lean_max_deg is the read-back ANGLE_MAX, not fitted.
ARDUPILOT = ResponseParams(
    delay_s=0.12,
    accel_max_m_s2=2.5823,
    jerk_max_m_s3=6.1368,
    pos_p_1_s=0.3666,
    pos_error_max_m=0.477,
    vel_p_1_s=3.3834,
    vel_i_1_s2=2.6375,
    att_tau_s=0.0007,
    drag_1_s=0.2349,
    drag_quad_1_m=0.0317,
    lean_max_deg=30.0,
)
#: PX4's documented multicopter defaults (docs/plant.md): MPC_ACC_HOR 3 m/s^2 and MPC_JERK_AUTO
#: 4 m/s^3 shape the target, MPC_XY_VEL_P_ACC 1.8 and MPC_XY_VEL_I_ACC 0.4 the velocity loop,
#: MPC_TILTMAX_AIR 45 deg; no position target (OFFBOARD velocity-only leaves the position
#: setpoint unset, so MPC_XY_P is unused); attitude lag 1 / MC_ROLL_P (6.5); the delay a guess,
#: the drag the identified airframe's.
PX4 = ResponseParams(
    delay_s=0.05,
    accel_max_m_s2=3.0,
    jerk_max_m_s3=4.0,
    pos_p_1_s=0.0,
    pos_error_max_m=2.0,
    vel_p_1_s=1.8,
    vel_i_1_s2=0.4,
    att_tau_s=0.15,
    drag_1_s=ARDUPILOT.drag_1_s,
    drag_quad_1_m=ARDUPILOT.drag_quad_1_m,
    lean_max_deg=45.0,
)
#: The plants the simulator offers: the paper's kinematic model or an autopilot's response.
PLANTS: dict[str, ResponseParams | None] = {"kinematic": None, "ardupilot": ARDUPILOT, "px4": PX4}
#: Each flavour's plant unless told otherwise.
FLAVOUR_PLANT = {"px4": "kinematic", "ardupilot": "ardupilot"}


def plant_params(name: str) -> ResponseParams | None:
    """The named plant's response (None: kinematic); ValueError for an unknown name."""
    if name not in PLANTS:
        raise ValueError(f"plant={name!r} must be one of {', '.join(PLANTS)}")
    return PLANTS[name]
