"""Plans -> MAVLink mission items, in the PX4 or the ArduPilot flavour.

PX4: seq 0 is NAV_TAKEOFF; positions in MAV_FRAME_GLOBAL_RELATIVE_ALT_INT. ArduPilot: seq 0 is the
home position (MAV_FRAME_GLOBAL, overwritten by the vehicle when it arms), then the same items in
MAV_FRAME_GLOBAL_RELATIVE_ALT, which is what ArduPilot reports back. Coordinates are
``round(deg * 1e7)`` (MAVLink's MISSION_ITEM_INT).

Pond sampling (`mission_items` on a sampling plan): each pond is ``approach`` (NAV_WAYPOINT at
the AUP's altitude above the sample point), then ``sample``, then ``climb`` back to that altitude
above the point, so the AUP goes down and up vertically, clear of the levees. To hover, both
flavours fly NAV_WAYPOINT with param1 = hold time: ``sample`` is a way-point at ``sample_alt_m``
held ``dwell_s`` seconds. To land on the water, ``sample`` is NAV_LAND, ``dwell`` NAV_DELAY
(param1 = ``dwell_s``, waiting on the water) and ``climb`` NAV_TAKEOFF. Only ArduPilot (ArduCopter)
takes off again within a mission: with MIS_OPTIONS bit 2 (ContinueAfterLand) set, a NAV_LAND whose
next NAV command is a NAV_TAKEOFF (NAV_DELAY in between is skipped by that check) leaves it armed
and the mission goes on (``ModeAuto::verify_land``, ``AP_Mission::
continue_after_land_check_for_takeoff``); DISARM_DELAY must be 0 or longer than the dwell, or it
disarms on the water. PX4 disarms after a landing (COM_DISARM_LAND) and resets its mission on
disarming; landing and taking off again within one mission is not supported there (PX4's
maintainers in MAVSDK-Python #548), so landing to sample is refused for PX4
(`gcs.planning.plan.PlanParams`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from gcs.core.frames import EastNorth
from gcs.core.geo import GeoReference
from gcs.mavlink.items import (
    MAV_CMD_DO_CHANGE_SPEED,
    MAV_CMD_NAV_DELAY,
    MAV_CMD_NAV_LAND,
    MAV_CMD_NAV_TAKEOFF,
    MAV_CMD_NAV_WAYPOINT,
    MAV_FRAME_GLOBAL,
    MAV_FRAME_GLOBAL_RELATIVE_ALT,
    MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    MAV_FRAME_MISSION,
    MAV_MISSION_TYPE_MISSION,
    SPEED_TYPE_GROUNDSPEED,
    MissionItem,
    to_e7,
)
from gcs.planning.plan import AupPlan, PlanParams


@dataclass(frozen=True, slots=True)
class _Step:
    frame: int
    command: int
    params: tuple[float, float, float, float]
    point_m: EastNorth | None  # local position, None for items without one
    z: float
    kind: str


def mission_items(
    aup: AupPlan, params: PlanParams, georef: GeoReference
) -> tuple[MissionItem, ...]:
    """The mission of one AUP in the flavour of ``params``."""
    ardupilot = params.flavour == "ardupilot"
    frame = MAV_FRAME_GLOBAL_RELATIVE_ALT if ardupilot else MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    # PX4 keeps its heading mode for NaN yaw; ArduPilot ignores the waypoint yaw param (0).
    yaw = 0.0 if ardupilot else math.nan
    nav = (0.0, params.acceptance_radius_m, 0.0, yaw)
    steps: list[_Step] = []
    if ardupilot:
        steps.append(
            _Step(MAV_FRAME_GLOBAL, MAV_CMD_NAV_WAYPOINT, (0, 0, 0, 0), aup.home_m, 0, "home")
        )
    steps.append(
        _Step(frame, MAV_CMD_NAV_TAKEOFF, (0, 0, 0, yaw), aup.home_m, aup.alt_m, "takeoff")
    )
    speed = (SPEED_TYPE_GROUNDSPEED, params.speed_m_s, -1.0, 0.0)
    steps.append(_Step(MAV_FRAME_MISSION, MAV_CMD_DO_CHANGE_SPEED, speed, None, 0.0, "speed"))
    for area in aup.areas:
        for point, kind in area.waypoints:
            steps.append(_Step(frame, MAV_CMD_NAV_WAYPOINT, nav, point, aup.alt_m, kind))
    for visit in aup.visits:
        steps.extend(_sample_steps(visit.point_m, aup.alt_m, params, frame, nav))
    steps.append(_Step(frame, MAV_CMD_NAV_LAND, (0, 0, 0, yaw), aup.land_m, 0.0, "land"))
    lat_lon = iter(georef.points_to_lat_lon([s.point_m for s in steps if s.point_m is not None]))
    items = []
    for seq, step in enumerate(steps):
        x = y = 0
        if step.point_m is not None:
            lat, lon = next(lat_lon)
            x, y = to_e7(lat), to_e7(lon)
        p1, p2, p3, p4 = (float(v) for v in step.params)
        items.append(
            MissionItem(
                seq,
                step.frame,
                step.command,
                int(seq == 0),
                1,
                p1,
                p2,
                p3,
                p4,
                x,
                y,
                float(step.z),
                MAV_MISSION_TYPE_MISSION,
                step.kind,
            )
        )
    return tuple(items)


def _sample_steps(
    point_m: EastNorth,
    alt_m: float,
    params: PlanParams,
    frame: int,
    nav: tuple[float, float, float, float],
) -> list[_Step]:
    """One pond's sample: approach, sample (hover or land), [dwell,] climb (see the module doc)."""
    steps = [_Step(frame, MAV_CMD_NAV_WAYPOINT, nav, point_m, alt_m, "approach")]
    if params.sample == "hover":
        hold = (params.dwell_s, nav[1], nav[2], nav[3])
        steps.append(
            _Step(frame, MAV_CMD_NAV_WAYPOINT, hold, point_m, params.sample_alt_m, "sample")
        )
        steps.append(_Step(frame, MAV_CMD_NAV_WAYPOINT, nav, point_m, alt_m, "climb"))
        return steps
    yaw = nav[3]
    # NAV_DELAY: param1 seconds; hour, minute, second -1 (not a time of day).
    delay = (params.dwell_s, -1.0, -1.0, -1.0)
    steps += [
        _Step(frame, MAV_CMD_NAV_LAND, (0, 0, 0, yaw), point_m, 0.0, "sample"),
        _Step(MAV_FRAME_MISSION, MAV_CMD_NAV_DELAY, delay, None, 0.0, "dwell"),
        _Step(frame, MAV_CMD_NAV_TAKEOFF, (0, 0, 0, yaw), point_m, alt_m, "climb"),
    ]
    return steps
