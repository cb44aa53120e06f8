"""`haucs demo` end to end: plan, simulate, upload, fly, report, and its own checks."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from gcs.cli.demo import bundled_farm
from gcs.cli.main import main
from tests.conftest import MISSIONS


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
