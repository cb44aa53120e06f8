"""Plan files: ``plan.json`` (haucs-plan/1), QGroundControl ``.plan``, ``QGC WPL 110`` and GeoJSON.

Everything is rendered to text in memory first and then written file by file through a temporary
name and an atomic rename, so a failure never leaves a half-written plan behind.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from pathlib import Path
from typing import Any

from gcs import __version__
from gcs.core.frames import EastNorth, LatLon
from gcs.core.geo import GeoReference
from gcs.mavlink.items import MAV_CMD_NAV_WAYPOINT, MAV_FRAME_GLOBAL, MissionItem
from gcs.planfile.missions import mission_items
from gcs.planfile.read import PLAN_FORMAT
from gcs.planning.plan import AupPlan, FarmPlan, PlanParams
from gcs.planning.sampling import SAMPLE_TOLERANCE_M
from gcs.planning.sorties import Sortie

#: QGroundControl firmware and vehicle types (MAV_AUTOPILOT, MAV_TYPE) for the .plan header.
QGC_FIRMWARE = {"px4": 12, "ardupilot": 3}
MAV_TYPE_QUADROTOR = 2


def _num(value: float) -> float | None:
    """JSON has no NaN: NaN params ("autopilot default") are written as null, as QGC does."""
    return None if math.isnan(value) else value


def _lat_lon(georef: GeoReference, p: EastNorth) -> LatLon:
    ((lat, lon),) = georef.points_to_lat_lon([p])
    return LatLon(round(lat, 9), round(lon, 9))


def _lon_lat_list(georef: GeoReference, points: list[EastNorth]) -> list[list[float]]:
    """GeoJSON positions [lon, lat] of local points, to a nanodegree."""
    return [[round(v, 9) for v in ll.lonlat()] for ll in georef.points_to_lat_lon(points)]


def item_dict(item: MissionItem) -> dict[str, Any]:
    """One mission item as a JSON object (MISSION_ITEM_INT field names)."""
    return {
        "seq": item.seq,
        "frame": item.frame,
        "command": item.command,
        "current": item.current,
        "autocontinue": item.autocontinue,
        "param1": _num(item.param1),
        "param2": _num(item.param2),
        "param3": _num(item.param3),
        "param4": _num(item.param4),
        "x": item.x,
        "y": item.y,
        "z": item.z,
        "mission_type": item.mission_type,
        "kind": item.kind,
    }


def plan_document(plan: FarmPlan) -> dict[str, Any]:
    """The haucs-plan/1 document."""
    geo = plan.farm.georef
    p = plan.params
    areas = []
    aups = []
    for aup in plan.aups:
        items = mission_items(aup, p, geo)
        for area in aup.areas:
            cov = area.coverage
            areas.append(
                {
                    "id": area.area_id,
                    "name": area.name,
                    "pond": area.pond.name,
                    "feature_index": area.pond.feature_index,
                    "part_index": area.pond.part_index,
                    "aup": aup.name,
                    "method": area.method,
                    "method_reason": area.reason,
                    "cells": area.route.cells,
                    "area_m2": round(
                        area.pond.area_m2 * area.polygon_m.area / area.pond.polygon_m.area, 3
                    ),
                    "min_width_m": round(cov.pond_min_width_m, 4),
                    "min_width_azimuth_deg": round(cov.min_width.azimuth_deg, 4),
                    "usable_width_m": round(cov.min_width.width_m, 4),
                    "sweep_azimuth_deg": round(area.route.azimuth_deg, 4),
                    "lines": len(area.route.lines),
                    "spacing_m": round(area.route.spacing_m, 4),
                    "path_length_m": round(area.route.length_m, 2),
                    "coverage_ratio": round(area.coverage_ratio, 6),
                    "outside_length_m": round(area.outside_length_m, 2),
                    "warnings": list(area.warnings),
                    "waypoints": _waypoint_list(geo, area.waypoints, aup.alt_m),
                }
            )
        areas.extend(_sample_areas(plan, aup))
        home_lat, home_lon = _lat_lon(geo, aup.home_m)
        land_lat, land_lon = _lat_lon(geo, aup.land_m)
        aups.append(
            {
                "name": aup.name,
                "sysid": aup.sysid,
                "flavour": p.flavour,
                "home": {"lat_deg": home_lat, "lon_deg": home_lon},
                "land": {"lat_deg": land_lat, "lon_deg": land_lon},
                "areas": [a.area_id for a in aup.areas] + [v.area_id for v in aup.visits],
                "alt_m": aup.alt_m,
                "path_length_m": round(aup.path_length_m, 2),
                "duration_s": round(aup.duration_s, 1),
                "sorties": [_sortie_dict(aup, so) for so in aup.sorties],
                "items": [item_dict(i) for i in items],
            }
        )
    doc: dict[str, Any] = {
        "format": PLAN_FORMAT,
        "generator": f"haucs {__version__}",
        "farm": plan.farm.source,
        "georef": {"lat_deg": geo.lat_deg, "lon_deg": geo.lon_deg},
        "params": {
            "swath_m": p.swath_m,
            "margin_m": p.margin_m,
            "alt_m": p.alt_m,
            "speed_m_s": p.speed_m_s,
            "climb_m_s": p.climb_m_s,
            "observation_points": p.observation_points,
            "acceptance_radius_m": p.acceptance_radius_m,
            "turn_s": p.turn_s,
            "layer_m": p.layer_m,
            "aups": p.aups,
            "flavour": p.flavour,
            # One point shared by every AUP (else null); every given point in the list.
            "home_lat_lon_deg": _shared(p.homes_lat_lon_deg),
            "land_lat_lon_deg": _shared(p.lands_lat_lon_deg),
            "homes_lat_lon_deg": [list(ll) for ll in p.homes_lat_lon_deg],
            "lands_lat_lon_deg": [list(ll) for ll in p.lands_lat_lon_deg],
            "mode": p.mode,
            "endurance_s": p.endurance_s,
            "reserve_pct": p.reserve_pct,
            "swap_s": p.swap_s,
            **(_sampling_params(p) if plan.sampling is not None else {}),
        },
        "warnings": list(plan.warnings),
        "fleet": {
            "aups": len(plan.aups),
            "imbalance": round(plan.imbalance, 4),
            "min_separation_m": (
                None if math.isinf(plan.min_separation_m) else round(plan.min_separation_m, 2)
            ),
            "altitude_layers": plan.layered,
            "layer_m": p.layer_m,
        },
        "areas": areas,
        "aups": aups,
    }
    if plan.sampling is not None:
        s = plan.sampling
        doc["sampling"] = {
            **_sampling_params(p),
            "vertical_m_s": p.climb_m_s,
            "clearance_tolerance_m": SAMPLE_TOLERANCE_M,
            "round_s": round(s.round_s, 1),
            "aups": [
                {
                    "name": a.name,
                    "round_s": round(a.duration_s, 1),
                    "ponds": len(a.visits),
                    "sorties": len(a.sorties),
                }
                for a in plan.aups
            ],
            "met": s.met,
            "aups_needed": s.aups_needed,
            "max_aups": s.max_aups,
            # null: a fleet of that size leaves a pond beyond a full battery from its AUP's home
            "round_s_by_aups": [
                round(t, 1) if math.isfinite(t) else None for t in s.round_s_by_aups
            ],
            "sorties": s.sorties,
            "swaps": s.swaps,
        }
    return doc


def _sortie_dict(aup: AupPlan, sortie: Sortie) -> dict[str, Any]:
    """One sortie: the way-points it flies (indices into the AUP's way-points in flight order,
    inclusive), the ponds it samples (sampling), take-off and landing since the AUP's first
    take-off, s, and the share of a full battery it uses, %."""
    out: dict[str, Any] = {"first": sortie.first, "last": sortie.last}
    if aup.visits:
        out["ponds"] = [v.area_id for v in aup.visits[sortie.first : sortie.last + 1]]
    out |= {
        "start_s": round(sortie.start_s, 1),
        "end_s": round(sortie.end_s, 1),
        "energy_pct": round(sortie.energy_pct, 1),
    }
    return out


def _shared(points: tuple[LatLon, ...]) -> list[float] | None:
    return list(points[0]) if len(points) == 1 else None


def _waypoint_list(
    georef: GeoReference, waypoints: tuple[tuple[EastNorth, str], ...], alt_m: float
) -> list[dict[str, Any]]:
    coords = _lon_lat_list(georef, [xy for xy, _ in waypoints])
    return [
        {"lat_deg": lat, "lon_deg": lon, "alt_m": alt_m, "kind": kind}
        for (lon, lat), (_, kind) in zip(coords, waypoints, strict=True)
    ]


def _sampling_params(p: PlanParams) -> dict[str, Any]:
    return {
        "mode": p.mode,
        "sample": p.sample,
        "dwell_s": p.dwell_s,
        "revisit_s": p.revisit_s,
        "sample_alt_m": p.sample_at_m,
    }


def _sample_areas(plan: FarmPlan, aup: AupPlan) -> list[dict[str, Any]]:
    """The areas of a sampling plan: each pond with its sample point (kind "sample"), at the
    altitude it is sampled at (0 when landing on the water). There are no lines to fly."""
    alt_m = plan.params.sample_at_m
    return [
        {
            "id": v.area_id,
            "name": v.pond.name,
            "pond": v.pond.name,
            "feature_index": v.pond.feature_index,
            "part_index": v.pond.part_index,
            "aup": aup.name,
            "method": "sample",
            "method_reason": (
                f"pole of inaccessibility: {v.clearance_m:.2f} m from the nearest edge, within "
                f"{SAMPLE_TOLERANCE_M:g} m of the most any point of the pond has"
            ),
            "area_m2": round(v.pond.area_m2, 3),
            "clearance_m": round(v.clearance_m, 3),
            "lines": 0,
            "path_length_m": 0.0,
            "warnings": [],
            "waypoints": _waypoint_list(plan.farm.georef, ((v.point_m, "sample"),), alt_m),
        }
        for v in aup.visits
    ]


def qgc_plan(doc_aup: dict[str, Any], params: dict[str, Any]) -> dict[str, Any]:
    """A QGroundControl plan file (fileType Plan, mission version 2) for one AUP."""
    home = doc_aup["home"]
    items: list[dict[str, Any]] = []
    for it in list(doc_aup["items"]):
        if it["kind"] == "home":  # QGC keeps home as plannedHomePosition, not as an item
            continue
        positional = it["x"] != 0 or it["y"] != 0
        items.append(
            {
                "type": "SimpleItem",
                "autoContinue": bool(it["autocontinue"]),
                "command": it["command"],
                "doJumpId": len(items) + 1,
                "frame": it["frame"],
                "params": [
                    it["param1"],
                    it["param2"],
                    it["param3"],
                    it["param4"],
                    it["x"] / 1e7 if positional else 0,
                    it["y"] / 1e7 if positional else 0,
                    it["z"],
                ],
                "Altitude": it["z"],
                "AltitudeMode": 1,
                "AMSLAltAboveTerrain": None,
            }
        )
    return {
        "fileType": "Plan",
        "version": 1,
        "groundStation": "haucs",
        "mission": {
            "version": 2,
            "firmwareType": QGC_FIRMWARE[doc_aup["flavour"]],
            "vehicleType": MAV_TYPE_QUADROTOR,
            "cruiseSpeed": params["speed_m_s"],
            "hoverSpeed": params["speed_m_s"],
            "globalPlanAltitudeMode": 1,
            "plannedHomePosition": [home["lat_deg"], home["lon_deg"], 0],
            "items": items,
        },
        "geoFence": {"circles": [], "polygons": [], "version": 2},
        "rallyPoints": {"points": [], "version": 2},
    }


def _wpl_num(value: float | None) -> str:
    return "nan" if value is None else repr(float(value))


def waypoints_text(doc_aup: dict[str, Any]) -> str:
    """``QGC WPL 110`` text. Row 0 is always home (the format's convention: QGroundControl and
    Mission Planner read row 0 as home); for PX4 the mission proper starts at row 1."""
    rows = list(doc_aup["items"])
    if rows and rows[0]["kind"] != "home":
        home = doc_aup["home"]
        rows = [
            {
                "seq": 0,
                "current": 1,
                "frame": MAV_FRAME_GLOBAL,
                "command": MAV_CMD_NAV_WAYPOINT,
                "param1": 0.0,
                "param2": 0.0,
                "param3": 0.0,
                "param4": 0.0,
                "x": round(home["lat_deg"] * 1e7),
                "y": round(home["lon_deg"] * 1e7),
                "z": 0.0,
                "autocontinue": 1,
            },
            *({**r, "current": 0} for r in rows),
        ]
    lines = ["QGC WPL 110"]
    for seq, r in enumerate(rows):
        lines.append(
            "\t".join(
                [
                    str(seq),
                    str(r["current"]),
                    str(r["frame"]),
                    str(r["command"]),
                    _wpl_num(r["param1"]),
                    _wpl_num(r["param2"]),
                    _wpl_num(r["param3"]),
                    _wpl_num(r["param4"]),
                    f"{r['x'] / 1e7:.7f}",
                    f"{r['y'] / 1e7:.7f}",
                    repr(float(r["z"])),
                    str(r["autocontinue"]),
                ]
            )
        )
    return "\n".join(lines) + "\n"


def plan_geojson(plan: FarmPlan) -> dict[str, Any]:
    """Ponds, flight paths and way-points as a GeoJSON FeatureCollection for people to look at."""
    geo = plan.farm.georef
    features: list[dict[str, Any]] = []
    for pond in plan.farm.ponds:
        rings = [pond.exterior_lonlat, *pond.holes_lonlat]
        features.append(
            {
                "type": "Feature",
                "properties": {"kind": "pond", "name": pond.name},
                "geometry": {
                    "type": "Polygon",
                    "coordinates": [[list(p) for p in (*r, r[0])] for r in rings],
                },
            }
        )
    for aup in plan.aups:
        path = [aup.home_m] + [xy for xy, _ in aup.waypoints] + [aup.land_m]
        features.append(
            {
                "type": "Feature",
                "properties": {"kind": "path", "aup": aup.name},
                "geometry": {
                    "type": "LineString",
                    "coordinates": _lon_lat_list(geo, path),
                },
            }
        )
        points = [(aup.home_m, "takeoff")]
        points += list(aup.waypoints)
        points += [(aup.land_m, "land")]
        coords = _lon_lat_list(geo, [xy for xy, _ in points])
        for (_, kind), lon_lat in zip(points, coords, strict=True):
            features.append(
                {
                    "type": "Feature",
                    "properties": {"kind": kind, "aup": aup.name},
                    "geometry": {"type": "Point", "coordinates": lon_lat},
                }
            )
    return {"type": "FeatureCollection", "features": features}


def render_files(plan: FarmPlan, doc: dict[str, Any]) -> dict[str, bytes]:
    """Every text file of a plan, by file name (the picture is added by the caller)."""
    files: dict[str, bytes] = {
        "plan.json": (json.dumps(doc, allow_nan=False) + "\n").encode(),
        "plan.geojson": (json.dumps(plan_geojson(plan), allow_nan=False) + "\n").encode(),
    }
    for aup in doc["aups"]:
        files[f"{aup['name']}.plan"] = (
            json.dumps(qgc_plan(aup, doc["params"]), allow_nan=False) + "\n"
        ).encode()
        files[f"{aup['name']}.waypoints"] = waypoints_text(aup).encode()
    return files


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_files(out_dir: Path, files: dict[str, bytes]) -> list[Path]:
    """Write each file atomically (temporary name, then rename) into ``out_dir``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for name, data in files.items():
        target = out_dir / name
        fd, tmp = tempfile.mkstemp(prefix=f".{name}.", dir=out_dir)
        try:
            with os.fdopen(fd, "wb") as fh:
                fh.write(data)
            os.chmod(tmp, 0o666 & ~_umask())
            os.replace(tmp, target)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
        written.append(target)
    return written
