"""Protocol tests of the GCS mission transfer client (`gcs.mavlink.protocol`),
docs/reliability.md items 1-11 from the ground station's side.

Everything runs on a fake clock: hand-fed messages for the exact cases (the failure-mode table,
the 1.1x / 0.8x timing), and a seeded lossy in-memory link (`fake_vehicle.Sim`) against two
independent vehicle implementations: `fake_vehicle.FakeVehicle` (written for these tests) and
the simulator's `sitl_harness.mission_store.MissionStore`.
"""

from __future__ import annotations

import math
import random
from collections.abc import Callable, Sequence
from dataclasses import replace
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink2

from gcs.core.errors import GcsError, InputError, OperationError
from gcs.mavlink.ardupilot import stored_item
from gcs.mavlink.items import MissionItem
from gcs.mavlink.protocol import (
    ALL,
    FENCE,
    MISSION,
    MISSION_RESULTS,
    RALLY,
    Clear,
    ClearStep,
    Download,
    DownloadStep,
    MissionProtocolError,
    MissionRejected,
    MissionTimeout,
    MissionValidationError,
    Outcome,
    ReadBack,
    RttEstimator,
    TimeoutPolicy,
    TransferResult,
    Upload,
    UploadStep,
    compare_items,
    frame_matcher,
    item_from_message,
    item_to_message,
    result_info,
)
from sitl_harness.mission_store import MissionStore, MissionStoreConfig
from tests.support.fake_vehicle import GCS, VEHICLE, FakeVehicle, Sim, wire

T = 0.5  # the fixed per-step timeout of the timing tests (MAVSDK's)
FIXED = TimeoutPolicy.fixed(T)
HOME_E7 = (275_000_000, -803_000_000)
ACCEPTED = mavlink2.MAV_MISSION_ACCEPTED
CANCELLED = mavlink2.MAV_MISSION_OPERATION_CANCELLED
NAN = math.nan


# ---- helpers ----------------------------------------------------------------------------------


def make_items(n: int, mission_type: int = MISSION, seed: int = 0) -> tuple[MissionItem, ...]:
    """n valid items near the farm: takeoff, waypoints (NaN yaw), a DO_CHANGE_SPEED every 7th.

    Altitudes and radii are not float32-exact, so a read-back exercises the float32 tolerance.
    """
    rng = random.Random(seed)
    items = []
    for seq in range(n):
        x = HOME_E7[0] + rng.randint(-20_000, 20_000)
        y = HOME_E7[1] + rng.randint(-20_000, 20_000)
        if mission_type == MISSION and seq == 0:
            items.append(MissionItem(0, 6, 22, 1, 1, 0.0, 0.0, 0.0, NAN, x, y, 10.3, 0, "takeoff"))
        elif mission_type == MISSION and seq % 7 == 3:
            items.append(MissionItem(seq, 2, 178, 0, 1, 1.0, 2.7, -1.0, 0.0, 0, 0, 0.0, 0, "speed"))
        else:
            command = {MISSION: 16, FENCE: 5001, RALLY: 5100}[mission_type]
            p1 = float(n) if mission_type == FENCE else 0.0
            items.append(
                MissionItem(
                    seq,
                    6,
                    command,
                    0,
                    1,
                    p1,
                    1.9,
                    0.0,
                    NAN,
                    x,
                    y,
                    rng.uniform(5.0, 30.0),
                    mission_type,
                    "main",
                )
            )
    return tuple(items)


class Recorder:
    """A `send` that keeps what was sent."""

    def __init__(self) -> None:
        self.sent: list[Any] = []

    def __call__(self, msg: Any) -> None:
        self.sent.append(msg)

    def of(self, kind: str) -> list[Any]:
        return [m for m in self.sent if m.get_type() == kind]

    @property
    def last(self) -> Any:
        return self.sent[-1]


def request(
    seq: int,
    mission_type: int = MISSION,
    *,
    legacy: bool = False,
    src: tuple[int, int] = VEHICLE,
    target: tuple[int, int] = GCS,
) -> Any:
    kind = (
        mavlink2.MAVLink_mission_request_message
        if legacy
        else mavlink2.MAVLink_mission_request_int_message
    )
    return wire(kind(*target, seq, mission_type), src)


def ack(code: int, mission_type: int = MISSION, *, target: tuple[int, int] = GCS) -> Any:
    return wire(mavlink2.MAVLink_mission_ack_message(*target, code, mission_type))


def count(n: int, mission_type: int = MISSION) -> Any:
    return wire(mavlink2.MAVLink_mission_count_message(*GCS, n, mission_type))


def item_msg(it: MissionItem) -> Any:
    return wire(item_to_message(it, *GCS))


def upload(n: int = 5, policy: TimeoutPolicy = FIXED, **kwargs: Any) -> tuple[Upload, Recorder]:
    rec = Recorder()
    op = Upload(*VEHICLE, MISSION, make_items(n), rec, policy, **kwargs)
    op.start(0.0)
    return op, rec


def result_of(op: Upload | Download | Clear) -> TransferResult:
    assert op.done and op.result is not None
    return op.result


def store(flavour: str = "px4", **config: Any) -> Callable[[Sim], MissionStore]:
    config.setdefault("ready_after_s", 0.0)  # a booted vehicle

    def make(sim: Sim) -> MissionStore:
        return MissionStore(
            MissionStoreConfig.for_flavour(flavour, **config),
            sysid=VEHICLE[0],
            compid=VEHICLE[1],
            send=sim.vehicle_send,
            home=lambda: (*HOME_E7, 12.0),
        )

    return make


def fake(flavour: str = "px4", **kwargs: Any) -> Callable[[Sim], FakeVehicle]:
    def make(sim: Sim) -> FakeVehicle:
        return FakeVehicle(sim.vehicle_send, flavour=flavour, **kwargs)

    return make


VEHICLES: dict[str, Callable[[Sim], Any]] = {
    "fake-px4": fake("px4"),
    "fake-ardupilot": fake("ardupilot"),
    "store-px4": store("px4", capacity_items=20_000),
    "store-ardupilot": store("ardupilot", capacity_items=20_000),
}


def flavour_of(name: str) -> str:
    return name.split("-")[1]


def on_vehicle(vehicle: Any, mission_type: int = MISSION) -> list[MissionItem]:
    """The vehicle's active mission as `MissionItem`s (as a download would report it)."""
    if isinstance(vehicle, FakeVehicle):
        return vehicle.reported(mission_type)
    return [
        MissionItem(
            s.seq,
            s.frame,
            s.command,
            s.current,
            s.autocontinue,
            s.param1,
            s.param2,
            s.param3,
            s.param4,
            s.x,
            s.y,
            s.z,
            s.mission_type,
        )
        for s in vehicle.items(mission_type)
    ]


def round_trip(
    sim: Sim,
    items: Sequence[MissionItem],
    *,
    mission_type: int = MISSION,
    policy: TimeoutPolicy | None = None,
    max_s: float = 600.0,
) -> tuple[TransferResult, TransferResult | None]:
    """Upload, then (if that worked) download with the RTT estimate carried over."""
    rtt = RttEstimator()
    up = Upload(
        *VEHICLE,
        mission_type,
        items,
        sim.gcs_send,
        policy,
        rtt=rtt,
        source_system=GCS[0],
        source_component=GCS[1],
    )
    sim.run(up, max_s=max_s)
    if not result_of(up).ok:
        return result_of(up), None
    down = Download(
        *VEHICLE,
        mission_type,
        sim.gcs_send,
        policy,
        rtt=rtt,
        source_system=GCS[0],
        source_component=GCS[1],
    )
    sim.run(down, max_s=max_s)
    return result_of(up), result_of(down)


