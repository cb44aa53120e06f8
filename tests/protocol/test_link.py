"""gcs.link.endpoint on a fake clock: URLs, demultiplexing, heartbeat deadman, loss detection,
robust parsing and signing; plus the asyncio shell over real UDP and TCP on 127.0.0.1."""

from __future__ import annotations

import asyncio
import hashlib
import json
import logging
import math
import random
import re
import socket
import struct
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as M

from gcs.core.errors import InputError
from gcs.link.endpoint import (
    LinkCore,
    LinkEvent,
    LinkSettings,
    LinkUrl,
    MavlinkLink,
    default_signing_state_path,
    parse_signing_key,
    parse_url,
    signing_key_id,
    unix_to_signing_ts,
)
from gcs.mavlink.protocol import _FRAME_CODECS, Expected, decode_frame, encode_frame, frame_matcher

KEY = bytes(range(32))
WALL_S = 1_700_000_000.0
A1 = ("127.0.0.1", 5001)
A2 = ("127.0.0.1", 5002)


def frame(
    msg: Any,
    sysid: int = 1,
    compid: int = 1,
    *,
    key: bytes | None = None,
    ts: int | None = None,
    link_id: int = 0,
) -> bytes:
    mav = M.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    if key is not None:
        mav.signing.secret_key = key
        mav.signing.sign_outgoing = True
        mav.signing.link_id = link_id
        mav.signing.timestamp = ts if ts is not None else unix_to_signing_ts(WALL_S)
    return bytes(msg.pack(mav))


def heartbeat(autopilot: int = M.MAV_AUTOPILOT_PX4, mav_type: int = M.MAV_TYPE_QUADROTOR) -> Any:
    return M.MAVLink_heartbeat_message(mav_type, autopilot, 0, 0, 3, 3)


class Wire:
    """What the core handed to the transport."""

    def __init__(self) -> None:
        self.sent: list[tuple[bytes, tuple[str, int] | None]] = []

    def __call__(self, data: bytes, address: tuple[str, int] | None) -> None:
        self.sent.append((data, address))

    def messages(self) -> list[Any]:
        parser = M.MAVLink(None)
        return [parser.decode(bytearray(data)) for data, _ in self.sent]


def core(**changes: Any) -> tuple[LinkCore, Wire, list[LinkEvent]]:
    wire = Wire()
    link = LinkCore(LinkSettings(**changes), wire, wall_clock_s=lambda: WALL_S)
    events: list[LinkEvent] = []
    link.add_event_listener(events.append)
    return link, wire, events


# ---- URLs ------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("udpin:0.0.0.0:14550", LinkUrl("udpin", "0.0.0.0", 14550)),
        ("udp:127.0.0.1:14550", LinkUrl("udpin", "127.0.0.1", 14550)),
        ("udpout:10.0.0.2:14555", LinkUrl("udpout", "10.0.0.2", 14555)),
        ("udpin://127.0.0.1:1", LinkUrl("udpin", "127.0.0.1", 1)),
        ("tcp:localhost:5760", LinkUrl("tcp", "localhost", 5760)),
        ("/dev/ttyUSB0", LinkUrl("serial", device="/dev/ttyUSB0", baud=57600)),
        ("/dev/ttyACM0,115200", LinkUrl("serial", device="/dev/ttyACM0", baud=115200)),
        ("COM3,921600", LinkUrl("serial", device="COM3", baud=921600)),
    ],
)
def test_urls_parse(text: str, expected: LinkUrl) -> None:
    assert parse_url(text) == expected


@pytest.mark.parametrize(
    ("text", "says"),
    [
        ("", "empty"),
        ("bogus:1.2.3.4:5", "unknown scheme 'bogus'"),
        ("udpin:14550", "lacks HOST:PORT"),
        ("udpout:127.0.0.1:", "port ''"),
        ("tcp:127.0.0.1:70000", "port '70000'"),
        ("udpin:127.0.0.1:http", "port 'http'"),
        ("/dev/ttyUSB0,fast", "baud rate 'fast'"),
    ],
)
def test_bad_urls_say_what_and_how_to_fix(text: str, says: str) -> None:
    with pytest.raises(InputError) as err:
        parse_url(text)
    message = str(err.value)
    assert says in message and "\n" not in message
    assert "udpin:" in message or "e.g." in message


