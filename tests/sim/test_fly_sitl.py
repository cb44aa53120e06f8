"""`haucs fly` / gcs.flight.fly against the simulator (a child process) over UDP on 127.0.0.1.

Sim time runs SPEEDUP times faster than wall time; the loop runs on the vehicle's timestamps and
the link's timers on the same scale, so the flight is the one a real vehicle would fly. Every run
is bounded by WALL_LIMIT_S; nothing sleeps to wait for a state (one test stalls the event loop
on purpose, for a span of the vehicle's time read on a socket of its own: that is the fault it
injects).

Gusts: the simulator's gusts are an unbounded Gauss-Markov process; sigma 2 m/s with 5 s
correlation exceeds what any law holds to 2 m (the issue's bound assumes |dw| < K2). These tests
use sigma 0.8 m/s, tau 2 s (GUST below) on top of an 8 m/s mean wind.
"""

from __future__ import annotations

import asyncio
import itertools
import json
import math
import socket
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from gcs.cli.main import main
from gcs.core.errors import InputError
from gcs.flight.fly import FlightControl, FlightResult, FlySettings, FlyStatus, fly, fly_fleet
from gcs.flight.report import flight_metrics, write_report
from gcs.link.endpoint import MavlinkLink
from gcs.planfile.read import FlyPlan, load_fly_plans
from sitl_harness.process import vehicle_args
from tests.conftest import read_tlog
from tests.support.ponds import plan_farm, plan_pond
from tests.support.ponds import ring as _ring
from tests.support.sim_process import LOCKSTEP, SimProcess, free_udp_port

SPEEDUP = 20.0
HOME = (27.535, -80.352)
WALL_LIMIT_S = 90.0
GUST = ("--gust-m-s", "0.8", "--gust-tau-s", "2")
RATE_HZ = 25


def _plan(tmp_path: Path, stem: str, rings: list[list[list[float]]], *plan_args: str) -> Path:
    return plan_farm(tmp_path, stem, rings, HOME, *plan_args)


def _pond(tmp_path: Path, width_e_m: float, height_n_m: float, *plan_args: str) -> Path:
    return plan_pond(tmp_path, HOME, width_e_m, height_n_m, *plan_args)


@pytest.fixture
def sim_factory(tmp_path: Path) -> Iterator[Callable[..., tuple[SimProcess, int]]]:
    sims: list[SimProcess] = []

    def make(*args: str, speedup: float = SPEEDUP) -> tuple[SimProcess, int]:
        port = free_udp_port()
        sims.append(
            SimProcess(
                *vehicle_args(HOME, port, speedup),
                "--gcs-loss-action",
                "none",
                "--position-rate-hz",
                str(RATE_HZ),
                "--seed",
                "7",
                *LOCKSTEP,
                *args,
                cwd=tmp_path,
            )
        )
        return sims[-1], port

    yield make
    for sim in sims:
        sim.stop()


def _run(coro: Any) -> Any:
    async def bounded() -> Any:
        return await asyncio.wait_for(coro, WALL_LIMIT_S)

    return asyncio.run(bounded())


async def _fly(
    port: int,
    plans: list[FlyPlan],
    settings: list[FlySettings],
    on_status: Callable[[FlyStatus], None] | None = None,
    speedup: float = SPEEDUP,
) -> tuple[FlightResult, ...]:
    async with MavlinkLink(f"udpin:127.0.0.1:{port}", time_scale=speedup) as link:
        return await fly_fleet(link, plans, settings, on_status=on_status)


def _block_until_vehicle_s(sim: SimProcess, sysid: int, until_s: float) -> None:
    """Block the whole process (its event loop with it) until vehicle `sysid`'s clock reads
    `until_s`: the `time_boot_ms` of what the vehicle streams to a socket of our own, made one
    of its peers by a heartbeat that is not a GCS's (so it changes nothing the vehicle does)."""
    mav = mavlink2.MAVLink(None, srcSystem=191, srcComponent=mavlink2.MAV_COMP_ID_ONBOARD_COMPUTER)
    mav.robust_parsing = True
    hello = mavlink2.MAVLink_heartbeat_message(
        mavlink2.MAV_TYPE_ONBOARD_CONTROLLER, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3
    ).pack(mav)
    deadline = time.monotonic() + WALL_LIMIT_S
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        sock.settimeout(0.05)
        sock.sendto(hello, sim.vehicles[sysid])
        while True:
            assert time.monotonic() < deadline, f"vehicle time {until_s} s not reached"
            try:
                data = sock.recv(65535)
            except TimeoutError:
                sock.sendto(hello, sim.vehicles[sysid])
                continue
            for m in mav.parse_buffer(data) or []:
                boot_ms = getattr(m, "time_boot_ms", None)
                if m.get_srcSystem() == sysid and boot_ms is not None and boot_ms >= until_s * 1e3:
                    return


def _radio_outage(link: MavlinkLink) -> list[float]:
    """A radio outage at the ground station: `link` neither hears nor sends while its clock is
    within the returned window, ``[start, end]`` once the test fills it in (empty: none yet)."""
    core = link.core
    window: list[float] = []
    receive, send_bytes = core.receive, core._send_bytes

    def cut() -> bool:
        return bool(window) and window[0] <= link.clock() < window[1]

    core.receive = lambda data, addr, now: [] if cut() else receive(data, addr, now)
    core._send_bytes = lambda data, addr: None if cut() else send_bytes(data, addr)
    return window


def _main_seq(plan: FlyPlan, k: int) -> int:
    """Mission seq of the k-th (1-based) main way-point."""
    mains = [s for s, kind in zip(plan.seqs, plan.kinds, strict=True) if kind == "main"]
    return mains[k - 1]


# ---- tracking in wind, through the CLI ---------------------------------------------------------