def new_sim(vehicle: str, seed: int = 0, **link: Any) -> Sim:
    sim = Sim(seed, **link)
    sim.vehicle = VEHICLES[vehicle](sim)
    return sim


# ---- 1. round trips ---------------------------------------------------------------------------


@pytest.mark.parametrize("vehicle", sorted(VEHICLES))
@pytest.mark.parametrize("n", [20, 500])
def test_round_trip_verifies(vehicle: str, n: int) -> None:
    sim = new_sim(vehicle)
    items = make_items(n)
    up, down = round_trip(sim, items)
    assert up.ok and up.code == ACCEPTED and up.retries == 0, up.message
    assert down is not None and down.ok, down
    assert len(down.items) == n
    assert compare_items(items, down.items, flavour=flavour_of(vehicle)) == []
    assert compare_items(items, on_vehicle(sim.vehicle), flavour=flavour_of(vehicle)) == []
    # The ardupilot vehicles replace seq 0 with home: only the ardupilot flavour forgives it.
    if flavour_of(vehicle) == "ardupilot":
        assert any(p.startswith("item 0:") for p in compare_items(items, down.items))
    assert up.srtt_s is not None and 0.015 < up.srtt_s < 0.1  # 10 ms each way


@pytest.mark.parametrize("mission_type", [FENCE, RALLY])
@pytest.mark.parametrize("vehicle", ["fake-px4", "store-px4"])
def test_fence_and_rally_round_trip(vehicle: str, mission_type: int) -> None:
    sim = new_sim(vehicle)
    items = make_items(12, mission_type)
    up, down = round_trip(sim, items, mission_type=mission_type)
    assert up.ok and down is not None and down.ok
    assert compare_items(items, down.items) == []
    assert on_vehicle(sim.vehicle, MISSION) == []  # the other types are untouched


def test_clear_then_download_is_empty() -> None:
    sim = new_sim("store-px4")
    round_trip(sim, make_items(8))
    clear = Clear(*VEHICLE, MISSION, sim.gcs_send)
    sim.run(clear)
    assert result_of(clear).ok and clear.progress == 1.0
    down = Download(*VEHICLE, MISSION, sim.gcs_send)
    sim.run(down)
    assert result_of(down).ok and result_of(down).items == ()
    assert down.progress == 1.0


def test_empty_upload_only_when_asked() -> None:
    with pytest.raises(MissionValidationError, match="empty"):
        Upload(*VEHICLE, MISSION, (), Recorder())
    sim = new_sim("store-px4")
    round_trip(sim, make_items(8))
    op = Upload(*VEHICLE, MISSION, (), sim.gcs_send, allow_empty=True)
    sim.run(op)
    assert result_of(op).ok
    assert on_vehicle(sim.vehicle) == []


# ---- 2. loss --------------------------------------------------------------------------------


@pytest.mark.parametrize("vehicle", sorted(VEHICLES))
def test_five_percent_loss_both_ways_100_seeds(vehicle: str) -> None:
    flavour = flavour_of(vehicle)
    for seed in range(100 if vehicle == "store-px4" else 25):
        sim = new_sim(vehicle, seed, loss=0.05)
        items = make_items(25, seed=seed)
        up, down = round_trip(sim, items)
        assert up.ok, f"seed {seed}: {up.message}"
        assert down is not None and down.ok, f"seed {seed}: {down}"
        assert compare_items(items, down.items, flavour=flavour) == [], f"seed {seed}"


@pytest.mark.parametrize("loss", [0.2, 0.3])
@pytest.mark.parametrize("vehicle", ["fake-px4", "store-px4"])
def test_heavy_loss_succeeds_or_times_out_cleanly(vehicle: str, loss: float) -> None:
    old = make_items(15, seed=99)
    outcomes = set()
    for seed in range(8):
        sim = new_sim(vehicle, seed)
        assert round_trip(sim, old)[0].ok  # the previous mission, over a clean link
        sim.up.faults = sim.down.faults = replace(sim.up.faults, loss=loss)
        new = make_items(60, seed=seed)
        up, down = round_trip(sim, new, max_s=300.0)
        outcomes.add(up.outcome)
        assert up.outcome in (Outcome.SUCCESS, Outcome.TIMEOUT), f"seed {seed}: {up.message}"
        assert up.elapsed_s < 300.0
        if down is not None:
            # The vehicle may give up first (PX4: 5 s without a request) and say so.
            assert down.outcome in (Outcome.SUCCESS, Outcome.TIMEOUT, Outcome.VEHICLE_CANCELLED), (
                f"seed {seed}: {down.message}"
            )
            if down.ok:
                assert compare_items(new, down.items) == [], f"seed {seed}"
        # Atomic vehicles keep either mission whole, never a mix; both sides end idle.
        sim.advance(6.0)
        assert not sim.vehicle.busy, f"seed {seed}"
        mission = on_vehicle(sim.vehicle)
        if up.ok:
            assert compare_items(new, mission) == [], f"seed {seed}"
        else:  # a timeout may still have completed on the vehicle (its last ACKs lost)
            assert not compare_items(old, mission) or not compare_items(new, mission)
    assert Outcome.SUCCESS in outcomes


def test_adaptive_timeout_makes_losses_cheap() -> None:
    """A lost message costs about one round trip, not MAVSDK's fixed 0.5 s."""
    times: dict[str, float] = {}
    for name, policy in (("adaptive", TimeoutPolicy()), ("fixed", FIXED)):
        total = 0.0
        for seed in range(5):
            sim = new_sim("store-px4", seed, loss=0.05)
            round_trip(sim, make_items(100, seed=seed))  # something to download
            down = Download(*VEHICLE, MISSION, sim.gcs_send, policy)
            total += sim.run(down)
            assert result_of(down).ok
        times[name] = total
    assert times["adaptive"] < 0.5 * times["fixed"], times


# ---- 3. the failure-mode table ----------------------------------------------------------------


def drive_timeouts(op: Upload | Download | Clear, *, limit: int = 50) -> list[float]:
    """Tick at 1.1x of each step's timeout until done; the tick times."""
    now, ticks = 0.0, []
    for _ in range(limit):
        if op.done:
            break
        now += 1.1 * op.timeout_s
        op.tick(now)
        ticks.append(now)
    return ticks


def test_no_reply_to_count_times_out_after_five_resends() -> None:
    op, rec = upload()
    drive_timeouts(op)
    result = result_of(op)
    assert result.outcome is Outcome.TIMEOUT and result.seq is None
    assert len(rec.of("MISSION_COUNT")) == 6  # the first and 5 retries
    assert result.retries == 5
    assert rec.last.get_type() == "MISSION_ACK" and rec.last.type == CANCELLED
    assert isinstance(result.error(), MissionTimeout)
    assert "send_count" in result.message and "\n" not in result.message


