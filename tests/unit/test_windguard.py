"""The wind guard's rules on virtual time: no simulator, no clock but the one the test drives."""

from __future__ import annotations

import math

import pytest

from gcs.station.config import WindLimits
from gcs.station.windguard import (
    AUP_SIGMA_M_S,
    REPORT_MAX_AGE_S,
    WEATHER_SIGMA_M_S,
    Guard,
    WeatherReading,
    WindAction,
    WindGuard,
    WindReport,
    WindView,
    farm_wind,
    fuse_wind,
)

LIMITS = WindLimits(limit_m_s=10.0, resume_m_s=7.0, hold_s=5.0, wait_s=300.0, converge_s=20.0)


def view(
    t_s: float,
    speed_m_s: float | None,
    *,
    sources: tuple[int, ...] = (1, 2),
    flying: bool = True,
    ready: tuple[int, ...] = (2, 3),
    probe_busy: bool = True,
    gust_m_s: float | None = None,
) -> WindView:
    wind = None if speed_m_s is None else (0.0, speed_m_s)
    return WindView(t_s, wind, sources if wind else (), flying, ready, probe_busy, gust_m_s)


def run(guard: WindGuard, t0_s: float, t1_s: float, speed_m_s: float | None, **kw: object) -> list:
    """Steps once a second over [t0, t1); the decisions made, with their times."""
    out = []
    for t in range(int(t0_s), int(t1_s)):
        d = guard.step(view(float(t), speed_m_s, **kw))
        if d is not None:
            out.append((t, d))
    return out


def test_farm_wind_is_the_mean_of_converged_fresh_estimates_of_flying_aups() -> None:
    now = 100.0
    reports = [
        WindReport(1, True, 50.0, 99.5, (2.0, 4.0)),
        WindReport(2, True, 70.0, 99.9, (4.0, 0.0)),
        WindReport(3, True, 90.0, 99.9, (50.0, 50.0)),  # tracking 10 s: not converged
        WindReport(4, False, 10.0, 99.9, (50.0, 50.0)),  # on the ground
        WindReport(5, True, 10.0, now - REPORT_MAX_AGE_S, (50.0, 50.0)),  # stale
        WindReport(6, True, 10.0, 99.9, (math.nan, 1.0)),
        WindReport(7, True, None, 99.9, (50.0, 50.0)),  # not tracking
    ]
    est, sources = farm_wind(now, reports, converge_s=20.0)
    assert est == pytest.approx((3.0, 2.0))
    assert sources == [1, 2]
    assert farm_wind(now, reports[2:], converge_s=20.0) == (None, [])


def test_protect_only_after_the_wind_stayed_above_the_limit_for_hold_s() -> None:
    g = WindGuard(LIMITS)
    assert run(g, 0, 4, 11.0) == []  # 4 s above
    assert run(g, 4, 5, 9.0) == []  # a dip below the limit starts the hold over
    decisions = run(g, 5, 20, 11.0)
    assert [(t, d.action) for t, d in decisions] == [(10, WindAction.PROTECT)]
    assert decisions[0][1].wind_m_s == pytest.approx(11.0)
    assert g.state is Guard.PROTECT and g.protect and g.probe is None
    assert run(g, 20, 30, None) == []  # no estimate (everyone landed) changes nothing


def test_the_probe_goes_after_wait_s_once_nobody_flies_lowest_sysid_with_work() -> None:
    g = WindGuard(LIMITS)
    run(g, 0, 6, 11.0)  # protect at t=5
    assert g.since_s == 5.0
    assert run(g, 6, 400, None, flying=True) == []  # someone still on its way down
    assert run(g, 400, 401, None, flying=False, ready=()) == []  # nobody has work
    decisions = run(g, 401, 402, None, flying=False, ready=(3, 2))
    assert [(d.action, d.probe) for _, d in decisions] == [(WindAction.PROBE, 2)]
    assert g.state is Guard.PROBING and g.probe == 2 and g.protect


def test_the_wait_is_counted_from_the_protect_not_from_the_last_aup_down() -> None:
    g = WindGuard(LIMITS)
    run(g, 0, 6, 11.0)  # protect at 5
    assert run(g, 6, 304, None, flying=False) == []
    assert [t for t, _ in run(g, 304, 310, None, flying=False)] == [305]


