"""The ground station's side of the MAVLink mission protocol, as sans-I/O state machines.

Spec: https://mavlink.io/en/services/mission.html (the devguide), MAV_MISSION_RESULT in
common.xml; the shape follows MAVSDK's MavlinkMissionTransferClient.

Contract
--------
One single-use object per operation: `Upload`, `Download`, `Clear`, for any mission_type
(MISSION 0, FENCE 1, RALLY 2; `Clear` also ALL 255). Each is built with the target's
(sysid, compid), the mission_type, a `send(msg)` callable that takes pymavlink message objects
and a `TimeoutPolicy`; it never reads a clock or a socket. The owner calls `start(now_s)` once,
then `handle(msg, now_s)` for every received message and `tick(now_s)` at or after `deadline_s`
(or simply often). `done` turns True exactly once, and `result` (a `TransferResult`) is set in
the one place every exit goes through (`_finish`), which also calls `on_done` once. `cancel(now_s)`
sends MISSION_ACK OPERATION_CANCELLED (the devguide's "Canceling Operations") and finishes with
`Outcome.CANCELLED`. Messages from another system/component, of another mission_type, or that
do not fit the current step are ignored and logged, never raised. `expected` (an `Expected`)
names the next message and the reply it will get where its fields alone decide that reply
(the next request of an upload, the next item of a download), so a link can answer before it
parses the message (`gcs.link.endpoint`); `frame_matcher` is the byte-level test for it.

- Upload: validated before anything is sent (`validate_items`; an `InputError` subclass and
  nothing sent). MISSION_COUNT -> the vehicle requests each seq with MISSION_REQUEST_INT or the
  legacy MISSION_REQUEST (ArduPilot) -> we answer each with MISSION_ITEM_INT -> the vehicle's
  MISSION_ACK. ACCEPTED after every seq was requested is success; ACCEPTED earlier is a protocol
  error; any other code is a `MissionRejected` outcome carrying the code and the seq in flight.
  A request for the current seq again re-sends it and counts a retry; a request for an older seq
  re-sends that item (the vehicle drops duplicates); a request for a seq >= count is a protocol
  error, answered with MISSION_ACK INVALID_SEQUENCE so the vehicle goes idle too. Timeouts:
  before the first request, MISSION_COUNT is re-sent; after it, the item last requested is
  re-sent. The vehicle paces an upload (it re-requests lost items itself), so our item timer
  also waits out one vehicle re-request interval; its job is the lost final ACK: re-sending the
  last item makes the vehicle ACK again (docs/reliability.md item 5).
- Download: MISSION_REQUEST_LIST -> MISSION_COUNT -> MISSION_REQUEST_INT for seq 0, 1, ... in
  order, each answered by MISSION_ITEM_INT (or the legacy MISSION_ITEM, converted) -> our
  MISSION_ACK ACCEPTED. Items with the wrong seq are dropped and the expected one re-requested
  (the devguide: "out-of-sequence ... re-requested by the GCS"), except an echo of the item just
  received (a duplicate on the link: our next request is already out). A count of 0 is an empty
  mission (ACKed at once).
- Clear: MISSION_CLEAR_ALL -> MISSION_ACK.
- Timing: every step waits `timeout_s` for its answer, then re-sends (a "retry"); after
  `max_retries` retries without progress (devguide: 5) the operation fails with
  `Outcome.TIMEOUT` and tells the vehicle MISSION_ACK OPERATION_CANCELLED (devguide: "the client
  must cancel the operation and return to an idle state"; MAVSDK just stops). Progress (a new
  seq, a count) resets the step's retry counter. The timeout adapts to the measured round trip
  (RFC 6298's smoothed RTT and variance, Karn's rule: no samples from re-sent messages), with
  the devguide's 1500 ms as the upper bound, so a lost message costs about one round trip
  instead of 1.5 s; `TimeoutPolicy.fixed` gives MAVSDK-style constant timeouts.

`compare_items` is the read-back check (ints exact, lat/lon within 1e-7 deg, floats as float32,
ArduPilot's home at seq 0 and its frame 6 -> 3 reporting understood). `item_to_message` and
`item_from_message` convert between `gcs.mavlink.items.MissionItem` and the wire messages.
`encode_frame` / `decode_frame` pack and parse one MAVLink 2 frame of any message without arrays
or strings (all the mission protocol's) byte for byte as pymavlink does, in a fraction of its
time; they return None for the rest, which pymavlink handles.
"""

from __future__ import annotations

import enum
import logging
import math
import operator
import struct
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar

from pymavlink.dialects.v20 import common as mavlink2

from gcs.core.errors import InputError, OperationError
from gcs.mavlink.ardupilot import stored_item
from gcs.mavlink.items import MissionItem

log = logging.getLogger(__name__)

Send = Callable[[Any], None]

MISSION = 0  # MAV_MISSION_TYPE_MISSION
FENCE = 1  # MAV_MISSION_TYPE_FENCE
RALLY = 2  # MAV_MISSION_TYPE_RALLY
ALL = 255  # MAV_MISSION_TYPE_ALL (MISSION_CLEAR_ALL only)
MISSION_TYPES = (MISSION, FENCE, RALLY)
MISSION_TYPE_NAMES = {MISSION: "mission", FENCE: "fence", RALLY: "rally", ALL: "all"}

MAV_MISSION_ACCEPTED = 0
MAV_MISSION_ERROR = 1
MAV_MISSION_INVALID_SEQUENCE = 13
MAV_MISSION_OPERATION_CANCELLED = 15

MAV_FRAME_MISSION = 2
# Frames whose x/y are latitude/longitude (degE7 in MISSION_ITEM_INT).
GLOBAL_FRAMES = frozenset({0, 3, 5, 6, 10, 11})
# Local frames: MISSION_ITEM_INT carries their x/y as metres * 1e4 (devguide, "Param 5, 6").
LOCAL_FRAMES = frozenset({1, 4, 7, 8, 9, 12, 20, 21})
# The non-INT and INT variant of a global frame mean the same altitude reference; vehicles
# report the one they store (ArduPilot: GLOBAL_RELATIVE_ALT 3 for an uploaded 6; PX4 the _INT
# one), so the read-back treats each pair as one frame.
_FRAME_CANONICAL = {5: 0, 6: 3, 11: 10}

LAT_MAX_E7 = 900_000_000
LON_MAX_E7 = 1_800_000_000
INT32_MIN, INT32_MAX = -(2**31), 2**31 - 1
UINT16_MAX = 65535
FLOAT32_MAX = 3.4028234663852886e38

FLAVOURS = ("px4", "ardupilot")

_MSG_ID_MISSION_REQUEST = mavlink2.MAVLINK_MSG_ID_MISSION_REQUEST
_MSG_ID_MISSION_REQUEST_INT = mavlink2.MAVLINK_MSG_ID_MISSION_REQUEST_INT
_MSG_ID_MISSION_ITEM_INT = mavlink2.MAVLINK_MSG_ID_MISSION_ITEM_INT


# ---- outcomes and the MAV_MISSION_RESULT table ------------------------------------------------


class Outcome(enum.Enum):
    """How an operation ended. Every MAV_MISSION_RESULT error code has its own member."""

    SUCCESS = "success"
    TIMEOUT = "timeout"  # no answer after max_retries re-sends
    CANCELLED = "cancelled"  # we cancelled (`cancel`)
    PROTOCOL_ERROR = "protocol_error"  # the vehicle broke the protocol
    # One per MAV_MISSION_RESULT error code the vehicle can answer with:
    ERROR = "error"
    UNSUPPORTED_FRAME = "unsupported_frame"
    UNSUPPORTED = "unsupported"
    NO_SPACE = "no_space"
    INVALID = "invalid"
    INVALID_PARAM1 = "invalid_param1"
    INVALID_PARAM2 = "invalid_param2"
    INVALID_PARAM3 = "invalid_param3"
    INVALID_PARAM4 = "invalid_param4"
    INVALID_PARAM5_X = "invalid_param5_x"
    INVALID_PARAM6_Y = "invalid_param6_y"
    INVALID_PARAM7 = "invalid_param7"
    INVALID_SEQUENCE = "invalid_sequence"
    DENIED = "denied"
    VEHICLE_CANCELLED = "vehicle_cancelled"  # the vehicle sent OPERATION_CANCELLED
    UNKNOWN_RESULT = "unknown_result"  # a code newer than this table


@dataclass(frozen=True, slots=True)
class ResultInfo:
    """What one MAV_MISSION_RESULT code means to a user, and what to do about it."""

    code: int
    name: str
    outcome: Outcome
    meaning: str
    fix: str


