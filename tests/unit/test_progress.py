"""gcs.cli.progress (the status rows of fly, demo, upload, station) and gcs.link.clockcheck
(--speedup).

Fake terminals (StringIO) and injected clocks; synthetic FlyStatus values and timestamps.
"""

from __future__ import annotations

import argparse
import io
import math
from dataclasses import replace

import pytest

from gcs.cli.main import _elapsed, _progress_mode
from gcs.cli.progress import (
    FlyBoard,
    StationBoard,
    StatusBoard,
    UploadBoard,
    duration,
    fly_row,
    remaining_flight_s,
    station_rows,
    upload_row,
)
from gcs.core.geo import GeoReference
from gcs.flight.fly import FlyStatus
from gcs.flight.upload import UploadReport
from gcs.planfile.read import FlyPlan, VehicleJob


class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def _plan(sysid: int = 1, kinds: tuple[str, ...] = ("main", "main", "main")) -> FlyPlan:
    pts = tuple((0.0, 100.0 * i) for i in range(len(kinds)))  # 100 m apart, eastwards
    return FlyPlan(
        sysid,
        f"aup-{sysid}",
        "px4",
        GeoReference(-80.35, 27.53),
        (),
        pts,
        kinds,
        tuple(range(1, len(kinds) + 1)),
        7.0,
        5.0,
        (0.0, 0.0),
        dwell_s=10.0,
    )


def _status(phase: str = "track", done: int = 1, note: str = "", sysid: int = 1) -> FlyStatus:
    return FlyStatus(
        sysid, f"aup-{sysid}", phase, 123.4, done, 3, 0.25, (1.0, -3.0), (0.0, 50.0), 7.0, note
    )


# ---- the board ------------------------------------------------------------------------------


def test_live_rows_are_redrawn_in_place_at_most_every_redraw_s_but_at_once_on_a_phase_change() -> (
    None
):
    out, clock = io.StringIO(), Clock()
    board = StatusBoard(
        out,
        [(1, "a waiting"), (2, "b waiting")],
        live=True,
        prefix="x",
        clock=clock,
        width=lambda: 200,
    )
    board.set(1, "track", "a tracking")
    first = out.getvalue()
    assert first == "\x1b[2Ka tracking\n\x1b[2Kb waiting\n"  # no cursor-up before the first draw
    clock.t = 0.05
    board.set(1, "track", "a tracking 2")  # same phase, too soon: not drawn
    assert out.getvalue() == first
    board.set(2, "land", "b landing")  # a phase change: drawn now, over the two rows
    assert out.getvalue()[len(first) :] == "\x1b[2F\x1b[2Ka tracking 2\n\x1b[2Kb landing\n"
    clock.t = 0.2
    board.set(1, "track", "a tracking 3")  # same phase, redraw_s later: drawn
    assert out.getvalue().endswith("\x1b[2Ka tracking 3\n\x1b[2Kb landing\n")


def test_a_live_row_is_cut_to_the_terminal_width_so_it_never_wraps() -> None:
    out = io.StringIO()
    board = StatusBoard(out, [(1, "x" * 300)], live=True, prefix="p", width=lambda: 80)
    board.draw()
    assert out.getvalue() == "\x1b[2K" + "x" * 79 + "\n"


def test_plain_lines_come_on_a_phase_or_note_change_and_every_log_every_s_not_every_update() -> (
    None
):
    out, clock = io.StringIO(), Clock()
    board = StatusBoard(
        out, [(1, "a")], live=False, prefix="haucs fly", clock=clock, log_every_s=30.0
    )
    for i in range(100):  # 100 updates in 10 s, one phase: one line
        clock.t = 0.1 * i
        board.set(1, "track", f"a {i}")
    assert out.getvalue() == "haucs fly: a 0\n"
    clock.t = 30.0
    board.set(1, "track", "a later")  # 30 s on: a line
    board.set(1, "track", "a later", note="vehicle: PreArm: Need Position Estimate")
    board.set(1, "land", "a landing")
    board.set(1, "stopped", "a stopped")  # how it ended is the command's own result line
    assert out.getvalue().splitlines()[1:] == [
        "haucs fly: a later",
        "haucs fly: a later",
        "haucs fly: a landing",
    ]
    assert "\x1b" not in out.getvalue()


