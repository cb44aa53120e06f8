"""`haucs server`'s central server against a real Mosquitto on 127.0.0.1 (password file and
ACL), with two stations' farm-bus clients (`StationBus`) standing in for the stations: their
statuses, plans and events on one page's API, an operator's command relayed to the right
station and its answer back, separation warnings between farms, and what the ACL refuses."""

from __future__ import annotations

import asyncio
import json
import logging
import math
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import aiohttp
import aiomqtt
import pytest

from gcs.bus.client import StationBus
from gcs.core.errors import InputError
from gcs.server.central import CentralServer
from gcs.server.config import ServerConfig
from gcs.station.config import BrokerConfig, MqttConfig
from gcs.station.station import Command
from tests.support.broker import MOSQUITTO, Broker, farm_acl, running, until

pytestmark = pytest.mark.skipif(
    MOSQUITTO is None, reason="no mosquitto (apt-get install mosquitto)"
)

USERS = {"st-a": "pw-a-1", "st-b": "pw-b-2", "server": "pw-s-3", "sensor": "pw-x-4"}
ACL = farm_acl({"st-a": "a", "st-b": "b"}, {"sensor": "a"})
TOKEN = "server-token-0123456789"
LAT, LON = 37.70, -89.47
M_LON = 1 / (111_320.0 * math.cos(math.radians(LAT)))
PLAN = {"type": "FeatureCollection", "features": []}


@pytest.fixture
def broker(tmp_path: Path) -> Iterator[Broker]:
    with running(tmp_path / "broker", USERS, ACL) as b:
        yield b


class FakeStation:
    """A station's side of the bus: what its commands did, and its status to publish."""

    def __init__(self, b: Broker, farm: str, east_m: float) -> None:
        user = f"st-{farm}"
        cfg = MqttConfig(BrokerConfig("127.0.0.1", b.port, False, user, USERS[user]), farm)
        self.commands: list[tuple[Command, int | None, str]] = []
        self.east_m = east_m
        self.bus = StationBus(cfg, lambda: {"P1"}, lambda _r: None, None, self.command, self.plan)

    def command(self, command: Command, sysid: int | None, by: str) -> dict[int, str]:
        if sysid not in (None, 1):
            raise InputError(f"this station flies no AUP {sysid}; its AUPs: 1")
        self.commands.append((command, sysid, by))
        return {1: "holding"}

    def plan(self) -> dict[str, Any]:
        return PLAN

    def status(self, **aup: Any) -> None:
        a = {
            "sysid": 1,
            "name": "aup-1",
            "state": "flying",
            "link": "up",
            "lat_deg": LAT,
            "lon_deg": LON + self.east_m * M_LON,
            "alt_m": 7.0,
        } | aup
        self.bus.status({"round": 1, "resolved": 3, "total": 9, "aups": [a], "ponds": []})


def config(b: Broker, **kw: Any) -> ServerConfig:
    broker = BrokerConfig("127.0.0.1", b.port, False, "server", USERS["server"])
    return ServerConfig(Path("server.toml"), ("127.0.0.1", 0), broker, token=TOKEN, **kw)


def run(body: Any) -> None:
    asyncio.run(asyncio.wait_for(body(), 60.0))


async def started(server: CentralServer) -> tuple[Any, str, asyncio.Task[None]]:
    runner = await server.serve()
    base = f"http://127.0.0.1:{runner.addresses[0][1]}"
    return runner, base, asyncio.create_task(server.bus.run())


