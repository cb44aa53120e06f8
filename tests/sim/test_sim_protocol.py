"""The simulated vehicle's side of MAVLink, on sim time and an in-memory link.

docs/reliability.md items 13-19 from the vehicle's side (both flavours where they differ), plus
commands, streams and mission execution.
"""

from __future__ import annotations

import hashlib
import itertools
import random
import struct

import pytest
from pymavlink.dialects.v20 import common as M

from sitl_harness.autopilot import px4_custom_mode
from sitl_harness.faults import FaultSettings
from sitl_harness.signing import TimestampStore, unix_to_signing_ts
from tests.support.sim_fixtures import NAN, MemoryGcs, flying, make_sim, waypoint

OFFBOARD = 393216
MISSION = 67371008
LOITER = 50593792
RTL_PX4 = px4_custom_mode(4, 5)


def heartbeat_mode(g: MemoryGcs) -> int:
    return int(g.last("HEARTBEAT").custom_mode)


# ---------------------------------------------------------------- identity, commands, streams
@pytest.mark.parametrize(
    "flavour,autopilot",
    [("px4", M.MAV_AUTOPILOT_PX4), ("ardupilot", M.MAV_AUTOPILOT_ARDUPILOTMEGA)],
)
def test_heartbeat_1hz_from_compid_1_with_custom_mode(flavour: str, autopilot: int) -> None:
    g = MemoryGcs(make_sim(flavour=flavour, sysid_base=7))
    g.advance(10.0)
    hbs = g.of_type("HEARTBEAT")
    assert 10 <= len(hbs) <= 11
    assert all(h.get_srcSystem() == 7 and h.get_srcComponent() == 1 for h in hbs)
    assert all(h.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED for h in hbs)
    assert hbs[-1].autopilot == autopilot
    assert hbs[-1].custom_mode == (LOITER if flavour == "px4" else 0)


@pytest.mark.parametrize("how", ["request_message", "capabilities"])
def test_autopilot_version_advertises_capabilities(how: str) -> None:
    """Item 19: MISSION_INT (MAVSDK refuses missions without it), COMMAND_INT, offboard."""
    g = MemoryGcs(make_sim())
    if how == "request_message":
        assert g.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == 0
    else:
        assert g.command(M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1) == 0
    av = g.last("AUTOPILOT_VERSION")
    assert av is not None
    for cap in (
        M.MAV_PROTOCOL_CAPABILITY_MISSION_INT,
        M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT,
        M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED,
        M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT,
        M.MAV_PROTOCOL_CAPABILITY_MAVLINK2,
        M.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE,
        M.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY,
    ):
        assert av.capabilities & cap, cap


def test_legacy_mission_request_is_answered_with_mission_item_int() -> None:
    """Item 19, second half (served by the mission store inside the vehicle)."""
    g = MemoryGcs(make_sim())
    plane = g.vehicle.plane
    assert g.upload([waypoint(0, plane, 0, 0, 10), waypoint(1, plane, 10, 0, 10)]) == 0
    g.send(M.MAVLink_mission_request_message(1, 1, 1, 0))
    assert g.last("MISSION_ITEM_INT").seq == 1
    assert not g.of_type("MISSION_ITEM")


def test_every_command_is_acked_and_unknown_ones_unsupported() -> None:
    g = MemoryGcs(make_sim())
    assert g.command(31337) == M.MAV_RESULT_UNSUPPORTED
    assert g.command(M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1) == M.MAV_RESULT_UNSUPPORTED
    assert g.command(M.MAV_CMD_DO_CHANGE_SPEED, 1, 3.0) == M.MAV_RESULT_ACCEPTED
    assert g.ap.cruise_speed_m_s == 3.0
    assert g.command(M.MAV_CMD_DO_CHANGE_SPEED, 1, NAN) == M.MAV_RESULT_DENIED
    assert g.command(M.MAV_CMD_NAV_TAKEOFF) == M.MAV_RESULT_DENIED  # not armed
    assert g.command(M.MAV_CMD_DO_SET_MODE, 1, 99, 0) == M.MAV_RESULT_DENIED  # no such mode
    assert g.command(M.MAV_CMD_REQUEST_MESSAGE, 12345) == M.MAV_RESULT_DENIED
    ack = g.last("COMMAND_ACK")
    assert (ack.target_system, ack.target_component) == (255, 190)
    # COMMAND_INT works too, and so does MAV_CMD_MISSION_START's refusal without a mission.
    assert g.command_int(M.MAV_CMD_MISSION_START, 0, (0, 0, 0, 0), 0, 0, 0) == M.MAV_RESULT_DENIED
    assert g.command_int(M.MAV_CMD_DO_CHANGE_SPEED, 2, (1, 4.0, -1, 0), 0, 0, 0) == 0
    assert g.ap.cruise_speed_m_s == 4.0


