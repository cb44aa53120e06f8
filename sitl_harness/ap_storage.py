"""ArduCopter's mission storage: an uploaded item packed into its own command record and back.

ArduPilot does not keep MAVLink items; it keeps a compact command per item (its AP_Mission
`Mission_Command`): the command id, a 16-bit `p1`, and one content record chosen by the
command, a location (lat, lon in degE7, altitude in integer centimetres, frame flags), a speed
change or a delay. What a ground station reads back is rebuilt from that record, so every
field the record lacks comes back as ArduPilot's default. Measured on ArduCopter V4.7.0-dev
SITL (README, "What the simulator models"):

- NAV_WAYPOINT / NAV_TAKEOFF / NAV_LAND: p1 = param1 as uint16 (hold seconds, abort altitude),
  the location; NAV_LAND's param4 comes back as the sign of a stored direction flag (+1 / -1);
  every other param comes back 0.
- DO_CHANGE_SPEED: speed type, target speed, throttle (param1-3); frame 0, no position.
- NAV_DELAY: its four params as floats; frame 0, no position.
- INT frames are stored as their non-INT twin (6 -> 3); autocontinue is not stored (1).

Other commands are kept as uploaded: this model claims only what was measured.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # mission_store imports this module
    from sitl_harness.mission_store import StoredItem

_F32 = struct.Struct("<f")

NAV_WAYPOINT, NAV_LAND, NAV_TAKEOFF, NAV_DELAY, DO_CHANGE_SPEED = 16, 21, 22, 93, 178
_LOCATION_COMMANDS = frozenset({NAV_WAYPOINT, NAV_LAND, NAV_TAKEOFF})
_REPORTED_FRAME = {5: 0, 6: 3, 11: 10}


def _as_float32(value: float) -> float:
    out: float = _F32.unpack(_F32.pack(value))[0]
    return out


@dataclass(frozen=True, slots=True)
class Location:
    """AP_Mission's location record: degE7, centimetres, the frame it was given in."""

    lat_e7: int
    lon_e7: int
    alt_cm: int
    frame: int
    ccw: bool  # the direction flag (loiter_ccw), set from a negative param4


def _p1(value: float) -> int:
    """ArduPilot's uint16 p1: a float param cast to an unsigned 16-bit integer (wraps)."""
    return int(value) & 0xFFFF if math.isfinite(value) else 0


def _pack_location(item: StoredItem) -> Location:
    alt_cm = int(_as_float32(_as_float32(item.z) * 100.0)) if math.isfinite(item.z) else 0
    frame = _REPORTED_FRAME.get(item.frame, item.frame)
    return Location(item.x, item.y, alt_cm, frame, ccw=item.param4 < 0)


def stored(item: StoredItem) -> StoredItem:
    """`item` as ArduCopter reads it back after storing it (see the module doc)."""
    if item.command in _LOCATION_COMMANDS:
        loc = _pack_location(item)
        param4 = (-1.0 if loc.ccw else 1.0) if item.command == NAV_LAND else 0.0
        return replace(
            item,
            frame=loc.frame,
            autocontinue=1,
            param1=float(_p1(item.param1)),
            param2=0.0,
            param3=0.0,
            param4=param4,
            x=loc.lat_e7,
            y=loc.lon_e7,
            z=_as_float32(loc.alt_cm / 100.0),
        )
    if item.command == DO_CHANGE_SPEED:
        return replace(item, frame=0, autocontinue=1, param4=0.0, x=0, y=0, z=0.0)
    if item.command == NAV_DELAY:
        return replace(item, frame=0, autocontinue=1, x=0, y=0, z=0.0)
    return item


__all__ = ["Location", "stored"]
