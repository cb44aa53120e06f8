"""System identification of ArduCopter GUIDED velocity control, as the outer loop sees it.

Flies ArduCopter SITL (`tests/support/sitl.py`) through velocity steps, ramps and a reversal in
still air and in wind (steps of SIM_WIND_SPD, SIM_WIND_TURB), sending velocity-only
SET_POSITION_TARGET_LOCAL_NED on every LOCAL_POSITION_NED at 25 Hz, as `gcs/flight/fly.py` does;
records command, velocity and position on the vehicle's clock; then fits the plant of
`sitl_harness/plant.py` (delay, jerk/acceleration-limited shaping, position and velocity loop,
attitude lag, drag; the lean limit is the read-back ANGLE_MAX) by Nelder-Mead on the velocity
response, and prints JSON: the autopilot's parameters, the fit, RMS per experiment and kind,
and the position-hold findings. See docs/plant.md.

Run: ``python tests/bench/ardupilot_sysid.py [--out DIR] [--recording DIR/recording.json]
[--iterations N] [--write-model tests/data/ardupilot/velocity_response.json]``: about 1 minute
of flying (two SITL instances at SPEEDUP 5, with SIM_WIND_T 1) and 2 of fitting;
``--recording`` refits a recording without flying, ``--iterations 0`` evaluates the committed
model instead.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import random
import signal
import sys
import tempfile
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as M

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from sitl_harness.physics import Kinematics, VehicleLimits, WindSettings  # noqa: E402
from sitl_harness.plant import PLANTS, ResponseParams, ResponseState  # noqa: E402
from tests.support.sitl import Sitl, launch  # noqa: E402

HOME_LAT_DEG, HOME_LON_DEG = 27.535, -80.352
ALT_M = 10.0
RATE_HZ = 25.0
SPEEDUP = 5.0
_VELOCITY_ONLY_MASK = 0x7 | 0x1C0 | 0x400 | 0x800  # as gcs/flight/fly.py
_GUIDED = 4
PARAMS_READ = (
    "WPNAV_ACCEL",
    "WPNAV_SPEED",
    "WPNAV_JERK",
    "PSC_JERK_XY",
    "PSC_JERK_NE",
    "ANGLE_MAX",
    "PSC_ANGLE_MAX",
    "PSC_POSXY_P",
    "PSC_NE_POS_P",
    "PSC_VELXY_P",
    "PSC_NE_VEL_P",
    "PSC_VELXY_I",
    "PSC_NE_VEL_I",
    "PSC_VELXY_D",
    "PSC_NE_VEL_D",
    "ATC_INPUT_TC",
    "GUID_OPTIONS",
    "GUID_TIMEOUT",
    "LOIT_ACC_MAX",
    "SIM_WIND_T",
    "SIM_WIND_T_ALT",
)
# SITL's default SIM_WIND_T 0 fades the wind linearly to nothing below SIM_WIND_T_ALT (60 m):
# at the experiments' 10 m, SIM_WIND_SPD 8 would be only about 1.3 m/s. SIM_WIND_T 1 gives the
# full SIM_WIND_SPD at every height, so the wind the fit replays is the wind that blew (read
# back above: SIM_WIND_T, SIM_WIND_T_ALT).
SITL_PARAMS = {"SIM_WIND_T": 1.0}

# A segment: (duration_s, speed_m_s, heading_deg, ramp), the command ramping linearly from the
# previous segment's end value when ramp, else a step; wind events: (t_s, name, value).
Segment = tuple[float, float, float, bool]


@dataclass(frozen=True)
class Experiment:
    """One scripted run from a hover: its command segments and parameter changes."""

    name: str
    kind: str  # step | reversal | ramp | wind_step | gust | lean
    segments: tuple[Segment, ...]
    wind: tuple[tuple[float, str, float], ...] = ()

    @property
    def duration_s(self) -> float:
        return sum(s[0] for s in self.segments)

    def command(self, t_s: float) -> tuple[float, float]:
        """Commanded ground velocity (north, east m/s) at t_s into the experiment."""
        prev = (0.0, 0.0)
        t0 = 0.0
        for dur, speed, hdg, ramp in self.segments:
            end = (speed * math.cos(math.radians(hdg)), speed * math.sin(math.radians(hdg)))
            if t_s < t0 + dur:
                if not ramp:
                    return end
                f = (t_s - t0) / dur
                return (prev[0] + f * (end[0] - prev[0]), prev[1] + f * (end[1] - prev[1]))
            prev, t0 = end, t0 + dur
        return prev


def _step(speed: float, hdg: float, hold_s: float = 10.0) -> tuple[Segment, ...]:
    return ((3.0, 0.0, 0.0, False), (hold_s, speed, hdg, False), (10.0, 0.0, 0.0, False))


STILL = (
    Experiment("step1_000", "step", _step(1.0, 0.0)),
    Experiment("step3_090", "step", _step(3.0, 90.0)),
    Experiment("step5_225", "step", _step(5.0, 225.0)),
    Experiment("step8_000", "step", _step(8.0, 0.0, 12.0)),
    Experiment("step8_180", "step", _step(8.0, 180.0, 12.0)),
    Experiment(
        "reversal5_090",
        "reversal",
        (
            (3.0, 0.0, 0.0, False),
            (10.0, 5.0, 90.0, False),
            (10.0, 5.0, 270.0, False),
            (10.0, 0.0, 0.0, False),
        ),
    ),
    Experiment(
        "ramp8_045",
        "ramp",
        (
            (3.0, 0.0, 0.0, False),
            (8.0, 8.0, 45.0, True),
            (4.0, 8.0, 45.0, False),
            (8.0, 0.0, 0.0, True),
            (6.0, 0.0, 0.0, False),
        ),
    ),
    Experiment(
        "ramp3_270",
        "ramp",
        (
            (3.0, 0.0, 0.0, False),
            (3.0, 3.0, 270.0, True),
            (5.0, 3.0, 270.0, False),
            (3.0, 0.0, 0.0, True),
            (6.0, 0.0, 0.0, False),
        ),
    ),
)
# SIM_WIND_DIR is where the wind comes from: 0 blows towards the south.
WIND = (
    Experiment(
        "windstep8_hover",
        "wind_step",
        ((30.0, 0.0, 0.0, False),),
        ((3.0, "SIM_WIND_DIR", 0.0), (3.0, "SIM_WIND_SPD", 8.0)),
    ),
    Experiment("wind8_into5", "lean", _step(5.0, 0.0, 12.0)),
    Experiment("wind8_down5", "step", _step(5.0, 180.0)),
    Experiment("wind8_cross5", "step", _step(5.0, 90.0)),
    Experiment("wind8_at45_5", "lean", _step(5.0, 315.0, 12.0)),
    Experiment("wind8_into8", "lean", _step(8.0, 0.0, 12.0)),
    Experiment(
        "windoff_hover", "wind_step", ((25.0, 0.0, 0.0, False),), ((3.0, "SIM_WIND_SPD", 0.0),)
    ),
    Experiment(
        "windstep8_fly3",
        "wind_step",
        ((3.0, 0.0, 0.0, False), (25.0, 3.0, 0.0, False), (8.0, 0.0, 0.0, False)),
        ((3.0, "SIM_WIND_DIR", 270.0), (10.0, "SIM_WIND_SPD", 8.0)),
    ),
    Experiment("gust_hover", "gust", ((25.0, 0.0, 0.0, False),), ((0.0, "SIM_WIND_TURB", 2.0),)),
    Experiment("gust_fly5", "gust", _step(5.0, 45.0, 12.0)),
)
GROUPS = {"still": STILL, "wind": WIND}


class Vehicle:
    """A pymavlink connection to one SITL, paced by its time_boot_ms."""

    def __init__(self, endpoint: str) -> None:
        self.m = mavutil.mavlink_connection(endpoint, source_system=255, source_component=190)
        self.m.wait_heartbeat(timeout=30)
        self.t_s = 0.0
        self.armed = False
        self.texts: list[str] = []

    def command(self, cmd: int, *params: float) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        self.m.mav.command_long_send(self.m.target_system, self.m.target_component, cmd, 0, *p)

    def recv(self) -> Any:
        msg = self.m.recv_match(blocking=True, timeout=5)
        if msg is None:
            raise TimeoutError("SITL silent for 5 s")
        if hasattr(msg, "time_boot_ms"):
            self.t_s = msg.time_boot_ms / 1000.0
        kind = msg.get_type()
        if kind == "HEARTBEAT" and msg.get_srcComponent() == 1:
            self.armed = bool(msg.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
        elif kind == "STATUSTEXT":
            self.texts.append(msg.text)
        return msg

    def param(self, name: str) -> float | None:
        self.m.mav.param_request_read_send(
            self.m.target_system, self.m.target_component, name.encode(), -1
        )
        t_end = self.t_s + 3.0
        while self.t_s < t_end:
            msg = self.recv()
            if msg.get_type() == "PARAM_VALUE" and msg.param_id == name:
                return float(msg.param_value)
        return None

    def set_param(self, name: str, value: float) -> None:
        self.m.mav.param_set_send(
            self.m.target_system,
            self.m.target_component,
            name.encode(),
            value,
            M.MAV_PARAM_TYPE_REAL32,
        )

    def send_velocity(self, vn: float, ve: float, alt_m: float) -> None:
        vz = min(max(-(ALT_M - alt_m), -1.0), 1.0)  # gcs/flight/fly.py: gain 1/s, max 1 m/s
        self.m.mav.set_position_target_local_ned_send(
            int(self.t_s * 1000) & 0xFFFFFFFF,
            self.m.target_system,
            self.m.target_component,
            M.MAV_FRAME_LOCAL_NED,
            _VELOCITY_ONLY_MASK,
            0,
            0,
            0,
            vn,
            ve,
            vz,
            0,
            0,
            0,
            0,
            0,
        )

    def wait_until(self, pred: Callable[[Any], bool], limit_s: float, what: str) -> None:
        t_end = self.t_s + limit_s
        while not pred(self.recv()):
            if self.t_s > t_end:
                raise TimeoutError(f"{what}: not within {limit_s} s; {self.texts[-5:]}")


def _streams(v: Vehicle) -> None:
    """Ask for the streams (it sends only HEARTBEAT unasked, docs/ardupilot.md); SYSTEM_TIME
    paces everything by the vehicle's clock before it has a position."""
    for msg_id in (M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, M.MAVLINK_MSG_ID_ATTITUDE):
        v.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / RATE_HZ)
    v.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_SYSTEM_TIME, 2e5)
    v.wait_until(lambda m: m.get_type() == "SYSTEM_TIME", 30, "SYSTEM_TIME")


