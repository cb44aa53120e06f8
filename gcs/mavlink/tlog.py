"""Telemetry logs (``.tlog``): every MAVLink frame the link receives or sends, as it went over
the wire, in the format of MAVProxy and Mission Planner.

Contract
--------
A ``.tlog`` is a sequence of records, each an 8-byte big-endian unsigned integer (the wall-clock
time in microseconds since the Unix epoch) followed by one whole MAVLink frame (1 or 2, signed or
not). pymavlink reads it (``mavutil.mavlink_connection(path)``), and so do MAVProxy, Mission
Planner, QGroundControl and the usual log tools. Timestamps never decrease (a clock set back
repeats the last one).

`TlogRecorder.open(path, option=...)` creates the file's folder and opens it (``append``: add
to an existing log, e.g. a restarted ground station's); a path that cannot be written is one
`InputError` line: ``<option>: <path>: <reason>; fix: <how>``, raised before anything is sent.

The link calls `received(data, stream=...)` with every chunk of bytes it reads and `sent(data)`
with every frame it sends (`gcs.link.endpoint.LinkCore.recorder`). Frames are cut out of the bytes
by their headers: a datagram holds whole frames (a truncated one is dropped with the datagram), a
stream's partial frame waits for the next chunk; bytes that start no frame are skipped. No
checksum is checked: what was received is recorded, and a frame the link's parser drops for a
bad CRC is in the log as it arrived.

Memory is bounded: records are buffered and written (and flushed to the operating system) once
`FLUSH_BYTES` are waiting or `FLUSH_S` of wall time have passed since the last write, and on
`flush` / `close`; a stream's partial frame is at most one frame (280 bytes). Recording never
raises into the link: on a write error one warning is logged (and kept in `error`), the file
is closed and recording stops (the flight goes on).
"""

from __future__ import annotations

import errno
import logging
import os
import struct
import time
from collections.abc import Callable
from pathlib import Path
from types import TracebackType
from typing import IO, Protocol

from gcs.core.errors import InputError

log = logging.getLogger(__name__)

__all__ = ["FLUSH_BYTES", "FLUSH_S", "FrameRecorder", "TlogRecorder"]

FLUSH_BYTES = 64 * 1024  # write once this much is buffered
FLUSH_S = 1.0  # ... or this long (wall seconds) after the last write
_V1, _V2 = 0xFE, 0xFD  # MAVLink start-of-frame markers
_V2_SIGNED = 0x01  # incompat flag: a 13-byte signature follows the checksum
_TIME = struct.Struct(">Q")


class FrameRecorder(Protocol):
    """What the link hands every frame to (`gcs.link.endpoint.LinkCore.recorder`)."""

    def received(self, data: bytes, *, stream: bool) -> None:
        """Bytes read from the link: a whole datagram, or a stream's chunk (`stream`)."""

    def sent(self, data: bytes) -> None:
        """One whole frame sent on the link."""


def _frame_length(buf: bytes | bytearray, start: int) -> int | None:
    """The length (bytes) of the frame starting at `start`, None while its header is short."""
    if buf[start] == _V1:
        return 6 + buf[start + 1] + 2 if len(buf) - start >= 2 else None
    if len(buf) - start < 3:
        return None
    signature = 13 if buf[start + 2] & _V2_SIGNED else 0
    return 10 + buf[start + 1] + 2 + signature


