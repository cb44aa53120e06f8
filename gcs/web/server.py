"""The live map's HTTP server (aiohttp, in the station's own event loop); docs/livemap.md.

Paths (other tools rely on them):

- ``GET /``: the page (``gcs/web/static``: the map with Leaflet, served from the package);
- ``GET /api/config``: what the page needs to know (basemap tiles, whether commands are on);
- ``GET /api/status``: the fleet now (`FleetSource.status`: an ``aups`` list, each with
  ``sysid``, ``lat_deg``, ``lon_deg``, ``alt_m``, ``phase``, ``battery_pct``, ``link``, ...;
  ``ponds``; the farm wind);
- ``GET /api/plan.geojson``: the plan (ponds, paths, way-points) as GeoJSON;
- ``GET /api/events?after=N``: journal events numbered above N (``limit``, at most 1000);
- ``GET /api/live``: a WebSocket: ``{"type": "status", "status": ...}`` at ``push_hz`` and
  ``{"type": "events", "events": [...]}`` as they happen (one status document a tick for
  every client, so more browsers cost only the sending);
- ``POST /api/commands``: ``{"command": "hold" | "resume" | "return" | "land", "sysid": N}``
  (no ``sysid``: every AUP) with ``Authorization: Bearer TOKEN``; it goes through
  `FleetSource.command` (the station's logic and journal).

Every error is a JSON ``{"error": "..."}`` one line with a 4xx status: 401 without the right
token, 403 when commands are off (no token configured) or the request is cross-site (an
``Origin`` other than the page's, or ``Sec-Fetch-Site: cross-site``), 400 for malformed JSON or
fields, 404 for an AUP the station does not fly, 413 for a body over `MAX_BODY_BYTES`, 415 for
a body that is not JSON. Nothing a request sends can stop the server or the station: an
unexpected failure is logged and answered 500.
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import hmac
import inspect
import json
import logging
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol
from urllib.parse import urlsplit

from aiohttp import WSMsgType, web

from gcs.core.errors import InputError, OperationError
from gcs.station.station import Command

__all__ = [
    "MAX_BODY_BYTES",
    "FleetDirectory",
    "FleetSource",
    "WebSettings",
    "make_app",
    "make_farms_app",
    "parse_address",
    "serve",
    "start_site",
]

log = logging.getLogger(__name__)

STATIC = Path(__file__).with_name("static")
MAX_BODY_BYTES = 16 * 1024  # a command is a few dozen bytes
_MAX_EVENTS = 1000
_SEND_TIMEOUT_S = 5.0  # a browser that takes longer to take one message is dropped
_dumps = functools.partial(json.dumps, allow_nan=False, separators=(",", ":"))


class FleetSource(Protocol):
    """What the server shows and commands (`gcs.station.station.Station`)."""

    def status(self) -> dict[str, Any]:
        """The fleet now, JSON-ready."""

    def plan_geojson(self) -> dict[str, Any] | None:
        """The plan as GeoJSON; None until it is made."""

    def events_since(self, after_id: int, limit: int) -> list[dict[str, Any]]:
        """Journal records numbered above `after_id` (each with its ``id``), oldest first."""

    def command(
        self, command: Command, sysid: int | None, by: str
    ) -> dict[int, str] | Awaitable[dict[int, str]]:
        """Carry out an operator's command (or relay it: awaitable); what it did to each AUP.
        `InputError` for an AUP it does not fly, `OperationError` when it cannot now."""


class FleetDirectory(Protocol):
    """Several farms' fleets (the central server, `gcs.server`)."""

    def farm_ids(self) -> list[str]:
        """The farms heard of so far, in order."""

    def source(self, farm: str) -> FleetSource | None:
        """Farm `farm`'s fleet; None for a farm not heard of."""


@dataclass(frozen=True, slots=True)
class WebSettings:
    """``token``: the bearer token commands need (None: read-only); ``tiles_url``: a basemap
    tile URL template with {z}, {x}, {y} (None: ponds on a plain background with a scale
    bar); ``push_hz``: live updates per second."""

    token: str | None = None
    tiles_url: str | None = None
    tiles_attribution: str = ""
    push_hz: float = 2.0
    token_key: str = "http_token_file"  # the configuration key of the token, for errors


