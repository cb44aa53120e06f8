"""`haucs server` end to end: two farms' stations, each flying its simulated AUP (lock-step,
20x), a real Mosquitto (password file, ACL), the central server and its page in headless
chromium; everything on 127.0.0.1.

The two farms lie 20 m apart, so their AUPs fly within the 30 m separation: the server warns on
the page. An operator's hold sent to the server for farm b holds farm b's AUP only (its
station's own logic and journal), and resume lets it go on. The broker is stopped mid-round and
started again: both stations fly on and finish, and the server ends with every event each
station journaled, none lost, none twice."""

from __future__ import annotations

import asyncio
from pathlib import Path
from typing import Any

import aiohttp
import pytest

from gcs.bus.client import StationBus
from gcs.server.central import CentralServer
from gcs.server.config import ServerConfig
from gcs.station.config import BrokerConfig, load_config
from gcs.station.station import Station, StationSummary
from tests.support.broker import MOSQUITTO, Broker, farm_acl, until
from tests.support.browser import CHROMIUM, FLAGS, artifacts
from tests.support.sim_process import free_udp_port
from tests.support.station_fleet import config_text, fleet_simulator, journal_events, small_farm

playwright = pytest.importorskip("playwright.async_api")

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(MOSQUITTO is None, reason="no mosquitto (apt-get install mosquitto)"),
    pytest.mark.skipif(CHROMIUM is None, reason="no chromium (apt-get install chromium)"),
]

SPEEDUP = 20.0
HOME_A = (27.535, -80.352)
HOME_B = (27.535 + 20.0 / 111_320.0, -80.352)  # 20 m north
USERS = {"st-a": "pw-a-1", "st-b": "pw-b-2", "server": "pw-s-3"}
ACL = farm_acl({"st-a": "a", "st-b": "b"})
TOKEN = "server-token-0123456789"
WALL_LIMIT_S = 240.0


def _station_config(
    folder: Path, farm: str, home: tuple[float, float], port: int, b: Broker
) -> Path:
    folder.mkdir()
    (folder / "mqtt.pw").write_text(USERS[f"st-{farm}"])
    text = config_text(small_farm(folder, home, ponds=3), port, [home], speedup=SPEEDUP)
    text = text.replace("discovery_timeout_s = 10.0", "discovery_timeout_s = 60.0")
    text = text.replace("swath_m = 100.0", "swath_m = 10.0").replace(
        "status_interval_s = 10.0", "status_interval_s = 1.0"
    )
    text += (
        f'[mqtt]\nurl = "mqtt://127.0.0.1:{b.port}"\nfarm_id = "{farm}"\n'
        f'username = "st-{farm}"\npassword_file = "mqtt.pw"\n'
    )
    cfg = folder / "station.toml"
    cfg.write_text(text)
    return cfg


def test_two_farms_one_page_a_warning_a_relayed_hold_and_a_broker_restart_lose_nothing(
    tmp_path: Path,
) -> None:
    broker = Broker(tmp_path / "broker", USERS, ACL)
    broker.start()
    ports = free_udp_port(), free_udp_port()
    for sub in ("sim-a", "sim-b"):
        (tmp_path / sub).mkdir()
    try:
        with (
            fleet_simulator(tmp_path / "sim-a", ports[0], HOME_A, 1, speedup=SPEEDUP),
            fleet_simulator(tmp_path / "sim-b", ports[1], HOME_B, 1, speedup=SPEEDUP),
        ):
            cfgs = (
                _station_config(tmp_path / "a", "a", HOME_A, ports[0], broker),
                _station_config(tmp_path / "b", "b", HOME_B, ports[1], broker),
            )
            out = asyncio.run(asyncio.wait_for(_scenario(cfgs, broker), WALL_LIMIT_S))
    finally:
        broker.stop()
    summaries, heard, seen = out
    assert all(s.finished for s in summaries), [s.message for s in summaries]
    for farm, cfg in zip("ab", cfgs, strict=True):
        journaled = list(range(1, len(journal_events(cfg)) + 1))  # a fresh journal numbers 1..
        assert heard[farm] == journaled, farm  # every event, in order, none twice
    # The page showed the warning and the other farm's AUP.
    assert "SEPARATION: a AUP 1 and b AUP 1" in seen["warning"]
    assert seen["neighbours"] == ["b:1"]
    # The hold went to farm b's station only, and was journaled there.
    ev_a, ev_b = (journal_events(c) for c in cfgs)
    (cmd,) = [e for e in ev_b if e["event"] == "command" and e["command"] == "hold"]
    assert cmd["by"].startswith("server (http 127.0.0.1")
    assert not [e for e in ev_a if e["event"] == "command"]
    assert seen["held"] == {"a": False, "b": True}


