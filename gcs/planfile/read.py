"""The reader of plan.json (``haucs-plan/1``, written by `gcs.planfile.export`): one parse, one
validation, for the upload (`VehicleJob`: a vehicle's mission items) and for the flight
(`FlyPlan`: the same items and the way-points in the controller's frame).

`load_plan(path)` gives the per-AUP missions: sysid, name, plan flavour and `MissionItem`s (JSON
nulls are NaN params). `load_fly_plans(path)` gives `FlyPlan`s: per AUP its mission items, and
the main + observation way-points converted to (north, east) metres from the plan's ``georef``
(`GeoReference`), with the plan's altitude, cruise speed and landing point. A sampling plan (one
with a ``sampling`` block, `gcs.planning.sampling`) gives instead its sample points, in flight
order, as way-points of kind ``sample`` (one is enough), with the sample altitude, dwell, hover
/ land and vertical speed. `read_plan(path)` gives both from one read. Any defect is an
`InputError` naming the file, the field and the fix.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any

from gcs.core.errors import InputError
from gcs.core.frames import LatLon, NorthEast
from gcs.core.geo import GeoReference
from gcs.mavlink.items import MissionItem
from gcs.mavlink.protocol import FLAVOURS, MISSION
from gcs.planning.plan import SAMPLE_KINDS, PlanParams

PLAN_FORMAT = "haucs-plan/1"
_PLAN_DEFAULTS: dict[str, Any] = {f.name: f.default for f in fields(PlanParams)}

_ITEM_INT_FIELDS = ("seq", "frame", "command", "current", "autocontinue", "x", "y")
_ITEM_FLOAT_FIELDS = ("param1", "param2", "param3", "param4", "z")


@dataclass(frozen=True, slots=True)
class VehicleJob:
    """One vehicle's mission from a plan: sysid, AUP name, the plan's flavour, items."""

    sysid: int
    name: str
    plan_flavour: str | None
    items: tuple[MissionItem, ...]


def _item_from_json(where: str, index: int, raw: Any) -> MissionItem:
    if not isinstance(raw, dict):
        raise InputError(
            f"{where} item {index} is {type(raw).__name__}, not an object; "
            "re-create the plan with haucs plan"
        )
    values: dict[str, Any] = {}
    for name in _ITEM_INT_FIELDS:
        value = raw.get(name)
        if isinstance(value, bool) or not isinstance(value, int):
            raise InputError(f"{where} item {index}: {name}={value!r} must be an integer")
        values[name] = value
    for name in _ITEM_FLOAT_FIELDS:
        value = raw.get(name, None)
        if value is None and name != "z":
            values[name] = math.nan  # JSON null: "autopilot default"
            continue
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise InputError(
                f"{where} item {index}: {name}={value!r} must be a number"
                f"{' or null' if name != 'z' else ''}"
            )
        values[name] = float(value)
    mission_type = raw.get("mission_type", MISSION)
    if isinstance(mission_type, bool) or not isinstance(mission_type, int):
        raise InputError(f"{where} item {index}: mission_type={mission_type!r} must be an integer")
    kind = raw.get("kind", "")
    return MissionItem(mission_type=mission_type, kind=str(kind), **values)


def load_plan(path: Path) -> tuple[VehicleJob, ...]:
    """The per-AUP missions of a plan.json; `InputError` for any defect (see module doc)."""
    return _jobs(path, _read_doc(path))


def load_fly_plans(path: Path) -> tuple[FlyPlan, ...]:
    """The AUPs of a plan.json as `FlyPlan`s; `InputError` for any defect."""
    return read_plan(path)[1]


def read_plan(path: Path) -> tuple[tuple[VehicleJob, ...], tuple[FlyPlan, ...]]:
    """The missions and the flights of a plan.json, from one read; `InputError` for any
    defect."""
    doc = _read_doc(path)
    jobs = _jobs(path, doc)
    return jobs, _fly_plans(path, doc, jobs)


def _read_doc(path: Path) -> dict[str, Any]:
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise InputError(
            f"{path}: no such file; give the plan.json written by haucs plan"
        ) from None
    except OSError as exc:
        raise InputError(f"{path}: cannot read it ({exc.strerror})") from None
    try:
        doc = json.loads(text, parse_constant=_reject_constant)
    except json.JSONDecodeError as exc:
        raise InputError(
            f"{path}: not valid JSON ({exc.msg} at line {exc.lineno}); give the "
            "plan.json written by haucs plan"
        ) from None
    except ValueError as exc:
        raise InputError(f"{path}: {exc}") from None
    if not isinstance(doc, dict) or doc.get("format") != PLAN_FORMAT:
        found = doc.get("format") if isinstance(doc, dict) else type(doc).__name__
        raise InputError(
            f"{path}: format={found!r} is not {PLAN_FORMAT!r}; give the plan.json "
            "written by haucs plan"
        )
    return doc


def _jobs(path: Path, doc: dict[str, Any]) -> tuple[VehicleJob, ...]:
    params = doc.get("params")
    flavour = params.get("flavour") if isinstance(params, dict) else None
    if flavour is not None and flavour not in FLAVOURS:
        raise InputError(f"{path}: params.flavour={flavour!r} must be one of {FLAVOURS}")
    aups = doc.get("aups")
    if not isinstance(aups, list) or not aups:
        raise InputError(f"{path}: 'aups' must be a non-empty list of vehicles")
    jobs: list[VehicleJob] = []
    seen: set[int] = set()
    for index, aup in enumerate(aups):
        if not isinstance(aup, dict):
            raise InputError(f"{path}: aups[{index}] must be an object")
        name = str(aup.get("name", f"aup-{index + 1}"))
        sysid = aup.get("sysid")
        if isinstance(sysid, bool) or not isinstance(sysid, int) or not 1 <= sysid <= 255:
            raise InputError(f"{path}: {name}: sysid={sysid!r} must be an integer in 1..255")
        if sysid in seen:
            raise InputError(
                f"{path}: {name}: sysid {sysid} is used by two AUPs; give each AUP its own sysid"
            )
        seen.add(sysid)
        raw_items = aup.get("items")
        if not isinstance(raw_items, list) or not raw_items:
            raise InputError(f"{path}: {name}: 'items' must be a non-empty list")
        items = tuple(_item_from_json(f"{path}: {name}:", i, r) for i, r in enumerate(raw_items))
        aup_flavour = aup.get("flavour", flavour)
        if aup_flavour is not None and aup_flavour not in FLAVOURS:
            raise InputError(f"{path}: {name}: flavour={aup_flavour!r} must be one of {FLAVOURS}")
        jobs.append(VehicleJob(sysid, name, aup_flavour, items))
    return tuple(jobs)


def _reject_constant(name: str) -> Any:
    raise ValueError(f"{name} is not valid JSON (strict JSON has no NaN/Infinity; use null)")


@dataclass(frozen=True, slots=True)
class FlyPlan:
    """One AUP's flight: mission items (for upload) and the path in local (north, east) m."""

    sysid: int
    name: str
    flavour: str | None
    georef: GeoReference
    items: tuple[MissionItem, ...]
    waypoints_n_e_m: tuple[NorthEast, ...]  # main + observation (or sample) way-points, in order
    kinds: tuple[str, ...]  # "main" | "observation" | "sample", one per way-point
    seqs: tuple[int, ...]  # mission seq of each way-point
    alt_m: float  # above home
    speed_m_s: float
    land_n_e_m: NorthEast
    # Sampling (used at way-points of kind "sample"); the defaults are the planner's.
    sample: str = _PLAN_DEFAULTS["sample"]  # "hover" at sample_alt_m, or "land" on the water
    sample_alt_m: float = _PLAN_DEFAULTS["sample_alt_m"]  # above home; 0 when landing
    dwell_s: float = _PLAN_DEFAULTS["dwell_s"]  # vehicle time at the sample altitude / on the water
    climb_m_s: float = _PLAN_DEFAULTS["climb_m_s"]  # vertical speed down to the sample and back

    def to_local(self, lat_deg: float, lon_deg: float) -> NorthEast:
        """A latitude/longitude -> the point of the plan's frame, in the flight's order."""
        return self.georef.point_to_local(lon_deg, lat_deg).ne()

    def to_geo_deg(self, point_n_e_m: NorthEast) -> LatLon:
        """A point of the plan's frame -> its latitude and longitude."""
        return self.georef.point_to_geo(*point_n_e_m.en()).latlon()

    def with_sysid(self, sysid: int) -> FlyPlan:
        """The same plan for another vehicle."""
        return replace(self, sysid=sysid)


