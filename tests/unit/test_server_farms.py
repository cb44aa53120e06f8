"""The central server's book of farms and its separation rule, sans I/O; its configuration."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import pytest

from gcs.cli.main import main
from gcs.server.config import load_server_config
from gcs.server.farms import AupFix, FarmBook, SeparationWatch, conflicts

LAT, LON = 37.70, -89.47
M_LON = 1 / (111_320.0 * math.cos(math.radians(LAT)))


def aup(sysid: int, east_m: float, **kw: Any) -> dict[str, Any]:
    doc = {
        "sysid": sysid,
        "name": f"aup-{sysid}",
        "state": "flying",
        "link": "up",
        "lat_deg": LAT,
        "lon_deg": LON + east_m * M_LON,
        "alt_m": 7.0,
    }
    return doc | kw


def test_only_aups_of_different_farms_in_the_air_closer_than_the_distance_conflict() -> None:
    book = FarmBook()
    book.status("a", {"aups": [aup(1, 0.0), aup(2, 5.0)]}, 100.0)  # 5 m apart, same farm
    book.status(
        "b",
        {
            "aups": [
                aup(1, 20.0),  # 20 m from a/1, 15 m from a/2
                aup(2, 8.0, state="home", alt_m=0.0),  # on the ground: no conflict
                aup(3, 6.0, link="lost"),  # its position is old
                aup(4, 6.0, state="home", alt_m=3.0),  # above AIRBORNE_M whatever its state
                aup(5, 0.0, lat_deg=None),  # no position yet
            ]
        },
        100.0,
    )
    found = conflicts(book.fixes(), 25.0)
    assert [(c.key, round(c.distance_m, 1)) for c in found] == [
        (("a", 2, "b", 4), 1.0),
        (("a", 1, "b", 4), 6.0),
        (("a", 2, "b", 1), 15.0),
        (("a", 1, "b", 1), 20.0),
    ]
    assert conflicts(book.fixes(), 0.5) == []


def test_each_conflict_starts_and_ends_once() -> None:
    w = SeparationWatch()
    a = AupFix("a", 1, "aup-1", LAT, LON, 7.0)
    b = AupFix("b", 1, "aup-1", LAT, LON + 10 * M_LON, 7.0)
    (c,) = conflicts([a, b], 30.0)
    assert w.step([c]) == ([c], [])
    assert w.step([c]) == ([], [])  # still: nothing new to say
    assert w.step([]) == ([], [c])
    assert w.active == {}


def test_events_are_kept_once_in_order_and_repeats_after_a_reconnection_dropped() -> None:
    book = FarmBook(("lh",))
    assert book.accepts("lh") and not book.accepts("other")
    assert book.event("lh", {"id": 1, "event": "start"}, 1.0)
    assert book.event("lh", {"id": 2, "event": "round"}, 2.0)
    assert not book.event("lh", {"id": 2, "event": "round"}, 3.0)  # QoS 1: again
    assert not book.event("lh", {"event": "no id"}, 3.0)
    assert [e["id"] for e in book.farms["lh"].events_since(0, 10)] == [1, 2]
    assert book.farms["lh"].events_since(1, 10) == [{"id": 2, "event": "round"}]


def test_the_summary_says_progress_calls_and_a_silent_station() -> None:
    book = FarmBook()
    st = {
        "round": 2,
        "resolved": 10,
        "total": 60,
        "aups": [aup(1, 0.0), aup(2, 0.0, state="home", link="lost")],
        "ponds": [{"call": {"state": "sent"}}, {"call": None}, {"call": {"state": "answered"}}],
    }
    book.status("lh", st, 100.0)
    (line,) = book.summary(120.0, 30.0)
    assert line == {
        "farm": "lh",
        "round": 2,
        "resolved": 10,
        "total": 60,
        "aups": 2,
        "flying": 1,
        "lost": 1,
        "calls": 1,
        "protect": False,
        "status_age_s": 20.0,
        "silent": False,
    }
    assert book.summary(131.0, 30.0)[0]["silent"] is True


CONFIG = 'listen = "127.0.0.1:8091"\n[mqtt]\nurl = "mqtt://127.0.0.1:1883"\nusername = "server"\n'


def test_the_server_configuration_is_read_with_its_defaults(tmp_path: Path) -> None:
    (tmp_path / "server.pw").write_text("pw-123\n")
    (tmp_path / "token.txt").write_text("tok-0123456789abcdef\n")
    cfg = tmp_path / "server.toml"
    cfg.write_text(
        'token_file = "token.txt"\n'
        + CONFIG
        + 'password_file = "server.pw"\nfarms = ["lh", "fp"]\n'
    )
    c = load_server_config(cfg)
    assert c.listen == ("127.0.0.1", 8091) and c.farms == ("lh", "fp")
    assert (c.broker.host, c.broker.port, c.broker.username, c.broker.password) == (
        "127.0.0.1",
        1883,
        "server",
        "pw-123",
    )
    assert c.token == "tok-0123456789abcdef"
    assert (c.separation_m, c.silent_after_s, c.command_timeout_s) == (30.0, 30.0, 10.0)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (CONFIG.replace("127.0.0.1:8091", "nowhere"), "listen='nowhere' is not an address"),
        (CONFIG.replace("mqtt://", "http://"), "mqtt.url='http://127.0.0.1:1883' must be"),
        (CONFIG + 'farms = ["a/b"]\n', "mqtt.farms=['a/b'] must be a list of farm ids"),
        (CONFIG + "qos = 1\n", "mqtt.qos=1 is not a known key"),
        ("separation_m = -3\n" + CONFIG, "separation_m=-3 must be a number > 0"),
        ('token_file = "none.txt"\n' + CONFIG, "token_file="),
        ('listen = "127.0.0.1:8091"\n', "mqtt=None must be a table"),
    ],
)
def test_a_bad_server_configuration_is_one_line_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], text: str, message: str
) -> None:
    cfg = tmp_path / "server.toml"
    cfg.write_text(text)
    assert main(["server", str(cfg)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and message in err, err
