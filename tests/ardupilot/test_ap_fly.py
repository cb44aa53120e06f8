"""`haucs fly` on ArduCopter SITL, from the moment the autopilot boots to disarmed on the ground:
the sliding-mode loop and AUTO, sampling by landing on the water, a radio cut mid-flight."""

from __future__ import annotations

import asyncio
import math
from pathlib import Path
from typing import Any

import pytest

from gcs.cli.main import main
from gcs.flight.fly import FlightControl, FlightResult, FlySettings, fly, fly_fleet
from gcs.flight.report import flight_metrics
from gcs.link.endpoint import MavlinkLink
from gcs.planfile.read import load_fly_plans
from tests.ardupilot.conftest import SPEEDUP, StartSitl
from tests.support.ponds import plan_farm, plan_pond, ring
from tests.support.radio import CuttableRadio

HOME = (27.535, -80.352)
# From the east, across the lines, at full strength at every height (SIM_WIND_T 1; the default
# fades it to a sixth at 10 m).
WIND = {"SIM_WIND_SPD": 3.0, "SIM_WIND_DIR": 90.0, "SIM_WIND_T": 1.0}
# Sampling by landing in AUTO (ArduCopter: carry on after a mission landing; no auto-disarm
# during the dwell); the GCS failsafe on (RTL), as a field AUP has it.
SAMPLING = {"MIS_OPTIONS": 4.0, "DISARM_DELAY": 0.0}
GCS_FAILSAFE = {"FS_GCS_ENABLE": 1.0, "FS_GCS_TIMEOUT": 5.0}
WALL_LIMIT_S = 240.0
ACCURACY_SPEEDUP = 5.0


def _fly(url: str, plan_path: Path, *, speedup: float = SPEEDUP, **settings: Any) -> FlightResult:
    async def run() -> FlightResult:
        async with MavlinkLink(url, time_scale=speedup) as link:
            (r,) = await fly_fleet(link, load_fly_plans(plan_path), FlySettings(**settings))
            return r

    return asyncio.run(asyncio.wait_for(run(), WALL_LIMIT_S))


def _texts(r: FlightResult) -> list[str]:
    return [n.text for n in r.notices]


def _landed_well(r: FlightResult) -> dict[str, Any]:
    m = flight_metrics(r)
    print(
        r.controller,
        r.outcome,
        m["waypoints_reached"],
        "/",
        m["waypoints_total"],
        "RMS",
        m["rms_cross_track_m"],
        "max",
        m["max_cross_track_m"],
        "flight",
        m["flight_time_s"],
        "late",
        r.setpoints_late,
        "/",
        r.setpoints_sent,
        "gap",
        round(r.max_setpoint_gap_s, 3),
    )
    assert r.outcome == "landed", (r.outcome, r.message, _texts(r)[-8:])
    assert m["waypoints_reached"] == m["waypoints_total"]
    assert any(t.startswith("landed") for t in _texts(r))
    return m


@pytest.mark.slow
@pytest.mark.parametrize("controller", ["smc", "auto"])
def test_fly_from_boot_to_disarmed(start_sitl: StartSitl, tmp_path: Path, controller: str) -> None:
    # The sliding-mode loop runs here, not on board: at 10 times real time it needs 10 times the
    # CPU, and a clean-clone CI run failed this test twice (0.26 and 0.48 m RMS, 1.4 and 3.1 m
    # max; it passed alone and beside two CPU hogs, 158 of 2,348 setpoints late there). Its
    # accuracy is measured at 5 times (0 late beside nothing). AUTO flies on board.
    speedup = ACCURACY_SPEEDUP if controller == "smc" else SPEEDUP
    sitl = start_sitl(*HOME, params=WIND, speedup=speedup)
    plan = plan_pond(tmp_path, HOME, 60, 40, "--flavour", "ardupilot")
    r = _fly(sitl.endpoint, plan, speedup=speedup, controller=controller)
    texts = _texts(r)
    # It booted a moment ago: arming was refused with its reasons until the EKF had settled.
    assert any(t.startswith("not armable yet") for t in texts), texts[:10]
    assert any(t.startswith("vehicle: PreArm:") or t.startswith("vehicle: Arm:") for t in texts), (
        texts[:10]
    )
    m = _landed_well(r)
    if controller == "smc":
        # position setpoints with the lean governor (docs/tracking.md). Corners count here
        # (distance to the polyline): measured 0.20-0.22 m RMS, 0.64-0.75 m max, AUTO 0.12 m.
        assert any(
            "position setpoints, pace kept 2 deg below the 30 deg tilt limit" in t for t in texts
        ), texts
        assert m["rms_cross_track_m"] < 0.3 and m["max_cross_track_m"] < 1.0, (
            m,
            f"{r.setpoints_late} of {r.setpoints_sent} setpoints late",
        )
    assert sitl.alive()  # nothing we sent hurt it


