"""Test doubles for the GCS mission client: a small vehicle, and `Sim`, which joins it to the
client by a seeded lossy in-memory link (two `fakelink.Pipe`s) on sim time.

Nothing here imports `gcs.mavlink.protocol`: the vehicle is written from the devguide, so a shared
bug would not cancel out. Messages are really packed (MAVLink 2, with the sender's sysid/compid) and
parsed again, so receivers see float32 params and `get_srcSystem()` as from a socket.
"""

from __future__ import annotations

import math
import random
from collections.abc import Callable
from dataclasses import replace
from typing import Any, Protocol

from pymavlink.dialects.v20 import common as mavlink2

from gcs.mavlink.items import MissionItem
from gcs.mavlink.protocol import item_to_message
from sitl_harness import ap_storage
from tests.support.fakelink import Faults, Pipe, loopback

VEHICLE = (1, 1)
GCS = (255, 190)
ACCEPTED = mavlink2.MAV_MISSION_ACCEPTED


def wire(msg: Any, src: tuple[int, int] = VEHICLE) -> Any:
    """`msg` packed as sent by `src` (sysid, compid) and parsed again."""
    return loopback(msg, *src)


class Vehicle(Protocol):
    def handle(self, msg: Any, now_s: float) -> Any: ...

    def tick(self, now_s: float) -> None: ...


class Operation(Protocol):
    @property
    def done(self) -> bool: ...

    @property
    def deadline_s(self) -> float | None: ...

    def start(self, now_s: float) -> None: ...

    def handle(self, msg: Any, now_s: float) -> bool: ...

    def tick(self, now_s: float) -> None: ...


class Sim:
    """A GCS and one vehicle joined by two `Pipe`s, advanced event by event in sim time."""

    def __init__(
        self,
        seed: int = 0,
        *,
        loss: float = 0.0,
        duplicate: float = 0.0,
        latency_s: float = 0.01,
        jitter_s: float = 0.0,
        vehicle_tick_s: float = 0.05,
    ) -> None:
        self.now_s = 0.0
        self.rng = random.Random(seed)
        faults = Faults(loss=loss, duplicate=duplicate, latency_s=latency_s, jitter_s=jitter_s)
        self.up = Pipe(*GCS, self.rng, faults)  # GCS -> vehicle
        self.down = Pipe(*VEHICLE, self.rng, faults)
        self.vehicle: Any = None  # a Vehicle: FakeVehicle, MissionStore, ...
        self.vehicle_tick_s = vehicle_tick_s
        self._next_vehicle_tick_s = 0.0

    def gcs_send(self, msg: Any) -> None:
        self.up.put(msg, self.now_s)

    def vehicle_send(self, msg: Any) -> None:
        self.down.put(msg, self.now_s)

    def run(self, op: Operation, *, max_s: float = 120.0) -> float:
        """Start `op` and run until it is done; the sim time it took. Fails on a hang."""
        start_s = self.now_s
        op.start(self.now_s)
        while not op.done:
            self._step(op)
            assert self.now_s - start_s <= max_s, f"operation hung for {max_s} s of sim time"
        return self.now_s - start_s

    def run_until(
        self, op: Operation, condition: Callable[[], bool], *, max_s: float = 120.0
    ) -> None:
        """Start `op` and run until `condition()` holds (or `op` is done)."""
        start_s = self.now_s
        op.start(self.now_s)
        while not op.done and not condition():
            self._step(op)
            assert self.now_s - start_s <= max_s, f"condition not met in {max_s} s of sim time"

    def advance(self, duration_s: float, op: Operation | None = None) -> None:
        """Run the link and the vehicle (and `op`, if given) for `duration_s` more."""
        end_s = self.now_s + duration_s
        while True:
            upcoming = self._next_event_s(op)
            if upcoming > end_s:
                self.now_s = end_s
                return
            self._step(op)

    def _next_event_s(self, op: Operation | None) -> float:
        events = [
            self._next_vehicle_tick_s if self.vehicle is not None else math.inf,
            self.up.next_due_s(),
            self.down.next_due_s(),
        ]
        if op is not None and not op.done:
            events.append(op.deadline_s)
        return min(e for e in events if e is not None)

    def _step(self, op: Operation | None) -> None:
        self.now_s = max(self.now_s, self._next_event_s(op))
        now_s = self.now_s
        for msg in self.up.poll(now_s):
            if self.vehicle is not None:
                self.vehicle.handle(msg, now_s)
        for msg in self.down.poll(now_s):
            if op is not None:
                op.handle(msg, now_s)
        if self.vehicle is not None and now_s >= self._next_vehicle_tick_s:
            self.vehicle.tick(now_s)
            self._next_vehicle_tick_s = now_s + self.vehicle_tick_s
        if op is not None:
            op.tick(now_s)