def _info(code: int, outcome: Outcome, meaning: str, fix: str) -> ResultInfo:
    return ResultInfo(code, mavlink2.enums["MAV_MISSION_RESULT"][code].name, outcome, meaning, fix)


#: Every code of common.xml's MAV_MISSION_RESULT (0..15).
MISSION_RESULTS: Mapping[int, ResultInfo] = {
    info.code: info
    for info in (
        _info(0, Outcome.SUCCESS, "accepted", "nothing to fix"),
        _info(
            1,
            Outcome.ERROR,
            "the vehicle reported a generic error",
            "check the vehicle's STATUSTEXT messages for the reason, then retry",
        ),
        _info(
            2,
            Outcome.UNSUPPORTED_FRAME,
            "the vehicle does not support the item's frame",
            "plan the items in MAV_FRAME_GLOBAL_RELATIVE_ALT_INT (6) or a frame it supports",
        ),
        _info(
            3,
            Outcome.UNSUPPORTED,
            "the vehicle does not support this command or mission type",
            "remove the unsupported command, or check the autopilot supports this mission type",
        ),
        _info(
            4,
            Outcome.NO_SPACE,
            "the mission has more items than the vehicle can store",
            "split the mission or reduce the number of items (e.g. fewer observation points)",
        ),
        _info(
            5,
            Outcome.INVALID,
            "one of the item's parameters is invalid",
            "check the item's parameters against the command's definition",
        ),
        _info(
            6, Outcome.INVALID_PARAM1, "param1 of the item is invalid", "fix param1 of that item"
        ),
        _info(
            7,
            Outcome.INVALID_PARAM2,
            "param2 of the item is invalid",
            "fix param2 of that item (e.g. the acceptance radius)",
        ),
        _info(
            8, Outcome.INVALID_PARAM3, "param3 of the item is invalid", "fix param3 of that item"
        ),
        _info(
            9,
            Outcome.INVALID_PARAM4,
            "param4 of the item is invalid",
            "fix param4 of that item (e.g. yaw; NaN means 'keep the default')",
        ),
        _info(
            10,
            Outcome.INVALID_PARAM5_X,
            "x (param5, latitude) of the item is invalid",
            "fix the item's latitude (degrees * 1e7, within +-90 deg)",
        ),
        _info(
            11,
            Outcome.INVALID_PARAM6_Y,
            "y (param6, longitude) of the item is invalid",
            "fix the item's longitude (degrees * 1e7, within +-180 deg)",
        ),
        _info(
            12,
            Outcome.INVALID_PARAM7,
            "z (param7, altitude) of the item is invalid",
            "fix the item's altitude (a finite number of metres the vehicle accepts)",
        ),
        _info(
            13,
            Outcome.INVALID_SEQUENCE,
            "an item arrived or was requested out of sequence",
            "retry the transfer; if it repeats, the link reorders or another GCS interferes",
        ),
        _info(
            14,
            Outcome.DENIED,
            "the vehicle refused the operation (e.g. busy with another GCS)",
            "wait for the other transfer to finish (or the vehicle to leave AUTO), then retry",
        ),
        _info(
            15,
            Outcome.VEHICLE_CANCELLED,
            "the vehicle cancelled the operation",
            "retry; the vehicle gave up waiting (a lossy or interrupted link)",
        ),
    )
}


def result_info(code: int) -> ResultInfo:
    """The table row of a MAV_MISSION_RESULT code (a generic row for unknown codes)."""
    info = MISSION_RESULTS.get(code)
    if info is None:
        return ResultInfo(
            code,
            f"MAV_MISSION_RESULT({code})",
            Outcome.UNKNOWN_RESULT,
            "the vehicle answered with a result code unknown to this GCS",
            "update the GCS or check the autopilot's documentation",
        )
    return info


# ---- errors -----------------------------------------------------------------------------------


class MissionValidationError(InputError):
    """A mission refused before anything was sent (our fault, docs/reliability.md item 7)."""

    def __init__(self, message: str, *, seq: int | None = None, field: str | None = None) -> None:
        super().__init__(message)
        self.seq = seq
        self.field = field


class MissionTransferError(OperationError):
    """A transfer that did not succeed; `result` is the full outcome when there is one."""

    def __init__(self, message: str, *, result: TransferResult | None = None) -> None:
        super().__init__(message)
        self.result = result


class MissionRejected(MissionTransferError):
    """The vehicle answered with a MAV_MISSION_RESULT error code (the peer's verdict)."""

    def __init__(
        self, message: str, *, code: int, seq: int | None, result: TransferResult | None = None
    ) -> None:
        super().__init__(message, result=result)
        self.code = code
        self.seq = seq

    @property
    def code_name(self) -> str:
        """The code's name in common.xml, e.g. ``MAV_MISSION_NO_SPACE``."""
        return result_info(self.code).name

    @property
    def fix(self) -> str:
        """What the user can do about it."""
        return result_info(self.code).fix


class MissionTimeout(MissionTransferError):
    """No answer from the vehicle after the last retry."""


class MissionProtocolError(MissionTransferError):
    """The vehicle broke the mission protocol (the peer's fault)."""


class MissionCancelled(MissionTransferError):
    """The operation was cancelled by us."""


# ---- the outcome ------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class TransferResult:
    """How one operation ended.

    code: the MAV_MISSION_RESULT the vehicle answered with (ACCEPTED on success), or for a
        protocol error the code naming the violation; None for timeouts and our cancel.
    seq: the item in flight when it ended (None before any item).
    items: the downloaded items (downloads only).
    retries: re-sent messages in total; elapsed_s: from `start` to the end.
    srtt_s: the smoothed round-trip time measured (None without a sample).
    """

    operation: str
    mission_type: int
    outcome: Outcome
    message: str
    items: tuple[MissionItem, ...] = ()
    retries: int = 0
    elapsed_s: float = 0.0
    code: int | None = None
    seq: int | None = None
    srtt_s: float | None = None

    @property
    def ok(self) -> bool:
        """True when the operation succeeded."""
        return self.outcome is Outcome.SUCCESS

    @property
    def code_name(self) -> str | None:
        """The name of `code` in common.xml, or None."""
        return None if self.code is None else result_info(self.code).name

    def error(self) -> MissionTransferError | None:
        """The exception describing a failure (None on success)."""
        if self.outcome is Outcome.SUCCESS:
            return None
        if self.outcome is Outcome.TIMEOUT:
            return MissionTimeout(self.message, result=self)
        if self.outcome is Outcome.CANCELLED:
            return MissionCancelled(self.message, result=self)
        if self.outcome is Outcome.PROTOCOL_ERROR:
            return MissionProtocolError(self.message, result=self)
        assert self.code is not None
        return MissionRejected(self.message, code=self.code, seq=self.seq, result=self)

    def raise_for_outcome(self) -> None:
        """Raise `error()` unless the operation succeeded."""
        error = self.error()
        if error is not None:
            raise error


# ---- timing -----------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class TimeoutPolicy:
    """How long a step waits for its answer, and how often it is re-sent.

    The step timeout is RFC 6298's ``srtt + max(margin_s, 4 * rttvar)`` once a round trip was
    measured (`initial_timeout_s` before), times ``backoff ** retries_of_this_step``, clamped to
    [min_timeout_s, max_timeout_s]. Upload item steps add `vehicle_rerequest_s`: the vehicle
    paces an upload and re-requests a lost item itself (devguide: 250 ms for mission items;
    PX4 every 250 ms), and re-sending before its re-request could arrive buys nothing.

    initial_timeout_s: before any sample (MAVSDK's 0.5 s per step).
    max_timeout_s: the upper bound (the devguide's default timeout, 1500 ms).
    max_retries: re-sends of one step before giving up (the devguide's 5).
    adaptive: False for a constant `initial_timeout_s` (see `fixed`).
    """

    initial_timeout_s: float = 0.5
    min_timeout_s: float = 0.05
    max_timeout_s: float = 1.5
    margin_s: float = 0.02
    max_retries: int = 5
    backoff: float = 2.0
    vehicle_rerequest_s: float = 0.25
    adaptive: bool = True

    def __post_init__(self) -> None:
        if not 0.0 < self.min_timeout_s <= self.max_timeout_s:
            raise InputError(
                f"min_timeout_s={self.min_timeout_s} must be > 0 and <= "
                f"max_timeout_s={self.max_timeout_s}"
            )
        if not self.min_timeout_s <= self.initial_timeout_s <= self.max_timeout_s:
            raise InputError(
                f"initial_timeout_s={self.initial_timeout_s} must be within "
                f"[{self.min_timeout_s}, {self.max_timeout_s}]"
            )
        if self.margin_s < 0.0 or self.vehicle_rerequest_s < 0.0:
            raise InputError(
                f"margin_s={self.margin_s} and vehicle_rerequest_s={self.vehicle_rerequest_s} "
                "must be >= 0"
            )
        if not 0 <= self.max_retries <= 100:
            raise InputError(f"max_retries={self.max_retries} must be in [0, 100]")
        if not self.backoff >= 1.0:
            raise InputError(f"backoff={self.backoff} must be >= 1")

    @classmethod
    def fixed(cls, timeout_s: float, max_retries: int = 5) -> TimeoutPolicy:
        """Every step waits exactly `timeout_s` (MAVSDK style: 0.5 s, 5 retries)."""
        return cls(
            initial_timeout_s=timeout_s,
            min_timeout_s=timeout_s,
            max_timeout_s=timeout_s,
            max_retries=max_retries,
            backoff=1.0,
            vehicle_rerequest_s=0.0,
            adaptive=False,
        )

    def step_timeout_s(self, rtt: RttEstimator, retries: int, *, vehicle_paced: bool) -> float:
        """The timeout of a step that has been re-sent `retries` times."""
        base_s = self.initial_timeout_s
        if self.adaptive and rtt.srtt_s is not None:
            base_s = rtt.srtt_s + max(self.margin_s, 4.0 * rtt.rttvar_s)
        if vehicle_paced:
            base_s += self.vehicle_rerequest_s
        base_s *= self.backoff ** min(retries, 32)
        return min(self.max_timeout_s, max(self.min_timeout_s, base_s))


