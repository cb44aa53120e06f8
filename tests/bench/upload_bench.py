"""Benchmark: upload + read-back of N items into the simulator, ours vs MAVSDK's mission_raw.

Run: ``python tests/bench/upload_bench.py [--sizes 100,500,2000] [--losses 0,0.05]
[--speedup 2] [--seed 1]``. Prints one JSON object: for every (loss, size) the wall seconds of
upload + download for gcs.flight.upload (upload_and_verify: upload, read-back, compare) and for
MAVSDK (mission_raw.upload_mission then download_mission), items/s, and the ratio ours/MAVSDK of
throughput (> 1: ours is faster). The default run skips MAVSDK's 2000-item lossy run (about
150 s by itself, which would break the ~3 minute budget); ``--full`` includes it.

Fairness: each tool gets a fresh simulator with the same seed, loss (each way) and speed-up, and
both GCSs keep wall-clock timers (our link runs with time_scale 1, like MAVSDK), so only the
vehicle's own timers (re-request interval, abort) run faster than real time. The simulator runs
with ``--mission-capacity 65535`` (its default is 1000; PX4's limit depends on its SD card,
ArduPilot's on its storage).
"""

from __future__ import annotations

import argparse
import json
import math
import re
import socket
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from sitl_harness.process import SimulatorProcess, vehicle_args

