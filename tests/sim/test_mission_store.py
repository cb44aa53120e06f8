"""Protocol tests of the vehicle's mission server, from the vehicle's side (docs/reliability.md).

Everything runs on a fake clock over an in-memory seeded lossy link (`fakelink`), against a small
scripted GCS written here (MAVSDK-like: 0.5 s per step, 5 retries). Nothing imports `gcs`.
"""

from __future__ import annotations

import math
import random
import struct
import time
from collections.abc import Callable, Sequence
from dataclasses import astuple, replace
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink2

from sitl_harness import ap_storage
from sitl_harness.mission_store import (
    MissionStore,
    MissionStoreConfig,
    State,
    StoredItem,
)
from tests.support.fakelink import FakeClock, Faults, Pipe, loopback

VEHICLE = (1, 1)
GCS_A = (255, 190)
GCS_B = (254, 190)
PRELOADER = (250, 1)
HOME = (275_000_000, -803_000_000, 12.5)  # lat_e7, lon_e7, alt_m
FLAVOURS = ("px4", "ardupilot")
ACCEPTED = mavlink2.MAV_MISSION_ACCEPTED
CANCELLED = mavlink2.MAV_MISSION_OPERATION_CANCELLED
DENIED = mavlink2.MAV_MISSION_DENIED
GCS_TIMEOUT_S = 0.5  # MAVSDK per-step timeout (docs/reliability.md, the numbers)
GCS_RETRIES = 5
CLEAN = Faults()


# ---- mission items ------------------------------------------------------------------------


def make_items(n: int, seed: int = 0, mission_type: int = 0) -> list[StoredItem]:
    """n valid items whose floats are exact in float32 (so a read-back compares exactly)."""
    rng = random.Random(seed)
    items = []
    for seq in range(n):
        if mission_type == 0 and seq % 7 == 3:
            # DO_CHANGE_SPEED in MAV_FRAME_MISSION, with NaN in unused params
            items.append(
                StoredItem(
                    seq,
                    mavlink2.MAV_FRAME_MISSION,
                    mavlink2.MAV_CMD_DO_CHANGE_SPEED,
                    0,
                    1,
                    1.0,
                    rng.randint(1, 12) * 0.5,
                    -1.0,
                    math.nan,
                    0,
                    0,
                    0.0,
                    mission_type,
                )
            )
            continue
        command = {0: mavlink2.MAV_CMD_NAV_WAYPOINT, 1: 5003, 2: 5100}[mission_type]
        items.append(
            StoredItem(
                seq,
                mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                command,
                int(seq == 0),
                1,
                rng.randint(0, 8) * 0.25,
                rng.randint(0, 20) * 0.5,
                0.0,
                math.nan if rng.random() < 0.3 else rng.randint(0, 359) * 1.0,
                round((27.5 + rng.uniform(-0.01, 0.01)) * 1e7),
                round((-80.3 + rng.uniform(-0.01, 0.01)) * 1e7),
                rng.randint(10, 120) * 0.25,
                mission_type,
            )
        )
    return items


def key(item: Any) -> tuple[Any, ...]:
    """All MISSION_ITEM_INT fields of a StoredItem or message, NaN made comparable."""
    fields = (
        astuple(item)
        if isinstance(item, StoredItem)
        else tuple(getattr(item, f) for f in StoredItem.__slots__)
    )
    return tuple("nan" if isinstance(v, float) and math.isnan(v) else v for v in fields)


def keys(items: Sequence[Any]) -> list[tuple[Any, ...]]:
    return [key(it) for it in items]


def item_msg(it: StoredItem, target: tuple[int, int] = VEHICLE) -> Any:
    return it.message(*target)


def home_item() -> tuple[Any, ...]:
    return key(
        StoredItem(
            0,
            mavlink2.MAV_FRAME_GLOBAL,
            mavlink2.MAV_CMD_NAV_WAYPOINT,
            0,
            1,
            0.0,
            0.0,
            0.0,
            0.0,
            HOME[0],
            HOME[1],
            HOME[2],
            0,
        )
    )


def flown(store: MissionStore, mission_type: int = 0) -> list[tuple[Any, ...]]:
    """The active mission without ArduPilot's home slot (which shows the current home)."""
    got = keys(store.items(mission_type))
    if store.config.flavour == "ardupilot" and mission_type == 0:
        assert got[0] == home_item()
        return got[1:]
    return got


def read_back(store: MissionStore, items: Sequence[StoredItem]) -> list[tuple[Any, ...]]:
    """The keys of `items` as the vehicle reads them back (ArduPilot: as it stores them)."""
    if store.config.flavour == "ardupilot":
        return keys([ap_storage.stored(it) for it in items])
    return keys(items)


def expected_flown(store: MissionStore, items: Sequence[StoredItem]) -> list[tuple[Any, ...]]:
    if store.config.flavour == "ardupilot" and items and items[0].mission_type == 0:
        return read_back(store, items[1:])
    return read_back(store, items)


# ---- a scripted GCS -----------------------------------------------------------------------


class ScriptGcs:
    """A small MAVSDK-like GCS: one upload or download at a time, 0.5 s per step, 5 retries.

    result: None while running, then "ok", "timeout", "protocol_error" or "rejected:<code>".
    """

    def __init__(self, pipe: Pipe, clock: FakeClock) -> None:
        self.pipe, self.clock = pipe, clock
        self.me = (pipe.src_sysid, pipe.src_compid)
        self.result: str | None = None
        self.mode = ""
        self.acks: list[Any] = []
        self.downloaded: list[Any] = []

    def send(self, msg: Any) -> None:
        self.pipe.put(msg, self.clock.now_s)

    def _arm(self) -> None:
        self.deadline_s = self.clock.now_s + GCS_TIMEOUT_S
        self.retries = 0

    def upload(self, items: Sequence[StoredItem], mission_type: int = 0) -> None:
        self.mode, self.result, self.mission_type = "up", None, mission_type
        self.items = list(items)
        self.requested: set[int] = set()
        self.last_sent: Any = None
        self._count_msg = mavlink2.MAVLink_mission_count_message(*VEHICLE, len(items), mission_type)
        self.send(self._count_msg)
        self._arm()

    def download(self, mission_type: int = 0, legacy: bool = False) -> None:
        self.mode, self.result, self.mission_type, self.legacy = "down", None, mission_type, legacy
        self.downloaded, self.count = [], -1
        self.send(mavlink2.MAVLink_mission_request_list_message(*VEHICLE, mission_type))
        self._arm()

    def _request(self, seq: int) -> None:
        cls = (
            mavlink2.MAVLink_mission_request_message
            if self.legacy
            else mavlink2.MAVLink_mission_request_int_message
        )
        self.send(cls(*VEHICLE, seq, self.mission_type))

    def _finish(self, result: str) -> None:
        self.result, self.mode = result, ""

    def handle(self, msg: Any, now_s: float) -> None:
        if (getattr(msg, "target_system", 0), getattr(msg, "target_component", 0)) != self.me:
            return
        kind = msg.get_type()
        if kind == "MISSION_ACK":
            self.acks.append(msg)
        if not self.mode:
            return
        if self.mode == "up" and kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            if msg.seq < len(self.items):
                self.requested.add(msg.seq)
                self.last_sent = item_msg(self.items[msg.seq])
                self.send(self.last_sent)
                self._arm()
        elif self.mode == "up" and kind == "MISSION_ACK":
            if msg.type != ACCEPTED:
                self._finish(f"rejected:{msg.type}")
            elif len(self.requested) < len(self.items):
                self._finish("protocol_error")
            else:
                self._finish("ok")
        elif self.mode == "down" and kind == "MISSION_COUNT" and self.count < 0:
            self.count = msg.count
            if self.count == 0:
                self.send(
                    mavlink2.MAVLink_mission_ack_message(*VEHICLE, ACCEPTED, self.mission_type)
                )
                self._finish("ok")
            else:
                self._request(0)
                self._arm()
        elif self.mode == "down" and kind == "MISSION_ITEM_INT":
            if msg.seq == len(self.downloaded):
                self.downloaded.append(msg)
                self._arm()
                if len(self.downloaded) == self.count:
                    self.send(
                        mavlink2.MAVLink_mission_ack_message(*VEHICLE, ACCEPTED, self.mission_type)
                    )
                    self._finish("ok")
                else:
                    self._request(len(self.downloaded))
        elif self.mode == "down" and kind == "MISSION_ACK" and msg.type != ACCEPTED:
            self._finish(f"rejected:{msg.type}")

    def tick(self, now_s: float) -> None:
        if not self.mode or now_s < self.deadline_s:
            return
        self.retries += 1
        if self.retries > GCS_RETRIES:
            self._finish("timeout")
            return
        self.deadline_s = now_s + GCS_TIMEOUT_S
        if self.mode == "up":
            self.send(self.last_sent if self.last_sent is not None else self._count_msg)
        elif self.count < 0:
            self.send(mavlink2.MAVLink_mission_request_list_message(*VEHICLE, self.mission_type))
        else:
            self._request(len(self.downloaded))


