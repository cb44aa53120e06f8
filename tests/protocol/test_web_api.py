"""gcs.web.server over HTTP on 127.0.0.1 with a plain client: the paths, the token, cross-site
refusal and bad input, against a recording fake of the station (`FleetSource`)."""

from __future__ import annotations

import asyncio
import json
from collections.abc import Awaitable, Callable
from typing import Any

import aiohttp
import pytest
from aiohttp.test_utils import TestClient, TestServer

from gcs.core.errors import InputError, OperationError
from gcs.station.station import Command
from gcs.web.server import MAX_BODY_BYTES, WebSettings, make_app, parse_address

TOKEN = "s3cret-token-for-tests-0123"


class FakeStation:
    def __init__(self) -> None:
        self.commands: list[tuple[Command, int | None, str]] = []
        self.events = [{"id": i, "event": "progress", "t_s": float(i)} for i in range(1, 6)]
        self.started = True
        self.broken = False

    def status(self) -> dict[str, Any]:
        if self.broken:
            raise RuntimeError("a bug")
        aup = {"sysid": 1, "lat_deg": 27.5, "lon_deg": -80.3, "alt_m": 7.0, "phase": "track",
               "battery_pct": 80, "link": "up"}  # fmt: skip
        return {"aups": [aup], "ponds": [], "resolved": len(self.commands)}

    def plan_geojson(self) -> dict[str, Any] | None:
        return {"type": "FeatureCollection", "features": []}

    def events_since(self, after_id: int, limit: int) -> list[dict[str, Any]]:
        return [e for e in self.events if e["id"] > after_id][:limit]

    def command(self, command: Command, sysid: int | None, by: str) -> dict[int, str]:
        if not self.started:
            raise OperationError("the station is starting; try again in a moment")
        if sysid not in (None, 1, 2):
            raise InputError(f"sysid={sysid} is not an AUP of this station; use one of 1, 2")
        self.commands.append((command, sysid, by))
        return {1: "holding in the air"}


Run = Callable[[TestClient[Any, Any], FakeStation], Awaitable[None]]


def run(body: Run, settings: WebSettings | None = None) -> FakeStation:
    station = FakeStation()

    async def go() -> None:
        app = make_app(station, settings or WebSettings(token=TOKEN, push_hz=20.0))
        async with TestClient(TestServer(app, host="127.0.0.1")) as client:
            await body(client, station)

    asyncio.run(go())
    return station


def auth(token: str = TOKEN) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"}


def test_status_plan_events_and_the_page_are_served() -> None:
    async def body(c: TestClient[Any, Any], _s: FakeStation) -> None:
        r = await c.get("/api/status")
        assert r.status == 200
        (aup,) = (await r.json())["aups"]
        assert {"sysid", "lat_deg", "lon_deg", "alt_m", "phase", "battery_pct", "link"} <= set(aup)
        r = await c.get("/api/plan.geojson")
        assert r.status == 200 and r.content_type == "application/geo+json"
        r = await c.get("/api/events", params={"after": "3"})
        doc = await r.json()
        assert [e["id"] for e in doc["events"]] == [4, 5] and doc["last_id"] == 5
        r = await c.get("/api/events", params={"after": "5"})
        assert (await r.json()) == {"events": [], "last_id": 5}
        r = await c.get("/")
        text = await r.text()
        assert r.status == 200 and "/static/leaflet/leaflet.js" in text
        assert "script-src 'self'" in r.headers["Content-Security-Policy"]
        for path in ("/static/app.js", "/static/leaflet/leaflet.js", "/static/leaflet/leaflet.css"):
            assert (await c.get(path)).status == 200, path
        cfg = await (await c.get("/api/config")).json()
        assert cfg["commands"] is True and cfg["tiles_url"] is None

    run(body)


def test_a_command_with_the_token_reaches_the_station_and_says_what_it_did() -> None:
    async def body(c: TestClient[Any, Any], _s: FakeStation) -> None:
        r = await c.post("/api/commands", json={"command": "hold", "sysid": 1}, headers=auth())
        assert r.status == 200
        assert await r.json() == {
            "command": "hold", "sysid": 1, "result": {"1": "holding in the air"}
        }  # fmt: skip
        r = await c.post("/api/commands", json={"command": "resume"}, headers=auth())
        assert r.status == 200 and (await r.json())["sysid"] is None

    s = run(body)
    assert [(cmd, sysid) for cmd, sysid, _ in s.commands] == [
        (Command.HOLD, 1),
        (Command.RESUME, None),
    ]
    assert s.commands[0][2].startswith("http 127.0.0.1")


@pytest.mark.parametrize(
    ("headers", "status", "fragment"),
    [
        ({}, 401, "no Authorization header"),
        (auth("wrong-token-wrong-token"), 401, "a wrong token"),
        ({"Authorization": f"Basic {TOKEN}"}, 401, "Bearer"),
        ({**auth(), "Origin": "http://evil.example"}, 403, "Origin=http://evil.example"),
        ({**auth(), "Sec-Fetch-Site": "cross-site"}, 403, "Sec-Fetch-Site=cross-site"),
    ],
)
def test_a_command_without_the_right_token_or_from_another_site_is_refused(
    headers: dict[str, str], status: int, fragment: str
) -> None:
    async def body(c: TestClient[Any, Any], _s: FakeStation) -> None:
        r = await c.post("/api/commands", json={"command": "land"}, headers=headers)
        assert r.status == status
        doc = await r.json()
        assert fragment in doc["error"] and "\n" not in doc["error"]
        if status == 401:
            assert r.headers["WWW-Authenticate"].startswith("Bearer")

    assert run(body).commands == []


