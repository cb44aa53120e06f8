"""The vehicle side of the MAVLink mission protocol (https://mavlink.io/en/services/mission.html).

Contract
--------
`MissionStore` keeps one mission per mission_type (MISSION 0, FENCE 1, RALLY 2) and serves the
protocol to ground stations. It is sans-I/O: it is fed received pymavlink messages and the sim
time `now_s` (`handle`, `tick`) and emits pymavlink message objects through `send`; it never
reads a clock or a socket.

- At most one transfer (upload or download) runs at a time; its partner is the (sysid, compid)
  that started it. The partner may supersede it: a new MISSION_COUNT restarts an upload (that is
  how clients retry), any starting message ends a download (downloads are read-only). Anyone else
  trying to start a transfer or clear gets MISSION_ACK DENIED and the running transfer continues
  (docs/reliability.md item 9). MISSION_REQUEST_LIST and MISSION_CLEAR_ALL during an upload are
  DENIED whoever sends them.
- Upload: MISSION_COUNT, then the vehicle requests items in order (MISSION_REQUEST_INT in the px4
  flavour, the legacy MISSION_REQUEST in the ardupilot flavour), re-requests the expected item
  every `rerequest_interval_s` while nothing useful arrives, drops duplicate and out-of-order
  items (re-requesting the expected one, except after a mere echo of the item just accepted)
  and answers the last item with MISSION_ACK ACCEPTED, again if that item comes again. An
  invalid item ends the upload with its MAV_MISSION_* code. Without progress for
  `abort_after_s` the upload self-cancels (MISSION_ACK OPERATION_CANCELLED to the partner, as
  ArduPilot sends; PX4 only logs).
- px4 flavour: atomic double buffer; the previous mission stays active until the last item of
  the new one arrived (PX4 mavlink_mission). ardupilot flavour: not atomic, as ArduCopter:
  MISSION_COUNT truncates the active mission to `count` items and every received item replaces
  its slot at once, so an interrupted upload leaves new[:k] + old[k:count]. For mission_type
  MISSION, seq 0 is home: the uploaded item 0 is stored but never validated, and `items()` and
  downloads show the current home (from `home`) there instead; the mission always has home.
- Download: MISSION_REQUEST_LIST -> MISSION_COUNT; MISSION_REQUEST_INT and legacy
  MISSION_REQUEST are answered with MISSION_ITEM_INT (item 19) whenever no upload runs (as
  ArduPilot); the partner's MISSION_ACK ends the download, silence for `abort_after_s` too.
- MISSION_CLEAR_ALL (a type, or ALL) empties missions and ACKs ACCEPTED; MISSION_SET_CURRENT
  with a seq inside the MISSION calls `on_set_current` (the autopilot answers MISSION_CURRENT).
- `on_mission_changed(type)` fires when the active mission of a type changed: the px4 swap,
  a clear, and in the ardupilot flavour also the truncation at MISSION_COUNT and the end of
  every upload (its items were written in place meanwhile).
- Every transfer ends in `_end_transfer`, which sends the final ACK (if any), swaps the buffer,
  counts the outcome (`counters["uploads_ok"]`, ...) and reports the changed mission.
- `mission_id` is a CRC-32 of the active mission's packed items (the MISSION_ACK opaque_id where
  the codec has that MAVLink 2 extension; pymavlink 2.4.50 does not, so it is then not sent).
"""

from __future__ import annotations

import enum
import logging
import math
import struct
import zlib
from collections.abc import Callable
from dataclasses import astuple, dataclass, field, replace
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

from sitl_harness import ap_storage

log = logging.getLogger(__name__)

FLAVOURS = ("px4", "ardupilot")

MISSION = mavlink2.MAV_MISSION_TYPE_MISSION
FENCE = mavlink2.MAV_MISSION_TYPE_FENCE
RALLY = mavlink2.MAV_MISSION_TYPE_RALLY
ALL = mavlink2.MAV_MISSION_TYPE_ALL
MISSION_TYPES = (MISSION, FENCE, RALLY)

