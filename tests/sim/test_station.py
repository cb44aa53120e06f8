"""The ground station (`haucs station`): its pure parts, then end to end against the simulator.

End-to-end runs: three simulated AUPs (a child process, sim time SPEEDUP x wall time) cover the
paper's wind-case farm with a 100 m swath; the simulator scripts the faults in sim time
(``--fail`` kills a vehicle, ``--wind-step`` changes the wind), so every run is the same
scenario. The restart test runs the station itself as a child process and kills it (SIGKILL).
"""

from __future__ import annotations

import asyncio
import json
import math
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
from hypothesis import given
from hypothesis import strategies as st
from shapely.geometry import Point, Polygon
from shapely.ops import unary_union

from gcs.cli.demo import bundled_farm
from gcs.cli.main import main
from gcs.core.errors import InputError
from gcs.core.frames import NorthEast
from gcs.planfile.read import load_fly_plans
from gcs.planning.farm import load_farm
from gcs.planning.planner import plan_farm
from gcs.station.config import load_config
from gcs.station.journal import Journal, replay
from gcs.station.station import Station, protective_point
from gcs.station.work import Segment, length_m, remaining, share_out, sortie_m, split
from tests.conftest import MISSIONS, read_tlog
from tests.support.sim_process import free_udp_port
from tests.support.station_fleet import (
    config_text,
    fleet_simulator,
    journal_events,
    small_farm,
)

WALL_LIMIT_S = 150.0


# ---- work: what is left and how it is shared -------------------------------------------------


@given(st.integers(2, 40), st.data())
def test_remaining_covers_every_unresolved_leg_and_no_resolved_one(n: int, data: Any) -> None:
    resolved = data.draw(st.sets(st.integers(0, n - 1)))
    segs = remaining("p", n, resolved)
    flown = {(k, k + 1) for s in segs for k in range(s.start, s.end)}
    for k in range(n - 1):
        # A leg must be flown when its end was not reached; never when both ends were.
        if k + 1 not in resolved:
            assert (k, k + 1) in flown
        if k in resolved and k + 1 in resolved:
            assert (k, k + 1) not in flown
    if 0 not in resolved:
        assert segs and segs[0].start == 0
    assert all(s.end > s.start for s in segs)


def test_split_cuts_at_main_waypoints_into_pieces_of_about_equal_length() -> None:
    pts = [(0.0, float(10 * i)) for i in range(21)]  # 200 m straight, a way-point every 10 m
    kinds = ["main" if i % 5 == 0 else "observation" for i in range(21)]
    pieces = split(Segment("p", 0, 20), 2, pts, kinds)
    assert [(p.start, p.end) for p in pieces] == [(0, 10), (10, 20)]
    assert all(kinds[p.start] == "main" for p in pieces)
    assert split(Segment("p", 0, 20), 1, pts, kinds) == [Segment("p", 0, 20)]
    lengths = [length_m(p, pts) for p in pieces]
    assert lengths == [100.0, 100.0]
    given_to = share_out(pieces, {1: 50.0, 2: 0.0}, lambda i, who: lengths[i])
    assert sorted(who for _, who in given_to) == [1, 2]
    # From homes at either end: each piece to the AUP next to it, whatever the loads' order.
    homes = {1: (0.0, 200.0), 2: (0.0, 0.0)}
    given_to = share_out(
        pieces, {1: 0.0, 2: 10.0}, lambda i, who: sortie_m(pieces[i], pts, homes[who])
    )
    assert sorted((p.start, who) for p, who in given_to) == [(0, 2), (10, 1)]
    assert sortie_m(pieces[0], pts, homes[1]) == 200.0 + 100.0 + 100.0


def test_protective_point_is_inside_the_water() -> None:
    water = Polygon([(0, 0), (100, 0), (100, 50), (0, 50)]).buffer(-3.0)
    assert protective_point(water, NorthEast(20.0, 30.0)) == (20.0, 30.0)  # over water: stay
    n, e = protective_point(water, NorthEast(80.0, 120.0))  # north-east of it, over land
    assert math.isclose(n, 47.0, abs_tol=1e-6) and math.isclose(e, 97.0, abs_tol=1e-6)


# ---- journal ----------------------------------------------------------------------------------


def test_journal_replays_progress_and_ignores_a_torn_last_line(tmp_path: Path) -> None:
    path = tmp_path / "journal.jsonl"
    j = Journal(path, lambda: 12.5)
    j.write("start", plan_sha256="abc")
    j.write("uploaded", sysid=2)
    j.write("progress", plan="aup-1", **{"from": 0, "upto": 4})
    j.write("progress", plan="aup-1", **{"from": 4, "upto": 6})
    j.write("lost", sysid=3, reason="gone")
    j.close()
    with path.open("a") as f:
        f.write('{"event": "progress", "plan": "aup-1", "fr')  # the crash hit mid-line
    r = replay(path)
    assert r.plan_sha256 == "abc" and r.uploaded == {2} and r.lost == {3}
    assert r.resolved == {"aup-1": set(range(7))}