def _take_off(v: Vehicle) -> None:
    v.command(M.MAV_CMD_DO_SET_MODE, 1, _GUIDED)
    next_arm_s = 0.0
    while not v.armed:
        if v.t_s >= next_arm_s:
            v.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
            next_arm_s = v.t_s + 2.0
        v.recv()
        if v.t_s > 120:
            raise TimeoutError(f"not armable by 120 s: {v.texts[-5:]}")
    v.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, ALT_M)
    v.wait_until(
        lambda m: m.get_type() == "LOCAL_POSITION_NED" and -m.z > ALT_M - 0.3, 60, "take-off"
    )


def _fly(v: Vehicle, exp: Experiment) -> dict[str, Any]:
    """Fly one experiment from where the vehicle is; its samples at each LOCAL_POSITION_NED."""
    rows: list[list[float]] = []
    events = list(exp.wind)
    t0: float | None = None
    lean = 0.0
    while True:
        msg = v.recv()
        kind = msg.get_type()
        if kind == "ATTITUDE":
            lean = math.degrees(math.acos(min(1.0, math.cos(msg.roll) * math.cos(msg.pitch))))
            continue
        if kind != "LOCAL_POSITION_NED":
            continue
        if t0 is None:
            t0 = v.t_s
        t = v.t_s - t0
        while events and events[0][0] <= t:
            _, name, value = events.pop(0)
            v.set_param(name, value)
        if t >= exp.duration_s:
            break
        cn, ce = exp.command(t)
        v.send_velocity(cn, ce, -msg.z)
        rows.append([round(t, 3), cn, ce, msg.vx, msg.vy, msg.x, msg.y, -msg.z, round(lean, 2)])
    return {
        "name": exp.name,
        "kind": exp.kind,
        "wind": [list(e) for e in exp.wind],
        "columns": ["t_s", "cmd_n", "cmd_e", "vn", "ve", "n", "e", "alt", "lean_deg"],
        "rows": rows,
    }


