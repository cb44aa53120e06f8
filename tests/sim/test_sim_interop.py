"""Independent MAVLink implementations against the simulator over UDP on 127.0.0.1.

MAVSDK (the native 4.x binding) as the GCS: discovery, telemetry, 500-item mission_raw upload and
download compared field by field, clear, arm, take-off, offboard velocity, land, disarm.
MAVProxy's ``wp load`` of a QGC WPL 110 file (skipped with the reason when it cannot run).
"""

from __future__ import annotations

import math
import shutil
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from pymavlink.dialects.v20 import common as M

from sitl_harness.process import vehicle_args
from tests.support.sim_process import SimProcess, free_udp_port

mavsdk = pytest.importorskip("mavsdk")
from mavsdk.plugins.action.action import Action  # noqa: E402
from mavsdk.plugins.mission_raw.mission_raw import MissionItem, MissionRaw  # noqa: E402
from mavsdk.plugins.offboard.offboard import Offboard, VelocityNedYaw  # noqa: E402
from mavsdk.plugins.telemetry.telemetry import Telemetry  # noqa: E402

SPEEDUP = 4.0
HOME = (27.535, -80.352)
WALL_GUARD_S = 60.0  # a hang guard only: what the vehicle must do is timed on its own clock


def vehicle_s(tel: Any) -> float:
    """The vehicle's clock: the `time_boot_ms` of its latest ATTITUDE (5 Hz of its time), as
    MAVSDK's telemetry reports it."""
    return float(tel.attitude_euler().timestamp_us) / 1e6


def wait_for(
    cond: Callable[[], bool], what: str, tel: Any = None, within_s: float | None = None
) -> None:
    """Poll until `cond()`; with `tel`, fail if `within_s` seconds of the vehicle's time pass
    first. The wall deadline only guards against a hang."""
    start_s = vehicle_s(tel) if tel is not None else 0.0
    deadline = time.monotonic() + WALL_GUARD_S
    while not cond():
        if tel is not None and within_s is not None and vehicle_s(tel) - start_s > within_s:
            assert cond(), f"no {what} within {within_s} s of the vehicle's time"
            return
        assert time.monotonic() < deadline, f"hung for {WALL_GUARD_S} s waiting for {what}"
        time.sleep(0.02)  # poll interval


def wait_vehicle_s(
    tel: Any, duration_s: float, *, stream: Callable[[], None] | None = None
) -> None:
    """Let `duration_s` of the vehicle's time pass (calling `stream` meanwhile, 20 times a
    second of wall time)."""
    until_s = vehicle_s(tel) + duration_s
    deadline = time.monotonic() + WALL_GUARD_S
    while vehicle_s(tel) < until_s:
        if stream is not None:
            stream()
        assert time.monotonic() < deadline, f"hung for {WALL_GUARD_S} s: the vehicle's clock"
        time.sleep(0.05)  # poll interval (and the stream's)


@pytest.fixture
def mavsdk_gcs(tmp_path: Path) -> Iterator[tuple[Any, SimProcess]]:
    port = free_udp_port()
    # MAVSDK's heartbeat is 1 Hz of *wall* time, i.e. 1/SPEEDUP Hz of sim time: the vehicle's
    # GCS-loss failsafe is set well above that gap so it does not fire mid-test.
    sim = SimProcess(
        *vehicle_args(HOME, port, SPEEDUP),
        "--gcs-loss-timeout-s",
        "30",
        cwd=tmp_path,
    )
    cfg = mavsdk.Configuration.create_with_component_type(mavsdk.ComponentType.GROUND_STATION)
    m = mavsdk.Mavsdk(cfg)
    try:
        m.add_any_connection(f"udpin://127.0.0.1:{port}")
        system = m.first_autopilot(10.0)
        assert system is not None, "MAVSDK did not discover the simulated autopilot"
        yield system, sim
    finally:
        m.destroy()
        assert sim.stop() == 0


def mission_items(n: int) -> list[Any]:
    items = []
    for i in range(n):
        items.append(
            MissionItem(
                seq=i,
                frame=M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                command=M.MAV_CMD_NAV_TAKEOFF if i == 0 else M.MAV_CMD_NAV_WAYPOINT,
                current=1 if i == 0 else 0,
                autocontinue=1,
                param1=float(i % 3),
                param2=2.5,
                param3=0.0,
                param4=float("nan") if i % 2 else 90.0,
                x=round((HOME[0] + 1e-5 * i) * 1e7),
                y=round((HOME[1] - 7e-6 * i) * 1e7),
                z=10.0 + 0.25 * (i % 11),
                mission_type=0,
            )
        )
    return items