def test_messages_for_another_system_are_ignored() -> None:
    g = MemoryGcs(make_sim())
    assert g.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, 0, target_system=42) == -1
    assert not g.ap.armed
    assert g.ap.counters.dropped_other_target == 1
    g.send(M.MAVLink_mission_count_message(42, 1, 3, 0))
    assert not g.of_type("MISSION_REQUEST_INT")


def test_mission_capacity_setting_reaches_the_store() -> None:
    g = MemoryGcs(make_sim(mission_capacity_items=5))
    g.send(M.MAVLink_mission_count_message(g.target, 1, 6, 0))
    g.step(2)
    ack = g.last("MISSION_ACK")
    assert ack is not None and ack.type == M.MAV_MISSION_NO_SPACE
    g.clear()
    g.send(M.MAVLink_mission_count_message(g.target, 1, 5, 0))
    g.step(2)
    assert g.last("MISSION_REQUEST_INT").seq == 0


def test_arm_disarm_and_in_air_disarm_refused() -> None:
    g = flying()
    assert g.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0) == M.MAV_RESULT_DENIED
    assert g.ap.armed
    assert g.command(M.MAV_CMD_NAV_LAND) == M.MAV_RESULT_ACCEPTED
    assert g.advance_until(lambda: g.vehicle.kin.on_ground, 30)
    assert g.last("EXTENDED_SYS_STATE").landed_state in (
        M.MAV_LANDED_STATE_LANDING,
        M.MAV_LANDED_STATE_ON_GROUND,
    )
    assert g.advance_until(lambda: not g.ap.armed, 3.0)  # PX4 COM_DISARM_LAND 2 s
    g.advance(1.1)
    assert g.last("EXTENDED_SYS_STATE").landed_state == M.MAV_LANDED_STATE_ON_GROUND
    assert not g.last("HEARTBEAT").base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED


def test_rtl_returns_home_and_lands() -> None:
    g = flying()
    g.vehicle.kin.north_m = 60.0
    assert g.command(M.MAV_CMD_NAV_RETURN_TO_LAUNCH) == 0
    assert heartbeat_mode(g) == RTL_PX4
    assert g.advance_until(lambda: not g.ap.armed, 90)
    k = g.vehicle.kin
    assert abs(k.north_m) < 2.0 and abs(k.east_m) < 2.0 and k.on_ground


def test_set_message_interval_and_request_message() -> None:
    g = MemoryGcs(make_sim())
    gpi = M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
    g.advance(2.0)
    assert 9 <= len(g.of_type("GLOBAL_POSITION_INT")) <= 11  # default 5 Hz
    assert g.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, gpi, 50_000) == 0  # 20 Hz
    g.clear()
    g.advance(2.0)
    assert 39 <= len(g.of_type("GLOBAL_POSITION_INT")) <= 41
    assert g.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, gpi, -1) == 0
    g.clear()
    g.advance(2.0)
    assert not g.of_type("GLOBAL_POSITION_INT")
    assert g.command(M.MAV_CMD_GET_MESSAGE_INTERVAL, gpi) == 0
    assert g.last("MESSAGE_INTERVAL").interval_us == -1
    assert g.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, gpi, 0) == 0  # back to default
    assert g.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION) == 0
    home = g.last("HOME_POSITION")
    assert (home.latitude, home.longitude) == (275350000, -803520000)
    # The heartbeat is mandatory: it cannot be switched off.
    assert g.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, 0, -1) == M.MAV_RESULT_DENIED


