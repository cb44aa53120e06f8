"""Fuzzing the simulated vehicle (docs/reliability.md item 16): hostile bytes never take it down."""

from __future__ import annotations

import asyncio
import logging
import random
import socket
import struct
from collections.abc import Callable, Iterator
from typing import Any

import pytest
from pymavlink.dialects.v20 import common as M
from pymavlink.generator.mavcrc import x25crc

from sitl_harness.sim import Simulation, VehicleAddress, serve
from tests.support.sim_fixtures import MemoryGcs, make_sim, waypoint

FUZZ_SYSID, FUZZ_COMPID = 250, 190
WALL_GUARD_S = 60.0  # a hang guard only: the waits of the UDP test end on the simulator


def _frame(msgid: int, payload: bytes, seq: int, crc_extra: int | None) -> bytes:
    header = struct.pack(
        "<BBBBBBBHB",
        0xFD,
        len(payload),
        0,
        0,
        seq & 0xFF,
        FUZZ_SYSID,
        FUZZ_COMPID,
        msgid & 0xFFFF,
        msgid >> 16,
    )
    crc = x25crc(header[1:] + payload)
    if crc_extra is not None:
        crc.accumulate(bytes([crc_extra]))
    return header + payload + struct.pack("<H", crc.crc)


def _templates(rng: random.Random) -> list[bytes]:
    """Valid frames of everything the vehicle handles, addressed to sysid 1."""
    mav = M.MAVLink(None, FUZZ_SYSID, FUZZ_COMPID)
    msgs = [
        M.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3),
        M.MAVLink_command_long_message(
            1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0
        ),
        M.MAVLink_command_long_message(1, 1, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 0, 10),
        M.MAVLink_command_long_message(1, 1, M.MAV_CMD_DO_SET_MODE, 0, 1, 6, 0, 0, 0, 0, 0),
        M.MAVLink_command_long_message(
            1, 1, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 33, 1e5, 0, 0, 0, 0, 0
        ),
        M.MAVLink_command_int_message(
            1, 1, 6, M.MAV_CMD_DO_REPOSITION, 0, 0, -1, 0, 0, 0, 275350000, -803520000, 20
        ),
        M.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, 1, 0xDC7, 0, 0, 0, 1, 2, 0, 0, 0, 0, 0, 0
        ),
        M.MAVLink_set_position_target_global_int_message(
            0, 1, 1, 6, 0xDF8, 275350000, -803520000, 10, 0, 0, 0, 0, 0, 0, 0, 0
        ),
        M.MAVLink_mission_count_message(1, 1, 3, 0),
        M.MAVLink_mission_item_int_message(
            1, 1, 0, 6, 16, 1, 1, 0, 0, 0, 0, 275350000, -803520000, 10, 0
        ),
        M.MAVLink_mission_item_message(1, 1, 1, 6, 16, 0, 1, 0, 0, 0, 0, 27.5, -80.3, 10, 0),
        M.MAVLink_mission_request_list_message(1, 1, 0),
        M.MAVLink_mission_request_int_message(1, 1, 0, 0),
        M.MAVLink_mission_ack_message(1, 1, 0, 0),
        M.MAVLink_mission_clear_all_message(1, 1, 0),
        M.MAVLink_mission_set_current_message(1, 1, 0),
        M.MAVLink_timesync_message(0, 123),
    ]
    return [bytes(m.pack(mav)) for m in msgs]


