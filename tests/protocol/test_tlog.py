"""`gcs.mavlink.tlog`: the session's telemetry log, recorded at the link and read back with
pymavlink."""

from __future__ import annotations

import itertools
import logging
import os
from pathlib import Path
from typing import Any

import pytest
from pymavlink.dialects.v10 import common as mavlink1
from pymavlink.dialects.v20 import common as mavlink2

from gcs.core.errors import InputError
from gcs.link.endpoint import LinkCore, LinkSettings
from gcs.mavlink.tlog import FLUSH_BYTES, FLUSH_S, TlogRecorder
from tests.conftest import read_tlog

ADDR = ("127.0.0.1", 14560)
EPOCH_S = 1_765_000_000.0  # December 2025


class Clock:
    """Wall-clock seconds that move only when told (`step` on every reading)."""

    def __init__(self, step_s: float = 0.0) -> None:
        self.now_s = EPOCH_S
        self.step_s = step_s

    def __call__(self) -> float:
        self.now_s += self.step_s
        return self.now_s


def _vehicle() -> Any:
    return mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)


def _heartbeat(mav: Any) -> bytes:
    return bytes(mav.heartbeat_encode(2, 12, 0x81, 0, 4).pack(mav))


def _position(mav: Any, t_ms: int) -> bytes:
    return bytes(
        mav.global_position_int_encode(t_ms, 275345000, -803520000, 10000, 7000, 0, 0, 0, 0).pack(
            mav
        )
    )


def test_an_exchange_reads_back_with_pymavlink_every_frame_in_order(tmp_path: Path) -> None:
    path = tmp_path / "session.tlog"
    wire: list[bytes] = []
    core = LinkCore(LinkSettings(), lambda data, addr: wire.append(bytes(data)))
    with TlogRecorder.open(path, clock=Clock(step_s=0.001)) as rec:
        core.recorder = rec
        vehicle = _vehicle()
        expected: list[bytes] = []
        hb = _heartbeat(vehicle)
        core.receive(hb, ADDR, 0.0)
        expected.append(hb)
        core.kick(0.0)
        core.poll(0.0)  # our own heartbeat
        expected.append(wire[-1])
        core.send(mavlink2.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0), 1)
        expected.append(wire[-1])
        two = [_position(vehicle, 100), _position(vehicle, 140)]
        core.receive(two[0] + two[1], ADDR, 0.1)  # two frames in one datagram
        expected += two
        core.receive(b"\x00garbage\x01", ADDR, 0.2)  # no frame: nothing recorded
        core.receive(_position(vehicle, 180)[:-4], ADDR, 0.2)  # truncated: dropped
        v1 = mavlink1.MAVLink(None, srcSystem=1, srcComponent=1)
        old = bytes(v1.heartbeat_encode(2, 12, 0x81, 0, 4).pack(v1))  # a MAVLink 1 frame
        core.receive(old, ADDR, 0.3)
        expected.append(old)
        assert rec.frames == len(expected)
    msgs = read_tlog(path)
    assert [bytes(m.get_msgbuf()) for m in msgs] == expected
    assert [m.get_type() for m in msgs] == [
        "HEARTBEAT",
        "HEARTBEAT",
        "COMMAND_LONG",
        "GLOBAL_POSITION_INT",
        "GLOBAL_POSITION_INT",
        "HEARTBEAT",
    ]
    stamps = [m._timestamp for m in msgs]
    assert all(b > a for a, b in itertools.pairwise(stamps))
    assert EPOCH_S < stamps[0] < stamps[-1] < EPOCH_S + 1.0
    assert path.stat().st_size == sum(8 + len(f) for f in expected)