def test_telemetry_units() -> None:
    g = flying()
    gpi = g.last("GLOBAL_POSITION_INT")
    assert gpi.relative_alt == pytest.approx(g.vehicle.kin.alt_m * 1000, abs=200)  # mm
    lp = g.last("LOCAL_POSITION_NED")
    assert lp.z == pytest.approx(-g.vehicle.kin.alt_m, abs=0.2)
    assert g.last("EXTENDED_SYS_STATE").landed_state == M.MAV_LANDED_STATE_IN_AIR
    for name in (
        "SYS_STATUS",
        "ATTITUDE",
        "GPS_RAW_INT",
        "BATTERY_STATUS",
        "HOME_POSITION",
        "MISSION_CURRENT",
        "VFR_HUD",
    ):
        assert g.of_type(name), name


# ---------------------------------------------------------------- item 13: frames
def test_pure_east_velocity_moves_the_vehicle_east() -> None:
    g = flying()
    k = g.vehicle.kin
    n0, e0 = k.north_m, k.east_m
    lat0, lon0 = g.last("GLOBAL_POSITION_INT").lat, g.last("GLOBAL_POSITION_INT").lon
    g.advance(1.2, each_step=lambda: g.velocity_sp(0.0, 3.0, 0.0))
    assert g.set_mode_px4(6) == 0
    g.advance(5.0, each_step=lambda: g.velocity_sp(0.0, 3.0, 0.0))
    assert k.east_m - e0 > 12.0
    assert abs(k.north_m - n0) < 0.5
    gpi = g.last("GLOBAL_POSITION_INT")
    assert gpi.lon > lon0 + 1000 and abs(gpi.lat - lat0) < 50
    assert gpi.vy > 250 and abs(gpi.vx) < 20  # cm/s, NED
    lp = g.last("LOCAL_POSITION_NED")
    assert lp.y - e0 > 12.0 and lp.vy > 2.5


def test_zero_offboard_velocity_drifts_with_the_mean_wind() -> None:
    """Offboard velocity is the paper's v: p_dot = v + w0 (the autopilot does not help)."""
    from sitl_harness.physics import WindSettings

    g = flying(wind=WindSettings(w0_n_m_s=2.0, w0_e_m_s=1.0))
    g.advance(1.2, each_step=lambda: g.velocity_sp(0.0, 0.0, 0.0))
    assert g.set_mode_px4(6) == 0
    g.advance(1.0, each_step=lambda: g.velocity_sp(0.0, 0.0, 0.0))
    k = g.vehicle.kin
    n0, e0 = k.north_m, k.east_m
    g.advance(10.0, each_step=lambda: g.velocity_sp(0.0, 0.0, 0.0))
    assert (k.north_m - n0, k.east_m - e0) == pytest.approx((20.0, 10.0), abs=0.5)


# ---------------------------------------------------------------- item 14: offboard
def test_offboard_switch_needs_more_than_one_second_of_stream() -> None:
    g = flying()
    assert g.set_mode_px4(6) == M.MAV_RESULT_TEMPORARILY_REJECTED
    g.advance(0.9, each_step=lambda: g.velocity_sp(0, 0, 0))
    assert g.set_mode_px4(6) == M.MAV_RESULT_TEMPORARILY_REJECTED
    assert heartbeat_mode(g) == LOITER
    g.advance(0.2, each_step=lambda: g.velocity_sp(0, 0, 0))
    assert g.set_mode_px4(6) == M.MAV_RESULT_ACCEPTED
    assert heartbeat_mode(g) == OFFBOARD


def test_offboard_tolerates_045_s_gaps_and_holds_after_1_s_loss() -> None:
    g = flying()
    # A 2.2 Hz stream (0.45 s gaps) is a valid stream...
    for _ in range(4):
        g.velocity_sp(0, 0, 0)
        g.advance(0.45)
    assert g.set_mode_px4(6) == M.MAV_RESULT_ACCEPTED
    for _ in range(20):
        g.velocity_sp(1.0, 0, 0)
        g.advance(0.45)
        assert g.ap.mode.value == "offboard"
    # ... a 0.96 s gap still is ...
    g.velocity_sp(1.0, 0, 0)
    g.advance(0.96)
    assert heartbeat_mode(g) == OFFBOARD
    # ... and more than 1.0 s without setpoints trips the failsafe: hold.
    g.velocity_sp(1.0, 0, 0)
    last_sp_s = g.sim.now_s
    assert g.advance_until(lambda: g.ap.mode.value == "hold", 2.0)
    assert 1.0 < g.sim.now_s - last_sp_s <= 1.0 + 2 * g.sim.dt_s
    assert heartbeat_mode(g) == LOITER
    assert any("Offboard lost" in m.text for m in g.of_type("STATUSTEXT"))
    # Holding means it stops where it is.
    g.advance(3.0)
    k = g.vehicle.kin
    n = k.north_m
    g.advance(3.0)
    assert abs(k.north_m - n) < 0.3