@pytest.mark.parametrize(
    ("wind_n", "wind_e"),
    [(0.0, 8.0), (-5.657, -5.657)],
    ids=["8-towards-east", "8-towards-south-west"],
)
def test_smc_holds_the_lines_in_wind_and_gusts(
    tmp_path: Path,
    sim_factory: Callable[..., tuple[SimProcess, int]],
    capsys: pytest.CaptureFixture[str],
    wind_n: float,
    wind_e: float,
) -> None:
    plan_path = _pond(tmp_path, 60, 40)
    _, port = sim_factory("--wind-n-m-s", str(wind_n), "--wind-e-m-s", str(wind_e), *GUST)
    report = tmp_path / "report"
    capsys.readouterr()  # the plan's own output
    t0 = time.monotonic()
    code = main(
        [
            "fly",
            str(plan_path),
            "--connect",
            f"udpin:127.0.0.1:{port}",
            "--speedup",
            str(SPEEDUP),
            "--rate-hz",
            str(RATE_HZ),
            "--report",
            str(report),
            "--json",
            "--yes",
        ]
    )  # --yes: `pytest -s` at a terminal must not stop to ask
    wall_s = time.monotonic() - t0
    out = capsys.readouterr()
    assert code == 0, out.err
    doc = json.loads(out.out)
    assert doc["ok"] is True
    m = doc["aups"][0]
    print(
        f"wind ({wind_n}, {wind_e}) gust 0.8/2s: rms {m['rms_cross_track_m']} m max "
        f"{m['max_cross_track_m']} m wind est ({m['wind_estimate_n_m_s']}, "
        f"{m['wind_estimate_e_m_s']}) flight {m['flight_time_s']} s wall {wall_s:.1f} s "
        f"late {m['setpoints_late']}/{m['setpoints_sent']}"
    )
    assert m["rms_cross_track_m"] < 0.5
    assert m["max_cross_track_m"] < 2.0
    assert abs(m["wind_estimate_n_m_s"] - wind_n) < 0.5
    assert abs(m["wind_estimate_e_m_s"] - wind_e) < 0.5
    assert m["waypoints_reached"] == m["waypoints_total"] > 10
    assert m["in_order"] is True
    on_disk = json.loads((report / "metrics.json").read_text())
    assert on_disk["aups"][0]["rms_cross_track_m"] == m["rms_cross_track_m"]
    for name in ("aup-1-path.png", "aup-1-errors.png"):
        assert (report / name).stat().st_size > 10_000


# ---- ArduPilot ------------------------------------------------------------------------------


def test_ardupilot_guided_flight_lands_with_every_main_waypoint_in_order(
    tmp_path: Path, sim_factory: Callable[..., tuple[SimProcess, int]]
) -> None:
    plan = load_fly_plans(_pond(tmp_path, 40, 20, "--flavour", "ardupilot"))[0]
    assert plan.flavour == "ardupilot"
    _, port = sim_factory("--flavour", "ardupilot", "--wind-e-m-s", "2")

    async def scenario() -> tuple[FlightResult, list[int], int, int]:
        async with MavlinkLink(f"udpin:127.0.0.1:{port}", time_scale=SPEEDUP) as link:
            modes: list[int] = []
            link.core.add_listener(
                lambda m, _t: (
                    modes.append(int(m.custom_mode)) if m.get_type() == "HEARTBEAT" else None
                ),
                1,
            )
            listeners_before = len(link.core._event_listeners)
            (r,) = await fly_fleet(link, [plan], FlySettings(position_rate_hz=RATE_HZ))
            return r, modes, listeners_before, len(link.core._event_listeners)

    r, modes, listeners_before, listeners_after = _run(scenario())
    assert r.ok, (r.outcome, r.message)
    assert r.flavour == "ardupilot"
    assert listeners_after == listeners_before  # the flight took its event listener away
    # ArduCopter GUIDED (4) for take-off and tracking, then LAND (9); nothing in between.
    flown = [m for i, m in enumerate(modes) if i == 0 or m != modes[i - 1]]
    assert 4 in flown and flown[flown.index(4) :] == [4, 9], flown
    mains = [i for i, kind in enumerate(plan.kinds) if kind == "main"]
    reached = [e.index for e in r.events if e.reached and plan.kinds[e.index] == "main"]
    assert reached == mains, (reached, mains)
    assert [e.index for e in r.events] == sorted(e.index for e in r.events)
    m = flight_metrics(r)
    print(
        f"ardupilot: rms {m['rms_cross_track_m']} m, {m['waypoints_reached']}/"
        f"{m['waypoints_total']} way-points, flight {m['flight_time_s']} s, modes {flown}"
    )
    assert m["in_order"] is True
    assert m["waypoints_reached"] == m["waypoints_total"]


# ---- the paper's drifts ------------------------------------------------------------------------


@pytest.mark.slow
def test_drift_15m_at_main_waypoints_4_and_10_is_recovered(
    tmp_path: Path, sim_factory: Callable[..., tuple[SimProcess, int]]
) -> None:
    plan = load_fly_plans(_pond(tmp_path, 60, 60))[0]
    # In offboard the simulator fires a drift when the vehicle first comes within its acceptance
    # radius of that mission item, so the mission is uploaded (upload=True) for it to know.
    seq4, seq10 = _main_seq(plan, 4), _main_seq(plan, 10)
    # At half the usual speed-up: the upload and the pushes leave less slack for a busy machine.
    _, port = sim_factory(
        "--wind-e-m-s",
        "5",
        *GUST,
        "--drift",
        f"{seq4}:15:180",
        "--drift",
        f"{seq10}:15:0",
        speedup=10.0,
    )
    (r,) = _run(
        _fly(port, [plan], [FlySettings(position_rate_hz=RATE_HZ, upload=True)], speedup=10.0)
    )
    m = flight_metrics(r)
    print("drift recoveries:", m["recoveries"], "rms", m["rms_cross_track_m"])
    assert r.ok, r.message
    assert len(m["recoveries"]) == 2
    for rec in m["recoveries"]:
        # Really blown off: the push is 15 m in 2 s, the law fights it at up to v_max meanwhile.
        assert rec["peak_m"] > 5.0
        assert rec["back_within_1m_s"] is not None and rec["back_within_1m_s"] < 20.0
    assert m["waypoints_reached"] == m["waypoints_total"]
    assert [e.index for e in r.events] == list(range(m["waypoints_total"]))
    assert all(e.reached for e in r.events)  # none skipped (missed) on the way back
    write_report(tmp_path / "drift-report", [r])