@dataclass(slots=True)
class RttEstimator:
    """Smoothed round-trip time (RFC 6298: alpha 1/8, beta 1/4). Mutable state; pass one
    estimator to consecutive operations with the same vehicle (upload, then its read-back) so
    the second starts with what the first measured."""

    srtt_s: float | None = None
    rttvar_s: float = 0.0
    samples: int = 0

    def add(self, sample_s: float) -> None:
        """Account one round trip (a negative or non-finite sample is ignored)."""
        if not (math.isfinite(sample_s) and sample_s >= 0.0):
            return
        self.samples += 1
        if self.srtt_s is None:
            self.srtt_s, self.rttvar_s = sample_s, sample_s / 2.0
            return
        self.rttvar_s = 0.75 * self.rttvar_s + 0.25 * abs(self.srtt_s - sample_s)
        self.srtt_s = 0.875 * self.srtt_s + 0.125 * sample_s


# ---- wire conversion --------------------------------------------------------------------------


def item_to_message(item: MissionItem, target_system: int, target_component: int) -> Any:
    """The MISSION_ITEM_INT message (pymavlink object) carrying `item`."""
    return mavlink2.MAVLink_mission_item_int_message(
        target_system,
        target_component,
        item.seq,
        item.frame,
        item.command,
        item.current,
        item.autocontinue,
        item.param1,
        item.param2,
        item.param3,
        item.param4,
        item.x,
        item.y,
        item.z,
        item.mission_type,
    )


def _xy_scale(frame: int) -> float:
    """How MISSION_ITEM_INT encodes x/y of a frame given as floats in MISSION_ITEM."""
    if frame in GLOBAL_FRAMES:
        return 1e7  # degrees -> degE7
    if frame in LOCAL_FRAMES:
        return 1e4  # metres -> metres * 1e4 (devguide)
    return 1.0  # MAV_FRAME_MISSION: integer data as-is


def item_from_message(msg: Any) -> MissionItem:
    """A `MissionItem` from a received MISSION_ITEM_INT or legacy MISSION_ITEM.

    Legacy float x/y are scaled as MISSION_ITEM_INT would carry them (``round(deg * 1e7)`` in
    global frames). Raises `MissionProtocolError` when they cannot be represented (NaN, or
    beyond int32).
    """
    x, y = msg.x, msg.y
    if msg.get_type() == "MISSION_ITEM":
        scale = _xy_scale(msg.frame)
        converted = []
        for name, value in (("x", x), ("y", y)):
            scaled = value * scale
            if not math.isfinite(scaled) or not INT32_MIN <= round(scaled) <= INT32_MAX:
                raise MissionProtocolError(
                    f"MISSION_ITEM seq {msg.seq}: {name}={value!r} in frame {msg.frame} cannot "
                    "be represented as a MISSION_ITEM_INT; the vehicle sent a corrupt item"
                )
            converted.append(round(scaled))
        x, y = converted
    return MissionItem(
        seq=int(msg.seq),
        frame=int(msg.frame),
        command=int(msg.command),
        current=int(msg.current),
        autocontinue=int(msg.autocontinue),
        param1=float(msg.param1),
        param2=float(msg.param2),
        param3=float(msg.param3),
        param4=float(msg.param4),
        x=int(x),
        y=int(y),
        z=float(msg.z),
        mission_type=int(getattr(msg, "mission_type", MISSION)),
    )


# ---- frames: a fast codec for the messages without arrays or strings --------------------------

# A MAVLink 2 header after its 0xFD marker: payload length, incompat and compat flags, seq,
# sysid, compid, msgid (24 bits: the low 16, then the high 8).
_V2_HEADER = struct.Struct("<BBBBBBHB")
_CRC = struct.Struct("<H")
_MCRF4XX = getattr(mavlink2, "mcrf4xx", None)  # fastcrc's, when pymavlink found it


def _x25crc(data: bytes) -> int:
    """MAVLink's CRC-16/MCRF4XX of `data` (pymavlink's x25crc class costs an object a call)."""
    if _MCRF4XX is not None:
        return int(_MCRF4XX(data, 0xFFFF))
    return int(mavlink2.x25crc(data).crc)


@dataclass(frozen=True, slots=True)
class _FrameCodec:
    """One message type packed and unpacked in a few calls (pymavlink's general code loops
    over fields and copies buffers, which costs more than the rest of a mission round trip)."""

    cls: Any  # a pymavlink message class
    unpacker: struct.Struct
    values: Callable[[Any], tuple[Any, ...]]  # a message's field values, in wire order
    names: tuple[str, ...]  # the fields in wire order
    crc_extra: bytes
    attributes: Mapping[str, Any]  # what pymavlink's constructor sets besides the fields


def _frame_codec(cls: Any) -> _FrameCodec:
    names = tuple(cls.ordered_fieldnames)
    return _FrameCodec(
        cls,
        cls.unpacker,
        operator.attrgetter(*names),
        names,
        bytes((cls.crc_extra,)),
        {
            "_fieldnames": cls.fieldnames,
            "_type": cls.msgname,
            "_signed": False,
            "_link_id": None,
            "_instances": None,
            "_instance_field": cls.instance_field,
            "_instance_offset": cls.instance_offset,
        },
    )


# Messages with arrays or strings (AUTOPILOT_VERSION, HOME_POSITION, STATUSTEXT, ...) and the
# one-field MISSION_ITEM_REACHED (attrgetter would not give a tuple) stay with pymavlink.
_FRAME_CODECS = {
    msgid: _frame_codec(cls)
    for msgid, cls in mavlink2.mavlink_map.items()
    if len(cls.ordered_fieldnames) >= 2
    and all(n == 1 for n in cls.lengths)
    and "s" not in cls.unpacker.format
}


def decode_frame(data: bytes) -> Any | None:
    """The pymavlink message of `data`, one whole MAVLink 2 frame (signed or not: the caller
    checks signatures), as pymavlink's `decode` makes it; None for the general parser when
    the message has no fast codec or the CRC is wrong."""
    mlen, incompat, compat, seq, sysid, compid, id_low, id_high = _V2_HEADER.unpack_from(data, 1)
    msgid = id_low | id_high << 16
    codec = _FRAME_CODECS.get(msgid)
    if codec is None:
        return None
    end = 10 + mlen
    crc = _x25crc(data[1:end] + codec.crc_extra)
    if crc != data[end] | data[end + 1] << 8:
        return None
    size = codec.unpacker.size
    if mlen >= size:
        values = codec.unpacker.unpack_from(data, 10)
    else:  # MAVLink 2 drops trailing zero bytes
        values = codec.unpacker.unpack(data[10:end] + bytes(size - mlen))
    msg = codec.cls.__new__(codec.cls)
    attributes = msg.__dict__
    attributes.update(codec.attributes)
    attributes.update(zip(codec.names, values, strict=False))  # equal lengths: one Struct
    attributes["_header"] = mavlink2.MAVLink_header(
        msgid, incompat, compat, mlen, seq, sysid, compid
    )
    attributes["_msgbuf"] = bytearray(data)
    attributes["_payload"] = data[10:end]
    attributes["_crc"] = crc
    return msg