@pytest.mark.parametrize("vehicle", ["fake-px4", "store-px4", "store-ardupilot"])
def test_no_reply_to_the_first_count_only_succeeds(vehicle: str) -> None:
    sim = new_sim(vehicle)
    dropped: list[Any] = []

    def first_count(msg: Any) -> bool:
        if msg.get_type() == "MISSION_COUNT" and not dropped:
            dropped.append(msg)
            return True
        return False

    sim.up.drop_if = first_count
    items = make_items(10)
    up, down = round_trip(sim, items)
    assert dropped and up.ok and up.retries == 1
    assert down is not None and compare_items(items, down.items, flavour=flavour_of(vehicle)) == []


def test_no_request_for_item_1_times_out() -> None:
    op, rec = upload()
    op.handle(request(0), 0.1)
    assert op.step is UploadStep.SEND_ITEMS
    now = 0.1
    while not op.done:
        now += 1.1 * op.timeout_s
        op.tick(now)
    result = result_of(op)
    assert result.outcome is Outcome.TIMEOUT and result.seq == 0
    assert [m.seq for m in rec.of("MISSION_ITEM_INT")] == [0] * 6  # sent, then 5 re-sends
    assert rec.last.type == CANCELLED


def test_request_out_of_range_is_a_protocol_error() -> None:
    op, rec = upload(5)
    op.handle(request(0), 0.1)
    op.handle(request(5), 0.2)
    result = result_of(op)
    assert result.outcome is Outcome.PROTOCOL_ERROR
    assert result.code == mavlink2.MAV_MISSION_INVALID_SEQUENCE and result.seq == 5
    assert rec.last.get_type() == "MISSION_ACK"
    assert rec.last.type == mavlink2.MAV_MISSION_INVALID_SEQUENCE  # the vehicle goes idle too
    assert isinstance(result.error(), MissionProtocolError)
    assert "requested item 5 of a 5-item upload" in result.message


def test_skipped_request_is_answered_but_the_ack_is_then_a_protocol_error() -> None:
    op, rec = upload(4)
    for seq in (0, 1, 3):  # never asks for 2
        op.handle(request(seq), 0.1 * (seq + 1))
    assert [m.seq for m in rec.of("MISSION_ITEM_INT")] == [0, 1, 3]
    op.handle(ack(ACCEPTED), 0.5)
    result = result_of(op)
    assert result.outcome is Outcome.PROTOCOL_ERROR and result.seq == 2
    assert "before item 2 of 4 was requested" in result.message


def test_requests_in_any_order_complete_once_every_item_was_requested() -> None:
    op, rec = upload(4)
    for seq in (0, 1, 3, 2):
        op.handle(request(seq), 0.1 * (seq + 1))
    op.handle(ack(ACCEPTED), 0.5)
    assert result_of(op).ok
    assert [m.seq for m in rec.of("MISSION_ITEM_INT")] == [0, 1, 3, 2]


@pytest.mark.parametrize("seq", [0, 1])
@pytest.mark.parametrize(
    "code",
    [
        mavlink2.MAV_MISSION_ERROR,
        mavlink2.MAV_MISSION_UNSUPPORTED_FRAME,
        mavlink2.MAV_MISSION_INVALID_PARAM5_X,
    ],
)
def test_error_ack_at_an_item_is_rejected_with_code_and_seq(seq: int, code: int) -> None:
    op, rec = upload(5)
    for s in range(seq + 1):
        op.handle(request(s), 0.1 * (s + 1))
    op.handle(ack(code), 1.0)
    result = result_of(op)
    assert result.outcome is MISSION_RESULTS[code].outcome
    assert result.code == code and result.seq == seq
    error = result.error()
    assert isinstance(error, MissionRejected) and isinstance(error, OperationError)
    assert error.code == code and error.seq == seq
    assert error.code_name == mavlink2.enums["MAV_MISSION_RESULT"][code].name
    assert f"at item {seq}" in str(error) and error.code_name in str(error)
    assert not rec.of("MISSION_ACK")  # the vehicle ended it; nothing to answer
    with pytest.raises(MissionRejected):
        result.raise_for_outcome()


def test_error_ack_to_count_has_no_seq() -> None:
    op, _ = upload(5)
    op.handle(ack(mavlink2.MAV_MISSION_NO_SPACE), 0.1)
    result = result_of(op)
    assert result.outcome is Outcome.NO_SPACE and result.seq is None
    assert "split the mission" in result.message


def test_vehicle_capacity_gives_no_space() -> None:
    sim = new_sim("fake-px4")
    sim.vehicle.capacity = 10
    op = Upload(*VEHICLE, MISSION, make_items(11), sim.gcs_send)
    sim.run(op)
    assert result_of(op).outcome is Outcome.NO_SPACE
    assert result_of(op).code == mavlink2.MAV_MISSION_NO_SPACE


def test_no_final_ack_times_out_after_resending_the_last_item() -> None:
    op, rec = upload(3)
    for seq in range(3):
        op.handle(request(seq), 0.1 * (seq + 1))
    assert op.step is UploadStep.WAIT_ACK
    now = 0.3
    while not op.done:
        now += 1.1 * op.timeout_s
        op.tick(now)
    result = result_of(op)
    assert result.outcome is Outcome.TIMEOUT and result.seq == 2
    assert [m.seq for m in rec.of("MISSION_ITEM_INT")] == [0, 1, 2, 2, 2, 2, 2, 2]


def test_error_final_ack_is_rejected() -> None:
    op, _ = upload(3)
    for seq in range(3):
        op.handle(request(seq), 0.1 * (seq + 1))
    op.handle(ack(mavlink2.MAV_MISSION_INVALID_PARAM7), 0.5)
    result = result_of(op)
    assert result.outcome is Outcome.INVALID_PARAM7 and result.seq == 2


def test_final_ack_before_all_items_is_a_protocol_error() -> None:
    op, _ = upload(3)
    op.handle(request(0), 0.1)
    op.handle(request(1), 0.2)
    op.handle(ack(ACCEPTED), 0.3)
    result = result_of(op)
    assert result.outcome is Outcome.PROTOCOL_ERROR and result.seq == 2
    assert not result.ok and op.progress < 1.0


@pytest.mark.parametrize("vehicle", ["fake-px4", "store-px4", "store-ardupilot"])
def test_lost_final_ack_recovered_by_resending_the_last_item(vehicle: str) -> None:
    sim = new_sim(vehicle)
    lost: list[Any] = []

    def first_ack(msg: Any) -> bool:
        if msg.get_type() == "MISSION_ACK" and not lost:
            lost.append(msg)
            return True
        return False

    sim.down.drop_if = first_ack
    items = make_items(10)
    up, down = round_trip(sim, items)
    assert lost and up.ok and up.retries == 1, up.message
    assert down is not None and compare_items(items, down.items, flavour=flavour_of(vehicle)) == []


def test_legacy_mission_request_is_answered_with_mission_item_int() -> None:
    op, rec = upload(2)
    op.handle(request(0, legacy=True), 0.1)
    op.handle(request(1, legacy=True), 0.2)
    assert [m.get_type() for m in rec.sent[1:]] == ["MISSION_ITEM_INT"] * 2
    op.handle(ack(ACCEPTED), 0.3)
    assert result_of(op).ok and op.progress == 1.0


# ---- 4. retry timing --------------------------------------------------------------------------


