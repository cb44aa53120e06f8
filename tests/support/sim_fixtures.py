"""Test helpers for the simulator: a scripted pymavlink GCS attached in memory to a Simulation.

Messages are really packed and parsed (MAVLink 2), so the vehicle sees exactly what a socket
would give it; time is the simulation's own clock, advanced step by step.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

from sitl_harness.sim import SimSettings, Simulation

NAN = float("nan")


class _Sink:
    def __init__(self) -> None:
        self.last = b""

    def write(self, data: bytes) -> None:
        self.last = bytes(data)


class MemoryGcs:
    """A GCS (sysid 255, compid 190 by default) wired to vehicle ``index`` of ``sim``."""

    def __init__(
        self,
        sim: Simulation,
        index: int = 0,
        *,
        sysid: int = 255,
        compid: int = 190,
        signing_key: bytes | None = None,
        signing_ts: int = 0,
    ) -> None:
        self.sim = sim
        self.index = index
        self._sink = _Sink()
        self.mav = mavlink2.MAVLink(self._sink, srcSystem=sysid, srcComponent=compid)
        if signing_key is not None:
            self.mav.signing.secret_key = signing_key
            self.mav.signing.sign_outgoing = True
            self.mav.signing.timestamp = signing_ts
        self._parser = mavlink2.MAVLink(None)
        self._parser.robust_parsing = True
        self.inbox: list[Any] = []
        self.raw: list[bytes] = []
        self.heartbeat_hz = 0.0
        self._next_hb_s = 0.0
        if self.ap.settings.flavour == "ardupilot":
            self.request_streams()

    def request_streams(self) -> None:
        """Ask for every stream at its default rate, as a GCS must ask ArduPilot (it streams
        only HEARTBEAT unasked); the ACKs are not kept."""
        for name in (
            "GLOBAL_POSITION_INT",
            "LOCAL_POSITION_NED",
            "ATTITUDE",
            "SYS_STATUS",
            "EXTENDED_SYS_STATE",
            "GPS_RAW_INT",
            "BATTERY_STATUS",
            "MISSION_CURRENT",
            "HOME_POSITION",
            "VFR_HUD",
        ):
            msgid = getattr(mavlink2, f"MAVLINK_MSG_ID_{name}")
            self.command(mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, float(msgid), 0.0)
        self.clear()

    @property
    def vehicle(self) -> Any:
        return self.sim.vehicles[self.index]

    @property
    def ap(self) -> Any:
        return self.vehicle.autopilot

    @property
    def target(self) -> int:
        return int(self.vehicle.sysid)

    def pack(self, msg: Any) -> bytes:
        self.mav.send(msg)
        return self._sink.last

    def send_raw(self, data: bytes) -> None:
        self.sim.deliver(self.index, data)
        self.collect()

    def send(self, msg: Any) -> bytes:
        data = self.pack(msg)
        self.send_raw(data)
        return data

    def collect(self) -> None:
        for data in self.sim.take_outgoing(self.index):
            self.raw.append(data)
            for m in self._parser.parse_buffer(data) or []:
                if m.get_type() != "BAD_DATA":
                    self.inbox.append(m)

    def step(self, n: int = 1) -> None:
        for _ in range(n):
            if self.heartbeat_hz > 0 and self.sim.now_s + 1e-9 >= self._next_hb_s:
                self._next_hb_s = self.sim.now_s + 1.0 / self.heartbeat_hz
                self.send(
                    mavlink2.MAVLink_heartbeat_message(
                        mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3
                    )
                )
            self.sim.step()
            self.collect()

    def advance(self, seconds: float, each_step: Callable[[], None] | None = None) -> None:
        """Advance sim time, optionally calling each_step before every physics step."""
        for _ in range(round(seconds / self.sim.dt_s)):
            if each_step is not None:
                each_step()
            self.step()

    def advance_until(
        self,
        cond: Callable[[], bool],
        timeout_s: float,
        each_step: Callable[[], None] | None = None,
    ) -> bool:
        """Step until cond() holds (True) or timeout_s of sim time passed (False)."""
        for _ in range(round(timeout_s / self.sim.dt_s)):
            if cond():
                return True
            if each_step is not None:
                each_step()
            self.step()
        return cond()

    def of_type(self, name: str) -> list[Any]:
        return [m for m in self.inbox if m.get_type() == name]

    def last(self, name: str) -> Any:
        found = self.of_type(name)
        return found[-1] if found else None

    def clear(self) -> None:
        self.inbox.clear()
        self.raw.clear()

    def command(self, command: int, *params: float, target_system: int | None = None) -> int:
        """COMMAND_LONG, unused params 0 (as the definitions want); returns the ACK's result
        (-1 when no ACK came)."""
        p = [*params, *([0.0] * (7 - len(params)))]
        before = len(self.of_type("COMMAND_ACK"))
        self.send(
            mavlink2.MAVLink_command_long_message(
                self.target if target_system is None else target_system, 1, command, 0, *p
            )
        )
        acks = [a for a in self.of_type("COMMAND_ACK")[before:] if a.command == command]
        return int(acks[-1].result) if acks else -1

    def command_int(
        self,
        command: int,
        frame: int,
        params: tuple[float, float, float, float],
        x: int,
        y: int,
        z: float,
    ) -> int:
        before = len(self.of_type("COMMAND_ACK"))
        self.send(
            mavlink2.MAVLink_command_int_message(
                self.target, 1, frame, command, 0, 0, *params, x, y, z
            )
        )
        acks = [a for a in self.of_type("COMMAND_ACK")[before:] if a.command == command]
        return int(acks[-1].result) if acks else -1

    def set_mode_px4(self, main: int, sub: int = 0) -> int:
        return self.command(
            mavlink2.MAV_CMD_DO_SET_MODE, mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub
        )

    def set_mode_ap(self, number: int) -> int:
        return self.command(
            mavlink2.MAV_CMD_DO_SET_MODE, mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, number
        )

    def arm(self) -> int:
        return self.command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1, 0)

    def velocity_sp(self, vn: float, ve: float, vd: float) -> None:
        # Velocity only: ignore position, acceleration, yaw and yaw rate (MAVSDK's mask).
        mask = 0b0000_1101_1100_0111
        self.send(
            mavlink2.MAVLink_set_position_target_local_ned_message(
                int(self.sim.now_s * 1000),
                self.target,
                1,
                mavlink2.MAV_FRAME_LOCAL_NED,
                mask,
                0,
                0,
                0,
                vn,
                ve,
                vd,
                0,
                0,
                0,
                0,
                0,
            )
        )

    def upload(self, items: list[Any], timeout_s: float = 30.0) -> int:
        """Upload MISSION_ITEM_INTs answering the vehicle's requests; returns the ACK type."""
        self.send(mavlink2.MAVLink_mission_count_message(self.target, 1, len(items), 0))
        served = 0
        for _ in range(round(timeout_s / self.sim.dt_s)):
            while served < len(self.inbox):
                m = self.inbox[served]
                served += 1
                kind = m.get_type()
                if kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST") and m.seq < len(items):
                    self.send(items[m.seq])
                elif kind == "MISSION_ACK":
                    return int(m.type)
            self.step()
        return -1

    def download(self, timeout_s: float = 30.0) -> list[Any] | None:
        """Read the mission back item by item; None on timeout."""
        start = len(self.inbox)
        self.send(mavlink2.MAVLink_mission_request_list_message(self.target, 1, 0))
        count: int | None = None
        got: dict[int, Any] = {}
        scanned = start
        for _ in range(round(timeout_s / self.sim.dt_s)):
            while scanned < len(self.inbox):
                m = self.inbox[scanned]
                scanned += 1
                if m.get_type() == "MISSION_COUNT" and count is None:
                    count = m.count
                    if count:
                        self.send(
                            mavlink2.MAVLink_mission_request_int_message(self.target, 1, 0, 0)
                        )
                elif m.get_type() == "MISSION_ITEM_INT" and count is not None:
                    got[m.seq] = m
                    if len(got) < count:
                        self.send(
                            mavlink2.MAVLink_mission_request_int_message(
                                self.target, 1, len(got), 0
                            )
                        )
            if count is not None and len(got) == count:
                self.send(mavlink2.MAVLink_mission_ack_message(self.target, 1, 0, 0))
                return [got[i] for i in range(count)]
            self.step()
        return None