def test_a_stream_is_cut_into_frames_across_chunks(tmp_path: Path) -> None:
    path = tmp_path / "serial.tlog"
    vehicle = _vehicle()
    frames = [_heartbeat(vehicle), *(_position(vehicle, 20 * k) for k in range(5))]
    data = b"\x55\xaa noise " + b"".join(frames)
    with TlogRecorder.open(path, clock=Clock(step_s=0.01)) as rec:
        for i in range(0, len(data), 7):  # chunks that split every frame
            rec.received(data[i : i + 7], stream=True)
    assert [bytes(m.get_msgbuf()) for m in read_tlog(path)] == frames


def test_records_are_written_by_size_and_by_time_and_memory_stays_bounded(tmp_path: Path) -> None:
    path = tmp_path / "long.tlog"
    clock = Clock()
    frame = _position(_vehicle(), 0)
    record = 8 + len(frame)
    rec = TlogRecorder.open(path, clock=clock)
    n = 3 * FLUSH_BYTES // record
    for k in range(n):
        rec.sent(frame)
        on_disk = path.stat().st_size
        assert (k + 1) * record - on_disk < FLUSH_BYTES + record  # what waits in memory
    assert path.stat().st_size >= 2 * FLUSH_BYTES
    before = path.stat().st_size
    clock.now_s += FLUSH_S
    rec.sent(frame)  # a second later: everything is on disk
    assert path.stat().st_size == (n + 1) * record > before
    rec.close()
    rec.sent(frame)  # closed: ignored
    assert path.stat().st_size == (n + 1) * record


def test_timestamps_never_go_back_with_the_clock(tmp_path: Path) -> None:
    path = tmp_path / "back.tlog"
    clock = Clock()
    frame = _heartbeat(_vehicle())
    with TlogRecorder.open(path, clock=clock) as rec:
        rec.sent(frame)
        clock.now_s -= 3600.0  # the clock is set back an hour
        rec.sent(frame)
        clock.now_s += 3600.5
        rec.sent(frame)
    stamps = [m._timestamp for m in read_tlog(path)]
    assert stamps == [pytest.approx(EPOCH_S), pytest.approx(EPOCH_S), pytest.approx(EPOCH_S + 0.5)]


@pytest.mark.skipif(not os.path.exists("/dev/full"), reason="needs /dev/full (Linux)")
def test_a_write_error_warns_once_and_stops_recording_without_raising(
    caplog: pytest.LogCaptureFixture,
) -> None:
    clock = Clock(step_s=FLUSH_S)  # every record is due to be written
    core = LinkCore(LinkSettings(), lambda data, addr: None)
    rec = TlogRecorder.open(Path("/dev/full"), clock=clock)  # a disk that is full
    core.recorder = rec
    with caplog.at_level(logging.WARNING, logger="gcs.mavlink.tlog"):
        for k in range(5):
            core.receive(_heartbeat(_vehicle()), ADDR, float(k))  # the link goes on
            core.send(mavlink2.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))
        rec.close()
    warnings = [r for r in caplog.records if r.name == "gcs.mavlink.tlog"]
    assert len(warnings) == 1
    assert "No space left on device; recording stopped" in warnings[0].getMessage()
    assert not rec.recording and rec.error is not None
    assert core.counters.frames_out == 5


def test_an_unwritable_path_is_one_line_naming_the_option(tmp_path: Path) -> None:
    with pytest.raises(InputError) as exc:
        TlogRecorder.open(tmp_path)  # a folder
    assert str(exc.value) == (
        f"--tlog: {tmp_path}: Is a directory; fix: give a file name, not a folder"
    )
    blocker = tmp_path / "file"
    blocker.write_text("")
    with pytest.raises(
        InputError,
        match=r"^station.toml: tlog: .*/file/x\.tlog: Not a "
        r"directory; fix: ",
    ):
        TlogRecorder.open(blocker / "x.tlog", option="station.toml: tlog")


def test_append_keeps_an_earlier_session(tmp_path: Path) -> None:
    path = tmp_path / "station.tlog"
    frame = _heartbeat(_vehicle())
    for _ in range(2):
        with TlogRecorder.open(path, append=True, clock=Clock()) as rec:
            rec.sent(frame)
    assert len(read_tlog(path)) == 2