def test_the_page_api_shows_each_farm_and_commands_go_to_the_right_station(
    broker: Broker,
) -> None:
    a, b = FakeStation(broker, "a", 0.0), FakeStation(broker, "b", 500.0)
    server = CentralServer(config(broker, command_timeout_s=1.0))

    async def body() -> None:
        runner, base, bus = await started(server)
        tasks = [asyncio.create_task(s.bus.run()) for s in (a, b)]
        try:
            await until(lambda: server.bus.client.connected, "the server connected")
            await until(lambda: a.bus.connected and b.bus.connected, "the stations connected")
            for s in (a, b):
                s.status()
                for k in range(1, 4):
                    s.bus.event({"id": k, "event": "progress", "t_s": float(k)})
            await until(lambda: len(server.book.farms) == 2, "both farms heard")
            await until(
                lambda: all(len(f.events) == 3 and f.plan for f in server.book.farms.values()),
                "the events and plans",
            )
            async with aiohttp.ClientSession() as http:
                cfg = await (await http.get(base + "/api/config")).json()
                assert sorted(cfg["farms"]) == ["a", "b"] and cfg["commands"] is True
                st = await (await http.get(base + "/farm/a/api/status")).json()
                assert (st["round"], st["resolved"], st["total"]) == (1, 3, 9)
                assert [f["farm"] for f in st["server"]["farms"]] == sorted(cfg["farms"])
                assert st["server"]["separation"] == []  # 500 m apart
                assert await (await http.get(base + "/farm/b/api/plan.geojson")).json() == PLAN
                ev = await (await http.get(base + "/farm/a/api/events?after=1")).json()
                assert [e["id"] for e in ev["events"]] == [2, 3]
                r = await http.get(base + "/farm/zz/api/status")
                assert r.status == 404 and "no farm 'zz'" in (await r.json())["error"]

                url = base + "/farm/a/api/commands"
                auth = {"Authorization": f"Bearer {TOKEN}"}
                r = await http.post(url, json={"command": "hold", "sysid": 1}, headers=auth)
                assert r.status == 200, await r.text()
                assert (await r.json())["result"] == {"1": "holding"}
                assert a.commands == [(Command.HOLD, 1, "server (http 127.0.0.1)")]
                assert b.commands == []  # the other farm's station heard nothing
                r = await http.post(url, json={"command": "land", "sysid": 7}, headers=auth)
                assert r.status == 404 and "no AUP 7" in (await r.json())["error"]
                r = await http.post(url, json={"command": "hold"})
                assert r.status == 401
                # A station that is not there to answer: 503 after command_timeout_s.
                tasks[1].cancel()
                await until(lambda: not b.bus.connected, "station b gone")
                r = await http.post(base + "/farm/b/api/commands", json={"command": "hold"},
                                    headers=auth)  # fmt: skip
                assert r.status == 503
                assert "did not answer the hold command within 1 s" in (await r.json())["error"]
        finally:
            for t in (*tasks, bus):
                t.cancel()
            await runner.cleanup()

    run(body)


def test_aups_of_two_farms_too_close_are_a_warning_on_both_pages_said_once(
    broker: Broker, caplog: pytest.LogCaptureFixture
) -> None:
    a, b = FakeStation(broker, "a", 0.0), FakeStation(broker, "b", 12.0)
    server = CentralServer(config(broker, separation_m=30.0))
    caplog.set_level(logging.INFO, "gcs.server.central")

    async def body() -> None:
        runner, base, bus = await started(server)
        tasks = [asyncio.create_task(s.bus.run()) for s in (a, b)]
        try:
            await until(lambda: a.bus.connected and b.bus.connected, "the stations connected")
            await until(lambda: server.bus.client.connected, "the server connected")
            a.status()
            b.status()
            await until(lambda: len(server.book.fixes()) == 2, "both AUPs in the air")
            for _ in range(3):
                (c,) = server.check_separation()
            assert round(c.distance_m) == 12
            async with aiohttp.ClientSession() as http:
                for farm, other in (("a", "b"), ("b", "a")):
                    st = await (await http.get(f"{base}/farm/{farm}/api/status")).json()
                    (warning,) = st["server"]["separation"]
                    assert warning["distance_m"] == pytest.approx(12.0, abs=0.1)
                    (n,) = st["server"]["neighbours"]
                    assert (n["farm"], n["sysid"]) == (other, 1)
            b.status(state="home", alt_m=0.0)  # landed: apart again
            await until(lambda: len(server.book.fixes()) == 1, "b's AUP down")
            assert server.check_separation() == []
        finally:
            for t in (*tasks, bus):
                t.cancel()
            await runner.cleanup()

    run(body)
    said = [r.getMessage() for r in caplog.records]
    assert sum("are 12.0 m apart (under 30 m)" in m for m in said) == 1
    assert sum("apart again" in m for m in said) == 1


