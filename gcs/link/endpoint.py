"""The ground station's MAVLink endpoint: the one place that owns sockets.

Contract
--------
`parse_url` turns a connection URL into a `LinkUrl` (pymavlink's spelling): ``udpin:HOST:PORT``
(bind, answer whoever sends), ``udpout:HOST:PORT`` (send to), ``tcp:HOST:PORT`` (connect), or a
serial device path ``/dev/ttyUSB0[,BAUD]`` / ``COM3[,BAUD]`` (best effort, via pyserial). A bad
URL is an `InputError` naming the value and the fix.

`LinkCore` is the sans-I/O heart, driven with explicit times: `receive(data, addr, now_s)`
parses bytes (a UDP datagram on its own; a stream keeps its partial frame), never raises, counts
everything it drops in `counters` (garbage, bad CRC, unknown ids, truncated frames, frames
failing signature checks), learns vehicles from their HEARTBEATs and dispatches every accepted
message to the listeners of its sender's sysid and to the global listeners. `poll(now_s)` sends
our GCS HEARTBEAT (MAV_TYPE_GCS, default sysid 255 / compid 190 like QGroundControl) once per
`heartbeat_period_s`, but only while the owner's loop is alive: the deadman withholds it when
the last `kick` is `deadman_s` (2 s, docs/reliability.md item 15) or more ago, so a vehicle sees a
stalled ground station as lost instead of a ghost that still beats. `poll` also declares a vehicle
lost after `loss_timeout_s` (3 s, as MAVSDK) without its heartbeat; its next heartbeat recovers
it. Both raise `LinkEvent`s. A TIMESYNC request (tc1 0) is answered at once with our clock in
ns and its ts1. `send(msg, sysid)` packs a message (MAVLink 2; signed with the key
when signing is on) and hands it to the transport addressed to that vehicle.

Early replies: `expect(sysid, compid, expected)` arms a transfer's `gcs.mavlink.protocol.Expected`
for one vehicle. A datagram that is exactly that frame gets the reply sent before it is parsed
(unsigned datagram links only), which halves our share of a mission round trip; the transfer's
own send of that reply object during the dispatch then only counts it. One reply per arming.

Signing: outgoing frames are signed by pymavlink (timestamps in 10 us since 2015-01-01, from the
wall clock, strictly increasing). With `LinkSettings.signing_state` (a JSON file per key, named by
`signing_key_id`; the CLI's default is `default_signing_state_path`) they also never go backwards
across restarts, crashes or a clock set back (docs/reliability.md item 18): a run starts above the
persisted timestamp, and before sending past it, persists a mark 30 s ahead (every 10 s), so
whatever was sent is always below the file's value; `close` writes the exact last one. Incoming
frames are NOT verified by pymavlink: its `check_signature` stores a stream's timestamp before
comparing the signature, so one forged frame with a future timestamp locks the genuine sender out
(docs/reliability.md item 18). `_Verifier` checks the signature first, then freshness. With a key
set, unsigned frames are rejected.

`MavlinkLink` is the asyncio shell: it opens the transport, runs the service task (kick + poll
every `service_period_s`), and drives the sans-I/O transfer objects of `gcs.mavlink.protocol`
(`run_transfer`: start, feed every message of the target, `tick` at `deadline_s`, cancel on
timeout or task cancellation). Flavour: from HEARTBEAT.autopilot (PX4 12, ArduPilot 3); any
other autopilot is reported as None (callers decide; the standard protocol is PX4's).
"""

from __future__ import annotations

import asyncio
import contextlib
import hashlib
import json
import logging
import math
import os
import re
import socket
import struct
import sys
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any, Protocol, cast

from pymavlink.dialects.v20 import common as mavlink2

from gcs.core.errors import InputError, OperationError
from gcs.link.simclock import FollowClock
from gcs.mavlink.protocol import Expected, TransferResult, decode_frame, encode_frame, frame_matcher
from gcs.mavlink.tlog import FrameRecorder

log = logging.getLogger(__name__)

Address = tuple[str, int]
Clock = Callable[[], float]
Listener = Callable[[Any, float], None]

MAV_TYPE_GCS = 6
MAV_AUTOPILOT_INVALID = 8
MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAV_AUTOPILOT_PX4 = 12
AUTOPILOT_FLAVOURS = {MAV_AUTOPILOT_PX4: "px4", MAV_AUTOPILOT_ARDUPILOTMEGA: "ardupilot"}

SIGNING_EPOCH_UNIX_S = 1_420_070_400  # 2015-01-01T00:00:00Z (devguide, message signing)
_NEW_STREAM_MAX_BEHIND_10US = 6_000_000  # one minute (devguide)
_SIGNED_FLAG = 0x01
_SIGNATURE_LEN = 13  # link_id (1) + timestamp (6) + signature (6)
_STATE_FORMAT = "haucs-signing-state/1"
_STATE_MARGIN_10US = 3_000_000  # 30 s: what a persisted mark claims beyond the timestamp sent
_STATE_REFRESH_10US = 1_000_000  # 10 s of signing time between writes (< the margin)
_STATE_FIX = "delete it (and check the system clock) or give --signing-state another file"
DEFAULT_BAUD = 57600
_MAX_PEERS = 64
# Room for a loop stall with dozens of vehicles streaming at 50 Hz (the default ~208 KiB drops
# datagrams beyond about 20); the OS caps it (Linux: net.core.rmem_max).
_UDP_RCVBUF_BYTES = 4 << 20
_URL_HELP = "udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT or a serial device /dev/ttyX[,BAUD]"


class LinkError(OperationError):
    """The link could not be opened or used (exit status 1)."""


# ---- URLs ------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class LinkUrl:
    """A parsed connection URL. kind: udpin | udpout | tcp | serial."""

    kind: str
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = DEFAULT_BAUD

    def __str__(self) -> str:
        if self.kind == "serial":
            return f"{self.device},{self.baud}"
        return f"{self.kind}:{self.host}:{self.port}"


