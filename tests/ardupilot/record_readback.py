"""Record how a real ArduCopter stores mission items: `tests/data/ardupilot/readback.json`.

    ../shared/ardupilot/sitl start 27.5253066 -80.3587754 0
    python tests/ardupilot/record_readback.py tcp:127.0.0.1:5760 \
        > tests/data/ardupilot/readback.json

Uploads `PROBE` with pymavlink (a client independent of ours) and reads it back. The file is
the ground truth for `gcs.mavlink.ardupilot` (what the read-back check expects) and for the
simulator's `sitl_harness.ap_storage`; `tests/ardupilot/test_ap_upload.py` checks that the
running SITL still stores items this way.
"""

from __future__ import annotations

import json
import math
import sys
from typing import Any

from pymavlink import mavutil

LAT_E7, LON_E7 = 275_253_066, -803_587_754
NAN = math.nan
# (frame, command, param1..4, x, y, z): every command our plans use, with the values a plan
# gives and the edge cases of each field (fractions, out-of-range, NaN, signs, INT frames).
PROBE: list[tuple[Any, ...]] = [
    (0, 16, 0, 0, 0, 0, LAT_E7, LON_E7, 0.0),  # home
    (3, 22, 0, 0, 0, NAN, LAT_E7, LON_E7, 7.0),
    (3, 22, 15.7, 2, 3, 45, LAT_E7, LON_E7, 7.0),
    (2, 178, 1, 5, -1, 0, 0, 0, 0.0),
    (3, 178, 1, 5, -1, 1, 123, 456, 9.0),
    (3, 16, 0, 1, 0, 0, LAT_E7 + 100, LON_E7, 7.0),
    (3, 16, 60.5, 1, 0, NAN, LAT_E7 + 200, LON_E7, 7.123),
    (3, 16, 0, 2.5, 3, 45, LAT_E7 + 300, LON_E7 - 50, 7.0),
    (6, 16, 0, 1, 0, 0, LAT_E7 + 400, LON_E7, 7.0),
    (0, 16, 0, 1, 0, 0, LAT_E7 + 500, LON_E7, 7.0),
    (10, 16, 0, 0, 0, 0, LAT_E7, LON_E7, 7.0),
    (3, 16, 70000, 0, 0, 0, LAT_E7 + 200, LON_E7, 7.0),
    (3, 16, -5, 0, 0, 0, LAT_E7 + 200, LON_E7, 7.129),
    (3, 16, 0.9, 0, 0, 0, LAT_E7 + 200, LON_E7, -3.5),
    (3, 16, 300, 1, 0, 0, LAT_E7 + 200, LON_E7, 1.0),
    (3, 21, 0, 0, 0, 0, LAT_E7 + 600, LON_E7, 0.0),
    (3, 21, 0, 0, 0, NAN, LAT_E7 + 600, LON_E7, 0.0),
    (3, 21, 5, 2, 3, 90, LAT_E7 + 600, LON_E7, 0.0),
    (3, 21, 0, 0, 0, -90, LAT_E7 + 600, LON_E7, 0.0),
    (2, 93, 60, -1, -1, -1, 0, 0, 0.0),
    (2, 93, 7.5, -1, -1, -1, 0, 0, 0.0),
    (2, 93, 100000, 1, 2, 3, 0, 0, 0.0),
    (3, 22, 15, 0, 0, 0, LAT_E7 + 600, LON_E7, 7.0),
    (3, 21, 0, 0, 0, 0, LAT_E7, LON_E7, 0.0),
]


def _num(v: float) -> float | None:
    return None if math.isnan(v) else v


def record(url: str) -> dict[str, Any]:
    """Upload PROBE to the vehicle at `url` and return what it reads back."""
    c = mavutil.mavlink_connection(url, source_system=255)
    hb = c.wait_heartbeat(timeout=30)
    if hb is None:
        raise SystemExit(f"no heartbeat on {url}")
    target = (c.target_system, c.target_component)
    c.mav.mission_count_send(*target, len(PROBE), 0)
    while True:
        m = c.recv_match(
            type=["MISSION_REQUEST", "MISSION_REQUEST_INT", "MISSION_ACK"], blocking=True, timeout=5
        )
        if m is None:
            raise SystemExit("upload timed out")
        if m.get_type() == "MISSION_ACK":
            if m.type != 0:
                raise SystemExit(f"upload refused: {m.type}")
            break
        f, cmd, p1, p2, p3, p4, x, y, z = PROBE[m.seq]
        c.mav.mission_item_int_send(*target, m.seq, f, cmd, 0, 1, p1, p2, p3, p4, x, y, z, 0)
    c.mav.mission_request_list_send(*target, 0)
    count = c.recv_match(type="MISSION_COUNT", blocking=True, timeout=5).count
    rows = []
    for seq in range(count):
        c.mav.mission_request_int_send(*target, seq, 0)
        r = c.recv_match(type="MISSION_ITEM_INT", blocking=True, timeout=5)
        f, cmd, p1, p2, p3, p4, x, y, z = PROBE[seq]
        rows.append(
            {
                "uploaded": [f, cmd, _num(p1), _num(p2), _num(p3), _num(p4), x, y, z],
                "read_back": [
                    r.frame,
                    r.command,
                    _num(r.param1),
                    _num(r.param2),
                    _num(r.param3),
                    _num(r.param4),
                    r.x,
                    r.y,
                    r.z,
                    r.autocontinue,
                ],
            }
        )
    c.mav.mission_ack_send(*target, 0, 0)
    version = c.recv_match(type="AUTOPILOT_VERSION", blocking=False)
    return {
        "autopilot": "ArduCopter V4.7.0-dev SITL (../shared/ardupilot)",
        "version": None if version is None else version.flight_sw_version,
        "fields": "frame, command, param1-4, x, y, z (, autocontinue); null = NaN",
        "items": rows,
    }


if __name__ == "__main__":
    json.dump(
        record(sys.argv[1] if len(sys.argv) > 1 else "tcp:127.0.0.1:5760"), sys.stdout, indent=1
    )
    sys.stdout.write("\n")
