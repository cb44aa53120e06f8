"""Simulator benchmark; prints one JSON object.

- ``realtime``: N vehicles at speed-up 1 with 10 Hz position telemetry and 50 Hz physics, over
  UDP to a local sink; CPU seconds per wall second (time.process_time, all threads) and the
  achieved sim/wall ratio, for each N; ``vehicles_per_core`` extrapolates the largest N.
- ``max_speedup_one_vehicle``: one vehicle asked to run as fast as it can (sim s per wall s).
- ``mavsdk_upload_500``: wall seconds for MAVSDK's mission_raw to upload 500 items into the
  simulator (a child process), median of 5.

Run: ``python tests/bench/sim_bench.py [--seconds 8] [--vehicles 10,50] [--uploads 5]``
(default well under 2 minutes).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import re
import selectors
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

from sitl_harness.sim import ServeStats, SimSettings, Simulation, serve


def _run_serve(
    settings: SimSettings, speedup: float, seconds: float, gcs: tuple[str, int] | None
) -> tuple[ServeStats, float, float]:
    sim = Simulation(settings)

    async def go() -> ServeStats:
        stop = asyncio.Event()
        asyncio.get_running_loop().call_later(seconds, stop.set)
        return await serve(sim, listen_base=0, gcs=gcs, speedup=speedup, stop=stop)

    c0, w0 = time.process_time(), time.perf_counter()
    stats = asyncio.run(go())
    return stats, time.process_time() - c0, time.perf_counter() - w0


def bench_realtime(counts: list[int], seconds: float) -> dict[str, Any]:
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # never read: the kernel drops
    sink.bind(("127.0.0.1", 0))
    out: dict[str, Any] = {}
    gpi, lpn = (
        mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
        mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    )
    for n in counts:
        settings = SimSettings(
            vehicles=n, stream_overrides_s=((gpi, 0.1), (lpn, 0.1)), physics_hz=50.0
        )
        stats, cpu_s, wall_s = _run_serve(settings, 1.0, seconds, sink.getsockname())
        out[str(n)] = {
            "cpu_s_per_wall_s": round(cpu_s / wall_s, 3),
            "achieved_speedup": round(stats.achieved_speedup, 3),
            "max_lag_s": round(stats.max_lag_s, 3),
        }
    sink.close()
    largest = max(counts)
    frac = out[str(largest)]["cpu_s_per_wall_s"]
    return {
        "per_count": out,
        "vehicles_per_core": round(largest / frac, 1) if frac > 0 else None,
        "target_50_under_one_core": bool(out.get("50", {}).get("cpu_s_per_wall_s", 9) < 1),
    }


def bench_max_speedup(seconds: float) -> dict[str, Any]:
    stats, cpu_s, wall_s = _run_serve(SimSettings(vehicles=1), 1e6, seconds, None)
    return {
        "sim_s_per_wall_s": round(stats.achieved_speedup, 1),
        "cpu_s_per_wall_s": round(cpu_s / wall_s, 3),
    }


def _start_sim(gcs_port: int, cwd: str) -> subprocess.Popen[bytes]:
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "sitl_harness",
            "--home",
            "27.535,-80.352",
            "--listen-base",
            "0",
            "--gcs",
            f"udpout:127.0.0.1:{gcs_port}",
            "--gcs-loss-action",
            "none",
        ],
        cwd=cwd,
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        env=dict(os.environ, PYTHONUNBUFFERED="1"),
    )
    assert proc.stdout is not None
    sel = selectors.DefaultSelector()
    sel.register(proc.stdout.fileno(), selectors.EVENT_READ)
    buf = b""
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline and b"running" not in buf:
        if sel.select(timeout=0.5):
            buf += os.read(proc.stdout.fileno(), 4096)
    sel.close()
    if b"running" not in buf:
        proc.kill()
        raise RuntimeError(f"simulator did not start: {buf!r}")
    return proc


def bench_mavsdk_upload(runs: int) -> dict[str, Any]:
    try:
        import mavsdk
        from mavsdk.plugins.mission_raw.mission_raw import MissionItem, MissionRaw
    except ImportError as exc:
        return {"skipped": f"mavsdk not importable: {exc}"}
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = int(s.getsockname()[1])
    cwd = tempfile.mkdtemp(prefix="sim_bench_")  # outside the mavsdk package folder
    proc = _start_sim(port, cwd)
    times: list[float] = []
    try:
        cfg = mavsdk.Configuration.create_with_component_type(mavsdk.ComponentType.GROUND_STATION)
        with mavsdk.Mavsdk(cfg) as m:
            m.add_any_connection(f"udpin://127.0.0.1:{port}")
            system = m.first_autopilot(10.0)
            if system is None:
                return {"skipped": "MAVSDK did not discover the simulator"}
            mr = MissionRaw(system)
            items = [
                MissionItem(
                    seq=i,
                    frame=6,
                    command=16,
                    current=int(i == 0),
                    autocontinue=1,
                    param1=0.0,
                    param2=2.0,
                    param3=0.0,
                    param4=float("nan"),
                    x=275350000 + 10 * i,
                    y=-803520000 - 7 * i,
                    z=10.0,
                    mission_type=0,
                )
                for i in range(500)
            ]
            for _ in range(runs):
                t0 = time.perf_counter()
                mr.upload_mission(items)
                times.append(time.perf_counter() - t0)
    finally:
        proc.terminate()
        proc.wait(10)
    return {"median_s": round(statistics.median(times), 4), "runs_s": [round(t, 4) for t in times]}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=8.0, help="wall seconds per real-time run")
    p.add_argument("--vehicles", default="10,50", help="vehicle counts for the real-time run")
    p.add_argument("--speedup-seconds", type=float, default=4.0)
    p.add_argument("--uploads", type=int, default=5)
    a = p.parse_args(argv)
    counts = [int(x) for x in re.split(r"[ ,]+", a.vehicles) if x]
    result = {
        "python": sys.version.split()[0],
        "cpus": os.cpu_count(),
        "realtime_10hz_position_50hz_physics": bench_realtime(counts, a.seconds),
        "max_speedup_one_vehicle": bench_max_speedup(a.speedup_seconds),
        "mavsdk_upload_500": bench_mavsdk_upload(a.uploads),
    }
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
