"""The farm bus's acceptance run: a distress call in the middle of a sampling round of the
60-pond farm with two simulated AUPs (lock-step, 120x), a real Mosquitto (password file, ACL),
the station's live map open in headless chromium; everything on 127.0.0.1.

When about half the ponds are done, the pond's sensor reports low dissolved oxygen from the
pond not yet sampled farthest from both AUPs (the worst case). The pond must be sampled within 5 min
of simulated time of the call (the time an AUP needs to get there), the rest of the round must
still finish (every pond sampled, the called one once), and the page must show the call (the
pond marked, the AUP on its way) and then its answer (by whom, in how long)."""

from __future__ import annotations

import asyncio
import datetime as dt
import json
import math
from pathlib import Path
from typing import Any

import aiomqtt
import pytest
from shapely.geometry import shape

from gcs.bus.client import StationBus
from gcs.station.config import load_config
from gcs.station.station import Station, StationSummary
from gcs.web.server import WebSettings, serve
from tests.conftest import ROOT
from tests.support.broker import MOSQUITTO, Broker, farm_acl
from tests.support.browser import CHROMIUM, FLAGS, artifacts
from tests.support.sim_process import free_udp_port
from tests.support.station_fleet import config_text, fleet_simulator, journal_events

playwright = pytest.importorskip("playwright.async_api")

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(MOSQUITTO is None, reason="no mosquitto (apt-get install mosquitto)"),
    pytest.mark.skipif(CHROMIUM is None, reason="no chromium (apt-get install chromium)"),
]

FARM = ROOT / "missions" / "lh_farm_60_ponds.geojson"
# The two first pads of missions/station_lh_farm_sampling.toml, 20 m apart on the west levee.
HOMES = [(37.7012950344357, -89.47147483647495), (37.7012950344357, -89.47124776363626)]
SPEEDUP = 120.0
USERS = {"station": "st-pw-7", "sensor": "se-pw-8"}
ACL = farm_acl({"station": "lh"}, {"sensor": "lh"}, None)
CALL_AFTER_PONDS = 25
RESPONSE_LIMIT_S = 300.0
WALL_LIMIT_S = 300.0


def _config(tmp_path: Path, port: int, broker: Broker) -> Path:
    (tmp_path / "mqtt.pw").write_text(USERS["station"])
    text = config_text(FARM, port, HOMES, speedup=SPEEDUP)
    # 10 s of discovery is 0.08 s of wall time at 120x: give the simulator's start a minute.
    text = text.replace("discovery_timeout_s = 10.0", "discovery_timeout_s = 60.0")
    text = text.replace(
        "swath_m = 100.0",
        'mode = "sampling"\nsample = "hover"\ndwell_s = 20.0\nsample_alt_m = 1.0\n'
        "endurance_s = 7200.0",
    )
    text += (
        f'[mqtt]\nurl = "mqtt://127.0.0.1:{broker.port}"\nfarm_id = "lh"\n'
        'username = "station"\npassword_file = "mqtt.pw"\n'
    )
    cfg = tmp_path / "station.toml"
    cfg.write_text(text)
    return cfg


def _farthest_pond_left(st: dict[str, Any], centres: dict[str, tuple[float, float]]) -> str:
    """The pond not yet done in status `st` whose nearest AUP is farthest away."""
    aups = [(a["lat_deg"], a["lon_deg"]) for a in st["aups"] if a["lat_deg"] is not None]

    def nearest_m(name: str) -> float:
        lat, lon = centres[name]
        return min(
            math.hypot(
                (lat - a[0]) * 111_320.0, (lon - a[1]) * 111_320.0 * math.cos(math.radians(lat))
            )
            for a in aups
        )

    left = [p["name"] for p in st["ponds"] if p["state"] != "done"]
    return max(left, key=nearest_m)


