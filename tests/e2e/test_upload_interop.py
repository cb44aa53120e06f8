"""Our uploader against an independent vehicle side: MAVSDK's mission_raw_server plugin (the C++
MAVSDK acting as an autopilot) over UDP on 127.0.0.1. What its incoming-mission callback
reports must be exactly what we sent, field by field, and our read-back must verify."""

from __future__ import annotations

import asyncio
import math
import threading
from collections.abc import Iterator
from typing import Any

import pytest

from gcs.flight.upload import UploadReport, upload_and_verify
from gcs.link.endpoint import MavlinkLink
from gcs.mavlink.items import MissionItem
from gcs.planfile.read import VehicleJob
from tests.sim.test_upload_sitl import mission
from tests.support.sim_process import free_udp_port

mavsdk = pytest.importorskip("mavsdk")
from mavsdk.plugins.mission_raw_server.mission_raw_server import (  # noqa: E402
    MissionRawServer,
    MissionRawServerResult,
)


class MavsdkVehicle:
    """MAVSDK configured as an autopilot (sysid 1, compid 1) with a mission_raw_server."""

    def __init__(self, port: int) -> None:
        cfg = mavsdk.Configuration.create_with_component_type(mavsdk.ComponentType.AUTOPILOT)
        self.sysid = int(cfg.system_id)
        self.mavsdk = mavsdk.Mavsdk(cfg)
        self.mavsdk.add_any_connection(f"udpout://127.0.0.1:{port}")
        self.server = MissionRawServer(self.mavsdk.server_component(0))
        self.missions: list[tuple[Any, list[Any]]] = []
        self.arrived = threading.Event()
        self.server.subscribe_incoming_mission(self._incoming)

    def _incoming(self, result: Any, plan: Any, _user_data: Any) -> None:
        self.missions.append((result, list(plan.mission_items)))
        self.arrived.set()

    def close(self) -> None:
        self.mavsdk.destroy()


@pytest.fixture
def vehicle_and_port() -> Iterator[tuple[MavsdkVehicle, int]]:
    port = free_udp_port()
    vehicle = MavsdkVehicle(port)
    try:
        yield vehicle, port
    finally:
        vehicle.close()


def _same_float(sent: float, got: float) -> bool:
    return (math.isnan(sent) and math.isnan(got)) or sent == pytest.approx(got, rel=1e-7)


def assert_exact(sent: tuple[MissionItem, ...], got: list[Any]) -> None:
    assert len(got) == len(sent)
    for a, b in zip(sent, got, strict=True):
        for name in (
            "seq",
            "frame",
            "command",
            "current",
            "autocontinue",
            "x",
            "y",
            "mission_type",
        ):
            assert getattr(a, name) == getattr(b, name), (a.seq, name)
        for name in ("param1", "param2", "param3", "param4", "z"):
            assert _same_float(getattr(a, name), getattr(b, name)), (a.seq, name)


@pytest.mark.interop
@pytest.mark.parametrize("n", [20, 500])
def test_mavsdk_mission_raw_server_receives_exactly_what_we_upload(
    vehicle_and_port: tuple[MavsdkVehicle, int], n: int
) -> None:
    vehicle, port = vehicle_and_port
    items = mission(n)

    async def main() -> UploadReport:
        async with MavlinkLink(f"udpin:127.0.0.1:{port}") as link:
            return await asyncio.wait_for(
                upload_and_verify(
                    link, VehicleJob(vehicle.sysid, "aup-1", "px4", items), timeout_s=30.0
                ),
                40.0,
            )

    report = asyncio.run(main())
    assert vehicle.arrived.wait(5.0), "MAVSDK never reported the incoming mission"
    result, got = vehicle.missions[-1]
    assert result == MissionRawServerResult.SUCCESS
    assert_exact(items, got)
    assert report.ok and report.verified, report.error  # and MAVSDK's read-back matches
    assert report.flavour == "px4"  # MAV_AUTOPILOT_GENERIC: the standard protocol