def start_op(
    kind: str, policy: TimeoutPolicy = FIXED
) -> tuple[Upload | Download | Clear, Recorder, str]:
    rec = Recorder()
    op: Upload | Download | Clear
    if kind == "upload":
        op, first = Upload(*VEHICLE, MISSION, make_items(3), rec, policy), "MISSION_COUNT"
    elif kind == "download":
        op, first = Download(*VEHICLE, MISSION, rec, policy), "MISSION_REQUEST_LIST"
    else:
        op, first = Clear(*VEHICLE, MISSION, rec, policy), "MISSION_CLEAR_ALL"
    op.start(0.0)
    return op, rec, first


@pytest.mark.parametrize("kind", ["upload", "download", "clear"])
def test_first_message_resent_after_1_1x_not_at_0_9x(kind: str) -> None:
    op, rec, first = start_op(kind)
    assert op.deadline_s == pytest.approx(T) and op.timeout_s == T
    op.tick(0.9 * T)
    assert len(rec.of(first)) == 1 and op.retries == 0
    op.tick(1.1 * T)
    assert len(rec.of(first)) == 2 and op.retries == 1
    op.tick(1.2 * T)  # the re-armed timer is a full timeout again
    assert len(rec.of(first)) == 2


@pytest.mark.parametrize("kind", ["upload", "download", "clear"])
def test_five_timeouts_in_a_row_fail(kind: str) -> None:
    op, rec, first = start_op(kind)
    ticks = drive_timeouts(op)
    assert len(ticks) == 6 and result_of(op).outcome is Outcome.TIMEOUT
    assert len(rec.of(first)) == 6
    assert result_of(op).elapsed_s == pytest.approx(ticks[-1])


def test_four_timeouts_then_progress_resets_the_step_budget() -> None:
    op, _ = upload(2)
    now = 0.0
    for _ in range(4):
        now += 1.1 * T
        op.tick(now)
    op.handle(request(0), now + 0.1)  # progress
    now += 0.1
    for _ in range(4):
        now += 1.1 * T
        op.tick(now)
    assert not op.done and op.retries == 8
    op.handle(request(1), now + 0.1)
    op.handle(ack(ACCEPTED), now + 0.2)
    assert result_of(op).ok and result_of(op).retries == 8


class Relay:
    """A vehicle answering instantly, the GCS seeing each answer `factor` x the timeout late."""

    def __init__(
        self, op: Upload | Download | Clear, vehicle: FakeVehicle, outbox: list[Any]
    ) -> None:
        self.op, self.vehicle, self.outbox = op, vehicle, outbox

    def run(self, rec: Recorder, factor: float) -> float:
        now, delivered = 0.0, 0
        self.op.start(now)
        while not self.op.done:
            assert delivered < len(rec.sent), "nothing in flight: the exchange stalled"
            now += factor * self.op.timeout_s
            self.op.tick(now)
            for msg in rec.sent[delivered:]:
                self.vehicle.handle(wire(msg, GCS), now)
            delivered = len(rec.sent)
            for msg in self.outbox:
                self.op.handle(wire(msg), now)
            self.outbox.clear()
        return now


@pytest.mark.parametrize("policy", [FIXED, TimeoutPolicy()], ids=["fixed", "adaptive"])
@pytest.mark.parametrize("kind", ["upload", "download", "clear"])
def test_steps_at_0_8x_the_timeout_never_time_out(kind: str, policy: TimeoutPolicy) -> None:
    outbox: list[Any] = []
    vehicle = FakeVehicle(outbox.append)
    vehicle.missions[MISSION] = list(make_items(20))
    rec = Recorder()
    op: Upload | Download | Clear
    if kind == "upload":
        op = Upload(*VEHICLE, MISSION, make_items(20), rec, policy)
    elif kind == "download":
        op = Download(*VEHICLE, MISSION, rec, policy)
    else:
        op = Clear(*VEHICLE, MISSION, rec, policy)
    Relay(op, vehicle, outbox).run(rec, 0.8)
    result = result_of(op)
    assert result.ok and result.retries == 0, result.message
    if kind == "download":
        assert compare_items(make_items(20), result.items) == []


def test_timeouts_stay_within_the_spec_bound() -> None:
    policy = TimeoutPolicy()
    rtt = RttEstimator()
    assert policy.step_timeout_s(rtt, 0, vehicle_paced=False) == policy.initial_timeout_s
    for _ in range(50):
        rtt.add(5.0)  # a very slow link
    for retries in range(10):
        assert policy.step_timeout_s(rtt, retries, vehicle_paced=True) == 1.5
    fast = RttEstimator()
    for _ in range(50):
        fast.add(0.002)
    assert policy.step_timeout_s(fast, 0, vehicle_paced=False) == policy.min_timeout_s
    # Backoff doubles per retry of a step, up to the bound.
    assert [policy.step_timeout_s(fast, r, vehicle_paced=True) for r in range(4)] == (
        pytest.approx([0.272, 0.544, 1.088, 1.5], abs=1e-3)
    )


@settings(max_examples=100, deadline=None)
@given(st.lists(st.floats(0.0, 10.0), max_size=20), st.integers(0, 40), st.booleans())
def test_step_timeout_is_always_within_bounds(
    samples: list[float], retries: int, paced: bool
) -> None:
    policy = TimeoutPolicy()
    rtt = RttEstimator()
    for s in samples:
        rtt.add(s)
    timeout = policy.step_timeout_s(rtt, retries, vehicle_paced=paced)
    assert policy.min_timeout_s <= timeout <= policy.max_timeout_s


def test_karn_no_rtt_sample_from_a_resent_message() -> None:
    op, _ = upload(3, policy=TimeoutPolicy())
    op.handle(request(0), 0.1)
    assert op.rtt.samples == 1 and op.rtt.srtt_s == pytest.approx(0.1)
    op.tick(op.deadline_s or 0.0)  # item 0 re-sent
    op.handle(request(1), 2.0)
    assert op.rtt.samples == 1  # ambiguous: which copy was answered?
    op.handle(request(2), 2.05)
    assert op.rtt.samples == 2


def test_upload_rtt_ignores_answers_later_than_a_vehicle_rerequest() -> None:
    op, _ = upload(3, policy=TimeoutPolicy())
    op.handle(request(0), 0.1)
    op.handle(request(1), 0.1 + 0.3)  # 0.3 s > 0.25 s: maybe the vehicle's re-request
    assert op.rtt.samples == 1 and op.rtt.srtt_s == pytest.approx(0.1)
    op.handle(request(2), 0.4 + 0.02)
    assert op.rtt.samples == 2


@pytest.mark.parametrize(
    "kwargs",
    [
        {"min_timeout_s": 0.0},
        {"min_timeout_s": 2.0},
        {"initial_timeout_s": 3.0},
        {"max_retries": -1},
        {"backoff": 0.5},
        {"margin_s": -0.1},
    ],
)
def test_bad_policy_is_an_input_error(kwargs: dict[str, float]) -> None:
    with pytest.raises(InputError):
        TimeoutPolicy(**kwargs)  # type: ignore[arg-type]


# ---- 5. duplicates and reordering -------------------------------------------------------------


def test_repeated_request_resends_the_item_and_counts_a_retry() -> None:
    op, rec = upload(3)
    op.handle(request(0), 0.1)
    op.handle(request(0), 0.35)
    assert [m.seq for m in rec.of("MISSION_ITEM_INT")] == [0, 0] and op.retries == 1
    op.handle(request(1), 0.4)
    op.handle(request(0), 0.45)  # stale: answered, counted, but not against item 1's budget
    assert [m.seq for m in rec.of("MISSION_ITEM_INT")] == [0, 0, 1, 0] and op.retries == 2
    for _ in range(5):
        op.handle(request(1), 0.5)
    assert not op.done
    op.handle(request(1), 0.5)  # the sixth repeat exceeds the 5 retries
    assert result_of(op).outcome is Outcome.TIMEOUT and result_of(op).seq == 1