# ---- the rig: vehicle store + link + GCSs on one fake clock -------------------------------


class Rig:
    def __init__(
        self,
        flavour: str,
        seed: int = 0,
        up: Faults = CLEAN,
        down: Faults = CLEAN,
        gcs_ids: Sequence[tuple[int, int]] = (GCS_A,),
        **config: Any,
    ) -> None:
        self.clock = FakeClock()
        self.rng = random.Random(seed)
        self.down = Pipe(*VEHICLE, self.rng, down)
        self.ups = [Pipe(s, c, self.rng, up) for s, c in gcs_ids]
        self.changed: list[int] = []
        self.set_current: list[int] = []
        # The protocol tests start at once; the boot-time NO_SPACE has a test of its own.
        config.setdefault("ready_after_s", 0.0)
        self.store = MissionStore(
            MissionStoreConfig.for_flavour(flavour, **config),
            sysid=VEHICLE[0],
            compid=VEHICLE[1],
            send=lambda m: self.down.put(m, self.clock.now_s),
            home=lambda: HOME,
            on_set_current=self._on_set_current,
            on_mission_changed=self.changed.append,
        )
        self.gcs = [ScriptGcs(pipe, self.clock) for pipe in self.ups]
        self.a = self.gcs[0]

    def _on_set_current(self, seq: int) -> bool:
        self.set_current.append(seq)
        return True

    def step(self, dt_s: float = 0.01) -> None:
        now_s = self.clock.now_s
        for pipe in self.ups:
            for msg in pipe.poll(now_s):
                self.store.handle(msg, now_s)
        for msg in self.down.poll(now_s):
            for g in self.gcs:
                g.handle(msg, now_s)
        self.store.tick(now_s)
        for g in self.gcs:
            g.tick(now_s)
        self.clock.advance(dt_s)

    def run(self, until: Callable[[], bool], max_s: float, dt_s: float = 0.01) -> bool:
        end_s = self.clock.now_s + max_s
        while self.clock.now_s < end_s:
            if until():
                return True
            self.step(dt_s)
        return until()

    def feed(self, msg: Any, src: tuple[int, int] = GCS_A) -> bool:
        """Deliver one message to the vehicle now, bypassing the link's faults."""
        return self.store.handle(loopback(msg, *src), self.clock.now_s)

    def preload(self, items: Sequence[StoredItem]) -> None:
        """Install a mission over a clean direct path (from another GCS id)."""
        mission_type = items[0].mission_type if items else 0
        self.feed(
            mavlink2.MAVLink_mission_count_message(*VEHICLE, len(items), mission_type), PRELOADER
        )
        for it in items:
            self.feed(item_msg(it), PRELOADER)
        assert not self.store.busy
        self.down.poll(math.inf)  # the preloader's requests and ACK are nobody's business
        self.down.sent.clear()
        self.changed.clear()

    def sent(self, kind: str) -> list[Any]:
        return [m for m in self.down.sent if m.get_type() == kind]

    def acks(self) -> list[int]:
        return [m.type for m in self.sent("MISSION_ACK")]

    def upload(self, items: Sequence[StoredItem], max_s: float = 60.0) -> str | None:
        self.a.upload(items, items[0].mission_type if items else 0)
        self.run(lambda: self.a.result is not None, max_s)
        return self.a.result

    def download(
        self, mission_type: int = 0, legacy: bool = False, max_s: float = 60.0
    ) -> str | None:
        self.a.download(mission_type, legacy)
        self.run(lambda: self.a.result is not None, max_s)
        self.run(lambda: not self.store.busy, 0.1)  # let the GCS's final ACK arrive
        return self.a.result


# ---- configuration ------------------------------------------------------------------------


def test_flavour_defaults_and_bounds() -> None:
    assert MissionStoreConfig.for_flavour("px4").abort_after_s == 5.0
    assert MissionStoreConfig.for_flavour("ardupilot").abort_after_s == 8.0
    assert MissionStoreConfig.for_flavour("ardupilot", capacity_items=7).capacity_items == 7
    assert MissionStoreConfig.for_flavour("ardupilot").ready_after_s == 2.0
    assert MissionStoreConfig.for_flavour("px4").ready_after_s == 0.0
    # "well under 0.5 s" (docs/architecture.md)
    assert MissionStoreConfig().rerequest_interval_s < 0.5
    for bad in (
        {"flavour": "inav"},
        {"capacity_items": 0},
        {"capacity_items": 70000},
        {"rerequest_interval_s": 0.0},
        {"rerequest_interval_s": 6.0},
    ):
        with pytest.raises(ValueError):
            MissionStoreConfig(**bad)


# ---- item 1: round trips ------------------------------------------------------------------


@pytest.mark.parametrize("flavour", FLAVOURS)
@pytest.mark.parametrize("n", [20, 500])
def test_round_trip_field_by_field(flavour: str, n: int) -> None:
    rig = Rig(flavour)
    items = make_items(n, seed=n)
    assert rig.upload(items) == "ok"
    assert not rig.store.busy
    assert flown(rig.store) == expected_flown(rig.store, items)
    assert rig.download() == "ok"
    got = rig.a.downloaded
    assert len(got) == n
    if flavour == "ardupilot":
        assert key(got[0]) == home_item()  # seq 0 reads back as the current home
        assert keys(got[1:]) == read_back(rig.store, items[1:])
    else:
        assert keys(got) == keys(items)
    assert rig.store.counters["uploads_ok"] == 1 and rig.store.counters["downloads_ok"] == 1
    # The upload used the flavour's request message (docs/architecture.md: PX4 MISSION_REQUEST_INT,
    # ArduCopter the legacy MISSION_REQUEST), one request per item on a clean link.
    request = "MISSION_REQUEST" if flavour == "ardupilot" else "MISSION_REQUEST_INT"
    other = "MISSION_REQUEST_INT" if flavour == "ardupilot" else "MISSION_REQUEST"
    assert [m.seq for m in rig.sent(request)] == list(range(n))
    assert rig.sent(other) == []