def parse_address(text: str, what: str = "--http ") -> tuple[str, int]:
    """``HOST:PORT``, ``[IPV6]:PORT`` or ``PORT`` (on 127.0.0.1) -> (host, port);
    `InputError` naming `what` and the value otherwise."""
    host, sep, port = text.strip().rpartition(":")
    if not sep:
        host = "127.0.0.1"
    elif host.startswith("[") and host.endswith("]"):
        host = host[1:-1]
    elif ":" in host:
        host = ""  # an IPv6 address needs its brackets
    if not (host and port.isdigit() and 1 <= int(port) <= 65535):
        raise InputError(
            f"{what}{text!r} is not an address; give HOST:PORT (e.g. 127.0.0.1:8080) or a "
            "PORT in 1..65535 (served on 127.0.0.1)"
        )
    return host, int(port)


def _error(status: int, message: str, **headers: str) -> web.Response:
    return web.json_response({"error": message}, status=status, headers=headers, dumps=_dumps)


def _json(doc: Any, content_type: str = "application/json") -> web.Response:
    return web.Response(text=_dumps(doc), content_type=content_type)


class _Hub:
    """The WebSocket clients, and the one task that sends them the status and the events."""

    def __init__(self, source: FleetSource, push_hz: float) -> None:
        self.source = source
        self.period_s = 1.0 / push_hz
        self.clients: set[web.WebSocketResponse] = set()
        self.last_id = 0
        self._task: asyncio.Task[None] | None = None

    def start(self) -> None:
        events = self.source.events_since(0, _MAX_EVENTS)
        self.last_id = events[-1]["id"] if events else 0
        self._task = asyncio.create_task(self._run(), name="livemap-push")

    async def stop(self) -> None:
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
        for ws in list(self.clients):
            await ws.close()

    async def _run(self) -> None:
        while True:
            await asyncio.sleep(self.period_s)
            if not self.clients:
                continue
            try:
                messages = [_dumps({"type": "status", "status": self.source.status()})]
                events = self.source.events_since(self.last_id, _MAX_EVENTS)
                if events:
                    self.last_id = events[-1]["id"]
                    messages.append(_dumps({"type": "events", "events": events}))
            except Exception:  # a bug of ours must not end the live map
                log.exception("live map: the status could not be made")
                continue
            await asyncio.gather(*(self._send(ws, messages) for ws in list(self.clients)))

    async def _send(self, ws: web.WebSocketResponse, messages: list[str]) -> None:
        try:
            for text in messages:
                await asyncio.wait_for(ws.send_str(text), _SEND_TIMEOUT_S)
        except (ConnectionError, TimeoutError, RuntimeError):
            self.clients.discard(ws)
            with contextlib.suppress(Exception):
                await ws.close()


def _cross_site(request: web.Request) -> str | None:
    """Why `request` comes from another site's page, or None."""
    site = request.headers.get("Sec-Fetch-Site")
    if site not in (None, "same-origin", "none"):
        return f"Sec-Fetch-Site={site}"
    origin = request.headers.get("Origin")
    if origin is not None and origin != f"{request.scheme}://{request.host}":
        return f"Origin={origin}"
    return None


def _csp(settings: WebSettings) -> str:
    tiles_origin = ""
    if settings.tiles_url:  # {s} (Leaflet's sub-domains) as a CSP wildcard
        parts = urlsplit(settings.tiles_url)
        tiles_origin = f" {parts.scheme}://{parts.netloc.replace('{s}', '*')}"
    return (
        "default-src 'self'; script-src 'self'; style-src 'self'; connect-src 'self'; "
        f"img-src 'self' data:{tiles_origin}; frame-ancestors 'none'; base-uri 'none'; "
        "form-action 'none'"
    )


def make_app(source: FleetSource, settings: WebSettings) -> web.Application:
    """The live map's aiohttp application for `source` (a station): the page at ``/``, its
    API under ``/api/``."""
    hub = _Hub(source, settings.push_hz)
    app = _base_app(settings, {}, "/api/status, /api/plan.geojson, /api/events, /api/commands")
    _fleet_routes(app, "", lambda _request: source, lambda _request: hub, settings)

    async def start_hub(_app: web.Application) -> None:
        hub.start()

    async def stop_hub(_app: web.Application) -> None:
        await hub.stop()

    app.on_startup.append(start_hub)
    app.on_shutdown.append(stop_hub)
    return app