@pytest.mark.parametrize("vehicle", sorted(VEHICLES))
def test_duplicating_reordering_link(vehicle: str) -> None:
    for seed in range(8):
        sim = new_sim(vehicle, seed, duplicate=0.2, jitter_s=0.03, loss=0.02)
        items = make_items(60, seed=seed)
        up, down = round_trip(sim, items)
        assert up.ok, f"seed {seed}: {up.message}"
        assert down is not None and down.ok, f"seed {seed}: {down}"
        assert compare_items(items, down.items, flavour=flavour_of(vehicle)) == []


def test_download_drops_wrong_items_and_rerequests() -> None:
    rec = Recorder()
    op = Download(*VEHICLE, MISSION, rec, FIXED)
    op.start(0.0)
    items = make_items(3)
    op.handle(count(3), 0.1)
    op.handle(item_msg(items[0]), 0.2)
    assert [m.seq for m in rec.of("MISSION_REQUEST_INT")] == [0, 1]
    op.handle(item_msg(items[0]), 0.25)  # an echo: our request for 1 is already out
    assert [m.seq for m in rec.of("MISSION_REQUEST_INT")] == [0, 1] and op.retries == 0
    op.handle(item_msg(items[2]), 0.3)  # out of order: dropped, 1 asked again
    assert [m.seq for m in rec.of("MISSION_REQUEST_INT")] == [0, 1, 1] and op.retries == 1
    op.handle(count(3), 0.32)  # a duplicate count changes nothing
    op.handle(item_msg(items[1]), 0.35)
    op.handle(item_msg(items[0]), 0.37)  # older than an echo: 2 asked again (devguide)
    assert [m.seq for m in rec.of("MISSION_REQUEST_INT")] == [0, 1, 1, 2, 2]
    op.handle(item_msg(items[2]), 0.4)
    result = result_of(op)
    assert result.ok and compare_items(items, result.items) == []
    assert rec.last.get_type() == "MISSION_ACK" and rec.last.type == ACCEPTED
    assert op.step is DownloadStep.DONE


def test_download_of_an_empty_mission() -> None:
    rec = Recorder()
    op = Download(*VEHICLE, FENCE, rec, FIXED)
    op.start(0.0)
    op.handle(count(0, FENCE), 0.1)
    assert result_of(op).ok and result_of(op).items == ()
    assert rec.last.get_type() == "MISSION_ACK" and rec.last.mission_type == FENCE


def test_download_converts_legacy_mission_item() -> None:
    rec = Recorder()
    op = Download(*VEHICLE, MISSION, rec, FIXED)
    op.start(0.0)
    op.handle(count(3), 0.1)
    legacy = [
        mavlink2.MAVLink_mission_item_message(
            *GCS, 0, 3, 16, 1, 1, 0, 2, 0, NAN, 27.5123456, -80.3654321, 10.0, 0
        ),
        mavlink2.MAVLink_mission_item_message(*GCS, 1, 2, 178, 0, 1, 1, 2.5, -1, 0, 7, 3, 0, 0),
        mavlink2.MAVLink_mission_item_message(*GCS, 2, 1, 16, 0, 1, 0, 0, 0, 0, 1.25, -2.5, 0, 0),
    ]
    received = [wire(m) for m in legacy]
    for k, msg in enumerate(received):
        op.handle(msg, 0.2 + k * 0.1)
    got = result_of(op).items
    assert got[0].x == round(received[0].x * 1e7) and got[0].y == round(received[0].y * 1e7)
    assert abs(got[0].x - 275_123_456) < 100  # float32 on the wire: about 1e-6 deg
    assert (got[1].x, got[1].y) == (7, 3)  # MAV_FRAME_MISSION: data as-is
    assert (got[2].x, got[2].y) == (12_500, -25_000)  # local frame: metres * 1e4
    assert math.isnan(got[0].param4)


def test_download_legacy_item_with_nan_position_is_a_protocol_error() -> None:
    rec = Recorder()
    op = Download(*VEHICLE, MISSION, rec, FIXED)
    op.start(0.0)
    op.handle(count(1), 0.1)
    op.handle(
        wire(
            mavlink2.MAVLink_mission_item_message(*GCS, 0, 0, 16, 1, 1, 0, 0, 0, 0, NAN, 0.0, 0, 0)
        ),
        0.2,
    )
    assert result_of(op).outcome is Outcome.PROTOCOL_ERROR
    assert rec.last.type == CANCELLED


def test_download_count_change_is_a_protocol_error() -> None:
    rec = Recorder()
    op = Download(*VEHICLE, MISSION, rec, FIXED)
    op.start(0.0)
    op.handle(count(3), 0.1)
    op.handle(count(4), 0.2)
    assert result_of(op).outcome is Outcome.PROTOCOL_ERROR
    assert "changed from 3 to 4" in result_of(op).message


def test_download_ignores_a_stray_accepted_ack_but_not_an_error() -> None:
    rec = Recorder()
    op = Download(*VEHICLE, MISSION, rec, FIXED)
    op.start(0.0)
    op.handle(ack(ACCEPTED), 0.05)  # e.g. the vehicle's repeated final ACK of an upload
    assert not op.done
    op.handle(count(2), 0.1)
    op.handle(ack(mavlink2.MAV_MISSION_DENIED), 0.2)
    result = result_of(op)
    assert result.outcome is Outcome.DENIED and result.seq == 0


def test_download_item_timeouts() -> None:
    rec = Recorder()
    op = Download(*VEHICLE, MISSION, rec, FIXED)
    op.start(0.0)
    op.handle(count(2), 0.1)
    now = 0.1
    while not op.done:
        now += 1.1 * T
        op.tick(now)
    assert result_of(op).outcome is Outcome.TIMEOUT and result_of(op).seq == 0
    assert [m.seq for m in rec.of("MISSION_REQUEST_INT")] == [0] * 6
    assert rec.last.type == CANCELLED


# ---- 6. every MAV_MISSION_RESULT has its own outcome and message -------------------------------


def test_result_table_covers_the_whole_enum() -> None:
    codes = {
        c
        for c, e in mavlink2.enums["MAV_MISSION_RESULT"].items()
        if not e.name.endswith("ENUM_END")
    }
    assert set(MISSION_RESULTS) == codes
    for code, info in MISSION_RESULTS.items():
        assert info.name == mavlink2.enums["MAV_MISSION_RESULT"][code].name
    assert len({info.outcome for info in MISSION_RESULTS.values()}) == len(codes)
    assert len({info.meaning for info in MISSION_RESULTS.values()}) == len(codes)
    assert len({info.fix for info in MISSION_RESULTS.values()}) == len(codes)
    assert result_info(42).outcome is Outcome.UNKNOWN_RESULT