def record_group(name: str, sitl: Sitl, out: dict[str, Any]) -> None:
    """Take off on ``sitl`` and fly the group's experiments."""
    v = Vehicle(sitl.endpoint)
    _streams(v)
    params = {p: v.param(p) for p in PARAMS_READ}
    _take_off(v)
    print(f"{name}: airborne at {v.t_s:.1f} s", file=sys.stderr, flush=True)
    flown = []
    for e in GROUPS[name]:
        flown.append(_fly(v, e))
        print(f"{name}: {e.name} done at {v.t_s:.1f} s", file=sys.stderr, flush=True)
    out[name] = {"params": {k: x for k, x in params.items() if x is not None}, "experiments": flown}


def record(run_root: Path) -> dict[str, Any]:
    """Both groups at once, on two SITL instances (each stopped whatever happens)."""
    out: dict[str, Any] = {}
    errors: list[BaseException] = []
    sitls: list[Sitl] = []

    def run(name: str, sitl: Sitl) -> None:
        try:
            record_group(name, sitl, out)
        except BaseException as e:  # reported below, after both threads end
            errors.append(e)

    try:
        for _ in GROUPS:
            sitls.append(
                launch(
                    HOME_LAT_DEG,
                    HOME_LON_DEG,
                    run_root,
                    speedup=SPEEDUP,
                    params=SITL_PARAMS,
                    taken={s.index for s in sitls},
                )
            )
        threads = [
            threading.Thread(target=run, args=(g, s)) for g, s in zip(GROUPS, sitls, strict=True)
        ]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
    finally:
        for s in sitls:
            s.stop()
    if errors:
        raise errors[0]
    return out