# ---- side by side ------------------------------------------------------------------------------


@pytest.mark.slow
def test_adaptive_smc_has_the_lowest_rms_in_cross_wind(
    tmp_path: Path, sim_factory: Callable[..., tuple[SimProcess, int]]
) -> None:
    plan = load_fly_plans(_pond(tmp_path, 60, 40))[0]
    controllers = ("smc", "smc-fixed", "p", "auto")
    # Lines run east-west; 8 m/s towards the north is a pure cross wind. Four vehicles at the
    # same home in the same run: the same mean wind (gusts are seeded per vehicle).
    # Four loops at 25 Hz: a lower speed-up, so that neither process falls behind on 2 cores.
    speedup = 8.0
    _, port = sim_factory(
        "--vehicles", "4", "--home-spacing-m", "0", "--wind-n-m-s", "8", *GUST, speedup=speedup
    )
    plans = [plan.with_sysid(i + 1) for i in range(4)]
    # p and smc-fixed have no wind compensation: a standing error, and the reference waits at
    # way-points; their flights are bounded (they end "failed" on the timeout, their error on
    # the lines flown so far is still measured).
    settings = [
        FlySettings(controller=c, position_rate_hz=RATE_HZ, flight_timeout_s=240.0)
        for c in controllers
    ]
    results = _run(_fly(port, plans, settings, speedup=speedup))
    rows = [flight_metrics(r) for r in results]
    print("\n| controller | RMS cross-track (m) | max (m) | way-points | flight (s) | outcome |")
    print("|---|---|---|---|---|---|")
    for m in rows:
        print(
            f"| {m['controller']} | {m['rms_cross_track_m']} | {m['max_cross_track_m']} | "
            f"{m['waypoints_reached']}/{m['waypoints_total']} | {m['flight_time_s']} | "
            f"{m['outcome']} |"
        )
    rms = {m["controller"]: m["rms_cross_track_m"] for m in rows}
    assert results[0].ok and results[3].ok
    assert all(v is not None for v in rms.values()), rms
    assert rms["smc"] == min(rms.values()), rms
    assert rms["smc"] < 0.5


# ---- failures ----------------------------------------------------------------------------------


def _mains_in_order(plan: FlyPlan, r: FlightResult) -> list[int]:
    """Indices of the main way-points the flight reached, in the order it reached them."""
    return [e.index for e in r.events if e.reached and plan.kinds[e.index] == "main"]


def _read_in_bursts(link: MavlinkLink, per_read: int) -> list[float]:
    """Deliver what the vehicle sends `per_read` datagrams at a time, as one read (what a
    starved ground station finds waiting on a TCP or serial link); returns the vehicle time of
    every GLOBAL_POSITION_INT delivered."""
    core = link.core
    receive = core.receive
    held: list[bytes] = []
    stamps: list[float] = []

    def bursty(data: bytes, addr: Any, now: float) -> list[Any]:
        held.append(data)
        if len(held) < per_read:
            return []
        chunk = b"".join(held)
        held.clear()
        msgs = receive(chunk, addr, now)
        stamps.extend(
            m.time_boot_ms / 1000.0 for m in msgs if m.get_type() == "GLOBAL_POSITION_INT"
        )
        return msgs

    core.receive = bursty  # type: ignore[method-assign]
    return stamps


def test_a_backlog_of_positions_is_answered_once_from_the_freshest(
    tmp_path: Path, sim_factory: Callable[..., tuple[SimProcess, int]]
) -> None:
    plan = load_fly_plans(_pond(tmp_path, 40, 20))[0]
    _, port = sim_factory("--wind-e-m-s", "3")

    async def scenario() -> tuple[FlightResult, list[float]]:
        async with MavlinkLink(f"udpin:127.0.0.1:{port}", time_scale=SPEEDUP) as link:
            stamps = _read_in_bursts(link, 6)
            (r,) = await fly_fleet(link, [plan], FlySettings(position_rate_hz=RATE_HZ))
            return r, stamps

    r, stamps = _run(scenario())
    assert r.outcome == "landed", (r.outcome, r.message)
    tracked = [s.t_s for s in r.samples if s.phase == "track"]
    during = [t for t in stamps if tracked[0] <= t <= tracked[-1]]
    print(f"{len(during)} positions while tracking, {len(tracked)} answered")
    # Each read holds about 2 positions (with the attitude, heartbeats and the rest): the law
    # ran once per read, on the newest (the old loop answered every one).
    assert len(tracked) < 0.6 * len(during)
    assert set(tracked) <= set(during)
    assert len(_mains_in_order(plan, r)) == plan.kinds.count("main")