def fuzz_datagrams(n: int, seed: int) -> Iterator[bytes]:
    """n hostile datagrams: random bytes, truncations, bad CRCs, unknown ids, and valid-CRC
    frames with mutated or random payloads (for handled and arbitrary message ids)."""
    rng = random.Random(seed)
    templates = _templates(rng)
    ids = sorted(M.mavlink_map)
    for i in range(n):
        kind = rng.random()
        if kind < 0.10:
            yield rng.randbytes(rng.randrange(1, 300))
        elif kind < 0.20:
            t = rng.choice(templates)
            yield t[: rng.randrange(1, len(t))]
        elif kind < 0.30:
            t = bytearray(rng.choice(templates))
            t[rng.randrange(len(t))] ^= 1 << rng.randrange(8)
            yield bytes(t)
        elif kind < 0.35:
            msgid = rng.choice([i for i in range(60000, 60010)])
            yield _frame(msgid, rng.randbytes(rng.randrange(1, 60)), i, None)
        elif kind < 0.75:
            # A handled message with 1-6 payload bytes mutated, CRC recomputed: decodes fine,
            # carries garbage values (NaN, inf, huge counts, odd frames and modes).
            t = rng.choice(templates)
            msgid = t[7] | (t[8] << 8) | (t[9] << 16)
            payload = bytearray(t[10:-2])
            for _ in range(rng.randrange(1, 7)):
                payload[rng.randrange(len(payload))] = rng.randrange(256)
            yield _frame(msgid, bytes(payload), i, M.mavlink_map[msgid].crc_extra)
        elif kind < 0.95:
            msgid = rng.choice(ids)
            cls = M.mavlink_map[msgid]
            size = cls.unpacker.size
            yield _frame(msgid, rng.randbytes(rng.randrange(1, size + 1)), i, cls.crc_extra)
        else:
            # Several frames (some broken) in one datagram.
            parts = [rng.choice(templates) for _ in range(rng.randrange(2, 5))]
            blob = bytearray(b"".join(parts))
            blob[rng.randrange(len(blob))] ^= 0x55
            yield bytes(blob)


def assert_still_serving(g: MemoryGcs) -> None:
    """Heartbeats keep coming, commands are acked and a mission upload works."""
    g.clear()
    g.advance(6.0)  # let any transfer a fuzz frame started self-cancel (PX4: 5 s)
    assert len(g.of_type("HEARTBEAT")) >= 5
    g.clear()
    assert g.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == 0
    plane = g.vehicle.plane
    items = [waypoint(i, plane, 5.0 * i, 0, 10) for i in range(20)]
    assert g.upload(items) == M.MAV_MISSION_ACCEPTED
    back = g.download()
    assert back is not None and [(m.seq, m.x, m.y) for m in back] == [
        (m.seq, m.x, m.y) for m in items
    ]


@pytest.mark.slow
@pytest.mark.parametrize("flavour", ["px4"])
def test_100k_hostile_frames_in_process(flavour: str, caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.ERROR)  # thousands of expected refusals are logged as warnings
    sim = make_sim(flavour=flavour)
    g = MemoryGcs(sim)
    for i, data in enumerate(fuzz_datagrams(100_000, seed=2024)):
        sim.deliver(0, data)
        if i % 50 == 0:
            sim.step()  # 100,000 frames over ~40 s of sim time
            sim.take_outgoing(0)
    v = sim.vehicles[0]
    c = v.codec.counters
    assert c["datagrams"] == 100_000
    assert c["bad_data"] > 10_000 and c["unknown_msgid"] > 1000 and c["truncated"] > 1000
    assert c["frames_ok"] > 40_000  # the valid-CRC mutants reached the autopilot ...
    assert v.errors == 0  # ... and nothing escaped
    assert_still_serving(g)


def test_fuzz_ardupilot_flavour_short(caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.ERROR)
    sim = make_sim(flavour="ardupilot")
    g = MemoryGcs(sim)
    for i, data in enumerate(fuzz_datagrams(10_000, seed=7)):
        sim.deliver(0, data)
        if i % 50 == 0:
            sim.step()
            sim.take_outgoing(0)
    assert sim.vehicles[0].errors == 0
    g.clear()
    g.advance(9.0)  # ArduPilot transfers cancel after 8 s
    assert len(g.of_type("HEARTBEAT")) >= 8
    plane = g.vehicle.plane
    items = [waypoint(i, plane, 5.0 * i, 0, 10) for i in range(10)]
    assert g.upload(items) == M.MAV_MISSION_ACCEPTED


