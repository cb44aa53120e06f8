"""gcs.flight.upload through gcs.link.endpoint against the simulator (a child process) over UDP on
127.0.0.1.

Sim time runs `SPEEDUP` times faster than wall time and the link runs its timers on the same
scale (`time_scale`), so every protocol timeout is the one a real vehicle would see. Every
wait is bounded; nothing sleeps to paper over a race.
"""

from __future__ import annotations

import asyncio
import math
import socket
import threading
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from gcs.flight.upload import UploadReport, download, upload_and_verify, upload_fleet
from gcs.link.endpoint import LinkSettings, MavlinkLink
from gcs.mavlink.ardupilot import stored_item
from gcs.mavlink.items import MissionItem
from gcs.mavlink.protocol import compare_items
from gcs.planfile.read import VehicleJob
from sitl_harness.process import vehicle_args
from tests.support.sim_process import LOCKSTEP, SimProcess, free_udp_port

SPEEDUP = 10.0
HOME = (27.535, -80.352)
WALL_LIMIT_S = 60.0  # no test here may take longer: a hang fails instead of blocking CI
FORBIDDEN = ("COMMAND_LONG", "COMMAND_INT", "SET_MODE", "MISSION_SET_CURRENT")


def mission(
    n: int, *, flavour: str = "px4", alt_m: float = 7.0, east: int = 0
) -> tuple[MissionItem, ...]:
    """n items: take-off then way-points (ArduPilot: home at seq 0 first), NaN yaw for PX4."""
    frame = 3 if flavour == "ardupilot" else 6
    yaw = 0.0 if flavour == "ardupilot" else math.nan
    items = []
    for i in range(n):
        lat_e7 = round((HOME[0] + 1e-5 * i) * 1e7)
        lon_e7 = round((HOME[1] - 7e-6 * i + 1e-4 * east) * 1e7)
        if flavour == "ardupilot" and i == 0:
            items.append(MissionItem(0, 0, 16, 1, 1, 0.0, 0.0, 0.0, 0.0, lat_e7, lon_e7, 0.0))
            continue
        first = i == (1 if flavour == "ardupilot" else 0)
        items.append(
            MissionItem(
                i,
                frame,
                22 if first else 16,
                int(i == 0),
                1,
                0.0,
                1.0 + (i % 3),
                0.0,
                yaw,
                lat_e7,
                lon_e7,
                alt_m + 0.25 * (i % 7),
            )
        )
    return tuple(items)


def start_sim(tmp_path: Path, *args: str, gcs_port: int | None) -> SimProcess:
    return SimProcess(
        *vehicle_args(HOME, gcs_port, SPEEDUP),
        "--gcs-loss-action",
        "none",
        *LOCKSTEP,
        *args,
        cwd=tmp_path,
    )


def run(coro: Any) -> Any:
    async def bounded() -> Any:
        return await asyncio.wait_for(coro, WALL_LIMIT_S)

    return asyncio.run(bounded())


def no_start_commands(link: MavlinkLink) -> None:
    sent = link.counters.sent_by_type
    assert not [k for k in FORBIDDEN if sent.get(k)], sent


@pytest.fixture
def sim_factory(tmp_path: Path) -> Iterator[Callable[..., tuple[SimProcess, int]]]:
    sims: list[SimProcess] = []

    def make(*args: str) -> tuple[SimProcess, int]:
        port = free_udp_port()
        sims.append(start_sim(tmp_path, *args, gcs_port=port))
        return sims[-1], port

    yield make
    for sim in sims:
        assert sim.stop() == 0, sim.stderr_text()