def _num(where: str, value: Any, *, lo: float, hi: float) -> float:
    if (
        isinstance(value, bool)
        or not isinstance(value, (int, float))
        or not (math.isfinite(value) and lo <= value <= hi)
    ):
        raise InputError(
            f"{where}={value!r} must be a number within {lo:g}..{hi:g}; "
            "re-create the plan with haucs plan"
        )
    return float(value)


@dataclass(frozen=True, slots=True)
class _Sampling:
    """The ``sampling`` block of a plan.json: how every sample way-point is sampled."""

    sample: str
    sample_alt_m: float
    dwell_s: float
    climb_m_s: float


def _fly_plans(
    path: Path, doc: dict[str, Any], jobs: tuple[VehicleJob, ...]
) -> tuple[FlyPlan, ...]:
    georef_doc = doc.get("georef")
    if not isinstance(georef_doc, dict):
        raise InputError(
            f"{path}: 'georef' must be an object {{lat_deg, lon_deg}}; re-create "
            "the plan with haucs plan"
        )
    georef = GeoReference(
        _num(f"{path}: georef.lat_deg", georef_doc.get("lat_deg"), lo=-90, hi=90),
        _num(f"{path}: georef.lon_deg", georef_doc.get("lon_deg"), lo=-180, hi=180),
    )
    params = doc.get("params")
    if not isinstance(params, dict):
        params = {}
    alt_m = _num(f"{path}: params.alt_m", params.get("alt_m"), lo=0.5, hi=1000.0)
    speed = _num(f"{path}: params.speed_m_s", params.get("speed_m_s"), lo=0.1, hi=50.0)
    sampling = _sampling(path, doc["sampling"]) if "sampling" in doc else None
    by_sysid = {a.get("sysid"): a for a in doc["aups"]}
    plans = []
    for job in jobs:
        plans.append(_fly_plan(path, job, by_sysid[job.sysid], georef, alt_m, speed, sampling))
    return tuple(plans)