def test_mission_types_are_kept_apart_and_round_trip() -> None:
    rig = Rig("px4")
    mission, fence, rally = make_items(5), make_items(4, 1, 1), make_items(3, 2, 2)
    for items in (mission, fence, rally):
        assert rig.upload(items) == "ok"
    for mission_type, items in ((0, mission), (1, fence), (2, rally)):
        assert keys(rig.store.items(mission_type)) == keys(items)
        assert rig.download(mission_type) == "ok"
        assert keys(rig.a.downloaded) == keys(items)
    assert len({rig.store.mission_id(t) for t in (0, 1, 2)}) == 3


# ---- item 19: legacy messages ---------------------------------------------------------------


@pytest.mark.parametrize("flavour", FLAVOURS)
def test_legacy_mission_request_is_answered_with_mission_item_int(flavour: str) -> None:
    rig = Rig(flavour)
    items = make_items(12)
    assert rig.upload(items) == "ok"
    assert rig.download(legacy=True) == "ok"
    assert rig.sent("MISSION_ITEM") == []
    assert len(rig.sent("MISSION_ITEM_INT")) == 12
    assert flown(rig.store) == expected_flown(rig.store, items)
    assert keys(rig.a.downloaded[1:]) == read_back(rig.store, items[1:])


def test_legacy_mission_item_is_converted_to_the_int_form() -> None:
    rig = Rig("px4")
    rig.feed(mavlink2.MAVLink_mission_count_message(*VEHICLE, 2, 0))
    rig.feed(
        mavlink2.MAVLink_mission_item_message(
            *VEHICLE,
            0,
            mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT,
            16,
            1,
            1,
            0,
            0,
            0,
            0,
            27.12345678,
            -80.98765432,
            30.0,
        )
    )
    rig.feed(
        mavlink2.MAVLink_mission_item_message(
            *VEHICLE,
            1,
            mavlink2.MAV_FRAME_MISSION,
            mavlink2.MAV_CMD_DO_CHANGE_SPEED,
            0,
            1,
            1,
            3.5,
            -1,
            0,
            0,
            0,
            0,
        )
    )
    assert rig.acks() == [ACCEPTED]
    first, second = rig.store.items()
    # legacy x/y are float32 degrees on the wire (~1e-6 deg resolution here): converted with
    # round(deg * 1e7) of what arrived
    as_sent = struct.unpack("<ff", struct.pack("<ff", 27.12345678, -80.98765432))
    assert (first.x, first.y) == (round(as_sent[0] * 1e7), round(as_sent[1] * 1e7))
    assert abs(first.x - 271_234_568) <= 10 and abs(first.y + 809_876_543) <= 20
    assert first.frame == mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT
    assert (second.command, second.param2, second.x) == (mavlink2.MAV_CMD_DO_CHANGE_SPEED, 3.5, 0)


# ---- items 2 and 8: loss, atomicity ---------------------------------------------------------


@pytest.mark.parametrize("flavour", FLAVOURS)
def test_five_percent_loss_both_ways_100_seeds(flavour: str) -> None:
    faults = Faults(loss=0.05)
    for seed in range(100):
        rig = Rig(flavour, seed, up=faults, down=faults)
        rig.preload(make_items(9, seed=10_000 + seed))
        items = make_items(20, seed=seed)
        assert rig.upload(items) == "ok", f"seed {seed}"
        assert flown(rig.store) == expected_flown(rig.store, items), f"seed {seed}"
        # duplicates are not amplified into a storm (about 2 messages per item on a clean
        # link; re-requesting on every echo made it ~55 per item at this duplication rate)
        assert len(rig.down.sent) + len(rig.ups[0].sent) <= 6 * len(items), f"seed {seed}"
        assert rig.download() == "ok", f"seed {seed}"
        assert keys(rig.a.downloaded[1:]) == read_back(rig.store, items[1:]), f"seed {seed}"
        assert rig.run(lambda r=rig: not r.store.busy, 10.0), f"seed {seed}"


def partial(new: Sequence[StoredItem], old: Sequence[StoredItem], k: int) -> list[Any]:
    """What ArduCopter holds after new[:k] of a len(new) upload over `old` (truncate-then-write)."""
    kept = list(old[: len(new)])
    return keys([ap_storage.stored(it) for it in [*new[:k], *kept[k:]]])


@pytest.mark.parametrize("flavour", FLAVOURS)
@pytest.mark.parametrize("loss", [0.2, 0.3])
def test_heavy_loss_gives_success_or_clean_timeout_never_a_mixed_mission(
    flavour: str, loss: float
) -> None:
    """Item 2 at 20-30 % loss, plus 3 s outages (0.2 Hz) so that some uploads really fail."""
    faults = Faults(loss=loss, duplicate=0.05, jitter_s=0.03, outage_rate_hz=0.2, outage_s=3.0)
    seen = set()
    for seed in range(40):
        rig = Rig(flavour, seed, up=faults, down=faults)
        old, new = make_items(30, seed=5_000 + seed), make_items(25, seed=seed)
        rig.preload(old)
        result = rig.upload(new, max_s=120.0)
        # a clean end: the GCS's own timeout, or the vehicle's self-cancel reaching it
        assert result in ("ok", "timeout", f"rejected:{CANCELLED}"), f"seed {seed}: {result}"
        # never a hang: the vehicle is idle within its own abort time after the GCS gave up
        assert rig.run(lambda r=rig: not r.store.busy, rig.store.config.abort_after_s + 1.0)
        got = flown(rig.store)
        state = (
            "new"
            if got == expected_flown(rig.store, new)
            else "old"
            if got == expected_flown(rig.store, old)
            else "partial"
        )
        seen.add((result == "ok", state))
        if result == "ok":
            assert state == "new", f"seed {seed}"
        if flavour == "px4":
            assert state != "partial", f"seed {seed}: mixed mission"
        elif state == "partial":  # ArduCopter's truncate-then-overwrite, at some item k
            assert any(got == partial(new, old, k)[1:] for k in range(len(new))), f"seed {seed}"
    # both ends of the table happened, so the assertions above were exercised
    assert (True, "new") in seen
    assert (False, "old" if flavour == "px4" else "partial") in seen


@pytest.mark.parametrize("flavour", FLAVOURS)
@pytest.mark.parametrize("k", [0, 1, 9, 19])
def test_link_cut_at_item_k_of_n(flavour: str, k: int) -> None:
    """Item 8: px4 keeps the old mission and cancels at 5 s; ardupilot is partial at 8 s."""
    rig = Rig(flavour)
    old, new = make_items(25, seed=1), make_items(20, seed=2)
    rig.preload(old)
    rig.ups[0].drop_if = lambda m: m.get_type() == "MISSION_ITEM_INT" and m.seq >= k
    rig.a.upload(new)
    rig.run(
        lambda: rig.store.state is State.RECEIVING and rig.store.counters["rerequests"] > 0, 2.0
    )
    cut_s = rig.clock.now_s - rig.store.config.rerequest_interval_s  # last progress
    abort_s = rig.store.config.abort_after_s
    assert rig.run(lambda: not rig.store.busy, abort_s + 1.0)
    gave_up_after_s = rig.clock.now_s - cut_s
    assert abort_s - 0.05 <= gave_up_after_s <= abort_s + 0.05
    assert rig.store.counters["uploads_timed_out"] == 1
    assert rig.acks()[-1] == CANCELLED
    if flavour == "px4":
        assert keys(rig.store.items()) == read_back(rig.store, old)
        assert rig.changed == []
    else:
        assert flown(rig.store) == partial(new, old, k)[1:]
        assert rig.changed  # the executor was told its mission changed under it


