"""`haucs upload` and `haucs download` against ArduCopter SITL: every kind of plan verifies,
right after boot too, and the vehicle still stores items as `tests/data/ardupilot` recorded."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from gcs.cli.main import main
from gcs.flight.upload import upload_and_verify
from gcs.link.endpoint import LinkSettings, MavlinkLink
from gcs.mavlink.items import MissionItem
from gcs.mavlink.protocol import compare_items
from gcs.planfile.read import VehicleJob, load_plan
from tests.ardupilot.conftest import SPEEDUP, StartSitl
from tests.ardupilot.record_readback import record
from tests.conftest import DATA, MISSIONS
from tests.support.ponds import plan_pond

HOME = (27.535, -80.352)


def _upload(plan: Path, sitl_endpoint: str, capsys: pytest.CaptureFixture[str]) -> str:
    code = main(["upload", str(plan), "--connect", sitl_endpoint, "--speedup", f"{SPEEDUP:g}"])
    out = capsys.readouterr()
    assert code == 0, out.err
    return out.out


def _download_matches(
    plan: Path, sitl_endpoint: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """`haucs download` writes what the vehicle holds; it is the plan, as ArduPilot stores it."""
    wp = tmp_path / f"{plan.parent.name}.waypoints"
    assert (
        main(
            [
                "download",
                "--connect",
                sitl_endpoint,
                "--sysid",
                "1",
                "--out",
                str(wp),
                "--speedup",
                f"{SPEEDUP:g}",
            ]
        )
        == 0
    ), capsys.readouterr().err
    capsys.readouterr()
    rows = [line.split("\t") for line in wp.read_text().splitlines()[1:]]
    got = [
        MissionItem(
            int(r[0]),
            int(r[2]),
            int(r[3]),
            int(r[1]),
            int(r[11]),
            float(r[4]),
            float(r[5]),
            float(r[6]),
            float(r[7]),
            round(float(r[8]) * 1e7),
            round(float(r[9]) * 1e7),
            float(r[10]),
        )
        for r in rows
    ]
    (job,) = load_plan(plan)
    assert compare_items(job.items, got, flavour="ardupilot") == []


def test_every_kind_of_plan_uploads_verifies_and_downloads(
    start_sitl: StartSitl, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    sitl = start_sitl(*HOME)
    holes = tmp_path / "holes"
    assert (
        main(
            [
                "plan",
                str(MISSIONS / "tx_pond_with_island_and_aerator_holes.geojson"),
                "--flavour",
                "ardupilot",
                "--out",
                str(holes),
            ]
        )
        == 0
    )
    plans = {
        "coverage": plan_pond(tmp_path, HOME, 60, 40, "--flavour", "ardupilot"),
        "holes": holes / "plan.json",
        "hover": plan_pond(
            tmp_path / "h", HOME, 60, 40, "--flavour", "ardupilot", "--mode", "sampling"
        ),
        "land": plan_pond(
            tmp_path / "l",
            HOME,
            60,
            40,
            "--flavour",
            "ardupilot",
            "--mode",
            "sampling",
            "--sample",
            "land",
        ),
    }
    capsys.readouterr()
    counts = {}
    for name, plan in plans.items():
        out = _upload(plan, sitl.endpoint, capsys)
        assert "uploaded and verified" in out, (name, out)
        counts[name] = len(load_plan(plan)[0].items)
        _download_matches(plan, sitl.endpoint, tmp_path, capsys)
    assert counts["holes"] > 300 and counts["coverage"] > 20, counts
    print("items per plan:", counts)


def test_the_vehicle_still_stores_items_as_recorded(start_sitl: StartSitl) -> None:
    sitl = start_sitl(27.5253066, -80.3587754)
    recorded = json.loads((DATA / "ardupilot" / "readback.json").read_text())["items"]
    live = record(sitl.endpoint_2)["items"]
    # Seq 0 is the vehicle's home (0 until it has a position): not part of the mission.
    assert [r["read_back"] for r in live[1:]] == [r["read_back"] for r in recorded[1:]]


def _job(n: int) -> VehicleJob:
    home = MissionItem(
        0, 0, 16, 1, 1, 0.0, 0.0, 0.0, 0.0, 275_350_000, -803_520_000, 0.0, kind="home"
    )
    items = [home] + [
        MissionItem(i, 3, 16, 0, 1, 0.0, 0.0, 0.0, 0.0, 275_350_000 + 10 * i, -803_520_000, 7.0)
        for i in range(1, n)
    ]
    return VehicleJob(1, "aup-1", "ardupilot", tuple(items))


async def _upload_job(endpoint: str, job: VehicleJob) -> tuple[bool, str | None, int]:
    async with MavlinkLink(endpoint, LinkSettings(), time_scale=SPEEDUP) as link:
        report = await upload_and_verify(link, job)
    return report.ok, report.error, report.retries


def test_right_after_boot_the_smallest_mission_and_the_capacity(start_sitl: StartSitl) -> None:
    import asyncio

    sitl = start_sitl(*HOME)  # returns as soon as it answers: seconds after boot
    # Home alone on a vehicle that has no mission at all yet: ArduCopter appends it after its
    # own home slot and reads back two items. The check says so instead of calling it verified.
    ok, error, _ = asyncio.run(_upload_job(sitl.endpoint, _job(1)))
    assert not ok and error is not None and "count" in error, error
    ok, error, _ = asyncio.run(_upload_job(sitl.endpoint, _job(2)))  # home and one way-point
    assert ok, error
    ok, error, _ = asyncio.run(_upload_job(sitl.endpoint, _job(650)))  # its whole capacity
    assert ok, error
    ok, error, retries = asyncio.run(_upload_job(sitl.endpoint, _job(651)))
    assert not ok and error is not None and "MAV_MISSION_NO_SPACE" in error, error
    assert retries >= 3  # asked again for a few seconds, as after a boot, then reported
