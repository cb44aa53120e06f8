"""The farm bus's topics and payloads, sans I/O (docs/farmbus.md): what others publish is
parsed into typed readings or refused with a one-line reason (`BadMessage`); what the station
publishes is encoded as strict JSON. Unit tests: tests/unit/test_bus_messages.py.
"""

from __future__ import annotations

import datetime as dt
import json
import math
from collections.abc import Container
from dataclasses import dataclass
from typing import Any

from gcs.core.errors import InputError
from gcs.station.distress import PondReading
from gcs.station.station import Command
from gcs.station.windguard import WeatherReading

__all__ = [
    "MAX_DOCUMENT_BYTES",
    "MAX_PAYLOAD_BYTES",
    "BadMessage",
    "BusCommand",
    "encode",
    "parse_command",
    "parse_document",
    "parse_reading",
    "parse_station_topic",
    "parse_weather",
    "topics",
]

MAX_PAYLOAD_BYTES = 4096  # a reading or a command is a few dozen bytes
MAX_DOCUMENT_BYTES = 8 * 1024 * 1024  # a station's status, event or plan (a farm's GeoJSON)
#: What a station publishes, by the last level(s) of its topics (`parse_station_topic`).
STATION_KINDS = ("status", "events", "plan", "command/reply")


class BadMessage(InputError):
    """A message the station does not take, and why (one line); `kind` groups them for the
    counters ("topic", "unknown-pond", "size", "json", "field:<name>", "time")."""

    def __init__(self, message: str, kind: str) -> None:
        super().__init__(message)
        self.kind = kind


@dataclass(frozen=True, slots=True)
class Topics:
    """The topics of farm `farm`."""

    farm: str

    @property
    def readings(self) -> str:
        """The filter for every pond's readings."""
        return f"haucs/{self.farm}/pond/+/reading"

    def reading(self, pond: str) -> str:
        """Where pond `pond`'s sensor publishes."""
        return f"haucs/{self.farm}/pond/{pond}/reading"

    @property
    def weather(self) -> str:
        """Where the farm's weather station publishes."""
        return f"haucs/{self.farm}/weather"

    @property
    def events(self) -> str:
        """Where the station publishes its journal's events."""
        return f"haucs/{self.farm}/events"

    @property
    def status(self) -> str:
        """Where the station publishes its status."""
        return f"haucs/{self.farm}/status"

    def aup_state(self, sysid: int) -> str:
        """Where the station publishes AUP `sysid`'s state."""
        return f"haucs/{self.farm}/aup/{sysid}/state"

    @property
    def plan(self) -> str:
        """Where the station publishes its plan (GeoJSON, retained)."""
        return f"haucs/{self.farm}/plan"

    @property
    def command(self) -> str:
        """Where the central server sends the station an operator's command."""
        return f"haucs/{self.farm}/command"

    @property
    def command_reply(self) -> str:
        """Where the station answers a command."""
        return f"haucs/{self.farm}/command/reply"


def topics(farm: str) -> Topics:
    """The topics of farm `farm`; `InputError` for an id MQTT cannot carry in a topic level."""
    if not farm or any(c in farm for c in "/+#\0") or farm != farm.strip():
        raise InputError(
            f"mqtt.farm_id={farm!r} cannot be a topic level; use letters, digits, '-' or '_'"
        )
    return Topics(farm)


def _object(payload: bytes, what: str, max_bytes: int = MAX_PAYLOAD_BYTES) -> dict[str, Any]:
    if len(payload) > max_bytes:
        raise BadMessage(f"{what}: {len(payload)} bytes, over {max_bytes}", "size")
    try:
        doc = json.loads(payload.decode("utf-8"), parse_constant=_no_constant)
    except (UnicodeDecodeError, ValueError) as exc:
        raise BadMessage(f"{what}: not JSON ({exc})", "json") from None
    if not isinstance(doc, dict):
        raise BadMessage(f"{what}: not a JSON object", "json")
    return doc


def _no_constant(name: str) -> None:
    raise ValueError(f"{name} is not a number")


def _number(doc: dict[str, Any], key: str, what: str, lo: float, hi: float) -> float:
    v = doc.get(key)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not lo <= v <= hi:
        raise BadMessage(f"{what}: {key}={v!r} must be a number in {lo:g}..{hi:g}", f"field:{key}")
    return float(v)


def _time_s(doc: dict[str, Any], what: str) -> float:
    raw = doc.get("time")
    try:
        if not isinstance(raw, str):
            raise ValueError
        t = dt.datetime.fromisoformat(raw.replace("Z", "+00:00"))
        if t.tzinfo is None:
            raise ValueError
    except ValueError:
        raise BadMessage(
            f"{what}: time={raw!r} must be an RFC 3339 time with its offset, e.g. "
            "2026-12-23T23:10:00Z",
            "time",
        ) from None
    return t.timestamp()