def parse_url(text: str) -> LinkUrl:
    """Parse `text` (see the module docstring); raises `InputError` with the fix."""
    raw = text.strip()
    if not raw:
        raise InputError(f"connection URL {text!r} is empty; give {_URL_HELP}")
    if raw.startswith("/") or re.fullmatch(r"(?i)com\d+(,\d+)?", raw):
        device, _, baud_text = raw.partition(",")
        baud = DEFAULT_BAUD
        if baud_text:
            if not baud_text.isdigit() or not 50 <= int(baud_text) <= 10_000_000:
                raise InputError(
                    f"connection URL {text!r}: baud rate {baud_text!r} must be a whole number "
                    "of bits per second, e.g. /dev/ttyUSB0,57600"
                )
            baud = int(baud_text)
        return LinkUrl("serial", device=device, baud=baud)
    scheme, sep, rest = raw.partition(":")
    scheme = scheme.lower()
    rest = rest[2:] if rest.startswith("//") else rest  # udpin://host:port as MAVSDK spells it
    aliases = {"udp": "udpin", "udpin": "udpin", "udpout": "udpout", "tcp": "tcp"}
    if not sep or scheme not in aliases:
        raise InputError(f"connection URL {text!r}: unknown scheme {scheme!r}; give {_URL_HELP}")
    host, sep, port_text = rest.rpartition(":")
    if not sep or not host:
        raise InputError(
            f"connection URL {text!r} lacks HOST:PORT; give e.g. {aliases[scheme]}:127.0.0.1:14550"
        )
    if not port_text.isdigit() or not 1 <= int(port_text) <= 65535:
        raise InputError(
            f"connection URL {text!r}: port {port_text!r} must be a whole number in 1..65535, "
            f"e.g. {aliases[scheme]}:{host}:14550"
        )
    return LinkUrl(aliases[scheme], host=host, port=int(port_text))


def parse_signing_key(text: str) -> bytes:
    """A 32-byte signing key from 64 hex digits; raises `InputError`."""
    try:
        key = bytes.fromhex(text.strip())
    except ValueError:
        raise InputError(
            "--signing-key is not hexadecimal; give 64 hex digits (a 32-byte key)"
        ) from None
    if len(key) != 32:
        raise InputError(f"--signing-key has {len(key)} bytes; give exactly 64 hex digits")
    return key


def flavour_of(autopilot: int) -> str | None:
    """'px4' / 'ardupilot' from HEARTBEAT.autopilot, None for any other autopilot."""
    return AUTOPILOT_FLAVOURS.get(autopilot)


# ---- settings, counters, vehicles, events ----------------------------------------------------