def encode_frame(msg: Any, seq: int, sysid: int, compid: int) -> bytes | None:
    """`msg` as an unsigned MAVLink 2 frame, byte for byte as pymavlink packs it; None when the
    message has no fast codec. Out-of-range values raise `struct.error`, as in pymavlink."""
    msgid = msg.get_msgId()  # not msg.id: a field of that name shadows it (COLLISION)
    codec = _FRAME_CODECS.get(msgid)
    if codec is None:
        return None
    payload = codec.unpacker.pack(*codec.values(msg))
    payload = payload.rstrip(b"\x00") or payload[:1]  # MAVLink 2 truncation, >= 1 byte
    header = _V2_HEADER.pack(len(payload), 0, 0, seq, sysid, compid, msgid & 0xFFFF, msgid >> 16)
    crc = _x25crc(header + payload + codec.crc_extra)
    return b"\xfd" + header + payload + _CRC.pack(crc)


@dataclass(frozen=True, slots=True)
class Expected:
    """The message an operation waits for next and the reply that message will get.

    A link may send `reply` as soon as a frame of one of `msg_ids` from the operation's target
    with these `fields` arrives, before it parses the frame; the operation's handling of the
    message then sends the same `reply` object, which the link must not send twice. Operations
    offer this only where those fields alone decide the reply.
    """

    msg_ids: tuple[int, ...]
    fields: tuple[tuple[str, int], ...]  # (field name, value) pairs the message must carry
    reply: Any  # a pymavlink message


# msgid -> field name -> (payload offset, the field's Struct), built on first use.
_FIELD_LAYOUTS: dict[int, dict[str, tuple[int, struct.Struct]]] = {}


def _field_layout(msgid: int) -> dict[str, tuple[int, struct.Struct]]:
    layout = _FIELD_LAYOUTS.get(msgid)
    if layout is None:
        codec = _FRAME_CODECS[msgid]
        layout, offset = {}, 0
        for name, code in zip(codec.names, codec.unpacker.format.lstrip("<"), strict=True):
            field = struct.Struct("<" + code)
            layout[name] = (offset, field)
            offset += field.size
        _FIELD_LAYOUTS[msgid] = layout
    return layout


def _byte_ranges(
    msgid: int, fields: Sequence[tuple[str, int]]
) -> tuple[tuple[int, int, bytes], ...]:
    """`fields` as (start, stop, bytes) slices of a whole frame, adjacent fields merged."""
    layout = _field_layout(msgid)
    pieces = sorted((10 + layout[name][0], layout[name][1].pack(value)) for name, value in fields)
    ranges: list[tuple[int, int, bytes]] = []
    for start, packed in pieces:
        if ranges and ranges[-1][1] == start:
            first, _, joined = ranges.pop()
            start, packed = first, joined + packed
        ranges.append((start, start + len(packed), packed))
    return tuple(ranges)


def frame_matcher(expected: Expected) -> Callable[[bytes], bool]:
    """A test of a datagram: is it exactly one unsigned MAVLink 2 frame, CRC valid, of one of
    `expected.msg_ids`, carrying `expected.fields`? (The sender's ids are the caller's part.)
    Raises `KeyError` for a message or field without a fast codec. Built to be quick: it runs
    before the frame is parsed, on a round trip's critical path."""
    checks = {
        msgid: (
            _FRAME_CODECS[msgid].crc_extra,
            _FRAME_CODECS[msgid].unpacker.size,
            _byte_ranges(msgid, expected.fields),
        )
        for msgid in expected.msg_ids
    }

    def matches(data: bytes) -> bool:
        size = len(data)
        if size < 12 or data[0] != mavlink2.PROTOCOL_MARKER_V2 or data[2]:
            return False  # not MAVLink 2, or signed
        mlen = data[1]
        check = checks.get(data[7] | data[8] << 8 | data[9] << 16)
        if check is None or size != 12 + mlen:
            return False
        crc_extra, full, ranges = check
        end = 10 + mlen
        if _x25crc(data[1:end] + crc_extra) != data[end] | data[end + 1] << 8:
            return False
        if mlen < full:  # MAVLink 2 drops trailing zero bytes
            data = data[:end] + bytes(full - mlen)
        for start, stop, packed in ranges:  # noqa: SIM110 (all() and a generator cost more)
            if data[start:stop] != packed:
                return False
        return True

    return matches


# ---- validation before sending ----------------------------------------------------------------


def _check_int(item: MissionItem, name: str, low: int, high: int, fix: str) -> int:
    value = getattr(item, name)
    try:
        number = operator.index(value)
    except TypeError:
        raise MissionValidationError(
            f"mission item {item.seq}: {name}={value!r} must be an integer; {fix}",
            seq=item.seq,
            field=name,
        ) from None
    if not low <= number <= high:
        raise MissionValidationError(
            f"mission item {item.seq}: {name}={number} must be in [{low}, {high}]; {fix}",
            seq=item.seq,
            field=name,
        )
    return number


def _check_item(item: MissionItem, index: int, mission_type: int) -> None:
    if item.seq != index:
        raise MissionValidationError(
            f"mission item at index {index} has seq={item.seq}; seqs must run 0..n-1 in order "
            "without gaps: renumber the items",
            seq=item.seq,
            field="seq",
        )
    if item.mission_type != mission_type:
        raise MissionValidationError(
            f"mission item {index}: mission_type={item.mission_type} differs from the upload's "
            f"mission_type={mission_type}; upload each mission type separately",
            seq=index,
            field="mission_type",
        )
    frame = _check_int(item, "frame", 0, 255, "use a MAV_FRAME value")
    _check_int(item, "command", 0, UINT16_MAX, "use a MAV_CMD value")
    _check_int(item, "current", 0, 1, "set current=1 on the first item only")
    _check_int(item, "autocontinue", 0, 1, "use 1 to continue to the next item")
    x = _check_int(item, "x", INT32_MIN, INT32_MAX, "x is an int32 (degE7 in global frames)")
    y = _check_int(item, "y", INT32_MIN, INT32_MAX, "y is an int32 (degE7 in global frames)")
    if frame in GLOBAL_FRAMES:
        swapped = " (latitude and longitude swapped?)" if abs(y) <= LAT_MAX_E7 else ""
        if not -LAT_MAX_E7 <= x <= LAT_MAX_E7:
            raise MissionValidationError(
                f"mission item {index}: latitude x={x} ({x / 1e7:.7f} deg) is outside "
                f"[-90, 90] deg{swapped}; fix the item's coordinates",
                seq=index,
                field="x",
            )
        if not -LON_MAX_E7 <= y <= LON_MAX_E7:
            raise MissionValidationError(
                f"mission item {index}: longitude y={y} ({y / 1e7:.7f} deg) is outside "
                "[-180, 180] deg; use longitudes in [-180, 180], not 0-360",
                seq=index,
                field="y",
            )
    for name in ("param1", "param2", "param3", "param4", "z"):
        value = getattr(item, name)
        if not isinstance(value, (int, float)):
            raise MissionValidationError(
                f"mission item {index}: {name}={value!r} must be a number",
                seq=index,
                field=name,
            )
        # NaN is MAVLink's "use the default" for params (e.g. yaw), and param7/z is free data
        # in MAV_FRAME_MISSION; a position's altitude must be a number. Infinity never.
        nan_ok = name != "z" or frame == MAV_FRAME_MISSION
        if math.isnan(value) and nan_ok:
            continue
        if not (math.isfinite(value) and abs(value) <= FLOAT32_MAX):
            raise MissionValidationError(
                f"mission item {index}: {name}={value!r} must be a finite float32"
                f"{' (NaN allowed)' if nan_ok else ''}; fix the item",
                seq=index,
                field=name,
            )