class TlogRecorder:
    """Writes a ``.tlog`` (see the module docstring). Use `open`; a context manager."""

    def __init__(self, file: IO[bytes], path: Path, clock: Callable[[], float] = time.time) -> None:
        self.path = path
        self._file: IO[bytes] | None = file
        self._clock = clock  # wall-clock seconds since the Unix epoch
        self._buf = bytearray()
        self._partial = bytearray()  # a stream's frame not yet whole
        self._last_us = 0
        self._last_write_s = clock()
        self.frames = 0  # recorded so far (written or buffered)
        self.error: str | None = None  # why recording stopped early, if it did

    @classmethod
    def open(
        cls,
        path: Path,
        *,
        option: str = "--tlog",
        append: bool = False,
        clock: Callable[[], float] = time.time,
    ) -> TlogRecorder:
        """Open `path` for recording (its folder is created); `append` keeps what is in it.
        `InputError` naming `option` when it cannot be written."""
        try:
            try:
                path.parent.mkdir(parents=True, exist_ok=True)
            except FileExistsError:  # a file where a folder of the path should be
                raise NotADirectoryError(errno.ENOTDIR, os.strerror(errno.ENOTDIR)) from None
            file = path.open("ab" if append else "wb", buffering=0)
        except OSError as exc:
            raise InputError(f"{option}: {path}: {exc.strerror or exc}; fix: {_fix(exc)}") from None
        return cls(file, path, clock)

    @property
    def recording(self) -> bool:
        """False once closed or stopped by a write error."""
        return self._file is not None

    def received(self, data: bytes, *, stream: bool) -> None:
        """Record the frames in bytes read from the link (see the module docstring)."""
        if self._file is None:
            return
        if not stream:
            if data and data[0] in (_V1, _V2) and _frame_length(data, 0) == len(data):
                self._record(data)  # the usual datagram: one whole frame
            else:
                self._cut(bytearray(data), keep_partial=False)
            return
        self._partial += data
        self._partial = self._cut(self._partial, keep_partial=True)

    def sent(self, data: bytes) -> None:
        """Record one frame sent on the link."""
        if self._file is not None:
            self._record(data)

    def _cut(self, buf: bytearray, *, keep_partial: bool) -> bytearray:
        """Record every whole frame in `buf`; returns what is left of a partial last frame
        (empty unless `keep_partial`)."""
        i, n = 0, len(buf)
        while i < n:
            if buf[i] not in (_V1, _V2):
                i += 1
                continue
            length = _frame_length(buf, i)
            if length is None or i + length > n:
                break
            self._record(bytes(buf[i : i + length]))
            i += length
        return buf[i:] if keep_partial else bytearray()  # shorter than one frame

    def _record(self, frame: bytes | bytearray) -> None:
        now_s = self._clock()
        us = max(int(now_s * 1e6), self._last_us)
        self._last_us = us
        self._buf += _TIME.pack(us)
        self._buf += frame
        self.frames += 1
        if len(self._buf) >= FLUSH_BYTES or now_s - self._last_write_s >= FLUSH_S:
            self.flush()

    def flush(self) -> None:
        """Write what is buffered (the operating system has it when this returns)."""
        if self._file is None or not self._buf:
            return
        self._last_write_s = self._clock()
        data, self._buf = memoryview(bytes(self._buf)), bytearray()
        try:
            while data:
                written = self._file.write(data)
                if not written:
                    raise OSError(errno.EIO, "the file took no bytes")
                data = data[written:]
        except (OSError, ValueError) as exc:
            self.error = (
                f"{getattr(exc, 'strerror', None) or exc}; recording stopped after "
                f"{self.frames} frame(s) (the link went on)"
            )
            log.warning("tlog %s: %s", self.path, self.error)
            self._stop()

    def close(self) -> None:
        """Write what is buffered and close the file (idempotent)."""
        self.flush()
        self._stop()

    def _stop(self) -> None:
        file, self._file = self._file, None
        self._buf = bytearray()
        self._partial = bytearray()
        if file is not None:
            try:
                file.close()
            except OSError as exc:
                log.warning("tlog %s: %s", self.path, exc.strerror or exc)

    def __enter__(self) -> TlogRecorder:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


def _fix(exc: OSError) -> str:
    if exc.errno == errno.EISDIR:
        return "give a file name, not a folder"
    if exc.errno in (errno.EACCES, errno.EPERM, errno.EROFS):
        return "choose a path in a folder you can write to"
    if exc.errno == errno.ENOTDIR:
        return "a part of the path is a file, not a folder; choose another path"
    if exc.errno == errno.ENOSPC:
        return "free some disk space or choose another disk"
    return "choose another path"