# ---------------------------------------------------------------------------- the fit
DT_S = 0.02  # the simulator's physics step (50 Hz)
FIT_KINDS = ("step", "reversal", "ramp", "wind_step", "lean")  # gusts: unknown realisation
_FITTED = (
    "accel_max_m_s2",
    "jerk_max_m_s3",
    "pos_p_1_s",
    "pos_error_max_m",
    "vel_p_1_s",
    "vel_i_1_s2",
    "att_tau_s",
    "drag_1_s",
    "drag_quad_1_m",
)
# The lean limit is not fitted but is the autopilot's ANGLE_MAX as read back (the recording's
# lean-limited runs hold exactly that tilt): left free, the velocity RMS is flat along a valley
# from about 18 to 33 deg (the model's isotropic limit and its shaped target, which runs on
# while the vehicle is lean-limited, are not ArduPilot's: docs/plant.md), and Nelder-Mead wanders
# along it to loop gains and drag the tilt contradicts. Fixed, the drag is what holds the
# measured airspeed at that tilt.
# The fit starts from the committed model (a refit of a new recording converges from there;
# --iterations 0 evaluates it as it is).
_START = PLANTS["ardupilot"]
assert _START is not None


@dataclass
class Trace:
    """One recorded experiment on the simulator's time grid."""

    name: str
    kind: str
    t_s: np.ndarray  # sample times
    cmd: np.ndarray  # (steps, 2) command held between samples
    wind: np.ndarray  # (steps, 2) wind towards north/east
    vel: np.ndarray  # (samples, 2) measured velocity
    pos: np.ndarray  # (samples, 2) measured position
    lean_deg: np.ndarray

    @property
    def index(self) -> np.ndarray:
        return np.minimum(np.round(self.t_s / DT_S).astype(int), len(self.cmd) - 1)


def _wind_vector(speed_m_s: float, from_deg: float) -> tuple[float, float]:
    to = math.radians(from_deg + 180.0)
    return (speed_m_s * math.cos(to), speed_m_s * math.sin(to))


def traces(rec: dict[str, Any]) -> list[Trace]:
    """The recording's experiments, with the wind in force replayed across each group."""
    out = []
    for group in rec.values():
        wind = {"SIM_WIND_SPD": 0.0, "SIM_WIND_DIR": 0.0}
        for x in group["experiments"]:
            rows = np.array(x["rows"], dtype=float)
            t = rows[:, 0]
            steps = round(float(t[-1]) / DT_S) + 1
            grid = np.arange(steps) * DT_S
            k = np.clip(np.searchsorted(t, grid + 1e-9, side="right") - 1, 0, len(t) - 1)
            w = np.zeros((steps, 2))
            events = sorted(x["wind"])
            for i, tg in enumerate(grid):
                while events and events[0][0] <= tg:
                    _, name, value = events.pop(0)
                    wind[name] = value
                w[i] = _wind_vector(wind["SIM_WIND_SPD"], wind["SIM_WIND_DIR"])
            for _, name, value in events:
                wind[name] = value
            out.append(
                Trace(
                    x["name"], x["kind"], t, rows[k, 1:3], w, rows[:, 3:5], rows[:, 5:7], rows[:, 8]
                )
            )
    return out