@pytest.mark.parametrize("loss", [0.0, 0.05, pytest.param(0.2, marks=pytest.mark.slow)])
def test_500_items_upload_and_verify_despite_loss(
    sim_factory: Callable[..., tuple[SimProcess, int]], loss: float
) -> None:
    _sim, port = sim_factory("--loss", str(loss), "--seed", "11")
    items = mission(500)

    async def main() -> tuple[UploadReport, tuple[MissionItem, ...], int]:
        async with MavlinkLink(f"udpin:127.0.0.1:{port}", time_scale=SPEEDUP) as link:
            report = await upload_and_verify(link, VehicleJob(1, "aup-1", "px4", items))
            back = await download(link, 1)
            no_start_commands(link)
            return report, back.items, link.counters.early_replies

    report, back, early = run(main())
    assert report.ok and report.verified, report.error
    assert (report.items, report.vehicle_items, report.stage) == (500, 500, "done")
    assert compare_items(items, back) == []  # an independent second read-back
    # Early replies (gcs.link.endpoint): the first arrival of every request of the upload and of
    # every item but the last of the two downloads (a re-sent one takes the normal way).
    assert 0.95 * (500 + 2 * 499) <= early <= 500 + 2 * 499
    if loss == 0.0:
        assert report.retries == 0
    else:
        assert report.retries > 0  # the loss was real


@pytest.mark.slow
def test_30_percent_loss_ends_in_success_or_a_clean_timeout(
    sim_factory: Callable[..., tuple[SimProcess, int]],
) -> None:
    _sim, port = sim_factory("--loss", "0.3", "--seed", "5")
    items = mission(500)
    timeout_s = 200.0  # sim seconds: 20 s of wall time

    async def main() -> UploadReport:
        async with MavlinkLink(f"udpin:127.0.0.1:{port}", time_scale=SPEEDUP) as link:
            report = await upload_and_verify(
                link, VehicleJob(1, "aup-1", "px4", items), timeout_s=timeout_s
            )
            no_start_commands(link)
            return report

    report = run(main())
    assert report.seconds <= timeout_s + 30.0  # bounded (the read-back after a failure too)
    if report.ok:
        assert report.verified and report.vehicle_items == 500
    else:
        assert not report.verified
        assert report.error and "\n" not in report.error
        assert any(word in report.error for word in ("timed out", "did not finish", "cancelled"))


def test_five_aups_on_one_endpoint_upload_concurrently(
    sim_factory: Callable[..., tuple[SimProcess, int]],
) -> None:
    sim, port = sim_factory("--vehicles", "5", "--loss", "0.05", "--seed", "2")
    jobs = [VehicleJob(s, f"aup-{s}", "px4", mission(150 + 10 * s, east=s)) for s in range(1, 6)]
    progress: dict[int, set[str]] = {}

    def on_progress(sysid: int, stage: str, _fraction: float) -> None:
        progress.setdefault(sysid, set()).add(stage)

    async def main() -> tuple[tuple[UploadReport, ...], list[tuple[MissionItem, ...]]]:
        async with MavlinkLink(f"udpin:127.0.0.1:{port}", time_scale=SPEEDUP) as link:
            reports = await upload_fleet(link, jobs, on_progress=on_progress)
            backs = [(await download(link, s)).items for s in range(1, 6)]
            no_start_commands(link)
            assert sorted(v.sysid for v in link.vehicles()) == [1, 2, 3, 4, 5]
            return reports, backs

    reports, backs = run(main())
    assert [r.sysid for r in reports] == [1, 2, 3, 4, 5]
    assert all(r.ok for r in reports), [r.error for r in reports]
    for job, back in zip(jobs, backs, strict=True):
        assert compare_items(job.items, back) == []  # each vehicle got its own mission
    assert all({"discover", "upload", "verify", "done"} <= stages for stages in progress.values())
    # Concurrent, not one after the other: the slowest took far less than the sum.
    assert max(r.seconds for r in reports) < 0.8 * sum(r.seconds for r in reports)
    assert len(sim.vehicles) == 5