def _same(a: float, b: float) -> bool:
    return (math.isnan(a) and math.isnan(b)) or a == b


@pytest.mark.interop
def test_mavsdk_mission_raw_and_flight(mavsdk_gcs: tuple[Any, SimProcess]) -> None:
    system, _sim = mavsdk_gcs
    tel, act, mr, off = Telemetry(system), Action(system), MissionRaw(system), Offboard(system)

    # Telemetry: position (GLOBAL_POSITION_INT), the vehicle's clock (ATTITUDE), home (every
    # 5 s), flight mode from the heartbeat (1 Hz). Bounds below are in the vehicle's seconds:
    # its stream periods and its own limits (climb 3 m/s, descent 1.5 m/s, disarm 2 s after
    # landing), with room to spare.
    wait_for(lambda: abs(tel.position().latitude_deg - HOME[0]) < 1e-6, "position")
    assert tel.position().longitude_deg == pytest.approx(HOME[1], abs=1e-6)
    wait_for(lambda: vehicle_s(tel) > 0.0, "ATTITUDE")
    wait_for(lambda: abs(tel.home().latitude_deg - HOME[0]) < 1e-6, "home position", tel, 11.0)
    assert not tel.armed() and not tel.in_air()

    # 500 items up and back, every field compared (floats survive as float32).
    items = mission_items(500)
    mr.upload_mission(items)
    back = mr.download_mission()
    assert len(back) == 500
    for a, b in zip(items, back, strict=True):
        for f in ("seq", "frame", "command", "current", "autocontinue", "x", "y", "mission_type"):
            assert getattr(a, f) == getattr(b, f), (a.seq, f)
        for f in ("param1", "param2", "param3", "param4"):
            assert _same(getattr(a, f), getattr(b, f)), (a.seq, f)
        assert b.z == pytest.approx(a.z, abs=1e-5)
    mr.clear_mission()
    assert len(mr.download_mission()) == 0

    # Arm, take off (NaN altitude: the default 10 m).
    act.arm()
    wait_for(tel.armed, "armed", tel, 3.0)
    act.takeoff()
    wait_for(lambda: tel.position().relative_altitude_m > 9.0, "take-off", tel, 20.0)
    wait_for(tel.in_air, "in air", tel, 3.0)

    # Offboard needs > 1 s of setpoints before the switch: stream 2 s first, then start.
    def hover() -> None:
        off.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))

    wait_vehicle_s(tel, 2.0, stream=hover)
    off.start()
    p0 = tel.position()
    off.set_velocity_ned(VelocityNedYaw(2.0, 0.0, 0.0, 0.0))  # 2 m/s north ...
    wait_vehicle_s(tel, 5.0)  # ... for 5 s of the vehicle's time (its clock: 0.2 s steps)
    off.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
    wait_vehicle_s(tel, 1.5)
    p1 = tel.position()
    dn = (p1.latitude_deg - p0.latitude_deg) * 110_800
    de = (p1.longitude_deg - p0.longitude_deg) * 110_800 * math.cos(math.radians(HOME[0]))
    assert 8.0 < dn < 12.5, (dn, de)  # about 10 m north (first-order lag: a bit less)
    assert abs(de) < 0.5, (dn, de)  # ... and not east
    off.stop()

    # Land; the vehicle disarms by itself on the ground (PX4 COM_DISARM_LAND).
    act.land()
    wait_for(lambda: not tel.in_air(), "landed", tel, 20.0)
    wait_for(lambda: not tel.armed(), "auto-disarm", tel, 5.0)
    # An explicit disarm on the ground is accepted too.
    act.arm()
    wait_for(tel.armed, "re-armed", tel, 3.0)
    act.disarm()
    wait_for(lambda: not tel.armed(), "disarmed", tel, 3.0)


def _mavproxy() -> str | None:
    found = shutil.which("mavproxy.py") or str(Path(sys.executable).parent / "mavproxy.py")
    return found if Path(found).exists() else None


