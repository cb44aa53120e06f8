"""The station on the farm bus, end to end: two simulated AUPs sampling four ponds, a real
Mosquitto (password file, ACL), a pond sensor and the central server as MQTT clients, all on
127.0.0.1. A low dissolved-oxygen reading is a distress call (journaled and published); when
the pond's sample starts the call is answered with its response time; bad readings are
counted and ignored; the station's events reach the server in order."""

from __future__ import annotations

import asyncio
import contextlib
import datetime as dt
import json
import math
import time
from pathlib import Path
from typing import Any

import aiomqtt
import pytest

from gcs.bus.client import StationBus
from gcs.station.config import load_config
from gcs.station.distress import PondReading
from gcs.station.station import Station
from gcs.station.windguard import WeatherReading
from tests.support.broker import MOSQUITTO, Broker, farm_acl
from tests.support.sim_process import free_udp_port
from tests.support.station_fleet import (
    config_text,
    fleet_simulator,
    journal_events,
    small_farm,
)

pytestmark = pytest.mark.slow
needs_broker = pytest.mark.skipif(
    MOSQUITTO is None, reason="no mosquitto (apt-get install mosquitto)"
)

USERS = {"station": "st-pw-1", "sensor": "se-pw-2", "server": "sv-pw-3"}
ACL = farm_acl({"station": "farm-1"}, {"sensor": "farm-1"})
WALL_LIMIT_S = 200.0


def _reading(do_mg_l: float) -> bytes:
    now = dt.datetime.now(dt.UTC).isoformat()
    return json.dumps({"do_mg_l": do_mg_l, "temp_c": 29.5, "time": now}).encode()


@needs_broker
def test_a_low_oxygen_reading_is_a_call_answered_when_its_pond_is_sampled(tmp_path: Path) -> None:
    broker = Broker(tmp_path / "broker", USERS, ACL)
    broker.start()
    home = (27.535, -80.352)
    step = 20.0 / (111_320.0 * math.cos(math.radians(home[0])))
    port = free_udp_port()
    (tmp_path / "mqtt.pw").write_text(USERS["station"])
    try:
        with fleet_simulator(tmp_path, port, home, 2, "--wind-e-m-s", "2"):
            text = config_text(
                small_farm(tmp_path, home, ponds=4), port, [home, (home[0], home[1] + step)]
            )
            text = text.replace(
                "swath_m = 100.0",
                'swath_m = 10.0\nmode = "sampling"\ndwell_s = 10.0\nsample_alt_m = 1.5',
            )
            text += (
                f'[mqtt]\nurl = "mqtt://127.0.0.1:{broker.port}"\nfarm_id = "farm-1"\n'
                'username = "station"\npassword_file = "mqtt.pw"\n'
            )
            cfg = tmp_path / "station.toml"
            cfg.write_text(text)
            summary, heard, bus = asyncio.run(asyncio.wait_for(_fly(cfg, broker), WALL_LIMIT_S))
    finally:
        broker.stop()
    assert summary.finished, summary.message
    ev = journal_events(cfg)
    (call,) = [e for e in ev if e["event"] == "distress"]
    assert (call["pond"], call["do_mg_l"], call["threshold_mg_l"]) == ("P4", 2.0, 3.0)
    (answer,) = [e for e in ev if e["event"] == "distress_sampled"]
    assert answer["pond"] == "P4" and answer["sysid"] in (1, 2)
    assert answer["response_s"] == pytest.approx(answer["t_s"] - call["t_s"], abs=0.2)
    assert answer["response_s"] > 0
    # Sent to the AUP that could be there first, which flew it next (from the air when it was
    # flying: re-tasked after the sample or leg it was on), then the rest of the round.
    (sent,) = [e for e in ev if e["event"] == "distress_sent"]
    assert sent["pond"] == "P4" and sent["sysid"] == answer["sysid"]
    after = [
        e for e in ev[ev.index(sent) :] if e["event"] == "sortie" and e["sysid"] == sent["sysid"]
    ]
    assert after and after[0]["start"] == after[0]["end"]  # the pond's one sample way-point
    # It answers within its estimate, plus what the estimate leaves out: the hand-over in the
    # air (a new flight's pre-stream, 1 s), the approach and descent to the sample altitude.
    assert answer["response_s"] <= sent["eta_s"] + 30.0, (answer, sent)
    # Merged, not a second call: the repeat while the first waited.
    assert sum(e["event"] == "distress" for e in ev) == 1
    assert bus.counts["bad:json"] == 1 and bus.counts["bad:unknown-pond"] == 1
    # The server heard the station's events in order, the call and its answer among them.
    ids = [e["id"] for e in heard]
    assert ids == sorted(ids) and {"distress", "distress_sampled"} <= {e["event"] for e in heard}