def test_signing_key_must_be_64_hex_digits() -> None:
    assert parse_signing_key(KEY.hex()) == KEY
    with pytest.raises(InputError, match="not hexadecimal"):
        parse_signing_key("zz" * 32)
    with pytest.raises(InputError, match="has 3 bytes"):
        parse_signing_key("abcdef")


# ---- demultiplexing and flavours -------------------------------------------------------------


def test_vehicles_are_demultiplexed_by_sysid_and_answered_where_they_are() -> None:
    link, wire, events = core()
    heard: dict[str, list[int]] = {"one": [], "two": [], "all": []}
    link.add_listener(lambda m, _t: heard["one"].append(m.get_srcSystem()), 1)
    link.add_listener(lambda m, _t: heard["two"].append(m.get_srcSystem()), 2)
    link.add_listener(lambda m, _t: heard["all"].append(m.get_srcSystem()))
    link.receive(frame(heartbeat(M.MAV_AUTOPILOT_PX4), 1), A1, 0.0)
    link.receive(frame(heartbeat(M.MAV_AUTOPILOT_ARDUPILOTMEGA), 2), A2, 0.1)
    link.receive(frame(M.MAVLink_mission_ack_message(255, 190, 0, 0), 2), A2, 0.2)
    assert heard == {"one": [1], "two": [2, 2], "all": [1, 2, 2]}
    v1, v2 = link.vehicle(1), link.vehicle(2)
    assert v1 is not None and v2 is not None
    assert (v1.flavour, v1.address, v2.flavour, v2.address) == ("px4", A1, "ardupilot", A2)
    assert [e.kind for e in events] == ["found", "found"]
    link.send(M.MAVLink_mission_request_list_message(2, 1, 0), 2)
    link.send(M.MAVLink_mission_request_list_message(0, 0, 0))
    assert [address for _, address in wire.sent] == [A2, None]  # None: every peer
    assert set(link.peers()) == {A1, A2}
    sent = wire.messages()[0]
    assert (sent.get_srcSystem(), sent.get_srcComponent()) == (255, 190)


def test_other_ground_stations_and_non_autopilots_are_not_vehicles() -> None:
    link, _, events = core()
    link.receive(frame(heartbeat(M.MAV_AUTOPILOT_INVALID, M.MAV_TYPE_GCS), 250, 190), A1, 0.0)
    link.receive(frame(heartbeat(M.MAV_AUTOPILOT_INVALID, M.MAV_TYPE_GIMBAL), 1, 154), A1, 0.0)
    link.receive(frame(heartbeat(M.MAV_AUTOPILOT_GENERIC), 7), A1, 0.0)
    assert [(v.sysid, v.compid, v.flavour) for v in link.vehicles()] == [(7, 1, None)]
    assert len(events) == 1


# ---- heartbeat, deadman, loss ----------------------------------------------------------------


def test_gcs_heartbeat_is_1_hz_and_the_deadman_withholds_it_when_the_loop_stalls() -> None:
    link, wire, events = core()
    link.kick(0.0)
    for t in (0.0, 0.5, 0.99, 1.0, 1.5):
        link.poll(t)
    assert len(wire.sent) == 2  # t = 0 and t = 1
    hb = wire.messages()[0]
    assert (hb.get_type(), hb.type, hb.autopilot) == (
        "HEARTBEAT",
        M.MAV_TYPE_GCS,
        M.MAV_AUTOPILOT_INVALID,
    )
    link.kick(0.1)  # the loop's last sign of life
    link.poll(2.05)  # 1.95 s after the kick: still alive
    assert len(wire.sent) == 3
    link.poll(3.05)  # >= 2 s: withheld
    link.poll(4.05)
    assert len(wire.sent) == 3 and link.counters.heartbeats_withheld == 2
    assert [e.kind for e in events] == ["heartbeat_withheld"]
    link.kick(4.5)
    link.poll(5.05)
    assert len(wire.sent) == 4
    assert [e.kind for e in events] == ["heartbeat_withheld", "heartbeat_resumed"]


def test_a_vehicle_is_lost_after_3_s_without_heartbeat_and_recovers_on_the_next() -> None:
    link, _, events = core()
    link.kick(0.0)
    link.receive(frame(heartbeat(), 3), A1, 10.0)
    link.receive(frame(M.MAVLink_system_time_message(0, 0), 3), A1, 12.5)  # not a heartbeat
    for t in (12.99, 13.0, 20.0):
        link.kick(t)
    link.poll(12.99)
    v = link.vehicle(3)
    assert v is not None and not v.lost
    link.poll(13.0)
    v = link.vehicle(3)
    assert v is not None and v.lost
    link.poll(20.0)  # lost once, reported once
    link.receive(frame(heartbeat(), 3), A1, 21.0)
    v = link.vehicle(3)
    assert v is not None and not v.lost
    assert [(e.kind, e.sysid, e.now_s) for e in events] == [
        ("found", 3, 10.0),
        ("lost", 3, 13.0),
        ("recovered", 3, 21.0),
    ]


