"""`haucs fly` benchmark: controller step time, and how many AUPs one process flies at 50 Hz.

Prints one JSON object:

- ``step``: `PathController.step` alone (the smc variant of ``control_bench.py``, reused): median
  and p99 in microseconds.
- ``fleet``: for each N, the simulator (``python -m sitl_harness``, a child process) with N PX4
  vehicles at speed-up 1, so that 50 Hz is real time, all at one home (``--home-spacing-m 0``),
  and one GCS process flying all N at once with `gcs.flight.fly.fly_fleet` at
  ``position_rate_hz=50`` over UDP on 127.0.0.1, each the same small plan (a 30 x 10 m pond: one 30
  m line, 10 m swath, 5 m/s, about 37 s from take-off to touch-down). From every `FlightResult`:
  setpoints sent and late (a setpoint is late when it leaves more than one position period after the
  position it answers, beyond the smallest such delay: see `gcs.flight.fly`), the late fraction per
  AUP and overall, the longest setpoint gap, the outcome; and the CPU seconds per wall second
  of this process and of the simulator during the flights (the simulator has its own core on a
  2-core machine; when it cannot keep real time its clock lags, which the lateness measure
  would count against the GCS, so its load is shown), and the UDP datagrams the kernel dropped
  for full receive buffers meanwhile (host-wide, Linux).
  N passes when every flight landed and the late fraction is under 5 % overall and for every
  AUP; N runs 5, 10, 20, then 30 only if 20 passed. ``largest_n_passing`` is the answer
  (target 20).

Each flight's tracking is capped at ``--track-timeout-s`` of vehicle time (a flight that hits it
ends ``failed``; its setpoint counts still count). The default run takes about 3 minutes;
``--quick`` flies N = 5 only. The simulator is stopped on every exit (normal, exception, SIGINT,
SIGTERM) and, on Linux, also if this process is killed (PR_SET_PDEATHSIG).

Run: ``python tests/bench/fly_bench.py [--quick] [--counts 5,10,20] [--steps 20000]``
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import math
import os
import platform
import re
import signal
import socket
import sys
import tempfile
import time
from pathlib import Path
from types import FrameType
from typing import Any

from control_bench import bench as step_bench  # this script's sibling (tests/bench)

from gcs.cli.main import main as haucs
from gcs.flight.fly import FlightResult, FlySettings, fly_fleet
from gcs.link.endpoint import MavlinkLink
from gcs.planfile.read import FlyPlan, load_fly_plans
from sitl_harness.process import SimulatorProcess, vehicle_args

HOME = (27.535, -80.352)
RATE_HZ = 50.0
LATE_LIMIT = 0.05
_READY = re.compile(r"vehicle \d+ sysid=(\d+) compid=1 flavour=\w+ listen=udpin:([\d.]+):(\d+)")


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _udp_rcvbuf_errors() -> int | None:
    """UDP datagrams the kernel dropped for full receive buffers, host-wide (Linux), or None."""
    try:
        lines = [
            ln.split()
            for ln in Path("/proc/net/snmp").read_text().splitlines()
            if ln.startswith("Udp:")
        ]
        return int(lines[1][lines[0].index("RcvbufErrors")])
    except (OSError, IndexError, ValueError):
        return None


def small_plan(folder: Path, width_e_m: float = 30.0, height_n_m: float = 10.0) -> FlyPlan:
    """A one-pond plan (haucs plan) just north-east of HOME: short transits, a short flight."""
    lat0, lon0 = HOME[0] + 0.00004, HOME[1] + 0.00004
    dlat = height_n_m / 111_000
    dlon = width_e_m / (111_000 * math.cos(math.radians(lat0)))
    ring = [
        [lon0, lat0],
        [lon0 + dlon, lat0],
        [lon0 + dlon, lat0 + dlat],
        [lon0, lat0 + dlat],
        [lon0, lat0],
    ]
    farm = folder / "farm.geojson"
    farm.write_text(
        json.dumps(
            {
                "type": "FeatureCollection",
                "features": [
                    {
                        "type": "Feature",
                        "properties": {"name": "P1"},
                        "geometry": {"type": "Polygon", "coordinates": [ring]},
                    }
                ],
            }
        )
    )
    with contextlib.redirect_stdout(sys.stderr):  # stdout carries only the JSON result
        code = haucs(
            [
                "plan",
                str(farm),
                "--swath-m",
                "10",
                "--speed-m-s",
                "5",
                "--alt-m",
                "7",
                "--home",
                f"{HOME[0]},{HOME[1]}",
                "--out",
                str(folder / "plan"),
            ]
        )
    if code != 0:
        raise RuntimeError(f"haucs plan exited {code}")
    return load_fly_plans(folder / "plan" / "plan.json")[0]


def fleet_run(
    n: int,
    plan: FlyPlan,
    track_timeout_s: float,
    cwd: Path,
    rate_hz: float = RATE_HZ,
    attach: Any = None,
) -> dict[str, Any]:
    """Fly N copies of `plan` at once against a fresh simulator; the figures for N.
    `attach(link, plans)`: awaited before the flights, returns (on_status, controls, close):
    what else watches them (``livemap_bench.py``: the live map); ``close()`` is awaited after."""
    port = _free_port()
    sim = SimulatorProcess(
        [
            "--vehicles",
            str(n),
            *vehicle_args(HOME, port, 1.0),
            "--home-spacing-m",
            "0",
            "--gcs-loss-action",
            "none",
            "--seed",
            "7",
        ],
        stderr_path=cwd / f"sim-{n}.err",
    )
    try:
        settings = FlySettings(
            position_rate_hz=rate_hz, flight_timeout_s=track_timeout_s, discovery_timeout_s=20.0
        )
        plans = [plan.with_sysid(i + 1) for i in range(n)]

        async def go() -> tuple[FlightResult, ...]:
            async with MavlinkLink(f"udpin:127.0.0.1:{port}") as link:
                if attach is None:
                    return await fly_fleet(link, plans, settings)
                on_status, controls, close = await attach(link, plans)
                try:
                    return await fly_fleet(
                        link, plans, settings, on_status=on_status, controls=controls
                    )
                finally:
                    await close()

        udp0 = _udp_rcvbuf_errors()
        sim_cpu0, cpu0, wall0 = sim.cpu_s(), time.process_time(), time.monotonic()
        results = asyncio.run(go())
        wall_s = time.monotonic() - wall0
        cpu_s = time.process_time() - cpu0
        sim_cpu1 = sim.cpu_s()
        udp1 = _udp_rcvbuf_errors()
    finally:
        sim.stop()
    per = [r.setpoints_late / r.setpoints_sent if r.setpoints_sent else 1.0 for r in results]
    sent = sum(r.setpoints_sent for r in results)
    late = sum(r.setpoints_late for r in results)
    overall = late / sent if sent else 1.0
    landed = sum(r.ok for r in results)
    return {
        "n": n,
        "passed": landed == n and overall < LATE_LIMIT and max(per) < LATE_LIMIT,
        "landed": landed,
        "outcomes": sorted({r.outcome for r in results}),
        "setpoints_sent": sent,
        "setpoints_late": late,
        "late_fraction_overall": round(overall, 4),
        "late_fraction_worst_aup": round(max(per), 4),
        "max_setpoint_gap_s": round(max(r.max_setpoint_gap_s for r in results), 3),
        "wall_s": round(wall_s, 1),
        "gcs_cpu_s_per_wall_s": round(cpu_s / wall_s, 3),
        "sim_cpu_s_per_wall_s": (
            round((sim_cpu1 - sim_cpu0) / wall_s, 3)
            if sim_cpu0 is not None and sim_cpu1 is not None
            else None
        ),
        "udp_rcvbuf_errors_host": (udp1 - udp0 if udp0 is not None and udp1 is not None else None),
        "failures": [f"sysid {r.sysid}: {r.outcome}: {r.message}" for r in results if not r.ok][:3],
    }


def _terminate(signum: int, _frame: FrameType | None) -> None:
    raise SystemExit(128 + signum)  # unwinds through every `finally`: the simulator stops


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="N = 5 only")
    p.add_argument(
        "--counts",
        default="5,10,20",
        help="N values, in order (30 is added when the last one passes)",
    )
    p.add_argument("--steps", type=int, default=20_000, help="controller steps to time")
    p.add_argument(
        "--track-timeout-s",
        type=float,
        default=60.0,
        help="cap on each flight's tracking phase (vehicle seconds)",
    )
    a = p.parse_args(argv)
    signal.signal(signal.SIGTERM, _terminate)
    counts = [5] if a.quick else [int(c) for c in a.counts.split(",")]
    t_start = time.monotonic()
    step = step_bench("smc", a.steps, 0.25)
    runs: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory() as tmp:
        cwd = Path(tmp)
        plan = small_plan(cwd)
        queue = list(counts)
        while queue:
            n = queue.pop(0)
            run = fleet_run(n, plan, a.track_timeout_s, cwd)
            runs.append(run)
            print(json.dumps(run), file=sys.stderr, flush=True)
            if not queue and not a.quick and n == 20 and run["passed"]:
                queue.append(30)
    passing = [r["n"] for r in runs if r["passed"]]
    doc = {
        "benchmark": "haucs fly",
        "python": platform.python_version(),
        "machine": platform.machine(),
        "cpus": os.cpu_count(),
        "step": {
            "variant": "smc",
            "steps": step["steps"],
            "step_median_us": step["step_median_us"],
            "step_p99_us": step["step_p99_us"],
        },
        "fleet": {
            "position_rate_hz": RATE_HZ,
            "speedup": 1.0,
            "plan": {
                "pond_m": [30, 10],
                "swath_m": 10,
                "speed_m_s": 5,
                "alt_m": 7,
                "waypoints": len(plan.waypoints_n_e_m),
            },
            "late_limit": LATE_LIMIT,
            "runs": runs,
            "largest_n_passing": max(passing) if passing else None,
            "target_n": 20,
        },
        "wall_s": round(time.monotonic() - t_start, 1),
    }
    print(json.dumps(doc, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
