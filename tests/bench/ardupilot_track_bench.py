"""Tracking on a real autopilot: our sliding-mode loop against ArduCopter's own AUTO.

Prints one JSON object. For each wind case, two ArduCopter SITL instances (from
`tests.support.sitl`) boot with the case's SIM_WIND_* parameters; one flies the plan with
``haucs fly``'s offboard loop (GUIDED, ``--controller smc``), the other with AUTO (the same plan
uploaded as a mission), at the same time. The plan is the issue's: a 141 m x 59 m pond whose
long side points north-east (45 deg), 6 lines at a 10 m swath, 10 m altitude, 5 m/s.

Cases (the wind is given as where it blows *from*, relative to the lines' azimuth):

- ``still``: no wind;
  (the wind blows at full strength at every height: SIM_WIND_T 1)
- ``cross``: 8 m/s across the lines;
- ``oblique_turb``: 8 m/s at 45 deg to the lines, SIM_WIND_TURB 2;
- ``along``: 8 m/s along the lines.

Per flight: ``straight_rms_m`` / ``straight_max_m``, the distance from each position (the
vehicle's own GLOBAL_POSITION_INT, as the loop logged it) to the leg between two main
way-points it is nearest to, counted only where it projects more than ``CORNER_M`` from both
ends of that leg and only while the lines are flown (from the first way-point to the last);
``flight_time_s`` (take-off command to touch-down, vehicle time); ``waypoints_reached`` of
``waypoints_total`` and ``in_order``; the outcome. Per case the ratios SMC / AUTO.

``--on sim`` flies the same cases on our simulator (``python -m sitl_harness --flavour
ardupilot``: the identified ArduCopter plant, docs/plant.md) instead, two vehicles per case, the
wind the same vector and SIM_WIND_TURB as ``--turbulence-m-s`` (SITL's own turbulence model). One
more case there has gusts that SITL cannot make:

- ``gusts`` (simulator only): 8 m/s towards north-east, along the lines, with Gauss-Markov gusts
  of 2 m/s per axis (std dev, 5 s correlation: ``haucs sim --gust-m-s 2``).

Run: ``python tests/bench/ardupilot_track_bench.py [--on ardupilot|sim] [--cases still,cross]
[--speedup 4] [--seed 7]`` (about 2-3 min of wall time per case at speed-up 4 on 2 cores).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import itertools
import json
import math
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from gcs.flight.control import Vec2  # noqa: E402
from gcs.flight.fly import FlightResult, FlySettings, fly_fleet  # noqa: E402
from gcs.flight.lean import LeanSettings  # noqa: E402
from gcs.flight.report import flight_metrics  # noqa: E402
from gcs.link.endpoint import MavlinkLink  # noqa: E402
from gcs.planfile.read import load_fly_plans  # noqa: E402
from tests.support.ponds import plan_farm, rotated_ring  # noqa: E402
from tests.support.sim_process import SimProcess, free_udp_port  # noqa: E402
from tests.support.sitl import Sitl, launch  # noqa: E402

HOME = (27.535, -80.352)
POND_CENTRE = (27.5356, -80.3514)  # about 90 m north-east of home
LENGTH_M, WIDTH_M, AZIMUTH_DEG = 141.0, 59.0, 45.0
WIND_M_S = 8.0
CORNER_M = 5.0
WALL_LIMIT_S = 900.0


@dataclass(frozen=True)
class Case:
    name: str
    from_rel_deg: float | None  # where the wind blows from, relative to the lines; None: still
    turbulence: float = 0.0  # SIM_WIND_TURB (m/s)
    gust_m_s: float = 0.0  # Gauss-Markov gusts, std dev per axis; only our simulator has them
    gust_tau_s: float = 5.0

    def sim_args(self, lines_azimuth_deg: float) -> list[str]:
        """The same wind for our simulator (a vector towards north/east, gusts)."""
        if self.from_rel_deg is None:
            return []
        towards = math.radians(lines_azimuth_deg + self.from_rel_deg + 180.0)
        args = [
            "--wind-n-m-s",
            f"{WIND_M_S * math.cos(towards):.3f}",
            "--wind-e-m-s",
            f"{WIND_M_S * math.sin(towards):.3f}",
        ]
        if self.turbulence:
            args += ["--turbulence-m-s", f"{self.turbulence:g}"]
        if self.gust_m_s:
            args += ["--gust-m-s", f"{self.gust_m_s:g}", "--gust-tau-s", f"{self.gust_tau_s:g}"]
        return args

    def params(self, lines_azimuth_deg: float) -> dict[str, float]:
        if self.from_rel_deg is None:
            return {}
        # SIM_WIND_T 1: the full wind at every height (the default, 0, fades it linearly below
        # SIM_WIND_T_ALT, 60 m, to 1/6 of it at our 10 m).
        return {
            "SIM_WIND_SPD": WIND_M_S,
            "SIM_WIND_T": 1.0,
            "SIM_WIND_DIR": (lines_azimuth_deg + self.from_rel_deg) % 360.0,
            "SIM_WIND_TURB": self.turbulence,
        }


CASES = {
    c.name: c
    for c in (
        Case("still", None),
        Case("cross", 90.0),
        Case("oblique_turb", 45.0, 2.0),
        Case("along", 0.0),
        Case("gusts", 180.0, gust_m_s=2.0),
    )
}
SIM_ONLY = ("gusts",)


def _segment_distance_m(p: Vec2, a: Vec2, b: Vec2) -> tuple[float, float, float]:
    """(distance to segment ab, position along it from a, its length), metres."""
    dn, de = b[0] - a[0], b[1] - a[1]
    length = math.hypot(dn, de)
    u = ((p[0] - a[0]) * dn + (p[1] - a[1]) * de) / length
    uc = min(max(u, 0.0), length)
    qn, qe = a[0] + uc * dn / length, a[1] + uc * de / length
    return math.hypot(p[0] - qn, p[1] - qe), u, length


def straight_line_errors_m(r: FlightResult) -> list[float]:
    """Distances to the nearest leg between main way-points, away from its corners, while the
    lines are flown (see the module docstring)."""
    mains = [p for p, k in zip(r.waypoints_n_e_m, r.kinds, strict=True) if k == "main"]
    legs = list(itertools.pairwise(mains))
    first = next((e.t_s for e in r.events if e.index == 0), None)
    last = next((e.t_s for e in r.events if e.index == len(r.waypoints_n_e_m) - 1), None)
    if first is None or last is None:
        return []
    out = []
    for s in r.samples:
        if not first <= s.t_s <= last or s.phase == "sample":
            continue
        d, u, length = min(_segment_distance_m((s.north_m, s.east_m), a, b) for a, b in legs)
        if CORNER_M < u < length - CORNER_M:
            out.append(d)
    return out


def _summary(r: FlightResult) -> dict[str, Any]:
    m = flight_metrics(r)
    err = straight_line_errors_m(r)
    return {
        "outcome": r.outcome,
        "message": r.message,
        "straight_rms_m": round(math.sqrt(sum(e * e for e in err) / len(err)), 3) if err else None,
        "straight_max_m": round(max(err), 3) if err else None,
        "straight_samples": len(err),
        "flight_time_s": m["flight_time_s"],
        "waypoints_reached": m["waypoints_reached"],
        "waypoints_total": m["waypoints_total"],
        "in_order": m["in_order"],
        "wind_estimate_n_e_m_s": [m["wind_estimate_n_m_s"], m["wind_estimate_e_m_s"]],
        "setpoints_late": r.setpoints_late,
        "setpoints_sent": r.setpoints_sent,
    }


async def _fly(url: str, plan: Path, settings: FlySettings, speedup: float) -> FlightResult:
    async with MavlinkLink(url, time_scale=speedup) as link:
        (r,) = await fly_fleet(link, load_fly_plans(plan), settings)
        return r


def _lines_azimuth_deg(plan: Path) -> float:
    (fp,) = load_fly_plans(plan)
    pts = [p for p, k in zip(fp.waypoints_n_e_m, fp.kinds, strict=True) if k == "main"]
    a, b = max(
        itertools.pairwise(pts), key=lambda ab: math.hypot(ab[1][0] - ab[0][0], ab[1][1] - ab[0][1])
    )
    return math.degrees(math.atan2(b[1] - a[1], b[0] - a[0])) % 180.0


async def run_case(
    case: Case, work: Path, speedup: float, smc: FlySettings, on: str, seed: int = 7
) -> dict[str, Any]:
    with contextlib.redirect_stdout(sys.stderr):  # `haucs plan`'s summary is not the JSON
        plan = plan_farm(
            work,
            "pond",
            [rotated_ring(*POND_CENTRE, LENGTH_M, WIDTH_M, AZIMUTH_DEG)],
            HOME,
            "--swath-m",
            "10",
            "--alt-m",
            "10",
            "--flavour",
            "ardupilot",
        )
    azimuth = _lines_azimuth_deg(plan)
    wind: dict[str, Any] | list[str]
    with contextlib.ExitStack() as stack:
        if on == "ardupilot":
            wind = case.params(azimuth)
            urls = []
            sitls: list[Sitl] = []
            for _ in range(2):
                sitl = launch(
                    *HOME,
                    work / "sitl",
                    params=wind,
                    speedup=speedup,
                    taken={s.index for s in sitls},
                )
                stack.callback(sitl.stop)
                sitls.append(sitl)
                urls.append(sitl.endpoint)
        else:
            wind = case.sim_args(azimuth)
            urls = []  # udpin: the simulator sends to us
            for _ in range(2):
                port = free_udp_port()
                sim = SimProcess(
                    "--home",
                    f"{HOME[0]},{HOME[1]}",
                    "--flavour",
                    "ardupilot",
                    "--gcs",
                    f"udpout:127.0.0.1:{port}",
                    "--speedup",
                    f"{speedup:g}",
                    "--listen-base",
                    "0",
                    "--seed",
                    str(seed),
                    *wind,
                    cwd=work,
                )
                stack.callback(sim.stop)
                urls.append(f"udpin:127.0.0.1:{port}")
        smc_r, auto_r = await asyncio.wait_for(
            asyncio.gather(
                _fly(urls[0], plan, smc, speedup),
                _fly(urls[1], plan, FlySettings(controller="auto"), speedup),
            ),
            WALL_LIMIT_S,
        )
    out: dict[str, Any] = {
        "wind": wind,
        "lines_azimuth_deg": round(azimuth, 1),
        "smc": _summary(smc_r),
        "auto": _summary(auto_r),
    }
    a, s = out["auto"], out["smc"]
    if a["straight_rms_m"] and s["straight_rms_m"] is not None:
        out["rms_smc_minus_auto_m"] = round(s["straight_rms_m"] - a["straight_rms_m"], 3)
    if a["flight_time_s"] and s["flight_time_s"]:
        out["time_smc_over_auto"] = round(s["flight_time_s"] / a["flight_time_s"], 3)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--cases",
        default=None,
        help=f"comma-separated, of {', '.join(CASES)} (default: all that the "
        "chosen vehicle can fly)",
    )
    ap.add_argument(
        "--on",
        choices=("ardupilot", "sim"),
        default="ardupilot",
        help="ArduCopter SITL, or our simulator with its identified plant",
    )
    ap.add_argument("--speedup", type=float, default=4.0)
    ap.add_argument(
        "--seed",
        type=int,
        default=7,
        help="our simulator's seed (gusts), the same for both vehicles",
    )
    ap.add_argument(
        "--lean-margin-deg",
        type=float,
        default=LeanSettings().margin_deg,
        help="the lean governor's margin below the tilt limit",
    )
    a = ap.parse_args(argv)
    smc = FlySettings(controller="smc", lean=LeanSettings(margin_deg=a.lean_margin_deg))
    names = (
        [n for n in a.cases.split(",") if n]
        if a.cases is not None
        else [n for n in CASES if a.on == "sim" or n not in SIM_ONLY]
    )
    unknown = [n for n in names if n not in CASES]
    if unknown:
        print(
            f"ardupilot_track_bench: --cases {','.join(unknown)} unknown; choose from "
            f"{', '.join(CASES)}",
            file=sys.stderr,
        )
        return 2
    sim_only = [n for n in names if n in SIM_ONLY and a.on != "sim"]
    if sim_only:
        print(
            f"ardupilot_track_bench: --cases {','.join(sim_only)} needs --on sim (ArduCopter "
            "SITL has no correlated gusts)",
            file=sys.stderr,
        )
        return 2
    result: dict[str, Any] = {
        "on": a.on,
        "speedup": a.speedup,
        "seed": a.seed,
        "lean_margin_deg": a.lean_margin_deg,
        "cases": {},
    }
    with tempfile.TemporaryDirectory(prefix="haucs-track-bench-") as tmp:
        for n in names:
            result["cases"][n] = asyncio.run(
                run_case(CASES[n], Path(tmp) / n, a.speedup, smc, a.on, a.seed)
            )
            print(json.dumps({n: result["cases"][n]}), file=sys.stderr)
    print(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