@pytest.mark.interop
@pytest.mark.parametrize("flavour", ["ardupilot", "px4"])
def test_mavproxy_wp_load(tmp_path: Path, flavour: str) -> None:
    exe = _mavproxy()
    if exe is None:
        pytest.skip("MAVProxy is not installed (pip install MAVProxy)")
    wps = [  # seq, current, frame, command, p1..p4, lat, lon, alt, autocontinue
        (0, 1, 0, 16, 0, 0, 0, 0, HOME[0], HOME[1], 0.0, 1),
        (1, 0, 3, 22, 0, 0, 0, 0, HOME[0], HOME[1], 10.0, 1),
        (2, 0, 3, 16, 0, 2, 0, 0, HOME[0] + 0.0005, HOME[1], 10.0, 1),
        (3, 0, 3, 16, 3, 2, 0, 0, HOME[0] + 0.0005, HOME[1] + 0.0005, 12.0, 1),
        (4, 0, 3, 21, 0, 0, 0, 0, HOME[0], HOME[1] + 0.0005, 0.0, 1),
    ]
    path = tmp_path / "mission.waypoints"
    path.write_text(
        "QGC WPL 110\n"
        + "".join(
            "\t".join(f"{v:.7f}" if isinstance(v, float) else str(v) for v in w) + "\n" for w in wps
        )
    )
    port = free_udp_port()
    # MAVProxy's wp load does not retry the NO_SPACE of a just-booted ArduCopter.
    with SimProcess(
        "--home",
        f"{HOME[0]},{HOME[1]}",
        "--listen-base",
        str(port),
        "--gcs",
        "none",
        "--flavour",
        flavour,
        "--mission-ready-s",
        "0",
        cwd=tmp_path,
    ) as sim:
        log = (tmp_path / "mavproxy.log").open("w")
        proxy = subprocess.Popen(
            [
                exe,
                "--master",
                f"udpout:127.0.0.1:{port}",
                "--target-system",
                "1",
                "--non-interactive",
                "--state-basedir",
                str(tmp_path),
                "--cmd",
                f"wp load {path}",
            ],
            cwd=tmp_path,
            stdout=log,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
        )
        try:
            deadline = time.monotonic() + 30
            text = ""
            while time.monotonic() < deadline and "ACCEPTED" not in text:
                time.sleep(0.1)
                text = (tmp_path / "mavproxy.log").read_text(errors="replace")
                if proxy.poll() is not None:
                    break
            if "ACCEPTED" not in text and ("No module" in text or "Error" in text[:2000]):
                pytest.skip(f"MAVProxy cannot run here: {text[-500:]}")
            assert "ACCEPTED" in text, text[-2000:]
        finally:
            proxy.terminate()
            try:
                proxy.wait(10)
            except subprocess.TimeoutExpired:
                proxy.kill()
                proxy.wait(5)
            log.close()
        # Read the mission back with pymavlink and compare with the file.
        got = _download(sim.vehicles[1])
    start = 1 if flavour == "ardupilot" else 0  # ArduPilot keeps its own home at seq 0
    assert len(got) == len(wps)
    for w, item in zip(wps[start:], got[start:], strict=True):
        assert (item.seq, item.frame, item.command) == (w[0], w[2], w[3])
        # MAVProxy converts with int(x * 1e7) (truncation): allow 1e-7 deg.
        assert abs(item.x - w[8] * 1e7) <= 1.0 and abs(item.y - w[9] * 1e7) <= 1.0
        assert item.z == pytest.approx(w[10], abs=1e-4)
        # ArduPilot stores no acceptance radius (param2): it reads back 0, as on ArduCopter.
        param2 = 0.0 if flavour == "ardupilot" else w[5]
        assert item.param1 == pytest.approx(w[4]) and item.param2 == pytest.approx(param2)


def _download(addr: tuple[str, int]) -> list[Any]:
    import socket

    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    mav = M.MAVLink(None, 255, 190)
    mav.robust_parsing = True
    try:
        sock.sendto(M.MAVLink_mission_request_list_message(1, 1, 0).pack(mav), addr)
        items: dict[int, Any] = {}
        count = None
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            sock.settimeout(0.3)
            try:
                data, _ = sock.recvfrom(65535)
            except TimeoutError:
                nxt = len(items) if count is not None else None
                msg = (
                    M.MAVLink_mission_request_int_message(1, 1, nxt, 0)
                    if nxt is not None
                    else M.MAVLink_mission_request_list_message(1, 1, 0)
                )
                sock.sendto(msg.pack(mav), addr)
                continue
            for m in mav.parse_buffer(data) or []:
                if m.get_type() == "MISSION_COUNT" and m.target_system == 255 and count is None:
                    count = m.count
                elif m.get_type() == "MISSION_ITEM_INT" and m.target_system == 255:
                    items[m.seq] = m
                else:
                    continue
                if count is not None and len(items) < count:
                    sock.sendto(
                        M.MAVLink_mission_request_int_message(1, 1, len(items), 0).pack(mav), addr
                    )
            if count is not None and len(items) == count:
                sock.sendto(M.MAVLink_mission_ack_message(1, 1, 0, 0).pack(mav), addr)
                return [items[i] for i in range(count)]
        raise AssertionError("download timed out")
    finally:
        sock.close()
