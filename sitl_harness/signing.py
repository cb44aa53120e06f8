"""MAVLink 2 message signing for the simulated vehicle (devguide "Message signing").

Contract: a frame is accepted only if it is signed, its SHA-256 signature (key + frame up to the
signature's timestamp) matches, and its timestamp is newer than the last accepted one of its
stream ``(link_id, sysid, compid)``; a stream seen for the first time must be at most one minute
(6,000,000 x 10 us) behind our own timestamp. The signature is checked *before* any timestamp is
looked at or stored, so a forged frame (e.g. with a timestamp far in the future) can never advance
a stream and lock the genuine sender out. pymavlink's own ``check_signature`` stores the stream
timestamp before comparing signatures, so we verify here instead and use pymavlink only to sign.

Our outgoing timestamp (10 us units since 2015-01-01 UTC) follows the wall clock, never goes
backwards, and is persisted with a reservation scheme: before using a timestamp at or beyond the
persisted high-water mark, a new mark ``reserve`` ahead is written first, so after a crash or
restart the clock resumes beyond anything ever sent.
"""

from __future__ import annotations

import hashlib
import logging
import os
import struct
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

__all__ = [
    "EPOCH_2015_UNIX_S",
    "SigningVerifier",
    "TimestampStore",
    "unix_to_signing_ts",
]

_log = logging.getLogger(__name__)

EPOCH_2015_UNIX_S = 1420070400  # 2015-01-01T00:00:00Z, the signing epoch
_TOO_OLD_10US = 6_000_000  # one minute, devguide signing page
_SIGNED_FLAG = 0x01
_SIG_LEN = 13  # link_id (1) + timestamp (6) + signature (6)


def unix_to_signing_ts(unix_s: float) -> int:
    """Unix seconds -> signing timestamp (10 us units since 2015-01-01)."""
    return max(0, int((unix_s - EPOCH_2015_UNIX_S) * 100_000))


@dataclass(slots=True)
class SigningCounters:
    """What the verifier accepted and why it rejected the rest."""

    accepted: int = 0
    unsigned: int = 0
    bad_signature: int = 0
    replayed: int = 0
    too_old: int = 0


class TimestampStore:
    """Monotonic signing timestamp, persisted to ``path`` (or kept in memory when None)."""

    def __init__(
        self,
        path: Path | None,
        *,
        wall_clock_s: Callable[[], float] = time.time,
        reserve_10us: int = 1_000_000,
    ) -> None:
        self._path = path
        self._wall = wall_clock_s
        self._reserve = reserve_10us
        self._mark = self._load()
        self.timestamp = max(self._mark, unix_to_signing_ts(self._wall()))

    def _load(self) -> int:
        if self._path is None:
            return 0
        try:
            return int(self._path.read_text().strip() or "0")
        except FileNotFoundError:
            return 0
        except (OSError, ValueError) as exc:
            _log.warning(
                "signing timestamp file %s unreadable (%s); starting from the clock",
                self._path,
                exc,
            )
            return 0

    def _persist(self, mark: int) -> None:
        self._mark = mark
        if self._path is None:
            return
        try:
            self._path.parent.mkdir(parents=True, exist_ok=True)
            tmp = self._path.with_suffix(self._path.suffix + ".tmp")
            tmp.write_text(f"{mark}\n")
            os.replace(tmp, self._path)
        except OSError as exc:
            _log.warning("cannot persist signing timestamp to %s: %s", self._path, exc)

    def current(self) -> int:
        """Our notion of now, as a signing timestamp (never behind anything sent or seen)."""
        return max(self.timestamp, unix_to_signing_ts(self._wall()))

    def observe(self, ts: int) -> None:
        """A validly signed frame carried ts: our next timestamps must exceed it."""
        if ts > self.timestamp:
            self.timestamp = ts

    def next(self) -> int:
        """Timestamp for the next outgoing frame (strictly increasing)."""
        self.timestamp = max(self.timestamp + 1, unix_to_signing_ts(self._wall()))
        if self.timestamp >= self._mark:
            self._persist(self.timestamp + self._reserve)
        return self.timestamp

    def flush(self) -> None:
        """Persist the current timestamp (on clean shutdown)."""
        self._persist(max(self._mark, self.timestamp + 1))


class SigningVerifier:
    """Checks incoming raw frames against one shared secret key."""

    def __init__(self, key: bytes, timestamps: TimestampStore) -> None:
        if len(key) != 32:
            raise ValueError(f"signing key has {len(key)} bytes; it must be exactly 32")
        self.key = key
        self.timestamps = timestamps
        self.streams: dict[tuple[int, int, int], int] = {}
        self.counters = SigningCounters()

    def verify(self, frame: bytes | bytearray) -> bool:
        """True when the (CRC-valid) MAVLink frame is correctly signed and fresh."""
        if len(frame) < 10 + 2 + _SIG_LEN or frame[0] != 0xFD or not frame[2] & _SIGNED_FLAG:
            self.counters.unsigned += 1
            return False
        link_id = frame[-13]
        tlow, thigh = struct.unpack_from("<IH", frame, len(frame) - 12)
        ts = tlow | (thigh << 32)
        digest = hashlib.sha256(self.key + bytes(frame[:-6])).digest()[:6]
        if digest != bytes(frame[-6:]):
            self.counters.bad_signature += 1
            return False
        key = (link_id, frame[5], frame[6])
        last = self.streams.get(key)
        if last is not None:
            if ts <= last:
                self.counters.replayed += 1
                return False
        elif ts + _TOO_OLD_10US < self.timestamps.current():
            self.counters.too_old += 1
            return False
        self.streams[key] = ts
        self.timestamps.observe(ts)
        self.counters.accepted += 1
        return True