@dataclass(frozen=True, slots=True)
class LinkSettings:
    """Who we are on the link and its timing (seconds)."""

    sysid: int = 255
    compid: int = 190  # MAV_COMP_ID_MISSIONPLANNER, as QGroundControl
    heartbeat_period_s: float = 1.0
    deadman_s: float = 2.0
    loss_timeout_s: float = 3.0
    service_period_s: float = 0.1
    signing_key: bytes | None = None
    signing_link_id: int = 0
    signing_state: Path | None = None  # None: outgoing timestamps are not persisted

    def __post_init__(self) -> None:
        for name in ("sysid", "compid"):
            value = getattr(self, name)
            if not 1 <= value <= 255:
                raise InputError(f"link {name}={value} must be within 1..255")
        for name in ("heartbeat_period_s", "deadman_s", "loss_timeout_s", "service_period_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise InputError(f"link {name}={value} must be a number of seconds > 0")
        if self.signing_key is not None and len(self.signing_key) != 32:
            raise InputError(f"signing key has {len(self.signing_key)} bytes; it must have 32")
        if self.signing_state is not None and self.signing_key is None:
            raise InputError(
                f"signing state {self.signing_state} given without a signing key; give "
                "--signing-key too, or drop --signing-state"
            )


@dataclass(slots=True)
class LinkCounters:
    """What the link received, sent and dropped (mutable statistics)."""

    bytes_in: int = 0
    chunks_in: int = 0
    frames_ok: int = 0
    bad_data: int = 0  # garbage bytes or bad CRC (pymavlink's BAD_DATA)
    unknown_msgid: int = 0
    truncated: int = 0  # a datagram ending inside a frame
    parser_errors: int = 0
    rejected_unsigned: int = 0
    rejected_bad_signature: int = 0
    rejected_replayed: int = 0
    rejected_too_old: int = 0
    listener_errors: int = 0
    frames_out: int = 0
    send_errors: int = 0
    heartbeats_out: int = 0
    heartbeats_withheld: int = 0
    early_replies: int = 0  # replies sent before their request was parsed (see `expect`)
    sent_by_type: dict[str, int] = field(default_factory=dict)


@dataclass(frozen=True, slots=True)
class VehicleInfo:
    """A vehicle as last heard (a snapshot)."""

    sysid: int
    compid: int
    autopilot: int
    mav_type: int
    flavour: str | None
    last_heartbeat_s: float
    lost: bool
    address: Address | None


@dataclass(frozen=True, slots=True)
class LinkEvent:
    """kind: found | lost | recovered | closed (vehicles; closed: a stream link's peer hung up),
    heartbeat_withheld | heartbeat_resumed."""

    kind: str
    now_s: float
    sysid: int | None = None
    compid: int | None = None


@dataclass(slots=True)
class _Armed:
    """An armed early reply (`LinkCore.expect`)."""

    compid: int  # the sender's compid that must match (0: any)
    matches: Callable[[bytes], bool]
    reply: Any
    frame: bytes  # the reply encoded with `frame_seq`, our sequence number when armed
    frame_seq: int


@dataclass(slots=True)
class _Vehicle:
    sysid: int
    compid: int
    autopilot: int
    mav_type: int
    last_heartbeat_s: float
    address: Address | None
    lost: bool = False

    def snapshot(self) -> VehicleInfo:
        return VehicleInfo(
            self.sysid,
            self.compid,
            self.autopilot,
            self.mav_type,
            flavour_of(self.autopilot),
            self.last_heartbeat_s,
            self.lost,
            self.address,
        )


# ---- signing ---------------------------------------------------------------------------------


def unix_to_signing_ts(unix_s: float) -> int:
    """Unix seconds -> signing timestamp (10 us units since 2015-01-01)."""
    return max(0, int((unix_s - SIGNING_EPOCH_UNIX_S) * 100_000))


def signing_key_id(key: bytes) -> str:
    """A short public name of a signing key: 16 hex digits of its SHA-256 (never the key)."""
    return hashlib.sha256(key).hexdigest()[:16]


def default_signing_state_path(key: bytes, environ: Mapping[str, str] = os.environ) -> Path:
    """The CLI's signing state file of `key`: ``$XDG_STATE_HOME/haucs/signing-<key id>.json``
    (``~/.local/state/haucs/`` when XDG_STATE_HOME is unset or relative, as the XDG spec says)."""
    base = environ.get("XDG_STATE_HOME", "")
    root = Path(base) if os.path.isabs(base) else Path.home() / ".local" / "state"
    return root / "haucs" / f"signing-{signing_key_id(key)}.json"


def _try_lock(fd: int) -> bool:
    """An exclusive advisory lock on the open file `fd`, without waiting (False: held)."""
    try:
        if sys.platform == "win32":
            import msvcrt

            msvcrt.locking(fd, msvcrt.LK_NBLCK, 1)
        else:
            import fcntl

            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        return False
    return True


class _SigningState:
    """The last outgoing signing timestamp of one key, in a small JSON file.

    One process at a time: `hold` locks a ``.lock`` file next to it (a second ground station
    on the same file would otherwise overwrite the first's reservation). Written atomically
    (temp file + os.replace). No fsync: a crashed process loses nothing, and the reservation
    margin outlasts the OS's write-back delay after a power cut (ext4 commits every 5 s)."""

    def __init__(self, path: Path, key: bytes) -> None:
        self.path = path
        self._key_id = signing_key_id(key)
        self._lock: IO[bytes] | None = None

    def hold(self) -> None:
        """Lock the file for this process (no-op when held); `InputError` if another has it."""
        if self._lock is not None:
            return
        try:
            self.path.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
            lock = open(self.path.with_name(self.path.name + ".lock"), "ab")  # noqa: SIM115
        except OSError as exc:
            raise self._unwritable(exc) from None
        if not _try_lock(lock.fileno()):
            lock.close()
            raise InputError(
                f"signing state {self.path} is in use by another running ground station; stop "
                "it, or give this one --signing-state another file and another --gcs-sysid"
            )
        self._lock = lock

    @property
    def held(self) -> bool:
        """Whether this process holds the file."""
        return self._lock is not None

    def release(self) -> None:
        """Unlock the file (idempotent)."""
        if self._lock is not None:
            self._lock.close()
            self._lock = None

    def read(self) -> int:
        """The persisted last timestamp (0 when there is no file yet); `InputError` if bad."""
        try:
            text = self.path.read_text(encoding="utf-8")
        except FileNotFoundError:
            return 0
        except (OSError, UnicodeDecodeError) as exc:
            raise InputError(
                f"signing state {self.path} is unreadable ({getattr(exc, 'strerror', exc)}); "
                f"fix its permissions, or {_STATE_FIX}"
            ) from None
        try:
            doc = json.loads(text)
            ts, key_id = doc["last_timestamp_10us"], doc["key_id"]
            valid = doc["format"] == _STATE_FORMAT and type(ts) is int and 0 <= ts < 1 << 48
        except (ValueError, TypeError, KeyError):
            valid = False
        if not valid:
            raise InputError(
                f"signing state {self.path} is not a {_STATE_FORMAT} JSON document with "
                f"last_timestamp_10us; {_STATE_FIX}"
            )
        if key_id != self._key_id:
            raise InputError(
                f"signing state {self.path} belongs to signing key {key_id}, not {self._key_id}; "
                "give --signing-state a file of this key"
            )
        return int(ts)

    def write(self, last_ts: int) -> None:
        """Persist `last_ts` (at or above every timestamp sent); `InputError` on failure."""
        self.hold()
        doc = {"format": _STATE_FORMAT, "key_id": self._key_id, "last_timestamp_10us": last_ts}
        tmp = self.path.with_name(f".{self.path.name}.tmp")
        try:
            tmp.write_text(json.dumps(doc) + "\n", encoding="utf-8")
            os.replace(tmp, self.path)
        except OSError as exc:
            raise self._unwritable(exc) from None

    def _unwritable(self, exc: OSError) -> InputError:
        return InputError(
            f"signing state {self.path} cannot be written ({exc.strerror}); give "
            "--signing-state a file in a writable folder"
        )


class _Verifier:
    """Incoming signature checks: signature first, then the stream's freshness."""

    def __init__(self, key: bytes, counters: LinkCounters, own_ts: Callable[[], int]) -> None:
        self._key = key
        self._counters = counters
        self._own_ts = own_ts
        self.streams: dict[tuple[int, int, int], int] = {}
        self.newest_ts = 0

    def verify(self, frame: bytes | bytearray) -> bool:
        c = self._counters
        if len(frame) < 12 + _SIGNATURE_LEN or frame[0] != 0xFD or not frame[2] & _SIGNED_FLAG:
            c.rejected_unsigned += 1
            return False
        if hashlib.sha256(self._key + bytes(frame[:-6])).digest()[:6] != bytes(frame[-6:]):
            c.rejected_bad_signature += 1
            return False
        tlow, thigh = struct.unpack_from("<IH", frame, len(frame) - 12)
        ts = tlow | (thigh << 32)
        stream = (frame[-13], frame[5], frame[6])  # link_id, sysid, compid
        last = self.streams.get(stream)
        if last is not None and ts <= last:
            c.rejected_replayed += 1
            return False
        if last is None and ts + _NEW_STREAM_MAX_BEHIND_10US < self._own_ts():
            c.rejected_too_old += 1
            return False
        self.streams[stream] = ts
        self.newest_ts = max(self.newest_ts, ts)
        return True


class _Sink:
    __slots__ = ("data",)

    def __init__(self) -> None:
        self.data = b""

    def write(self, data: bytes) -> None:
        self.data = bytes(data)


# ---- the sans-I/O core -----------------------------------------------------------------------


SendBytes = Callable[[bytes, Address | None], None]


class LinkCore:
    """Parsing, demultiplexing, heartbeat with deadman and loss detection (no I/O)."""

    def __init__(
        self,
        settings: LinkSettings,
        send_bytes: SendBytes,
        *,
        stream: bool = False,
        wall_clock_s: Clock = time.time,
    ) -> None:
        self.settings = settings
        self.counters = LinkCounters()
        self._send_bytes = send_bytes
        self._stream = stream
        self._wall = wall_clock_s
        self._sink = _Sink()
        self._out = mavlink2.MAVLink(
            self._sink, srcSystem=settings.sysid, srcComponent=settings.compid
        )
        self._in = mavlink2.MAVLink(None)
        self._in.robust_parsing = True
        self._verifier: _Verifier | None = None
        self._state: _SigningState | None = None
        self._state_due_ts = 0  # the signing timestamp at which to persist a new reservation
        if settings.signing_key is not None:
            self._out.signing.secret_key = settings.signing_key
            self._out.signing.link_id = settings.signing_link_id
            self._out.signing.sign_outgoing = True
            start_ts = unix_to_signing_ts(wall_clock_s())
            if settings.signing_state is not None:
                self._state = _SigningState(settings.signing_state, settings.signing_key)
                self._state.hold()
                try:
                    start_ts = max(start_ts, self._state.read() + 1)
                    self._reserve(start_ts)  # before anything is sent
                except InputError:
                    self._state.release()
                    raise
            self._out.signing.timestamp = start_ts
            self._verifier = _Verifier(settings.signing_key, self.counters, self._signing_now)
        self._vehicles: dict[tuple[int, int], _Vehicle] = {}
        self._by_sysid_addr: dict[int, Address] = {}
        self._peers: dict[Address, None] = {}
        self._homes: dict[int, tuple[int, int]] = {}
        self._own_ids = (settings.sysid, settings.compid)
        # Tuples, replaced on change: dispatch iterates them without a copy per message.
        self._listeners: dict[int | None, tuple[Listener, ...]] = {}
        self._event_listeners: list[Callable[[LinkEvent], None]] = []
        self._after_dispatch: list[LinkEvent] = []
        self._armed: dict[int, _Armed] = {}
        self._replied: Any = None  # the early reply of the datagram being dispatched
        self._next_heartbeat_s: float | None = None
        self._last_kick_s: float | None = None
        self._withholding = False
        self.recorder: FrameRecorder | None = None  # gcs.mavlink.tlog: every frame in and out
        # Shown each message's vehicle time (time_boot_ms, or a TIMESYNC request's ts1; s)
        # before the listeners see it (`gcs.link.simclock.FollowClock.observe`).
        self.stamp_observer: Callable[[int, int, float], None] | None = None

    # ---- listeners ---------------------------------------------------------------------------

    def add_listener(self, listener: Listener, sysid: int | None = None) -> None:
        """Call `listener(msg, now_s)` for messages from `sysid` (None: every message)."""
        self._listeners[sysid] = (*self._listeners.get(sysid, ()), listener)

    def remove_listener(self, listener: Listener, sysid: int | None = None) -> None:
        """Undo `add_listener` (unknown listeners are ignored)."""
        listeners = list(self._listeners.get(sysid, ()))
        with contextlib.suppress(ValueError):
            listeners.remove(listener)
            self._listeners[sysid] = tuple(listeners)

    def add_event_listener(self, listener: Callable[[LinkEvent], None]) -> None:
        """Call `listener(event)` for every `LinkEvent`."""
        self._event_listeners.append(listener)

    def remove_event_listener(self, listener: Callable[[LinkEvent], None]) -> None:
        """Undo `add_event_listener` (unknown listeners are ignored)."""
        with contextlib.suppress(ValueError):
            self._event_listeners.remove(listener)

    # ---- vehicles ----------------------------------------------------------------------------

    def vehicles(self) -> tuple[VehicleInfo, ...]:
        """Every vehicle heard so far, by (sysid, compid)."""
        return tuple(v.snapshot() for _, v in sorted(self._vehicles.items()))

    def vehicle(self, sysid: int, compid: int | None = None) -> VehicleInfo | None:
        """The vehicle `sysid` (its autopilot component, or `compid`), or None."""
        found = [
            v
            for (s, c), v in sorted(self._vehicles.items())
            if s == sysid and (compid is None or c == compid)
        ]
        if not found:
            return None
        # Prefer MAV_COMP_ID_AUTOPILOT1 (1) when several components of one system beat.
        found.sort(key=lambda v: (v.compid != 1, v.compid))
        return found[0].snapshot()

    # ---- sending -----------------------------------------------------------------------------

    def _signing_now(self) -> int:
        return max(int(self._out.signing.timestamp), unix_to_signing_ts(self._wall()))

    def _reserve(self, ts: int) -> None:
        """Persist a mark a margin beyond `ts` before `ts` is sent: a crash, restart and even a
        clock set back then resume above anything sent. Writes every `_STATE_REFRESH_10US`."""
        assert self._state is not None
        self._state_due_ts = ts + _STATE_REFRESH_10US
        self._state.write(ts + _STATE_MARGIN_10US)

    def encode(self, msg: Any) -> bytes:
        """Pack `msg` as our GCS (signed when signing is on)."""
        out = self._out
        if self._verifier is None:
            frame = encode_frame(msg, out.seq, out.srcSystem, out.srcComponent)
            if frame is not None:
                out.seq = (out.seq + 1) % 256
                return frame
        else:
            # Never behind the wall clock nor anything a peer signed (devguide).
            ts = max(
                int(out.signing.timestamp),
                unix_to_signing_ts(self._wall()),
                self._verifier.newest_ts + 1,
            )
            out.signing.timestamp = ts
            if self._state is not None and ts >= self._state_due_ts:
                try:
                    self._reserve(ts)
                except InputError as exc:  # a full disk must not silence a flying vehicle
                    log.warning("%s; a restart could reuse signing timestamps", exc)
        out.send(msg)
        return self._sink.data

    def close(self) -> None:
        """Persist the last signing timestamp sent (a clean stop: the next run starts right
        after it, not a margin later) and release the file. Idempotent; sending afterwards
        takes the file again."""
        if self._state is None or not self._state.held:
            return
        self._state_due_ts = 0
        try:
            self._state.write(int(self._out.signing.timestamp) - 1)
        except InputError as exc:  # the last reservation written still stands
            log.warning("%s", exc)
        self._state.release()

    def send(self, msg: Any, sysid: int | None = None) -> None:
        """Send `msg` to vehicle `sysid` (its last address) or to every peer (None)."""
        if msg is self._replied:  # already on its way (`expect`)
            self._replied = None
        else:
            try:
                data = self.encode(msg)
            except Exception as exc:  # a value outside its wire range: our bug, never fatal
                self.counters.send_errors += 1
                log.warning("cannot encode %s: %s", msg.get_type(), exc)
                return
            address = self._by_sysid_addr.get(sysid) if sysid is not None else None
            self._send_frame(data, address)
        # Counted after the send: a reply's round trip does not wait for the statistics.
        self.counters.frames_out += 1
        kind = msg.get_type()
        self.counters.sent_by_type[kind] = self.counters.sent_by_type.get(kind, 0) + 1

    def _send_frame(self, data: bytes, address: Address | None) -> None:
        try:
            self._send_bytes(data, address)
            if self.recorder is not None:
                self.recorder.sent(data)
        except OSError as exc:
            self.counters.send_errors += 1
            log.debug("send failed: %s", exc)

    def expect(self, sysid: int, compid: int, expected: Expected | None) -> None:
        """Arm `expected` for vehicle `sysid` (from `compid`, 0: any), replacing what was
        armed; None disarms. Signed and stream links never arm (see the module docstring)."""
        if expected is None or self._verifier is not None or self._stream:
            self._armed.pop(sysid, None)
            return
        armed = self._armed.get(sysid)
        if armed is not None and armed.reply is expected.reply and armed.compid == compid:
            return
        out = self._out
        frame = encode_frame(expected.reply, out.seq, out.srcSystem, out.srcComponent)
        if frame is None:
            self._armed.pop(sysid, None)
            return
        self._armed[sysid] = _Armed(compid, frame_matcher(expected), expected.reply, frame, out.seq)

    def _reply_early(self, data: bytes, addr: Address | None) -> None:
        """Send the armed reply when `data` is the frame it waits for (before any parsing)."""
        sysid = data[5]
        armed = self._armed.get(sysid)
        if armed is None or (armed.compid and data[6] != armed.compid) or not armed.matches(data):
            return
        out = self._out
        frame = armed.frame
        if armed.frame_seq != out.seq:  # something else went out since it was armed
            # `expect` encoded it once, so it encodes again.
            frame = cast(bytes, encode_frame(armed.reply, out.seq, out.srcSystem, out.srcComponent))
        self._send_frame(frame, addr if addr is not None else self._by_sysid_addr.get(sysid))
        out.seq = (out.seq + 1) % 256  # the bookkeeping after the send
        del self._armed[sysid]
        self._replied = armed.reply
        self.counters.early_replies += 1

    def home_e7(self, sysid: int) -> tuple[int, int] | None:
        """The last HOME_POSITION (lat, lon in degE7) of vehicle `sysid`, if any arrived."""
        return self._homes.get(sysid)

    def peers(self) -> tuple[Address, ...]:
        """Addresses that sent us anything (udpin answers all of them)."""
        return tuple(self._peers)

    # ---- receiving ---------------------------------------------------------------------------

    def receive(self, data: bytes, addr: Address | None, now_s: float) -> list[Any]:
        """Parse `data`; dispatch and return the accepted messages. Never raises."""
        if self.recorder is not None:
            self.recorder.received(data, stream=self._stream)
        if self._armed and len(data) >= 12:
            self._reply_early(data, addr)
        c = self.counters
        c.bytes_in += len(data)
        c.chunks_in += 1
        if addr is not None and addr not in self._peers:
            if len(self._peers) >= _MAX_PEERS:
                self._peers.pop(next(iter(self._peers)))
            self._peers[addr] = None
        try:
            single = self._single_frame(data)
            msgs = [single] if single is not None else self._parse(data)
        except Exception as exc:  # robust_parsing should prevent this; never let it out
            c.parser_errors += 1
            log.debug("parser error: %s", exc)
            return []
        accepted: list[Any] = []
        for msg in msgs:
            try:
                if self._accept(msg, addr, now_s):
                    accepted.append(msg)
            except Exception:  # a malformed field in a CRC-valid frame
                c.parser_errors += 1
                log.debug("dropping a frame that could not be read", exc_info=True)
        for msg in accepted:
            self._dispatch(msg, now_s)
        if self._replied is not None:  # a broken `Expected` contract: say so, carry on
            log.error(
                "early reply %s to vehicle %d was not sent by its transfer "
                "(a gcs.mavlink.protocol bug)",
                self._replied.get_type(),
                data[5],
            )
            self._replied = None
        while self._after_dispatch:
            self._event(self._after_dispatch.pop(0))
        return accepted

    def _single_frame(self, data: bytes) -> Any | None:
        """The common case fast: a datagram holding exactly one MAVLink 2 frame is decoded in
        one call (pymavlink's byte-wise parser costs more than the rest of a round trip).
        None: anything else, for the general parser."""
        if self._stream or len(data) < 12 or data[0] != mavlink2.PROTOCOL_MARKER_V2:
            return None
        signature = _SIGNATURE_LEN if data[2] & _SIGNED_FLAG else 0
        if len(data) != 10 + data[1] + 2 + signature:
            return None
        msg = decode_frame(data)
        if msg is not None:
            return msg
        try:  # a message with arrays or strings
            return self._in.decode(bytearray(data))
        except mavlink2.MAVError:
            return None  # bad CRC and the like: the general parser counts it

    def _parse(self, data: bytes) -> list[Any]:
        """pymavlink's byte-wise parser: streams, several frames in a datagram, bad data."""
        parser = self._in
        if self._stream:
            return parser.parse_buffer(data) or []
        # UDP keeps frames whole: a truncated frame must not swallow the next datagram.
        parser.buf = bytearray()
        parser.buf_index = 0
        parser.expected_length = mavlink2.HEADER_LEN_V1 + 2
        parser.have_prefix_error = False
        msgs = parser.parse_buffer(data) or []
        if parser.buf_len() > 0:
            self.counters.truncated += 1
        return msgs

    def _accept(self, msg: Any, addr: Address | None, now_s: float) -> bool:
        c = self.counters
        kind = msg.get_type()
        if msg.get_msgId() < 0:  # pymavlink's BAD_DATA (-1) and UNKNOWN_<id> (-2)
            if kind == "BAD_DATA":
                c.bad_data += 1
            else:
                c.unknown_msgid += 1
            return False
        if self._verifier is not None and not self._verifier.verify(msg.get_msgbuf()):
            return False
        c.frames_ok += 1
        sysid, compid = msg.get_srcSystem(), msg.get_srcComponent()
        if self.stamp_observer is not None:
            stamp_ms = getattr(msg, "time_boot_ms", None)
            if isinstance(stamp_ms, int):
                self.stamp_observer(sysid, compid, stamp_ms / 1e3)
            elif kind == "TIMESYNC" and int(msg.tc1) == 0:  # a request: its ts1 is its time
                self.stamp_observer(sysid, compid, int(msg.ts1) / 1e9)
        if addr is not None and (sysid, compid) != self._own_ids:
            self._by_sysid_addr[sysid] = addr
        if kind == "HEARTBEAT":
            self._on_heartbeat(msg, sysid, compid, addr, now_s)
        elif kind == "TIMESYNC" and int(msg.tc1) == 0 and (sysid, compid) != self._own_ids:
            # A time-sync request (PX4 asks its ground station; a lock-step simulator learns
            # from the answers how far we have read): our time, and its own stamp back.
            self.send(mavlink2.MAVLink_timesync_message(int(now_s * 1e9), int(msg.ts1)), sysid)
        elif kind == "HOME_POSITION":
            self._homes[sysid] = (int(msg.latitude), int(msg.longitude))
        return True

    def _on_heartbeat(
        self, msg: Any, sysid: int, compid: int, addr: Address | None, now_s: float
    ) -> None:
        if int(msg.type) == MAV_TYPE_GCS or int(msg.autopilot) == MAV_AUTOPILOT_INVALID:
            return  # another ground station or a non-autopilot component
        key = (sysid, compid)
        vehicle = self._vehicles.get(key)
        if vehicle is None:
            vehicle = _Vehicle(sysid, compid, int(msg.autopilot), int(msg.type), now_s, addr)
            self._vehicles[key] = vehicle
            log.info(
                "vehicle %d/%d found (autopilot %d, %s)",
                sysid,
                compid,
                vehicle.autopilot,
                flavour_of(vehicle.autopilot) or "unknown flavour",
            )
            self._event(LinkEvent("found", now_s, sysid, compid))
            return
        vehicle.last_heartbeat_s = now_s
        vehicle.autopilot, vehicle.mav_type, vehicle.address = (
            int(msg.autopilot),
            int(msg.type),
            addr,
        )
        if vehicle.lost:
            vehicle.lost = False
            log.info("vehicle %d/%d recovered", sysid, compid)
            # After this heartbeat reached the listeners: they see the mode it reports (e.g. the
            # failsafe's hold) as part of the outage, not as a change made after it.
            self._after_dispatch.append(LinkEvent("recovered", now_s, sysid, compid))

    def _dispatch(self, msg: Any, now_s: float) -> None:
        for key in (msg.get_srcSystem(), None):
            for listener in self._listeners.get(key, ()):
                try:
                    listener(msg, now_s)
                except Exception:  # a listener's bug must not stop the receive loop
                    self.counters.listener_errors += 1
                    log.exception("listener failed on %s", msg.get_type())

    def _event(self, event: LinkEvent) -> None:
        for listener in tuple(self._event_listeners):
            try:
                listener(event)
            except Exception:
                self.counters.listener_errors += 1
                log.exception("event listener failed on %s", event.kind)

    def peer_closed(self, now_s: float) -> None:
        """The stream (TCP) link's other end hung up: every vehicle heard on it is gone."""
        for vehicle in self._vehicles.values():
            vehicle.lost = True
            self._event(LinkEvent("closed", now_s, vehicle.sysid, vehicle.compid))

    # ---- timers ------------------------------------------------------------------------------

    def kick(self, now_s: float) -> None:
        """The owner's main loop is alive at `now_s` (feeds the heartbeat deadman)."""
        self._last_kick_s = now_s

    def poll(self, now_s: float) -> None:
        """Send a due heartbeat (unless the deadman holds it) and detect lost vehicles."""
        s = self.settings
        if self._next_heartbeat_s is None or now_s >= self._next_heartbeat_s:
            alive = self._last_kick_s is not None and now_s - self._last_kick_s < s.deadman_s
            if alive:
                if self._withholding:
                    self._withholding = False
                    log.info("main loop alive again: GCS heartbeat resumed")
                    self._event(LinkEvent("heartbeat_resumed", now_s))
                self.send(
                    mavlink2.MAVLink_heartbeat_message(
                        MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID, 0, 0, 0, 3
                    )
                )
                self.counters.heartbeats_out += 1
                # A fixed grid (not now + period): no drift when polls come a bit late.
                due_s = self._next_heartbeat_s
                if due_s is None or now_s - due_s > s.heartbeat_period_s:
                    self._next_heartbeat_s = now_s + s.heartbeat_period_s
                else:
                    self._next_heartbeat_s = due_s + s.heartbeat_period_s
            else:
                self.counters.heartbeats_withheld += 1
                self._next_heartbeat_s = now_s + s.heartbeat_period_s
                if not self._withholding:
                    self._withholding = True
                    log.warning(
                        "main loop silent for >= %.1f s: GCS heartbeat withheld", s.deadman_s
                    )
                    self._event(LinkEvent("heartbeat_withheld", now_s))
        for vehicle in self._vehicles.values():
            if not vehicle.lost and now_s - vehicle.last_heartbeat_s >= s.loss_timeout_s:
                vehicle.lost = True
                log.warning(
                    "vehicle %d/%d lost: no heartbeat for %.1f s",
                    vehicle.sysid,
                    vehicle.compid,
                    now_s - vehicle.last_heartbeat_s,
                )
                self._event(LinkEvent("lost", now_s, vehicle.sysid, vehicle.compid))


# ---- transports ------------------------------------------------------------------------------


class _Transport(Protocol):
    def send(self, data: bytes, address: Address | None) -> None: ...

    def close(self) -> None: ...


class _Datagrams(asyncio.DatagramProtocol):
    def __init__(self, core: LinkCore, clock: Clock) -> None:
        self._core = core  # called directly: a mission round trip waits for this call
        self._clock = clock
        self.errors = 0

    def datagram_received(self, data: bytes, addr: Any) -> None:
        self._core.receive(data, addr[:2], self._clock())  # IPv6 adds flow info and scope id

    def error_received(self, exc: Exception) -> None:
        self.errors += 1  # ICMP port unreachable while nobody listens: not fatal
        log.debug("udp error: %s", exc)


def _raise_rcvbuf(sock: Any) -> None:
    """Ask for `_UDP_RCVBUF_BYTES` of receive buffer on `sock`; log what the OS granted."""
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, _UDP_RCVBUF_BYTES)
        granted = sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
    except OSError as exc:
        log.debug("udp receive buffer unchanged: %s", exc)
        return
    # Linux reports twice what it grants (the doubling covers its bookkeeping).
    log.debug("udp receive buffer %d bytes (asked for %d)", granted, _UDP_RCVBUF_BYTES)