class FakeVehicle:
    """A vehicle-side mission server written from the devguide, with a few autopilot quirks.

    px4: MISSION_REQUEST_INT, atomic (the new mission replaces the old one only when complete).
    ardupilot: legacy MISSION_REQUEST, seq 0 of MISSION reported as home, frames 5/6 reported as
    0/3 (GLOBAL_RELATIVE_ALT for GLOBAL_RELATIVE_ALT_INT), items reported as ArduCopter stores
    them (`sitl_harness.ap_storage`). Both re-request the expected item every
    `rerequest_s` and give up after `abort_s` without progress. `intercept(msg, now_s)` returning
    True swallows a message (tests script their own replies with `send`).
    """

    def __init__(
        self,
        send: Callable[[Any], None],
        *,
        flavour: str = "px4",
        rerequest_s: float = 0.25,
        abort_s: float = 5.0,
        capacity: int = 100_000,
        home: tuple[int, int, float] = (275_000_000, -803_000_000, 10.0),
    ) -> None:
        self.send = send
        self.flavour = flavour
        self.rerequest_s = rerequest_s
        self.abort_s = abort_s
        self.capacity = capacity
        self.home = home
        self.missions: dict[int, list[MissionItem]] = {0: [], 1: [], 2: []}
        self.intercept: Callable[[Any, float], bool] | None = None
        self.receiving: dict[str, Any] | None = None  # the upload in progress
        self.last_upload: tuple[int, MissionItem] | None = None  # (type, its last item)
        self._reported: dict[int, tuple[list[MissionItem], int, list[MissionItem]]] = {}
        self.counts = {"requests": 0, "rerequests": 0, "items_served": 0, "dropped": 0}

    @property
    def busy(self) -> bool:
        return self.receiving is not None

    def handle(self, msg: Any, now_s: float) -> bool:
        if self.intercept is not None and self.intercept(msg, now_s):
            return True
        kind = msg.get_type()
        mission_type = getattr(msg, "mission_type", 0)
        if kind == "MISSION_COUNT":
            self._on_count(msg.count, mission_type, now_s)
        elif kind == "MISSION_ITEM_INT":
            self._on_item(msg, now_s)
        elif kind == "MISSION_REQUEST_LIST":
            self._reply(
                mavlink2.MAVLink_mission_count_message(
                    *GCS, len(self.missions[mission_type]), mission_type
                )
            )
        elif kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            self._serve(msg.seq, mission_type)
        elif kind == "MISSION_ACK":
            if self.receiving is not None and self.receiving["type"] == mission_type:
                self.receiving = None  # the GCS cancelled
        elif kind == "MISSION_CLEAR_ALL":
            for t in (0, 1, 2) if mission_type == 255 else (mission_type,):
                self.missions[t] = []
            self._ack(ACCEPTED, mission_type)
        else:
            return False
        return True

    def tick(self, now_s: float) -> None:
        r = self.receiving
        if r is None:
            return
        if now_s - r["progress_s"] >= self.abort_s:
            self.receiving = None
            self._ack(mavlink2.MAV_MISSION_OPERATION_CANCELLED, r["type"])
        elif now_s - r["request_s"] >= self.rerequest_s:
            self.counts["rerequests"] += 1
            self._request(now_s)

    def _on_count(self, count: int, mission_type: int, now_s: float) -> None:
        if count > self.capacity:
            self._ack(mavlink2.MAV_MISSION_NO_SPACE, mission_type)
            return
        if count == 0:
            self.missions[mission_type] = []
            self.receiving = None
            self._ack(ACCEPTED, mission_type)
            return
        self.receiving = {
            "type": mission_type,
            "count": count,
            "items": [],
            "progress_s": now_s,
            "request_s": now_s,
        }
        self.last_upload = None
        self._request(now_s)

    def _on_item(self, msg: Any, now_s: float) -> None:
        r = self.receiving
        item = MissionItem(
            msg.seq,
            msg.frame,
            msg.command,
            msg.current,
            msg.autocontinue,
            msg.param1,
            msg.param2,
            msg.param3,
            msg.param4,
            msg.x,
            msg.y,
            msg.z,
            msg.mission_type,
        )
        if r is None:
            if self.last_upload is not None and _key(self.last_upload[1]) == _key(item):
                self._ack(ACCEPTED, msg.mission_type)  # our final ACK was lost
            return
        expected = len(r["items"])
        if msg.mission_type != r["type"] or msg.seq != expected:
            self.counts["dropped"] += 1
            if msg.seq != expected - 1:  # not a mere echo of the item just stored
                self._request(now_s)
            return
        r["items"].append(item)
        r["progress_s"] = now_s
        if len(r["items"]) == r["count"]:
            self.missions[r["type"]] = r["items"]
            self.receiving = None
            self.last_upload = (r["type"], item)
            self._ack(ACCEPTED, r["type"])
        else:
            self._request(now_s)

    def _request(self, now_s: float) -> None:
        r = self.receiving
        assert r is not None
        r["request_s"] = now_s
        self.counts["requests"] += 1
        kind = (
            mavlink2.MAVLink_mission_request_message
            if self.flavour == "ardupilot"
            else mavlink2.MAVLink_mission_request_int_message
        )
        self._reply(kind(*GCS, len(r["items"]), r["type"]))

    def _serve(self, seq: int, mission_type: int) -> None:
        items = self.reported(mission_type)
        if seq >= len(items):
            self._ack(mavlink2.MAV_MISSION_INVALID_SEQUENCE, mission_type)
            return
        it = items[seq]
        self.counts["items_served"] += 1
        self._reply(item_to_message(it, *GCS))

    def reported(self, mission_type: int = 0) -> list[MissionItem]:
        """The mission as a download shows it (ArduPilot: home at 0, non-INT frames)."""
        items = self.missions[mission_type]
        if self.flavour != "ardupilot":
            return items
        cached = self._reported.get(mission_type)
        if cached is not None and cached[0] is items and cached[1] == len(items):
            return cached[2]
        out = []
        for it in items:
            frame = {5: 0, 6: 3}.get(it.frame, it.frame)
            out.append(ap_storage.stored(replace(it, frame=frame)))  # type: ignore[arg-type]
        if mission_type == 0 and out:
            lat, lon, alt = self.home
            out[0] = MissionItem(0, 0, 16, 0, 1, 0.0, 0.0, 0.0, 0.0, lat, lon, alt, 0)
        self._reported[mission_type] = (items, len(items), out)
        return out

    def _ack(self, code: int, mission_type: int) -> None:
        self._reply(mavlink2.MAVLink_mission_ack_message(*GCS, code, mission_type))

    def _reply(self, msg: Any) -> None:
        self.send(msg)


def _key(item: MissionItem) -> str:
    """An item's identity with NaN equal to NaN (repr(nan) == 'nan')."""
    return repr(item)
