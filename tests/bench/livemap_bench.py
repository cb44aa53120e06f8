"""Live-map load benchmark: does serving the map slow the control loops, and does the map stay
responsive, with 20 AUPs at 10 Hz and 10 browsers watching?

Two fleet runs of ``fly_bench.py`` in one process, one after the other, each 20 simulated PX4
AUPs (speed-up 1, so 10 Hz is real time) flying the same small plan at ``position_rate_hz=10``:
first without the map, then with it (`gcs.web.server` serving `gcs.web.flights.FlightsView`
in the flights' own event loop) and a second process playing the farm office: 10 WebSocket
clients (`/api/live`, what each browser tab opens) and an API client polling
`/api/status` at 5 Hz and `/api/plan.geojson` at 1 Hz. Prints one JSON object:

- ``without_map`` / ``with_map``: the fleet figures of ``fly_bench.fleet_run`` (setpoints late
  per AUP and overall, longest setpoint gap, CPU of this process);
- ``clients``: per WebSocket client the status messages a second it received and the longest
  gap between two; the API's response times (p50, p99, max, ms) and errors;
- ``late_ratio_with_over_without`` and ``max_gap_ratio_with_over_without``.

Run: ``python tests/bench/livemap_bench.py [--aups 20] [--clients 10]``
"""

from __future__ import annotations

import argparse
import asyncio
import itertools
import json
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import aiohttp
from fly_bench import fleet_run, small_plan  # this script's sibling (tests/bench)

from gcs.flight.fly import FlightControl
from gcs.planning.farm import load_farm
from gcs.station.ponds import PondBook
from gcs.web.flights import FlightsView
from gcs.web.server import WebSettings, serve

RATE_HZ = 10.0
TRACK_TIMEOUT_S = 60.0


async def _office(base: str, n_clients: int, seconds: float) -> dict[str, Any]:
    """The other process: `n_clients` WebSocket clients and one API poller for `seconds`."""
    stop_at = time.monotonic() + seconds

    async def browser(http: aiohttp.ClientSession) -> dict[str, Any]:
        stamps: list[float] = []
        async with http.ws_connect(base + "/api/live") as ws:
            while time.monotonic() < stop_at:
                try:
                    msg = await asyncio.wait_for(ws.receive(), max(0.1, stop_at - time.monotonic()))
                except TimeoutError:
                    break
                if msg.type != aiohttp.WSMsgType.TEXT:
                    break
                if json.loads(msg.data)["type"] == "status":
                    stamps.append(time.monotonic())
        gaps = [b - a for a, b in itertools.pairwise(stamps)]
        span = stamps[-1] - stamps[0] if len(stamps) > 1 else 0.0
        return {
            "status_per_s": round((len(stamps) - 1) / span, 2) if span > 0 else 0.0,
            "max_gap_s": round(max(gaps), 3) if gaps else None,
        }

    async def poller(http: aiohttp.ClientSession) -> dict[str, Any]:
        times_ms: list[float] = []
        errors = 0
        k = 0
        while time.monotonic() < stop_at:
            path = "/api/plan.geojson" if k % 5 == 0 else "/api/status"
            t0 = time.monotonic()
            try:
                async with http.get(base + path) as r:
                    await r.read()
                    errors += r.status != 200
            except aiohttp.ClientError:
                errors += 1
            times_ms.append((time.monotonic() - t0) * 1000.0)
            k += 1
            await asyncio.sleep(max(0.0, 0.2 - (time.monotonic() - t0)))
        times_ms.sort()
        return {
            "requests": len(times_ms),
            "errors": errors,
            "p50_ms": round(statistics.median(times_ms), 2),
            "p99_ms": round(times_ms[int(0.99 * (len(times_ms) - 1))], 2),
            "max_ms": round(times_ms[-1], 2),
        }

    async with aiohttp.ClientSession() as http:
        results = await asyncio.gather(*(browser(http) for _ in range(n_clients)), poller(http))
    return {"browsers": list(results[:-1]), "api": results[-1]}


def _attach(folder: Path, n_clients: int, seconds: float, out: dict[str, Any]) -> Any:
    """fleet_run's ``attach``: serve the live map of the flights and start the office."""
    farm = load_farm(folder / "farm.geojson")
    geojson = json.loads((folder / "plan" / "plan.geojson").read_text())

    async def attach(link: Any, plans: Any) -> Any:
        controls = [FlightControl() for _ in plans]
        ponds = PondBook.build(
            [(p.name, p.polygon_m) for p in farm.ponds],
            {p.name: p.waypoints_n_e_m for p in plans},
        )
        view = FlightsView(plans, controls, ponds, geojson, link.clock)
        runner = await serve(view, WebSettings(token=None), "127.0.0.1", 0)
        base = f"http://127.0.0.1:{runner.addresses[0][1]}"
        office = await asyncio.create_subprocess_exec(
            sys.executable, __file__, "--office", base, str(n_clients), str(seconds),
            stdout=subprocess.PIPE,
        )  # fmt: skip

        async def close() -> None:
            stdout, _ = await office.communicate()
            out.update(json.loads(stdout))
            await runner.cleanup()

        return view.on_status, controls, close

    return attach


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--aups", type=int, default=20)
    p.add_argument("--clients", type=int, default=10)
    p.add_argument(
        "--office", nargs=3, metavar=("BASE", "CLIENTS", "SECONDS"), help=argparse.SUPPRESS
    )
    a = p.parse_args(argv)
    if a.office:
        base, n, seconds = a.office[0], int(a.office[1]), float(a.office[2])
        print(json.dumps(asyncio.run(_office(base, n, seconds))))
        return 0
    t0 = time.monotonic()
    with tempfile.TemporaryDirectory() as tmp:
        cwd = Path(tmp)
        plan = small_plan(cwd)
        without = fleet_run(a.aups, plan, TRACK_TIMEOUT_S, cwd, RATE_HZ)
        clients: dict[str, Any] = {}
        # The office watches for the flights' span (about 37 s of flight, plus take-off).
        watching = _attach(cwd, a.clients, 30.0, clients)
        with_map = fleet_run(a.aups, plan, TRACK_TIMEOUT_S, cwd, RATE_HZ, attach=watching)

    def ratio(key: str) -> float | None:
        return round(with_map[key] / without[key], 2) if without[key] else None

    doc = {
        "benchmark": "live map load",
        "python": platform.python_version(),
        "aups": a.aups,
        "position_rate_hz": RATE_HZ,
        "browsers": a.clients,
        "without_map": without,
        "with_map": with_map,
        "clients": clients,
        "late_ratio_with_over_without": ratio("late_fraction_overall"),
        "max_gap_ratio_with_over_without": ratio("max_setpoint_gap_s"),
        "wall_s": round(time.monotonic() - t0, 1),
    }
    print(json.dumps(doc, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