def parse_reading(topic: str, payload: bytes, farm: str, ponds: Container[str]) -> PondReading:
    """A pond reading published on `topic`; `BadMessage` naming the pond, the field and the
    value for anything else (an unknown pond, a malformed or out-of-range payload)."""
    parts = topic.split("/")
    if len(parts) != 5 or parts[:3] != ["haucs", farm, "pond"] or parts[4] != "reading":
        raise BadMessage(f"topic {topic!r} is not haucs/{farm}/pond/<pond>/reading", "topic")
    pond = parts[3]
    if pond not in ponds:
        raise BadMessage(
            f"unknown pond {pond!r} (topic {topic}); the farm file names its ponds", "unknown-pond"
        )
    what = f"pond {pond!r} reading"
    doc = _object(payload, what)
    do = _number(doc, "do_mg_l", what, 0.0, 30.0)
    temp = None if doc.get("temp_c") is None else _number(doc, "temp_c", what, -5.0, 50.0)
    return PondReading(pond, do, temp, _time_s(doc, what))


def parse_weather(payload: bytes) -> WeatherReading:
    """A weather station's reading; `BadMessage` for anything else."""
    what = "weather reading"
    doc = _object(payload, what)
    n = _number(doc, "wind_n_m_s", what, -60.0, 60.0)
    e = _number(doc, "wind_e_m_s", what, -60.0, 60.0)
    gust = None if doc.get("gust_m_s") is None else _number(doc, "gust_m_s", what, 0.0, 80.0)
    if math.hypot(n, e) > 60.0:
        raise BadMessage(
            f"{what}: wind of {math.hypot(n, e):.1f} m/s is beyond 60 m/s", "field:wind"
        )
    return WeatherReading(n, e, gust, _time_s(doc, what))


@dataclass(frozen=True, slots=True)
class BusCommand:
    """An operator's command relayed by the central server: its id (for the reply), what, to
    which AUP (None: every AUP) and who sent it."""

    id: str
    command: Command
    sysid: int | None
    by: str


def parse_command(payload: bytes) -> BusCommand:
    """A command on ``haucs/<farm>/command``: ``{"id": "...", "command": "hold" | "resume" |
    "return" | "land", "sysid": N or null, "by": "..."}``; `BadMessage` for anything else."""
    what = "command"
    doc = _object(payload, what)
    unknown = sorted(set(doc) - {"id", "command", "sysid", "by"})
    if unknown:
        raise BadMessage(f"{what}: unknown field(s) {', '.join(unknown)}", "field:unknown")
    cid, by = doc.get("id"), doc.get("by", "")
    if not isinstance(cid, str) or not 0 < len(cid) <= 64:
        raise BadMessage(f"{what}: id={cid!r} must be a string of 1-64 characters", "field:id")
    if not isinstance(by, str) or len(by) > 200:
        raise BadMessage(f"{what}: by={by!r} must be a string of at most 200", "field:by")
    try:
        command = Command(doc.get("command"))
    except ValueError:
        names = ", ".join(c.value for c in Command)
        raise BadMessage(
            f"{what}: command={doc.get('command')!r} is not one of {names}", "field:command"
        ) from None
    sysid = doc.get("sysid")
    if sysid is not None and (
        isinstance(sysid, bool) or not isinstance(sysid, int) or not 1 <= sysid <= 255
    ):
        raise BadMessage(f"{what}: sysid={sysid!r} must be 1..255 or null", "field:sysid")
    return BusCommand(cid, command, sysid, by)


def parse_station_topic(topic: str) -> tuple[str, str]:
    """(farm, kind) of a topic a station publishes on (kind one of `STATION_KINDS`);
    `BadMessage` for any other topic."""
    parts = topic.split("/")
    kind = "/".join(parts[2:])
    if len(parts) < 3 or parts[0] != "haucs" or not parts[1] or kind not in STATION_KINDS:
        raise BadMessage(f"topic {topic!r} is not one a station publishes on", "topic")
    return parts[1], kind


def parse_document(payload: bytes, what: str) -> dict[str, Any]:
    """A station's JSON object (status, event, plan, command reply); `BadMessage` otherwise."""
    return _object(payload, what, MAX_DOCUMENT_BYTES)


def encode(doc: dict[str, Any]) -> bytes:
    """A document as the bus carries it: compact, strict JSON (UTF-8)."""
    return json.dumps(doc, allow_nan=False, separators=(",", ":")).encode("utf-8")