class ItemCutter:
    """A UDP relay GCS <-> vehicle that, once armed, drops our MISSION_ITEM_INTs from a seq on
    (the link cut mid-upload); everything else passes."""

    def __init__(self, vehicle: tuple[str, int]) -> None:
        self.vehicle = vehicle
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.port = int(self.sock.getsockname()[1])
        self.cut_from_seq: int | None = None
        self.dropped = 0
        self._gcs: tuple[str, int] | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data, addr = self.sock.recvfrom(65535)
            except TimeoutError:
                continue
            except OSError:
                return
            if addr == self.vehicle:
                if self._gcs is not None:
                    self.sock.sendto(data, self._gcs)
                continue
            self._gcs = addr
            # MAVLink 2: msgid in bytes 7..9; MISSION_ITEM_INT (73) has seq at payload 28..29.
            if (
                self.cut_from_seq is not None
                and len(data) > 40
                and data[0] == 0xFD
                and int.from_bytes(data[7:10], "little") == 73
                and int.from_bytes(data[10 + 28 : 10 + 30], "little") >= self.cut_from_seq
            ):
                self.dropped += 1
                continue
            self.sock.sendto(data, self.vehicle)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2)
        self.sock.close()


def test_ardupilot_upload_cut_mid_way_is_reported_as_a_partial_mission(tmp_path: Path) -> None:
    n, cut_at = 300, 150
    old = mission(n, flavour="ardupilot", alt_m=7.0)
    new = mission(n, flavour="ardupilot", alt_m=12.0)
    with start_sim(tmp_path, "--flavour", "ardupilot", gcs_port=None) as sim:
        relay = ItemCutter(sim.vehicles[1])
        try:

            async def main() -> tuple[UploadReport, UploadReport, tuple[MissionItem, ...]]:
                url = f"udpout:127.0.0.1:{relay.port}"
                async with MavlinkLink(url, LinkSettings(), time_scale=SPEEDUP) as link:
                    first = await upload_and_verify(link, VehicleJob(1, "aup-1", "ardupilot", old))
                    relay.cut_from_seq = cut_at
                    second = await upload_and_verify(link, VehicleJob(1, "aup-1", "ardupilot", new))
                    relay.cut_from_seq = None
                    back = (await download(link, 1)).items
                    no_start_commands(link)
                    return first, second, back

            first, second, back = run(main())
        finally:
            relay.close()
    assert first.ok
    assert relay.dropped > 0
    assert not second.ok and not second.verified and second.stage == "upload"
    assert second.error is not None and "partial mission" in second.error
    assert "do not fly it" in second.error and second.vehicle_items == n
    assert second.differences  # the read-back found what differs
    # ArduPilot is not atomic: the vehicle holds new[:k] + old[k:], exactly what was reported.
    assert compare_items(new[:cut_at], back[:cut_at], flavour="ardupilot") == []
    assert compare_items([stored_item(it) for it in old[cut_at:]], back[cut_at:]) == []


def test_ardupilot_upload_task_killed_mid_way_leaves_a_mix_the_read_back_catches(
    tmp_path: Path,
) -> None:
    n = 300
    old = mission(n, flavour="ardupilot", alt_m=7.0)
    new = mission(n, flavour="ardupilot", alt_m=12.0)
    port = free_udp_port()
    with start_sim(tmp_path, "--flavour", "ardupilot", gcs_port=port):

        async def main() -> tuple[list[str], int]:
            async with MavlinkLink(f"udpin:127.0.0.1:{port}", time_scale=SPEEDUP) as link:
                assert (await upload_and_verify(link, VehicleJob(1, "a", "ardupilot", old))).ok
                halfway = asyncio.Event()

                def on_progress(_s: int, stage: str, fraction: float) -> None:
                    if stage == "upload" and fraction > 0.5:
                        halfway.set()

                task = asyncio.create_task(
                    upload_and_verify(
                        link, VehicleJob(1, "a", "ardupilot", new), on_progress=on_progress
                    )
                )
                await asyncio.wait_for(halfway.wait(), 20)
                task.cancel()
                with pytest.raises(asyncio.CancelledError):
                    await task
                assert link.counters.sent_by_type.get("MISSION_ACK", 0) >= 1  # told to cancel
                back = (await download(link, 1)).items
                return compare_items(new, back, flavour="ardupilot"), len(back)

        diffs, count = run(main())
    assert count == n and diffs  # neither the old nor the new mission: detected