def test_offboard_command_is_saturated_at_v_max() -> None:
    g = flying()
    g.advance(1.2, each_step=lambda: g.velocity_sp(100.0, 0, 0))
    assert g.set_mode_px4(6) == 0
    g.advance(8.0, each_step=lambda: g.velocity_sp(100.0, 0, 0))
    vx = g.last("GLOBAL_POSITION_INT").vx / 100.0
    assert vx == pytest.approx(g.vehicle.kin.limits.max_speed_m_s, abs=0.05)


def test_offboard_global_int_position_setpoint() -> None:
    g = flying()
    lat, lon = g.vehicle.plane.to_lat_lon(30.0, -20.0)

    def sp() -> None:
        g.send(
            M.MAVLink_set_position_target_global_int_message(
                0,
                1,
                1,
                M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                0b0000_1101_1111_1000,
                round(lat * 1e7),
                round(lon * 1e7),
                15.0,
                0,
                0,
                0,
                0,
                0,
                0,
                0,
                0,
            )
        )

    g.advance(1.2, each_step=sp)
    assert g.set_mode_px4(6) == 0
    g.advance(20.0, each_step=sp)
    k = g.vehicle.kin
    assert (k.north_m, k.east_m, k.alt_m) == pytest.approx((30.0, -20.0, 15.0), abs=0.5)


def test_ardupilot_guided_velocity_times_out_after_3_s() -> None:
    g = flying("ardupilot")
    assert heartbeat_mode(g) == 4  # GUIDED
    g.advance(2.0, each_step=lambda: g.velocity_sp(2.0, 0, 0))
    k = g.vehicle.kin
    g.advance(2.5)  # no setpoints: still within 3 s, still moving
    assert k.vn_m_s > 1.5
    assert g.advance_until(lambda: k.vn_m_s < 0.5, 1.5)
    assert any("Guided setpoint timeout" in m.text for m in g.of_type("STATUSTEXT"))
    assert heartbeat_mode(g) == 4  # stops, stays in GUIDED
    n = k.north_m
    g.advance(5.0)
    assert abs(k.north_m - n) < 2.0


def test_ardupilot_ignores_setpoints_outside_guided() -> None:
    g = MemoryGcs(make_sim(flavour="ardupilot"))
    g.velocity_sp(1, 0, 0)
    assert g.ap.counters.setpoints_rejected == 1 and g.ap.counters.setpoints == 0
    assert g.set_mode_ap(4) == 0  # GUIDED needs no prior stream in ArduCopter
    g.velocity_sp(1, 0, 0)
    assert g.ap.counters.setpoints == 1


# ---------------------------------------------------------------- item 15: GCS loss failsafe
@pytest.mark.parametrize(
    "flavour,action,timeout_s,expected",
    [
        ("px4", "rtl", 5.0, RTL_PX4),
        ("px4", "hold", 10.0, LOITER),
        ("ardupilot", "rtl", 5.0, 6),
    ],
)
def test_gcs_heartbeat_loss_failsafe_at_configured_time(
    flavour: str, action: str, timeout_s: float, expected: int
) -> None:
    g = flying(flavour, gcs_loss_action=action, gcs_loss_timeout_s=timeout_s)
    if flavour == "px4":  # leave the default mode so the switch to hold is visible
        g.advance(1.2, each_step=lambda: g.velocity_sp(0, 0, 0))
        assert g.set_mode_px4(6) == 0
    g.heartbeat_hz = 0.0  # the GCS goes silent ...
    last_hb_s = max(m for m in [g.ap._gcs_last_s] if m is not None)
    keep_offboard = (lambda: g.velocity_sp(0, 0, 0)) if flavour == "px4" else None
    before = heartbeat_mode(g)
    g.advance(timeout_s - 0.1 - (g.sim.now_s - last_hb_s), each_step=keep_offboard)
    assert heartbeat_mode(g) == before
    assert g.advance_until(lambda: heartbeat_mode(g) == expected, 0.3, each_step=keep_offboard)
    assert timeout_s < g.sim.now_s - last_hb_s <= timeout_s + 0.1
    assert any("GCS connection lost" in m.text for m in g.of_type("STATUSTEXT"))
    g.heartbeat_hz = 1.0
    g.advance(1.0)
    assert any("GCS connection regained" in m.text for m in g.of_type("STATUSTEXT"))