def test_px4_old_mission_stays_active_until_the_last_item() -> None:
    rig = Rig("px4")
    old, new = make_items(6, seed=1), make_items(5, seed=2)
    rig.preload(old)
    rig.feed(mavlink2.MAVLink_mission_count_message(*VEHICLE, 5, 0))
    for it in new[:-1]:
        rig.feed(item_msg(it))
        assert keys(rig.store.items()) == read_back(rig.store, old)
        assert rig.store.busy
    rig.feed(item_msg(new[-1]))
    assert keys(rig.store.items()) == read_back(rig.store, new)
    assert rig.changed == [0]


def test_ardupilot_count_truncates_at_once() -> None:
    rig = Rig("ardupilot")
    old = make_items(10, seed=1)
    rig.preload(old)
    rig.feed(mavlink2.MAVLink_mission_count_message(*VEHICLE, 4, 0))
    assert flown(rig.store) == read_back(rig.store, old[1:4])
    assert rig.changed == [0]
    rig.feed(item_msg(make_items(4, seed=2)[0]))
    rig.feed(item_msg(make_items(4, seed=2)[1]))
    assert flown(rig.store) == read_back(rig.store, make_items(4, seed=2)[1:2] + old[2:4])


# ---- item 3: failure modes seen from the vehicle ------------------------------------------


@pytest.mark.parametrize("flavour", FLAVOURS)
def test_silent_gcs_after_count_self_cancels_after_abort_time(flavour: str) -> None:
    rig = Rig(flavour)
    old = make_items(8, seed=1)
    rig.preload(old)
    rig.feed(mavlink2.MAVLink_mission_count_message(*VEHICLE, 20, 0))
    abort_s = rig.store.config.abort_after_s
    assert abort_s == {"px4": 5.0, "ardupilot": 8.0}[flavour]
    interval_s = rig.store.config.rerequest_interval_s
    rig.run(lambda: False, abort_s - 0.02)
    assert rig.store.busy
    requests = rig.sent("MISSION_REQUEST_INT") + rig.sent("MISSION_REQUEST")
    assert {m.seq for m in requests} == {0}
    # one request at COUNT, then one every interval (fake-clock steps of 10 ms)
    assert abs(len(requests) - (1 + abort_s / interval_s)) <= 2
    rig.run(lambda: not rig.store.busy, 0.05)
    assert not rig.store.busy and rig.acks() == [CANCELLED]
    assert rig.store.counters["uploads_timed_out"] == 1
    if flavour == "px4":
        assert keys(rig.store.items()) == read_back(rig.store, old)
    else:
        # truncated to 20 >= 8: nothing lost yet
        assert flown(rig.store) == read_back(rig.store, old[1:])


@pytest.mark.parametrize("flavour", FLAVOURS)
def test_lost_first_request_gcs_resends_count_and_succeeds(flavour: str) -> None:
    rig = Rig(flavour, rerequest_interval_s=1.0)  # so the GCS's 0.5 s COUNT retry comes first
    first = {"dropped": False}

    def drop_first_request(m: Any) -> bool:
        if m.get_type().startswith("MISSION_REQUEST") and not first["dropped"]:
            first["dropped"] = True
            return True
        return False

    rig.down.drop_if = drop_first_request
    items = make_items(10)
    assert rig.upload(items) == "ok"
    assert flown(rig.store) == expected_flown(rig.store, items)
    assert rig.store.counters["uploads_restarted"] == 1  # the GCS's second COUNT


@pytest.mark.parametrize("flavour", FLAVOURS)
def test_wrong_seq_is_dropped_and_expected_seq_rerequested(flavour: str) -> None:
    rig = Rig(flavour)
    items = make_items(4)
    rig.feed(mavlink2.MAVLink_mission_count_message(*VEHICLE, 4, 0))

    def requests() -> list[int]:
        return [m.seq for m in rig.sent("MISSION_REQUEST_INT") + rig.sent("MISSION_REQUEST")]

    rig.feed(item_msg(items[2]))  # early: dropped, 0 asked again
    assert requests() == [0, 0]
    rig.feed(item_msg(items[0]))
    rig.feed(item_msg(items[0]))  # echo of the item just accepted: dropped silently
    assert requests() == [0, 0, 1]
    rig.feed(item_msg(items[1]))
    rig.feed(item_msg(items[0]))  # an older duplicate: the GCS is behind, ask again for 2
    assert requests() == [0, 0, 1, 2, 2]
    c = rig.store.counters
    assert (c["dropped_out_of_order"], c["dropped_duplicates"], c["rerequests"]) == (1, 2, 2)
    for it in items[2:]:
        rig.feed(item_msg(it))
    assert rig.acks() == [ACCEPTED]
    assert flown(rig.store) == expected_flown(rig.store, items)


@pytest.mark.parametrize("flavour", FLAVOURS)
def test_seq_beyond_count_is_invalid_sequence_and_ends_the_transfer(flavour: str) -> None:
    rig = Rig(flavour)
    old = make_items(6, seed=1)
    rig.preload(old)
    rig.feed(mavlink2.MAVLink_mission_count_message(*VEHICLE, 6, 0))
    rig.feed(item_msg(replace(make_items(7)[6], seq=6)))
    assert rig.acks() == [mavlink2.MAV_MISSION_INVALID_SEQUENCE]
    assert not rig.store.busy and rig.store.counters["uploads_failed"] == 1
    assert flown(rig.store) == expected_flown(rig.store, old)
    before = len(rig.down.sent)
    rig.run(lambda: False, 1.0)
    assert len(rig.down.sent) == before  # ended: no more requests


def test_download_error_ack_and_early_ack_and_timeout() -> None:
    rig = Rig("px4")
    rig.preload(make_items(5))
    # error ACK from the GCS mid-download: the download is cancelled
    rig.feed(mavlink2.MAVLink_mission_request_list_message(*VEHICLE, 0))
    assert rig.store.state is State.SENDING
    rig.feed(mavlink2.MAVLink_mission_ack_message(*VEHICLE, mavlink2.MAV_MISSION_ERROR, 0))
    assert not rig.store.busy and rig.store.counters["downloads_cancelled"] == 1
    # a GCS that ACKs before reading everything just ends the download
    rig.feed(mavlink2.MAVLink_mission_request_list_message(*VEHICLE, 0))
    rig.feed(mavlink2.MAVLink_mission_request_int_message(*VEHICLE, 0, 0))
    rig.feed(mavlink2.MAVLink_mission_ack_message(*VEHICLE, ACCEPTED, 0))
    assert not rig.store.busy and rig.store.counters["downloads_ok"] == 1
    # a silent GCS: the download times out after abort_after_s, each request resets the timer
    rig.feed(mavlink2.MAVLink_mission_request_list_message(*VEHICLE, 0))
    rig.run(lambda: False, 4.0)
    rig.feed(mavlink2.MAVLink_mission_request_int_message(*VEHICLE, 1, 0))
    rig.run(lambda: False, 4.9)
    assert rig.store.busy
    rig.run(lambda: not rig.store.busy, 0.2)
    assert not rig.store.busy and rig.store.counters["downloads_timed_out"] == 1


