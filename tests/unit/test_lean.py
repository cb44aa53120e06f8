"""The lean governor (gcs.flight.lean): the reference's pace gives way before the tilt limit."""

from __future__ import annotations

import math

import pytest

from gcs.core.errors import InputError
from gcs.flight.control import PathController, ReferencePath
from gcs.flight.lean import LeanGovernor, LeanSettings, tilt_rad

EAST, WEST, NORTH = (0.0, 1.0), (0.0, -1.0), (1.0, 0.0)
NE = (math.sqrt(0.5), math.sqrt(0.5))


def _hold_tilt(
    g: LeanGovernor,
    tilt_deg: float,
    seconds: float,
    heading: tuple[float, float],
    t0_s: float = 0.0,
    dt_s: float = 0.04,
) -> tuple[float, float]:
    """Fly `seconds` at a constant tilt (as a pitch); returns (the last cap, the end time)."""
    cap, t = g.cruise_m_s, t0_s
    for _ in range(round(seconds / dt_s)):
        t += dt_s
        g.observe(t, 0.0, math.radians(tilt_deg))
        cap = g.step(dt_s, heading)
    return cap, t


def test_tilt_is_the_angle_of_the_up_axis_from_the_vertical() -> None:
    assert tilt_rad(0.0, 0.0) == 0.0
    assert tilt_rad(math.radians(30), 0.0) == pytest.approx(math.radians(30))
    assert tilt_rad(0.0, math.radians(-30)) == pytest.approx(math.radians(30))
    # roll and pitch of 20 deg together tilt more than either
    assert math.degrees(tilt_rad(math.radians(20), math.radians(20))) == pytest.approx(28.03, 0.01)


def test_without_any_attitude_the_cap_is_cruise() -> None:
    g = LeanGovernor(30.0, 5.0)
    assert g.tilt_deg is None
    assert g.step(0.04, EAST) == 5.0


def test_below_the_target_the_cap_stays_at_cruise() -> None:
    g = LeanGovernor(30.0, 5.0)
    cap, _ = _hold_tilt(g, 27.5, 20.0, EAST)  # the target is 28 (2 deg margin)
    assert cap == 5.0


def test_above_the_target_the_cap_falls_at_the_gain_and_stops_at_the_floor() -> None:
    s = LeanSettings()
    g = LeanGovernor(30.0, 5.0, s)
    cap, _ = _hold_tilt(g, 29.0, 2.0, EAST)  # 1 deg over for 2 s (the filter settles first)
    fall = 5.0 - cap
    assert (
        0.8 * 2 * s.slow_gain_m_s_per_rad_s * math.radians(1)
        < fall
        < 2 * s.slow_gain_m_s_per_rad_s * math.radians(1) + 1e-9
    )
    cap, _ = _hold_tilt(g, 35.0, 60.0, EAST)
    assert cap == s.floor_m_s


def test_the_cap_comes_back_fast_far_below_the_target_and_slowly_near_it() -> None:
    s = LeanSettings()
    g = LeanGovernor(30.0, 5.0, s)
    low, t = _hold_tilt(g, 31.0, 5.0, EAST)
    assert low < 4.0
    # 8 deg below the 28 deg target: half of it would allow 0.7 m/s^2; at most 0.5
    up, t = _hold_tilt(g, 20.0, 3.0, EAST, t0_s=t)
    assert 0.6 * s.recover_max_m_s2 < (up - low) / 3.0 <= s.recover_max_m_s2 + 1e-9
    low, t = _hold_tilt(g, 31.0, 5.0, EAST, t0_s=t)
    # 0.5 deg below it: the slowest rise, 0.1 m/s per s (the filter first lets go of 31 deg)
    up, _ = _hold_tilt(g, 27.5, 5.0, EAST, t0_s=t)
    assert 0.0 < (up - low) / 5.0 <= s.recover_m_s2 + 1e-9


def test_each_direction_keeps_its_own_cap_and_a_straight_on_leg_keeps_the_current_one() -> None:
    g = LeanGovernor(30.0, 5.0)
    into_wind, t = _hold_tilt(g, 31.0, 5.0, EAST)
    # an observation way-point on the same line: within 30 deg, the same cap
    assert g.step(0.04, (math.sin(math.radians(10)), math.cos(math.radians(10)))) == pytest.approx(
        into_wind, abs=0.05
    )
    # the next line back, downwind, never flown: cruise
    down, t = _hold_tilt(g, 10.0, 5.0, WEST, t0_s=t)
    assert down == 5.0
    # and back into the wind: where that direction left off, not cruise again
    assert g.step(0.04, EAST) == pytest.approx(into_wind, abs=0.05)
    # a direction not flown yet (90 deg away) starts at cruise
    assert g.step(0.04, NORTH) == 5.0


def test_one_spike_of_tilt_is_filtered() -> None:
    g = LeanGovernor(30.0, 5.0)
    _, t = _hold_tilt(g, 10.0, 2.0, NE)
    g.observe(t + 0.04, 0.0, math.radians(45))  # one sample far over the limit
    assert g.tilt_deg is not None and g.tilt_deg < 13.0
    assert g.step(0.04, NE) == 5.0
    # repeated or older time stamps change nothing
    before = g.tilt_deg
    g.observe(t, 0.0, math.radians(45))
    g.observe(math.nan, 0.0, 1.0)
    assert g.tilt_deg == before


@pytest.mark.parametrize(
    "kwargs",
    [
        {"margin_deg": 0.0},
        {"recover_m_s2": -1.0},
        {"filter_tau_s": math.nan},
        {"floor_m_s": math.inf},
        {"recover_max_m_s2": 0.0},
    ],
)
def test_bad_settings_are_refused_by_name(kwargs: dict[str, float]) -> None:
    with pytest.raises(InputError, match=next(iter(kwargs))):
        LeanSettings(**kwargs)


@pytest.mark.parametrize("limit", [1.0, 90.0, math.nan])
def test_a_tilt_limit_that_cannot_be_is_refused(limit: float) -> None:
    with pytest.raises(InputError, match="tilt_limit_deg"):
        LeanGovernor(limit, 5.0)


def test_the_controller_paces_the_reference_no_faster_than_the_cap() -> None:
    path = ReferencePath.build([(0.0, 0.0), (0.0, 100.0)])
    c = PathController(path)
    state = c.initial_state()
    free = capped = 0.0
    st_free, st_cap = state, state
    for i in range(400):  # 20 s at 20 Hz, the vehicle on the reference
        t = i * 0.05
        (_, st_free, d_free) = c.step(t, c.path.point_at(st_free.ref_arc_m)[0], st_free)
        (_, st_cap, d_cap) = c.step(
            t, c.path.point_at(st_cap.ref_arc_m)[0], st_cap, pace_cap_m_s=2.0
        )
        free, capped = max(free, d_free.ref_speed_m_s), max(capped, d_cap.ref_speed_m_s)
    assert free == pytest.approx(5.0)
    assert capped == pytest.approx(2.0)