def probing(g: WindGuard) -> None:
    run(g, 0, 6, 11.0)
    run(g, 6, 306, None, flying=False, ready=(2,))
    assert g.state is Guard.PROBING and g.probe == 2


def test_resume_needs_the_probes_own_estimate_below_resume_m_s() -> None:
    g = WindGuard(LIMITS)
    probing(g)
    # Between resume and limit: hysteresis, still probing.
    assert run(g, 306, 320, 8.0, sources=(2,)) == []
    # Below resume but from others only: not the probe's word.
    assert run(g, 320, 330, 5.0, sources=(1, 3)) == []
    decisions = run(g, 330, 331, 5.0, sources=(2,))
    assert [d.action for _, d in decisions] == [WindAction.RESUME]
    assert g.state is Guard.CLEAR and not g.protect and g.probe is None


def test_the_probe_in_high_wind_protects_again_and_the_wait_starts_over() -> None:
    g = WindGuard(LIMITS)
    probing(g)
    decisions = run(g, 306, 320, 12.0, sources=(2,))
    # The hold counts from 306: the estimate was None while everyone was down.
    assert [(t, d.action) for t, d in decisions] == [(311, WindAction.PROTECT)]
    assert g.state is Guard.PROTECT and g.since_s == 311.0 and g.probe is None
    assert run(g, 320, 611, None, flying=False, ready=(2,)) == []
    assert [t for t, _ in run(g, 611, 613, None, flying=False, ready=(2,))] == [611]


def test_a_probe_that_finished_or_was_lost_is_replaced_at_once() -> None:
    g = WindGuard(LIMITS)
    probing(g)
    assert run(g, 306, 310, None, probe_busy=True) == []
    decisions = run(g, 310, 311, None, probe_busy=False)
    assert [d.action for _, d in decisions] == [WindAction.REPICK]
    assert g.state is Guard.PROTECT and g.probe is None
    nxt = run(g, 311, 312, None, flying=False, ready=(3,))  # no new wait_s
    assert [(d.action, d.probe) for _, d in nxt] == [(WindAction.PROBE, 3)]


def test_the_farm_wind_weighs_the_aups_and_the_weather_station_by_their_spread() -> None:
    ws = WeatherReading(0.0, 9.0, 12.0, 1_000.0)
    assert fuse_wind(None, 0, None) is None
    assert fuse_wind(None, 0, ws) == (0.0, 9.0)  # before any AUP converged: the station alone
    assert fuse_wind((0.0, 3.0), 2, None) == (0.0, 3.0)
    # Two AUPs at 3 m/s (each 1/0.5^2 = 4) and the station at 9 m/s (1/1.5^2): 8 to 0.44.
    w_aups, w_ws = 2 / AUP_SIGMA_M_S**2, 1 / WEATHER_SIGMA_M_S**2
    expected = (3.0 * w_aups + 9.0 * w_ws) / (w_aups + w_ws)
    assert fuse_wind((0.0, 3.0), 2, ws) == pytest.approx((0.0, expected))
    assert 3.0 < expected < 3.4


def test_a_gust_above_its_limit_protects_even_in_a_mean_wind_below_the_limit() -> None:
    g = WindGuard(LIMITS)
    assert LIMITS.gust_limit_m_s == 15.0
    assert run(g, 0, 10, 6.0, gust_m_s=14.0) == []
    decisions = run(g, 10, 20, 6.0, gust_m_s=16.0)
    assert [(t, d.action) for t, d in decisions] == [(15, WindAction.PROTECT)]


def test_no_probe_is_launched_while_the_weather_station_says_the_wind_is_above_the_limit() -> None:
    g = WindGuard(LIMITS)
    run(g, 0, 6, 11.0)  # protect at 5; everyone down, the station's reading still 11 m/s
    assert run(g, 6, 600, 11.0, sources=(), flying=False) == []
    assert g.state is Guard.PROTECT
    # It drops below the limit (not yet below resume): now the probe goes to tell.
    decisions = run(g, 600, 602, 8.0, sources=(), flying=False)
    assert [(t, d.action) for t, d in decisions] == [(600, WindAction.PROBE)]