@pytest.mark.parametrize("resume", [True, False], ids=["resumes", "stops"])
def test_stalled_loop_trips_the_vehicle_failsafe_and_is_reported(
    tmp_path: Path, sim_factory: Callable[..., tuple[SimProcess, int]], resume: bool
) -> None:
    plan = load_fly_plans(_pond(tmp_path, 60, 40))[0]
    sim, port = sim_factory("--wind-e-m-s", "3")
    stalled: list[float] = []

    def on_status(st: FlyStatus) -> None:
        # The whole process pauses (the event loop blocks) for 2 s of vehicle time.
        if st.phase == "track" and st.t_s > 15.0 and not stalled:
            stalled.append(st.t_s)
            _block_until_vehicle_s(sim, plan.sysid, st.t_s + 2.0)

    settings = FlySettings(position_rate_hz=RATE_HZ, resume=resume)
    (r,) = _run(_fly(port, [plan], [settings], on_status))
    assert stalled
    hold = next(n for n in r.notices if "Offboard lost" in n.text)
    # The last setpoint before the stall answered the position stamped stalled[0] (the status
    # callback runs after the send); the hold is stamped with the last position before the
    # vehicle's STATUSTEXT, so within one period of when it happened.
    gap_s = hold.t_s - stalled[0]
    print(f"vehicle held {gap_s:.2f} s after the last setpoint")
    assert 1.0 - 1.0 / RATE_HZ <= gap_s <= 1.0 + 2.0 / RATE_HZ
    failsafe = next(n for n in r.notices if "failsafe acted" in n.text)
    assert "setpoint gap" in failsafe.text
    if resume:
        assert r.outcome == "landed", (r.outcome, r.message)
        assert any("resuming" in n.text for n in r.notices)
        n_main = plan.kinds.count("main")
        assert _mains_in_order(plan, r) == sorted(_mains_in_order(plan, r))
        assert len(_mains_in_order(plan, r)) == n_main
    else:
        assert r.outcome == "failsafe", (r.outcome, r.message)
        assert "setpoint gap" in r.message
        assert r.samples[-1].t_s < hold.t_s + 1.0  # commanding stopped on return


@pytest.mark.parametrize("outage_s", [1.8, 8.0], ids=["short", "long-rtl"])
def test_link_outage_lets_the_failsafe_act_then_resumes_the_path(
    tmp_path: Path, sim_factory: Callable[..., tuple[SimProcess, int]], outage_s: float
) -> None:
    """A radio outage at the ground station (both directions) of `outage_s` vehicle seconds,
    in 3 m/s cross wind: the vehicle holds after 1 s without setpoints. Short: with the last
    heartbeat up to 1 s before it, still shorter than the link's 3 s loss detection, so found by
    the heartbeat and position gaps. Long: the link declares the vehicle
    lost after 3 s, and it goes RTL after 5 s without our heartbeat. When the link is back the
    loop takes it back to OFFBOARD and flies on, skipping no way-point."""
    plan = load_fly_plans(_pond(tmp_path, 60, 40))[0]
    _, port = sim_factory(
        "--wind-e-m-s", "3", "--gcs-loss-action", "rtl", "--gcs-loss-timeout-s", "5"
    )

    async def scenario() -> tuple[FlightResult, float]:
        async with MavlinkLink(f"udpin:127.0.0.1:{port}", time_scale=SPEEDUP) as link:
            window = _radio_outage(link)

            def on_status(st: FlyStatus) -> None:
                if st.phase == "track" and st.t_s > 15.0 and not window:
                    window.extend((link.clock(), link.clock() + outage_s))

            (r,) = await fly_fleet(
                link, [plan], FlySettings(position_rate_hz=RATE_HZ), on_status=on_status
            )
            assert window
            return r, window[1]

    r, _end = _run(scenario())
    texts = [n.text for n in r.notices]
    print("\n".join(f"{n.t_s:7.2f} {n.text}" for n in r.notices))
    assert r.outcome == "landed", (r.outcome, r.message)
    assert any("link lost" in t for t in texts) == (outage_s > 3.0)
    failsafe = next(t for t in texts if "failsafe acted" in t)
    assert ("link loss" if outage_s > 3.0 else "link outage") in failsafe
    assert not any("operator" in t for t in texts)
    resumed = next(n for n in r.notices if "resuming" in n.text)
    mains = _mains_in_order(plan, r)
    assert mains == sorted(mains) and len(mains) == plan.kinds.count("main")
    # Back on the path: within 1 m of the line, some time after the resume (reported).
    after = [smp for smp in r.samples if smp.phase == "track" and smp.t_s > resumed.t_s]
    back = next(smp.t_s for smp in after if abs(smp.cross_track_m) < 1.0)
    print(
        f"outage {outage_s:g} s: back within 1 m of the path {back - resumed.t_s:.2f} s "
        "after the resume"
    )
    assert back - resumed.t_s < 15.0


def test_pilot_mode_change_stops_commanding(
    tmp_path: Path, sim_factory: Callable[..., tuple[SimProcess, int]]
) -> None:
    plan = load_fly_plans(_pond(tmp_path, 60, 40))[0]
    sim, port = sim_factory()
    host, vport = sim.vehicles[1]

    async def scenario() -> FlightResult:
        async with MavlinkLink(f"udpout:{host}:{vport}", time_scale=SPEEDUP) as pilot:
            sent: list[float] = []

            def on_status(st: FlyStatus) -> None:
                if st.phase == "track" and st.t_s > 12.0 and not sent:
                    sent.append(st.t_s)  # a second GCS switches to POSCTL (3, 0)
                    pilot.send(
                        mavlink2.MAVLink_command_long_message(
                            1, 1, mavlink2.MAV_CMD_DO_SET_MODE, 0, 1.0, 3.0, 0.0, 0, 0, 0, 0
                        )
                    )

            (r,) = await _fly(port, [plan], [FlySettings(position_rate_hz=RATE_HZ)], on_status)
            return r

    r = _run(scenario())
    assert r.outcome == "operator", (r.outcome, r.message)
    assert "operator has taken over" in r.message
    assert not r.ok