def test_journal_numbers_its_records_on_from_the_file_and_keeps_the_latest(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = tmp_path / "journal.jsonl"
    j = Journal(path, lambda: 1.0)
    for k in range(3):
        j.write("progress", plan="p", **{"from": k, "upto": k})
    j.close()
    assert replay(path).records == 3
    monkeypatch.setattr("gcs.station.journal.RECENT", 4)
    j = Journal(path, lambda: 2.0, first_id=replay(path).records + 1)
    assert j.last_id == 0 and j.since(0) == []
    for k in range(6):
        j.write("wind", n_m_s=float(k))
    assert j.last_id == 9
    assert [r["id"] for r in j.since(0)] == [6, 7, 8, 9]  # the latest RECENT only
    assert [r["id"] for r in j.since(7)] == [8, 9] and [r["id"] for r in j.since(0, 1)] == [6]
    assert j.since(9) == []
    j.close()


def test_journal_with_a_bad_line_in_the_middle_is_an_error(tmp_path: Path) -> None:
    path = tmp_path / "journal.jsonl"
    path.write_text('{"event": "start"}\nnot json\n{"event": "finished"}\n')
    with pytest.raises(InputError, match=r"line 2 is not an event"):
        replay(path)


# ---- configuration ----------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda t: t.replace("swath_m = 100.0", "swath_m = -1.0"), "swath_m"),
        (lambda t: t.replace("swath_m = 100.0", "swath = 100.0"), "plan.swath="),
        (lambda t: t.replace("resume_m_s = 4.0", "resume_m_s = 9.0"), "wind.resume_m_s=9.0"),
        (lambda t: t.replace("sysid = 2", "sysid = 1"), "aup.sysid=1 is given twice"),
        (lambda t: t.replace("[27.", "[127."), "aup[0].home="),
        (lambda t: t.replace('connect = "', "connect = 3 #"), "connect=3"),
        (lambda t: t + "\n[plan]\n", "not valid TOML"),
        (lambda t: t.replace("position_rate_hz = 10.0", "position_rate_hz = 90.0"), "2..50"),
    ],
)
def test_bad_configuration_is_one_line_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], edit: Any, message: str
) -> None:
    homes = [(27.535, -80.352), (27.535, -80.3518)]
    cfg = tmp_path / "station.toml"
    cfg.write_text(edit(config_text(bundled_farm(), 14550, homes)))
    assert main(["station", str(cfg)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("haucs: error: ")
    assert message in err and str(cfg) in err


MQTT = '[mqtt]\nurl = "mqtt://127.0.0.1:1884"\nfarm_id = "farm-1"\nusername = "st1"\n'


def test_the_farm_bus_table_is_read_with_its_credentials_and_thresholds(tmp_path: Path) -> None:
    (tmp_path / "mqtt.pw").write_text("pa55word\n")
    cfg = tmp_path / "station.toml"
    text = config_text(bundled_farm(), 14550, [(27.535, -80.352)])
    extra = 'password_file = "mqtt.pw"\n[mqtt.pond_threshold_mg_l]\n"North 7" = 4.5\n'
    cfg.write_text(text + MQTT + extra)
    m = load_config(cfg).mqtt
    assert m is not None
    b = m.broker
    assert (b.host, b.port, b.tls, m.farm_id) == ("127.0.0.1", 1884, False, "farm-1")
    assert (b.username, b.password, m.do_threshold_mg_l) == ("st1", "pa55word", 3.0)
    assert m.pond_threshold_mg_l == (("North 7", 4.5),)
    cfg.write_text(text + MQTT.replace("mqtt://127.0.0.1:1884", "mqtts://broker.farm"))
    m = load_config(cfg).mqtt
    assert m is not None and (m.broker.host, m.broker.port, m.broker.tls) == (
        "broker.farm",
        8883,
        True,
    )
    cfg.write_text(text)
    assert load_config(cfg).mqtt is None


@pytest.mark.parametrize(
    ("mqtt", "message"),
    [
        (MQTT.replace("mqtt://127.0.0.1:1884", "http://x:1"), "mqtt.url='http://x:1' must be"),
        (MQTT.replace("127.0.0.1:1884", "h:99999"), "mqtt.url="),
        (MQTT.replace('"farm-1"', '"a/b"'), "mqtt.farm_id='a/b'"),
        (MQTT + 'password_file = "nope.pw"\n', "mqtt.password_file="),
        (MQTT + "do_threshold_mg_l = -1\n", "mqtt.do_threshold_mg_l=-1"),
        (MQTT + "qos = 2\n", "mqtt.qos=2 is not a known key"),
        (MQTT + '[mqtt.pond_threshold_mg_l]\n"P1" = "low"\n', "pond_threshold_mg_l.P1="),
    ],
)
def test_a_bad_farm_bus_table_is_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], mqtt: str, message: str
) -> None:
    cfg = tmp_path / "station.toml"
    cfg.write_text(config_text(bundled_farm(), 14550, [(27.535, -80.352)]) + mqtt)
    assert main(["station", str(cfg)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and message in err, err


def test_status_before_any_run_is_exit_1(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cfg = tmp_path / "station.toml"
    cfg.write_text(config_text(bundled_farm(), 14550, [(27.535, -80.352)]))
    assert main(["station", str(cfg), "--status"]) == 1
    assert "no station status" in capsys.readouterr().err


# ---- end to end against the simulator ---------------------------------------------------------


def _run_station(cfg: Path) -> Any:
    async def bounded() -> Any:
        return await asyncio.wait_for(Station(load_config(cfg)).run(), WALL_LIMIT_S)

    return asyncio.run(bounded())


def _assert_whole_farm_covered(cfg: Path) -> None:
    r = replay(cfg.parent / "state" / "journal.jsonl")
    for plan in load_fly_plans(cfg.parent / "state" / "plan" / "plan.json"):
        missing = set(range(len(plan.waypoints_n_e_m))) - r.resolved.get(plan.name, set())
        assert not missing, (plan.name, sorted(missing))
    assert r.finished


@pytest.mark.slow
def test_a_killed_aup_s_work_is_finished_by_the_others_and_a_lost_one_comes_back(
    fleet: Any,
) -> None:
    """A bad day: vehicle index 1 (sysid 2) is out of radio contact from 150 s to 250 s (lost
    10 s in; its failsafe flies it home and lands it), and index 2 (sysid 3) dies at 200 s.
    Every piece of the dead one's work is flown by the others; sysid 2, heard again and
    disarmed, takes back the pieces of its plan not started yet, flies them itself, and takes
    a share of the dead one's work that sysid 1 had inherited meanwhile."""
    cfg = fleet("--radio-out", "1:150:250", "--fail", "2:200")
    summary = _run_station(cfg)
    assert summary.finished, summary.message
    assert {a["sysid"]: a["state"] for a in summary.aups} == {1: "done", 2: "done", 3: "lost"}
    ev = journal_events(cfg)
    lost = {e["sysid"]: e for e in ev if e["event"] == "lost"}
    assert set(lost) == {2, 3} and all("no heartbeat" in e["reason"] for e in lost.values())
    rejoined = [e for e in ev if e["event"] == "rejoined"]
    assert [e["sysid"] for e in rejoined] == [2]
    # Lost 10 s into the outage, back only after it (the journal's clock is the station's).
    assert rejoined[0]["t_s"] - lost[2]["t_s"] >= 250.0 - 150.0 - 10.0 - 5.0
    back = {tuple(seg) for seg in rejoined[0]["segments"]}
    assert back and all(plan == "aup-2" for plan, _, _ in back)
    given = [e for e in ev if e["event"] == "reassign"]
    assert {(e["from_sysid"], e["plan"]) for e in given} >= {(2, "aup-2"), (3, "aup-3")}
    assert all(e["to_sysid"] != e["from_sysid"] for e in given if e["from_sysid"] in (2, 3))
    # sysid 1 inherited sysid 3's work while sysid 2 was away: shared out again on its return.
    reshared = [e for e in given if e["t_s"] >= rejoined[0]["t_s"]]
    assert reshared and {e["plan"] for e in reshared} == {"aup-3"}
    assert {e["to_sysid"] for e in reshared} == {1, 2}
    sorties = [e for e in ev if e["event"] == "sortie"]
    # Nothing went to sysid 3 after its loss, nor to sysid 2 between its loss and its return;
    # what sysid 2 took back it flew itself, and nobody else did.
    assert not [e for e in sorties if e["sysid"] == 3 and e["t_s"] > lost[3]["t_s"]]
    assert not [
        e for e in sorties if e["sysid"] == 2 and lost[2]["t_s"] < e["t_s"] < rejoined[0]["t_s"]
    ]
    flown = [
        (e["sysid"], (e["plan"], e["start"], e["end"]))
        for e in sorties
        if e["t_s"] > rejoined[0]["t_s"]
    ]
    assert back <= {seg for who, seg in flown if who == 2}
    assert not [seg for who, seg in flown if who != 2 and seg in back]
    assert "aup-3" in {e["plan"] for e in sorties if e["sysid"] == 1 and e["t_s"] > lost[3]["t_s"]}
    _assert_whole_farm_covered(cfg)


@pytest.mark.slow
def test_wind_above_the_limit_lands_every_aup_on_the_water_and_they_resume(fleet: Any) -> None:
    cfg = fleet("--wind-step", "150:0,9", "--wind-step", "300:0,2")  # 3 -> 9 -> 2 m/s
    summary = _run_station(cfg)
    assert summary.finished, summary.message
    ev = journal_events(cfg)
    kinds = [e["event"] for e in ev]
    first_protect = kinds.index("protect")
    resume = kinds.index("resume")
    assert first_protect < resume
    # Every AUP flying at the first protect was diverted and landed on the water.
    diverted = [e for e in ev[first_protect:resume] if e["event"] == "sortie_end"]
    assert {e["sysid"] for e in diverted if e["outcome"] == "diverted"} == {1, 2, 3}
    # Between the first protect and the resume, only the probe flew.
    probes = {e["sysid"] for e in ev[first_protect:resume] if e["event"] == "probe"}
    flown = {e["sysid"] for e in ev[first_protect:resume] if e["event"] == "sortie"}
    assert flown <= probes and len(probes) == 1
    assert ev[resume]["wind_m_s"] < 4.0
    # The fused farm wind: about the 3 m/s mean before the step, above the limit at the protect.
    winds = [math.hypot(e["n_m_s"], e["e_m_s"]) for e in ev[:first_protect] if e["event"] == "wind"]
    assert 2.0 < winds[1] < 4.0
    assert ev[first_protect]["wind_m_s"] > 6.0
    # Diverted AUPs landed on the water: inside a pond, 5 m from its edge (less the
    # landing's drift in the gusts).
    ponds = unary_union([p.polygon_m for p in load_farm(bundled_farm()).ponds])
    for e in diverted:
        spot = Point(e["east_m"], e["north_m"])
        assert ponds.contains(spot) and ponds.boundary.distance(spot) > 1.5, e
    _assert_whole_farm_covered(cfg)


def _station_process(cfg: Path, log: Path) -> subprocess.Popen[bytes]:
    return subprocess.Popen(
        [sys.executable, "-m", "gcs.cli", "station", str(cfg), "--json"],
        stdout=subprocess.PIPE,
        stderr=log.open("ab"),
        env=dict(os.environ, PYTHONUNBUFFERED="1"),
    )


def _await_journal(proc: subprocess.Popen[bytes], journal: Path, done: Any) -> None:
    """Poll (bounded by WALL_LIMIT_S) a running station's journal until `done(replay)`."""
    deadline = time.monotonic() + WALL_LIMIT_S
    while not (journal.exists() and done(replay(journal))):
        assert proc.poll() is None, "the station ended before the journal showed it"
        assert time.monotonic() < deadline, "the journal did not get there in time"
        time.sleep(0.05)  # polling the file; the station runs on its own


@pytest.mark.slow
def test_a_restarted_station_resumes_without_reflying_finished_lines(fleet: Any) -> None:
    cfg = fleet()
    journal = cfg.parent / "state" / "journal.jsonl"
    first = _station_process(cfg, cfg.parent / "station.log")
    try:
        # About a third of the farm done, then kill the station hard.
        _await_journal(first, journal, lambda r: sum(len(v) for v in r.resolved.values()) >= 25)
        first.send_signal(signal.SIGKILL)
        first.wait(10)
    finally:
        if first.poll() is None:
            first.kill()
    before = replay(journal)
    second = _station_process(cfg, cfg.parent / "station.log")
    out, _ = second.communicate(timeout=WALL_LIMIT_S)
    assert second.returncode == 0, (cfg.parent / "station.log").read_text()[-2000:]
    summary = json.loads(out)
    assert summary["finished"]
    ev = journal_events(cfg)
    starts = [i for i, e in enumerate(ev) if e["event"] == "start"]
    assert len(starts) == 2 and ev[starts[1]]["resumed"]
    assert ev[starts[1]]["resolved"] == sum(len(v) for v in before.resolved.values())
    assert not any(e["event"] == "uploaded" for e in ev[starts[1] :])  # verified once is enough
    # No leg whose both ends were resolved before the kill is flown again.
    for e in ev[starts[1] :]:
        if e["event"] != "sortie":
            continue
        done = before.resolved.get(e["plan"], set())
        legs = [(k, k + 1) for k in range(e["start"], e["end"])]
        assert not [leg for leg in legs if leg[0] in done and leg[1] in done], e
    _assert_whole_farm_covered(cfg)


def test_the_shipped_example_configuration_is_valid() -> None:
    cfg = load_config(MISSIONS / "station_paper_farm.toml")
    assert cfg.farm.is_file() and len(cfg.aups) == 3
    assert cfg.plan.homes_lat_lon_deg == tuple(a.home_lat_lon_deg for a in cfg.aups)


def test_the_sampling_example_has_the_aups_its_plan_says_hourly_sampling_needs() -> None:
    cfg = load_config(MISSIONS / "station_lh_farm_sampling.toml")
    p = cfg.plan
    assert (p.endurance_s, p.reserve_pct, p.swap_s) == (1500.0, 25.0, 300.0)  # HAUCS-class
    plan = plan_farm(load_farm(cfg.farm), p)
    assert plan.sampling is not None and plan.sampling.met
    assert plan.sampling.aups_needed == len(cfg.aups) == 7 and plan.sampling.swaps > 0


def test_signing_key_file_signs_the_station_link_with_its_timestamp_in_state_dir(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    key = bytes(range(32))
    (tmp_path / "key.hex").write_text(key.hex() + "\n")
    cfg = tmp_path / "station.toml"
    text = config_text(bundled_farm(), 14550, [(27.535, -80.352)])
    cfg.write_text('signing_key_file = "key.hex"\n' + text)
    settings = Station(load_config(cfg)).link_settings()
    assert settings.signing_key == key
    assert settings.signing_state == tmp_path / "state" / "signing-state.json"
    (tmp_path / "key.hex").write_text("abc\n")
    assert main(["station", str(cfg)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "signing_key_file" in err and "64 hex digits" in err


def _no_vehicle_config(folder: Path, **top: str) -> Path:
    """A one-AUP station on a port nobody sends to: it finds no AUP (3 s of its clock, 0.1 s
    of wall time) and ends with exit 1."""
    text = config_text(bundled_farm(), free_udp_port(), [(27.535, -80.352)])
    text = text.replace(
        "discovery_timeout_s = 10.0", "discovery_timeout_s = 3.0\nrejoin_wait_s = 3.0"
    )
    cfg = folder / "station.toml"
    cfg.write_text("".join(f"{k} = {v}\n" for k, v in top.items()) + text)
    return cfg


def test_the_station_writes_a_tlog_of_its_session_in_state_dir_by_default(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cfg = _no_vehicle_config(tmp_path)
    assert main(["station", str(cfg)]) == 1
    assert "no AUP to fly them" in capsys.readouterr().err
    (tlog,) = (tmp_path / "state").glob("session-*.tlog")
    assert re.fullmatch(r"session-\d{8}T\d{6}Z\.tlog", tlog.name)
    msgs = read_tlog(tlog)
    assert msgs and {m.get_type() for m in msgs} == {"HEARTBEAT"}  # ours, nobody answered
    assert all(m.get_srcSystem() == 255 for m in msgs)


def test_a_configured_tlog_is_appended_to_and_false_writes_none(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cfg = _no_vehicle_config(tmp_path, tlog='"logs/station.tlog"')
    assert main(["station", str(cfg)]) == 1
    first = len(read_tlog(tmp_path / "logs" / "station.tlog"))
    assert main(["station", str(cfg)]) == 1  # restarted: the same log goes on
    assert len(read_tlog(tmp_path / "logs" / "station.tlog")) > first > 0
    off = tmp_path / "off"
    off.mkdir()
    assert main(["station", str(_no_vehicle_config(off, tlog="false"))]) == 1
    assert not list(off.rglob("*.tlog"))
    capsys.readouterr()


@pytest.mark.parametrize(
    ("value", "message"),
    [
        ("3", "tlog=3 must be true (state_dir/session-<UTC time>.tlog), a path"),
        ('"."', ": tlog: {folder}: Is a directory; fix: give a file name, not a folder"),
    ],
)
def test_a_bad_tlog_is_one_line_exit_2_before_the_link_opens(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], value: str, message: str
) -> None:
    cfg = _no_vehicle_config(tmp_path, tlog=value)
    assert main(["station", str(cfg)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"haucs: error: {cfg}") and err.count("\n") == 1
    assert message.format(folder=tmp_path) in err
    assert not (tmp_path / "state" / "journal.jsonl").exists()  # nothing ran


@pytest.mark.slow
def test_work_that_found_nobody_is_flown_by_the_first_aup_back(tmp_path: Path) -> None:
    """Two AUPs over two ponds: sysid 2 dies at 20 s (its work goes to sysid 1), then sysid 1 is
    out of radio contact from 40 s to 120 s: lost with nobody left, the work is unassigned; its
    failsafe lands it at home, and heard again it flies everything that is left."""
    home = (27.535, -80.352)
    step = 20.0 / (111_320.0 * math.cos(math.radians(home[0])))
    homes = [home, (home[0], home[1] + step)]
    port = free_udp_port()
    with fleet_simulator(
        tmp_path, port, home, 2, "--wind-e-m-s", "2", "--fail", "1:20", "--radio-out", "0:40:120"
    ):
        text = config_text(small_farm(tmp_path, home, ponds=2), port, homes)
        cfg = tmp_path / "station.toml"
        cfg.write_text(text.replace("swath_m = 100.0", "swath_m = 10.0"))
        summary = _run_station(cfg)
    assert summary.finished, summary.message
    assert {a["sysid"]: a["state"] for a in summary.aups} == {1: "done", 2: "lost"}
    ev = journal_events(cfg)
    kinds = [e["event"] for e in ev]
    assert kinds.index("unassigned") < kinds.index("rejoined")
    (dropped,) = [e for e in ev if e["event"] == "unassigned"]
    (rejoined,) = [e for e in ev if e["event"] == "rejoined"]
    assert rejoined["sysid"] == 1
    assert {plan for plan, _, _ in rejoined["segments"]} == {"aup-1", "aup-2"}
    assert {plan for plan, _, _ in dropped["segments"]} == {"aup-1", "aup-2"}
    _assert_whole_farm_covered(cfg)


@pytest.mark.slow
def test_rounds_repeat_the_farm_every_revisit_period(tmp_path: Path) -> None:
    home = (27.535, -80.352)
    port = free_udp_port()
    with fleet_simulator(tmp_path, port, home, 1, "--wind-e-m-s", "2"):
        text = config_text(small_farm(tmp_path, home), port, [home])
        text = text.replace("swath_m = 100.0", "swath_m = 20.0\nrevisit_s = 120.0")
        text = text.replace("[fleet]\n", "[fleet]\nrounds = 2\n")
        cfg = tmp_path / "station.toml"
        cfg.write_text(text)
        summary = _run_station(cfg)
    assert summary.finished and summary.rounds == 2, summary.message
    ev = journal_events(cfg)
    rounds = [e for e in ev if e["event"] == "round"]
    assert [e["round"] for e in rounds] == [1, 2]
    # The second round began one revisit period (120 s of vehicle time) after the first.
    gap_s = rounds[1]["t_s"] - rounds[0]["t_s"]
    assert 120.0 - 1.0 <= gap_s <= 120.0 + 10.0, gap_s
    done = [e for e in ev if e["event"] == "round_done"]
    assert [e["round"] for e in done] == [1, 2] and ev[-1]["event"] == "finished"
    assert all(e["round"] in (1, 2) for e in ev if e["event"] == "progress")


def _battery_run(tmp_path: Path, swap_s: str, *edits: tuple[str, str]) -> tuple[Any, Path]:
    """One AUP over three ponds with a 200 s battery, a full one after `swap_s` at home
    (simulator --endurance-s, --battery-swap-s), the configuration edited by `edits` (old,
    new): the station's summary and configuration file."""
    home = (27.535, -80.352)
    port = free_udp_port()
    with fleet_simulator(tmp_path, port, home, 1, "--wind-e-m-s", "2", "--endurance-s", "200",
                    "--battery-swap-s", swap_s):  # fmt: skip
        text = config_text(small_farm(tmp_path, home, ponds=3), port, [home])
        for old, new in edits:
            text = text.replace(old, new)
        cfg = tmp_path / "station.toml"
        cfg.write_text(text)
        return _run_station(cfg), cfg


@pytest.mark.slow
def test_a_low_battery_sends_the_aup_home_and_it_goes_on_after_the_swap(tmp_path: Path) -> None:
    """One AUP with a 200 s battery (simulator --endurance-s) and a 10 s swap at home: below
    the 40 % reserve it is sent home, lands, and once charged (>= 90 %) flies the rest."""
    summary, cfg = _battery_run(tmp_path, "10", ("swath_m = 100.0", "swath_m = 10.0"),
                                ("[fleet]\n", "[fleet]\nbattery_reserve_pct = 40.0\n"))  # fmt: skip
    assert summary.finished, summary.message
    ev = journal_events(cfg)
    kinds = [e["event"] for e in ev]
    low = kinds.index("battery_low")
    assert ev[low]["battery_pct"] < 40
    back = next(e for e in ev[low:] if e["event"] == "sortie_end")
    assert back["outcome"] == "diverted"
    (plan,) = load_fly_plans(cfg.parent / "state" / "plan" / "plan.json")
    home_n, home_e = plan.land_n_e_m
    assert math.hypot(back["north_m"] - home_n, back["east_m"] - home_e) < 5.0  # landed at home
    ready = kinds.index("battery_ready")
    second = next(e for e in ev[ready:] if e["event"] == "sortie")
    assert second["battery_pct"] >= 90
    assert second["start"] > 0  # it goes on where it was, not from the start
    _assert_whole_farm_covered(cfg)


@pytest.mark.slow
def test_sigterm_stops_the_station_like_ctrl_c(tmp_path: Path) -> None:
    home = (27.535, -80.352)
    port = free_udp_port()
    with fleet_simulator(tmp_path, port, home, 1):
        text = config_text(small_farm(tmp_path, home, ponds=2), port, [home])
        cfg = tmp_path / "station.toml"
        cfg.write_text(text.replace("swath_m = 100.0", "swath_m = 10.0"))
        journal = tmp_path / "state" / "journal.jsonl"
        proc = _station_process(cfg, tmp_path / "station.log")
        try:
            _await_journal(proc, journal, lambda r: bool(r.resolved))
            proc.send_signal(signal.SIGTERM)
            proc.wait(30)
        finally:
            if proc.poll() is None:
                proc.kill()
    assert proc.returncode == 143
    err = (tmp_path / "station.log").read_text().strip().splitlines()
    assert err[-1].startswith("haucs: stopped (SIGTERM)")
    ev = journal_events(cfg)
    assert ev[-1]["event"] == "cancelled"
    end = [e for e in ev if e["event"] == "sortie_end"]
    assert not end  # the sortie did not end on its own: it was cut, the vehicle told to land


@pytest.mark.slow
def test_sampling_rounds_with_a_lost_aup_sample_every_pond(tmp_path: Path) -> None:
    """Pond sampling (hover 10 s at 1.5 m) by two AUPs over four ponds; the second dies 40 s in:
    the first samples what is left of its ponds, and the pond it was on is sampled whole."""
    home = (27.535, -80.352)
    step = 20.0 / (111_320.0 * math.cos(math.radians(home[0])))
    homes = [home, (home[0], home[1] + step)]
    port = free_udp_port()
    with fleet_simulator(tmp_path, port, home, 2, "--wind-e-m-s", "2", "--fail", "1:40"):
        text = config_text(small_farm(tmp_path, home, ponds=4), port, homes)
        text = text.replace(
            "swath_m = 100.0",
            'swath_m = 10.0\nmode = "sampling"\ndwell_s = 10.0\nsample_alt_m = 1.5',
        )
        cfg = tmp_path / "station.toml"
        cfg.write_text(text)
        summary = _run_station(cfg)
    assert summary.finished, summary.message
    ev = journal_events(cfg)
    assert {a["sysid"]: a["state"] for a in summary.aups} == {1: "done", 2: "lost"}
    plans = {p.name: p for p in load_fly_plans(cfg.parent / "state" / "plan" / "plan.json")}
    assert all(set(p.kinds) == {"sample"} for p in plans.values())
    assert sum(len(p.waypoints_n_e_m) for p in plans.values()) == 4  # one sample point a pond
    given = [e for e in ev if e["event"] == "reassign"]
    assert given and all(e["to_sysid"] == 1 and e["plan"] == "aup-2" for e in given)
    # No sortie visits a pond (sample way-point) that was already sampled.
    sampled: dict[str, set[int]] = {}
    for e in ev:
        if e["event"] == "sortie":
            assert not set(range(e["start"], e["end"] + 1)) & sampled.get(e["plan"], set()), e
        elif e["event"] == "progress":
            sampled.setdefault(e["plan"], set()).update(range(e["from"], e["upto"] + 1))
    _assert_whole_farm_covered(cfg)


def test_status_says_local_time_wall_time_since_the_start_and_sim_time_labelled(
    tmp_path: Path,
) -> None:
    import datetime as dt

    cfg = load_config(_no_vehicle_config(tmp_path))
    times = iter([1000.0])  # the start; every later reading is 12.5 s on

    summary = asyncio.run(Station(cfg, wall_clock=lambda: next(times, 1012.5)).run())
    assert not summary.finished  # nobody answered: it stopped after discovery
    doc = json.loads((tmp_path / "state" / "status.json").read_text())
    assert doc["elapsed_s"] == 12.5  # wall seconds, not the link's clock
    assert doc["started_at"] == dt.datetime.fromtimestamp(1000.0).astimezone().isoformat(
        timespec="seconds"
    )
    assert doc["time_of_day"] == time.strftime("%H:%M:%S", time.localtime(1012.5))
    assert doc["elapsed_sim_s"] >= 3.0  # time_scale 30: the discovery's 3 s of sim time
    assert doc["t_s"] > doc["elapsed_sim_s"]  # the raw link clock, kept for the journal


# ---- batteries: sorties, swaps and charges ----------------------------------------------------


class _ManualLink:
    """The station's link as far as waiting for a charge needs it: a clock the test moves (link
    seconds) and a speed-up so large that every wait is over at once in wall time."""

    time_scale = 1e6

    def __init__(self) -> None:
        self.now_s = 0.0

    def clock(self) -> float:
        return self.now_s


class _SysStatus:
    """A SYS_STATUS from `sysid` with `pct` % of charge, as `Station._on_message` reads it."""

    def __init__(self, sysid: int, pct: int) -> None:
        self.battery_remaining, self._sysid = pct, sysid

    def get_type(self) -> str:
        return "SYS_STATUS"

    def get_srcSystem(self) -> int:
        return self._sysid


def _charging_station(tmp_path: Path, swap_s: float) -> tuple[Station, _ManualLink]:
    """Two AUPs sampling four ponds with 3 min batteries, prepared (no network), on a manual
    clock; AUP 1 is at home with 30 % and its next sortie queued."""
    home = (27.535, -80.352)
    step = 20.0 / (111_320.0 * math.cos(math.radians(home[0])))
    homes = [home, (home[0], home[1] + step)]
    text = config_text(small_farm(tmp_path, home, ponds=4), 14999, homes)
    text = text.replace(
        "swath_m = 100.0",
        'swath_m = 10.0\nmode = "sampling"\ndwell_s = 10.0\n'
        f"sample_alt_m = 1.5\nendurance_s = 180.0\nswap_s = {swap_s}",
    )
    text = text.replace("[fleet]\n", "[fleet]\ncharge_wait_s = 60.0\n")
    cfg = tmp_path / "station.toml"
    cfg.write_text(text)
    station = Station(load_config(cfg))
    station.prepare()
    link = _ManualLink()
    station._link = link  # type: ignore[assignment]
    station._cond = asyncio.Condition()
    (tmp_path / "state").mkdir(exist_ok=True)
    station._journal = Journal(tmp_path / "state" / "journal.jsonl", link.clock)
    for a in station._aups.values():
        a.queue = station._left(a.plan.name)
    station._aups[1].battery_pct = 30
    return station, link


def test_a_charging_aup_says_when_it_is_ready_from_the_rise_it_sees(tmp_path: Path) -> None:
    """No swap planned, a charging pad at 0.5 %/s: once the charge rises, the time until ready
    is the charge still needed over that rate; it may fly once its next sortie fits."""
    station, link = _charging_station(tmp_path, swap_s=0.0)
    aup = station._aups[1]
    need = station._need_pct(aup, aup.queue[0])
    target = min(90.0, need + 25.0)
    views: list[dict[str, Any]] = []

    async def pad() -> None:
        while aup.charge is None:
            await asyncio.sleep(0)
        views.append(station._charge_view(aup, link.now_s))
        pct = 30
        while aup.charge is not None:  # 5 % every 10 s until the station is done waiting
            link.now_s += 10.0
            pct = min(100, pct + 5)
            station._on_message(_SysStatus(1, pct), link.now_s)
            if len(views) == 1 and pct == 40:
                views.append(station._charge_view(aup, link.now_s))
            await asyncio.sleep(0)

    async def both() -> bool:
        charged, _ = await asyncio.gather(station._charge(aup), pad())
        return charged

    assert asyncio.run(both())
    assert views[0]["ready_by"] == "unknown" and views[0]["gives_up_in_s"] == 60.0
    assert views[0]["next"] == "aup-1[0-1] (2 ponds)" and views[0]["battery_pct"] == 30
    assert views[1]["ready_by"] == "rate" and views[1]["gives_up_in_s"] is None
    assert views[1]["ready_in_s"] == pytest.approx((target - 40) / 0.5, abs=0.1)
    # It may fly from the charge its next sortie needs with the reserve left.
    for pct, ok in ((math.ceil(need + 25.0), True), (math.ceil(need + 25.0) - 1, False)):
        aup.battery_pct = pct
        assert station._can_fly(aup, aup.queue[0]) is ok


def test_an_aup_nothing_charges_is_stranded_at_once_and_its_work_goes_to_the_other(
    tmp_path: Path,
) -> None:
    """A 30 s swap planned that never comes: 30 s + fleet.charge_wait_s (60 s) without a rise
    and the station says so, and AUP 2 gets AUP 1's sorties."""
    station, link = _charging_station(tmp_path, swap_s=30.0)
    aup, other = station._aups[1], station._aups[2]
    work = list(aup.queue)
    views: list[dict[str, Any]] = []

    async def later() -> None:
        while aup.charge is None:
            await asyncio.sleep(0)
        views.append(station._charge_view(aup, link.now_s))
        link.now_s = 89.0  # not yet
        station._on_message(_SysStatus(1, 30), link.now_s)
        await asyncio.sleep(0)
        views.append(station._charge_view(aup, link.now_s))
        link.now_s = 91.0

    async def both() -> bool:
        charged, _ = await asyncio.gather(station._charge(aup), later())
        return charged

    assert not asyncio.run(both())
    assert views[0]["ready_by"] == "swap" and views[0]["ready_in_s"] == 30.0
    assert views[0]["gives_up_in_s"] == 90.0
    assert views[1]["ready_in_s"] == 0.0 and views[1]["gives_up_in_s"] == 1.0
    station._strand(aup)
    assert aup.state == "stranded" and not aup.queue
    assert aup.why == (
        "nothing charges it: its charge stayed at 30 % for 91 s at home (a swap was due within "
        "30 s and no rise in charge 60 s after); fix: swap its battery or check its charger"
    )
    assert {i for s in other.queue for i in s.indices() if s.plan == "aup-1"} == {
        i for s in work for i in s.indices()
    }
    station._journal.close()  # type: ignore[union-attr]
    ev = journal_events(tmp_path / "station.toml")
    assert [e["event"] for e in ev] == ["charging", "not_charging"] + ["reassign"] * (len(ev) - 2)


@pytest.mark.slow
def test_a_sampling_round_is_flown_in_the_plans_sorties_with_a_swap_and_takes_the_plans_time(
    tmp_path: Path,
) -> None:
    """One AUP, three ponds, a 200 s battery with a 25 % reserve and 20 s swaps (the simulator's
    --endurance-s and --battery-swap-s): the plan cuts the round into sorties; the station flies
    exactly those, waits at home for each swap (saying so), samples every pond once, and the
    round takes the plan's estimate within 10 %."""
    summary, cfg = _battery_run(
        tmp_path,
        "20",
        # 5 m/s, the HAUCS cruise speed the plan's overheads were measured at (docs/battery.md)
        ("speed_m_s = 10.0", "speed_m_s = 5.0"),
        (
            "swath_m = 100.0",
            'swath_m = 10.0\nmode = "sampling"\ndwell_s = 5.0\n'
            "sample_alt_m = 1.5\nendurance_s = 200.0\nswap_s = 20.0",
        ),
    )
    assert summary.finished, summary.message
    doc = json.loads((cfg.parent / "state" / "plan" / "plan.json").read_text())
    planned = doc["aups"][0]["sorties"]
    assert len(planned) >= 2 and doc["sampling"]["swaps"] == len(planned) - 1
    ev = journal_events(cfg)
    flown = [e for e in ev if e["event"] == "sortie"]
    assert [(e["start"], e["end"]) for e in flown] == [(s["first"], s["last"]) for s in planned]
    waits = [e for e in ev if e["event"] == "charging"]
    assert len(waits) == len(planned) - 1
    assert all(w["ready_by"] == "swap" and 0 < w["ready_in_s"] <= 20.0 for w in waits)
    assert [w["next"].split(" ")[0] for w in waits] == [
        f"aup-1[{s['first']}-{s['last']}]" for s in planned[1:]
    ]
    assert all(e["battery_pct"] == 100 for e in flown)  # each sortie on a fresh battery
    assert not [e for e in ev if e["event"] == "battery_low"]  # none cut into the reserve
    ends = [e for e in ev if e["event"] == "sortie_end"]
    assert all(e["outcome"] == "landed" for e in ends)
    measured_s = ends[-1]["t_s"] - flown[0]["t_s"]
    assert measured_s == pytest.approx(doc["sampling"]["round_s"], rel=0.10)
    _assert_whole_farm_covered(cfg)