def make_sim(**changes: Any) -> Simulation:
    """A simulation (by default one px4 vehicle, no wind) with settings changed by keyword.

    Its vehicles are booted: armable and ready for uploads at once, whatever the flavour (the
    boot-time behaviour has tests of its own, which pass `ekf_settle_s` / `mission_ready_s`)."""
    changes.setdefault("ekf_settle_s", 0.0)
    changes.setdefault("mission_ready_s", 0.0)
    return Simulation(SimSettings(**changes), wall_clock_s=lambda: 1_700_000_000.0)


def flying(flavour: str = "px4", **changes: Any) -> MemoryGcs:
    """A vehicle armed and hovering at 10 m, with a 1 Hz GCS heartbeat."""
    g = MemoryGcs(make_sim(flavour=flavour, **changes))
    g.heartbeat_hz = 1.0
    g.step()
    if flavour == "ardupilot":
        assert g.set_mode_ap(4) == mavlink2.MAV_RESULT_ACCEPTED
    assert g.arm() == mavlink2.MAV_RESULT_ACCEPTED
    alt = 10.0 if flavour == "ardupilot" else NAN  # PX4: NaN = default take-off altitude
    assert g.command(mavlink2.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, alt) == 0
    assert g.advance_until(lambda: g.vehicle.kin.alt_m > 9.5, 20)
    g.advance(1.0)
    return g


def waypoint(
    seq: int,
    plane: Any,
    north_m: float,
    east_m: float,
    alt_m: float,
    command: int = mavlink2.MAV_CMD_NAV_WAYPOINT,
    *,
    p1: float = 0.0,
    p2: float = 0.0,
) -> Any:
    """A MISSION_ITEM_INT at local (north, east) of the vehicle's home, alt relative."""
    lat, lon = plane.to_lat_lon(north_m, east_m)
    return mavlink2.MAVLink_mission_item_int_message(
        0,
        1,
        seq,
        mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        command,
        1 if seq == 0 else 0,
        1,
        p1,
        p2,
        0,
        NAN,
        round(lat * 1e7),
        round(lon * 1e7),
        alt_m,
        0,
    )


def horizontal_distance(a: tuple[float, float], b: tuple[float, float]) -> float:
    return math.hypot(a[0] - b[0], a[1] - b[1])