async def _fly(cfg: Path, broker: Broker) -> tuple[Any, list[dict[str, Any]], StationBus]:
    station = Station(load_config(cfg))
    bus = StationBus.attach(station)
    bus_task = asyncio.create_task(bus.run())
    heard: list[dict[str, Any]] = []

    async def server() -> None:
        async with aiomqtt.Client(
            "127.0.0.1", broker.port, username="server", password=USERS["server"], identifier="srv"
        ) as c:
            await c.subscribe("haucs/farm-1/events", qos=1)
            async for msg in c.messages:
                assert isinstance(msg.payload, bytes)
                heard.append(json.loads(msg.payload))

    async def sensor() -> None:
        while not any(e["event"] == "sortie" for e in station.events_since(0, 1000)):
            await asyncio.sleep(0.05)
        async with aiomqtt.Client(
            "127.0.0.1", broker.port, username="sensor", password=USERS["sensor"], identifier="s"
        ) as c:
            for topic, payload in (
                ("haucs/farm-1/pond/P4/reading", _reading(2.0)),
                ("haucs/farm-1/pond/P4/reading", _reading(1.8)),  # merged into the call
                ("haucs/farm-1/pond/P2/reading", b"{broken"),
                ("haucs/farm-1/pond/P9/reading", _reading(1.0)),
                ("haucs/farm-1/pond/P1/reading", _reading(6.5)),  # fine
            ):
                await c.publish(topic, payload, qos=1)

    listening = asyncio.create_task(server())
    talking = asyncio.create_task(sensor())
    try:
        summary = await station.run()
        await talking
        while not any(e["event"] == "finished" for e in heard):  # the last events arrive
            await asyncio.sleep(0.05)
        return summary, heard, bus
    finally:
        for t in (bus_task, listening, talking):
            t.cancel()


def test_a_call_between_rounds_is_flown_at_once_and_the_next_round_starts_on_time(
    tmp_path: Path,
) -> None:
    # The station's distress logic without the broker: the reading handed to it as the bus does.
    home = (27.535, -80.352)
    port = free_udp_port()
    with fleet_simulator(tmp_path, port, home, 1, "--wind-e-m-s", "2"):
        text = config_text(small_farm(tmp_path, home, ponds=2), port, [home])
        text = text.replace(
            "swath_m = 100.0",
            'swath_m = 10.0\nmode = "sampling"\ndwell_s = 10.0\nsample_alt_m = 1.5\n'
            "revisit_s = 300.0",
        )
        text = text.replace("[fleet]\n", "[fleet]\nrounds = 2\n")
        text += '[mqtt]\nurl = "mqtt://127.0.0.1:1"\nfarm_id = "farm-1"\nusername = "station"\n'
        cfg = tmp_path / "station.toml"
        cfg.write_text(text)

        async def scenario() -> Any:
            station = Station(load_config(cfg))
            run = asyncio.create_task(station.run())
            while not any(e["event"] == "waiting" for e in station.events_since(0, 1000)):
                await asyncio.sleep(0.05)
            station.on_reading(PondReading("P2", 2.0, 29.5, dt.datetime.now(dt.UTC).timestamp()))
            return await run

        summary = asyncio.run(asyncio.wait_for(scenario(), WALL_LIMIT_S))
    assert summary.finished and summary.rounds == 2, summary.message
    ev = journal_events(cfg)
    kinds = [e["event"] for e in ev]
    wait, call = kinds.index("waiting"), kinds.index("distress")
    assert wait < call < kinds.index("round", call)  # between the rounds
    (sent,) = [e for e in ev if e["event"] == "distress_sent"]
    (answer,) = [e for e in ev if e["event"] == "distress_sampled"]
    assert sent["sysid"] == answer["sysid"] == 1 and sent["pond"] == answer["pond"] == "P2"
    # It took off for the pond at once, sampled it and came home, alone: no round in between.
    sortie = next(e for e in ev[call:] if e["event"] == "sortie")
    assert sortie["start"] == sortie["end"] and sortie["t_s"] - ev[call]["t_s"] < 1.0
    assert answer["response_s"] <= sent["eta_s"] + 30.0, (sent, answer)
    end = next(e for e in ev[call:] if e["event"] == "sortie_end")
    assert end["outcome"] == "landed"
    rounds = [e for e in ev if e["event"] == "round"]
    assert rounds[1]["t_s"] > end["t_s"]
    # ... and the next round still began one revisit period after the first.
    assert 300.0 - 1.0 <= rounds[1]["t_s"] - rounds[0]["t_s"] <= 300.0 + 10.0


