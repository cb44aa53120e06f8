"""Every exported file parses back with the tools users open it in; coordinates round-trip."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
from pymavlink import mavwp

from gcs.export import plan_document, render_files, write_files
from gcs.farm import load_farm
from gcs.mission import (
    MAV_CMD_DO_CHANGE_SPEED,
    MAV_CMD_NAV_LAND,
    MAV_CMD_NAV_TAKEOFF,
    MAV_CMD_NAV_WAYPOINT,
    MAV_FRAME_GLOBAL,
    MAV_FRAME_GLOBAL_RELATIVE_ALT,
    MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
)
from gcs.planner import PlanParams, plan_farm
from tests.conftest import MISSIONS


def _plan(flavour: str, farm: str = "fl_irregular_convex_pond.geojson"):  # type: ignore[no-untyped-def]
    plan = plan_farm(load_farm(MISSIONS / farm), PlanParams(flavour=flavour, swath_m=20.0))
    doc = plan_document(plan)
    return plan, doc, render_files(plan, doc)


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


@pytest.mark.parametrize("flavour", ["px4", "ardupilot"])
def test_waypoints_file_loads_in_mavwp_and_round_trips(flavour: str, tmp_path: Path) -> None:
    _, doc, files = _plan(flavour)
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


def test_qgc_plan_file_has_qgroundcontrols_structure(tmp_path: Path) -> None:
    _, doc, files = _plan("px4")
    qgc = json.loads(files["aup-1.plan"])
    assert qgc["fileType"] == "Plan" and qgc["version"] == 1
    mission = qgc["mission"]
    assert mission["version"] == 2 and mission["firmwareType"] == 12
    assert len(mission["plannedHomePosition"]) == 3
    items = doc["aups"][0]["items"]
    assert len(mission["items"]) == len(items)
    for q, it in zip(mission["items"], items, strict=True):
        assert q["type"] == "SimpleItem"
        assert q["command"] == it["command"] and q["frame"] == it["frame"]
        assert len(q["params"]) == 7
        if it["x"]:
            assert abs(q["params"][4] - it["x"] / 1e7) <= 1e-7
            assert abs(q["params"][5] - it["y"] / 1e7) <= 1e-7
    assert [q["doJumpId"] for q in mission["items"]] == list(range(1, len(items) + 1))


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