def test_a_stream_closed_by_the_peer_closes_every_vehicle_heard_on_it() -> None:
    link, _, events = core()
    link.receive(frame(heartbeat(), 3), A1, 10.0)
    link.receive(frame(heartbeat(), 4), A1, 10.5)
    link.peer_closed(11.0)
    assert [(e.kind, e.sysid) for e in events if e.kind == "closed"] == [
        ("closed", 3),
        ("closed", 4),
    ]
    v = link.vehicle(3)
    assert v is not None and v.lost


def test_a_removed_event_listener_gets_no_more_events() -> None:
    link, _, events = core()
    mine: list[LinkEvent] = []
    link.add_event_listener(mine.append)
    link.kick(0.0)
    link.receive(frame(heartbeat(), 3), A1, 10.0)  # found
    link.remove_event_listener(mine.append)
    link.remove_event_listener(mine.append)  # a second removal is ignored
    link.remove_event_listener(lambda _e: None)  # so is one never added
    link.kick(13.0)
    link.poll(13.0)  # lost
    link.receive(frame(heartbeat(), 3), A1, 14.0)  # recovered
    assert [e.kind for e in mine] == ["found"]
    # The other listener still hears everything.
    assert [e.kind for e in events] == ["found", "lost", "recovered"]


# ---- robust parsing --------------------------------------------------------------------------


def test_bad_data_is_counted_and_good_frames_around_it_survive() -> None:
    link, _, _ = core()
    good = frame(heartbeat(), 1)
    bad_crc = bytearray(good)
    bad_crc[-1] ^= 0xFF
    unknown = bytearray(frame(heartbeat(), 1))
    unknown[7:10] = (60000).to_bytes(3, "little")  # a msgid nobody knows (CRC now wrong too)
    # Garbage without a start marker: the frame after it is found. (A stray 0xFD/0xFE can
    # swallow the frame after it, but only within its own datagram.)
    got = link.receive(b"\x00garbage\x01" + good, A1, 0.0)
    assert [m.get_type() for m in got] == ["HEARTBEAT"]
    assert link.receive(bytes(bad_crc), A1, 0.0) == []
    assert link.receive(good[:9], A1, 0.0) == []  # truncated
    assert link.receive(good, A1, 0.0)  # the truncated frame did not poison the parser
    link.receive(bytes(unknown), A1, 0.0)
    c = link.counters
    assert c.frames_ok == 2
    assert c.bad_data >= 2 and c.truncated == 1
    assert c.parser_errors == 0


def test_a_listener_that_raises_is_counted_not_propagated() -> None:
    link, _, _ = core()

    def boom(_m: Any, _t: float) -> None:
        raise RuntimeError("listener bug")

    link.add_listener(boom)
    assert link.receive(frame(heartbeat(), 1), A1, 0.0)
    assert link.counters.listener_errors == 1


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=600), st.integers(0, 2**31))
def test_random_bytes_never_raise(data: bytes, seed: int) -> None:
    link, _, _ = core()
    rng = random.Random(seed)
    good = bytearray(frame(heartbeat(), 1))
    good[rng.randrange(len(good))] ^= 1 << rng.randrange(8)  # one flipped bit
    link.receive(data, A1, 0.0)
    link.receive(bytes(good), A1, 0.0)
    link.receive(data + frame(heartbeat(), 2), A1, 0.0)
    assert link.vehicle(2) is not None or link.counters.truncated or link.counters.bad_data


# ---- the fast frame codec agrees with pymavlink ----------------------------------------------


def _field(kind: str) -> st.SearchStrategy[Any]:
    if kind == "float":
        return st.floats(width=32)  # NaN and infinities included
    unsigned = kind.startswith("u")
    bits = int(kind[4 if unsigned else 3 : -2])
    low, high = (0, 2**bits - 1) if unsigned else (-(2 ** (bits - 1)), 2 ** (bits - 1) - 1)
    return st.one_of(st.just(0), st.integers(low, high))  # zeros: MAVLink 2 truncation


