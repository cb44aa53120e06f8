"""Many simulated vehicles in one process, on one sim clock, plus the asyncio UDP shell.

Contract. ``Simulation`` is pure: ``step()`` advances every vehicle by one physics step
(``1 / physics_hz`` s of sim time), ``deliver(i, datagram)`` hands vehicle i a received datagram
(it is processed at the current sim time, through the vehicle's seeded inbound fault injector),
and ``take_outgoing(i)`` returns the datagrams vehicle i has released (after its outbound fault
injector). Sim time is ``steps / physics_hz`` exactly; nothing in here reads a wall clock, so a
test can run minutes of flight in milliseconds. Vehicle i has sysid ``sysid_base + i``, compid 1,
home ``home_spacing_m * i`` metres east of the given home, and its own gust and fault seeds.

Scripted events run on the same clock; one at ``t_s`` takes effect in the first physics step
whose time is >= ``t_s`` (the wind of a step, like its gusts, is the wind at the step's end). A
``WindStep`` sets the mean wind of every vehicle. A ``VehicleFailure`` kills one vehicle (dead
battery, crash): from then on it neither steps, nor sends, nor takes input (datagrams it sent
before and the fault injector still holds back are in flight and still arrive); the shell keeps
its socket bound, and the other vehicles carry on. A ``RadioOutage`` silences one vehicle's
radio both ways for a while; the vehicle flies on meanwhile (its GCS-loss failsafe acts).

``serve()`` is the thin shell: one UDP endpoint per vehicle, a single asyncio loop that keeps sim
time at ``speedup`` times wall time (falling behind rather than skipping physics when the CPU
cannot keep up), flushing outgoing datagrams after every step and every received datagram.

Lock-step (``lockstep_wall_s`` > 0, ``--lockstep-wall-s``; for tests of our own ground station):
a vehicle that has heard a ground station does not run past the point where its own timeouts
could fire for want of it (`SimVehicle.gcs_hold_s`: half the setpoint timeout past the last
setpoint while it flies on them, half the GCS-loss timeout past the last GCS heartbeat
otherwise): there the simulation waits for a datagram, up to ``lockstep_wall_s`` of wall time,
and the time waited is not caught up. So a ground station starved of CPU for a moment (a busy
machine, at 30x 33 ms of wall time is a second of the vehicle's) is not a ground station gone;
one that stays silent longer is let go and the vehicle's failsafes act as without lock-step.
Each vehicle asks the ground station TIMESYNC at 10 Hz (``timesync_period_s``) and runs at most
0.5 s past the newest request answered, so a ground station working through a backlog is
waited for too. Sim time starts when a ground station connects (it waits up to 30 s for one).
While a vehicle waits and the ground station is silent, it sends its heartbeat, and its
TIMESYNC request of the moment, every 0.2 s of wall time, so that a ground station started (or
restarted) meanwhile finds it, answers it, and keeps its clock on the vehicle's.
Real autopilots do not wait: keep it off to measure what a vehicle does.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import logging
import math
import random
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from sitl_harness.autopilot import FLAVOUR_DEFAULTS, Autopilot, AutopilotSettings
from sitl_harness.faults import FaultInjector, FaultSettings
from sitl_harness.physics import (
    DriftEvent,
    Kinematics,
    LocalTangentPlane,
    VehicleLimits,
    WindSettings,
    WindStep,
)
from sitl_harness.plant import FLAVOUR_PLANT, plant_params
from sitl_harness.signing import TimestampStore
from sitl_harness.transport import Address, MavlinkCodec, UdpEndpoint

__all__ = [
    "RadioOutage",
    "SimSettings",
    "SimVehicle",
    "Simulation",
    "VehicleAddress",
    "VehicleFailure",
    "serve",
]

_log = logging.getLogger(__name__)

# Sim times are sums of float steps: an event or a wake-up this close to a step counts as due.
_TIME_EPS_S = 1e-9
#: Lock-step: how long the simulation waits for a ground station to connect, wall seconds.
_FIRST_GCS_WALL_S = 30.0
#: ... sending each vehicle's heartbeat this often meanwhile, and during any lock-step wait in
#: which the ground station stays silent (wall seconds).
_BEACON_WALL_S = 0.2


@dataclass(frozen=True, slots=True)
class VehicleFailure:
    """Vehicle ``index`` (0-based) fails at sim time ``t_s`` (seconds since the start)."""

    index: int
    t_s: float

    def __post_init__(self) -> None:
        if self.index < 0:
            raise ValueError(f"index={self.index} must be >= 0 (vehicles are numbered from 0)")
        if not (math.isfinite(self.t_s) and self.t_s >= 0):
            raise ValueError(
                f"t_s={self.t_s} must be a finite number >= 0 (seconds since the simulator started)"
            )


@dataclass(frozen=True, slots=True)
class RadioOutage:
    """Vehicle ``index``'s radio is silent both ways from sim time ``start_s`` until ``end_s``
    (seconds since the start); the vehicle flies on (its link-loss failsafe acts)."""

    index: int
    start_s: float
    end_s: float

    def __post_init__(self) -> None:
        if self.index < 0:
            raise ValueError(f"index={self.index} must be >= 0 (vehicles are numbered from 0)")
        if not (
            math.isfinite(self.start_s)
            and 0 <= self.start_s < self.end_s
            and math.isfinite(self.end_s)
        ):
            raise ValueError(
                f"start_s={self.start_s}, end_s={self.end_s} must be finite with "
                "0 <= start_s < end_s (seconds since the simulator started)"
            )


@dataclass(frozen=True, slots=True)
class SimSettings:
    """Everything that defines a simulation run."""

    vehicles: int = 1
    home_lat_deg: float = 27.535
    home_lon_deg: float = -80.352
    home_alt_m: float = 0.0
    home_spacing_m: float = 5.0  # vehicle i's home is i * spacing metres east of home
    sysid_base: int = 1
    flavour: str = "px4"
    wind: WindSettings = field(default_factory=WindSettings)
    limits: VehicleLimits = field(default_factory=VehicleLimits)
    faults_in: FaultSettings = field(default_factory=FaultSettings)  # GCS -> vehicle
    faults_out: FaultSettings = field(default_factory=FaultSettings)  # vehicle -> GCS
    seed: int = 0
    physics_hz: float = 50.0
    signing_key: bytes | None = None
    signing_state_dir: Path | None = None  # None: keep the signing timestamp in memory only
    gcs_loss_action: str = "rtl"
    gcs_loss_timeout_s: float = 5.0
    timesync_period_s: float = 0.0  # lock-step: TIMESYNC requests to the ground station
    drift_events: tuple[DriftEvent, ...] = ()
    stream_overrides_s: tuple[tuple[int, float | None], ...] = ()
    mission_capacity_items: int | None = None  # None: the flavour's (FLAVOUR_DEFAULTS)
    ekf_settle_s: float | None = None  # None: the flavour's (ArduPilot 40 s, PX4 0)
    mission_ready_s: float | None = None  # None: the flavour's (ArduPilot 2 s, PX4 0)
    land_detect: bool = True  # False: landings go undetected (ArduCopter in ground wind)
    endurance_s: float = 3600.0
    battery_swap_s: float = 0.0
    charge_s: float = 0.0
    wind_steps: tuple[WindStep, ...] = ()  # in increasing time order
    failures: tuple[VehicleFailure, ...] = ()
    radio_outages: tuple[RadioOutage, ...] = ()
    # The horizontal velocity response: "kinematic" (the paper's p_dot = v + w), "ardupilot"
    # or "px4" (the autopilot's own position controller, docs/plant.md); None: the flavour's.
    plant: str | None = None

    def __post_init__(self) -> None:
        if not 1 <= self.vehicles <= 250:
            raise ValueError(f"vehicles={self.vehicles} must be within 1..250")
        if self.sysid_base < 1 or self.sysid_base + self.vehicles - 1 > 255:
            raise ValueError(
                f"sysid_base={self.sysid_base} with {self.vehicles} vehicles leaves 1..255"
            )
        if not 1.0 <= self.physics_hz <= 1000.0:
            raise ValueError(f"physics_hz={self.physics_hz} must be within 1..1000")
        for a, b in itertools.pairwise(self.wind_steps):
            if b.t_s <= a.t_s:
                raise ValueError(
                    f"wind_steps: t_s={b.t_s} follows t_s={a.t_s}; give the steps "
                    "in increasing time order"
                )
        for name, events in (("failures", self.failures), ("radio_outages", self.radio_outages)):
            for e in events:
                if e.index >= self.vehicles:
                    raise ValueError(f"{name}: index={e.index} must be < vehicles={self.vehicles}")
        if self.plant is not None:
            plant_params(self.plant)

    @property
    def plant_name(self) -> str:
        """The plant in use (``plant``, else the flavour's)."""
        return self.plant if self.plant is not None else FLAVOUR_PLANT[self.flavour]

    def autopilot_settings(self, index: int) -> AutopilotSettings:
        """Autopilot settings of vehicle ``index``."""
        defaults = FLAVOUR_DEFAULTS[self.flavour]
        capacity = (
            self.mission_capacity_items
            if self.mission_capacity_items is not None
            else int(defaults["mission_capacity_items"])
        )
        settle_s = self.ekf_settle_s if self.ekf_settle_s is not None else defaults["ekf_settle_s"]
        ready_s = (
            self.mission_ready_s
            if self.mission_ready_s is not None
            else defaults["mission_ready_s"]
        )
        return AutopilotSettings(
            flavour=self.flavour,
            sysid=self.sysid_base + index,
            compid=1,
            gcs_loss_action=self.gcs_loss_action,
            gcs_loss_timeout_s=self.gcs_loss_timeout_s,
            drift_events=self.drift_events,
            stream_overrides_s=self.stream_overrides_s,
            mission_capacity_items=capacity,
            mission_ready_s=ready_s,
            ekf_settle_s=settle_s,
            land_detect=self.land_detect,
            endurance_s=self.endurance_s,
            battery_swap_s=self.battery_swap_s,
            charge_s=self.charge_s,
            timesync_period_s=self.timesync_period_s,
        )


class SimVehicle:
    """One vehicle: autopilot + kinematics + codec + fault injectors, on the shared clock."""

    def __init__(
        self, settings: SimSettings, index: int, *, wall_clock_s: Callable[[], float] = time.time
    ) -> None:
        self.index = index
        self.sysid = settings.sysid_base + index
        self.now_s = 0.0
        self.errors = 0  # unexpected exceptions caught (should stay 0)
        self.failed = False  # a scripted failure: silent and deaf from then on
        self.radio_out = False  # a scripted radio outage: silent and deaf while it lasts
        base = LocalTangentPlane(settings.home_lat_deg, settings.home_lon_deg, settings.home_alt_m)
        lat, lon = base.to_lat_lon(0.0, settings.home_spacing_m * index)
        self.plane = LocalTangentPlane(lat, lon, settings.home_alt_m)
        seed = settings.seed
        # String seeds are hashed deterministically by random.Random (no PYTHONHASHSEED issue).
        self.kin = Kinematics(
            settings.limits,
            settings.wind,
            random.Random(f"{seed}:wind:{self.sysid}"),
            response=plant_params(settings.plant_name),
        )
        ts_store: TimestampStore | None = None
        if settings.signing_key is not None:
            path = (
                settings.signing_state_dir / f"signing-ts-{self.sysid}.txt"
                if settings.signing_state_dir is not None
                else None
            )
            ts_store = TimestampStore(path, wall_clock_s=wall_clock_s)
        self.codec = MavlinkCodec(
            self.sysid, 1, signing_key=settings.signing_key, timestamps=ts_store
        )
        self.fault_in = FaultInjector(settings.faults_in, random.Random(f"{seed}:in:{self.sysid}"))
        self.fault_out = FaultInjector(
            settings.faults_out, random.Random(f"{seed}:out:{self.sysid}")
        )
        self.autopilot = Autopilot(
            settings.autopilot_settings(index),
            self.kin,
            self.plane,
            self._send,
            boot_unix_s=wall_clock_s(),
            seed=seed * 1000 + self.sysid,
        )

    def _send(self, msg: Any) -> None:
        if self.radio_out:
            return
        try:
            data = self.codec.encode(msg)
        except Exception as exc:  # a value out of its wire range must not stop the sim
            self.errors += 1
            _log.warning("sysid %d: cannot encode %s: %s", self.sysid, msg.get_type(), exc)
            return
        self.fault_out.push(data, self.now_s)

    def fail(self, now_s: float) -> None:
        """Die at sim time now_s (scripted failure): no more steps, messages or input."""
        if not self.failed:
            self.failed = True
            _log.info(
                "sysid %d: failed at %.3f s (scripted), silent from now on", self.sysid, now_s
            )

    def step(self, dt_s: float) -> None:
        """Process due input and advance the autopilot by one physics step."""
        if self.failed:
            return
        try:
            self.process_incoming()
            self.autopilot.step(self.now_s, dt_s)
        except Exception:
            # Never expected; counted (tests assert zero) so one vehicle cannot stop the rest.
            self.errors += 1
            _log.exception("sysid %d: step failed", self.sysid)

    def process_incoming(self) -> None:
        """Hand every inbound datagram that is due to the autopilot."""
        for data in self.fault_in.pop_due(self.now_s):
            for msg in self.codec.decode(data):
                self.autopilot.handle(msg, self.now_s)
                if self.autopilot.crashed is not None:  # as the real process would abort
                    self.failed = True
                    _log.error(
                        "sysid %d: crashed at %.3f s: %s; silent from now on",
                        self.sysid,
                        self.now_s,
                        self.autopilot.crashed,
                    )
                    return

    def gcs_hold_s(self) -> float | None:
        """Lock-step: how far this vehicle may run before it must hear from the ground station
        (`Autopilot.gcs_hold_s`); None when it waits for nothing (failed, radio out, or input
        still in its fault injector, which only steps deliver)."""
        if self.failed or self.radio_out or len(self.fault_in):
            return None
        return self.autopilot.gcs_hold_s()

    def deliver(self, data: bytes) -> None:
        """A datagram arrived now (sim time); a failed vehicle, or one whose radio is out,
        ignores it."""
        if self.failed or self.radio_out:
            return
        self.fault_in.push(data, self.now_s)
        self.process_incoming()

    def take_outgoing(self) -> list[bytes]:
        """Datagrams released by the outbound fault injector up to now."""
        return self.fault_out.pop_due(self.now_s)


class Simulation:
    """All vehicles on one sim clock (no I/O)."""

    def __init__(
        self, settings: SimSettings, *, wall_clock_s: Callable[[], float] = time.time
    ) -> None:
        self.settings = settings
        self.dt_s = 1.0 / settings.physics_hz
        self.steps = 0
        self.vehicles = [
            SimVehicle(settings, i, wall_clock_s=wall_clock_s) for i in range(settings.vehicles)
        ]
        self._wind_steps = deque(settings.wind_steps)
        self._failures = deque(sorted(settings.failures, key=lambda f: f.t_s))
        # (sim time, vehicle index, radio out from then on?), in time order.
        self._radio = deque(
            sorted(
                [(o.start_s, o.index, True) for o in settings.radio_outages]
                + [(o.end_s, o.index, False) for o in settings.radio_outages]
            )
        )

    @property
    def now_s(self) -> float:
        """Sim time (s)."""
        return self.steps * self.dt_s

    def step(self) -> None:
        """Advance every vehicle by one physics step."""
        self.steps += 1
        now = self.now_s
        self._apply_due_events(now)
        for v in self.vehicles:
            v.now_s = now
            v.step(self.dt_s)

    def _apply_due_events(self, now_s: float) -> None:
        """Wind steps, failures and radio outages due by now_s take effect (before this step's
        physics)."""
        due_s = now_s + _TIME_EPS_S
        while self._wind_steps and self._wind_steps[0].t_s <= due_s:
            w = self._wind_steps.popleft()
            for v in self.vehicles:
                v.kin.set_mean_wind(w.w0_n_m_s, w.w0_e_m_s)
            _log.info(
                "mean wind %.1f m/s north, %.1f m/s east from %.3f s (scripted)",
                w.w0_n_m_s,
                w.w0_e_m_s,
                now_s,
            )
        while self._failures and self._failures[0].t_s <= due_s:
            self.vehicles[self._failures.popleft().index].fail(now_s)
        while self._radio and self._radio[0][0] <= due_s:
            _, index, out = self._radio.popleft()
            self.vehicles[index].radio_out = out
            _log.info(
                "sysid %d: radio %s at %.3f s (scripted)",
                self.vehicles[index].sysid,
                "out" if out else "back",
                now_s,
            )

    def run_for(self, seconds: float) -> None:
        """Advance sim time by ``seconds`` (rounded to whole steps)."""
        for _ in range(round(seconds / self.dt_s)):
            self.step()

    def deliver(self, index: int, data: bytes) -> None:
        """Vehicle ``index`` received ``data`` now."""
        self.vehicles[index].deliver(data)

    def take_outgoing(self, index: int) -> list[bytes]:
        """Datagrams vehicle ``index`` sends now."""
        return self.vehicles[index].take_outgoing()

    def close(self) -> None:
        """Persist signing timestamps."""
        for v in self.vehicles:
            v.codec.flush()


@dataclass(frozen=True, slots=True)
class VehicleAddress:
    """Where a vehicle listens and whom it streams to."""

    index: int
    sysid: int
    listen: Address
    gcs: Address | None


@dataclass(slots=True)
class ServeStats:
    """What the shell measured (wall seconds, sim seconds)."""

    wall_s: float = 0.0
    sim_s: float = 0.0
    max_lag_s: float = 0.0
    held_wall_s: float = 0.0  # lock-step: wall time spent waiting for the ground station
    released: int = 0  # lock-step: waits given up after lockstep_wall_s

    @property
    def achieved_speedup(self) -> float:
        """Sim seconds per wall second actually achieved."""
        return self.sim_s / self.wall_s if self.wall_s > 0 else 0.0


async def serve(
    sim: Simulation,
    *,
    listen_host: str = "127.0.0.1",
    listen_base: int = 0,
    gcs: Address | None = None,
    speedup: float = 1.0,
    stop: asyncio.Event,
    on_ready: Callable[[list[VehicleAddress]], None] | None = None,
    max_steps_per_wakeup: int = 25,
    lockstep_wall_s: float = 0.0,
) -> ServeStats:
    """Run the simulation over UDP until ``stop`` is set. ``listen_base`` 0: free ports.
    ``lockstep_wall_s`` > 0: lock-step with the ground station (module doc), waiting for it
    up to that long each time."""
    if not speedup > 0:
        raise ValueError(f"speedup={speedup} must be > 0")
    endpoints: list[UdpEndpoint] = []

    def flush(i: int) -> None:
        ep = endpoints[i]
        for data in sim.take_outgoing(i):
            ep.send(data)

    def make_handler(i: int) -> Callable[[bytes, Address], None]:
        def on_datagram(data: bytes, addr: Address) -> None:
            sim.deliver(i, data)
            flush(i)
            arrived.set()

        return on_datagram

    stats = ServeStats()
    arrived = asyncio.Event()  # a datagram came in (lock-step waits on it)
    released: dict[int, float] = {}  # vehicle -> the hold it was let run past
    # Before a ground station connects, the simulation waits for it (its time starts then).
    first_wall_s = max(lockstep_wall_s, _FIRST_GCS_WALL_S)
    held_at: float | None = None  # the hold being waited at, since when (wall)
    held_since = 0.0

    def hold_s() -> tuple[float, list[int]]:
        """The earliest hold of a vehicle not let past it, and the vehicles holding there."""
        hold, at = math.inf, []
        for i, v in enumerate(sim.vehicles):
            h = v.gcs_hold_s()
            if h is None or released.get(i) == h:
                continue
            if h < hold:
                hold, at = h, [i]
            elif h == hold:
                at.append(i)
        return hold, at

    try:
        for i in range(len(sim.vehicles)):
            port = listen_base + i if listen_base else 0
            ep = UdpEndpoint((listen_host, port), gcs, make_handler(i))
            endpoints.append(ep)
            await ep.open()
        if on_ready is not None:
            on_ready(
                [
                    VehicleAddress(i, v.sysid, endpoints[i].listen, gcs)
                    for i, v in enumerate(sim.vehicles)
                ]
            )
        loop = asyncio.get_running_loop()
        t0 = loop.time()
        sim0 = sim.now_s
        n_vehicles = len(sim.vehicles)
        while not stop.is_set():
            target = sim0 + (loop.time() - t0) * speedup
            if lockstep_wall_s > 0:
                hold, at = hold_s()
                if sim.now_s + sim.dt_s > hold + _TIME_EPS_S:  # it must hear from the GCS first
                    now_w = loop.time()
                    if held_at != hold:
                        held_at, held_since = hold, now_w
                    heard = any(v.autopilot.heard_gcs for v in sim.vehicles)
                    wait_s = lockstep_wall_s if heard else first_wall_s
                    if now_w - held_since >= wait_s:  # it is gone: run on without it
                        released.update(dict.fromkeys(at, hold))
                        stats.released += 1
                        held_at = None
                    else:
                        arrived.clear()
                        left_s = wait_s - (now_w - held_since)
                        with contextlib.suppress(asyncio.TimeoutError):
                            await asyncio.wait_for(arrived.wait(), min(left_s, _BEACON_WALL_S))
                        if not arrived.is_set():
                            # The ground station is silent: beacon, so that one starting now
                            # (or restarted, listening on udpin: it can answer only a vehicle
                            # it has heard) finds them.
                            for i, v in enumerate(sim.vehicles):
                                if not v.failed:
                                    v.autopilot.beacon()
                                    flush(i)
                        stats.held_wall_s += loop.time() - now_w
                    t0, sim0 = loop.time(), sim.now_s  # time held is not caught up
                    continue
                held_at = None
                target = min(target, hold)
            n = 0
            while sim.now_s + sim.dt_s <= target + _TIME_EPS_S and n < max_steps_per_wakeup:
                sim.step()
                for i in range(n_vehicles):
                    flush(i)
                n += 1
            lag = target - sim.now_s
            if lag > stats.max_lag_s:
                stats.max_lag_s = lag
            if n >= max_steps_per_wakeup:
                await asyncio.sleep(0)  # behind: let the sockets in, then keep stepping
                continue
            next_wall = t0 + (sim.now_s + sim.dt_s - sim0) / speedup
            await asyncio.sleep(max(0.0, next_wall - loop.time()))
        stats.wall_s = loop.time() - t0
        stats.sim_s = sim.now_s - sim0
    finally:
        for ep in endpoints:
            ep.close()
        sim.close()
    return stats