def test_request_out_of_range_during_download_is_invalid_sequence() -> None:
    rig = Rig("px4")
    rig.preload(make_items(3))
    rig.feed(mavlink2.MAVLink_mission_request_list_message(*VEHICLE, 0))
    rig.feed(mavlink2.MAVLink_mission_request_int_message(*VEHICLE, 3, 0))
    assert rig.acks() == [mavlink2.MAV_MISSION_INVALID_SEQUENCE]
    assert not rig.store.busy and rig.store.counters["downloads_failed"] == 1


def test_empty_download_is_count_zero_and_done() -> None:
    rig = Rig("px4")
    assert rig.download() == "ok"
    assert [m.count for m in rig.sent("MISSION_COUNT")] == [0]
    assert not rig.store.busy
    ardu = Rig("ardupilot")
    assert ardu.download() == "ok"  # ArduPilot's mission always holds home
    assert [key(m) for m in ardu.a.downloaded] == [home_item()]


# ---- item 4 (vehicle side): timing on the fake clock ----------------------------------------


@pytest.mark.parametrize("flavour", FLAVOURS)
def test_rerequest_after_1_1_interval_not_after_0_8(flavour: str) -> None:
    rig = Rig(flavour)
    interval_s = rig.store.config.rerequest_interval_s
    rig.feed(mavlink2.MAVLink_mission_count_message(*VEHICLE, 3, 0))
    n_requests = len(rig.down.sent)
    assert n_requests == 1
    rig.store.tick(0.8 * interval_s)
    assert len(rig.down.sent) == 1
    rig.store.tick(1.1 * interval_s)
    assert len(rig.down.sent) == 2 and rig.store.counters["rerequests"] == 1
    assert rig.down.sent[-1].seq == 0
    # the interval restarts at each request
    rig.store.tick(1.1 * interval_s + 0.8 * interval_s)
    assert len(rig.down.sent) == 2
    rig.store.tick(1.1 * interval_s + 1.1 * interval_s)
    assert len(rig.down.sent) == 3


@pytest.mark.parametrize("flavour", FLAVOURS)
def test_progress_every_0_8_abort_never_aborts_1_1_does(flavour: str) -> None:
    rig = Rig(flavour)
    abort_s = rig.store.config.abort_after_s
    items = make_items(6)
    rig.feed(mavlink2.MAVLink_mission_count_message(*VEHICLE, 6, 0))
    now_s = 0.0
    for it in items[:4]:
        now_s += 0.8 * abort_s
        rig.store.tick(now_s)
        assert rig.store.busy
        rig.store.handle(loopback(item_msg(it)), now_s)
    rig.store.tick(now_s + 1.1 * abort_s)
    assert not rig.store.busy and rig.store.counters["uploads_timed_out"] == 1


def test_a_late_item_after_the_abort_time_is_not_accepted() -> None:
    """handle() expires a stale transfer before looking at the message."""
    rig = Rig("px4")
    old, new = make_items(2, seed=1), make_items(2, seed=2)
    rig.preload(old)
    rig.feed(mavlink2.MAVLink_mission_count_message(*VEHICLE, 2, 0))
    rig.store.handle(loopback(item_msg(new[0])), 1.0)
    rig.store.handle(loopback(item_msg(new[1])), 1.0 + 5.0)  # no tick() in between
    assert keys(rig.store.items()) == read_back(rig.store, old)
    assert rig.acks() == [CANCELLED]


# ---- item 5: duplicates and reordering ----------------------------------------------------


@pytest.mark.parametrize("flavour", FLAVOURS)
def test_duplicate_last_item_after_completion_is_accepted_again(flavour: str) -> None:
    rig = Rig(flavour)
    items = make_items(3)
    rig.feed(mavlink2.MAVLink_mission_count_message(*VEHICLE, 3, 0))
    for it in items:
        rig.feed(item_msg(it))
    rig.feed(item_msg(items[-1]))
    rig.feed(item_msg(items[-1]))
    assert rig.acks() == [ACCEPTED] * 3
    assert rig.store.counters["duplicate_final_acks"] == 2
    assert rig.store.counters["uploads_ok"] == 1
    # a stale middle item, or the last item from another GCS, gets nothing
    rig.feed(item_msg(items[1]))
    rig.feed(item_msg(items[-1]), GCS_B)
    assert rig.acks() == [ACCEPTED] * 3


@pytest.mark.parametrize("flavour", FLAVOURS)
def test_final_ack_lost_gcs_resends_last_item_and_gets_accepted(flavour: str) -> None:
    rig = Rig(flavour)
    lost = {"n": 0}

    def drop_first_ack(m: Any) -> bool:
        if m.get_type() == "MISSION_ACK" and lost["n"] == 0:
            lost["n"] = 1
            return True
        return False

    rig.down.drop_if = drop_first_ack
    items = make_items(5)
    assert rig.upload(items) == "ok"
    assert rig.store.counters["duplicate_final_acks"] == 1


@pytest.mark.parametrize("flavour", FLAVOURS)
def test_duplication_and_reordering_link_50_seeds(flavour: str) -> None:
    faults = Faults(duplicate=0.3, jitter_s=0.05, loss=0.02)
    for seed in range(50):
        rig = Rig(flavour, seed, up=faults, down=faults)
        items = make_items(15, seed=seed)
        assert rig.upload(items) == "ok", f"seed {seed}"
        assert flown(rig.store) == expected_flown(rig.store, items), f"seed {seed}"
        # duplicates are not amplified into a storm (about 2 messages per item on a clean
        # link; re-requesting on every echo made it ~55 per item at this duplication rate)
        assert len(rig.down.sent) + len(rig.ups[0].sent) <= 6 * len(items), f"seed {seed}"
        assert rig.download() == "ok", f"seed {seed}"
        assert keys(rig.a.downloaded[1:]) == read_back(rig.store, items[1:]), f"seed {seed}"


@settings(max_examples=200, deadline=None, derandomize=True, database=None)
@given(
    n=st.integers(1, 6),
    arrivals=st.lists(st.integers(0, 5), max_size=30),
    flavour=st.sampled_from(FLAVOURS),
)
def test_any_arrival_order_accepts_exactly_the_in_order_subsequence(
    n: int, arrivals: list[int], flavour: str
) -> None:
    """Model: the store completes iff 0..n-1 occurs in order within the arrivals (greedy)."""
    rig = Rig(flavour)
    old, new = make_items(4, seed=1), make_items(n, seed=2)
    rig.preload(old)
    rig.feed(mavlink2.MAVLink_mission_count_message(*VEHICLE, n, 0))
    expected_seq, extra_final, invalid = 0, 0, False
    for seq in arrivals:
        if invalid:
            break
        if seq >= n:
            invalid = expected_seq < n  # INVALID_SEQUENCE ends a running upload
            rig.feed(item_msg(replace(new[0], seq=seq)))
            continue
        rig.feed(item_msg(new[seq]))
        if expected_seq == n and seq == n - 1:
            extra_final += 1
        elif seq == expected_seq:
            expected_seq += 1
    done = expected_seq == n
    acks = rig.acks()
    if done:
        assert acks == [ACCEPTED] * (1 + extra_final)
        assert flown(rig.store) == expected_flown(rig.store, new)
    else:
        assert ACCEPTED not in acks
        assert rig.store.busy != invalid
        if flavour == "px4":
            assert keys(rig.store.items()) == read_back(rig.store, old)
        else:
            assert flown(rig.store) == partial(new, old, expected_seq)[1:]


