"""`haucs demo` end to end: plan, simulate, upload, fly, report, and its own checks."""

from __future__ import annotations

import io
import json
import math
import re
import threading
import time
import urllib.error
import urllib.request
from pathlib import Path
from typing import Any

import pytest

from gcs.cli.demo import DemoSettings, bundled_farm, run_demo
from gcs.cli.main import main
from tests.conftest import MISSIONS

WALL_LIMIT_S = 300.0


def test_the_bundled_farm_is_the_papers_wind_case_farm() -> None:
    assert bundled_farm().read_text() == (MISSIONS / "paper_wind_case_farm.geojson").read_text()


@pytest.mark.slow
def test_demo_flies_the_whole_job_and_its_report_passes_its_checks(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "demo"
    code = main(
        [
            "demo",
            "--farm",
            str(MISSIONS / "fl_fort_pierce_single_pond.geojson"),
            "--aups",
            "2",
            "--swath-m",
            "40",
            "--out",
            str(out),
            "--json",
        ]
    )
    captured = capsys.readouterr()
    assert code == 0, captured.err
    summary = json.loads(captured.out)
    assert summary["ok"] is True and summary["problems"] == []
    assert [u["verified"] for u in summary["uploads"]] == [True, True]
    for m in summary["flights"]:
        assert m["waypoints_reached"] == m["waypoints_total"] > 4
        assert m["rms_cross_track_m"] < 1.0
    assert json.loads((out / "summary.json").read_text()) == summary
    for name in (
        "plan/plan.json",
        "plan/aup-2.plan",
        "report/metrics.json",
        "report/fleet.png",
        "report/aup-1-path.png",
    ):
        assert (out / name).stat().st_size > 0, name
    assert len(json.loads((out / "report" / "metrics.json").read_text())["aups"]) == 2


def test_demo_bad_arguments_exit_2_with_one_line(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["demo", "--aups", "12"]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and "--aups 12 must be within 1..10" in err[0]


def test_a_demo_flight_longer_than_one_battery_is_refused_before_anything_flies(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "demo"
    assert main(["demo", "--aups", "1", "--out", str(out), "--json"]) == 2
    err = capsys.readouterr().err.splitlines()
    assert err == [
        "haucs: error: aup-1: ~36.9 min of flight takes 3 sorties of a 25 min battery with a 25 % "
        "reserve, and the demo flies each AUP once; fix: give more --aups or a wider --swath-m"
    ]
    assert not out.exists()  # no simulator started, nothing written


class _Said(io.StringIO):
    """What the demo says, with an event once it has said where its live map is."""

    def __init__(self) -> None:
        super().__init__()
        self.ready = threading.Event()

    def write(self, s: str) -> int:
        n = super().write(s)
        if "live map on" in self.getvalue():
            self.ready.set()
        return n


def _get(url: str) -> dict[str, Any]:
    with urllib.request.urlopen(url, timeout=10) as r:
        doc: dict[str, Any] = json.loads(r.read())
        return doc


@pytest.mark.slow
def test_demo_http_serves_its_fleet_live_and_commands_need_the_printed_token(
    tmp_path: Path,
) -> None:
    said = _Said()
    settings = DemoSettings(
        farm=MISSIONS / "fl_fort_pierce_single_pond.geojson",
        out=tmp_path / "demo",
        aups=2,
        swath_m=40.0,
        http=("127.0.0.1", 0),
    )
    result: list[dict[str, Any]] = []
    demo = threading.Thread(target=lambda: result.append(run_demo(settings, said=said)))
    demo.start()
    try:
        assert said.ready.wait(120), said.getvalue()
        m = re.search(
            r"live map on (http://127\.0\.0\.1:\d+)/ \(command token (\S+)\)", said.getvalue()
        )
        assert m is not None, said.getvalue()
        base, token = m.group(1), m.group(2)
        st = _get(base + "/api/status")
        while not all(a["phase"] == "track" for a in st["aups"]):
            assert demo.is_alive(), "the demo ended before both AUPs tracked"
            time.sleep(0.02)  # a poll's pace, not a wait for an event
            st = _get(base + "/api/status")
        assert [a["sysid"] for a in st["aups"]] == [1, 2]
        assert all(a["lat_deg"] is not None and a["link"] == "up" for a in st["aups"])
        geo = _get(base + "/api/plan.geojson")
        assert sum(f["properties"]["kind"] == "pond" for f in geo["features"]) == len(st["ponds"])

        def post(body: dict[str, Any], token: str | None) -> tuple[int, dict[str, Any]]:
            req = urllib.request.Request(
                base + "/api/commands",
                data=json.dumps(body).encode(),
                headers={"Content-Type": "application/json"}
                | ({"Authorization": f"Bearer {token}"} if token else {}),
            )
            try:
                with urllib.request.urlopen(req, timeout=10) as r:
                    return r.status, json.loads(r.read())
            except urllib.error.HTTPError as exc:
                return exc.code, json.loads(exc.read())

        assert post({"command": "hold", "sysid": 1}, None)[0] == 401
        assert post({"command": "hold", "sysid": 7}, token)[0] == 404
        code, doc = post({"command": "hold", "sysid": 1}, token)
        assert code == 200 and doc["result"] == {"1": "holding in the air"}
        held = _get(base + "/api/status")
        assert [a["held"] for a in held["aups"]] == [True, False]
        t0 = held["t_s"]
        while (later := _get(base + "/api/status"))["t_s"] < t0 + 6.0:
            time.sleep(0.02)
        (a1,) = [a for a in later["aups"] if a["sysid"] == 1]
        (b1,) = [a for a in held["aups"] if a["sysid"] == 1]
        moved_m = 111_320.0 * math.hypot(
            a1["lat_deg"] - b1["lat_deg"],
            (a1["lon_deg"] - b1["lon_deg"]) * math.cos(math.radians(a1["lat_deg"])),
        )
        assert moved_m < 8.0  # it was stopping from 9 m/s when held; then it stays
        assert post({"command": "resume"}, token)[0] == 200
        events = _get(base + "/api/events?after=0")["events"]
        assert [e["command"] for e in events if e["event"] == "command"] == ["hold", "resume"]
    finally:
        demo.join(WALL_LIMIT_S)
    assert not demo.is_alive()
    (summary,) = result
    assert summary["ok"] is True, summary["problems"]