@st.composite
def _messages(draw: st.DrawFn) -> Any:
    cls = _FRAME_CODECS[draw(st.sampled_from(sorted(_FRAME_CODECS)))].cls
    values = {
        name: draw(_field(kind)) for name, kind in zip(cls.fieldnames, cls.fieldtypes, strict=True)
    }
    return cls(**values)


def _comparable(msg: Any) -> dict[str, Any]:
    fields = {
        k: "nan" if isinstance(v, float) and math.isnan(v) else v
        for k, v in vars(msg).items()
        if k != "_payload"
    }  # pymavlink's is off by 4
    fields["_header"] = vars(fields["_header"])
    return fields


@settings(max_examples=400, deadline=None)
@given(_messages(), st.integers(0, 255), st.integers(1, 255), st.integers(0, 255), st.booleans())
def test_the_fast_codec_packs_and_parses_exactly_as_pymavlink(
    msg: Any, seq: int, sysid: int, compid: int, signed: bool
) -> None:
    mav = M.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    mav.seq = seq
    expected = bytes(msg.pack(mav))
    assert encode_frame(msg, seq, sysid, compid) == expected
    if signed:
        mav.signing.secret_key, mav.signing.sign_outgoing = KEY, True
        expected = bytes(msg.pack(mav))
    fast = decode_frame(expected)
    assert fast is not None
    assert _comparable(fast) == _comparable(M.MAVLink(None).decode(bytearray(expected)))
    corrupt = bytearray(expected)
    corrupt[10] ^= 0x40
    assert decode_frame(bytes(corrupt)) is None  # bad CRC: left to the general parser


def test_messages_with_arrays_take_pymavlink_s_way() -> None:
    home = M.MAVLink_home_position_message(1, 2, 3, 0, 0, 0, [1.0, 0, 0, 0], 0, 0, 0)
    data = frame(home)
    assert decode_frame(data) is None and encode_frame(home, 0, 1, 1) is None
    link, wire, _ = core()
    got = link.receive(data, A1, 0.0)
    assert [m.get_type() for m in got] == ["HOME_POSITION"] and link.home_e7(1) == (1, 2)
    link.send(home)
    assert wire.messages()[0].q == [1.0, 0, 0, 0]


# ---- early replies ---------------------------------------------------------------------------

GCS_IDS = (255, 190)


def request(seq: int, mission_type: int = 0, target: tuple[int, int] = GCS_IDS) -> Any:
    return M.MAVLink_mission_request_int_message(*target, seq, mission_type)


def item(seq: int) -> Any:
    return M.MAVLink_mission_item_int_message(
        1, 1, seq, 6, 16, 0, 1, 0.0, 2.0, 0.0, 90.0, 275350000, -803520000, 7.5, 0
    )


def expecting(seq: int, reply: Any, msg_ids: tuple[int, ...] = (51, 40)) -> Expected:
    return Expected(
        msg_ids,
        (
            ("seq", seq),
            ("target_system", GCS_IDS[0]),
            ("target_component", GCS_IDS[1]),
            ("mission_type", 0),
        ),
        reply,
    )


def test_an_armed_reply_leaves_before_its_request_is_parsed_and_only_once() -> None:
    link, wire, _ = core()
    reply = item(4)
    on_wire_at_dispatch: list[int] = []

    def transfer(msg: Any, now_s: float) -> None:  # what an Upload does with the request
        on_wire_at_dispatch.append(len(wire.sent))
        link.send(reply, 1)

    link.add_listener(transfer, 1)
    link.expect(1, 1, expecting(4, reply))
    link.receive(frame(request(4)), A1, 0.0)
    assert on_wire_at_dispatch == [1]  # already sent when the transfer saw the request
    assert [(m.get_type(), m.seq) for m in wire.messages()] == [("MISSION_ITEM_INT", 4)]
    assert wire.sent[0][1] == A1 and wire.sent[0][0] == encode_frame(reply, 0, *GCS_IDS)
    c = link.counters
    assert (c.early_replies, c.frames_out, c.sent_by_type) == (1, 1, {"MISSION_ITEM_INT": 1})
    link.receive(frame(request(4)), A1, 0.1)  # a duplicate: one arming, one early reply
    assert len(wire.sent) == 2 and on_wire_at_dispatch == [1, 1] and c.early_replies == 1