def _sampling(path: Path, block: Any) -> _Sampling:
    where = f"{path}: sampling"
    if not isinstance(block, dict):
        raise InputError(f"{where} must be an object; re-create the plan with haucs plan")
    sample = block.get("sample")
    if sample not in SAMPLE_KINDS:
        raise InputError(
            f"{where}.sample={sample!r} must be 'hover' or 'land'; re-create the plan with "
            "haucs plan"
        )
    return _Sampling(
        sample,
        _num(f"{where}.sample_alt_m", block.get("sample_alt_m"), lo=0.0, hi=1000.0),
        _num(f"{where}.dwell_s", block.get("dwell_s"), lo=0.0, hi=86400.0),
        _num(f"{where}.vertical_m_s", block.get("vertical_m_s"), lo=0.05, hi=10.0),
    )


def _fly_plan(
    path: Path,
    job: VehicleJob,
    aup: dict[str, Any],
    georef: GeoReference,
    alt_m: float,
    speed_m_s: float,
    sampling: _Sampling | None,
) -> FlyPlan:
    if "alt_m" in aup:  # the AUP's own altitude layer (gcs.planning.fleet deconfliction)
        alt_m = _num(f"{path}: {job.name}: alt_m", aup["alt_m"], lo=0.5, hi=1000.0)
    # A coverage plan flies its main + observation way-points, a sampling plan its sample points.
    flown = ("sample",) if sampling is not None else ("main", "observation")
    pts: list[NorthEast] = []
    kinds: list[str] = []
    seqs: list[int] = []
    land: NorthEast | None = None
    for item in job.items:  # a mission item's x is its latitude, y its longitude (1e7 deg)
        if item.kind in flown:
            p = georef.point_to_local(item.y / 1e7, item.x / 1e7).ne()
            if pts and math.dist(p, pts[-1]) < 1e-3:
                continue  # a repeated way-point adds no leg
            pts.append(p)
            kinds.append(item.kind)
            seqs.append(item.seq)
        elif item.kind == "land" and (item.x or item.y):
            land = georef.point_to_local(item.y / 1e7, item.x / 1e7).ne()
    # Coverage needs a line; sampling one pond (the path runs take-off, point, landing).
    need = 1 if sampling is not None else 2
    if len(pts) < need:
        raise InputError(
            f"{path}: {job.name}: {len(pts)} {'/'.join(flown)} way-points; at least "
            f"{need} are needed to fly (re-create the plan with haucs plan)"
        )
    land_doc = aup.get("land")
    if land is None and isinstance(land_doc, dict):
        lat = _num(f"{path}: {job.name}: land.lat_deg", land_doc.get("lat_deg"), lo=-90, hi=90)
        lon = _num(f"{path}: {job.name}: land.lon_deg", land_doc.get("lon_deg"), lo=-180, hi=180)
        land = georef.point_to_local(lon, lat).ne()
    if land is None:
        land = pts[-1]
    plan = FlyPlan(
        job.sysid,
        job.name,
        job.plan_flavour,
        georef,
        job.items,
        tuple(pts),
        tuple(kinds),
        tuple(seqs),
        alt_m,
        speed_m_s,
        land,
    )
    if sampling is None:
        return plan
    if sampling.sample == "land" and job.plan_flavour != "ardupilot":
        raise InputError(
            f"{path}: {job.name}: sample='land' with flavour={job.plan_flavour!r}: only "
            "ArduPilot takes off again after landing; re-plan with --flavour ardupilot or "
            "--sample hover"
        )
    if sampling.sample == "hover" and not 0.0 < sampling.sample_alt_m < alt_m:
        raise InputError(
            f"{path}: {job.name}: sampling.sample_alt_m={sampling.sample_alt_m:g} must be "
            f"above 0 and below alt_m={alt_m:g}; re-create the plan with haucs plan"
        )
    return replace(
        plan,
        sample=sampling.sample,
        sample_alt_m=sampling.sample_alt_m if sampling.sample == "hover" else 0.0,
        dwell_s=sampling.dwell_s,
        climb_m_s=sampling.climb_m_s,
    )