def test_only_the_server_may_command_and_nobody_may_forge_a_station(broker: Broker) -> None:
    a = FakeStation(broker, "a", 0.0)
    server = CentralServer(config(broker))

    async def body() -> None:
        runner, _base, bus = await started(server)
        task = asyncio.create_task(a.bus.run())
        try:
            await until(lambda: a.bus.connected and server.bus.client.connected, "connected")
            async with aiomqtt.Client(
                "127.0.0.1", broker.port, username="sensor", password=USERS["sensor"]
            ) as sensor:
                cmd = {"id": "x1", "command": "land", "sysid": 1, "by": "me"}
                await sensor.publish("haucs/a/command", json.dumps(cmd), qos=1)
                forged = {"aups": [], "ponds": [], "round": 99}
                await sensor.publish("haucs/a/status", json.dumps(forged), qos=1)
                await sensor.publish("haucs/a/pond/P1/reading", b"{}", qos=1)  # allowed: counted
            await until(lambda: a.bus.counts["received"] == 1, "the sensor's one allowed message")
            assert a.commands == [] and "a" not in server.book.farms
        finally:
            task.cancel()
            bus.cancel()
            await runner.cleanup()

    run(body)


def test_what_a_station_published_while_the_server_was_down_reaches_it_after(
    broker: Broker,
) -> None:
    a = FakeStation(broker, "a", 0.0)

    async def body() -> None:
        task = asyncio.create_task(a.bus.run())
        first = CentralServer(config(broker))
        bus = asyncio.create_task(first.bus.run())
        try:
            await until(lambda: a.bus.connected and first.bus.client.connected, "connected")
            a.status()
            await until(lambda: "a" in first.book.farms, "farm a heard")
            bus.cancel()  # the server goes down; the station flies on and publishes
            await until(lambda: not first.bus.client.connected or bus.done(), "server down")
            for k in range(1, 21):
                a.bus.event({"id": k, "event": "progress"})
            await until(lambda: a.bus.counts["published"] >= 22, "the station's events out")
            second = CentralServer(config(broker))  # same client id: the session kept
            bus = asyncio.create_task(second.bus.run())
            await until(lambda: len(second.book.farms.get("a", _NONE).events) == 20, "the 20")
            assert [e["id"] for e in second.book.farms["a"].events] == list(range(1, 21))
            assert second.book.farms["a"].status is not None  # retained
            assert second.book.farms["a"].plan == PLAN  # retained
        finally:
            task.cancel()
            bus.cancel()

    run(body)


class _None:
    events: tuple[()] = ()


_NONE = _None()


def test_haucs_server_serves_the_page_and_stops_on_sigterm(broker: Broker, tmp_path: Path) -> None:
    import signal
    import subprocess
    import sys

    from tests.support.broker import free_tcp_port

    port = free_tcp_port()
    (tmp_path / "server.pw").write_text(USERS["server"])
    cfg = tmp_path / "server.toml"
    cfg.write_text(
        f'listen = "127.0.0.1:{port}"\n[mqtt]\nurl = "mqtt://127.0.0.1:{broker.port}"\n'
        'username = "server"\npassword_file = "server.pw"\nfarms = ["a"]\n'
    )
    proc = subprocess.Popen(
        [sys.executable, "-m", "gcs.cli", "server", str(cfg)],
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert proc.stderr is not None
        first = proc.stderr.readline()
        assert first.startswith("haucs server: a on 127.0.0.1:"), first
        assert f"page on http://127.0.0.1:{port}/" in first

        async def get() -> tuple[dict[str, Any], int]:
            async with aiohttp.ClientSession() as http:
                cfg_doc = await (await http.get(f"http://127.0.0.1:{port}/api/config")).json()
                page = await http.get(f"http://127.0.0.1:{port}/")
                return cfg_doc, page.status

        doc, status = asyncio.run(get())
        assert doc["farms"] == ["a"] and doc["commands"] is False and status == 200
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(10) == 143
    finally:
        if proc.poll() is None:
            proc.kill()
