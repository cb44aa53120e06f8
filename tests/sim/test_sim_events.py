"""Scripted weather and failures on sim time: wind steps (like changing ArduPilot SITL's SIM_WIND_*
mid-flight) and vehicles that die (dead battery, crash) while the others fly on."""

from __future__ import annotations

from typing import Any

import pytest
from pymavlink.dialects.v20 import common as M

from sitl_harness.autopilot import Mode
from sitl_harness.cli import parse_settings
from sitl_harness.physics import WindSettings, WindStep
from sitl_harness.sim import RadioOutage, SimSettings, VehicleFailure
from tests.support.sim_fixtures import MemoryGcs, flying, make_sim


def test_hovering_vehicle_drifts_with_the_new_wind_exactly_from_the_step() -> None:
    """Zero offboard velocity is ``p_dot = 0 + W`` (no compensation), so the kinematic wind part
    of every step's displacement is the wind: the old mean before T, the new one from T on."""
    step_s = 15.0
    g = flying(
        wind=WindSettings(w0_n_m_s=2.0, w0_e_m_s=1.0), wind_steps=(WindStep(step_s, -1.0, 3.0),)
    )

    def hover() -> None:
        g.velocity_sp(0.0, 0.0, 0.0)

    g.advance(1.2, each_step=hover)
    assert g.set_mode_px4(6) == M.MAV_RESULT_ACCEPTED
    g.advance(2.0, each_step=hover)  # the hold's wind compensation decays away
    k = g.vehicle.kin
    dt = g.sim.dt_s
    step_index = round(step_s / dt)
    assert g.sim.steps < step_index - 50
    while g.sim.steps < step_index + round(5.0 / dt):
        if g.sim.steps == step_index - 1:
            at_step = (k.north_m, k.east_m)
        n0, e0 = k.north_m, k.east_m
        hover()
        g.step()
        expected = (2.0, 1.0) if g.sim.steps < step_index else (-1.0, 3.0)
        assert k.wind_n_e() == expected, g.sim.now_s
        drift = ((k.north_m - n0) / dt - k.vn_m_s, (k.east_m - e0) / dt - k.ve_m_s)
        assert drift == pytest.approx(expected, abs=1e-9), g.sim.now_s
    # 5 s at the new wind: 5 m south, 15 m east; the GCS sees the new ground velocity (cm/s).
    assert (k.north_m - at_step[0], k.east_m - at_step[1]) == pytest.approx((-5.0, 15.0), abs=0.1)
    gpi = g.last("GLOBAL_POSITION_INT")
    assert (gpi.vx, gpi.vy) == pytest.approx((-100, 300), abs=5)
    assert g.ap.mode.value == "offboard"


def test_gusts_carry_on_on_top_of_the_steps_for_every_vehicle() -> None:
    """Same seed with and without steps: the winds differ by exactly the change of mean wind."""
    wind = WindSettings(w0_n_m_s=1.0, gust_sigma_m_s=1.5, gust_tau_s=2.0)
    plain = make_sim(vehicles=2, wind=wind, seed=3)
    scripted = make_sim(
        vehicles=2,
        wind=wind,
        seed=3,
        wind_steps=(WindStep(1.0, 4.0, -2.0), WindStep(2.5, 0.0, 0.0)),
    )
    first, second = round(1.0 / plain.dt_s), round(2.5 / plain.dt_s)
    for _ in range(second + 50):
        plain.step()
        scripted.step()
        n = scripted.steps
        expected = (0.0, 0.0) if n < first else (3.0, -2.0) if n < second else (-1.0, 0.0)
        for a, b in zip(plain.vehicles, scripted.vehicles, strict=True):
            (an, ae), (bn, be) = a.kin.wind_n_e(), b.kin.wind_n_e()
            assert (bn - an, be - ae) == pytest.approx(expected, abs=1e-12), n
    assert plain.vehicles[0].kin.wind_n_e() != (1.0, 0.0)  # the gusts are really there


def test_failed_vehicle_goes_silent_at_its_time_while_the_other_flies_on() -> None:
    fail_s = 3.0
    sim = make_sim(vehicles=2, failures=(VehicleFailure(1, fail_s),))
    gcs = [MemoryGcs(sim, 0), MemoryGcs(sim, 1)]
    sent_at: dict[int, list[tuple[float, str]]] = {0: [], 1: []}

    def run(seconds: float) -> None:
        for _ in range(round(seconds / sim.dt_s)):
            sim.step()
            for g in gcs:
                g.collect()
                sent_at[g.index] += [(sim.now_s, m.get_type()) for m in g.inbox]
                g.clear()

    def answers(g: MemoryGcs) -> bool:
        return g.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION) == 0

    run(fail_s - 0.5)
    assert answers(gcs[0]) and answers(gcs[1])
    run(8.0 - sim.now_s)
    for g in gcs:
        g.clear()
    assert answers(gcs[0]) and not answers(gcs[1])
    assert gcs[1].inbox == []  # no ACK, no stream: nothing at all
    last_s = max(t for t, _ in sent_at[1])
    assert fail_s - 0.25 < last_s < fail_s  # it streamed (5 Hz position) until T, not after
    hb0 = [t for t, kind in sent_at[0] if kind == "HEARTBEAT"]
    hb1 = [t for t, kind in sent_at[1] if kind == "HEARTBEAT"]
    assert len(hb1) == 3 and len(hb0) == 8 and max(hb0) > 7.0
    assert sim.vehicles[1].failed and not sim.vehicles[0].failed
    assert all(v.errors == 0 for v in sim.vehicles)