# Frames whose x/y are latitude/longitude (in MISSION_ITEM_INT: degE7).
GLOBAL_FRAMES = frozenset(
    {
        mavlink2.MAV_FRAME_GLOBAL,
        mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT,
        mavlink2.MAV_FRAME_GLOBAL_INT,
        mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    }
)
# The kinematic simulator has no terrain model and flies no local-frame missions (PX4 rejects
# those frames with UNSUPPORTED_FRAME too); MAV_FRAME_MISSION carries DO_ commands.
SUPPORTED_FRAMES = GLOBAL_FRAMES | {mavlink2.MAV_FRAME_MISSION}

LAT_MAX_E7 = 900_000_000
LON_MAX_E7 = 1_800_000_000
INT32_MAX = 2**31 - 1

# MAVLink 2 extension fields that newer codecs have (MISSION_ACK/MISSION_COUNT.opaque_id).
_ACK_HAS_OPAQUE_ID = "opaque_id" in mavlink2.MAVLink_mission_ack_message.fieldnames
_COUNT_HAS_OPAQUE_ID = "opaque_id" in mavlink2.MAVLink_mission_count_message.fieldnames

# Wire layout of MISSION_ITEM_INT fields hashed for mission_id (floats as float32, as sent).
_ITEM_STRUCT = struct.Struct("<HBHBBffffiifB")

Partner = tuple[int, int]


@dataclass(frozen=True, slots=True)
class StoredItem:
    """One mission item as the vehicle keeps it (the MISSION_ITEM_INT fields).

    x, y: degE7 in global frames; z: metres (frame-dependent reference).
    """

    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int
    y: int
    z: float
    mission_type: int

    def message(self, target_system: int, target_component: int) -> Any:
        """The MISSION_ITEM_INT message (pymavlink object) carrying this item."""
        return mavlink2.MAVLink_mission_item_int_message(
            target_system, target_component, *astuple(self)
        )

    def packed(self) -> bytes:
        """The item's fields packed as on the wire (little-endian, floats as float32)."""
        return _ITEM_STRUCT.pack(
            self.seq,
            self.frame,
            self.command,
            self.current,
            self.autocontinue,
            self.param1,
            self.param2,
            self.param3,
            self.param4,
            self.x,
            self.y,
            self.z,
            self.mission_type,
        )


@dataclass(frozen=True, slots=True)
class MissionStoreConfig:
    """Settings of the vehicle's mission server.

    flavour: "px4" (atomic, MISSION_REQUEST_INT) or "ardupilot" (non-atomic, seq 0 is home,
        legacy MISSION_REQUEST).
    capacity_items: items per mission_type; a larger MISSION_COUNT gets NO_SPACE.
    rerequest_interval_s: re-request a missing item after this long (PX4: 250 ms).
    abort_after_s: a transfer self-cancels after this much time without progress
        (PX4 5 s, ArduPilot 8 s; `for_flavour` gives the flavour's default).
    ready_after_s: a MISSION_COUNT before this sim time (since boot) gets NO_SPACE, as an
        ArduCopter whose storage is not ready yet (its SITL: "for a few seconds" after boot;
        `for_flavour`: 2 s for ardupilot).
    """

    flavour: str = "px4"
    capacity_items: int = 1000
    rerequest_interval_s: float = 0.25
    abort_after_s: float = 5.0
    ready_after_s: float = 0.0

    def __post_init__(self) -> None:
        if self.flavour not in FLAVOURS:
            raise ValueError(f"flavour={self.flavour!r} must be one of {FLAVOURS}")
        if not 1 <= self.capacity_items <= 65535:
            raise ValueError(
                f"capacity_items={self.capacity_items} must be in [1, 65535] "
                "(MISSION_COUNT.count is a uint16)"
            )
        if not 0.0 < self.rerequest_interval_s < self.abort_after_s:
            raise ValueError(
                f"rerequest_interval_s={self.rerequest_interval_s} must be > 0 and below "
                f"abort_after_s={self.abort_after_s}"
            )

    @classmethod
    def for_flavour(cls, flavour: str, **changes: Any) -> MissionStoreConfig:
        """The flavour's defaults (abort after 5 s for px4, 8 s for ardupilot), then `changes`."""
        # PX4 mavlink_mission aborts after 5 s; ArduPilot's MissionItemProtocol after 8 s.
        abort_after_s = 8.0 if flavour == "ardupilot" else 5.0
        ready_after_s = 2.0 if flavour == "ardupilot" else 0.0
        return replace(
            cls(flavour=flavour, abort_after_s=abort_after_s, ready_after_s=ready_after_s),
            **changes,
        )


