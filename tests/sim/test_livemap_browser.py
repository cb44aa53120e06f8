"""The live map in a real headless browser (Debian's chromium, driven by Playwright) on a running
station against three simulated AUPs, everything on 127.0.0.1: the page loads without console
errors, shows every pond and every AUP, the markers move as the vehicles fly, a page without
the token cannot command, and Hold pressed on the page holds the vehicles.

Screenshots go to `tests.support.browser.artifacts`."""

from __future__ import annotations

import asyncio
import math
from pathlib import Path
from typing import Any

import aiohttp
import pytest

from gcs.station.config import load_config
from gcs.station.station import Station
from gcs.web.server import WebSettings, serve
from tests.support.browser import CHROMIUM, FLAGS, artifacts

playwright = pytest.importorskip("playwright.async_api")

TOKEN = "browser-token-0123456789"
WALL_LIMIT_S = 240.0

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(CHROMIUM is None, reason="no chromium (apt-get install chromium)"),
]


def _dist_m(a: tuple[float, float], b: tuple[float, float]) -> float:
    dn = (a[0] - b[0]) * 111_320.0
    de = (a[1] - b[1]) * 111_320.0 * math.cos(math.radians(a[0]))
    return math.hypot(dn, de)


FETCH_JS = """(auth) => fetch("/api/commands", {method: "POST", body: '{"command": "hold"}',
    headers: Object.assign({"Content-Type": "application/json"}, auth)}).then(r => r.status)"""
MARKERS_JS = """() => Object.fromEntries(Object.entries(window.haucs.markers).map(
    ([k, m]) => [k, [m.getLatLng().lat, m.getLatLng().lng]]))"""


def test_the_page_shows_the_farm_and_the_fleet_live_and_commands_only_with_the_token(
    fleet: Any, tmp_path: Path
) -> None:
    (tmp_path / "token.txt").write_text(TOKEN)
    cfg = load_config(fleet(http_token_file='"token.txt"'))
    out = artifacts()

    async def scenario() -> None:
        station = Station(cfg)
        runner = await serve(station, WebSettings(token=cfg.http_token), "127.0.0.1", 0)
        base = f"http://127.0.0.1:{runner.addresses[0][1]}"
        run = asyncio.create_task(station.run())
        errors: list[str] = []
        try:
            async with playwright.async_playwright() as pw, aiohttp.ClientSession() as http:
                browser = await pw.chromium.launch(executable_path=CHROMIUM, args=FLAGS)
                phone = await browser.new_context(viewport={"width": 390, "height": 844})
                page = await phone.new_page()
                page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
                page.on("pageerror", lambda e: errors.append(str(e)))
                await page.goto(base + "/")
                await page.wait_for_function(
                    "() => window.haucs.ready && Object.keys(window.haucs.markers).length === 3"
                    " && Object.values(window.haucs.status.aups).every(a => a.phase === 'track')",
                    timeout=120_000,
                )
                geo = await (await http.get(base + "/api/plan.geojson")).json()
                n_ponds = sum(1 for f in geo["features"] if f["properties"]["kind"] == "pond")
                assert await page.evaluate("window.haucs.ponds.length") == n_ponds
                assert await page.locator(".leaflet-overlay-pane path").count() >= n_ponds
                assert await page.locator(".aup-icon").count() == 3
                assert await page.locator("#fleet tbody tr").count() == 3
                assert await page.locator(".leaflet-control-scale").count() == 1
                before = await page.evaluate(MARKERS_JS)
                t0 = await page.evaluate("window.haucs.status.t_s")
                await page.wait_for_function(
                    f"() => window.haucs.status.t_s >= {t0 + 8.0}", timeout=60_000
                )
                moved = await page.evaluate(MARKERS_JS)
                for sysid, ll in moved.items():
                    assert _dist_m(ll, before[sysid]) > 20.0, sysid  # 10 m/s for 8 s
                await page.screenshot(path=str(out / "livemap-phone-flying.png"))

                # A page without the token: Hold is not sent; a request without it, or with a
                # wrong one, is refused; nothing holds.
                assert errors == []
                await page.click("button[data-command=hold]")
                await page.wait_for_function(
                    "() => document.getElementById('reply').classList.contains('error')"
                )
                assert "token" in await page.inner_text("#reply")
                for auth in ({}, {"Authorization": "Bearer not-the-token-at-all"}):
                    status = await page.evaluate(FETCH_JS, auth)
                    assert status == 401
                assert [e for e in errors if "status of 401" not in e] == []
                errors.clear()
                st = await (await http.get(base + "/api/status")).json()
                assert not any(a["held"] for a in st["aups"])

                # With the token: Hold for all holds every AUP in the air.
                laptop = await browser.new_context(viewport={"width": 1280, "height": 800})
                office = await laptop.new_page()
                office.on("pageerror", lambda e: errors.append(str(e)))
                await office.goto(base + "/")
                await office.wait_for_function("() => window.haucs.ready && window.haucs.status")
                await office.fill("#token", TOKEN)
                await office.click("button[data-command=hold]")
                await office.wait_for_function(
                    "() => document.getElementById('reply').textContent.includes('holding')"
                )
                await office.wait_for_function(
                    "() => window.haucs.status.aups.every(a => a.held)", timeout=30_000
                )
                t1 = await office.evaluate("window.haucs.status.t_s")
                await office.wait_for_function(
                    f"() => window.haucs.status.t_s >= {t1 + 3.0}", timeout=60_000
                )
                settled = await office.evaluate(MARKERS_JS)
                await office.wait_for_function(
                    f"() => window.haucs.status.t_s >= {t1 + 10.0}", timeout=60_000
                )
                still = await office.evaluate(MARKERS_JS)
                for sysid, ll in still.items():
                    assert _dist_m(ll, settled[sysid]) < 3.0, sysid
                await office.screenshot(path=str(out / "livemap-laptop-held.png"))
                await office.click("button[data-command=resume]")
                await office.wait_for_function(
                    "() => window.haucs.status.aups.every(a => !a.held)", timeout=30_000
                )
                await browser.close()
            assert errors == []
        finally:
            run.cancel()
            with pytest.raises(asyncio.CancelledError):
                await run
            await runner.cleanup()

    asyncio.run(asyncio.wait_for(scenario(), WALL_LIMIT_S))