def test_gcs_loss_action_none_keeps_flying() -> None:
    g = flying(gcs_loss_action="none")
    g.heartbeat_hz = 0.0
    g.advance(12.0)
    assert heartbeat_mode(g) == LOITER and g.ap.armed
    assert any("GCS connection lost" in m.text for m in g.of_type("STATUSTEXT"))


# ---------------------------------------------------------------- item 16: robust parsing
def _frame_with_valid_crc(msgid: int, payload: bytes, seq: int = 0) -> bytes:
    from pymavlink.generator.mavcrc import x25crc

    header = struct.pack(
        "<BBBBBBBHB", 0xFD, len(payload), 0, 0, seq, 255, 190, msgid & 0xFFFF, msgid >> 16
    )
    crc = x25crc(header[1:] + payload)
    cls = M.mavlink_map.get(msgid)
    if cls is not None:
        crc.accumulate(bytes([cls.crc_extra]))
    return header + payload + struct.pack("<H", crc.crc)


def test_malformed_input_is_counted_dropped_and_service_continues() -> None:
    g = MemoryGcs(make_sim())
    codec = g.vehicle.codec
    rng = random.Random(3)
    good = g.pack(
        M.MAVLink_command_long_message(
            1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0
        )
    )
    g.send_raw(bytes(rng.randrange(256) for _ in range(200)))  # random bytes
    g.send_raw(good[:-5])  # truncated
    bad_crc = bytearray(good)
    bad_crc[-1] ^= 0xFF
    g.send_raw(bytes(bad_crc))  # bad CRC
    g.send_raw(_frame_with_valid_crc(60000, b"\x01\x02\x03"))  # unknown msgid
    mutated = bytearray(good[10:-2])
    mutated[0:4] = struct.pack("<f", float("nan"))
    g.send_raw(_frame_with_valid_crc(M.MAVLINK_MSG_ID_COMMAND_LONG, bytes(mutated)))
    c = codec.counters
    assert c["bad_data"] >= 2 and c["unknown_msgid"] == 1 and c["truncated"] >= 1
    # The truncated frame did not swallow the next datagram, and the vehicle still answers.
    g.clear()
    g.send_raw(good)
    assert g.last("AUTOPILOT_VERSION") is not None
    assert g.vehicle.errors == 0


# ---------------------------------------------------------------- item 17: sequence numbers
def test_outgoing_sequence_wraps_and_incoming_loss_is_estimated_across_the_wrap() -> None:
    g = MemoryGcs(make_sim())
    g.advance(20.0)
    seqs = [m.get_seq() for m in g.inbox]
    assert max(seqs) == 255 and min(seqs) == 0
    wraps = [i for i in range(1, len(seqs)) if seqs[i] < seqs[i - 1]]
    assert wraps and all(seqs[i] == 0 and seqs[i - 1] == 255 for i in wraps)
    assert all((b - a) & 0xFF == 1 for a, b in itertools.pairwise(seqs))
    rx = g.vehicle.codec.rx
    g.mav.seq = 250
    hb = M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3)
    for i in range(12):  # 250..255, 0..5; drop 253 and 1 on the way
        data = g.pack(hb)
        if (250 + i) % 256 not in (253, 1):
            g.send_raw(data)
    assert (rx.received, rx.lost, rx.duplicates) == (10, 2, 0)
    assert rx.loss_ratio == pytest.approx(2 / 12)
    g.send_raw(data)  # a duplicate is not a loss
    assert (rx.lost, rx.duplicates) == (2, 1)