def validate_items(
    items: Sequence[MissionItem],
    mission_type: int = MISSION,
    *,
    capacity_items: int | None = None,
    allow_empty: bool = False,
) -> None:
    """Refuse a mission that must not be sent, with a one-line `MissionValidationError`.

    Checks (docs/reliability.md item 7): not empty (unless `allow_empty`: an empty upload is the
    protocol's way to clear, so it must be asked for), seqs 0..n-1 in order, one mission_type,
    exactly one current item for MISSION (MAVSDK's rule; at most one for FENCE and RALLY, whose
    items have no current), integer fields in their wire ranges, lat/lon within +-90/+-180 deg
    in global frames, no infinities, NaN only in params (and z in MAV_FRAME_MISSION), and the
    count within uint16 and `capacity_items`.
    """
    if mission_type not in MISSION_TYPES:
        raise MissionValidationError(
            f"mission_type={mission_type} must be one of {MISSION_TYPES} (mission, fence, rally)",
            field="mission_type",
        )
    count = len(items)
    if count == 0 and not allow_empty:
        raise MissionValidationError(
            f"the {MISSION_TYPE_NAMES[mission_type]} to upload is empty; an empty upload clears "
            "the vehicle's mission: use Clear, or pass allow_empty=True",
            field="count",
        )
    limit = UINT16_MAX if capacity_items is None else min(capacity_items, UINT16_MAX)
    if count > limit:
        raise MissionValidationError(
            f"the mission has {count} items, more than the vehicle's capacity of {limit}; "
            "split it or reduce the items (e.g. fewer observation points)",
            field="count",
        )
    currents = 0
    for index, item in enumerate(items):
        _check_item(item, index, mission_type)
        currents += item.current
    if count and mission_type == MISSION and currents != 1:
        raise MissionValidationError(
            f"the mission has {currents} items with current=1; exactly one must be current "
            "(normally seq 0)",
            field="current",
        )
    if mission_type != MISSION and currents > 1:
        raise MissionValidationError(
            f"the {MISSION_TYPE_NAMES[mission_type]} has {currents} items with current=1; "
            "at most one may be",
            field="current",
        )


# ---- the state machines -----------------------------------------------------------------------


class UploadStep(enum.Enum):
    """Where an upload is."""

    IDLE = "idle"  # not started
    SEND_COUNT = "send_count"  # MISSION_COUNT sent, waiting for the first request
    SEND_ITEMS = "send_items"  # answering requests
    WAIT_ACK = "wait_ack"  # the last seq was requested, waiting for MISSION_ACK
    DONE = "done"


class DownloadStep(enum.Enum):
    """Where a download is."""

    IDLE = "idle"
    REQUEST_LIST = "request_list"  # MISSION_REQUEST_LIST sent, waiting for MISSION_COUNT
    REQUEST_ITEMS = "request_items"  # requesting items in order
    DONE = "done"


class ClearStep(enum.Enum):
    """Where a clear is."""

    IDLE = "idle"
    CLEAR = "clear"  # MISSION_CLEAR_ALL sent, waiting for MISSION_ACK
    DONE = "done"


class _Transfer:
    """What the three operations share: addressing, timers, retries, the single exit."""

    operation: ClassVar[str] = ""
    # Received message types this operation reacts to -> handler method name.
    _handled: ClassVar[Mapping[str, str]] = {}
    # The mission types this operation accepts.
    _mission_types: ClassVar[tuple[int, ...]] = MISSION_TYPES

    def __init__(
        self,
        target_system: int,
        target_component: int,
        mission_type: int,
        send: Send,
        policy: TimeoutPolicy | None = None,
        *,
        rtt: RttEstimator | None = None,
        source_system: int | None = None,
        source_component: int | None = None,
        on_done: Callable[[TransferResult], None] | None = None,
    ) -> None:
        if mission_type not in self._mission_types:
            raise MissionValidationError(
                f"mission_type={mission_type} must be one of {self._mission_types} to "
                f"{self.operation}",
                field="mission_type",
            )
        for name, value in (
            ("target_system", target_system),
            ("target_component", target_component),
        ):
            if not 0 <= value <= 255:
                raise InputError(f"{name}={value} must be in [0, 255]")
        self.target_system = target_system
        self.target_component = target_component
        self.mission_type = mission_type
        self.policy = policy if policy is not None else TimeoutPolicy()
        self.rtt = rtt if rtt is not None else RttEstimator()
        self._send_callable = send
        self._source = (source_system, source_component)
        self._on_done = on_done
        self._result: TransferResult | None = None
        self._started_s: float | None = None
        self._deadline_s: float | None = None
        self._timeout_s = self.policy.initial_timeout_s
        self._step_retries = 0  # re-sends of the current step (reset on progress)
        self._retries = 0  # re-sends in total
        # When the current step's message went out, while it went out only once: Karn's rule
        # takes RTT samples only from messages that were not re-sent.
        self._sent_once_at_s: float | None = None
        self._handlers = {kind: getattr(self, name) for kind, name in self._handled.items()}
        self._init_state()

    def _init_state(self) -> None:
        """The operation's own starting state (its step, buffers)."""

    # ---- public API ---------------------------------------------------------------------------

    @property
    def done(self) -> bool:
        """True once the operation ended (the result is then set)."""
        return self._result is not None

    @property
    def result(self) -> TransferResult | None:
        """The outcome once `done`, else None."""
        return self._result

    @property
    def retries(self) -> int:
        """Messages re-sent so far."""
        return self._retries

    @property
    def timeout_s(self) -> float:
        """The current step's timeout."""
        return self._timeout_s

    @property
    def deadline_s(self) -> float | None:
        """When `tick` must next be called (None when not running)."""
        return None if self.done else self._deadline_s

    @property
    def progress(self) -> float:
        """0 at the start, 1 when done successfully."""
        raise NotImplementedError

    @property
    def expected(self) -> Expected | None:
        """The next message and its reply, when the reply is certain (see `Expected`)."""
        return None

    def start(self, now_s: float) -> None:
        """Send the first message and start the timer."""
        if self._started_s is not None:
            raise RuntimeError(f"{self.operation} already started: operations are single-use")
        self._started_s = now_s
        log.info(
            "%s of %s to %d/%d started",
            self.operation,
            self._type_name(),
            self.target_system,
            self.target_component,
        )
        self._begin(now_s)

    def handle(self, msg: Any, now_s: float) -> bool:
        """Feed one received message; True when it belonged to this operation."""
        if self._started_s is None or self.done:
            return False
        handler = self._handlers.get(msg.get_type())
        if handler is None or not self._from_target(msg) or not self._addressed_to_us(msg):
            return False
        if not self._type_matches(getattr(msg, "mission_type", MISSION)):
            log.debug(
                "%s: ignoring %s of mission_type %s",
                self.operation,
                msg.get_type(),
                getattr(msg, "mission_type", None),
            )
            return False
        handler(msg, now_s)
        return True

    def tick(self, now_s: float) -> None:
        """Advance the timer: re-send or give up when the step's deadline passed."""
        if self.done or self._deadline_s is None or now_s < self._deadline_s:
            return
        if self._step_retries >= self.policy.max_retries:
            log.warning(
                "%s of %s: no answer after %d retries, giving up",
                self.operation,
                self._type_name(),
                self._step_retries,
            )
            self._fail_timeout(now_s)
            return
        self._retry(now_s)
        log.debug(
            "%s: timeout, re-sent (retry %d of this step)", self.operation, self._step_retries
        )
        self._resend(now_s)

    def cancel(self, now_s: float) -> None:
        """Stop now: tell the vehicle OPERATION_CANCELLED and finish as cancelled."""
        if self.done:
            return
        if self._started_s is None:
            self._started_s = now_s
        else:
            self._send_ack(MAV_MISSION_OPERATION_CANCELLED)
        self._finish(now_s, Outcome.CANCELLED, f"{self.operation} cancelled")

    # ---- for subclasses -----------------------------------------------------------------------

    def _begin(self, now_s: float) -> None:
        raise NotImplementedError

    def _resend(self, now_s: float) -> None:
        """Re-send the current step's message (the retry counters are already updated)."""
        raise NotImplementedError

    def _vehicle_paced(self) -> bool:
        return False

    def _current_seq(self) -> int | None:
        return None

    def _finished_items(self) -> tuple[MissionItem, ...]:
        return ()

    def _type_matches(self, mission_type: int) -> bool:
        return mission_type == self.mission_type

    def _send(self, msg: Any) -> None:
        self._send_callable(msg)

    def _send_ack(self, code: int) -> None:
        self._send(
            mavlink2.MAVLink_mission_ack_message(
                self.target_system, self.target_component, code, self.mission_type
            )
        )

    def _arm(self, now_s: float) -> None:
        """(Re)start the step's timer with the timeout for its retries so far."""
        self._timeout_s = self.policy.step_timeout_s(
            self.rtt, self._step_retries, vehicle_paced=self._vehicle_paced()
        )
        self._deadline_s = now_s + self._timeout_s

    def _sent_first(self, now_s: float) -> None:
        """A step's message went out for the first time: new step, fresh retries and timer."""
        self._step_retries = 0
        self._sent_once_at_s = now_s
        self._arm(now_s)

    def _retry(self, now_s: float) -> None:
        """Count one re-send of the current step and re-arm its (backed-off) timer."""
        self._step_retries += 1
        self._retries += 1
        self._sent_once_at_s = None
        self._arm(now_s)

    def _sample_rtt(self, now_s: float, *, ambiguous_s: float = math.inf) -> None:
        """Account the round trip of the current step's message, if it went out once and the
        answer came before `ambiguous_s` (after which it may answer something else)."""
        if self._sent_once_at_s is not None:
            sample_s = now_s - self._sent_once_at_s
            if sample_s < ambiguous_s:
                self.rtt.add(sample_s)
            self._sent_once_at_s = None

    def _fail_timeout(self, now_s: float) -> None:
        # Devguide: after the retries "the client must cancel the operation and return to an
        # idle state"; the ACK lets a vehicle that is still listening go idle at once.
        self._send_ack(MAV_MISSION_OPERATION_CANCELLED)
        self._finish(
            now_s,
            Outcome.TIMEOUT,
            f"{self.operation} of {self._type_name()} timed out in step {self._step_name()} "
            f"after {self._step_retries} retries ({self._timeout_s:.2f} s timeout): the vehicle "
            f"{self.target_system} stopped answering; check the link and retry",
            seq=self._current_seq(),
        )

    def _fail_rejected(self, now_s: float, code: int) -> None:
        info = result_info(code)
        seq = self._current_seq()
        where = "" if seq is None else f" at item {seq}"
        self._finish(
            now_s,
            info.outcome,
            f"vehicle {self.target_system} rejected the {self.operation} of "
            f"{self._type_name()}{where} with {info.name} ({code}): {info.meaning}; {info.fix}",
            code=code,
            seq=seq,
        )

    def _fail_protocol(
        self, now_s: float, message: str, *, code: int, seq: int | None, ack: int | None
    ) -> None:
        if ack is not None:
            self._send_ack(ack)
        self._finish(
            now_s,
            Outcome.PROTOCOL_ERROR,
            f"{self.operation} of {self._type_name()}: vehicle {self.target_system} "
            f"broke the mission protocol: {message}; retry, and report the autopilot "
            "version if it repeats",
            code=code,
            seq=seq,
        )

    def _finish(
        self,
        now_s: float,
        outcome: Outcome,
        message: str,
        *,
        code: int | None = None,
        seq: int | None = None,
    ) -> None:
        """The one exit: set the result, stop the timer, tell `on_done` (exactly once)."""
        assert self._result is None, "an operation finishes exactly once"
        started_s = self._started_s if self._started_s is not None else now_s
        self._deadline_s = None
        self._mark_done()
        self._result = TransferResult(
            operation=self.operation,
            mission_type=self.mission_type,
            outcome=outcome,
            message=message,
            items=self._finished_items() if outcome is Outcome.SUCCESS else (),
            retries=self._retries,
            elapsed_s=max(0.0, now_s - started_s),
            code=code,
            seq=seq,
            srtt_s=self.rtt.srtt_s,
        )
        level = (
            logging.INFO if outcome in (Outcome.SUCCESS, Outcome.CANCELLED) else (logging.WARNING)
        )
        log.log(
            level,
            "%s of %s to %d/%d: %s (%.2f s, %d retries)",
            self.operation,
            self._type_name(),
            self.target_system,
            self.target_component,
            outcome.value,
            self._result.elapsed_s,
            self._retries,
        )
        if self._on_done is not None:
            self._on_done(self._result)

    def _mark_done(self) -> None:
        raise NotImplementedError

    def _step_name(self) -> str:
        raise NotImplementedError

    # ---- helpers ------------------------------------------------------------------------------

    def _type_name(self) -> str:
        return MISSION_TYPE_NAMES.get(self.mission_type, f"mission_type {self.mission_type}")

    def _from_target(self, msg: Any) -> bool:
        if msg.get_srcSystem() != self.target_system:
            return False
        return self.target_component == 0 or msg.get_srcComponent() == self.target_component

    def _expected_fields(self, seq: int) -> tuple[tuple[str, int], ...] | None:
        """The fields of the next message with `seq` addressed to exactly us (None: our own
        ids are not known, so any target would do and no reply is certain)."""
        system, component = self._source
        if system is None or component is None:
            return None
        return (
            ("seq", seq),
            ("target_system", system),
            ("target_component", component),
            ("mission_type", self.mission_type),
        )

    def _addressed_to_us(self, msg: Any) -> bool:
        """Messages addressed to another GCS are not ours (contention, docs/reliability.md
        item 9)."""
        system, component = self._source
        if system is not None and getattr(msg, "target_system", 0) not in (0, system):
            return False
        return component is None or getattr(msg, "target_component", 0) in (0, component)