def test_cancel_holds_then_lands(
    tmp_path: Path, sim_factory: Callable[..., tuple[SimProcess, int]]
) -> None:
    plan = load_fly_plans(_pond(tmp_path, 60, 40))[0]
    _, port = sim_factory()

    async def scenario() -> tuple[MavlinkLink, list[int]]:
        async with MavlinkLink(f"udpin:127.0.0.1:{port}", time_scale=SPEEDUP) as link:
            tracking = asyncio.Event()

            def on_status(st: FlyStatus) -> None:
                if st.phase == "track" and st.t_s > 12.0:
                    tracking.set()

            task = asyncio.create_task(
                fly(link, plan, FlySettings(position_rate_hz=RATE_HZ), on_status=on_status)
            )
            await asyncio.wait_for(tracking.wait(), 30.0)
            modes: list[int] = []
            link.core.add_listener(
                lambda m, _t: (
                    modes.append(int(m.custom_mode)) if m.get_type() == "HEARTBEAT" else None
                ),
                1,
            )
            task.cancel()
            with pytest.raises(asyncio.CancelledError):
                await task
            return link, modes

    link, modes = _run(scenario())
    sent = link.counters.sent_by_type
    assert sent.get("COMMAND_LONG", 0) > 0
    # AUTO.LOITER (4, 3) then AUTO.LAND (4, 6), in that order.
    loiter, land = (4 << 16) | (3 << 24), (4 << 16) | (6 << 24)
    assert loiter in modes and land in modes
    assert modes.index(loiter) < modes.index(land)


# ---- pond sampling -----------------------------------------------------------------------------

DWELL_S = 10.0
SAMPLE_ALT_M = 1.5
CROSS_WIND = ("--wind-n-m-s", "5", *GUST)  # the ponds are in a row west to east


def _three_ponds(tmp_path: Path, *plan_args: str) -> FlyPlan:
    """Three 40 x 30 m ponds in a row, 20 m apart, planned for sampling (10 s, 1.5 m)."""
    lat0 = HOME[0] + 0.0002
    m_lon = 1 / (111_000 * math.cos(math.radians(lat0)))
    rings = [_ring(lat0, HOME[1] + (20 + 60 * i) * m_lon, 40, 30) for i in range(3)]
    (plan,) = load_fly_plans(
        _plan(
            tmp_path,
            "3-ponds",
            rings,
            "--mode",
            "sampling",
            "--dwell-s",
            str(DWELL_S),
            "--sample-alt-m",
            str(SAMPLE_ALT_M),
            *plan_args,
        )
    )
    assert plan.kinds == ("sample",) * 3
    return plan


def _held_s(plan: FlyPlan, r: FlightResult, index: int) -> float:
    """Vehicle time the log shows within 0.5 m horizontally and 0.3 m vertically of sample
    point ``index`` at its sample altitude (the time between consecutive positions there)."""
    n, e = plan.waypoints_n_e_m[index]
    held = 0.0
    for a, b in itertools.pairwise(r.samples):
        if (
            a.phase == b.phase == "sample"
            and math.hypot(b.north_m - n, b.east_m - e) <= 0.5
            and abs(b.alt_m - plan.sample_alt_m) <= 0.3
        ):
            held += b.t_s - a.t_s
    return held


def _check_samples(plan: FlyPlan, r: FlightResult) -> None:
    """Every sample way-point sampled once, in order, each held for the dwell."""
    assert r.outcome == "landed" and r.landed_t_s is not None, (r.outcome, r.message)
    assert [p.index for p in r.pond_samples] == [0, 1, 2]
    assert all(p.complete for p in r.pond_samples)
    for p in r.pond_samples:
        held = _held_s(plan, r, p.index)
        print(
            f"pond {p.index + 1}: {held:.2f} s held in the log ({p.held_s:.2f} s counted), "
            f"dwell {p.dwell_start_t_s - p.start_t_s:.1f} s after arrival, whole sample "
            f"{p.end_t_s - p.start_t_s:.1f} s, alt {p.alt_m:.2f} m (max off "
            f"{p.max_alt_error_m:.2f} m), horizontal {p.rms_error_m:.2f} m RMS "
            f"{p.max_error_m:.2f} m max"
        )
        assert held >= DWELL_S - 1.0 / RATE_HZ
    m = flight_metrics(r)
    assert (m["samples_done"], m["samples_total"]) == (3, 3)
    assert m["waypoints_reached"] == m["waypoints_total"] == 3 and m["in_order"] is True


def test_hover_samples_every_pond_in_order_in_cross_wind(
    tmp_path: Path, sim_factory: Callable[..., tuple[SimProcess, int]]
) -> None:
    plan = _three_ponds(tmp_path)
    assert (plan.sample, plan.sample_alt_m, plan.dwell_s, plan.climb_m_s) == (
        "hover",
        SAMPLE_ALT_M,
        DWELL_S,
        1.5,
    )
    _, port = sim_factory(*CROSS_WIND)
    statuses: list[FlyStatus] = []

    async def scenario() -> tuple[FlightResult, dict[str, int]]:
        async with MavlinkLink(f"udpin:127.0.0.1:{port}", time_scale=SPEEDUP) as link:
            (r,) = await fly_fleet(
                link, [plan], FlySettings(position_rate_hz=RATE_HZ), on_status=statuses.append
            )
            return r, link.counters.sent_by_type

    t0 = time.monotonic()
    r, sent = _run(scenario())
    m = flight_metrics(r)
    print(
        f"hover: transit RMS {m['rms_cross_track_m']} m max {m['max_cross_track_m']} m, flight "
        f"{m['flight_time_s']} s, wall {time.monotonic() - t0:.1f} s, late "
        f"{m['setpoints_late']}/{m['setpoints_sent']}"
    )
    _check_samples(plan, r)
    assert sent.get("SET_POSITION_TARGET_GLOBAL_INT", 0) > 3 * DWELL_S * RATE_HZ
    assert m["rms_cross_track_m"] is not None and m["rms_cross_track_m"] < 0.5
    # Progress counts a sample way-point only once its sample is finished.
    for st in statuses:
        if st.phase == "sample":
            # A sample is recorded at the position that ended it, after that position's status.
            done = [p for p in r.pond_samples if p.end_t_s < st.t_s]
            assert st.waypoints_done == len(done), st
    assert statuses[-1].waypoints_done == 3
    write_report(tmp_path / "report", [r])
    on_disk = json.loads((tmp_path / "report" / "metrics.json").read_text())["aups"][0]
    assert (on_disk["samples_done"], on_disk["samples_total"]) == (3, 3)