def _complex(v: np.ndarray) -> np.ndarray:
    return v[..., 0] + 1j * v[..., 1]


def simulate(params: ResponseParams, runs: Sequence[Trace]) -> list[np.ndarray]:
    """Every run's ground velocity at its sample times, all runs in one batch."""
    steps = max(len(r.cmd) for r in runs)
    cmd = _complex(
        np.stack([np.pad(r.cmd, ((0, steps - len(r.cmd)), (0, 0)), mode="edge") for r in runs])
    )
    wind = _complex(
        np.stack([np.pad(r.wind, ((0, steps - len(r.wind)), (0, 0)), mode="edge") for r in runs])
    )
    state = ResponseState(
        params, DT_S, vel_m_s=_complex(np.stack([r.vel[0] for r in runs])), wind_m_s=wind[:, 0]
    )
    v = np.empty_like(cmd)
    for i in range(steps):
        v[:, i] = state.step(DT_S, cmd[:, i], wind[:, i])
    return [np.stack([v[j, r.index].real, v[j, r.index].imag], axis=-1) for j, r in enumerate(runs)]


def rms_m_s(sim: np.ndarray, real: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum((sim - real) ** 2, axis=1))))


def _overall(params: ResponseParams, runs: Sequence[Trace]) -> float:
    errs = [
        np.sum((s - r.vel) ** 2, axis=1) for s, r in zip(simulate(params, runs), runs, strict=True)
    ]
    return float(np.sqrt(np.mean(np.concatenate(errs))))


def nelder_mead(
    f: Callable[[np.ndarray], float], x0: np.ndarray, step: float, iters: int
) -> tuple[np.ndarray, float]:
    """Minimise f from x0 (standard reflection/expansion/contraction/shrink)."""
    simplex = [x0] + [x0 + step * e for e in np.eye(len(x0))]
    values = [f(x) for x in simplex]
    for _ in range(iters):
        order = np.argsort(values)
        simplex = [simplex[i] for i in order]
        values = [values[i] for i in order]
        centre = np.mean(simplex[:-1], axis=0)
        xr = centre + (centre - simplex[-1])
        fr = f(xr)
        if fr < values[0]:
            xe = centre + 2.0 * (centre - simplex[-1])
            fe = f(xe)
            simplex[-1], values[-1] = (xe, fe) if fe < fr else (xr, fr)
        elif fr < values[-2]:
            simplex[-1], values[-1] = xr, fr
        else:
            xc = centre + 0.5 * (simplex[-1] - centre)
            fc = f(xc)
            if fc < values[-1]:
                simplex[-1], values[-1] = xc, fc
            else:
                simplex = [simplex[0] + 0.5 * (x - simplex[0]) for x in simplex]
                values = [values[0]] + [f(x) for x in simplex[1:]]
    best = int(np.argmin(values))
    return simplex[best], values[best]


def fit(runs: Sequence[Trace], iters: int, lean_max_deg: float) -> ResponseParams:
    """Nelder-Mead on the log of the fitted parameters, then a scan of the delay, then again,
    with the lean limit ``lean_max_deg`` (no iterations: the committed model as it is)."""
    if iters <= 0:
        return _START
    fitted = [r for r in runs if r.kind in FIT_KINDS]

    def params_of(x: np.ndarray, delay_s: float) -> ResponseParams:
        values = dict(zip(_FITTED, np.exp(x), strict=True))
        return dataclasses.replace(_START, delay_s=delay_s, lean_max_deg=lean_max_deg, **values)

    def cost(delay_s: float) -> Callable[[np.ndarray], float]:
        return lambda x: _overall(params_of(x, delay_s), fitted)

    x = np.log([getattr(_START, n) for n in _FITTED])
    delay_s = _START.delay_s
    x, _ = nelder_mead(cost(delay_s), x, 0.3, iters)
    scan = {d: cost(d)(x) for d in np.arange(0.0, 0.32, 2 * DT_S)}
    delay_s = float(min(scan, key=lambda d: scan[d]))
    x, _ = nelder_mead(cost(delay_s), x, 0.1, iters)
    return params_of(x, round(delay_s, 3))


