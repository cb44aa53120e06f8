"""The simulator as a process over UDP on 127.0.0.1: CLI contract, streams, peers, signals."""

from __future__ import annotations

import signal
import socket
import time
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as M

from sitl_harness.cli import main
from sitl_harness.process import vehicle_args
from tests.support.sim_process import SimProcess, free_udp_port

Received = list[tuple[M.MAVLink_message, tuple[str, int]]]


def _recv_msgs(sock: socket.socket, mav: M.MAVLink, until: float) -> Received:
    out: Received = []
    while time.monotonic() < until:
        sock.settimeout(max(0.001, until - time.monotonic()))
        try:
            data, addr = sock.recvfrom(65535)
        except TimeoutError:
            break
        out += [(m, addr) for m in mav.parse_buffer(data) or []]
    return out


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_three_vehicles_stream_to_gcs_answer_peers_and_stop_on_signal(
    tmp_path: Path, sig: int
) -> None:
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs.bind(("127.0.0.1", 0))
    port = gcs.getsockname()[1]
    mav = M.MAVLink(None, 255, 190)
    mav.robust_parsing = True
    with SimProcess(
        "--vehicles",
        "3",
        "--home",
        "27.535,-80.352,2",
        "--sysid-base",
        "10",
        "--listen-base",
        "0",
        "--gcs",
        f"udpout:127.0.0.1:{port}",
        "--speedup",
        "4",
        cwd=tmp_path,
    ) as sim:
        assert sorted(sim.vehicles) == [10, 11, 12]
        assert len([ln for ln in sim.lines if ln.startswith("vehicle ")]) == 3
        msgs = _recv_msgs(gcs, mav, time.monotonic() + 1.0)
        hb_from = {m.get_srcSystem() for m, _ in msgs if m.get_type() == "HEARTBEAT"}
        assert hb_from == {10, 11, 12}
        assert all(m.get_srcComponent() == 1 for m, _ in msgs)
        # Vehicle homes are offset (5 m east each) around the given home, at its altitude.
        homes = {m.get_srcSystem(): m for m, _ in msgs if m.get_type() == "GLOBAL_POSITION_INT"}
        assert homes[10].lat == 275350000 and homes[10].alt == 2000
        assert homes[11].lon > homes[10].lon
        # A second client, talking to vehicle 11's port, gets answers back (peer memory).
        peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        peer.bind(("127.0.0.1", 0))
        cmd = M.MAVLink_command_long_message(
            11,
            1,
            M.MAV_CMD_REQUEST_MESSAGE,
            0,
            M.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
            0,
            0,
            0,
            0,
            0,
            0,
        )
        peer.sendto(cmd.pack(mav), sim.vehicles[11])
        got = _recv_msgs(peer, mav, time.monotonic() + 1.0)
        kinds = {m.get_type() for m, _ in got}
        assert {"COMMAND_ACK", "AUTOPILOT_VERSION"} <= kinds
        assert {addr for _, addr in got} == {sim.vehicles[11]}
        peer.close()
        t0 = time.monotonic()
        assert sim.stop(sig) == 0
        assert time.monotonic() - t0 < 5.0
        assert any("stopped" in ln for ln in sim.lines)
        assert "Traceback" not in sim.stderr_text()
    gcs.close()


def test_speedup_runs_sim_time_faster_than_wall_time(tmp_path: Path) -> None:
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs.bind(("127.0.0.1", 0))
    port = gcs.getsockname()[1]
    mav = M.MAVLink(None, 255, 190)
    mav.robust_parsing = True
    with SimProcess(*vehicle_args((27.5, -80.3), port, 10), cwd=tmp_path):
        _recv_msgs(gcs, mav, time.monotonic() + 0.3)
        t0 = time.monotonic()
        msgs = _recv_msgs(gcs, mav, t0 + 1.5)
        wall = time.monotonic() - t0
        boot = [m.time_boot_ms for m, _ in msgs if m.get_type() == "GLOBAL_POSITION_INT"]
        hbs = [m for m, _ in msgs if m.get_type() == "HEARTBEAT"]
    ratio = (boot[-1] - boot[0]) / 1000.0 / wall
    assert 7.0 < ratio < 11.0
    assert 10 <= len(hbs) <= 17  # 1 Hz of sim time = ~10 per wall second
    gcs.close()