class _UdpTransport:
    def __init__(
        self,
        transport: asyncio.DatagramTransport,
        remote: Address | None,
        peers: Callable[[], tuple[Address, ...]],
    ) -> None:
        self._t = transport
        self._remote = remote
        self._peers = peers

    def send(self, data: bytes, address: Address | None) -> None:
        if self._remote is not None:
            self._t.sendto(data)
        elif address is not None:
            self._t.sendto(data, address)
        else:
            for peer in self._peers():
                self._t.sendto(data, peer)

    def close(self) -> None:
        self._t.close()


class _TcpTransport:
    def __init__(self, writer: asyncio.StreamWriter) -> None:
        self._w = writer

    def send(self, data: bytes, address: Address | None) -> None:
        if not self._w.is_closing():
            self._w.write(data)

    def close(self) -> None:
        self._w.close()


class _SerialTransport:
    def __init__(self, port: Any, loop: asyncio.AbstractEventLoop) -> None:
        self._port = port
        self._loop = loop

    def send(self, data: bytes, address: Address | None) -> None:
        self._port.write(data)

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self._loop.remove_reader(self._port.fileno())
        self._port.close()


# ---- the asyncio shell -----------------------------------------------------------------------


class _Transferish(Protocol):
    """What `run_transfer` needs from `gcs.mavlink.protocol.Upload/Download/Clear`."""

    target_system: int
    target_component: int

    @property
    def done(self) -> bool: ...
    @property
    def result(self) -> TransferResult | None: ...
    @property
    def deadline_s(self) -> float | None: ...
    @property
    def progress(self) -> float: ...
    @property
    def expected(self) -> Expected | None: ...
    def start(self, now_s: float) -> None: ...
    def handle(self, msg: Any, now_s: float) -> bool: ...
    def tick(self, now_s: float) -> None: ...
    def cancel(self, now_s: float) -> None: ...