def through_simulator(params: ResponseParams, run: Trace) -> np.ndarray:
    """The run's command sequence through the simulator's own `Kinematics` with ``params``:
    its ground velocity at the run's sample times."""
    kin = Kinematics(VehicleLimits(), WindSettings(), random.Random(0), response=params)
    kin.on_ground = False
    kin.down_m = -ALT_M
    v = np.empty_like(run.cmd)
    for i, (cmd, wind) in enumerate(zip(run.cmd, run.wind, strict=True)):
        kin.set_mean_wind(float(wind[0]), float(wind[1]))
        kin.step(DT_S, float(cmd[0]), float(cmd[1]), 0.0, motors_on=True)
        v[i] = kin.ground_velocity()[:2]
    return v[run.index]


def _by_kind(rms: dict[str, float], runs: Sequence[Trace]) -> dict[str, float]:
    kinds: dict[str, list[float]] = {}
    for r in runs:
        kinds.setdefault(r.kind, []).append(rms[r.name] ** 2)
    return {k: round(math.sqrt(sum(v) / len(v)), 3) for k, v in kinds.items()}


def _leakage(run: Trace, sim: np.ndarray, t_step_s: float) -> dict[str, float]:
    """Peak ground-velocity and position error in the 12 s after a wind step, per m/s of the
    step, and the 1/e decay time of the velocity error from its peak; the model's beside the
    real."""
    after = (run.t_s >= t_step_s) & (run.t_s < t_step_s + 12.0)
    dw = float(np.hypot(*(run.wind[-1] - run.wind[0])))
    out: dict[str, float] = {}
    for label, vel in (("real", run.vel), ("model", sim)):
        speed = np.hypot(*(vel[after] - run.cmd[run.index][after]).T)
        k = int(np.argmax(speed))
        below = np.nonzero(speed[k:] < speed[k] / math.e)[0]
        out[f"{label}_peak_m_s_per_m_s"] = round(float(speed[k]) / dw, 4)
        out[f"{label}_decay_s"] = round(
            float(run.t_s[after][k + below[0]] - run.t_s[after][k]) if len(below) else math.nan, 2
        )
    pos = (
        run.pos[after]
        - run.pos[after][0]
        - np.cumsum(run.cmd[run.index][after] * np.gradient(run.t_s[after])[:, None], axis=0)
    )
    out["real_peak_pos_m_per_m_s"] = round(float(np.max(np.hypot(*pos.T))) / dw, 4)
    out["real_final_pos_m"] = round(float(np.hypot(*pos[-1])), 3)
    return out


