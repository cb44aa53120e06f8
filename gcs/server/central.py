"""`haucs server`: the central server of several farms (docs/farmbus.md, "The central
server").

It subscribes to every farm's topics (`gcs.server.relay.ServerBus`), keeps the latest state of
every station and AUP (`gcs.server.farms.FarmBook`), serves one page for all farms (the live
map, `gcs.web.server.make_farms_app`: a farm chosen on the page, every farm's summary beside
it), checks once a second of wall time that no two AUPs of different farms are closer than
``separation_m`` (a warning in the log when a pair starts and stops being too close, and on
the page of both farms, with the other farm's AUP drawn), and relays an operator's command to
the right station (the token of ``token_file``; the station's own logic and journal carry it
out). The stations do not depend on it: they fly on when it or the broker is down.
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import Callable
from typing import Any

from aiohttp import web

from gcs.server.config import ServerConfig
from gcs.server.farms import Conflict, FarmBook, SeparationWatch, conflicts
from gcs.server.relay import ServerBus
from gcs.station.station import Command
from gcs.web.server import FleetSource, WebSettings, make_farms_app, start_site

__all__ = ["CentralServer", "FarmSource"]

log = logging.getLogger(__name__)

CHECK_S = 1.0  # the separation check's period (wall s)
_EMPTY_STATUS: dict[str, Any] = {
    "aups": [],
    "ponds": [],
    "round": 0,
    "resolved": 0,
    "total": 0,
    "farm_wind_n_m_s": None,
    "farm_wind_e_m_s": None,
    "protect": False,
}


class FarmSource:
    """One farm as the page sees it through the server (`gcs.web.server.FleetSource`)."""

    def __init__(self, server: CentralServer, farm: str) -> None:
        self._server = server
        self.farm = farm

    def status(self) -> dict[str, Any]:
        """The station's latest status with the server's view: every farm's summary, this
        farm's separation warnings and the other farms' AUPs in them."""
        return self._server.farm_status(self.farm)

    def plan_geojson(self) -> dict[str, Any] | None:
        """The plan the station published (None until it has)."""
        return self._server.book.farms[self.farm].plan

    def events_since(self, after_id: int, limit: int) -> list[dict[str, Any]]:
        """The station's journal records the server heard, above `after_id`."""
        return self._server.book.farms[self.farm].events_since(after_id, limit)

    async def command(self, command: Command, sysid: int | None, by: str) -> dict[int, str]:
        """Relayed to the station (`ServerBus.command`)."""
        return await self._server.bus.command(self.farm, command, sysid, by)


class CentralServer:
    """The server of `cfg` (module doc); `wall`: Unix seconds (injected in tests)."""

    def __init__(self, cfg: ServerConfig, wall: Callable[[], float] = time.time) -> None:
        self.cfg = cfg
        self._wall = wall
        self.book = FarmBook(cfg.farms)
        self.bus = ServerBus(cfg, self.book, wall)
        self.watch = SeparationWatch()
        self._sources: dict[str, FarmSource] = {}

    # FleetDirectory, for the web application
    def farm_ids(self) -> list[str]:
        """The farms heard of (or configured), in order."""
        return list(self.book.farms)

    def source(self, farm: str) -> FleetSource | None:
        """Farm `farm` for the page; None for one not heard of."""
        if farm not in self.book.farms:
            return None
        return self._sources.setdefault(farm, FarmSource(self, farm))

    def farm_status(self, farm: str) -> dict[str, Any]:
        """`FarmSource.status`."""
        f = self.book.farms[farm]
        now = self._wall()
        mine = [c for c in self.watch.active.values() if c.involves(farm)]
        neighbours = {
            (fix.farm, fix.sysid): fix for c in mine for fix in (c.a, c.b) if fix.farm != farm
        }
        return {
            **(f.status if f.status is not None else _EMPTY_STATUS),
            "server": {
                "farm": farm,
                "farms": self.book.summary(now, self.cfg.silent_after_s),
                "separation_m": self.cfg.separation_m,
                "separation": [c.to_json() for c in mine],
                "neighbours": [
                    {
                        "farm": n.farm,
                        "sysid": n.sysid,
                        "name": n.name,
                        "lat_deg": n.lat_deg,
                        "lon_deg": n.lon_deg,
                        "alt_m": n.alt_m,
                    }
                    for n in neighbours.values()
                ],
            },
        }

    def check_separation(self) -> list[Conflict]:
        """One separation check (module doc): the conflicts now; each start and end logged."""
        now = conflicts(self.book.fixes(), self.cfg.separation_m)
        started, ended = self.watch.step(now)
        for c in started:
            log.warning(
                "separation: %s AUP %d and %s AUP %d are %.1f m apart (under %g m)",
                c.a.farm,
                c.a.sysid,
                c.b.farm,
                c.b.sysid,
                c.distance_m,
                self.cfg.separation_m,
            )
        for c in ended:
            log.info(
                "separation: %s AUP %d and %s AUP %d apart again",
                c.a.farm,
                c.a.sysid,
                c.b.farm,
                c.b.sysid,
            )
        return now

    def web_settings(self) -> WebSettings:
        """The page's settings (token, basemap)."""
        c = self.cfg
        return WebSettings(
            token=c.token,
            tiles_url=c.tiles_url,
            tiles_attribution=c.tiles_attribution,
            token_key="token_file",
        )

    async def serve(self) -> web.AppRunner:
        """Start the page and API on ``listen``; `InputError` when it cannot be bound."""
        host, port = self.cfg.listen
        return await start_site(make_farms_app(self, self.web_settings()), host, port)

    async def run(self, runner: web.AppRunner | None = None) -> None:
        """The bus and the separation check, for ever (cancel to stop); the page too when
        `runner` is None (else the caller serves it)."""
        own = runner is None
        if runner is None:
            runner = await self.serve()
        bus = asyncio.create_task(self.bus.run(), name="server-bus")
        try:
            while True:
                await asyncio.sleep(CHECK_S)
                if bus.done():
                    bus.result()
                try:
                    self.check_separation()
                except Exception:  # a bug of ours must not end the server
                    log.exception("separation check failed")
        finally:
            bus.cancel()
            if own:
                await runner.cleanup()