@pytest.mark.parametrize(
    ("data", "content_type", "status", "fragment"),
    [
        ("{not json", "application/json", 400, "not JSON"),
        ("[1, 2]", "application/json", 400, "JSON object"),
        ('{"command": "explode"}', "application/json", 400, "command='explode' is not one of"),
        ('{"command": "hold", "sysid": "1"}', "application/json", 400, "sysid='1' must be"),
        ('{"command": "hold", "sysid": true}', "application/json", 400, "sysid=True must be"),
        ('{"command": "hold", "sysid": 300}', "application/json", 400, "1..255"),
        ('{"command": "hold", "extra": 1}', "application/json", 400, "unknown field(s) extra"),
        ('{"command": "hold", "sysid": 9}', "application/json", 404, "sysid=9 is not an AUP"),
        ('{"command": "hold"}', "text/plain", 415, "send application/json"),
        ("x" * (MAX_BODY_BYTES + 1), "application/json", 413, f"over {MAX_BODY_BYTES} bytes"),
    ],
)
def test_bad_commands_get_a_clear_4xx_and_change_nothing(
    data: str, content_type: str, status: int, fragment: str
) -> None:
    async def body(c: TestClient[Any, Any], _s: FakeStation) -> None:
        r = await c.post(
            "/api/commands", data=data, headers={**auth(), "Content-Type": content_type}
        )
        assert r.status == status
        doc = await r.json()
        assert fragment in doc["error"], doc
        assert (await c.get("/api/status")).status == 200  # still serving

    assert run(body).commands == []


def test_read_only_without_a_token_and_a_station_still_starting_says_so() -> None:
    async def body(c: TestClient[Any, Any], _s: FakeStation) -> None:
        r = await c.post("/api/commands", json={"command": "hold"}, headers=auth())
        assert r.status == 403 and "http_token_file" in (await r.json())["error"]
        assert (await (await c.get("/api/config")).json())["commands"] is False

    assert run(body, WebSettings(token=None)).commands == []

    async def starting(c: TestClient[Any, Any], s: FakeStation) -> None:
        s.started = False
        r = await c.post("/api/commands", json={"command": "hold"}, headers=auth())
        assert r.status == 503 and "starting" in (await r.json())["error"]

    run(starting)


@pytest.mark.parametrize(
    ("path", "status", "fragment"),
    [
        ("/api/events?after=x", 400, "after='x' must be an integer"),
        ("/api/events?after=-1", 400, "after='-1'"),
        ("/api/events?limit=0", 400, "limit='0'"),
        ("/api/nothing", 404, "no such path: /api/nothing"),
        ("/static/../pyproject.toml", 404, ""),
    ],
)
def test_bad_queries_and_paths_get_a_clear_4xx(path: str, status: int, fragment: str) -> None:
    async def body(c: TestClient[Any, Any], _s: FakeStation) -> None:
        r = await c.get(path)
        assert r.status == status
        assert fragment in (await r.json())["error"]

    run(body)


def test_a_failure_of_ours_is_a_500_line_and_the_server_goes_on() -> None:
    async def body(c: TestClient[Any, Any], s: FakeStation) -> None:
        s.broken = True
        r = await c.get("/api/status")
        assert r.status == 500 and "internal error" in (await r.json())["error"]
        s.broken = False
        assert (await c.get("/api/status")).status == 200

    run(body)


def test_the_live_socket_pushes_status_and_new_events_and_refuses_other_sites() -> None:
    async def body(c: TestClient[Any, Any], s: FakeStation) -> None:
        async with c.ws_connect("/api/live") as ws:
            first = json.loads((await ws.receive()).data)
            assert first["type"] == "status" and first["status"]["aups"][0]["sysid"] == 1
            backlog = json.loads((await ws.receive()).data)
            assert [e["id"] for e in backlog["events"]] == [1, 2, 3, 4, 5]
            s.events.append({"id": 6, "event": "lost", "t_s": 6.0})
            kinds: list[str] = []
            while "events" not in kinds:
                doc = json.loads((await asyncio.wait_for(ws.receive(), 10.0)).data)
                kinds.append(doc["type"])
                if doc["type"] == "events":
                    assert [e["id"] for e in doc["events"]] == [6]
            assert "status" in kinds
        with pytest.raises(aiohttp.WSServerHandshakeError) as exc:
            await c.ws_connect("/api/live", headers={"Origin": "http://evil.example"})
        assert exc.value.status == 403

    run(body)


@pytest.mark.parametrize(
    ("text", "address"),
    [("8080", ("127.0.0.1", 8080)), ("0.0.0.0:80", ("0.0.0.0", 80)), ("[::1]:9", ("::1", 9))],
)
def test_http_addresses(text: str, address: tuple[str, int]) -> None:
    assert parse_address(text) == address


@pytest.mark.parametrize("text", ["", "host", "127.0.0.1:0", "127.0.0.1:70000", "a:b", ":"])
def test_bad_http_addresses_are_named(text: str) -> None:
    with pytest.raises(InputError, match="is not an address; give HOST:PORT"):
        parse_address(text)