def test_ardupilot_lands_on_the_water_to_sample_and_takes_off_again(
    tmp_path: Path, sim_factory: Callable[..., tuple[SimProcess, int]]
) -> None:
    plan = _three_ponds(tmp_path, "--sample", "land", "--flavour", "ardupilot")
    assert (plan.sample, plan.sample_alt_m) == ("land", 0.0)
    _, port = sim_factory("--flavour", "ardupilot", *CROSS_WIND)

    async def scenario() -> tuple[FlightResult, list[int]]:
        async with MavlinkLink(f"udpin:127.0.0.1:{port}", time_scale=SPEEDUP) as link:
            modes: list[int] = []
            link.core.add_listener(
                lambda m, _t: (
                    modes.append(int(m.custom_mode)) if m.get_type() == "HEARTBEAT" else None
                ),
                1,
            )
            (r,) = await fly_fleet(link, [plan], FlySettings(position_rate_hz=RATE_HZ))
            return r, modes

    r, modes = _run(scenario())
    flown = [m for i, m in enumerate(modes) if i == 0 or m != modes[i - 1]]
    print("ardupilot land-to-sample modes", flown)
    assert r.outcome == "landed", (r.outcome, r.message)
    # GUIDED (4), LAND (9) on each pond's water and back to GUIDED, LAND at the end.
    assert flown[flown.index(4) :] == [4, 9] * 4, flown
    assert [p.index for p in r.pond_samples] == [0, 1, 2]
    for p in r.pond_samples:
        print(
            f"pond {p.index + 1}: {p.held_s:.2f} s on the water, touched down "
            f"{p.max_error_m:.2f} m from the point, whole sample {p.end_t_s - p.start_t_s:.1f} s"
        )
        assert p.complete and p.held_s >= DWELL_S
        assert p.max_error_m < 1.0
    m = flight_metrics(r)
    assert (m["samples_done"], m["samples_total"]) == (3, 3)


def test_a_pond_sampled_meanwhile_by_another_aup_is_passed_without_a_sample(
    tmp_path: Path, sim_factory: Callable[..., tuple[SimProcess, int]]
) -> None:
    plan = _three_ponds(tmp_path)
    _, port = sim_factory()
    control = FlightControl()

    def on_status(st: FlyStatus) -> None:  # while it samples the first pond: not the second
        if st.phase == "sample":
            control.skip_sample(1)

    async def scenario() -> FlightResult:
        async with MavlinkLink(f"udpin:127.0.0.1:{port}", time_scale=SPEEDUP) as link:
            return await fly(
                link,
                plan,
                FlySettings(position_rate_hz=RATE_HZ),
                on_status=on_status,
                control=control,
            )

    r = _run(scenario())
    assert r.outcome == "landed", (r.outcome, r.message)
    assert [p.index for p in r.pond_samples] == [0, 2]
    assert [e.index for e in r.events] == [0, 1, 2]  # passed: resolved, like a main way-point
    assert any("sample way-point 2 skipped" in n.text for n in r.notices)
    over = [s for s in r.samples if math.dist((s.north_m, s.east_m), plan.waypoints_n_e_m[1]) < 3]
    assert over and min(s.alt_m for s in over) > plan.alt_m - 0.5  # it did not go down


def test_one_pond_is_a_sampling_plan_too(
    tmp_path: Path, sim_factory: Callable[..., tuple[SimProcess, int]]
) -> None:
    lat0 = HOME[0] + 0.0002
    ring = _ring(lat0, HOME[1] + 20 / (111_000 * math.cos(math.radians(lat0))), 40, 30)
    (plan,) = load_fly_plans(
        _plan(
            tmp_path,
            "1-pond",
            [ring],
            "--mode",
            "sampling",
            "--dwell-s",
            "5",
            "--sample-alt-m",
            str(SAMPLE_ALT_M),
        )
    )
    assert plan.kinds == ("sample",)
    _, port = sim_factory("--wind-e-m-s", "3")
    (r,) = _run(_fly(port, [plan], [FlySettings(position_rate_hz=RATE_HZ)]))
    assert r.ok, (r.outcome, r.message)
    assert [(p.index, p.complete) for p in r.pond_samples] == [(0, True)]
    m = flight_metrics(r)
    assert (m["samples_done"], m["samples_total"], m["rms_cross_track_m"]) == (1, 1, None)
    write_report(tmp_path / "report", [r])  # one way-point: distances are to that point


@pytest.mark.parametrize(
    ("change", "words"),
    [
        ({"sample": "winch"}, "sampling.sample='winch' must be 'hover' or 'land'"),
        ({"sample": "land"}, "sample='land' with flavour='px4': only ArduPilot takes off again"),
        ({"sample_alt_m": 7.5}, "sampling.sample_alt_m=7.5 must be above 0 and below alt_m=7"),
        ({"vertical_m_s": 0}, "sampling.vertical_m_s=0 must be a number within 0.05..10"),
    ],
)
def test_a_bad_sampling_block_is_one_line(
    tmp_path: Path, change: dict[str, Any], words: str
) -> None:
    lat0 = HOME[0] + 0.0002
    path = _plan(tmp_path, "bad", [_ring(lat0, HOME[1], 40, 30)], "--mode", "sampling")
    doc = json.loads(path.read_text())
    doc["sampling"].update(change)
    path.write_text(json.dumps(doc))
    with pytest.raises(InputError, match="re-") as exc:
        load_fly_plans(path)
    assert words in str(exc.value) and "\n" not in str(exc.value)


