"""MAVLink mission items as the mission protocol carries them (MISSION_ITEM_INT's fields) and the
MAV_* numbers the ground station uses. Coordinates are ``round(deg * 1e7)`` (`to_e7`).

Plans become items in `gcs.planfile.missions`.
"""

from __future__ import annotations

from dataclasses import dataclass

MAV_FRAME_GLOBAL = 0
MAV_FRAME_MISSION = 2
MAV_FRAME_GLOBAL_RELATIVE_ALT = 3
MAV_FRAME_GLOBAL_RELATIVE_ALT_INT = 6
MAV_CMD_NAV_WAYPOINT = 16
MAV_CMD_NAV_RETURN_TO_LAUNCH = 20
MAV_CMD_NAV_LAND = 21
MAV_CMD_NAV_TAKEOFF = 22
MAV_CMD_NAV_DELAY = 93
MAV_CMD_DO_CHANGE_SPEED = 178
MAV_MISSION_TYPE_MISSION = 0
#: DO_CHANGE_SPEED param1: 1 = ground speed (MAVLink SPEED_TYPE_GROUNDSPEED).
SPEED_TYPE_GROUNDSPEED = 1


@dataclass(frozen=True, slots=True)
class MissionItem:
    """One MISSION_ITEM_INT. NaN params mean "autopilot default" (e.g. yaw) and stay NaN."""

    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int  # latitude * 1e7 (0 for items without a position)
    y: int  # longitude * 1e7
    z: float  # altitude, metres (relative to home in the relative frames)
    mission_type: int = MAV_MISSION_TYPE_MISSION
    # takeoff | speed | main | observation | land | home, and for sampling approach | sample |
    # dwell | climb (not sent over MAVLink)
    kind: str = ""

    @property
    def lat_deg(self) -> float:
        """Latitude in degrees."""
        return self.x / 1e7

    @property
    def lon_deg(self) -> float:
        """Longitude in degrees."""
        return self.y / 1e7


def to_e7(deg: float) -> int:
    """MAVLink's integer degrees: ``round(deg * 1e7)``."""
    return round(deg * 1e7)
