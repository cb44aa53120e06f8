"""`haucs upload` and `haucs download` from the outside: exit codes, one-line errors, --json,
and a real upload into the simulator."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from gcs.cli.main import main
from gcs.planfile.export import item_dict
from tests.conftest import ROOT
from tests.sim.test_upload_sitl import HOME, SPEEDUP, mission, start_sim
from tests.support.sim_process import free_udp_port


def plan_doc(flavour: str = "px4", sysids: tuple[int, ...] = (1,), n: int = 30) -> dict[str, Any]:
    return {
        "format": "haucs-plan/1",
        "params": {"flavour": flavour},
        "aups": [
            {
                "name": f"aup-{s}",
                "sysid": s,
                "flavour": flavour,
                "home": {"lat_deg": HOME[0], "lon_deg": HOME[1]},
                "items": [item_dict(i) for i in mission(n, flavour=flavour, east=s)],
            }
            for s in sysids
        ],
    }


def write(tmp_path: Path, doc: Any, name: str = "plan.json") -> Path:
    path = tmp_path / name
    path.write_text(doc if isinstance(doc, str) else json.dumps(doc))
    return path


def haucs(*args: str, timeout_s: float = 60) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "gcs.cli", *args],
        capture_output=True,
        text=True,
        timeout=timeout_s,
        cwd=ROOT,
    )


def one_error_line(stderr: str) -> str:
    lines = stderr.strip().splitlines()
    assert len(lines) == 1, stderr
    assert lines[0].startswith("haucs: error: "), stderr
    assert "Traceback" not in stderr
    return lines[0]


@pytest.mark.parametrize(
    ("args", "doc", "says"),
    [
        (["--connect", "bogus:1"], plan_doc(), "unknown scheme 'bogus'"),
        (["--connect", "udpin:127.0.0.1:99999"], plan_doc(), "port '99999'"),
        ([], plan_doc(), "--connect"),
        (["--connect", "udpin:127.0.0.1:1", "--sysid", "0"], plan_doc(), "sysid 0"),
        (
            ["--connect", "udpin:127.0.0.1:1", "--sysid", "9"],
            plan_doc(sysids=(1, 2)),
            "no AUP with that sysid; its AUPs have sysids 1, 2",
        ),
        (
            ["--connect", "udpin:127.0.0.1:1", "--flavour", "ardupilot"],
            plan_doc(),
            "--flavour ardupilot contradicts",
        ),
        (["--connect", "udpin:127.0.0.1:1", "--signing-key", "abc"], plan_doc(), "--signing-key"),
        (
            ["--connect", "udpin:127.0.0.1:1", "--signing-state", "s.json"],
            plan_doc(),
            "signing state s.json given without a signing key; give --signing-key",
        ),
        (["--connect", "udpin:127.0.0.1:1", "--timeout-s", "-1"], plan_doc(), "'-1'"),
        (["--connect", "udpin:127.0.0.1:1"], "{not json", "not valid JSON"),
        (["--connect", "udpin:127.0.0.1:1"], {"format": "other"}, "is not 'haucs-plan/1'"),
        (
            ["--connect", "udpin:127.0.0.1:1"],
            '{"format": "haucs-plan/1", "aups": [NaN]}',
            "NaN is not valid JSON",
        ),
        (["--connect", "udpin:127.0.0.1:1"], {**plan_doc(), "aups": []}, "non-empty list"),
        (["--connect", "udpin:127.0.0.1:1"], plan_doc(sysids=(1, 1)), "used by two AUPs"),
    ],
)
def test_bad_upload_input_exits_2_with_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], args: list[str], doc: Any, says: str
) -> None:
    path = write(tmp_path, doc)
    with pytest.raises(SystemExit) as exited:
        status = main(["upload", str(path), *args])
        raise SystemExit(status)
    assert exited.value.code == 2
    out = capsys.readouterr()
    assert out.out == ""
    assert says in one_error_line(out.err)


def test_a_bad_item_in_the_plan_names_it(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    doc = plan_doc()
    doc["aups"][0]["items"][3]["x"] = "north"
    assert main(["upload", str(write(tmp_path, doc)), "--connect", "udpin:127.0.0.1:1"]) == 2
    line = one_error_line(capsys.readouterr().err)
    assert "aup-1: item 3: x='north' must be an integer" in line


def test_missing_plan_file_exits_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["upload", str(tmp_path / "nope.json"), "--connect", "udpin:127.0.0.1:1"])
    assert code == 2
    assert "no such file" in one_error_line(capsys.readouterr().err)


def test_no_vehicle_exits_1_with_one_line_per_vehicle(tmp_path: Path) -> None:
    path = write(tmp_path, plan_doc(sysids=(1, 2)))
    proc = haucs(
        "upload",
        str(path),
        "--connect",
        f"udpin:127.0.0.1:{free_udp_port()}",
        "--timeout-s",
        "0.5",
        "--json",
    )
    assert proc.returncode == 1
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 2 and all(line.startswith("haucs: error: aup-") for line in lines)
    assert "no HEARTBEAT from vehicle 1" in lines[0]
    doc = json.loads(proc.stdout)
    assert doc["ok"] is False
    assert [(v["sysid"], v["verified"]) for v in doc["vehicles"]] == [(1, False), (2, False)]


def test_upload_json_then_download_waypoints_against_the_simulator(tmp_path: Path) -> None:
    port = free_udp_port()
    url = f"udpin:127.0.0.1:{port}"
    plan = write(tmp_path, plan_doc("px4", sysids=(1, 2), n=40))
    with start_sim(tmp_path, "--vehicles", "2", gcs_port=port):
        proc = haucs("upload", str(plan), "--connect", url, "--speedup", str(SPEEDUP), "--json")
        assert proc.returncode == 0, proc.stderr
        assert proc.stderr == ""  # not a terminal: no progress bars, no logs
        doc = json.loads(proc.stdout)
        assert doc["ok"] is True
        for vehicle, sysid in zip(doc["vehicles"], (1, 2), strict=True):
            assert vehicle["sysid"] == sysid and vehicle["items"] == 40
            assert vehicle["verified"] is True and vehicle["retries"] == 0
            assert vehicle["seconds"] > 0
        # A plan of the other flavour is refused, and nothing is sent.
        ap = write(tmp_path, plan_doc("ardupilot", sysids=(2,)), "ap.json")
        refused = haucs("upload", str(ap), "--connect", url, "--speedup", str(SPEEDUP))
        assert refused.returncode == 1
        line = one_error_line(refused.stderr)
        assert "planned for ardupilot but vehicle 2 is px4" in line
        assert "re-plan with haucs plan --flavour px4" in line
        out = tmp_path / "got.waypoints"
        got = haucs(
            "download",
            "--connect",
            url,
            "--sysid",
            "2",
            "--out",
            str(out),
            "--speedup",
            str(SPEEDUP),
        )
        assert got.returncode == 0, got.stderr
        assert "vehicle 2 (px4): 40 mission items" in got.stdout
        summary = haucs(
            "download", "--connect", url, "--sysid", "1", "--speedup", str(SPEEDUP), "--json"
        )
        assert summary.returncode == 0, summary.stderr
        assert len(json.loads(summary.stdout)["items"]) == 40
    rows = out.read_text().splitlines()
    assert rows[0] == "QGC WPL 110" and len(rows) == 1 + 1 + 40  # header, home, the mission
    home = rows[1].split("\t")
    assert home[:4] == ["0", "1", "0", "16"]  # row 0 is home (MAV_FRAME_GLOBAL)
    first = rows[2].split("\t")
    assert first[3] == "22" and first[2] == "6"  # then the take-off as uploaded


def test_download_without_a_vehicle_exits_1(tmp_path: Path) -> None:
    proc = haucs(
        "download",
        "--connect",
        f"udpin:127.0.0.1:{free_udp_port()}",
        "--sysid",
        "3",
        "--timeout-s",
        "0.5",
    )
    assert proc.returncode == 1
    assert "no HEARTBEAT from vehicle 3" in one_error_line(proc.stderr)


def test_signing_state_defaults_to_xdg_state_home_and_a_corrupt_one_exits_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("XDG_STATE_HOME", str(tmp_path))
    key = bytes(range(32))
    args = [
        "download",
        "--connect",
        f"udpin:127.0.0.1:{free_udp_port()}",
        "--sysid",
        "3",
        "--timeout-s",
        "0.2",
        "--signing-key",
        key.hex(),
    ]
    assert main(args) == 1  # nobody there, but the state was kept
    (state,) = (tmp_path / "haucs").glob("signing-*.json")
    assert json.loads(state.read_text())["last_timestamp_10us"] > 0
    capsys.readouterr()
    corrupt = write(tmp_path, "{", "corrupt.json")
    assert main([*args, "--signing-state", str(corrupt)]) == 2
    line = one_error_line(capsys.readouterr().err)
    assert f"signing state {corrupt} is not a haucs-signing-state/1 JSON document" in line
    assert "delete it" in line
