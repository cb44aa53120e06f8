"""Every exported file parses back with the tools users open it in; coordinates round-trip."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
from pymavlink import mavwp

from gcs.mavlink.items import (
    MAV_CMD_DO_CHANGE_SPEED,
    MAV_CMD_NAV_DELAY,
    MAV_CMD_NAV_LAND,
    MAV_CMD_NAV_TAKEOFF,
    MAV_CMD_NAV_WAYPOINT,
    MAV_FRAME_GLOBAL,
    MAV_FRAME_GLOBAL_RELATIVE_ALT,
    MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    MAV_FRAME_MISSION,
)
from gcs.planfile.export import plan_document, render_files, write_files
from gcs.planning.farm import load_farm
from gcs.planning.plan import PlanParams
from gcs.planning.planner import plan_farm
from tests.conftest import MISSIONS


def _plan(flavour: str, farm: str = "fl_irregular_convex_pond.geojson", **kwargs):  # type: ignore[no-untyped-def]
    if kwargs.get("mode") == "sampling":  # the files, not the fleet: its search stops at 1 AUP
        kwargs.setdefault("revisit_s", 1e6)
    params = PlanParams(flavour=flavour, swath_m=20.0, **kwargs)
    plan = plan_farm(load_farm(MISSIONS / farm), params)
    doc = plan_document(plan)
    return plan, doc, render_files(plan, doc)


#: Plans whose files must load in the tools users open them in: coverage, and sampling by
#: hovering (both flavours) and by landing on the water (ArduPilot).
FILE_CASES = [
    ("px4", {}),
    ("ardupilot", {}),
    ("px4", {"mode": "sampling", "aups": 2, "farm": "lh_farm_60_ponds.geojson"}),
    ("ardupilot", {"mode": "sampling", "sample": "land", "farm": "lh_farm_60_ponds.geojson"}),
]
FILE_IDS = ["px4", "ardupilot", "px4-sampling-hover", "ardupilot-sampling-land"]


@pytest.mark.parametrize("flavour", ["px4", "ardupilot"])
def test_items_have_the_flavours_shape(flavour: str) -> None:
    _, doc, _ = _plan(flavour)
    items = doc["aups"][0]["items"]
    assert [i["seq"] for i in items] == list(range(len(items)))
    assert sum(i["current"] for i in items) == 1 and items[0]["current"] == 1
    cmds = [i["command"] for i in items]
    if flavour == "ardupilot":
        assert items[0]["kind"] == "home" and items[0]["frame"] == MAV_FRAME_GLOBAL
        cmds = cmds[1:]
        frame = MAV_FRAME_GLOBAL_RELATIVE_ALT
    else:
        frame = MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    assert cmds[:2] == [MAV_CMD_NAV_TAKEOFF, MAV_CMD_DO_CHANGE_SPEED]
    assert cmds[-1] == MAV_CMD_NAV_LAND
    assert set(cmds[2:-1]) == {MAV_CMD_NAV_WAYPOINT}
    assert all(i["frame"] == frame for i in items if i["kind"] in ("takeoff", "main", "land"))
    kinds = [
        i["kind"] for i in items if i["command"] == MAV_CMD_NAV_WAYPOINT and i["kind"] != "home"
    ]
    area_kinds = [w["kind"] for w in doc["areas"][0]["waypoints"]]
    assert kinds == area_kinds
    assert kinds.count("observation") == 4 * (kinds.count("main") - 1)
    speed = next(i for i in items if i["command"] == MAV_CMD_DO_CHANGE_SPEED)
    assert speed["param2"] == doc["params"]["speed_m_s"]


@pytest.mark.parametrize(("flavour", "kwargs"), FILE_CASES, ids=FILE_IDS)
def test_waypoints_file_loads_in_mavwp_and_round_trips(
    flavour: str,
    kwargs: dict,
    tmp_path: Path,  # type: ignore[type-arg]
) -> None:
    _, doc, files = _plan(flavour, **kwargs)
    write_files(tmp_path, files)
    loader = mavwp.MAVWPLoader()
    n = loader.load(str(tmp_path / "aup-1.waypoints"))
    items = doc["aups"][0]["items"]
    offset = 0 if flavour == "ardupilot" else 1  # row 0 is home in the file
    assert n == len(items) + offset
    home = loader.wp(0)
    assert home.frame == MAV_FRAME_GLOBAL and home.command == MAV_CMD_NAV_WAYPOINT
    assert abs(home.x - doc["aups"][0]["home"]["lat_deg"]) < 1e-7
    for it in items:
        wp = loader.wp(it["seq"] + offset)
        assert wp.command == it["command"]
        assert wp.frame == it["frame"]
        assert abs(wp.x - it["x"] / 1e7) <= 1e-7 and abs(wp.y - it["y"] / 1e7) <= 1e-7
        assert round(wp.x * 1e7) == it["x"] and round(wp.y * 1e7) == it["y"]
        assert wp.z == pytest.approx(it["z"])
        for k in ("param1", "param2", "param3", "param4"):
            v = getattr(wp, k)
            assert (math.isnan(v) and it[k] is None) or v == pytest.approx(it[k])


@pytest.mark.parametrize(("flavour", "kwargs"), FILE_CASES, ids=FILE_IDS)
def test_qgc_plan_file_has_qgroundcontrols_structure(flavour: str, kwargs: dict) -> None:  # type: ignore[type-arg]
    _, doc, files = _plan(flavour, **kwargs)
    qgc = json.loads(files["aup-1.plan"])
    assert qgc["fileType"] == "Plan" and qgc["version"] == 1
    mission = qgc["mission"]
    assert (
        mission["version"] == 2 and mission["firmwareType"] == {"px4": 12, "ardupilot": 3}[flavour]
    )
    assert len(mission["plannedHomePosition"]) == 3
    items = [i for i in doc["aups"][0]["items"] if i["kind"] != "home"]
    assert len(mission["items"]) == len(items)
    for q, it in zip(mission["items"], items, strict=True):
        assert q["type"] == "SimpleItem"
        assert q["command"] == it["command"] and q["frame"] == it["frame"]
        assert len(q["params"]) == 7
        if it["x"]:
            assert abs(q["params"][4] - it["x"] / 1e7) <= 1e-7
            assert abs(q["params"][5] - it["y"] / 1e7) <= 1e-7
    assert [q["doJumpId"] for q in mission["items"]] == list(range(1, len(items) + 1))


@pytest.mark.parametrize("flavour", ["px4", "ardupilot"])
def test_hover_sampling_items_go_down_hold_and_come_back_up(flavour: str) -> None:
    _, doc, _ = _plan(
        flavour, "lh_farm_60_ponds.geojson", mode="sampling", dwell_s=45.0, sample_alt_m=1.5
    )
    items = [i for i in doc["aups"][0]["items"] if i["kind"] not in ("home", "takeoff", "speed")]
    assert items[-1]["kind"] == "land"
    alt = doc["aups"][0]["alt_m"]
    per_pond = [items[k : k + 3] for k in range(0, len(items) - 1, 3)]
    assert len(per_pond) == 60
    for approach, sample, climb in per_pond:
        assert [i["kind"] for i in (approach, sample, climb)] == ["approach", "sample", "climb"]
        assert {i["command"] for i in (approach, sample, climb)} == {MAV_CMD_NAV_WAYPOINT}
        assert (approach["z"], sample["z"], climb["z"]) == (alt, 1.5, alt)
        assert (approach["param1"], sample["param1"], climb["param1"]) == (0.0, 45.0, 0.0)
        assert approach["x"] == sample["x"] == climb["x"]  # straight down and up
        assert approach["y"] == sample["y"] == climb["y"]
    samples = [w for a in doc["areas"] for w in a["waypoints"]]
    assert [(w["kind"], w["alt_m"]) for w in samples] == [("sample", 1.5)] * 60
    for w, i in zip(samples, (p[1] for p in per_pond), strict=True):
        assert abs(w["lat_deg"] - i["x"] / 1e7) <= 1e-7 and abs(w["lon_deg"] - i["y"] / 1e7) <= 1e-7


def test_landing_to_sample_lands_waits_and_takes_off_again_on_ardupilot() -> None:
    _, doc, _ = _plan(
        "ardupilot", "lh_farm_60_ponds.geojson", mode="sampling", sample="land", dwell_s=30.0
    )
    items = doc["aups"][0]["items"]
    assert [i["kind"] for i in items[:3]] == ["home", "takeoff", "speed"]
    body, last = items[3:-1], items[-1]
    assert last["kind"] == "land" and last["command"] == MAV_CMD_NAV_LAND
    alt = doc["aups"][0]["alt_m"]
    for k in range(0, len(body), 4):
        approach, sample, dwell, climb = body[k : k + 4]
        assert [i["command"] for i in body[k : k + 4]] == [
            MAV_CMD_NAV_WAYPOINT,
            MAV_CMD_NAV_LAND,
            MAV_CMD_NAV_DELAY,
            MAV_CMD_NAV_TAKEOFF,
        ]
        assert [i["kind"] for i in body[k : k + 4]] == ["approach", "sample", "dwell", "climb"]
        assert (approach["z"], sample["z"], climb["z"]) == (alt, 0.0, alt)
        assert dwell["frame"] == MAV_FRAME_MISSION and dwell["param1"] == 30.0
        assert (dwell["param2"], dwell["param3"], dwell["param4"]) == (-1.0, -1.0, -1.0)
        assert approach["x"] == sample["x"] and approach["y"] == sample["y"]
    assert len(body) == 4 * 60
    assert doc["sampling"]["sample"] == "land" and doc["sampling"]["sample_alt_m"] == 0.0


def test_plan_document_is_strict_json_with_the_contract_fields() -> None:
    _, doc, files = _plan("px4", "lh_farm_60_ponds.geojson")
    back = json.loads(files["plan.json"], parse_constant=lambda c: pytest.fail(f"{c} in JSON"))
    assert back == json.loads(json.dumps(doc))
    assert back["format"] == "haucs-plan/1"
    assert set(back["georef"]) == {"lat_deg", "lon_deg"}
    for area in back["areas"]:
        for key in (
            "id",
            "area_m2",
            "min_width_m",
            "sweep_azimuth_deg",
            "lines",
            "path_length_m",
            "coverage_ratio",
            "waypoints",
        ):
            assert key in area
        assert {w["kind"] for w in area["waypoints"]} <= {"main", "observation"}
    for aup in back["aups"]:
        for key in ("name", "sysid", "areas", "path_length_m", "duration_s", "items"):
            assert key in aup
    # Waypoint coordinates in the document agree with the mission items to 1e-7 degrees.
    wps = [w for a in back["areas"] for w in a["waypoints"]]
    nav = [i for i in back["aups"][0]["items"] if i["kind"] in ("main", "observation")]
    assert len(wps) == len(nav)
    for w, i in zip(wps, nav, strict=True):
        assert abs(w["lat_deg"] - i["x"] / 1e7) <= 1e-7 and abs(w["lon_deg"] - i["y"] / 1e7) <= 1e-7
    geo = json.loads(files["plan.geojson"])
    assert geo["type"] == "FeatureCollection"
    assert sum(f["properties"]["kind"] == "pond" for f in geo["features"]) == 60


def test_files_are_replaced_atomically_and_leave_no_temporaries(tmp_path: Path) -> None:
    write_files(tmp_path, {"a.txt": b"one"})
    assert (tmp_path / "a.txt").stat().st_mode & 0o044  # honours the umask, not mkstemp's 0600
    (tmp_path / "b.txt").mkdir()  # a file cannot replace a folder: the write fails
    with pytest.raises(OSError):
        write_files(tmp_path, {"a.txt": b"new", "b.txt": b"two"})
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.txt", "b.txt"]
    assert (tmp_path / "a.txt").read_bytes() == b"new"