def test_progress_is_live_on_a_terminal_plain_with_v_or_a_pipe_and_off_with_json(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    class Tty(io.StringIO):
        def isatty(self) -> bool:
            return True

    monkeypatch.setattr("sys.stderr", Tty())
    assert _progress_mode(argparse.Namespace(json=False, verbose=0)) is True
    assert _progress_mode(argparse.Namespace(json=False, verbose=1)) is False
    assert _progress_mode(argparse.Namespace(json=True, verbose=0)) is None
    monkeypatch.setattr("sys.stderr", io.StringIO())
    assert _progress_mode(argparse.Namespace(json=False, verbose=0)) is False


# ---- rows -----------------------------------------------------------------------------------


def test_durations_are_short_and_unknown_is_dashes() -> None:
    assert [duration(s) for s in (0.4, 42, 185, 7620, None, math.nan, -1)] == [
        "0s",
        "42s",
        "3m05s",
        "2h07m",
        "--",
        "--",
        "--",
    ]


def test_fly_row_says_phase_waypoints_eta_error_wind_labelled_vehicle_time_and_the_note() -> None:
    row = fly_row(_status(note="taking off to 7 m"), eta_wall_s=95.0, speedup=16.0)
    assert row == (
        "aup-1 (sysid 1) track     wp 1/3 ETA 1m35s | xte +0.25 m | "
        "wind (+1.0, -3.0) m/s | vehicle t=123 s (16x) | taking off to 7 m"
    )
    before = FlyStatus(1, "aup-1", "idle", 2.0, 0, 3, math.nan, (math.nan, math.nan))
    assert fly_row(before, eta_wall_s=None) == (
        "aup-1 (sysid 1) idle      wp 0/3 ETA -- | vehicle t=2 s"
    )


def test_remaining_flight_is_the_path_left_and_the_landing_leg_at_cruise_plus_dwells() -> None:
    plan = _plan()  # 0 -> 100 -> 200 m east, land at 0: 400 m at 5 m/s
    assert remaining_flight_s(plan, 0) == pytest.approx(400 / 5)
    assert remaining_flight_s(plan, 2) == pytest.approx(300 / 5)  # from wp 2 (100 m) on
    assert remaining_flight_s(plan, 3) == pytest.approx(200 / 5)  # home from the last
    sampling = _plan(kinds=("sample", "sample", "sample"))
    assert remaining_flight_s(sampling, 1) == pytest.approx(400 / 5 + 2 * 10.0)


def test_fly_board_eta_is_wall_seconds_at_the_speedup() -> None:
    out = io.StringIO()
    board = FlyBoard(out, [_plan()], live=False, speedup=4.0)
    assert "waiting for its heartbeat" in board.board._rows[1].text
    board.update(_status(done=2))
    assert out.getvalue() == (
        "haucs fly: aup-1 (sysid 1) track     wp 2/3 ETA 15s | xte +0.25 m | "
        "wind (+1.0, -3.0) m/s | vehicle t=123 s (4x)\n"
    )  # 60 vehicle s at 4x


def test_upload_rows_count_items_sent_then_verified() -> None:
    assert upload_row("aup-1", 1, "discover", 0.0, 40) == (
        "aup-1 (sysid 1) waiting for its heartbeat sent 0/40 verified 0/40"
    )
    assert upload_row("aup-1", 1, "upload", 0.5, 40).endswith("upload    sent 20/40 verified 0/40")
    assert upload_row("aup-1", 1, "verify", 0.25, 40).endswith("sent 40/40 verified 10/40")
    assert upload_row("aup-1", 1, "done", 1.0, 40).endswith("done      sent 40/40 verified 40/40")


def test_upload_board_logs_upload_and_verify_once_each_and_not_the_end() -> None:
    out, clock = io.StringIO(), Clock()
    job = VehicleJob(2, "aup-2", "px4", ())
    board = UploadBoard(out, [job], live=False, clock=clock)
    for stage, f in (
        ("discover", 0.0),
        ("upload", 0.0),
        ("upload", 1.0),
        ("verify", 0.0),
        ("verify", 1.0),
        ("done", 1.0),
    ):
        board.update(2, stage, f)
    assert [line.split(") ")[1].split()[0] for line in out.getvalue().splitlines()] == [
        "upload",
        "verify",
    ]


def test_upload_times_are_wall_seconds_with_vehicle_seconds_labelled() -> None:
    r = UploadReport(1, "aup-1", 40, 8.0, 0, True, "done", time_scale=16.0)
    assert r.wall_s == 0.5
    assert (r.to_json()["seconds"], r.to_json()["vehicle_seconds"]) == (0.5, 8.0)
    assert _elapsed(8.0, 16.0) == "0.50 s (8.00 s of vehicle time at 16x)"
    assert _elapsed(0.42, 1.0) == "0.42 s"


def _station_doc(**farm: object) -> dict[str, object]:
    doc: dict[str, object] = {
        "time_of_day": "14:03:22",
        "elapsed_s": 252.0,
        "elapsed_sim_s": 7560.0,
        "resolved": 37,
        "total": 88,
        "farm_wind_n_m_s": 1.0,
        "farm_wind_e_m_s": -3.0,
        "protect": False,
        "probe": None,
        "t_s": 16332.0,
        "aups": [
            {
                "sysid": 1,
                "name": "aup-1",
                "state": "flying",
                "phase": "track",
                "waypoints_done": 4,
                "waypoints_total": 12,
                "battery_pct": 76,
                "queued_m": 1234.0,
                "why": None,
            },
            {
                "sysid": 3,
                "name": "aup-3",
                "state": "lost",
                "phase": None,
                "waypoints_done": None,
                "waypoints_total": None,
                "battery_pct": None,
                "queued_m": 0.0,
                "why": "no heartbeat for 10 s",
            },
        ],
    }
    doc.update(farm)
    return doc


def test_station_rows_show_local_time_wall_time_up_sim_time_labelled_and_each_aup() -> None:
    rows = station_rows(_station_doc())
    assert rows == [
        (0, "run", "station 14:03:22 up 4m12s (sim 2h06m) | 37/88 wp | wind (+1.0, -3.0) m/s"),
        (
            1,
            "flying/track",
            "aup-1 (sysid 1) track     | sortie wp 4/12 | battery 76% | queued 1.23 km",
        ),
        (3, "lost/lost", "aup-3 (sysid 3) lost      | no heartbeat for 10 s"),
    ]
    assert "t=" not in rows[0][2]  # the link's raw clock means nothing to anyone
    protect = station_rows(_station_doc(protect=True, probe=2, elapsed_sim_s=None))[0]
    assert protect == (
        0,
        "protect",
        "station 14:03:22 up 4m12s | 37/88 wp | wind (+1.0, -3.0) m/s | ON WATER (wind), probe 2",
    )


def test_a_charging_aups_row_says_when_it_is_ready_and_what_it_flies_next() -> None:
    def row(charging: dict[str, object]) -> str:
        aup = {
            "sysid": 2,
            "name": "aup-2",
            "state": "charging",
            "phase": None,
            "battery_pct": 29,
            "queued_m": 0.0,
            "why": None,
            "charging": charging,
        }
        return station_rows(_station_doc(aups=[aup]))[1][2]

    swap = {
        "ready_in_s": 250.0,
        "ready_by": "swap",
        "gives_up_in_s": 370.0,
        "next": "aup-2[4-6] (3 ponds)",
    }
    assert row(swap) == (
        "aup-2 (sysid 2) charging  | battery 29% | ready in 4m10s (swap), then aup-2[4-6] (3 ponds)"
    )
    unknown = {"ready_in_s": None, "ready_by": "unknown", "gives_up_in_s": 95.0, "next": None}
    assert row(unknown).endswith("| battery 29% | no rise in charge yet, gives up in 1m35s")


def test_station_board_draws_the_farm_and_every_aup_in_one_redraw() -> None:
    out = io.StringIO()
    board = StationBoard(out, [(1, "aup-1"), (3, "aup-3")], live=True, width=lambda: 200)
    board.update(_station_doc())
    assert out.getvalue().count("\x1b[2K") == 3 and out.getvalue().startswith("\x1b[2Kstation")


def test_fly_eta_learns_from_a_flight_slower_than_planned() -> None:
    board = FlyBoard(io.StringIO(), [_plan()], live=False, speedup=2.0, learn_s=20.0)
    start = FlyStatus(1, "aup-1", "track", 100.0, 0, 3, 0.0, (0.0, 0.0))
    assert board.eta_s(start) == pytest.approx(80 / 2)  # 400 m at 5 m/s, at 2x
    # 40 vehicle s later it has done wp 1 and 2 (100 m, 20 s planned): twice as slow.
    later = FlyStatus(1, "aup-1", "track", 140.0, 2, 3, 0.0, (0.0, 0.0))
    assert board.eta_s(later) == pytest.approx(2 * 60 / 2)
    early = FlyBoard(io.StringIO(), [_plan()], live=False, learn_s=60.0)
    early.eta_s(start)
    assert early.eta_s(later) == pytest.approx(60)  # not learned yet: the plan's
    assert early.eta_s(replace(later, phase="stopped")) is None