def test_auto_flies_its_own_samples_and_the_loop_records_them(
    tmp_path: Path, sim_factory: Callable[..., tuple[SimProcess, int]]
) -> None:
    """`--controller auto` on a sampling plan: the autopilot holds each sample way-point itself
    (NAV_WAYPOINT hold time, timed from its own acceptance); the loop watches and records each
    sample as it would its own, the dwell counted only within 0.5 m / 0.3 m of the point (the
    simulator starts its hold within 1 m of the altitude, so those samples come out short)."""
    plan = _three_ponds(tmp_path)
    _, port = sim_factory("--wind-e-m-s", "3")
    (r,) = _run(_fly(port, [plan], [FlySettings(position_rate_hz=RATE_HZ, controller="auto")]))
    assert r.ok, (r.outcome, r.message)
    assert [p.index for p in r.pond_samples] == [0, 1, 2]
    for p in r.pond_samples:
        held = _held_s(plan, r, p.index)
        print(
            f"auto pond {p.index + 1}: {p.held_s:.2f} s counted ({held:.2f} s in the log), "
            f"in place {p.dwell_start_t_s - p.start_t_s:.1f} s after its item became current, "
            f"alt {p.alt_m:.2f} m, {p.rms_error_m:.2f} m RMS ({p.max_error_m:.2f} m max)"
        )
        assert abs(p.held_s - held) <= 2.0 / RATE_HZ
        assert 0.0 < p.held_s <= DWELL_S + 2.0 / RATE_HZ  # it left when its own hold was over
        assert p.complete == (p.held_s >= DWELL_S)
        assert abs(p.alt_m - SAMPLE_ALT_M) < 0.3 and p.max_error_m < 1.5
    m = flight_metrics(r)
    assert m["samples_total"] == 3
    assert m["samples_done"] == sum(p.complete for p in r.pond_samples)


def test_link_outage_during_a_hover_sample_takes_that_sample_again(
    tmp_path: Path, sim_factory: Callable[..., tuple[SimProcess, int]]
) -> None:
    """A 2.5 s radio outage in the second pond's dwell: the vehicle holds (its offboard
    failsafe); when the link is back the loop resumes and samples that pond from the start."""
    plan = _three_ponds(tmp_path)
    _, port = sim_factory(*CROSS_WIND)

    async def scenario() -> tuple[FlightResult, list[float]]:
        async with MavlinkLink(f"udpin:127.0.0.1:{port}", time_scale=SPEEDUP) as link:
            window = _radio_outage(link)

            def on_status(st: FlyStatus) -> None:
                if (
                    st.phase == "sample"
                    and st.waypoints_done == 1
                    and st.alt_m < 2.0
                    and not window
                ):
                    window.extend((link.clock(), link.clock() + 2.5))

            (r,) = await fly_fleet(
                link, [plan], FlySettings(position_rate_hz=RATE_HZ), on_status=on_status
            )
            return r, window

    r, window = _run(scenario())
    print("\n".join(f"{n.t_s:7.2f} {n.text}" for n in r.notices))
    assert window
    # A 2.5 s outage is "link loss" when the last heartbeat came up to 0.5 s before it (3 s
    # without one), else a "link outage" found by the heartbeat and position gaps.
    assert any(
        "failsafe acted" in n.text and ("link outage" in n.text or "link loss" in n.text)
        for n in r.notices
    )
    resumed = next(n for n in r.notices if "resuming" in n.text)
    _check_samples(plan, r)
    second = r.pond_samples[1]
    assert second.start_t_s > resumed.t_s  # taken again, whole, after the resume


# ---- CLI ---------------------------------------------------------------------------------------