class MavlinkLink:
    """One asyncio MAVLink endpoint serving any number of vehicles (see the module docstring).

    Use ``async with MavlinkLink(url) as link:`` or `open` / `close`. `clock` gives the time
    every timer runs on (default: monotonic seconds, or with `time_scale` K != 1 a
    `gcs.link.simclock.FollowClock`: K times wall time, held back to the vehicles' own time
    when the simulator or this process falls behind); `time_scale` is clock seconds per wall
    second, so against a simulator run with ``--speedup K`` all protocol and heartbeat timing
    happens in the vehicle's (sim) time.
    """

    def __init__(
        self,
        url: LinkUrl | str,
        settings: LinkSettings | None = None,
        *,
        clock: Clock | None = None,
        time_scale: float = 1.0,
        auto_kick: bool = True,
    ) -> None:
        if not (math.isfinite(time_scale) and time_scale > 0):
            raise InputError(f"time_scale={time_scale} must be > 0 (clock seconds per second)")
        self.url = parse_url(url) if isinstance(url, str) else url
        self.settings = settings if settings is not None else LinkSettings()
        self.time_scale = time_scale
        self.auto_kick = auto_kick
        self.core = LinkCore(
            self.settings, self._send_bytes, stream=self.url.kind in ("tcp", "serial")
        )
        self.clock: Clock
        # Our own time, K times wall time, not held back to the vehicles': the clock our own
        # pauses show in (e.g. a gap between two of our setpoints).
        self.raw_clock: Clock
        if clock is not None:
            self.clock = self.raw_clock = clock
        elif time_scale == 1.0:
            self.clock = self.raw_clock = time.monotonic
        else:
            follow = FollowClock(time_scale)
            self.clock, self.raw_clock = follow, lambda: time.monotonic() * time_scale
            self.core.stamp_observer = follow.observe
        self._transport: _Transport | None = None
        self._tasks: list[asyncio.Task[None]] = []
        self._changed = asyncio.Event()
        self.core.add_event_listener(lambda _e: self._changed.set())

    @property
    def counters(self) -> LinkCounters:
        """The core's counters."""
        return self.core.counters

    async def __aenter__(self) -> MavlinkLink:
        await self.open()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    def _send_bytes(self, data: bytes, address: Address | None) -> None:
        if self._transport is not None:
            self._transport.send(data, address)

    def _on_data(self, data: bytes, addr: Address | None) -> None:
        self.core.receive(data, addr, self.clock())

    async def open(self) -> None:
        """Open the transport and start the service task; `LinkError` on failure."""
        loop = asyncio.get_running_loop()
        url = self.url
        try:
            if url.kind in ("udpin", "udpout"):
                remote = (url.host, url.port) if url.kind == "udpout" else None
                transport, _ = await loop.create_datagram_endpoint(
                    lambda: _Datagrams(self.core, self.clock),
                    local_addr=(url.host, url.port) if remote is None else None,
                    remote_addr=remote,
                )
                _raise_rcvbuf(transport.get_extra_info("socket"))
                self._transport = _UdpTransport(transport, remote, self.core.peers)
            elif url.kind == "tcp":
                reader, writer = await asyncio.wait_for(
                    asyncio.open_connection(url.host, url.port), timeout=10.0
                )
                self._transport = _TcpTransport(writer)
                self._tasks.append(asyncio.create_task(self._read_stream(reader)))
            else:
                self._transport = self._open_serial(loop)
        except (OSError, TimeoutError) as exc:
            raise LinkError(
                f"cannot open {url}: {getattr(exc, 'strerror', None) or exc}; check the "
                "address/port (is it in use or is nothing listening?)"
            ) from None
        log.info("link %s open", url)
        self.core.kick(self.clock())
        self._tasks.append(asyncio.create_task(self._service()))

    def _open_serial(self, loop: asyncio.AbstractEventLoop) -> _Transport:
        try:
            import serial  # type: ignore[import-untyped]
        except ImportError:
            raise LinkError(
                f"cannot open {self.url}: serial links need pyserial (pip install pyserial)"
            ) from None
        try:
            port = serial.Serial(self.url.device, self.url.baud, timeout=0, write_timeout=1)
        except (serial.SerialException, ValueError) as exc:
            raise LinkError(f"cannot open serial device {self.url.device}: {exc}") from None

        def readable() -> None:
            try:
                data = port.read(4096)
            except Exception as exc:  # device unplugged
                log.warning("serial read failed: %s", exc)
                return
            if data:
                self._on_data(bytes(data), None)

        loop.add_reader(port.fileno(), readable)
        return _SerialTransport(port, loop)

    async def _read_stream(self, reader: asyncio.StreamReader) -> None:
        while True:
            try:
                data = await reader.read(65536)
            except OSError as exc:  # a peer that died while we sent: RST, not FIN
                log.warning("link %s: connection reset by the peer: %s", self.url, exc)
                data = b""
            if not data:
                log.warning("link %s: connection closed by the peer", self.url)
                self.core.peer_closed(self.clock())
                return
            self._on_data(data, None)

    async def _service(self) -> None:
        period_s = self.settings.service_period_s
        while True:
            now_s = self.clock()
            # poll first: after a stall the deadman sees the gap before this kick hides it.
            self.core.poll(now_s)
            if self.auto_kick:
                self.core.kick(now_s)
            await asyncio.sleep(period_s / self.time_scale)

    def kick(self) -> None:
        """The owner's main loop is alive (needed when auto_kick is False)."""
        self.core.kick(self.clock())

    async def close(self) -> None:
        """Stop the tasks and close the transport (idempotent)."""
        for task in self._tasks:
            task.cancel()
        for task in self._tasks:
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await task
        self._tasks.clear()
        if self._transport is not None:
            self._transport.close()
            self._transport = None
        self.core.close()

    def send(self, msg: Any, sysid: int | None = None) -> None:
        """Send one message (see `LinkCore.send`)."""
        self.core.send(msg, sysid)

    def send_to(self, sysid: int) -> Callable[[Any], None]:
        """A `send(msg)` for the transfer objects of `gcs.mavlink.protocol`, addressed to
        `sysid`."""
        return lambda msg: self.core.send(msg, sysid)

    def vehicles(self) -> tuple[VehicleInfo, ...]:
        """Every vehicle heard so far."""
        return self.core.vehicles()

    def home_e7(self, sysid: int) -> tuple[int, int] | None:
        """See `LinkCore.home_e7`."""
        return self.core.home_e7(sysid)

    async def wait_vehicle(self, sysid: int, timeout_s: float) -> VehicleInfo | None:
        """The vehicle `sysid` once its heartbeat arrived (None after `timeout_s`)."""
        deadline_s = self.clock() + timeout_s
        while True:
            found = self.core.vehicle(sysid)
            if found is not None:
                return found
            remaining_s = deadline_s - self.clock()
            if remaining_s <= 0:
                return None
            self._changed.clear()
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(
                    self._changed.wait(), timeout=min(remaining_s, 0.5) / self.time_scale
                )

    async def run_transfer(
        self,
        transfer: _Transferish,
        *,
        timeout_s: float | None = None,
        on_progress: Callable[[float], None] | None = None,
    ) -> TransferResult:
        """Run one `gcs.mavlink.protocol` operation to its end and return its result.

        The operation sees every message from its target system; `tick` runs at its deadline.
        After `timeout_s` (overall) or when the calling task is cancelled, the operation is
        cancelled (the vehicle is told OPERATION_CANCELLED); cancellation re-raises.
        """
        loop = asyncio.get_running_loop()
        done: asyncio.Future[TransferResult] = loop.create_future()
        timer: list[asyncio.TimerHandle | None] = [None]
        armed_s = [math.inf]
        last_progress = [-1.0]

        def after() -> None:
            self.core.expect(sysid, compid, transfer.expected)
            if transfer.done:
                if timer[0] is not None:
                    timer[0].cancel()
                    timer[0] = None
                if not done.done() and transfer.result is not None:
                    done.set_result(transfer.result)
                return
            if on_progress is not None and transfer.progress != last_progress[0]:
                last_progress[0] = transfer.progress
                on_progress(transfer.progress)
            deadline_s = transfer.deadline_s
            if deadline_s is None:
                return
            # Re-arm only when the deadline moved earlier than the armed timer: a timer that
            # fires before the deadline just re-arms (tick is a no-op then). Most messages
            # push the deadline later, so this saves a timer per message.
            if timer[0] is not None and armed_s[0] <= deadline_s:
                return
            if timer[0] is not None:
                timer[0].cancel()
            armed_s[0] = deadline_s
            timer[0] = loop.call_later(
                max(0.0, deadline_s - self.clock()) / self.time_scale, on_timer
            )

        def on_timer() -> None:
            timer[0] = None
            transfer.tick(self.clock())
            after()

        def on_message(msg: Any, now_s: float) -> None:
            if transfer.handle(msg, now_s):
                after()

        sysid, compid = transfer.target_system, transfer.target_component
        self.core.add_listener(on_message, sysid)
        try:
            transfer.start(self.clock())
            after()
            if timeout_s is None:
                return await done
            try:
                return await asyncio.wait_for(
                    asyncio.shield(done), timeout=timeout_s / self.time_scale
                )
            except TimeoutError:
                transfer.cancel(self.clock())
                assert transfer.result is not None
                return transfer.result
        except asyncio.CancelledError:
            transfer.cancel(self.clock())
            raise
        finally:
            self.core.remove_listener(on_message, sysid)
            self.core.expect(sysid, compid, None)
            if timer[0] is not None:
                timer[0].cancel()


__all__ = [
    "AUTOPILOT_FLAVOURS",
    "LinkCore",
    "LinkCounters",
    "LinkError",
    "LinkEvent",
    "LinkSettings",
    "LinkUrl",
    "MavlinkLink",
    "VehicleInfo",
    "default_signing_state_path",
    "flavour_of",
    "parse_signing_key",
    "parse_url",
    "signing_key_id",
    "unix_to_signing_ts",
]