async def _scenario(
    cfgs: tuple[Path, Path], broker: Broker
) -> tuple[list[StationSummary], dict[str, list[int]], dict[str, Any]]:
    stations = [Station(load_config(c)) for c in cfgs]
    buses = [StationBus.attach(s) for s in stations]
    side = [asyncio.create_task(b.run()) for b in buses]
    server_cfg = ServerConfig(
        Path("server.toml"),
        ("127.0.0.1", 0),
        BrokerConfig("127.0.0.1", broker.port, False, "server", USERS["server"]),
        token=TOKEN,
        separation_m=30.0,
    )
    server = CentralServer(server_cfg)
    runner = await server.serve()
    base = f"http://127.0.0.1:{runner.addresses[0][1]}"
    side.append(asyncio.create_task(server.run(runner)))
    runs = [asyncio.create_task(s.run()) for s in stations]
    seen: dict[str, Any] = {}

    def flying(st: Station) -> bool:
        aups = st.status()["aups"]
        return bool(aups) and all(a["phase"] == "track" for a in aups)

    try:
        async with playwright.async_playwright() as pw, aiohttp.ClientSession() as http:
            browser = await pw.chromium.launch(executable_path=CHROMIUM, args=FLAGS)
            context = await browser.new_context(viewport={"width": 1280, "height": 800})
            page = await context.new_page()
            errors: list[str] = []
            page.on("pageerror", lambda e: errors.append(str(e)))
            await until(lambda: all(flying(s) for s in stations), "both AUPs tracking", 120.0)
            await page.goto(base + "/?farm=a")
            await page.wait_for_function("() => window.haucs.ready && window.haucs.status")
            await page.wait_for_function(
                "() => document.getElementById('separation').children.length > 0",
                timeout=60_000,
            )
            seen["warning"] = await page.inner_text("#separation")
            seen["neighbours"] = await page.evaluate("Object.keys(window.haucs.neighbours)")
            await page.screenshot(path=str(artifacts() / "server-two-farms-separation.png"))

            auth = {"Authorization": f"Bearer {TOKEN}"}
            r = await http.post(base + "/farm/b/api/commands", json={"command": "hold"},
                                headers=auth)  # fmt: skip
            assert r.status == 200, await r.text()
            await until(lambda: stations[1].status()["aups"][0]["held"], "b held")
            seen["held"] = {
                farm: s.status()["aups"][0]["held"] for farm, s in zip("ab", stations, strict=True)
            }
            r = await http.post(base + "/farm/b/api/commands", json={"command": "resume"},
                                headers=auth)  # fmt: skip
            assert r.status == 200, await r.text()

            # The broker goes away for 20 s of the stations' clock; they fly on.
            broker.stop()
            t0 = stations[0].status()["t_s"]
            await until(lambda: stations[0].status()["t_s"] >= t0 + 20.0, "20 s flown", 60.0)
            assert not any(r.done() for r in runs)
            broker.start()
            await browser.close()
            assert errors == []
        summaries = [await r for r in runs]
        journal_ids = {
            farm: [e["id"] for e in s.events_since(0, 10_000)]
            for farm, s in zip("ab", stations, strict=True)
        }

        def heard_now() -> dict[str, list[int]]:
            return {f: [e["id"] for e in server.book.farms[f].events] for f in "ab"}

        try:
            await until(lambda: heard_now() == journal_ids, "the server has every event", 30.0)
        except AssertionError:
            h = heard_now()
            missing = {f: sorted(set(journal_ids[f]) - set(h[f])) for f in "ab"}
            raise AssertionError(f"missing at the server: {missing}; bus counts "
                                 f"{[dict(b.counts) for b in buses]}, server "
                                 f"{dict(server.bus.client.counts)}") from None  # fmt: skip
        heard = heard_now()
        return summaries, heard, seen
    finally:
        for t in (*runs, *side):
            t.cancel()
        await runner.cleanup()