def test_cli_bad_plan_is_one_line_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bad = tmp_path / "plan.json"
    bad.write_text("{not json")
    assert main(["fly", str(bad), "--connect", "udpin:127.0.0.1:1"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("haucs: error: ") and err.count("\n") == 1 and "not valid JSON" in err


def test_cli_bad_arguments_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    plan = _pond(tmp_path, 60, 40)
    capsys.readouterr()
    for argv in (["--controller", "pid"], ["--connect", "bogus:1"]):
        with pytest.raises(SystemExit) as exc:
            main(["fly", str(plan), "--connect", "udpin:127.0.0.1:1", *argv])
        assert exc.value.code == 2
        err = capsys.readouterr().err
        assert err.startswith("haucs: error: ") and err.count("\n") == 1, (argv, err)
    assert main(["fly", str(plan), "--connect", "udpin:127.0.0.1:1", "--rate-hz", "80"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("haucs: error: --rate-hz 80") and err.count("\n") == 1


def test_cli_no_vehicle_is_exit_1(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    plan = _pond(tmp_path, 60, 40)
    capsys.readouterr()
    port = free_udp_port()
    assert (
        main(
            [
                "fly",
                str(plan),
                "--connect",
                f"udpin:127.0.0.1:{port}",
                "--timeout-s",
                "0.5",
                "--yes",
            ]
        )
        == 1
    )
    err = capsys.readouterr().err
    assert err.startswith("haucs: error: aup-1 (sysid 1): failed: no HEARTBEAT")
    assert err.count("\n") == 1


# ---- the session's telemetry log --------------------------------------------------------------


def test_cli_unwritable_tlog_is_one_line_exit_2_before_anything_flies(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    plan = _pond(tmp_path, 60, 40)
    capsys.readouterr()
    port = free_udp_port()  # nothing listens: a flight would fail with exit 1, not 2
    assert (
        main(["fly", str(plan), "--connect", f"udpin:127.0.0.1:{port}", "--tlog", str(tmp_path)])
        == 2
    )
    err = capsys.readouterr().err
    assert err == (
        f"haucs: error: --tlog: {tmp_path}: Is a directory; fix: give a file name, not a folder\n"
    )


def test_cli_fly_writes_a_tlog_of_every_frame(
    tmp_path: Path,
    sim_factory: Callable[..., tuple[SimProcess, int]],
    capsys: pytest.CaptureFixture[str],
) -> None:
    plan_path = _pond(tmp_path, 30, 20)
    _, port = sim_factory()
    tlog = tmp_path / "logs" / "flight.tlog"
    capsys.readouterr()
    t0 = time.time()
    code = main(
        [
            "fly",
            str(plan_path),
            "--connect",
            f"udpin:127.0.0.1:{port}",
            "--speedup",
            str(SPEEDUP),
            "--rate-hz",
            str(RATE_HZ),
            "--tlog",
            str(tlog),
            "--json",
        ]
    )
    t1 = time.time()
    out = capsys.readouterr()
    assert code == 0, out.err
    m = json.loads(out.out)["aups"][0]
    msgs = read_tlog(tlog)
    assert all(m_.get_type() != "BAD_DATA" for m_ in msgs)
    stamps = [m_._timestamp for m_ in msgs]
    assert all(b >= a for a, b in itertools.pairwise(stamps))
    assert t0 - 1.0 <= stamps[0] and stamps[-1] <= t1 + 1.0
    ours = [m_ for m_ in msgs if m_.get_srcSystem() == 255]
    theirs = [m_ for m_ in msgs if m_.get_srcSystem() == 1]
    assert len(ours) + len(theirs) == len(msgs)
    kinds = {m_.get_type() for m_ in ours}
    assert {"HEARTBEAT", "COMMAND_LONG", "SET_POSITION_TARGET_LOCAL_NED"} <= kinds
    setpoints = sum(1 for m_ in ours if m_.get_type() == "SET_POSITION_TARGET_LOCAL_NED")
    assert setpoints == m["setpoints_sent"]  # every setpoint the loop sent is in the log
    positions = sum(1 for m_ in theirs if m_.get_type() == "GLOBAL_POSITION_INT")
    assert positions >= m["samples"]  # every position the loop saw (and those before it)
    print(
        f"tlog: {len(msgs)} frames ({len(ours)} ours), {tlog.stat().st_size} bytes, "
        f"flight {m['flight_time_s']} s, wall {t1 - t0:.1f} s"
    )


@pytest.mark.skipif(not Path("/dev/full").exists(), reason="needs /dev/full (Linux)")
def test_cli_a_tlog_write_error_is_one_warning_not_a_failure(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    plan = _pond(tmp_path, 60, 40)
    capsys.readouterr()
    port = free_udp_port()  # no vehicle: the flight fails on its own (exit 1), after 0.5 s
    assert (
        main(
            [
                "fly",
                str(plan),
                "--connect",
                f"udpin:127.0.0.1:{port}",
                "--timeout-s",
                "0.5",
                "--tlog",
                "/dev/full",
            ]
        )
        == 1
    )
    err = capsys.readouterr().err.splitlines()
    assert err[0] == (
        "haucs: warning: --tlog: /dev/full: No space left on device; recording "
        "stopped after 1 frame(s) (the link went on)"
    )
    assert err[1].startswith("haucs: error: aup-1 (sysid 1): failed: no HEARTBEAT")


# ---- what the real autopilot taught (docs/ardupilot.md), against the ArduPilot flavour ------


def _notes(r: FlightResult) -> list[str]:
    return [n.text for n in r.notices]


def test_ardupilot_just_booted_is_armed_once_it_is_armable(
    tmp_path: Path, sim_factory: Callable[..., tuple[SimProcess, int]]
) -> None:
    (plan,) = load_fly_plans(_pond(tmp_path, 30, 20, "--flavour", "ardupilot"))
    _, port = sim_factory("--flavour", "ardupilot", "--ekf-settle-s", "20")
    (r,) = _run(_fly(port, [plan], [FlySettings(position_rate_hz=RATE_HZ)]))
    assert r.ok, (r.outcome, r.message)
    notes = _notes(r)
    assert "vehicle: Arm: Need Position Estimate" in notes
    assert notes.count("vehicle: Arm: Need Position Estimate") == 1  # each reason once
    took_off = [n.t_s for n in r.notices if n.text.startswith("taking off")]
    assert took_off and took_off[0] >= 20.0  # armed once it could be, not before
    # Flight time counts from the take-off, not from the wait for the EKF.
    assert r.takeoff_t_s is not None and r.takeoff_t_s >= 20.0


def test_ardupilot_never_armable_fails_with_its_reasons(
    tmp_path: Path, sim_factory: Callable[..., tuple[SimProcess, int]]
) -> None:
    (plan,) = load_fly_plans(_pond(tmp_path, 30, 20, "--flavour", "ardupilot"))
    _, port = sim_factory("--flavour", "ardupilot", "--ekf-settle-s", "1000")
    (r,) = _run(_fly(port, [plan], [FlySettings(position_rate_hz=RATE_HZ, arm_timeout_s=15)]))
    assert r.outcome == "failed"
    assert "not armable within --arm-timeout-s 15 s" in r.message
    assert "Arm: Need Position Estimate" in r.message


def test_a_landing_the_vehicle_never_detects_ends_in_a_forced_disarm(
    tmp_path: Path, sim_factory: Callable[..., tuple[SimProcess, int]]
) -> None:
    (plan,) = load_fly_plans(_pond(tmp_path, 30, 20, "--flavour", "ardupilot"))
    _, port = sim_factory("--flavour", "ardupilot", "--ekf-settle-s", "0", "--no-land-detect")
    (r,) = _run(_fly(port, [plan], [FlySettings(position_rate_hz=RATE_HZ)]))
    assert r.ok, (r.outcome, r.message)
    assert any("force-disarmed by us" in t for t in _notes(r)), _notes(r)[-5:]


def test_a_vehicle_that_dies_is_reported_as_not_answering(
    tmp_path: Path, sim_factory: Callable[..., tuple[SimProcess, int]]
) -> None:
    (plan,) = load_fly_plans(_pond(tmp_path, 30, 20))
    # Real time, so that its first heartbeat (t = 0) finds us listening before it dies at 0.3 s.
    _, port = sim_factory("--fail", "0:0.3", speedup=1.0)
    (r,) = _run(_fly(port, [plan], [FlySettings(position_rate_hz=RATE_HZ)], speedup=1.0))
    assert r.outcome == "link-lost", (r.outcome, r.message)
    # Dead while we set up its streams, or a moment later during the clock check.
    assert ("stopped answering" in r.message and "crashed, rebooted" in r.message) or (
        "went silent before take-off" in r.message and "nothing was armed" in r.message
    )
