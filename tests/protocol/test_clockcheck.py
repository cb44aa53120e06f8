"""gcs.link.clockcheck: --speedup against the vehicle's clock, on synthetic timestamps."""

from __future__ import annotations

import math
import random

import pytest

from gcs.link.clockcheck import ClockCheck, clock_ratio, speedup_problem


def _samples(
    ratio: float, n: int = 50, rate_hz: float = 25.0, jitter_s: float = 0.0, seed: int = 1
) -> list[tuple[float, float]]:
    """(vehicle_s, link_s): positions every 1/rate_hz vehicle s, received at vehicle/ratio
    plus a late-only delay."""
    rng = random.Random(seed)
    return [
        (1000.0 + i / rate_hz, 50.0 + (i / rate_hz) / ratio + 0.002 + rng.uniform(0, jitter_s))
        for i in range(n)
    ]


@pytest.mark.parametrize("ratio", [1.0, 16.0, 1 / 16, 5.0, 0.2])
def test_clock_ratio_is_the_vehicle_seconds_per_link_second(ratio: float) -> None:
    assert clock_ratio(_samples(ratio)) == pytest.approx(ratio, rel=1e-9)


def test_clock_ratio_ignores_late_messages_and_a_burst_after_a_stall() -> None:
    jittery = _samples(1.0, n=40, rate_hz=25.0, jitter_s=0.05)  # a radio: up to 50 ms late
    assert clock_ratio(jittery) == pytest.approx(1.0, abs=0.15)
    # This process stalled 0.4 s at the start: 10 positions arrive at once, then on time.
    stalled = [(v, max(lk, 50.4)) for v, lk in _samples(1.0, n=40)]
    assert clock_ratio(stalled) == pytest.approx(1.0, abs=0.05)
    naive = (stalled[-1][0] - stalled[0][0]) / (stalled[-1][1] - stalled[0][1])
    assert naive > 1.3  # the two ends alone would be a third off


def test_clock_ratio_needs_four_samples_and_a_moving_vehicle_clock() -> None:
    with pytest.raises(ValueError, match="at least 4"):
        clock_ratio([(0.0, 0.0)] * 3)
    assert math.isnan(clock_ratio([(5.0, float(i)) for i in range(8)]))
    assert clock_ratio([(float(i), 7.0) for i in range(8)]) == math.inf


def test_a_wrong_speedup_is_one_line_naming_the_ratio_and_the_fix() -> None:
    assert speedup_problem(1.0, 16.0) is None and speedup_problem(0.6, 5.0) is None
    fast = speedup_problem(15.9, 1.0)
    assert fast == (
        "--speedup 1: the vehicle's clock (time_boot_ms) runs 15.9 times as fast as ours, i.e. "
        "at 15.9x real time; --speedup must be the simulator's speed-up; fix: run with "
        "--speedup 16 (the simulator's speed-up)"
    )
    slow = speedup_problem(1 / 16, 16.0)
    assert slow is not None and "runs 0.0625 times as fast" in slow
    assert slow.endswith("fix: run without --speedup (a real vehicle, or a simulator at real time)")
    assert "fix:" in (speedup_problem(math.inf, 1.0) or "")


def test_clock_check_waits_for_its_window_in_wall_time_then_settles_once() -> None:
    check = ClockCheck(window_wall_s=0.5, min_samples=6)
    # --speedup 16 against a vehicle at real time: 25 positions a wall second, 16 link s each.
    results = [check.add(1000.0 + i / 25, 50.0 + 16 * i / 25, 16.0) for i in range(30)]
    first = next(i for i, r in enumerate(results) if r is not None)
    assert first == 13  # 0.52 s of wall time: the first sample past the window
    assert "runs 0.0625 times as fast" in str(results[first])
    assert check.settled and check.ratio == pytest.approx(1 / 16)
    assert all(r is None for r in results[first + 1 :])
    ok = ClockCheck()
    assert all(ok.add(i / 25, i / 25, 1.0) is None for i in range(30)) and ok.settled
    assert ok.wait_s(16.0) == pytest.approx(10.5 * 16)