@pytest.mark.parametrize("kind", ["upload", "download", "clear"])
def test_every_error_code_gives_a_distinct_outcome_and_message(kind: str) -> None:
    outcomes, messages = set(), set()
    for code in sorted(set(MISSION_RESULTS) - {ACCEPTED}):
        op, _, _ = start_op(kind)
        if kind == "upload":
            op.handle(request(0), 0.1)
        op.handle(ack(code), 0.2)
        result = result_of(op)
        name = MISSION_RESULTS[code].name
        assert result.code == code and result.code_name == name
        assert name in result.message and "\n" not in result.message
        error = result.error()
        assert isinstance(error, MissionRejected) and error.code == code
        assert error.fix == MISSION_RESULTS[code].fix
        outcomes.add(result.outcome)
        messages.add(result.message)
    assert len(outcomes) == len(messages) == 15
    assert Outcome.SUCCESS not in outcomes


# ---- 7. validation before sending ---------------------------------------------------------------


def mutate(seq: int, **changes: Any) -> Callable[[list[MissionItem]], list[MissionItem]]:
    def apply(items: list[MissionItem]) -> list[MissionItem]:
        items[seq] = replace(items[seq], **changes)
        return items

    return apply


BAD_MISSIONS: dict[str, tuple[Callable[[list[MissionItem]], list[MissionItem]], str]] = {
    "empty": (lambda items: [], "is empty"),
    "seq gap": (
        lambda items: items[:2] + [replace(it, seq=it.seq + 1) for it in items[2:]],
        "index 2 has seq=3",
    ),
    "seq order": (lambda items: [items[0], items[2], items[1], *items[3:]], "index 1 has seq=2"),
    "two currents": (mutate(4, current=1), "2 items with current=1"),
    "no current": (mutate(0, current=0), "0 items with current=1"),
    "current 2": (mutate(2, current=2), "current=2 must be in [0, 1]"),
    "mixed type": (mutate(3, mission_type=FENCE), "mission_type=1 differs"),
    "lat": (mutate(2, x=950_000_000), "latitude x=950000000 (95.0000000 deg)"),
    "lat/lon swapped": (mutate(2, x=-1_606_000_000, y=275_000_000), "swapped?"),
    "lon 0-360": (mutate(2, y=2_000_000_000), "not 0-360"),
    "x float": (mutate(2, x=27.5), "x=27.5 must be an integer"),
    "nan altitude": (mutate(2, z=NAN), "z=nan must be a finite float32"),
    "inf param": (mutate(2, param2=math.inf), "param2=inf must be a finite float32"),
    "huge param": (mutate(2, param1=1e39), "param1=1e+39"),
    "frame": (mutate(2, frame=300), "frame=300 must be in [0, 255]"),
    "command": (mutate(2, command=70_000), "command=70000"),
    "autocontinue": (mutate(2, autocontinue=3), "autocontinue=3"),
}


@pytest.mark.parametrize("case", sorted(BAD_MISSIONS))
def test_invalid_missions_are_refused_before_sending(case: str) -> None:
    change, expected = BAD_MISSIONS[case]
    rec = Recorder()
    with pytest.raises(MissionValidationError) as caught:
        Upload(*VEHICLE, MISSION, change(list(make_items(8))), rec, FIXED)
    assert expected in str(caught.value)
    assert "\n" not in str(caught.value)
    assert isinstance(caught.value, InputError) and isinstance(caught.value, ValueError)
    assert isinstance(caught.value, GcsError)
    assert rec.sent == []


def test_capacity_and_count_limits() -> None:
    with pytest.raises(MissionValidationError, match="capacity of 10"):
        Upload(*VEHICLE, MISSION, make_items(11), Recorder(), capacity_items=10)
    Upload(*VEHICLE, MISSION, make_items(10), Recorder(), capacity_items=10)
    with pytest.raises(MissionValidationError, match="mission_type=7"):
        Upload(*VEHICLE, 7, make_items(3), Recorder())
    with pytest.raises(InputError, match="target_system=256"):
        Upload(256, 1, MISSION, make_items(3), Recorder())


def test_fence_items_need_no_current_and_nan_is_fine_in_params() -> None:
    fence = make_items(5, FENCE)
    assert all(it.current == 0 for it in fence) and math.isnan(fence[1].param4)
    Upload(*VEHICLE, FENCE, fence, Recorder())
    speed = replace(make_items(8)[3], z=NAN)  # z is free data in MAV_FRAME_MISSION
    Upload(*VEHICLE, MISSION, [*make_items(8)[:3], speed, *make_items(8)[4:]], Recorder())


# ---- 8. atomicity and interrupted uploads, from the GCS's side --------------------------------


def test_interrupted_ardupilot_upload_is_detected_by_read_back() -> None:
    sim = new_sim("store-ardupilot")
    old = make_items(40, seed=1)
    assert round_trip(sim, old)[0].ok
    new = make_items(40, seed=2)
    sent_items: list[int] = []

    def cut_after_20(msg: Any) -> bool:
        if msg.get_type() == "MISSION_ITEM_INT":
            sent_items.append(msg.seq)
        return len(sent_items) > 20

    sim.up.drop_if = cut_after_20
    up = Upload(*VEHICLE, MISSION, new, sim.gcs_send)
    sim.run(up)
    assert result_of(up).outcome is Outcome.TIMEOUT and result_of(up).seq == 20
    sim.up.drop_if = None
    sim.advance(9.0)  # the vehicle gives up by itself (ArduPilot: 8 s)
    down = Download(*VEHICLE, MISSION, sim.gcs_send)
    sim.run(down)
    mission = result_of(down).items
    assert compare_items(new, mission, flavour="ardupilot")  # not the new mission...
    assert compare_items(old, mission, flavour="ardupilot")  # ...and not the old one: mixed


def test_interrupted_px4_upload_keeps_the_old_mission() -> None:
    sim = new_sim("store-px4")
    old = make_items(40, seed=1)
    assert round_trip(sim, old)[0].ok
    sim.up.drop_if = lambda msg: msg.get_type() == "MISSION_ITEM_INT" and msg.seq >= 20
    up = Upload(*VEHICLE, MISSION, make_items(40, seed=2), sim.gcs_send)
    sim.run(up)
    assert result_of(up).outcome is Outcome.TIMEOUT
    sim.up.drop_if = None
    sim.advance(6.0)
    down = Download(*VEHICLE, MISSION, sim.gcs_send)
    sim.run(down)
    assert compare_items(old, result_of(down).items) == []


# ---- 9. contention and addressing ---------------------------------------------------------------


def test_messages_for_others_are_ignored() -> None:
    op, rec = upload(3, source_system=GCS[0], source_component=GCS[1])
    foreign = [
        request(0, src=(2, 1)),  # another vehicle
        request(0, src=(1, 2)),  # another component of ours
        request(0, FENCE),  # another mission type
        request(0, target=(254, 190)),  # addressed to another GCS
        ack(mavlink2.MAV_MISSION_DENIED, target=(254, 190)),
        wire(mavlink2.MAVLink_heartbeat_message(2, 3, 0, 0, 0, 3)),
    ]
    for msg in foreign:
        assert op.handle(msg, 0.1) is False
    assert len(rec.sent) == 1 and op.step is UploadStep.SEND_COUNT and not op.done
    assert op.handle(request(0), 0.2) is True