_types = st.sampled_from([0, 1, 2, 255, 7])
_src = st.sampled_from([GCS_A, GCS_B])
_any_item = st.builds(
    lambda seq, frame, x, y, z, mt: mavlink2.MAVLink_mission_item_int_message(
        *VEHICLE, seq, frame, 16, 0, 1, 0.0, 0.0, 0.0, math.nan, x, y, z, mt
    ),
    st.integers(0, 6),
    st.sampled_from([0, 1, 2, 3, 5, 6, 10]),
    st.integers(-(2**31), 2**31 - 1),
    st.integers(-(2**31), 2**31 - 1),
    st.floats(-1e6, 1e6) | st.just(math.nan),
    st.sampled_from([0, 0, 0, 1, 9]),
)
_any_message = st.one_of(
    st.builds(
        lambda n, mt: mavlink2.MAVLink_mission_count_message(*VEHICLE, n, mt),
        st.integers(0, 6),
        _types,
    ),
    _any_item,
    st.builds(
        lambda seq, x: mavlink2.MAVLink_mission_item_message(
            *VEHICLE, seq, 3, 16, 0, 1, 0, 0, 0, 0, x, 1.0, 5.0, 0
        ),
        st.integers(0, 6),
        st.floats(allow_nan=True, allow_infinity=True, width=32),
    ),
    st.builds(lambda mt: mavlink2.MAVLink_mission_request_list_message(*VEHICLE, mt), _types),
    st.builds(
        lambda seq, mt: mavlink2.MAVLink_mission_request_int_message(*VEHICLE, seq, mt),
        st.integers(0, 6),
        _types,
    ),
    st.builds(
        lambda seq: mavlink2.MAVLink_mission_request_message(*VEHICLE, seq, 0), st.integers(0, 6)
    ),
    st.builds(
        lambda ty, mt: mavlink2.MAVLink_mission_ack_message(*VEHICLE, ty, mt),
        st.integers(0, 15),
        _types,
    ),
    st.builds(lambda mt: mavlink2.MAVLink_mission_clear_all_message(*VEHICLE, mt), _types),
    st.builds(
        lambda seq: mavlink2.MAVLink_mission_set_current_message(*VEHICLE, seq), st.integers(0, 8)
    ),
)


@settings(max_examples=300, deadline=None, derandomize=True, database=None)
@given(
    script=st.lists(st.tuples(_any_message, _src, st.floats(0.0, 3.0)), max_size=40),
    flavour=st.sampled_from(FLAVOURS),
)
def test_arbitrary_message_streams_never_raise_nor_mix_missions(
    script: list[tuple[Any, tuple[int, int], float]], flavour: str
) -> None:
    """Whatever arrives in whatever order: no exception, every message consumed, a px4 mission
    only ever changes into something the vehicle ACKed as ACCEPTED, and the store goes idle."""
    rig = Rig(flavour)
    rig.preload(make_items(3, seed=1))
    states = {t: [keys(rig.store.items(t))] for t in (0, 1, 2)}
    for msg, src, dt_s in script:
        rig.store.tick(rig.clock.advance(dt_s))
        n_acks = len(rig.acks())
        assert rig.feed(msg, src)
        if ACCEPTED in rig.acks()[n_acks:]:
            for t in (0, 1, 2):
                states[t].append(keys(rig.store.items(t)))
        if flavour == "px4":
            for t in (0, 1, 2):
                assert keys(rig.store.items(t)) in states[t]
        assert rig.store.busy == (rig.store.state is not State.IDLE)
    rig.store.tick(rig.clock.advance(rig.store.config.abort_after_s + 0.01))
    assert not rig.store.busy


# ---- item 7: invalid items, capacity ------------------------------------------------------


GOOD = make_items(2)[0]
INVALID_ITEMS = [
    (
        "local frame",
        replace(GOOD, frame=mavlink2.MAV_FRAME_LOCAL_NED),
        mavlink2.MAV_MISSION_UNSUPPORTED_FRAME,
    ),
    (
        "terrain frame",
        replace(GOOD, frame=mavlink2.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT),
        mavlink2.MAV_MISSION_UNSUPPORTED_FRAME,
    ),
    ("lat > 90", replace(GOOD, x=900_000_001), mavlink2.MAV_MISSION_INVALID_PARAM5_X),
    ("lat < -90", replace(GOOD, x=-950_000_000), mavlink2.MAV_MISSION_INVALID_PARAM5_X),
    ("lon > 180", replace(GOOD, y=1_800_000_001), mavlink2.MAV_MISSION_INVALID_PARAM6_Y),
    ("alt NaN", replace(GOOD, z=math.nan), mavlink2.MAV_MISSION_INVALID_PARAM7),
    ("unknown mission_type", replace(GOOD, mission_type=9), mavlink2.MAV_MISSION_UNSUPPORTED),
    ("other mission_type", replace(GOOD, mission_type=1), mavlink2.MAV_MISSION_ERROR),
]


@pytest.mark.parametrize("flavour", FLAVOURS)
@pytest.mark.parametrize(("name", "bad", "code"), INVALID_ITEMS, ids=[c[0] for c in INVALID_ITEMS])
def test_invalid_item_rejected_with_its_code(
    flavour: str, name: str, bad: StoredItem, code: int
) -> None:
    rig = Rig(flavour)
    old = make_items(3, seed=1)
    rig.preload(old)
    rig.feed(mavlink2.MAVLink_mission_count_message(*VEHICLE, 2, 0))
    rig.feed(item_msg(GOOD))
    rig.feed(item_msg(replace(bad, seq=1)))
    assert rig.acks() == [code]
    assert not rig.store.busy and rig.store.counters["uploads_failed"] == 1
    if flavour == "px4":
        assert keys(rig.store.items()) == read_back(rig.store, old)


def test_ardupilot_ignores_the_content_of_item_zero() -> None:
    rig = Rig("ardupilot")
    items = make_items(3)
    rig.feed(mavlink2.MAVLink_mission_count_message(*VEHICLE, 3, 0))
    rig.feed(item_msg(replace(items[0], x=0, y=0, frame=mavlink2.MAV_FRAME_LOCAL_NED)))
    for it in items[1:]:
        rig.feed(item_msg(it))
    assert rig.acks() == [ACCEPTED]
    assert keys(rig.store.items()) == [home_item(), *read_back(rig.store, items[1:])]
    px4 = Rig("px4")
    px4.feed(mavlink2.MAVLink_mission_count_message(*VEHICLE, 3, 0))
    px4.feed(item_msg(replace(items[0], frame=mavlink2.MAV_FRAME_LOCAL_NED)))
    assert px4.acks() == [mavlink2.MAV_MISSION_UNSUPPORTED_FRAME]