class State(enum.Enum):
    """What the store is doing."""

    IDLE = "idle"
    RECEIVING = "receiving"  # an upload from the partner
    SENDING = "sending"  # a download to the partner


class Outcome(enum.Enum):
    """How a transfer ended; the value names the counter (`uploads_<value>`)."""

    OK = "ok"
    FAILED = "failed"  # an invalid item or request: the partner got the error code
    CANCELLED = "cancelled"  # the partner sent a MISSION_ACK that was not ACCEPTED
    TIMED_OUT = "timed_out"  # no progress for abort_after_s
    RESTARTED = "restarted"  # superseded by the partner's next transfer


@dataclass(slots=True)
class _Transfer:
    """The one running transfer (mutable, private)."""

    state: State
    partner: Partner
    mission_type: int
    count: int
    last_progress_s: float
    last_request_s: float
    next_seq: int = 0  # upload: the seq expected next
    buffer: list[StoredItem] = field(default_factory=list)  # px4 upload: the inactive buffer
    snapshot: tuple[StoredItem, ...] = ()  # download: what is being sent


_COUNTER_NAMES = (
    *(f"{kind}_{outcome.value}" for kind in ("uploads", "downloads") for outcome in Outcome),
    "rerequests",
    "dropped_duplicates",
    "dropped_out_of_order",
    "denied_busy",
    "items_served",
    "duplicate_final_acks",
    "ignored",
    "clears",
    "set_current",
    "rejected",
)


