"""`haucs plan` from the outside: files, --json, and one clear line for every bad input."""

from __future__ import annotations

import itertools
import json
import re
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from gcs.cli.main import main
from tests.conftest import BAD, MISSIONS, ROOT, feature


def run(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "gcs.cli", *args],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=cwd or ROOT,
    )


def test_plan_writes_every_file_and_json_prints_only_the_document(tmp_path: Path) -> None:
    out = tmp_path / "out"
    proc = run("plan", str(MISSIONS / "paper_wind_case_farm.geojson"), "--out", str(out), "--json")
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout)  # stdout is exactly one JSON document
    assert doc["format"] == "haucs-plan/1"
    # One AUP takes hours over the paper's farm: the one line of stderr says so.
    assert proc.stderr.startswith("haucs: warning: aup-1: ~342.7 min estimated flight; more than")
    assert proc.stderr.count("\n") == 1
    names = sorted(p.name for p in out.iterdir())
    assert names == ["aup-1.plan", "aup-1.waypoints", "plan.geojson", "plan.json", "plan.png"]
    assert (out / "plan.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert json.loads((out / "plan.json").read_text()) == doc


def test_default_output_folder_and_summary(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    assert main(["plan", str(MISSIONS / "id_hagerman_raceway_37deg.geojson")]) == 0
    out = capsys.readouterr().out
    assert "aup-1: 1 area(s), 2 lines" in out
    assert (tmp_path / "id_hagerman_raceway_37deg-plan" / "plan.json").exists()


def test_sampling_summary_says_the_rounds_the_verdict_and_the_fleet_needed(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    farm = str(MISSIONS / "lh_farm_60_ponds.geojson")
    battery = ["--endurance-min", "40", "--reserve-pct", "25", "--swap-min", "5"]
    assert main(["plan", farm, "--mode", "sampling", *battery, "--out", str(tmp_path),
                 "--json"]) == 0  # fmt: skip
    doc = json.loads(capsys.readouterr().out)
    s = doc["sampling"]
    assert s["aups_needed"] == 3 and s["met"] is False and len(doc["aups"]) == 1
    assert [w["kind"] for a in doc["areas"] for w in a["waypoints"]] == ["sample"] * 60
    assert doc["aups"][0]["areas"] == [a["id"] for a in doc["areas"]]
    argv = ["plan", farm, "--mode", "sampling", "--aups", "3", "--dwell-s", "60", *battery]
    assert main([*argv, "--revisit-s", "3600", "--out", str(tmp_path)]) == 0
    lines = capsys.readouterr().out.splitlines()
    doc = json.loads((tmp_path / "plan.json").read_text())
    assert (
        doc["params"] | {"endurance_s": 2400.0, "reserve_pct": 25.0, "swap_s": 300.0}
        == (doc["params"])
    )
    for line, aup, timing in zip(lines, doc["aups"], doc["sampling"]["aups"], strict=False):
        assert line.startswith(f"{aup['name']}: {timing['ponds']} pond(s), ")
        sorties = aup["sorties"]
        assert f"round ~{timing['round_s'] / 60:.1f} min in {len(sorties)} sortie" in line
        # The sorties fly the AUP's ponds in order, each landing with the reserve left, a 5 min
        # swap between two; the last landing ends the round.
        assert [p for so in sorties for p in so["ponds"]] == aup["areas"]
        assert all(so["energy_pct"] <= 75.0 for so in sorties)
        gaps = [b["start_s"] - a["end_s"] for a, b in itertools.pairwise(sorties)]
        assert gaps == pytest.approx([300.0] * (len(sorties) - 1), abs=0.11)
        assert sorties[-1]["end_s"] == timing["round_s"]
    total = sum(len(a["sorties"]) for a in doc["aups"])
    assert total > 3 and doc["sampling"]["sorties"] == total
    assert doc["sampling"]["swaps"] == total - 3
    round_min = doc["sampling"]["round_s"] / 60
    assert lines[3] == (
        f"round of all 60 pond(s) with 3 AUP(s): ~{round_min:.1f} min in {total} sorties and "
        f"{total - 3} battery swaps (40 min battery, 25 % reserve, 5 min swaps); revisit every "
        f"60 min: met; 3 AUP(s) needed (round ~{round_min:.1f} min)"
    )
    # Not met with as many AUPs as ponds (the 50-AUP limit: tests/unit/test_sampling.py).
    one_pond = str(MISSIONS / "fl_fort_pierce_single_pond.geojson")
    assert main(["plan", one_pond, "--mode", "sampling", "--revisit-s", "30", "--out",
                 str(tmp_path)]) == 0  # fmt: skip
    assert re.search(r"NOT met; not met even with 1 AUPs \(round ~[\d.]+ min, one AUP per pond\)$",
                     capsys.readouterr().out.splitlines()[-2])  # fmt: skip


@pytest.mark.parametrize(
    ("option", "value", "words"),
    [
        ("--endurance-min", "-3", "argument --endurance-min: '-3' must be a number of minutes > 0"),
        ("--reserve-pct", "100", "argument --reserve-pct: '100' must be below 100"),
        ("--swap-min", "-1", "argument --swap-min: '-1' must be a number >= 0"),
    ],
)
def test_bad_battery_options_are_one_line_naming_the_option_and_the_value(
    capsys: pytest.CaptureFixture[str], option: str, value: str, words: str
) -> None:
    farm = str(MISSIONS / "fl_fort_pierce_single_pond.geojson")
    with pytest.raises(SystemExit) as stop:
        main(["plan", farm, "--mode", "sampling", option, value])
    assert stop.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith(f"haucs: error: {words}") and err.count("\n") == 1


def test_a_pond_beyond_a_full_battery_is_refused_naming_it_and_the_fix(
    capsys: pytest.CaptureFixture[str],
) -> None:
    farm = str(MISSIONS / "lh_farm_60_ponds.geojson")
    assert main(["plan", farm, "--mode", "sampling", "--endurance-min", "10", "--json"]) == 2
    err = capsys.readouterr().err
    assert re.fullmatch(
        r"haucs: error: pond '[^']+': a sortie to it takes ~[\d.]+ min, more than the 7.5 min a "
        r"full battery allows with the reserve left; fix: give a longer --endurance-min or a "
        r"smaller --reserve-pct, or a home nearer to it\n",
        err,
    ), err


def test_southern_and_western_coordinates_are_values(tmp_path: Path) -> None:
    farm = MISSIONS / "fl_fort_pierce_single_pond.geojson"
    assert (
        main(
            [
                "plan",
                str(farm),
                "--home",
                "27.5253,-80.3588",
                "--land",
                "27.527,-80.3562",
                "--out",
                str(tmp_path),
                "--json",
            ]
        )
        == 0
    )


def test_plan_document_says_which_method_and_why(tmp_path: Path) -> None:
    proc = run(
        "plan", str(MISSIONS / "al_auburn_l_shaped_pond.geojson"), "--out", str(tmp_path), "--json"
    )
    assert proc.returncode == 0 and proc.stderr == ""
    area = json.loads(proc.stdout)["areas"][0]
    assert area["method"] == "cells" and "sweeping the hull would take" in area["method_reason"]
    assert area["outside_length_m"] == 0.0 and area["coverage_ratio"] >= 0.995


BAD_ARGS = [
    (["plan", "MISSING.geojson"], "no such file"),
    (["plan", "{farm}", "--swath-m", "0"], "argument --swath-m: '0' must be a number > 0"),
    (["plan", "{farm}", "--swath-m", "ten"], "'ten' is not a number"),
    (["plan", "{farm}", "--margin-m", "-1"], "must be a number >= 0"),
    (["plan", "{farm}", "--home", "27.5"], "'27.5' is not LAT,LON"),
    (["plan", "{farm}", "--home", "-80.3,27.5,9"], "is not LAT,LON"),
    (["plan", "{farm}", "--land", "127.5,-80.3"], "out of range"),
    (["plan", "{farm}", "--aups", "60"], "--aups: 60; must be within 1..50 AUPs; fix: give --aups"),
    (
        ["plan", "{farm}", "--alt-m", "500"],
        "--alt-m: 500; must be in (0, 120] m: 120 m above ground is the ceiling for small drones "
        "(EU open category; FAA Part 107: 400 ft); fix: give --alt-m at most 120",
    ),
    (
        ["plan", "{farm}", "--aups", "1", "--home", "27.5253,-80.3588", "--home", "27.5253,-80.3"],
        "--home is given 2 times for aups=1; fix: give --home once (every AUP's) or 1 time (one",
    ),
    (["plan", "{farm}", "--flavour", "inav"], "invalid choice: 'inav'"),
    (
        ["plan", "{farm}", "--margin-m", "150"],
        "--margin-m: 150; pond 'Fort Pierce catfish pond 1': leaves nothing to cover (the pond is "
        "198.0 m wide); fix: give --margin-m below half the pond's width (99.0 m)",
    ),
    (
        ["plan", "{farm}", "--home", "28.5,-80.3"],
        "home: 28.5,-80.3; 108.0 km from the farm, more than 5 km; fix: give --home LAT,LON",
    ),
    (
        ["plan", "{farm}", "--home", "-80.3588,27.5253"],
        "but 27.5253,-80.3588 is at the farm: LON,LAT was given; fix: give --home 27.5253,-80.3588",
    ),
    (["plan", "{farm}", "--observation-points", "-2"], "'-2' must be >= 0"),
    (
        ["plan", "{farm}", "--aups", "3", "--home", "27.5253,-80.3588", "--home", "27.5253,-80.3"],
        "--home is given 2 times for aups=3; fix: give --home once",
    ),
    (
        ["plan", "{farm}", "--aups", "2"] + ["--land", "27.5253,-80.3588"] * 3,
        "--land is given 3 times for aups=2",
    ),
    (["plan", "{farm}", "--mode", "survey"], "argument --mode: invalid choice: 'survey'"),
    (
        ["plan", "{farm}", "--mode", "sampling", "--dwell-s", "-5"],
        "argument --dwell-s: '-5' must be a number >= 0",
    ),
    (
        ["plan", "{farm}", "--mode", "sampling", "--sample", "boat"],
        "argument --sample: invalid choice: 'boat'",
    ),
    (["plan", "{farm}", "--mode", "sampling", "--revisit-s", "0"], "'0' must be a number > 0"),
    (["plan", "{farm}", "--dwell-s", "60"], "--dwell-s 60 applies to --mode sampling only; fix:"),
    (
        ["plan", "{farm}", "--mode", "sampling", "--sample", "land"],
        "sample='land' with flavour='px4': PX4 disarms after a mission landing",
    ),
    (
        ["plan", "{farm}", "--mode", "sampling", "--sample-alt-m", "9"],
        "sample_alt_m=9 must be below alt_m=7",
    ),
    (["plan", "{farm}", "--mode", "sampling", "--aups", "2"], "aups=2 is more than the 1 pond"),
    (["frobnicate"], "invalid choice: 'frobnicate'"),
    ([], "the following arguments are required: COMMAND"),
]


@pytest.mark.parametrize(
    ("argv", "words"), BAD_ARGS, ids=[" ".join(a[0]) or "none" for a in BAD_ARGS]
)
def test_bad_arguments_exit_2_with_one_line_and_write_nothing(
    argv: list[str], words: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    farm = str(MISSIONS / "fl_fort_pierce_single_pond.geojson")
    out = tmp_path / "out"
    args = [a.replace("{farm}", farm) for a in argv]
    if args and args[0] == "plan":
        args += ["--out", str(out)]
    with pytest.raises(SystemExit) as info:
        raise SystemExit(main(args))
    assert info.value.code == 2
    captured = capsys.readouterr()
    lines = captured.err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("haucs: error: "), captured.err
    assert words in lines[0]
    assert captured.out == ""
    assert not out.exists()


@pytest.mark.parametrize("name", sorted(p.name for p in BAD.glob("*.geojson")))
def test_every_bad_farm_file_exits_2_with_one_line(
    name: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "out"
    assert main(["plan", str(BAD / name), "--out", str(out)]) == 2
    captured = capsys.readouterr()
    lines = captured.err.splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"haucs: error: {BAD / name}: ")
    assert "fix:" in lines[0] or "--max-extent-km" in lines[0]
    assert captured.out == "" and not out.exists()


def test_a_real_process_prints_no_traceback(tmp_path: Path) -> None:
    proc = run("plan", str(BAD / "bowtie_self_intersecting.geojson"), "--out", str(tmp_path / "o"))
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and "Traceback" not in proc.stderr
    assert proc.stdout == "" and not (tmp_path / "o").exists()


def test_the_shipped_example_plan_is_what_haucs_plan_makes_today(tmp_path: Path) -> None:
    shipped = MISSIONS / "plans" / "fl_fort_pierce_single_pond"
    proc = run("plan", "missions/fl_fort_pierce_single_pond.geojson", "--out", str(tmp_path))
    assert proc.returncode == 0, proc.stderr
    for name in ("plan.json", "aup-1.plan", "aup-1.waypoints", "plan.geojson"):
        assert (tmp_path / name).read_text() == (shipped / name).read_text(), (
            f"{name} is stale: regenerate with `haucs plan "
            "missions/fl_fort_pierce_single_pond.geojson --out missions/plans/"
            "fl_fort_pierce_single_pond`"
        )


@pytest.mark.parametrize("command", ["plan", "upload", "download", "fly", "demo"])
def test_help_states_real_defaults_only(command: str, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main([command, "--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    assert "(default: None)" not in out
    assert "(default:" in out


def test_json_alone_prints_the_document_and_writes_nothing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    assert main(["plan", str(MISSIONS / "id_hagerman_raceway_37deg.geojson"), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["format"] == "haucs-plan/1"
    assert list(tmp_path.iterdir()) == []


def test_version_comes_from_the_package_metadata(capsys: pytest.CaptureFixture[str]) -> None:
    from importlib import metadata

    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0
    assert capsys.readouterr().out == f"haucs {metadata.version('haucs-gcs')}\n"


def test_sim_help_names_haucs_sim_and_shows_real_defaults(
    capsys: pytest.CaptureFixture[str],
) -> None:
    assert main(["sim", "--help"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("usage: haucs sim ")
    assert "(default: udpout:127.0.0.1:14550)" in out and "(default: 3600)" in out
    assert "(default: None)" not in out and "(default: [])" not in out
    assert main(["sim", "--vehicles", "0", "--home", "27,-80"]) == 2
    assert capsys.readouterr().err.startswith("haucs sim: error: --vehicles=0")


def test_download_has_a_description_and_fly_a_true_timeout(
    capsys: pytest.CaptureFixture[str],
) -> None:
    with pytest.raises(SystemExit):
        main(["download", "--help"])
    assert "Read the mission the vehicle with --sysid holds" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        main(["fly", "--help"])
    out = " ".join(capsys.readouterr().out.split())
    assert "first HEARTBEAT has not come within this long, s" in out
    assert "(default: 10.0)" in out.split("--timeout-s TIMEOUT_S")[-1].split("--")[0]
    assert "transfer + read-back" not in out


def test_a_one_line_pond_says_1_line_and_a_margin_warning_names_its_method_once(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    farm = str(MISSIONS / "id_hagerman_raceway_37deg.geojson")
    assert main(["plan", farm, "--swath-m", "40", "--alt-m", "12", "--out", str(tmp_path)]) == 0
    assert ", 1 line, " in capsys.readouterr().out
    pond = str(MISSIONS / "fl_fort_pierce_single_pond.geojson")
    assert main(["plan", pond, "--margin-m", "20", "--out", str(tmp_path)]) == 0
    err = capsys.readouterr().err
    assert "(convex: one sweep at its minimum width)" in err and "convex: convex" not in err


def test_a_swapped_farm_is_refused_unless_allow_polar(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], write_geojson: Any
) -> None:
    lat, lon = 27.5253, -80.3588
    ring = [[lat, lon], [lat, lon + 0.002], [lat + 0.0018, lon + 0.002], [lat, lon]]
    farm = str(write_geojson(feature([ring], name="P1")))
    out = tmp_path / "out"
    assert main(["plan", farm, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "looks like [lat, lon] swapped" in err and not out.exists()
    assert main(["plan", farm, "--allow-polar", "--out", str(out)]) == 0
    assert (out / "plan.json").exists()


@pytest.mark.parametrize(
    ("argv", "words"),
    [
        (
            ["--swath-m", "0.01"],
            "--swath-m: 0.01; outside 0.5..28 m, what a downward sensor at 7 m can cover",
        ),
        (["--swath-m", "5000"], "fix: give --swath-m within 0.5..28, or raise --alt-m"),
        (["--swath-m", "30", "--alt-m", "5"], "--swath-m: 30; outside 0.5..20 m"),
        (
            ["--observation-points", "100000"],
            "--observation-points: 100000; the plan would hold about 4,000,040 mission items "
            "(20 lines), more than 100,000; fix: give --observation-points of at most 2499",
        ),
    ],
)
def test_implausible_swaths_and_unbounded_work_are_refused_before_planning(
    argv: list[str], words: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    farm = str(MISSIONS / "fl_fort_pierce_single_pond.geojson")
    out = tmp_path / "out"
    assert main(["plan", farm, *argv, "--out", str(out)]) == 2
    captured = capsys.readouterr()
    assert captured.err.count("\n") == 1 and words in captured.err, captured.err
    assert not out.exists()


def test_the_line_guard_refuses_before_the_heavy_work_with_the_swath_that_fits(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    import time

    farm = str(MISSIONS / "lh_farm_60_ponds.geojson")
    t0 = time.monotonic()
    assert main(["plan", farm, "--swath-m", "0.5", "--out", str(tmp_path / "o")]) == 2
    assert time.monotonic() - t0 < 2.0  # planning it would take seconds
    err = capsys.readouterr().err
    assert "the farm would need about 10,268 lines (11,285 line-equivalents" in err
    assert err.endswith(
        "fix: give --swath-m of at least 0.57, or plan the ponds in several files\n"
    )


def test_mission_limits_warn_and_strict_refuses_writing_nothing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    farm = str(MISSIONS / "fl_fort_pierce_single_pond.geojson")
    argv = ["plan", farm, "--flavour", "ardupilot", "--swath-m", "2"]
    assert main([*argv, "--out", str(tmp_path / "warned")]) == 0
    warnings = capsys.readouterr().err.splitlines()
    assert warnings == [
        "haucs: warning: aup-1: 990 mission items; more than --max-items 650 (the ardupilot "
        "default), the vehicle would refuse the upload; fix: share the farm among more AUPs "
        "(--aups), widen --swath-m or lower --observation-points",
        "haucs: warning: aup-1: ~91.7 min estimated flight; more than one battery "
        "(--endurance-min 25 with a 25 % reserve): 6 sorties, ~122.2 min with the ways home and "
        "out again and a battery swap between each two (haucs station flies them; haucs fly or "
        "an AUTO mission flies it at once and would run the battery out); fix: share the farm "
        "among more AUPs (--aups), or give --endurance-min for a bigger battery",
    ]
    assert (tmp_path / "warned" / "plan.json").exists()
    out = tmp_path / "strict"
    assert main([*argv, "--strict", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("haucs: error: aup-1: 990 mission items; more than --max-items 650")
    assert err.endswith(" (and 1 more problem)\n") and not out.exists()
    # px4 holds 2,000; a limit given is the limit; a battery for it all (with the reserve: 130
    # min x 0.75 > 91.7 min) silences the other
    assert (
        main(
            [
                "plan",
                farm,
                "--swath-m",
                "2",
                "--endurance-min",
                "130",
                "--strict",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    assert capsys.readouterr().err == ""
    assert (
        main(
            [
                "plan",
                farm,
                "--swath-m",
                "2",
                "--endurance-min",
                "130",
                "--max-items",
                "900",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    assert "more than --max-items 900 (given)" in capsys.readouterr().err


def test_a_kml_farm_plans_and_a_shapefile_says_how_to_convert(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["plan", str(MISSIONS / "fl_fort_pierce_ponds.kml"), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert sorted(a["pond"] for a in doc["areas"]) == [
        "North pond",
        "South pond",
        "Twin ponds part 0",
        "Twin ponds part 1",
    ]
    shp = tmp_path / "farm.shp"
    shp.write_bytes(b"\x00\x00\x27\x0a" + bytes(96))
    assert main(["plan", str(shp), "--out", str(tmp_path / "out")]) == 2
    assert capsys.readouterr().err == (
        f"haucs: error: {shp}: an ESRI shapefile, not GeoJSON or KML; fix: convert it: "
        f"ogr2ogr -f GeoJSON farm.geojson {shp}\n"
    )
    assert not (tmp_path / "out").exists()


class _Keyboard:
    """A terminal stdin that answers ``answer`` (or, with None, fails the test if read)."""

    def __init__(self, answer: str | None, tty: bool = True) -> None:
        self.answer, self.tty, self.asked = answer, tty, 0

    def isatty(self) -> bool:
        return self.tty

    def readline(self) -> str:
        self.asked += 1
        assert self.answer is not None, "haucs fly asked without a terminal"
        return self.answer


@pytest.mark.parametrize(
    ("answer", "tty", "extra", "asked", "flown"),
    [
        ("n\n", True, [], 1, False),
        ("", True, [], 1, False),  # end of input is no
        ("y\n", True, [], 1, True),
        (None, True, ["--yes"], 0, True),
        (None, False, [], 0, True),  # a script or a pipe: never asked
    ],
    ids=["no", "eof", "yes", "--yes", "not a terminal"],
)
def test_fly_asks_before_arming_only_at_a_terminal(
    answer: str | None,
    tty: bool,
    extra: list[str],
    asked: int,
    flown: bool,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    import socket

    farm = str(MISSIONS / "fl_fort_pierce_single_pond.geojson")
    assert main(["plan", farm, "--out", str(tmp_path)]) == 0
    capsys.readouterr()
    keyboard = _Keyboard(answer, tty)
    monkeypatch.setattr(sys, "stdin", keyboard)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    argv = [
        "fly",
        str(tmp_path / "plan.json"),
        "--connect",
        f"udpin:127.0.0.1:{port}",
        "--timeout-s",
        "0.2",
        *extra,
    ]
    assert main(argv) == 1  # no vehicle there: flying fails fast; declining is 1 too
    err = capsys.readouterr().err
    assert keyboard.asked == asked
    if asked:
        assert "each vehicle below will be ARMED, TAKE OFF, track its way-points" in err
        assert "  aup-1 (sysid 1): 196 way-points at 7 m, 5 m/s\n" in err
        assert "arm and take off 1 vehicle? [y/N] " in err
    assert ("no HEARTBEAT" in err) is flown
    assert ("haucs: not flown: nothing was armed" in err) is not flown


def test_fly_refuses_a_tilt_limit_that_cannot_be(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    farm = str(MISSIONS / "fl_fort_pierce_single_pond.geojson")
    assert main(["plan", farm, "--out", str(tmp_path)]) == 0
    capsys.readouterr()
    assert (
        main(
            [
                "fly",
                str(tmp_path / "plan.json"),
                "--connect",
                "udpin:127.0.0.1:14550",
                "--tilt-limit-deg",
                "95",
                "--yes",
            ]
        )
        == 2
    )
    err = capsys.readouterr().err
    assert "--tilt-limit-deg 95 must be within 5..90" in err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
