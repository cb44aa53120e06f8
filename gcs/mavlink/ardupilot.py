"""What ArduCopter does to a mission item when it stores it, so a read-back can be checked.

ArduPilot keeps a mission as its own compact commands, not as MAVLink items: each command keeps
only the fields its handler uses, some as 16-bit integers, altitudes in integer centimetres,
and the frame only where the command has a position. A read-back is therefore what ArduPilot
*stores*, not what was sent. `stored_item` maps an uploaded item to what ArduCopter sends back
for it, so the read-back check compares like with like and still fails on every real
difference (a coordinate, command, altitude, hold time or order). The rules are those measured
on ArduCopter V4.7.0-dev SITL (`docs/ardupilot.md`, `tests/data/ardupilot/readback.json`):

| command | kept | changed |
|---|---|---|
| NAV_WAYPOINT (16) | position, frame | param1 (hold s) as uint16 (truncated, wraps); param2-4 0 |
| NAV_TAKEOFF (22) | position, frame | param1 as uint16; param2-4 0 (NaN too) |
| NAV_LAND (21) | position, frame | param1 as uint16; param2-3 0; param4 its sign, +-1 (NaN +1) |
| NAV_DELAY (93) | params 1-4 | frame 0; x, y, z 0 |
| DO_CHANGE_SPEED (178) | params 1-3 | frame 0; x, y, z 0; param4 0 |

Every item: `autocontinue` 1; an INT frame as its non-INT twin (6 -> 3); an altitude truncated
to whole centimetres in float32. Commands outside the table are returned unchanged (nothing
was measured for them, so the check stays strict). Seq 0 of a mission is home, which the
vehicle replaces with its own: the read-back skips it.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable
from dataclasses import replace

from gcs.mavlink.items import MissionItem

_F32 = struct.Struct("<f")


def _f32(value: float) -> float:
    """`value` rounded to float32 (finite values only)."""
    rounded: float = _F32.unpack(_F32.pack(value))[0]
    return rounded


def _uint16(value: float) -> float:
    """A float param stored in a uint16 field: truncated towards zero, wrapped modulo 2**16."""
    if not math.isfinite(value):
        return 0.0
    return float(math.trunc(value) % 65536)


def _zero(_: float) -> float:
    return 0.0


def _sign(value: float) -> float:
    # NAV_LAND's param4 is read back from a stored direction flag (ArduPilot's loiter_ccw).
    return -1.0 if value < 0 else 1.0


def _keep(value: float) -> float:
    return value


def altitude_stored_m(z_m: float) -> float:
    """An altitude as ArduPilot stores it: float32, times 100, truncated to whole centimetres."""
    if not math.isfinite(z_m) or abs(z_m) > 2e7:
        return z_m
    return _f32(math.trunc(_f32(_f32(z_m) * 100.0)) / 100.0)


_Rule = tuple[Callable[[float], float], ...]  # param1..param4

#: Commands with a position: frame, x, y and z are stored.
_WITH_POSITION: dict[int, _Rule] = {
    16: (_uint16, _zero, _zero, _zero),  # MAV_CMD_NAV_WAYPOINT
    22: (_uint16, _zero, _zero, _zero),  # MAV_CMD_NAV_TAKEOFF
    21: (_uint16, _zero, _zero, _sign),  # MAV_CMD_NAV_LAND
}
#: Commands without one: frame 0 and x = y = z = 0 come back.
_WITHOUT_POSITION: dict[int, _Rule] = {
    93: (_keep, _keep, _keep, _keep),  # MAV_CMD_NAV_DELAY
    178: (_keep, _keep, _keep, _zero),  # MAV_CMD_DO_CHANGE_SPEED
}
_INT_TWIN = {5: 0, 6: 3, 11: 10}  # MAV_FRAME_*_INT -> the frame ArduPilot reports

#: Commands whose storage was measured; others are compared as sent.
KNOWN_COMMANDS = frozenset(_WITH_POSITION) | frozenset(_WITHOUT_POSITION)


def stored_item(item: MissionItem) -> MissionItem:
    """The item as ArduCopter 4.7 reads it back after storing it (see the module's table)."""
    rule = _WITH_POSITION.get(item.command)
    if rule is not None:
        frame, x, y, z = _INT_TWIN.get(item.frame, item.frame), item.x, item.y, item.z
        z = altitude_stored_m(z)
    else:
        rule = _WITHOUT_POSITION.get(item.command)
        if rule is None:
            return item
        frame, x, y, z = 0, 0, 0, 0.0
    p1, p2, p3, p4 = (f(p) for f, p in zip(rule, _params(item), strict=True))
    return replace(
        item,
        frame=frame,
        autocontinue=1,
        param1=p1,
        param2=p2,
        param3=p3,
        param4=p4,
        x=x,
        y=y,
        z=z,
    )


def _params(item: MissionItem) -> tuple[float, float, float, float]:
    return item.param1, item.param2, item.param3, item.param4


__all__ = ["KNOWN_COMMANDS", "altitude_stored_m", "stored_item"]