def _await(station: Station, pred: Any) -> Any:
    """Poll the running station's journal (in its own loop) until `pred(records)` is true."""

    async def wait() -> None:
        while not pred(station.events_since(0, 2000)):
            await asyncio.sleep(0.02)

    return wait()


def test_the_weather_station_lands_the_fleet_before_any_aup_converged_and_a_stale_one_is_ignored(
    fleet: Any,
) -> None:
    # The AUPs' own estimates count only after 120 s of tracking: until then the weather
    # station's word is all there is.
    wind = "limit_m_s = 6.0\nresume_m_s = 4.0\nwait_s = 20.0\nconverge_s = 120.0"
    cfg = fleet(wind=wind)

    def weather(speed_m_s: float, gust_m_s: float, age_s: float = 0.0) -> WeatherReading:
        return WeatherReading(0.0, speed_m_s, gust_m_s, time.time() - age_s)

    async def scenario() -> tuple[Any, float]:
        station = Station(load_config(cfg))
        run = asyncio.create_task(station.run())

        def tracking() -> bool:
            aups = station.status()["aups"]
            return bool(aups) and all(a["phase"] == "track" for a in aups)

        while not tracking():
            await asyncio.sleep(0.02)
        station.on_weather(weather(15.0, 20.0, age_s=300.0))  # five minutes old: ignored
        t_stale = station.status()["t_s"]
        while station.status()["t_s"] < t_stale + 15.0:  # three hold_s of the link's clock
            await asyncio.sleep(0.02)
        station.on_weather(weather(9.0, 12.0))
        t_high = station.status()["t_s"]
        await _await(station, lambda ev: any(e["event"] == "protect" for e in ev))
        while not all(a["state"] == "on-water" for a in station.status()["aups"]):
            await asyncio.sleep(0.02)
        station.on_weather(weather(1.5, 3.0))  # calm again: the probe goes and the rest follow
        await _await(station, lambda ev: any(e["event"] == "resume" for e in ev))
        while not all(a["state"] == "flying" for a in station.status()["aups"]):
            await asyncio.sleep(0.02)
        run.cancel()  # the rest of the farm is the wind test's (tests/sim/test_station.py)
        with contextlib.suppress(asyncio.CancelledError):
            await run
        return t_high

    t_high = asyncio.run(asyncio.wait_for(scenario(), WALL_LIMIT_S))
    ev = journal_events(cfg)
    (stale,) = [e for e in ev if e["event"] == "weather_feed" and e["state"] == "stale"][:1]
    assert stale["age_s"] >= 299.0
    (protect,) = [e for e in ev if e["event"] == "protect"]
    # Not on the stale 15 m/s; on the fresh 9 m/s within hold_s (5 s) and a step, from the
    # weather station alone (no AUP had converged), the AUPs' 3 m/s wind weighing nothing yet.
    assert t_high <= protect["t_s"] <= t_high + 5.0 + 2.0
    assert protect["sources"] == [] and protect["weather"] is True
    assert protect["wind_m_s"] == pytest.approx(9.0)
    diverted = [e for e in ev if e["event"] == "sortie_end" and e["outcome"] == "diverted"]
    assert {e["sysid"] for e in diverted} == {1, 2, 3}
    (resume,) = [e for e in ev if e["event"] == "resume"]
    assert resume["wind_m_s"] < 4.0 and resume["t_s"] > protect["t_s"]
    # ... the probe first, then the other two after it.
    (probe,) = [e["sysid"] for e in ev if e["event"] == "probe"]
    after = {e["sysid"] for e in ev[ev.index(resume) :] if e["event"] == "sortie"}
    assert after | {probe} == {1, 2, 3} and probe not in after