def test_fault_injection_is_seeded_and_loses_about_p() -> None:
    sim_a = make_sim(faults_out=FaultSettings(loss=0.2), seed=5)
    sim_b = make_sim(faults_out=FaultSettings(loss=0.2), seed=5)
    a, b = MemoryGcs(sim_a), MemoryGcs(sim_b)
    a.advance(30.0)
    b.advance(30.0)
    assert a.raw == b.raw
    inj = sim_a.vehicles[0].fault_out
    assert inj.counters["lost"] / inj.counters["offered"] == pytest.approx(0.2, abs=0.04)
    # The GCS side sees the loss through sequence gaps.
    seqs = [m.get_seq() for m in a.inbox]
    gaps = sum(((y - x) & 0xFF) - 1 for x, y in itertools.pairwise(seqs))
    assert gaps == pytest.approx(inj.counters["lost"], abs=2)


# ---------------------------------------------------------------- item 18: signing
KEY = bytes(range(32))
NOW_UNIX = 1_700_000_000.0


def _signed_vehicle(tmp_path: object = None) -> MemoryGcs:
    sim = make_sim(signing_key=KEY)
    return MemoryGcs(sim, signing_key=KEY, signing_ts=unix_to_signing_ts(NOW_UNIX))


def _sig_ok(frame: bytes, key: bytes) -> bool:
    return hashlib.sha256(key + frame[:-6]).digest()[:6] == frame[-6:]


def test_signing_outgoing_frames_are_signed() -> None:
    g = _signed_vehicle()
    g.advance(1.0)
    assert g.raw and all(f[2] & 1 and _sig_ok(f, KEY) for f in g.raw)
    ts = [struct.unpack("<Q", f[-12:-6] + b"\0\0")[0] for f in g.raw]
    assert all(b > a for a, b in itertools.pairwise(ts))
    assert ts[0] >= unix_to_signing_ts(NOW_UNIX)


def test_signing_rejects_unsigned_wrong_key_replayed_and_too_old() -> None:
    g = _signed_vehicle()
    v = g.vehicle.codec.verifier
    arm = M.MAVLink_command_long_message(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, 242, 0, 0, 0, 0, 0, 0)
    good = g.pack(arm)
    g.send_raw(good)
    assert g.of_type("COMMAND_ACK") and v.counters.accepted == 1
    g.clear()
    g.send_raw(good)  # replay of the very same frame
    assert v.counters.replayed == 1 and not g.of_type("COMMAND_ACK")
    unsigned = MemoryGcs(g.sim)
    unsigned.send(arm)
    assert v.counters.unsigned == 1 and not unsigned.of_type("COMMAND_ACK")
    wrong = MemoryGcs(g.sim, signing_key=bytes(32), signing_ts=unix_to_signing_ts(NOW_UNIX) + 5)
    wrong.send(arm)
    assert v.counters.bad_signature == 1 and not wrong.of_type("COMMAND_ACK")
    # A new stream (other compid) 2 minutes behind our clock is too old; 30 s behind is fine.
    old = MemoryGcs(
        g.sim, compid=191, signing_key=KEY, signing_ts=unix_to_signing_ts(NOW_UNIX - 120)
    )
    old.send(arm)
    assert v.counters.too_old == 1 and not old.of_type("COMMAND_ACK")
    recent = MemoryGcs(
        g.sim, compid=192, signing_key=KEY, signing_ts=unix_to_signing_ts(NOW_UNIX - 30)
    )
    recent.send(arm)
    assert recent.of_type("COMMAND_ACK")


def test_forged_future_timestamp_does_not_lock_out_the_genuine_stream() -> None:
    g = _signed_vehicle()
    v = g.vehicle.codec.verifier
    hb = M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3)
    g.send(hb)
    # Forge: the genuine header and link id, a timestamp a year ahead, a made-up signature.
    frame = bytearray(g.pack(hb))
    future = unix_to_signing_ts(NOW_UNIX + 365 * 86400)
    frame[-12:-6] = struct.pack("<Q", future)[:6]
    frame[-6:] = b"forged"
    g.send_raw(bytes(frame))
    assert v.counters.bad_signature == 1
    g.clear()
    g.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION)
    assert g.of_type("HOME_POSITION"), "genuine stream locked out"
    assert max(v.streams.values()) < future