ROOT = Path(__file__).resolve().parents[2]
HOME = (27.535, -80.352)
_READY = re.compile(r"vehicle \d+ sysid=(\d+) compid=1 flavour=\w+ listen=udpin:([\d.]+):(\d+)")


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _raw_items(n: int) -> list[dict[str, Any]]:
    return [
        {
            "seq": i,
            "frame": 6,
            "command": 22 if i == 0 else 16,
            "current": int(i == 0),
            "autocontinue": 1,
            "param1": 0.0,
            "param2": 2.0,
            "param3": 0.0,
            "param4": math.nan if i % 2 else 90.0,
            "x": round((HOME[0] + 1e-5 * (i % 1000)) * 1e7),
            "y": round((HOME[1] - 7e-6 * (i // 1000 + i % 1000)) * 1e7),
            "z": 7.0 + 0.25 * (i % 11),
            "mission_type": 0,
        }
        for i in range(n)
    ]


def _sim_args(port: int, loss: float, speedup: float, seed: int) -> list[str]:
    return [
        *vehicle_args(HOME, port, speedup),
        "--loss",
        str(loss),
        "--seed",
        str(seed),
        "--gcs-loss-action",
        "none",
        "--gcs-loss-timeout-s",
        "600",
    ]


def bench_ours(n: int, loss: float, speedup: float, seed: int, cwd: Path) -> dict[str, Any]:
    from gcs.core import aio
    from gcs.flight.upload import upload_and_verify
    from gcs.link.endpoint import MavlinkLink
    from gcs.mavlink.items import MissionItem
    from gcs.planfile.read import VehicleJob

    items = tuple(MissionItem(**r) for r in _raw_items(n))
    port = _free_port()
    sim = SimulatorProcess(
        ["--mission-capacity", "65535", *_sim_args(port, loss, speedup, seed)],
        stderr_path=cwd / f"sim-{time.monotonic_ns()}.err",
    )
    try:

        async def run() -> dict[str, Any]:
            async with MavlinkLink(f"udpin:127.0.0.1:{port}") as link:
                if await link.wait_vehicle(1, 10.0) is None:
                    raise RuntimeError("no heartbeat from the simulator")
                t0 = time.monotonic()
                report = await upload_and_verify(
                    link, VehicleJob(1, "bench", "px4", items), timeout_s=600.0
                )
                wall_s = time.monotonic() - t0
                return {
                    "ok": report.ok,
                    "seconds": round(wall_s, 3),
                    "retries": report.retries,
                    "error": report.error,
                }

        return aio.run(run())
    finally:
        sim.stop()


def bench_mavsdk(n: int, loss: float, speedup: float, seed: int, cwd: Path) -> dict[str, Any]:
    import mavsdk
    from mavsdk.plugins.mission_raw.mission_raw import MissionItem, MissionRaw

    items = [MissionItem(**r) for r in _raw_items(n)]
    port = _free_port()
    sim = SimulatorProcess(
        ["--mission-capacity", "65535", *_sim_args(port, loss, speedup, seed)],
        stderr_path=cwd / f"sim-{time.monotonic_ns()}.err",
    )
    cfg = mavsdk.Configuration.create_with_component_type(mavsdk.ComponentType.GROUND_STATION)
    m = mavsdk.Mavsdk(cfg)
    try:
        m.add_any_connection(f"udpin://127.0.0.1:{port}")
        system = m.first_autopilot(10.0)
        if system is None:
            raise RuntimeError("MAVSDK did not discover the simulator")
        raw = MissionRaw(system)
        t0 = time.monotonic()
        try:
            raw.upload_mission(items)
            back = raw.download_mission()
        except Exception as exc:  # MAVSDK raises MissionRawError on timeouts
            return {"ok": False, "seconds": round(time.monotonic() - t0, 3), "error": str(exc)}
        wall_s = time.monotonic() - t0
        same = len(back) == n and all(
            (a.seq, a.command, a.x, a.y) == (b.seq, b.command, b.x, b.y)
            for a, b in zip(items, back, strict=True)
        )
        return {"ok": same, "seconds": round(wall_s, 3), "error": None if same else "mismatch"}
    finally:
        m.destroy()
        sim.stop()


def main(argv: list[str] | None = None) -> int:
    args_in = sys.argv[1:] if argv is None else argv
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sizes", default="100,500,2000")
    p.add_argument("--losses", default="0,0.05")
    p.add_argument("--speedup", type=float, default=2.0)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--no-mavsdk", action="store_true")
    p.add_argument(
        "--full",
        action="store_true",
        help="also run MAVSDK on 2000 items at 5%% loss (~150 s on its own)",
    )
    a = p.parse_args(args_in)
    sizes = [int(s) for s in a.sizes.split(",")]
    losses = [float(x) for x in a.losses.split(",")]
    rows = []
    t_start = time.monotonic()
    with tempfile.TemporaryDirectory() as tmp:
        cwd = Path(tmp)  # outside MAVSDK's package: its types.py shadows the stdlib's
        for loss in losses:
            for n in sizes:
                ours = bench_ours(n, loss, a.speedup, a.seed, cwd)
                ours["items_per_s"] = round(n / ours["seconds"], 1) if ours["ok"] else None
                row: dict[str, Any] = {"loss": loss, "items": n, "ours": ours}
                if not a.no_mavsdk and loss > 0 and n > 500 and not a.full:
                    row["mavsdk"] = {
                        "ok": None,
                        "skipped": "lossy runs over 500 items take "
                        "MAVSDK ~150 s (0.5 s per lost message); --full runs it",
                    }
                elif not a.no_mavsdk:
                    theirs = bench_mavsdk(n, loss, a.speedup, a.seed, cwd)
                    theirs["items_per_s"] = (
                        round(n / theirs["seconds"], 1) if theirs["ok"] else None
                    )
                    row["mavsdk"] = theirs
                    if ours["ok"] and theirs["ok"]:
                        row["ratio_ours_over_mavsdk"] = round(
                            ours["items_per_s"] / theirs["items_per_s"], 2
                        )
                rows.append(row)
                print(json.dumps(row), file=sys.stderr, flush=True)
    from gcs.core.aio import LOOP

    doc = {
        "benchmark": "upload+read-back",
        "event_loop": LOOP,
        "speedup": a.speedup,
        "seed": a.seed,
        "loss_each_way": losses,
        "wall_s": round(time.monotonic() - t_start, 1),
        "results": rows,
    }
    print(json.dumps(doc, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