def test_udp_fuzz_then_heartbeat_and_upload(caplog: pytest.LogCaptureFixture) -> None:
    """A smaller fuzz over a real socket on 127.0.0.1 into the running simulator (served on this
    event loop). Every wait ends on the simulator's own clock or state, read from `sim`."""
    caplog.set_level(logging.ERROR)
    sim = Simulation(make_sim().settings)
    vehicle = sim.vehicles[0]

    async def until(cond: Callable[[], bool], what: str) -> None:
        """Poll `cond` while the simulator runs; the wall deadline only guards against a hang."""
        deadline = asyncio.get_running_loop().time() + WALL_GUARD_S
        while not cond():
            assert asyncio.get_running_loop().time() < deadline, f"hung waiting for {what}"
            await asyncio.sleep(0.001)

    async def scenario() -> None:
        stop = asyncio.Event()
        ready: asyncio.Future[list[VehicleAddress]] = asyncio.get_running_loop().create_future()
        task = asyncio.create_task(
            serve(sim, listen_base=0, gcs=None, speedup=20.0, stop=stop, on_ready=ready.set_result)
        )
        addrs = await asyncio.wait_for(ready, 5)
        target = addrs[0].listen
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind(("127.0.0.1", 0))
        sock.setblocking(False)
        mav = M.MAVLink(None, 255, 190)
        mav.robust_parsing = True

        def received() -> list[Any]:
            """Everything the vehicle has sent us so far, parsed."""
            msgs: list[Any] = []
            while True:
                try:
                    data, _ = sock.recvfrom(65535)
                except BlockingIOError:
                    return msgs
                msgs += mav.parse_buffer(data) or []

        try:
            # At most 100 datagrams in flight (well inside the socket's buffer): the next 100
            # go once the vehicle has parsed all sent so far (or is down, which fails below).
            parsed = vehicle.codec.counters
            for sent, data in enumerate(fuzz_datagrams(5000, seed=99), start=1):
                sock.sendto(data, target)
                if sent % 100 == 0:  # 5000 too
                    await until(
                        lambda n=sent: parsed["datagrams"] >= n or vehicle.failed, "the fuzz parsed"
                    )
            assert not vehicle.failed and parsed["datagrams"] == 5000  # every one reached it
            # 10 s of sim time: any transfer a fuzz frame started cancels (PX4: 5 s).
            fuzzed_s = sim.now_s
            await until(lambda: sim.now_s >= fuzzed_s + 10.0, "10 s of sim time")
            received()  # what the vehicle sent the fuzzer
            hb = M.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(mav)
            sock.sendto(hb, target)
            got: list[str] = []
            asked_s = sim.now_s

            def heartbeat_or_5_s() -> bool:  # 1 Hz heartbeats: 5 of them due in 5 s
                got.extend(m.get_type() for m in received())
                return "HEARTBEAT" in got or sim.now_s >= asked_s + 5.0

            await until(heartbeat_or_5_s, "a heartbeat or 5 s of sim time")
            assert "HEARTBEAT" in got
            # Upload 5 items over the socket, answering the vehicle's requests; the vehicle
            # ends the transfer with an ACK either way (it cancels one that stalls).
            plane = vehicle.plane
            items = [waypoint(i, plane, 5.0 * i, 0, 10) for i in range(5)]
            sock.sendto(M.MAVLink_mission_count_message(1, 1, 5, 0).pack(mav), target)
            acks: list[int] = []

            def answered() -> bool:
                for m in received():
                    if m.get_type() == "MISSION_REQUEST_INT" and m.target_system == 255:
                        sock.sendto(items[m.seq].pack(mav), target)
                    elif m.get_type() == "MISSION_ACK" and m.target_system == 255:
                        acks.append(m.type)
                return bool(acks)

            await until(answered, "the vehicle's MISSION_ACK")
            assert acks[0] == M.MAV_MISSION_ACCEPTED
            assert len(vehicle.autopilot.store.items(0)) == 5
        finally:
            sock.close()
            stop.set()
            await asyncio.wait_for(task, 5)

    asyncio.run(scenario())
    assert sim.vehicles[0].errors == 0
    assert sim.vehicles[0].codec.counters["bad_data"] > 100