@pytest.mark.parametrize(
    "case",
    ["seq", "sender", "compid", "target", "crc", "two frames", "legacy id not armed", "disarmed"],
)
def test_no_early_reply_unless_the_datagram_is_exactly_the_expected_frame(case: str) -> None:
    link, wire, _ = core()
    ids = (51,) if case == "legacy id not armed" else (51, 40)
    link.expect(1, 1, expecting(4, item(4), ids))
    data = frame(request(4))
    if case == "seq":
        data = frame(request(5))
    elif case == "sender":
        data = frame(request(4), sysid=2)
    elif case == "compid":
        data = frame(request(4), compid=2)
    elif case == "target":
        data = frame(request(4, target=(254, 190)))
    elif case == "crc":
        data = data[:-1] + bytes([data[-1] ^ 1])
    elif case == "two frames":
        data = data + frame(heartbeat())
    elif case == "legacy id not armed":
        data = frame(M.MAVLink_mission_request_message(*GCS_IDS, 4, 0))
    elif case == "disarmed":
        link.expect(1, 1, None)
    link.receive(data, A1, 0.0)
    assert wire.sent == [] and link.counters.early_replies == 0


def test_signed_and_stream_links_never_reply_early() -> None:
    signed, wire, _ = core(signing_key=KEY)
    signed.expect(1, 1, expecting(4, item(4)))
    signed.receive(frame(request(4), key=KEY), A1, 0.0)
    stream = LinkCore(LinkSettings(), Wire(), stream=True)
    stream.expect(1, 1, expecting(4, item(4)))
    stream.receive(frame(request(4)), None, 0.0)
    assert wire.sent == [] and signed.counters.early_replies == stream.counters.early_replies == 0


def test_an_early_reply_carries_the_sequence_number_current_when_it_leaves() -> None:
    link, wire, _ = core()
    link.expect(1, 1, expecting(4, item(4)))  # encoded now, with seq 0
    link.send(heartbeat())  # seq 0 is taken meanwhile
    link.receive(frame(request(4)), A1, 0.0)
    assert [data[4] for data, _ in wire.sent] == [0, 1]
    assert decode_frame(wire.sent[1][0]).seq == 4  # re-encoded whole, CRC valid


_MATCHED = {
    "MISSION_REQUEST_INT": lambda v: M.MAVLink_mission_request_int_message(*v),
    "MISSION_REQUEST": lambda v: M.MAVLink_mission_request_message(*v),
    "MISSION_ITEM_INT": lambda v: M.MAVLink_mission_item_int_message(
        v[0], v[1], v[2], 3, 16, 0, 1, 0.5, 0.0, 0.0, 0.0, 1, -1, 2.0, v[3]
    ),
}


@settings(max_examples=300, deadline=None)
@given(
    st.sampled_from(sorted(_MATCHED)),
    st.tuples(st.integers(0, 3), st.integers(0, 3), st.integers(0, 3), st.integers(0, 2)),
    st.tuples(st.integers(0, 3), st.integers(0, 3), st.integers(0, 3), st.integers(0, 2)),
    st.booleans(),
)
def test_frame_matcher_agrees_with_pymavlink_s_parse(
    kind: str, sent: tuple[int, int, int, int], wanted: tuple[int, int, int, int], signed: bool
) -> None:
    target_system, target_component, seq, mission_type = sent
    msg = _MATCHED[kind]((target_system, target_component, seq, mission_type))
    data = frame(msg, key=KEY if signed else None)
    parsed = M.MAVLink(None).decode(bytearray(data))
    fields = tuple(
        zip(("target_system", "target_component", "seq", "mission_type"), wanted, strict=True)
    )
    matches = frame_matcher(Expected((parsed.get_msgId(),), fields, None))
    truth = not signed and all(getattr(parsed, name) == value for name, value in fields)
    assert matches(data) is truth


# ---- signing ---------------------------------------------------------------------------------


def test_outgoing_frames_are_signed_with_a_fresh_timestamp() -> None:
    link, wire, _ = core(signing_key=KEY)
    link.send(M.MAVLink_mission_request_list_message(1, 1, 0), 1)
    link.send(M.MAVLink_mission_request_list_message(1, 1, 0), 1)
    stamps = []
    for data, _ in wire.sent:
        assert data[2] & 0x01  # MAVLINK_IFLAG_SIGNED
        assert hashlib.sha256(KEY + data[:-6]).digest()[:6] == data[-6:]
        low, high = struct.unpack_from("<IH", data, len(data) - 12)
        stamps.append(low | high << 32)
    assert stamps[0] >= unix_to_signing_ts(WALL_S) and stamps[1] > stamps[0]


