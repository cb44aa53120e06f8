"""gcs.bus.client against a real Mosquitto on 127.0.0.1 (password file and ACL): readings in,
events out, bad messages counted and ignored, a publisher without credentials refused, and a
broker restart that loses nothing (QoS 1, the station's outbox, persistent sessions)."""

from __future__ import annotations

import asyncio
import json
import logging
from collections.abc import Awaitable, Callable, Iterator
from pathlib import Path
from typing import Any

import aiomqtt
import pytest

from gcs.bus.client import StationBus
from gcs.station.config import BrokerConfig, MqttConfig
from gcs.station.distress import PondReading
from tests.support.broker import MOSQUITTO, Broker, farm_acl, running, until

pytestmark = pytest.mark.skipif(
    MOSQUITTO is None, reason="no mosquitto (apt-get install mosquitto)"
)

USERS = {"station": "st-pw-1", "sensor": "se-pw-2", "server": "sv-pw-3"}
ACL = farm_acl({"station": "farm-1"}, {"sensor": "farm-1"})
READING = b'{"do_mg_l": 2.1, "temp_c": 29.5, "time": "%s"}'
LIMIT_S = 30.0


@pytest.fixture
def broker(tmp_path: Path) -> Iterator[Broker]:
    with running(tmp_path / "broker", USERS, ACL) as b:
        yield b


def station_bus(b: Broker, got: list[PondReading]) -> StationBus:
    cfg = MqttConfig(
        BrokerConfig("127.0.0.1", b.port, False, "station", USERS["station"]), "farm-1"
    )
    return StationBus(cfg, lambda: {"P1", "P2"}, got.append)


def client(b: Broker, user: str | None, ident: str, **kw: Any) -> aiomqtt.Client:
    pw = USERS.get(user or "")
    return aiomqtt.Client("127.0.0.1", b.port, username=user, password=pw, identifier=ident, **kw)


def now_rfc3339() -> bytes:
    import datetime as dt

    return dt.datetime.now(dt.UTC).isoformat().encode()


def run(body: Callable[[], Awaitable[None]]) -> None:
    asyncio.run(asyncio.wait_for(body(), 2 * LIMIT_S))


def test_readings_come_in_bad_ones_are_counted_and_events_go_out(
    broker: Broker, caplog: pytest.LogCaptureFixture
) -> None:
    got: list[PondReading] = []
    bus = station_bus(broker, got)
    caplog.set_level(logging.WARNING, "gcs.bus.client")

    async def body() -> None:
        task = asyncio.create_task(bus.run())
        await until(lambda: bus.connected, "the station connected")
        events: list[dict[str, Any]] = []
        async with client(broker, "server", "server-1") as server:
            await server.subscribe("haucs/farm-1/events", qos=1)
            async with client(broker, "sensor", "sensor-1") as sensor:
                ok = READING % now_rfc3339()
                await sensor.publish("haucs/farm-1/pond/P1/reading", ok, qos=1)
                for bad in (b"{", b'{"do_mg_l": -3, "time": "x"}', b"[1]"):
                    await sensor.publish("haucs/farm-1/pond/P2/reading", bad, qos=1)
                for _ in range(3):
                    await sensor.publish("haucs/farm-1/pond/Nowhere/reading", ok, qos=1)
                await until(lambda: bus.counts["received"] == 7, "7 messages received")
            assert [(r.pond, r.do_mg_l) for r in got] == [("P1", 2.1)]
            assert bus.counts["bad:json"] == 2 and bus.counts["bad:field:do_mg_l"] == 1
            assert bus.counts["bad:unknown-pond"] == 3
            for k in range(5):
                bus.event({"event": "progress", "id": k})
            async for msg in server.messages:
                assert isinstance(msg.payload, bytes)
                events.append(json.loads(msg.payload))
                if len(events) == 5:
                    break
        assert [e["id"] for e in events] == [0, 1, 2, 3, 4]
        task.cancel()

    run(body)
    warned = [r.getMessage() for r in caplog.records]
    assert sum("unknown pond 'Nowhere'" in w for w in warned) == 1  # named, once
    assert sum("not JSON" in w for w in warned) == 1  # once per kind


def test_the_broker_refuses_a_publisher_without_credentials_or_outside_its_acl(
    broker: Broker,
) -> None:
    got: list[PondReading] = []
    bus = station_bus(broker, got)

    async def body() -> None:
        with pytest.raises(aiomqtt.MqttError):
            async with client(broker, None, "anon") as anon:
                await anon.publish("haucs/farm-1/pond/P1/reading", READING % now_rfc3339())
        wrong = aiomqtt.Client(
            "127.0.0.1", broker.port, username="sensor", password="guess", identifier="x"
        )
        with pytest.raises(aiomqtt.MqttError):
            async with wrong:
                pass
        task = asyncio.create_task(bus.run())
        await until(lambda: bus.connected, "the station connected")
        # The sensor may not speak for the station: its events go nowhere.
        async with client(broker, "sensor", "sensor-2") as sensor:
            await sensor.publish("haucs/farm-1/events", b'{"event": "forged"}', qos=1)
            await sensor.publish("haucs/farm-1/pond/P1/reading", READING % now_rfc3339(), qos=1)
        await until(lambda: len(got) == 1, "the sensor's reading")
        assert bus.counts["received"] == 1  # the forged event was not delivered
        task.cancel()

    run(body)


def test_a_broker_restart_loses_nothing_the_station_published(broker: Broker) -> None:
    bus = station_bus(broker, [])

    async def body() -> None:
        task = asyncio.create_task(bus.run())
        await until(lambda: bus.connected, "the station connected")
        # The central server's persistent session: the broker keeps its messages for it.
        async with client(broker, "server", "server-p", clean_session=False) as server:
            await server.subscribe("haucs/farm-1/events", qos=1)
        for k in range(50):
            bus.event({"event": "progress", "id": k})
        await until(lambda: bus.counts["published"] == 50, "50 published")
        broker.stop()
        for k in range(50, 150):  # the broker is down: the station buffers
            bus.event({"event": "progress", "id": k})
        await until(lambda: not bus.connected, "the station saw the broker go")
        assert bus.counts["published"] == 50
        broker.start()
        await until(lambda: bus.counts["published"] == 150, "the buffer flushed")
        ids: list[int] = []
        async with client(broker, "server", "server-p", clean_session=False) as server:
            await server.subscribe("haucs/farm-1/events", qos=1)
            async for msg in server.messages:
                assert isinstance(msg.payload, bytes)
                ids.append(json.loads(msg.payload)["id"])
                if len(set(ids)) == 150:
                    break
        assert sorted(set(ids)) == list(range(150)) and bus.counts["dropped"] == 0
        task.cancel()

    run(body)
