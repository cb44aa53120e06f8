"""``haucs demo``: the whole job on the bundled example farm, against simulated AUPs.

Plans the paper's wind-case farm (or ``--farm``) for several AUPs, starts the simulator in a
child process (one vehicle per AUP, wind and gusts, faster than real time), uploads every mission
with read-back verification, flies all AUPs at once with the adaptive sliding-mode loop, and
writes a report folder: the plan files, ``metrics.json`` per AUP, the per-AUP pictures and a
fleet map. The demo checks its own report (every AUP landed with every main way-point reached,
tracking within the corridor) and says so; the simulator is always stopped, whatever happens.
The simulated AUPs carry a HAUCS-class battery (25 min,
`gcs.planning.sorties.DEFAULT_ENDURANCE_MIN`; docs/battery.md), and each AUP's flight must be one
sortie of it with the plan's 25 % reserve left: the demo flies every AUP once (`haucs fly`), so a
plan of more sorties is refused before anything starts, with the fix (more AUPs).
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Sequence
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any, TextIO

from gcs.core import aio
from gcs.core.errors import InputError, OperationError
from sitl_harness.process import SimulatorProcess, SimulatorStartError

log = logging.getLogger(__name__)

BUNDLED_FARM = "paper_wind_case_farm.geojson"


@dataclass(frozen=True, slots=True)
class DemoSettings:
    """What the demo flies, with units. Defaults finish in about two minutes on two cores."""

    farm: Path | None = None  # None: the bundled paper wind-case farm
    out: Path = Path("haucs-demo")
    aups: int = 3
    swath_m: float = 60.0  # a wide demo sensor, so the 1320 x 745 m farm flies in minutes
    speed_m_s: float = 9.0
    alt_m: float = 7.0
    wind_n_m_s: float = 2.0
    wind_e_m_s: float = -3.0
    gust_m_s: float = 0.8
    gust_tau_s: float = 2.0
    speedup: float = 16.0
    rate_hz: float = 10.0  # position and setpoint rate (vehicle time); 10 Hz keeps 16x light
    seed: int = 7
    max_rms_cross_track_m: float = 1.0  # the demo's own check of its report
    http: tuple[str, int] | None = None  # serve the live map there (host, port)


def bundled_farm() -> Path:
    """The example farm shipped inside the package."""
    return Path(str(resources.files("gcs") / "data" / BUNDLED_FARM))


def _free_udp_port() -> int:
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def run_demo(
    settings: DemoSettings,
    *,
    progress: TextIO | None = None,
    live: bool = False,
    said: TextIO | None = None,
) -> dict[str, Any]:
    """Plan, simulate, upload, fly and report; returns the summary (also in summary.json).
    `progress`: where to show each AUP's upload and flight as they go (`gcs.cli.progress`: rows
    redrawn in place when `live`, else plain log lines); None: nothing. `said`: where to tell
    the live map's address and command token (with ``settings.http``)."""
    from gcs.cli.progress import FlyBoard, UploadBoard
    from gcs.flight.fly import FlightControl, FlySettings, fly_fleet
    from gcs.flight.report import flight_metrics, write_report
    from gcs.flight.upload import upload_fleet
    from gcs.link.endpoint import MavlinkLink
    from gcs.planfile.export import plan_document, render_files, write_files
    from gcs.planfile.plot import plan_png
    from gcs.planfile.read import read_plan
    from gcs.planning.farm import load_farm
    from gcs.planning.plan import PlanParams
    from gcs.planning.planner import plan_farm

    t0 = time.monotonic()
    out = settings.out
    farm = load_farm(settings.farm or bundled_farm())
    params = PlanParams(
        swath_m=settings.swath_m,
        speed_m_s=settings.speed_m_s,
        alt_m=settings.alt_m,
        aups=settings.aups,
    )
    plan = plan_farm(farm, params)
    over = [a for a in plan.aups if len(a.sorties) > 1]
    if over:
        raise InputError(
            f"{over[0].name}: ~{over[0].duration_s / 60:.1f} min of flight takes "
            f"{len(over[0].sorties)} sorties of a {params.endurance_s / 60:g} min battery with "
            f"a {params.reserve_pct:g} % reserve, and the demo flies each AUP once; fix: give "
            "more --aups or a wider --swath-m"
        )
    doc = plan_document(plan)
    files = render_files(plan, doc)
    files["plan.png"] = plan_png(plan)
    write_files(out / "plan", files)
    plan_path = out / "plan" / "plan.json"
    home = doc["aups"][0]["home"]
    port = _free_udp_port()
    try:
        sim = SimulatorProcess(
            [
                "--vehicles",
                str(settings.aups),
                "--home",
                f"{home['lat_deg']},{home['lon_deg']}",
                "--home-spacing-m",
                "0",
                "--listen-base",
                "0",
                "--gcs",
                f"udpout:127.0.0.1:{port}",
                "--speedup",
                f"{settings.speedup:g}",
                # Lock-step: a busy machine slows the demo down instead of failing it.
                "--lockstep-wall-s",
                "0.5",
                "--wind-n-m-s",
                f"{settings.wind_n_m_s:g}",
                "--wind-e-m-s",
                f"{settings.wind_e_m_s:g}",
                "--gust-m-s",
                f"{settings.gust_m_s:g}",
                "--gust-tau-s",
                f"{settings.gust_tau_s:g}",
                "--position-rate-hz",
                f"{settings.rate_hz:g}",
                "--gcs-loss-action",
                "none",
                "--endurance-s",
                f"{params.endurance_s:g}",
                "--seed",
                str(settings.seed),
            ],
            stderr_path=out / "simulator.log",
        )
    except SimulatorStartError as exc:
        raise OperationError(f"{exc}; fix: check that 'haucs sim --help' runs here") from None
    try:
        jobs, fly_plans = read_plan(plan_path)
        fly_settings = FlySettings(controller="smc", position_rate_hz=settings.rate_hz)
        up = (
            UploadBoard(progress, jobs, live=live, prefix="haucs demo: upload")
            if progress is not None
            else None
        )
        flying = (
            FlyBoard(
                progress, fly_plans, live=live, speedup=settings.speedup, prefix="haucs demo: fly"
            )
            if progress is not None
            else None
        )

        async def mission() -> tuple[Any, Any]:
            async with MavlinkLink(f"udpin:127.0.0.1:{port}", time_scale=settings.speedup) as link:
                uploads = await upload_fleet(
                    link, jobs, on_progress=up.update if up is not None else None
                )
                if not all(u.ok for u in uploads):
                    return uploads, ()
                controls = [FlightControl() for _ in fly_plans]
                view, runner = None, None
                if settings.http is not None:
                    view, runner = await _live_map(
                        settings.http, farm, fly_plans, controls, out, link.clock, said
                    )

                def on_status(st: Any) -> None:
                    if flying is not None:
                        flying.update(st)
                    if view is not None:
                        view.on_status(st)

                try:
                    flights = await fly_fleet(
                        link, fly_plans, fly_settings, on_status=on_status, controls=controls
                    )
                    if view is not None:
                        view.finished(flights)
                    return uploads, flights
                finally:
                    if runner is not None:
                        await runner.cleanup()

        uploads, flights = aio.run(mission())
    finally:
        sim.stop()
    metrics = [flight_metrics(r) for r in flights]
    if flights:
        write_report(out / "report", flights)
        _fleet_map(out / "report" / "fleet.png", flights)
    problems = [f"{u.name}: upload {u.stage}: {u.error}" for u in uploads if not u.ok]
    for m, r in zip(metrics, flights, strict=True):
        if not r.ok:
            problems.append(f"{r.name}: {r.outcome}: {r.message}")
        elif m["waypoints_reached"] != m["waypoints_total"]:
            problems.append(
                f"{r.name}: reached {m['waypoints_reached']} of {m['waypoints_total']} way-points"
            )
        elif (m["rms_cross_track_m"] or 0.0) > settings.max_rms_cross_track_m:
            problems.append(f"{r.name}: RMS cross-track {m['rms_cross_track_m']} m")
    summary = {
        "ok": not problems,
        "problems": problems,
        "farm": str(settings.farm or BUNDLED_FARM),
        "aups": settings.aups,
        "wind_n_e_m_s": [settings.wind_n_m_s, settings.wind_e_m_s],
        "gust_m_s": settings.gust_m_s,
        "speedup": settings.speedup,
        "imbalance": doc["fleet"]["imbalance"],
        "uploads": [
            {"name": u.name, "sysid": u.sysid, "items": u.items, "verified": u.verified}
            for u in uploads
        ],
        "flights": metrics,
        "wall_s": round(time.monotonic() - t0, 1),
        "out": str(out),
    }
    write_files(out, {"summary.json": (json.dumps(summary, indent=1) + "\n").encode()})
    return summary