def test_incoming_signing_rejects_unsigned_wrong_key_replayed_and_too_old() -> None:
    link, _, _ = core(signing_key=KEY)
    now = unix_to_signing_ts(WALL_S)
    assert link.receive(frame(heartbeat(), 1, key=KEY, ts=now), A1, 0.0)
    assert not link.receive(frame(heartbeat(), 1), A1, 0.0)
    assert not link.receive(frame(heartbeat(), 1, key=bytes(32), ts=now + 5), A1, 0.0)
    replay = frame(heartbeat(), 1, key=KEY, ts=now)
    assert not link.receive(replay, A1, 0.0)
    assert not link.receive(frame(heartbeat(), 9, key=KEY, ts=now - 7_000_000), A1, 0.0)
    c = link.counters
    assert (
        c.rejected_unsigned,
        c.rejected_bad_signature,
        c.rejected_replayed,
        c.rejected_too_old,
    ) == (1, 1, 1, 1)


def test_a_forged_future_timestamp_does_not_lock_out_the_genuine_stream() -> None:
    now = unix_to_signing_ts(WALL_S)
    forged = frame(heartbeat(), 1, key=bytes([7]) * 32, ts=now + 10**9)
    genuine = frame(heartbeat(), 1, key=KEY, ts=now + 1)
    link, _, _ = core(signing_key=KEY)
    assert link.receive(frame(heartbeat(), 1, key=KEY, ts=now), A1, 0.0)
    assert not link.receive(forged, A1, 0.0)
    assert link.receive(genuine, A1, 0.0)  # still accepted

    # Why gcs.link.endpoint verifies by itself: pymavlink stores the stream timestamp before it
    # compares the signature, so the same forged frame locks the genuine sender out.
    mav = M.MAVLink(None)
    mav.signing.secret_key = KEY
    mav.signing.timestamp = now
    mav.robust_parsing = True
    assert mav.parse_buffer(frame(heartbeat(), 1, key=KEY, ts=now))[0].get_type() == "HEARTBEAT"
    mav.parse_buffer(forged)
    assert mav.parse_buffer(genuine)[0].get_type() == "BAD_DATA"


# ---- signing timestamps persisted across runs (item 18) --------------------------------------


class WallClock:
    """An injected wall clock (unix seconds) the test moves, also backwards."""

    def __init__(self, now_s: float) -> None:
        self.now_s = now_s

    def __call__(self) -> float:
        return self.now_s


def signed_core(state: Path, clock: WallClock) -> tuple[LinkCore, Wire]:
    wire = Wire()
    settings = LinkSettings(signing_key=KEY, signing_state=state)
    return LinkCore(settings, wire, wall_clock_s=clock), wire


def stamps(wire: Wire) -> list[int]:
    out = []
    for data, _ in wire.sent:
        low, high = struct.unpack_from("<IH", data, len(data) - 12)
        out.append(low | high << 32)
    return out


def persisted(state: Path) -> int:
    return int(json.loads(state.read_text())["last_timestamp_10us"])


def send_for(link: LinkCore, wire: Wire, clock: WallClock, seconds: int, state: Path) -> None:
    """One frame per second of wall time; after each, the file is ahead of what was sent."""
    for _ in range(seconds):
        link.send(M.MAVLink_system_time_message(0, 0), 1)
        clock.now_s += 1.0
        assert persisted(state) >= stamps(wire)[-1]


def test_signing_timestamps_never_go_backwards_across_a_clean_restart(tmp_path: Path) -> None:
    state = tmp_path / "signing.json"
    clock = WallClock(WALL_S)
    first, wire1 = signed_core(state, clock)
    send_for(first, wire1, clock, 25, state)  # across two scheduled writes
    first.close()
    assert persisted(state) == stamps(wire1)[-1]  # exact: a restart wastes no margin
    clock.now_s = WALL_S - 3600.0  # the clock was set back an hour before the restart
    second, wire2 = signed_core(state, clock)
    send_for(second, wire2, clock, 3, state)
    sent = stamps(wire1) + stamps(wire2)
    assert sent == sorted(set(sent)) and sent[0] >= unix_to_signing_ts(WALL_S)
    assert KEY.hex() not in state.read_text() and KEY.hex()[:16] not in state.read_text()