class MissionStore:
    """The vehicle's mission server: see the module docstring for the contract."""

    def __init__(
        self,
        config: MissionStoreConfig,
        *,
        sysid: int,
        compid: int,
        send: Callable[[Any], None],
        home: Callable[[], tuple[int, int, float]],
        on_set_current: Callable[[int], bool] | None = None,
        on_mission_changed: Callable[[int], None] | None = None,
    ) -> None:
        """`home` returns (lat_e7, lon_e7, alt_m AMSL); `send` gets pymavlink message objects."""
        self.config = config
        self.sysid = sysid
        self.compid = compid
        self._send = send
        self._home = home
        self._on_set_current = on_set_current
        self._on_mission_changed = on_mission_changed
        self._active: dict[int, list[StoredItem]] = {t: [] for t in MISSION_TYPES}
        self._cache: dict[int, tuple[StoredItem, ...]] = {}
        self._id_cache: dict[int, int] = {}
        self._transfer: _Transfer | None = None
        # (partner, mission_type, last item) of the last completed upload: its last item may
        # come again when our ACK was lost, and must be ACCEPTED again (item 5).
        self._last_upload: tuple[Partner, int, StoredItem] | None = None
        self.counters: dict[str, int] = dict.fromkeys(_COUNTER_NAMES, 0)
        self._handlers: dict[str, Callable[[Any, Partner, float], None]] = {
            "MISSION_COUNT": self._handle_mission_count,
            "MISSION_ITEM_INT": self._handle_mission_item_int,
            "MISSION_ITEM": self._handle_mission_item,
            "MISSION_REQUEST_LIST": self._handle_mission_request_list,
            "MISSION_REQUEST_INT": self._handle_mission_request_int,
            "MISSION_REQUEST": self._handle_mission_request_int,
            "MISSION_ACK": self._handle_mission_ack,
            "MISSION_CLEAR_ALL": self._handle_mission_clear_all,
            "MISSION_SET_CURRENT": self._handle_mission_set_current,
        }

    # ---- public API -------------------------------------------------------------------------

    @property
    def state(self) -> State:
        """IDLE, RECEIVING (upload) or SENDING (download)."""
        return State.IDLE if self._transfer is None else self._transfer.state

    @property
    def busy(self) -> bool:
        """True while an upload or download is in progress."""
        return self._transfer is not None

    def items(self, mission_type: int = MISSION) -> tuple[StoredItem, ...]:
        """The active mission of that type as the executor should fly it.

        In the ardupilot flavour the MISSION type always starts with the current home at index 0
        (so an empty mission is `(home,)`); in px4 an empty mission is `()`.
        """
        if mission_type not in MISSION_TYPES:
            return ()
        if self._home_at_zero(mission_type):
            home = self._home_item()
            cached = self._cache.get(mission_type)
            if cached is None or cached[0] != home:
                cached = (home, *self._active[mission_type][1:])
                self._cache[mission_type] = cached
            return cached
        cached = self._cache.get(mission_type)
        if cached is None:
            cached = tuple(self._active[mission_type])
            self._cache[mission_type] = cached
        return cached

    def mission_id(self, mission_type: int = MISSION) -> int:
        """uint32 id of the active mission: CRC-32 over (type, count, packed items).

        In the ardupilot flavour item 0 is hashed as uploaded, so moving home keeps the id.
        """
        if mission_type not in MISSION_TYPES:
            return 0
        cached = self._id_cache.get(mission_type)
        if cached is None:
            stored = self._active[mission_type]
            crc = zlib.crc32(struct.pack("<BH", mission_type, len(stored)))
            for item in stored:
                crc = zlib.crc32(item.packed(), crc)
            cached = crc & 0xFFFFFFFF
            self._id_cache[mission_type] = cached
        return cached

    def handle(self, msg: Any, now_s: float) -> bool:
        """Feed one received message; True when it was a mission message addressed to us."""
        handler = self._handlers.get(msg.get_type())
        if handler is None or not self._addressed_to_us(msg):
            return False
        self._expire(now_s)
        handler(msg, (msg.get_srcSystem(), msg.get_srcComponent()), now_s)
        return True

    def tick(self, now_s: float) -> None:
        """Advance timers: self-cancel a stalled transfer, re-request a missing item."""
        self._expire(now_s)
        t = self._transfer
        if (
            t is not None
            and t.state is State.RECEIVING
            and now_s - t.last_request_s >= self.config.rerequest_interval_s
        ):
            self.counters["rerequests"] += 1
            self._request_next(now_s)

    # ---- handlers, one per packet ------------------------------------------------------------

    def _handle_mission_count(self, msg: Any, sender: Partner, now_s: float) -> None:
        mission_type, count = msg.mission_type, msg.count
        t = self._transfer
        if t is not None and sender != t.partner:
            self._deny_busy(sender, mission_type)
            return
        if mission_type not in MISSION_TYPES:
            self._ack(sender, mavlink2.MAV_MISSION_UNSUPPORTED, mission_type)
            return
        if now_s < self.config.ready_after_s:
            log.warning("MISSION_COUNT at %.1f s, storage not ready: NO_SPACE", now_s)
            self.counters["rejected"] += 1
            self._ack(sender, mavlink2.MAV_MISSION_NO_SPACE, mission_type)
            return
        if count > self.config.capacity_items:
            log.warning(
                "MISSION_COUNT %d > capacity %d: NO_SPACE", count, self.config.capacity_items
            )
            self.counters["rejected"] += 1
            self._ack(sender, mavlink2.MAV_MISSION_NO_SPACE, mission_type)
            return
        if t is not None:
            self._end_transfer(Outcome.RESTARTED, ack=None)
        self._last_upload = None
        if count == 0:
            # An empty upload is how clients clear a mission; ACK it at once.
            self._replace_active(mission_type, [])
            self._ack(
                sender, mavlink2.MAV_MISSION_ACCEPTED, mission_type, self.mission_id(mission_type)
            )
            self.counters["uploads_ok"] += 1
            return
        log.info("upload of %d items (type %d) from %s started", count, mission_type, sender)
        self._transfer = _Transfer(
            State.RECEIVING,
            sender,
            mission_type,
            count,
            last_progress_s=now_s,
            last_request_s=now_s,
        )
        if self.config.flavour == "ardupilot":
            # ArduCopter truncates on MISSION_COUNT: the change is live from here on.
            self._replace_active(mission_type, self._active[mission_type][:count])
        self._request_next(now_s)

    def _handle_mission_item_int(self, msg: Any, sender: Partner, now_s: float) -> None:
        item = StoredItem(
            seq=msg.seq,
            frame=msg.frame,
            command=msg.command,
            current=msg.current,
            autocontinue=msg.autocontinue,
            param1=msg.param1,
            param2=msg.param2,
            param3=msg.param3,
            param4=msg.param4,
            x=msg.x,
            y=msg.y,
            z=msg.z,
            mission_type=msg.mission_type,
        )
        self._receive_item(item, 0, sender, now_s)

    def _handle_mission_item(self, msg: Any, sender: Partner, now_s: float) -> None:
        """Legacy MISSION_ITEM (float x/y): converted to the MISSION_ITEM_INT form."""
        scale = 1e7 if msg.frame in GLOBAL_FRAMES else 1.0
        x, y = _to_int32(msg.x, scale), _to_int32(msg.y, scale)
        error = 0
        if x is None:
            error, x = mavlink2.MAV_MISSION_INVALID_PARAM5_X, 0
        if y is None:
            error, y = error or mavlink2.MAV_MISSION_INVALID_PARAM6_Y, 0
        item = StoredItem(
            seq=msg.seq,
            frame=msg.frame,
            command=msg.command,
            current=msg.current,
            autocontinue=msg.autocontinue,
            param1=msg.param1,
            param2=msg.param2,
            param3=msg.param3,
            param4=msg.param4,
            x=x,
            y=y,
            z=msg.z,
            mission_type=msg.mission_type,
        )
        self._receive_item(item, error, sender, now_s)

    def _handle_mission_request_list(self, msg: Any, sender: Partner, now_s: float) -> None:
        mission_type = msg.mission_type
        t = self._transfer
        if t is not None and (t.state is State.RECEIVING or sender != t.partner):
            self._deny_busy(sender, mission_type)
            return
        if mission_type not in MISSION_TYPES:
            self._ack(sender, mavlink2.MAV_MISSION_UNSUPPORTED, mission_type)
            return
        if t is not None:
            self._end_transfer(Outcome.RESTARTED, ack=None)  # our MISSION_COUNT was lost
        snapshot = self.items(mission_type)
        self._send_count(sender, len(snapshot), mission_type)
        if snapshot:
            log.info(
                "download of %d items (type %d) to %s started", len(snapshot), mission_type, sender
            )
            self._transfer = _Transfer(
                State.SENDING,
                sender,
                mission_type,
                len(snapshot),
                last_progress_s=now_s,
                last_request_s=now_s,
                snapshot=snapshot,
            )
        else:
            # An empty download is complete with the MISSION_COUNT; the GCS's ACK is optional.
            self.counters["downloads_ok"] += 1

    def _handle_mission_request_int(self, msg: Any, sender: Partner, now_s: float) -> None:
        """MISSION_REQUEST_INT and legacy MISSION_REQUEST: both answered with MISSION_ITEM_INT."""
        mission_type, seq = msg.mission_type, msg.seq
        t = self._transfer
        if t is not None and t.state is State.RECEIVING:
            # As ArduPilot: sending items while receiving a mission would be confusing.
            self._deny_busy(sender, mission_type)
            return
        # Requests outside our download (a stale one, another GCS) are answered all the same.
        download = (
            t if t is not None and (sender, mission_type) == (t.partner, t.mission_type) else None
        )
        items = download.snapshot if download is not None else self.items(mission_type)
        if mission_type not in MISSION_TYPES or seq >= len(items):
            code = (
                mavlink2.MAV_MISSION_UNSUPPORTED
                if mission_type not in MISSION_TYPES
                else mavlink2.MAV_MISSION_INVALID_SEQUENCE
            )
            self.counters["rejected"] += 1
            if download is not None:
                self._end_transfer(Outcome.FAILED, ack=code)
            else:
                self._ack(sender, code, mission_type)
            return
        if download is not None:
            download.last_progress_s = now_s
        it = items[seq]
        self.counters["items_served"] += 1
        self._send(it.message(*sender))

    def _handle_mission_ack(self, msg: Any, sender: Partner, now_s: float) -> None:
        t = self._transfer
        if t is None or sender != t.partner or msg.mission_type != t.mission_type:
            self.counters["ignored"] += 1  # e.g. the ACK of an empty download
            return
        if t.state is State.SENDING and msg.type == mavlink2.MAV_MISSION_ACCEPTED:
            self._end_transfer(Outcome.OK, ack=None)
        else:
            # Any ACK from the partner mid-upload, or an error ACK on download, is a cancel.
            log.info("partner %s ended the %s with MISSION_ACK %d", sender, t.state.value, msg.type)
            self._end_transfer(Outcome.CANCELLED, ack=None)

    def _handle_mission_clear_all(self, msg: Any, sender: Partner, now_s: float) -> None:
        mission_type = msg.mission_type
        t = self._transfer
        if t is not None and (t.state is State.RECEIVING or sender != t.partner):
            self._deny_busy(sender, mission_type)
            return
        if mission_type not in (*MISSION_TYPES, ALL):
            self._ack(sender, mavlink2.MAV_MISSION_UNSUPPORTED, mission_type)
            return
        if t is not None:
            self._end_transfer(Outcome.RESTARTED, ack=None)
        self._last_upload = None
        for cleared in MISSION_TYPES if mission_type == ALL else (mission_type,):
            self._replace_active(cleared, [])
        self.counters["clears"] += 1
        self._ack(sender, mavlink2.MAV_MISSION_ACCEPTED, mission_type)

    def _handle_mission_set_current(self, msg: Any, sender: Partner, now_s: float) -> None:
        # Answering with MISSION_CURRENT is the executor's job; out-of-range seqs are ignored.
        if self._on_set_current is not None and 0 <= msg.seq < len(self.items(MISSION)):
            self.counters["set_current"] += 1
            self._on_set_current(msg.seq)
        else:
            self.counters["ignored"] += 1

    # ---- upload steps ------------------------------------------------------------------------

    def _receive_item(self, item: StoredItem, error: int, sender: Partner, now_s: float) -> None:
        t = self._transfer
        if t is None or t.state is not State.RECEIVING:
            last = self._last_upload
            if (
                t is None
                and last is not None
                and last[:2] == (sender, item.mission_type)
                and (last[2].packed() == self._as_stored(item).packed())
            ):  # bytes: NaN == NaN
                # Our final ACK was lost and the partner re-sent its last item.
                self.counters["duplicate_final_acks"] += 1
                self._ack(
                    sender,
                    mavlink2.MAV_MISSION_ACCEPTED,
                    item.mission_type,
                    self.mission_id(item.mission_type),
                )
            else:
                self.counters["ignored"] += 1
            return
        if sender != t.partner:
            self.counters["ignored"] += 1  # a stray item from someone not uploading
            return
        if item.mission_type != t.mission_type:
            code = (
                mavlink2.MAV_MISSION_UNSUPPORTED
                if item.mission_type not in MISSION_TYPES
                else mavlink2.MAV_MISSION_ERROR
            )
            self._end_transfer(Outcome.FAILED, ack=code)
            return
        if item.seq >= t.count:
            self._end_transfer(Outcome.FAILED, ack=mavlink2.MAV_MISSION_INVALID_SEQUENCE)
            return
        if item.seq != t.next_seq:
            # A duplicate (seq < expected) or an early item: drop it and ask again for ours,
            # unless it repeats the item just accepted: that is the echo of a duplicated
            # request or packet, our request for the next one is already out, and answering
            # every echo would multiply the link's duplicates into a storm.
            kind = "dropped_duplicates" if item.seq < t.next_seq else "dropped_out_of_order"
            self.counters[kind] += 1
            if item.seq != t.next_seq - 1:
                self.counters["rerequests"] += 1
                self._request_next(now_s)
            return
        error = (
            0
            if self._home_at_zero(item.mission_type) and item.seq == 0
            else (error or _item_error(item))
        )
        if error:
            self._end_transfer(Outcome.FAILED, ack=error)
            return
        self._store_item(t, item)
        t.next_seq += 1
        t.last_progress_s = now_s
        if t.next_seq == t.count:
            self._end_transfer(Outcome.OK, ack=mavlink2.MAV_MISSION_ACCEPTED)
        else:
            self._request_next(now_s)

    def _store_item(self, t: _Transfer, item: StoredItem) -> None:
        if self.config.flavour == "px4":
            t.buffer.append(item)  # the inactive buffer; swapped in by _end_transfer
            return
        active = self._active[t.mission_type]  # ArduCopter writes each item in place
        item = self._as_stored(item)
        if item.seq < len(active):
            active[item.seq] = item
        else:
            active.append(item)
        self._invalidate(t.mission_type)

    def _as_stored(self, item: StoredItem) -> StoredItem:
        """ArduPilot keeps its own command record, and a read-back shows that (PX4 the item)."""
        return ap_storage.stored(item) if self.config.flavour == "ardupilot" else item

    def _request_next(self, now_s: float) -> None:
        t = self._transfer
        assert t is not None and t.state is State.RECEIVING
        t.last_request_s = now_s
        request = (
            mavlink2.MAVLink_mission_request_message
            if self.config.flavour == "ardupilot"
            else mavlink2.MAVLink_mission_request_int_message
        )
        self._send(request(t.partner[0], t.partner[1], t.next_seq, t.mission_type))

    # ---- the one place a transfer ends ---------------------------------------------------

    def _expire(self, now_s: float) -> None:
        t = self._transfer
        if t is not None and now_s - t.last_progress_s >= self.config.abort_after_s:
            log.warning(
                "%s with %s: no progress for %.1f s, cancelling",
                t.state.value,
                t.partner,
                now_s - t.last_progress_s,
            )
            self._end_transfer(Outcome.TIMED_OUT, ack=mavlink2.MAV_MISSION_OPERATION_CANCELLED)

    def _end_transfer(self, outcome: Outcome, *, ack: int | None) -> None:
        """End the running transfer: final ACK, buffer swap, counters, change callback."""
        t = self._transfer
        assert t is not None
        self._transfer = None
        upload = t.state is State.RECEIVING
        self.counters[f"{'uploads' if upload else 'downloads'}_{outcome.value}"] += 1
        log.info("%s with %s ended: %s", t.state.value, t.partner, outcome.value)
        if upload and outcome is Outcome.OK:
            if self.config.flavour == "px4":
                self._replace_active(t.mission_type, t.buffer)  # the atomic swap
            else:
                self._mission_changed(t.mission_type)
            self._last_upload = (t.partner, t.mission_type, self._active[t.mission_type][-1])
        elif upload and self.config.flavour == "ardupilot":
            self._mission_changed(t.mission_type)  # a partial mission is now active
        if ack is not None:
            accepted = ack == mavlink2.MAV_MISSION_ACCEPTED
            self._ack(
                t.partner, ack, t.mission_type, self.mission_id(t.mission_type) if accepted else 0
            )

    # ---- helpers -----------------------------------------------------------------------------

    def _addressed_to_us(self, msg: Any) -> bool:
        target_system = getattr(msg, "target_system", 0)
        target_component = getattr(msg, "target_component", 0)
        return target_system in (0, self.sysid) and target_component in (0, self.compid)

    def _home_at_zero(self, mission_type: int) -> bool:
        return self.config.flavour == "ardupilot" and mission_type == MISSION

    def _home_item(self) -> StoredItem:
        lat_e7, lon_e7, alt_m = self._home()
        return StoredItem(
            seq=0,
            frame=mavlink2.MAV_FRAME_GLOBAL,
            command=mavlink2.MAV_CMD_NAV_WAYPOINT,
            current=0,
            autocontinue=1,
            param1=0.0,
            param2=0.0,
            param3=0.0,
            param4=0.0,
            x=lat_e7,
            y=lon_e7,
            z=alt_m,
            mission_type=MISSION,
        )

    def _replace_active(self, mission_type: int, items: list[StoredItem]) -> None:
        self._active[mission_type] = list(items)
        self._mission_changed(mission_type)

    def _invalidate(self, mission_type: int) -> None:
        self._cache.pop(mission_type, None)
        self._id_cache.pop(mission_type, None)

    def _mission_changed(self, mission_type: int) -> None:
        self._invalidate(mission_type)
        if self._on_mission_changed is not None:
            self._on_mission_changed(mission_type)

    def _deny_busy(self, sender: Partner, mission_type: int) -> None:
        t = self._transfer
        assert t is not None
        log.warning("%s refused: busy with a %s for %s", sender, t.state.value, t.partner)
        self.counters["denied_busy"] += 1
        self._ack(sender, mavlink2.MAV_MISSION_DENIED, mission_type)

    def _ack(self, target: Partner, result: int, mission_type: int, opaque_id: int = 0) -> None:
        if _ACK_HAS_OPAQUE_ID:
            msg = mavlink2.MAVLink_mission_ack_message(
                target[0], target[1], result, mission_type, opaque_id=opaque_id
            )
        else:
            msg = mavlink2.MAVLink_mission_ack_message(target[0], target[1], result, mission_type)
        self._send(msg)

    def _send_count(self, target: Partner, count: int, mission_type: int) -> None:
        if _COUNT_HAS_OPAQUE_ID:
            msg = mavlink2.MAVLink_mission_count_message(
                target[0], target[1], count, mission_type, opaque_id=self.mission_id(mission_type)
            )
        else:
            msg = mavlink2.MAVLink_mission_count_message(target[0], target[1], count, mission_type)
        self._send(msg)


def _to_int32(value: float, scale: float) -> int | None:
    """round(value * scale) as an int32, or None when it is not finite or does not fit."""
    if not math.isfinite(value * scale):
        return None
    scaled = round(value * scale)
    return scaled if -INT32_MAX - 1 <= scaled <= INT32_MAX else None


def _item_error(item: StoredItem) -> int:
    """The MAV_MISSION_* code for an invalid item, 0 when it is acceptable."""
    if item.frame not in SUPPORTED_FRAMES:
        return int(mavlink2.MAV_MISSION_UNSUPPORTED_FRAME)
    if item.frame in GLOBAL_FRAMES:
        if not -LAT_MAX_E7 <= item.x <= LAT_MAX_E7:
            return int(mavlink2.MAV_MISSION_INVALID_PARAM5_X)
        if not -LON_MAX_E7 <= item.y <= LON_MAX_E7:
            return int(mavlink2.MAV_MISSION_INVALID_PARAM6_Y)
        if not math.isfinite(item.z):
            return int(mavlink2.MAV_MISSION_INVALID_PARAM7)
    return 0