def test_a_radio_outage_silences_the_vehicle_both_ways_while_it_flies_on() -> None:
    """Out from 20 s to 50 s: nothing sent or heard; the GCS-loss failsafe (5 s) brings it
    down meanwhile (RTL over home: it lands and disarms); afterwards it is heard again, says
    so in its heartbeat, and hears commands."""
    g = flying(radio_outages=(RadioOutage(0, 20.0, 50.0),), gcs_loss_timeout_s=5.0)
    assert g.advance_until(lambda: g.sim.now_s >= 20.0, 30.0)
    g.clear()
    assert g.advance_until(lambda: g.ap.mode == Mode.RTL, 10.0)
    assert 24.0 <= g.sim.now_s <= 25.1 and g.ap.armed  # 5 s after the last heartbeat heard
    assert g.advance_until(lambda: not g.ap.armed, 20.0)  # landed before the radio is back
    assert g.inbox == [] and g.vehicle.radio_out
    assert g.advance_until(lambda: bool(g.of_type("HEARTBEAT")), 20.0)
    assert 50.0 <= g.sim.now_s <= 51.0 and not g.vehicle.radio_out
    assert not g.last("HEARTBEAT").base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    assert g.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION) == 0
    assert g.vehicle.errors == 0


def test_cli_options_reach_the_settings() -> None:
    settings, _ = parse_settings(
        [
            "--home",
            "27,-80",
            "--vehicles",
            "3",
            "--wind-step",
            "10:1,2",
            "--wind-step",
            "20.5:-3,0.5",
            "--fail",
            "2:30",
            "--fail",
            "0:0",
            "--radio-out",
            "1:60:90.5",
        ]
    )
    assert settings.wind_steps == (WindStep(10.0, 1.0, 2.0), WindStep(20.5, -3.0, 0.5))
    assert settings.failures == (VehicleFailure(2, 30.0), VehicleFailure(0, 0.0))
    assert settings.radio_outages == (RadioOutage(1, 60.0, 90.5),)


@pytest.mark.parametrize(
    "make,needle",
    [
        (lambda: WindStep(-1.0, 0.0, 0.0), "t_s=-1.0 must be >= 0"),
        (lambda: WindStep(1.0, float("nan"), 0.0), "w0_n_m_s=nan must be a finite"),
        (lambda: VehicleFailure(-1, 1.0), "index=-1 must be >= 0"),
        (lambda: VehicleFailure(0, float("inf")), "t_s=inf must be a finite"),
        (
            lambda: SimSettings(wind_steps=(WindStep(5.0, 0, 0), WindStep(5.0, 1, 0))),
            "increasing time order",
        ),
        (
            lambda: SimSettings(vehicles=2, failures=(VehicleFailure(2, 1.0),)),
            "index=2 must be < vehicles=2",
        ),
        (lambda: RadioOutage(0, 5.0, 5.0), "0 <= start_s < end_s"),
        (
            lambda: SimSettings(radio_outages=(RadioOutage(1, 1.0, 2.0),)),
            "radio_outages: index=1 must be < vehicles=1",
        ),
    ],
)
def test_settings_refuse_bad_events(make: Any, needle: str) -> None:
    with pytest.raises(ValueError, match=needle):
        make()


def test_battery_drains_over_the_endurance_and_is_swapped_on_the_ground() -> None:
    g = flying(endurance_s=100.0, battery_swap_s=5.0)
    g.clear()
    g.advance(20.0)  # armed for 20 of 100 s: 20 % more gone
    pct = [m.battery_remaining for m in g.of_type("SYS_STATUS")]
    assert pct[0] - pct[-1] in (19, 20, 21)
    assert g.command(M.MAV_CMD_NAV_LAND, 0, 0, 0, float("nan"), float("nan"), float("nan"), 0) == 0
    assert g.advance_until(lambda: not g.ap.armed, 40)  # lands and disarms itself
    g.advance(1.1)
    low = g.last("SYS_STATUS").battery_remaining
    assert low < 80
    g.clear()
    g.advance(2.5)  # 3.6 s on the ground disarmed, of the 5 s a swap takes
    assert all(m.battery_remaining == low for m in g.of_type("SYS_STATUS"))  # not yet
    assert g.advance_until(
        lambda: any(
            b"Battery swapped" in bytes(m.text, "latin-1") for m in g.of_type("STATUSTEXT")
        ),
        3.0,
    )
    g.advance(1.1)
    assert g.last("SYS_STATUS").battery_remaining == 100