class Upload(_Transfer):
    """Upload one mission_type's items (see the module docstring for the protocol)."""

    operation = "upload"
    _handled: ClassVar[Mapping[str, str]] = {
        "MISSION_REQUEST_INT": "_handle_mission_request",
        "MISSION_REQUEST": "_handle_mission_request",  # legacy; ArduPilot asks with it
        "MISSION_ACK": "_handle_mission_ack",
    }

    def __init__(
        self,
        target_system: int,
        target_component: int,
        mission_type: int,
        items: Sequence[MissionItem],
        send: Send,
        policy: TimeoutPolicy | None = None,
        *,
        capacity_items: int | None = None,
        allow_empty: bool = False,
        rtt: RttEstimator | None = None,
        source_system: int | None = None,
        source_component: int | None = None,
        on_done: Callable[[TransferResult], None] | None = None,
    ) -> None:
        """Validate `items` (raises `MissionValidationError`, nothing sent); `start` sends."""
        validate_items(items, mission_type, capacity_items=capacity_items, allow_empty=allow_empty)
        super().__init__(
            target_system,
            target_component,
            mission_type,
            send,
            policy,
            rtt=rtt,
            source_system=source_system,
            source_component=source_component,
            on_done=on_done,
        )
        self.items = tuple(items)
        self.step = UploadStep.IDLE
        self._requested = bytearray(len(self.items))  # seqs requested at least once
        self._n_requested = 0
        self._seq = -1  # the highest seq requested so far: the item in flight
        # The item the vehicle will most likely ask for next, built while it works on this one.
        self._next: tuple[int, Any] | None = None

    @property
    def progress(self) -> float:
        """Items requested so far, the final ACK counting as one more step."""
        if self.step is UploadStep.DONE and self._result is not None and self._result.ok:
            return 1.0
        return self._n_requested / (len(self.items) + 1)

    @property
    def expected(self) -> Expected | None:
        """While items remain: the request for the next seq, answered with that item."""
        ready = self._next
        if ready is None or ready[0] != self._seq + 1 or self.done:
            return None
        if self.step not in (UploadStep.SEND_COUNT, UploadStep.SEND_ITEMS):
            return None
        fields = self._expected_fields(ready[0])
        if fields is None:
            return None
        return Expected((_MSG_ID_MISSION_REQUEST_INT, _MSG_ID_MISSION_REQUEST), fields, ready[1])

    def _begin(self, now_s: float) -> None:
        self.step = UploadStep.SEND_COUNT
        self._send_count()
        self._sent_first(now_s)
        if self.items:
            self._next = (0, self._item_message(0))

    def _send_count(self) -> None:
        self._send(
            mavlink2.MAVLink_mission_count_message(
                self.target_system, self.target_component, len(self.items), self.mission_type
            )
        )

    def _send_item(self, seq: int) -> None:
        ready = self._next
        if ready is not None and ready[0] == seq:
            self._send(ready[1])
        else:
            self._send(self._item_message(seq))

    def _item_message(self, seq: int) -> Any:
        return item_to_message(self.items[seq], self.target_system, self.target_component)

    def _resend(self, now_s: float) -> None:
        if self.step is UploadStep.SEND_COUNT:
            self._send_count()
        else:
            # No request came after our item: re-send it. If only the vehicle's request was
            # lost, it drops the duplicate and re-requests; if it was the last item and the
            # vehicle's ACK was lost, it ACKs again (PX4, MissionStore; docs/reliability.md item 5).
            self._send_item(self._seq)

    def _vehicle_paced(self) -> bool:
        return self.step in (UploadStep.SEND_ITEMS, UploadStep.WAIT_ACK)

    def _ambiguous_s(self) -> float:
        rerequest_s = self.policy.vehicle_rerequest_s
        return rerequest_s if rerequest_s > 0.0 else math.inf

    def _current_seq(self) -> int | None:
        return self._seq if self._seq >= 0 else None

    def _mark_done(self) -> None:
        self.step = UploadStep.DONE

    def _step_name(self) -> str:
        return self.step.value

    def _handle_mission_request(self, msg: Any, now_s: float) -> None:
        seq, count = int(msg.seq), len(self.items)
        if seq >= count:
            # MAVSDK only logs this; answering INVALID_SEQUENCE ends it on both sides now
            # instead of after the vehicle's own timeout (devguide: an error ACK cancels).
            self._fail_protocol(
                now_s,
                f"requested item {seq} of a {count}-item upload",
                code=MAV_MISSION_INVALID_SEQUENCE,
                seq=seq,
                ack=MAV_MISSION_INVALID_SEQUENCE,
            )
            return
        if not self._requested[seq]:
            self._requested[seq] = 1
            self._n_requested += 1
        if seq > self._seq:
            # Answer first: the bookkeeping below overlaps with the vehicle's turn.
            self._send_item(seq)
            if seq == self._seq + 1:
                # MISSION_COUNT or item seq-1 -> this request. A request later than the
                # vehicle's re-request interval may be its re-request after a lost one.
                self._sample_rtt(now_s, ambiguous_s=self._ambiguous_s())
            else:
                # The vehicle owns the order; answer, and let the final ACK check that every
                # item was requested.
                log.warning(
                    "upload: vehicle %d requested item %d after %d (skipped items)",
                    self.target_system,
                    seq,
                    self._seq,
                )
            self._seq = seq
            self.step = UploadStep.WAIT_ACK if seq == count - 1 else UploadStep.SEND_ITEMS
            self._sent_first(now_s)
            if seq + 1 < count:
                self._next = (seq + 1, self._item_message(seq + 1))
            return
        if seq == self._seq:
            # The vehicle did not get our item (or its request was duplicated): a retry.
            if self._step_retries >= self.policy.max_retries:
                log.warning(
                    "upload: item %d requested %d times, giving up", seq, self._step_retries + 1
                )
                self._fail_timeout(now_s)
                return
            self._retry(now_s)
        else:
            # An older seq (a stale or reordered request): answer it, the vehicle drops
            # duplicates; it counts as a re-send but not against the current step.
            self._retries += 1
            log.debug("upload: stale request for item %d (in flight: %d)", seq, self._seq)
        self._send_item(seq)

    def _handle_mission_ack(self, msg: Any, now_s: float) -> None:
        code = int(msg.type)
        if code != MAV_MISSION_ACCEPTED:
            self._fail_rejected(now_s, code)
            return
        if self._n_requested == len(self.items):
            self._sample_rtt(now_s)
            self._finish(
                now_s,
                Outcome.SUCCESS,
                f"uploaded {len(self.items)} {self._type_name()} items to vehicle "
                f"{self.target_system}",
                code=MAV_MISSION_ACCEPTED,
            )
            return
        missing = self._requested.find(0)
        self._fail_protocol(
            now_s,
            f"MISSION_ACK ACCEPTED before item {missing} of {len(self.items)} was requested",
            code=MAV_MISSION_ACCEPTED,
            seq=missing,
            ack=None,
        )


