"""Three simulated AUPs on the bundled farm and a station configuration for them: the
end-to-end station tests (`tests/sim/test_station.py`, the live map's and the farm bus's),
and their small farms and journals."""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from gcs.cli.demo import bundled_farm
from sitl_harness.process import SimulatorProcess, vehicle_args
from tests.support.sim_process import LOCKSTEP, free_udp_port

SPEEDUP = 30.0


def homes() -> list[tuple[float, float]]:
    """Vehicle i of the simulator stands 20 m east of vehicle 0, at the farm's first corner."""
    doc = json.loads(bundled_farm().read_text())
    lon, lat = doc["features"][0]["geometry"]["coordinates"][0][0]
    step = 20.0 / (111_320.0 * math.cos(math.radians(lat)))
    return [(lat, lon + i * step) for i in range(3)]


def config_text(
    farm: Path,
    port: int,
    homes: list[tuple[float, float]],
    speedup: float = SPEEDUP,
    **extra: str,
) -> str:
    """A station configuration for `homes`, listening on `port`, at `speedup`; `extra`:
    ``wind`` (the [wind] table's lines) and top-level keys (``name = "value"`` lines as given)."""
    aups = "".join(
        f"[[aup]]\nsysid = {i + 1}\nhome = [{h[0]!r}, {h[1]!r}]\n" for i, h in enumerate(homes)
    )
    wind = extra.pop("wind", "limit_m_s = 6.0\nresume_m_s = 4.0\nwait_s = 20.0\nconverge_s = 15.0")
    top = "".join(f"{k} = {v}\n" for k, v in extra.items())
    return (
        f'{top}farm = "{farm}"\nconnect = "udpin:127.0.0.1:{port}"\nstate_dir = "state"\n'
        f"time_scale = {speedup}\n[plan]\nswath_m = 100.0\nspeed_m_s = 10.0\nalt_m = 7.0\n"
        f"[wind]\n{wind}\n[fleet]\nlost_after_s = 10.0\nposition_rate_hz = 10.0\n"
        f"status_interval_s = 10.0\ndiscovery_timeout_s = 10.0\n{aups}"
    )


def fleet_factory(folder: Path) -> Iterator[Callable[..., Path]]:
    """`start(*sim_args, **cfg_extra)`: three simulated AUPs in a 3 m/s east wind with 0.5 m/s
    gusts, lock-step, and the station configuration for them (its path); all stopped after."""
    sims: list[SimulatorProcess] = []

    def start(*sim_args: str, **cfg_extra: str) -> Path:
        port = free_udp_port()
        home = homes()[0]
        sims.append(
            SimulatorProcess(
                [
                    "--vehicles", "3", *vehicle_args(home, port, SPEEDUP),
                    "--home-spacing-m", "20", *LOCKSTEP,
                    "--position-rate-hz", "10", "--wind-e-m-s", "3", "--gust-m-s", "0.5",
                    "--seed", "3", *sim_args,
                ],
                stderr_path=folder / "simulator.log",
            )
        )  # fmt: skip
        cfg = folder / "station.toml"
        cfg.write_text(config_text(bundled_farm(), port, homes(), **cfg_extra))
        return cfg

    yield start
    for sim in sims:
        sim.stop()


def journal_events(cfg: Path) -> list[dict[str, Any]]:
    """The station's journal under `cfg`'s folder, as records."""
    lines = (cfg.parent / "state" / "journal.jsonl").read_text().splitlines()
    return [json.loads(line) for line in lines if line.strip()]


def small_farm(folder: Path, home: tuple[float, float], ponds: int = 1) -> Path:
    """`ponds` 60 x 40 m ponds in a row east of `home`, 20 m apart."""
    lat0, lon0 = home[0] + 0.0003, home[1] + 0.0003
    dlat, dlon = 40 / 111_000, 60 / (111_000 * math.cos(math.radians(lat0)))
    gap = 80 / (111_000 * math.cos(math.radians(lat0)))
    features = []
    for i in range(ponds):
        x = lon0 + i * gap
        ring = [[x, lat0], [x + dlon, lat0], [x + dlon, lat0 + dlat], [x, lat0 + dlat], [x, lat0]]
        features.append({"type": "Feature", "properties": {"name": f"P{i + 1}"},
                         "geometry": {"type": "Polygon", "coordinates": [ring]}})  # fmt: skip
    farm = folder / "small-farm.geojson"
    farm.write_text(json.dumps({"type": "FeatureCollection", "features": features}))
    return farm


def fleet_simulator(
    folder: Path,
    port: int,
    home: tuple[float, float],
    vehicles: int,
    *extra: str,
    speedup: float = SPEEDUP,
) -> SimulatorProcess:
    """`vehicles` simulated AUPs, 20 m apart from `home` eastwards, at `speedup`, 10 Hz, seed 5."""
    return SimulatorProcess(
        ["--vehicles", str(vehicles), *vehicle_args(home, port, speedup), "--home-spacing-m", "20",
         *LOCKSTEP, "--position-rate-hz", "10", "--seed", "5", *extra],
        stderr_path=folder / "simulator.log",
    )  # fmt: skip
