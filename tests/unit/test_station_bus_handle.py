"""The station's farm-bus client on messages handed to it (no broker): a repeated reading
(QoS 1 sends again after a reconnection) is judged once, a command is answered, and the status
it publishes carries the bus's own figures."""

from __future__ import annotations

import json

from gcs.bus.client import StationBus
from gcs.core.errors import InputError
from gcs.station.config import BrokerConfig, MqttConfig
from gcs.station.distress import PondReading
from gcs.station.station import Command

CFG = MqttConfig(BrokerConfig("127.0.0.1", 1, False), "f1")


def reading(time: str, do: float = 6.0) -> bytes:
    return json.dumps({"do_mg_l": do, "time": time}).encode()


def test_a_reading_again_or_older_than_the_pond_s_newest_is_judged_once() -> None:
    got: list[PondReading] = []
    wall = 1_766_000_000.25  # 2025-12-17T19:33:20.25Z
    bus = StationBus(CFG, lambda: {"P1", "P2"}, got.append, wall=lambda: wall)
    topic = "haucs/f1/pond/P1/reading"
    bus.client.take(topic, reading("2025-12-17T19:33:20Z"))
    bus.client.take(topic, reading("2025-12-17T19:33:20Z"))  # the same again
    bus.client.take(topic, reading("2025-12-17T19:33:19Z"))  # older than the newest
    bus.client.take("haucs/f1/pond/P2/reading", reading("2025-12-17T19:33:20Z"))
    assert [r.pond for r in got] == ["P1", "P2"]
    stats = bus.stats()
    assert (stats["received"], stats["readings"], stats["repeats"]) == (4, 2, 2)
    assert stats["reading_age_p50_s"] == stats["reading_age_p99_s"] == 0.25
    bus.client.take(topic, b"{")
    assert bus.stats()["bad"] == {"json": 1}


def test_a_relayed_command_is_carried_out_and_answered_with_its_id() -> None:
    calls: list[tuple[Command, int | None, str]] = []

    def command(c: Command, sysid: int | None, by: str) -> dict[int, str]:
        if sysid == 9:
            raise InputError("this station flies no AUP 9")
        calls.append((c, sysid, by))
        return {1: "holding", 2: "holding"}

    bus = StationBus(CFG, lambda: set(), lambda _r: None, None, command, lambda: None)
    msg = {"id": "c1", "command": "hold", "sysid": None, "by": "http 10.0.0.7"}
    bus.client.take("haucs/f1/command", json.dumps(msg).encode())
    bus.client.take("haucs/f1/command", json.dumps(msg | {"id": "c2", "sysid": 9}).encode())
    bus.client.take("haucs/f1/command", b'{"id": "c3", "command": "explode"}')
    assert calls == [(Command.HOLD, None, "server (http 10.0.0.7)")]
    replies = [json.loads(p) for t, p, _q, _r in bus.client._outbox if t.endswith("/reply")]
    assert replies == [
        {"id": "c1", "command": "hold", "sysid": None, "ok": True,
         "result": {"1": "holding", "2": "holding"}},
        {"id": "c2", "command": "hold", "sysid": 9, "ok": False,
         "error": "this station flies no AUP 9"},
    ]  # fmt: skip
    assert bus.counts["bad:field:command"] == 1
    bus.status({"aups": [{"sysid": 1}]})
    status = [json.loads(p) for t, p, _q, _r in bus.client._outbox if t == "haucs/f1/status"]
    assert status[0]["bus"]["outbox"] == 2  # the two replies, not yet sent