class Download(_Transfer):
    """Download one mission_type's items (see the module docstring for the protocol)."""

    operation = "download"
    _handled: ClassVar[Mapping[str, str]] = {
        "MISSION_COUNT": "_handle_mission_count",
        "MISSION_ITEM_INT": "_handle_mission_item",
        "MISSION_ITEM": "_handle_mission_item",  # legacy, converted
        "MISSION_ACK": "_handle_mission_ack",
    }

    def _init_state(self) -> None:
        """`start` sends MISSION_REQUEST_LIST; `result.items` holds the mission when done."""
        self.step = DownloadStep.IDLE
        self._count: int | None = None
        self._items: list[MissionItem] = []
        self._request: tuple[int, Any] | None = None  # the last request built, kept to re-send
        #: Called with each new item once the next is asked for (or the download is done).
        self.on_item: Callable[[MissionItem], None] | None = None

    @property
    def expected(self) -> Expected | None:
        """While more than one item remains: the item asked for, answered with the next
        request (MISSION_ITEM_INT only: a legacy MISSION_ITEM may not convert)."""
        if self.step is not DownloadStep.REQUEST_ITEMS or self.done or self._count is None:
            return None
        seq = len(self._items)
        fields = self._expected_fields(seq)
        if seq + 1 >= self._count or fields is None:
            return None
        return Expected((_MSG_ID_MISSION_ITEM_INT,), fields, self._request_for(seq + 1))

    @property
    def progress(self) -> float:
        """Items received over the count (0 before the count is known)."""
        if self._result is not None and self._result.ok:
            return 1.0
        return 0.0 if not self._count else len(self._items) / self._count

    def _begin(self, now_s: float) -> None:
        self.step = DownloadStep.REQUEST_LIST
        self._send_request_list()
        self._sent_first(now_s)

    def _send_request_list(self) -> None:
        self._send(
            mavlink2.MAVLink_mission_request_list_message(
                self.target_system, self.target_component, self.mission_type
            )
        )

    def _request_for(self, seq: int) -> Any:
        """The MISSION_REQUEST_INT for `seq`, one object per seq (see `expected`)."""
        if self._request is None or self._request[0] != seq:
            message = mavlink2.MAVLink_mission_request_int_message(
                self.target_system, self.target_component, seq, self.mission_type
            )
            self._request = (seq, message)
        return self._request[1]

    def _request_next(self) -> None:
        self._send(self._request_for(len(self._items)))

    def _resend(self, now_s: float) -> None:
        if self.step is DownloadStep.REQUEST_LIST:
            self._send_request_list()
        else:
            self._request_next()

    def _current_seq(self) -> int | None:
        return len(self._items) if self.step is DownloadStep.REQUEST_ITEMS else None

    def _finished_items(self) -> tuple[MissionItem, ...]:
        return tuple(self._items)

    def _mark_done(self) -> None:
        self.step = DownloadStep.DONE

    def _step_name(self) -> str:
        return self.step.value

    def _succeed(self, now_s: float) -> None:
        # Devguide: the receiving side sends the final ACCEPTED; nothing comes back after it.
        self._send_ack(MAV_MISSION_ACCEPTED)
        self._finish(
            now_s,
            Outcome.SUCCESS,
            f"downloaded {len(self._items)} {self._type_name()} items from vehicle "
            f"{self.target_system}",
            code=MAV_MISSION_ACCEPTED,
        )

    def _handle_mission_count(self, msg: Any, now_s: float) -> None:
        count = int(msg.count)
        if self.step is DownloadStep.REQUEST_ITEMS:
            if count != self._count:
                # Two answers to our REQUEST_LISTs disagree: the mission changed under us.
                self._fail_protocol(
                    now_s,
                    f"MISSION_COUNT changed from {self._count} to {count} during the "
                    "download (the mission changed)",
                    code=MAV_MISSION_ERROR,
                    seq=len(self._items),
                    ack=MAV_MISSION_OPERATION_CANCELLED,
                )
            else:
                log.debug("download: duplicate MISSION_COUNT %d ignored", count)
            return
        self._sample_rtt(now_s)
        self._count = count
        if count == 0:
            self._succeed(now_s)
            return
        self.step = DownloadStep.REQUEST_ITEMS
        self._request_next()
        self._sent_first(now_s)

    def _handle_mission_item(self, msg: Any, now_s: float) -> None:
        if self.step is not DownloadStep.REQUEST_ITEMS:
            log.warning(
                "download: unsolicited %s seq %s before MISSION_COUNT ignored",
                msg.get_type(),
                msg.seq,
            )
            return
        assert self._count is not None
        seq, expected = int(msg.seq), len(self._items)
        if seq != expected:
            if seq == expected - 1:
                log.debug("download: duplicate of item %d dropped", seq)  # our request is out
                return
            log.warning(
                "download: item %d received while expecting %d: dropped, re-requested",
                seq,
                expected,
            )
            if self._step_retries >= self.policy.max_retries:
                self._fail_timeout(now_s)
                return
            self._retry(now_s)
            self._request_next()
            return
        try:
            item = item_from_message(msg)
        except MissionProtocolError as error:
            self._fail_protocol(
                now_s,
                str(error),
                code=MAV_MISSION_ERROR,
                seq=seq,
                ack=MAV_MISSION_OPERATION_CANCELLED,
            )
            return
        self._items.append(item)
        if len(self._items) == self._count:
            self._sample_rtt(now_s)
            self._succeed(now_s)
        else:
            self._request_next()  # first: the bookkeeping below overlaps with the vehicle's turn
            self._sample_rtt(now_s)
            self._sent_first(now_s)
        if self.on_item is not None:
            self.on_item(item)

    def _handle_mission_ack(self, msg: Any, now_s: float) -> None:
        code = int(msg.type)
        if code == MAV_MISSION_ACCEPTED:
            # E.g. the vehicle's repeated final ACK of the upload just before this read-back.
            log.debug("download: stray MISSION_ACK ACCEPTED ignored")
            return
        self._fail_rejected(now_s, code)