def findings(runs: Sequence[Trace], sims: Sequence[np.ndarray]) -> dict[str, Any]:
    """What the recording says about position hold, wind and gust leakage and the lean
    limit (metres, m/s, degrees)."""
    by = {r.name: (r, s) for r, s in zip(runs, sims, strict=True)}

    def final_vs_integral(name: str) -> float:
        r = by[name][0]
        integral = np.sum(r.cmd[r.index][:-1] * np.diff(r.t_s)[:, None], axis=0)
        return round(float(np.hypot(*(r.pos[-1] - r.pos[0] - integral))), 2)

    gust_h = by["gust_hover"][0]
    gust_f = by["gust_fly5"][0]
    hold = (gust_f.t_s > 6.0) & (gust_f.t_s < 15.0)
    into8 = by["wind8_into8"][0]
    cruise = (into8.t_s > 10.0) & (into8.t_s < 15.0)
    at45 = by["wind8_at45_5"][0]
    cruise45 = (at45.t_s > 8.0) & (at45.t_s < 15.0)
    v45 = at45.vel[cruise45].mean(axis=0)
    c45 = at45.cmd[at45.index][cruise45].mean(axis=0)
    return {
        "final_position_minus_integral_of_command_m": {
            n: final_vs_integral(n)
            for n in (
                "step5_225",
                "step8_000",
                "reversal5_090",
                "ramp8_045",
                "wind8_into8",
                "windstep8_hover",
            )
        },
        "wind_step_8_m_s_hover": _leakage(*by["windstep8_hover"], 3.0),
        "wind_off_8_m_s_hover": _leakage(*by["windoff_hover"], 3.0),
        "wind_step_8_m_s_crosswind_at_3_m_s": _leakage(*by["windstep8_fly3"], 10.0),
        "gust_turb2_hover": {
            "speed_rms_m_s": round(float(np.sqrt(np.mean(np.sum(gust_h.vel**2, axis=1)))), 3),
            "pos_rms_m": round(
                float(
                    np.sqrt(np.mean(np.sum((gust_h.pos - gust_h.pos.mean(axis=0)) ** 2, axis=1)))
                ),
                3,
            ),
        },
        "gust_turb2_5_m_s": {
            "vel_error_rms_m_s": rms_m_s(gust_f.vel[hold], gust_f.cmd[gust_f.index][hold])
        },
        "lean_into_8_m_s_wind": {
            "cmd_m_s": 8.0,
            "ground_speed_m_s": round(float(np.hypot(*into8.vel[cruise].mean(axis=0))), 2),
            "max_lean_deg": round(float(into8.lean_deg.max()), 1),
            "model_ground_speed_m_s": round(
                float(np.hypot(*by["wind8_into8"][1][cruise].mean(axis=0))), 2
            ),
        },
        "lean_5_m_s_at_45_deg_to_8_m_s_wind": {
            "ground_velocity_m_s": [round(float(x), 2) for x in v45],
            "cmd_m_s": [round(float(x), 2) for x in c45],
            "max_lean_deg": round(float(at45.lean_deg.max()), 1),
        },
    }


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--out", type=Path, default=None, help="where the raw recording goes")
    p.add_argument("--recording", type=Path, default=None, help="refit this recording")
    p.add_argument("--write-model", type=Path, default=None, help="write the fitted model")
    p.add_argument("--iterations", type=int, default=150, help="Nelder-Mead iterations")
    a = p.parse_args(argv)
    # SIGTERM unwinds like Ctrl-C, so the SITL instances are stopped.
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))
    if a.recording is not None:
        rec = json.loads(a.recording.read_text())
    else:
        out = a.out or Path(tempfile.mkdtemp(prefix="ap-sysid-"))
        out.mkdir(parents=True, exist_ok=True)
        rec = record(out / "sitl")
        (out / "recording.json").write_text(json.dumps(rec))
        print(f"recording: {out / 'recording.json'}", file=sys.stderr)
    runs = traces(rec)
    angle_max_cdeg = [g["params"].get("ANGLE_MAX") for g in rec.values()]
    lean_max_deg = (
        angle_max_cdeg[0] / 100.0 if angle_max_cdeg[0] is not None else _START.lean_max_deg
    )
    params = fit(runs, a.iterations, lean_max_deg)
    sims = simulate(params, runs)
    rms = {r.name: round(rms_m_s(s, r.vel), 3) for r, s in zip(runs, sims, strict=True)}
    fitted = [r for r in runs if r.kind in FIT_KINDS]
    sim_rms = {r.name: round(rms_m_s(through_simulator(params, r), r.vel), 3) for r in runs}
    model = {k: round(float(v), 4) for k, v in dataclasses.asdict(params).items()}
    result = {
        "autopilot_params": {g: rec[g]["params"] for g in rec},
        "fitted": model,
        "fit_rms_m_s": {
            "overall": round(_overall(params, fitted), 3),
            "by_kind": _by_kind(rms, runs),
            "by_experiment": rms,
        },
        "sim_vs_real_rms_m_s": {
            "overall": round(math.sqrt(np.mean([sim_rms[r.name] ** 2 for r in fitted])), 3),
            "by_kind": _by_kind(sim_rms, runs),
            "by_experiment": sim_rms,
        },
        "findings": findings(runs, sims),
    }
    if a.write_model is not None:
        leak = result["findings"]["wind_step_8_m_s_hover"]
        a.write_model.write_text(
            json.dumps(
                {
                    "source": "tests/bench/ardupilot_sysid.py (docs/plant.md)",
                    "fit_rms_m_s": result["fit_rms_m_s"]["overall"],
                    "sim_vs_real_rms_m_s": result["sim_vs_real_rms_m_s"]["overall"],
                    "wind_step_leakage": {
                        "peak_m_s_per_m_s": leak["model_peak_m_s_per_m_s"],
                        "decay_s": leak["model_decay_s"],
                    },
                    "params": model,
                },
                indent=1,
            )
            + "\n"
        )
    print(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
