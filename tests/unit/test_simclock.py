"""The link's clock against a simulator follows the simulator's own time (virtual wall time)."""

from __future__ import annotations

import pytest

from gcs.link.simclock import FollowClock

K = 30.0  # speed-up


class Wall:
    def __init__(self) -> None:
        self.t_s = 100.0

    def __call__(self) -> float:
        return self.t_s


def make() -> tuple[FollowClock, Wall]:
    wall = Wall()
    return FollowClock(K, wall=wall, lead_s=0.5, silent_wall_s=1.0), wall


def test_without_vehicle_time_it_runs_at_k_times_wall_time() -> None:
    clock, wall = make()
    start = clock()
    wall.t_s += 2.0
    assert clock() == pytest.approx(start + 2.0 * K)


def test_it_runs_at_most_lead_s_ahead_of_a_simulator_that_falls_behind() -> None:
    clock, wall = make()
    start = clock()
    clock.observe(1, 1, 10.0)  # anchored: vehicle time 10 s is now
    for i in range(1, 11):  # the simulator runs at a third of K for 0.1 wall s steps
        wall.t_s += 0.1
        clock.observe(1, 1, 10.0 + i * 0.1 * K / 3)
        assert clock() <= start + i * 0.1 * K / 3 + 0.5 + 1e-9
    assert clock() == pytest.approx(start + 1.0 * K / 3)
    wall.t_s += 1.0  # starved: nothing new for a while
    assert clock() == pytest.approx(start + 1.0 * K / 3 + 0.5)


def test_a_starved_simulator_freezes_it_until_its_time_moves_again() -> None:
    clock, wall = make()
    clock.observe(1, 1, 0.0)
    frozen = clock()
    wall.t_s += 0.9  # 27 s of K-times wall time, no vehicle time: 3 s would declare it lost
    assert clock() == pytest.approx(frozen + 0.5)
    clock.observe(1, 1, 2.0)  # it moves on: 2 s later in its own time
    wall.t_s += 0.01
    assert clock() == pytest.approx(frozen + 2.0 + 0.3)  # K * 0.01 past the freeze, capped


def test_a_silent_simulator_lifts_the_cap_so_a_dead_one_is_still_found() -> None:
    clock, wall = make()
    clock.observe(1, 1, 0.0)
    frozen = clock()
    wall.t_s += 0.9
    assert clock() == pytest.approx(frozen + 0.5)
    wall.t_s += 0.11  # silent for more than silent_wall_s: free-running from there
    assert clock() == pytest.approx(frozen + 0.5 + 0.11 * K)
    wall.t_s += 1.0
    assert clock() == pytest.approx(frozen + 0.5 + 1.11 * K)


def test_the_newest_vehicle_leads_and_a_lagging_or_rebooted_one_does_not_hold_it_back() -> None:
    clock, wall = make()
    start = clock()
    clock.observe(1, 1, 50.0)
    clock.observe(2, 1, 7.0)
    wall.t_s += 0.1
    clock.observe(1, 1, 53.0)  # vehicle 1: 3 s later
    clock.observe(2, 1, 7.5)  # vehicle 2 lags
    assert clock() == pytest.approx(start + 3.0)
    clock.observe(1, 1, 0.2)  # vehicle 1 rebooted: re-anchored at the clock, nothing moves back
    assert clock() == pytest.approx(start + 3.0)


def test_it_never_goes_backwards_and_a_reordered_stamp_changes_nothing() -> None:
    clock, wall = make()
    clock.observe(1, 1, 10.0)
    wall.t_s += 0.01
    before = clock()
    clock.observe(1, 1, 9.9)  # older: reordered in transport
    assert clock() >= before
    readings = []
    for _ in range(20):
        wall.t_s += 0.01
        readings.append(clock())
    assert readings == sorted(readings)
