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
from gcs.station.windguard import WeatherReading

__all__ = [
    "MAX_PAYLOAD_BYTES",
    "BadMessage",
    "encode",
    "parse_reading",
    "parse_weather",
    "topics",
]

MAX_PAYLOAD_BYTES = 4096  # a reading is a few dozen bytes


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


def topics(farm: str) -> Topics:
    """The topics of farm `farm`; `InputError` for an id MQTT cannot carry in a topic level."""
    if not farm or any(c in farm for c in "/+#\0") or farm != farm.strip():
        raise InputError(
            f"mqtt.farm_id={farm!r} cannot be a topic level; use letters, digits, '-' or '_'"
        )
    return Topics(farm)


def _object(payload: bytes, what: str) -> dict[str, Any]:
    if len(payload) > MAX_PAYLOAD_BYTES:
        raise BadMessage(f"{what}: {len(payload)} bytes, over {MAX_PAYLOAD_BYTES}", "size")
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


def encode(doc: dict[str, Any]) -> bytes:
    """A document as the bus carries it: compact, strict JSON (UTF-8)."""
    return json.dumps(doc, allow_nan=False, separators=(",", ":")).encode("utf-8")