_CRASHING_STATION = """
import os, struct, sys
from pathlib import Path
from pymavlink.dialects.v20 import common as M
from gcs.link.endpoint import LinkCore, LinkSettings
clock_s, sent = [float(sys.argv[2])], []
settings = LinkSettings(signing_key=bytes(range(32)), signing_state=Path(sys.argv[1]))
link = LinkCore(settings, lambda data, _a: sent.append(data), wall_clock_s=lambda: clock_s[0])
for _ in range(25):
    link.send(M.MAVLink_system_time_message(0, 0), 1)
    clock_s[0] += 1.0
low, high = struct.unpack_from("<IH", sent[-1], len(sent[-1]) - 12)
print(low | high << 32, flush=True)
os._exit(1)  # a crash: no close
"""


def test_a_crashed_station_s_timestamps_are_never_reused_even_with_the_clock_set_back(
    tmp_path: Path,
) -> None:
    state = tmp_path / "signing.json"
    crashed = subprocess.run(
        [sys.executable, "-c", _CRASHING_STATION, str(state), str(WALL_S)],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert crashed.returncode == 1, crashed.stderr
    last_sent = int(crashed.stdout)
    assert last_sent >= unix_to_signing_ts(WALL_S + 24)
    clock = WallClock(WALL_S - 3600.0)
    restarted, wire = signed_core(state, clock)
    restarted.send(M.MAVLink_system_time_message(0, 0), 1)
    assert stamps(wire)[0] > last_sent


def test_signing_state_is_written_only_every_10_s_of_signing_time(tmp_path: Path) -> None:
    state = tmp_path / "signing.json"
    clock = WallClock(WALL_S)
    link, _ = signed_core(state, clock)
    writes = [persisted(state)]
    for _ in range(250):  # 25 s at 10 Hz
        link.send(M.MAVLink_system_time_message(0, 0), 1)
        clock.now_s += 0.1
        if persisted(state) != writes[-1]:
            writes.append(persisted(state))
    assert len(writes) == 3  # at the open, after 10 s and after 20 s


def test_a_second_station_on_the_same_signing_state_is_refused(tmp_path: Path) -> None:
    state = tmp_path / "signing.json"
    clock = WallClock(WALL_S)
    station, _ = signed_core(state, clock)
    with pytest.raises(InputError, match="in use by another running ground station"):
        signed_core(state, clock)  # it would overwrite the station's reservation
    station.close()
    station.close()  # idempotent
    later, _ = signed_core(state, clock)
    later.close()


def test_signing_state_lives_under_xdg_state_home_by_default(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("XDG_STATE_HOME", str(tmp_path / "state"))
    path = default_signing_state_path(KEY)
    assert path == tmp_path / "state" / "haucs" / f"signing-{signing_key_id(KEY)}.json"
    monkeypatch.setenv("HOME", str(tmp_path))
    for unusable in ("", "relative/dir"):  # the XDG spec ignores relative paths
        monkeypatch.setenv("XDG_STATE_HOME", unusable)
        assert default_signing_state_path(KEY).parent == tmp_path / ".local" / "state" / "haucs"
    assert not (tmp_path / ".local").exists()  # naming the path writes nothing


@pytest.mark.parametrize(
    ("text", "says"),
    [
        ("{not json", "is not a haucs-signing-state/1 JSON document"),
        ('{"format": "haucs-signing-state/1", "key_id": "x"}', "is not a haucs-signing-state/1"),
        (
            json.dumps(
                {
                    "format": "haucs-signing-state/1",
                    "key_id": signing_key_id(KEY),
                    "last_timestamp_10us": -5,
                }
            ),
            "is not a haucs-signing-state/1",
        ),
        (
            json.dumps(
                {
                    "format": "haucs-signing-state/1",
                    "key_id": "0123456789abcdef",
                    "last_timestamp_10us": 5,
                }
            ),
            "belongs to signing key 0123456789abcdef",
        ),
        (b"\xff\xfe", "is unreadable"),
    ],
)
def test_a_bad_signing_state_file_is_a_one_line_error_with_the_fix(
    tmp_path: Path, text: str | bytes, says: str
) -> None:
    state = tmp_path / "signing.json"
    if isinstance(text, bytes):
        state.write_bytes(text)
    else:
        state.write_text(text)
    with pytest.raises(InputError) as err:
        signed_core(state, WallClock(WALL_S))
    message = str(err.value)
    assert str(state) in message and says in message and "\n" not in message
    assert "--signing-state" in message


def test_an_unwritable_signing_state_folder_is_an_error_at_open(tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("")
    with pytest.raises(InputError, match=r"cannot be written .+ writable folder"):
        signed_core(blocker / "signing.json", WallClock(WALL_S))
    with pytest.raises(InputError, match="without a signing key; give --signing-key"):
        LinkSettings(signing_state=tmp_path / "signing.json")


# ---- the asyncio shell over real sockets -----------------------------------------------------


async def _udp_vehicle(port_holder: list[int], got: list[Any]) -> asyncio.DatagramTransport:
    loop = asyncio.get_running_loop()

    class Vehicle(asyncio.DatagramProtocol):
        def connection_made(self, transport: Any) -> None:
            self.t = transport

        def datagram_received(self, data: bytes, addr: Any) -> None:
            for m in M.MAVLink(None).parse_buffer(data) or []:
                got.append(m)
                self.t.sendto(frame(heartbeat(), 42), addr)

    transport, _ = await loop.create_datagram_endpoint(Vehicle, local_addr=("127.0.0.1", 0))
    port_holder.append(transport.get_extra_info("sockname")[1])
    return transport


def test_udpout_heartbeats_reach_the_vehicle_and_its_answer_is_demultiplexed() -> None:
    async def main() -> None:
        got: list[Any] = []
        port: list[int] = []
        vehicle = await _udp_vehicle(port, got)
        try:
            async with MavlinkLink(
                f"udpout:127.0.0.1:{port[0]}", LinkSettings(service_period_s=0.01)
            ) as link:
                info = await asyncio.wait_for(link.wait_vehicle(42, 5.0), 6.0)
                assert info is not None and info.sysid == 42
        finally:
            vehicle.close()
        assert got and got[0].get_type() == "HEARTBEAT" and got[0].type == M.MAV_TYPE_GCS

    asyncio.run(main())


def test_udp_sockets_ask_for_a_large_receive_buffer(caplog: pytest.LogCaptureFixture) -> None:
    async def main() -> int:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as plain:
            default = plain.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
        async with MavlinkLink("udpout:127.0.0.1:9"):
            pass
        return default

    with caplog.at_level(logging.DEBUG, logger="gcs.link.endpoint"):
        default = asyncio.run(main())
    granted = [
        int(m[1])
        for r in caplog.records
        if (m := re.match(r"udp receive buffer (\d+) bytes", r.getMessage()))
    ]
    assert len(granted) == 1 and granted[0] > default


def test_closing_the_link_persists_its_last_signing_timestamp(tmp_path: Path) -> None:
    state = tmp_path / "signing.json"

    async def main() -> None:
        settings = LinkSettings(signing_key=KEY, signing_state=state)
        async with MavlinkLink("udpout:127.0.0.1:9", settings) as link:  # nobody listens
            reserved = persisted(state)
            link.send(M.MAVLink_system_time_message(0, 0))
        assert persisted(state) < reserved  # the exact last timestamp, not the reservation

    asyncio.run(main())


def test_tcp_link_parses_a_stream_split_anywhere() -> None:
    async def main() -> None:
        data = frame(heartbeat(M.MAV_AUTOPILOT_ARDUPILOTMEGA), 5) * 3

        async def serve(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
            for i in range(0, len(data), 7):  # frames cut across TCP segments
                writer.write(data[i : i + 7])
                await writer.drain()
            await reader.read(100)
            writer.close()

        server = await asyncio.start_server(serve, "127.0.0.1", 0)
        port = server.sockets[0].getsockname()[1]
        try:
            async with MavlinkLink(f"tcp:127.0.0.1:{port}") as link:
                info = await asyncio.wait_for(link.wait_vehicle(5, 5.0), 6.0)
                assert info is not None and info.flavour == "ardupilot"
                assert link.counters.frames_ok >= 1 and link.counters.bad_data == 0
        finally:
            server.close()

    asyncio.run(main())


def test_udpin_on_a_port_in_use_is_a_clear_link_error() -> None:
    from gcs.link.endpoint import LinkError

    async def main() -> None:
        port: list[int] = []
        holder = await _udp_vehicle(port, [])
        try:
            with pytest.raises(LinkError, match=f"cannot open udpin:127.0.0.1:{port[0]}"):
                await MavlinkLink(f"udpin:127.0.0.1:{port[0]}").open()
        finally:
            holder.close()

    asyncio.run(main())
