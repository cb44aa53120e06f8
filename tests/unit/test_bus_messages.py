"""gcs.bus.messages: the farm bus's topics, and the payloads others publish parsed or refused
with one line naming the pond, the field and the value."""

from __future__ import annotations

import json

import pytest

from gcs.bus.messages import (
    MAX_PAYLOAD_BYTES,
    BadMessage,
    encode,
    parse_reading,
    parse_weather,
    topics,
)
from gcs.core.errors import InputError

PONDS = {"P1", "North 7"}
TOPIC = "haucs/farm-1/pond/P1/reading"


def payload(**doc: object) -> bytes:
    return json.dumps(
        {"do_mg_l": 2.1, "temp_c": 29.5, "time": "2026-12-23T23:10:00Z", **doc}
    ).encode()


def test_topics_of_a_farm() -> None:
    t = topics("farm-1")
    assert t.readings == "haucs/farm-1/pond/+/reading"
    assert t.reading("North 7") == "haucs/farm-1/pond/North 7/reading"
    assert (t.weather, t.events, t.status) == (
        "haucs/farm-1/weather",
        "haucs/farm-1/events",
        "haucs/farm-1/status",
    )
    assert t.aup_state(3) == "haucs/farm-1/aup/3/state"
    for bad in ("", "a/b", "a+", "#", " x"):
        with pytest.raises(InputError, match="cannot be a topic level"):
            topics(bad)


def test_a_reading_is_parsed_with_its_time() -> None:
    r = parse_reading(TOPIC, payload(), "farm-1", PONDS)
    assert (r.pond, r.do_mg_l, r.temp_c) == ("P1", 2.1, 29.5)
    assert r.time_s == 1_798_067_400.0
    r = parse_reading(
        "haucs/farm-1/pond/North 7/reading",
        payload(temp_c=None, time="2026-12-23T18:10:00-05:00"),
        "farm-1",
        PONDS,
    )
    assert r.pond == "North 7" and r.temp_c is None and r.time_s == 1_798_067_400.0


@pytest.mark.parametrize(
    ("topic", "data", "fragment"),
    [
        ("haucs/farm-1/pond/P9/reading", payload(), "unknown pond 'P9'"),
        ("haucs/other/pond/P1/reading", payload(), "is not haucs/farm-1/pond/<pond>/reading"),
        (TOPIC, b"{not json", "not JSON"),
        (TOPIC, b"[1]", "not a JSON object"),
        (TOPIC, b"\xff\xfe", "not JSON"),
        (TOPIC, b'{"do_mg_l": NaN, "time": "2026-12-23T23:10:00Z"}', "not JSON"),
        (TOPIC, payload(do_mg_l=-1), "do_mg_l=-1 must be a number in 0..30"),
        (TOPIC, payload(do_mg_l="2.1"), "do_mg_l='2.1'"),
        (TOPIC, payload(do_mg_l=True), "do_mg_l=True"),
        (TOPIC, payload(temp_c=90), "temp_c=90"),
        (TOPIC, payload(time="yesterday"), "time='yesterday' must be an RFC 3339 time"),
        (TOPIC, payload(time="2026-12-23T23:10:00"), "with its offset"),
        (TOPIC, b" " * (MAX_PAYLOAD_BYTES + 1), f"over {MAX_PAYLOAD_BYTES}"),
    ],
)
def test_bad_readings_are_refused_with_one_line(topic: str, data: bytes, fragment: str) -> None:
    with pytest.raises(BadMessage) as exc:
        parse_reading(topic, data, "farm-1", PONDS)
    assert fragment in str(exc.value) and "\n" not in str(exc.value)


def test_weather_readings() -> None:
    w = parse_weather(
        b'{"wind_n_m_s": 1.5, "wind_e_m_s": -7, "gust_m_s": 11, "time": "2026-12-23T23:10:00Z"}'
    )
    assert (w.wind_n_m_s, w.wind_e_m_s, w.gust_m_s) == (1.5, -7.0, 11.0)
    with pytest.raises(BadMessage, match=r"wind of 70\.7 m/s is beyond 60 m/s"):
        parse_weather(b'{"wind_n_m_s": 50, "wind_e_m_s": 50, "time": "2026-12-23T23:10:00Z"}')
    with pytest.raises(BadMessage, match="wind_e_m_s=None"):
        parse_weather(b'{"wind_n_m_s": 5, "time": "2026-12-23T23:10:00Z"}')


def test_what_the_station_publishes_is_strict_json() -> None:
    assert encode({"event": "distress", "pond": "P1", "do_mg_l": 2.1}) == (
        b'{"event":"distress","pond":"P1","do_mg_l":2.1}'
    )
    with pytest.raises(ValueError):
        encode({"x": float("nan")})