def test_signing_timestamp_never_goes_backwards_across_restart(tmp_path: object) -> None:
    from pathlib import Path

    state = Path(str(tmp_path)) / "ts.txt"
    wall = [NOW_UNIX]
    store = TimestampStore(state, wall_clock_s=lambda: wall[0])
    sent = [store.next() for _ in range(1000)]
    # Restart with the wall clock an hour behind (e.g. no RTC): still strictly ahead.
    wall[0] = NOW_UNIX - 3600
    again = TimestampStore(state, wall_clock_s=lambda: wall[0])
    assert again.next() > max(sent)
    # Same at the vehicle level: a restarted simulator keeps signing ahead of itself.
    d = Path(str(tmp_path)) / "state"
    first = make_sim(signing_key=KEY, signing_state_dir=d)
    ga = MemoryGcs(first)
    ga.advance(2.0)
    first.close()
    from sitl_harness.sim import SimSettings, Simulation

    second = Simulation(
        SimSettings(signing_key=KEY, signing_state_dir=d), wall_clock_s=lambda: NOW_UNIX - 3600
    )
    gb = MemoryGcs(second)
    gb.advance(0.1)

    def ts(f: bytes) -> int:
        return int(struct.unpack("<Q", f[-12:-6] + b"\0\0")[0])

    assert ts(gb.raw[0]) > max(ts(f) for f in ga.raw)


# ---------------------------------------------------------------- mission execution
@pytest.mark.parametrize("flavour", ["px4", "ardupilot"])
def test_auto_mission_flies_items_in_order_and_lands(flavour: str) -> None:
    g = MemoryGcs(make_sim(flavour=flavour))
    g.heartbeat_hz = 1.0
    plane = g.vehicle.plane
    base = 0 if flavour == "px4" else 1
    items = [waypoint(0, plane, 0, 0, 0)] if flavour == "ardupilot" else []
    items.append(waypoint(base, plane, 0, 0, 12, M.MAV_CMD_NAV_TAKEOFF))
    items.append(
        M.MAVLink_mission_item_int_message(
            0,
            1,
            base + 1,
            M.MAV_FRAME_MISSION,
            M.MAV_CMD_DO_CHANGE_SPEED,
            0,
            1,
            1,
            3.0,
            -1,
            0,
            0,
            0,
            0,
            0,
        )
    )
    items.append(waypoint(base + 2, plane, 50, 0, 12, p2=1.0))
    items.append(waypoint(base + 3, plane, 50, 40, 12, p1=2.0))  # hold 2 s
    items.append(waypoint(base + 4, plane, 0, 40, 0, M.MAV_CMD_NAV_LAND))
    assert g.upload(items) == M.MAV_MISSION_ACCEPTED
    if flavour == "px4":
        assert g.set_mode_px4(4, 4) == 0
        assert heartbeat_mode(g) == MISSION
    else:
        assert g.command(M.MAV_CMD_MISSION_START, 0, 0) == 0
        assert heartbeat_mode(g) == 3
    assert g.arm() == 0
    k = g.vehicle.kin
    speeds: list[float] = []

    def watch() -> None:
        cur = g.last("MISSION_CURRENT")
        if cur is not None and cur.seq == base + 2 and 10 < k.north_m < 40:
            speeds.append(float(abs(g.last("GLOBAL_POSITION_INT").vx)) / 100)

    assert g.advance_until(lambda: not g.ap.armed, 180, each_step=watch)
    reached = [m.seq for m in g.of_type("MISSION_ITEM_REACHED")]
    assert reached == sorted(set(reached)) and reached[-1] == base + 4
    assert 0 not in reached or flavour == "px4"
    assert {base, base + 2, base + 3} <= set(reached)
    assert (k.north_m, k.east_m) == pytest.approx((0.0, 40.0), abs=1.5) and k.on_ground
    assert speeds and max(speeds) == pytest.approx(3.0, abs=0.2)  # DO_CHANGE_SPEED honoured
    currents = [m.seq for m in g.of_type("MISSION_CURRENT")]
    assert base + 2 in currents and base + 3 in currents
    assert g.last("MISSION_CURRENT").mission_state == M.MISSION_STATE_COMPLETE


def test_set_current_jumps_and_mission_changes_reset() -> None:
    g = MemoryGcs(make_sim())
    plane = g.vehicle.plane
    items = [waypoint(i, plane, 10 * i, 0, 10) for i in range(5)]
    assert g.upload(items) == 0
    g.send(M.MAVLink_mission_set_current_message(1, 1, 3))
    assert g.last("MISSION_CURRENT").seq == 3
    assert g.upload(items[:2]) == 0
    g.step()
    assert g.ap.mission_current == 0