def test_second_gcs_is_denied_while_the_first_completes() -> None:
    out: list[Any] = []
    vehicle = MissionStore(
        MissionStoreConfig.for_flavour("px4"),
        sysid=1,
        compid=1,
        send=out.append,
        home=lambda: (*HOME_E7, 0.0),
    )
    gcs_b = (254, 190)
    queues: dict[tuple[int, int], list[Any]] = {GCS: [], gcs_b: []}
    ops = {
        GCS: Upload(
            *VEHICLE,
            MISSION,
            make_items(10, seed=1),
            queues[GCS].append,
            source_system=GCS[0],
            source_component=GCS[1],
        ),
        gcs_b: Upload(
            *VEHICLE,
            MISSION,
            make_items(10, seed=2),
            queues[gcs_b].append,
            source_system=gcs_b[0],
            source_component=gcs_b[1],
        ),
    }
    now = 0.0
    ops[GCS].start(now)
    for step in range(200):
        now += 0.01
        if step == 3:
            ops[gcs_b].start(now)
        for src, queue in queues.items():
            for msg in queue:
                vehicle.handle(wire(msg, src), now)
            queue.clear()
        for msg in out:  # the vehicle's replies reach every GCS on the link
            for op in ops.values():
                op.handle(wire(msg), now)
        out.clear()
        vehicle.tick(now)
        for op in ops.values():
            op.tick(now)
        if all(op.done for op in ops.values()):
            break
    assert result_of(ops[GCS]).ok
    assert result_of(ops[gcs_b]).outcome is Outcome.DENIED
    assert compare_items(make_items(10, seed=1), on_vehicle(vehicle)) == []


# ---- 10. cancel ---------------------------------------------------------------------------------


def test_cancel_sends_operation_cancelled_and_finishes_once() -> None:
    done: list[TransferResult] = []
    op, rec = upload(5, on_done=done.append)
    op.handle(request(0), 0.1)
    op.cancel(0.2)
    result = result_of(op)
    assert result.outcome is Outcome.CANCELLED and result.elapsed_s == pytest.approx(0.2)
    assert rec.last.get_type() == "MISSION_ACK" and rec.last.type == CANCELLED
    assert op.deadline_s is None and op.step is UploadStep.DONE
    n_sent = len(rec.sent)
    # Nothing moves a finished operation, and the result is delivered once.
    assert op.handle(request(1), 0.3) is False
    op.tick(100.0)
    op.cancel(100.0)
    assert len(rec.sent) == n_sent and done == [result] and op.result is result


@pytest.mark.parametrize("kind", ["download", "clear"])
def test_cancel_download_and_clear(kind: str) -> None:
    op, rec, _ = start_op(kind)
    op.cancel(0.1)
    assert result_of(op).outcome is Outcome.CANCELLED
    # A download tells the vehicle; a clear is a single message with nothing to cancel.
    assert len(rec.of("MISSION_ACK")) == (1 if kind == "download" else 0)


@pytest.mark.parametrize("vehicle", ["fake-px4", "store-px4"])
def test_cancel_of_a_10000_item_upload_midway_leaves_both_idle(vehicle: str) -> None:
    sim = new_sim(vehicle)
    old = make_items(10, seed=5)
    assert round_trip(sim, old)[0].ok
    op = Upload(*VEHICLE, MISSION, make_items(10_000), sim.gcs_send)
    sim.run_until(op, lambda: op.progress >= 0.5, max_s=600.0)
    assert not op.done and sim.vehicle.busy
    cancel_at_s = sim.now_s
    op.cancel(sim.now_s)  # returns at once with the result
    assert result_of(op).outcome is Outcome.CANCELLED and op.deadline_s is None
    while sim.vehicle.busy:  # the vehicle goes idle on our OPERATION_CANCELLED
        sim.advance(0.01)
        assert sim.now_s - cancel_at_s < 30.0  # docs/reliability.md item 10
    assert sim.now_s - cancel_at_s < 0.05  # one link latency, not a vehicle timeout
    assert compare_items(old, on_vehicle(sim.vehicle)) == []  # mission unchanged


# ---- 11. read-back comparison -------------------------------------------------------------------


def test_compare_reports_each_difference_on_one_line() -> None:
    items = make_items(5)
    changed = list(items)
    changed[1] = replace(changed[1], x=changed[1].x + 2, command=17)
    changed[2] = replace(changed[2], z=changed[2].z + 0.5)
    problems = compare_items(items, changed[:4])
    assert problems[0] == "count: uploaded 5 items, the vehicle has 4"
    assert any(p.startswith("item 1: command uploaded 16, vehicle has 17") for p in problems)
    assert any(p.startswith("item 1: x uploaded") for p in problems)
    assert any(p.startswith("item 2: z uploaded") for p in problems)
    assert all("\n" not in p for p in problems) and len(problems) == 4


def test_compare_ardupilot_quirks() -> None:
    items = make_items(6)
    reported = [stored_item(replace(it, frame=3) if it.frame == 6 else it) for it in items]
    reported[0] = MissionItem(0, 0, 16, 0, 1, 0, 0, 0, 0, *HOME_E7, 3.0)  # home
    assert compare_items(items, reported, flavour="ardupilot") == []
    assert any(p.startswith("item 0:") for p in compare_items(items, reported))
    # Frame 6 -> 3 is one frame; 6 -> 0 (absolute altitude) is not.
    wrong = [*reported[:2], replace(reported[2], frame=0), *reported[3:]]
    assert compare_items(items, wrong, flavour="ardupilot") == [
        "item 2: frame uploaded 3, vehicle has 0"
    ]
    with pytest.raises(InputError):
        compare_items(items, items, flavour="inav")


finite32 = st.floats(min_value=-1e30, max_value=1e30, allow_nan=False, width=64)
param = st.one_of(finite32, st.just(NAN))
global_items = st.builds(
    MissionItem,
    seq=st.just(0),
    frame=st.sampled_from([0, 3, 5, 6, 10, 11]),
    command=st.integers(0, 65535),
    current=st.integers(0, 1),
    autocontinue=st.integers(0, 1),
    param1=param,
    param2=param,
    param3=param,
    param4=param,
    x=st.integers(-900_000_000, 900_000_000),
    y=st.integers(-1_800_000_000, 1_800_000_000),
    z=finite32,
    mission_type=st.sampled_from([0, 1, 2]),
)


@settings(max_examples=100, deadline=None)
@given(global_items)
def test_wire_round_trip_verifies(item: MissionItem) -> None:
    back = item_from_message(wire(item_to_message(item, *VEHICLE), GCS))
    assert compare_items([item], [back]) == []
    assert (back.seq, back.frame, back.command, back.x, back.y) == (
        item.seq,
        item.frame,
        item.command,
        item.x,
        item.y,
    )


@settings(max_examples=100, deadline=None)
@given(
    global_items,
    st.sampled_from(["seq", "frame", "command", "autocontinue", "mission_type"]),
    st.integers(1, 3),
)
def test_any_integer_change_is_a_mismatch(item: MissionItem, name: str, delta: int) -> None:
    value = getattr(item, name) + delta
    if name == "frame":
        value = {0: 1, 3: 4, 5: 1, 6: 1, 10: 1, 11: 1}[item.frame]  # a different frame
    changed = replace(item, **{name: value})
    assert [p.split(" uploaded")[0] for p in compare_items([item], [changed])] == [
        f"item 0: {name}"
    ]


@settings(max_examples=100, deadline=None)
@given(global_items, st.sampled_from(["x", "y"]), st.integers(-1, 1), st.integers(2, 50))
def test_lat_lon_tolerance_is_one_e7(item: MissionItem, name: str, small: int, big: int) -> None:
    close = replace(item, **{name: getattr(item, name) + small})
    assert compare_items([item], [close]) == []
    far = replace(item, **{name: getattr(item, name) + big})
    assert compare_items([item], [far]) == [
        f"item 0: {name} uploaded {getattr(item, name)}, vehicle has {getattr(far, name)} "
        "(tolerance 1)"
    ]


