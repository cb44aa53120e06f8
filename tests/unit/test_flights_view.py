"""gcs.web.flights: the live map's view of flights flown without a station, from synthetic
FlyStatus values on an injected clock."""

from __future__ import annotations

import math

import pytest
from shapely.geometry import box

from gcs.core.errors import InputError
from gcs.core.frames import NorthEast
from gcs.core.geo import GeoReference
from gcs.flight.fly import FlightControl, FlyStatus
from gcs.planfile.read import FlyPlan
from gcs.station.ponds import PondBook
from gcs.station.station import Command
from gcs.web.flights import FlightsView


def _plan(sysid: int) -> FlyPlan:
    pts = (NorthEast(5.0, 0.0), NorthEast(5.0, 40.0), NorthEast(15.0, 40.0))
    return FlyPlan(
        sysid, f"aup-{sysid}", "px4", GeoReference(27.53, -80.35), (), pts,
        ("main", "main", "main"), (1, 2, 3), 7.0, 5.0, NorthEast(0.0, 0.0),
    )  # fmt: skip


def _status(sysid: int, done: int, n: float, e: float, phase: str = "track") -> FlyStatus:
    return FlyStatus(
        sysid, f"aup-{sysid}", phase, 10.0, done, 3, 0.1, (0.5, 2.0), NorthEast(n, e), 7.0, ""
    )  # type: ignore[arg-type]


def _view() -> tuple[FlightsView, list[FlightControl], list[float]]:
    plans = [_plan(1), _plan(2)]
    controls = [FlightControl(), FlightControl()]
    ponds = PondBook.build(
        [("pond", box(0.0, 0.0, 40.0, 20.0))], {p.name: p.waypoints_n_e_m for p in plans}
    )
    now = [100.0]
    view = FlightsView(plans, controls, ponds, {"type": "FeatureCollection"}, lambda: now[0])
    return view, controls, now


def test_the_status_has_the_station_s_shape_with_position_heading_progress_and_wind() -> None:
    view, _, now = _view()
    view.on_status(_status(1, 0, 5.0, 0.0))
    view.on_status(_status(1, 1, 5.0, 10.0))  # moved east: heading 90
    now[0] = 112.5
    st = view.status()
    a1, a2 = st["aups"]
    assert a1["heading_deg"] == pytest.approx(90.0) and a1["phase"] == "track"
    assert a1["link"] == "up" and a2["link"] == "never" and a2["lat_deg"] is None
    lat, lon = _plan(1).to_geo_deg(NorthEast(5.0, 10.0))
    assert (a1["lat_deg"], a1["lon_deg"]) == (round(lat, 7), round(lon, 7))
    assert a1["waypoints_done"] == 1 and a1["eta_s"] == pytest.approx((30.0 + 10.0) / 5.0)
    assert (st["farm_wind_n_m_s"], st["farm_wind_e_m_s"]) == (0.5, 2.0)
    assert st["t_s"] == 112.5 and st["resolved"] == 1 and st["total"] == 6
    assert [p["state"] for p in st["ponds"]] == ["active"]
    kinds = [e["event"] for e in view.events_since(0, 100)]
    assert kinds == ["start", "phase"]


def test_a_pond_is_done_when_every_flight_over_it_resolved_it() -> None:
    view, _, _ = _view()
    view.on_status(_status(1, 2, 15.0, 35.0))
    assert [p["state"] for p in view.status()["ponds"]] == ["active"]
    view.on_status(_status(1, 3, 15.0, 40.0))  # its part done, the other not started
    assert [p["state"] for p in view.status()["ponds"]] == ["waiting"]
    view.on_status(_status(2, 3, 15.0, 40.0))
    (pond,) = view.status()["ponds"]
    assert pond["state"] == "done" and pond["last_done_at"] is not None
    assert [e["event"] for e in view.events_since(0, 100)].count("pond_done") == 1


def test_commands_reach_each_flight_s_control_and_are_listed() -> None:
    view, (c1, c2), _ = _view()
    view.on_status(_status(1, 1, 5.0, 20.0))
    assert view.command(Command.HOLD, None, "test") == {
        1: "holding in the air", 2: "holding in the air"
    }  # fmt: skip
    assert c1.held and c2.held and all(a["held"] for a in view.status()["aups"])
    assert view.command(Command.RESUME, 2, "test") == {2: "resumed"}
    assert c1.held and not c2.held
    view.command(Command.LAND, 1, "test")
    assert c1.divert_n_e_m == (5.0, 20.0)  # where it is
    view.command(Command.RETURN, 2, "test")
    assert c2.divert_n_e_m == (0.0, 0.0)  # its landing point
    with pytest.raises(InputError, match="sysid=9 is not an AUP of this flight"):
        view.command(Command.HOLD, 9, "test")
    listed = [e for e in view.events_since(0, 100) if e["event"] == "command"]
    assert [e["command"] for e in listed] == ["hold", "resume", "land", "return"]
    assert math.isfinite(listed[0]["t_s"])