def test_fixed_listen_port_and_gcs_none(tmp_path: Path) -> None:
    port = free_udp_port()
    with SimProcess(
        "--home",
        "27.5,-80.3",
        "--listen-base",
        str(port),
        "--gcs",
        "none",
        "--flavour",
        "ardupilot",
        cwd=tmp_path,
    ) as sim:
        assert sim.vehicles == {1: ("127.0.0.1", port)}
        assert "flavour=ardupilot" in sim.lines[0] and "gcs=none" in sim.lines[0]


@pytest.mark.parametrize(
    "argv,needle",
    [
        ([], "--home"),
        (["--home", "27.5"], "LAT,LON"),
        (["--home", "95,10"], "latitude"),
        (["--home", "27,-80", "--vehicles", "0"], "--vehicles=0"),
        (["--home", "27,-80", "--vehicles", "x"], "--vehicles='x'"),
        (["--home", "27,-80", "--flavour", "inav"], "px4 or ardupilot"),
        (["--home", "27,-80", "--loss", "1.5"], "--loss=1.5"),
        (["--home", "27,-80", "--speedup", "0"], "--speedup=0"),
        (["--home", "27,-80", "--gcs", "tcp:host"], "udpout:HOST:PORT"),
        (["--home", "27,-80", "--signing-key", "abcd"], "64 hex digits"),
        (["--home", "27,-80", "--sysid-base", "250", "--vehicles", "10"], "--sysid-base"),
        (["--home", "27,-80", "--gcs-loss-action", "land"], "rtl, hold or none"),
        (["--home", "27,-80", "--gust-tau-s", "0"], "--gust-tau-s=0"),
        (["--home", "27,-80", "--drift", "5:20"], "SEQ:DISTANCE_M:AZIMUTH_DEG"),
        (["--home", "27,-80", "--wind-n-m-s", "nan"], "finite"),
        (["--home", "27,-80", "--mission-capacity", "0"], "--mission-capacity=0"),
        (["--home", "27,-80", "--wind-step", "60"], "T_S:N_M_S,E_M_S"),
        (["--home", "27,-80", "--wind-step=-1:3,0"], "--wind-step time=-1 must be >= 0"),
        (
            ["--home", "27,-80", "--wind-step", "60:inf,0"],
            "--wind-step north='inf' must be a finite",
        ),
        (["--home", "27,-80", "--wind-step", "60:3,x"], "--wind-step east='x' is not a number"),
        (
            ["--home", "27,-80", "--wind-step", "60:3,0", "--wind-step", "30:0,0"],
            "--wind-step='30:0,0' comes after a step at 60 s; give the steps in increasing time",
        ),
        (["--home", "27,-80", "--fail", "1"], "--fail='1' must be INDEX:T_S"),
        (["--home", "27,-80", "--fail", "one:5"], "--fail='one:5': vehicle index 'one' is not"),
        (
            ["--home", "27,-80", "--vehicles", "2", "--fail", "2:5"],
            "--fail='2:5': vehicle index 2 must be within 0..1",
        ),
        (["--home", "27,-80", "--fail=0:-5"], "--fail time=-5 must be >= 0"),
        (["--home", "27,-80", "--fail", "0:nan"], "--fail time='nan' must be a finite"),
        (
            ["--home", "27,-80", "--radio-out", "0:60"],
            "--radio-out='0:60' must be INDEX:START_S:END_S",
        ),
        (["--home", "27,-80", "--radio-out", "0:60:30"], "--radio-out end=30 must be > 60"),
        (["--home", "27,-80", "--radio-out", "1:60:90"], "vehicle index 1 must be within 0..0"),
        (["--home", "27,-80", "--bogus"], "unrecognized"),
    ],
)
def test_bad_arguments_give_one_line_and_exit_2(
    argv: list[str], needle: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(argv) == 2
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("sitl_harness: error: "), err
    assert needle in lines[0]


def test_failed_vehicle_falls_silent_but_keeps_its_port_and_the_process_runs(
    tmp_path: Path,
) -> None:
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs.bind(("127.0.0.1", 0))
    mav = M.MAVLink(None, 255, 190)
    mav.robust_parsing = True
    with SimProcess(
        "--vehicles",
        "2",
        *vehicle_args((27.5, -80.3), gcs.getsockname()[1], 10),
        "--fail",
        "1:2",
        cwd=tmp_path,
    ) as sim:
        # The first 0.5 s of wall time is 5 s of sim time: vehicle 1 (sysid 2) dies at 2 s.
        early = _recv_msgs(gcs, mav, time.monotonic() + 0.5)
        late = _recv_msgs(gcs, mav, time.monotonic() + 0.5)
        assert {m.get_srcSystem() for m, _ in early if m.get_type() == "HEARTBEAT"} == {1, 2}
        assert {m.get_srcSystem() for m, _ in late if m.get_type() == "HEARTBEAT"} == {1}
        # Its port is still bound (no ICMP error), but it answers nothing.
        cmd = M.MAVLink_command_long_message(
            2, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, M.MAVLINK_MSG_ID_HOME_POSITION, 0, 0, 0, 0, 0, 0
        )
        gcs.sendto(cmd.pack(mav), sim.vehicles[2])
        after = _recv_msgs(gcs, mav, time.monotonic() + 0.5)
        assert after and {m.get_srcSystem() for m, _ in after} == {1}
        assert sim.proc.poll() is None
        assert sim.stop() == 0
        assert "Traceback" not in sim.stderr_text()
    gcs.close()


def test_port_in_use_is_a_clean_error(tmp_path: Path) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
        with pytest.raises(RuntimeError, match="did not start"):
            SimProcess(
                "--home",
                "27,-80",
                "--listen-base",
                str(port),
                "--gcs",
                "none",
                cwd=tmp_path,
                timeout_s=5.0,
            )


def test_help_exits_0(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--help"]) == 0
    assert "--signing-key" in capsys.readouterr().out


def test_signing_over_udp(tmp_path: Path) -> None:
    import hashlib

    key = bytes(range(100, 132))
    state = tmp_path / "state"
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    signed = M.MAVLink(None, 255, 190)
    signed.robust_parsing = True
    signed.signing.secret_key = key
    signed.signing.sign_outgoing = True
    signed.signing.timestamp = int((time.time() - 1420070400) * 100_000)
    plain = M.MAVLink(None, 255, 190)
    plain.robust_parsing = True
    with SimProcess(
        *vehicle_args((27.5, -80.3), None),
        "--signing-key",
        key.hex(),
        "--signing-state-dir",
        str(state),
        cwd=tmp_path,
    ) as sim:
        addr = sim.vehicles[1]
        req = M.MAVLink_command_long_message(
            1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, M.MAVLINK_MSG_ID_HOME_POSITION, 0, 0, 0, 0, 0, 0
        )
        sock.sendto(req.pack(plain), addr)  # unsigned: dropped, but we become a peer
        frames = []
        deadline = time.monotonic() + 1.5
        while time.monotonic() < deadline:
            sock.settimeout(0.2)
            try:
                frames.append(sock.recvfrom(65535)[0])
            except TimeoutError:
                continue
        assert frames and all(f[2] & 1 for f in frames)  # every frame signed ...
        assert all(hashlib.sha256(key + f[:-6]).digest()[:6] == f[-6:] for f in frames)
        kinds = [m.get_type() for f in frames for m in plain.parse_buffer(f) or []]
        assert "COMMAND_ACK" not in kinds  # ... and the unsigned command was refused
        sock.sendto(req.pack(signed), addr)
        got: list[str] = []
        deadline = time.monotonic() + 2.0
        while time.monotonic() < deadline and "HOME_POSITION" not in got:
            sock.settimeout(0.2)
            try:
                data = sock.recvfrom(65535)[0]
            except TimeoutError:
                continue
            got += [m.get_type() for m in plain.parse_buffer(data) or []]
        assert "COMMAND_ACK" in got and "HOME_POSITION" in got
    assert (state / "signing-ts-1.txt").exists()
    sock.close()