@settings(max_examples=100, deadline=None)
@given(
    global_items,
    st.sampled_from(["param1", "param2", "param3", "param4", "z"]),
    st.floats(1e-3, 1e3),
)
def test_float_changes_beyond_float32_are_mismatches(
    item: MissionItem, name: str, scale: float
) -> None:
    value = getattr(item, name)
    changes: dict[str, Any] = {name: 0.0}
    if math.isnan(value):
        assert compare_items([item], [replace(item, **changes)]) != []
        return
    changes[name] = value + max(abs(value), 1.0) * scale * 1e-3
    problems = compare_items([item], [replace(item, **changes)])  # far beyond a float32 ulp
    assert [p.split(" uploaded")[0] for p in problems] == [f"item 0: {name}"]


def test_progress_rises_to_one() -> None:
    op, _ = upload(4)
    seen = [op.progress]
    for seq in range(4):
        op.handle(request(seq), 0.1 * (seq + 1))
        seen.append(op.progress)
    op.handle(ack(ACCEPTED), 0.5)
    seen.append(op.progress)
    assert seen == sorted(seen) and seen[0] == 0.0 and seen[-1] == 1.0 and seen[-2] == 0.8


def test_operations_are_single_use_and_handle_before_start_is_ignored() -> None:
    rec = Recorder()
    op = Clear(*VEHICLE, ALL, rec)
    assert op.handle(ack(ACCEPTED, ALL), 0.0) is False and op.step is ClearStep.IDLE
    op.start(0.0)
    with pytest.raises(RuntimeError, match="single-use"):
        op.start(1.0)
    assert op.handle(ack(ACCEPTED, MISSION), 0.1) is True  # ALL accepts any type's ACK
    assert result_of(op).ok


# ---- early replies: the `Expected` contract ---------------------------------------------------


class Checked:
    """An operation whose every `expected` is checked: a message that matches it (by the link's
    own test, `frame_matcher`, on the bytes as received) must be taken, and the first thing its
    handling sends must be that very reply object (a link sent it already)."""

    def __init__(self, op: Upload | Download, sent: list[Any]) -> None:
        self.op, self.sent, self.hits = op, sent, 0

    @property
    def done(self) -> bool:
        return self.op.done

    @property
    def deadline_s(self) -> float | None:
        return self.op.deadline_s

    def start(self, now_s: float) -> None:
        self.op.start(now_s)

    def tick(self, now_s: float) -> None:
        self.op.tick(now_s)

    def handle(self, msg: Any, now_s: float) -> bool:
        expected = self.op.expected
        hit = (
            expected is not None
            and (msg.get_srcSystem(), msg.get_srcComponent()) == VEHICLE
            and frame_matcher(expected)(bytes(msg.get_msgbuf()))
        )
        before = len(self.sent)
        taken = self.op.handle(msg, now_s)
        if hit:
            assert expected is not None
            self.hits += 1
            assert taken and self.sent[before : before + 1] == [expected.reply], msg
            assert self.sent[before] is expected.reply
        return taken


@pytest.mark.parametrize("vehicle", sorted(VEHICLES))
def test_an_expected_reply_is_exactly_what_the_operation_sends(vehicle: str) -> None:
    hits = 0
    for seed in range(6):
        sim = new_sim(vehicle, seed, loss=0.1, duplicate=0.2, jitter_s=0.03)
        sent: list[Any] = []

        def send(msg: Any, sim: Sim = sim, sent: list[Any] = sent) -> None:
            sent.append(msg)
            sim.gcs_send(msg)

        items = make_items(80, seed=seed)
        ops = [
            Upload(*VEHICLE, MISSION, items, send, source_system=GCS[0], source_component=GCS[1]),
            Download(*VEHICLE, MISSION, send, source_system=GCS[0], source_component=GCS[1]),
        ]
        for op in ops:
            checked = Checked(op, sent)
            sim.run(checked, max_s=600.0)
            hits += checked.hits
            assert result_of(op).outcome in (Outcome.SUCCESS, Outcome.TIMEOUT), result_of(op)
    assert hits > 6 * 100  # most requests and items were expected ones


def test_no_reply_is_expected_without_our_own_ids_or_after_the_last_request() -> None:
    op, rec = upload(3)  # no source ids: any target would be ours, so nothing is certain
    assert op.expected is None
    rec = Recorder()
    op = Upload(
        *VEHICLE, MISSION, make_items(2), rec, FIXED, source_system=GCS[0], source_component=GCS[1]
    )
    assert op.expected is None  # not started
    op.start(0.0)
    first = op.expected
    assert first is not None and dict(first.fields)["seq"] == 0
    assert first.reply.seq == 0 and first.reply.get_type() == "MISSION_ITEM_INT"
    op.handle(request(0), 0.1)
    assert rec.last is first.reply
    second = op.expected
    assert second is not None and second.reply.seq == 1
    op.handle(request(1), 0.2)
    assert op.expected is None  # only the final ACK is left, and it is not answered
    down = Download(*VEHICLE, MISSION, rec, FIXED, source_system=GCS[0], source_component=GCS[1])
    down.start(0.3)
    assert down.expected is None  # the count decides what comes next
    down.handle(count(2), 0.4)
    expected = down.expected
    assert expected is not None and expected.msg_ids == (mavlink2.MAVLINK_MSG_ID_MISSION_ITEM_INT,)
    assert expected.reply.seq == 1
    down.handle(item_msg(make_items(2)[0]), 0.5)
    assert rec.last is expected.reply
    assert down.expected is None  # the last item is answered by the final ACK


@pytest.mark.parametrize("vehicle", ["fake-px4", "store-ardupilot"])
def test_a_download_hands_each_item_over_once_in_order_and_the_check_matches(vehicle: str) -> None:
    for seed in range(4):
        sim = new_sim(vehicle, seed, duplicate=0.2, jitter_s=0.03, loss=0.05)
        items = make_items(40, seed=seed)
        up, _ = round_trip(sim, items)
        assert up.ok
        down = Download(
            *VEHICLE, MISSION, sim.gcs_send, source_system=GCS[0], source_component=GCS[1]
        )
        check = ReadBack(items, flavour=flavour_of(vehicle))
        handed: list[MissionItem] = []
        down.on_item = lambda it, check=check, handed=handed: (handed.append(it), check.add(it))
        sim.run(down, max_s=600.0)
        assert result_of(down).ok and handed == list(result_of(down).items)
        assert check.problems() == [] == compare_items(items, handed, flavour=flavour_of(vehicle))
        changed = [replace(handed[5], z=handed[5].z + 1.0), *handed[6:]]
        partial = ReadBack(items, flavour=flavour_of(vehicle))
        for it in handed[:5] + changed:
            partial.add(it)
        assert partial.problems() == compare_items(
            items, handed[:5] + changed, flavour=flavour_of(vehicle)
        )
        assert len(partial.problems()) == 1 and partial.problems()[0].startswith("item 5: z")
        short = ReadBack(items)
        short.add(handed[0])
        assert short.problems()[0] == "count: uploaded 40 items, the vehicle has 1"