class Clear(_Transfer):
    """Clear one mission_type, or ALL (255), on the vehicle."""

    operation = "clear"
    _handled: ClassVar[Mapping[str, str]] = {"MISSION_ACK": "_handle_mission_ack"}
    _mission_types: ClassVar[tuple[int, ...]] = (*MISSION_TYPES, ALL)

    def _init_state(self) -> None:
        """`start` sends MISSION_CLEAR_ALL."""
        self.step = ClearStep.IDLE

    @property
    def progress(self) -> float:
        """0 until the vehicle ACKed, then 1."""
        return 1.0 if self._result is not None and self._result.ok else 0.0

    def cancel(self, now_s: float) -> None:
        """Stop waiting (there is nothing to cancel on the vehicle: MISSION_CLEAR_ALL is one
        message, so no ACK is sent)."""
        if self.done:
            return
        if self._started_s is None:
            self._started_s = now_s
        self._finish(now_s, Outcome.CANCELLED, "clear cancelled")

    def _begin(self, now_s: float) -> None:
        self.step = ClearStep.CLEAR
        self._send_clear()
        self._sent_first(now_s)

    def _send_clear(self) -> None:
        self._send(
            mavlink2.MAVLink_mission_clear_all_message(
                self.target_system, self.target_component, self.mission_type
            )
        )

    def _resend(self, now_s: float) -> None:
        self._send_clear()

    def _type_matches(self, mission_type: int) -> bool:
        return self.mission_type == ALL or mission_type == self.mission_type

    def _mark_done(self) -> None:
        self.step = ClearStep.DONE

    def _step_name(self) -> str:
        return self.step.value

    def _handle_mission_ack(self, msg: Any, now_s: float) -> None:
        code = int(msg.type)
        if code != MAV_MISSION_ACCEPTED:
            self._fail_rejected(now_s, code)
            return
        self._sample_rtt(now_s)
        self._finish(
            now_s,
            Outcome.SUCCESS,
            f"cleared the {self._type_name()} on vehicle {self.target_system}",
            code=MAV_MISSION_ACCEPTED,
        )


# ---- read-back comparison ---------------------------------------------------------------------

_INT_FIELDS = ("seq", "frame", "command", "autocontinue", "mission_type")
_FLOAT_FIELDS = ("param1", "param2", "param3", "param4", "z")

#: Extra absolute tolerance per float field and flavour, on top of float32 rounding. None is
#: needed: ArduPilot's storage (integer centimetres, 16-bit params) is modelled exactly by
#: `gcs.mavlink.ardupilot.stored_item`.
FLOAT_TOLERANCES: Mapping[str, Mapping[str, float]] = {
    "px4": {},
    "ardupilot": {},
}


_FLOAT32 = struct.Struct("<f")


def _float32(value: float) -> float:
    """`value` rounded to float32 as on the wire, saturating to +-inf like a C cast."""
    if not math.isfinite(value):
        return value
    try:
        rounded: float = _FLOAT32.unpack(_FLOAT32.pack(value))[0]
    except OverflowError:
        return math.copysign(math.inf, value)
    return rounded


def _float_matches(sent: float, got: float, tolerance: float) -> bool:
    if math.isnan(sent) or math.isnan(got):
        return math.isnan(sent) and math.isnan(got)  # NaN == NaN: "default" survives a trip
    sent32, got32 = _float32(sent), _float32(got)
    if sent32 == got32:
        return True
    if math.isinf(sent32) or math.isinf(got32):
        return False
    # One float32 ulp either way (a vehicle may compute the value it reports) plus the field's
    # tolerance for vehicles that round.
    ulp = math.ulp(abs(sent32)) * 2**29  # float64 ulp -> float32 ulp (52 - 23 bits)
    return abs(sent32 - got32) <= tolerance + ulp


def compare_items(
    uploaded: Sequence[MissionItem],
    downloaded: Sequence[MissionItem],
    *,
    flavour: str = "px4",
    tolerances: Mapping[str, float] | None = None,
) -> list[str]:
    """One line per difference between what was uploaded and what the vehicle reports.

    Empty when the read-back verifies. Integer fields must match exactly (frames up to their
    INT/non-INT variant, see `_FRAME_CANONICAL`); x/y within 1 (1e-7 deg) in global frames and
    exactly otherwise; float fields after float32 rounding (params travel as float32), within
    one float32 ulp plus `tolerances` (default `FLOAT_TOLERANCES[flavour]`); NaN matches NaN.
    `current` is not compared: it is the vehicle's execution state, not mission content. In the
    ardupilot flavour each uploaded item is first turned into what ArduCopter stores and reads
    back (`gcs.mavlink.ardupilot.stored_item`: 16-bit params, dropped fields, frame 0 without a
    position), and seq 0 of a MISSION is home, which the vehicle replaces with its own, so it
    is skipped.
    """
    check = ReadBack(uploaded, flavour=flavour, tolerances=tolerances)
    for got in downloaded:
        check.add(got)
    return check.problems()


class ReadBack:
    """`compare_items` fed one downloaded item at a time, in seq order, so a download can check
    each item while the vehicle sends the next (`Download.on_item`)."""

    def __init__(
        self,
        uploaded: Sequence[MissionItem],
        *,
        flavour: str = "px4",
        tolerances: Mapping[str, float] | None = None,
    ) -> None:
        if flavour not in FLAVOURS:
            raise InputError(f"flavour={flavour!r} must be one of {FLAVOURS}")
        self._uploaded = (
            [stored_item(item) for item in uploaded] if flavour == "ardupilot" else uploaded
        )
        # ArduPilot's seq 0 of a MISSION is home, which the vehicle replaces with its own.
        self._skip_first = (
            flavour == "ardupilot" and bool(uploaded) and (uploaded[0].mission_type == MISSION)
        )
        self._limits = dict(FLOAT_TOLERANCES[flavour]) if tolerances is None else dict(tolerances)
        self._problems: list[str] = []
        self._seen = 0

    def add(self, got: MissionItem) -> None:
        """Check the next downloaded item."""
        index = self._seen
        self._seen += 1
        if index < len(self._uploaded) and not (index == 0 and self._skip_first):
            self._problems.extend(_compare_item(index, self._uploaded[index], got, self._limits))

    def problems(self) -> list[str]:
        """One line per difference among the items added so far, the count's first."""
        if self._seen == len(self._uploaded):
            return list(self._problems)
        count = f"count: uploaded {len(self._uploaded)} items, the vehicle has {self._seen}"
        return [count, *self._problems]


def _compare_item(
    index: int, sent: MissionItem, got: MissionItem, limits: Mapping[str, float]
) -> list[str]:
    problems: list[str] = []

    def differ(name: str, a: object, b: object, note: str = "") -> None:
        problems.append(f"item {index}: {name} uploaded {a!r}, vehicle has {b!r}{note}")

    for name in _INT_FIELDS:
        a, b = getattr(sent, name), getattr(got, name)
        if name == "frame":
            a_c, b_c = _FRAME_CANONICAL.get(a, a), _FRAME_CANONICAL.get(b, b)
            if a_c != b_c:
                differ(name, a, b)
        elif a != b:
            differ(name, a, b)
    tolerance_e7 = 1 if _FRAME_CANONICAL.get(sent.frame, sent.frame) in GLOBAL_FRAMES else 0
    for name in ("x", "y"):
        a, b = getattr(sent, name), getattr(got, name)
        if abs(a - b) > tolerance_e7:
            differ(name, a, b, f" (tolerance {tolerance_e7})")
    for name in _FLOAT_FIELDS:
        a, b = getattr(sent, name), getattr(got, name)
        if not _float_matches(a, b, limits.get(name, 0.0)):
            differ(name, a, b)
    return problems


__all__ = [
    "ALL",
    "FENCE",
    "FLOAT_TOLERANCES",
    "MISSION",
    "MISSION_RESULTS",
    "RALLY",
    "Clear",
    "ClearStep",
    "Download",
    "DownloadStep",
    "Expected",
    "MissionCancelled",
    "MissionProtocolError",
    "MissionRejected",
    "MissionTimeout",
    "MissionTransferError",
    "MissionValidationError",
    "Outcome",
    "ReadBack",
    "ResultInfo",
    "RttEstimator",
    "TimeoutPolicy",
    "TransferResult",
    "Upload",
    "UploadStep",
    "compare_items",
    "decode_frame",
    "encode_frame",
    "frame_matcher",
    "item_from_message",
    "item_to_message",
    "result_info",
    "validate_items",
]
