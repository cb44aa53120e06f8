"""The live map's API on a running station against three simulated AUPs: what it shows, and its
commands carried out by the station (hold, resume, return home), over HTTP on 127.0.0.1.

Times are the station's (its link's clock: sim time); the client polls the API."""

from __future__ import annotations

import asyncio
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import aiohttp
import pytest

from gcs.station.config import load_config
from gcs.station.station import Station
from gcs.web.server import WebSettings, serve

TOKEN = "live-map-token-0123456789"
WALL_LIMIT_S = 240.0


def _dist_m(a: dict[str, Any], b: dict[str, Any]) -> float:
    dn = (a["lat_deg"] - b["lat_deg"]) * 111_320.0
    de = (a["lon_deg"] - b["lon_deg"]) * 111_320.0 * math.cos(math.radians(a["lat_deg"]))
    return math.hypot(dn, de)


class Api:
    def __init__(self, http: aiohttp.ClientSession, base: str) -> None:
        self.http, self.base = http, base

    async def status(self) -> dict[str, Any]:
        async with self.http.get(self.base + "/api/status") as r:
            assert r.status == 200
            doc: dict[str, Any] = await r.json()
            return doc

    async def until(self, what: str, pred: Callable[[dict[str, Any]], bool]) -> dict[str, Any]:
        """Poll the status until `pred` holds (the test's own limit bounds it)."""
        while True:
            st = await self.status()
            if pred(st):
                return st
            await asyncio.sleep(0.05)

    async def command(self, command: str, sysid: int | None = None) -> dict[str, Any]:
        body: dict[str, Any] = {"command": command}
        if sysid is not None:
            body["sysid"] = sysid
        headers = {"Authorization": f"Bearer {TOKEN}"}
        async with self.http.post(self.base + "/api/commands", json=body, headers=headers) as r:
            doc: dict[str, Any] = await r.json()
            assert r.status == 200, doc
            return doc


def _aup(st: dict[str, Any], sysid: int) -> dict[str, Any]:
    (a,) = [a for a in st["aups"] if a["sysid"] == sysid]
    return a


@pytest.mark.slow
def test_the_map_shows_the_fleet_live_and_hold_resume_and_return_go_through_the_station(
    fleet: Any, tmp_path: Path
) -> None:
    (tmp_path / "token.txt").write_text(TOKEN + "\n")
    cfg = load_config(fleet(http_token_file='"token.txt"'))
    assert cfg.http_token == TOKEN

    async def scenario() -> Any:
        station = Station(cfg)
        runner = await serve(station, WebSettings(token=cfg.http_token), "127.0.0.1", 0)
        port = runner.addresses[0][1]
        run = asyncio.create_task(station.run())
        try:
            async with aiohttp.ClientSession() as http:
                api = Api(http, f"http://127.0.0.1:{port}")
                flying = await api.until(
                    "all three tracking",
                    lambda st: all(a["phase"] == "track" for a in st["aups"]),
                )
                for a in flying["aups"]:
                    assert a["link"] == "up" and a["battery_pct"] is not None
                    assert -90 < a["lat_deg"] < 90 and a["alt_m"] > 5.0
                    assert a["heading_deg"] is not None and a["eta_s"] > 0
                assert {p["state"] for p in flying["ponds"]} <= {"waiting", "active", "done"}
                assert any(p["state"] == "active" for p in flying["ponds"])
                async with http.get(api.base + "/api/plan.geojson") as r:
                    geo = await r.json()
                ponds = [f for f in geo["features"] if f["properties"]["kind"] == "pond"]
                assert len(ponds) == len(flying["ponds"])

                # Hold all: every AUP stops in the air where it is; nothing more is resolved.
                reply = await api.command("hold")
                assert set(reply["result"].values()) == {"holding in the air"}
                t0 = (await api.status())["t_s"]
                settled = await api.until("2 s held", lambda st: st["t_s"] >= t0 + 2.0)
                held = await api.until("12 s held", lambda st: st["t_s"] >= t0 + 12.0)
                assert held["resolved"] == settled["resolved"]
                for a in held["aups"]:
                    assert a["held"] and a["phase"] == "track"
                    drift = _dist_m(a, _aup(settled, a["sysid"]))
                    assert drift < 3.0, (a["sysid"], drift)

                # Resume all: they go on along their paths.
                await api.command("resume")
                await api.until("progress again", lambda st: st["resolved"] > held["resolved"])

                # Return home, AUP 1: it flies home, lands there and is held; the others go on.
                await api.command("return", 1)
                home = await api.until(
                    "AUP 1 held at home", lambda st: _aup(st, 1)["state"] == "held"
                )
                a1 = _aup(home, 1)
                assert a1["held"] and a1["alt_m"] < 1.0
                events = await (await http.get(api.base + "/api/events")).json()
                kinds = [e["event"] for e in events["events"]]
                assert kinds.count("command") == 3
                ends = [e for e in events["events"] if e["event"] == "sortie_end"]
                assert any(e["sysid"] == 1 and e["outcome"] == "diverted" for e in ends)
                await api.command("resume", 1)
            return await asyncio.wait_for(run, WALL_LIMIT_S)
        finally:
            run.cancel()
            await runner.cleanup()

    summary = asyncio.run(asyncio.wait_for(scenario(), WALL_LIMIT_S))
    assert summary.finished, summary.message