def make_farms_app(farms: FleetDirectory, settings: WebSettings) -> web.Application:
    """The central server's application (docs/farmbus.md): the same page at ``/``,
    ``/api/config`` with the farms, and each farm's API under ``/farm/<id>/api/``."""
    hubs: dict[str, _Hub] = {}

    def source_of(request: web.Request) -> FleetSource:
        farm = request.match_info["farm"]
        found = farms.source(farm)
        if found is None:
            known = ", ".join(farms.farm_ids()) or "none yet"
            raise _NotFound(f"no farm {farm!r} has reported to this server (farms: {known})")
        return found

    def hub_of(request: web.Request) -> _Hub:
        farm = request.match_info["farm"]
        if farm not in hubs:
            hubs[farm] = _Hub(source_of(request), settings.push_hz)
            hubs[farm].start()
        return hubs[farm]

    app = _base_app(
        settings,
        {"farms": farms.farm_ids},
        "/api/config, /farm/<id>/api/status, .../plan.geojson, .../events, .../commands",
    )
    _fleet_routes(app, "/farm/{farm}", source_of, hub_of, settings)

    async def stop_hubs(_app: web.Application) -> None:
        for hub in hubs.values():
            await hub.stop()

    app.on_shutdown.append(stop_hubs)
    return app


class _NotFound(Exception):
    """A request for something this server does not have: 404 with this message."""


def _base_app(
    settings: WebSettings, extra: dict[str, Callable[[], Any]], paths: str
) -> web.Application:
    """The page, its static files, ``/api/config`` (with each `extra` key's value now), the
    error middleware and the security headers."""
    csp = _csp(settings)

    @web.middleware
    async def errors(
        request: web.Request, handler: Callable[[web.Request], Awaitable[web.StreamResponse]]
    ) -> web.StreamResponse:
        try:
            return await handler(request)
        except _NotFound as exc:
            return _error(404, str(exc))
        except web.HTTPException as exc:
            if exc.status < 400:
                raise
            message = {
                404: f"no such path: {request.path}; see {paths}",
                405: f"{request.method} is not allowed on {request.path}",
                413: f"the request body is over {MAX_BODY_BYTES} bytes; a command is a small "
                "JSON object",
            }.get(exc.status, exc.reason)
            return _error(exc.status, message)
        except Exception:
            log.exception("live map: %s %s failed", request.method, request.path)
            return _error(500, "internal error; the server's log has the details")

    async def headers(_request: web.Request, response: web.StreamResponse) -> None:
        response.headers["Content-Security-Policy"] = csp
        response.headers["X-Content-Type-Options"] = "nosniff"
        response.headers["Referrer-Policy"] = "no-referrer"
        response.headers.setdefault("Cache-Control", "no-store")

    async def page(_request: web.Request) -> web.FileResponse:
        return web.FileResponse(STATIC / "index.html")

    async def config(_request: web.Request) -> web.Response:
        return _json(
            {
                "tiles_url": settings.tiles_url,
                "tiles_attribution": settings.tiles_attribution,
                "commands": settings.token is not None,
                "push_hz": settings.push_hz,
                **{key: value() for key, value in extra.items()},
            }
        )

    app = web.Application(client_max_size=MAX_BODY_BYTES, middlewares=[errors])
    app.on_response_prepare.append(headers)
    app.router.add_get("/", page)
    app.router.add_static("/static/", STATIC, follow_symlinks=False)
    app.router.add_get("/api/config", config)
    return app