@pytest.mark.slow
def test_the_cli_flies_it_too(
    start_sitl: StartSitl, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    sitl = start_sitl(*HOME)
    plan = plan_pond(tmp_path, HOME, 30, 20, "--flavour", "ardupilot")
    capsys.readouterr()
    code = main(
        ["fly", str(plan), "--connect", sitl.endpoint, "--speedup", f"{SPEEDUP:g}", "--yes"]
    )
    out = capsys.readouterr()
    assert code == 0, out.err
    assert "landed" in out.out


@pytest.mark.slow
@pytest.mark.parametrize(
    ("controller", "sample"), [("smc", "land"), ("auto", "land"), ("smc", "hover")]
)
def test_sampling_on_the_water_or_hovering_and_on_again(
    start_sitl: StartSitl, tmp_path: Path, controller: str, sample: str
) -> None:
    sitl = start_sitl(*HOME, params=SAMPLING)
    plan = plan_pond(
        tmp_path,
        HOME,
        60,
        40,
        "--flavour",
        "ardupilot",
        "--mode",
        "sampling",
        "--sample",
        sample,
        "--dwell-s",
        "10",
        "--sample-alt-m",
        "1.5",
    )
    r = _fly(sitl.endpoint, plan, controller=controller)
    _landed_well(r)
    (taken,) = r.pond_samples
    print(
        f"{controller} {sample}: {taken.held_s:.1f} s in place, {taken.rms_error_m:.2f} m RMS "
        f"({taken.max_error_m:.2f} m max) from the point, altitude {taken.alt_m:.2f} m"
    )
    # AUTO's NAV_DELAY is timed by the vehicle from its own landing detection.
    assert taken.complete or (controller == "auto" and taken.held_s >= 9.0)
    assert taken.max_error_m < 1.0  # it settles over the point before it goes down
    if sample == "land":
        # It stood on the water mid-mission and flew on: the final landing came after.
        assert r.landed_t_s is not None and r.landed_t_s > taken.end_t_s
    else:
        assert abs(taken.alt_m - 1.5) < 0.3


@pytest.mark.slow
def test_a_pond_another_aup_sampled_meanwhile_is_passed_without_a_sample(
    start_sitl: StartSitl, tmp_path: Path
) -> None:
    """`FlightControl.skip_sample` (a distress call answered by another AUP, docs/farmbus.md)
    on the real autopilot: three ponds in a row; told while at the first not to sample the
    second, it samples the first and the third and flies over the second at its altitude."""
    sitl = start_sitl(*HOME, params=SAMPLING)
    lat0 = HOME[0] + 0.0003
    m_lon = 1 / (111_000 * math.cos(math.radians(lat0)))
    rings = [ring(lat0, HOME[1] + (20 + 60 * i) * m_lon, 40, 30) for i in range(3)]
    args = (
        "--flavour",
        "ardupilot",
        "--mode",
        "sampling",
        "--dwell-s",
        "5",
        "--sample-alt-m",
        "1.5",
    )
    plan_path = plan_farm(tmp_path, "3-ponds", rings, HOME, *args)
    (plan,) = load_fly_plans(plan_path)
    control = FlightControl()

    def on_status(st: Any) -> None:
        if st.phase == "sample":
            control.skip_sample(1)

    async def run() -> FlightResult:
        async with MavlinkLink(sitl.endpoint, time_scale=SPEEDUP) as link:
            return await fly(link, plan, FlySettings(), on_status=on_status, control=control)

    r = asyncio.run(asyncio.wait_for(run(), WALL_LIMIT_S))
    _landed_well(r)
    assert [p.index for p in r.pond_samples] == [0, 2]
    assert all(p.complete for p in r.pond_samples)
    assert any("sample way-point 2 skipped" in n.text for n in r.notices)
    over = [s for s in r.samples if math.dist((s.north_m, s.east_m), plan.waypoints_n_e_m[1]) < 3]
    lowest = min(s.alt_m for s in over)
    print(f"passed pond 2 no lower than {lowest:.2f} m (plan {plan.alt_m:g} m)")
    assert over and lowest > plan.alt_m - 1.0
    assert sitl.alive()


@pytest.mark.slow
def test_an_operator_hold_stops_it_in_the_air_and_resume_finishes_the_path(
    start_sitl: StartSitl, tmp_path: Path
) -> None:
    """The live map's Hold (`FlightControl.hold`, docs/livemap.md) on the real autopilot: a
    position target where the hold began, in a 3 m/s wind; then on along the path."""
    sitl = start_sitl(*HOME, params=WIND)
    plan = plan_pond(tmp_path, HOME, 60, 40, "--flavour", "ardupilot")
    control = FlightControl()
    marks: dict[str, float] = {}

    def on_status(st: Any) -> None:
        if st.phase != "track":
            return
        marks.setdefault("track", st.t_s)
        if "hold" not in marks and st.t_s >= marks["track"] + 8.0:
            marks["hold"] = st.t_s
            control.hold()
        if "hold" in marks and "resume" not in marks and st.t_s >= marks["hold"] + 20.0:
            marks["resume"] = st.t_s
            control.resume()

    async def run() -> FlightResult:
        async with MavlinkLink(sitl.endpoint, time_scale=SPEEDUP) as link:
            (r,) = await fly_fleet(
                link, load_fly_plans(plan), FlySettings(), on_status=on_status, controls=[control]
            )
            return r

    r = asyncio.run(asyncio.wait_for(run(), WALL_LIMIT_S))
    m = _landed_well(r)
    # ArduCopter brakes from 5 m/s with its own jerk limits: 6 m past the point, back on it
    # within 7 s, then still (measured: 0.4 m from the point, 0.03 m of spread).
    (at,) = [q for q in r.samples if q.t_s >= marks["hold"]][:1]
    during = [q for q in r.samples if marks["hold"] <= q.t_s <= marks["resume"]]
    settled = [q for q in during if q.t_s >= marks["hold"] + 8.0]
    assert len(settled) > 50

    def off_m(q: Any, p: Any) -> float:
        return math.hypot(q.north_m - p.north_m, q.east_m - p.east_m)

    overshoot = max(off_m(q, at) for q in during)
    spread = max(off_m(q, settled[0]) for q in settled)
    print(
        f"hold: overshoot {overshoot:.2f} m, settled {off_m(settled[-1], at):.2f} m from the "
        f"point, spread {spread:.2f} m; path RMS {m['rms_cross_track_m']}"
    )
    assert overshoot < 10.0 and off_m(settled[-1], at) < 1.0 and spread < 0.3
    texts = _texts(r)
    assert (
        any(t.startswith("holding at") for t in texts)
        and "hold released: on along the path" in texts
    )
    assert sitl.alive()


@pytest.mark.slow
def test_a_retask_ends_the_flight_in_the_air_and_the_next_takes_over_there(
    start_sitl: StartSitl, tmp_path: Path
) -> None:
    """A distress call's re-task (`FlightControl.retask`, docs/farmbus.md) on the real
    autopilot: the flight leaves its path in the air, holding; the next flight, another plan,
    takes the vehicle over up there (no landing between) and lands it."""
    sitl = start_sitl(*HOME, params=WIND)
    first = plan_pond(tmp_path / "a", HOME, 60, 40, "--flavour", "ardupilot")
    second = plan_pond(tmp_path / "b", HOME, 30, 20, "--flavour", "ardupilot")
    control = FlightControl()

    def on_status(st: Any) -> None:
        if st.phase == "track" and st.waypoints_done >= 2:
            control.retask()

    async def run() -> tuple[FlightResult, FlightResult]:
        async with MavlinkLink(sitl.endpoint, time_scale=SPEEDUP) as link:
            (r1,) = await fly_fleet(
                link, load_fly_plans(first), FlySettings(), on_status=on_status, controls=[control]
            )
            (r2,) = await fly_fleet(link, load_fly_plans(second), FlySettings())
            return r1, r2

    r1, r2 = asyncio.run(asyncio.wait_for(run(), WALL_LIMIT_S))
    assert r1.outcome == "retasked", (r1.message, _texts(r1)[-6:])
    assert 2 <= len(r1.events) < len(r1.waypoints_n_e_m)
    assert any(t.startswith("already in the air") for t in _texts(r2)), _texts(r2)[:6]
    assert r2.samples[0].alt_m > 5.0  # still up there: no landing between the two flights
    _landed_well(r2)
    assert sitl.alive()


@pytest.mark.slow
def test_a_radio_cut_mid_flight_lets_the_failsafe_act_then_fly_resumes(
    start_sitl: StartSitl, tmp_path: Path
) -> None:
    sitl = start_sitl(*HOME, params=GCS_FAILSAFE)
    plan = plan_pond(tmp_path, HOME, 60, 40, "--flavour", "ardupilot")
    host, port = sitl.endpoint.removeprefix("tcp:").rsplit(":", 1)

    async def run() -> tuple[FlightResult, int]:
        async with (
            CuttableRadio(host, int(port)) as radio,
            MavlinkLink(radio.url, time_scale=SPEEDUP) as link,
        ):
            modes: list[int] = []
            link.core.add_listener(
                lambda m, _t: (
                    modes.append(int(m.custom_mode)) if m.get_type() == "HEARTBEAT" else None
                ),
                1,
            )

            def on_status(st: Any) -> None:
                if st.phase == "track" and not radio.cuts:
                    radio.cut(st.t_s + 10.0, 9.0)  # 10 s into tracking, for 9 s

            (r,) = await fly_fleet(link, load_fly_plans(plan), FlySettings(), on_status=on_status)
            flown = [m for i, m in enumerate(modes) if i == 0 or m != modes[i - 1]]
            print("modes", flown, "dropped", radio.dropped_bytes, "bytes")
            assert 6 in flown[flown.index(4) :]  # RTL: its own GCS failsafe acted
            return r, radio.dropped_bytes

    r, dropped = asyncio.run(asyncio.wait_for(run(), WALL_LIMIT_S))
    assert dropped > 0
    texts = _texts(r)
    assert any("link lost" in t for t in texts) and any("link recovered" in t for t in texts)
    _landed_well(r)


@pytest.mark.slow
def test_an_autopilot_that_dies_mid_flight_is_reported_as_closing_the_link(
    start_sitl: StartSitl, tmp_path: Path
) -> None:
    sitl = start_sitl(*HOME)
    plan = plan_pond(tmp_path, HOME, 60, 40, "--flavour", "ardupilot")

    async def run() -> FlightResult:
        async with MavlinkLink(sitl.endpoint, time_scale=SPEEDUP) as link:

            def on_status(st: Any) -> None:
                if st.phase == "track" and st.waypoints_done >= 2:
                    sitl.kill()  # the process dies: its TCP port closes

            (r,) = await fly_fleet(link, load_fly_plans(plan), FlySettings(), on_status=on_status)
            return r

    r = asyncio.run(asyncio.wait_for(run(), WALL_LIMIT_S))
    assert r.outcome == "link-lost", (r.outcome, r.message)
    assert "vehicle 1 closed the link (crashed or rebooted?)" in r.message