def test_legacy_item_with_non_finite_coordinates_is_rejected() -> None:
    rig = Rig("px4")
    rig.feed(mavlink2.MAVLink_mission_count_message(*VEHICLE, 1, 0))
    rig.feed(
        mavlink2.MAVLink_mission_item_message(
            *VEHICLE,
            0,
            mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT,
            16,
            1,
            1,
            0,
            0,
            0,
            0,
            math.inf,
            -80.0,
            30.0,
        )
    )
    assert rig.acks() == [mavlink2.MAV_MISSION_INVALID_PARAM5_X]


@settings(max_examples=100, deadline=None, derandomize=True, database=None)
@given(lat_deg=st.floats(-200, 200, allow_nan=False), lon_deg=st.floats(-400, 400, allow_nan=False))
def test_coordinate_range_property(lat_deg: float, lon_deg: float) -> None:
    x, y = round(lat_deg * 1e7), round(lon_deg * 1e7)
    if not (-(2**31) <= x < 2**31 and -(2**31) <= y < 2**31):
        return  # not representable in MISSION_ITEM_INT at all
    rig = Rig("px4")
    rig.feed(mavlink2.MAVLink_mission_count_message(*VEHICLE, 1, 0))
    rig.feed(item_msg(replace(GOOD, x=x, y=y)))
    if abs(x) > 900_000_000:
        expected = mavlink2.MAV_MISSION_INVALID_PARAM5_X
    elif abs(y) > 1_800_000_000:
        expected = mavlink2.MAV_MISSION_INVALID_PARAM6_Y
    else:
        expected = ACCEPTED
    assert rig.acks() == [expected]


@pytest.mark.parametrize("flavour", FLAVOURS)
def test_count_over_capacity_is_no_space_and_changes_nothing(flavour: str) -> None:
    rig = Rig(flavour, capacity_items=50)
    old = make_items(10, seed=1)
    rig.preload(old)
    rig.feed(mavlink2.MAVLink_mission_count_message(*VEHICLE, 51, 0))
    assert rig.acks() == [mavlink2.MAV_MISSION_NO_SPACE]
    assert not rig.store.busy and rig.changed == []
    assert flown(rig.store) == expected_flown(rig.store, old)
    rig.down.poll(math.inf)  # the GCS did not send that COUNT: drop our answer to it
    assert rig.upload(make_items(50)) == "ok"  # exactly at capacity is fine


def test_ardupilot_just_booted_answers_no_space_until_its_storage_is_ready() -> None:
    rig = Rig("ardupilot", ready_after_s=2.0)
    rig.feed(mavlink2.MAVLink_mission_count_message(*VEHICLE, 3, 0))
    assert rig.acks() == [mavlink2.MAV_MISSION_NO_SPACE] and not rig.store.busy
    rig.down.poll(math.inf)
    rig.clock.advance(2.0)
    assert rig.upload(make_items(3)) == "ok"


def test_count_with_unknown_mission_type_is_unsupported() -> None:
    rig = Rig("px4")
    rig.feed(mavlink2.MAVLink_mission_count_message(*VEHICLE, 3, 7))
    rig.feed(mavlink2.MAVLink_mission_request_list_message(*VEHICLE, 7))
    rig.feed(mavlink2.MAVLink_mission_clear_all_message(*VEHICLE, 7))
    assert rig.acks() == [mavlink2.MAV_MISSION_UNSUPPORTED] * 3
    assert not rig.store.busy


# ---- item 9: contention -------------------------------------------------------------------


@pytest.mark.parametrize("flavour", FLAVOURS)
def test_second_gcs_count_mid_upload_is_denied_first_continues(flavour: str) -> None:
    rig = Rig(flavour, gcs_ids=(GCS_A, GCS_B))
    a_items, b_items = make_items(30, seed=1), make_items(10, seed=2)
    b = rig.gcs[1]
    rig.a.upload(a_items)
    rig.run(lambda: rig.store.busy and rig.a.requested.issuperset(range(5)), 5.0)
    b.upload(b_items)
    rig.run(lambda: b.result is not None, 5.0)
    assert b.result == f"rejected:{DENIED}"
    rig.run(lambda: rig.a.result is not None, 20.0)
    assert rig.a.result == "ok"
    assert flown(rig.store) == expected_flown(rig.store, a_items)
    assert rig.store.counters["denied_busy"] == 1
    assert rig.store.counters["uploads_restarted"] == 0


@pytest.mark.parametrize("flavour", FLAVOURS)
def test_request_list_and_clear_during_upload_are_denied(flavour: str) -> None:
    rig = Rig(flavour)
    old = make_items(4, seed=1)
    rig.preload(old)
    rig.feed(mavlink2.MAVLink_mission_count_message(*VEHICLE, 3, 0))
    for src in (GCS_B, GCS_A):  # whoever asks, even the uploader itself
        rig.feed(mavlink2.MAVLink_mission_request_list_message(*VEHICLE, 0), src)
        rig.feed(mavlink2.MAVLink_mission_clear_all_message(*VEHICLE, 0), src)
        rig.feed(mavlink2.MAVLink_mission_request_int_message(*VEHICLE, 0, 0), src)
    assert rig.acks() == [DENIED] * 6
    denied_to = [(m.target_system, m.target_component) for m in rig.sent("MISSION_ACK")]
    assert denied_to == [GCS_B] * 3 + [GCS_A] * 3
    assert rig.store.state is State.RECEIVING
    assert rig.sent("MISSION_COUNT") == [] and rig.sent("MISSION_ITEM_INT") == []
    for it in make_items(3, seed=2):
        rig.feed(item_msg(it))
    assert rig.acks()[-1] == ACCEPTED


def test_other_gcs_cannot_start_an_upload_during_a_download() -> None:
    rig = Rig("px4")
    rig.preload(make_items(4))
    rig.feed(mavlink2.MAVLink_mission_request_list_message(*VEHICLE, 0))
    rig.feed(mavlink2.MAVLink_mission_count_message(*VEHICLE, 2, 0), GCS_B)
    rig.feed(mavlink2.MAVLink_mission_request_list_message(*VEHICLE, 0), GCS_B)
    assert rig.acks() == [DENIED, DENIED]
    assert rig.store.state is State.SENDING
    # another GCS may still read single items (read-only, answered as ArduPilot does)
    rig.feed(mavlink2.MAVLink_mission_request_int_message(*VEHICLE, 2, 0), GCS_B)
    assert rig.sent("MISSION_ITEM_INT")[-1].seq == 2
    # the downloading GCS itself may switch to an upload
    rig.feed(mavlink2.MAVLink_mission_count_message(*VEHICLE, 2, 0))
    assert rig.store.state is State.RECEIVING
    assert rig.store.counters["downloads_restarted"] == 1


@pytest.mark.parametrize("flavour", FLAVOURS)
def test_same_gcs_new_count_restarts_the_upload(flavour: str) -> None:
    rig = Rig(flavour)
    first, second = make_items(8, seed=1), make_items(5, seed=2)
    rig.feed(mavlink2.MAVLink_mission_count_message(*VEHICLE, 8, 0))
    for it in first[:4]:
        rig.feed(item_msg(it))
    rig.feed(mavlink2.MAVLink_mission_count_message(*VEHICLE, 5, 0))
    assert rig.store.counters["uploads_restarted"] == 1
    assert rig.down.sent[-1].seq == 0
    for it in second:
        rig.feed(item_msg(it))
    assert rig.acks() == [ACCEPTED]
    assert flown(rig.store) == expected_flown(rig.store, second)