def _fleet_routes(
    app: web.Application,
    prefix: str,
    source_of: Callable[[web.Request], FleetSource],
    hub_of: Callable[[web.Request], _Hub],
    settings: WebSettings,
) -> None:
    """A fleet's API under `prefix` + ``/api/`` (the module doc)."""

    async def status(request: web.Request) -> web.Response:
        return _json(source_of(request).status())

    async def plan(request: web.Request) -> web.Response:
        doc = source_of(request).plan_geojson()
        if doc is None:
            return _error(503, "the plan is not made yet; try again in a moment")
        return _json(doc, "application/geo+json")

    async def events(request: web.Request) -> web.Response:
        source = source_of(request)
        after = _int_query(request, "after", 0, 0, 2**53)
        limit = _int_query(request, "limit", 200, 1, _MAX_EVENTS)
        if isinstance(after, web.Response):
            return after
        if isinstance(limit, web.Response):
            return limit
        found = source.events_since(after, limit)
        return _json({"events": found, "last_id": found[-1]["id"] if found else after})

    async def live(request: web.Request) -> web.StreamResponse:
        source, hub = source_of(request), hub_of(request)
        why = _cross_site(request)
        if why is not None:
            return _error(403, f"a page of another site ({why}) may not watch the fleet")
        ws = web.WebSocketResponse(heartbeat=20.0, max_msg_size=4096)
        await ws.prepare(request)
        await ws.send_str(_dumps({"type": "status", "status": source.status()}))
        backlog = source.events_since(0, _MAX_EVENTS)[-50:]
        if backlog:
            await ws.send_str(_dumps({"type": "events", "events": backlog}))
        hub.clients.add(ws)
        try:
            async for msg in ws:  # nothing is read from the page: it only listens
                if msg.type == WSMsgType.ERROR:
                    break
        finally:
            hub.clients.discard(ws)
        return ws

    async def commands(request: web.Request) -> web.Response:
        source = source_of(request)
        if settings.token is None:
            return _error(
                403,
                f"commands are off: the configuration has no {settings.token_key}; the map is "
                "read-only",
            )
        why = _cross_site(request)
        if why is not None:
            return _error(403, f"a command from a page of another site ({why}) is refused")
        given = request.headers.get("Authorization", "")
        scheme, _, token = given.partition(" ")
        if scheme.lower() != "bearer" or not hmac.compare_digest(
            token.strip().encode(), settings.token.encode()
        ):
            what = "no Authorization header" if not given else "a wrong token"
            return _error(
                401,
                f"{what}; send Authorization: Bearer <the token of {settings.token_key}>",
                **{"WWW-Authenticate": 'Bearer realm="haucs"'},
            )
        if request.content_type != "application/json":
            return _error(415, f"Content-Type {request.content_type!r}: send application/json")
        body = await request.read()  # over client_max_size: 413 (the middleware)
        try:
            doc = json.loads(body)
        except (ValueError, UnicodeDecodeError) as exc:
            return _error(400, f"the body is not JSON ({exc}); send {_COMMAND_SHAPE}")
        parsed = _parse_command(doc)
        if isinstance(parsed, str):
            return _error(400, parsed)
        command, sysid = parsed
        try:
            result = source.command(command, sysid, by=f"http {request.remote or '?'}")
            if inspect.isawaitable(result):
                result = await result
        except InputError as exc:
            return _error(404, str(exc))
        except OperationError as exc:
            return _error(503, str(exc))
        return _json(
            {
                "command": command.value,
                "sysid": sysid,
                "result": {str(k): v for k, v in result.items()},
            }
        )

    app.router.add_get(prefix + "/api/status", status)
    app.router.add_get(prefix + "/api/plan.geojson", plan)
    app.router.add_get(prefix + "/api/events", events)
    app.router.add_get(prefix + "/api/live", live)
    app.router.add_post(prefix + "/api/commands", commands)


_COMMAND_SHAPE = '{"command": "hold" | "resume" | "return" | "land", "sysid": N (omit: every AUP)}'


def _int_query(
    request: web.Request, key: str, default: int, lo: int, hi: int
) -> int | web.Response:
    raw = request.query.get(key)
    if raw is None:
        return default
    try:
        value = int(raw)
    except ValueError:
        value = lo - 1
    if not lo <= value <= hi:
        return _error(400, f"{key}={raw!r} must be an integer in {lo}..{hi}")
    return value


def _parse_command(doc: Any) -> tuple[Command, int | None] | str:
    """The command and its AUP of a request body, or what is wrong with it (one line)."""
    if not isinstance(doc, dict):
        return f"the body must be a JSON object: {_COMMAND_SHAPE}"
    unknown = sorted(set(doc) - {"command", "sysid"})
    if unknown:
        return f"unknown field(s) {', '.join(unknown)}; send {_COMMAND_SHAPE}"
    raw = doc.get("command")
    try:
        command = Command(raw)
    except ValueError:
        names = ", ".join(c.value for c in Command)
        return f"command={raw!r} is not one of {names}"
    sysid = doc.get("sysid")
    if sysid is not None and (
        isinstance(sysid, bool) or not isinstance(sysid, int) or not 1 <= sysid <= 255
    ):
        return f"sysid={sysid!r} must be an integer in 1..255, or omitted for every AUP"
    return command, sysid


async def serve(source: FleetSource, settings: WebSettings, host: str, port: int) -> web.AppRunner:
    """Serve the live map on host:port; the caller ends it with ``await runner.cleanup()``.
    `InputError` when the address cannot be bound."""
    return await start_site(make_app(source, settings), host, port)


async def start_site(app: web.Application, host: str, port: int) -> web.AppRunner:
    """Serve `app` on host:port; the caller ends it with ``await runner.cleanup()``.
    `InputError` when the address cannot be bound."""
    runner = web.AppRunner(app, access_log=None, handle_signals=False)
    await runner.setup()
    try:
        await web.TCPSite(runner, host, port).start()
    except OSError as exc:
        await runner.cleanup()
        raise InputError(
            f"{host}:{port} cannot be served ({exc.strerror}); give a free port or another address"
        ) from None
    return runner