async def _live_map(
    address: tuple[str, int],
    farm: Any,
    plans: Sequence[Any],
    controls: Sequence[Any],
    out: Path,
    clock: Any,
    said: TextIO | None,
) -> tuple[Any, Any]:
    """Serve the live map of the demo's flights (`gcs.web.flights`) with a fresh command
    token; returns the view and the server's runner."""
    import secrets

    from gcs.station.ponds import PondBook
    from gcs.web.flights import FlightsView
    from gcs.web.server import WebSettings, serve

    ponds = PondBook.build(
        [(p.name, p.polygon_m) for p in farm.ponds], {p.name: p.waypoints_n_e_m for p in plans}
    )
    geojson = json.loads((out / "plan" / "plan.geojson").read_text("utf-8"))
    view = FlightsView(plans, controls, ponds, geojson, clock)
    token = secrets.token_urlsafe(18)
    runner = await serve(view, WebSettings(token=token), *address)
    host, port = runner.addresses[0][:2]
    if said is not None:
        url_host = f"[{host}]" if ":" in host else host
        said.write(f"haucs demo: live map on http://{url_host}:{port}/ (command token {token})\n")
        said.flush()
    return view, runner


def _fleet_map(path: Path, flights: Sequence[Any]) -> None:
    """Every AUP's planned and flown path on one map (east right, north up)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(10, 6.5), dpi=110)
    try:
        colours = ("tab:red", "tab:purple", "tab:orange", "tab:green", "tab:brown", "tab:pink")
        for k, r in enumerate(flights):
            c = colours[k % len(colours)]
            n, e = zip(*r.waypoints_n_e_m, strict=True)
            ax.plot(e, n, "--", color=c, lw=0.8, alpha=0.7, label=f"{r.name} planned")
            track = [s for s in r.samples if s.phase == "track"]
            if track:
                ax.plot(
                    [s.east_m for s in track],
                    [s.north_m for s in track],
                    "-",
                    color=c,
                    lw=1.2,
                    label=f"{r.name} flown",
                )
        ax.set_aspect("equal")
        ax.set_xlabel("east (m)")
        ax.set_ylabel("north (m)")
        ax.set_title("haucs demo: planned (dashed) and flown paths of every AUP")
        ax.grid(True, lw=0.3, alpha=0.5)
        ax.legend(fontsize=7, loc="upper left")
        fig.savefig(path, bbox_inches="tight")
    finally:
        plt.close(fig)