# ---- item 10: cancel ----------------------------------------------------------------------


@pytest.mark.parametrize("flavour", FLAVOURS)
def test_cancel_leaves_store_idle(flavour: str) -> None:
    rig = Rig(flavour)
    old, new = make_items(6, seed=1), make_items(6, seed=2)
    rig.preload(old)
    rig.feed(mavlink2.MAVLink_mission_count_message(*VEHICLE, 6, 0))
    rig.feed(item_msg(new[0]))
    rig.feed(item_msg(new[1]))
    rig.feed(mavlink2.MAVLink_mission_ack_message(*VEHICLE, CANCELLED, 0))
    assert not rig.store.busy and rig.store.counters["uploads_cancelled"] == 1
    assert rig.acks() == []  # nothing to answer to a cancel
    if flavour == "px4":
        assert keys(rig.store.items()) == read_back(rig.store, old)
    else:
        assert flown(rig.store) == partial(new, old, 2)[1:]
    before = len(rig.down.sent)
    rig.run(lambda: False, 10.0)
    assert len(rig.down.sent) == before  # idle: no re-requests, no late cancel


def test_ten_thousand_item_upload_cancelled_midway() -> None:
    """Item 10: the vehicle drops a 10,000-item upload at once on cancel, old mission intact."""
    rig = Rig("px4", capacity_items=10_000)
    old = make_items(20, seed=1)
    rig.preload(old)
    new = make_items(10_000, seed=2)
    wall_start = time.perf_counter()
    rig.a.upload(new)
    rig.run(lambda: len(rig.a.requested) >= 5_000, 300.0, dt_s=0.001)
    assert rig.store.busy and keys(rig.store.items()) == read_back(rig.store, old)
    cancel_s = rig.clock.now_s
    rig.a.send(mavlink2.MAVLink_mission_ack_message(*VEHICLE, CANCELLED, 0))
    rig.a.mode = ""  # the GCS stops answering
    assert rig.run(lambda: not rig.store.busy, 30.0, dt_s=0.001)
    assert rig.clock.now_s - cancel_s < 0.05  # one link latency, far inside 30 s
    assert time.perf_counter() - wall_start < 30.0
    assert keys(rig.store.items()) == read_back(rig.store, old)
    assert rig.store.counters["uploads_cancelled"] == 1 and rig.changed == []
    assert 5_000 <= rig.store.counters["rerequests"] + len(rig.a.requested) < 5_100


# ---- clear, set current, mission id, addressing ---------------------------------------------


@pytest.mark.parametrize("flavour", FLAVOURS)
def test_clear_all_per_type_and_all(flavour: str) -> None:
    rig = Rig(flavour)
    for mission_type in (0, 1, 2):
        assert rig.upload(make_items(4, mission_type, mission_type)) == "ok"
    rig.changed.clear()
    rig.feed(mavlink2.MAVLink_mission_clear_all_message(*VEHICLE, 1))
    assert rig.store.items(1) == () and len(rig.store.items(2)) == 4
    assert rig.changed == [1]
    rig.feed(mavlink2.MAVLink_mission_clear_all_message(*VEHICLE, mavlink2.MAV_MISSION_TYPE_ALL))
    assert rig.store.items(2) == ()
    assert keys(rig.store.items(0)) == ([home_item()] if flavour == "ardupilot" else [])
    assert [(m.type, m.mission_type) for m in rig.sent("MISSION_ACK")][-2:] == [
        (ACCEPTED, 1),
        (ACCEPTED, mavlink2.MAV_MISSION_TYPE_ALL),
    ]
    assert rig.store.counters["clears"] == 2


@pytest.mark.parametrize("flavour", FLAVOURS)
def test_count_zero_clears_and_acks(flavour: str) -> None:
    rig = Rig(flavour)
    rig.preload(make_items(5))
    rig.feed(mavlink2.MAVLink_mission_count_message(*VEHICLE, 0, 0))
    assert rig.acks() == [ACCEPTED] and not rig.store.busy
    assert flown(rig.store) == []
    assert rig.changed == [0]


def test_set_current_calls_back_only_in_range() -> None:
    rig = Rig("px4")
    rig.preload(make_items(5))
    assert rig.feed(mavlink2.MAVLink_mission_set_current_message(*VEHICLE, 4))
    assert rig.feed(mavlink2.MAVLink_mission_set_current_message(*VEHICLE, 5))
    assert rig.set_current == [4]
    assert rig.down.sent == []  # MISSION_CURRENT is the executor's answer, not ours


def test_mission_id_is_deterministic_and_content_sensitive() -> None:
    ids = []
    for _ in range(2):
        rig = Rig("px4")
        assert rig.upload(make_items(20, seed=3)) == "ok"
        ids.append(rig.store.mission_id())
    assert ids[0] == ids[1] and 0 <= ids[0] < 2**32
    other = Rig("px4")
    changed = make_items(20, seed=3)
    changed[7] = replace(changed[7], z=changed[7].z + 0.25)
    assert other.upload(changed) == "ok"
    assert other.store.mission_id() != ids[0]
    assert other.store.mission_id(1) != other.store.mission_id(2)  # empty, different types
    final_ack = other.sent("MISSION_ACK")[-1]
    if "opaque_id" in mavlink2.MAVLink_mission_ack_message.fieldnames:
        assert final_ack.opaque_id == other.store.mission_id()


def test_ardupilot_home_slot_follows_home_but_id_does_not() -> None:
    home = [HOME]
    store = MissionStore(
        MissionStoreConfig.for_flavour("ardupilot", ready_after_s=0.0),
        sysid=1,
        compid=1,
        send=lambda m: None,
        home=lambda: home[0],
    )
    store.handle(loopback(mavlink2.MAVLink_mission_count_message(1, 1, 3, 0)), 0.0)
    for it in make_items(3):
        store.handle(loopback(item_msg(it)), 0.0)
    before_id, before_items = store.mission_id(), store.items()
    home[0] = (HOME[0] + 100, HOME[1], 20.0)
    assert store.items()[0].x == HOME[0] + 100 and store.items()[0].z == 20.0
    assert store.items()[1:] == before_items[1:]
    assert store.mission_id() == before_id


def test_messages_for_others_and_non_mission_messages_are_not_consumed() -> None:
    rig = Rig("px4")
    assert not rig.feed(mavlink2.MAVLink_mission_count_message(2, 1, 3, 0))
    assert not rig.feed(mavlink2.MAVLink_mission_count_message(1, 5, 3, 0))
    assert not rig.feed(mavlink2.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))
    assert rig.feed(mavlink2.MAVLink_mission_request_list_message(0, 0, 0))  # broadcast
    assert [m.get_type() for m in rig.down.sent] == ["MISSION_COUNT"]
    assert not rig.store.busy  # empty mission: done with the COUNT


def test_out_of_turn_messages_are_counted_not_fatal() -> None:
    rig = Rig("px4")
    assert rig.feed(mavlink2.MAVLink_mission_ack_message(*VEHICLE, ACCEPTED, 0))
    assert rig.feed(item_msg(GOOD))
    rig.feed(mavlink2.MAVLink_mission_count_message(*VEHICLE, 2, 0))
    rig.feed(item_msg(GOOD), GCS_B)  # an item from someone who is not uploading
    assert rig.store.counters["ignored"] == 3
    assert rig.store.state is State.RECEIVING and rig.acks() == []