def test_a_call_mid_round_is_sampled_within_five_minutes_and_the_round_still_finishes(
    tmp_path: Path,
) -> None:
    broker = Broker(tmp_path / "broker", USERS, ACL)
    broker.start()
    port = free_udp_port()
    try:
        sim_args = ("--endurance-s", "7200", "--wind-e-m-s", "2")
        with fleet_simulator(tmp_path, port, HOMES[0], 2, *sim_args, speedup=SPEEDUP):
            cfg = _config(tmp_path, port, broker)
            summary, seen = asyncio.run(asyncio.wait_for(_round(cfg, broker), WALL_LIMIT_S))
    finally:
        broker.stop()
    assert summary.finished, summary.message
    ev = journal_events(cfg)
    (call,) = [e for e in ev if e["event"] == "distress"]
    pond = call["pond"]
    assert call["do_mg_l"] == 2.1 and call["threshold_mg_l"] == 3.0
    done_before = {e["pond"] for e in ev[: ev.index(call)] if e["event"] == "pond_done"}
    assert len(done_before) >= CALL_AFTER_PONDS and pond not in done_before
    (sent,) = [e for e in ev if e["event"] == "distress_sent"]
    (answer,) = [e for e in ev if e["event"] == "distress_sampled"]
    assert sent["pond"] == answer["pond"] == pond and answer["sysid"] == sent["sysid"]
    assert answer["response_s"] <= RESPONSE_LIMIT_S, (sent, answer)
    assert answer["response_s"] <= sent["eta_s"] + 30.0, (sent, answer)
    # The rest of the round: every pond sampled; the called one not again, not even by the
    # flight under way that held it (each AUP's round is one sortie here).
    done = [e["pond"] for e in ev if e["event"] == "pond_done"]
    assert len(set(done)) == 60
    other = 3 - sent["sysid"]
    (skip,) = [e for e in ev if e["event"] == "distress_skip"]
    assert (skip["pond"], skip["sysid"], skip["sampled_by"]) == (pond, other, sent["sysid"])
    assert not [e for e in ev if e["event"] == "distress_waiting"]
    # The page showed the call (marked, the AUP on its way), then its answer.
    assert seen["sent"]["state"] == "sent" and seen["sent"]["sysid"] == sent["sysid"]
    assert seen["sent"]["do_mg_l"] == 2.1
    assert seen["answered"]["response_s"] == answer["response_s"]
    tip = seen["sent_tooltip"]
    assert (
        tip.startswith(f"{pond}: ")
        and f"DISTRESS: DO 2.1 mg/L, AUP {sent['sysid']} on its way" in tip
    )
    assert f"answered by AUP {answer['sysid']}" in seen["calls_text"]
    print(
        f"call {pond} at round t={call['t_s'] - ev[0]['t_s']:.0f} s: sent to AUP {sent['sysid']} "
        f"(estimate {sent['eta_s']} s), sampled after {answer['response_s']} s"
    )


async def _round(cfg: Path, broker: Broker) -> tuple[StationSummary, dict[str, Any]]:
    station = Station(load_config(cfg))
    bus = StationBus.attach(station)
    bus_task = asyncio.create_task(bus.run())
    runner = await serve(station, WebSettings(), "127.0.0.1", 0)
    base = f"http://127.0.0.1:{runner.addresses[0][1]}"
    centres = {
        f["properties"]["name"]: (shape(f["geometry"]).centroid.y, shape(f["geometry"]).centroid.x)
        for f in json.loads(FARM.read_text())["features"]
    }
    run = asyncio.create_task(station.run())
    seen: dict[str, Any] = {}
    try:
        async with playwright.async_playwright() as pw:
            browser = await pw.chromium.launch(executable_path=CHROMIUM, args=FLAGS)
            context = await browser.new_context(viewport={"width": 1280, "height": 800})
            page = await context.new_page()
            errors: list[str] = []
            page.on("pageerror", lambda e: errors.append(str(e)))
            await page.goto(base + "/")
            await page.wait_for_function("() => window.haucs.ready && window.haucs.status")
            while sum(p["state"] == "done" for p in station.status()["ponds"]) < CALL_AFTER_PONDS:
                if run.done():  # ended before the call: say why
                    return await run, seen
                await asyncio.sleep(0.05)
            st = station.status()
            pond = _farthest_pond_left(st, centres)
            index = next(p["index"] for p in st["ponds"] if p["name"] == pond)
            async with aiomqtt.Client(
                "127.0.0.1", broker.port, username="sensor", password=USERS["sensor"]
            ) as sensor:
                now = dt.datetime.now(dt.UTC).isoformat()
                reading = {"do_mg_l": 2.1, "temp_c": 29.5, "time": now}
                await sensor.publish(f"haucs/lh/pond/{pond}/reading", json.dumps(reading), qos=1)
            pond_js = f"window.haucs.status.ponds[{index}].call"
            await page.wait_for_function(f"() => {pond_js} && {pond_js}.state === 'sent'")
            seen["sent"] = await page.evaluate(pond_js)
            seen["sent_tooltip"] = await page.evaluate(
                f"window.haucs.ponds[{index}].layer.getTooltip().getContent()"
            )
            await page.screenshot(path=str(artifacts() / "livemap-distress-sent.png"))
            await page.wait_for_function(
                f"() => {pond_js} && {pond_js}.state === 'answered'", timeout=60_000
            )
            seen["answered"] = await page.evaluate(pond_js)
            seen["calls_text"] = await page.inner_text("#calls")
            await page.screenshot(path=str(artifacts() / "livemap-distress-answered.png"))
            await browser.close()
            assert errors == []
        return await run, seen
    finally:
        for t in (run, bus_task):
            t.cancel()
        await runner.cleanup()
